"""The network rig: the engine as the client of OpenFresco's generic TCP
experimental control (``ECGenericTCP``), so a controller-side program written
for OpenFresco drives the rig for eadc-lab unchanged.

The protocol (DESIGN.md, "The OpenFresco generic TCP protocol"):

* one TCP connection with TCP_NODELAY and no framing: every message is
  ``data_size`` float64 values (default 256, 2048 bytes) in native byte
  order (little-endian on x86);
* on connect the client sends 11 int32: the control sizes of disp, vel,
  accel, force, time; the DAQ sizes of the same five; ``data_size``.  One
  actuator in displacement control reading displacement and force:
  ``[1,0,0,0,0, 1,0,0,1,0, data_size]``; n actuators of one controller
  ``[n,0,0,0,0, n,0,0,n,0, data_size]`` (``sizes``);
* ``[0] = 3`` setTrialResponse, the command r in ``[1]`` (n actuators:
  ``[1..n]``); no reply;
* ``[0] = 6`` getDaqResponse; the reply holds y in ``[0]`` and F in ``[1]``
  (n actuators: the n y's, then the n F's);
* ``[0] = 99`` ends the session.  (1 open, 2 setup, 4 execute, 5
  commitState and 98 shutdown are the other codes; the client does not
  send them.)

``Rig`` protocol mapping: ``read()`` is getDaqResponse and its reply (the
measurement at t_k), ``write(r)`` is setTrialResponse (r held over
[t_k, t_k+1)), ``close()`` sends 99.  With several actuators,
``read_vector()`` and ``write_vector(r)`` are the same messages with every
actuator's values (the maRTHS trial over the network, ``engine.marths.remote``).  On connect the client also asks for
one reading, as OpenFresco's own setup does, which checks that the peer
speaks the protocol before anything moves (``initial_reading``).

Every socket operation has a timeout.  A failure at connect time raises
``OpenFrescoError`` (the run does not start); a failure during a step raises
``engine.rigs.RigLinkError`` (the run ends aborted).  Both messages name the
host, the port and what was received.
"""
from __future__ import annotations

import os
import select
import socket
import struct
import time

import numpy as np

from . import network
from .link import RigLinkError

# message codes, [0] of every message
OPEN, SETUP, SET_TRIAL_RESPONSE, EXECUTE, COMMIT_STATE, GET_DAQ_RESPONSE = 1, 2, 3, 4, 5, 6
SHUTDOWN, TERMINATE = 98, 99
CODE_NAMES = {OPEN: "open", SETUP: "setup", SET_TRIAL_RESPONSE: "setTrialResponse", EXECUTE: "execute",
              COMMIT_STATE: "commitState", GET_DAQ_RESPONSE: "getDaqResponse", SHUTDOWN: "shutdown",
              TERMINATE: "terminate"}

RESPONSES = ("disp", "vel", "accel", "force", "time")
CTRL_SIZES = (1, 0, 0, 0, 0)   # one actuator, displacement control
DAQ_SIZES = (1, 0, 0, 1, 0)    # reading displacement and force
HANDSHAKE = struct.Struct("=11i")  # native byte order, as ECGenericTCP sends it
DTYPE = np.dtype("=f8")

UNSOLICITED_WAIT = 0.05   # s: after the handshake, how long to watch for bytes nobody asked for
MAX_PLAUSIBLE_Y = 1e3     # m: a first reading beyond this is not a displacement
MAX_PLAUSIBLE_F = 1e12    # N


def handshake(data_size: int, ctrl=CTRL_SIZES, daq=DAQ_SIZES) -> bytes:
    """The 11 int32 the client sends on connect."""
    return HANDSHAKE.pack(*ctrl, *daq, data_size)


def sizes(actuators: int = 1) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(control sizes, DAQ sizes) of ``actuators`` actuators of one controller
    in displacement control, each reading its displacement and force: the
    commands r_1..r_n in [1..n] of setTrialResponse, the reply y_1..y_n in
    [0..n-1] and F_1..F_n in [n..2n-1] (DESIGN.md's order: disp, vel, accel,
    force, time).  One actuator: ``CTRL_SIZES``, ``DAQ_SIZES``."""
    return (actuators, 0, 0, 0, 0), (actuators, 0, 0, actuators, 0)


def parse_handshake(data: bytes) -> tuple[tuple[int, ...], tuple[int, ...], int]:
    """(control sizes, DAQ sizes, data_size) from the 44 bytes of a handshake."""
    v = HANDSHAKE.unpack(data)
    return tuple(v[:5]), tuple(v[5:10]), v[10]


def show_bytes(data: bytes, limit: int = 48) -> str:
    """What a peer sent, for an error message: text where it is text, hex otherwise."""
    if not data:
        return "nothing"
    head = data[:limit]
    printable = sum(32 <= c < 127 or c in (9, 10, 13) for c in head)
    more = f" ... ({len(data)} bytes)" if len(data) > limit else f" ({len(data)} bytes)"
    if printable >= 0.9 * len(head):
        text = head.decode("ascii", "replace")
        hint = ""
        if text.startswith("HTTP/") or text[:8].split(" ")[0] in ("GET", "POST", "HEAD", "PUT"):
            hint = ", an HTTP server"
        elif text.startswith("SSH-"):
            hint = ", an SSH server"
        return f"text {text!r}{more}{hint}"
    return f"bytes {head.hex(' ')}{more}"


class OpenFrescoError(ConnectionError):
    """The OpenFresco server cannot be used for a run: it cannot be reached,
    or the peer does not speak the protocol.  Raised before the run starts;
    the message names host, port and what was received.

    ``what`` says which failure it is (``refused``, ``unresolved``,
    ``timeout``, ``unreachable``, ``handshake``, ``closed``, ``lost``) and
    ``public`` says it without anything the peer sent, for an answer to
    someone who is not at the rig (the server's API)."""

    def __init__(self, message: str, what: str, public: str):
        super().__init__(message)
        self.what = what
        self.public = public


def _bad_handshake(where: str, data_size: int) -> str:
    return (f"bad handshake with the network rig at {where}: the peer does not answer as an OpenFresco generic "
            f"TCP server (check rig.port, and rig.data_size = {data_size} against the server's)")


class OpenFrescoRig:
    """A rig behind an OpenFresco generic TCP server (``ECGenericTCP``'s peer).

    Use ``OpenFrescoRig.connect(host, port, ...)``; the constructor takes a
    connected socket whose handshake and first reading are done.

    Attributes
    ----------
    initial_reading : tuple of float
        (y in m, F in N) read on connect, before any command.
    last_rtt : float
        Round trip of the last ``read``: getDaqResponse sent to the whole
        reply received, s.
    steps : int
        Readings completed since the connection (the connect's one excluded).
    """

    kind_code = network.NETWORK   # the run loop drives it from compiled code (engine.rigs.compiled)
    simulated = False             # a real rig may be behind it (engine.rigs.Rig)

    def __init__(self, sock: socket.socket, host: str, port: int, data_size: int, step_timeout: float,
                 initial_reading: tuple, poll: bool = True, actuators: int = 1):
        self._sock = sock
        self.host, self.port = host, port
        self.actuators = actuators
        self.data_size = data_size
        self.step_timeout = step_timeout
        self.poll = poll
        self.initial_reading = initial_reading
        how = "polled" if poll else "blocking"
        each = f", {actuators} actuators" if actuators > 1 else ""
        self.description = (f"OpenFresco generic TCP server at {host}:{port} "
                            f"(data size {data_size}{each}, TCP_NODELAY, {how} receive)")
        # the compiled exchange's state, the two messages inside it; like
        # ECGenericTCP's sData, the outgoing message is kept between messages
        sock.setblocking(False)
        self.state = network.new_state(sock.fileno(), data_size, step_timeout, poll)
        self.par = np.zeros(0)
        self.rng = np.zeros(2, dtype=np.uint64)
        self._out = self.state[network.HEADER:network.HEADER + data_size]
        self._out_bytes = memoryview(self._out).cast("B")

    # --- connecting ----------------------------------------------------------
    @classmethod
    def connect(cls, host: str, port: int, *, data_size: int = 256, connect_timeout: float = 5.0,
                step_timeout: float = 0.5, poll: bool = True, actuators: int = 1) -> "OpenFrescoRig":
        """Connect, send the handshake, read once; raises ``OpenFrescoError``.

        Parameters
        ----------
        host, port : str, int
            The controller-side OpenFresco server.
        data_size : int
            float64 values per message; must match the server's.
        connect_timeout : float
            Limit on connecting and on the first reply, s.
        step_timeout : float
            Limit on each step's exchange, s.
        poll : bool
            Wait for each reply by polling the socket in a loop (True: the
            lowest round trip, a core busy meanwhile) or asleep in poll(2)
            (False: pays the thread's wake-up); docs/real-rig.md.
        actuators : int
            Actuators of the controller, each in displacement control and
            reading its displacement and force (``sizes``); ``read_vector``
            and ``write_vector`` exchange them all.  ``read`` and ``write``
            (and the run loop) drive one.
        """
        if not (isinstance(actuators, int) and actuators >= 1 and data_size >= 2 * actuators):
            raise ValueError(f"{actuators} actuators need a data size of at least {2 * actuators} doubles "
                             f"(the reply holds each one's displacement and force); data_size is {data_size}")
        where = f"{host}:{port}"
        network.warm()   # the controller's session waits from the connect on, not on our kernels
        try:
            sock = socket.create_connection((host, port), timeout=connect_timeout)
        except ConnectionRefusedError:
            message = (f"cannot connect to the OpenFresco server at {where}: connection refused (nothing listens "
                       f"there). Start the controller-side program, or for a test without a rig start "
                       f"`eadc rig-emulator --port {port}`")
            raise OpenFrescoError(message, "refused", message) from None
        except socket.gaierror as exc:
            message = f"cannot resolve rig.host = {host!r}: {exc.strerror or exc}"
            raise OpenFrescoError(message, "unresolved", message) from None
        except TimeoutError:
            message = (f"cannot connect to the OpenFresco server at {where}: no answer within rig.connect_timeout = "
                       f"{connect_timeout:g} s (is the host reachable and the port right?)")
            raise OpenFrescoError(message, "timeout", message) from None
        except OSError as exc:
            message = f"cannot connect to the OpenFresco server at {where}: {exc.strerror or exc}"
            raise OpenFrescoError(message, "unreachable", message) from None
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            initial = cls._greet(sock, where, data_size, connect_timeout, actuators)
        except BaseException:
            sock.close()
            raise
        return cls(sock, host, port, data_size, step_timeout, initial, poll, actuators)

    @staticmethod
    def _greet(sock: socket.socket, where: str, data_size: int, timeout: float, actuators: int = 1) -> tuple:
        """Handshake, then one getDaqResponse; checks the peer speaks the
        protocol.  Returns (y, F): floats for one actuator, arrays of each
        actuator's for several."""
        ctrl, daq = sizes(actuators)
        shown = list(ctrl + daq) + [data_size]
        need = 8 * data_size
        closed = OpenFrescoError(
            f"the peer at {where} closed the connection after the handshake {shown} without a reply to "
            f"getDaqResponse: it refused the sizes, it is busy with another client, or it is not an OpenFresco "
            f"generic TCP server (check rig.data_size = {data_size} against the server's)", "closed",
            f"the network rig at {where} closed the connection during the handshake: it refused the sizes, it "
            f"is busy with another client, or it is not an OpenFresco generic TCP server (check rig.data_size = "
            f"{data_size} against the server's)")
        bad = _bad_handshake(where, data_size)
        reply = bytearray()
        try:
            sock.settimeout(timeout)
            sock.sendall(handshake(data_size, ctrl, daq))
            # an OpenFresco server says nothing until it is asked
            if select.select([sock], [], [], UNSOLICITED_WAIT)[0]:
                sock.settimeout(0.2)
                extra = sock.recv(4096)
                if not extra:
                    raise closed
                raise OpenFrescoError(
                    f"the peer at {where} is not an OpenFresco generic TCP server: after the handshake "
                    f"{shown} it sent {show_bytes(extra)} unasked (an OpenFresco server sends nothing "
                    "until it gets getDaqResponse); is rig.port right?", "handshake", bad)
            request = np.zeros(data_size, dtype=DTYPE)
            request[0] = GET_DAQ_RESPONSE
            sock.sendall(request.tobytes())
            deadline = time.monotonic() + timeout
            while len(reply) < need:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError
                sock.settimeout(remaining)
                chunk = sock.recv(need - len(reply))
                if not chunk:
                    break
                reply += chunk
        except OpenFrescoError:
            raise
        except TimeoutError:
            if not reply:
                raise OpenFrescoError(
                    f"the peer at {where} accepted the connection but sent no reply to getDaqResponse within "
                    f"{timeout:g} s (rig.connect_timeout): it is not an OpenFresco generic TCP server, or it "
                    "is stuck; is rig.port right?", "timeout",
                    f"the network rig at {where} accepted the connection, then timed out: no reply within "
                    f"{timeout:g} s (rig.connect_timeout); is rig.port that of an OpenFresco generic TCP "
                    "server?") from None
            raise OpenFrescoError(
                f"the peer at {where} sent only {len(reply)} of the {need} bytes of a reply within {timeout:g} s: "
                f"{show_bytes(bytes(reply))}; its data size differs from rig.data_size = {data_size} (it sent "
                f"{len(reply) / 8:g} doubles so far), or it is not an OpenFresco generic TCP server",
                "handshake", bad) from None
        except (ConnectionResetError, BrokenPipeError):
            if not reply:
                raise closed from None
        except OSError as exc:
            message = f"the connection to {where} was lost during the handshake {shown}: {exc.strerror or exc}"
            raise OpenFrescoError(message, "lost", message) from None
        if len(reply) < need:
            if not reply:
                raise closed
            raise OpenFrescoError(
                f"the peer at {where} sent {show_bytes(bytes(reply))} and closed the connection; an OpenFresco "
                f"reply is {need} bytes ({data_size} doubles): it is not an OpenFresco generic TCP server, or "
                f"its data size differs from rig.data_size = {data_size}", "handshake", bad)
        if select.select([sock], [], [], 0)[0]:
            try:
                sock.settimeout(0.2)
                extra = sock.recv(4096, socket.MSG_PEEK)
            except OSError:
                extra = b""
            if extra:
                raise OpenFrescoError(
                    f"the peer at {where} sent more than one reply to one getDaqResponse ({len(extra)} bytes "
                    f"more: {show_bytes(extra)}): it is not an OpenFresco generic TCP server, or its data size "
                    f"differs from rig.data_size = {data_size}", "handshake", bad)
        values = np.frombuffer(bytes(reply), dtype=DTYPE)
        n = actuators
        y, F = values[:n].copy(), values[n:2 * n].copy()
        if not (np.all(np.isfinite(values[:2 * n])) and np.all(np.abs(y) < MAX_PLAUSIBLE_Y)
                and np.all(np.abs(F) < MAX_PLAUSIBLE_F)):
            said = ", ".join(f"{v:g}" for v in values[:2 * n])
            raise OpenFrescoError(
                f"the peer at {where} replied to getDaqResponse with y, F = {said} "
                f"({show_bytes(bytes(reply[:16 * n]))}), not displacements and forces: it is not an OpenFresco "
                f"generic TCP server, or its DAQ sizes differ from [disp {n}, force {n}]", "handshake", bad)
        if n == 1:
            return float(y[0]), float(F[0])
        return y, F

    # --- the Rig protocol ----------------------------------------------------
    # The exchange itself is compiled (engine.rigs.network), so the run loop
    # drives this rig from compiled code without the GIL; these methods call
    # the same kernels for a loop in Python.
    def read(self) -> tuple[float, float]:
        """getDaqResponse: the measured y (m) and F (N) at the current time."""
        self._check_open()
        ok, y, F = network.net_read(self.state)
        if not ok:
            raise self.link_error()
        return float(y), float(F)

    def write(self, r: float) -> None:
        """setTrialResponse: send the command r (m), held for one control period."""
        self._check_open()
        if not network.net_write(self.state, float(r)):
            raise self.link_error()

    def read_vector(self) -> tuple[np.ndarray, np.ndarray]:
        """getDaqResponse: every actuator's measured y (m) and F (N), in the
        order of ``sizes`` (the same compiled exchange as ``read``)."""
        self._check_open()
        ok, _, _ = network.net_read(self.state)
        if not ok:
            raise self.link_error()
        n, reply = self.actuators, network.HEADER + self.data_size
        return self.state[reply:reply + n].copy(), self.state[reply + n:reply + 2 * n].copy()

    def write_vector(self, r: np.ndarray) -> None:
        """setTrialResponse: every actuator's command r (m) in [1..n], held
        for one control period."""
        self._check_open()
        r = np.asarray(r, dtype=float)
        if r.shape != (self.actuators,):
            raise ValueError(f"{self.actuators} commands expected, got shape {r.shape}")
        self._out[1:1 + self.actuators] = r
        if not network.net_write(self.state, float(r[0])):   # it sends the whole outgoing message
            raise self.link_error()

    def close(self) -> None:
        """Send the terminate code (99) where the connection still takes it, and close; idempotent."""
        sock, self._sock = self._sock, None
        if sock is None:
            return
        try:
            sock.settimeout(0.2)
            self._out[0] = TERMINATE
            sock.sendall(self._out_bytes)
        except OSError:
            pass
        finally:
            sock.close()

    @property
    def last_rtt(self) -> float:
        """Round trip of the last ``read``: getDaqResponse sent to the whole reply received, s."""
        return float(self.state[network.RTT])

    @property
    def steps(self) -> int:
        """Readings completed since the connection (the connect's one excluded)."""
        return int(self.state[network.STEPS])

    def link_error(self) -> RigLinkError:
        """The failure the compiled exchange recorded in ``state``, as the
        error a run ends with: host, port, what happened, after how many steps."""
        s = self.state
        where, steps = f"{self.host}:{self.port}", self.steps
        fail, op, got = int(s[network.FAIL]), int(s[network.FAIL_OP]), int(s[network.FAIL_GOT])
        need = 8 * self.data_size
        sending = {network.OP_REQUEST: "getDaqResponse", network.OP_COMMAND: "setTrialResponse"}.get(op)
        if fail == network.FAIL_TIMEOUT and sending:
            return self._failure("timeout", f"the OpenFresco server at {where} took no {sending} within "
                                 f"rig.step_timeout = {self.step_timeout:g} s after {steps} steps")
        if fail == network.FAIL_TIMEOUT:
            return self._failure(
                "timeout", f"no reply from the OpenFresco server at {where} within rig.step_timeout = "
                f"{self.step_timeout:g} s after {steps} steps (getDaqResponse sent, {got} of {need} bytes of "
                "the reply received)", got=got)
        if fail == network.FAIL_LOST:
            err = int(s[network.FAIL_ERRNO])
            doing = f"sending {sending}" if sending else "waiting for the reply to getDaqResponse"
            return self._failure("lost", f"the connection to the OpenFresco server at {where} was lost after "
                                 f"{steps} steps, {doing}: {os.strerror(err)}", got=got)
        if fail == network.FAIL_CLOSED:
            return self._failure(
                "closed", f"the OpenFresco server at {where} closed the connection after {steps} steps "
                f"({got} of {need} bytes of the reply to getDaqResponse received)", got=got)
        return RigLinkError(f"the connection to {where} is closed", host=self.host, port=self.port, what="closed")

    # --- helpers -------------------------------------------------------------
    def _check_open(self) -> None:
        if self._sock is None:
            raise RigLinkError(f"the connection to {self.host}:{self.port} is closed",
                               host=self.host, port=self.port, what="closed")

    def _failure(self, what: str, message: str, **values) -> RigLinkError:
        return RigLinkError(message, host=self.host, port=self.port, what=what, steps=self.steps, **values)

    def __repr__(self) -> str:
        state = "closed" if self._sock is None else f"{self.steps} steps"
        return f"OpenFrescoRig({self.host}:{self.port}, {state})"

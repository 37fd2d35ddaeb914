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
  ``[1,0,0,0,0, 1,0,0,1,0, data_size]``;
* ``[0] = 3`` setTrialResponse, the command r in ``[1]``; no reply;
* ``[0] = 6`` getDaqResponse; the reply holds y in ``[0]`` and F in ``[1]``;
* ``[0] = 99`` ends the session.  (1 open, 2 setup, 4 execute, 5
  commitState and 98 shutdown are the other codes; the client does not
  send them.)

``Rig`` protocol mapping: ``read()`` is getDaqResponse and its reply (the
measurement at t_k), ``write(r)`` is setTrialResponse (r held over
[t_k, t_k+1)), ``close()`` sends 99.  On connect the client also asks for
one reading, as OpenFresco's own setup does, which checks that the peer
speaks the protocol before anything moves (``initial_reading``).

Every socket operation has a timeout.  A failure at connect time raises
``OpenFrescoError`` (the run does not start); a failure during a step raises
``engine.rigs.RigLinkError`` (the run ends aborted).  Both messages name the
host, the port and what was received.
"""
from __future__ import annotations

import math
import select
import socket
import struct
import time

import numpy as np

from . import RigLinkError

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
    the message names host, port and what was received."""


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

    def __init__(self, sock: socket.socket, host: str, port: int, data_size: int, step_timeout: float,
                 initial_reading: tuple[float, float]):
        self._sock = sock
        self.host, self.port = host, port
        self.data_size = data_size
        self.step_timeout = step_timeout
        self.initial_reading = initial_reading
        self.last_rtt = 0.0
        self.steps = 0
        self.description = (f"OpenFresco generic TCP server at {host}:{port} "
                            f"(data size {data_size}, TCP_NODELAY)")
        self._out = np.zeros(data_size, dtype=DTYPE)   # like ECGenericTCP's sData: kept between messages
        self._in = np.zeros(data_size, dtype=DTYPE)
        self._out_bytes = memoryview(self._out).cast("B")
        self._in_bytes = memoryview(self._in).cast("B")

    # --- connecting ----------------------------------------------------------
    @classmethod
    def connect(cls, host: str, port: int, *, data_size: int = 256, connect_timeout: float = 5.0,
                step_timeout: float = 0.5) -> "OpenFrescoRig":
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
        """
        where = f"{host}:{port}"
        try:
            sock = socket.create_connection((host, port), timeout=connect_timeout)
        except ConnectionRefusedError:
            raise OpenFrescoError(
                f"cannot connect to the OpenFresco server at {where}: connection refused (nothing listens "
                f"there). Start the controller-side program, or for a test without a rig start "
                f"`eadc rig-emulator --port {port}`") from None
        except socket.gaierror as exc:
            raise OpenFrescoError(f"cannot resolve rig.host = {host!r}: {exc.strerror or exc}") from None
        except TimeoutError:
            raise OpenFrescoError(
                f"cannot connect to the OpenFresco server at {where}: no answer within rig.connect_timeout = "
                f"{connect_timeout:g} s (is the host reachable and the port right?)") from None
        except OSError as exc:
            raise OpenFrescoError(f"cannot connect to the OpenFresco server at {where}: "
                                  f"{exc.strerror or exc}") from None
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            initial = cls._greet(sock, where, data_size, connect_timeout)
        except BaseException:
            sock.close()
            raise
        return cls(sock, host, port, data_size, step_timeout, initial)

    @staticmethod
    def _greet(sock: socket.socket, where: str, data_size: int, timeout: float) -> tuple[float, float]:
        """Handshake, then one getDaqResponse; checks the peer speaks the protocol."""
        sizes = list(CTRL_SIZES + DAQ_SIZES) + [data_size]
        need = 8 * data_size
        closed = OpenFrescoError(
            f"the peer at {where} closed the connection after the handshake {sizes} without a reply to "
            f"getDaqResponse: it refused the sizes, it is busy with another client, or it is not an OpenFresco "
            f"generic TCP server (check rig.data_size = {data_size} against the server's)")
        reply = bytearray()
        try:
            sock.settimeout(timeout)
            sock.sendall(handshake(data_size))
            # an OpenFresco server says nothing until it is asked
            if select.select([sock], [], [], UNSOLICITED_WAIT)[0]:
                sock.settimeout(0.2)
                extra = sock.recv(4096)
                if not extra:
                    raise closed
                raise OpenFrescoError(
                    f"the peer at {where} is not an OpenFresco generic TCP server: after the handshake "
                    f"{sizes} it sent {show_bytes(extra)} unasked (an OpenFresco server sends nothing "
                    "until it gets getDaqResponse); is rig.port right?")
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
                    "is stuck; is rig.port right?") from None
            raise OpenFrescoError(
                f"the peer at {where} sent only {len(reply)} of the {need} bytes of a reply within {timeout:g} s: "
                f"{show_bytes(bytes(reply))}; its data size differs from rig.data_size = {data_size} (it sent "
                f"{len(reply) / 8:g} doubles so far), or it is not an OpenFresco generic TCP server") from None
        except (ConnectionResetError, BrokenPipeError):
            if not reply:
                raise closed from None
        except OSError as exc:
            raise OpenFrescoError(f"the connection to {where} was lost during the handshake "
                                  f"{sizes}: {exc.strerror or exc}") from None
        if len(reply) < need:
            if not reply:
                raise closed
            raise OpenFrescoError(
                f"the peer at {where} sent {show_bytes(bytes(reply))} and closed the connection; an OpenFresco "
                f"reply is {need} bytes ({data_size} doubles): it is not an OpenFresco generic TCP server, or "
                f"its data size differs from rig.data_size = {data_size}")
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
                    f"differs from rig.data_size = {data_size}")
        values = np.frombuffer(bytes(reply), dtype=DTYPE)
        y, F = float(values[0]), float(values[1])
        if not (math.isfinite(y) and math.isfinite(F) and abs(y) < MAX_PLAUSIBLE_Y and abs(F) < MAX_PLAUSIBLE_F):
            raise OpenFrescoError(
                f"the peer at {where} replied to getDaqResponse with y = {y:g}, F = {F:g} "
                f"({show_bytes(bytes(reply[:16]))}), not a displacement and a force: it is not an OpenFresco "
                "generic TCP server, or its DAQ sizes differ from [disp 1, force 1]")
        return y, F

    # --- the Rig protocol ----------------------------------------------------
    def read(self) -> tuple[float, float]:
        """getDaqResponse: the measured y (m) and F (N) at the current time."""
        if self._sock is None:
            raise RigLinkError(f"the connection to {self.host}:{self.port} is closed",
                               host=self.host, port=self.port, what="closed")
        t0 = time.perf_counter()
        deadline = time.monotonic() + self.step_timeout
        self._out[0] = GET_DAQ_RESPONSE
        self._send(deadline, "getDaqResponse")
        view, need, got = self._in_bytes, len(self._in_bytes), 0
        sock = self._sock
        while got < need:
            remaining = deadline - time.monotonic()
            try:
                if remaining <= 0:
                    raise TimeoutError
                sock.settimeout(remaining)
                n = sock.recv_into(view[got:], need - got)
            except TimeoutError:
                raise self._failure(
                    "timeout", f"no reply from the OpenFresco server at {self.host}:{self.port} within "
                    f"rig.step_timeout = {self.step_timeout:g} s after {self.steps} steps (getDaqResponse "
                    f"sent, {got} of {need} bytes of the reply received)", got=got) from None
            except OSError as exc:
                raise self._failure(
                    "lost", f"the connection to the OpenFresco server at {self.host}:{self.port} was lost "
                    f"after {self.steps} steps, waiting for the reply to getDaqResponse: "
                    f"{exc.strerror or exc}", got=got) from None
            if n == 0:
                raise self._failure(
                    "closed", f"the OpenFresco server at {self.host}:{self.port} closed the connection after "
                    f"{self.steps} steps ({got} of {need} bytes of the reply to getDaqResponse received)",
                    got=got)
            got += n
        self.last_rtt = time.perf_counter() - t0
        self.steps += 1
        return float(self._in[0]), float(self._in[1])

    def write(self, r: float) -> None:
        """setTrialResponse: send the command r (m), held for one control period."""
        if self._sock is None:
            raise RigLinkError(f"the connection to {self.host}:{self.port} is closed",
                               host=self.host, port=self.port, what="closed")
        self._out[0] = SET_TRIAL_RESPONSE
        self._out[1] = r
        self._send(time.monotonic() + self.step_timeout, "setTrialResponse")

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

    # --- helpers -------------------------------------------------------------
    def _send(self, deadline: float, what: str) -> None:
        try:
            self._sock.settimeout(max(1e-3, deadline - time.monotonic()))
            self._sock.sendall(self._out_bytes)
        except TimeoutError:
            raise self._failure(
                "timeout", f"the OpenFresco server at {self.host}:{self.port} took no {what} within "
                f"rig.step_timeout = {self.step_timeout:g} s after {self.steps} steps") from None
        except OSError as exc:
            raise self._failure(
                "lost", f"the connection to the OpenFresco server at {self.host}:{self.port} was lost after "
                f"{self.steps} steps, sending {what}: {exc.strerror or exc}") from None

    def _failure(self, what: str, message: str, **values) -> RigLinkError:
        return RigLinkError(message, host=self.host, port=self.port, what=what, steps=self.steps, **values)

    def __repr__(self) -> str:
        state = "closed" if self._sock is None else f"{self.steps} steps"
        return f"OpenFrescoRig({self.host}:{self.port}, {state})"

"""``eadc rig-emulator``: a simulated rig of the engine served over OpenFresco's
generic TCP protocol from its own process, with faults injected on demand,
so the network rig (``engine.rigs.openfresco``) is tested and drilled for
real.

The emulator plays the controller side of ``ECGenericTCP``.  Each session
(one client at a time; another is turned away after ``BUSY_WAIT``) gets a fresh rig at rest,
built by ``engine.rigs.make_rig`` from the ``rig`` section and ``dt`` of a
run configuration (presets, files and ``--set`` as for ``eadc run``), and
then, per message:

    setTrialResponse (3)   hold r = [1] for one dt: the rig advances to t_{k+1}
    getDaqResponse (6)     reply y, F measured now, in the order of the DAQ sizes
    terminate (99)         end of the session (98, shutdown, too)
    1, 2, 4, 5             accepted, nothing to do

The rig's dt must be the run's dt: the protocol does not carry it.

``--marths`` serves the multi-axial benchmark's plant instead: two
actuators of one controller, their commands and readings as vectors
(``engine.marths.serving``), a fresh plant per session, with the same
faults (NaN and out-of-range on one actuator with ``--fault-actuator``).

Faults (``Faults``), counted in commands (setTrialResponse messages)
received in the session, i.e. in the client's steps:

    latency, jitter        each reply waits latency + jitter u, u uniform in [0, 1) (seeded)
    drop_after N           at the first request after N commands, close the connection
    stall_after N          from then on, no replies (the commands are still read and logged)
    nan_after N            from then on, y is NaN in every reply
    out_of_range_after N   from then on, y is ``out_of_range_value`` in every reply
    bad_handshake          ``close``: close the connection after the handshake;
                           ``echo``: send the handshake back (an OpenFresco server stays silent)

Output: one line per session event on ``out`` (accepted, faults, end), and
every message received in the command log (CSV ``session,seq,code,value``,
value = [1] of the message, the command r for setTrialResponse), flushed as
it goes, so a test can read the commands of a safe state.
"""
from __future__ import annotations

import os
import socket
import sys
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TextIO

import numpy as np

from .config import ConfigError, RunConfig
from .noise import new_state
from .rigs import is_simulated, make_rig, serving
from .rigs.compiled import parts as compiled_parts
from .rigs.openfresco import (
    CODE_NAMES,
    CTRL_SIZES,
    DTYPE,
    HANDSHAKE,
    TERMINATE,
    parse_handshake,
)

MAX_DATA_SIZE = 65536
LOG_ROWS = 4096  # command-log rows the compiled loop buffers before Python writes them
BUSY_WAIT = 2.0  # s: how long a new client waits for the session before it to end


@dataclass
class Faults:
    """Faults to inject; counts are commands received in a session."""

    latency: float = 0.0                  # s added before every reply
    jitter: float = 0.0                   # s: up to this much more, uniform
    drop_after: int | None = None
    stall_after: int | None = None
    nan_after: int | None = None
    out_of_range_after: int | None = None
    out_of_range_value: float = 10.0      # m
    bad_handshake: str | None = None      # "close" or "echo"
    seed: int = 0
    actuator: int | None = None           # the maRTHS plant: NaN / out of range on this one (None: both)

    def __post_init__(self):
        if self.latency < 0 or self.jitter < 0:
            raise ConfigError("--latency-ms and --jitter-ms must be >= 0")
        for name in ("drop_after", "stall_after", "nan_after", "out_of_range_after"):
            v = getattr(self, name)
            if v is not None and v < 0:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 0 commands")
        if self.bad_handshake not in (None, "close", "echo"):
            raise ConfigError(f"--bad-handshake {self.bad_handshake!r}: allowed close, echo")
        if self.actuator not in (None, 1, 2):
            raise ConfigError(f"--fault-actuator {self.actuator}: the maRTHS plant has actuators 1 and 2")

    def describe(self) -> str:
        parts = []
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("seed", "out_of_range_value", "actuator") or v in (None, 0, 0.0):
                continue
            if f.name in ("latency", "jitter"):
                parts.append(f"{f.name} {v * 1e3:g} ms")
            elif f.name == "out_of_range_after":
                parts.append(f"y = {self.out_of_range_value:g} m after {v} commands")
            elif f.name == "bad_handshake":
                parts.append(f"bad handshake ({v})")
            else:
                parts.append(f"{f.name.replace('_', ' ')} {v} commands")
        return ", ".join(parts) or "none"


class _Closed(Exception):
    """The client closed the connection."""


def _recv_exact(conn: socket.socket, view: memoryview) -> None:
    got = 0
    while got < len(view):
        n = conn.recv_into(view[got:], len(view) - got)
        if n == 0:
            raise _Closed(got)
        got += n


def warm_kernel() -> None:
    """Load the compiled serving loop before listening, so the first client's
    handshake is not answered late by a kernel still loading (or compiling)."""
    a, b = socket.socketpair()
    try:
        b.setblocking(False)
        bye = np.zeros(2, dtype=DTYPE)
        bye[0] = TERMINATE
        a.sendall(bye.tobytes())
        rig = make_rig(RunConfig().rig, 1e-3)
        serving.serve(b.fileno(), np.zeros(2, dtype=DTYPE), np.zeros(2, dtype=DTYPE), compiled_parts(rig),
                      serving.new_faults(0.0, 0.0, None, None, None, None, 0.0),
                      serving.new_session(0, 1, 1.0, False), new_state(0), np.zeros((LOG_ROWS, 3)))
    finally:
        a.close()
        b.close()


class Emulator:
    """The OpenFresco generic TCP server side around one simulated rig.

    Parameters
    ----------
    config : RunConfig
        ``rig`` (a simulated kind) and ``dt`` of the rig to serve.
    host, port : str, int
        Where to listen; port 0 picks a free one (``address`` tells which).
    faults : Faults
        Faults to inject.
    command_log : str or Path, optional
        CSV of every message received (module docstring).
    out : text stream
        Where the session lines go.
    idle_timeout : float
        A session whose client sends nothing for this long is closed, s.
    poll : bool
        Wait for each message by polling the socket in a loop (a core busy
        all session long; for benchmarks on a machine with a core to spare)
        rather than asleep in poll(2).
    marths : engine.marths.serving.Spec, optional
        Serve the maRTHS plant (two actuators, ``engine.marths.serving``)
        instead of ``config``'s rig, with the same faults.
    """

    def __init__(self, config: RunConfig, host: str = "127.0.0.1", port: int = 8090,
                 faults: Faults | None = None, command_log: str | Path | None = None,
                 out: TextIO | None = None, idle_timeout: float = 60.0, poll: bool = False,
                 marths=None):
        self.marths = marths
        if marths is None:
            if faults is not None and faults.actuator is not None:
                raise ConfigError("--fault-actuator chooses an actuator of the maRTHS plant: it needs --marths")
            if not is_simulated(config.rig):
                raise ConfigError("the emulator serves a simulated rig: set --rig first-order, servo-hydraulic "
                                  "or benchmark (rig.kind = openfresco-tcp is the client's side)")
            make_rig(config.rig, config.dt).close()  # refuse a bad rig before listening
        self.config = config
        self.faults = faults or Faults()
        self.out = out or sys.stdout
        self.idle_timeout = idle_timeout
        self.poll = poll
        f = self.faults
        self._faults = serving.new_faults(f.latency, f.jitter, f.drop_after, f.stall_after, f.nan_after,
                                          f.out_of_range_after, f.out_of_range_value)
        if marths is None:
            warm_kernel()   # the one-actuator serving loop; the maRTHS plant is served from Python
        self._log = open(command_log, "a", encoding="utf-8") if command_log else None
        self._log_lock = threading.Lock()
        self._out_lock = threading.Lock()
        self._busy = threading.Lock()
        self._rng = new_state(self.faults.seed)  # the jitter's
        self._marths_rng = np.random.default_rng(self.faults.seed)   # the maRTHS sessions' jitter
        self._stopping = threading.Event()
        self.sessions = 0
        try:
            self._server = socket.create_server((host, port), backlog=4)
        except OSError as exc:
            raise OSError(f"cannot listen on {host}:{port}: {exc.strerror or exc}; pick another --port "
                          "(0: a free one)") from None
        self._server.settimeout(0.2)
        self.address = self._server.getsockname()[:2]

    # --- output --------------------------------------------------------------
    def say(self, text: str) -> None:
        with self._out_lock:
            print(text, file=self.out, flush=True)

    def _log_message(self, session: int, seq: int, code: float, value: float) -> None:
        if self._log is None:
            return
        with self._log_lock:
            self._log.write(f"{session},{seq},{code:g},{value!r}\n")
            self._log.flush()

    # --- serving -------------------------------------------------------------
    def serve_forever(self, max_sessions: int | None = None) -> None:
        """Accept sessions until ``shutdown`` (or ``max_sessions`` have ended)."""
        host, port = self.address
        served = self.marths.describe() if self.marths else make_rig(self.config.rig, self.config.dt).description
        self.say(f"eadc rig-emulator: listening on {host}:{port} -- {served}; "
                 f"faults: {self.faults.describe()}")
        threads = []
        try:
            while not self._stopping.is_set():
                if max_sessions is not None and self.sessions >= max_sessions and not self._busy.locked():
                    break
                try:
                    conn, addr = self._server.accept()
                except TimeoutError:
                    continue
                except OSError:
                    break
                # a client that just ended its session may reconnect before that
                # session's thread is done: give it a moment
                if not self._busy.acquire(timeout=BUSY_WAIT):
                    self.say(f"refused {addr[0]}:{addr[1]}: busy with another session (one client at a time)")
                    conn.close()
                    continue
                self.sessions += 1
                t = threading.Thread(target=self._session, args=(conn, addr, self.sessions),
                                     name=f"session-{self.sessions}", daemon=True)
                threads.append(t)
                t.start()
        finally:
            for t in threads:
                t.join(1.0)
            self.close()

    def shutdown(self) -> None:
        self._stopping.set()

    def close(self) -> None:
        self._stopping.set()
        try:
            self._server.close()
        except OSError:
            pass
        if self._log is not None:
            with self._log_lock:
                self._log.close()
                self._log = None

    def _session(self, conn: socket.socket, addr, number: int) -> None:
        who = f"session {number} from {addr[0]}:{addr[1]}"
        try:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(self.idle_timeout)
            self._serve(conn, who, number)
        except TimeoutError:
            self.say(f"{who}: nothing received for {self.idle_timeout:g} s: closing")
        except OSError as exc:
            self.say(f"{who}: connection lost: {exc.strerror or exc}")
        finally:
            conn.close()
            self._busy.release()

    def _serve(self, conn: socket.socket, who: str, number: int) -> None:
        f = self.faults
        head = bytearray(HANDSHAKE.size)
        try:
            _recv_exact(conn, memoryview(head))
        except _Closed as exc:
            self.say(f"{who}: closed after {exc.args[0]} bytes, before the handshake (11 int32)")
            return
        ctrl, daq, data_size = parse_handshake(bytes(head))
        shown = list(ctrl + daq) + [data_size]
        if f.bad_handshake == "close":
            self.say(f"{who}: fault: closing the connection after the handshake {shown}")
            return
        if f.bad_handshake == "echo":
            self.say(f"{who}: fault: sending the handshake back")
            conn.sendall(bytes(head))
        if self.marths is not None:
            self._serve_marths(conn, who, number, ctrl, daq, data_size)
            return
        if (ctrl != CTRL_SIZES or daq[1] or daq[2] or daq[4] or daq[0] not in (0, 1) or daq[3] not in (0, 1)
                or not 2 <= data_size <= MAX_DATA_SIZE):
            self.say(f"{who}: wrong handshake {shown}: expected [1,0,0,0,0, 1,0,0,1,0, data_size] "
                     f"(one actuator in displacement control; DAQ disp and/or force; data_size 2..{MAX_DATA_SIZE})"
                     ": closing")
            return
        rig = make_rig(self.config.rig, self.config.dt)
        self.say(f"{who}: accepted, sizes {shown}; serving {self.config.rig.kind}, dt = {self.config.dt:g} s")
        msg = np.zeros(data_size, dtype=DTYPE)
        reply = np.zeros(data_size, dtype=DTYPE)
        st = serving.new_session(0 if daq[0] else None, daq[0] if daq[3] else None, self.idle_timeout,
                                 self.poll)
        log = np.zeros((LOG_ROWS, 3))
        conn.setblocking(False)  # the compiled loop waits on the socket itself
        fd, parts = conn.fileno(), compiled_parts(rig)
        while True:
            why = serving.serve(fd, msg, reply, parts, self._faults, st, self._rng, log)
            self._write_log(number, log, st)
            commands, value = int(st[serving.COMMANDS]), st[serving.VALUE]
            if why == serving.SERVE_TICK:
                if self._stopping.is_set():
                    self.say(f"{who}: the emulator is shutting down: closing")
                    return
            elif why == serving.SERVE_DELAY:
                time.sleep(max(0.0, st[serving.SEND_AT] - time.monotonic() - 0.001))  # the kernel spins the rest
            elif why == serving.SERVE_NONFINITE:
                self.say(f"{who}: non-finite command {value} ignored: holding r = {st[serving.R]:g} m")
            elif why == serving.SERVE_STALL:
                self.say(f"{who}: fault: stalling after {commands} commands (no more replies)")
            elif why == serving.SERVE_UNKNOWN:
                self.say(f"{who}: unknown message code {value:g} ignored")
            elif why == serving.SERVE_CLOSED:
                got = int(st[serving.GOT])
                self.say(f"{who}: the client closed the connection after {commands} commands"
                         + (f" (in a message, {got} bytes)" if got else ""))
                return
            elif why == serving.SERVE_DROP:
                self.say(f"{who}: fault: dropping the connection after {commands} commands")
                return
            elif why == serving.SERVE_TERMINATE:
                self.say(f"{who}: {CODE_NAMES[int(value)]} ({int(value)}) after {commands} commands; "
                         f"last command r = {st[serving.R]:.6g} m")
                return
            elif why == serving.SERVE_IDLE:
                raise TimeoutError
            elif why == serving.SERVE_LOST:
                raise OSError(int(st[serving.ERRNO]), os.strerror(int(st[serving.ERRNO])))

    def _serve_marths(self, conn: socket.socket, who: str, number: int, ctrl, daq, data_size: int) -> None:
        # scipy's plant, imported only for --marths
        from .marths import serving as marths_serving

        shown = list(ctrl + daq) + [data_size]
        if not marths_serving.accepts(ctrl, daq, data_size) or data_size > MAX_DATA_SIZE:
            self.say(f"{who}: wrong handshake {shown}: expected {marths_serving.expected(MAX_DATA_SIZE)}: closing")
            return
        self.say(f"{who}: accepted, sizes {shown}; serving {self.marths.describe()}")

        def log(seq: int, code: float, values: np.ndarray) -> None:
            if self._log is None:
                return
            with self._log_lock:
                self._log.write(f"{number},{seq},{code:g}," + ",".join(repr(float(v)) for v in values) + "\n")
                self._log.flush()

        marths_serving.serve(conn, self.marths, data_size, lambda text: self.say(f"{who}: {text}"), log,
                             self._stopping.is_set, self.idle_timeout, self.faults, self._marths_rng)

    def _write_log(self, session: int, log: np.ndarray, st: np.ndarray) -> None:
        """Append the rows the kernel logged since the last call to the command log."""
        n = int(st[serving.LOGGED])
        st[serving.LOGGED] = 0
        if self._log is None or n == 0:
            return
        text = "".join(f"{session},{int(seq)},{code:g},{value!r}\n" for seq, code, value in log[:n].tolist())
        with self._log_lock:
            self._log.write(text)
            self._log.flush()

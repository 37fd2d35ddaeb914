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

import math
import socket
import sys
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TextIO

import numpy as np

from .config import ConfigError, RunConfig
from .rigs import make_rig
from .rigs.openfresco import (
    CODE_NAMES,
    CTRL_SIZES,
    DTYPE,
    GET_DAQ_RESPONSE,
    HANDSHAKE,
    SET_TRIAL_RESPONSE,
    SHUTDOWN,
    TERMINATE,
    parse_handshake,
)

MAX_DATA_SIZE = 65536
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

    def __post_init__(self):
        if self.latency < 0 or self.jitter < 0:
            raise ConfigError("--latency-ms and --jitter-ms must be >= 0")
        for name in ("drop_after", "stall_after", "nan_after", "out_of_range_after"):
            v = getattr(self, name)
            if v is not None and v < 0:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 0 commands")
        if self.bad_handshake not in (None, "close", "echo"):
            raise ConfigError(f"--bad-handshake {self.bad_handshake!r}: allowed close, echo")

    def describe(self) -> str:
        parts = []
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("seed", "out_of_range_value") or v in (None, 0, 0.0):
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


def _wait(seconds: float) -> None:
    """Sleep, then spin the last millisecond (a reply delay of a fraction of a ms)."""
    end = time.perf_counter() + seconds
    if seconds > 0.002:
        time.sleep(seconds - 0.001)
    while time.perf_counter() < end:
        pass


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
    """

    def __init__(self, config: RunConfig, host: str = "127.0.0.1", port: int = 8090,
                 faults: Faults | None = None, command_log: str | Path | None = None,
                 out: TextIO | None = None, idle_timeout: float = 60.0):
        if config.rig.kind == "openfresco-tcp":
            raise ConfigError("the emulator serves a simulated rig: set --rig first-order, servo-hydraulic "
                              "or benchmark (rig.kind = openfresco-tcp is the client's side)")
        make_rig(config.rig, config.dt).close()  # refuse a bad rig before listening
        self.config = config
        self.faults = faults or Faults()
        self.out = out or sys.stdout
        self.idle_timeout = idle_timeout
        self._log = open(command_log, "a", encoding="utf-8") if command_log else None
        self._log_lock = threading.Lock()
        self._out_lock = threading.Lock()
        self._busy = threading.Lock()
        self._rng = np.random.default_rng(self.faults.seed)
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
        rig = make_rig(self.config.rig, self.config.dt)
        self.say(f"eadc rig-emulator: listening on {host}:{port} -- {rig.description}; "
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
        if (ctrl != CTRL_SIZES or daq[1] or daq[2] or daq[4] or daq[0] not in (0, 1) or daq[3] not in (0, 1)
                or not 2 <= data_size <= MAX_DATA_SIZE):
            self.say(f"{who}: wrong handshake {shown}: expected [1,0,0,0,0, 1,0,0,1,0, data_size] "
                     f"(one actuator in displacement control; DAQ disp and/or force; data_size 2..{MAX_DATA_SIZE})"
                     ": closing")
            return
        rig = make_rig(self.config.rig, self.config.dt)
        self.say(f"{who}: accepted, sizes {shown}; serving {self.config.rig.kind}, dt = {self.config.dt:g} s")
        message = np.zeros(data_size, dtype=DTYPE)
        reply = np.zeros(data_size, dtype=DTYPE)
        m_bytes, r_bytes = memoryview(message).cast("B"), memoryview(reply).cast("B")
        commands, seq, stalled, r = 0, 0, False, 0.0
        y_slot = 0 if daq[0] else None
        f_slot = daq[0] if daq[3] else None
        while True:
            try:
                _recv_exact(conn, m_bytes)
            except _Closed as exc:
                self.say(f"{who}: the client closed the connection after {commands} commands"
                         + (f" (in a message, {exc.args[0]} bytes)" if exc.args[0] else ""))
                return
            seq += 1
            code = message[0]
            self._log_message(number, seq, code, float(message[1]))
            if code == SET_TRIAL_RESPONSE:
                value = float(message[1])
                if math.isfinite(value):
                    r = value
                else:
                    self.say(f"{who}: non-finite command {value} ignored: holding r = {r:g} m")
                rig.write(r)
                commands += 1
            elif code == GET_DAQ_RESPONSE:
                if f.drop_after is not None and commands >= f.drop_after:
                    self.say(f"{who}: fault: dropping the connection after {commands} commands")
                    return
                if f.stall_after is not None and commands >= f.stall_after:
                    if not stalled:
                        self.say(f"{who}: fault: stalling after {commands} commands (no more replies)")
                        stalled = True
                    continue
                y, F = rig.read()
                if f.nan_after is not None and commands >= f.nan_after:
                    y = math.nan
                if f.out_of_range_after is not None and commands >= f.out_of_range_after:
                    y = f.out_of_range_value
                if y_slot is not None:
                    reply[y_slot] = y
                if f_slot is not None:
                    reply[f_slot] = F
                delay = f.latency + (f.jitter * self._rng.random() if f.jitter else 0.0)
                if delay > 0:
                    _wait(delay)
                conn.sendall(r_bytes)
            elif code in (TERMINATE, SHUTDOWN):
                self.say(f"{who}: {CODE_NAMES[int(code)]} ({int(code)}) after {commands} commands; "
                         f"last command r = {r:.6g} m")
                return
            elif code not in CODE_NAMES:
                self.say(f"{who}: unknown message code {code:g} ignored")

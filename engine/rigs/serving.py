"""The controller side of OpenFresco's generic TCP protocol, compiled: the
serving loop of ``eadc rig-emulator`` (``engine.emulator``), so that a
benchmark of the network rig measures the client and not the emulator.

``serve(fd, msg, reply, rig, faults, st, rng, log)`` serves one session's
messages on a connected, non-blocking socket, without the GIL, until
something needs Python (a line to print, the command log to write, a long
reply delay to sleep through, the end of the session); it then returns one
of the ``SERVE_*`` codes with the details in ``st``, and Python calls it
again to go on.  Per message (``engine.rigs.openfresco`` has the codes)::

    setTrialResponse (3)   hold r = msg[1] for one dt: the rig advances to t_{k+1}
    getDaqResponse (6)     reply y, F measured now, in the order of the DAQ sizes
    terminate (99), shutdown (98)   end of the session
    1, 2, 4, 5             accepted, nothing to do

Faults (``faults`` array, counts in commands received; -1: off): a reply
delay of latency + jitter u (u uniform in [0, 1), seeded), dropping the
connection, stalling (no more replies), NaN or an out-of-range y.

``st`` layout (float64; the session's state between calls):

====  ================  ===============================================
 0    ``COMMANDS``      setTrialResponse messages received
 1    ``SEQ``           messages received
 2    ``R``             the command held, m
 3    ``STALLED``       1 once the stall fault began
 4    ``GOT``           bytes of a message received so far (a partial one)
 5    ``LAST_RX``       monotonic time bytes last arrived, s
 6    ``PENDING``       1: a reply is waiting for its delay to pass
 7    ``SEND_AT``       when that reply goes, monotonic s
 8    ``VALUE``         the value a return code is about (a command, a code)
 9    ``ERRNO``         errno of a lost connection
 10   ``Y_SLOT``        index of y in a reply (-1: not asked for)
 11   ``F_SLOT``        index of F in a reply (-1: not asked for)
 12   ``IDLE``          the session's idle timeout, s
 13   ``POLL_MODE``     1: poll the socket in a loop, 0: sleep in poll(2)
 14   ``LOGGED``        rows in ``log`` not yet written by Python
====  ================  ===============================================
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..clock import monotonic, wait_until
from ..netio import TIMED_OUT, recv_exact, send_all
from ..noise import uniform
from .compiled import rig_read, rig_write

COMMANDS, SEQ, R, STALLED, GOT, LAST_RX, PENDING, SEND_AT, VALUE, ERRNO = range(10)
Y_SLOT, F_SLOT, IDLE, POLL_MODE, LOGGED = range(10, 15)
N_STATE = 15

# faults
F_LATENCY, F_JITTER, F_DROP, F_STALL, F_NAN, F_OUT_OF_RANGE, F_OUT_OF_RANGE_VALUE = range(7)
N_FAULTS = 7

# why serve returned
SERVE_TICK = 0          # nothing arrived for TICK s: Python may stop the session, else call again
SERVE_CLOSED = 1        # the client closed the connection (GOT: bytes of a partial message)
SERVE_TERMINATE = 2     # terminate or shutdown received (VALUE: the code)
SERVE_DROP = 3          # fault: drop the connection now
SERVE_STALL = 4         # fault: the stall begins (no more replies)
SERVE_NONFINITE = 5     # a non-finite command was ignored (VALUE: it)
SERVE_UNKNOWN = 6       # an unknown message code was ignored (VALUE: it)
SERVE_LOG_FULL = 7      # the command log buffer is full: write it, call again
SERVE_DELAY = 8         # a reply waits until SEND_AT: sleep, call again
SERVE_IDLE = 9          # nothing received for IDLE s
SERVE_LOST = 10         # the connection failed (ERRNO)

TICK = 0.25             # s: how often an idle session returns to Python
SPIN_DELAY = 0.002      # s: shorter reply delays are spun here; longer ones slept in Python
SEND_TIMEOUT = 5.0      # s: a reply the client does not take within this is a lost connection

SET_TRIAL_RESPONSE, GET_DAQ_RESPONSE, SHUTDOWN, TERMINATE = 3.0, 6.0, 98.0, 99.0


def new_faults(latency: float, jitter: float, drop_after, stall_after, nan_after, out_of_range_after,
               out_of_range_value: float) -> np.ndarray:
    """The ``faults`` array (module docstring); None counts are off (-1)."""
    f = np.empty(N_FAULTS)
    f[F_LATENCY], f[F_JITTER], f[F_OUT_OF_RANGE_VALUE] = latency, jitter, out_of_range_value
    for slot, v in ((F_DROP, drop_after), (F_STALL, stall_after), (F_NAN, nan_after),
                    (F_OUT_OF_RANGE, out_of_range_after)):
        f[slot] = -1.0 if v is None else float(v)
    return f


def new_session(y_slot: int | None, f_slot: int | None, idle_timeout: float, poll: bool) -> np.ndarray:
    """The ``st`` array of a session that just shook hands."""
    st = np.zeros(N_STATE)
    st[Y_SLOT] = -1 if y_slot is None else y_slot
    st[F_SLOT] = -1 if f_slot is None else f_slot
    st[IDLE] = idle_timeout
    st[POLL_MODE] = 1.0 if poll else 0.0
    st[LAST_RX] = np.nan  # set at the first call
    return st


@njit(cache=True, nogil=True)
def _after(faults, slot, commands):
    return faults[slot] >= 0.0 and commands >= faults[slot]


@njit(cache=True, nogil=True)
def _send_reply(fd, reply, st):
    n = reply.shape[0]
    sent = send_all(fd, reply.ctypes.data, 8 * n, monotonic() + SEND_TIMEOUT, int(st[POLL_MODE]))
    if sent == 8 * n:
        return True
    st[ERRNO] = -sent if -TIMED_OUT // 2 < sent < 0 else 110.0  # ETIMEDOUT when the client takes nothing
    return False


@njit(cache=True, nogil=True)
def serve(fd, msg, reply, rig, faults, st, rng, log):
    """Serve messages until Python is needed; returns a ``SERVE_*`` code.

    ``msg``/``reply``: float64 arrays of data_size; ``rig``: the
    ``RigParts`` of a simulated rig; ``rng``: uint64 state of the jitter;
    ``log``: (m, 3) rows (seq, code, msg[1]) of the command log, filled to
    ``st[LOGGED]``."""
    n = msg.shape[0]
    poll = int(st[POLL_MODE])
    if math.isnan(st[LAST_RX]):
        st[LAST_RX] = monotonic()
    while True:
        if st[PENDING] != 0.0:
            wait_until(st[SEND_AT])
            st[PENDING] = 0.0
            if not _send_reply(fd, reply, st):
                return SERVE_LOST
        if st[LOGGED] >= log.shape[0]:
            return SERVE_LOG_FULL
        # receive one message, resuming a partial one
        got = int(st[GOT])
        now = monotonic()
        idle_end = st[LAST_RX] + st[IDLE]
        res = recv_exact(fd, msg.ctypes.data + got, 8 * n - got, min(now + TICK, idle_end), poll)
        if res <= -(TIMED_OUT // 2):
            part = res + TIMED_OUT
            if part > 0:
                st[GOT] = got + part
                st[LAST_RX] = monotonic()
                continue
            return SERVE_IDLE if monotonic() >= idle_end else SERVE_TICK
        if res < 0:
            st[ERRNO] = -res
            return SERVE_LOST
        if res < 8 * n - got:
            st[GOT] = got + res
            return SERVE_CLOSED
        st[GOT] = 0.0
        st[LAST_RX] = monotonic()
        st[SEQ] += 1.0
        code = msg[0]
        i = int(st[LOGGED])
        log[i, 0] = st[SEQ]
        log[i, 1] = code
        log[i, 2] = msg[1]
        st[LOGGED] = i + 1
        commands = st[COMMANDS]
        if code == SET_TRIAL_RESPONSE:
            value = msg[1]
            finite = math.isfinite(value)
            if finite:
                st[R] = value
            rig_write(rig, st[R])
            st[COMMANDS] = commands + 1.0
            if not finite:
                st[VALUE] = value
                return SERVE_NONFINITE
        elif code == GET_DAQ_RESPONSE:
            if _after(faults, F_DROP, commands):
                return SERVE_DROP
            if _after(faults, F_STALL, commands):
                if st[STALLED] == 0.0:
                    st[STALLED] = 1.0
                    return SERVE_STALL
                continue
            ok, y, F = rig_read(rig)
            if _after(faults, F_NAN, commands):
                y = np.nan
            if _after(faults, F_OUT_OF_RANGE, commands):
                y = faults[F_OUT_OF_RANGE_VALUE]
            if st[Y_SLOT] >= 0:
                reply[int(st[Y_SLOT])] = y
            if st[F_SLOT] >= 0:
                reply[int(st[F_SLOT])] = F
            delay = faults[F_LATENCY]
            if faults[F_JITTER] > 0.0:
                delay += faults[F_JITTER] * uniform(rng)
            if delay > 0.0:
                st[PENDING] = 1.0
                st[SEND_AT] = monotonic() + delay
                if delay > SPIN_DELAY:
                    return SERVE_DELAY
                continue
            if not _send_reply(fd, reply, st):
                return SERVE_LOST
        elif code == TERMINATE or code == SHUTDOWN:
            st[VALUE] = code
            return SERVE_TERMINATE
        elif not (code == 1.0 or code == 2.0 or code == 4.0 or code == 5.0):
            st[VALUE] = code
            return SERVE_UNKNOWN

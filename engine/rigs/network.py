"""The network rig's per-step exchange, compiled: OpenFresco's generic TCP
protocol as the client (``ECGenericTCP``) from inside the run loop, holding
no GIL (``engine.netio``).

Per control step k (``engine.rigs.openfresco`` has the protocol)::

    net_read(state)      getDaqResponse (6), then its reply: y_k, F_k
    net_write(state, r)  setTrialResponse (3) with r_k in [1]; no reply

Python connects, does the handshake and the first reading, and closes
(``OpenFrescoRig``); this module only sees the connected socket's
descriptor.  Every exchange has a deadline of ``rig.step_timeout``; a
failure is recorded in the state (what, where, bytes, errno) and reported as
``ok = False``, from which ``OpenFrescoRig.link_error`` builds the message.

``state`` layout (float64): a header, then the outgoing message and the
incoming one, ``data_size`` float64 each, so the kernels pass the messages
to libc by address and nothing is allocated per step.

====  ==============  ===================================================
 0    ``FD``          the socket's file descriptor
 1    ``DATA_SIZE``   float64 values per message
 2    ``TIMEOUT``     rig.step_timeout, s
 3    ``POLL``        1: poll for the reply in a loop, 0: sleep in poll(2)
 4    ``STEPS``       readings completed (the connect's own excluded)
 5    ``RTT``         round trip of the last reading, s
 6    ``FAIL``        0, or FAIL_TIMEOUT / FAIL_LOST / FAIL_CLOSED
 7    ``FAIL_OP``     OP_REQUEST, OP_REPLY or OP_COMMAND
 8    ``FAIL_GOT``    bytes of the reply received before the failure
 9    ``FAIL_ERRNO``  errno of a lost connection
====  ==============  ===================================================
"""
from __future__ import annotations

import socket

import numpy as np
from numba import njit

from ..clock import monotonic
from ..netio import TIMED_OUT, recv_exact, send_all

NETWORK = 100   # the rig kind code of the compiled loop (engine.rigs.compiled)

FD, DATA_SIZE, TIMEOUT, POLL, STEPS, RTT, FAIL, FAIL_OP, FAIL_GOT, FAIL_ERRNO = range(10)
HEADER = 10

FAIL_TIMEOUT, FAIL_LOST, FAIL_CLOSED = 1, 2, 3
OP_REQUEST, OP_REPLY, OP_COMMAND = 1, 2, 3

GET_DAQ_RESPONSE, SET_TRIAL_RESPONSE = 6.0, 3.0


def new_state(fd: int, data_size: int, step_timeout: float, poll: bool) -> np.ndarray:
    """The state array of a connected socket (module docstring)."""
    state = np.zeros(HEADER + 2 * data_size)
    state[FD] = fd
    state[DATA_SIZE] = data_size
    state[TIMEOUT] = step_timeout
    state[POLL] = 1.0 if poll else 0.0
    return state


@njit(cache=True, nogil=True)
def _fail(state, what, op, got, err):
    state[FAIL] = what
    state[FAIL_OP] = op
    state[FAIL_GOT] = got
    state[FAIL_ERRNO] = err
    return False


@njit(cache=True, nogil=True)
def _send(state, deadline, op):
    """Send the outgoing message; False (the failure recorded) if it cannot go."""
    n = int(state[DATA_SIZE])
    address = state.ctypes.data + 8 * HEADER
    sent = send_all(int(state[FD]), address, 8 * n, deadline, int(state[POLL]))
    if sent == 8 * n:
        return True
    if sent <= -(TIMED_OUT // 2):
        return _fail(state, FAIL_TIMEOUT, op, 0, 0)
    return _fail(state, FAIL_LOST, op, 0, -sent if sent < 0 else 0)


@njit(cache=True, nogil=True)
def net_read(state):
    """getDaqResponse and its reply: (ok, y in m, F in N), the round trip in
    ``state[RTT]``.  ``ok`` False: the rig cannot be reached (see FAIL)."""
    n = int(state[DATA_SIZE])
    t0 = monotonic()
    deadline = t0 + state[TIMEOUT]
    state[HEADER] = GET_DAQ_RESPONSE
    if not _send(state, deadline, OP_REQUEST):
        return False, np.nan, np.nan
    address = state.ctypes.data + 8 * (HEADER + n)
    got = recv_exact(int(state[FD]), address, 8 * n, deadline, int(state[POLL]))
    if got != 8 * n:
        if got <= -(TIMED_OUT // 2):
            _fail(state, FAIL_TIMEOUT, OP_REPLY, got + TIMED_OUT, 0)
        elif got < 0:
            _fail(state, FAIL_LOST, OP_REPLY, 0, -got)
        else:
            _fail(state, FAIL_CLOSED, OP_REPLY, got, 0)
        return False, np.nan, np.nan
    state[RTT] = monotonic() - t0
    state[STEPS] += 1.0
    return True, state[HEADER + n], state[HEADER + n + 1]


@njit(cache=True, nogil=True)
def net_write(state, r):
    """setTrialResponse with the command r (m); False if it cannot be sent."""
    state[HEADER] = SET_TRIAL_RESPONSE
    state[HEADER + 1] = r
    return _send(state, monotonic() + state[TIMEOUT], OP_COMMAND)


def warm() -> None:
    """Load ``net_read`` and ``net_write`` (on a fresh machine: compile
    them) on a local socket pair, before a controller is connected: its
    session would otherwise wait on them from the handshake on."""
    a, b = socket.socketpair()
    try:
        state = new_state(b.fileno(), 2, 1.0, False)
        a.sendall(np.zeros(2).tobytes())   # the reply net_read takes
        net_read(state)
        net_write(state, 0.0)
    finally:
        a.close()
        b.close()

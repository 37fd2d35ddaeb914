"""The monotonic clock, callable from compiled kernels.

Realtime pacing busy-waits inside the compiled loop, so that it holds no GIL
and never waits on Python.  ``monotonic()`` calls libc's clock_gettime
(CLOCK_MONOTONIC, the clock of Python's ``time.monotonic``) by symbol name,
which keeps the kernels cacheable.
"""
import time

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

_CLOCK_MONOTONIC = 1


@intrinsic
def _clock_gettime_ns(typingctx):
    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        timespec = ir.LiteralStructType([i64, i64])
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), timespec.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(fn, [ir.Constant(ir.IntType(32), _CLOCK_MONOTONIC), ts])
        sec = builder.load(cgutils.gep_inbounds(builder, ts, 0, 0))
        nsec = builder.load(cgutils.gep_inbounds(builder, ts, 0, 1))
        return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

    return types.int64(), codegen


@njit(cache=True, nogil=True)
def monotonic():
    """Seconds on CLOCK_MONOTONIC (the same clock as ``time.monotonic()``)."""
    return _clock_gettime_ns() * 1e-9


@njit(cache=True, nogil=True)
def wait_until(deadline):
    """Busy-wait until ``deadline`` (monotonic seconds); returns the time it woke."""
    t = monotonic()
    while t < deadline:
        t = monotonic()
    return t


@njit(cache=True, nogil=True)
def bare_pacing(n, dt, t_origin, lateness):
    """The reference for realtime figures: pace n steps at dt doing no work.
    lateness[k] = wake time - release time t_origin + k dt.  Returns overruns
    (steps that woke later than their release by more than dt)."""
    overruns = 0
    for k in range(n):
        release = t_origin + k * dt
        t = wait_until(release)
        lateness[k] = t - release
        if t - release > dt:
            overruns += 1
    return overruns


def now() -> float:
    return time.monotonic()

"""Socket I/O callable from compiled kernels: libc's send, recv and poll.

The network rig's exchange and the emulator's serving loop run inside
compiled code that holds no GIL (DESIGN.md, "Network I/O from compiled
code").  Like ``engine.clock``, these call libc by symbol name through an
intrinsic, never through a ctypes pointer, so the kernels that use them stay
cacheable by numba ("dynamic globals" cannot be cached).

Every call is non-blocking (MSG_DONTWAIT); the callers wait for readiness
either by polling in a loop (``poll_mode`` 1: lowest latency, holds a core)
or in the kernel with ``poll(2)`` (0: sleeps, pays the wake-up).  Sockets
must already be connected; Python owns their life (connect, handshake,
close).  Errors are negative errno values, so the caller can name them.
"""
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from .clock import monotonic

MSG_DONTWAIT = 0x40
MSG_NOSIGNAL = 0x4000   # a closed peer is an error code, not SIGPIPE
POLLIN, POLLOUT = 0x001, 0x004
EAGAIN, EINTR = 11, 4   # Linux (EWOULDBLOCK == EAGAIN)

_I32 = ir.IntType(32)
_I64 = ir.IntType(64)
_VOIDP = ir.IntType(8).as_pointer()


def _libc(builder, name, ret, args):
    return cgutils.get_or_insert_function(builder.module, ir.FunctionType(ret, args), name)


@intrinsic
def _errno(typingctx):
    def codegen(context, builder, signature, args):
        fn = _libc(builder, "__errno_location", _I32.as_pointer(), [])
        return builder.sext(builder.load(builder.call(fn, [])), _I64)

    return types.int64(), codegen


@intrinsic
def _send(typingctx, fd, address, length, flags):
    def codegen(context, builder, signature, args):
        fd_, address_, length_, flags_ = args
        fn = _libc(builder, "send", _I64, [_I32, _VOIDP, _I64, _I32])
        return builder.call(fn, [builder.trunc(fd_, _I32), builder.inttoptr(address_, _VOIDP), length_,
                                 builder.trunc(flags_, _I32)])

    return types.int64(types.int64, types.int64, types.int64, types.int64), codegen


@intrinsic
def _recv(typingctx, fd, address, length, flags):
    def codegen(context, builder, signature, args):
        fd_, address_, length_, flags_ = args
        fn = _libc(builder, "recv", _I64, [_I32, _VOIDP, _I64, _I32])
        return builder.call(fn, [builder.trunc(fd_, _I32), builder.inttoptr(address_, _VOIDP), length_,
                                 builder.trunc(flags_, _I32)])

    return types.int64(types.int64, types.int64, types.int64, types.int64), codegen


@intrinsic
def _poll1(typingctx, fd, events, timeout_ms):
    """poll(2) on one descriptor: revents (> 0), 0 on timeout, -1 on error."""
    def codegen(context, builder, signature, args):
        fd_, events_, timeout_ = args
        i16 = ir.IntType(16)
        pollfd = ir.LiteralStructType([_I32, i16, i16])
        slot = cgutils.alloca_once(builder, pollfd)
        builder.store(builder.trunc(fd_, _I32), cgutils.gep_inbounds(builder, slot, 0, 0))
        builder.store(builder.trunc(events_, i16), cgutils.gep_inbounds(builder, slot, 0, 1))
        builder.store(ir.Constant(i16, 0), cgutils.gep_inbounds(builder, slot, 0, 2))
        fn = _libc(builder, "poll", _I32, [pollfd.as_pointer(), _I64, _I32])
        n = builder.call(fn, [slot, ir.Constant(_I64, 1), builder.trunc(timeout_, _I32)])
        revents = builder.zext(builder.load(cgutils.gep_inbounds(builder, slot, 0, 2)), _I64)
        n64 = builder.sext(n, _I64)
        return builder.select(builder.icmp_signed(">", n64, ir.Constant(_I64, 0)), revents, n64)

    return types.int64(types.int64, types.int64, types.int64), codegen


@njit(cache=True, nogil=True)
def _wait_ready(fd, events, deadline):
    """Sleep in poll(2) until ``fd`` is ready for ``events`` or ``deadline``
    (monotonic s); returns False on timeout."""
    while True:
        remaining = deadline - monotonic()
        if remaining <= 0.0:
            return False
        # round up: a 0 ms poll near the deadline would spin through it
        n = _poll1(fd, events, int(remaining * 1e3) + 1)
        if n > 0:
            return True
        if n < 0 and _errno() != EINTR:
            return True  # let the next send/recv report the error itself


@njit(cache=True, nogil=True)
def _keep_waiting(fd, events, deadline, poll_mode):
    """After EAGAIN: False once the deadline has passed.  Polled (1): go
    round again at once; blocking (0): sleep in poll(2) until ready."""
    if poll_mode != 0:
        return monotonic() < deadline
    return _wait_ready(fd, events, deadline)


@njit(cache=True, nogil=True)
def send_all(fd, address, length, deadline, poll_mode):
    """Send ``length`` bytes from ``address``; returns the bytes sent (all of
    them), or -errno on an error, or the bytes sent so far - 2**40 when the
    deadline passed first (``sent_on_timeout`` decodes that)."""
    sent = 0
    while sent < length:
        n = _send(fd, address + sent, length - sent, MSG_DONTWAIT | MSG_NOSIGNAL)
        if n > 0:
            sent += n
            continue
        e = _errno() if n < 0 else EAGAIN
        if e == EINTR:
            continue
        if e != EAGAIN:
            return -e
        if not _keep_waiting(fd, POLLOUT, deadline, poll_mode):
            return sent - TIMED_OUT
    return sent


@njit(cache=True, nogil=True)
def recv_exact(fd, address, length, deadline, poll_mode):
    """Receive exactly ``length`` bytes into ``address``.  Returns ``length``;
    or the bytes received so far when the peer closed the connection first
    (< length, >= 0); or -errno; or the bytes so far - 2**40 on timeout."""
    got = 0
    while got < length:
        n = _recv(fd, address + got, length - got, MSG_DONTWAIT)
        if n > 0:
            got += n
            continue
        if n == 0:
            return got  # orderly close by the peer
        e = _errno()
        if e == EINTR:
            continue
        if e != EAGAIN:
            return -e
        if not _keep_waiting(fd, POLLIN, deadline, poll_mode):
            return got - TIMED_OUT
    return got


@njit(cache=True, nogil=True)
def readable(fd):
    """True when ``fd`` has data (or an end of file) to read right now."""
    return _poll1(fd, POLLIN, 0) > 0


TIMED_OUT = 1 << 40


def decode(result: int, length: int) -> tuple[str, int]:
    """What a ``send_all`` / ``recv_exact`` result means: (``"ok"`` |
    ``"closed"`` | ``"timeout"`` | ``"error"``, bytes done or errno)."""
    if result == length:
        return "ok", result
    if result <= -TIMED_OUT // 2:
        return "timeout", result + TIMED_OUT
    if result < 0:
        return "error", -result
    return "closed", result


@intrinsic
def _setsockopt_int(typingctx, fd, level, name, value):
    """setsockopt(2) with an int value: 0, or -1 on error."""
    def codegen(context, builder, signature, args):
        fd_, level_, name_, value_ = args
        slot = cgutils.alloca_once(builder, _I32)
        builder.store(builder.trunc(value_, _I32), slot)
        fn = _libc(builder, "setsockopt", _I32, [_I32, _I32, _I32, _VOIDP, _I32])
        n = builder.call(fn, [builder.trunc(fd_, _I32), builder.trunc(level_, _I32), builder.trunc(name_, _I32),
                              builder.bitcast(slot, _VOIDP), ir.Constant(_I32, 4)])
        return builder.sext(n, _I64)

    return types.int64(types.int64, types.int64, types.int64, types.int64), codegen


IPPROTO_TCP, TCP_QUICKACK = 6, 12   # Linux


@njit(cache=True, nogil=True)
def quickack(fd):
    """ACK what was received at once (Linux clears the flag again by itself):
    a peer that leaves Nagle on waits for that ACK before its next small
    message, against up to 40 ms of delayed ACK (OpenSees' genericClient)."""
    return _setsockopt_int(fd, IPPROTO_TCP, TCP_QUICKACK, 1)


@njit(cache=True, nogil=True)
def wait_readable(fd, deadline):
    """Sleep in poll(2) until ``fd`` has data or ``deadline`` (monotonic s)."""
    return _wait_ready(fd, POLLIN, deadline)

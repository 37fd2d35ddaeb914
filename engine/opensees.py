"""eadc-lab as the experimental site of an OpenSees model: the server side of
OpenSees' ``genericClient`` element (the job of OpenFresco's
SimAppElemServer), one client, over TCP.

OpenSees is the client.  It connects when the element command runs::

    element('genericClient', tag, '-node', i, j, '-dof', 1, '-dof', 1, '-server', port, host)

and sends one handshake of 11 int32, ``[n, n, n, 0, 1, 0, 0, 0, n, 0,
dataSize]``: n = the element's ``-dof`` entries over all its nodes (2 for a
spring from a fixed node to a mass), dataSize = max(``-dataSize``, 3n + 2,
n^2).  Every later message, both ways, is exactly dataSize float64 in
native byte order, the action code in slot 0.  A client frame is
``[action, u(n), v(n), a(n), t, 0...]``; the server answers only the get
actions (answering another one would desynchronise the stream):

======  ==================  ====================================
code    action              reply
======  ==================  ====================================
3       setTrialResponse    none
5       commitState         none
10      getForce            q(n), the element's nodal forces
12      getInitialStiff     n x n, column-major
13      getTangentStiff     n x n, column-major
14      getDamp             n x n
15      getMass             n x n
99      DIE                 none: the client is done
======  ==================  ====================================

OpenSees leaves Nagle on and sends setTrial and commit without waiting;
against Linux's delayed ACKs that costs about 40 ms a message, so the site
sets TCP_QUICKACK after every receive (and TCP_NODELAY on its own sends).
OpenSees has no timeouts of its own: the site puts one on every receive.

This module opens the port and checks the handshake; the frames are read
and answered in compiled code (``engine.opensees_run.serve_frames``), which
moves the rig to each target (docs/opensees.md).
"""
from __future__ import annotations

import select
import socket
import struct
import time


SET_TRIAL, COMMIT, GET_FORCE, GET_INITIAL_STIFF, GET_TANGENT_STIFF, GET_DAMP, GET_MASS, DIE = \
    3, 5, 10, 12, 13, 14, 15, 99
# actions that OpenSees may send and expects no answer to, beside setTrial and commit
SILENT_ACTIONS = (1, 2, 4, 6, 7, 8, 9, 11, 16, 17, 18, 19, 20, 98)
HANDSHAKE = struct.Struct("=11i")
MAX_DATA_SIZE = 1 << 16      # float64 slots a frame may have (512 KiB): a larger one is not an element's
_TCP_QUICKACK = getattr(socket, "TCP_QUICKACK", 12)
_POLL_S = 0.05               # how often a wait looks at the run's stop flag


class SiteError(RuntimeError):
    """The OpenSees client did something the experimental site cannot go on
    with (a refused handshake, silence, a closed connection, a malformed
    frame); the message says what, and what to do."""


def element_command(n: int, port: int, host: str) -> str:
    """The genericClient command an OpenSees script must use for this site."""
    dofs = " ".join(["'-dof', 1,"] * n)
    nodes = ", ".join(["i", "j"][:n]) if n <= 2 else f"{n} nodes"
    return (f"element('genericClient', tag, '-node', {nodes}, {dofs} '-server', {port}, '{host}')")


class ElementSite:
    """One genericClient's server: listens at construction (a port in use is
    a configuration error before anything moves), accepts one client, then
    reads its frames and answers them.

    Parameters
    ----------
    host, port : where to listen (port 0: any free port, see ``port``).
    n : the element's DOF entries the client must declare.
    timeout : s a connected client may stay silent before the run ends.
    """

    def __init__(self, host: str, port: int, n: int, timeout: float):
        self.n = n
        self.timeout = timeout
        self.host = host
        self._listener = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
        except OSError as exc:
            self._listener.close()
            from .config import ConfigError

            raise ConfigError(f"substructure.port = {port}: cannot listen on {host}:{port} for OpenSees "
                              f"({exc.strerror or exc}); choose a free port", key="substructure.port",
                              value=port) from None
        self._listener.listen(1)
        self.port = self._listener.getsockname()[1]
        self._conn: socket.socket | None = None
        self.data_size = 0

    # --- connection ---------------------------------------------------------
    def accept(self, stopped, timeout: float) -> bool:
        """Wait for the client and check its handshake.  Returns False when
        ``stopped()`` became true first; raises SiteError on a refused
        handshake or when nobody connected within ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            if stopped():
                return False
            if time.monotonic() > deadline:
                raise SiteError(f"no OpenSees client connected to {self.host}:{self.port} within {timeout:g} s "
                                "(substructure.connect_timeout); start the OpenSees script after the run")
            ready, _, _ = select.select([self._listener], [], [], _POLL_S)
            if ready:
                break
        conn, _ = self._listener.accept()
        self._listener.close()   # one client: the port is not offered to a second one
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._conn = conn
        raw = self._read(HANDSHAKE.size, stopped, "its handshake")
        if raw is None:
            return False
        self._check_handshake(HANDSHAKE.unpack(raw))
        return True

    def _check_handshake(self, iD: tuple) -> None:
        n = self.n
        need = max(3 * n + 2, n * n)
        expected = (n, n, n, 0, 1, 0, 0, 0, n, 0)
        if tuple(iD[:10]) != expected or not need <= iD[10] <= MAX_DATA_SIZE:
            what = (f"an element of {iD[0]} DOF entries" if iD[:10] != expected
                    else f"dataSize {iD[10]} (allowed {need}..{MAX_DATA_SIZE})")
            self.close()
            raise SiteError(f"OpenSees handshake {list(iD)} refused: it declares {what}; this run serves "
                            f"an element of n = {n} DOF entries (substructure.n): use "
                            f"{element_command(n, self.port, self.host)}")
        self.data_size = int(iD[10])

    def _read(self, size: int, stopped, what: str) -> bytes | None:
        buf = bytearray()
        deadline = time.monotonic() + self.timeout
        conn = self._conn
        while len(buf) < size:
            if stopped():
                return None
            left = deadline - time.monotonic()
            if left <= 0:
                raise SiteError(f"OpenSees was silent for {self.timeout:g} s while the site waited for {what} "
                                "(substructure.timeout): the analysis stalled or the script stopped")
            ready, _, _ = select.select([conn], [], [], min(_POLL_S, left))
            if not ready:
                continue
            try:
                chunk = conn.recv(size - len(buf))
            except OSError as exc:
                raise SiteError(f"the OpenSees connection failed ({exc.strerror or exc})") from None
            if not chunk:
                raise SiteError(f"OpenSees closed the connection while the site waited for {what} "
                                "(the script ended without wipe(), or it crashed)")
            # Nagle on the client's side against delayed ACKs on ours: ACK now
            conn.setsockopt(socket.IPPROTO_TCP, _TCP_QUICKACK, 1)
            buf += chunk
        return bytes(buf)

    def fileno(self) -> int:
        """The connected client's socket, for the compiled session."""
        return self._conn.fileno()

    def close(self) -> None:
        for s in (self._conn, self._listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._conn = None

"""Sharing the machine between pytest-xdist workers.

The suite runs on a few workers at once (``-n``), because most of its time
is spent waiting: on a server process to start, a browser to paint, a
socket to answer.  A test marked ``alone`` needs the machine to itself: it
runs a realtime loop whose steps must be on time (a late step is a watchdog
trip, a lateness count, a stretched run), or it measures wall time.  It
holds an exclusive lock; every other test holds a shared one, so an
``alone`` test never runs beside another test and the others run side by
side.

A turnstile keeps the exclusive test from waiting forever behind a stream
of shared ones: it takes the turnstile first and keeps it, and a shared
test passes through the turnstile before it takes its shared lock.  Both
are ``flock`` locks on files of this test run (xdist's ``testrunuid``), so
two test runs on one machine never wait on each other.  A worker whose
next test is ``alone`` too keeps the machine for it (``next_alone``).
Without xdist there is one process and nothing to share: no lock at all."""
from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
from pathlib import Path


def _lock_files(config) -> tuple[Path, Path] | None:
    workerinput = getattr(config, "workerinput", None)
    if workerinput is None:
        return None
    folder = Path(tempfile.gettempdir()) / f"eadc-tests-{workerinput['testrunuid']}"
    folder.mkdir(exist_ok=True)
    return folder / "turnstile", folder / "room"


def _take(path: Path, mode: int) -> int:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, mode)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _give(fd: int) -> None:
    fcntl.flock(fd, fcntl.LOCK_UN)
    os.close(fd)


_kept: tuple[int, int] | None = None
"""The machine kept by this worker between two ``alone`` tests in a row:
the turnstile's and the room's descriptors, both exclusive."""


def _release() -> None:
    global _kept
    if _kept is not None:
        turnstile, room = _kept
        _kept = None
        _give(room)
        _give(turnstile)


@contextlib.contextmanager
def machine_share(config, alone: bool, next_alone: bool = False):
    """The machine for one test: to itself (``alone``) or shared.

    ``next_alone``: this worker's next test is ``alone`` too, so the machine
    is kept for it rather than handed back.  Taking it again would first
    wait for every shared test that slipped in meanwhile to end, while the
    other cores idle behind the turnstile: one wait per ``alone`` test of a
    module instead of one per module."""
    global _kept
    files = _lock_files(config)
    if files is None:
        yield
        return
    turnstile, room = files
    if alone:
        if _kept is None:
            t = _take(turnstile, fcntl.LOCK_EX)
            try:
                _kept = (t, _take(room, fcntl.LOCK_EX))
            except BaseException:
                _give(t)
                raise
        try:
            yield
        finally:
            if not next_alone:
                _release()
        return
    _release()
    _give(_take(turnstile, fcntl.LOCK_EX))
    r = _take(room, fcntl.LOCK_SH)
    try:
        yield
    finally:
        _give(r)

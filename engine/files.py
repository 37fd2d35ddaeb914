"""Files a user names in a run configuration: read whole, but bounded.

A ground-motion record (``excitation.file``) or a config file (``--config``)
is one regular file of modest size.  Anything else a name can reach -- a
FIFO that never ends, ``/dev/zero``, a ``/proc`` file, a folder, a
multi-gigabyte file -- is refused before it is read into memory, and the
refusal is immediate: the file is opened without blocking, checked on its
open descriptor (not its name, so nothing can be swapped in between) and
read at most ``max_bytes + 1`` bytes.

A server names the folders a request may read from (``data_dirs``).  Then
a relative name is looked up inside them, an absolute one must resolve
(symlinks followed) to inside one of them, and every refusal says the same
sentence, so a client learns nothing about which server paths exist.
"""
from __future__ import annotations

import os
import stat
from collections.abc import Sequence

MAX_FILE_BYTES = 16 << 20
"""Largest file a user may name, bytes (16 MiB: a PEER .AT2 record is tens
of kB, a 2-column text record of 10 min at 200 Hz about 4 MB)."""

_READ_SIZE = 1 << 20
_OPEN_FLAGS = os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC  # a FIFO must not block open


USER_FILE_KEYS = ("excitation.file", "compensator.calibration")
"""The run config's keys that name a file the run reads: under a server,
inside its data folders only (a campaign's samples are checked ahead)."""


class FileRefused(ValueError):
    """A named file may not or cannot be read; ``reason`` says why and how
    to fix it (the caller adds which file it is)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def read_user_file(name: str | os.PathLike, *, key: str, data_dirs: Sequence[str | os.PathLike] | None = None,
                   max_bytes: int = MAX_FILE_BYTES) -> tuple[bytes, str]:
    """The bytes of the regular file ``name``, and its path.

    Parameters
    ----------
    name : str or os.PathLike
        The file as the user wrote it.
    key : str
        Where the name came from (``excitation.file``, ``--config``), for the
        messages.
    data_dirs : sequence of path-like, optional
        The only folders the file may be in (a server's ``--data-dir``); a
        relative ``name`` is looked up in them in order.  None: any regular
        file this process can read (the CLI), ``~`` expanded.
    max_bytes : int
        Largest size allowed.

    Returns
    -------
    data : bytes
        The whole file.
    path : str
        The absolute path read (symlinks resolved under ``data_dirs``).

    Raises
    ------
    FileRefused
        Not a regular file, larger than ``max_bytes``, missing, unreadable,
        or (with ``data_dirs``) not inside the data folders.
    """
    if data_dirs is None:
        try:
            path = os.path.abspath(os.path.expanduser(os.fspath(name)))
        except (TypeError, ValueError) as exc:
            raise FileRefused(f"not a usable file name ({exc}): check {key}") from None
        return _read(path, key, max_bytes, hidden=None), path
    rule = _rule(key, data_dirs, max_bytes)
    path = _inside(name, data_dirs)
    if path is None:
        raise FileRefused(rule)
    return _read(path, key, max_bytes, hidden=rule), path


def confine(name: str | os.PathLike, *, key: str, data_dirs: Sequence[str | os.PathLike],
            max_bytes: int = MAX_FILE_BYTES) -> str:
    """The resolved path of ``name`` inside ``data_dirs``, or ``FileRefused``
    with the one sentence ``read_user_file`` gives for any name outside
    them (existing or not); nothing is opened.  For a check ahead of the
    read (a campaign's samples, before they run)."""
    path = _inside(name, data_dirs)
    if path is None:
        raise FileRefused(_rule(key, data_dirs, max_bytes))
    return path


def _rule(key: str, data_dirs, max_bytes: int) -> str:
    return (f"{key} must name a regular file of at most {max_bytes / 2**20:g} MiB inside the server's "
            f"data folders ({', '.join(os.fspath(d) for d in data_dirs) or 'none configured'}): put the file "
            "there and give its name relative to the folder (the operator adds folders with "
            "eadc serve --data-dir DIR)")


def _inside(name, data_dirs) -> str | None:
    """The resolved path of ``name`` if it exists inside one of
    ``data_dirs``, else None."""
    try:
        text = os.fspath(name)
        roots = [os.path.realpath(d) for d in data_dirs]
        candidates = [text] if os.path.isabs(text) else [os.path.join(root, text) for root in roots]
        for candidate in candidates:
            real = os.path.realpath(candidate)
            if not os.path.lexists(real):
                continue  # a relative name is looked up in the next folder
            if any(os.path.commonpath([real, root]) == root for root in roots):
                return real
            return None
    except (TypeError, ValueError):  # an embedded NUL, a mix of bytes and str
        return None
    return None


def _read(path: str, key: str, max_bytes: int, hidden: str | None) -> bytes:
    """Open, check the open descriptor, read at most ``max_bytes + 1``.
    ``hidden``: the one sentence every refusal that could tell whether a
    path exists is replaced by."""
    try:
        # under data_dirs the path is resolved already: a symlink now is a swap
        fd = os.open(path, _OPEN_FLAGS | (os.O_NOFOLLOW if hidden else 0))
    except FileNotFoundError:
        raise FileRefused(hidden or f"file not found (looked at {path}): check {key}") from None
    except PermissionError:
        raise FileRefused(hidden or f"cannot be read (permission denied): check {key} and the "
                          "file's permissions") from None
    except (OSError, ValueError) as exc:
        raise FileRefused(hidden or f"cannot be opened ({getattr(exc, 'strerror', None) or exc}): "
                          f"check {key}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefused(hidden or f"is {_kind(st.st_mode)}, not a regular file: {key} must name a "
                              "file holding the data")
        if st.st_size > max_bytes:
            raise FileRefused(_too_large(st.st_size, max_bytes))
        parts, total = [], 0
        while total <= max_bytes:
            part = os.read(fd, min(_READ_SIZE, max_bytes + 1 - total))
            if not part:
                break
            parts.append(part)
            total += len(part)
    except OSError as exc:
        raise FileRefused(hidden or f"cannot be read ({exc.strerror or exc}): check {key}") from None
    finally:
        os.close(fd)
    if total > max_bytes:
        raise FileRefused(_too_large(total, max_bytes))
    if total != st.st_size:
        # /proc and /sys files say a size their content does not have; so
        # does a file being written while it is read
        raise FileRefused(hidden or f"its size ({st.st_size} bytes) is not what reading it gives ({total} "
                          f"bytes): it is a system file (/proc, /sys) or it is being written; {key} must "
                          "name a finished file")
    return b"".join(parts)


def _too_large(size: int, max_bytes: int) -> str:
    return (f"is {size / 2**20:.1f} MiB, larger than the {max_bytes / 2**20:g} MiB a file may have: "
            "name the record itself, or cut it to the part the run needs")


def _kind(mode: int) -> str:
    for test, text in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe (FIFO)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return text
    return "an unusual file"

"""TOML files a user names: a run config (``eadc run --config``), a campaign
spec (``eadc campaign SPEC.toml``), a spec's base config (its ``config`` key,
from the command line or, inside the data folders, from the API).

One reader, one set of limits, one wording for every refusal: the file is
read as ``engine.files.read_user_file`` reads any file a user names (a
regular file of at most ``MAX_FILE_BYTES``, never a FIFO or a device, and
under a server's ``data_dirs`` only from inside them), then decoded as
UTF-8 and parsed by ``tomllib``, its tables and arrays nested at most
``MAX_DEPTH`` levels.  Every refusal names the file as the user wrote it,
and a parse error its line and column.
"""
from __future__ import annotations

import os
from collections.abc import Sequence

from .config import ConfigError
from .files import MAX_FILE_BYTES, FileRefused, read_user_file

MAX_DEPTH = 32
"""Deepest nesting of tables and arrays a file may have (the deepest a run
config or a spec uses is about 6: a grid of an mdof matrix)."""


class TomlFileError(ConfigError):
    """A TOML file cannot be read or parsed; the message names the file
    (``name``, as the user wrote it) and says what is wrong and how to fix
    it (``reason``, without the file's name)."""

    def __init__(self, what: str, name: str, reason: str, joiner: str = ": "):
        super().__init__(f"{what} {name}{joiner}{reason}")
        self.name = name
        self.reason = reason


def read_toml(name: str | os.PathLike, *, what: str, key: str,
              data_dirs: Sequence[str | os.PathLike] | None = None, max_bytes: int = MAX_FILE_BYTES) -> dict:
    """The table of the TOML file ``name``.

    Parameters
    ----------
    name : str or os.PathLike
        The file as the user wrote it.
    what : str
        What the file is, for the messages ("config file", "campaign spec").
    key : str
        Where the name came from (``--config``, ``spec.config``), for the
        messages of ``read_user_file``.
    data_dirs : sequence of path-like, optional
        The only folders the file may be in (a server); None: any regular
        file this process can read (the command line).
    max_bytes : int
        Largest size allowed.

    Raises
    ------
    TomlFileError
        Not a readable regular file within the limits (``FileRefused``'s
        reason), not UTF-8, not TOML (with its line and column), or nested
        deeper than ``MAX_DEPTH``.
    """
    import tomllib   # here: a run without --config reads no TOML, and `eadc run` starts without it

    shown = os.fspath(name) if isinstance(name, (str, os.PathLike)) else repr(name)
    try:
        data, _ = read_user_file(name, key=key, data_dirs=data_dirs, max_bytes=max_bytes)
    except FileRefused as exc:
        raise TomlFileError(what, shown, exc.reason) from None
    try:
        tree = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise TomlFileError(what, shown, f"is not UTF-8 text (byte {exc.start}): save it as UTF-8 TOML",
                            joiner=" ") from None
    except tomllib.TOMLDecodeError as exc:   # its text says "(at line L, column C)"
        raise TomlFileError(what, shown, f"is not valid TOML: {exc}", joiner=" ") from None
    except RecursionError:   # deeper than tomllib's recursion can follow: far beyond MAX_DEPTH
        raise TomlFileError(what, shown, _too_deep()) from None
    if _depth(tree) > MAX_DEPTH:
        raise TomlFileError(what, shown, _too_deep())
    return tree


def _too_deep() -> str:
    return (f"its arrays or tables are nested too deeply (more than {MAX_DEPTH} levels) to be a run config "
            "or a campaign spec: write each section as a [table] of plain values and lists")


def _depth(tree) -> int:
    """Levels of tables and arrays in a parsed TOML document (the document
    itself is 1), counted without recursion."""
    deepest, todo = 0, [(tree, 1)]
    while todo:
        node, level = todo.pop()
        deepest = max(deepest, level)
        if deepest > MAX_DEPTH:
            break
        children = node.values() if isinstance(node, dict) else node
        todo.extend((child, level + 1) for child in children if isinstance(child, (dict, list)))
    return deepest

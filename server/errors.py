"""What the services refuse, as exceptions the app turns into HTTP answers
(``server.app``), and validation errors as one entry per bad field."""
from __future__ import annotations

import json
import math
import re
import sys
from typing import Any

from pydantic import ValidationError

from engine.config import ConfigError, RunConfig, describe_validation_error
from engine.jsonable import jsonable
from engine.signals import SignalFileError

ECHO_CHARS = 200   # a value echoed in a 422 is cut to this many characters of JSON
MESSAGE_CHARS = 2000   # any other string of an error answer (a message) is cut to this many
MAX_DEPTH = 32     # a request body nests at most this deep (a run config: 4 levels)
_SURROGATE = re.compile("[\ud800-\udfff]")
_BIG_INT_BITS = 3 * ECHO_CHARS   # an integer above about 10**180 is described, not written out


class ServiceError(Exception):
    """Base: ``status_code`` and a message an operator can act on."""

    status_code = 500


class Forbidden(ServiceError):
    status_code = 403


class NotFound(ServiceError):
    status_code = 404


class Conflict(ServiceError):
    status_code = 409


class TooManyRequests(ServiceError):
    status_code = 429


class BadGateway(ServiceError):
    """A peer the server connects to for the request (a network rig) failed."""

    status_code = 502


class Unavailable(ServiceError):
    status_code = 503


class InsufficientStorage(ServiceError):
    status_code = 507


class InvalidConfig(ServiceError):
    """422 with one ``{"key", "value", "message"}`` entry per bad field."""

    status_code = 422

    def __init__(self, errors: list[dict]):
        errors = [{**e, "key": _cut(str(e["key"])), "value": echo(e.get("value")),
                   "message": safe_text(str(e.get("message", "")))} for e in errors]
        super().__init__("; ".join(f"{e['key']}: {e['message']}" for e in errors))
        self.errors = errors


def echo(value: Any) -> Any:
    """``value`` as JSON, or, where its JSON is longer than ``ECHO_CHARS``,
    a string of its start that says how long it was: a 422 must not send a
    large body back (nor spend long encoding it: only the first items of
    large lists and dicts are looked at).  Always safe to send
    (``safe``): NaN and the infinities are named, lone surrogates escaped."""
    head = _head(value)
    text = json.dumps(safe(head))
    whole = head is value or head == (list(value) if isinstance(value, tuple) else value)   # cheap: lengths differ at once
    if whole and len(text) <= ECHO_CHARS:
        return safe(value)
    if isinstance(value, str):
        size = str(len(json.dumps(safe(value, MESSAGE_CHARS * 1000))))
    else:
        size = str(len(text)) if whole else f"more than {len(text)}"
    return f"{text[:ECHO_CHARS]}... (truncated: {size} characters)"


_HEAD = 64   # items of a list or dict looked at for the echo


def _head(value: Any, depth: int = 0) -> Any:
    """The first items of large lists and dicts, recursively (to ``MAX_DEPTH``)."""
    if depth > MAX_DEPTH:
        return "..."
    if isinstance(value, dict):
        return {k: _head(v, depth + 1) for k, v in list(value.items())[:_HEAD]}
    if isinstance(value, (list, tuple)):
        return [_head(v, depth + 1) for v in value[:_HEAD]]
    if isinstance(value, str) and len(value) > 4 * ECHO_CHARS:
        return value[:4 * ECHO_CHARS]
    return value


def safe(value: Any, chars: int = MESSAGE_CHARS, depth: int = 0) -> Any:
    """``value`` made safe to send as strict JSON, UTF-8: every string (keys
    too) with its lone UTF-16 surrogates escaped as ``\\udXXX`` text and cut
    to ``chars``; NaN and the infinities named ("NaN", "Infinity",
    "-Infinity": strict JSON has no such numbers, and null would say the
    value was missing); an integer too long to write out described; other
    objects as in ``engine.jsonable``.  Nesting deeper than ``MAX_DEPTH`` is
    cut.  Every error answer of the server goes through this."""
    if isinstance(value, str):
        return safe_text(value, chars)
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, float):
        if math.isnan(value):
            return "NaN"
        return value if math.isfinite(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, int):
        if value.bit_length() > _BIG_INT_BITS:
            try:
                digits = str(len(str(abs(value))))
            except ValueError:   # above Python's limit for writing out an integer
                digits = f"more than {sys.get_int_max_str_digits()}"
            return f"an integer of {digits} digits"
        return value
    if depth >= MAX_DEPTH:
        return "... (nested too deeply to show)"
    if isinstance(value, dict):
        return {safe_text(str(k), ECHO_CHARS): safe(v, chars, depth + 1) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [safe(v, chars, depth + 1) for v in value]
    return safe(jsonable(value), chars, depth + 1) if hasattr(value, "model_dump") or hasattr(value, "dtype") \
        else safe_text(str(value), chars)


def safe_text(text: str, chars: int = MESSAGE_CHARS) -> str:
    """``text`` with lone surrogates escaped (``\\ud800``: a JSON body may
    hold one, UTF-8 cannot) and cut to ``chars``, saying how long it was."""
    if len(text) > chars:
        text = f"{text[:chars]}... ({len(text)} characters)"
    return _SURROGATE.sub(lambda m: f"\\u{ord(m.group()):04x}", text)


def _cut(text: str) -> str:
    return safe_text(text, ECHO_CHARS)


def unsafe_text(tree: Any, depth: int = 0, where: tuple = ()) -> tuple[str, str] | None:
    """The first thing in a parsed JSON body that no answer could quote
    back: a string (or key) holding a lone surrogate, or nesting deeper than
    ``MAX_DEPTH``; as (dotted key, what is wrong), or None."""
    key = ".".join(safe_text(str(p), 40) for p in where) or "(body)"
    if depth > MAX_DEPTH:
        return key, (f"the body nests more than {MAX_DEPTH} levels deep here; a run config nests 4: "
                     "send a flatter body")
    if isinstance(tree, str):
        m = _SURROGATE.search(tree)
        if m:
            return key, (f"the text holds a lone UTF-16 surrogate (\\u{ord(m.group()):04x} at character "
                         f"{m.start()}), which is not Unicode text: send UTF-8 text, or a surrogate pair")
        return None
    if isinstance(tree, dict):
        for k, v in tree.items():
            if isinstance(k, str) and _SURROGATE.search(k):
                return ".".join([*(safe_text(str(p), 40) for p in where), safe_text(k, 40)]), (
                    "this key holds a lone UTF-16 surrogate, which is not Unicode text: send UTF-8 text")
            found = unsafe_text(v, depth + 1, (*where, k))
            if found:
                return found
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            found = unsafe_text(v, depth + 1, (*where, i))
            if found:
                return found
    return None


def field_errors(err: ValidationError) -> list[dict]:
    """Every bad field of ``err`` with its dotted key, its value and what is
    allowed: the engine's wording, so the CLI and the API say the same."""
    return describe_validation_error(err)


def refusal(exc: BaseException, cfg: RunConfig) -> list[dict]:
    """The field entries for an error the engine raised while building a run
    (after validation): a ``ConfigError``'s key and value as it carries
    them (every entry of a failed validation), or ``(config)``."""
    if isinstance(exc, SignalFileError):
        return [{"key": "excitation.file", "value": getattr(cfg.excitation, "file", None), "message": str(exc)}]
    if isinstance(exc, ConfigError) and exc.errors:
        return list(exc.errors)
    if isinstance(exc, ConfigError) and exc.key:
        return [{"key": exc.key, "value": jsonable(exc.value), "message": str(exc)}]
    return [{"key": "(config)", "value": None, "message": str(exc)}]

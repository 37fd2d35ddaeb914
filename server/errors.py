"""What the services refuse, as exceptions the app turns into HTTP answers
(``server.app``), and validation errors as one entry per bad field."""
from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError

from engine.config import LEADING_KEY, RunConfig, describe_validation_error, section_of
from engine.jsonable import jsonable
from engine.signals import SignalFileError

ECHO_CHARS = 200   # a value echoed in a 422 is cut to this many characters of JSON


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
        errors = [{**e, "key": _cut(str(e["key"])), "value": echo(e.get("value"))} for e in errors]
        super().__init__("; ".join(f"{e['key']}: {e['message']}" for e in errors))
        self.errors = errors


def echo(value: Any) -> Any:
    """``value`` as JSON, or, where its JSON is longer than ``ECHO_CHARS``,
    a string of its start that says how long it was: a 422 must not send a
    large body back (nor spend long encoding it: only the first items of
    large lists and dicts are looked at)."""
    head = _head(value)
    text = json.dumps(jsonable(head))
    whole = head == (list(value) if isinstance(value, tuple) else value)   # cheap: lengths differ at once
    if whole and len(text) <= ECHO_CHARS:
        return jsonable(value)
    if isinstance(value, str):
        size = str(len(json.dumps(value)))
    else:
        size = str(len(text)) if whole else f"more than {len(text)}"
    return f"{text[:ECHO_CHARS]}... (truncated: {size} characters)"


_HEAD = 64   # items of a list or dict looked at for the echo


def _head(value: Any) -> Any:
    """The first items of large lists and dicts, recursively."""
    if isinstance(value, dict):
        return {k: _head(v) for k, v in list(value.items())[:_HEAD]}
    if isinstance(value, (list, tuple)):
        return [_head(v) for v in value[:_HEAD]]
    if isinstance(value, str) and len(value) > 4 * ECHO_CHARS:
        return value[:4 * ECHO_CHARS]
    return value


def _cut(text: str) -> str:
    return text if len(text) <= ECHO_CHARS else f"{text[:ECHO_CHARS]}... ({len(text)} characters)"


def field_errors(err: ValidationError) -> list[dict]:
    """Every bad field of ``err`` with its dotted key, its value and what is
    allowed: the engine's wording, so the CLI and the API say the same."""
    return describe_validation_error(err)


def refusal(exc: BaseException, cfg: RunConfig) -> list[dict]:
    """The field entry for an error the engine raised while building a run
    (after validation): the key the message starts with ("rig.kp = ...",
    "dt = ..."), or ``(config)``."""
    if isinstance(exc, SignalFileError):
        return [{"key": "excitation.file", "value": cfg.excitation.file, "message": str(exc)}]
    message = str(exc)
    m = LEADING_KEY.match(message)
    if m:
        parts = m.group(1).split(".")
        section = section_of(RunConfig, parts[:-1])
        if section is not None and parts[-1] in section.model_fields:
            value: Any = cfg
            for p in parts:
                value = getattr(value, p)
            return [{"key": m.group(1), "value": jsonable(value), "message": message}]
    return [{"key": "(config)", "value": None, "message": message}]

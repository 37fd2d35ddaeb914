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
    large body back."""
    value = jsonable(value)
    text = json.dumps(value)
    if len(text) <= ECHO_CHARS:
        return value
    return f"{text[:ECHO_CHARS]}... (truncated: {len(text)} characters)"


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

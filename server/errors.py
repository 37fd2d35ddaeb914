"""What the service refuses, as exceptions the app turns into HTTP answers
(``server.app``), and config validation errors as one entry per bad field."""
from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from engine.jsonable import jsonable
from engine.config import LEADING_KEY, RunConfig, describe_validation_error, section_of
from engine.signals import SignalFileError


class ServiceError(Exception):
    """Base: ``status_code`` and a message an operator can act on."""

    status_code = 500


class NotFound(ServiceError):
    status_code = 404


class Conflict(ServiceError):
    status_code = 409


class Unavailable(ServiceError):
    status_code = 503


class InvalidConfig(ServiceError):
    """422 with one ``{"key", "value", "message"}`` entry per bad field."""

    status_code = 422

    def __init__(self, errors: list[dict]):
        super().__init__("; ".join(f"{e['key']}: {e['message']}" for e in errors))
        self.errors = errors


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

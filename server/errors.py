"""What the service refuses, as exceptions the app turns into HTTP answers
(``server.app``), and config validation errors as one entry per bad field."""
from __future__ import annotations

import math
import re
import typing
from typing import Any

from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel, ValidationError

from engine.config import RunConfig, describe_validation_error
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


def field_errors(err: ValidationError, model: type[BaseModel] = RunConfig) -> list[dict]:
    """Every bad field of ``err`` with its dotted key, its value and a message
    naming what is allowed (range, choices or known keys)."""
    out = []
    for raw, e in zip(err.errors(), describe_validation_error(err)):
        key = e["key"]
        message = e["message"].removeprefix("Value error, ")
        allowed = _allowed(model, [str(p) for p in raw["loc"]], raw["type"])
        if allowed and allowed not in message:
            message = f"{message}; {allowed}"
        value = e["value"]
        if isinstance(value, dict) and raw["type"] != "extra_forbidden":
            value = None  # a whole section or config: the key says which
        out.append({"key": key, "value": value, "message": message})
    return out


def _allowed(model: type[BaseModel], loc: list[str], kind: str) -> str | None:
    """'allowed: 0 < rig.tau <= 10 (first-order: plant time constant, s)' for
    a number out of range, the known keys of a section for a misspelt key."""
    section, field = _walk(model, loc[:-1]), loc[-1] if loc else None
    if section is None or field is None:
        return None
    if kind == "extra_forbidden":
        where = ".".join(p for p in loc[:-1] if not p.isdigit()) or "the run config"
        return f"unknown key: {where} takes {', '.join(section.model_fields)}"
    info = section.model_fields.get(field)
    if info is None:
        return None
    name = ".".join(loc)
    lo = hi = None
    for m in info.metadata:
        if isinstance(m, Gt):
            lo = f"{m.gt:g} < "
        elif isinstance(m, Ge):
            lo = f"{m.ge:g} <= "
        elif isinstance(m, Lt):
            hi = f" < {m.lt:g}"
        elif isinstance(m, Le):
            hi = f" <= {m.le:g}"
    text = f"allowed: {lo or ''}{name}{hi or ''}" if (lo or hi) else None
    if info.description:
        text = f"{text} ({info.description})" if text else f"{name}: {info.description}"
    return text


def _walk(model: type[BaseModel], parts: list[str]) -> type[BaseModel] | None:
    """The section model a dotted location (list indexes included) ends in."""
    current: Any = model
    for part in parts:
        if part.isdigit():
            args = typing.get_args(current)
            current = args[0] if args else None
        elif isinstance(current, type) and issubclass(current, BaseModel) and part in current.model_fields:
            current = current.model_fields[part].annotation
        else:
            return None
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


_LEADING_KEY = re.compile(r"^([a-z_]+(?:\.[a-z_0-9]+)*) = ")


def refusal(exc: BaseException, cfg: RunConfig) -> list[dict]:
    """The field entry for an error the engine raised while building a run
    (after validation): the key the message starts with ("rig.kp = ...",
    "dt = ..."), or ``(config)``."""
    if isinstance(exc, SignalFileError):
        return [{"key": "excitation.file", "value": cfg.excitation.file, "message": str(exc)}]
    message = str(exc)
    m = _LEADING_KEY.match(message)
    if m:
        parts = m.group(1).split(".")
        section = _walk(RunConfig, parts[:-1])
        if section is not None and parts[-1] in section.model_fields:
            value: Any = cfg
            for p in parts:
                value = getattr(value, p)
            return [{"key": m.group(1), "value": jsonable(value), "message": message}]
    return [{"key": "(config)", "value": None, "message": message}]


def jsonable(x: Any) -> Any:
    """Plain JSON values: NaN and infinities become None, numpy scalars floats."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, (str, int)):
        return x
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    return v if math.isfinite(v) else None

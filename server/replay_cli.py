"""``eadc replay``: its arguments and its command.  The Rerun SDK is
imported only when a replay runs (``server.replay``), so every other
``eadc`` command starts without it."""
from __future__ import annotations

import argparse
import math
import sys

DEFAULT_GRPC_URL = "rerun+http://127.0.0.1:9876/proxy"


class ReplayError(RuntimeError):
    """A replay cannot go where it was asked to (no viewer there, bad speed)."""


def speed_factor(value) -> float:
    """1, 10 (any positive factor) or "max" (math.inf)."""
    if isinstance(value, str):
        if value.strip().lower() == "max":
            return math.inf
        try:
            value = float(value)
        except ValueError:
            raise ReplayError(f"speed {value!r}: use 1 (real time), 10 (10x faster) or max") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ReplayError(f"speed {value!r}: use 1 (real time), 10 (10x faster) or max")
    return float(value)


def cmd_replay(args) -> int:
    """``eadc replay FILE.mcap [--speed 1|10|max] [--connect URL | --save FILE.rrd] [--rate HZ]``"""
    from engine.recording import RecordingError

    from .replay import replay

    try:
        rid = replay(args.recording, speed=args.speed, connect=args.connect, save=args.save,
                     rate_hz=args.rate)
    except FileNotFoundError as exc:
        print(f"eadc: {args.recording}: no such file ({exc.strerror})", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"eadc: {exc.filename or args.recording}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except (RecordingError, ReplayError, ValueError) as exc:
        print(f"eadc: {exc}", file=sys.stderr)
        return 1
    where = args.save or args.connect or DEFAULT_GRPC_URL
    print(f"replayed {args.recording} as Rerun recording {rid} to {where}")
    return 0


def _speed_arg(text: str):
    try:
        value = speed_factor(text)
    except ReplayError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return "max" if math.isinf(value) else value


def _rate_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value > 0:
        raise argparse.ArgumentTypeError(f"--rate {text!r}: a positive rate in Hz, e.g. 500")
    return value


def add_replay_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``eadc replay`` to an argparse subparsers object (``func=cmd_replay``)."""
    p = subparsers.add_parser(
        "replay", help="stream a recorded run into the Rerun viewer (or an .rrd file)",
        description="Stream a recorded run (MCAP) into Rerun as a new recording, with the run's "
                    "blueprint. The file is only read.")
    p.add_argument("recording", metavar="FILE.mcap", help="a recording written by eadc run / eadc serve")
    p.add_argument("--speed", type=_speed_arg, default=1.0, metavar="1|10|max",
                   help="1 = real time (default), 10 = ten times faster, max = as fast as possible")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--connect", metavar="URL",
                       help=f"the viewer's gRPC URL (default {DEFAULT_GRPC_URL}, the one eadc serve starts)")
    where.add_argument("--save", metavar="FILE.rrd", help="write an .rrd file instead of streaming to a viewer")
    p.add_argument("--rate", type=_rate_arg, default=500.0, metavar="HZ",
                   help="samples per second of simulated time sent to Rerun (default 500)")
    p.set_defaults(func=cmd_replay)
    return p

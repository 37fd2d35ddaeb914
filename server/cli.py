"""The ``eadc`` console script: the engine's commands (``presets``, ``run``,
``report``, ``recover``) plus ``serve`` and ``replay`` (``server.replay_cli``:
the Rerun SDK is imported only when a replay runs).

``eadc serve`` binds the API's socket itself before anything else starts, so
a taken port is a one-line message naming the flag that changes it, and the
process exits non-zero with nothing left running.
"""
from __future__ import annotations

import argparse
import errno
import logging
import math
import os
import secrets
import socket
import sys

from pydantic import ValidationError

from engine import cli as engine_cli

from .settings import (DEFAULT_GRPC_PORT, DEFAULT_HOST, DEFAULT_PORT, DEFAULT_WEB_PORT, Settings, is_loopback,
                       split_rig_host)

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _err(message: str) -> None:
    print(f"eadc serve: {message}", file=sys.stderr)


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a port: allowed 1-65535")
    return value


def _number(text: str, ok, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"{text!r}: {what}")
    return value


def _positive(text: str) -> float:
    return _number(text, lambda v: v > 0, "a positive number, e.g. 500")


def _nonnegative(text: str) -> float:
    return _number(text, lambda v: v >= 0, "a number of 0 or more, e.g. 256")


def _rig_host(text: str) -> str:
    try:
        split_rig_host(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text.strip()


def _count(text: str) -> int:
    value = _number(text, lambda v: v >= 1 and v == int(v), "a whole number of 1 or more")
    return int(value)


def add_serve_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "serve", help="serve the dashboard, the REST API and the Rerun viewer",
        description="Serve the dashboard and REST API (OpenAPI at /docs), a Rerun gRPC server and "
        "the Rerun web viewer, all on --host only.")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help=f"address to listen on (default {DEFAULT_HOST}); any other than a loopback "
                   "address requires a token")
    p.add_argument("--port", type=_port, default=DEFAULT_PORT,
                   help=f"port of the dashboard and API (default {DEFAULT_PORT})")
    p.add_argument("--campaigns", default="campaigns", metavar="DIR",
                   help="folder of the campaigns started over the API, one folder each (default campaigns)")
    p.add_argument("--campaign-workers", type=_count, default=2, metavar="N",
                   help="worker processes of a campaign's local Dask cluster (default 2)")
    p.add_argument("--recordings", default="recordings", metavar="DIR",
                   help="folder of the run files (default recordings)")
    p.add_argument("--data-dir", action="append", metavar="DIR", dest="data_dirs",
                   help="a folder whose ground-motion files runs may name in excitation.file, and RLS-FIR "
                   "calibrations in compensator.calibration (relative to it, or absolute inside it); repeat "
                   "for several, looked up in order (default data)")
    p.add_argument("--rig", choices=["first-order", "servo-hydraulic", "benchmark"],
                   help="the rig of this server: every run whose request does not set rig.kind uses it, "
                   "presets included (default: each preset's own rig, first-order for other configs)")
    p.add_argument("--grpc-port", type=_port, default=DEFAULT_GRPC_PORT,
                   help=f"port of the Rerun gRPC server (default {DEFAULT_GRPC_PORT})")
    p.add_argument("--web-port", type=_port, default=DEFAULT_WEB_PORT,
                   help=f"port of Rerun's own web server, which serves the viewer's program to this "
                        f"server's /viewer/ page (default {DEFAULT_WEB_PORT})")
    p.add_argument("--no-viewer", action="store_true", help="no Rerun viewer and no live Rerun logging")
    p.add_argument("--token", default=os.environ.get("EADC_TOKEN") or None,
                   help="require 'Authorization: Bearer TOKEN' on POST and DELETE requests (default: "
                   "$EADC_TOKEN if set; else none on a loopback --host, generated and printed on any other)")
    p.add_argument("--display-rate", type=_positive, default=500.0, metavar="HZ",
                   help="points per simulated second of the live view, the WebSocket stream, Rerun and "
                   "replays into the viewer alike (default 500; the recording keeps every step)")
    p.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="a Host name to answer to besides the loopback names (and, on a non-loopback "
                   "--host, this machine's names and addresses); repeatable; '*' for any")
    p.add_argument("--max-stream-clients", type=_count, default=8, metavar="N",
                   help="WebSocket stream clients at once (default 8); they share a fixed message rate")
    p.add_argument("--min-free-mb", type=_nonnegative, default=256.0, metavar="MB",
                   help="refuse to start a run (507) when the recordings folder has less free space "
                   "(default 256)")
    p.add_argument("--budget-mb", type=_positive, default=None, metavar="MB",
                   help="refuse to start a run (507) when the recordings of the folder take this much; free "
                   "space with POST /api/recordings/retention or `eadc retention DIR` (default: no budget)")
    p.add_argument("--archive", default=None, metavar="DIR",
                   help="where POST /api/recordings/retention archives recordings (default: <recordings>/archive)")
    p.add_argument("--index-sweep-s", type=_nonnegative, default=30.0, metavar="S",
                   help="seconds between two background sweeps that reconcile the recordings index "
                   "(.eadc-index.sqlite3 in the folder) with files rewritten in place by hand (default 30; "
                   "0: none). Files added, deleted or renamed are seen at the next list, and every row a "
                   "list answers is checked against its file")
    p.add_argument("--max-body-kb", type=_count, default=256, metavar="KB",
                   help="largest request body in KiB (default 256, about 100 times a full config; raise it for large mdof matrices); larger ones get 413")
    p.add_argument("--rig-host", action="append", default=[], metavar="HOST[:PORT]", dest="rig_hosts",
                   type=_rig_host,
                   help="an address a network rig (rig.kind = openfresco-tcp) may connect to; repeatable; "
                   "without a port, any port of HOST; a name is matched as written, not resolved (default: "
                   "none, every network rig is refused with 403). A network rig also needs --token, even on "
                   "a loopback --host")
    p.add_argument("--max-replays", type=_count, default=2, metavar="N",
                   help="replays into the Rerun viewer at once (default 2); one more gets 429 "
                   "(stop one with POST /api/replays/{id}/stop)")
    p.add_argument("--min-replay-speed", type=_positive, default=0.1, metavar="X",
                   help="slowest replay, times real time (default 0.1); a slower one gets 422")
    p.add_argument("--max-campaign-samples", type=_count, default=10_000, metavar="N",
                   help="samples of one campaign, grid x random n x repeats (default 10000); more get 422 "
                   "before anything is planned")
    p.add_argument("--max-campaign-hours", type=_positive, default=30.0, metavar="H",
                   help="simulated time of one campaign, samples x the longest duration a sample can have, "
                   "in hours (default 30: 10000 samples of 10 s); more gets 422 before anything is planned")
    p.add_argument("--max-read-mb", type=_positive, default=1024.0, metavar="MB",
                   help="largest recording the server decodes whole, to rehearse on it, in MB of decoded "
                   "steps (default 1024, about 6 million steps of an RTHS run); larger ones are refused "
                   "and rehearsed with `eadc rehearse` instead (report figures, the compare view and "
                   "replays read chunk by chunk, downloads stream: none of them is limited)")
    p.add_argument("--web-dir", metavar="DIR", help="serve the dashboard from here (default: web/ of the install)")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"],
                   help="server log level (default warning)")
    p.set_defaults(func=cmd_serve)
    return p


def build_parser() -> argparse.ArgumentParser:
    """The engine's commands (presets, run, report, recover, rig-emulator)
    with ``serve`` and ``replay``."""
    from .replay_cli import add_replay_parser

    return engine_cli.build_parser(add_serve_parser, add_replay_parser)


def bind(host: str, port: int, flag: str) -> socket.socket:
    """A listening TCP socket on ``host:port``; ``OSError`` with a message
    naming the port and ``flag`` when it cannot be had."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise OSError(f"--host {host}: not an address of this machine ({exc.strerror})") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn: a TIME_WAIT leftover is no obstacle
        sock.bind(address)
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise OSError(f"port {port} on {host} is taken (another eadc serve, or another program, listens "
                          f"there): choose another with {flag} PORT") from None
        if exc.errno == errno.EACCES:
            raise OSError(f"port {port} on {host} needs privileges: choose one above 1023 with {flag} PORT") from None
        if exc.errno == errno.EADDRNOTAVAIL:
            raise OSError(f"--host {host} is not an address of this machine") from None
        raise OSError(f"cannot listen on {host}:{port} ({exc.strerror}); change it with {flag}") from None
    return sock


def _url(host: str, port: int) -> str:
    return f"http://[{host}]:{port}" if ":" in host else f"http://{host}:{port}"


def settings_from_args(args) -> tuple[Settings, bool]:
    """Settings, and whether the token was generated here."""
    token = args.token or None
    generated = False
    if token is None and not is_loopback(args.host):
        token, generated = secrets.token_urlsafe(18), True
    return Settings(host=args.host, port=args.port, recordings=args.recordings, campaigns=args.campaigns,
                    campaign_workers=args.campaign_workers,
                    data_dirs=tuple(args.data_dirs or ["data"]), rig=args.rig,
                    grpc_port=args.grpc_port, web_port=args.web_port, viewer=not args.no_viewer,
                    token=token, display_rate=args.display_rate, web_dir=args.web_dir,
                    allowed_hosts=tuple(args.allowed_host), max_stream_clients=args.max_stream_clients,
                    min_free_mb=args.min_free_mb, max_body_kb=args.max_body_kb,
                    index_sweep_s=args.index_sweep_s, budget_mb=args.budget_mb, archive=args.archive,
                    max_read_mb=args.max_read_mb, rig_hosts=tuple(args.rig_hosts),
                    max_replays=args.max_replays, min_replay_speed=args.min_replay_speed,
                    max_campaign_samples=args.max_campaign_samples,
                    max_campaign_hours=args.max_campaign_hours), generated


_FLAGS = {"data_dirs": "--data-dir", "allowed_hosts": "--allowed-host", "rig_hosts": "--rig-host"}   # Settings fields named otherwise


def cmd_serve(args) -> int:
    import uvicorn

    from .app import create_app
    from .services import Services

    try:
        settings, generated = settings_from_args(args)
    except ValidationError as exc:   # a flag out of the bounds argparse does not know
        for e in exc.errors():
            field = str(e["loc"][0]) if e["loc"] else "?"
            flag = _FLAGS.get(field, "--" + field.replace("_", "-"))
            _err(f"{flag} {e.get('input')!r}: {e['msg'].lower()}")
        return EXIT_USAGE
    ports = {"--port": settings.port}
    if settings.viewer:
        ports |= {"--grpc-port": settings.grpc_port, "--web-port": settings.web_port}
    if len(set(ports.values())) < len(ports):
        _err("the ports must differ: " + ", ".join(f"{f} {p}" for f, p in ports.items()))
        return EXIT_USAGE
    try:
        sock = bind(settings.host, settings.port, "--port")
    except OSError as exc:
        _err(str(exc))
        return EXIT_USAGE
    try:
        for flag in ("--grpc-port", "--web-port"):
            if flag in ports:
                bind(settings.host, ports[flag], flag).close()  # probe: the viewer binds it next
    except OSError as exc:
        sock.close()
        _err(str(exc))
        return EXIT_USAGE

    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    services = Services.build(settings)
    try:
        services.start()
    except Exception as exc:  # the viewer could not start: nothing may be left running
        services.close()
        sock.close()
        flag = {"grpc": "--grpc-port", "web": "--web-port"}.get(getattr(exc, "role", None))
        hint = f"choose another port with {flag} PORT, or serve" if flag else "or serve"
        _err(f"the Rerun viewer did not start: {exc}\n  ({hint} without the viewer: --no-viewer)")
        return EXIT_FAILED
    try:
        base = _url(settings.host, settings.port)
        print(f"eadc-lab dashboard and API: {base}/  (API docs: {base}/docs)", flush=True)
        viewer = services.viewer.info()
        if viewer:
            print(f"Rerun web viewer:           {viewer['web_url']}", flush=True)
            print(f"Rerun gRPC server:          {viewer['grpc_url']}", flush=True)
        else:
            print("Rerun viewer:               off (--no-viewer)", flush=True)
        print(f"recordings:                 {services.recordings.folder}", flush=True)
        print(f"ground-motion files from:   {', '.join(map(str, settings.data_dirs))}", flush=True)
        print(f"network rigs allowed at:    {', '.join(settings.rig_hosts) or 'none (--rig-host HOST[:PORT])'}"
              + ("" if settings.token or not settings.rig_hosts else "; refused until a --token is given"),
              flush=True)
        if generated:
            print(f"API token (generated, as --host {settings.host} is not a loopback address): "
                  f"{settings.token}\n  POST and DELETE requests need 'Authorization: Bearer <token>'; "
                  "give your own with --token", flush=True)
        elif settings.token:
            print("API token: the one given with --token; POST and DELETE requests need "
                  "'Authorization: Bearer <token>'", flush=True)
        if not is_loopback(settings.host):
            print(f"listening on {settings.host}: reachable from other machines", flush=True)
        config = uvicorn.Config(create_app(settings, services), log_level=args.log_level, access_log=False,
                                lifespan="on", timeout_graceful_shutdown=3, ws_per_message_deflate=False)
        uvicorn.Server(config).run(sockets=[sock])
    finally:
        services.close()
        sock.close()
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    return engine_cli.main(argv, build_parser())


if __name__ == "__main__":
    sys.exit(main())

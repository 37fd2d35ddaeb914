"""What one ``eadc serve`` is configured with: addresses, folders, the rig
default, the viewer, the token and the limits that keep a long-running
server within bounds.  ``server.cli`` fills it from the command line; tests
build it directly."""
from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090


class Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = Field(DEFAULT_HOST, description="the one address the API and the viewer listen on")
    port: int = Field(DEFAULT_PORT, ge=1, le=65535, description="port of the API and dashboard")
    recordings: Path = Field(Path("recordings"), description="folder of the run files (<run-id>.mcap)")
    campaigns: Path = Field(Path("campaigns"), description="folder of the campaigns, one folder each")
    campaign_workers: int = Field(2, ge=1, le=64, description="worker processes of a campaign's local cluster")
    data_dirs: tuple[Path, ...] = Field(
        (Path("data"),), description="the only folders a run's excitation.file may name; a relative name is "
        "looked up in them in order")
    rig: Literal["first-order", "servo-hydraulic", "benchmark"] | None = Field(
        None, description="rig kind for every run whose request does not name rig.kind, presets "
        "included; None: each preset keeps its own rig, other configs the engine default")
    grpc_port: int = Field(DEFAULT_GRPC_PORT, ge=1, le=65535, description="Rerun gRPC port")
    web_port: int = Field(DEFAULT_WEB_PORT, ge=1, le=65535, description="Rerun web viewer port")
    viewer: bool = Field(True, description="start the Rerun viewer and log live runs to it")
    token: str | None = Field(None, description="bearer token required on POST and DELETE; None: open")
    display_rate: float = Field(500.0, gt=0, le=100_000,
                                description="points per simulated second of the live tap, which feeds "
                                "the WebSocket stream and Rerun (coarser on runs too long for its memory)")
    web_dir: Path | None = Field(None, description="dashboard files; None: the web/ folder of the checkout")
    keep_runs: int = Field(50, ge=1, description="finished runs kept in the runs table (their files stay)")
    allowed_hosts: tuple[str, ...] = Field(
        (), description="Host names accepted besides the loopback names (and, on a non-loopback "
        "--host, this machine's names and addresses); '*' accepts any")
    max_stream_clients: int = Field(8, ge=1, le=1000, description="WebSocket stream clients at once")
    min_free_mb: float = Field(256.0, ge=0, description="a run is refused (507) when the recordings "
                               "folder has less free space than this, MB")
    max_body_kb: int = Field(256, ge=1, le=1 << 20, description="largest request body, KiB (413 above)")
    rig_hosts: tuple[str, ...] = Field(
        (), description="the addresses a network rig (rig.kind = openfresco-tcp) may connect to, each HOST or "
        "HOST:PORT; none: network rigs are refused (403)")
    max_replays: int = Field(2, ge=1, le=100, description="replays into the viewer at once (429 above)")
    min_replay_speed: float = Field(0.1, gt=0, le=1000, description="slowest replay, times real time "
                                    "(a slower one holds a thread for longer: 422 below)")
    max_campaign_samples: int = Field(10_000, ge=1, le=10_000_000, description="samples of one campaign "
                                      "(grid x random n x repeats; 422 above)")
    max_campaign_hours: float = Field(30.0, gt=0, le=1e6, description="simulated time of one campaign, h: "
                                      "samples x the longest duration a sample can have (422 above)")
    max_read_mb: float = Field(1024.0, gt=0, le=1 << 20, description="largest recording the server decodes "
                               "whole, to rehearse on it, MB of decoded steps (refused above; report "
                               "figures, the compare view, replays and downloads are not limited)")

    @field_validator("rig_hosts")
    @classmethod
    def _rig_hosts(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for entry in value:
            split_rig_host(entry)   # ValueError: pydantic names the field and the entry
        return value


def split_rig_host(text: str) -> tuple[str, int | None]:
    """``HOST``, ``HOST:PORT``, ``[IPV6]:PORT`` or a bare IPv6 address ->
    (host, port or None); ``ValueError`` saying what is wrong."""
    text = text.strip()
    host, port = text, None
    if text.startswith("["):
        end = text.find("]")
        if end < 0 or (text[end + 1:] and not text[end + 1:].startswith(":")):
            raise ValueError(f"{text!r}: write an IPv6 address as [ADDRESS] or [ADDRESS]:PORT")
        host, rest = text[1:end], text[end + 2:]
        port = rest or None
    elif text.count(":") == 1:
        host, port = text.split(":")
    if not host or any(c.isspace() or c in "/[]@" for c in host):
        raise ValueError(f"{text!r}: not a host name or address (HOST or HOST:PORT, e.g. 192.168.1.20:8090)")
    if port is not None:
        if not port.isdigit() or not 1 <= int(port) <= 65535:
            raise ValueError(f"{text!r}: the port must be a number 1-65535")
        port = int(port)
    return _normal_host(host), port


def _normal_host(host: str) -> str:
    """One spelling of a host: an IP address in its compressed form, a name in lower case."""
    host = host.strip().strip("[]")
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        return host.lower().rstrip(".")


def rig_host_allowed(allowed: tuple[str, ...], host: str, port: int) -> bool:
    """Whether ``eadc serve --rig-host`` lets a network rig connect to
    ``host:port``: an entry with the same host (as written: a name is not
    resolved) and the same port, or no port."""
    want = _normal_host(host)
    for entry in allowed:
        h, p = split_rig_host(entry)
        if h == want and p in (None, port):
            return True
    return False


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False

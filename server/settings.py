"""What one ``eadc serve`` is configured with: addresses, folders, the rig
default, the viewer, the token and the limits that keep a long-running
server within bounds.  ``server.cli`` fills it from the command line; tests
build it directly."""
from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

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
    budget_mb: float | None = Field(None, gt=0, description="a run is refused (507) when the recordings of "
                                    "the folder take this much, MB; None: no budget")
    archive: Path | None = Field(None, description="where POST /api/recordings/retention moves recordings; "
                                 "None: <recordings>/archive")
    index_sweep_s: float = Field(30.0, ge=0, le=86_400, description="seconds between two sweeps of the "
                                 "recordings index over the folder in the background (0: none; a list "
                                 "still checks the folder's own time and every row it answers)")
    max_body_kb: int = Field(256, ge=1, le=1 << 20, description="largest request body, KiB (413 above)")
    max_read_mb: float = Field(1024.0, gt=0, le=1 << 20, description="largest recording the server decodes "
                               "whole, to rehearse on it, MB of decoded steps (refused above; report "
                               "figures, the compare view, replays and downloads are not limited)")


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False

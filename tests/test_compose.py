"""docker-compose.yml and the Dockerfile agree with `eadc serve` as it is:
the command parses with the real CLI parser, the published ports are the ones
that command listens on, and the recordings folder is the volume.  (Docker
cannot run here; this reads the files.)"""
from __future__ import annotations

import json
import re
import shlex
import tomllib
from pathlib import Path, PurePosixPath

import pytest
import yaml

from server.cli import build_parser

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def service() -> dict:
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    (service,) = compose["services"].values()
    return service


@pytest.fixture(scope="module")
def dockerfile() -> str:
    return (REPO / "Dockerfile").read_text()


def workdir(dockerfile: str) -> PurePosixPath:
    return PurePosixPath(re.findall(r"^WORKDIR\s+(\S+)", dockerfile, re.M)[-1])


def serve_args(command):
    argv = shlex.split(command) if isinstance(command, str) else list(command)
    assert argv[0] == "eadc", "the service runs the eadc console script"
    return build_parser().parse_args(argv[1:])


def published(service: dict) -> dict[int, int]:
    """container port -> host port"""
    out = {}
    for entry in service["ports"]:
        parts = str(entry).split(":")
        out[int(parts[-1].split("/")[0])] = int(parts[-2])
    return out


def test_compose_runs_eadc_serve_on_all_interfaces_of_the_container(service, dockerfile):
    args = serve_args(service["command"])
    assert args.command == "serve" and args.host == "0.0.0.0"
    assert not args.no_viewer
    assert service["build"] == "." and (REPO / "Dockerfile").is_file()


def test_compose_publishes_the_three_ports_the_command_listens_on(service):
    args = serve_args(service["command"])
    ports = published(service)
    assert set(ports) == {args.port, args.grpc_port, args.web_port}
    # the web viewer's URL names the gRPC port: host and container ports must be the same
    assert all(host == container for container, host in ports.items())


def test_compose_keeps_the_recordings_in_a_volume(service, dockerfile):
    args = serve_args(service["command"])
    target = workdir(dockerfile) / args.recordings          # an absolute --recordings stays itself
    mounts = {}
    for v in service["volumes"]:
        source, dest = str(v).split(":")[:2]
        mounts[PurePosixPath(dest)] = source
    assert mounts.get(target) == "./recordings"


def test_compose_mounts_the_ground_motion_folder_read_only(service, dockerfile):
    args = serve_args(service["command"])
    (data_dir,) = args.data_dirs
    target = workdir(dockerfile) / data_dir
    mounts = {PurePosixPath(str(v).split(":")[1]): str(v).split(":")[0::2] for v in service["volumes"]}
    assert mounts.get(target) == ["./data", "ro"]


def test_dockerfile_installs_the_package_and_runs_the_same_server(dockerfile, service):
    assert re.search(r"^FROM python:3\.11-slim\b", dockerfile, re.M)
    assert re.search(r"^RUN pip install \.(\s|$)", dockerfile, re.M)
    for folder in ("engine", "server", "web"):
        assert re.search(rf"^COPY {folder}\b", dockerfile, re.M), f"the image needs {folder}/"
    cmd = json.loads(re.findall(r"^CMD\s+(\[.*\])", dockerfile, re.M)[-1])
    args = serve_args(cmd)
    assert args.command == "serve" and args.host == "0.0.0.0"
    exposed = {int(p) for line in re.findall(r"^EXPOSE\s+(.+)$", dockerfile, re.M) for p in line.split()}
    compose_args = serve_args(service["command"])
    assert exposed == {compose_args.port, compose_args.grpc_port, compose_args.web_port}
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["eadc"] == "server.cli:main"

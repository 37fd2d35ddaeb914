"""docker-compose.yml and the Dockerfile agree with `eadc serve` as it is:
the command parses with the real CLI parser, the published ports are the ones
that command listens on, the recordings folder is the volume, the image runs
as a user that is not root, with a health check on the API and a build
context without history or recordings.  (Docker cannot run here; this reads
the files.)"""
from __future__ import annotations

import fnmatch
import json
import re
import shlex
import tomllib
from pathlib import Path, PurePosixPath
from urllib.parse import urlsplit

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


def dockerfile_lines(dockerfile: str) -> list[str]:
    """Instructions, with backslash continuations joined."""
    return [line.strip() for line in re.sub(r"\\\n\s*", " ", dockerfile).splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def test_the_image_runs_as_a_user_that_is_not_root(dockerfile, service):
    lines = dockerfile_lines(dockerfile)
    users = [line.split()[1] for line in lines if line.startswith("USER ")]
    assert users, "the Dockerfile has no USER: the server would run as root"
    user = users[-1].split(":")[0]
    assert user not in ("root", "0")
    last_user = max(i for i, line in enumerate(lines) if line.startswith("USER "))
    cmd = max(i for i, line in enumerate(lines) if line.startswith("CMD "))
    assert last_user < cmd
    created = re.search(rf"useradd\b[^&]*\b{re.escape(user)}\b", dockerfile)
    assert created, f"user {user} is not created in the image"
    uid = re.search(r"--uid\s+(\d+)", created.group(0))
    assert uid and int(uid.group(1)) != 0
    # the recordings folder of the image is the user's (a fresh volume inherits it)
    args = serve_args(json.loads(re.findall(r"^CMD\s+(\[.*\])", dockerfile, re.M)[-1]))
    folder = workdir(dockerfile) / args.recordings
    assert re.search(rf"chown\s+{user}(:\S+)?\s+{re.escape(str(folder))}\b", dockerfile)
    # compose may choose the uid (to match ./recordings), never root by default
    compose_user = str(service.get("user", ""))
    default = re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", compose_user).split(":")[0]
    assert compose_user and default not in ("", "0", "root")


def test_the_healthcheck_asks_the_api_on_the_port_it_serves(dockerfile, service):
    lines = dockerfile_lines(dockerfile)
    (check,) = [line for line in lines if line.startswith("HEALTHCHECK ")]
    argv = json.loads(check[check.index("CMD") + 3:].strip())
    url = re.search(r"https?://[^'\" ]+", " ".join(argv)).group(0)
    parts = urlsplit(url)
    cmd_args = serve_args(json.loads(re.findall(r"^CMD\s+(\[.*\])", dockerfile, re.M)[-1]))
    compose_args = serve_args(service["command"])
    assert parts.path == "/api/health"
    assert parts.port == cmd_args.port == compose_args.port
    # a loopback name: the server's Host allow-list always takes it
    assert parts.hostname in ("127.0.0.1", "localhost")
    assert re.search(r"--interval=\d+s", check) and re.search(r"--timeout=\d+s", check)


def test_the_build_context_leaves_out_history_and_recordings(dockerfile):
    ignore = REPO / ".dockerignore"
    assert ignore.is_file()
    patterns = [p.strip() for p in ignore.read_text().splitlines() if p.strip() and not p.startswith("#")]
    assert {".git", "recordings"} <= set(patterns)
    copied = [word for line in dockerfile_lines(dockerfile) if line.startswith("COPY ")
              for word in line.split()[1:-1] if not word.startswith("--")]
    assert {"pyproject.toml", "README.md", "engine", "server", "web"} <= set(copied)
    for source in copied:     # nothing the image copies is left out of the context
        assert not any(fnmatch.fnmatch(source, p) or source.startswith(p.rstrip("/") + "/") for p in patterns), source

"""The dashboard reaches a wheel (and so the Docker image, which runs
``pip install .``): every file of web/ -- the ES modules in web/js and the
vendored uPlot with its licence -- lands under share/eadc-lab/web, where
``server.app.web_dir`` finds an installed dashboard."""
from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow   # builds the wheel

REPO = Path(__file__).resolve().parents[1]


def test_every_file_of_the_dashboard_is_in_the_wheel(tmp_path):
    # a copy of what the Dockerfile copies, so the build leaves nothing in the checkout
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    for folder in ("engine", "server", "web"):
        shutil.copytree(REPO / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    out = tmp_path / "wheel"
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "-w", str(out)],
                       cwd=src, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    [wheel] = out.glob("eadc_lab-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    data = next(n.split("/")[0] for n in names if n.split("/")[0].endswith(".data"))
    web = {p.relative_to(REPO / "web").as_posix() for p in (REPO / "web").rglob("*") if p.is_file()}
    assert {"index.html", "js/main.js", "vendor/uplot/uPlot.esm.js", "vendor/uplot/LICENSE"} <= web
    missing = sorted(f for f in web if f"{data}/data/share/eadc-lab/web/{f}" not in names)
    assert not missing, f"not in {wheel.name}: {missing}"


def test_the_dockerfile_installs_the_dashboard_with_the_package():
    dockerfile = (REPO / "Dockerfile").read_text()
    assert "COPY web ./web" in dockerfile and "pip install ." in dockerfile

"""The eadc command line, run as a real subprocess, and what it leaves on disk."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from engine import recording

ROOT = Path(__file__).resolve().parents[1]


def eadc(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "engine.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd or ROOT, timeout=300)


def test_presets_lists_the_paper_scenarios():
    out = eadc("presets").stdout
    for name in ("sim1", "sim2", "sim3", "benchmark", "test-a", "test-b", "test-c", "case1", "case2"):
        assert name in out


@pytest.fixture(scope="module")
def sim3_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    proc = eadc("run", "--preset", "sim3", "--out", str(out), "--json", "--set", "duration=4")
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), out


def test_run_json_last_line(sim3_run):
    result, out = sim3_run
    assert result["state"] == "completed"
    assert set(result) >= {"run_id", "recording", "state", "metrics"}
    assert {"delay_ms", "nrms_pct", "peak_pct", "tau_hat", "k_hat"} <= set(result["metrics"])
    assert Path(result["recording"]).parent == out


def test_recording_reads_back_with_the_stock_reader(sim3_run):
    result, _ = sim3_run
    steps = result["metrics"]["steps"]
    assert steps == 4000
    counts = {}
    with open(result["recording"], "rb") as f:
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["/eadc/signals"] == steps and counts["/eadc/estimates"] == steps
    rec = recording.load(result["recording"])
    assert rec.state == "completed" and rec.n_steps == steps
    assert rec.config["preset"] == "sim3" and rec.config["duration"] == 4
    assert rec.metrics["nrms_pct"] == pytest.approx(result["metrics"]["nrms_pct"])
    np.testing.assert_allclose(rec.signals["t"], np.arange(steps) * 1e-3)


@pytest.mark.slow
def test_report_writes_the_papers_figures(sim3_run, tmp_path):
    result, _ = sim3_run
    proc = eadc("report", result["recording"], "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    names = sorted(p.name.split(result["run_id"] + "-")[1] for p in tmp_path.glob("*.png"))
    assert names == ["d-y.png", "estimates.png", "r-y.png", "tracking.png"]
    for p in tmp_path.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


@pytest.mark.slow
def test_report_on_a_specimen_run_has_the_force_loop(tmp_path):
    proc = eadc("run", "--preset", "case1", "--out", str(tmp_path), "--json", "--quiet", "--set", "duration=2")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    proc = eadc("report", result["recording"])
    names = {Path(line).name.split(result["run_id"] + "-")[1] for line in proc.stdout.split()}
    assert names == {"estimates.png", "tracking.png", "r-y.png", "d-y.png", "F-y.png", "accelerations.png"}


@pytest.mark.parametrize("args,words", [
    (["--set", "compensator.alpha=0.5"], ["compensator.alpha", "0.5", "greater than 1"]),
    (["--set", "compensator.kind=magic"], ["compensator.kind", "magic", "eadc"]),
    (["--set", "rig.colour=red"], ["rig.colour", "not permitted"]),
    (["--set", "dt"], ["dotted.key=value"]),
    (["--set", "excitation.kind=ground-motion"], ["substructure.kind"]),
])
def test_bad_config_exits_non_zero_naming_the_key(args, words, tmp_path):
    proc = eadc("run", "--preset", "sim3", "--out", str(tmp_path), *args)
    assert proc.returncode == 2
    for w in words:
        assert w in proc.stderr
    assert list(tmp_path.iterdir()) == []  # nothing half-started


def test_bad_ground_motion_file_names_file_and_line(tmp_path):
    bad = tmp_path / "bad.AT2"
    bad.write_text("PEER\nx\nACCELERATION IN G\nNPTS=3, DT=.01 SEC\n0.1 zz 0.3\n")
    proc = eadc("run", "--preset", "case1", "--out", str(tmp_path / "rec"), "--set", f"excitation.file={bad}")
    assert proc.returncode == 2
    assert "bad.AT2" in proc.stderr and "line 5" in proc.stderr
    assert not (tmp_path / "rec").exists()


def test_config_file_and_no_record(tmp_path):
    cfg = tmp_path / "run.toml"
    cfg.write_text('preset = "sim3"\nduration = 2.5\n[compensator]\nalpha = 50\n')
    proc = eadc("run", "--config", str(cfg), "--no-record", "--json", cwd=tmp_path)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["recording"] is None and result["metrics"]["steps"] == 2500
    assert result["metrics"]["nrms_pct"] < 1.5
    assert not (tmp_path / "recordings").exists()


def test_a_case1_run_imports_no_scipy_and_no_plotting():
    """The fast start: scipy (0.6 s of scipy.signal, 0.15-0.3 s of the
    scipy.linalg numba would load), matplotlib and filterpy stay off the run
    path of the RTHS presets."""
    probe = ("import sys, json, engine.cli; code = engine.cli.main(['run', '--preset', 'case1', '--set', "
             "'duration=0.5', '--no-record', '--quiet']); print(json.dumps(sorted(sys.modules))); sys.exit(code)")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    modules = set(json.loads(proc.stdout.splitlines()[-1]))
    heavy = {m for m in modules if m.split(".")[0] in ("matplotlib", "filterpy")
             or m.startswith(("scipy.signal", "scipy.linalg", "scipy.stats"))}
    assert {"engine.run", "numba", "numpy"} <= modules
    assert not heavy, sorted(heavy)[:10]   # numba itself imports the bare scipy package: that is light


def test_eadc_run_imports_neither_the_rerun_sdk_nor_the_web_server():
    """What a user types, ``eadc run`` (server.cli.main), loads what the run
    needs: the replay command's parser no longer pulls in the Rerun SDK
    (0.75 s a start), serve's FastAPI and uvicorn wait for serve, the
    campaign's Dask, the export's Parquet and HDF5, the report's matplotlib,
    the server's models and services wait for their commands, and a run
    without --config reads no TOML."""
    probe = ("import sys, json, server.cli; code = server.cli.main(['run', '--preset', 'sim3', '--set', "
             "'duration=0.2', '--no-record', '--quiet']); print(json.dumps(sorted(sys.modules))); sys.exit(code)")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    modules = set(json.loads(proc.stdout.splitlines()[-1]))
    heavy = {m for m in modules if m.split(".")[0] in ("rerun", "rerun_bindings", "fastapi", "uvicorn", "starlette",
                                                        "pyarrow", "dask", "distributed", "matplotlib", "filterpy",
                                                        "h5py", "pandas", "httpx", "websockets", "tqdm", "tomllib")
             or m.startswith(("scipy.signal", "scipy.linalg", "scipy.stats", "server.app", "server.models",
                              "server.services", "server.rerun", "server.replay.", "engine.campaign"))
             or m == "server.replay"}
    assert "engine.run" in modules and "server.replay_cli" in modules
    assert not heavy, sorted(heavy)[:10]


@pytest.mark.parametrize("argv", [["presets"], ["retention", "{tmp}", "--older-than-days", "1", "--dry-run"]])
def test_commands_that_run_no_kernel_start_without_numba(tmp_path, argv):
    """``import engine`` no longer imports numba (0.5 s and more a start):
    numba's array functions are still loaded with scipy.linalg hidden, when
    a kernel first needs them (the case1 test above), so ``eadc presets``
    or ``eadc retention`` start with neither."""
    argv = [a.format(tmp=tmp_path) for a in argv]
    probe = (f"import sys, json, server.cli; code = server.cli.main({argv!r}); "
             "print(json.dumps(sorted(sys.modules))); sys.exit(code)")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    modules = set(json.loads(proc.stdout.splitlines()[-1]))
    assert "engine" in modules and "engine.cli" in modules
    heavy = {m for m in modules if m.split(".")[0] in ("numba", "llvmlite", "scipy", "rerun", "pyarrow")}
    assert not heavy, sorted(heavy)[:10]

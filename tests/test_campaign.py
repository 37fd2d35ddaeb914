"""Campaigns on Dask, as a user runs them: `eadc campaign` in a child process,
a real LocalCluster (or a real `dask scheduler` and `dask worker`), the
Parquet file read back with pyarrow."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from engine import recording
from engine.campaign import SpecError, parse_spec, plan
from engine.campaign.report import diverged, summarise
from engine.config import RunConfig
from engine.metrics import METRIC_NAMES
from engine.presets import build_config
from engine.run import Run

pytestmark = pytest.mark.slow   # campaigns: Dask clusters of worker processes

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT))

SPEC = """
preset = "sim3"
repeats = 2
[set]
duration = 1.0
[grid]
"compensator.alpha" = {alphas}
"estimator.discretisation" = ["forward", "exact"]
[random]
n = 2
seed = 1
"estimator.R" = {{ log_uniform = [1e-12, 1e-8] }}
"""


def eadc(*args, cwd=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "engine.cli", *args], capture_output=True, text=True,
                          env=ENV, cwd=cwd or ROOT, timeout=timeout)


def last_json(proc) -> dict:
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def grid_campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign")
    spec = write(d / "spec.toml", SPEC.format(alphas="[10.0, 20.0]"))
    proc = eadc("campaign", str(spec), "--out", str(d / "out"), "--workers", "2", "--json")
    return d, spec, proc


def test_campaign_writes_one_row_per_sample_with_every_metric(grid_campaign):
    d, spec, proc = grid_campaign
    summary = last_json(proc)
    assert set(summary) == {"results", "samples", "ran", "reused", "failed", "wall_s"}
    assert summary["samples"] == 2 * 2 * 2 * 2 and summary["ran"] == 16
    assert summary["reused"] == 0 and summary["failed"] == 0
    assert "sample" in proc.stderr and "failed=0" in proc.stderr  # the progress bar, on stderr
    table = pq.read_table(summary["results"])
    assert table.num_rows == 16
    names = table.column_names
    assert names[:3] == ["compensator.alpha", "estimator.discretisation", "estimator.R"]
    assert set(METRIC_NAMES) <= set(names)
    assert {"key", "seed", "state", "reason", "sample_wall_s", "config"} <= set(names)
    assert all(table.schema.field(n).nullable for n in names)
    rows = table.to_pylist()
    assert {r["seed"] for r in rows} == {7, 8}  # rig.seed of sim3, then one more
    assert {r["compensator.alpha"] for r in rows} == {10.0, 20.0}
    assert len({r["estimator.R"] for r in rows}) == 2 and all(1e-12 <= r["estimator.R"] <= 1e-8 for r in rows)
    assert len({r["key"] for r in rows}) == 16
    assert all(r["state"] == "completed" for r in rows)
    assert all(r["rtt_p50_us"] is None for r in rows)  # a metric no fast simulated run has: null
    # a row holds what the run itself reports for its config
    row = rows[5]
    cfg = RunConfig.model_validate(json.loads(row["config"]))
    assert cfg.compensator.alpha == row["compensator.alpha"] and cfg.rig.seed == row["seed"]
    assert cfg.estimator.R == row["estimator.R"] and cfg.duration == 1.0
    direct = Run(cfg, out_dir=None, record=False).execute()["metrics"]
    for name in ("nrms_pct", "delay_ms", "peak_pct", "tau_hat", "k_hat", "tau_hat_settle_s", "steps"):
        assert row[name] == pytest.approx(direct[name], rel=1e-12), name


def test_report_recommends_the_best_median_j2_and_draws_the_heat_maps(grid_campaign):
    d, _, proc = grid_campaign
    out = d / "out"
    rows = pq.read_table(last_json(proc)["results"]).to_pylist()
    report = eadc("campaign-report", str(out))
    assert report.returncode == 0, report.stderr
    written = [Path(line) for line in report.stdout.split()]
    assert out / "report.md" == written[-1]
    heat = out / "j2_compensator.alpha__estimator.discretisation.png"
    assert heat in written and (out / "tau_error_compensator.alpha__estimator.discretisation.png") in written
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in written[:-1])
    # the best median J2 over seeds, computed here from the Parquet rows alone
    by_point = {}
    for r in rows:
        by_point.setdefault((r["compensator.alpha"], r["estimator.discretisation"], r["estimator.R"]), []).append(
            r["nrms_pct"])
    best = min(by_point, key=lambda k: sorted(by_point[k])[0] + sorted(by_point[k])[-1])  # median of two
    text = (out / "report.md").read_text()
    recommended = text.split("## Recommended setting")[1].split("##")[0]
    assert f"`compensator.alpha = {best[0]:.4g}`" in recommended
    assert f"`estimator.discretisation = {best[1]}`" in recommended
    assert f"`estimator.R = {best[2]:.4g}`" in recommended
    j2 = sorted(by_point[best])
    assert f"spread {j2[0]:.3g} - {j2[-1]:.3g} %" in recommended


def test_rerun_reuses_and_a_larger_grid_runs_only_the_new_samples(grid_campaign):
    d, spec, _ = grid_campaign
    again = last_json(eadc("campaign", str(spec), "--out", str(d / "out"), "--json"))
    assert again["ran"] == 0 and again["reused"] == 16
    bigger = write(d / "bigger.toml", SPEC.format(alphas="[10.0, 20.0, 50.0]"))
    grown = last_json(eadc("campaign", str(bigger), "--out", str(d / "out"), "--workers", "2", "--json"))
    assert grown["samples"] == 24 and grown["ran"] == 8 and grown["reused"] == 16
    rows = pq.read_table(grown["results"]).to_pylist()
    assert len(rows) == 24 and len({r["key"] for r in rows}) == 24
    assert sum(r["compensator.alpha"] == 50.0 for r in rows) == 8


def test_failed_and_aborted_samples_are_rows_not_a_dead_campaign(tmp_path):
    spec = write(tmp_path / "s.toml", """
preset = "test-c"
keep_files = true
[set]
duration = 1.0
[grid]
"rig.kp" = [800.0, 50000.0]              # 50000 V/m: the simulated servo loop is unstable
"rig.safety.max_error" = [0.05, 1e-5]    # 10 um: the interlock trips at once
""")
    summary = last_json(eadc("campaign", str(spec), "--out", str(tmp_path / "out"), "--workers", "1", "--json"))
    assert summary["samples"] == 4 and summary["ran"] == 4 and summary["failed"] == 3
    rows = {(r["rig.kp"], r["rig.safety.max_error"]): r for r in pq.read_table(summary["results"]).to_pylist()}
    assert rows[(800.0, 0.05)]["state"] == "completed"
    tripped = rows[(800.0, 1e-5)]
    assert tripped["state"] == "aborted" and "interlock" in tripped["reason"]
    assert tripped["safe_state_steps"] > 0
    for max_error in (0.05, 1e-5):
        bad = rows[(50000.0, max_error)]
        assert bad["state"] == "failed" and "unstable" in bad["reason"] and bad["nrms_pct"] is None
        assert bad["recording"] is None  # refused before anything moved: no file
    # keep_files: the runs that started left their recordings, finished, under DIR/runs
    for key, state in (((800.0, 0.05), "completed"), ((800.0, 1e-5), "aborted")):
        path = Path(rows[key]["recording"])
        assert path.parent == (tmp_path / "out" / "runs").resolve()
        assert recording.load(path).state == state
    report = eadc("campaign-report", str(tmp_path / "out"))
    assert report.returncode == 0, report.stderr
    text = (tmp_path / "out" / "report.md").read_text()
    assert "`rig.kp = 800`, `rig.safety.max_error = 0.05`" in text  # the only point that never aborted
    assert "1 of 4 points had no diverged sample" in text


def test_a_killed_campaign_resumes_with_the_samples_not_yet_done(tmp_path):
    spec = write(tmp_path / "s.toml", """
preset = "case1"
repeats = 3
[set]
duration = 1.0
[grid]
"compensator.alpha" = [5.0, 8.0, 10.0, 12.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0]
"estimator.R" = [1e-11, 1e-10, 1e-9, 1e-8]
""")
    out = tmp_path / "out"
    results = out / "results.parquet"
    child = subprocess.Popen([sys.executable, "-m", "engine.cli", "campaign", str(spec), "--out", str(out),
                              "--workers", "2", "--json"], env=ENV, cwd=ROOT, start_new_session=True,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not results.exists() and child.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        os.killpg(child.pid, signal.SIGKILL)  # the campaign and its cluster's workers
        child.wait()
    assert child.returncode == -signal.SIGKILL, "the campaign ended before it could be killed"
    kept = pq.read_table(results).num_rows  # the file a kill leaves is whole
    assert 0 < kept < 120
    assert not list(out.glob(".*.tmp"))
    resumed = last_json(eadc("campaign", str(spec), "--out", str(out), "--workers", "2", "--json"))
    assert resumed["reused"] == kept and resumed["ran"] == 120 - kept
    rows = pq.read_table(results).to_pylist()
    assert len(rows) == 120 and len({r["key"] for r in rows}) == 120


def test_campaign_through_a_remote_scheduler_on_a_rehearsed_rig(tmp_path):
    """`dask scheduler` and `dask worker` as child processes on 127.0.0.1; the
    spec rehearses on the rig of a recording, which the worker never opens."""
    proc = eadc("run", "--preset", "test-c", "--set", "duration=4", "--out", str(tmp_path / "rec"), "--quiet", "--json")
    recording = Path(last_json(proc)["recording"])
    sched_file = tmp_path / "scheduler.json"
    work = tmp_path / "worker-cwd"
    work.mkdir()
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sched_file)], env=ENV, cwd=work,
                              start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", "--scheduler-file", str(sched_file),
                                       "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                                       "--no-dashboard"], env=ENV, cwd=work, start_new_session=True,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        spec = write(tmp_path / "s.toml", f"""
preset = "sim3"
rehearse = "rec/{recording.name}"
[set]
duration = 1.0
[grid]
"compensator.alpha" = [10.0, 20.0]
""")
        summary = last_json(eadc("campaign", str(spec), "--out", str(tmp_path / "out"), "--scheduler", address,
                                 "--json", timeout=300))
        rows = pq.read_table(summary["results"]).to_pylist()
        # every sample ran in the process the `dask worker` child started (its nanny's child)
        pids = {int(r["worker"].rsplit(":", 1)[1]) for r in rows}
        parents = {int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1]) for pid in pids}
        assert parents == {procs[1].pid}
    finally:
        for p in procs:
            os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    assert summary["ran"] == 2 and summary["failed"] == 0
    for r in rows:
        cfg = json.loads(r["config"])
        assert cfg["rig"]["kind"] == "identified" and cfg["rig"]["model"]["source"] == recording.name
        assert r["tau_true"] == pytest.approx(cfg["rig"]["model"]["den"][0], rel=0.05)
    identified = json.loads((tmp_path / "out" / "identified.json").read_text())
    assert identified["recording"] == str(recording) and identified["fit"]["chosen"] == "first-order"


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    spec = write(tmp_path / "s.toml", 'preset = "sim3"\n[set]\nduration = 0.5\n')
    proc = eadc("campaign", str(spec), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9")
    assert proc.returncode == 1 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in proc.stderr
    assert "dask scheduler" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("text, message", [
    ('preset = "sim3"\n[set]\n"rig.kind" = "openfresco-tcp"\n', "network rig"),
    ('preset = "sim3"\n[grid]\n"rig.kind" = ["first-order", "openfresco-tcp"]\n', "never move a real rig"),
    ('preset = "sim3"\n[grid]\n"compensator.alpha" = [10.0, 0.5]\n', r'(?s)"compensator.alpha": 0.5.*greater than 1'),
    ('preset = "sim3"\nrepeat = 2\n', "unknown key.*repeat"),
    ('preset = "sim3"\n[set]\nmode = "realtime"\n', "fast mode"),
    ('preset = "sim3"\n[random]\nn = 3\n"estimator.R" = { log_uniform = [0.0, 1e-8] }\n', "0 < lo < hi"),
    ('preset = "sim3"\n[grid]\n"compensator.alpha" = 10.0\n', "non-empty list"),
    ('preset = "sim3"\n[grid]\n"estimator.R_scale" = [2.0]\n', "applies to a tuple key"),
    ('preset = "sim9"\n', "unknown"),
])
def test_a_bad_spec_is_refused_before_anything_runs(tmp_path, text, message):
    with pytest.raises(SpecError, match=message):
        import tomllib

        plan(parse_spec(tomllib.loads(text)))


def test_cli_refuses_a_network_rig_and_writes_nothing(tmp_path):
    spec = write(tmp_path / "s.toml", 'preset = "test-c"\n[set]\n"rig.kind" = "openfresco-tcp"\n')
    proc = eadc("campaign", str(spec), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert "campaigns are simulation only" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_scale_keys_tuples_presets_and_seeds_in_the_plan():
    import tomllib

    spec = parse_spec(tomllib.loads("""
repeats = 3
[grid]
preset = ["sim1", "sim3"]
"estimator.Q_scale" = [1.0, 100.0]
"estimator.P0" = [[1e-6, 1e-4, 1e-2], [1e-6, 1e-3, 1e-1]]
"""))
    samples = plan(spec)
    assert len(samples) == 2 * 2 * 2 * 3 and len({s.key for s in samples}) == len(samples)
    for s in samples:
        base = build_config(s.point["preset"])
        assert s.config["estimator"]["Q"] == pytest.approx([q * s.point["estimator.Q_scale"] for q in base.estimator.Q])
        assert s.config["estimator"]["P0"] == s.point["estimator.P0"]
        assert s.config["mode"] == "fast"
    assert sorted({s.seed for s in samples if s.point["preset"] == "sim3"}) == [7, 8, 9]
    # a larger n keeps the first draws; the keys are those of the same configs
    small = plan(parse_spec(tomllib.loads('preset = "sim3"\n[random]\nn = 3\nseed = 4\n"rig.tau" = { uniform = [0.01, 0.05] }')))
    large = plan(parse_spec(tomllib.loads('preset = "sim3"\n[random]\nn = 5\nseed = 4\n"rig.tau" = { uniform = [0.01, 0.05] }')))
    assert [s.key for s in small] == [s.key for s in large[:3]]


def test_divergence_rules():
    cfg = json.dumps(build_config("sim3").model_dump(mode="json"))
    ok = {"state": "completed", "nrms_pct": 2.0, "tau_hat": 0.025, "k_hat": 0.97, "config": cfg}
    assert diverged(ok, 2.0) is None
    assert diverged({**ok, "state": "aborted"}, 2.0) == "aborted"
    assert "tau_hat at its floor" == diverged({**ok, "tau_hat": 1e-3}, 2.0)  # estimator.tau_floor of sim3
    assert "k_hat at its floor" == diverged({**ok, "k_hat": 0.01}, 2.0)
    assert "3x" in diverged({**ok, "nrms_pct": 6.5}, 2.0)
    assert diverged({**ok, "nrms_pct": 5.9}, 2.0) is None
    rows = [{**ok, "p": 1, "nrms_pct": v} for v in (1.0, 1.1, 1.2, 4.0)] + [{**ok, "p": 2, "nrms_pct": 3.0}]
    points = {p["values"]["p"]: p for p in summarise(rows, ["p"])}
    assert points[1]["j2_median"] == pytest.approx(1.15) and points[1]["diverged"] == 1
    assert points[2]["diverged"] == 0 and points[2]["n"] == 1


def test_metric_names_cover_every_metric_a_run_reports():
    for preset, sets in (("sim3", ["duration=1"]), ("case1", ["duration=1"])):
        metrics = Run(build_config(preset, sets=sets), out_dir=None, record=False).execute()["metrics"]
        assert set(metrics) <= set(METRIC_NAMES), set(metrics) - set(METRIC_NAMES)
    # every metric name written in the code that makes them (engine.run's life and outcome, metrics.compute)
    source = "".join((ROOT / "engine" / name).read_text() for name in ("run/life.py", "run/outcome.py", "metrics.py"))
    written = set(re.findall(r'(?:metrics|out)\["(\w+)"\] =', source)) - {"t"}
    written |= {f"{name}_settle_s" for name in ("tau_hat", "k_hat")}
    assert written and written <= set(METRIC_NAMES), written - set(METRIC_NAMES)


def test_eadc_run_does_not_import_the_campaign_libraries():
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "engine.cli", "run", "--preset", "sim3",
                           "--no-record", "--quiet", "--set", "duration=0.2"], capture_output=True, text=True,
                          env=ENV, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    imported = {line.split("|")[-1].strip().split(".")[0] for line in proc.stderr.splitlines() if "|" in line}
    assert "engine" in imported
    assert not imported & {"dask", "distributed", "pyarrow", "tqdm"}


def test_results_are_streamed_to_the_file_not_held(tmp_path):
    """The store holds only the rows since its last flush (and each key's
    state); every flush leaves the whole file, old rows first, a column
    whose type a later spec widened cast, a column it lacks null."""
    import pyarrow as pa

    from engine.campaign.store import ResultsStore

    path = tmp_path / "results.parquet"
    store = ResultsStore(path, {"compensator.alpha": pa.int64()}, {"spec": "a"})
    for i in range(250):
        store.add({"key": f"k{i}", "state": "completed" if i % 5 else "failed", "compensator.alpha": i,
                   "config": "{}" * 100})
        if i % 50 == 49:
            store.flush()
            assert store.pending == []
    assert pq.read_table(path).column("key").to_pylist() == [f"k{i}" for i in range(250)]
    again = ResultsStore(path, {"compensator.alpha": pa.float64(), "rig.tau": pa.float64()}, {"spec": "b"})
    assert again.pending == [] and again.done() == {f"k{i}" for i in range(250)}
    assert again.failed(["k0", "k1", "k5", "nope"]) == 2
    again.add({"key": "new", "state": "completed", "compensator.alpha": 2.5, "rig.tau": 0.01})
    again.flush()
    table = pq.read_table(path)
    assert table.schema.field("compensator.alpha").type == pa.float64()
    rows = table.to_pylist()
    assert len(rows) == 251 and rows[3]["compensator.alpha"] == 3.0 and rows[3]["rig.tau"] is None
    assert rows[-1] == {**rows[-1], "key": "new", "compensator.alpha": 2.5, "rig.tau": 0.01}

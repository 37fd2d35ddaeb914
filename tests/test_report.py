"""Report figures of runs that ended early (item 6): every figure that
applies is drawn, and says where and why the run ended and what it cannot
show, instead of failing (it used to be a 500 from the server)."""
from __future__ import annotations

import numpy as np
import pytest

from engine import report
from engine.config import RunConfig
from engine.presets import build_config
from engine.recording import RecordingWriter, load, load_every
from engine.run import Run

PNG = b"\x89PNG\r\n\x1a\n"
# the OpenAPI example before it had a ramp, on the paper's algorithm (no rate
# limit on the compensator's estimates): the command rate trips at step 3
ABORTS_AT_3 = {"duration": 5, "excitation": {"kind": "sine", "frequency": 1.0},
               "compensator": {"max_adapt_rate": 0}, "estimator": {"min_excitation": 0}}


def titles(fig) -> str:
    return "\n".join(ax.get_title() for ax in fig.axes) + "\n".join(t.get_text() for ax in fig.axes for t in ax.texts)


@pytest.fixture(scope="module")
def aborted(tmp_path_factory):
    run = Run(RunConfig.model_validate(ABORTS_AT_3), out_dir=tmp_path_factory.mktemp("rec"))
    status = run.execute()
    assert status["state"] == "aborted" and status["metrics"]["test_steps"] == 3
    return load(run.path)


def test_a_run_aborted_at_step_3_gets_every_figure_saying_why(aborted):
    for name in report.available(aborted):
        assert report.render(aborted, name).startswith(PNG), name
        assert "aborted at step 3 of 5000: interlock: command rate" in titles(report.draw(aborted, name)), name
    text = titles(report.draw(aborted, "tracking"))
    assert "no tracking metrics: the run ended at step 3 (0.003 s), before metrics_start = 2 s" in text
    assert "NRMS" not in text


@pytest.mark.slow
def test_a_run_stopped_before_its_first_step(tmp_path):
    run = Run(build_config("case1", sets=["duration=1"]), out_dir=tmp_path)
    run.stop("stopped before it began")
    assert run.execute()["state"] == "stopped"
    rec = load(run.path)
    assert set(report.available(rec)) == {"estimates", "tracking", "r-y", "d-y", "F-y", "accelerations"}
    for name in report.available(rec):
        assert report.render(rec, name).startswith(PNG), name
        assert "stopped at step 0 of 10000: stopped before it began" in titles(report.draw(rec, name))


def test_a_recording_without_a_single_step(tmp_path):
    cfg = build_config("sim3")
    path = tmp_path / "empty.mcap"
    writer = RecordingWriter(path, run_id="empty", config=cfg.model_dump(mode="json"),
                             info={"run_id": "empty", "preset": "sim3"}, substructure=False, timing=False)
    writer.close("failed", "OSError: [Errno 28] No space left on device", {"steps": 0})
    rec = load(path)
    assert rec.n_steps == 0
    for name in report.available(rec):
        fig = report.draw(rec, name)
        assert "nothing to draw: the run recorded no step" in titles(fig), name
        assert "failed at step 0 of 10000: OSError" in titles(fig)
        assert report.render(rec, name).startswith(PNG)


def test_a_completed_run_shows_its_metrics(tmp_path):
    run = Run(build_config("sim3", sets=["duration=4"]), out_dir=tmp_path)
    status = run.execute()
    text = titles(report.draw(load(run.path), "tracking"))
    assert f"NRMS {status['metrics']['nrms_pct']:.2f} %, delay {status['metrics']['delay_ms']:.2f} ms" in text
    assert "step" not in text.split("\n", 1)[0] and "completed" not in text


@pytest.mark.slow
def test_figures_read_every_mth_step_chunk_by_chunk_and_match_those_of_the_whole_file(tmp_path):
    """A figure draws at most 20,000 points: it reads only the steps it
    draws (``load_every``), chunk by chunk, so a run of any length takes one
    chunk's memory; the PNG is the very one drawn from every step."""
    from mcap.reader import make_reader

    run = Run(build_config("case1", sets=["duration=5"]), out_dir=tmp_path)
    assert run.execute()["state"] == "completed"
    with run.path.open("rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) > 1
    full = load(run.path)
    for every in (7, 2):   # 7 divides no chunk's length: the steps kept run across chunk starts
        thin = load_every(run.path, every)
        assert thin.n_steps == full.n_steps == 50_000 and thin.signals.keys() == full.signals.keys()
        for name, values in full.signals.items():
            np.testing.assert_array_equal(thin.signals[name], values[::every], err_msg=name)
    assert report.load_for_figures(run.path).signals["t"].size == 25_000     # every 2nd of 50,000
    for name in report.available(full):
        assert report.render_figure(run.path, name) == report.render(full, name), name


@pytest.mark.parametrize("rig,has_f_y", [
    ({"kind": "first-order"}, False), ({}, False), ({"kind": "servo-hydraulic"}, True), ({"kind": "benchmark"}, True),
    ({"kind": "identified", "model": {"num": [1.0], "den": [0.02, 1.0]}}, False),      # F = 0: nothing to draw
    ({"kind": "identified", "model": {"num": [1.0], "den": [0.02, 1.0], "specimen_stiffness": 1e5}}, True),
])
def test_the_force_diagram_is_offered_where_the_rig_measures_a_force(rig, has_f_y):
    """The same rule as the live view's and the compare view's (engine.rigs.reports_force)."""
    assert ("F-y" in report.figures_for({"rig": rig}, substructure=False)) == has_f_y


def test_a_run_of_two_actuators_gets_each_actuator_and_the_dofs_drawn(tmp_path):
    """A maRTHS run: the actuators and dofs figures, their curves the
    recorded ones (both actuators, X and theta in mm and mrad), titled with
    the benchmark's criteria; a one-actuator run is not offered them."""
    run = Run(build_config("marths", sets=["duration=1"]), out_dir=tmp_path)
    status = run.execute()
    rec = load(run.path)
    assert {"actuators", "dofs"} <= set(report.available(rec))
    assert "actuators" not in report.figures_for(build_config("sim3").model_dump(mode="json"), False)
    fig = report.draw(rec, "actuators")
    m = status["metrics"]
    assert f"J2_1 {m['J2_1']:.3g} %, J2_2 {m['J2_2']:.3g} %, sync {m['sync']:.3g} samples" in titles(fig)
    curves = {ln.get_label(): ln.get_ydata() for ax in fig.axes for ln in ax.lines}
    np.testing.assert_array_equal(curves["y2 measured"], rec.signals["y_2"] * 1e3)
    np.testing.assert_array_equal(curves["d1 target"], rec.signals["d"] * 1e3)
    curves = {ln.get_label(): ln.get_ydata() for ax in report.draw(rec, "dofs").axes for ln in ax.lines}
    np.testing.assert_array_equal(curves["theta imposed"], rec.signals["theta"] * 1e3)
    np.testing.assert_array_equal(curves["X asked for"], rec.signals["X_target"] * 1e3)
    written = report.write_report(run.path, tmp_path / "report")
    assert {p.name for p in written} >= {f"{rec.run_id}-actuators.png", f"{rec.run_id}-dofs.png"}
    assert all(p.read_bytes().startswith(PNG) for p in written)

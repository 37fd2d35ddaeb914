"""engine.run as a package (issue 16): the drain owns the recording, the
realtime percentiles are one computation for the health and the metrics,
the engine alone decides when a run is final (the service reads it), and
"is this rig simulated" has one answer per rig kind.

Real runs, real MCAP files read back with engine.recording, the server's
services in-process (no socket is needed to see what the service reads)."""
from __future__ import annotations

import errno

import numpy as np
import pytest

from engine import recording
from engine.presets import build_config
from engine.rigs import is_simulated, make_rig
from engine.rigs.openfresco import OpenFrescoRig
from engine.run import Run, config_plan
from engine.run.health import WINDOW_S

NO_WATCHDOG = ["max_consecutive_overruns=0", "max_overrun_fraction=1"]
IDENTIFIED = {"kind": "identified", "model": {"num": [1.0], "den": [0.02, 1.0]}}


class PythonRig:
    """A simulated rig seen only through the Rig protocol: it has no
    ``simulated`` attribute, so the run takes it as one that may be real
    (round trip measured, the engine's Python loop)."""

    def __init__(self, cfg):
        self._rig = make_rig(cfg.rig, cfg.dt)

    def read(self):
        return self._rig.read()

    def write(self, r):
        self._rig.write(r)

    def close(self):
        self._rig.close()


# --- the drain owns the recording ------------------------------------------

class FailingWriter(recording.RecordingWriter):
    """The real writer, whose third block meets a full disk; it logs every
    call the run makes after that."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.blocks = 0
        self.failed = False
        self.after_failure: list[str] = []
        self.closes: list[tuple] = []
        FailingWriter.last = self

    def write_block(self, rows):
        if self.failed:
            self.after_failure.append("write_block")
        self.blocks += 1
        if self.blocks == 3:
            self.failed = True
            raise OSError(errno.ENOSPC, "No space left on device")
        super().write_block(rows)

    def write_event(self, *args, **kwargs):
        if self.failed:
            self.after_failure.append("write_event")
        super().write_event(*args, **kwargs)

    def tick(self):
        if self.failed:
            self.after_failure.append("tick")
        super().tick()

    def close(self, state, reason=None, metrics=None, **kwargs):
        self.closes.append((state, reason))
        return super().close(state, reason, metrics, **kwargs)


def test_a_failed_write_is_the_drains_state_recorded_once_and_the_run_ends_in_its_safe_state(tmp_path,
                                                                                              monkeypatch):
    monkeypatch.setattr(recording, "RecordingWriter", FailingWriter)
    cfg = build_config("sim3", sets=["duration=3", "rig.safety.hold_time=0.05", "rig.safety.ramp_time=0.2"])
    # a small ring: a fast run waits for the drain, so the file gets many blocks
    run = Run(cfg, out_dir=tmp_path, run_id="full", ring_capacity=256, keep_signals=True)
    status = run.execute()
    writer = FailingWriter.last
    assert status["state"] == "failed" and status["verdict"] == "failed" and status["cause"] == "recording-write"
    assert status["reason"] == "the recording could not be written: [Errno 28] No space left on device"
    # recorded once: the file closed once, as failed, and nothing written to it after the error
    assert writer.closes == [("failed", status["reason"])]
    assert writer.after_failure == []
    # the rig went through its safe state to rest, and the run drained every step of it
    kinds = [e["kind"] for e in status["events"]]
    assert "safe-state" in kinds
    m = status["metrics"]
    assert m["safe_state_steps"] > 0 and m["steps"] == m["test_steps"] + m["safe_state_steps"] == status["steps"]
    assert run.kept["r"][-1] == pytest.approx(cfg.rig.safety.rest_position, abs=1e-12)
    # the file holds what was flushed before the error, and says how it ended
    summary = recording.summary(tmp_path / "full.mcap", verify=False)
    assert summary["state"] == "failed" and summary["reason"] == status["reason"]
    assert 0 < summary["n_steps"] < status["steps"]


def test_a_metric_that_raises_costs_the_run_neither_its_end_nor_its_file(tmp_path, monkeypatch):
    """A fault in a criterion (once a NaN trip's finddelay on a maRTHS run)
    after the rig is at rest: the run still ends with its own state, its
    file is finished with every step and the end record, and an event
    says why the metrics are missing; the timing metrics are kept."""
    from engine.run import outcome

    def broken(*args, **kwargs):
        raise ValueError("attempt to get argmin of an empty sequence")

    monkeypatch.setattr(outcome, "run_metrics", broken)
    status = Run(build_config("sim3", sets=["duration=0.3"]), out_dir=tmp_path, run_id="m").execute()
    assert status["state"] == "completed" and status["verdict"] == "completed", status["reason"]
    said = [e for e in status["events"] if e["kind"] == "metrics"]
    assert len(said) == 1 and said[0]["message"].startswith(
        "the run's metrics could not be computed (ValueError: attempt to get argmin"), said
    assert "nrms_pct" not in status["metrics"] and status["metrics"]["wall_s"] > 0
    summary = recording.summary(tmp_path / "m.mcap")
    assert summary["state"] == "completed" and summary["n_steps"] == status["steps"] == 300
    assert [e["kind"] for e in recording.load(tmp_path / "m.mcap").events if e["kind"] == "metrics"] == ["metrics"]


# --- percentiles once ---------------------------------------------------------

def test_a_short_runs_health_and_metrics_are_one_set_of_percentiles(tmp_path):
    """A run no longer than the health's window: the health's last word and
    the metrics are the same numbers (lateness of a realtime run, round
    trip of a rig that may be real)."""
    cfg = build_config("sim3", sets=["mode=realtime", "duration=0.3", *NO_WATCHDOG])
    assert cfg.n_steps * cfg.dt <= WINDOW_S
    status = Run(cfg, out_dir=None, rig=PythonRig(cfg)).execute()
    timing, m = status["timing"], status["metrics"]
    assert status["state"] == "completed"
    for key in ("lateness_p99_us", "rtt_p50_us", "rtt_p99_us"):
        assert timing[key] == m[key], key


def test_the_health_is_the_last_second_and_the_metrics_the_whole_run_of_the_recording(tmp_path):
    """A longer run: the health's percentiles are those of the recording's
    last second of steps, the metrics' those of all its steps."""
    cfg = build_config("sim3", sets=["duration=3"])
    status = Run(cfg, out_dir=tmp_path, run_id="rtt", rig=PythonRig(cfg)).execute()
    rtt = recording.load(tmp_path / "rtt.mcap").signals["rtt"]
    assert status["state"] == "completed" and len(rtt) == cfg.n_steps
    last = rtt[-int(round(WINDOW_S / cfg.dt)):]
    timing, m = status["timing"], status["metrics"]
    assert timing["rtt_p50_us"] == float(np.percentile(last, 50) * 1e6)
    assert timing["rtt_p99_us"] == float(np.percentile(last, 99) * 1e6)
    assert m["rtt_p50_us"] == float(np.percentile(rtt, 50) * 1e6)
    assert m["rtt_p99_us"] == float(np.percentile(rtt, 99) * 1e6)


# --- finality: the engine decides, the service reads -------------------------

def test_the_engine_shows_the_final_state_only_after_the_file_and_the_end_hooks(tmp_path):
    cfg = build_config("sim3", sets=["duration=1"])
    run = Run(cfg, out_dir=tmp_path, run_id="end")
    seen = []
    run.on_end(lambda final: seen.append((final["state"], final["verdict"], run.state, run.final,
                                          recording.summary(run.path, verify=False)["state"])))
    status = run.execute()
    # in the hook: the file finished as completed, the run not yet final for anyone else
    assert seen == [("completed", "completed", "running", False, "completed")]
    assert run.final and status["state"] == run.state == "completed"


def test_the_service_reads_the_engines_final_state(tmp_path):
    from server.services import Services
    from server.settings import Settings

    services = Services.build(Settings(recordings=tmp_path / "rec", campaigns=tmp_path / "camp", viewer=False,
                                       index_sweep_s=0, min_free_mb=0))
    services.start()
    try:
        runs = services.runs
        inside = []
        latch = services.alarms.run_ended

        def run_ended(final):   # the service's end of the run, before the engine shows the final state
            s = runs.status(entry, config=False)
            inside.append((final["state"], s["state"], s["verdict"], entry.run.state, entry.tap.finished,
                           services.recordings.writer_of(entry.run.path)))
            latch(final)

        services.alarms.run_ended = run_ended
        entry = runs.start_run(runs.build_config(preset="sim3", overrides={"duration": 1}))
        runs.wait_started(entry)
        assert entry.done.wait(120)
        # while the service ends the run: not final in its status, as in the engine's; the tap
        # whole and the file handed to the index already
        assert inside == [("completed", "running", "running", "running", True, None)]
        after = runs.status(entry)
        assert after["state"] == entry.run.state == "completed" and after["verdict"] == "completed"
        assert after["recording_id"] == entry.run.id
        # what the run holds to is the run's own, not rebuilt by the service
        assert after["safety"] == entry.run.limits
        assert after["stop_plan"] == entry.run.stop_plan(after["latest"]["r"])
    finally:
        services.close()


# --- "is this rig simulated": one answer per kind ----------------------------

@pytest.mark.parametrize("rig", [{"kind": "first-order"}, {"kind": "servo-hydraulic"}, {"kind": "benchmark"},
                                 IDENTIFIED])
def test_a_simulated_rig_kind_says_so_built_or_not(rig):
    cfg = build_config("sim3", {"rig": rig})
    built = make_rig(cfg.rig, cfg.dt)
    assert built.simulated is True
    assert is_simulated(cfg.rig) is True and is_simulated(cfg.rig.model_dump(mode="json")) is True
    run = Run(cfg, out_dir=None)
    assert run.simulated is True
    # a simulated rig's safe state is computed at once in fast mode, paced in realtime
    assert run.stop_plan()["paced"] is False and config_plan(cfg)["stop_plan"]["paced"] is False
    realtime = build_config("sim3", {"rig": rig, "mode": "realtime"})
    assert config_plan(realtime)["stop_plan"]["paced"] is True


def test_a_network_rig_is_not_simulated_built_or_not():
    cfg = build_config("sim3", {"rig": {"kind": "openfresco-tcp", "host": "127.0.0.1", "port": 7777}})
    assert OpenFrescoRig.simulated is False
    assert is_simulated(cfg.rig) is False and is_simulated(cfg.rig.model_dump(mode="json")) is False
    run = Run(cfg, out_dir=None)   # not built: nothing connects
    assert run.simulated is False
    # a rig that may be real has its safe state paced at dt in every mode
    assert run.stop_plan()["paced"] is True and config_plan(cfg)["stop_plan"]["paced"] is True


def test_a_built_run_answers_from_the_rig_it_built():
    cfg = build_config("sim3", sets=["duration=0.2"])
    run = Run(cfg, out_dir=None, rig=PythonRig(cfg))   # a rig in Python may be real
    assert run.simulated is False and run.stop_plan()["paced"] is True
    run.execute()
    assert run.simulated is False and "rtt_p99_us" in run.metrics
    plain = Run(cfg, out_dir=None)
    plain.execute()
    assert plain.simulated is True and "rtt_p99_us" not in plain.metrics

"""A run with the maRTHS benchmark's two actuators (``rig.kind = marths``,
``engine.marths.run``): the fast-mode trial inside the engine's run, its
interlocks on each actuator, its recording and its criteria (issue 21)."""
from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader

from engine.campaign import parse_spec, run_campaign
from engine import safety
from engine.config import ConfigError
from engine.marths import criteria, plant, trial
from engine.metrics import METRIC_NAMES
from engine.presets import build_config
from engine.recording import load
from engine.recording.layout import step_channels
from engine.run import Run
from engine.signals import make_excitation
from engine.telemetry import N_FIELDS

ROOT = Path(__file__).resolve().parents[1]


def _run(tmp_path, *sets: str, record: bool = True):
    cfg = build_config("marths", {}, ["duration=2", *sets])
    run = Run(cfg, out_dir=tmp_path if record else None, record=record)
    status = run.execute()
    return cfg, run, status


def test_a_marths_run_is_the_fast_mode_trial_to_the_bit(tmp_path):
    """The run (its loop, interlocks, ring and drain around the benchmark's
    step) and ``trial.simulate`` on the same record, plant and noise give
    the same strokes, targets and commands, float for float, and the run's
    J1-J7 are the trial's."""
    cfg, _, status = _run(tmp_path)
    assert status["state"] == "completed", status
    n = cfg.n_steps
    xg = make_excitation(cfg.excitation, cfg.dt, n + 1).xg_dd
    ref = trial.simulate(xg, "coupled", seed=None, noise_seed=123, dt=cfg.dt)
    rec = load(status["recording"])
    s = rec.signals
    assert rec.n_steps == n and rec.actuators == 2
    # row k holds step k's y_k, d_k and r_k; the trial keeps y_k, d_k from k = 1
    # (its sample 0 is the rest before the first reading) and r_k as volts
    y = np.stack((s["y"], s["y_2"]))
    d = np.stack((s["d"], s["d_2"]))
    r = np.stack((s["r"], s["r_2"]))
    assert np.array_equal(y[:, 1:], ref.trial.xa_m[:, 1:n])
    assert np.array_equal(d[:, 1:], ref.trial.xa_t[:, 1:n])
    assert np.array_equal(plant.volts(r.T).T, ref.trial.volts[:, :n])
    assert np.array_equal(np.stack((s["X_target"], s["theta_target"]))[:, 1:], ref.trial.q_num[:, 1:n])
    assert np.array_equal(np.stack((s["tau_hat"], s["tau_hat_2"])), ref.tau_hat[:, :n])
    J = criteria.evaluate(ref.trial)
    m = status["metrics"]
    for name in ("J1", "J2", "J3"):
        assert [m[f"{name}_1"], m[f"{name}_2"]] == J[name]
    for name in ("J5", "J7"):
        assert [m[f"{name}_X"], m[f"{name}_theta"]] == J[name]
    assert m["sync"] == J["sync"][0] and m["realizable"] == 1.0 and m["max_volts"] < 3.8
    assert 0 < m["J2_1"] < 20 and 0 < m["J2_2"] < 20   # the coupled EADC tracks both
    assert "peak_isolator_displacement" not in m


@pytest.mark.slow
def test_a_realtime_run_paces_both_actuators_on_one_schedule(tmp_path):
    """Realtime: the compiled skeleton releases each step at k dt, and one
    step reads, compensates and writes both actuators.  The plant is
    simulated per step, so with the watchdog off (a busy machine may make
    steps late) the strokes and commands are the fast run's, bit for bit."""
    from support.safety import NO_WATCHDOG

    cfg, _, fast = _run(tmp_path / "fast", "duration=1")
    _, _, status = _run(tmp_path / "realtime", "duration=1", "mode=realtime", *NO_WATCHDOG)
    assert status["state"] == "completed", status["reason"]
    a, b = load(fast["recording"]).signals, load(status["recording"]).signals
    for name in ("d", "r", "y", "F", "tau_hat", "d_2", "r_2", "y_2", "F_2", "tau_hat_2", "X", "theta"):
        assert np.array_equal(a[name], b[name], equal_nan=True), name
    # paced at dt: each step is released dt after the one before, or later
    # after a late step (time is never compressed), never earlier
    gap = np.diff(b["t_wall"] - b["lateness"])
    assert abs(np.median(gap) - cfg.dt) < 1e-6 and gap.min() > cfg.dt - 1e-6, (np.median(gap), gap.min())
    assert np.all(b["rtt"] > 0) and np.median(b["rtt"]) < cfg.dt   # the step's own time, within dt


def test_each_actuator_may_have_its_own_alpha(tmp_path):
    """rig.actuators: the bench's offline choice for the coupled EADC (80 for
    actuator 1, 20 for actuator 2, docs/marths.md) in a run is the trial with
    those alphas to the bit, and it puts the actuators in sync (|sync| <= 1
    sample) where the paper's 10 for both leaves them 2 samples apart."""
    own = 'rig.actuators=[{"compensator": {"alpha": 80}}, {"compensator": {"alpha": 20}}]'
    cfg, _, tuned = _run(tmp_path, "duration=4", own)
    _, _, paper = _run(tmp_path, "duration=4", record=False)
    n = cfg.n_steps
    ref = trial.simulate(make_excitation(cfg.excitation, cfg.dt, n + 1).xg_dd, "coupled", alpha=(80.0, 20.0),
                         dt=cfg.dt, with_reference=False)
    s = load(tuned["recording"]).signals
    assert np.array_equal(np.stack((s["y"], s["y_2"]))[:, 1:], ref.trial.xa_m[:, 1:n])
    t, p = tuned["metrics"], paper["metrics"]
    assert abs(t["sync"]) <= 1 < abs(p["sync"]), (t["sync"], p["sync"])
    assert t["J2_1"] < p["J2_1"] and t["J2_2"] < p["J2_2"]


def test_the_recording_has_both_actuators_and_the_dofs_for_the_stock_reader(tmp_path):
    cfg, _, status = _run(tmp_path, "duration=0.5")
    path = status["recording"]
    counts, schemas = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["run"]
    n = cfg.n_steps
    assert counts["/eadc/actuator2"] == counts["/eadc/dofs"] == counts["/eadc/signals"] == n
    assert schemas["/eadc/actuator2"] == "eadc.Actuator2" and schemas["/eadc/dofs"] == "eadc.Dofs"
    assert meta["actuators"] == "2" and json.loads(meta["config"])["rig"]["kind"] == "marths"
    rec = load(path)
    assert set(rec.signals) >= {"d_2", "r_2", "y_2", "F_2", "tau_hat_2", "k_hat_2", "X", "theta"}
    # the imposed DOFs are the coupler's inverse of the measured strokes
    X = (rec.signals["y"] + rec.signals["y_2"]) / 2
    assert np.allclose(rec.signals["X"], X, rtol=0, atol=1e-15)


def test_a_one_actuator_run_keeps_its_rows_channels_and_metadata(tmp_path):
    """The single-actuator layout is what it was: rows N_FIELDS wide, no
    actuator-2 or DOF channel, no "actuators" key in the file."""
    run = Run(build_config("sim3", {}, ["duration=0.2"]), out_dir=tmp_path)
    status = run.execute()
    with open(status["recording"], "rb") as f:
        reader = make_reader(f)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["run"]
    assert topics == {ch.topic for ch in step_channels(False, False)} | {"/eadc/events"}
    assert "actuators" not in meta and load(status["recording"]).actuators == 1
    assert run._drain is not None and run._drain.ring.rows.shape[1] == N_FIELDS


def test_a_trip_of_one_actuator_brings_both_to_rest_on_one_schedule(tmp_path):
    """A stroke limit that an actuator reaches: the run trips on it, holds
    both commands, ramps both to rest together and is aborted.  The ramp is
    planned for the actuator farthest from rest (here the rate limit, not
    ramp_time, sets its length), so neither ramps faster than max_rate."""
    max_rate = 0.1
    cfg, _, status = _run(tmp_path, "duration=4", "rig.safety.max_y=0.0004", "rig.safety.hold_time=0.1",
                            "rig.safety.ramp_time=0", f"rig.safety.max_rate={max_rate}")
    assert status["state"] == "aborted" and "exceeds rig.safety.max_y" in status["reason"], status["reason"]
    trips = [e for e in status["events"] if e["kind"] == "interlock"]
    assert len(trips) == 2 and "0.0004" in trips[0]["message"], trips
    which = int(trips[1]["values"]["actuator"])
    assert trips[1]["message"] == f"the interlock tripped on actuator {which} of 2: every actuator goes to its safe state"
    s = load(status["recording"]).signals
    k0 = status["metrics"]["test_steps"]
    y = s["y"] if which == 1 else s["y_2"]
    assert abs(y[k0]) > 0.0004 and np.all(np.abs(y[:k0]) <= 0.0004)   # that actuator's stroke tripped it
    r = np.stack((s["r"], s["r_2"]))[:, k0:]
    hold = round(0.1 / cfg.dt)
    assert np.all(r[:, :hold] == r[:, :1])                 # both held at their last commands
    assert np.all(r[:, -1] == 0.0) and np.all(r[:, -2] != 0.0)   # at rest on the same, last step
    rate = np.abs(np.diff(r, axis=1)) / cfg.dt
    assert rate.max() <= max_rate * (1 + 1e-9), rate.max()
    assert r.shape[1] - hold >= 4   # the rate limit set the ramp (ramp_time 0)
    assert np.all(np.isnan(s["d"][k0:])) and np.all(np.isnan(s["d_2"][k0:]))


def test_each_actuator_may_have_its_own_ekf_settings(tmp_path):
    """rig.actuators[1].estimator (eadc: one EKF per actuator): actuator 2's
    EKF starts from its own tau0 and weighs its own R, actuator 1's is the
    run's; the run is the trial with those two EKFs, to the bit."""
    cfg, _, status = _run(tmp_path, "compensator.kind=eadc",
                          'rig.actuators=[{}, {"estimator": {"tau0": 0.03, "R": 1e-8}}]')
    assert status["state"] == "completed", status["reason"]
    ests = cfg.rig.estimators(cfg)
    assert (ests[0].tau0, ests[1].tau0, ests[1].R, ests[1].k0) == (0.01, 0.03, 1e-8, cfg.estimator.k0)
    xg = make_excitation(cfg.excitation, cfg.dt, cfg.n_steps + 1).xg_dd
    own = trial.simulate(xg, "eadc", dt=cfg.dt, with_reference=False, est=ests)
    shared = trial.simulate(xg, "eadc", dt=cfg.dt, with_reference=False)   # both at the run's settings
    s = load(status["recording"]).signals
    tau = np.stack((s["tau_hat"], s["tau_hat_2"]))
    assert np.array_equal(tau, own.tau_hat[:, :cfg.n_steps])
    assert not np.array_equal(tau[1], shared.tau_hat[1, :cfg.n_steps])
    assert abs(s["tau_hat_2"][0] - 0.03) < 0.005 and abs(s["tau_hat"][0] - 0.01) < 0.005
    with pytest.raises(ConfigError, match=r"rig.actuators\[1\].estimator: the coupled EKF is one for both"):
        build_config("marths", {}, ['rig.actuators=[{}, {"estimator": {"R": 1e-8}}]'])
    # checked with the run's settings before anything is built, and named by its entry
    with pytest.raises(ConfigError, match=r"rig.actuators.1.estimator: P0 must hold three numbers >= 0 \(actuator 2's"):
        build_config("marths", {}, ["compensator.kind=eadc", 'rig.actuators=[{}, {"estimator": {"P0": [-1, 1, 1]}}]'])


def test_an_actuator_trips_on_its_own_limit_and_says_so(tmp_path):
    """rig.actuators[1].safety.max_y: actuator 2 alone is held to it; the
    run's reason and the interlock's event name that key, not rig.safety's."""
    cfg, run, status = _run(tmp_path, 'rig.actuators=[{}, {"safety": {"max_y": 2e-5}}]')
    assert status["state"] == "aborted"
    says = "exceeds rig.actuators[1].safety.max_y = 2e-05 m"
    assert says in status["reason"], status["reason"]
    trips = [e["message"] for e in status["events"] if e["kind"] == "interlock"]
    assert says in trips[0] and trips[1].startswith("the interlock tripped on actuator 2 of 2"), trips
    k0 = status["metrics"]["test_steps"]
    s = load(status["recording"]).signals
    assert abs(s["y_2"][k0]) > 2e-5 and np.all(np.abs(s["y_2"][:k0]) <= 2e-5)
    # each actuator's interlocks: its own limits over rig.safety's, never the other's
    par = [safety.make_par(cfg.rig.actuator_rig(i), cfg.dt) for i in range(2)]
    assert par[0][safety.MAX_Y] == cfg.rig.stroke and par[1][safety.MAX_Y] == 2e-5


def test_the_shared_safe_state_ramps_no_faster_than_the_lowest_own_rate(tmp_path):
    """Actuator 1's own max_rate 0.2 m/s (rig.safety's is 10): a trip of
    rig.safety.max_y ramps both to rest no faster than 0.2 m/s, over
    several steps, where rig.safety's rate alone takes one step of 0.48 m/s."""
    cfg, _, status = _run(tmp_path, "duration=4", 'rig.actuators=[{"safety": {"max_rate": 0.2}}, {}]',
                          "rig.safety.max_y=0.0004", "rig.safety.hold_time=0.05", "rig.safety.ramp_time=0")
    assert status["state"] == "aborted" and "exceeds rig.safety.max_y" in status["reason"], status["reason"]
    s = load(status["recording"]).signals
    k0 = status["metrics"]["test_steps"]
    r = np.stack((s["r"], s["r_2"]))[:, k0:]
    ramp = np.abs(np.diff(r[:, round(0.05 / cfg.dt):], axis=1)) / cfg.dt
    assert ramp.max() <= 0.2 * (1 + 1e-9) and ramp.shape[1] >= 2, (ramp.max(), ramp.shape)
    assert np.all(r[:, -1] == cfg.rig.safety.rest_position)


def test_a_stop_request_takes_both_actuators_to_rest(tmp_path):
    cfg = build_config("marths", {}, ["duration=3", "rig.safety.hold_time=0.05", "rig.safety.ramp_time=0.2"])
    run = Run(cfg, out_dir=tmp_path)
    run.subscribe(lambda block: run.stop("operator") if block[-1, 0] > 1.0 else None)
    status = run.execute()
    assert status["state"] == "stopped", status
    s = load(status["recording"]).signals
    assert s["r"][-1] == cfg.rig.safety.rest_position and s["r_2"][-1] == cfg.rig.safety.rest_position
    assert status["metrics"]["test_steps"] < cfg.n_steps


_LOADED_IN_THE_CLOCK = """
import sys
import numba
from engine.presets import build_config
from engine.run import Run, life
from engine.marths import run as marths_run

def loaded():
    # every compiled kernel of the engine's modules, with each signature it has loaded
    return {(m.__name__, name, sig) for m in list(sys.modules.values()) if getattr(m, "__name__", "").startswith("engine")
            for name, f in vars(m).items() if isinstance(f, numba.core.registry.CPUDispatcher) for sig in f.signatures}

seen = {}
warm, steps = life.warm, marths_run.steps
life.warm = lambda p, dt: (warm(p, dt), seen.setdefault("warm", loaded()))
marths_run.steps = lambda p, ring: (steps(p, ring), seen.setdefault("steps", loaded()))
status = Run(build_config("marths", {}, sys.argv[1:])).execute()
assert status["state"] == "aborted", status["reason"]
print(sorted(map(str, seen["steps"] - seen["warm"])))
"""


def test_every_kernel_a_step_calls_is_loaded_before_the_clock_starts():
    """A kernel first called in a step (the interlocks', the coupled EKF's,
    the safe state's on a trip) is loaded there, or on a fresh machine
    compiled, and holds the loop seconds late: ``warm`` loads them all
    before the clock starts.  Counted in a new process, where nothing is
    loaded yet, over a run that trips and ramps to rest."""
    proc = subprocess.run([sys.executable, "-c", _LOADED_IN_THE_CLOCK, "duration=1", "rig.safety.max_y=0.0002",
                           "rig.safety.hold_time=0.05", "rig.safety.ramp_time=0.05"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[]", f"loaded inside the loop's clock: {proc.stdout}"


@pytest.mark.parametrize("sets, says", [
    (["rig.kind=first-order", "substructure.kind=none", "excitation.kind=sine"],
     "compensator.kind = coupled compensates several actuators together"),
    (["compensator.kind=ats"], "compensator.kind = ats drives one actuator"),
    (["substructure.kind=mdof"], "substructure.mass is required"),
    (["compensator.kind=eadc", "compensator.inverse=exact"], "the eadc compensator is eq. (19) per actuator"),
    (["rig.max_velocity=0.5"], "rig.max_velocity is not checked by a maRTHS run"),
    (['rig.actuators=[{"compensator": {"alpha": 80}}]'], "rig.actuators has 1 entry: give one per actuator"),
    (["compensator.kind=none", 'rig.actuators=[{"compensator": {"alpha": 80}}, {}]'],
     "compensator.kind = none has no alpha"),
])
def test_what_a_marths_run_cannot_be_is_refused_by_name(sets, says):
    with pytest.raises((ConfigError, ValueError), match=None) as exc:
        build_config("marths", {}, sets)
    assert says in str(exc.value), str(exc.value)


def test_the_marths_substructure_needs_the_marths_rig():
    with pytest.raises(ValueError) as exc:
        build_config("case1", {}, ["substructure.kind=marths"])
    assert "substructure.kind = marths is loaded at its interface by two actuators" in str(exc.value)


@pytest.mark.slow
def test_a_campaign_over_plant_draws_tabulates_the_benchmarks_criteria(tmp_path):
    """The bench's shape as a campaign: compensators x uncertain plant draws,
    one row each with the benchmark's criteria, each the metrics of the run
    of its config; a campaign's repeats count up the noise seed, not the draw."""
    spec = parse_spec(tomllib.loads("""
preset = "marths"
[set]
duration = 1.5
[grid]
"compensator.kind" = ["none", "coupled"]
"rig.seed" = [1, 2]
"""))
    run_campaign(spec, tmp_path / "c", workers=1)
    rows = pq.read_table(tmp_path / "c" / "results.parquet").to_pylist()
    assert len(rows) == 4 and all(r["state"] == "completed" for r in rows), rows
    by = {(r["compensator.kind"], r["rig.seed"]): r for r in rows}
    for draw in (1, 2):
        none, coupled = by["none", draw], by["coupled", draw]
        assert coupled["J2_1"] < none["J2_1"] and coupled["J2_2"] < none["J2_2"], (none, coupled)
        assert none["seed"] == coupled["seed"] == 123 and none["realizable"] == coupled["realizable"] == 1.0
    row = by["coupled", 2]
    m = Run(build_config(None, json.loads(row["config"])), out_dir=None, record=False).execute()["metrics"]
    assert all(row[k] == m[k] for k in ("J1_1", "J2_1", "J2_2", "J7_X", "sync", "max_volts"))
    assert set(m) <= set(METRIC_NAMES), set(m) - set(METRIC_NAMES)   # every criterion has its column


def test_the_inter_actuator_delay_is_live_each_second_as_the_criteria_give_it_on_the_file(tmp_path):
    """The run's latest values carry ``sync`` (actuator 2's delay to its
    target minus actuator 1's, samples) over each second of the test as it
    runs; every value seen equals criteria.finddelay on that second of the
    recorded d and y of both actuators, and the last is the last whole second's."""
    cfg = build_config("marths", {}, ["duration=4"])
    run = Run(cfg, out_dir=tmp_path)
    seen = {}

    def look(block):
        latest = run.status()["latest"]
        if "sync" in latest:
            seen[latest["sync_t"]] = latest
    run.subscribe(look)
    status = run.execute()
    assert status["state"] == "completed", status["reason"]
    s = load(status["recording"]).signals
    w = round(1 / cfg.dt)
    assert sorted(seen) == [pytest.approx(j * w * cfg.dt) for j in range(1, len(seen) + 1)] and len(seen) >= 3
    for t, latest in seen.items():
        end = round(t / cfg.dt)
        rows = slice(end - w + 1, end + 1)
        d1 = criteria.finddelay(s["d"][rows], s["y"][rows])
        d2 = criteria.finddelay(s["d_2"][rows], s["y_2"][rows])
        assert (latest["delay_1"], latest["delay_2"], latest["sync"]) == (d1, d2, d2 - d1), t
    assert status["latest"]["sync_t"] == pytest.approx((cfg.n_steps - 1) // w * w * cfg.dt)


def test_measured_feedback_in_process_is_the_frame_models():
    """In process the actuators' forces are the frame model's share of its
    restoring force (J^-T f), so rig.feedback = measured gives back J^T F =
    f: the same targets as the default to rounding, not bit for bit."""
    s = {}
    for feedback in ("model", "measured"):
        cfg = build_config("marths", {}, ["duration=0.5", f"rig.feedback={feedback}"])
        status = Run(cfg, out_dir=None, record=False).execute()
        assert status["state"] == "completed", status["reason"]
        s[feedback] = status["metrics"]
    for key in ("J2_1", "J2_2", "J7_X", "J7_theta"):
        assert s["measured"][key] == pytest.approx(s["model"][key], rel=1e-9), key

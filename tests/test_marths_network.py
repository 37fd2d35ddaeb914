"""The maRTHS plant over OpenFresco's generic TCP protocol with vectors:
``eadc rig-emulator --marths`` in its own process, the benchmark's trial
driving it through ``engine.marths.remote.RemotePlant`` (issue 21, item 7)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from engine.cli import main as eadc
from engine.marths import frame, geometry, plant, trial
from engine.marths.remote import RemotePlant
from engine.recording import load
from engine.rigs.openfresco import OpenFrescoError, OpenFrescoRig
from engine.signals.synthetic import synthetic_accelerogram
from support.emulators import started

SECONDS = 2.0
ROOT = Path(__file__).resolve().parents[1]


def _ground_motion() -> np.ndarray:
    """The engine's own synthetic record at the plant's dt (no PEER file
    needed), at 0.12 g, about the benchmark's 0.4 x El Centro."""
    return synthetic_accelerogram(3, duration=SECONDS, dt=plant.DT, pga_g=0.12).acc


def test_the_trial_over_the_network_gives_the_in_process_strokes_to_the_bit(tmp_path):
    """Draw 3 of the plant with noise seed 130 in the emulator, and in
    process: every stroke, target, volt and estimate is the same float, the
    emulator received every command of both actuators, and the forces it
    replies are the frame's restoring force shared by the coupler."""
    xg = _ground_motion()
    local = trial.simulate(xg, "coupled", seed=3, noise_seed=130, with_reference=False)
    spec = ["--marths", "--marths-draw", "3", "--noise-seed", "130"]
    with started({"marths": spec}, tmp_path) as emulators:
        e = emulators["marths"]
        with RemotePlant.connect("127.0.0.1", e.port) as rp:
            remote = trial.simulate(xg, "coupled", rig=rp, with_reference=False)
            forces = rp.forces
        session = e.session_end()
        assert "serving the maRTHS plant (uncertain draw 3, noise seed 130), 2 actuators" in "\n".join(e.lines)
    for name in ("xa_m", "xa_t", "q_num", "q_hat", "volts"):
        a, b = getattr(local.trial, name), getattr(remote.trial, name)
        assert np.array_equal(a, b), (name, np.abs(a - b).max())
    assert np.array_equal(local.tau_hat, remote.tau_hat) and np.array_equal(local.K_hat, remote.K_hat)
    assert np.abs(local.trial.xa_m).max() > 1e-4   # the test moved the actuators

    # the command log: one row per setTrialResponse, both actuators' commands
    rows = [line.split(",") for line in (tmp_path / "marths.csv").read_text().splitlines()]
    u = np.array([[float(v) for v in r[3:]] for r in rows if int(r[0]) == session and float(r[2]) == 3])
    assert u.shape == (xg.size - 1, 2)
    assert np.array_equal(plant.volts(u).T, local.trial.volts[:, :-1])

    # the last reading's forces: J^T F is the frame's restoring force at
    # (X, theta_1), from the measured strokes by backward differences
    q = geometry.dofs(local.trial.xa_m[:, -3:])
    v = np.diff(q, axis=1) / plant.DT
    a = (v[:, 1] - v[:, 0]) / plant.DT
    f = frame.build().restoring_force(q[:, 2], v[:, 1], a)[:2]
    assert np.allclose(geometry.dof_forces(forces), f, rtol=1e-9, atol=1e-9)
    assert np.abs(f).max() > 1.0


def test_one_actuator_and_two_refuse_each_other_by_their_sizes(tmp_path):
    """A one-actuator client at the maRTHS emulator, and the two-actuator
    client at a one-actuator emulator: each emulator names the sizes it
    serves and closes; the client says the peer refused the sizes."""
    specs = {"marths": ["--marths"], "single": ["--rig", "first-order", "--set", f"dt={plant.DT}"]}
    with started(specs, tmp_path) as emulators:
        m, s = emulators["marths"], emulators["single"]
        with pytest.raises(OpenFrescoError, match="refused the sizes") as one:
            OpenFrescoRig.connect("127.0.0.1", m.port)
        assert one.value.what == "closed" and "[1, 0, 0, 0, 0, 1, 0, 0, 1, 0, 256]" in str(one.value)
        m.wait_for(r"wrong handshake \[1, 0, 0, 0, 0, 1, 0, 0, 1, 0, 256\]: expected \[2,0,0,0,0, 2,0,0,2,0, "
                   r"data_size\] \(the maRTHS plant: 2 actuators")
        with pytest.raises(OpenFrescoError, match="refused the sizes") as two:
            RemotePlant.connect("127.0.0.1", s.port)
        assert "[2, 0, 0, 0, 0, 2, 0, 0, 2, 0, 256]" in str(two.value)
        s.wait_for(r"wrong handshake \[2, 0, 0, 0, 0, 2, 0, 0, 2, 0, 256\]: expected \[1,0,0,0,0, 1,0,0,1,0")
        # the maRTHS emulator still serves the next client
        with RemotePlant.connect("127.0.0.1", m.port) as rp:
            y, _ = rp.step(np.array([1e-3, -1e-3]))
        assert y.shape == (2,) and np.all(np.isfinite(y))
    with pytest.raises(ValueError, match="data size of at least 4"):
        RemotePlant.connect("127.0.0.1", m.port, data_size=3)


@pytest.mark.parametrize("argv, says", [
    (["--marths", "--rig", "first-order"], "--rig would choose a one-actuator rig"),
    (["--fault-actuator", "2"], "--fault-actuator chooses an actuator of the maRTHS plant: it needs --marths"),
    (["--marths", "--fault-actuator", "3"], "--fault-actuator 3: the maRTHS plant has actuators 1 and 2"),
    (["--marths-draw", "4"], "--marths-draw, --clip and --specimen-scale are options of --marths"),
    (["--specimen-scale", "1.2"], "--marths-draw, --clip and --specimen-scale are options of --marths"),
    (["--marths", "--specimen-scale", "0"], "--specimen-scale 0: allowed 0 < S <= 10"),
])
def test_the_emulators_maRTHS_options_refuse_what_does_not_apply(argv, says, capsys):
    # --max-sessions 0: an emulator that wrongly starts exits at once instead of serving on
    assert eadc(["rig-emulator", "--port", "0", "--max-sessions", "0", *argv]) == 2
    assert says in capsys.readouterr().err


def test_a_run_drives_the_controller_of_both_actuators_over_the_network(tmp_path):
    """``rig.host``: the run's two actuators are the emulator's maRTHS plant in
    another process.  Draw 3 with noise seed 130 there and in process give
    the same strokes, commands, forces and estimates, float for float; the
    run is a real rig's (timing recorded, each step's round trip in rtt)
    and ends the session when it ends."""
    from engine.presets import build_config
    from engine.run import Run

    local = Run(build_config("marths", {}, ["duration=1", "rig.seed=3", "rig.noise_seed=130"]),
                out_dir=tmp_path / "local").execute()
    with started({"marths": ["--marths", "--marths-draw", "3", "--noise-seed", "130"]}, tmp_path) as emulators:
        e = emulators["marths"]
        cfg = build_config("marths", {}, ["duration=1", "rig.host=127.0.0.1", f"rig.port={e.port}"])
        remote = Run(cfg, out_dir=tmp_path / "remote").execute()
        e.wait_for(r"session \d+ from .*: terminate")
    assert local["state"] == remote["state"] == "completed", remote["reason"]
    a, b = load(local["recording"]), load(remote["recording"])
    for name in ("d", "r", "y", "tau_hat", "d_2", "r_2", "y_2", "tau_hat_2", "X", "theta"):
        assert np.array_equal(a.signals[name], b.signals[name]), (name, np.abs(a.signals[name] - b.signals[name]).max())
    # F: the controller's measured forces, the frame's restoring force shared by the coupler there
    for name in ("F", "F_2"):
        assert np.allclose(a.signals[name], b.signals[name], rtol=1e-9, atol=1e-9), name
    assert np.abs(b.signals["F"]).max() > 1.0
    assert b.info["rig"].startswith("the maRTHS benchmark's controller: OpenFresco generic TCP server at 127.0.0.1")
    assert np.all(b.signals["rtt"] > 0) and b.timing and not a.timing   # a real rig's file has the timing channel
    assert remote["metrics"]["J2_1"] == local["metrics"]["J2_1"]


def test_a_lost_controller_ends_the_run_at_once_and_a_simulated_plant_setting_is_refused(tmp_path):
    from engine.config import ConfigError
    from engine.presets import build_config
    from engine.run import Run

    with started({"marths": ["--marths", "--max-sessions", "1"]}, tmp_path) as emulators:
        port = emulators["marths"].port
        cfg = build_config("marths", {}, ["duration=3", "rig.host=127.0.0.1", f"rig.port={port}",
                                          "rig.step_timeout=2.0"])
        run = Run(cfg, out_dir=tmp_path)
        run.subscribe(lambda block: emulators["marths"].proc.kill() if block[-1, 0] > 0.5 else None)
        status = run.execute()
    assert status["state"] == "aborted", status
    assert "127.0.0.1" in status["reason"] and 0.5 < status["steps"] * cfg.dt < 3.0
    with pytest.raises(ConfigError, match="rig.seed sets the plant simulated in process"):
        build_config("marths", {}, ["rig.host=127.0.0.1", "rig.seed=2"])


def test_a_controller_whose_first_reading_passes_an_actuators_own_limit_does_not_start(tmp_path):
    """The check before the first step reads each actuator against its own
    limits: actuator 2's own max_y of 10 nm is below the noise of its first
    reading (1.5e-7 m RMS), so the run is refused before a command is sent,
    naming actuator 2 and its key; rig.safety's limits alone pass it."""
    from engine.presets import build_config
    from engine.run import Run

    with started({"marths": ["--marths", "--max-sessions", "2"]}, tmp_path) as emulators:
        e = emulators["marths"]
        at = ["duration=0.2", "rig.host=127.0.0.1", f"rig.port={e.port}"]
        own = build_config("marths", {}, [*at, 'rig.actuators=[{}, {"safety": {"max_y": 1e-8}}]'])
        with pytest.raises(ValueError, match=r"\(actuator 2 of 2\): \|y\| = .* exceeds "
                                             r"rig\.actuators\[1\]\.safety\.max_y = 1e-08 m before the first step"):
            Run(own, out_dir=tmp_path / "own").execute()
        shared = Run(build_config("marths", {}, at), out_dir=tmp_path / "shared").execute()
    assert shared["state"] == "completed", shared["reason"]
    assert not list((tmp_path / "own").glob("*.mcap"))   # nothing half-started


def test_the_emulators_faults_end_a_maRTHS_run_as_they_end_a_one_actuator_run(tmp_path):
    """The one-actuator rig's faults in a maRTHS session, from command 100
    on: actuator 2's NaN reading trips the interlock on actuator 2 (named
    in the event), actuator 1's out-of-range stroke trips max_y on actuator
    1, a dropped link and a stall end the run aborted, naming the
    controller; a latency of 3 ms is in every step's round trip.  The
    emulator says each fault."""
    from engine.presets import build_config
    from engine.run import Run

    at = 100
    specs = {"nan": ["--nan-after", str(at), "--fault-actuator", "2"],
             "range": ["--out-of-range-after", str(at), "--out-of-range-value", "0.5", "--fault-actuator", "1"],
             "drop": ["--drop-after", str(at)], "stall": ["--stall-after", str(at)], "latency": ["--latency-ms", "3"]}
    with started({name: ["--marths", "--max-sessions", "1", *argv] for name, argv in specs.items()},
                 tmp_path) as emulators:
        status = {}
        for name, e in emulators.items():
            # a short timeout where the stall needs one; elsewhere a loaded CI machine's pause of
            # a few tenths of a second must not end the run (it once aborted the latency run)
            timeout = 0.3 if name == "stall" else 5.0
            cfg = build_config("marths", {}, ["duration=0.3", "rig.host=127.0.0.1", f"rig.port={e.port}",
                                              f"rig.step_timeout={timeout}", "rig.safety.hold_time=0.01",
                                              "rig.safety.ramp_time=0.05"])
            status[name] = Run(cfg, out_dir=tmp_path / name).execute()
        said = {name: e.wait_for(r"session 1 from .*: (fault: .*|terminate .*)").group(1)
                for name, e in emulators.items()}
    interlock = {name: [e["message"] for e in status[name]["events"] if e["kind"] == "interlock"]
                 for name in ("nan", "range")}
    assert status["nan"]["state"] == "aborted" and "non-finite reading" in status["nan"]["reason"]
    assert interlock["nan"][1].startswith("the interlock tripped on actuator 2 of 2"), interlock
    assert "exceeds rig.safety.max_y" in status["range"]["reason"], status["range"]["reason"]
    assert interlock["range"][1].startswith("the interlock tripped on actuator 1 of 2"), interlock
    for name in ("nan", "range"):                       # the step that read the fault: the 100th command's
        assert status[name]["metrics"]["test_steps"] == at, (name, status[name]["metrics"]["test_steps"])
    for name in ("drop", "stall"):
        assert status[name]["state"] == "aborted" and "127.0.0.1" in status[name]["reason"], status[name]
    assert said["drop"] == f"fault: dropping the connection after {at} commands"
    assert said["stall"] == f"fault: stalling after {at} commands (no more replies)"
    assert status["latency"]["state"] == "completed", status["latency"]["reason"]
    rtt = load(status["latency"]["recording"]).signals["rtt"]
    assert np.median(rtt) >= 3e-3 and np.all(rtt[1:] >= 3e-3), np.median(rtt)


def substructure_targets(rec, cfg, measured: bool) -> np.ndarray:
    """The targets (X, theta) the 29-DOF substructure gives, step by step,
    for the strokes and forces a recording holds: the frame's restoring
    force from its strokes (frame.Feedback), with X's force and theta_1's
    moment from its forces (J^T F) if ``measured``.  Column k is the target
    computed at step k, which row k + 1 asks for."""
    from engine.marths.substructure import Numerical
    from engine.signals import make_excitation

    s = rec.signals
    xg = make_excitation(cfg.excitation, cfg.dt, cfg.n_steps + 1).xg_dd
    num, feedback = Numerical(cfg.dt), frame.Feedback(cfg.dt)
    out = np.zeros((2, rec.n_steps - 1))
    for k in range(rec.n_steps - 1):
        f, _ = feedback(np.array([s["y"][k], s["y_2"][k]]))
        if measured:
            f = np.r_[geometry.dof_forces(np.array([s["F"][k], s["F_2"][k]])), f[2]]
        out[:, k] = num.step(xg[k + 1], f)
    return out


def test_the_substructure_takes_the_controllers_measured_forces_with_rig_feedback_measured(tmp_path):
    """A controller whose load cells read 1.3 x the frame model's force (a
    specimen stiffer than the model): with rig.feedback = measured the
    substructure's targets are those of the recorded forces (J^T F for X
    and theta_1), to the bit; with the default, model, those of the frame
    model on the recorded strokes, the forces read but not fed back."""
    from engine.presets import build_config
    from engine.run import Run

    with started({"stiff": ["--marths", "--max-sessions", "2", "--specimen-scale", "1.3"]}, tmp_path) as emulators:
        e = emulators["stiff"]
        runs = {}
        for feedback in ("measured", "model"):
            cfg = build_config("marths", {}, ["duration=0.5", "rig.host=127.0.0.1", f"rig.port={e.port}",
                                              "rig.step_timeout=5", f"rig.feedback={feedback}"])
            status = Run(cfg, out_dir=tmp_path / feedback).execute()
            assert status["state"] == "completed", status["reason"]
            runs[feedback] = cfg, load(status["recording"])
        assert "load cells at 1.3 x the frame model's" in e.wait_for(r"serving (the maRTHS plant .*)").group(1)
    for feedback, (cfg, rec) in runs.items():
        s = rec.signals
        asked = np.stack((s["X_target"], s["theta_target"]))[:, 1:]
        model = frame.Feedback(cfg.dt)      # the load cells: 1.3 x the model's force on the strokes read
        model_F = np.array([model(np.array([a, b]))[1] for a, b in zip(s["y"], s["y_2"])])
        np.testing.assert_allclose(np.stack((s["F"], s["F_2"])).T, 1.3 * model_F, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(asked, substructure_targets(rec, cfg, measured=feedback == "measured"))
        other = substructure_targets(rec, cfg, measured=feedback != "measured")
        assert np.abs(asked - other).max() > 1e-3 * np.abs(asked).max(), feedback   # the two feedbacks differ


_LOADED_AFTER_CONNECTING = """
import socket
import sys
import numba
from engine.presets import build_config
from engine.run import Run

def loaded():
    # every compiled kernel of the engine's modules, with each signature it has loaded
    return {(m.__name__, name, sig) for m in list(sys.modules.values()) if getattr(m, "__name__", "").startswith("engine")
            for name, f in vars(m).items() if isinstance(f, numba.core.registry.CPUDispatcher) for sig in f.signatures}

seen = {}
connect = socket.create_connection   # the moment the controller's session begins
socket.create_connection = lambda *a, **k: (seen.setdefault("connect", loaded()), connect(*a, **k))[1]
status = Run(build_config("marths", {}, sys.argv[1:]), record=False).execute()
assert status["state"] == "aborted", status["reason"]
print(sorted(map(str, loaded() - seen["connect"])))
"""


def test_a_controller_is_connected_only_once_every_kernel_of_the_run_is_loaded(tmp_path):
    """The controller's session waits from the connect on, with no command
    coming while kernels load (on a fresh machine compile, up to a minute,
    past a controller's watchdog or the emulator's idle timeout): the run
    loads them before it connects.  Counted in a new process over a run
    that trips and ramps to rest."""
    import subprocess
    import sys

    with started({"marths": ["--marths", "--max-sessions", "1"]}, tmp_path) as emulators:
        port = emulators["marths"].port
        proc = subprocess.run([sys.executable, "-c", _LOADED_AFTER_CONNECTING, "duration=1",
                               "rig.host=127.0.0.1", f"rig.port={port}", "rig.safety.max_y=0.0002",
                               "rig.safety.hold_time=0.05", "rig.safety.ramp_time=0.05"],
                              capture_output=True, text=True, timeout=300, cwd=tmp_path,
                              env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[]", f"loaded after the controller connected: {proc.stdout}"

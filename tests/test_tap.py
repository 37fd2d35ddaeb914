"""The live tap (server.tap): one decimation of a run's telemetry, its peaks
kept, the whole run within a fixed memory, each consumer at its own cursor.

The reference is the plain definition, computed from all the rows at once:
window j of length e holds steps [j e, (j + 1) e); its sample is its first
row, its min and max those of its rows; the derived columns are what the
interlocks check, from consecutive rows with r_{-1} = 0."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from engine.presets import build_config
from engine.run import Run
from engine.telemetry import COL, N_FIELDS, N_FIELDS_WIDE
from server.tap import COLUMNS, INDEX, SIGNALS, WIDE, WIDE_INDEX, LiveTap

DT = 1e-3


def rows(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = rng.normal(size=(n, N_FIELDS))
    out[:, COL["t"]] = np.arange(n) * 1e-3
    return out


def signals(data: np.ndarray) -> np.ndarray:
    """Every row's SIGNALS: the telemetry columns, then |r|, |y|, |F|,
    |r_{k-1} - y_k| and |r_k - r_{k-1}| / dt (engine.safety's checks)."""
    r, y, F = data[:, COL["r"]], data[:, COL["y"]], data[:, COL["F"]]
    r_prev = np.r_[0.0, r[:-1]]
    derived = {"abs_r": np.abs(r), "abs_y": np.abs(y), "abs_F": np.abs(F), "abs_error": np.abs(r_prev - y),
               "rate": np.abs(r - r_prev) / DT}
    return np.column_stack([data[:, COL[name]] if name in COLUMNS else derived[name] for name in SIGNALS])


def reference(data: np.ndarray, every: int, windows: int):
    """(k, first rows, min, max) of the first ``windows`` windows of ``every`` steps."""
    w = signals(data)[:windows * every].reshape(windows, every, len(SIGNALS))
    return np.arange(windows) * every, w[:, 0], w.min(axis=1), w.max(axis=1)


def feed(tap: LiveTap, data: np.ndarray, cuts) -> None:
    edges = [0, *sorted(set(cuts)), len(data)]
    for a, b in zip(edges, edges[1:]):
        tap.listener(data[a:b])


def check(tap: LiveTap, data: np.ndarray) -> None:
    got = tap.since(-1, limit=10**9)
    k, value, lo, hi = reference(data, got.every, len(got))
    np.testing.assert_array_equal(got.k, k)
    np.testing.assert_array_equal(got.value, value)
    np.testing.assert_array_equal(got.lo, lo)
    np.testing.assert_array_equal(got.hi, hi)


def test_windows_keep_the_first_row_and_the_peaks_between_samples():
    data = rows(1000)
    data[537, COL["y"]] = 50.0          # a spike between two samples (every = 10)
    tap = LiveTap(dt=DT, points_per_s=100)
    assert tap.every == 10
    feed(tap, data, [3, 17, 500, 501, 999])
    tap.finish()
    got = tap.since(-1)
    assert got.every == 10 and len(got) == 100
    check(tap, data)
    y = INDEX["y"]
    assert got.hi[53, y] == 50.0 and got.value[53, y] != 50.0        # in window 530-539, not its sample
    assert np.all(got.hi[:, y] >= got.value[:, y]) and np.all(got.lo[:, y] <= got.value[:, y])


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 3000), every=st.integers(1, 7), capacity=st.sampled_from([2, 4, 8, 64]),
       cuts=st.lists(st.integers(0, 3000), max_size=12), seed=st.integers(0, 2**16))
def test_any_block_split_and_any_coarsening_give_the_reference_windows(n, every, capacity, cuts, seed):
    data = rows(n, seed)
    tap = LiveTap(dt=DT, points_per_s=1000 / every, capacity=capacity)
    feed(tap, data, [c for c in cuts if c < n])
    assert len(tap) <= capacity
    check(tap, data)                     # the complete windows, before the end
    tap.finish()
    got = tap.since(-1, limit=10**9)
    assert len(got) <= capacity
    # the whole run is covered: complete windows, then the last (partial) one
    assert got.k[0] == 0 and (len(got) - 1) * got.every < n <= len(got) * got.every
    full = n // got.every
    k, value, lo, hi = reference(data, got.every, full)
    np.testing.assert_array_equal(got.value[:full], value)
    np.testing.assert_array_equal(got.hi[:full], hi)
    if full < len(got):                  # the partial window: from its first row to the end
        np.testing.assert_array_equal(got.hi[full], signals(data)[full * got.every:].max(axis=0))
        np.testing.assert_array_equal(got.lo[full], signals(data)[full * got.every:].min(axis=0))


def test_a_long_run_stays_whole_within_a_fixed_memory():
    """10x more steps than the tap has windows for at display resolution."""
    data = rows(200_000)
    tap = LiveTap(dt=DT, points_per_s=1000, capacity=1 << 14)
    nbytes = tap.nbytes
    for a in range(0, len(data), 4096):
        tap.listener(data[a:a + 4096])
    tap.finish()
    got = tap.since(-1, limit=10**9)
    assert tap.nbytes == nbytes and len(got) <= 1 << 14
    assert got.every == 16 and got.k[-1] + got.every >= len(data)     # coarsened 4 times, still whole
    check(tap, data)
    assert got.hi[:, INDEX["y"]].max() == data[:, COL["y"]].max()     # the run's peak survives


def test_consumers_read_at_their_own_cursor():
    data = rows(500)
    tap = LiveTap(dt=DT, points_per_s=100)
    tap.listener(data[:250])
    fast = tap.since(-1)
    assert fast.k.tolist() == list(range(0, 250, 10))
    tap.listener(data[250:])
    newer = tap.since(int(fast.k[-1]))
    assert newer.k[0] == 250 and newer.k[-1] == 490
    slow = tap.since(-1, limit=7)        # a second consumer, behind: nothing was taken from it
    assert slow.k.tolist() == list(range(0, 70, 10))
    assert tap.since(int(newer.k[-1])).k.tolist() == []


def test_nan_signals_of_a_real_rig_stay_nan_and_do_not_hide_the_others():
    data = rows(100)
    data[:, COL["tau_true"]] = np.nan
    data[40:45, COL["k_true"]] = np.nan
    tap = LiveTap(dt=DT, points_per_s=100)
    tap.listener(data)
    got = tap.since(-1)
    assert np.isnan(got.column("tau_true")).all() and np.isnan(got.hi[:, INDEX["tau_true"]]).all()
    assert np.isfinite(got.hi[:, INDEX["k_true"]]).all()


def test_a_run_feeds_the_tap_every_step_and_the_timing_columns():
    run = Run(build_config("sim3", sets=["duration=1"]), out_dir=None)
    tap = LiveTap(run.config.dt, 100)
    run.subscribe(tap.listener)
    assert run.execute()["state"] == "completed"
    tap.finish()
    got = tap.since(-1)
    assert got.every == 10 and len(got) == 100 and got.k[-1] == 990
    np.testing.assert_allclose(got.column("t"), np.arange(100) * 0.01, atol=1e-12)
    assert "lateness" in SIGNALS and "rtt" in SIGNALS
    assert abs(got.column("tau_hat")[-1] - 0.025) < 0.003


def test_capacity_must_be_even():
    with pytest.raises(ValueError, match="even"):
        LiveTap(1e-3, 100, capacity=7)


def test_a_released_tap_gives_its_memory_back_and_reads_empty():
    tap = LiveTap(dt=1e-3, points_per_s=100)
    tap.listener(rows(1000))
    tap.release()
    assert tap.nbytes == 0 and tap.finished and len(tap.since(-1)) == 0
    tap.listener(rows(1000))         # the run may still call its listener: nothing is kept
    assert tap.nbytes == 0 and len(tap.since(-1)) == 0


def wide_signals(data: np.ndarray) -> np.ndarray:
    """Every row's WIDE, by their definition: actuator 2's and the DOFs'
    columns, X - X_target and theta - theta_target, then actuator 2's |r_2|,
    |y_2|, |F_2|, |r_2[k-1] - y_2[k]|, |r_2[k] - r_2[k-1]| / dt (r_2[-1] = 0)."""
    r, y, F = data[:, COL["r_2"]], data[:, COL["y_2"]], data[:, COL["F_2"]]
    r_prev = np.r_[0.0, r[:-1]]
    derived = {"X_error": data[:, COL["X"]] - data[:, COL["X_target"]],
               "theta_error": data[:, COL["theta"]] - data[:, COL["theta_target"]],
               "abs_r_2": np.abs(r), "abs_y_2": np.abs(y), "abs_F_2": np.abs(F), "abs_error_2": np.abs(r_prev - y),
               "rate_2": np.abs(r - r_prev) / DT}
    return np.column_stack([derived[name] if name in derived else data[:, COL[name]] for name in WIDE])


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 2000), every=st.integers(1, 7), capacity=st.sampled_from([2, 8, 64]),
       cuts=st.lists(st.integers(0, 2000), max_size=12), seed=st.integers(0, 2**16))
def test_a_tap_of_two_actuators_keeps_actuator_2_and_the_dofs_as_their_definition(n, every, capacity, cuts, seed):
    """Each window of a two-actuator tap holds actuator 1's SIGNALS as a
    one-actuator tap would, and after them WIDE: its first row, min and max
    of the reference, whatever the blocks (actuator 2's r_{k-1} carried
    across them) and the coarsening."""
    rng = np.random.default_rng(seed)
    data = rng.normal(size=(n, N_FIELDS_WIDE))
    tap = LiveTap(dt=DT, points_per_s=1000 / every, capacity=capacity, actuators=2)
    feed(tap, data, [c for c in cuts if c < n])
    tap.finish()
    got = tap.since(-1, limit=10**9)
    assert got.wide and got.value.shape[1] == len(SIGNALS) + len(WIDE)
    e = got.every
    both = np.column_stack((signals(data), wide_signals(data)))
    for j, k in enumerate(got.k):
        window = both[k:k + e]
        np.testing.assert_array_equal(got.value[j], window[0])
        np.testing.assert_array_equal(got.lo[j], window.min(axis=0))
        np.testing.assert_array_equal(got.hi[j], window.max(axis=0))
    assert got.column("rate_2")[0] == abs(data[0, COL["r_2"]]) / DT      # r_2[-1] = 0, not actuator 1's r
    assert WIDE_INDEX["X"] == len(SIGNALS) + WIDE.index("X")


def test_a_tap_of_one_actuator_keeps_its_width():
    tap = LiveTap(dt=DT, points_per_s=100)
    tap.listener(rows(100))
    got = tap.since(-1)
    assert not got.wide and got.value.shape[1] == len(SIGNALS)


def run_peaks(sets: list[str]) -> tuple[dict, LiveTap]:
    run = Run(build_config("sim3", sets=["duration=1", *sets]), out_dir=None)
    tap = LiveTap(run.config.dt, 100)
    run.subscribe(tap.listener)
    status = run.execute()
    tap.finish()
    return status, tap


@pytest.mark.parametrize("limit, peak", [("max_rate", "rate"), ("max_error", "abs_error")])
def test_the_derived_peaks_are_what_the_interlocks_trip_on(limit, peak):
    """The run's peak of a derived column, read from the tap, is the value
    engine.safety checks: a limit 1 % below it trips that interlock, 1 %
    above it lets the same run complete."""
    status, tap = run_peaks([])
    assert status["state"] == "completed"
    worst = float(tap.since(-1, limit=10**9).hi[:, INDEX[peak]].max())
    assert worst > 0
    below, _ = run_peaks([f"rig.safety.{limit}={worst * 0.99!r}"])
    assert below["state"] == "aborted" and limit in below["reason"], below["reason"]
    above, _ = run_peaks([f"rig.safety.{limit}={worst * 1.01!r}"])
    assert above["state"] == "completed", above["reason"]


def test_the_wall_clock_of_a_step_is_its_t_wall_on_the_epoch():
    """Blocks handed over as a run's drain does, just after their last step
    ran: each step's wall clock is the epoch time it ran at (its t_wall
    from the run's start), never later than when it was received."""
    import time

    data = rows(300)
    data[:, COL["t_wall"]] = np.arange(300) * 1e-3
    tap = LiveTap(dt=DT, points_per_s=1000)
    start = time.time()
    received = np.empty(300)
    for a, b in ((0, 100), (100, 250), (250, 300)):
        time.sleep(max(0.0, start + data[b - 1, COL["t_wall"]] - time.time()))
        tap.listener(data[a:b])
        received[a:b] = time.time()
    wall = tap.since(-1).wall
    ran = start + data[:, COL["t_wall"]]
    assert np.all(wall <= received)
    np.testing.assert_allclose(wall, ran, atol=0.02)     # the drain's delay, on a busy machine

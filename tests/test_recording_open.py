"""``engine.recording.open``: the signals as a DataFrame (or numpy arrays
without pandas) with their units, the events, config and metrics, whole or
chunk by chunk, each value the one ``engine.recording.load`` reads."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import engine.recording as recording
from engine.recording import analysis, load
from support.recordings import write_recording


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("rec"), "analysed", "sim3", steps=1000, events=3, chunk_steps=64,
                           metrics={"nrms_pct": 2.5, "delay_ms": 1.9})


def test_open_gives_a_dataframe_with_units_events_config_and_metrics(rec):
    want = load(rec)
    r = recording.open(rec)
    assert (r.run_id, r.n_steps, r.state, r.metrics["nrms_pct"]) == ("analysed", 1000, "completed", 2.5)
    assert r.config == want.config and sorted(r.fields) == sorted(want.signals) and r.fields[0] == "t"
    assert r.units["d"] == "m" and r.units["tau_hat"] == "s"
    df = r.signals()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == r.fields and df.attrs["units"]["F"] == "N"
    for name in r.fields:
        np.testing.assert_array_equal(df[name].to_numpy(), want.signals[name])
    assert r.events == want.events and len(r.events) == 3

    part = r.signals(["d", "/eadc/estimates"], every=7, t_from=0.2, t_to=0.6, frame="numpy")
    t = want.signals["t"]
    keep = (np.arange(len(t)) % 7 == 0) & (t >= 0.2) & (t <= 0.6)
    assert isinstance(part, dict) and "tau_hat" in part and "y" not in part
    np.testing.assert_array_equal(part["tau_hat"], want.signals["tau_hat"][keep])


def test_chunk_by_chunk_gives_every_step_once_and_stops_when_asked(rec):
    want = load(rec)
    r = recording.open(rec)
    parts = list(r.chunks(["y"]))
    assert len(parts) > 10 and all(len(p) <= 64 for p in parts)
    np.testing.assert_array_equal(pd.concat(parts)["y"].to_numpy(), want.signals["y"])
    it = r.chunks(["y"])
    next(it)
    it.close()                 # the reader thread ends; nothing hangs


def test_without_pandas_the_signals_are_numpy_arrays(rec, monkeypatch):
    monkeypatch.setattr(analysis, "_pandas", lambda: None)
    r = recording.open(rec)
    out = r.signals(["d"])
    assert isinstance(out, dict) and out["d"].dtype == np.float64 and len(out["d"]) == 1000
    with pytest.raises(ImportError, match="pip install pandas"):
        r.signals(frame="pandas")

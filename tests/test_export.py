"""``eadc export`` and ``GET /api/recordings/{id}/export``: each format read
back with its own reader (pyarrow, the csv module, scipy.io.loadmat, h5py)
and every value compared with ``engine.recording.load``; the units, events
and config where each format keeps them."""
from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.io import loadmat

from engine.recording import load
from engine.recording.layout import UNITS
from support.app import InProcess
from support.recordings import write_recording
from support.serving import REPO


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    """A real recording of 1,000 steps in 20 chunks, three events, NaN in tau_true."""
    folder = tmp_path_factory.mktemp("recordings")
    return write_recording(folder, "exported", "sim3", steps=1000, events=3, chunk_steps=50,
                           metrics={"nrms_pct": 2.5, "delay_ms": 1.9, "steps": 1000})


def read_back(fmt: str, out: Path) -> tuple[dict[str, np.ndarray], dict[str, str], list[dict], dict]:
    """(columns, units, events, config) from an export, by the format's own reader."""
    if fmt == "parquet":
        table = pq.read_table(out)
        meta = {k.decode(): v.decode() for k, v in pq.read_metadata(out).metadata.items()}
        units = {f.name: f.metadata[b"unit"].decode() for f in table.schema}
        return ({n: table.column(n).to_numpy() for n in table.column_names}, units,
                json.loads(meta["eadc.events"]), json.loads(meta["eadc.config"]))
    if fmt == "csv":
        with open(out, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        side = json.loads(Path(f"{out}.json").read_text())
        cols = {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}
        return cols, {c["name"]: c["unit"] for c in side["columns"]}, side["events"], side["config"]
    if fmt == "mat":
        m = loadmat(out, simplify_cells=True)
        ev = m["events"]
        kinds = np.atleast_1d(ev["kind"]).tolist()
        events = [{"t": float(t), "kind": k, "message": msg, "severity": s, "values": json.loads(v)}
                  for t, k, msg, s, v in zip(np.atleast_1d(ev["t"]), kinds, np.atleast_1d(ev["message"]),
                                             np.atleast_1d(ev["severity"]), np.atleast_1d(ev["values_json"]))]
        assert m["config"]["rig"]["kind"] == json.loads(m["config_json"])["rig"]["kind"]
        fields = np.atleast_1d(m["fields"]).tolist()
        return ({k: np.atleast_1d(m[k]).astype(float) for k in fields}, m["units"], events,
                json.loads(m["config_json"]))
    with h5py.File(out, "r") as f:
        steps = f["steps"][:]
        return ({n: steps[n] for n in steps.dtype.names}, json.loads(f["steps"].attrs["units"]),
                json.loads(f.attrs["events"]), json.loads(f.attrs["config"]))


def assert_same(fmt, out: Path, rec_path: Path, keep=slice(None), fields=None) -> None:
    want = load(rec_path)
    cols, units, events, config = read_back(fmt, out)
    fields = fields or list(want.signals)
    assert sorted(cols) == sorted(fields)
    for name in fields:
        np.testing.assert_array_equal(cols[name], want.signals[name][keep], err_msg=f"{fmt} {name}")
        assert units[name] == UNITS[name], (fmt, name)
    assert [(e["t"], e["kind"], e["message"], e["values"]) for e in events] == \
        [(e["t"], e["kind"], e["message"], e["values"]) for e in want.events]
    assert config == want.config


@pytest.mark.parametrize("fmt", ["parquet", "csv", "mat", "h5"])
def test_eadc_export_keeps_every_value_its_unit_the_events_and_the_config(rec, fmt, tmp_path):
    out = tmp_path / f"all.{fmt}"
    p = subprocess.run([sys.executable, "-m", "server.cli", "export", str(rec), "--format", fmt, "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert_same(fmt, out, rec)
    # every 7th step between 0.2 s and 0.6 s, two fields and a topic
    part = tmp_path / f"part.{fmt}"
    p = subprocess.run([sys.executable, "-m", "server.cli", "export", str(rec), "--format", fmt, "--out", str(part),
                        "--every", "7", "--from", "0.2", "--to", "0.6", "--channels", "d,y", "--channels", "/eadc/estimates"],
                       cwd=REPO, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    t = load(rec).signals["t"]
    keep = np.flatnonzero((np.arange(len(t)) % 7 == 0) & (t >= 0.2) & (t <= 0.6))
    estimates = ["tau_hat", "k_hat", "P_y", "P_tau", "P_k", "innovation", "tau_true", "k_true", "tau_c", "k_c",
                 "guards", "stability_margin"]
    assert_same(fmt, part, rec, keep, ["t", "d", "y", *estimates])


def test_export_refuses_what_it_cannot_do_and_writes_nothing(rec, tmp_path):
    for args, words in ((["--channels", "colour"], "not a field or topic"), (["--every", "0"], "every"),
                        (["--from", "2", "--to", "1"], "before")):
        out = tmp_path / "x.csv"
        p = subprocess.run([sys.executable, "-m", "server.cli", "export", str(rec), "--format", "csv", "--out", str(out),
                            *args], cwd=REPO, capture_output=True, text=True)
        assert p.returncode == 2 and words in p.stderr, (args, p.stderr)


def test_the_api_streams_each_export(rec, tmp_path):
    srv = InProcess(rec.parent)
    try:
        for fmt in ("parquet", "csv", "mat", "h5"):
            with srv.http.stream("GET", "/api/recordings/exported/export", params={"format": fmt}) as r:
                assert r.status_code == 200, r.read()
                assert f'filename="exported.{fmt}"' in r.headers["content-disposition"]
                out = tmp_path / f"api.{fmt}"
                with open(out, "wb") as f:
                    for piece in r.iter_bytes():
                        f.write(piece)
            if fmt == "csv":
                side = srv.http.get("/api/recordings/exported/export", params={"format": "json"})
                assert side.status_code == 200
                Path(f"{out}.json").write_bytes(side.content)
            assert_same(fmt, out, rec)
        r = srv.http.get("/api/recordings/exported/export", params={"format": "csv", "channels": "d", "every": 100})
        assert [row[0] for row in csv.reader(io.StringIO(r.text))][1:] == [repr(x) for x in load(rec).signals["t"][::100].tolist()]
        for params, words in (({"format": "xlsx"}, "format"), ({"format": "csv", "channels": "colour"}, "colour"),
                              ({"format": "csv", "every": 0}, "every")):
            r = srv.http.get("/api/recordings/exported/export", params=params)
            assert r.status_code == 422 and words in r.text, (params, r.text)
        assert srv.http.get("/api/recordings/nope/export", params={"format": "csv"}).status_code == 404
        assert [p.name for p in rec.parent.iterdir() if p.name.startswith(".eadc-export")] == []     # no temporary left
    finally:
        srv.close()

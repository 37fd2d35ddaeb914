"""Campaigns over the API, against a real `eadc serve`: a spec is planned and
checked before anything runs, the campaign runs on a local Dask cluster in
its own folder, its progress is watched, its report and files served; it is
refused while a realtime run is live, and a realtime run while it runs;
the files a spec names follow the server's rules."""
import shutil

import httpx
import pytest

from support.serving import REPO

pytestmark = pytest.mark.slow   # campaigns: Dask clusters of worker processes

SMALL = {"preset": "sim3", "repeats": 1, "set": {"duration": 0.5, "metrics_start": 0.0},
         "grid": {"compensator.alpha": [10.0, 20.0], "estimator.discretisation": ["forward", "exact"]}}


@pytest.fixture(scope="module")
def server(serve, tmp_path_factory):
    root = tmp_path_factory.mktemp("campaigns")
    (root / "data").mkdir()
    s = serve("--campaigns", str(root / "campaigns"), "--data-dir", str(root / "data"), "--campaign-workers", "1",
              recordings=root / "recordings")
    s.root = root
    return s


def test_a_campaign_runs_reports_and_serves_its_files(server):
    r = server.http.post("/api/campaigns", json={"spec": SMALL})
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    done = server.wait_for_campaign(cid)
    assert done["state"] == "completed", done
    assert done["summary"]["samples"] == 4 and done["summary"]["failed"] == 0
    assert done["done"] == done["total"] == 4 and done["progress"] == 1.0
    assert (server.root / "campaigns" / cid / "results.parquet").is_file()
    assert any(c["id"] == cid for c in server.http.get("/api/campaigns").json())
    report = server.http.get(f"/api/campaigns/{cid}/report")
    assert report.status_code == 200, report.text
    rep = report.json()
    assert "compensator.alpha" in rep["markdown"] and f"POST /api/campaigns ({cid})" in rep["markdown"]
    assert rep["figures"]
    png = server.http.get(f"/api/campaigns/{cid}/files/{rep['figures'][0]}")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
    parquet = server.http.get(f"/api/campaigns/{cid}/files/results.parquet")
    assert parquet.status_code == 200 and parquet.content[:4] == b"PAR1"
    assert server.http.get(f"/api/campaigns/{cid}/files/..%2Fsecret.png").status_code == 404


def test_a_campaign_of_an_earlier_server_is_listed_and_a_stop_answers_at_once(server):
    """A folder with a results file, left by an earlier server: listed as
    completed, and a stop (an operator's click on an old row) answers with
    its status instead of waiting out the stop's 30 s for an end that came
    with its server."""
    cid = "20200101-000000-sim3-0001"
    folder = server.root / "campaigns" / cid
    folder.mkdir(parents=True)
    try:
        shutil.copy(REPO / "docs" / "campaigns" / "qr" / "results.parquet", folder / "results.parquet")
        listed = {c["id"]: c for c in server.http.get("/api/campaigns").json()}
        assert listed[cid]["state"] == "completed" and listed[cid]["done"] == listed[cid]["total"] > 0
        stopped = server.http.post(f"/api/campaigns/{cid}/stop", timeout=httpx.Timeout(10.0))
        assert stopped.status_code == 200, stopped.text
        assert stopped.json()["state"] == "completed"
    finally:
        shutil.rmtree(folder)


@pytest.mark.parametrize("spec,key,says", [
    ({**SMALL, "nonsense": 1}, "spec", "unknown key"),
    ({**SMALL, "grid": {"compensator.alpha": [0.5]}}, "spec", "compensator.alpha"),
    ({**SMALL, "set": {"rig.kind": "openfresco-tcp"}}, "spec", "network rig"),
    ({**SMALL, "config": "/etc/passwd"}, "spec.config", "data folders"),
    ({**SMALL, "rehearse": "no-such-recording"}, "spec.rehearse", "no recording"),
])
def test_a_bad_spec_is_refused_before_anything_runs(server, spec, key, says):
    before = set((server.root / "campaigns").glob("*")) if (server.root / "campaigns").exists() else set()
    r = server.http.post("/api/campaigns", json={"spec": spec})
    assert r.status_code == 422, r.text
    entry = r.json()["detail"][0]
    assert entry["key"] == key and says in entry["message"], entry
    after = set((server.root / "campaigns").glob("*")) if (server.root / "campaigns").exists() else set()
    assert after == before, "a refused campaign leaves no folder"


def test_campaigns_and_realtime_runs_refuse_each_other(server):
    run = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {
        "mode": "realtime", "duration": 30, "max_consecutive_overruns": 0, "max_overrun_fraction": 1}})
    assert run.status_code == 201, run.text
    try:
        r = server.http.post("/api/campaigns", json={"spec": SMALL})
        assert r.status_code == 409 and "realtime run is live" in r.json()["detail"]
    finally:
        server.http.post(f"/api/runs/{run.json()['id']}/stop")
    big = {**SMALL, "repeats": 50}
    r = server.http.post("/api/campaigns", json={"spec": big})
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    try:
        refused = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"mode": "realtime"}})
        assert refused.status_code == 409 and "campaign" in refused.json()["detail"]
        fast = server.http.post("/api/runs", json={"preset": "sim3", "overrides": {"duration": 0.5}})
        assert fast.status_code == 201, fast.text
    finally:
        stopped = server.http.post(f"/api/campaigns/{cid}/stop").json()
    assert stopped["state"] in ("stopped", "completed")

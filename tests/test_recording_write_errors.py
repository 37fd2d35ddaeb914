"""A full disk while a run records: the writer raises one clear OSError
(RecordingWriteError), keeps every chunk written before it, and close()
after it never raises; it finishes the file when the disk lets it, or
leaves a cut file that load and recover read.  On a real, tiny tmpfs filled
mid-run, read back with the stock mcap reader and with engine.recording."""
from __future__ import annotations

import errno
import json
import math
import pickle
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from engine import recording
from engine.recording import RecordingWarning, RecordingWriteError, RecordingWriter
from engine.telemetry import COL, N_FIELDS

DT = 1e-3
BLOCK = 100


@pytest.fixture
def disk(tmp_path):
    """A 256 KiB tmpfs: a disk that fills up after a few hundred kB."""
    mount = tmp_path / "disk"
    mount.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({proc.stderr.strip() or proc.returncode}): the full-disk "
                    "tests need root (or CAP_SYS_ADMIN)")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=True)


def noise_rows(n: int) -> np.ndarray:
    """Steps whose values zstd cannot shrink, so the disk fills in a few
    hundred of them."""
    rows = np.random.default_rng(5).standard_normal((n, N_FIELDS))
    rows[:, COL["t"]] = np.arange(n) * DT
    return rows


def fill(path: Path) -> None:
    """Take every byte the disk has left."""
    with path.open("ab", buffering=0) as f:
        try:
            while True:
                f.write(b"\xff" * 4096)
        except OSError as exc:
            assert exc.errno == errno.ENOSPC


def record_until_full(path: Path, rows: np.ndarray) -> tuple[RecordingWriter, int, RecordingWriteError]:
    """Blocks of steps, each flushed, until the disk is full: the writer,
    the steps of every flush that returned, and the error."""
    w = RecordingWriter(path, run_id="full", config={"dt": DT}, info={"preset": "sim3"},
                        substructure=True, timing=True, start_ns=1_700_000_000_000_000_000,
                        chunk_seconds=math.inf)
    flushed = 0
    for k in range(0, len(rows), BLOCK):
        try:
            w.write_block(rows[k:k + BLOCK])
            w.write_event((k + BLOCK) * DT, "note", f"block {k // BLOCK}", {"k": k})
            w.flush()
        except RecordingWriteError as exc:
            return w, flushed, exc
        flushed = k + BLOCK
    raise AssertionError("the disk never filled up")


def stock_messages(path: Path) -> dict[str, list[Message]]:
    """Every message of a cut file, by topic, as the stock mcap stream
    reader yields them: it reads record after record and raises EndOfFile
    where the file ends without a footer."""
    out: dict[str, list[Message]] = {}
    channels = {}
    with path.open("rb") as f, pytest.raises(EndOfFile):
        for rec in StreamReader(f).records:
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.setdefault(channels[rec.channel_id], []).append(rec)
    return out


def test_a_full_disk_raises_one_clear_oserror_and_close_leaves_a_cut_file_with_every_flushed_chunk(disk, tmp_path):
    rows = noise_rows(20_000)
    path = disk / "run.mcap"
    w, flushed, err = record_until_full(path, rows)
    assert 0 < flushed < len(rows)
    assert isinstance(err, OSError) and err.errno == errno.ENOSPC and err.steps_on_disk == flushed
    assert str(err).startswith(f"{path}: writing a chunk of ") and "No space left on device" in str(err)
    assert f"keeps the {flushed} steps" in str(err) and "eadc recover" in str(err)
    assert w.error is err
    # every later call says so again, and nothing more is taken
    for call in (lambda: w.write_block(rows[:1]), lambda: w.write_event(0.0, "x", "y"), w.flush, w.tick):
        with pytest.raises(RecordingWriteError, match="takes no more steps after a write error") as again:
            call()
        assert again.value.errno == errno.ENOSPC
    fill(disk / "filler")                 # the disk stays full: close cannot finish the file
    w.close("aborted", "the recording disk is full", {"steps": flushed})   # does not raise
    w.close("aborted")                    # nor does a second call

    assert path.stat().st_size > 0
    stock = stock_messages(path)
    assert len(stock["/eadc/signals"]) == len(stock["/eadc/timing"]) == flushed
    assert [m.sequence for m in stock["/eadc/signals"]] == list(range(flushed))
    with pytest.warns(RecordingWarning, match=f"recovered {flushed} steps"):
        rec = recording.load(path)
    assert (rec.state, rec.complete, rec.n_steps) == ("incomplete", False, flushed)
    assert rec.signals["y"].tobytes() == rows[:flushed, COL["y"]].tobytes()
    assert rec.signals["t_wall"].tobytes() == rows[:flushed, COL["t_wall"]].tobytes()
    assert [e["values"]["k"] for e in rec.events] == list(range(0, flushed, BLOCK))
    out = recording.recover(path, tmp_path / "recovered.mcap")
    with out.open("rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages(topics=["/eadc/signals"])) == flushed


def test_after_a_full_disk_close_finishes_the_file_once_there_is_room(disk):
    rows = noise_rows(20_000)
    ballast = disk / "ballast"
    ballast.write_bytes(b"\0" * (64 << 10))
    path = disk / "run.mcap"
    w, flushed, err = record_until_full(path, rows)
    ballast.unlink()                      # room again: the chunk the error kept out, the end record
    w.close("aborted", "the recording disk is full", {"steps": flushed})
    assert w.steps_on_disk == flushed + BLOCK   # the kept-out chunk made it at the second try

    with path.open("rb") as f:            # a complete file for the stock reader, summary and all
        reader = make_reader(f)
        signals = [m for _, _, m in reader.iter_messages(topics=["/eadc/signals"])]
        assert len(signals) == w.steps_on_disk
        assert reader.get_summary().statistics.message_count == 4 * w.steps_on_disk + w.events_on_disk
        end = {m.name: m.metadata for m in reader.iter_metadata()}["run_end"]
    assert end["state"] == "aborted" and "No space left on device" in end["write_error"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")    # not a cut file: no warning
        rec = recording.load(path)
    assert rec.complete and rec.state == "aborted" and rec.n_steps == w.steps_on_disk
    assert rec.write_error == err.message and recording.summary(path)["write_error"] == err.message
    assert rec.signals["F"].tobytes() == rows[:rec.n_steps, COL["F"]].tobytes()


def test_with_room_for_the_end_record_only_close_finishes_the_file_without_the_kept_out_chunk(disk):
    rows = noise_rows(20_000)
    ballast = disk / "ballast"
    ballast.write_bytes(b"\0" * (64 << 10))
    path = disk / "run.mcap"
    w, flushed, err = record_until_full(path, rows)
    fill(disk / "filler")                 # what the cut-off chunk freed, too
    with ballast.open("r+b") as f:        # 16 KiB free: the end record and summary, not a 37 KiB chunk
        f.truncate(48 << 10)
    w.close("aborted", "the recording disk is full")
    assert w.steps_on_disk == flushed
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rec = recording.load(path)
    assert rec.complete and (rec.state, rec.n_steps, rec.write_error) == ("aborted", flushed, err.message)
    with path.open("rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages(topics=["/eadc/timing"])) == flushed


def test_a_chunk_that_would_leave_no_room_for_the_end_is_refused_so_close_finishes_the_file(disk, tmp_path):
    rows = noise_rows(2 * BLOCK)
    metrics = {f"metric_{i}": i / 7 for i in range(400)}      # an end record of ~10 kB
    sizes = []                     # the second chunk's size, from the same rows on a roomy disk
    with RecordingWriter(tmp_path / "roomy.mcap", run_id="full", config={"dt": DT}, info={}, substructure=True,
                         timing=True, start_ns=1_700_000_000_000_000_000, chunk_seconds=math.inf) as roomy:
        for k in (0, BLOCK):
            roomy.write_block(rows[k:k + BLOCK])
            roomy.flush()
            sizes.append((tmp_path / "roomy.mcap").stat().st_size)
    chunk = sizes[1] - sizes[0]
    path = disk / "run.mcap"
    w = RecordingWriter(path, run_id="full", config={"dt": DT}, info={}, substructure=True, timing=True,
                        start_ns=1_700_000_000_000_000_000, chunk_seconds=math.inf)
    w.write_block(rows[:BLOCK])
    w.flush()
    fill(disk / "filler")
    with (disk / "filler").open("r+b") as f:   # room for the chunk and 4-12 kB: not for the end as well
        f.truncate(max(0, (disk / "filler").stat().st_size - chunk - (4 << 10)))
    w.write_block(rows[BLOCK:])
    with pytest.raises(RecordingWriteError, match="the next chunk and the file's end need") as err:
        w.flush()
    assert err.value.errno == errno.ENOSPC and err.value.steps_on_disk == BLOCK
    w.close("aborted", "the recording disk is full", metrics)
    with path.open("rb") as f:   # finished: end record, summary and footer, for the stock reader too
        reader = make_reader(f)
        assert sum(1 for _ in reader.iter_messages(topics=["/eadc/signals"])) == BLOCK
        end = {m.name: m.metadata for m in reader.iter_metadata()}["run_end"]
    assert end["state"] == "aborted" and json.loads(end["metrics"]) == metrics
    assert "the next chunk and the file's end need" in end["write_error"]


def test_a_recording_that_cannot_even_start_leaves_no_file(disk):
    fill(disk / "filler")
    path = disk / "run.mcap"
    with pytest.raises(RecordingWriteError, match="cannot write the recording's header") as err:
        RecordingWriter(path, run_id="r", config={}, info={}, substructure=False, timing=False)
    assert err.value.errno == errno.ENOSPC and not path.exists()
    assert "recover" not in err.value.message and "removed" in err.value.message   # no file to recover


def test_a_recording_in_a_folder_that_does_not_exist_says_so_and_offers_no_recovery(tmp_path):
    path = tmp_path / "no-such-folder" / "run.mcap"
    with pytest.raises(RecordingWriteError, match="cannot create the recording") as err:
        RecordingWriter(path, run_id="r", config={}, info={}, substructure=False, timing=False)
    assert err.value.errno == errno.ENOENT and err.value.steps_on_disk == 0
    assert "recover" not in err.value.message and "nothing was written" in err.value.message


def test_the_write_error_is_an_oserror_that_survives_pickling(tmp_path):
    err = RecordingWriteError(tmp_path / "r.mcap", OSError(errno.ENOSPC, "No space left on device"), 7,
                              "r.mcap: writing a chunk failed")
    back = pickle.loads(pickle.dumps(err))
    assert isinstance(back, OSError) and back.errno == errno.ENOSPC and back.steps_on_disk == 7
    assert str(back) == str(err) == "r.mcap: writing a chunk failed"


@pytest.mark.slow
@pytest.mark.parametrize("preset,mode", [("case1", "fast"), pytest.param("sim3", "realtime", marks=pytest.mark.alone)])
def test_a_full_disk_mid_run_takes_the_rig_to_its_safe_state_and_fails_the_run(disk, preset, mode):
    import time

    from engine.presets import build_config
    from engine.run import Run

    from support.safety import NO_WATCHDOG, SHORT_SAFE_STATE, assert_hold_then_ramp

    # fast case1 fills the 256 kB with its first chunk; realtime sim3 after a few chunks of 1 s
    cfg = build_config(preset, sets=[f"mode={mode}", "duration=20", *SHORT_SAFE_STATE, *NO_WATCHDOG])
    run = Run(cfg, out_dir=disk, run_id="full")
    rows = []
    run.subscribe(lambda block: rows.append(block.copy()))
    t0 = time.monotonic()
    status = run.execute()
    assert status["state"] == "failed"
    assert status["reason"].startswith("the recording could not be written:") and "No space left" in status["reason"]
    rows = np.concatenate(rows)
    # the loop went through its safe state: hold, then ramp to rest, and ended there
    k0 = round(next(e for e in status["events"] if e["kind"] == "safe-state")["t"] / cfg.dt)
    assert 0 < k0 < cfg.n_steps and len(rows) == status["steps"]
    assert_hold_then_ramp(rows[:, COL["r"]], k0, len(rows) - 1, cfg)
    if mode == "realtime":  # within a second of the failed write, at the loop's pace
        assert time.monotonic() - t0 < k0 * cfg.dt + 1.0 + 0.5 + 5.0
    # the file keeps every chunk written before the error, readable by the stock reader too
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        rec = recording.load(disk / "full.mcap")
    assert rec.n_steps <= k0 and (rec.n_steps > 0 or mode == "fast")
    np.testing.assert_array_equal(rec.signals["r"], rows[:rec.n_steps, COL["r"]])
    with open(disk / "full.mcap", "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages(topics=["/eadc/signals"]))
    assert n == rec.n_steps

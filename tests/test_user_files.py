"""Files a user names (excitation.file): only regular files under the size
cap, read without blocking, and under a server's data folders only from
inside them, every refusal there in one sentence that tells nothing about
which server paths exist."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from engine.config import ExcitationConfig, RunConfig
from engine.files import MAX_FILE_BYTES, FileRefused, read_user_file
from engine.run import Run
from engine.signals import MAX_LINES, SignalFileError, make_excitation
from support.deadline import outcome



def refusal(fn) -> Exception:
    box = outcome(fn)
    assert "error" in box, f"accepted: {box.get('value')!r}"
    return box["error"]


def ground_motion(file: str) -> ExcitationConfig:
    return ExcitationConfig(kind="ground-motion", file=file, file_dt=0.01)


def write_at2(path: Path, npts: int) -> Path:
    """A PEER .AT2 record of ``npts`` values at 0.01 s, five a line."""
    values = [f"{0.1 * ((i % 7) - 3):.7E}" for i in range(npts)]
    lines = ["PEER STRONG MOTION DATABASE RECORD", "TEST RECORD", "ACCELERATION TIME HISTORY IN UNITS OF G",
             f"NPTS= {npts}, DT= .01000 SEC"] + ["  ".join(values[i:i + 5]) for i in range(0, npts, 5)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def data(tmp_path) -> Path:
    """A server's data folder holding one record, a FIFO, a folder and a
    symlink to a record outside it."""
    folder = tmp_path / "data"
    folder.mkdir()
    write_at2(folder / "elcentro.AT2", 4000)
    os.mkfifo(folder / "pipe.txt")
    (folder / "sub").mkdir()
    secret = write_at2(tmp_path / "secret.AT2", 2000)
    (folder / "escape.AT2").symlink_to(secret)
    return folder


def test_a_record_inside_the_data_folder_is_read_by_a_relative_or_absolute_name(data):
    by_name = make_excitation(ground_motion("elcentro.AT2"), 0.005, 1000, data_dirs=[data])
    by_path = make_excitation(ground_motion(str(data / "elcentro.AT2")), 0.005, 1000, data_dirs=[data])
    assert by_name.info["npts"] == by_path.info["npts"] == 4000
    assert by_name.info["path"] == str((data / "elcentro.AT2").resolve())
    assert (by_name.xg_dd == by_path.xg_dd).all()


def test_relative_names_are_looked_up_in_the_data_folders_in_order(data, tmp_path):
    first = tmp_path / "first"
    first.mkdir()
    write_at2(first / "elcentro.AT2", 10)   # the same name, another record
    exc = make_excitation(ground_motion("elcentro.AT2"), 0.005, 100, data_dirs=[first, data])
    assert exc.info["path"] == str(first / "elcentro.AT2")
    exc = make_excitation(ground_motion("sub/../elcentro.AT2"), 0.005, 100, data_dirs=[tmp_path / "none", data])
    assert exc.info["path"] == str(data / "elcentro.AT2")                # missing in the first: the next


@pytest.mark.parametrize("name", [
    "/dev/zero",                 # a device that never ends
    "pipe.txt",                  # a FIFO inside the folder: open must not block
    "sub",                       # a folder
    "escape.AT2",                # a symlink pointing out of the folder
    "../secret.AT2",             # a ../ escape to a file that exists
    "sub/../../secret.AT2",
    "{tmp}/secret.AT2",          # an absolute name outside
    "missing.AT2",               # nothing there
    "/proc/self/status",
    "/etc/passwd",
    "bad\0name.AT2",
])
def test_outside_the_data_folders_every_refusal_is_the_same_sentence(data, tmp_path, name):
    name = name.format(tmp=tmp_path)
    exc = refusal(lambda: make_excitation(ground_motion(name), 0.005, 100, data_dirs=[data, "elsewhere"]))
    assert isinstance(exc, SignalFileError), repr(exc)
    assert exc.path == name
    assert exc.reason == (
        f"excitation.file must name a regular file of at most {MAX_FILE_BYTES / 2**20:g} MiB inside the "
        f"server's data folders ({data}, elsewhere): put the file there and give its name relative to the "
        "folder (the operator adds folders with eadc serve --data-dir DIR)")


def test_the_cli_reads_any_regular_file_and_says_what_else_is_wrong(data, tmp_path):
    secret = make_excitation(ground_motion(str(tmp_path / "secret.AT2")), 0.005, 100)   # no data_dirs
    assert secret.info["npts"] == 2000 and secret.info["path"] == str(tmp_path / "secret.AT2")
    cases = {
        "/dev/zero": "is a character device, not a regular file",
        str(data / "pipe.txt"): "is a named pipe (FIFO), not a regular file",
        str(data / "sub"): "is a folder, not a regular file",
        str(tmp_path / "missing.AT2"): f"file not found (looked at {tmp_path / 'missing.AT2'})",
        "/proc/self/status": "is a system file (/proc, /sys)",
    }
    for name, words in cases.items():
        exc = refusal(lambda: make_excitation(ground_motion(name), 0.005, 100))
        assert isinstance(exc, SignalFileError) and words in exc.reason, (name, exc)


@pytest.mark.parametrize("data_dirs", [None, "data"])
def test_an_oversized_regular_file_is_refused_without_reading_it(tmp_path, data_dirs):
    big = tmp_path / "data" / "big.txt"
    big.parent.mkdir()
    with big.open("wb") as f:           # sparse: 1 GiB on no disk space
        f.truncate(1 << 30)
    dirs = None if data_dirs is None else [tmp_path / data_dirs]
    exc = refusal(lambda: make_excitation(ground_motion(str(big)), 0.005, 100, data_dirs=dirs))
    assert isinstance(exc, SignalFileError)
    assert f"is 1024.0 MiB, larger than the {MAX_FILE_BYTES / 2**20:g} MiB a file may have" in exc.reason


def test_a_file_of_more_lines_than_allowed_is_refused_before_parsing(tmp_path):
    many = tmp_path / "many.txt"
    many.write_bytes(b"0\n" * (MAX_LINES + 1))
    exc = refusal(lambda: make_excitation(ground_motion(str(many)), 0.005, 100))
    assert isinstance(exc, SignalFileError) and f"has {MAX_LINES + 1:,} lines" in exc.reason


def test_reading_stops_at_the_cap_when_the_size_lies(tmp_path):
    """A file that grows while it is read: at most max_bytes + 1 bytes are read."""
    path = tmp_path / "growing.txt"
    path.write_bytes(b"1\n" * 100)
    assert read_user_file(path, key="k", max_bytes=200)[0] == b"1\n" * 100
    with pytest.raises(FileRefused, match="larger than"):
        read_user_file(path, key="k", max_bytes=199)


def test_a_server_run_naming_dev_zero_is_refused_before_anything_is_recorded(data, tmp_path):
    cfg = RunConfig.model_validate({
        "duration": 0.5, "dt": 1e-3, "excitation": {"kind": "ground-motion", "file": "/dev/zero"},
        "substructure": {"kind": "base-isolated"}})
    run = Run(cfg, out_dir=tmp_path / "rec", data_dirs=[data])
    exc = refusal(run.execute)
    assert isinstance(exc, SignalFileError) and "inside the server's data folders" in str(exc)
    assert run.state == "created" and not (tmp_path / "rec").exists()
    ok = Run(cfg.model_copy(update={"excitation": ground_motion("elcentro.AT2")}), out_dir=tmp_path / "rec",
             data_dirs=[data])
    assert ok.execute()["state"] == "completed"

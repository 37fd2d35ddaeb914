"""Every TOML file a user names is read by one reader with one set of limits
(engine.toml_file): a run config (eadc run --config), a campaign spec
(eadc campaign SPEC.toml, which had no size cap), the base config a spec
names by its ``config`` key, and, from the API, a spec's config file in the
server's data folders.  On each path: an oversized file and a FIFO are
refused at once without being read, a file nested too deeply is refused by
the same sentence, and bad TOML names the file and its line."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from engine.campaign import SpecError, load_spec
from engine.cli import load_config_file
from engine.config import ConfigError
from engine.files import MAX_FILE_BYTES
from engine.toml_file import MAX_DEPTH, TomlFileError, read_toml
from support.deadline import DEADLINE, outcome
from support.serving import REPO, Server


SMALL_SPEC = {"preset": "sim3", "set": {"duration": 0.2}, "grid": {"compensator.alpha": [10.0]}}


def refusal(fn) -> BaseException:
    """What ``fn()`` raised, failing if it returned or has not come back by
    ``DEADLINE`` (it then hangs on in a daemon thread)."""
    box = outcome(fn)
    assert "error" in box, f"read without complaint: {box.get('value')!r:.200}"
    return box["error"]


# The ways a TOML file reaches the engine from the command line: each returns
# a callable reading the file at ``path``, and the error type it raises.
def via_config(path, tmp_path):
    return lambda: load_config_file(str(path)), ConfigError


def via_spec(path, tmp_path):
    return lambda: load_spec(path), SpecError


def via_spec_config(path, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(f'config = "{path}"\n[grid]\n"compensator.alpha" = [10.0]\n')
    return lambda: load_spec(spec), SpecError


PATHS = [via_config, via_spec, via_spec_config]


def oversized(folder):
    path = folder / "big.toml"
    with path.open("wb") as f:       # sparse: 1 GiB on no disk space
        f.truncate(1 << 30)
    return path


def fifo(folder):
    path = folder / "pipe.toml"
    os.mkfifo(path)
    return path


def nested(folder):
    path = folder / "deep.toml"
    depth = MAX_DEPTH + 1            # tomllib parses it: only the reader's own limit refuses it
    path.write_text("duration = " + "[" * depth + "1" + "]" * depth + "\n")
    return path


def very_nested(folder):
    path = folder / "deeper.toml"    # beyond tomllib's recursion
    path.write_text("duration = " + "[" * 5000 + "\n")
    return path


def broken(folder):
    path = folder / "broken.toml"
    path.write_text('duration = 1.0\n\n[rig]\ntau = = 0.02\n')
    return path


def not_utf8(folder):
    path = folder / "latin1.toml"
    path.write_bytes('# r\xe9glage\nduration = 1.0\n'.encode("latin-1"))
    return path


CASES = {
    oversized: f"is 1024.0 MiB, larger than the {MAX_FILE_BYTES / 2**20:g} MiB a file may have",
    fifo: "is a named pipe (FIFO), not a regular file",
    nested: f"nested too deeply (more than {MAX_DEPTH} levels)",
    very_nested: f"nested too deeply (more than {MAX_DEPTH} levels)",
    broken: "is not valid TOML: Invalid value (at line 4, column 7)",
    not_utf8: "is not UTF-8 text (byte 3): save it as UTF-8 TOML",
}


@pytest.mark.parametrize("make", CASES, ids=lambda f: f.__name__)
@pytest.mark.parametrize("path_of", PATHS, ids=lambda f: f.__name__)
def test_every_toml_path_has_the_same_limits_and_words(tmp_path, path_of, make):
    path = make(tmp_path)
    fn, error = path_of(path, tmp_path)
    exc = refusal(fn)
    assert isinstance(exc, error), repr(exc)
    text = str(exc)
    assert str(path) in text and CASES[make] in text, text
    what = "campaign spec" if path_of is via_spec else "config file"
    assert text.startswith(f"{what} {path}"), text


def test_a_valid_file_reads_the_same_on_every_path(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text('preset = "sim3"\nduration = 0.4\n[compensator]\nalpha = 20.0\n')
    assert load_config_file(str(base)) == {"preset": "sim3", "duration": 0.4, "compensator": {"alpha": 20.0}}
    spec_file = tmp_path / "spec.toml"
    spec_file.write_text('config = "base.toml"\n[grid]\n"compensator.alpha" = [10.0, 30.0]\n')
    spec = load_spec(spec_file)
    assert spec.preset == "sim3" and spec.config == {"duration": 0.4, "compensator": {"alpha": 20.0}}
    assert spec.grid == {"compensator.alpha": [10.0, 30.0]} and spec.source == str(spec_file)
    # MAX_DEPTH levels are allowed: the limit is on what is beyond them
    depth = MAX_DEPTH - 2            # the document and its key's table are two of them
    deep = tmp_path / "deep.toml"
    deep.write_text("[a]\nb = " + "[" * depth + "1" + "]" * depth + "\n")
    assert read_toml(deep, what="config file", key="--config")["a"]["b"] is not None


def test_a_refusal_carries_the_file_and_the_reason(tmp_path):
    path = broken(tmp_path)
    with pytest.raises(TomlFileError) as info:
        read_toml(path, what="config file", key="--config")
    assert info.value.name == str(path) and info.value.reason.startswith("is not valid TOML")


def test_eadc_campaign_refuses_a_fifo_spec_at_once(tmp_path):
    """The spec file had no cap: ``eadc campaign`` on a FIFO blocked on its
    open for ever.  Now it exits 2 with the reader's sentence."""
    pipe = fifo(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "server.cli", "campaign", str(pipe), "--out", str(tmp_path / "c")],
                          capture_output=True, text=True, cwd=REPO, timeout=30)
    assert proc.returncode == 2, proc.stderr
    assert f"campaign spec {pipe}: is a named pipe (FIFO), not a regular file" in proc.stderr
    assert not (tmp_path / "c").exists()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("toml")
    (root / "data").mkdir()
    s = Server(root / "recordings", "--campaigns", str(root / "campaigns"), "--data-dir", str(root / "data"))
    s.root = root
    yield s
    s.close()


SERVER_CASES = {oversized: CASES[oversized], nested: CASES[nested], very_nested: CASES[very_nested],
                broken: CASES[broken], not_utf8: CASES[not_utf8]}


@pytest.mark.parametrize("make", SERVER_CASES, ids=lambda f: f.__name__)
def test_the_api_reads_a_spec_config_file_with_the_same_limits(server, make):
    """POST /api/campaigns with ``config`` naming a file of the data folder:
    the same refusals, as a 422 on spec.config naming the file (a file
    nested beyond tomllib's recursion was a 500), and no campaign folder."""
    path = make(server.root / "data")
    before = set((server.root / "campaigns").glob("*")) if (server.root / "campaigns").exists() else set()
    r = server.http.post("/api/campaigns", json={"spec": {**SMALL_SPEC, "config": path.name}})
    assert r.status_code == 422, r.text
    entry = r.json()["detail"][0]
    assert entry["key"] == "spec.config" and entry["value"] == path.name, entry
    assert entry["message"].startswith(f"config file {path.name}") and SERVER_CASES[make] in entry["message"], entry
    after = set((server.root / "campaigns").glob("*")) if (server.root / "campaigns").exists() else set()
    assert after == before, "a refused campaign leaves no folder"


def test_the_api_refuses_a_fifo_in_the_data_folder_at_once(server):
    path = fifo(server.root / "data")
    r = server.http.post("/api/campaigns", json={"spec": {**SMALL_SPEC, "config": path.name}}, timeout=DEADLINE)
    assert r.status_code == 422, r.text
    assert "must name a regular file" in r.json()["detail"][0]["message"]


@pytest.mark.parametrize("value", ["3", "[\"base.toml\"]", "{ duration = 1.0 }"])
def test_a_spec_config_that_is_not_a_file_name_is_refused_by_name(tmp_path, value):
    """``config = 3`` in a spec was a TypeError out of eadc campaign."""
    spec = tmp_path / "spec.toml"
    spec.write_text(f'preset = "sim3"\nconfig = {value}\n')
    with pytest.raises(SpecError, match=r"campaign spec: config = .*: allowed the name of a TOML file"):
        load_spec(spec)

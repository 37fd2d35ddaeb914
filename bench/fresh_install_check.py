"""A check of the future, by hand: does eadc-lab still install and pass its
tests with the newest releases of everything it depends on?

It makes a clean clone of this checkout's HEAD and a new virtual
environment in a temporary folder, upgrades pip, installs the project with
its test extras at the newest versions its bounds allow (``--upgrade
--upgrade-strategy eager``), and runs ``pytest -x -q``.  Then it prints a
table: the install and suite times, and each key package's version in the
new environment beside the one in the environment that ran this script, so
an upgrade that breaks shows which package moved.  A check, not a test:
run it before upgrading a dependency, or every week.

    python bench/fresh_install_check.py                 # the whole suite, stop at the first failure
    python bench/fresh_install_check.py -- tests/test_fuzz.py   # what follows -- goes to pytest
    python bench/fresh_install_check.py --keep          # keep the clone and venv (printed) to dig in

Exit status: pytest's (0 when everything passed).
"""
from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# the packages whose releases have broken, or could break, the suite
KEY = ["numpy", "numba", "scipy", "pydantic", "fastapi", "starlette", "uvicorn", "httpx", "mcap",
       "rerun-sdk", "dask", "pyarrow", "filterpy", "pytest", "hypothesis", "schemathesis", "playwright",
       "openapi-python-client"]


def sh(cmd: list[str], cwd: Path | None = None) -> tuple[int, float]:
    """Run ``cmd`` with its output on ours; its exit code and seconds."""
    print("$", " ".join(cmd), flush=True)
    t = time.monotonic()
    rc = subprocess.call(cmd, cwd=cwd)
    return rc, time.monotonic() - t


def versions(python: str) -> dict[str, str]:
    code = ("import importlib.metadata as m, json, sys\n"
            "out = {}\n"
            "for n in sys.argv[1:]:\n"
            "    try: out[n] = m.version(n)\n"
            "    except m.PackageNotFoundError: out[n] = '-'\n"
            "print(json.dumps(out))")
    return json.loads(subprocess.check_output([python, "-c", code, *KEY], text=True))


def here(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--keep", action="store_true", help="keep the clone and the venv")
    ap.add_argument("pytest_args", nargs="*", help="after --: arguments for pytest (default: -x -q)")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="eadc-fresh-"))
    clone, venv = tmp / "eadc-lab", tmp / "venv"
    python = str(venv / "bin" / "python")
    try:
        rc, _ = sh(["git", "clone", "-q", "--no-local", str(REPO), str(clone)])
        if rc:
            return rc
        rc, _ = sh([sys.executable, "-m", "venv", str(venv)])
        if rc:
            return rc
        rc, t_pip = sh([python, "-m", "pip", "install", "-q", "--upgrade", "pip"])
        rc, t_install = sh([python, "-m", "pip", "install", "-q", "--upgrade", "--upgrade-strategy", "eager",
                            "-e", ".[test]"], cwd=clone)
        if rc:
            print(f"the install failed (exit {rc}): a dependency cannot be resolved or built today")
            return rc
        new = versions(python)
        # the venv's bin first, so the tests' `eadc` is the clone's
        rc, t_suite = sh(["env", f"PATH={venv / 'bin'}:{os.environ.get('PATH', '/usr/bin:/bin')}",
                          python, "-m", "pytest",
                          *(args.pytest_args or ["-x", "-q"])], cwd=clone)
        print()
        print("| step | seconds |\n|---|---|")
        print(f"| pip upgrade | {t_pip:.0f} |\n| install, newest allowed | {t_install:.0f} |\n"
              f"| pytest {' '.join(args.pytest_args or ['-x', '-q'])} | {t_suite:.0f} |")
        print()
        print("| package | fresh install | this environment |\n|---|---|---|")
        for name in KEY:
            mark = "" if new[name] == here(name) else " (moved)"
            print(f"| {name} | {new[name]}{mark} | {here(name)} |")
        print(f"\npytest exit status {rc}: " + ("everything passed" if rc == 0 else
              "a fresh install fails; the packages that moved are marked"))
        return rc
    finally:
        if args.keep:
            print(f"kept {clone} and {venv}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())

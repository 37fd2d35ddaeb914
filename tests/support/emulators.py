"""The OpenFresco rig emulator (`python -m engine.cli rig-emulator`) as real
child processes on loopback ports, for the network-rig tests."""
from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


class Emulator:
    """`python -m engine.cli rig-emulator --port 0 ...` as a subprocess, its
    session lines collected, its command log read back."""

    def __init__(self, args: list[str], log: Path):
        self.log = log
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "engine.cli", "rig-emulator", "--port", "0", "--command-log", str(log), *args],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[str] = []
        self.port = None
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float = 10.0) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in list(self.lines):
                m = re.search(pattern, line)
                if m:
                    return m
            if self.proc.poll() is not None and not any(re.search(pattern, x) for x in self.lines):
                time.sleep(0.1)  # let the reader catch the last lines
                if not any(re.search(pattern, x) for x in self.lines):
                    break
            time.sleep(0.01)
        raise AssertionError(f"emulator never printed {pattern!r}; it printed: {self.lines}")

    def session_end(self) -> int:
        """The last session's number, once the emulator has finished it."""
        n = max(int(m) for m in re.findall(r"session (\d+) from .*: accepted", "\n".join(self.lines)))
        self.wait_for(rf"session {n} from .*: (terminate|the client closed|fault: dropping|connection lost)")
        return n

    def commands(self, session: int) -> np.ndarray:
        """The commands r (setTrialResponse) the session received, in order."""
        out = []
        for line in self.log.read_text().splitlines():
            s, _, code, value = line.split(",")
            if int(s) == session and float(code) == 3:
                out.append(float(value))
        return np.array(out)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@contextlib.contextmanager
def started(specs: dict, folder: Path):
    """Emulators by name (their CLI arguments), all listening; stopped after."""
    running = {name: Emulator(args, folder / f"{name}.csv") for name, args in specs.items()}
    try:
        for e in running.values():
            e.port = int(e.wait_for(r"listening on 127\.0\.0\.1:(\d+)", timeout=120).group(1))
        yield running
    finally:
        for e in running.values():
            e.stop()

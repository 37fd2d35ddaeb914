"""The station's alarm log: trips that latch until an operator acknowledges
them, kept in ``alarms.jsonl`` in the recordings folder so that a restart
keeps both the log and the latch.

A run that ends ``aborted`` (an interlock, the watchdog, the recorder, a
lost rig) or ``emergency-stopped`` adds a ``trip`` line; ``POST
/api/alarms/ack`` adds an ``ack`` line with the wall-clock time and the
client's address, and acknowledges every trip before it.  The latch is on
while a trip follows the last acknowledgement: the console keeps Start
disabled until then (the API itself does not refuse a run: scripts and
campaigns decide for themselves, docs/server.md).

One JSON object a line, appended and flushed (``os.fsync``) so a power cut
loses at most the line being written; a damaged line is skipped on reading
and counted, never fatal.
"""
from __future__ import annotations

import json
import logging
import os
import threading
from datetime import datetime, timezone
from pathlib import Path

log = logging.getLogger("eadc.server")

LOG_NAME = "alarms.jsonl"
LATCHING = ("aborted", "emergency-stopped")   # the verdicts (engine.run.VERDICTS) that latch
_RECENT = 200                                  # entries GET /api/alarms returns at most


def now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


class AlarmLog:
    def __init__(self, folder: Path):
        self.path = Path(folder) / LOG_NAME
        self._lock = threading.Lock()
        self._entries: list[dict] = []
        self.damaged_lines = 0

    def start(self) -> None:
        """Read the log the server left (the latch survives a restart)."""
        self._entries, self.damaged_lines = [], 0
        try:
            text = self.path.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return
        for line in text.splitlines():
            try:
                entry = json.loads(line)
            except ValueError:
                self.damaged_lines += 1
                continue
            if isinstance(entry, dict) and entry.get("kind") in ("trip", "ack"):
                self._entries.append(entry)
        if self.damaged_lines:
            log.warning("%s: %d damaged lines skipped", self.path, self.damaged_lines)

    def _append(self, entry: dict) -> None:
        line = json.dumps(entry, separators=(",", ":")) + "\n"
        with self._lock:
            try:
                with open(self.path, "a", encoding="utf-8") as f:
                    f.write(line)
                    f.flush()
                    os.fsync(f.fileno())
            except OSError as exc:   # the latch still holds in memory; the operator sees the log's state
                log.error("the alarm log %s cannot be written: %s", self.path, exc)
            self._entries.append(entry)

    def run_ended(self, status: dict) -> None:
        """A run's final status: a trip line if its verdict latches."""
        if status.get("verdict") not in LATCHING:
            return
        alarms = [e for e in status.get("events") or [] if e.get("severity") == "alarm"]
        first = alarms[0] if alarms else {}
        self._append({"kind": "trip", "wall": now_iso(), "run_id": status.get("id"),
                      "preset": status.get("preset"), "verdict": status["verdict"], "cause": status.get("cause"),
                      "reason": status.get("reason"), "t": first.get("t"), "event_wall": first.get("wall")})

    def acknowledge(self, client: str | None, live_run: str | None) -> dict:
        """Acknowledge every trip so far; returns the ack line."""
        pending = self.unacknowledged()
        entry = {"kind": "ack", "wall": now_iso(), "client": client, "live_run": live_run,
                 "acknowledged": [e.get("run_id") for e in pending]}
        self._append(entry)
        return entry

    def unacknowledged(self) -> list[dict]:
        with self._lock:
            entries = list(self._entries)
        out: list[dict] = []
        for e in entries:
            if e["kind"] == "ack":
                out = []
            else:
                out.append(e)
        return out

    def state(self) -> dict:
        """What GET /api/alarms and /api/health report."""
        pending = self.unacknowledged()
        with self._lock:
            recent = list(reversed(self._entries[-_RECENT:]))
        return {"latched": bool(pending), "unacknowledged": len(pending), "pending": pending,
                "entries": recent, "log": str(self.path)}

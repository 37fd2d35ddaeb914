"""A call that must come back: what a refused file (a FIFO opened blocking,
/dev/zero read whole) would never do."""
from __future__ import annotations

import threading

DEADLINE = 10.0  # s: generous; a file opened blocking or read whole never comes back


def outcome(fn, deadline: float = DEADLINE) -> dict:
    """What ``fn()`` returned (``"value"``) or raised (``"error"``), or a
    failure if it has not come back by ``deadline`` (it then hangs on in a
    daemon thread)."""
    box: dict = {}

    def call():
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the test
            box["error"] = exc

    worker = threading.Thread(target=call, daemon=True)
    worker.start()
    worker.join(deadline)
    assert not worker.is_alive(), f"not refused within {deadline:g} s: the file was read (or opened blocking)"
    return box

"""The application in process, for tests that need no socket: FastAPI's
``TestClient`` over ``server.app.create_app`` with folders of its own and no
viewer, reached under a loopback name (the guard answers only those)."""
from __future__ import annotations

import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

with warnings.catch_warnings():   # starlette's notice about httpx; the client works the same
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings
from support.serving import Api


@contextmanager
def app_client(folder: Path, **settings) -> Iterator[TestClient]:
    """A TestClient of a fresh app whose recordings, campaigns and data
    folders are under ``folder``; an exception in the app is an answer (500),
    as a real server would give, not raised into the test."""
    s = Settings(recordings=folder / "recordings", campaigns=folder / "campaigns",
                 data_dirs=(folder / "data",), viewer=False, **settings)
    (folder / "data").mkdir(parents=True, exist_ok=True)
    with TestClient(create_app(s), base_url="http://127.0.0.1", raise_server_exceptions=False) as client:
        yield client


class InProcess(Api):
    """``eadc serve --recordings <recordings> --no-viewer`` in this process,
    with the face of support.serving.Server that API tests use (``http``,
    ``recordings``, ``wait_for``, ``close``): the same app, routes, services
    and index, started and stopped by the app's own lifespan, and no process
    to start (a real one costs seconds: numba and Rerun load).

    ``settings`` are Settings' fields (``min_free_mb=16`` for
    ``--min-free-mb 16``); campaigns go beside the recordings, as
    support.serving.Server puts them."""

    def __init__(self, recordings: Path, **settings):
        s = Settings(recordings=recordings, campaigns=recordings.parent / "campaigns", viewer=False, **settings)
        self.recordings, self.token = recordings, s.token
        self.http = TestClient(create_app(s), base_url="http://127.0.0.1", raise_server_exceptions=False)
        self.http.__enter__()           # the lifespan: services started, the index read

    def close(self) -> None:
        """The lifespan's end: the active run stopped, the index closed."""
        self.http.__exit__(None, None, None)

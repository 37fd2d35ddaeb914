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

"""``create_app(settings)``: the FastAPI application.

Routers per resource (``server.routers``) and the live stream
(``server.stream``) over one ``RunService`` on ``app.state``; the dashboard
(``web/``) as static files at ``/``; errors as JSON ``{"detail": ...}``: a
sentence for 401/404/409/503, one ``{"key", "value", "message"}`` entry per
bad field for 422.
"""
from __future__ import annotations

import sys
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from engine import __version__
from engine.jsonable import jsonable

from . import stream
from .errors import InvalidConfig, ServiceError
from .routers import presets, recordings, runs
from .service import RunService
from .settings import Settings

REPO_WEB = Path(__file__).resolve().parents[1] / "web"
INSTALLED_WEB = Path(sys.prefix) / "share" / "eadc-lab" / "web"

_NO_DASHBOARD = """<!doctype html>
<html><head><meta charset="utf-8"><title>eadc-lab</title></head>
<body style="font-family: sans-serif; max-width: 40em; margin: 3em auto">
<h1>eadc-lab</h1>
<p>The dashboard files are not installed (looked for <code>{where}</code>).
The API runs: see <a href="/docs">/docs</a>, <a href="/api/health">/api/health</a>,
<a href="/api/runs">/api/runs</a> and <a href="/api/recordings">/api/recordings</a>.</p>
</body></html>
"""


def web_dir(settings: Settings) -> Path | None:
    """The dashboard folder: ``settings.web_dir``, else ``web/`` of the
    checkout (source tree or editable install), else the copy a wheel
    install put under ``<prefix>/share/eadc-lab/web``."""
    candidates = [settings.web_dir] if settings.web_dir else [REPO_WEB, INSTALLED_WEB]
    for d in candidates:
        if d is not None and (d / "index.html").is_file():
            return d
    return None


def create_app(settings: Settings | None = None, service: RunService | None = None) -> FastAPI:
    """The application.  ``service`` may be passed already started (the CLI
    starts it first, so a taken viewer port fails before anything serves);
    otherwise one is made and started with the app's lifespan."""
    settings = settings or Settings()
    service = service or RunService(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        service.start()
        try:
            yield
        finally:
            service.close()

    app = FastAPI(title="eadc-lab", version=__version__, lifespan=lifespan,
                  description="Real-time hybrid simulation with the EKF-based adaptive compensator "
                  "(EADC): start, watch and stop tests, and review their recordings.")
    app.state.service = service
    app.state.settings = settings

    @app.exception_handler(ServiceError)
    async def service_error(request: Request, exc: ServiceError):
        detail = exc.errors if isinstance(exc, InvalidConfig) else str(exc)
        return JSONResponse({"detail": jsonable(detail)}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def request_error(request: Request, exc: RequestValidationError):
        # the same shape as a bad config: one entry per field, body keys dotted
        out = []
        for e in exc.errors():
            loc = [str(p) for p in e.get("loc", ()) if p != "body"]
            msg = e.get("msg", "invalid")
            if e.get("type") == "extra_forbidden":
                msg = "unknown key: the request bodies are described at /docs"
            out.append({"key": ".".join(loc) or "(body)", "value": e.get("input"), "message": msg})
        return JSONResponse({"detail": jsonable(out)}, status_code=422)

    app.include_router(presets.router)
    app.include_router(runs.router)
    app.include_router(stream.router)
    app.include_router(recordings.router)

    web = web_dir(settings)
    if web is None:
        where = settings.web_dir or REPO_WEB

        @app.get("/", include_in_schema=False)
        def no_dashboard():
            return HTMLResponse(_NO_DASHBOARD.format(where=where / "index.html"))
    else:
        app.mount("/", StaticFiles(directory=web, html=True), name="web")
    return app

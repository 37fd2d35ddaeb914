"""Dependencies the routers declare: the services (``create_app`` puts one
``Services`` on ``app.state``), and the token check on mutating requests."""
from __future__ import annotations

import secrets

from fastapi import Depends, HTTPException, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from .guard import split_host
from .services import CampaignService, RecordingService, RunService, Services, ViewerService
from .settings import Settings

_bearer = HTTPBearer(auto_error=False, description="the token `eadc serve` printed or was given with --token")


def get_services(conn: HTTPConnection) -> Services:
    return conn.app.state.services


def get_settings(conn: HTTPConnection) -> Settings:
    return conn.app.state.services.settings


def get_runs(conn: HTTPConnection) -> RunService:
    return conn.app.state.services.runs


def get_recordings(conn: HTTPConnection) -> RecordingService:
    return conn.app.state.services.recordings


def get_campaigns(conn: HTTPConnection) -> CampaignService:
    return conn.app.state.services.campaigns


def get_viewer(conn: HTTPConnection) -> ViewerService:
    return conn.app.state.services.viewer


def client_host(conn: HTTPConnection) -> str | None:
    """The name the client reached this server by (its Host header, already
    checked by ``server.guard``), without the port."""
    name, _ = split_host(conn.headers.get("host", ""))
    return name or None


def require_token(credentials: HTTPAuthorizationCredentials | None = Depends(_bearer),
                  settings: Settings = Depends(get_settings)) -> None:
    """POST and DELETE: when the server has a token, the request must carry it."""
    token = settings.token
    if token is None:
        return
    given = credentials.credentials if credentials else None
    if given is None or not secrets.compare_digest(given.encode(), token.encode()):
        what = "a wrong token was given" if given else "no token was given"
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            f"this server requires a token for POST and DELETE requests and {what}: send the header "
            "'Authorization: Bearer <token>' with the token `eadc serve` printed at start (or was "
            "given with --token)",
            headers={"WWW-Authenticate": "Bearer"})

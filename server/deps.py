"""Dependencies the routers declare: the service, and the token check on
mutating requests."""
from __future__ import annotations

import secrets
from typing import TYPE_CHECKING

from fastapi import Depends, HTTPException, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

if TYPE_CHECKING:  # service -> stream -> deps: the service module imports this one
    from .service import RunService

_bearer = HTTPBearer(auto_error=False, description="the token `eadc serve` printed or was given with --token")


def get_service(conn: HTTPConnection) -> "RunService":
    """The app's one ``RunService`` (``create_app`` puts it on ``app.state``)."""
    return conn.app.state.service


def require_token(credentials: HTTPAuthorizationCredentials | None = Depends(_bearer),
                  service=Depends(get_service)) -> None:
    """POST and DELETE: when the server has a token, the request must carry it."""
    token = service.settings.token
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

"""What a request must pass before any router sees it (an ASGI middleware).

* **Host allow-list** (DNS rebinding): a page of evil.example whose name is
  made to resolve to 127.0.0.1 reaches the server with
  ``Host: evil.example``.  Accepted: the loopback names always
  (docker-compose publishes on 127.0.0.1); on a non-loopback ``--host``
  also the bound address and this machine's names and addresses; and every
  ``--allowed-host``.  Anything else: 421 with how to allow it.
* **Origin** (cross-site pages, CSRF): a WebSocket handshake, and every
  request but GET, HEAD and OPTIONS, that carries an ``Origin`` must come
  from this server's own origin (the request's scheme, http for a plain
  server, and the Host it was sent to: an ``https://`` page of the same
  name and port is another origin), else 403.  This covers the bodiless POSTs (stop, replay) a cross-site HTML
  form can send.  No ``Origin`` (curl, scripts, the CLI): allowed, as a
  browser always sends one with these requests.
* **Body cap**: a body above ``--max-body-kb`` is refused with 413 before
  it is read (``Content-Length``), or as soon as it passes the cap
  (chunked).  Nothing larger than the cap is ever held.

The Rerun viewer's own ports are not served by this application.
"""
from __future__ import annotations

import socket
from urllib.parse import urlsplit

import psutil
from starlette.datastructures import Headers
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .settings import Settings, is_loopback

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
_DEFAULT_PORT = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def host_names(settings: Settings) -> frozenset[str] | None:
    """The names the Host header may carry (lower case, IPv6 without
    brackets); None: any (``--allowed-host '*'``)."""
    extra = {_plain(h) for h in settings.allowed_hosts}
    if "*" in extra:
        return None
    names = set(LOOPBACK_NAMES) | extra
    if not is_loopback(settings.host):
        names |= machine_names()
        bound = _plain(settings.host)
        if bound not in ("0.0.0.0", "::", ""):
            names.add(bound)
    return frozenset(names)


def machine_names() -> set[str]:
    """This machine's host names and the addresses of its interfaces."""
    names = {socket.gethostname(), socket.getfqdn()}
    for addresses in psutil.net_if_addrs().values():
        for a in addresses:
            if a.family in (socket.AF_INET, socket.AF_INET6):
                names.add(a.address.split("%")[0])   # fe80::1%eth0: the zone is not part of a Host
    return {_plain(n) for n in names if n}


def _plain(name: str) -> str:
    return name.strip().lower().strip("[]").rstrip(".")


def split_host(value: str) -> tuple[str, int | None]:
    """``"Name:8000"`` -> ``("name", 8000)``; ``"[::1]"`` -> ``("::1", None)``."""
    value = value.strip().lower()
    if value.startswith("["):
        name, _, rest = value[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    elif value.count(":") == 1:
        name, _, port = value.partition(":")
    else:
        name, port = value, ""
    return name.rstrip("."), int(port) if port.isdigit() else None


_PAGE_SCHEME = {"http": "http", "ws": "http", "https": "https", "wss": "https"}


def same_origin(origin: str, host: str, scheme: str = "http") -> bool:
    """True if ``origin`` (scheme://name[:port]) is the origin of a page
    served from ``host`` (the request's Host header) over ``scheme`` (the
    request's: http or ws, https or wss).  The scheme counts: a page of
    https://127.0.0.1:8000 is not one of a server that speaks http there."""
    try:
        parts = urlsplit(origin)
        origin_port = parts.port
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return False
    if parts.scheme != _PAGE_SCHEME.get(scheme, "http"):
        return False
    default = _DEFAULT_PORT[parts.scheme]
    name, port = split_host(host)
    return _plain(parts.hostname) == _plain(name) and (origin_port or default) == (port or default)


class Guard:
    """The checks of the module docstring, around the whole application."""

    def __init__(self, app: ASGIApp, settings: Settings):
        self.app = app
        self.names = host_names(settings)
        self.max_body = settings.max_body_kb * 1024
        self.max_body_kb = settings.max_body_kb

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        host = headers.get("host", "")
        refusal = self._host_refusal(host)
        method = scope.get("method", "GET")
        origin = headers.get("origin")
        if refusal is None and origin is not None and (scope["type"] == "websocket" or method not in SAFE_METHODS) \
                and not same_origin(origin, host, scope.get("scheme", "http")):
            what = "open a live stream" if scope["type"] == "websocket" else f"send {method} requests"
            refusal = (403, f"cross-site request refused: a page of {origin[:100]} may not {what} here "
                            f"(its Origin is not this server's, {_PAGE_SCHEME.get(scope.get('scheme'), 'http')}://{host[:100]}). Use the dashboard "
                            "this server serves, or send the request without an Origin header (curl, scripts)")
        if refusal is not None:
            await self._refuse(scope, receive, send, *refusal)
            return
        if scope["type"] == "http" and method not in SAFE_METHODS:
            receive = await self._capped(scope, receive, send, headers)
            if receive is None:
                return
        await self.app(scope, receive, send)

    def _host_refusal(self, host: str) -> tuple[int, str] | None:
        if self.names is None:
            return None
        name, _ = split_host(host)
        if name in self.names:
            return None
        if not host:
            return 421, ("the request has no Host header: send the name this server is reached by "
                         "(e.g. Host: 127.0.0.1)")
        shown = name[:100]
        return 421, (f"this server does not answer to the name {shown!r} (Host header), which protects it "
                     "from pages of other sites (DNS rebinding). If that is a name of this machine, start "
                     f"eadc serve with --allowed-host {shown}")

    async def _capped(self, scope: Scope, receive: Receive, send: Send, headers: Headers):
        """``receive`` for the application, or None when the body was refused."""
        length = headers.get("content-length")
        if length is not None:
            if length.isdigit() and int(length) > self.max_body:
                await self._too_large(scope, receive, send, f"{int(length)} bytes")
                return None
            return receive
        # no length given (chunked): read up to the cap, then hand the body on
        body, more = bytearray(), True
        while more:
            message = await receive()
            if message["type"] != "http.request":   # the client went away
                return None
            body += message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > self.max_body:
                await self._too_large(scope, receive, send, "more than that")
                return None
        sent = False

        async def replay() -> Message:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": bytes(body), "more_body": False}
            return await receive()
        return replay

    async def _too_large(self, scope, receive, send, size: str) -> None:
        await self._refuse(scope, receive, send, 413, (
            f"the request body is too large: {size}, above this server's limit of {self.max_body} bytes "
            f"(eadc serve --max-body-kb {self.max_body_kb}). Send a smaller request: a ground motion goes "
            "in a file (excitation.file), not in the body"))

    @staticmethod
    async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, detail: str) -> None:
        response = JSONResponse({"detail": detail}, status_code=status,
                                headers={"Connection": "close"} if status == 413 else None)
        if scope["type"] == "http":
            await response(scope, receive, send)
        elif "websocket.http.response" in scope.get("extensions", {}):
            await response(scope, receive, send)   # the handshake's answer (ASGI denial response)
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})

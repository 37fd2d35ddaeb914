"""The API docs, offline: Swagger UI at ``/docs`` and ReDoc at ``/redoc``,
their scripts and styles from the installed fastapi-offline package (which
``create_app`` mounts at ``STATIC``), never from a CDN.

Each page is sent with a Content-Security-Policy that allows this server
only: the ReDoc bundle still names a logo on its CDN, which a lab without
internet would wait for, and which a lab with internet need not be told
about."""
from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse

STATIC = "/static-offline-docs"     # where fastapi-offline mounts its files
CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data:; font-src 'self' data:; worker-src 'self' blob:; connect-src 'self'")


def add_docs(app: FastAPI) -> None:
    """``/docs`` and ``/redoc`` for ``app`` (built with fastapi-offline's
    files mounted and its own pages off)."""
    title = app.title

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        page = get_swagger_ui_html(openapi_url=app.openapi_url, title=f"{title} - API docs",
                                   swagger_js_url=f"{STATIC}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{STATIC}/swagger-ui.css",
                                   swagger_favicon_url=f"{STATIC}/favicon.png")
        page.headers["Content-Security-Policy"] = CSP
        return page

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> HTMLResponse:
        page = get_redoc_html(openapi_url=app.openapi_url, title=f"{title} - ReDoc",
                              redoc_js_url=f"{STATIC}/redoc.standalone.js",
                              redoc_favicon_url=f"{STATIC}/favicon.png", with_google_fonts=False)
        page.headers["Content-Security-Policy"] = CSP
        return page

"""The eadc-lab service: FastAPI control API, live stream, Rerun viewer and
recordings, over ``engine`` (DESIGN.md, "Architecture": web -> server -> engine).

``create_app(settings)`` (``server.app``) builds the application;
``eadc serve`` (``server.cli``) runs it with uvicorn.
"""

# eadc-lab service: dashboard + REST API, Rerun gRPC server and web viewer.
#   docker compose up        (see docker-compose.yml and docs/server.md)
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app

COPY pyproject.toml README.md ./
COPY engine ./engine
COPY server ./server
COPY web ./web
RUN pip install . \
    && useradd --system --uid 10001 --user-group --create-home --home-dir /home/eadc eadc \
    && mkdir -p /app/recordings /app/data && chown eadc:eadc /app/recordings

# dashboard/API, Rerun gRPC, Rerun web viewer (the defaults of `eadc serve`)
EXPOSE 8000 9876 9090
VOLUME ["/app/recordings", "/app/data"]

# not root: a recording or a request cannot reach what only root may
USER eadc

# the API answers (Host 127.0.0.1: a loopback name, always allowed)
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; r = urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4); sys.exit(r.status != 200)"]

# --host 0.0.0.0 inside the container (the ports are published by compose);
# a token is then required on POST/DELETE: set EADC_TOKEN, or read the
# generated one from the log.
CMD ["eadc", "serve", "--host", "0.0.0.0"]

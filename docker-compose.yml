# One service: `eadc serve` with the dashboard/API, the Rerun gRPC server and
# the Rerun web viewer, the run files in ./recordings, and the ground-motion
# records runs may name (excitation.file) in ./data, mounted read-only.
#
#   docker compose up          then open http://127.0.0.1:8000/
#
# Inside the container the server listens on 0.0.0.0, so POST and DELETE need
# a token: set EADC_TOKEN before `up`, or read the generated one from the log
# (`docker compose logs eadc`).  The ports are published on the host's
# loopback interface only; drop the "127.0.0.1:" prefixes to reach the
# service from other machines of the lab (and give their names with
# --allowed-host if they are not this machine's).
#
# The server runs as a non-root user; ./recordings must be writable by it:
#   EADC_UID=$(id -u) EADC_GID=$(id -g) docker compose up
# (otherwise a start is refused with 503 naming the folder).
services:
  eadc:
    build: .
    image: eadc-lab
    user: "${EADC_UID:-10001}:${EADC_GID:-10001}"
    command: ["eadc", "serve", "--host", "0.0.0.0", "--recordings", "/app/recordings", "--data-dir", "/app/data"]
    ports:
      - "127.0.0.1:8000:8000"   # dashboard + REST API (--port)
      - "127.0.0.1:9876:9876"   # Rerun gRPC server (--grpc-port)
      - "127.0.0.1:9090:9090"   # Rerun web viewer (--web-port)
    volumes:
      - ./recordings:/app/recordings
      - ./data:/app/data:ro
    environment:
      EADC_TOKEN: ${EADC_TOKEN:-}
      HOME: /tmp          # a writable home for whichever user runs it
    restart: unless-stopped

# grindvis for one grinding cell with Docker Compose (v2, `docker compose`).
#
#   docker compose -f deploy/docker-compose.yml up -d --build
#   docker compose -f deploy/docker-compose.yml ps          # STATUS shows (healthy)
#   grpcurl -plaintext 127.0.0.1:50051 list
#
# Paths on the left of a volume are relative to this file's directory (deploy/).
# Host-side settings can be overridden with the environment or an .env file next to
# this file:
#   GRINDVIS_BIND_IP   host address the ports are published on (default 127.0.0.1: this PC
#                      only). Set the cell network's address to reach it from the robot
#                      controller, and configure TLS (+ tokens) first — see deploy/README.md.
#   GRINDVIS_SCANS     host directory the scanner writes to (mounted read-only at /scans)
#
# More than one cell on one host: copy this file per cell with its own project name,
# data volume, scan directory and host ports.

name: grindvis

services:
  grindvis:
    build:
      context: ..
      dockerfile: Dockerfile
    image: grindvis:0.1.0
    command: ["serve"]
    restart: unless-stopped
    # SIGTERM drains in-flight RPCs (a 1.5M-point Detect is ~1 s on 2 cores, a Calibrate
    # can be longer); Docker sends SIGKILL only after this.
    stop_signal: SIGTERM
    stop_grace_period: 30s
    environment:
      # The image already sets these; repeated here so the file says what runs.
      GRINDVIS_LISTEN: "0.0.0.0:50051"
      GRINDVIS_DATA_DIR: /data
      GRINDVIS_SCAN_DIR: /scans
      GRINDVIS_METRICS_LISTEN: "0.0.0.0:9464"
      GRINDVIS_LOG_FORMAT: json
      RUST_LOG: info
      # Your robot's model (replace the nominal table before calibrating a real cell):
      # GRINDVIS_ROBOT: /etc/grindvis/robot.toml
      # Further keys from a config file (the variables above still win over it):
      # GRINDVIS_CONFIG: /etc/grindvis/grindvis.toml
      #
      # On a plant network: TLS and bearer tokens (files mounted under /etc/grindvis/).
      # With TLS on, change the healthcheck below to https (see there).
      # GRINDVIS_TLS_CERT: /etc/grindvis/tls/server.pem        # certificate chain, PEM
      # GRINDVIS_TLS_KEY: /etc/grindvis/tls/server.key         # private key, PEM
      # GRINDVIS_TLS_CLIENT_CA: /etc/grindvis/tls/clients-ca.pem   # mutual TLS
      # GRINDVIS_TOKENS_FILE: /etc/grindvis/tokens.toml        # roles operator / admin
    volumes:
      # Workpieces and calibration history (a named volume starts owned by uid 10001; a
      # host directory instead must be `chown 10001:10001`).
      - grindvis-data:/data
      # The scanner's output: `path` clouds in requests resolve here; never written.
      - ${GRINDVIS_SCANS:-/srv/grindvis/scans}:/scans:ro
      # - ./robot/efort-er3a-c60.toml:/etc/grindvis/robot.toml:ro
      # - ./grindvis.toml:/etc/grindvis/grindvis.toml:ro
      # - /etc/grindvis/tls:/etc/grindvis/tls:ro            # readable by uid 10001
      # - /etc/grindvis/tokens.toml:/etc/grindvis/tokens.toml:ro
    ports:
      - "${GRINDVIS_BIND_IP:-127.0.0.1}:50051:50051"   # gRPC
      - "${GRINDVIS_BIND_IP:-127.0.0.1}:9464:9464"     # Prometheus /metrics (plaintext HTTP)
    healthcheck:
      test: ["CMD", "grindvis", "health", "--addr", "http://127.0.0.1:50051"]
      # With TLS (the server certificate must also name `localhost`):
      # test: ["CMD", "grindvis", "health", "--addr", "https://localhost:50051",
      #        "--ca", "/etc/grindvis/tls/ca.pem"]
      # and with mutual TLS add "--cert", "/etc/grindvis/tls/probe.pem", "--key", "/etc/grindvis/tls/probe.key"
      # (a client certificate issued by tls_client_ca).
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 15s
    # Sizing from BENCHMARKS.md: ~570 MB measured with a 1 GiB model cache, a cached model
    # and a 1.5M-point scan in flight. Raise with model_cache_mb.
    mem_reservation: 1g
    mem_limit: 2g
    read_only: true
    cap_drop: [ALL]
    security_opt:
      - no-new-privileges:true
    logging:
      driver: json-file
      options:
        max-size: "10m"
        max-file: "5"

volumes:
  grindvis-data:

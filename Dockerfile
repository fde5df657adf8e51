# grindvis — container image of `grindvis serve` (one instance per grinding cell).
#
#   docker build -t grindvis:0.1.0 .
#   docker run --rm -p 127.0.0.1:50051:50051 -p 127.0.0.1:9464:9464 \
#       -v grindvis-data:/data -v /srv/grindvis/scans:/scans:ro grindvis:0.1.0
#
# The image listens on 0.0.0.0:50051 (it has to, to be reachable from outside the
# container) in plaintext. On a plant network configure TLS and bearer tokens
# (GRINDVIS_TLS_CERT, GRINDVIS_TLS_KEY, GRINDVIS_TLS_CLIENT_CA, GRINDVIS_TOKENS_FILE or the
# same keys in a --config file): see deploy/README.md.

ARG RUST_VERSION=1

# ---- build -------------------------------------------------------------------------------
FROM rust:${RUST_VERSION}-slim-bookworm AS build
WORKDIR /src

# Dependencies first, so that a change to the sources does not rebuild them: the workspace
# and crate manifests, the lock file, the service's build script and the proto it compiles,
# with stub sources (the [[bench]] targets in Cargo.toml must exist for the manifest to load).
COPY Cargo.toml Cargo.lock ./
COPY crates/core/Cargo.toml crates/core/
COPY crates/io/Cargo.toml crates/io/
COPY crates/service/Cargo.toml crates/service/build.rs crates/service/
COPY crates/synth/Cargo.toml crates/synth/
COPY proto ./proto
RUN for c in core io service synth; do mkdir -p crates/$c/src && : > crates/$c/src/lib.rs; done \
 && mkdir -p src benches \
 && echo 'fn main() {}' > src/main.rs \
 && for b in $(awk '/^\[\[bench\]\]/{f=1;next} f&&/^name/{gsub(/"/,"",$3);print $3;f=0}' Cargo.toml); do \
        echo 'fn main() {}' > benches/$b.rs; done \
 && cargo build --release --locked --bin grindvis \
 && rm -rf src benches crates/*/src

# The real sources. COPY keeps the files' modification times, which may be older than the
# stub build: touch the crate roots so cargo rebuilds the crates themselves.
COPY . .
RUN touch src/main.rs crates/*/src/lib.rs \
 && cargo build --release --locked --bin grindvis \
 && install -m 0755 target/release/grindvis /usr/local/bin/grindvis

# ---- run ---------------------------------------------------------------------------------
FROM debian:bookworm-slim

LABEL org.opencontainers.image.title="grindvis" \
      org.opencontainers.image.description="3D vision service for a robotic grinding cell (gRPC)" \
      org.opencontainers.image.licenses="MIT OR Apache-2.0"

RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && groupadd --system --gid 10001 grindvis \
 && useradd --system --uid 10001 --gid 10001 --home-dir /data --no-create-home \
        --shell /usr/sbin/nologin grindvis \
 && mkdir -p /data /scans /etc/grindvis \
 && chown 10001:10001 /data \
 && chmod 0750 /data

COPY --from=build /usr/local/bin/grindvis /usr/local/bin/grindvis

# Container defaults; the environment beats a --config file, flags beat the environment.
# /scans is where `path` clouds resolve: mount the scanner's output there read-only.
ENV GRINDVIS_LISTEN=0.0.0.0:50051 \
    GRINDVIS_DATA_DIR=/data \
    GRINDVIS_SCAN_DIR=/scans \
    GRINDVIS_METRICS_LISTEN=0.0.0.0:9464 \
    GRINDVIS_LOG_FORMAT=json

# Workpieces and calibration history: must outlive the container.
VOLUME ["/data"]
WORKDIR /data
USER 10001:10001

# 50051 gRPC (VisionService, grpc.health.v1.Health, reflection); 9464 Prometheus /metrics.
EXPOSE 50051 9464

# Plaintext probe of the health service (health stays open without a token). With TLS
# configured, override it (docker run --health-cmd, or compose `healthcheck`) with
#   grindvis health --addr https://localhost:50051 --ca CA.pem [--cert C.pem --key C.key]
# (the server certificate must name localhost; --cert/--key only with mutual TLS).
HEALTHCHECK --interval=10s --timeout=3s --start-period=15s --retries=3 \
    CMD ["grindvis", "health", "--addr", "http://127.0.0.1:50051"]

# SIGTERM: stop accepting, drain in-flight RPCs (a Detect takes ~1 s), exit 0. Give it time:
# `docker stop -t 30`, compose stop_grace_period, Kubernetes terminationGracePeriodSeconds.
STOPSIGNAL SIGTERM
ENTRYPOINT ["grindvis"]
CMD ["serve"]

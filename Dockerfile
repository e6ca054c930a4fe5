# syntax=docker/dockerfile:1
# boothcap aggregator image: build the one binary, run it as an unprivileged user with its data
# in /data. The aggregator listens on 0.0.0.0 and so refuses to start without BOOTHCAP_TOKEN.
#
#   docker build -t boothcap .
#   docker run -d -p 8080:8080 -e BOOTHCAP_TOKEN=... -v boothcap-data:/data boothcap

FROM rust:1-bookworm AS builder
WORKDIR /src
# The whole context (see .dockerignore): the workspace, migrations/ (embedded by sqlx::migrate!)
# and web/ (embedded by rust-embed) are all read at compile time.
COPY . .
# The cache mounts keep the crate registry and the build between image builds; the binary is
# copied out of the cached target dir in the same step.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked \
 && install -D -m 0755 target/release/boothcap /out/boothcap

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --user-group --home-dir /data --no-create-home boothcap \
 && mkdir -p /data \
 && chown boothcap:boothcap /data
COPY --from=builder /out/boothcap /usr/local/bin/boothcap
USER boothcap
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8080
ENV BOOTHCAP_LISTEN=0.0.0.0:8080 \
    BOOTHCAP_DATA_DIR=/data
# The image has no curl: bash's /dev/tcp asks /healthz (open, no token needed) on the listen port.
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
  CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/${BOOTHCAP_LISTEN##*:} && printf 'GET /healthz HTTP/1.0\\r\\nHost: localhost\\r\\n\\r\\n' >&3 && grep -q '\"status\":\"ok\"' <&3"]
ENTRYPOINT ["boothcap", "aggregator"]

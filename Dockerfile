# syntax=docker/dockerfile:1
# afdi: the HTTP service.
#   docker build -t afdi .
#   docker run -p 8080:8080 -v afdi-data:/data -e AFDI_TOKEN=<at least 16 characters> afdi
# Without a token (AFDI_TOKEN or AFDI_TOKEN_FILE, e.g. a secret under /run/secrets) the server
# listens on the container's loopback only, unreachable through -p, and says so in its log;
# AFDI_ALLOW_UNAUTHENTICATED_REMOTE=true serves without authentication (trusted networks only).

# --- build -------------------------------------------------------------------------------
# Every path the build needs, and only those: the workspace manifest and lock file, each member
# (the root package `afdi`: src/, static/ embedded in the binary; the library `core/`), the
# benches, which the root manifest declares, so cargo wants their files even for `--bin`, and
# the example model files (some sources embed them; the image ships them under /examples).
# `.ci/dockerfile-check.sh` (run by .ci/run) checks this list with `cargo metadata` on a copy of
# exactly these paths.
FROM rust:1.95-slim-trixie AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY core ./core
COPY src ./src
COPY static ./static
COPY benches ./benches
COPY examples ./examples
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin afdi \
 && cp target/release/afdi /usr/local/bin/afdi

# --- run ---------------------------------------------------------------------------------
FROM debian:trixie-slim
RUN useradd --system --uid 10001 --user-group --no-create-home --home-dir /nonexistent \
        --shell /usr/sbin/nologin afdi \
 && mkdir /data \
 && chown afdi:afdi /data
COPY --from=build /usr/local/bin/afdi /usr/local/bin/afdi
COPY --from=build /src/examples /examples
USER afdi:afdi
ENV AFDI_ADDR=0.0.0.0:8080 \
    AFDI_DATA_DIR=/data \
    AFDI_SHUTDOWN_GRACE_SECS=4 \
    RUST_LOG=info
VOLUME ["/data"]
EXPOSE 8080
# `afdi healthcheck` calls GET /health on AFDI_ADDR (0.0.0.0 means loopback, which the server
# always listens on): no curl, and no token (/health is open)
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD ["afdi", "healthcheck"]
# SIGTERM: stop accepting, end event streams, mark running jobs interrupted, finish requests in
# flight, exit 0, within 2 × AFDI_SHUTDOWN_GRACE_SECS (4 s here: inside docker stop's 10 s)
STOPSIGNAL SIGTERM
ENTRYPOINT ["afdi"]
CMD ["serve"]

# scenecast service image: multi-stage, the bundled models inside, non-root, HEALTHCHECK.
#   docker build -t scenecast . && docker run -p 8080:8080 scenecast
# Base images are arguments so that machines without a registry can build from local images
# (see docs/container.md).
ARG BUILD_IMAGE=docker.io/library/rust:1.95-slim-bookworm
ARG RUNTIME_IMAGE=docker.io/library/debian:bookworm-slim

FROM ${BUILD_IMAGE} AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock openapi.yaml ./
COPY src ./src
COPY crates ./crates
COPY benches ./benches
# The viewer page (GET /viewer) builds the example scenes in.
COPY examples ./examples
RUN cargo build --release --locked --bin scenecast \
 && strip target/release/scenecast

FROM ${RUNTIME_IMAGE}
COPY --from=build /src/target/release/scenecast /usr/local/bin/scenecast
COPY models /opt/scenecast/models
ENV SCENECAST_MODELS=/opt/scenecast/models \
    SCENECAST_HOST=0.0.0.0 \
    SCENECAST_PORT=8080 \
    SCENECAST_LOG_JSON=true
# A numeric uid, so no user database is needed in the runtime image.
USER 10001:10001
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s --retries=3 CMD ["scenecast", "healthcheck"]
ENTRYPOINT ["scenecast"]
CMD ["serve"]

# Multi-stage build of lps. CPU by default; for CUDA set the build args, e.g.
#   --build-arg BASE=nvidia/cuda:13.0.0-cudnn-runtime-ubuntu24.04 --build-arg TORCH=cuda
# (the builder then uses a CUDA torch wheel through LIBTORCH_USE_PYTORCH; see README "GPU build").
ARG BASE=debian:bookworm-slim
FROM rust:1-bookworm AS build
RUN apt-get update -q && apt-get install -y -q patchelf libhdf5-dev pkg-config unzip python3-pip python3-venv && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
# The same set-up script as on a developer machine: CPU libtorch 2.13.0 in /deps.
RUN LPS_DEPS=/deps bash scripts/setup.sh > /tmp/env && . /tmp/env && cargo build --release --locked && \
    mkdir -p /out/lib && cp target/release/lps /out/ && cp -a "$LIBTORCH/lib/." /out/lib/

FROM ${BASE}
RUN apt-get update -q && apt-get install -y -q libhdf5-103-1 libgomp1 ca-certificates && rm -rf /var/lib/apt/lists/* && \
    useradd --system --uid 10001 --home /nonexistent lps
COPY --from=build /out/lib /opt/lps/lib
COPY --from=build /out/lps /opt/lps/bin/lps
ENV LD_LIBRARY_PATH=/opt/lps/lib
USER lps
# Secure by default, as deploy/compose.yaml and deploy/k8s: gRPC over TLS with bearer tokens,
# /metrics behind its own scraper token, and a plaintext health-only port (50052) for probes
# that cannot speak TLS. The four files are mounted at /run/secrets (docker/podman secrets,
# compose `secrets:`, a k8s Secret volume); without them the server refuses to start, naming
# the missing file. For a local plaintext trial, override the command:
#   docker run ... lps:latest serve --model /models/bundle --addr 0.0.0.0:50051
EXPOSE 50051 50052 9464
# grpc.health.v1 through the binary itself on the health-only port (`lps health` exits 0 only
# when SERVING).
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s CMD ["/opt/lps/bin/lps", "health", "--addr", "http://127.0.0.1:50052"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["/opt/lps/bin/lps"]
CMD ["serve", "--model", "/models/bundle", "--addr", "0.0.0.0:50051", "--metrics-addr", "0.0.0.0:9464", \
     "--health-addr", "0.0.0.0:50052", \
     "--tls-cert", "/run/secrets/lps_tls_cert", "--tls-key", "/run/secrets/lps_tls_key", \
     "--token-file", "/run/secrets/lps_tokens", "--metrics-token-file", "/run/secrets/lps_metrics_token", \
     "--drain-delay-s", "5", "--drain-timeout-s", "20"]

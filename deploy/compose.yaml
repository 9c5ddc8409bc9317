# lps + Prometheus + Grafana, secure by default: gRPC over TLS with bearer tokens, `/metrics`
# behind its own scraper token, and a plaintext health-only port (50052) for the health check,
# which cannot speak TLS. `docker compose -f deploy/compose.yaml up` (or podman-compose) with the
# image built from deploy/Dockerfile, a model bundle in ./bundle (mounted read-only) and the
# secrets in deploy/secrets/ (not committed):
#   server.pem, server.key   the server's certificate chain and key (PEM)
#   tokens                   the robots' bearer tokens, one per line
#   metrics-token            Prometheus's token for /metrics (not one of the robots')
secrets:
  lps_tls_cert: {file: ./secrets/server.pem}
  lps_tls_key: {file: ./secrets/server.key}
  lps_tokens: {file: ./secrets/tokens}
  lps_metrics_token: {file: ./secrets/metrics-token}
services:
  lps:
    image: lps:latest
    build: {context: .., dockerfile: deploy/Dockerfile}
    command: ["serve", "--model", "/models/bundle", "--addr", "0.0.0.0:50051", "--metrics-addr", "0.0.0.0:9464",
              "--health-addr", "0.0.0.0:50052", "--threads", "1",
              "--tls-cert", "/run/secrets/lps_tls_cert", "--tls-key", "/run/secrets/lps_tls_key",
              "--token-file", "/run/secrets/lps_tokens", "--metrics-token-file", "/run/secrets/lps_metrics_token",
              "--drain-delay-s", "5", "--drain-timeout-s", "20"]
    secrets: [lps_tls_cert, lps_tls_key, lps_tokens, lps_metrics_token]
    volumes: ["../bundle:/models/bundle:ro"]
    ports: ["50051:50051"]
    healthcheck:
      test: ["CMD", "/opt/lps/bin/lps", "health", "--addr", "http://127.0.0.1:50052"]
      interval: 10s
      timeout: 3s
      start_period: 30s
    stop_signal: SIGTERM
    stop_grace_period: 30s
  prometheus:
    image: prom/prometheus:v2.42.0
    secrets: [lps_metrics_token]
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus/rules.yml:/etc/prometheus/rules.yml:ro
    ports: ["127.0.0.1:9090:9090"]
  grafana:
    image: grafana/grafana:10.4.2
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports: ["127.0.0.1:3000:3000"]

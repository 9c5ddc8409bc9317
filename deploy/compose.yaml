# lps + Prometheus + Grafana. `docker compose -f deploy/compose.yaml up` (or podman-compose) with
# the image built from deploy/Dockerfile and a model bundle in ./bundle (mounted read-only).
services:
  lps:
    image: lps:latest
    build: {context: .., dockerfile: deploy/Dockerfile}
    command: ["serve", "--model", "/models/bundle", "--addr", "0.0.0.0:50051", "--metrics-addr", "0.0.0.0:9464", "--threads", "1"]
    volumes: ["../bundle:/models/bundle:ro"]
    ports: ["50051:50051", "9464:9464"]
    stop_signal: SIGTERM
    stop_grace_period: 30s
  prometheus:
    image: prom/prometheus:v2.42.0
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus/rules.yml:/etc/prometheus/rules.yml:ro
    ports: ["9090:9090"]
  grafana:
    image: grafana/grafana:10.4.2
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports: ["3000:3000"]

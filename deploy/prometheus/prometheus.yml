# Prometheus scrape config for lps (used by compose.yaml; the test writes its own with loopback
# addresses and a 1 s interval).
global:
  scrape_interval: 5s
  evaluation_interval: 5s
rule_files:
  - /etc/prometheus/rules.yml
scrape_configs:
  - job_name: lps
    # lps serves /metrics behind --metrics-token-file (compose mounts the same secret here).
    authorization:
      credentials_file: /run/secrets/lps_metrics_token
    static_configs:
      - targets: ["lps:9464"]

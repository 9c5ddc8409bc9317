# Prometheus Operator scrape of every lps pod's /metrics, with the scraper's own bearer token
# (Secret lps-metrics-token, key `token`: the file lps reads with --metrics-token-file).
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: lps
  labels: {app: lps}
spec:
  selector:
    matchLabels: {app: lps}
  podMetricsEndpoints:
    - port: metrics
      path: /metrics
      interval: 5s
      authorization:
        type: Bearer
        credentials: {name: lps-metrics-token, key: token}

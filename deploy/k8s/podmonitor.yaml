# Prometheus Operator scrape of every lps pod's /metrics.
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: lps
  labels: {app: lps}
spec:
  selector:
    matchLabels: {app: lps}
  podMetricsEndpoints:
    - {port: metrics, path: /metrics, interval: 5s}

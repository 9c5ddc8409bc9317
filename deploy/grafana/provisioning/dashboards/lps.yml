apiVersion: 1
providers:
  - name: lps
    folder: lps
    type: file
    options:
      path: /var/lib/grafana/dashboards

groups:
  - name: lps-recording
    rules:
      - record: lps:request_duration_seconds:p99
        expr: histogram_quantile(0.99, sum by (le, method) (rate(lps_request_duration_seconds_bucket[1m])))
      - record: lps:request_error_ratio
        expr: sum(rate(lps_requests_total{status!="Ok"}[1m])) / clamp_min(sum(rate(lps_requests_total[1m])), 1e-9)
      - record: lps:plans_scored:rate1m
        expr: sum(rate(lps_plans_scored_total[1m]))
  - name: lps-alerts
    rules:
      - alert: LpsHighP99Latency
        expr: lps:request_duration_seconds:p99{method="Steer"} > 0.25
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "lps Steer p99 above 250 ms for 5 minutes (closed-loop control budget)"
      - alert: LpsErrorRatio
        expr: lps:request_error_ratio > 0.05
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "more than 5% of lps requests fail"
      - alert: LpsQueueSaturated
        expr: max_over_time(lps_queue_depth[5m]) > 200 or sum(rate(lps_requests_total{status="ResourceExhausted"}[5m])) > 0
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "lps admission queue near its bound or refusing requests (scale out)"
      - alert: LpsMemoryBudgetNearFull
        expr: max_over_time(lps_memory_charged_bytes[5m]) > 0.9 * on() group_left() max(lps_memory_budget_bytes)
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "lps requests hold over 90% of the memory budget (large images: raise --memory-budget-mb or shrink frames client-side)"

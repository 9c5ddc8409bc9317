# Unit tests of rules.yml's alerts: `promtool test rules deploy/prometheus/rules_test.yml`
# (tests/prometheus.rs runs it). Each alert fires on the traffic it is for, after its `for`,
# and stays quiet on healthy traffic and on a fresh server whose series are all at zero.
rule_files:
  - rules.yml
evaluation_interval: 1m
tests:
  # 1 request/s of which 0.2/s fail: an error ratio of 1/6 for 20 minutes.
  - interval: 1m
    input_series:
      - series: 'lps_requests_total{method="Steer",status="Ok"}'
        values: '0+60x20'
      - series: 'lps_requests_total{method="Steer",status="Internal"}'
        values: '0+12x20'
    alert_rule_test:
      - eval_time: 4m
        alertname: LpsErrorRatio
        exp_alerts: []
      - eval_time: 10m
        alertname: LpsErrorRatio
        exp_alerts:
          - exp_labels: {severity: warning}
            exp_annotations: {summary: "more than 5% of lps requests fail"}
  # 1% failing is below the 5% bound.
  - interval: 1m
    input_series:
      - series: 'lps_requests_total{method="Steer",status="Ok"}'
        values: '0+594x20'
      - series: 'lps_requests_total{method="Steer",status="Internal"}'
        values: '0+6x20'
    alert_rule_test:
      - eval_time: 15m
        alertname: LpsErrorRatio
        exp_alerts: []
  # Every Steer takes 0.1-0.5 s (p99 interpolates to ~0.5 s), Score is fast.
  - interval: 1m
    input_series:
      - series: 'lps_request_duration_seconds_bucket{method="Steer",le="0.1"}'
        values: '0x20'
      - series: 'lps_request_duration_seconds_bucket{method="Steer",le="0.5"}'
        values: '0+60x20'
      - series: 'lps_request_duration_seconds_bucket{method="Steer",le="+Inf"}'
        values: '0+60x20'
      - series: 'lps_request_duration_seconds_bucket{method="Score",le="0.1"}'
        values: '0+60x20'
      - series: 'lps_request_duration_seconds_bucket{method="Score",le="+Inf"}'
        values: '0+60x20'
    alert_rule_test:
      - eval_time: 10m
        alertname: LpsHighP99Latency
        exp_alerts:
          - exp_labels: {severity: warning, method: Steer}
            exp_annotations: {summary: "lps Steer p99 above 250 ms for 5 minutes (closed-loop control budget)"}
  # A queue held near its bound.
  - interval: 1m
    input_series:
      - series: 'lps_queue_depth'
        values: '250x20'
    alert_rule_test:
      - eval_time: 1m
        alertname: LpsQueueSaturated
        exp_alerts: []
      - eval_time: 5m
        alertname: LpsQueueSaturated
        exp_alerts:
          - exp_labels: {severity: critical}
            exp_annotations: {summary: "lps admission queue near its bound or refusing requests (scale out)"}
  # Requests refused for a full queue, with a short queue reading.
  - interval: 1m
    input_series:
      - series: 'lps_queue_depth'
        values: '3x20'
      - series: 'lps_requests_total{method="Steer",status="ResourceExhausted"}'
        values: '0+30x20'
    alert_rule_test:
      - eval_time: 10m
        alertname: LpsQueueSaturated
        exp_alerts:
          - exp_labels: {severity: critical}
            exp_annotations: {summary: "lps admission queue near its bound or refusing requests (scale out)"}
  # Requests holding most of the memory budget for minutes, then a server whose charges stay low.
  - interval: 1m
    input_series:
      - series: 'lps_memory_budget_bytes'
        values: '1000x20'
      - series: 'lps_memory_charged_bytes'
        values: '950x20'
    alert_rule_test:
      - eval_time: 3m
        alertname: LpsMemoryBudgetNearFull
        exp_alerts: []
      - eval_time: 10m
        alertname: LpsMemoryBudgetNearFull
        exp_alerts:
          - exp_labels: {severity: warning}
            exp_annotations: {summary: "lps requests hold over 90% of the memory budget (large images: raise --memory-budget-mb or shrink frames client-side)"}
  - interval: 1m
    input_series:
      - series: 'lps_memory_budget_bytes'
        values: '1000x20'
      - series: 'lps_memory_charged_bytes'
        values: '300x20'
    alert_rule_test:
      - eval_time: 15m
        alertname: LpsMemoryBudgetNearFull
        exp_alerts: []
  # A fresh, idle server: every series exported at zero (as lps does from start), no alert.
  - interval: 1m
    input_series:
      - series: 'lps_requests_total{method="Steer",status="Ok"}'
        values: '0x20'
      - series: 'lps_queue_depth'
        values: '0x20'
      - series: 'lps_request_duration_seconds_bucket{method="Steer",le="+Inf"}'
        values: '0x20'
    alert_rule_test:
      - eval_time: 15m
        alertname: LpsErrorRatio
        exp_alerts: []
      - eval_time: 15m
        alertname: LpsQueueSaturated
        exp_alerts: []
      - eval_time: 15m
        alertname: LpsHighP99Latency
        exp_alerts: []
      - eval_time: 15m
        alertname: LpsMemoryBudgetNearFull
        exp_alerts: []

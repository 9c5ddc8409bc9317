"""A fresh `lps serve` exports its lps_* counters and gauges at zero before any request, so
dashboards and alert rules read 0 instead of "no data" (the real binary, scraped over HTTP)."""

import json
import urllib.request

from conftest import start_server


def test_a_fresh_server_exports_every_counter_and_gauge_at_zero(bundle, tmp_path):
    with start_server(bundle, tmp_path):
        metrics = json.loads((tmp_path / "ready.json").read_text())["metrics"]
        text = urllib.request.urlopen(f"http://{metrics}/metrics", timeout=10).read().decode()
    series = {line.rsplit(" ", 1)[0]: float(line.rsplit(" ", 1)[1]) for line in text.splitlines() if line.startswith("lps_")}
    expected = [
        'lps_requests_dropped_total{reason="deadline"}',
        'lps_requests_dropped_total{reason="cancelled"}',
        'lps_model_failures_total{scope="batch"}',
        'lps_model_failures_total{scope="request"}',
        'lps_connections_closed_total{reason="max_connections"}',
        'lps_connections_closed_total{reason="idle"}',
        'lps_requests_total{method="Steer",status="Ok"}',
        'lps_requests_total{method="Score",status="Ok"}',
        "lps_plans_scored_total",
        "lps_unauthenticated_total",
        "lps_queue_depth",
    ]
    for name in expected:
        assert series.get(name) == 0.0, f"{name} missing or not 0 in:\n{text}"

"""The shipped compose file is secure by default, and every flag it passes is a real flag of
the real binary's `lps serve`."""

import json
import os
import pathlib
import re
import subprocess

import yaml

ROOT = pathlib.Path(__file__).resolve().parents[2]
LPS = os.environ.get("LPS_BIN", str(ROOT / "target" / "release" / "lps"))


def test_compose_serves_tls_and_tokens_with_a_separate_scraper_token_and_a_plaintext_health_port():
    compose = yaml.safe_load((ROOT / "deploy" / "compose.yaml").read_text())
    lps = compose["services"]["lps"]
    command = lps["command"]
    flags = {a: command[i + 1] for i, a in enumerate(command[:-1]) if a.startswith("--")}
    for flag in ("--tls-cert", "--tls-key", "--token-file", "--metrics-token-file", "--health-addr"):
        assert flag in flags, f"compose's lps serve lacks {flag}"
    assert flags["--tls-cert"].startswith("/run/secrets/") and flags["--token-file"].startswith("/run/secrets/")
    assert flags["--metrics-token-file"] != flags["--token-file"], "the scraper's token is not the robots'"
    # Every secret the service mounts is declared; the health check speaks to the health port.
    assert set(lps["secrets"]) <= set(compose["secrets"])
    health_port = flags["--health-addr"].rsplit(":", 1)[1]
    assert any(health_port in part for part in lps["healthcheck"]["test"])
    assert "9464" not in " ".join(lps.get("ports", [])), "/metrics is not published to the host"
    # Prometheus scrapes with the metrics token's secret.
    scrape = yaml.safe_load((ROOT / "deploy" / "prometheus" / "prometheus.yml").read_text())["scrape_configs"][0]
    assert scrape["authorization"]["credentials_file"] == "/run/secrets/lps_metrics_token"
    assert "lps_metrics_token" in compose["services"]["prometheus"]["secrets"]
    # Each flag exists in the binary's own help.
    help_text = subprocess.run([LPS, "serve", "--help"], capture_output=True, text=True, check=True).stdout
    known = set(re.findall(r"--[a-z][a-z0-9-]+", help_text))
    unknown = [f for f in flags if f not in known] + [a for a in command if a.startswith("--") and a not in known]
    assert not unknown, f"compose passes flags lps serve does not have: {unknown}"


def dockerfile_command(path: pathlib.Path, instruction: str) -> list[str]:
    """The JSON array of a Dockerfile instruction (continuation lines joined)."""
    text = path.read_text().replace("\\\n", " ")
    line = next(l for l in text.splitlines() if l.startswith(instruction + " "))
    return json.loads(line[len(instruction) + 1:])


def test_both_dockerfiles_serve_tls_and_tokens_by_default_and_check_health_on_the_plaintext_port():
    for name in ("Dockerfile", "Dockerfile.runtime"):
        path = ROOT / "deploy" / name
        command = dockerfile_command(path, "CMD")
        flags = {a: command[i + 1] for i, a in enumerate(command[:-1]) if a.startswith("--")}
        for flag in ("--tls-cert", "--tls-key", "--token-file", "--metrics-token-file", "--health-addr"):
            assert flag in flags, f"{name}'s CMD lacks {flag}"
        assert all(flags[f].startswith("/run/secrets/") for f in ("--tls-cert", "--tls-key", "--token-file", "--metrics-token-file"))
        assert flags["--metrics-token-file"] != flags["--token-file"]
        health = [l for l in path.read_text().splitlines() if l.startswith("HEALTHCHECK")][0]
        assert flags["--health-addr"].rsplit(":", 1)[1] in health, f"{name}'s HEALTHCHECK must use the plaintext health port"
        help_text = subprocess.run([LPS, "serve", "--help"], capture_output=True, text=True, check=True).stdout
        known = set(re.findall(r"--[a-z][a-z0-9-]+", help_text))
        unknown = [a for a in command if a.startswith("--") and a not in known]
        assert not unknown, f"{name} passes flags lps serve does not have: {unknown}"

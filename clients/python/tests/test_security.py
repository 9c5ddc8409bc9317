"""The Python client against a real lps server with mutual TLS and bearer tokens, with
certificates made here by the openssl command line."""

import asyncio
import json
import subprocess

import numpy as np
import pytest

from conftest import CAMERAS, start_server
from lps_client import AsyncClient, Client, Security, Unauthenticated, Unavailable

TOKEN = "python-robot-0123456789abcdef"


def openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def make_pki(d):
    """A server CA + server certificate for localhost, a client CA + client certificate."""
    for ca in ("server-ca", "client-ca"):
        openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", f"{ca}.key", "-out", f"{ca}.pem", "-subj", f"/CN={ca}", "-days", "2", cwd=d)
    # Extensions make both v3 certificates (rustls/webpki refuses v1 ones).
    (d / "server.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n")
    (d / "client.ext").write_text("extendedKeyUsage=clientAuth\n")
    for leaf, ca in (("server", "server-ca"), ("client", "client-ca")):
        ext = ["-extfile", f"{leaf}.ext"]
        openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", f"{leaf}.key", "-out", f"{leaf}.csr", "-subj", f"/CN={leaf}", cwd=d)
        openssl("x509", "-req", "-in", f"{leaf}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial", "-out", f"{leaf}.pem", "-days", "2", *ext, cwd=d)
    return {name: (d / name).read_bytes() for name in ("server-ca.pem", "client.pem", "client.key")}


def observation(seed=0, size=20):
    rng = np.random.default_rng(seed)
    return {c: rng.integers(0, 256, size=(size, size, 3), dtype=np.uint8) for c in CAMERAS}


def test_mutual_tls_and_a_token_are_what_the_client_needs(bundle, tmp_path):
    pem = make_pki(tmp_path)
    (tmp_path / "tokens").write_text(f"{TOKEN}\n")
    flags = ["--tls-cert", str(tmp_path / "server.pem"), "--tls-key", str(tmp_path / "server.key"), "--tls-client-ca", str(tmp_path / "client-ca.pem"), "--token-file", str(tmp_path / "tokens")]
    plans = np.random.default_rng(0).uniform(-1, 1, size=(8, 16, 7))
    with start_server(bundle, tmp_path, *flags) as address:
        full = Security(root_certificates=pem["server-ca.pem"], client_certificate=pem["client.pem"], client_key=pem["client.key"], server_name="localhost", token=TOKEN)
        with Client(address, security=full) as client:
            deadline_tries = 0
            while True:
                try:
                    result = client.steer(observation(), plans)
                    break
                except Unavailable:
                    deadline_tries += 1
                    assert deadline_tries < 100
            assert result.scores.shape == (8,)
            assert 0 <= result.best_index < 8

        async def run():
            client = AsyncClient(address, security=full)
            try:
                return await client.steer(observation(), plans)
            finally:
                await client.close()

        assert asyncio.run(run()).best_index == result.best_index

        no_token = Security(root_certificates=pem["server-ca.pem"], client_certificate=pem["client.pem"], client_key=pem["client.key"])
        with Client(address, security=no_token, retries=0) as client, pytest.raises(Unauthenticated):
            client.steer(observation(), plans)
        wrong = Security(root_certificates=pem["server-ca.pem"], client_certificate=pem["client.pem"], client_key=pem["client.key"], token="not-the-right-token-000")
        with Client(address, security=wrong, retries=0) as client, pytest.raises(Unauthenticated):
            client.model_info()
        # Without a client certificate, or over plaintext, the handshake itself fails.
        for security in (Security(root_certificates=pem["server-ca.pem"], token=TOKEN), None):
            with Client(address, security=security, retries=0, timeout=3.0) as client, pytest.raises(Unavailable):
                client.model_info()
    log = (tmp_path / "server.log").read_text()
    assert TOKEN not in log
    assert json.loads((tmp_path / "ready.json").read_text())["grpc"]


def test_a_secured_server_keeps_a_plaintext_health_port_and_its_own_metrics_token(bundle, tmp_path):
    """With TLS and robot tokens on the API, --health-addr still answers probes in plaintext
    without a token, and /metrics opens to the scraper's token only, not to a robot's."""
    import urllib.error
    import urllib.request

    from conftest import LPS

    make_pki(tmp_path)
    (tmp_path / "tokens").write_text(f"{TOKEN}\n")
    scraper = "prometheus-scraper-0123456789abcdef"
    (tmp_path / "metrics-tokens").write_text(f"{scraper}\n")
    flags = ["--tls-cert", str(tmp_path / "server.pem"), "--tls-key", str(tmp_path / "server.key"), "--token-file", str(tmp_path / "tokens"),
             "--metrics-token-file", str(tmp_path / "metrics-tokens"), "--health-addr", "127.0.0.1:0"]
    with start_server(bundle, tmp_path, *flags):
        ready = json.loads((tmp_path / "ready.json").read_text())
        probe = subprocess.run([LPS, "health", "--addr", f"http://{ready['health']}"], capture_output=True, text=True)
        assert probe.returncode == 0, probe.stderr
        whole = subprocess.run([LPS, "health", "--addr", f"http://{ready['health']}", "--service", ""], capture_output=True, text=True)
        assert whole.returncode == 0, whole.stderr

        def scrape(token):
            request = urllib.request.Request(f"http://{ready['metrics']}/metrics", headers={"authorization": f"Bearer {token}"})
            try:
                return urllib.request.urlopen(request, timeout=10).status
            except urllib.error.HTTPError as error:
                return error.code

        assert scrape(scraper) == 200
        assert scrape(TOKEN) == 401, "a robot's token must not open /metrics"

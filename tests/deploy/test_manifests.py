"""Kubernetes manifests against the official schemas (kubernetes-validate, strict)."""

import pathlib
import subprocess
import sys

K8S = pathlib.Path(__file__).resolve().parents[2] / "deploy" / "k8s"


def test_deployment_and_service_validate_against_the_kubernetes_schemas():
    tool = pathlib.Path(sys.executable).with_name("kubernetes-validate")
    done = subprocess.run([str(tool), "--strict", str(K8S / "deployment.yaml"), str(K8S / "service.yaml")], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count("passed") + done.stderr.count("passed") == 3, done.stdout + done.stderr

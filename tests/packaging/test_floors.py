"""The Python client as users get it: a built wheel installed at exactly its declared floors.

Builds the wheel from clients/python, installs it with ``[openpi]`` into a fresh venv with
every dependency pinned to the floor ``pyproject.toml`` declares, then, from outside the source
tree, imports the package and the proxy and calls the real ``lps serve`` through it. A floor
that is too low (the stubs refuse the runtime) or a dependency that is not declared fails here.
"""

import pathlib
import re
import subprocess
import sys
import textwrap
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "clients" / "python" / "tests"))
from conftest import bundle, server, start_server  # noqa: E402,F401  (the real lps serve fixture)


def floors() -> list[str]:
    """``name==floor`` for every dependency of the package and its openpi extra."""
    project = tomllib.loads((ROOT / "clients/python/pyproject.toml").read_text())["project"]
    pins = []
    for requirement in project["dependencies"] + project["optional-dependencies"]["openpi"]:
        name, floor = re.fullmatch(r"([A-Za-z0-9_.-]+)>=([0-9.]+)", requirement).groups()
        pins.append(f"{name}=={floor}")
    return pins


def test_the_wheel_works_at_its_declared_floors(server, tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(ROOT / "clients/python")], check=True)
    wheel = next(wheels.glob("lps_client-*.whl"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    constraints = tmp_path / "floors.txt"
    constraints.write_text("\n".join(floors()) + "\n")
    subprocess.run([str(python), "-m", "pip", "install", "-q", "-c", str(constraints), f"{wheel}[openpi]"], check=True)
    installed = subprocess.run([str(python), "-m", "pip", "freeze"], capture_output=True, text=True, check=True).stdout
    for pin in floors():
        assert pin.lower() in installed.lower(), f"{pin} not installed exactly:\n{installed}"
    script = textwrap.dedent(f"""
        import lps_client, lps_client.openpi_proxy
        assert "site-packages" in lps_client.__file__, lps_client.__file__
        with lps_client.Client({server!r}) as client:
            info = client.model_info()
        assert list(info.cameras) == ["agentview_image", "robot0_eye_in_hand_image"], info
        print("ok", info.action_dim)
    """)
    done = subprocess.run([str(python), "-c", script], capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("ok 7")

"""The openpi steering proxy between openpi's real robot client and an openpi-style server.

* The robot is openpi's own ``WebsocketClientPolicy`` (PyPI ``openpi-client`` 0.1.2, in its own
  venv: ``LPS_OPENPI_PYTHON``), sending openpi's flat slash keys of pi05_libero / pi05_droid.
* The upstream stand-in follows openpi's ``websocket_policy_server.py``: metadata on connect,
  ``infer`` run synchronously on the event loop (a blocking sleep), fresh noise on every call,
  ``__ctrl__`` acks, and an error as a traceback text frame followed by close code 1011.
* lps is the real binary on loopback. Every step must return exactly the candidate that lps's
  own Score ranks first among K distinct chunks.
"""

import asyncio
import json
import os
import time
import traceback

import numpy as np
import pytest
import websockets

from lps_client import AsyncClient, Client
from lps_client.msgpack_numpy import packb, unpackb
from lps_client.openpi_proxy import INTERNAL_ERROR, MAPPINGS, OpenpiProxy, images_by_path, lookup, mapping_for, proprio_by_path

HERE = os.path.dirname(os.path.abspath(__file__))
STATE_KEYS = {"pi05_libero": "observation/state", "pi05_droid": "observation/joint_position"}


def openpi_python() -> str:
    python = os.environ.get("LPS_OPENPI_PYTHON")
    assert python and os.path.exists(python), "LPS_OPENPI_PYTHON (the venv with PyPI's openpi-client, made by scripts/setup.sh) is not set"
    return python


class OpenpiStandIn:
    """An openpi-style policy server: one asyncio loop, blocking infer, fresh noise per call."""

    def __init__(self, infer_seconds: float = 0.005) -> None:
        self.rng = np.random.default_rng(1)
        self.infer_seconds = infer_seconds
        self.generated = []

    async def handler(self, ws):
        await ws.send(packb({"policy": "stand-in", "action_horizon": 16}))
        async for message in ws:
            obs = unpackb(message)
            if "__ctrl__" in obs:
                await ws.send(packb({"__ack__": obs["__ctrl__"]}))
                continue
            try:
                if obs.get("prompt") == "fail":
                    raise ValueError("the stand-in policy failed on purpose")
                started = time.monotonic()
                time.sleep(self.infer_seconds)  # openpi runs infer on the event loop
                actions = self.rng.normal(size=(16, 7)).astype(np.float32)
                self.generated.append(actions)
                await ws.send(packb({"actions": actions, "server_timing": {"infer_ms": (time.monotonic() - started) * 1000}}))
            except ValueError:
                await ws.send(traceback.format_exc())
                await ws.close(code=INTERNAL_ERROR, reason="Internal server error. Traceback included in previous frame.")
                return


def drive(server, tmp_path, mapping, samples, steps, fallback=False, proprio=(), work_fraction=0.0):
    """The real openpi client through the proxy to the stand-in; returns (stand-in, proxy,
    cameras, the robot's record)."""
    out = tmp_path / "robot.json"

    async def run():
        stand_in = OpenpiStandIn()
        upstream = await websockets.serve(stand_in.handler, "127.0.0.1", 0, max_size=None, compression=None)
        up_port = upstream.sockets[0].getsockname()[1]
        lps = AsyncClient(server)
        info = await lps.model_info()
        cameras = list(info.cameras)
        proxy = OpenpiProxy(f"ws://127.0.0.1:{up_port}", lps, images_by_path(mapping_for(mapping, cameras)), samples=samples, fallback=fallback,
                            proprio=proprio_by_path(proprio, info.proprio), work_fraction=work_fraction)
        listener = await proxy.serve("127.0.0.1", 0)
        port = listener.sockets[0].getsockname()[1]
        args = ["--url", f"ws://127.0.0.1:{port}", "--state-key", STATE_KEYS[mapping], "--steps", str(steps), "--fail", "--out", str(out)]
        for key in MAPPINGS[mapping]:
            args += ["--image-key", key]
        robot = await asyncio.create_subprocess_exec(openpi_python(), os.path.join(HERE, "openpi_robot.py"), *args, stderr=asyncio.subprocess.PIPE)
        _, stderr = await asyncio.wait_for(robot.communicate(), timeout=120)
        assert robot.returncode == 0, stderr.decode()
        listener.close()
        upstream.close()
        return stand_in, proxy, cameras

    stand_in, proxy, cameras = asyncio.run(run())
    return stand_in, proxy, cameras, json.loads(out.read_text())


@pytest.mark.parametrize("mapping", sorted(MAPPINGS))
def test_the_real_openpi_client_gets_lps_argmax_through_the_proxy(server, tmp_path, mapping):
    samples, steps = 6, 3
    stand_in, proxy, cameras, record = drive(server, tmp_path, mapping, samples, steps)
    assert record["metadata"]["policy"] == "stand-in", "openpi's metadata passes through"
    assert record["ack"] == {"__ack__": "episode_start"}, "control messages pass through"
    assert len(stand_in.generated) == samples * steps, "K upstream samples per step"
    decisions = list(proxy.decisions)
    assert len(decisions) == steps
    with Client(server) as client:
        for step, (images, plans, choice, _) in zip(record["steps"], decisions):
            assert len({p.tobytes() for p in plans}) == samples, "the K candidates are distinct"
            sent = {camera: np.asarray(step["images"][key], dtype=np.uint8) for camera, key in zip(cameras, MAPPINGS[mapping])}
            for camera in cameras:
                np.testing.assert_array_equal(images[camera], sent[camera])
            scores = client.score(sent, plans).scores
            assert choice == int(np.argmax(scores)), "the proxy's choice is lps's argmax"
            assert np.sort(scores)[-1] > np.sort(scores)[-2], "a unique best candidate"
            np.testing.assert_array_equal(np.asarray(step["actions"], dtype=np.float32), plans[choice])
            timing = step["server_timing"]
            assert timing["infer_ms"] > 0 and timing["lps_ms"] > 0 and timing["proxy_ms"] >= timing["lps_ms"]
            assert timing["lps_fallback"] == 0.0
    assert record["error"] is not None and "the stand-in policy failed on purpose" in record["error"], "openpi's error frame reaches the robot's client"


def test_key_paths_take_flat_keys_and_nested_dicts_and_name_what_is_missing():
    image = np.zeros((4, 4, 3), dtype=np.uint8)
    assert lookup({"observation/image": image}, "observation/image") is image
    assert lookup({"observation": {"image": image}}, "observation/image") is image
    with pytest.raises(KeyError, match="observation/wrist_image"):
        lookup({"observation/image": image}, "observation/wrist_image")
    chw = np.zeros((3, 5, 6), dtype=np.uint8)
    assert images_by_path({"cam": "observation/image"})({"observation/image": chw})["cam"].shape == (5, 6, 3)
    with pytest.raises(ValueError, match="2 images"):
        mapping_for("pi05_libero", ["only_one_camera"])


def test_with_fallback_the_proxy_returns_the_first_chunk_when_lps_cannot_tell_them_apart(bundle, tmp_path):
    # --fallback-below 1: every answer whose relative margin is below 1 (the median is not the
    # worst plan: always, with 6 distinct random chunks) falls back.
    from conftest import start_server

    samples, steps = 6, 4
    with start_server(bundle, tmp_path, "--fallback-below", "1") as server:
        _, proxy, cameras, record = drive(server, tmp_path, "pi05_libero", samples, steps, fallback=True)
        argmax_elsewhere = 0
        with Client(server) as client:
            for step, (images, plans, choice, _) in zip(record["steps"], list(proxy.decisions)):
                assert choice == 0
                np.testing.assert_array_equal(np.asarray(step["actions"], dtype=np.float32), plans[0])
                assert step["server_timing"]["lps_fallback"] == 1.0
                argmax_elsewhere += int(np.argmax(client.score(images, plans).scores)) != 0
    assert argmax_elsewhere > 0, "at some step lps's argmax was another chunk, so the fallback changed the answer"


def test_the_robot_state_reaches_a_proprioceptive_bundle_through_the_proxy_within_a_budget(tmp_path):
    """pi05_libero's 8-value state sliced onto the bundle's keys: lps scores with it (the choice
    is lps's argmax given that state, under the same budget), and bad mappings name the key."""
    from conftest import CAMERAS, lps, start_server

    bundle = tmp_path / "proprio"
    lps("init", "--preset", "tiny", "--action-dim", "7", "--camera", CAMERAS[0], "--camera", CAMERAS[1],
        "--proprio", "robot0_eef_pos:3", "--proprio", "robot0_gripper_qpos:2", "--out", str(bundle))
    specs = ("robot0_eef_pos=observation/state[0:3]", "robot0_gripper_qpos=observation/state[6:8]")
    with start_server(bundle, tmp_path) as server:
        _, proxy, cameras, record = drive(server, tmp_path, "pi05_libero", 8, 3, proprio=specs, work_fraction=0.5)
        with Client(server) as client:
            for step, (images, plans, choice, state) in zip(record["steps"], list(proxy.decisions)):
                sent = np.asarray(step["state"], dtype=np.float32)
                np.testing.assert_array_equal(state, np.concatenate([sent[0:3], sent[6:8]]))
                steered = client.steer(images, plans, proprio=state, work_fraction=0.5)
                assert steered.work is not None and choice == steered.best_index
                other = client.score(images, plans, proprio=np.zeros(5)).scores
                assert not np.allclose(client.score(images, plans, proprio=state).scores, other), "the state reached the model"
    layout = (("robot0_eef_pos", 3), ("robot0_gripper_qpos", 2))
    with pytest.raises(ValueError, match="missing"):
        proprio_by_path(specs[:1], layout)
    with pytest.raises(ValueError, match="slice has 2 values, the bundle reads 3"):
        proprio_by_path(("robot0_eef_pos=observation/state[0:2]", specs[1]), layout)
    with pytest.raises(ValueError, match="unknown"):
        proprio_by_path(specs + ("joints=observation/state[0:7]",), layout)
    assert proprio_by_path((), ()) is None

"""The openpi steering proxy round trip: a fake openpi server (real websockets, random actions),
the proxy, the real lps binary, and a robot-side client speaking openpi's protocol."""

import asyncio

import numpy as np
import websockets

from conftest import CAMERAS
from lps_client import AsyncClient, Client
from lps_client.msgpack_numpy import packb, unpackb
from lps_client.openpi_proxy import OpenpiProxy, images_by_path


def test_the_proxy_replies_with_the_chunk_lps_chooses(server):
    generated = []

    async def fake_openpi(ws):
        await ws.send(packb({"policy": "fake", "action_dim": 7}))
        rng = np.random.default_rng(len(generated))
        async for message in ws:
            obs = unpackb(message)
            assert obs["observation"]["wrist"].shape == (3, 20, 20)
            actions = rng.uniform(-1, 1, size=(16, 7)).astype(np.float32)
            generated.append(actions)
            await ws.send(packb({"actions": actions, "server_timing": {"infer_ms": np.float64(1.0)}}))

    async def run():
        upstream = await websockets.serve(fake_openpi, "127.0.0.1", 0)
        up_port = upstream.sockets[0].getsockname()[1]
        images = images_by_path({CAMERAS[0]: "observation/side", CAMERAS[1]: "observation/wrist"})
        proxy = OpenpiProxy(f"ws://127.0.0.1:{up_port}", AsyncClient(server), images, samples=6)
        listener = await proxy.serve("127.0.0.1", 0)
        port = listener.sockets[0].getsockname()[1]
        rng = np.random.default_rng(9)
        obs = {"observation": {"side": rng.integers(0, 256, (20, 20, 3), dtype=np.uint8), "wrist": rng.integers(0, 256, (3, 20, 20), dtype=np.uint8)}, "prompt": "lift the cube"}
        async with websockets.connect(f"ws://127.0.0.1:{port}", max_size=None) as robot:
            metadata = unpackb(await robot.recv())
            await robot.send(packb(obs))
            reply = unpackb(await robot.recv())
        listener.close()
        upstream.close()
        return metadata, reply, obs, proxy.last_choice, proxy.last_plans

    metadata, reply, obs, choice, candidates = asyncio.run(run())
    assert metadata["policy"] == "fake"
    assert len(generated) == 6, "K = 6 upstream samples for one step"
    # The proxy's candidates are exactly the six upstream chunks (in connection order).
    assert sorted(c.tobytes() for c in candidates) == sorted(g.tobytes() for g in generated)
    chosen = np.asarray(reply["actions"])
    np.testing.assert_array_equal(chosen, candidates[choice])
    # lps's own scores confirm the choice is the argmax for this observation.
    images = images_by_path({CAMERAS[0]: "observation/side", CAMERAS[1]: "observation/wrist"})(obs)
    with Client(server) as client:
        scores = client.score(images, candidates).scores
    assert choice == int(np.argmax(scores))
    assert float(reply["server_timing"]["infer_ms"]) == 1.0

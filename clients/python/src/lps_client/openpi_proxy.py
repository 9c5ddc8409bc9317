"""A steering proxy for openpi (Pi0 / Pi0.5) policy servers.

The robot keeps its openpi client and points it at this proxy instead of the policy server.
For every observation the proxy asks the real openpi server for K action chunks (K websocket
connections, concurrently: openpi returns one sample per call), sends the K chunks to lps, and
replies with the chunk lps chose. The openpi metadata message is passed through unchanged.

    python -m lps_client.openpi_proxy --openpi ws://GPU_HOST:8000 --lps LPS_HOST:50051 \\
        --listen 0.0.0.0:8001 --samples 16 --camera agentview_image=observation/image ...
"""

from __future__ import annotations

import argparse
import asyncio
from typing import Callable, Mapping

import numpy as np
import websockets

from lps_client.client import AsyncClient
from lps_client.msgpack_numpy import packb, unpackb


def images_by_path(mapping: Mapping[str, str]) -> Callable[[dict], dict]:
    """``{lps camera: "key/sub key"}`` -> a function pulling HxWx3 uint8 images out of an
    openpi observation dict (CHW images are transposed)."""

    def pull(observation: dict) -> dict:
        out = {}
        for camera, path in mapping.items():
            value = observation
            for key in path.split("/"):
                if not isinstance(value, dict) or key not in value:
                    raise KeyError(f"observation has no {path!r} (for camera {camera!r})")
                value = value[key]
            image = np.asarray(value)
            if image.ndim == 3 and image.shape[0] == 3 and image.shape[2] != 3:
                image = image.transpose(1, 2, 0)
            out[camera] = np.ascontiguousarray(image, dtype=np.uint8)
        return out

    return pull


class OpenpiProxy:
    """Serves the openpi websocket protocol, steering with lps."""

    def __init__(self, openpi_url: str, lps: AsyncClient, images: Callable[[dict], dict], samples: int = 16) -> None:
        self.openpi_url, self.lps, self.images, self.samples = openpi_url, lps, images, samples
        self.last_choice: int | None = None
        self.last_plans: np.ndarray | None = None

    async def _upstream(self):
        connections = [await websockets.connect(self.openpi_url, max_size=None, compression=None) for _ in range(self.samples)]
        metadata = [await c.recv() for c in connections]
        return connections, metadata[0]

    async def handle(self, robot) -> None:
        connections, metadata = await self._upstream()
        try:
            await robot.send(metadata)
            async for message in robot:
                observation = unpackb(message)
                for c in connections:
                    await c.send(message)
                replies = [unpackb(r) for r in await asyncio.gather(*(c.recv() for c in connections))]
                errors = [r for r in replies if isinstance(r, str)]
                if errors:
                    await robot.send(errors[0])
                    continue
                plans = np.stack([np.asarray(r["actions"], dtype=np.float32) for r in replies])
                try:
                    result = await self.lps.steer(self.images(observation), plans)
                except Exception as error:  # the robot gets openpi's error form: a string
                    await robot.send(f"lps steering failed: {error}")
                    continue
                self.last_choice, self.last_plans = result.best_index, plans
                await robot.send(packb(replies[result.best_index]))
        finally:
            for c in connections:
                await c.close()

    async def serve(self, host: str, port: int):
        """Starts listening; returns the websockets server (``.close()`` to stop)."""
        return await websockets.serve(self.handle, host, port, max_size=None, compression=None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--openpi", required=True, help="ws://host:port of the real openpi policy server")
    parser.add_argument("--lps", required=True, help="host:port of lps serve")
    parser.add_argument("--listen", default="0.0.0.0:8001", help="where robots connect")
    parser.add_argument("--samples", type=int, default=16, help="K chunks per step (the paper: 16 for Pi0.5)")
    parser.add_argument("--camera", action="append", required=True, help="LPS_CAMERA=OBS/KEY/PATH, once per model camera")
    args = parser.parse_args()
    mapping = dict(item.split("=", 1) for item in args.camera)
    host, port = args.listen.rsplit(":", 1)

    async def run():
        proxy = OpenpiProxy(args.openpi, AsyncClient(args.lps), images_by_path(mapping), args.samples)
        server = await proxy.serve(host, int(port))
        await server.wait_closed()

    asyncio.run(run())


if __name__ == "__main__":
    main()

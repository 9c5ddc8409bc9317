"""A steering proxy for openpi (Pi0 / Pi0.5) policy servers.

The robot keeps its openpi client (``openpi_client.websocket_client_policy``) and points it at
this proxy instead of the policy server. For every observation the proxy asks the real openpi
server for K action chunks, sends the K chunks to lps, and replies with the chunk lps chose,
its ``server_timing`` extended with ``lps_ms`` (the Steer call) and ``proxy_ms`` (the whole
step). Everything else passes through as openpi sends it: the metadata message on connect,
``__ctrl__`` episode messages (forwarded to every upstream connection, the first one's
``__ack__`` returned), and error text frames (forwarded, then the robot's connection is closed
with openpi's INTERNAL_ERROR code, as openpi's server does).

Observation keys: openpi's examples send flat keys that contain slashes
(``"observation/image"``), others nest dicts. A camera's key path is looked up as a flat key
first, then as a path through nested dicts. Ready mappings (``--mapping``) give the image keys
of openpi's examples in the order of the lps bundle's cameras:

* ``pi05_libero``: ``observation/image``, ``observation/wrist_image``
* ``pi05_droid``: ``observation/exterior_image_1_left``, ``observation/wrist_image_left``

What a step costs (two routes):

* **This proxy (serialized).** openpi returns one sample per ``infer`` call, and its server runs
  ``infer`` synchronously on its event loop, so the K calls on K connections run one after
  another on the GPU: a steered step costs about K times one policy call, plus the Steer time.
  Use it to try steering without touching the policy server.
* **Batched in the policy's process.** ``lps_client.steered.SteeredPolicy`` wraps the policy
  object where it runs and draws the K samples in one batched call (K noises, one forward), so
  a step should cost about one (larger-batch) policy call plus the Steer time (not measured
  yet against a real policy).

    python -m lps_client.openpi_proxy --openpi ws://GPU_HOST:8000 --lps LPS_HOST:50051 \\
        --listen 0.0.0.0:8001 --samples 16 --mapping pi05_libero

Bundles with proprioception (``GetModelInfo.proprio``) get the robot's state from the
observation: ``--proprio KEY=PATH[START:STOP]`` once per bundle key, e.g. ``--proprio
robot0_eef_pos=observation/state[0:3] --proprio robot0_gripper_qpos=observation/state[6:8]``
for pi05_libero's 8-value state (the proxy concatenates them in the bundle's order and checks
each width). ``--work-fraction F`` steers each step within that share of the exact work.
"""

from __future__ import annotations

import argparse
import asyncio
import time
from collections import deque
from typing import Callable, Mapping, Optional, Sequence

import numpy as np
import websockets

from lps_client.client import AsyncClient
from lps_client.msgpack_numpy import packb, unpackb

#: Image keys of openpi's example clients, in the order (main camera, wrist camera).
MAPPINGS: dict[str, tuple[str, ...]] = {
    "pi05_libero": ("observation/image", "observation/wrist_image"),
    "pi05_droid": ("observation/exterior_image_1_left", "observation/wrist_image_left"),
}

#: openpi's server closes a connection with this code after sending an error text frame.
INTERNAL_ERROR = 1011


def lookup(observation: Mapping, path: str):
    """The value at ``path``: a flat key as it is (``"observation/image"``), else the path
    through nested dicts (``observation -> image``). Raises ``KeyError`` naming the path."""
    if isinstance(observation, Mapping) and path in observation:
        return observation[path]
    value = observation
    for key in path.split("/"):
        if not isinstance(value, Mapping) or key not in value:
            raise KeyError(f"observation has no {path!r} (neither a flat key nor a nested path); it has keys {sorted(observation)}")
        value = value[key]
    return value


def images_by_path(mapping: Mapping[str, str]) -> Callable[[dict], dict]:
    """``{lps camera: key path}`` -> a function pulling HxWx3 uint8 images out of an openpi
    observation (CHW images are transposed)."""

    def pull(observation: dict) -> dict:
        out = {}
        for camera, path in mapping.items():
            image = np.asarray(lookup(observation, path))
            if image.ndim == 3 and image.shape[0] == 3 and image.shape[2] != 3:
                image = image.transpose(1, 2, 0)
            out[camera] = np.ascontiguousarray(image, dtype=np.uint8)
        return out

    return pull


def proprio_by_path(specs: Sequence[str], layout: Sequence[tuple[str, int]]) -> Optional[Callable[[dict], np.ndarray]]:
    """``KEY=PATH`` or ``KEY=PATH[START:STOP]`` per key of a bundle's proprioception ``layout``
    (``ModelInfo.proprio``: ``(key, width)`` pairs) -> a function building the bundle's state
    vector from an openpi observation (``None`` for a bundle that reads none). Raises
    ``ValueError`` naming a key that is missing, unknown or given twice, or a slice of the wrong
    width."""
    sources: dict[str, tuple[str, Optional[slice]]] = {}
    for spec in specs:
        key, sep, where = spec.partition("=")
        if not sep or not key or not where:
            raise ValueError(f"--proprio {spec!r}: expected KEY=PATH or KEY=PATH[START:STOP]")
        part = None
        if where.endswith("]") and "[" in where:
            where, bounds = where[:-1].split("[", 1)
            start, colon, stop = bounds.partition(":")
            if not colon or not start.isdigit() or not stop.isdigit() or int(stop) <= int(start):
                raise ValueError(f"--proprio {spec!r}: the slice must be [START:STOP] with STOP > START")
            part = slice(int(start), int(stop))
        if key in sources:
            raise ValueError(f"--proprio: {key} given twice")
        sources[key] = (where, part)
    widths = dict(layout)
    unknown = sorted(set(sources) - set(widths))
    missing = [k for k, _ in layout if k not in sources]
    if unknown or missing:
        raise ValueError(f"--proprio must map exactly the bundle's keys {[f'{k}:{w}' for k, w in layout]}; unknown {unknown}, missing {missing}")
    for key, (_, part) in sources.items():
        if part is not None and part.stop - part.start != widths[key]:
            raise ValueError(f"--proprio {key}: the slice has {part.stop - part.start} values, the bundle reads {widths[key]}")
    if not layout:
        return None

    def pull(observation: dict) -> np.ndarray:
        parts = []
        for key, width in layout:
            where, part = sources[key]
            values = np.asarray(lookup(observation, where), dtype=np.float32).reshape(-1)
            values = values[part] if part is not None else values
            if values.shape != (width,):
                raise ValueError(f"proprio {key} from {where!r}: {values.shape[0]} values, the bundle reads {width}")
            parts.append(values)
        return np.concatenate(parts)

    return pull


def mapping_for(name: str, cameras: Sequence[str]) -> dict[str, str]:
    """A ready mapping by name, zipped with the bundle's cameras in encoder order."""
    if name not in MAPPINGS:
        raise ValueError(f"unknown mapping {name!r}; known: {sorted(MAPPINGS)}")
    keys = MAPPINGS[name]
    if len(cameras) != len(keys):
        raise ValueError(f"mapping {name!r} has {len(keys)} images but the bundle has cameras {list(cameras)}")
    return dict(zip(cameras, keys))


class OpenpiProxy:
    """Serves the openpi websocket protocol, steering with lps.

    ``proprio`` builds the bundle's robot state from an observation (:func:`proprio_by_path`);
    ``work_fraction`` bounds each Steer's work. ``decisions`` keeps the last ``keep`` steps as
    ``(images, plans, choice, robot state or None)`` (for debugging
    a deployment and for tests that check the choice against lps's own scores). With
    ``fallback=True``, a step whose answer carries ``confidence.fallback`` (the server's
    ``--fallback-below``: lps cannot tell the chunks apart) returns the first upstream chunk, as
    the unsteered policy would, and says so in ``server_timing["lps_fallback"]`` (1.0; 0.0 otherwise)."""

    def __init__(self, openpi_url: str, lps: AsyncClient, images: Callable[[dict], dict], samples: int = 16, keep: int = 64, fallback: bool = False,
                 proprio: Optional[Callable[[dict], np.ndarray]] = None, work_fraction: float = 0.0) -> None:
        if samples < 1:
            raise ValueError(f"samples must be >= 1, got {samples}")
        self.openpi_url, self.lps, self.images, self.samples = openpi_url, lps, images, samples
        self.fallback, self.proprio, self.work_fraction = fallback, proprio, work_fraction
        self.decisions: deque = deque(maxlen=keep)

    async def _upstream(self):
        connections = [await websockets.connect(self.openpi_url, max_size=None, compression=None) for _ in range(self.samples)]
        metadata = [await c.recv() for c in connections]
        return connections, metadata[0]

    async def _step(self, robot, connections, message) -> bool:
        """One robot message; returns False once the robot's connection was closed."""
        started = time.monotonic()
        observation = unpackb(message)
        for c in connections:
            await c.send(message)
        replies = await asyncio.gather(*(c.recv() for c in connections))
        errors = [r for r in replies if isinstance(r, str)]
        if errors:  # openpi's error form: a text frame, then the connection closes
            await robot.send(errors[0])
            await robot.close(code=INTERNAL_ERROR, reason="upstream policy server error (traceback in the previous frame)")
            return False
        if isinstance(observation, Mapping) and "__ctrl__" in observation:
            await robot.send(replies[0])
            return True
        decoded = [unpackb(r) for r in replies]
        plans = np.stack([np.asarray(r["actions"], dtype=np.float32) for r in decoded])
        images = self.images(observation)
        steer_started = time.monotonic()
        state = self.proprio(observation) if self.proprio is not None else None
        result = await self.lps.steer(images, plans, proprio=state, work_fraction=self.work_fraction)
        lps_ms = (time.monotonic() - steer_started) * 1000
        fell_back = self.fallback and result.confidence.fallback
        choice = 0 if fell_back else result.best_index
        self.decisions.append((images, plans, choice, state))
        chosen = dict(decoded[choice])
        timing = dict(chosen.get("server_timing") or {})
        timing["lps_ms"] = lps_ms
        timing["lps_fallback"] = float(fell_back)  # server_timing holds numbers, as openpi's does
        timing["proxy_ms"] = (time.monotonic() - started) * 1000
        chosen["server_timing"] = timing
        await robot.send(packb(chosen))
        return True

    async def handle(self, robot) -> None:
        connections, metadata = await self._upstream()
        try:
            await robot.send(metadata)
            async for message in robot:
                try:
                    if not await self._step(robot, connections, message):
                        return
                except websockets.ConnectionClosed:
                    raise
                except Exception as error:  # a proxy-side failure, reported the openpi way
                    await robot.send(f"lps steering proxy failed: {type(error).__name__}: {error}")
                    await robot.close(code=INTERNAL_ERROR, reason="lps steering proxy error (message in the previous frame)")
                    return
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
    parser.add_argument("--fallback", action="store_true", help="return the first upstream chunk when lps answers `fallback` (see lps serve --fallback-below)")
    parser.add_argument("--mapping", choices=sorted(MAPPINGS), help="a ready mapping of openpi's image keys onto the bundle's cameras")
    parser.add_argument("--camera", action="append", default=[], help="LPS_CAMERA=KEY/PATH, once per model camera (instead of --mapping)")
    parser.add_argument("--proprio", action="append", default=[], help="BUNDLE_KEY=KEY/PATH[START:STOP], once per key of a bundle with proprioception")
    parser.add_argument("--work-fraction", type=float, default=0.0, help="steer within this share of the exact work (0: exact)")
    args = parser.parse_args()
    host, port = args.listen.rsplit(":", 1)

    async def run():
        lps = AsyncClient(args.lps)
        info = await lps.model_info()
        try:
            proprio = proprio_by_path(args.proprio, info.proprio)
        except ValueError as error:
            parser.error(str(error))
        if args.mapping:
            mapping = mapping_for(args.mapping, list(info.cameras))
        else:
            if not args.camera:
                parser.error("give --mapping or --camera")
            mapping = dict(item.split("=", 1) for item in args.camera)
        proxy = OpenpiProxy(args.openpi, lps, images_by_path(mapping), args.samples, fallback=args.fallback, proprio=proprio, work_fraction=args.work_fraction)
        server = await proxy.serve(host, int(port))
        await server.wait_closed()

    asyncio.run(run())


if __name__ == "__main__":
    main()

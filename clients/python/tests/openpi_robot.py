"""A robot driving an openpi policy server through openpi's own client (PyPI ``openpi-client``).

Run by test_openpi_proxy.py with the Python of the openpi venv (scripts/setup.sh makes it: the
real package with its declared dependencies, numpy < 2), so this file imports nothing of lps.
It sends an episode-start control message, ``--steps`` observations with openpi's flat keys
(``--image-key`` per camera, plus a state vector and a prompt), then, with ``--fail``, one
observation the upstream fails on; it writes what came back as JSON to ``--out``.
"""

import argparse
import json

import numpy as np
from openpi_client import websocket_client_policy


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--url", required=True)
    parser.add_argument("--image-key", action="append", required=True)
    parser.add_argument("--state-key", required=True)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--fail", action="store_true")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    policy = websocket_client_policy.WebsocketClientPolicy(host=args.url)
    record = {"metadata": policy.get_server_metadata(), "ack": policy.infer({"__ctrl__": "episode_start", "__task__": "lift"}), "steps": []}
    rng = np.random.default_rng(5)
    for step in range(args.steps):
        obs = {key: rng.integers(0, 256, (24, 24, 3), dtype=np.uint8) for key in args.image_key}
        obs[args.state_key] = rng.normal(size=8).astype(np.float32)
        obs["prompt"] = "lift the cube"
        reply = policy.infer(obs)
        record["steps"].append({
            "images": {key: obs[key].tolist() for key in args.image_key},
            "state": obs[args.state_key].tolist(),
            "actions": np.asarray(reply["actions"]).tolist(),
            "server_timing": {k: float(v) for k, v in reply["server_timing"].items()},
        })
    if args.fail:
        obs = {key: np.zeros((24, 24, 3), dtype=np.uint8) for key in args.image_key}
        obs[args.state_key] = np.zeros(8, dtype=np.float32)
        obs["prompt"] = "fail"
        try:
            policy.infer(obs)
            record["error"] = None
        except RuntimeError as error:
            record["error"] = str(error)
    with open(args.out, "w") as f:
        json.dump(record, f)


if __name__ == "__main__":
    main()

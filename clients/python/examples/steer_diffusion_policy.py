"""Steer a Diffusion-Policy-style sampler with lps (run `make run`'s server, or any lps serve).

    python clients/python/examples/steer_diffusion_policy.py 127.0.0.1:50051

The "policy" here is a stand-in that samples noisy action chunks around a nominal motion, as a
diffusion policy's sampler does; swap `sample_fn` for your policy's `predict_action`.
"""

import sys

import numpy as np

from lps_client import Client, SteeredPolicy


def main(address: str) -> None:
    client = Client(address)
    info = client.model_info()
    rng = np.random.default_rng(0)
    nominal = np.zeros((info.horizon, info.action_dim), dtype=np.float32)

    def sample_fn(observation):
        return nominal + 0.3 * rng.standard_normal(nominal.shape).astype(np.float32)

    policy = SteeredPolicy(sample_fn, client, num_samples=64)
    for step in range(5):
        observation = {camera: rng.integers(0, 256, (info.image_size, info.image_size, 3), dtype=np.uint8) for camera in info.cameras}
        chunk = policy(observation)
        t = policy.last.timing
        print(f"step {step}: chose plan {policy.last.best_index} of 64 (score {policy.last.scores.max():+.4f}), chunk {chunk.shape}, model {1e3 * t.model_seconds:.1f} ms")
    if not info.trained:
        print("note: the server's bundle is UNTRAINED: the choices mean nothing")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051")

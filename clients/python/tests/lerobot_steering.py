"""Run inside the LeRobot venv (`scripts/setup.sh --lerobot` makes it): a real LeRobot 0.4.4
DiffusionPolicy (randomly initialized, small) steered by a real lps server through
`lps_client.lerobot.DiffusionSampler` + `SteeredPolicy(batched=True)`.

  python lerobot_steering.py ADDR [--steps N]

Checks, exiting non-zero on a failure: the K samples of one batched call are distinct; the
steered plan is lps's argmax of exactly those samples (scored again through Score). Then times
N steps side by side: one unsteered policy call (`predict_action_chunk`, batch 1), the K = 16
batched draw + Steer, and 16 serialized policy calls + Steer; prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "src"))
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig  # noqa: E402
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy  # noqa: E402

from lps_client import Client, SteeredPolicy  # noqa: E402
from lps_client.lerobot import DiffusionSampler  # noqa: E402

K = 16


def small_policy(cameras: list[str], size: int, action_dim: int) -> DiffusionPolicy:
    """A small DiffusionPolicy over the bundle's cameras and a 9-dim state (random weights)."""
    inputs = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(9,))}
    for c in cameras:
        inputs[f"observation.images.{c}"] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, size, size))
    config = DiffusionConfig(
        input_features=inputs, output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))},
        n_obs_steps=2, horizon=16, n_action_steps=8, down_dims=(64, 128, 256), num_inference_steps=10,
        crop_shape=None, pretrained_backbone_weights=None, use_group_norm=True, device="cpu",
    )
    torch.manual_seed(0)
    return DiffusionPolicy(config).eval()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("addr")
    parser.add_argument("--steps", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with Client(args.addr, timeout=60.0) as client:
        info = client.model_info()
        policy = small_policy(list(info.cameras), info.image_size, info.action_dim)
        rng = np.random.default_rng(0)
        frames = {c: rng.integers(0, 256, (info.image_size, info.image_size, 3), dtype=np.uint8) for c in info.cameras}
        batch = {"observation.state": torch.randn(1, 9)}
        for c, f in frames.items():
            batch[f"observation.images.{c}"] = torch.from_numpy(f).permute(2, 0, 1)[None].float() / 255.0
        # Raw units for lps: the policy's [-1, 1] actions mapped onto the bundle's range.
        shift = torch.from_numpy(info.normalization_shift)
        scale = torch.from_numpy(info.normalization_scale)
        sampler = DiffusionSampler(policy, num_samples=K, postprocess=lambda a: a.clamp(-1, 1) * scale + shift)
        steered = SteeredPolicy(sampler, client, batched=True, images_fn=lambda _: frames)

        plans = sampler(batch)
        if plans.shape != (K, policy.config.n_action_steps, info.action_dim):
            raise SystemExit(f"one batched call gave shape {plans.shape}")
        if min(np.abs(plans[i] - plans[j]).max() for i in range(K) for j in range(i + 1, K)) == 0.0:
            raise SystemExit("two of the K samples are identical: the batch did not draw independent noises")
        # The steered choice must be lps's argmax of the very samples drawn.
        sampler.reset()
        drawn = []
        steered.sample_fn = lambda b: drawn.append(sampler(b)) or drawn[-1]
        chosen = steered(batch)
        scores = client.score(frames, drawn[-1]).scores
        best = int(np.argmax(scores))
        if not np.allclose(chosen, drawn[-1][best]):
            raise SystemExit(f"the steered plan is not candidate {best}, lps's argmax")

        def timed(fn) -> float:
            started = time.perf_counter()
            fn()
            return (time.perf_counter() - started) * 1e3

        policy.reset()
        policy.select_action(dict(batch))  # fills the policy's own observation queues
        # predict_action_chunk reads the queues for the keys of its batch, images stacked as
        # select_action stacks them.
        one = dict(batch)
        one["observation.images"] = torch.stack([batch[k] for k in policy.config.image_features], dim=-4)
        rows = {"unsteered_ms": [], "steer_ms": [], "batched_sample_ms": [], "batched_step_ms": [], "serialized_step_ms": []}
        for _ in range(args.steps):
            rows["unsteered_ms"].append(timed(lambda: policy.predict_action_chunk(one)))
            sample_ms = timed(lambda: drawn.append(sampler(batch)))
            steer_ms = timed(lambda: client.steer(frames, drawn[-1]))
            rows["batched_sample_ms"].append(sample_ms)
            rows["steer_ms"].append(steer_ms)
            rows["batched_step_ms"].append(sample_ms + steer_ms)
            rows["serialized_step_ms"].append(timed(lambda: client.steer(frames, np.concatenate(
                [policy.predict_action_chunk(one).numpy() for _ in range(K)]).clip(-1, 1) * info.normalization_scale + info.normalization_shift)))
        med = {k: round(float(np.median(v)), 1) for k, v in rows.items()}
        line = {"kind": "lerobot_batched_sampling", "k": K, "steps": args.steps, "policy": "lerobot 0.4.4 DiffusionPolicy (random init, down_dims 64/128/256, 10 DDPM steps, resnet18, 2 cameras at the bundle's size)",
                **med, "batched_over_one_call_plus_steer": round(med["batched_step_ms"] / (med["unsteered_ms"] + med["steer_ms"]), 3),
                "serialized_over_batched": round(med["serialized_step_ms"] / med["batched_step_ms"], 2)}
        print(json.dumps(line))


if __name__ == "__main__":
    main()

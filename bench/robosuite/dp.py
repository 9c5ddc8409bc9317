"""A small Diffusion Policy (Chi et al. 2023 style) for the benchmark's base policy.

Noise-prediction 1D conv U-Net over action chunks [16, 7], trained with diffusers' DDPMScheduler
(100 steps, squared-cosine betas) and sampled with its DDIMScheduler (10 steps). Two observation
modes (`--obs`), as in Diffusion Policy's image and low-dim variants:

- `image`: FiLM-conditioned on a per-camera CNN encoding of both 84x84 images plus eef position
  and gripper state (the paper's visuomotor DP; needs hundreds of epochs, i.e. a GPU);
- `state`: on eef position, gripper state and robosuite's object state (`obs/object`), no
  images; it trains to a real success rate in minutes on a CPU.

Low-dim inputs are standardized with the training set's mean and std (kept in the checkpoint).
`Policy.sample(images, low, B)` draws B plans for one observation in one batched call.

  python dp.py train --data panda_lift.hdf5 --out dp.pt --steps 3000 --obs state
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import h5py
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler

import sim

CHUNK, ACTION_DIM = 16, 7


class ImageEncoder(nn.Module):
    def __init__(self, width: int = 32, out: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, width, 5, 2, 2), nn.GroupNorm(8, width), nn.Mish(),
            nn.Conv2d(width, 2 * width, 3, 2, 1), nn.GroupNorm(8, 2 * width), nn.Mish(),
            nn.Conv2d(2 * width, 2 * width, 3, 2, 1), nn.GroupNorm(8, 2 * width), nn.Mish(),
            nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(2 * width, out),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class FiLMBlock(nn.Module):
    def __init__(self, cin: int, cout: int, cond: int) -> None:
        super().__init__()
        self.conv1 = nn.Sequential(nn.Conv1d(cin, cout, 5, padding=2), nn.GroupNorm(8, cout), nn.Mish())
        self.conv2 = nn.Sequential(nn.Conv1d(cout, cout, 5, padding=2), nn.GroupNorm(8, cout), nn.Mish())
        self.film = nn.Linear(cond, 2 * cout)
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.conv1(x)
        scale, shift = self.film(cond).unsqueeze(-1).chunk(2, 1)
        return self.conv2(h * (1 + scale) + shift) + self.skip(x)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000) * torch.arange(half, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([args.sin(), args.cos()], -1)


class NoiseNet(nn.Module):
    """U-Net over [B, A, T] with one down/up level."""

    def __init__(self, cond: int, widths=(64, 128)) -> None:
        super().__init__()
        c = cond + 64
        self.time = nn.Sequential(nn.Linear(64, 128), nn.Mish(), nn.Linear(128, 64))
        self.down1 = FiLMBlock(ACTION_DIM, widths[0], c)
        self.down2 = FiLMBlock(widths[0], widths[1], c)
        self.mid = FiLMBlock(widths[1], widths[1], c)
        self.up1 = FiLMBlock(2 * widths[1], widths[0], c)
        self.up2 = FiLMBlock(2 * widths[0], widths[0], c)
        self.out = nn.Conv1d(widths[0], ACTION_DIM, 1)

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = torch.cat([cond, self.time(timestep_embedding(t, 64))], -1)
        x = x.transpose(1, 2)
        h1 = self.down1(x, c)
        h2 = self.down2(F.avg_pool1d(h1, 2), c)
        m = self.mid(h2, c)
        u = self.up1(torch.cat([m, h2], 1), c)
        u = self.up2(torch.cat([F.interpolate(u, scale_factor=2), h1], 1), c)
        return self.out(u).transpose(1, 2)


OBS_MODES = ("image", "state")


class Policy(nn.Module):
    def __init__(self, obs_mode: str = "image", low_dim_size: int = 5) -> None:
        super().__init__()
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs mode must be one of {OBS_MODES}, got {obs_mode!r}")
        self.obs_mode, self.low_dim_size = obs_mode, low_dim_size
        cameras = sim.IMAGE_KEYS if obs_mode == "image" else ()
        self.encoders = nn.ModuleList([ImageEncoder() for _ in cameras])
        self.register_buffer("low_mean", torch.zeros(low_dim_size))
        self.register_buffer("low_std", torch.ones(low_dim_size))
        self.noise = NoiseNet(64 * len(cameras) + low_dim_size)
        self.train_scheduler = DDPMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True, prediction_type="epsilon")
        self.sample_scheduler = DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True, prediction_type="epsilon")

    def condition(self, images: list[torch.Tensor], low: torch.Tensor) -> torch.Tensor:
        feats = [enc(im) for enc, im in zip(self.encoders, images)]
        return torch.cat(feats + [(low - self.low_mean) / self.low_std], -1)

    def loss(self, images, low, actions) -> torch.Tensor:
        cond = self.condition(images, low)
        noise = torch.randn_like(actions)
        t = torch.randint(0, self.train_scheduler.config.num_train_timesteps, (actions.shape[0],))
        noisy = self.train_scheduler.add_noise(actions, noise, t)
        return F.mse_loss(self.noise(noisy, t, cond), noise)

    @torch.inference_mode()
    def sample(self, obs_images: dict[str, np.ndarray], low: np.ndarray, count: int, steps: int = 10, generator: torch.Generator | None = None) -> np.ndarray:
        """`count` plans [count, 16, 7] for one observation, in one batched call."""
        images = {k: obs_images[k][None] for k in sim.IMAGE_KEYS} if self.encoders else None
        return self.sample_many(images, np.asarray(low)[None], count, steps, generator).reshape(count, CHUNK, ACTION_DIM)

    @torch.inference_mode()
    def sample_many(self, obs_images: dict[str, np.ndarray] | None, lows: np.ndarray, count: int = 1, steps: int = 10, generator: torch.Generator | None = None) -> np.ndarray:
        """`count` plans for each of N observations (images `[N, H, W, 3]` per camera, or None
        in `state` mode; low-dim `[N, D]`), all in one batched call: `[N, count, 16, 7]`."""
        n = lows.shape[0]
        images = [to_tensor(obs_images[k]) for k in sim.IMAGE_KEYS] if self.encoders else []
        cond = self.condition(images, torch.as_tensor(lows, dtype=torch.float32)).repeat_interleave(count, 0)
        x = torch.randn(n * count, CHUNK, ACTION_DIM, generator=generator)
        self.sample_scheduler.set_timesteps(steps)
        for t in self.sample_scheduler.timesteps:
            eps = self.noise(x, t.expand(n * count), cond)
            x = self.sample_scheduler.step(eps, t, x).prev_sample
        return x.clamp(-1, 1).numpy().reshape(n, count, CHUNK, ACTION_DIM)


def to_tensor(images_u8: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(images_u8).permute(0, 3, 1, 2).float() / 255.0 - 0.5


def low_dim(obs, mode: str) -> np.ndarray:
    """eef position (3) + the first two gripper joints (2), and in `state` mode the object state
    too (a dataset's `object`, a live observation's `object-state`), float32; `obs` holds one
    step (`[3]`, `[2+]`, ...) or a demo's steps (`[T, 3]`, `[T, 2+]`, ...)."""
    parts = [np.asarray(obs["robot0_eef_pos"]), np.asarray(obs["robot0_gripper_qpos"])[..., :2]]
    if mode == "state":
        key = "object" if "object" in obs else "object-state"
        if key not in obs:
            raise KeyError("state mode needs the object state: obs/object in a dataset (re-record it with expert.py), object-state live")
        parts.append(np.asarray(obs[key]))
    return np.concatenate(parts, -1).astype(np.float32)


def load_windows(path: str, mode: str, demos: int = 0):
    """(images per camera [N, H, W, 3] (none in `state` mode), low-dim [N, D], action chunks
    [N, 16, 7]) over every step of the first `demos` demos (0 = all, in demo-number order),
    chunks padded with the last action."""
    cameras = sim.IMAGE_KEYS if mode == "image" else ()
    images = {k: [] for k in cameras}
    lows, chunks = [], []
    with h5py.File(path, "r") as f:
        names = sorted(f["data"], key=lambda n: int(n.split("_")[-1]))
        for name in names[:demos] if demos > 0 else names:
            demo = f["data"][name]
            actions = np.asarray(demo["actions"], dtype=np.float32)
            obs = demo["obs"]
            low = low_dim(obs, mode)
            for k in cameras:
                images[k].append(np.asarray(obs[k]))
            for t in range(len(actions)):
                idx = np.minimum(np.arange(t, t + CHUNK), len(actions) - 1)
                chunks.append(actions[idx])
            lows.append(low)
    return {k: np.concatenate(v) for k, v in images.items()}, np.concatenate(lows), np.stack(chunks)


def train(data: str, out: str, steps: int, batch: int, seed: int, lr: float, mode: str, demos: int) -> None:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    images, lows, chunks = load_windows(data, mode, demos)
    policy = Policy(mode, lows.shape[1])
    policy.low_mean.copy_(torch.as_tensor(lows.mean(0)))
    policy.low_std.copy_(torch.as_tensor(lows.std(0) + 1e-3))
    params = sum(p.numel() for p in policy.parameters())
    opt = torch.optim.AdamW(policy.parameters(), lr=lr, weight_decay=1e-6)
    started = time.time()
    for step in range(1, steps + 1):
        i = rng.integers(0, len(chunks), size=batch)
        # Random-shift augmentation (as Diffusion Policy does for images).
        ims = [to_tensor(np.roll(images[k][i], shift=tuple(rng.integers(-4, 5, size=2)), axis=(1, 2))) for k in images]
        loss = policy.loss(ims, torch.as_tensor(lows[i]), torch.as_tensor(chunks[i]))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % max(1, steps // 10) == 0 or step == 1:
            print(f"dp step {step}/{steps}: loss {loss.item():.4f} ({time.time() - started:.0f} s)", file=sys.stderr)
    torch.save({"state": policy.state_dict(), "params": params, "obs_mode": mode, "low_dim": lows.shape[1]}, out)
    print(f"dp ({mode}, {demos or 'all'} demos): {params / 1e6:.2f}M parameters, {len(chunks)} windows, {steps} steps in {time.time() - started:.0f} s -> {out}", file=sys.stderr)


def load(path: str) -> Policy:
    saved = torch.load(path, weights_only=True)
    policy = Policy(saved.get("obs_mode", "image"), saved.get("low_dim", 5))
    policy.load_state_dict(saved["state"])
    policy.eval()
    return policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--batch", type=int, default=64)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--demos", type=int, default=0, help="train on the first N demos only (0 = all)")
    t.add_argument("--obs", choices=OBS_MODES, default="image", help="image: cameras + eef/gripper; state: eef/gripper + object state")
    s = sub.add_parser("samples", help="policy samples for lps train-value")
    s.add_argument("--policy", required=True)
    s.add_argument("--data", required=True)
    s.add_argument("--out", required=True)
    s.add_argument("--per-step", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.command == "train":
        train(args.data, args.out, args.steps, args.batch, args.seed, args.lr, args.obs, args.demos)
    else:
        write_samples(args.policy, args.data, args.out, args.per_step)


def write_samples(policy_path: str, data: str, out: str, per_step: int) -> None:
    """samples/demo_N [T, K, 16, 7] drawn by the DP at each demo observation; written to
    `out`.part and renamed when complete, so that a killed run leaves no `out` behind."""
    policy = load(policy_path)
    gen = torch.Generator().manual_seed(0)
    part = out + ".part"
    with h5py.File(data, "r") as f, h5py.File(part, "w") as g:
        group = g.create_group("samples")
        for name, demo in f["data"].items():
            obs = demo["obs"]
            steps = obs[sim.IMAGE_KEYS[0]].shape[0]
            lows = low_dim(obs, policy.obs_mode)
            plans = []
            for t in range(steps):
                plans.append(policy.sample({k: np.asarray(obs[k][t]) for k in sim.IMAGE_KEYS}, lows[t], per_step, generator=gen))
            group.create_dataset(name, data=np.stack(plans))
    os.replace(part, out)
    print(f"dp samples: {out}", file=sys.stderr)


if __name__ == "__main__":
    main()

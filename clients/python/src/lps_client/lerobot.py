"""K plans from a LeRobot Diffusion Policy in one batched call, for :class:`SteeredPolicy`.

A LeRobot policy's own ``select_action`` draws one plan per call; steering needs K. Calling it K
times costs K forward passes of the vision encoder and K denoising loops. This sampler keeps the
policy's observation history the way ``select_action`` does (``lerobot.policies.utils.
populate_queues``, on a queue of its own), encodes that history **once**, repeats the
conditioning K times and runs **one** denoising loop over a batch of K independent noises:
K distinct samples for about the cost of one call plus a wider U-Net batch.

Requires the ``lerobot`` package in the same venv. LeRobot 0.4.4 wants torch < 2.11, so give
it a venv of its own; and its wandb dependency declares protobuf < 7 while this client's stubs
need protobuf >= 7.35.1, so no single resolver run installs both: install lerobot first, then
``pip install --no-deps lps-client grpcio==1.86.0 protobuf==7.37.0`` (what
``scripts/setup.sh --lerobot`` does; steering never imports wandb). The batch it takes is what the policy's
pre-processor (``make_pre_post_processors``) produces for one step, batch size 1; the
``postprocess`` callable (the policy's post-processor, or an unnormalizer) maps the sampled
actions back to the robot's raw units, which is what lps steers in.

  sampler = DiffusionSampler(policy, num_samples=16, postprocess=unnormalize)
  steered = SteeredPolicy(sampler, client, batched=True, images_fn=frames_of)
  plan = steered(batch)          # [n_action_steps, A], lps's argmax of the 16 samples
"""

from __future__ import annotations

from collections import deque
from typing import Callable, Optional

import numpy as np


class DiffusionSampler:
    """``sampler(batch) -> [K, n_action_steps, A]`` numpy plans from a LeRobot
    ``DiffusionPolicy``, in one batched call. ``reset()`` at each episode's start, as with the
    policy itself."""

    def __init__(self, policy, num_samples: int = 16, postprocess: Optional[Callable] = None) -> None:
        from lerobot.utils.constants import OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

        if num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {num_samples}")
        if not hasattr(policy, "diffusion"):
            raise TypeError(f"expected a LeRobot DiffusionPolicy, got {type(policy).__name__}")
        self.policy, self.num_samples, self.postprocess = policy, num_samples, postprocess
        self._state_key, self._images_key, self._env_key = OBS_STATE, OBS_IMAGES, OBS_ENV_STATE
        self.reset()

    def reset(self) -> None:
        """Forgets the observation history (call at each episode's start)."""
        config = self.policy.config
        keys = [self._state_key]
        if config.image_features:
            keys.append(self._images_key)
        if config.env_state_feature:
            keys.append(self._env_key)
        self._queues = {k: deque(maxlen=config.n_obs_steps) for k in keys}

    def __call__(self, batch: dict) -> np.ndarray:
        import torch
        from lerobot.policies.utils import populate_queues

        config = self.policy.config
        batch = dict(batch)
        if config.image_features:
            batch[self._images_key] = torch.stack([batch[key] for key in config.image_features], dim=-4)
        populate_queues(self._queues, batch)
        history = {k: torch.stack(list(q), dim=1) for k, q in self._queues.items()}
        diffusion = self.policy.diffusion
        with torch.no_grad():
            # The history encoded once, its conditioning repeated for K independent noises.
            cond = diffusion._prepare_global_conditioning(history)
            if cond.shape[0] != 1:
                raise ValueError(f"expected one observation (batch size 1), got {cond.shape[0]}")
            actions = diffusion.conditional_sample(self.num_samples, global_cond=cond.expand(self.num_samples, -1).contiguous())
            start = config.n_obs_steps - 1
            actions = actions[:, start : start + config.n_action_steps]
            if self.postprocess is not None:
                actions = self.postprocess(actions)
        return np.asarray(actions.detach().cpu().float().numpy(), dtype=np.float32)

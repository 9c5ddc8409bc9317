"""Branching a running robosuite episode: run a candidate chunk from a saved state, then let the
base policy carry every branch on to the end of the episode, all branches' policy calls batched
into one per replanning round.

Used by `headroom.py` (the oracle that simulates each of B samples before choosing) and
`ranking.py` (true-outcome labels for every candidate of a DP-visited state). Branches run with
the cameras off unless the policy looks at images.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

import dp
import sim


@dataclass
class Branch:
    """One simulated future: where it stands now and what happened on the way."""

    saved: dict
    obs: dict
    success: bool = False
    finished: bool = False
    rewards: list[float] = field(default_factory=list)

    def shaped_return(self, steps: int) -> float:
        """Mean shaped reward over the first `steps` steps after the branch point; a branch that
        ended sooner (success or the episode's horizon) holds its last reward."""
        if not self.rewards:
            return 0.0
        r = self.rewards[:steps]
        return float((sum(r) + r[-1] * (steps - len(r))) / steps)


def run_actions(env, actions: np.ndarray) -> tuple[bool, bool, list[float], dict]:
    """Steps `env` through `actions` until success or the end of the episode; returns (success,
    episode over, the shaped reward after each step, the last observation)."""
    rewards, obs = [], None
    for action in actions:
        obs, _, done, _ = env.step(np.asarray(action, dtype=np.float64))
        rewards.append(sim.shaped_reward(env))
        if env._check_success():
            return True, True, rewards, obs
        if done:
            return False, True, rewards, obs
    return False, False, rewards, obs


def start(env, saved: dict, actions: np.ndarray) -> Branch:
    """A branch from `saved` that first runs `actions`."""
    sim.restore(env, saved)
    success, over, rewards, obs = run_actions(env, actions)
    return Branch(saved=sim.save(env), obs=obs, success=success, finished=over, rewards=rewards)


def policy_inputs(policy, observations: list[dict]):
    """The batched policy inputs (images or None, low-dim `[N, D]`) of robosuite observations."""
    lows = np.stack([dp.low_dim(obs, policy.obs_mode) for obs in observations])
    images = {k: np.stack([obs[k] for obs in observations]) for k in sim.IMAGE_KEYS} if policy.encoders else None
    return images, lows


def carry_on(env, policy, branches: list[Branch], execute: int, generator, max_steps: int | None = None) -> None:
    """Lets the policy (its first sample, as the un-steered DP runs) carry every unfinished
    branch on until success, the episode's horizon or `max_steps` more steps."""
    done_steps = 0
    while max_steps is None or done_steps < max_steps:
        live = [b for b in branches if not b.finished]
        if not live:
            return
        images, lows = policy_inputs(policy, [b.obs for b in live])
        plans = policy.sample_many(images, lows, 1, generator=generator)[:, 0]
        n = execute if max_steps is None else min(execute, max_steps - done_steps)
        for b, plan in zip(live, plans):
            sim.restore(env, b.saved)
            success, over, rewards, obs = run_actions(env, plan[:n])
            b.rewards += rewards
            b.obs, b.saved, b.success, b.finished = obs, sim.save(env), success, over
        done_steps += n

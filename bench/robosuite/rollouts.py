"""The base policy's own episodes, failures kept, recorded in robomimic's HDF5 layout (as
expert.py's demos, rewards = task success per step): data in which the value function sees
what failure looks like, which demonstrations alone never show it.

The DP replans every `--execute` steps from its first sample, as it runs un-steered. Use seeds
apart from the tuning (7000) and reported (7100, 7200) label seeds and the headroom seeds (5000+).

  python rollouts.py --task Lift --policy dp3.pt --episodes 60 --seed 6000 --out rollouts.hdf5
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import branch
import dp
import expert
import sim


class ChunkActor:
    """Acts from the policy's plan, drawing a new one every `execute` steps."""

    def __init__(self, policy, execute: int, generator: torch.Generator) -> None:
        self.policy, self.execute, self.generator = policy, execute, generator
        self.queue: list[np.ndarray] = []

    def act(self, obs: dict) -> np.ndarray:
        if not self.queue:
            images, lows = branch.policy_inputs(self.policy, [obs])
            plan = self.policy.sample_many(images, lows, 1, generator=self.generator)[0, 0]
            self.queue = list(plan[: self.execute])
        return np.asarray(self.queue.pop(0), dtype=np.float64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sim.TASKS, default="Lift")
    parser.add_argument("--robot", choices=sim.ROBOTS, default="Panda")
    parser.add_argument("--policy", required=True)
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--seed", type=int, default=6000)
    parser.add_argument("--execute", type=int, default=8)
    parser.add_argument("--horizon", type=int, default=0, help="episode length (0: 200 for Lift, 400 for PickPlaceCan)")
    parser.add_argument("--extra-steps", type=int, default=10, help="steps recorded after success")
    parser.add_argument("--reward", choices=("success", "shaped"), default="success", help="stored reward: task success or robosuite's dense shaped reward")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = dp.load(args.policy)
    generator = torch.Generator().manual_seed(args.seed)
    horizon = args.horizon or (200 if args.task == "Lift" else 400)
    expert.record(args.task, args.robot, args.episodes, args.seed, args.out, play=False, horizon=horizon, extra_steps=args.extra_steps,
                  keep_failures=True, actor=lambda obs: ChunkActor(policy, args.execute, generator), label=f"DP {args.policy}", reward=args.reward)


if __name__ == "__main__":
    main()

"""Headroom: how much better than the base policy could a perfect chooser among its own samples
do? For each episode (its initial state saved and reused, so every arm starts from the same
object pose), the DP alone (its first sample at every replanning step) against the oracle for
each B: at every replanning step it draws B samples, simulates each one from a saved copy of the
simulator (cameras off unless the DP needs images) and runs the best.

"Best" is judged on what a simulator can tell at once: success first, then robosuite's shaped
task reward after the chunk's executed actions plus `--lookahead` more steps of the DP carrying
on (0 = the chunk alone: a greedy oracle, a lower bound on what a chooser with perfect foresight
gets). Prints one JSON line per (task, policy); `--out FILE` appends it there too. `--progress
FILE` records every finished episode, so a run stopped midway (a session's end) goes on from
there when started again with the same arguments.

  python headroom.py --task Lift --policy dp.pt --episodes 20 --seed 5000 --plans 32 64
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch

import branch
import dp
import progress
import sim


def episode(env, policy, initial: dict, plans: int, execute: int, horizon: int, lookahead: int, generator) -> tuple[bool, int]:
    """One episode from `initial`; `plans` = 0 runs the DP alone. Returns (success, steps)."""
    obs = sim.restore(env, initial)
    t = 0
    while t < horizon:
        images, lows = branch.policy_inputs(policy, [obs])
        if plans == 0:
            plan = policy.sample_many(images, lows, 1, generator=generator)[0, 0]
            success, over, rewards, obs = branch.run_actions(env, plan[:execute])
            t += len(rewards)
            if success or over:
                return success, t
            continue
        here = sim.save(env)
        candidates = policy.sample_many(images, lows, plans, generator=generator)[0]
        futures = [branch.start(env, here, c[:execute]) for c in candidates]
        # Where each chunk ends, kept before any lookahead moves the branches on.
        ends = [(f.saved, f.obs, f.success, f.finished, len(f.rewards)) for f in futures]
        if lookahead > 0:
            branch.carry_on(env, policy, futures, execute, generator, max_steps=lookahead)
        best = max(range(plans), key=lambda i: (futures[i].success, futures[i].rewards[-1]))
        # Continue from the chosen chunk's simulated end state: exactly the future judged.
        saved, obs, success, over, steps = ends[best]
        sim.restore(env, saved)
        t += steps
        if success or over:
            return success, t
    return False, t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sim.TASKS, default="Lift")
    parser.add_argument("--robot", choices=sim.ROBOTS, default="Panda")
    parser.add_argument("--policy", required=True)
    parser.add_argument("--name", default="", help="how the policy is called in the results (default: its path)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--first-episode", type=int, default=0, help="skip this many of the seed's initial states first (a run split in parts; the logged object poses show the parts line up)")
    parser.add_argument("--seed", type=int, default=5000, help="environment seed: keep the seeds used to choose configurations apart from the reported ones")
    parser.add_argument("--plans", type=int, nargs="+", default=[32, 64], help="B values for the oracle")
    parser.add_argument("--execute", type=int, default=8)
    parser.add_argument("--horizon", type=int, default=0, help="episode length (0: 200 for Lift, 400 for PickPlaceCan)")
    parser.add_argument("--lookahead", type=int, default=0)
    parser.add_argument("--out", help="append the JSON line to this file")
    parser.add_argument("--progress", help="append each finished episode here and skip the episodes this configuration already recorded there (a run that stops goes on where it stopped)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    horizon = args.horizon or (200 if args.task == "Lift" else 400)

    policy = dp.load(args.policy)
    env, _ = sim.make(args.task, args.robot, horizon=horizon, seed=args.seed)
    sim.cameras(env, policy.obs_mode == "image")
    arms = [0] + list(args.plans)
    outcomes = {b: [] for b in arms}
    poses = []
    started = time.time()
    for _ in range(args.first_episode):
        env.reset()
    # What a resumed run must match; hashing the policy only when there is a file to resume from.
    config = {"task": args.task, "robot": args.robot, "policy": args.name or args.policy, "policy_sha256": progress.sha256(args.policy), "seed": args.seed, "execute": args.execute,
              "horizon": horizon, "lookahead": args.lookahead, "plans": list(args.plans)} if args.progress else {}
    done = progress.recorded(args.progress, config)
    for e in range(args.first_episode, args.first_episode + args.episodes):
        env.reset()
        pose = sim.object_pose(env, args.task)
        poses.append(pose)
        if e in done:
            progress.check_pose(args.progress, e, done[e], pose)
            for b in arms:
                outcomes[b].append(int(done[e]["outcomes"][str(b)]))
            print(f"headroom {args.task} episode {e}: recorded in {args.progress}", file=sys.stderr)
            continue
        initial = sim.save(env)
        for b in arms:
            generator = torch.Generator().manual_seed(args.seed * 1000 + e)
            success, steps = episode(env, policy, initial, b, args.execute, horizon, args.lookahead, generator)
            outcomes[b].append(int(success))
            print(f"headroom {args.task} episode {e} {'DP' if b == 0 else f'oracle B={b}'}: {'success' if success else 'failure'} after {steps} steps ({time.time() - started:.0f} s)", file=sys.stderr)
        progress.append(args.progress, config, e, pose, {str(b): outcomes[b][-1] for b in arms})
    line = {
        "kind": "headroom", "task": args.task, "robot": args.robot, "policy": args.name or args.policy, "obs": policy.obs_mode,
        "episodes": args.episodes, "first_episode": args.first_episode, "seed": args.seed, "execute": args.execute, "horizon": horizon, "lookahead": args.lookahead,
        "dp_success": float(np.mean(outcomes[0])), "dp_outcomes": outcomes[0],
        "oracle": {str(b): {"success": float(np.mean(outcomes[b])), "outcomes": outcomes[b]} for b in args.plans},
        "object_poses": poses, "wall_s": round(time.time() - started, 1),
    }
    text = json.dumps(line)
    print(text)
    if args.out:
        with open(args.out, "a") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()

"""Closed-loop evaluation in robosuite: at every replanning step the Diffusion Policy samples B
plans for the current observation; with `--lps ADDR` the real lps server's Steer (through the
Python client) picks one, without it the first sample runs (the DP baseline) or, with `--select
consensus`, the sample nearest the mean of B samples (`consensus.py`: the world-model-free
choice steering has to beat); the chosen plan's
first `--execute` actions run open loop; repeat until success or the horizon.

Prints one JSON line: variant, episodes, successes, success rate, each episode's outcome and
initial object position (the same seed gives every variant the same initial states, so outcomes
pair up across variants, and the logged positions prove it), steering latency p50/p99 as the
client saw it, wall time. Bundles whose world model reads proprioception (GetModelInfo.proprio)
get the robot's state with every request. `--lps` given more than once: an ensemble of those
servers (`lps_client.ensemble`) chooses by the mean of each server's standardized scores.

`--progress FILE` appends each finished episode there and, run again with the same
configuration (task, policy by content, variant, seed, B, execute, horizon, fallback, and the
served bundle's identity), skips the episodes recorded, after checking each one starts from its
recorded object pose. An uninterrupted run draws the DP's noise from one generator seeded with
`--seed`, as before; a resumed run reseeds it at its first new episode (seed * 1000 + episode),
so its DP noise from there on differs from an uninterrupted run's while its initial states and
pairing do not.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import sys
import time

import numpy as np
import torch

import dp
import progress
import sim
from label_file import proprio, proprio_of

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sim.TASKS, default="Lift")
    parser.add_argument("--robot", choices=sim.ROBOTS, default="Panda")
    parser.add_argument("--policy", required=True)
    parser.add_argument("--lps", action="append", default=[], help="lps server address; none = the DP alone; several = an ensemble of them")
    parser.add_argument("--variant", default="DP")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--plans", type=int, default=32, help="B, plans sampled per replanning step")
    parser.add_argument("--execute", type=int, default=8, help="actions run open loop per plan")
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--fallback", action="store_true",
                        help="when lps answers `fallback` (lps serve --fallback-below), run the base policy's first sample, as the DP alone would")
    parser.add_argument("--select", choices=("first", "consensus"), default="first",
                        help="without --lps: run the first of one sample (the DP) or the consensus of B samples (consensus.py)")
    parser.add_argument("--progress", help="append each finished episode here and skip the episodes this configuration already recorded there (a run that stops goes on where it stopped)")
    args = parser.parse_args()
    if args.fallback and len(args.lps) > 1:
        parser.error("--fallback reads one server's confidence; an ensemble (several --lps) has none")
    if args.select != "first" and args.lps:
        parser.error("--select chooses without a server; with --lps the server chooses")
    torch.set_num_threads(1)

    from lps_client import Client
    from lps_client.ensemble import Ensemble

    from consensus import medoid_index

    policy = dp.load(args.policy)
    members = [Client(address, timeout=30.0) for address in args.lps]
    infos = [m.model_info() for m in members]
    client = members[0] if len(members) == 1 else Ensemble(members) if members else None
    # Samples per replanning step: B when something chooses among them, else the DP's one.
    samples = args.plans if client or args.select != "first" else 1
    env, _ = sim.make(args.task, args.robot, horizon=args.horizon, seed=args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    member_keys = [[k for k, _ in info.proprio] for info in infos]
    latencies, outcomes, poses = [], [], []
    decisions, fallbacks = 0, 0
    started = time.time()
    config = {}
    if args.progress:
        # What a resumed run must match; the steered arm's bundle named by its preset, size and
        # training record (the server's answer, so a retrained bundle never resumes another's).
        identity = lambda info: {"preset": info.preset, "parameter_count": info.parameter_count, "precision": info.precision,  # noqa: E731
                                 "training_sha256": hashlib.sha256(info.training.encode()).hexdigest()}
        served = None if not infos else identity(infos[0]) if len(infos) == 1 else [identity(i) for i in infos]
        config = {"task": args.task, "robot": args.robot, "policy_sha256": progress.sha256(args.policy), "variant": args.variant,
                  "seed": args.seed, "plans": samples, "execute": args.execute, "horizon": args.horizon,
                  "fallback": bool(args.fallback), "served": served}
        if args.select != "first":
            config["select"] = args.select
    finished = progress.recorded(args.progress, config)
    resumed, reseeded = 0, False
    for episode in range(args.episodes):
        obs = env.reset()
        pose = sim.object_pose(env, args.task)
        poses.append(pose)
        if episode in finished:
            entry = finished[episode]
            progress.check_pose(args.progress, episode, entry, pose)
            outcomes.append(int(entry["outcomes"]["success"]))
            latencies += entry["latencies_ms"]
            decisions += entry["decisions"]
            fallbacks += entry["fallbacks"]
            resumed += 1
            print(f"{args.variant} episode {episode}: recorded in {args.progress}", file=sys.stderr)
            continue
        if resumed and not reseeded:
            generator = torch.Generator().manual_seed(args.seed * 1000 + episode)
            reseeded = True
        episode_latencies, episode_decisions, episode_fallbacks = len(latencies), decisions, fallbacks
        success, t = False, 0
        while t < args.horizon and not success:
            images = sim.images(obs)
            plans = policy.sample(images, dp.low_dim(obs, policy.obs_mode), samples, generator=generator)
            if client:
                t0 = time.perf_counter()
                # One robot state per member, in each bundle's keys (a lone client takes its own).
                state = proprio(obs)
                states = [proprio_of(state, keys) for keys in member_keys]
                result = client.steer(images, plans, proprio=states[0] if len(members) == 1 else states)
                latencies.append((time.perf_counter() - t0) * 1e3)
                decisions += 1
                fell_back = args.fallback and result.confidence.fallback
                fallbacks += int(fell_back)
                plan = plans[0] if fell_back else result.best_plan
            elif args.select == "consensus":
                plan = plans[medoid_index(plans, args.execute)]
            else:
                plan = plans[0]
            for action in plan[: args.execute]:
                obs, _, done, _ = env.step(np.asarray(action, dtype=np.float64))
                t += 1
                if env._check_success():
                    success = True
                    break
                if done:
                    t = args.horizon
                    break
        outcomes.append(int(success))
        progress.append(args.progress, config, episode, pose, {"success": int(success)},
                        {"steps": t, "latencies_ms": latencies[episode_latencies:], "decisions": decisions - episode_decisions,
                         "fallbacks": fallbacks - episode_fallbacks})
        print(f"{args.variant} episode {episode}: {'success' if success else 'failure'} after {t} steps ({time.time() - started:.0f} s)", file=sys.stderr)
    if client:
        client.close()
    successes = sum(outcomes)
    q = lambda p: float(np.percentile(latencies, p)) if latencies else None  # noqa: E731
    print(json.dumps({
        "variant": args.variant, "task": args.task, "robot": args.robot, "episodes": args.episodes, "successes": successes,
        "success_rate": successes / max(args.episodes, 1), "outcomes": outcomes, "object_poses": poses, "plans": samples, "execute": args.execute, "seed": args.seed,
        "steer_p50_ms": q(50), "steer_p99_ms": q(99), "wall_s": round(time.time() - started, 1),
        "decisions": decisions, "fallbacks": fallbacks, "resumed_episodes": resumed,
    }))


if __name__ == "__main__":
    main()

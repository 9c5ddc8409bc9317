"""The main job's check against the simulator's truth (issue 18, item 7): where does the
demonstrated chunk rank among its perturbed copies when each plan is *executed* instead of
imagined?

`lps client --observations DATA --plans B --record REC.jsonl` keeps every request's plans (the
recorded chunk among B - 1 perturbed copies, raw actions), the demo and time step, and the
served scores. This script puts a robosuite env into each request's recorded state (the
dataset's flattened MuJoCo `states[t]`, the gripper's smoothed command rebuilt from the recorded
actions before t), runs each plan's H actions with the cameras off, and takes robosuite's own
dense reward where the chunk ends (and its mean over the chunk). Per request it reports:
- the oracle rank share of the demonstrated chunk (0 = best, 1 = worst, ties halved): what a
  perfect ranker by this reward would print, so the goal (at most 25%) can be read against it;
- the served model's rank share on the same plans, and the Spearman of its scores with the
  true chunk-end reward over the plans;
- the chunk-end reward of the served top-1 plan minus the mean over the plans.
A replay check comes first: the demonstrated chunk run from the recorded state should end where
the demo did (the cube and end-effector positions against the recorded observation H steps on).

  python demo_oracle.py run --record REC.jsonl --data DATA --bundle NAME [--subsample N] --out results.jsonl
  python demo_oracle.py report results.jsonl          # Markdown table of the summaries

--subsample N simulates the demonstrated chunk and N other plans per request (chosen at random,
fixed seed): the rank shares are then estimates over those plans.
"""

from __future__ import annotations

import argparse
import json
import time

import h5py
import numpy as np

import sim
from ranking import average_ranks, bootstrap, spearman

CHECK_KEYS = ("cube_pos", "robot0_eef_pos")


def rank_share(values: np.ndarray, index: int) -> float:
    """Rank of `values[index]` among `values` (0 = largest, ties share their mean) over n - 1."""
    ranks = len(values) - 1 - average_ranks(values)
    return float(ranks[index] / max(len(values) - 1, 1))


def put_in_state(env, demo, t: int) -> None:
    """`env` at step t of `demo`: its MuJoCo state and the gripper's smoothed command, which
    robosuite accumulates from the sign of every gripper action since the reset."""
    env.sim.set_state_from_flattened(np.asarray(demo["states"][t], dtype=np.float64))
    env.sim.forward()
    env.timestep, env.done = t, False
    actions = np.asarray(demo["actions"][:t])
    for robot in env.robots:
        for gripper in (g for g in robot.gripper.values() if g is not None):
            gripper.current_action = np.zeros(gripper.dof)
            for a in actions:
                gripper.format_action(a[-gripper.dof:])


def run_plan(env, demo, t: int, plan: np.ndarray) -> tuple[float, float, bool, dict]:
    """The chunk-end shaped reward, its mean over the chunk, success on the way, the last obs."""
    put_in_state(env, demo, t)
    rewards, success, obs = [], False, None
    for action in plan:
        obs, _, _, _ = env.step(np.asarray(action, dtype=np.float64))
        rewards.append(sim.shaped_reward(env))
        success = success or bool(env._check_success())
    return rewards[-1], float(np.mean(rewards)), success, obs


def run(args) -> None:
    records = [json.loads(line) for line in open(args.record) if line.strip()]
    if not records:
        raise SystemExit(f"{args.record}: no records (run lps client with --observations and --record)")
    env, _ = sim.make(args.task, args.robot, horizon=100_000, seed=0)
    env.reset()
    sim.cameras(env, False)
    rng = np.random.default_rng(0)
    rows, started = [], time.time()
    with h5py.File(args.data, "r") as f:
        for n, rec in enumerate(records):
            demo = f["data"][rec["demo"]]
            b, h, a = rec["shape"]
            plans = np.asarray(rec["plans"], dtype=np.float64).reshape(b, h, a)
            scores = np.asarray(rec["scores"], dtype=np.float64)
            d, t = rec["demonstrated"], rec["t"]
            others = [j for j in range(b) if j != d]
            if args.subsample and args.subsample < len(others):
                others = sorted(rng.choice(others, size=args.subsample, replace=False).tolist())
            chosen = [d] + others
            end, mean, success = [], [], []
            for j in chosen:
                r_end, r_mean, ok, obs = run_plan(env, demo, t, plans[j])
                end.append(r_end), mean.append(r_mean), success.append(ok)
                if j == d and t + h <= len(demo["actions"]):
                    # The replay check: the demonstrated chunk should end where the demo did.
                    drift = {key: float(np.abs(obs[key] - demo["next_obs"][key][t + h - 1]).max()) for key in CHECK_KEYS}
                elif j == d:
                    drift = None  # the chunk runs past the demo's end (padded with its last action)
            end, mean, picked_scores = np.asarray(end), np.asarray(mean), scores[chosen]
            top = int(np.argmax(picked_scores))
            row = {
                "kind": "demo_oracle_request", "bundle": args.bundle, "step": rec["step"], "demo": rec["demo"], "t": t,
                "plans_simulated": len(chosen), "plans": b,
                "oracle_rank_share": rank_share(end, 0), "oracle_rank_share_mean_reward": rank_share(mean, 0),
                "model_rank_share": rank_share(picked_scores, 0), "model_rank_share_all_plans": rank_share(scores, d),
                "spearman_end": spearman(picked_scores, end) if end.std() > 0 else None,
                "top1_minus_mean_end": float(end[top] - end.mean()), "best_minus_mean_end": float(end.max() - end.mean()),
                "demo_end_reward": float(end[0]), "success_share": float(np.mean(success)), "replay_drift": drift,
            }
            rows.append(row)
            print(f"[{n + 1}/{len(records)} {time.time() - started:.0f}s] {rec['demo']} t={t}: oracle rank {100 * row['oracle_rank_share']:.0f}%, "
                  f"model {100 * row['model_rank_share']:.0f}%, Spearman {row['spearman_end']}, replay drift {drift}", flush=True)
    summary = {"kind": "demo_oracle", "bundle": args.bundle, "data": args.data, "requests": len(rows), "plans": rows[0]["plans"],
               "plans_simulated": rows[0]["plans_simulated"]}
    for key in ("oracle_rank_share", "oracle_rank_share_mean_reward", "model_rank_share", "model_rank_share_all_plans", "top1_minus_mean_end", "best_minus_mean_end"):
        values = [r[key] for r in rows]
        summary[key] = round(float(np.mean(values)), 4)
        summary[key + "_ci"] = bootstrap(values, np.random.default_rng(1))
    rhos = [r["spearman_end"] for r in rows if r["spearman_end"] is not None]
    summary["spearman_end"] = round(float(np.mean(rhos)), 4) if rhos else None
    summary["spearman_end_ci"] = bootstrap(rhos, np.random.default_rng(2))
    drifts = [r["replay_drift"] for r in rows if r["replay_drift"]]
    summary["replay_drift_max"] = {key: round(max(d[key] for d in drifts), 5) for key in CHECK_KEYS} if drifts else None
    with open(args.out, "a") as f:
        for r in rows + [summary]:
            f.write(json.dumps(r) + "\n")
    print(json.dumps(summary))


def percent(summary: dict, key: str) -> str:
    lo, hi = summary[key + "_ci"]
    return f"{100 * summary[key]:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def interval(summary: dict, key: str) -> str:
    lo, hi = summary[key + "_ci"]
    return f"{summary[key]:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def report(args) -> None:
    rows = [json.loads(line) for line in open(args.results) if line.strip()]
    summaries = [r for r in rows if r.get("kind") == "demo_oracle"]
    if not summaries:
        raise SystemExit(f"{args.results}: no demo_oracle summary")
    print("| bundle | data | requests | plans (simulated) | demonstrated chunk's rank, served model | same, simulator oracle (chunk-end reward) | Spearman, scores vs true chunk-end reward | top-1 chunk-end reward minus mean | best minus mean | replay drift, cube / eef (m) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in summaries:
        drift = s["replay_drift_max"] or {}
        print(f"| {s['bundle']} | {s['data'].rsplit('/', 1)[-1]} | {s['requests']} | {s['plans']} ({s['plans_simulated']}) | "
              f"{percent(s, 'model_rank_share')} | {percent(s, 'oracle_rank_share')} | {interval(s, 'spearman_end')} | "
              f"{interval(s, 'top1_minus_mean_end')} | {interval(s, 'best_minus_mean_end')} | "
              f"{drift.get('cube_pos', float('nan')):.4f} / {drift.get('robot0_eef_pos', float('nan')):.4f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    go = sub.add_parser("run")
    go.add_argument("--record", required=True, help="lps client --record's JSON lines")
    go.add_argument("--data", required=True, help="the robomimic dataset the client read")
    go.add_argument("--bundle", required=True, help="name of the served bundle, for the results")
    go.add_argument("--task", default="Lift")
    go.add_argument("--robot", default="Panda")
    go.add_argument("--subsample", type=int, default=0, help="simulate this many plans besides the demonstrated one (0 = all)")
    go.add_argument("--out", required=True)
    rep = sub.add_parser("report")
    rep.add_argument("results")
    args = parser.parse_args()
    run(args) if args.command == "run" else report(args)


if __name__ == "__main__":
    main()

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

  python demo_oracle.py run --records NAME=REC.jsonl ... --data DATA [--subsample N] --out results.jsonl
  python demo_oracle.py report results.jsonl          # Markdown table of the summaries

--subsample N simulates the demonstrated chunk and N other plans per request (chosen at random,
seeded by the request's step): the rank shares are then estimates over those plans. A plan that
several bundles were sent from the same state is simulated once.
"""

from __future__ import annotations

import argparse
import json
import time

import h5py
import numpy as np

import sim
from ranking_stats import average_ranks, bootstrap, spearman

CHECK_KEYS = ("cube_pos", "robot0_eef_pos")


def rank_share(values: np.ndarray, index: int) -> float:
    """Rank of `values[index]` among `values` (0 = largest, ties share their mean) over n - 1."""
    ranks = len(values) - 1 - average_ranks(values)
    return float(ranks[index] / max(len(values) - 1, 1))


def recorded_state(env, demo, t: int) -> dict:
    """Step t of `demo` as `put_in_state` needs it: the flattened MuJoCo state and each
    gripper's smoothed command, which robosuite accumulates from the sign of every gripper
    action since the reset (replayed here through the gripper's own `format_action`)."""
    actions = np.asarray(demo["actions"][:t])
    commands = []
    for robot in env.robots:
        for gripper in (g for g in robot.gripper.values() if g is not None):
            gripper.current_action = np.zeros(gripper.dof)
            for a in actions:
                gripper.format_action(a[-gripper.dof:])
            commands.append(np.array(gripper.current_action, copy=True))
    return {"mujoco": np.asarray(demo["states"][t], dtype=np.float64), "t": t, "grippers": commands}


def put_in_state(env, state: dict) -> None:
    """`env` at a `recorded_state`."""
    env.sim.set_state_from_flattened(state["mujoco"])
    env.sim.forward()
    env.timestep, env.done = state["t"], False
    grippers = [g for robot in env.robots for g in robot.gripper.values() if g is not None]
    for gripper, command in zip(grippers, state["grippers"]):
        gripper.current_action = np.array(command, copy=True)


def run_plan(env, state: dict, plan: np.ndarray) -> tuple[float, float, bool, dict]:
    """From a `recorded_state`: the chunk-end shaped reward, its mean over the chunk, success on
    the way, the last obs."""
    put_in_state(env, state)
    rewards, success, obs = [], False, None
    for action in plan:
        obs, _, _, _ = env.step(np.asarray(action, dtype=np.float64))
        rewards.append(sim.shaped_reward(env))
        success = success or bool(env._check_success())
    return rewards[-1], float(np.mean(rewards)), success, obs


def simulate_request(env, demo, rec: dict, subsample: int, cache: dict) -> dict:
    """Every simulated plan's outcome for one recorded request: the demonstrated chunk first, then
    `subsample` others drawn with the request's own seed (all when 0). A plan already run from
    the same state (another bundle sent the same plans) is taken from `cache`."""
    b, h, a = rec["shape"]
    plans = np.asarray(rec["plans"], dtype=np.float64).reshape(b, h, a)
    d, t = rec["demonstrated"], rec["t"]
    others = [j for j in range(b) if j != d]
    if subsample and subsample < len(others):
        others = sorted(np.random.default_rng(rec["step"]).choice(others, size=subsample, replace=False).tolist())
    chosen = [d] + others
    outcomes = {"chosen": chosen, "end": [], "mean": [], "success": [], "drift": None}
    state = None
    for j in chosen:
        key = (rec["demo"], t, plans[j].tobytes())
        if key not in cache:
            state = state or recorded_state(env, demo, t)  # read once per request
            r_end, r_mean, ok, obs = run_plan(env, state, plans[j])
            drift = None
            if j == d and t + h <= len(demo["actions"]):
                # The replay check: the demonstrated chunk should end where the demo did (None
                # when the chunk runs past the demo's end, padded with its last action).
                drift = {k: float(np.abs(obs[k] - demo["next_obs"][k][t + h - 1]).max()) for k in CHECK_KEYS}
            cache[key] = (r_end, r_mean, ok, drift)
        r_end, r_mean, ok, drift = cache[key]
        outcomes["end"].append(r_end), outcomes["mean"].append(r_mean), outcomes["success"].append(ok)
        if j == d:
            outcomes["drift"] = drift
    return outcomes


def request_row(bundle: str, rec: dict, outcomes: dict) -> dict:
    """One request's figures: the demonstrated chunk's rank by truth and by the served scores, the
    scores' Spearman with the truth, and what the served top plan gains over the mean."""
    chosen = outcomes["chosen"]
    end, mean = np.asarray(outcomes["end"]), np.asarray(outcomes["mean"])
    scores = np.asarray(rec["scores"], dtype=np.float64)
    picked = scores[chosen]
    top = int(np.argmax(picked))
    return {
        "kind": "demo_oracle_request", "bundle": bundle, "step": rec["step"], "demo": rec["demo"], "t": rec["t"],
        "plans_simulated": len(chosen), "plans": rec["shape"][0],
        "oracle_rank_share": rank_share(end, 0), "oracle_rank_share_mean_reward": rank_share(mean, 0),
        "better_than_demo_share": float(np.mean(end[1:] > end[0])), "tied_with_demo_share": float(np.mean(end[1:] == end[0])),
        "model_rank_share": rank_share(picked, 0), "model_rank_share_all_plans": rank_share(scores, rec["demonstrated"]),
        "spearman_end": spearman(picked, end) if end.std() > 0 else None,
        "top1_minus_mean_end": float(end[top] - end.mean()), "best_minus_mean_end": float(end.max() - end.mean()),
        "demo_end_reward": float(end[0]), "success_share": float(np.mean(outcomes["success"])), "replay_drift": outcomes["drift"],
        "simulated": chosen, "end_rewards": [round(float(r), 6) for r in end],
    }


def summarize(bundle: str, data: str, rows: list[dict]) -> dict:
    summary = {"kind": "demo_oracle", "bundle": bundle, "data": data, "requests": len(rows), "plans": rows[0]["plans"],
               "plans_simulated": rows[0]["plans_simulated"]}
    for key in ("oracle_rank_share", "oracle_rank_share_mean_reward", "better_than_demo_share", "tied_with_demo_share", "model_rank_share",
                "model_rank_share_all_plans", "top1_minus_mean_end", "best_minus_mean_end"):
        values = [r[key] for r in rows]
        summary[key] = round(float(np.mean(values)), 4)
        summary[key + "_ci"] = bootstrap(values, np.random.default_rng(1))
    rhos = [r["spearman_end"] for r in rows if r["spearman_end"] is not None]
    summary["spearman_end"] = round(float(np.mean(rhos)), 4) if rhos else None
    summary["spearman_end_ci"] = bootstrap(rhos, np.random.default_rng(2))
    drifts = [r["replay_drift"] for r in rows if r["replay_drift"]]
    summary["replay_drift_max"] = {key: round(max(d[key] for d in drifts), 5) for key in CHECK_KEYS} if drifts else None
    return summary


def run(args) -> None:
    env, _ = sim.make(args.task, args.robot, horizon=100_000, seed=0)
    env.reset()
    sim.cameras(env, False)
    cache: dict = {}
    started = time.time()
    with h5py.File(args.data, "r") as f, open(args.out, "a") as out:
        for entry in args.records:
            bundle, _, path = entry.partition("=")
            if not path:
                raise SystemExit(f"--records wants NAME=FILE, got {entry!r}")
            records = [json.loads(line) for line in open(path) if line.strip()]
            if not records:
                raise SystemExit(f"{path}: no records (run lps client with --observations and --record)")
            rows = []
            for n, rec in enumerate(records):
                if rec["demo"] not in f["data"]:
                    raise SystemExit(f"{path}: demo {rec['demo']!r} is not in {args.data}")
                row = request_row(bundle, rec, simulate_request(env, f["data"][rec["demo"]], rec, args.subsample, cache))
                rows.append(row)
                print(f"[{bundle} {n + 1}/{len(records)} {time.time() - started:.0f}s] {rec['demo']} t={rec['t']}: oracle rank "
                      f"{100 * row['oracle_rank_share']:.0f}%, model {100 * row['model_rank_share']:.0f}%, Spearman {row['spearman_end']}", flush=True)
            summary = summarize(bundle, args.data, rows)
            for r in rows + [summary]:
                out.write(json.dumps(r) + "\n")
            print(json.dumps(summary), flush=True)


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
    print("| bundle | data | requests | plans (simulated) | demonstrated chunk's rank, served model | same, simulator oracle (chunk-end reward) | copies truly better / tied | Spearman, scores vs true chunk-end reward | top-1 chunk-end reward minus mean | best minus mean | replay drift, cube / eef (m) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for s in summaries:
        drift = s["replay_drift_max"] or {}
        print(f"| {s['bundle']} | {s['data'].rsplit('/', 1)[-1]} | {s['requests']} | {s['plans']} ({s['plans_simulated']}) | "
              f"{percent(s, 'model_rank_share')} | {percent(s, 'oracle_rank_share')} | "
              f"{100 * s['better_than_demo_share']:.1f}% / {100 * s['tied_with_demo_share']:.1f}% | {interval(s, 'spearman_end')} | "
              f"{interval(s, 'top1_minus_mean_end')} | {interval(s, 'best_minus_mean_end')} | "
              f"{drift.get('cube_pos', float('nan')):.4f} / {drift.get('robot0_eef_pos', float('nan')):.4f} |")
    phase_report(rows)


def phase_report(rows: list[dict]) -> None:
    """The same requests split by the demo's phase: the task already solved where the
    demonstrated chunk ends (chunk-end reward at its maximum, 1) or not yet."""
    requests = [r for r in rows if r.get("kind") == "demo_oracle_request"]
    if not requests:
        return
    mean = lambda rs, key: "-" if not [r[key] for r in rs if r[key] is not None] else f"{np.mean([r[key] for r in rs if r[key] is not None]):+.3f}"  # noqa: E731
    share = lambda rs, key: f"{100 * np.mean([r[key] for r in rs]):.1f}%"  # noqa: E731
    print()
    print("| bundle | demo's phase | requests | demonstrated chunk's rank: oracle / served | copies truly better / tied | Spearman | top-1 minus mean | best minus mean |")
    print("|---|---|---|---|---|---|---|---|")
    for bundle in dict.fromkeys(r["bundle"] for r in requests):
        mine = [r for r in requests if r["bundle"] == bundle]
        for phase, part in (("not yet solved", [r for r in mine if r["demo_end_reward"] < 1.0]), ("solved (chunk-end reward 1)", [r for r in mine if r["demo_end_reward"] >= 1.0])):
            if part:
                print(f"| {bundle} | {phase} | {len(part)} | {share(part, 'oracle_rank_share')} / {share(part, 'model_rank_share')} | "
                      f"{share(part, 'better_than_demo_share')} / {share(part, 'tied_with_demo_share')} | {mean(part, 'spearman_end')} | "
                      f"{mean(part, 'top1_minus_mean_end')} | {mean(part, 'best_minus_mean_end')} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    go = sub.add_parser("run")
    go.add_argument("--records", nargs="+", required=True, metavar="NAME=FILE", help="each bundle's name and its lps client --record file")
    go.add_argument("--data", required=True, help="the robomimic dataset the client read")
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

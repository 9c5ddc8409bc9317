"""Ranking on true outcomes, the inner-loop metric of steering (issue 18).

`label`: runs the DP alone on held-out episodes (seeds apart from those used for choosing
configurations); at every `--every`-th replanning step, a DP-visited state, it renders the
frames the policy sees there, draws `--candidates` DP samples and simulates each one from a saved
copy of the simulator: its chunk's executed actions, then the DP carrying on to the end of the
episode (or for at most `--max-steps` steps). Each candidate's labels: success, and the shaped return (robosuite's dense task reward,
averaged over the `--return-steps` steps after the state). Writes one HDF5 file of states.

`rank`: sends every state's frames and candidates to a real lps server's Score through the
Python client and compares the scores with the labels. Per state with mixed outcomes: the AUC of
score against success (0.5 = chance) and the success of the top-ranked candidate minus the mean
(what choosing by score gains over picking at random); per state whose returns differ: Spearman
of score and shaped return. Means over states with 95% bootstrap intervals (over states). The
same figures for the shaped return itself used as the score are printed beside them: the best
a ranker that knew the near future could do. One JSON line; `--out` appends it.

`paired`: two bundles' per-state scores (`rank --scores-out`, pooled over label files) on the
same states, state by state: B - A in AUC and top-1 success on mixed states, and in Spearman and
top-1 chunk reward on states whose chunk-end rewards differ, with sign-flip permutation p-values.

`report`: the Markdown table of a results file (what BENCHMARKS.md quotes).

  python ranking.py label --task Lift --policy dp.pt --episodes 40 --seed 7000 --out labels.hdf5
  scripts/with-server.sh BUNDLE -- bash -c 'python ranking.py rank --addr ${LPS_CLIENT_ADDR#http://} --labels labels.hdf5 --bundle NAME --out results.jsonl'
  python ranking.py paired --a A-7400.json A-7500.json --b B-7400.json B-7500.json --out results.jsonl
  python ranking.py report results.jsonl
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import h5py
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
# Observation entries stored per candidate where its chunk ends (`chunk_end/KEY`, `[C, D]`).
CHUNK_END_KEYS = ("robot0_eef_pos", "robot0_gripper_qpos", "cube_pos", "Can_pos")
# The robot's proprioception stored with every state and history step, for bundles whose
# world model reads it (robomimic's low-dim keys; GetModelInfo.proprio names what a bundle takes).
PROPRIO_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


def proprio(obs: dict) -> dict[str, np.ndarray]:
    """The robot's own state in `obs`, float32 per low-dim key."""
    return {k: np.asarray(obs[k], np.float32) for k in PROPRIO_KEYS if k in obs}


def proprio_of(values: dict[str, np.ndarray], keys: list[str]) -> np.ndarray | None:
    """The bundle's proprioception vector: `values` of its `keys`, in its order (None: it reads none)."""
    return np.concatenate([values[k] for k in keys]) if keys else None


def emit(line: dict, out: str | None) -> None:
    """Prints one result line as JSON and appends it to `out` when given."""
    text = json.dumps(line)
    print(text)
    if out:
        with open(out, "a") as f:
            f.write(text + "\n")


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 with ties given their mean rank."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    sorted_x = x[order]
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and sorted_x[j + 1] == sorted_x[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0
        i = j + 1
    return ranks


def auc(scores: np.ndarray, success: np.ndarray) -> float:
    """P(score of a success > score of a failure), ties counting half (Mann-Whitney U / n1 n0)."""
    pos, neg = scores[success > 0], scores[success <= 0]
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = average_ranks(a), average_ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denom = np.sqrt((ra**2).sum() * (rb**2).sum())
    return float((ra * rb).sum() / denom) if denom > 0 else 0.0


def is_mixed(success: np.ndarray) -> bool:
    """Whether a state's candidates disagree on success (some succeed, some fail): only such
    states say anything about how success is ranked."""
    return bool(0 < success.sum() < len(success))


def top_gain(scores: np.ndarray, success: np.ndarray) -> float:
    """Success of the top-scored candidate (ties: their mean) minus the mean success, in points."""
    top = scores == scores.max()
    return float(100.0 * (success[top].mean() - success.mean()))


def bootstrap(values: list[float], rng: np.random.Generator, rounds: int = 2000) -> list[float]:
    if not values:
        return [None, None]
    v = np.asarray(values)
    means = v[rng.integers(0, len(v), size=(rounds, len(v)))].mean(1)
    return [round(float(np.percentile(means, 2.5)), 4), round(float(np.percentile(means, 97.5)), 4)]


def chunk_metrics(states: list[dict], key: str, seed: int = 0) -> dict:
    """Against the shaped reward where each candidate's chunk ends (labels that store it; no DP
    noise after the chunk): Spearman per state whose chunk rewards differ, and the chunk reward
    of the top-scored candidate minus the mean, in reward units (the headroom oracle's criterion)."""
    rng = np.random.default_rng(seed)
    varied = [s for s in states if s.get("chunk_shaped") is not None and np.ptp(s["chunk_shaped"]) > 0]
    rhos = [spearman(s[key], s["chunk_shaped"]) for s in varied]
    gains = [float(s["chunk_shaped"][s[key] == s[key].max()].mean() - s["chunk_shaped"].mean()) for s in varied]
    mean = lambda v: round(float(np.mean(v)), 4) if v else None  # noqa: E731
    return {"chunk_states": len(varied), "spearman_chunk": mean(rhos), "spearman_chunk_ci95": bootstrap(rhos, rng),
            "chunk_top1_minus_mean": mean(gains), "chunk_top1_minus_mean_ci95": bootstrap(gains, rng)}


FALLBACK_THRESHOLDS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5)


def fallback_metrics(states: list[dict], key: str, confidence: str, seed: int = 0, thresholds=FALLBACK_THRESHOLDS, name: str = "margin",
                     curve_key: str = "fallback_curve", with_gains: bool = True) -> dict:
    """Knowing when not to steer (issue 23), on the chunk-end reward: per state, steering's gain
    over the base policy (the chunk reward of the top-scored candidate minus that of candidate 0,
    the base policy's own first sample); the Spearman, across states, of the server's relative
    margin (`confidence`) with that gain (> 0: the signal knows when steering helps); and for
    each threshold t the mean gain of steering with fallback (candidate 0 when the margin is
    below t), beside the fallback rate. t = 0 is steering blindly. ``name`` and ``curve_key``
    name the signal's keys; ``with_gains`` adds the gain summary (once per ranking line)."""
    rng = np.random.default_rng(seed)
    usable = [s for s in states if s.get("chunk_shaped") is not None and confidence in s]
    if not usable:
        return {}
    gains = np.array([float(s["chunk_shaped"][s[key] == s[key].max()].mean() - s["chunk_shaped"][0]) for s in usable])
    margins = np.array([float(s[confidence]) for s in usable])
    curve = []
    for t in thresholds:
        kept = np.where(margins < t, 0.0, gains)
        curve.append({"threshold": t, "fallback_rate": round(float((margins < t).mean()), 4),
                      "gain_vs_base": round(float(kept.mean()), 5), "gain_vs_base_ci95": bootstrap(list(kept), rng)})
    hurt = gains < 0
    block = {f"{name}_spearman_with_gain": round(spearman(margins, gains), 4),
             f"{name}_when_steering_hurts": round(float(margins[hurt].mean()), 4) if hurt.any() else None,
             f"{name}_when_steering_helps": round(float(margins[gains > 0].mean()), 4) if (gains > 0).any() else None,
             curve_key: curve}
    if not with_gains:
        return block
    return {"fallback_states": len(usable), "steer_gain_vs_base": round(float(gains.mean()), 5),
            "steer_hurts_share": round(float(hurt.mean()), 4), **block}


SIMILARITY_THRESHOLDS = (-1.0, 0.5, 0.6, 0.65, 0.7, 0.75, 0.8)


def similarity_fallback(states: list[dict], key: str) -> dict:
    """The same for the data similarity (a bundle with a data bank): fall back to candidate 0
    when the chosen plan's similarity to the data is below t, at fixed thresholds (-1: never)."""
    if not any("data_similarity" in s for s in states):
        return {}
    return fallback_metrics(states, key, "data_similarity", thresholds=SIMILARITY_THRESHOLDS, name="similarity",
                            curve_key="similarity_fallback_curve", with_gains=False)


def metrics(states: list[dict], key: str, seed: int = 0) -> dict:
    """The three figures of `key`'s scores over `states` (each with success, shaped, and key)."""
    rng = np.random.default_rng(seed)
    mixed = [s for s in states if is_mixed(s["success"])]
    varied = [s for s in states if np.ptp(s["shaped"]) > 0]
    aucs = [auc(s[key], s["success"]) for s in mixed]
    gains = [top_gain(s[key], s["success"]) for s in mixed]
    rhos = [spearman(s[key], s["shaped"]) for s in varied]
    mean = lambda v: round(float(np.mean(v)), 4) if v else None  # noqa: E731
    return {
        "states": len(states), "mixed_states": len(mixed), "varied_states": len(varied),
        "auc": mean(aucs), "auc_ci95": bootstrap(aucs, rng),
        "top1_minus_mean_points": mean(gains), "top1_minus_mean_ci95": bootstrap(gains, rng),
        "top1_minus_mean_all_states_points": round(float(sum(gains) / len(states)), 3) if states else None,
        "spearman_shaped": mean(rhos), "spearman_shaped_ci95": bootstrap(rhos, rng),
    }


def label(args) -> None:
    import torch

    import branch
    import dp
    import sim

    torch.set_num_threads(1)
    horizon = args.horizon or (200 if args.task == "Lift" else 400)
    policy = dp.load(args.policy)
    env, _ = sim.make(args.task, args.robot, horizon=horizon, seed=args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    started, count = time.time(), 0
    with h5py.File(args.out, "w") as f:
        f.attrs.update({"task": args.task, "robot": args.robot, "policy": args.policy, "seed": args.seed, "execute": args.execute,
                        "horizon": horizon, "candidates": args.candidates, "return_steps": args.return_steps,
                        "max_steps": args.max_steps, "first_replan": args.first_replan, "every": args.every})
        root = f.create_group("states")
        for e in range(args.episodes):
            # The main rollout renders (the frames the policy saw, and the recent ones a
            # history request carries); branches run with the cameras off unless the DP needs them.
            sim.cameras(env, True)
            obs = env.reset()
            pose = sim.object_pose(env, args.task)
            replan, t, over = 0, 0, False
            taken = 0
            recent: list[tuple[dict, np.ndarray, dict]] = []
            while not over and t < horizon:
                if replan >= args.first_replan and (replan - args.first_replan) % args.every == 0 and taken < args.states_per_episode:
                    here = sim.save(env)
                    seen, felt = sim.images(obs), proprio(obs)
                    sim.cameras(env, policy.obs_mode == "image")
                    # The policy sees the state as restore gives it (kinematics recomputed by
                    # mj_forward), as every branch's start does.
                    obs = sim.restore(env, here)
                    images, lows = branch.policy_inputs(policy, [obs])
                    candidates = policy.sample_many(images, lows, args.candidates, generator=generator)[0]
                    futures = [branch.start(env, here, c[: args.execute]) for c in candidates]
                    # The shaped reward where each chunk ends: deterministic (no DP noise after it),
                    # and what the headroom oracle maximizes.
                    chunk_end = np.array([b.rewards[-1] if b.rewards else 0.0 for b in futures], dtype=np.float32)
                    # Where each chunk leaves the robot and the object (before any carrying on):
                    # what `resolution.py` asks the imagined states to tell apart.
                    ends = {k: np.stack([np.asarray(b.obs[k], np.float32) for b in futures]) for k in CHUNK_END_KEYS if k in futures[0].obs}
                    # --continuations R: each chunk's end carried on R times independently
                    # (the first run is the label; all R measure how much of it is the DP's noise).
                    runs = [futures] + [[dataclasses.replace(b, rewards=list(b.rewards)) for b in futures] for _ in range(args.continuations - 1)]
                    branch.carry_on(env, policy, [b for run in runs for b in run], args.execute, generator, max_steps=args.max_steps or None)
                    g = root.create_group(f"state_{count:05d}")
                    g.attrs.update({"episode": e, "t": t, "object_pose": json.dumps(pose)})
                    for k, v in seen.items():
                        g.create_dataset(f"images/{k}", data=v)
                    past = recent[-args.history :] if args.history > 0 else []
                    for k in seen:
                        g.create_dataset(f"history/images/{k}", data=np.stack([frames[k] for frames, _, _ in past]) if past else np.zeros((0,) + seen[k].shape, np.uint8))
                    g.create_dataset("history/actions", data=np.stack([a for _, a, _ in past]).astype(np.float32) if past else np.zeros((0, candidates.shape[-1]), np.float32))
                    for k, v in felt.items():
                        g.create_dataset(f"proprio/{k}", data=v)
                        g.create_dataset(f"history/proprio/{k}", data=np.stack([p[k] for _, _, p in past]) if past else np.zeros((0,) + v.shape, np.float32))
                    g.create_dataset("plans", data=candidates.astype(np.float32))
                    g.create_dataset("success", data=np.array([int(b.success) for b in futures], dtype=np.int8))
                    g.create_dataset("shaped", data=np.array([b.shaped_return(args.return_steps) for b in futures], dtype=np.float32))
                    g.create_dataset("chunk_shaped", data=chunk_end)
                    for k, v in ends.items():
                        g.create_dataset(f"chunk_end/{k}", data=v)
                    if args.continuations > 1:
                        g.create_dataset("success_runs", data=np.array([[int(b.success) for b in run] for run in runs], dtype=np.int8).T)
                    s = np.array([b.success for b in futures])
                    print(f"label {args.task} episode {e} t {t}: {s.sum()}/{len(s)} candidates succeed ({time.time() - started:.0f} s)", file=sys.stderr)
                    count += 1
                    taken += 1
                    sim.cameras(env, True)
                    obs = sim.restore(env, here)
                images, lows = branch.policy_inputs(policy, [obs])
                plan = policy.sample_many(images, lows, 1, generator=generator)[0, 0]
                for action in plan[: args.execute]:
                    frames, felt_then = sim.images(obs), proprio(obs)
                    success, over, rewards, obs = branch.run_actions(env, action[None])
                    recent = (recent + [(frames, np.asarray(action, np.float32), felt_then)])[-max(args.history, 1) :]
                    t += 1
                    if over:
                        break
                replan += 1
    print(json.dumps({"kind": "labels", "task": args.task, "file": args.out, "states": count, "episodes": args.episodes, "seed": args.seed,
                      "candidates": args.candidates, "wall_s": round(time.time() - started, 1)}))


def read_states(path: str) -> tuple[dict, list[dict]]:
    """A `label` file: its attributes, and every state with its frames, plans, labels and where
    it was taken (`episode`, step `t` and the episode's `object_pose`, where the file holds them)."""
    with h5py.File(path, "r") as f:
        meta = dict(f.attrs)
        states = []
        for name in sorted(f["states"]):
            g = f["states"][name]
            states.append({
                "name": name, "episode": int(g.attrs["episode"]) if "episode" in g.attrs else None,
                "t": int(g.attrs["t"]) if "t" in g.attrs else None,
                "object_pose": json.loads(g.attrs["object_pose"]) if "object_pose" in g.attrs else None,
                "images": {k: np.asarray(v) for k, v in g["images"].items()}, "plans": np.asarray(g["plans"]),
                "history_images": {k: np.asarray(v) for k, v in g["history/images"].items()} if "history" in g else {},
                "history_actions": np.asarray(g["history/actions"]) if "history" in g else np.zeros((0, 0), np.float32),
                "proprio": {k: np.asarray(v, np.float32) for k, v in g["proprio"].items()} if "proprio" in g else {},
                "history_proprio": {k: np.asarray(v, np.float32) for k, v in g["history/proprio"].items()} if "history/proprio" in g else {},
                "success": np.asarray(g["success"]).astype(np.float64), "shaped": np.asarray(g["shaped"]).astype(np.float64),
                "chunk_shaped": np.asarray(g["chunk_shaped"]).astype(np.float64) if "chunk_shaped" in g else None,
                "chunk_end": {k: np.asarray(v, np.float64) for k, v in g["chunk_end"].items()} if "chunk_end" in g else {},
                "success_runs": np.asarray(g["success_runs"]).astype(np.float64) if "success_runs" in g else None,
            })
    return meta, states


def rank(args) -> None:
    sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
    from lps_client import Client

    metas, states = [], []
    for path in args.labels:
        meta, more = read_states(path)
        metas.append(meta)
        for s in more:
            s["key"] = f"{pathlib.Path(path).name}:{s['name']}"
        states += more
    if not states:
        raise SystemExit(f"{args.labels} hold no states")
    if len({str(m["task"]) for m in metas}) != 1:
        raise SystemExit(f"{args.labels} mix tasks")
    meta = metas[0]
    started = time.time()
    with Client(args.addr, timeout=60.0) as client:
        info = client.model_info()
        cameras = list(info.cameras)
        # History steps sent with each state: the bundle's own context unless told otherwise.
        steps = max(info.context, 1) - 1 if args.history < 0 else args.history
        for s in states:
            missing = [c for c in cameras if c not in s["images"]]
            if missing:
                raise SystemExit(f"{args.labels}: state {s['name']} has no frames for the bundle's cameras {missing}")
            keys = [k for k, _ in info.proprio]
            lacking = [k for k in keys if k not in s["proprio"]]
            if lacking:
                raise SystemExit(f"{args.labels}: state {s['name']} stores no {lacking} (the bundle's proprio); relabel with this ranking.py")
            proprio = proprio_of(s["proprio"], keys)
            history = None
            if steps > 0:
                have = len(s["history_actions"])
                if have < steps:
                    raise SystemExit(f"{args.labels}: state {s['name']} stores {have} history steps, {steps} requested")
                history = [({c: s["history_images"][c][k] for c in cameras}, s["history_actions"][k])
                           + ((proprio_of({key: v[k] for key, v in s["history_proprio"].items()}, keys),) if keys else ())
                           for k in range(have - steps, have)]
            scored = client.score({c: s["images"][c] for c in cameras}, s["plans"], history=history, proprio=proprio, work_fraction=args.work_fraction)
            s["score"] = np.asarray(scored.scores, dtype=np.float64)
            if args.work_fraction > 0:
                # The budgeted choice is the best of the plans imagined to the end: rank it first.
                finished = scored.work.steps_imagined == len(s["plans"][0])
                s["score"] = np.where(finished, s["score"], s["score"] - 1e6)
                s["work_done"] = float(scored.work.fraction)
            s["relative_margin"] = float(scored.confidence.relative_margin)
            if scored.confidence.data_similarity is not None:
                s["data_similarity"] = float(scored.confidence.data_similarity)
            if len(s["score"]) != len(s["plans"]):
                raise SystemExit(f"the server returned {len(s['score'])} scores for {len(s['plans'])} plans")
    line = {"kind": "ranking", "task": str(meta["task"]), "robot": str(meta["robot"]), "bundle": args.bundle, "labels": args.labels,
            "label_seeds": [int(m["seed"]) for m in metas], "history_steps": steps, "work_fraction": args.work_fraction,
            **({"work_done": float(np.mean([s["work_done"] for s in states]))} if args.work_fraction > 0 else {}), "max_steps": int(meta.get("max_steps", 0)), "candidates": int(meta["candidates"]), **metrics(states, "score"),
            **chunk_metrics(states, "score"), **fallback_metrics(states, "score", "relative_margin"), **similarity_fallback(states, "score"),
            "reference_shaped_return": {k: v for k, v in metrics(states, "shaped").items() if k in ("auc", "top1_minus_mean_points")},
            "wall_s": round(time.time() - started, 1)}
    emit(line, args.out)
    if args.scores_out:
        # Per-state scores, so that two bundles ranked on the same states can be compared
        # state by state (`paired`).
        pathlib.Path(args.scores_out).write_text(json.dumps({"bundle": args.bundle, "labels": args.labels,
                                                             "scores": {s["key"]: s["score"].tolist() for s in states}}))


def sign_flip_p(diff: np.ndarray, rng: np.random.Generator, rounds: int = 20000) -> tuple[float, float]:
    """Sign-flip permutation p-values of paired differences' mean (the pairing unit is a state):
    two-sided, and one-sided that the mean is greater than zero."""
    flips = rng.choice([-1.0, 1.0], size=(rounds, len(diff)))
    means = (flips * diff).mean(1)
    two = float(((np.abs(means) >= abs(diff.mean()) - 1e-12).sum() + 1) / (rounds + 1))
    greater = float(((means >= diff.mean() - 1e-12).sum() + 1) / (rounds + 1))
    return two, greater


def pooled_scores(paths: list[str]) -> dict:
    """One bundle's `rank --scores-out` files (one per label file, say), pooled: their label
    files and per-state scores. The files must all be the same bundle's."""
    files = [json.loads(pathlib.Path(p).read_text()) for p in paths]
    if len({f["bundle"] for f in files}) != 1:
        raise SystemExit(f"{paths} hold the scores of different bundles: {sorted({f['bundle'] for f in files})}")
    return {"bundle": files[0]["bundle"], "labels": [label for f in files for label in f["labels"]],
            "scores": {key: v for f in files for key, v in f["scores"].items()}}


def paired(args) -> None:
    """Two bundles' per-state scores (`rank --scores-out`) on the same label files, compared state
    by state (B - A): on states whose chunk rewards differ, the Spearman with the chunk-end reward
    and the chunk reward of the top-scored candidate; on states with mixed outcomes, the AUC of
    score against success and the top-scored candidate's success (in points; the mean success is
    the same for both, so this is the difference in top-1 minus mean). Each with its mean, 95%
    bootstrap interval over states, and sign-flip permutation p-values, two-sided and one-sided
    (B better)."""
    a, b = (pooled_scores(paths) for paths in (args.a, args.b))
    if sorted(a["labels"]) != sorted(b["labels"]):
        raise SystemExit(f"{args.a} and {args.b} were ranked on different label files")
    states = []
    for path in a["labels"]:
        for s in read_states(path)[1]:
            key = f"{pathlib.Path(path).name}:{s['name']}"
            if key not in a["scores"] or key not in b["scores"]:
                raise SystemExit(f"state {key} is missing from one of the score files")
            s["a"], s["b"] = np.asarray(a["scores"][key]), np.asarray(b["scores"][key])
            states.append(s)
    varied = [s for s in states if s["chunk_shaped"] is not None and np.ptp(s["chunk_shaped"]) > 0]
    mixed = [s for s in states if is_mixed(s["success"])]
    if not varied and not mixed:
        raise SystemExit("no state with chunk-end rewards that differ, and none with mixed outcomes")
    rng = np.random.default_rng(0)
    top = lambda s, k: float(s["chunk_shaped"][s[k] == s[k].max()].mean() - s["chunk_shaped"].mean())  # noqa: E731
    line = {"kind": "paired", "a": a["bundle"], "b": b["bundle"], "labels": a["labels"], "states": len(varied), "mixed_states": len(mixed)}
    for name, diff in (("spearman_chunk", [spearman(s["b"], s["chunk_shaped"]) - spearman(s["a"], s["chunk_shaped"]) for s in varied]),
                       ("chunk_top1_minus_mean", [top(s, "b") - top(s, "a") for s in varied]),
                       ("auc", [auc(s["b"], s["success"]) - auc(s["a"], s["success"]) for s in mixed]),
                       ("top1_points", [top_gain(s["b"], s["success"]) - top_gain(s["a"], s["success"]) for s in mixed])):
        if not diff:
            continue
        d = np.asarray(diff)
        two, greater = sign_flip_p(d, rng)
        line[f"{name}_b_minus_a"] = round(float(d.mean()), 4)
        line[f"{name}_b_minus_a_ci95"] = bootstrap(list(d), rng)
        line[f"{name}_p_two_sided"] = round(two, 4)
        line[f"{name}_p_b_greater"] = round(greater, 4)
    emit(line, args.out)


def headroom_pairs(headroom: list[dict]) -> dict:
    """Headroom runs pooled per (task, policy, lookahead, B), paired on the same initial states
    (runs of one configuration over different episodes add up; a greedy and a lookahead oracle
    never mix): success rates in points, the oracle's wins and losses against the DP and the
    exact one-sided McNemar p that the oracle is no better."""
    from closed_loop import one_sided_mcnemar

    pooled: dict = {}
    for r in headroom:
        for b, v in r["oracle"].items():
            key = (r["task"], r["policy"], r.get("lookahead", 0), b)
            dp_o, or_o = pooled.get(key, ([], []))
            pooled[key] = (dp_o + r["dp_outcomes"], or_o + v["outcomes"])
    out = {}
    for key, (dp_o, or_o) in pooled.items():
        won = sum(1 for d, o in zip(dp_o, or_o) if o and not d)
        lost = sum(1 for d, o in zip(dp_o, or_o) if d and not o)
        out[key] = {"pairs": len(dp_o), "dp": 100 * sum(dp_o) / len(dp_o), "oracle": 100 * sum(or_o) / len(or_o), "won": won, "lost": lost,
                    "p": one_sided_mcnemar(won, lost)}
    return out


def interval(value: float | None, ci: list) -> str:
    """A figure with its 95% interval, three decimals ("-" when there is none)."""
    return "-" if value is None else f"{value:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def points_interval(value: float | None, ci: list) -> str:
    """A signed difference in points with its 95% interval ("-" when there is none)."""
    return "-" if value is None else f"{value:+.1f} [{ci[0]:+.1f}, {ci[1]:+.1f}]"


def report(args) -> None:
    rows = [json.loads(l) for l in open(args.results) if l.strip()]
    ranking = [r for r in rows if r.get("kind") == "ranking"]
    headroom = [r for r in rows if r.get("kind") == "headroom"]
    if headroom:
        print("| task | policy | episodes (seed) | DP success | oracle success by B | lookahead |\n|---|---|---|---|---|---|")
        for r in headroom:
            oracle = ", ".join(f"B={b}: {100 * v['success']:.0f}%" for b, v in r["oracle"].items())
            first = r.get("first_episode", 0)
            episodes = f"{r['episodes']} ({r['seed']}{f', from episode {first}' if first else ''})"
            print(f"| {r['task']} | {r['policy']} | {episodes} | {100 * r['dp_success']:.0f}% | {oracle} | {r['lookahead']} |")
        print()
        print("| task | policy | lookahead | B | pairs | DP | oracle | oracle won / lost | one-sided McNemar p |\n|---|---|---|---|---|---|---|---|---|")
        for (task, policy, lookahead, b), v in headroom_pairs(headroom).items():
            print(f"| {task} | {policy} | {lookahead} | {b} | {v['pairs']} | {v['dp']:.0f}% | {v['oracle']:.0f}% | {v['won']} / {v['lost']} | {v['p']:.3f} |")
        print()
    noise_rows = [r for r in rows if r.get("kind") == "label_noise"]
    if noise_rows:
        # How much of a single-continuation success label is the candidate (ICC) and the best AUC
        # any ranker of candidates reaches against it (success rate over the other runs).
        print("| labels | states (mixed) | candidates x continuations | success | ICC of outcomes within a candidate | ceiling AUC against one run |\n|---|---|---|---|---|---|")
        for r in noise_rows:
            files = ", ".join(pathlib.Path(p).name for p in r["labels"])
            print(f"| {files} | {r['states']} ({r['mixed_states']}) | {r['candidates']} x {r['continuations']} | {100 * r['success_rate']:.0f}% | "
                  f"{interval(r['icc'], r['icc_ci95'])} | {interval(r['ceiling_auc'], r['ceiling_auc_ci95'])} |")
        print()
    gates = [r for r in rows if r.get("kind") == "gates"]
    if gates:
        print("| task | bundle | windows | open-loop MSE (copy-last-frame) | shuffled / true actions | probe R^2 eef, object | shift penalty at amplitude 0.1 / 0.5 / 1.0 |")
        print("|---|---|---|---|---|---|---|")
        for r in gates:
            g = r["gates"]
            pen = dict((round(a, 2), p) for a, p in g["shift_penalty"])
            r2 = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
            print(f"| {r['task']} | {r['bundle']} | {g['windows']} | {g['model_mse']:.5f} ({g['copy_last_mse']:.5f}) | {g['shuffle_ratio']:.3f} | "
                  f"{r2(g['probe_eef_r2'])}, {r2(g['probe_object_r2'])} | {pen.get(0.1, 0):.4f} / {pen.get(0.5, 0):.4f} / {pen.get(1.0, 0):.4f} |")
        print()
    chunked = [r for r in ranking if r.get("spearman_chunk") is not None]
    if chunked:
        # Against the deterministic chunk-end shaped reward (the headroom oracle's criterion).
        print("| task | bundle | label seed | states (chunk rewards differ) | Spearman with chunk-end shaped reward | chunk reward of top-1 minus mean |")
        print("|---|---|---|---|---|---|")
        for r in chunked:
            name = r["bundle"] + (f" (+{r['history_steps']} history steps)" if r.get("history_steps") else "")
            print(f"| {r['task']} | {name} | {', '.join(str(x) for x in r['label_seeds'])} | {r['chunk_states']} | "
                  f"{interval(r['spearman_chunk'], r['spearman_chunk_ci95'])} | {interval(r['chunk_top1_minus_mean'], r['chunk_top1_minus_mean_ci95'])} |")
        print()
    resolved = [r for r in rows if r.get("kind") == "resolution"]
    if resolved:
        # resolution.py: probes of the imagined chunk-end state (fit on the tuning seed,
        # evaluated on the reported one); `within` = differences between one state's candidates.
        def probed(r: dict) -> str:
            """The bundle, how its imagination read the stochastic state, and the eval labels."""
            files = ", ".join(pathlib.Path(p).stem for p in r["eval"])
            return f"{r['bundle']} | {r.get('stoch', 'mode')} | {files}"

        print("| bundle | stochastic state | evaluated on | target | R^2 pooled | R^2 within a state (imagined) | R^2 within a state (executed actions only) | spread within a state / probe error (RMS) |")
        print("|---|---|---|---|---|---|---|---|")
        for r in resolved:
            for target, t in r["targets"].items():
                w = t["within"]
                print(f"| {probed(r)} | {target} | {t['pooled']['r2']:.3f} | {w['r2']:.3f} | {t['within_from_actions']['r2']:.3f} | "
                      f"{w['truth_within_rms']:.4f} / {w['error_within_rms']:.4f} |")
        print()
        print("| bundle | stochastic state | evaluated on | eval states | ranker | Spearman with chunk-end shaped reward | chunk reward of top-1 minus mean |\n|---|---|---|---|---|---|---|")
        for r in resolved:
            for ranker, m in (("the bundle's plan score", r["ranking"]["bundle_score"]), ("linear probe of the imagined state (fit on the other seed)", r["ranking"]["reward_probe"])):
                print(f"| {probed(r)} | {m['chunk_states']} | {ranker} | {interval(m['spearman_chunk'], m['spearman_chunk_ci95'])} | "
                      f"{interval(m['chunk_top1_minus_mean'], m['chunk_top1_minus_mean_ci95'])} |")
        print()
    for r in (r for r in rows if r.get("kind") == "choice"):
        means = ", ".join(f"{b} {v:.3f}" for b, v in r["mean_auc"].items())
        print(f"Chosen by {r['by']} ({', '.join(map(str, r['seeds']))}): **{r['chosen']}** (of {means}).\n")
    pairs = [r for r in rows if r.get("kind") == "paired"]
    if pairs:
        print("| B against A | labels | states (chunk rewards differ) | Spearman B - A (p) | top-1 chunk reward B - A (p) "
              "| mixed states | AUC B - A (p, B better) | top-1 success B - A, points (p, B better) |\n|---|---|---|---|---|---|---|---|")
        for r in pairs:
            files = ", ".join(pathlib.Path(p).name for p in r["labels"])
            cell = lambda name, fmt: ("-" if f"{name}_b_minus_a" not in r else  # noqa: E731
                                      f"{fmt(r[f'{name}_b_minus_a'], r[f'{name}_b_minus_a_ci95'])} ({r[f'{name}_p_' + side[name]]:.3f})")
            side = {"spearman_chunk": "two_sided", "chunk_top1_minus_mean": "two_sided", "auc": "b_greater", "top1_points": "b_greater"}
            print(f"| {r['b']} against {r['a']} | {files} | {r['states']} | {cell('spearman_chunk', interval)} | "
                  f"{cell('chunk_top1_minus_mean', interval)} | {r.get('mixed_states', '-')} | {cell('auc', interval)} | {cell('top1_points', points_interval)} |")
        print()
    if ranking:
        print("| task | bundle | label seed | states (mixed) | AUC score vs success | top-1 minus mean, points | Spearman with shaped return | shaped return as score: AUC, top-1 gain |")
        print("|---|---|---|---|---|---|---|---|")
        for r in ranking:
            ref = r["reference_shaped_return"]
            reference = "-" if ref["auc"] is None else "{:.3f}, {:+.1f}".format(ref["auc"], ref["top1_minus_mean_points"])
            name = r["bundle"] + (f" (+{r['history_steps']} history steps)" if r.get("history_steps") else "")
            print(f"| {r['task']} | {name} | {', '.join(str(x) for x in r['label_seeds'])} | {r['states']} ({r['mixed_states']}) | {interval(r['auc'], r['auc_ci95'])} | "
                  f"{points_interval(r['top1_minus_mean_points'], r['top1_minus_mean_ci95'])} | {interval(r['spearman_shaped'], r['spearman_shaped_ci95'])} | {reference} |")


def noise_figures(runs: list[np.ndarray], seed: int = 0) -> dict:
    """Label noise of states whose candidates were each carried on R times (`runs`: per state
    `[C, R]` outcomes): the best AUC any ranker of candidates reaches against one run (each run
    scored by the candidate's success rate over the other R - 1 runs; states mixed in that run)
    and the intraclass correlation ICC(1) of outcomes within a candidate (states with mixed
    outcomes): 1 = the candidate decides the outcome, 0 = the DP's noise after it does."""
    rng = np.random.default_rng(seed)
    c, r = runs[0].shape
    ceiling, iccs = [], []
    for x in runs:
        for held in range(r):
            if 0 < x[:, held].sum() < c:
                ceiling.append(auc(np.delete(x, held, axis=1).mean(1), x[:, held]))
        if 0 < x.sum() < x.size:
            msb = r * np.var(x.mean(1), ddof=1)
            msw = np.mean(np.var(x, axis=1, ddof=1))
            iccs.append(float((msb - msw) / (msb + (r - 1) * msw)))
    mean = lambda v: round(float(np.mean(v)), 4) if v else None  # noqa: E731
    return {"states": len(runs), "candidates": c, "continuations": r, "mixed_states": len(iccs),
            "ceiling_auc": mean(ceiling), "ceiling_auc_ci95": bootstrap(ceiling, rng),
            "icc": mean(iccs), "icc_ci95": bootstrap(iccs, rng), "success_rate": round(float(np.mean([x.mean() for x in runs])), 4)}


def noise(args) -> None:
    """`noise_figures` of label files written with `--continuations R`; one JSON line."""
    runs = []
    for path in args.labels:
        with h5py.File(path, "r") as f:
            for g in f["states"].values():
                if "success_runs" not in g:
                    raise SystemExit(f"{path}: no success_runs (label it with --continuations R > 1)")
                runs.append(np.asarray(g["success_runs"]).astype(np.float64))
    if not runs:
        raise SystemExit("no labelled states in " + ", ".join(args.labels))
    line = {"kind": "label_noise", "labels": args.labels, **noise_figures(runs)}
    emit(line, args.out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    lab = sub.add_parser("label", help="simulate every candidate of DP-visited states")
    lab.add_argument("--task", default="Lift")
    lab.add_argument("--robot", default="Panda")
    lab.add_argument("--policy", required=True)
    lab.add_argument("--episodes", type=int, default=40)
    lab.add_argument("--seed", type=int, default=7000, help="environment seed of the held-out episodes")
    lab.add_argument("--candidates", type=int, default=32)
    lab.add_argument("--every", type=int, default=2, help="take a state every N replanning steps")
    lab.add_argument("--first-replan", type=int, default=0, help="the first replanning step a state is taken at")
    lab.add_argument("--states-per-episode", type=int, default=6)
    lab.add_argument("--max-steps", type=int, default=0, help="cap on the steps the DP carries a branch on after its chunk (0: to the end of the episode); success is then success within the cap")
    lab.add_argument("--execute", type=int, default=8)
    lab.add_argument("--horizon", type=int, default=0, help="episode length (0: 200 for Lift, 400 for PickPlaceCan)")
    lab.add_argument("--return-steps", type=int, default=64)
    lab.add_argument("--continuations", type=int, default=1, help="independent DP continuations per candidate (success_runs [C, R]; see `noise`)")
    lab.add_argument("--history", type=int, default=7, help="recent steps (frames and executed actions) stored before each state, for requests that filter over them")
    lab.add_argument("--out", required=True)
    rk = sub.add_parser("rank", help="score the labelled candidates through a real lps server")
    rk.add_argument("--addr", required=True)
    rk.add_argument("--labels", required=True, nargs="+", help="label files (their states are pooled)")
    rk.add_argument("--bundle", required=True, help="the bundle's name in the results")
    rk.add_argument("--history", type=int, default=-1, help="history steps sent with each state (-1: the bundle's context - 1)")
    rk.add_argument("--out")
    rk.add_argument("--scores-out", help="write every state's scores here (JSON), for `paired`")
    rk.add_argument("--work-fraction", type=float, default=0.0, help="score within this fraction of the exact work (0: exact); dropped plans rank below the finished ones")
    nz = sub.add_parser("noise", help="label noise: the ranking ceiling of files labelled with --continuations R")
    nz.add_argument("--labels", required=True, nargs="+")
    nz.add_argument("--out")
    pr = sub.add_parser("paired", help="two bundles' per-state scores on the same labels, compared state by state")
    pr.add_argument("--a", required=True, nargs="+", help="the baseline's `rank --scores-out` files (pooled)")
    pr.add_argument("--b", required=True, nargs="+", help="the other bundle's, on the same label files")
    pr.add_argument("--out")
    rp = sub.add_parser("report", help="Markdown tables of a results file")
    rp.add_argument("results")
    args = parser.parse_args()
    {"label": label, "rank": rank, "noise": noise, "paired": paired, "report": report}[args.command](args)


if __name__ == "__main__":
    main()

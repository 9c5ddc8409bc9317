"""Label files of the ranking metric (issue 18): `ranking.py label` writes them, everything that
ranks or counts states reads them through `read_states`.

One HDF5 file per environment seed. Its attributes: task, robot, policy, seed, execute, horizon,
candidates, return_steps, max_steps, first_replan, every, skipped_episodes (and placements,
placement_count, within where `--placements` chose the episodes). `states/state_NNNNN` per DP-visited
state: attributes `episode`, `t`, `object_pose` (the episode's initial object pose, JSON);
`images/CAMERA` (the frames the policy saw), `plans` `[C, H, A]`, `success` `[C]`, `shaped` `[C]`
(the shaped return over `return_steps`), `chunk_shaped` `[C]` and `chunk_end/KEY` `[C, D]`
(where each chunk ends), `proprio/KEY`, `history/{images,actions,proprio}` (the recent steps
before the state) and, with `--continuations R`, `success_runs` `[C, R]`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import h5py
import numpy as np

from placements import nearest_distance, training_placements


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
    near = training_placements(args.placements, args.placement_count) if args.placements else None
    started, count, labeled, skipped = time.time(), 0, 0, 0
    with h5py.File(args.out, "w") as f:
        f.attrs.update({"task": args.task, "robot": args.robot, "policy": args.policy, "seed": args.seed, "execute": args.execute,
                        "horizon": horizon, "candidates": args.candidates, "return_steps": args.return_steps,
                        "max_steps": args.max_steps, "first_replan": args.first_replan, "every": args.every})
        if near is not None:
            f.attrs.update({"placements": args.placements, "placement_count": args.placement_count, "within": args.within})
        root = f.create_group("states")
        e = -1
        while labeled < args.episodes:
            e += 1
            # The main rollout renders (the frames the policy saw, and the recent ones a
            # history request carries); branches run with the cameras off unless the DP needs them.
            sim.cameras(env, True)
            obs = env.reset()
            pose = sim.object_pose(env, args.task)
            if near is not None and nearest_distance(near, pose) > args.within:
                # --placements: an object too far from every training placement, where this DP
                # fails whatever the chunk (no candidate to rank); the next reset instead.
                skipped += 1
                if skipped > 20 * args.episodes:
                    sys.exit(f"{skipped} episodes of seed {args.seed} started beyond {args.within} m of {args.placements}'s first {args.placement_count} placements; is --within too small?")
                continue
            labeled += 1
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
        f.attrs["skipped_episodes"] = skipped
    print(json.dumps({"kind": "labels", "task": args.task, "file": args.out, "states": count, "episodes": args.episodes, "seed": args.seed,
                      "skipped_episodes": skipped, "candidates": args.candidates, "wall_s": round(time.time() - started, 1)}))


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

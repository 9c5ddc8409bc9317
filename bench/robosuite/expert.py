"""Scripted experts with human-like variability, recorded in robomimic's HDF5 layout.

Lift: above the cube, descend, close, lift. PickPlaceCan: above the can, descend, close, lift,
carry over its bin, lower, open. Each episode draws its own waypoint offsets, speed (a gain on
the position error), pauses at phase changes and action noise; `--play` episodes instead move
between random workspace points with random gripper commands (non-expert pretraining video).
Actions are OSC_POSE deltas in [-1, 1] (0.05 m per unit) + gripper (-1 open, 1 close).

  python expert.py --task Lift --robot Panda --episodes 50 --seed 0 --out panda_lift.hdf5
"""

from __future__ import annotations

import argparse
import sys
import time

import h5py
import numpy as np

import sim

OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
# robosuite's "object-state" observable (Lift: cube position, quaternion, gripper-to-cube; 10),
# stored under robomimic's name for it.
OBJECT_KEY, OBJECT_OBSERVABLE = "object", "object-state"


class Waypoints:
    """A phase machine over (target position function, gripper, done test) steps."""

    def __init__(self, rng: np.random.Generator, task: str, obs: dict, play: bool, bin_xy=None) -> None:
        self.rng, self.task, self.play = rng, task, play
        self.bin_xy = None if bin_xy is None else np.asarray(bin_xy)[:2] + rng.normal(0.0, 0.01, size=2)
        self.gain = rng.uniform(0.6, 1.3)
        self.noise = rng.uniform(0.0, 0.08)
        self.offset = rng.normal(0.0, 0.004, size=3)
        self.phase, self.t_phase, self.pause = 0, 0, 0
        self.object_key = sim.object_key(task)
        self.start_z = float(obs[self.object_key][2])
        self.play_target = None

    def plan(self, obs: dict):
        """(target xyz, gripper, phase finished?)"""
        obj = np.asarray(obs[self.object_key]) + self.offset
        eef = np.asarray(obs["robot0_eef_pos"])
        hover = 0.08 + self.rng.uniform(-0.005, 0.005)
        close_steps = 12
        if self.task == "Lift":
            phases = [
                (obj + [0, 0, hover], -1.0, lambda: np.linalg.norm(eef - (obj + [0, 0, hover])) < 0.012),
                (obj + [0, 0, -0.005], -1.0, lambda: np.linalg.norm(eef - (obj + [0, 0, -0.005])) < 0.008),
                (eef, 1.0, lambda: self.t_phase >= close_steps),
                (np.array([eef[0], eef[1], self.start_z + 0.25]), 1.0, lambda: False),
            ]
        else:
            bin_xy = self.bin_xy
            carry_z = self.start_z + 0.2
            phases = [
                (obj + [0, 0, hover], -1.0, lambda: np.linalg.norm(eef - (obj + [0, 0, hover])) < 0.012),
                (obj + [0, 0, 0.01], -1.0, lambda: np.linalg.norm(eef - (obj + [0, 0, 0.01])) < 0.012 or self.t_phase >= 40),
                (eef, 1.0, lambda: self.t_phase >= close_steps),
                (np.array([eef[0], eef[1], carry_z]), 1.0, lambda: eef[2] > carry_z - 0.02),
                (np.array([bin_xy[0], bin_xy[1], carry_z]), 1.0, lambda: np.linalg.norm(eef[:2] - bin_xy) < 0.02),
                (np.array([bin_xy[0], bin_xy[1], self.start_z + 0.08]), 1.0, lambda: eef[2] < self.start_z + 0.1),
                (eef, -1.0, lambda: False),
            ]
        target, grip, finished = phases[min(self.phase, len(phases) - 1)]
        return target, grip, finished() and self.phase < len(phases) - 1

    def act(self, obs: dict) -> np.ndarray:
        eef = np.asarray(obs["robot0_eef_pos"])
        if self.play:
            if self.play_target is None or np.linalg.norm(eef - self.play_target) < 0.02 or self.rng.random() < 0.02:
                self.play_target = eef + self.rng.uniform([-0.15, -0.15, -0.1], [0.15, 0.15, 0.15])
                self.play_grip = self.rng.choice([-1.0, 1.0])
            target, grip = self.play_target, self.play_grip
        else:
            target, grip, finished = self.plan(obs)
            self.t_phase += 1
            if finished:
                self.phase, self.t_phase = self.phase + 1, 0
                if self.rng.random() < 0.3:
                    self.pause = int(self.rng.integers(1, 6))
        action = np.zeros(7)
        if self.pause > 0:
            self.pause -= 1
        else:
            action[:3] = np.clip(self.gain * (target - eef) / 0.05, -1.0, 1.0)
        action[:3] += self.rng.normal(0.0, self.noise, size=3)
        action[:3] = np.clip(action[:3], -1.0, 1.0)
        action[6] = grip
        return action


def record(task: str, robot: str, episodes: int, seed: int, out: str, play: bool, horizon: int, extra_steps: int, keep_failures: bool, actor=None, label: str = "",
           reward: str = "success") -> None:
    """Records `episodes` episodes; `actor(obs) -> act` builds the acting policy of each episode
    (default: the scripted expert, or play with `play`). `reward`: the stored per-step reward,
    task success (0/1, the paper's) or robosuite's dense shaped reward (`sim.shaped_reward`)."""
    env, env_args = sim.make(task, robot, horizon=horizon, seed=seed)
    rng = np.random.default_rng(seed)
    started = time.time()
    kept, tried, total, steps_run = 0, 0, 0, 0
    with h5py.File(out, "w") as f:
        data = f.create_group("data")
        while kept < episodes and tried < 3 * episodes + 5:
            tried += 1
            obs = env.reset()
            # Where the object started: what a base policy trained on these demos has seen.
            object_pose = sim.object_pose(env, task)
            if actor is None:
                bin_xy = env.target_bin_placements[env.object_to_id["can"]] if task == "PickPlaceCan" else None
                expert = Waypoints(rng, task, obs, play, bin_xy)
            else:
                expert = actor(obs)
            frames = {k: [] for k in sim.IMAGE_KEYS + OBS_KEYS + (OBJECT_KEY,)}
            actions, rewards = [], []
            success_at = None
            for t in range(horizon):
                for k in frames:
                    frames[k].append(np.asarray(obs[OBJECT_OBSERVABLE if k == OBJECT_KEY else k]))
                action = expert.act(obs)
                obs, reward, done, _ = env.step(action)
                steps_run += 1
                actions.append(action)
                success = bool(env._check_success())
                rewards.append(float(success) if reward == "success" else sim.shaped_reward(env))
                if success and success_at is None:
                    success_at = t
                if (success_at is not None and t >= success_at + extra_steps) or done:
                    break
            if not play and success_at is None and not keep_failures:
                continue
            demo = data.create_group(f"demo_{kept}")
            obs_group = demo.create_group("obs")
            for k, v in frames.items():
                obs_group.create_dataset(k, data=np.stack(v), compression="gzip" if k in sim.IMAGE_KEYS else None)
            demo.create_dataset("actions", data=np.stack(actions))
            demo.create_dataset("rewards", data=np.asarray(rewards))
            demo.attrs["reward"] = reward
            demo.attrs["object_pose"] = object_pose
            dones = np.zeros(len(actions), dtype=np.int64)
            dones[-1] = 1
            demo.create_dataset("dones", data=dones)
            demo.attrs["num_samples"] = len(actions)
            total += len(actions)
            kept += 1
        data.attrs["total"] = total
        data.attrs["env_args"] = env_args
    rate = steps_run / max(time.time() - started, 1e-9)
    print(f"{out}: {task} {robot} {label or ('play' if play else 'expert')}: kept {kept} of {tried} episodes ({kept / max(tried, 1):.0%}), {total} steps, {rate:.1f} sim steps/s", file=sys.stderr)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sim.TASKS, default="Lift")
    parser.add_argument("--robot", choices=sim.ROBOTS, default="Panda")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--play", action="store_true", help="non-expert play episodes (random waypoints)")
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--extra-steps", type=int, default=10, help="steps recorded after success")
    parser.add_argument("--keep-failures", action="store_true")
    parser.add_argument("--reward", choices=("success", "shaped"), default="success", help="stored reward: task success or robosuite's dense shaped reward")
    args = parser.parse_args()
    record(args.task, args.robot, args.episodes, args.seed, args.out, args.play, args.horizon, args.extra_steps, args.keep_failures, reward=args.reward)


if __name__ == "__main__":
    main()

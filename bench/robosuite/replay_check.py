"""Does a branch replay exactly? Every oracle and label in this benchmark branches the simulator
(`sim.save` / `sim.restore`) and trusts that the same actions from the same saved state give the
same future whatever ran before the restore. This checks it on the real simulator: a restore
returns the observation the episode returned at the save; and from a saved mid-episode state,
one action sequence is run, then unrelated branches of other lengths, then the first sequence
again; the observations the two runs read must agree to the last bit.

It failed before `sim.restore` put back the observables' sampling clocks (2026-12-18): the
replayed observations differed by up to millimetres, so a policy acting on them drifted apart.

  python replay_check.py --task PickPlaceCan --steps 48
Exits 1 (and names the key and the step) when a replay differs.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import sim

KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


def run(env, saved: dict, actions: np.ndarray, keys: tuple[str, ...]) -> np.ndarray:
    """The observations read after each of `actions`, run from `saved`: `[steps, sum of key sizes]`."""
    sim.restore(env, saved)
    rows = []
    for action in actions:
        obs, _, done, _ = env.step(action)
        rows.append(np.concatenate([np.ravel(obs[k]) for k in keys]))
        if done:
            break
    return np.array(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sim.TASKS, default="PickPlaceCan")
    parser.add_argument("--robot", choices=sim.ROBOTS, default="Panda")
    parser.add_argument("--steps", type=int, default=48, help="length of the replayed sequence")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    env, _ = sim.make(args.task, args.robot, horizon=1000, seed=args.seed)
    sim.cameras(env, False)
    env.reset()
    size = env.action_dim
    # Into a running episode first: the gripper moving, the clocks away from their reset phase.
    for action in rng.uniform(-0.5, 0.5, (23, size)):
        seen, _, _, _ = env.step(action)
    saved = sim.save(env)
    keys = KEYS + (sim.object_key(args.task),)
    # A restore returns the observation the episode returned at that moment.
    sim.restore(env, sim.save(env))
    env.step(rng.uniform(-1, 1, size))
    back = sim.restore(env, saved)
    for k in keys:
        if not np.array_equal(back[k], seen[k]):
            print(f"replay_check {args.task}: the restored observation's {k} differs from the one read at the save by "
                  f"{np.abs(back[k] - seen[k]).max():.3g}", file=sys.stderr)
            sys.exit(1)
    replayed = rng.uniform(-0.5, 0.5, (args.steps, size))
    first = run(env, saved, replayed, keys)
    # Unrelated branches of odd lengths from the same state.
    run(env, saved, rng.uniform(-1, 1, (37, size)), keys)
    run(env, saved, rng.uniform(-1, 1, (101, size)), keys)
    again = run(env, saved, replayed, keys)
    if first.shape != again.shape:
        print(f"replay_check {args.task}: the replay ran {len(again)} steps, the first run {len(first)}", file=sys.stderr)
        sys.exit(1)
    diff = np.abs(first - again)
    if diff.max() > 0:
        step, column = np.unravel_index(int(diff.argmax()), diff.shape)
        sizes = np.cumsum([np.size(env._observables[k].obs) for k in keys])
        key = keys[int(np.searchsorted(sizes, column, side="right"))]
        print(f"replay_check {args.task}: a replay from the same saved state read different observations: "
              f"{key} differs by {diff.max():.3g} at step {step} of {len(first)}", file=sys.stderr)
        sys.exit(1)
    print(f"replay_check {args.task}: {len(first)} steps replayed exactly after unrelated branches ({', '.join(keys)})")


if __name__ == "__main__":
    main()

"""robosuite environments for the benchmark: Lift / PickPlaceCan on Panda, IIWA, UR5e and
Kinova3 with the BASIC composite controller (OSC_POSE deltas + gripper, 7-dim actions) and two
84x84 cameras, set up for fast CPU rendering (no anti-aliasing, no reflections, soft resets)."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

CAMERAS = ("agentview", "robot0_eye_in_hand")
IMAGE_KEYS = tuple(f"{c}_image" for c in CAMERAS)
ROBOTS = ("Panda", "IIWA", "UR5e", "Kinova3")
TASKS = ("Lift", "PickPlaceCan")
SIZE = 84


def env_kwargs(task: str, robot: str, horizon: int) -> dict:
    from robosuite.controllers import load_composite_controller_config

    kwargs = dict(
        robots=[robot],
        controller_configs=load_composite_controller_config(controller="BASIC", robot=robot),
        has_renderer=False,
        has_offscreen_renderer=True,
        use_camera_obs=True,
        use_object_obs=True,
        camera_names=list(CAMERAS),
        camera_heights=SIZE,
        camera_widths=SIZE,
        control_freq=20,
        horizon=horizon,
        reward_shaping=False,
        ignore_done=False,
        hard_reset=False,
    )
    return kwargs


def make(task: str, robot: str, horizon: int = 200, seed: int = 0):
    """A robosuite env; `env_args` (robomimic's JSON) describes it."""
    import logging

    import robosuite as suite
    from robosuite.utils.log_utils import ROBOSUITE_DEFAULT_LOGGER

    ROBOSUITE_DEFAULT_LOGGER.setLevel(logging.ERROR)
    name = task  # robosuite registers PickPlaceCan (single can) as its own environment
    kwargs = env_kwargs(task, robot, horizon)
    env = suite.make(name, seed=seed, **kwargs)
    model = env.sim.model._model
    model.vis.quality.offsamples = 0
    model.mat_reflectance[:] = 0.0
    env_args = {"env_name": name, "env_version": "1.5.2", "type": 1, "env_kwargs": kwargs}
    return env, json.dumps(env_args, default=str)


def images(obs: dict) -> dict[str, np.ndarray]:
    """The two camera images, HxWx3 uint8, as rendered (upside down, like robomimic's)."""
    return {k: np.ascontiguousarray(obs[k], dtype=np.uint8) for k in IMAGE_KEYS}


# Branching: save a running episode, try something from it, come back. MuJoCo's flattened
# state holds time, qpos, qvel, actuator activations and mocap poses; robosuite keeps a little
# state of its own outside MuJoCo, which is saved beside it: the episode's step counter, each
# gripper's smoothed command, and each observable's sampling clock (how long since it last
# sampled, whether it has sampled in this period, and the value it holds). Without the clocks
# a branch's observations are sampled at a phase left behind by whatever ran before the
# restore, so the same actions from the same saved state read different observations and a
# policy acting on them drifts apart (BENCHMARKS.md, 2026-12-18; `replay_check.py` guards it).
# MuJoCo's solver warm start is saved too, so a replay is exact to the last bit. The BASIC
# composite controller computes each OSC goal from the current pose and the action's delta, so
# it carries nothing else between steps.


def _grippers(env) -> list:
    """Every gripper model of every robot (robosuite 1.5 keeps them in a dict per arm)."""
    return [g for robot in env.robots for g in robot.gripper.values() if g is not None]


def _copied(value):
    """An observable's value, copied if it is an array (numbers are immutable)."""
    return np.array(value, copy=True) if isinstance(value, np.ndarray) else value


def save(env) -> dict:
    """Everything needed to return `env` to this moment with `restore`."""
    grippers = [np.array(g.current_action, copy=True) for g in _grippers(env)]
    clocks = {name: (o._time_since_last_sample, o._sampled, o._current_delay, _copied(o._current_observed_value))
              for name, o in env._observables.items()}
    return {"mujoco": env.sim.get_state().flatten(), "warmstart": np.array(env.sim.data.qacc_warmstart, copy=True),
            "timestep": env.timestep, "done": env.done, "grippers": grippers, "clocks": clocks}


def restore(env, saved: dict) -> dict:
    """Puts `env` back where `save` found it; returns the observation it returned there (each
    observable's value as last sampled, as robosuite keeps it, not a fresh reading)."""
    env.sim.set_state_from_flattened(saved["mujoco"])
    env.sim.forward()
    env.sim.data.qacc_warmstart[:] = saved["warmstart"]
    env.timestep, env.done = saved["timestep"], saved["done"]
    for gripper, action in zip(_grippers(env), saved["grippers"]):
        gripper.current_action = np.array(action, copy=True)
    for name, (since, sampled, delay, value) in saved["clocks"].items():
        clock = env._observables[name]
        clock._time_since_last_sample, clock._sampled, clock._current_delay = since, sampled, delay
        clock._current_observed_value = _copied(value)
    return env._get_observations()


def cameras(env, on: bool) -> None:
    """Turns the camera observables on or off (off: a branch runs ~3x faster, no rendering)."""
    for key in IMAGE_KEYS:
        env.modify_observable(observable_name=key, attribute="enabled", modifier=on)
        env.modify_observable(observable_name=key, attribute="active", modifier=on)


def shaped_reward(env) -> float:
    """robosuite's own dense reward for the task at this moment (Lift: reach + grasp + lift,
    PickPlaceCan: its staged rewards), whatever the env's `reward_shaping` flag says."""
    shaping = env.reward_shaping
    env.reward_shaping = True
    try:
        return float(env.reward(None))
    finally:
        env.reward_shaping = shaping


def object_key(task: str) -> str:
    """The observation key of the task object's position."""
    return "cube_pos" if task == "Lift" else "Can_pos"


def object_pose(env, task: str) -> list[float]:
    """The task object's position (logged with every episode to prove that arms were paired)."""
    body = env.cube_body_id if task == "Lift" else env.obj_body_id[env.objects[env.object_id].name]
    return [round(float(x), 5) for x in env.sim.data.body_xpos[body]]

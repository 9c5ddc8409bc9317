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

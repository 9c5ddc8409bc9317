"""LeRobot datasets as lps training data (issue 20): a converter from the LeRobot format (parquet
+ mp4, as PyPI's ``lerobot`` writes it, read back through ``lerobot``'s own ``LeRobotDataset``)
to the robomimic layout that ``lps pretrain`` / ``lps finetune`` / ``lps train-value`` read.

    python -m lps_client.lerobot_dataset --root DIR --repo-id local/NAME --out data.hdf5 \\
        --camera agentview_image=observation.images.agentview \\
        --camera robot0_eye_in_hand_image=observation.images.wrist \\
        [--proprio robot0_eef_pos=observation.state[0:3]] [--reward next.reward] [--done next.done]

Per episode ``data/demo_N``: ``obs/<camera>`` uint8 ``[T, H, W, 3]`` (LeRobot's decoded
frames, scaled from [0, 1] back to bytes), ``actions`` ``[T, A]`` float32, ``rewards`` and
``dones`` ``[T]`` (from ``--reward``/``--done`` when the dataset has them; otherwise rewards 0
and a done at each episode's last frame, which the summary says), ``obs/<name>`` for each
``--proprio`` slice. Runs where ``lerobot`` is installed (its venv: ``scripts/setup.sh
--lerobot``), and needs ``h5py`` there."""

from __future__ import annotations

import argparse
import json
import re
from typing import Mapping, Optional

import numpy as np

_SLICE = re.compile(r"^(?P<key>[^\[]+)(\[(?P<start>\d*):(?P<stop>\d*)\])?$")


def _parse_slice(text: str) -> tuple[str, slice]:
    match = _SLICE.match(text)
    if not match:
        raise ValueError(f"{text!r}: expected KEY or KEY[START:STOP]")
    start, stop = match.group("start"), match.group("stop")
    return match.group("key"), slice(int(start) if start else None, int(stop) if stop else None)


def _pairs(items, what: str) -> dict:
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise ValueError(f"--{what} {item!r}: expected LPS_NAME=LEROBOT_KEY")
        out[name] = value
    return out


def _frame(value) -> np.ndarray:
    """A LeRobot image ``[3, H, W]`` float in [0, 1] (or ``[H, W, 3]`` uint8) as ``[H, W, 3]`` uint8."""
    array = np.asarray(value)
    if array.ndim == 3 and array.shape[0] == 3 and array.shape[-1] != 3:
        array = np.transpose(array, (1, 2, 0))
    if array.dtype != np.uint8:
        array = np.clip(np.rint(array.astype(np.float32) * 255.0), 0, 255).astype(np.uint8)
    return array


def convert(root: str, repo_id: str, out: str, cameras: Mapping[str, str], action_key: str = "action",
            reward_key: Optional[str] = "next.reward", done_key: Optional[str] = "next.done",
            proprio: Optional[Mapping[str, str]] = None, video_backend: str = "pyav") -> dict:
    """Converts the LeRobot dataset at ``root`` into the robomimic file ``out``; returns a summary."""
    import h5py
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(repo_id, root=root, video_backend=video_backend)
    features = dataset.features
    missing = [key for key in [*cameras.values(), action_key] if key not in features]
    proprio_slices = {name: _parse_slice(spec) for name, spec in (proprio or {}).items()}
    missing += [key for key, _ in proprio_slices.values() if key not in features]
    if missing:
        raise KeyError(f"{root}: the dataset has no {missing}; its features are {sorted(features)}")
    has_reward = bool(reward_key) and reward_key in features
    has_done = bool(done_key) and done_key in features
    with h5py.File(out, "w") as f:
        data = f.create_group("data")
        for e in range(dataset.num_episodes):
            meta = dataset.meta.episodes[e]
            frames = [dataset[i] for i in range(int(meta["dataset_from_index"]), int(meta["dataset_to_index"]))]
            demo = data.create_group(f"demo_{e}")
            obs = demo.create_group("obs")
            for name, key in cameras.items():
                obs.create_dataset(name, data=np.stack([_frame(x[key]) for x in frames]))
            for name, (key, part) in proprio_slices.items():
                obs.create_dataset(name, data=np.stack([np.asarray(x[key], dtype=np.float32).reshape(-1)[part] for x in frames]))
            demo.create_dataset("actions", data=np.stack([np.asarray(x[action_key], dtype=np.float32).reshape(-1) for x in frames]))
            t = len(frames)
            rewards = np.array([float(np.asarray(x[reward_key]).reshape(-1)[0]) for x in frames], np.float32) if has_reward else np.zeros(t, np.float32)
            if has_done:
                dones = np.array([float(np.asarray(x[done_key]).reshape(-1)[0]) for x in frames], np.float32)
            else:
                dones = np.zeros(t, np.float32)
            dones[-1] = 1.0
            demo.create_dataset("rewards", data=rewards)
            demo.create_dataset("dones", data=dones)
    return {"kind": "lerobot_conversion", "root": root, "out": out, "episodes": dataset.num_episodes, "frames": dataset.num_frames,
            "cameras": dict(cameras), "rewards_from": reward_key if has_reward else "none (zeros)",
            "dones_from": done_key if has_done else "episode ends"}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True, help="the LeRobot dataset's folder (meta/, data/, videos/)")
    parser.add_argument("--repo-id", required=True, help="its repo id (e.g. local/NAME)")
    parser.add_argument("--out", required=True, help="the robomimic .hdf5 to write")
    parser.add_argument("--camera", action="append", required=True, help="LPS_CAMERA=LEROBOT_KEY (repeat per camera)")
    parser.add_argument("--proprio", action="append", help="LPS_KEY=LEROBOT_KEY[START:STOP] (repeat)")
    parser.add_argument("--action", default="action")
    parser.add_argument("--reward", default="next.reward")
    parser.add_argument("--done", default="next.done")
    parser.add_argument("--video-backend", default="pyav")
    args = parser.parse_args(argv)
    try:
        summary = convert(args.root, args.repo_id, args.out, _pairs(args.camera, "camera"), args.action, args.reward, args.done,
                          _pairs(args.proprio, "proprio"), args.video_backend)
    except (KeyError, ValueError) as error:
        raise SystemExit(f"lerobot_dataset: {error}") from None
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

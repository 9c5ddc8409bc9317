"""Writes a small dataset with PyPI's real ``lerobot`` (``LeRobotDataset.create`` /
``add_frame`` / ``save_episode``: parquet + AV1 mp4, as the package writes it) and converts it
with ``lps_client.lerobot_dataset``. Run in the LeRobot venv:

    python lerobot_dataset_roundtrip.py WORK_DIR

Prints one JSON line: the converter's summary plus the frames written, for the test to compare."""

import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "src"))
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from lps_client.lerobot_dataset import convert  # noqa: E402

work = pathlib.Path(sys.argv[1])
root = work / "lerobot"
features = {
    "observation.images.agentview": {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
    "observation.images.wrist": {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
    "action": {"dtype": "float32", "shape": (7,), "names": None},
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
}
dataset = LeRobotDataset.create("local/lps-roundtrip", fps=10, features=features, root=root, use_videos=True)
rng = np.random.default_rng(0)
episodes, steps = 3, 20
actions, states = [], []
for e in range(episodes):
    for t in range(steps):
        # Smooth frames (a moving bright square) survive video compression recognizably.
        frame = np.full((32, 32, 3), 30, np.uint8)
        frame[8:16, (t + 4 * e) % 24:(t + 4 * e) % 24 + 8] = 220
        action = rng.uniform(-1, 1, 7).astype(np.float32)
        state = rng.uniform(-1, 1, 4).astype(np.float32)
        actions.append(action.tolist())
        states.append(state.tolist())
        dataset.add_frame({"observation.images.agentview": frame, "observation.images.wrist": frame[::-1].copy(),
                           "observation.state": state, "action": action,
                           "next.reward": np.array([float(t == steps - 1)], np.float32), "next.done": np.array([t == steps - 1]),
                           "task": "lift"})
    dataset.save_episode()
dataset.finalize()
summary = convert(str(root), "local/lps-roundtrip", str(work / "converted.hdf5"),
                  {"agentview_image": "observation.images.agentview", "robot0_eye_in_hand_image": "observation.images.wrist"},
                  proprio={"robot0_eef_pos": "observation.state[0:3]"})
print(json.dumps({**summary, "actions": actions, "states": states, "episodes_written": episodes, "steps": steps}))

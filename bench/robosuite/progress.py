"""Per-episode progress of a long simulator run, so that it can stop and go on later.

A run with a progress file appends one JSON line per finished episode: the run's configuration,
the episode's index, its initial object pose and each arm's outcome. A run started again with the
same file and configuration skips the episodes already there (after checking that the episode's
initial object pose is the one recorded, so the resumed run is the same experiment) and reports
them with the new ones. Lines of other configurations in the same file are left alone.
"""

from __future__ import annotations

import hashlib
import json
import os


def sha256(path: str) -> str:
    """The hex SHA-256 of a file: a run's configuration names its policy by content, so a policy
    trained again differently never resumes another one's episodes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def recorded(path: str | None, config: dict) -> dict[int, dict]:
    """The episodes of `path` recorded under exactly `config`, by episode index (none when the
    file does not exist). A malformed line is an error naming the file and the line."""
    if not path or not os.path.exists(path):
        return {}
    done = {}
    with open(path) as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except json.JSONDecodeError as e:
                raise SystemExit(f"{path}:{number}: not a JSON line ({e})") from e
            if entry.get("config") == config:
                done[int(entry["episode"])] = entry
    return done


def check_pose(path: str, episode: int, entry: dict, pose: list[float], tolerance: float = 1e-6) -> None:
    """Refuses to go on when a recorded episode started from another object pose than the one
    the environment gives now (another seed, robosuite version or reset order)."""
    if len(pose) != len(entry["object_pose"]) or any(abs(a - b) > tolerance for a, b in zip(pose, entry["object_pose"])):
        raise SystemExit(f"{path}: episode {episode} was recorded from object pose {entry['object_pose']}, the environment now starts it at {pose}: not the same experiment")


def append(path: str | None, config: dict, episode: int, pose: list[float], outcomes: dict[str, int], extra: dict | None = None) -> None:
    """Records one finished episode (flushed at once, so a killed run loses at most the episode
    under way); `extra` adds the run's own per-episode fields (steps, latencies)."""
    if not path:
        return
    entry = {"kind": "progress", "config": config, "episode": episode, "object_pose": pose, "outcomes": outcomes} | (extra or {})
    with open(path, "a") as f:
        f.write(json.dumps(entry) + "\n")
        f.flush()
        os.fsync(f.fileno())

"""Write the policy-samples file that ``lps train-value --samples`` reads:
``samples/demo_N [T, K, h, A]`` plans the policy samples at each of demo_N's observations."""

from __future__ import annotations

import sys
from typing import Callable, Mapping, Sequence

import numpy as np


def write_policy_samples(dataset: str, out: str, sample_fn: Callable[[Mapping[str, np.ndarray]], np.ndarray], cameras: Sequence[str], per_step: int, horizon: int, progress: bool = True) -> None:
    """For every ``data/demo_N`` of the robomimic ``dataset`` and each of its T observations,
    call ``sample_fn({camera: HxWx3 uint8})`` ``per_step`` times (each call returns ``[h, A]``,
    or ``[K, h, A]`` when it returns K at once) and write ``out``. Needs ``h5py``."""
    import h5py

    with h5py.File(dataset, "r") as source, h5py.File(out, "w") as target:
        demos = sorted((k for k in source["data"].keys() if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))
        group = target.create_group("samples")
        total = sum(source["data"][d]["obs"][cameras[0]].shape[0] for d in demos)
        done = 0
        for demo in demos:
            obs = source["data"][demo]["obs"]
            steps = obs[cameras[0]].shape[0]
            plans = []
            for t in range(steps):
                images = {c: np.asarray(obs[c][t]) for c in cameras}
                drawn = []
                while len(drawn) < per_step:
                    p = np.asarray(sample_fn(images), dtype=np.float32)
                    drawn.extend(p if p.ndim == 3 else [p])
                step = np.stack(drawn[:per_step])
                if step.shape[1] < horizon:
                    raise ValueError(f"{demo} t={t}: plans have {step.shape[1]} steps, need {horizon}")
                plans.append(step[:, :horizon])
                done += 1
                if progress and done % 50 == 0:
                    print(f"\rpolicy samples: {done}/{total} observations", end="", file=sys.stderr)
            group.create_dataset(demo, data=np.stack(plans))
        if progress:
            print(f"\rpolicy samples: {total}/{total} observations", file=sys.stderr)

"""A policy-samples file for `lps train-value` made of perturbed demonstrations instead of a
policy's samples: for every step of every demo, K copies of the demonstrated 16-step chunk plus
uniform noise of amplitude 0.25, 0.5, 0.75 and 1.0 (clipped to [-1, 1]). It shows the robust
value far off-distribution plans, which a good policy's own samples never do.

  python perturbed_samples.py panda.hdf5 perturbed.hdf5
"""

from __future__ import annotations

import argparse

import h5py
import numpy as np

HORIZON = 16
AMPLITUDES = np.array([0.25, 0.5, 0.75, 1.0], dtype=np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data")
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    with h5py.File(args.data, "r") as f, h5py.File(args.out, "w") as g:
        group = g.create_group("samples")
        for name, demo in f["data"].items():
            actions = np.asarray(demo["actions"], dtype=np.float32)
            steps, dim = actions.shape
            chunks = actions[np.minimum(np.arange(steps)[:, None] + np.arange(HORIZON)[None], steps - 1)]
            noise = rng.uniform(-1, 1, (steps, len(AMPLITUDES), HORIZON, dim)).astype(np.float32)
            group.create_dataset(name, data=np.clip(chunks[:, None] + AMPLITUDES[None, :, None, None] * noise, -1, 1))


if __name__ == "__main__":
    main()

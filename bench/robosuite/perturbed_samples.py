"""A policy-samples file for `lps train-value` made of perturbed demonstrations instead of a
policy's samples: for every step of every demo, K copies of the demonstrated 16-step chunk plus
uniform noise of amplitude 0.25, 0.5, 0.75 and 1.0 (clipped to [-1, 1]; `--amplitudes` sets
others). It shows the robust value far off-distribution plans, which a good policy's own samples
never do. With `--with SAMPLES` the perturbed copies are appended to that policy-samples file's
own samples of each step (same demos, same steps), so the value sees both.

  python perturbed_samples.py panda.hdf5 perturbed.hdf5 [--with dp-samples.hdf5] [--amplitudes 0.1,0.5,1]
"""

from __future__ import annotations

import argparse
import contextlib
import os

import h5py
import numpy as np

HORIZON = 16
AMPLITUDES = np.array([0.25, 0.5, 0.75, 1.0], dtype=np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data")
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--with", dest="base", help="a policy-samples file whose samples come first at every step")
    parser.add_argument("--amplitudes", default=",".join(str(a) for a in AMPLITUDES), help="comma-separated noise amplitudes")
    args = parser.parse_args()
    amplitudes = np.array([float(a) for a in args.amplitudes.split(",")], dtype=np.float32)
    rng = np.random.default_rng(args.seed)
    part = args.out + ".part"
    with contextlib.ExitStack() as files:
        f = files.enter_context(h5py.File(args.data, "r"))
        g = files.enter_context(h5py.File(part, "w"))
        base = files.enter_context(h5py.File(args.base, "r"))["samples"] if args.base else None
        group = g.create_group("samples")
        for name, demo in f["data"].items():
            actions = np.asarray(demo["actions"], dtype=np.float32)
            steps, dim = actions.shape
            chunks = actions[np.minimum(np.arange(steps)[:, None] + np.arange(HORIZON)[None], steps - 1)]
            noise = rng.uniform(-1, 1, (steps, len(amplitudes), HORIZON, dim)).astype(np.float32)
            plans = np.clip(chunks[:, None] + amplitudes[None, :, None, None] * noise, -1, 1)
            if base is not None:
                if name not in base:
                    raise SystemExit(f"{args.base} has no samples for {name} of {args.data}")
                own = np.asarray(base[name], dtype=np.float32)
                if own.shape[0] != steps or own.shape[2:] != (HORIZON, dim):
                    raise SystemExit(f"{args.base}: {name} holds {own.shape}, expected ({steps}, K, {HORIZON}, {dim})")
                plans = np.concatenate([own, plans], axis=1)
            group.create_dataset(name, data=plans)
    os.replace(part, args.out)


if __name__ == "__main__":
    main()

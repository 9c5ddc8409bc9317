"""Concatenates robomimic files (and, with `--samples`, their policy-samples files in the same
order) into one, demos renumbered demo_0.. in order: lps's data options take one file.

  python merge.py --out all.hdf5 demos.hdf5 rollouts.hdf5
  python merge.py --samples --out all-samples.hdf5 demo-samples.hdf5 rollout-samples.hdf5
"""

from __future__ import annotations

import argparse
import sys

import h5py


def demo_order(group) -> list[str]:
    """demo_N names in N order (robomimic's order, which lps reads too)."""
    return sorted(group.keys(), key=lambda name: int(name.rsplit("_", 1)[1]))


def merge(inputs: list[str], out: str, samples: bool) -> int:
    top = "samples" if samples else "data"
    n, total = 0, 0
    with h5py.File(out, "w") as g:
        dest = g.create_group(top)
        for path in inputs:
            with h5py.File(path, "r") as f:
                if top not in f:
                    raise SystemExit(f"{path}: no '{top}' group")
                src = f[top]
                for name in demo_order(src):
                    f.copy(src[name], dest, name=f"demo_{n}")
                    if not samples:
                        total += int(src[name].attrs.get("num_samples", src[name]["actions"].shape[0]))
                    n += 1
                if not samples and "env_args" in src.attrs and "env_args" not in dest.attrs:
                    dest.attrs["env_args"] = src.attrs["env_args"]
        if not samples:
            dest.attrs["total"] = total
    return n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--samples", action="store_true", help="merge policy-samples files (samples/demo_N)")
    parser.add_argument("inputs", nargs="+")
    args = parser.parse_args()
    n = merge(args.inputs, args.out, args.samples)
    print(f"{args.out}: {n} episodes from {len(args.inputs)} files", file=sys.stderr)


if __name__ == "__main__":
    main()

"""Which part of a bundle fails to rank? The same true-outcome labels as `ranking.py`, scored
three ways from one imagination of every candidate (the bundle's network rebuilt in PyTorch
from its safetensors by bench/pytorch/side_by_side.py, checked there against the real server):

- `value`: the bundle's plan score (the value head along the imagined states, plan weights);
- `reward`: the world model's own reward head summed over the imagined states (what the
  imagination says about success, without the value function);
- `value_last`: the value head at the last imagined state only.

If `reward` ranks and `value` does not, the world model imagines outcomes and the value
function is the weak link; if neither ranks, the imagination is.

  python diagnose_ranking.py --bundle DIR --labels labels.hdf5 [labels2.hdf5 ...]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np
import torch
import torch.nn.functional as F

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "bench" / "pytorch"))
import label_file  # noqa: E402
import ranking_stats  # noqa: E402
import side_by_side  # noqa: E402


def two_hot_mean(net, prefix: str, feat: torch.Tensor) -> torch.Tensor:
    """The symexp'd mean of a two-hot head (`value`, `reward`) over `feat`."""
    x, i = feat, 0
    while f"{prefix}.layer{i}.linear.weight" in net.w:
        x = net.lna(f"{prefix}.layer{i}", x)
        i += 1
    probs = torch.softmax(net.linear(f"{prefix}.out", x).float(), -1)
    y = (probs * net.bins).sum(-1)
    return torch.sign(y) * (torch.exp(torch.abs(y)) - 1.0)


def imagined(net, state: dict) -> torch.Tensor:
    """`[C, H, F]` imagined features of a label state's C plans from the one-frame posterior of
    its frames (resized to the bundle's input as the server does, antialiased)."""
    size = net.m["image_size"]
    images = [F.interpolate(net.image(state["images"][c]), size=(size, size), mode="bilinear", antialias=True, align_corners=False)
              for c in net.config["cameras"]]
    keys = net.proprio_keys()
    proprio = np.concatenate([state["proprio"][k] for k in keys])[None] if keys else None
    deter, stoch = net.posterior(images, proprio)
    actions = net.actions(state["plans"].astype(np.float32))
    b, h = actions.shape[:2]
    d, z = deter.expand(b, -1), stoch.expand(b, -1)
    feats = []
    for k in range(h):
        d, z = net.img_step(d, z, actions[:, k])
        feats.append(torch.cat([d, z], -1))
    return torch.stack(feats, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bundle", required=True)
    parser.add_argument("--labels", required=True, nargs="+")
    args = parser.parse_args()
    torch.set_num_threads(1)
    net = side_by_side.Network(pathlib.Path(args.bundle))
    states = []
    for path in args.labels:
        states += label_file.read_states(path)[1]
    with torch.inference_mode():
        for s in states:
            feat = imagined(net, s)
            h = feat.shape[1]
            values = two_hot_mean(net, "value", feat)
            weights = torch.tensor([net.config["plan_discount"] ** (h - k) for k in range(1, h + 1)])
            s["value"] = ((values * weights).sum(-1) / weights.sum()).numpy().astype(np.float64)
            s["value_last"] = values[:, -1].numpy().astype(np.float64)
            s["reward"] = two_hot_mean(net, "reward", feat).sum(-1).numpy().astype(np.float64)
    out = {"bundle": args.bundle, "labels": args.labels}
    for key in ("value", "value_last", "reward"):
        m = ranking_stats.metrics(states, key)
        out[key] = {k: m[k] for k in ("mixed_states", "auc", "auc_ci95", "top1_minus_mean_points", "spearman_shaped")}
    print(json.dumps(out))


if __name__ == "__main__":
    main()

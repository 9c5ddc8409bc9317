"""Where a base policy's reach ends: headroom results split by how far each episode's object
starts from the nearest object placement of the demos the policy was trained on.

A state DP trained on a few demos succeeds where the object starts near one of its training
placements and fails far from all of them; an oracle among its own samples can only help where
some sample still reaches. This reads `headroom.py` result lines (their logged initial object
poses and per-episode outcomes) and the demos file (each demo's `object_pose` attribute, written
by `expert.py`), and prints, per configuration and distance band, the pairs, the DP's success,
the oracle's and the oracle's won / lost pairs. `--labels` reads `ranking.py label` files instead
and prints, per band, the labeled states and how many have mixed outcomes among their candidates
(the only states the ranking metric's AUC can use), all and at each episode's first labeled
state. `--out FILE` appends one JSON line.

  python reach.py --headroom headroom.jsonl --demos panda.hdf5 --count 5 --bands 0.07 0.12
  python reach.py --labels labels-7000.hdf5 labels-7100.hdf5 --demos panda.hdf5 --count 3
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from label_file import read_states
from placements import nearest_distance, training_placements
from ranking_stats import is_mixed


def band_name(edges: list[float], i: int) -> str:
    """`< a`, `a-b` or `>= b`, in centimetres."""
    if i == 0:
        return f"< {edges[0] * 100:.0f} cm"
    if i == len(edges):
        return f">= {edges[-1] * 100:.0f} cm"
    return f"{edges[i - 1] * 100:.0f}-{edges[i] * 100:.0f} cm"


def bands_of(placements: np.ndarray, starts: list, edges: list[float]) -> np.ndarray:
    """The band index (0 = nearest) of each start's x, y distance to the nearest placement."""
    nearest = [nearest_distance(placements, start) for start in starts]
    return np.searchsorted(np.asarray(edges), nearest, side="right")


def split(rows: list[dict], placements: np.ndarray, edges: list[float]) -> list[dict]:
    """Per (policy, lookahead, B) and distance band: pairs, DP and oracle success, won / lost."""
    groups: dict[tuple, list[tuple[list[float], int, int]]] = {}
    for row in rows:
        for b, arm in row["oracle"].items():
            key = (row["task"], row["policy"], row["lookahead"], int(b))
            for pose, dp_ok, oracle_ok in zip(row["object_poses"], row["dp_outcomes"], arm["outcomes"]):
                groups.setdefault(key, []).append((pose, int(dp_ok), int(oracle_ok)))
    table = []
    for (task, policy, lookahead, b), pairs in sorted(groups.items()):
        bands = bands_of(placements, [pose for pose, _, _ in pairs], edges)
        for i in range(len(edges) + 1):
            inside = [p for p, band in zip(pairs, bands) if band == i]
            if not inside:
                continue
            dp_ok = np.array([p[1] for p in inside])
            oracle_ok = np.array([p[2] for p in inside])
            table.append({
                "task": task, "policy": policy, "lookahead": lookahead, "plans": b, "band": band_name(edges, i), "pairs": len(inside),
                "dp_success": float(dp_ok.mean()), "oracle_success": float(oracle_ok.mean()),
                "won": int(((oracle_ok == 1) & (dp_ok == 0)).sum()), "lost": int(((oracle_ok == 0) & (dp_ok == 1)).sum()),
            })
    return table


def label_states(paths: list[str]) -> tuple[list[dict], list[dict]]:
    """Every state of `ranking.py label` files (read by `label_file.read_states`), each with its
    episode as (file, number); and each file's attributes, in the order of `paths`."""
    metas, states = [], []
    for path in paths:
        meta, more = read_states(path)
        metas.append(meta)
        for s in more:
            if s["object_pose"] is None or s["episode"] is None or s["t"] is None:
                sys.exit(f"{path}: state {s['name']} has no object_pose, episode or t attribute (labeled by a ranking.py older than them)")
            states.append({"pose": s["object_pose"], "episode": (path, s["episode"]), "t": s["t"], "success": s["success"]})
    return states, metas


def label_split(states: list[dict], placements: np.ndarray, edges: list[float]) -> list[dict]:
    """Per distance band: episodes, states, states with mixed outcomes (some candidates succeed,
    some fail), the same at each episode's first labeled state, and the candidates' success."""
    first = {}
    for s in states:
        first[s["episode"]] = min(first.get(s["episode"], s["t"]), s["t"])
    bands = bands_of(placements, [s["pose"] for s in states], edges)
    table = []
    for i in range(len(edges) + 1):
        inside = [s for s, band in zip(states, bands) if band == i]
        if not inside:
            continue
        mixed = [is_mixed(s["success"]) for s in inside]
        opening = [m for s, m in zip(inside, mixed) if s["t"] == first[s["episode"]]]
        table.append({
            "band": band_name(edges, i), "episodes": len({s["episode"] for s in inside}), "states": len(inside), "mixed": int(sum(mixed)),
            "first_states": len(opening), "first_mixed": int(sum(opening)),
            "success": float(np.mean(np.concatenate([s["success"] for s in inside]))),
        })
    return table


def shares(rows: list[dict], placements: np.ndarray, counts: list[int], edges: list[float]) -> list[dict]:
    """For a DP trained on each of the first `counts` demos: the share of the rows' distinct
    initial placements in each distance band (what an oracle could gain on, before running it)."""
    starts = sorted({tuple(p[:2]) for row in rows for p in row["object_poses"]})
    table = []
    for count in counts:
        if not 0 < count <= len(placements):
            sys.exit(f"--shares {count}: {len(placements)} training placements read")
        bands = bands_of(placements[:count], starts, edges)
        table.append({"count": count, "placements": len(starts), "shares": {band_name(edges, i): float(np.mean(bands == i)) for i in range(len(edges) + 1)}})
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--headroom", nargs="+", help="headroom.py result files (JSON lines)")
    source.add_argument("--labels", nargs="+", help="ranking.py label files (HDF5): their states' mixed outcomes by band")
    parser.add_argument("--demos", required=True, help="the demos file the policy was trained on")
    parser.add_argument("--count", type=int, required=True, help="how many of its first demos the policy saw (dp.py --demos)")
    parser.add_argument("--bands", type=float, nargs="+", default=[0.07, 0.12], help="band edges in metres, increasing")
    parser.add_argument("--shares", type=int, nargs="+", default=[], help="also print, for DPs trained on each of these many first demos, the share of the runs' placements per band")
    parser.add_argument("--out", help="append the JSON line here")
    args = parser.parse_args()
    if any(b <= a for a, b in zip(args.bands, args.bands[1:])) or args.bands[0] <= 0:
        sys.exit(f"--bands must be positive and increasing, got {args.bands}")
    if args.labels:
        print_label_split(args)
        return
    rows = []
    for path in args.headroom:
        with open(path) as f:
            rows += [json.loads(line) for line in f if line.strip()]
    rows = [r for r in rows if r.get("kind") == "headroom"]
    if not rows:
        sys.exit(f"no headroom lines in {args.headroom}")
    # One read of the demos: the policy's own placements, and those the shares ask for.
    placements = training_placements(args.demos, max([args.count] + args.shares))
    table = split(rows, placements[: args.count], args.bands)
    print("| task | policy | lookahead | B | distance to the nearest training placement | pairs | DP | oracle | oracle won / lost |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in table:
        print(f"| {r['task']} | {r['policy']} | {r['lookahead']} | {r['plans']} | {r['band']} | {r['pairs']} | {r['dp_success']:.0%} | {r['oracle_success']:.0%} | {r['won']} / {r['lost']} |")
    spread = shares(rows, placements, args.shares, args.bands)
    if spread:
        names = list(spread[0]["shares"])
        print("\n| training demos | placements | " + " | ".join(f"share {n}" for n in names) + " |")
        print("|---|---|" + "---|" * len(names))
        for r in spread:
            print(f"| {r['count']} | {r['placements']} | " + " | ".join(f"{r['shares'][n]:.0%}" for n in names) + " |")
    if args.out:
        line = {"kind": "reach", "headroom": args.headroom, "demos": args.demos, "count": args.count, "bands": args.bands, "table": table, "shares": spread}
        with open(args.out, "a") as f:
            f.write(json.dumps(line) + "\n")


def print_label_split(args) -> None:
    """`--labels`: the mixed states by band, a Markdown table (and `--out`'s JSON line)."""
    states, metas = label_states(args.labels)
    table = label_split(states, training_placements(args.demos, args.count), args.bands)
    seeds = [f"{m.get('seed', '?')} (t from {int(m.get('first_replan', 0)) * int(m.get('execute', 8))})" for m in metas]
    print("| label seeds | distance to the nearest training placement | episodes | states | mixed states | first state of an episode: mixed | candidates' success |")
    print("|---|---|---|---|---|---|---|")
    for r in table:
        print(f"| {', '.join(seeds)} | {r['band']} | {r['episodes']} | {r['states']} | {r['mixed']} ({r['mixed'] / r['states']:.0%}) | {r['first_mixed']} of {r['first_states']} | {r['success']:.0%} |")
    if args.out:
        line = {"kind": "reach_labels", "labels": args.labels, "seeds": seeds, "demos": args.demos, "count": args.count, "bands": args.bands, "table": table}
        with open(args.out, "a") as f:
            f.write(json.dumps(line) + "\n")


if __name__ == "__main__":
    main()

"""What a bundle's top pick looks like where its chunk ends, beside what success looks like (issue 18).

A ranker can follow the right cue and still pick badly: move nearer the object than the others,
say, while success wants something it ignores. This reads `ranking.py label` files and a
bundle's per-state scores (`ranking.py rank --scores-out`) and prints, on the states with mixed
outcomes, for each chunk-end feature of `chunk_reference.py` (object minus gripper, its length,
the fingers, the object's height) and the plan's gripper command over the executed chunk:

- `top pick minus mean`: the feature of the bundle's top-scored candidate minus the state's mean;
- `success minus failure`: the mean feature of the candidates that succeed minus those that fail;
- `Spearman with score`: within a state, the rank correlation of the bundle's score with it.

Each is a mean over mixed states with its 95% bootstrap interval. A feature where the top pick
and success point opposite ways is one the bundle's value gets wrong; a description of one
bundle on one seed, not a test.

  python picks.py --labels labels-7100.hdf5 --scores scores-BUNDLE-labels-7100.json --out results.jsonl
  python picks.py report results.jsonl
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

import chunk_reference
import label_file
import ranking
import ranking_report
import ranking_stats

GRIPPER_COMMAND = "gripper command"


def features(state: dict, execute: int) -> dict[str, np.ndarray]:
    """Per candidate: the chunk-end features (centred within the state) and the mean gripper
    command of the executed part of its plan (the action's last dimension), centred too."""
    x = chunk_reference.chunk_features(state)
    out = {name: x[:, i] for i, name in enumerate(chunk_reference.FEATURES)}
    command = state["plans"][:, :execute, -1].mean(1)
    out[GRIPPER_COMMAND] = command - command.mean()
    return out


def describe(states: list[dict], execute: int, seed: int = 0) -> dict:
    """The three figures per feature over `states`' mixed states (each with `score`)."""
    rng = np.random.default_rng(seed)
    mixed = [s for s in states if ranking_stats.is_mixed(s["success"])]
    if not mixed:
        raise ValueError("no state with mixed outcomes")
    per: dict[str, dict[str, list[float]]] = {}
    for s in mixed:
        top = int(np.argmax(s["score"]))
        won = s["success"] > 0
        for name, v in features(s, execute).items():
            row = per.setdefault(name, {"top": [], "success": [], "spearman": []})
            row["top"].append(float(v[top]))
            row["success"].append(float(v[won].mean() - v[~won].mean()))
            row["spearman"].append(ranking_stats.spearman(s["score"], v))
    figure = lambda v: {"mean": round(float(np.mean(v)), 5), "ci95": ranking_stats.bootstrap(v, rng)}  # noqa: E731
    return {"mixed_states": len(mixed),
            "features": {name: {"top_minus_mean": figure(r["top"]), "success_minus_failure": figure(r["success"]),
                                "spearman_with_score": figure(r["spearman"])} for name, r in per.items()}}


def scored_states(label_paths: list[str], score_paths: list[str]) -> tuple[str, int, list[dict]]:
    """The labelled states with the bundle's scores set (`score`), its name, and the chunk length."""
    pooled = ranking.pooled_scores(score_paths)
    scores = pooled["scores"]
    states, executes = [], set()
    for path in label_paths:
        meta, more = label_file.read_states(path)
        executes.add(int(meta.get("execute", 8)))
        for s in more:
            key = f"{pathlib.Path(path).name}:{s['name']}"
            if key not in scores:
                raise SystemExit(f"{score_paths} hold no scores for {key}: rank {path} with that bundle first")
            s["score"] = np.asarray(scores[key], dtype=np.float64)
            if len(s["score"]) != len(s["success"]):
                raise SystemExit(f"{key}: {len(s['score'])} scores for {len(s['success'])} candidates")
        states += more
    if len(executes) != 1:
        raise SystemExit(f"{label_paths} execute chunks of different lengths {sorted(executes)}")
    return pooled["bundle"], executes.pop(), states


def report(path: str) -> None:
    rows = ranking_report.rows_of_kind(path, "picks")
    for r in rows:
        files = ", ".join(pathlib.Path(p).name for p in r["labels"])
        print(f"{r['bundle']} on {files} ({r['mixed_states']} mixed states):\n")
        print("| chunk-end feature | top pick minus mean | success minus failure | Spearman with score |\n|---|---|---|---|")
        for name, f in r["features"].items():
            cells = [ranking_report.interval(f[k]["mean"], f[k]["ci95"]) if k == "spearman_with_score"
                     else f"{f[k]['mean'] * 1000:+.2f} [{f[k]['ci95'][0] * 1000:+.2f}, {f[k]['ci95'][1] * 1000:+.2f}]"
                     for k in ("top_minus_mean", "success_minus_failure", "spearman_with_score")]
            print(f"| {name} | " + " | ".join(cells) + " |")
        print("\n(positions in mm, the gripper command in thousandths of its range's unit)\n")


def main() -> None:
    if ranking_report.report_command("picks.py", report):
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--labels", required=True, nargs="+", help="label files (their states are pooled)")
    parser.add_argument("--scores", required=True, nargs="+", help="one bundle's `ranking.py rank --scores-out` files on them")
    parser.add_argument("--out", help="append the JSON line here")
    args = parser.parse_args()
    bundle, execute, states = scored_states(args.labels, args.scores)
    try:
        line = {"kind": "picks", "bundle": bundle, "labels": args.labels, "scores": args.scores, **describe(states, execute)}
    except ValueError as err:
        raise SystemExit(f"{args.labels}: {err}") from None
    ranking_report.emit(line, args.out)


if __name__ == "__main__":
    main()

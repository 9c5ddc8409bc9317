"""Ranking on true outcomes, the inner-loop metric of steering (issue 18).

`label`: runs the DP alone on held-out episodes (seeds apart from those used for choosing
configurations); at every `--every`-th replanning step, a DP-visited state, it renders the
frames the policy sees there, draws `--candidates` DP samples and simulates each one from a saved
copy of the simulator: its chunk's executed actions, then the DP carrying on to the end of the
episode (or for at most `--max-steps` steps). Each candidate's labels: success, and the shaped return (robosuite's dense task reward,
averaged over the `--return-steps` steps after the state). Writes one HDF5 file of states.

`rank`: sends every state's frames and candidates to a real lps server's Score through the
Python client and compares the scores with the labels. Per state with mixed outcomes: the AUC of
score against success (0.5 = chance) and the success of the top-ranked candidate minus the mean
(what choosing by score gains over picking at random); per state whose returns differ: Spearman
of score and shaped return. Means over states with 95% bootstrap intervals (over states). The
same figures for the shaped return itself used as the score are printed beside them: the best
a ranker that knew the near future could do. One JSON line; `--out` appends it.

`paired`: two bundles' per-state scores (`rank --scores-out`, pooled over label files) on the
same states, state by state: B - A in AUC and top-1 success on mixed states, and in Spearman and
top-1 chunk reward on states whose chunk-end rewards differ, with sign-flip permutation p-values;
and how alike the two rank each state's candidates (mean Spearman of A's and B's scores, share
of states where both put the same candidate first).

`ensemble`: several bundles' per-state scores on the same label files combined as
`lps_client.ensemble` combines them when it steers (the mean of each bundle's scores
standardized over the state's candidates), written as one more scores file for `paired`.

`report`: the Markdown table of a results file (what BENCHMARKS.md quotes).

  python ranking.py label --task Lift --policy dp.pt --episodes 40 --seed 7000 --out labels.hdf5
  scripts/with-server.sh BUNDLE -- bash -c 'python ranking.py rank --addr ${LPS_CLIENT_ADDR#http://} --labels labels.hdf5 --bundle NAME --out results.jsonl'
  python ranking.py paired --a A-7400.json A-7500.json --b B-7400.json B-7500.json --out results.jsonl
  python ranking.py ensemble --members A.json B.json --bundle A+B --out AB.json
  python ranking.py report results.jsonl
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import h5py
import numpy as np

from label_file import label, proprio_of, read_states
from ranking_report import emit, report
from ranking_stats import auc, bootstrap, chunk_metrics, fallback_metrics, is_mixed, metrics, noise_figures, rate_metrics, sign_flip_p, similarity_fallback, spearman, split_by_step, step_metrics, top_gain

ROOT = pathlib.Path(__file__).resolve().parents[2]


def rank(args) -> None:
    sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
    from lps_client import Client

    metas, states = [], []
    for path in args.labels:
        meta, more = read_states(path)
        metas.append(meta)
        for s in more:
            s["key"] = f"{pathlib.Path(path).name}:{s['name']}"
        states += more
    if not states:
        raise SystemExit(f"{args.labels} hold no states")
    if len({str(m["task"]) for m in metas}) != 1:
        raise SystemExit(f"{args.labels} mix tasks")
    meta = metas[0]
    started = time.time()
    with Client(args.addr, timeout=60.0) as client:
        info = client.model_info()
        cameras = list(info.cameras)
        # History steps sent with each state: the bundle's own context unless told otherwise.
        steps = max(info.context, 1) - 1 if args.history < 0 else args.history
        for s in states:
            missing = [c for c in cameras if c not in s["images"]]
            if missing:
                raise SystemExit(f"{args.labels}: state {s['name']} has no frames for the bundle's cameras {missing}")
            keys = [k for k, _ in info.proprio]
            lacking = [k for k in keys if k not in s["proprio"]]
            if lacking:
                raise SystemExit(f"{args.labels}: state {s['name']} stores no {lacking} (the bundle's proprio); relabel with this ranking.py")
            proprio = proprio_of(s["proprio"], keys)
            history = None
            if steps > 0:
                have = len(s["history_actions"])
                if have < steps:
                    raise SystemExit(f"{args.labels}: state {s['name']} stores {have} history steps, {steps} requested")
                history = [({c: s["history_images"][c][k] for c in cameras}, s["history_actions"][k])
                           + ((proprio_of({key: v[k] for key, v in s["history_proprio"].items()}, keys),) if keys else ())
                           for k in range(have - steps, have)]
            scored = client.score({c: s["images"][c] for c in cameras}, s["plans"], history=history, proprio=proprio, work_fraction=args.work_fraction)
            s["score"] = np.asarray(scored.scores, dtype=np.float64)
            if args.work_fraction > 0:
                # The budgeted choice is the best of the plans imagined to the end: rank it first.
                finished = scored.work.steps_imagined == len(s["plans"][0])
                s["score"] = np.where(finished, s["score"], s["score"] - 1e6)
                s["work_done"] = float(scored.work.fraction)
            s["relative_margin"] = float(scored.confidence.relative_margin)
            if scored.confidence.data_similarity is not None:
                s["data_similarity"] = float(scored.confidence.data_similarity)
            if len(s["score"]) != len(s["plans"]):
                raise SystemExit(f"the server returned {len(s['score'])} scores for {len(s['plans'])} plans")
    line = {"kind": "ranking", "task": str(meta["task"]), "robot": str(meta["robot"]), "bundle": args.bundle, "labels": args.labels,
            "label_seeds": [int(m["seed"]) for m in metas], "history_steps": steps, "work_fraction": args.work_fraction,
            **({"work_done": float(np.mean([s["work_done"] for s in states]))} if args.work_fraction > 0 else {}), "max_steps": int(meta.get("max_steps", 0)), "candidates": int(meta["candidates"]), **metrics(states, "score"),
            **chunk_metrics(states, "score"), **rate_metrics(states, "score"), **fallback_metrics(states, "score", "relative_margin"), **similarity_fallback(states, "score"),
            "reference_shaped_return": {k: v for k, v in metrics(states, "shaped").items() if k in ("auc", "top1_minus_mean_points")},
            "wall_s": round(time.time() - started, 1)}
    by_step = step_metrics(states, "score")
    if by_step:
        line["by_step"] = by_step
    emit(line, args.out)
    if args.scores_out:
        # Per-state scores, so that two bundles ranked on the same states can be compared
        # state by state (`paired`).
        pathlib.Path(args.scores_out).write_text(json.dumps({"bundle": args.bundle, "labels": args.labels,
                                                             "scores": {s["key"]: s["score"].tolist() for s in states}}))


def pooled_scores(paths: list[str]) -> dict:
    """One bundle's `rank --scores-out` files (one per label file, say), pooled: their label
    files and per-state scores. The files must all be the same bundle's."""
    files = [json.loads(pathlib.Path(p).read_text()) for p in paths]
    if len({f["bundle"] for f in files}) != 1:
        raise SystemExit(f"{paths} hold the scores of different bundles: {sorted({f['bundle'] for f in files})}")
    return {"bundle": files[0]["bundle"], "labels": [label for f in files for label in f["labels"]],
            "scores": {key: v for f in files for key, v in f["scores"].items()}}


def ensemble(args) -> None:
    """The members' scores (`rank --scores-out`, one file each) combined state by state."""
    sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
    from lps_client.ensemble import combine

    members = [pooled_scores([path]) for path in args.members]
    if len({tuple(sorted(m["labels"])) for m in members}) != 1:
        raise SystemExit(f"{args.members} were ranked on different label files")
    keys = members[0]["scores"].keys()
    if any(m["scores"].keys() != keys for m in members):
        raise SystemExit(f"{args.members} scored different states")
    scores = {k: combine([np.asarray(m["scores"][k]) for m in members]).tolist() for k in keys}
    pathlib.Path(args.out).write_text(json.dumps({"bundle": args.bundle, "labels": members[0]["labels"], "scores": scores,
                                                  "members": [m["bundle"] for m in members]}))


def paired(args) -> None:
    """Two bundles' per-state scores (`rank --scores-out`) on the same label files, compared state
    by state (B - A): on states whose chunk rewards differ, the Spearman with the chunk-end reward
    and the chunk reward of the top-scored candidate; on states with mixed outcomes, the AUC of
    score against success and the top-scored candidate's success (in points; the mean success is
    the same for both, so this is the difference in top-1 minus mean). Each with its mean, 95%
    bootstrap interval over states, and sign-flip permutation p-values, two-sided and one-sided
    (B better)."""
    a, b = (pooled_scores(paths) for paths in (args.a, args.b))
    if sorted(a["labels"]) != sorted(b["labels"]):
        raise SystemExit(f"{args.a} and {args.b} were ranked on different label files")
    states = []
    for path in a["labels"]:
        for s in read_states(path)[1]:
            key = f"{pathlib.Path(path).name}:{s['name']}"
            if key not in a["scores"] or key not in b["scores"]:
                raise SystemExit(f"state {key} is missing from one of the score files")
            s["a"], s["b"] = np.asarray(a["scores"][key]), np.asarray(b["scores"][key])
            states.append(s)
    varied = [s for s in states if s["chunk_shaped"] is not None and np.ptp(s["chunk_shaped"]) > 0]
    mixed = [s for s in states if is_mixed(s["success"])]
    if not varied and not mixed:
        raise SystemExit("no state with chunk-end rewards that differ, and none with mixed outcomes")
    rng = np.random.default_rng(0)
    top = lambda s, k: float(s["chunk_shaped"][s[k] == s[k].max()].mean() - s["chunk_shaped"].mean())  # noqa: E731
    line = {"kind": "paired", "a": a["bundle"], "b": b["bundle"], "labels": a["labels"], "states": len(varied), "mixed_states": len(mixed),
            # How alike the two rank each state's candidates (1: the same order), and how often
            # they put the same candidate first: low agreement with equal quality is what an
            # ensemble of the two could gain from.
            "score_spearman_a_b": round(float(np.mean([spearman(s["a"], s["b"]) for s in states])), 4),
            "same_top1_share": round(float(np.mean([int(np.argmax(s["a"])) == int(np.argmax(s["b"])) for s in states])), 4)}
    for name, diff in (("spearman_chunk", [spearman(s["b"], s["chunk_shaped"]) - spearman(s["a"], s["chunk_shaped"]) for s in varied]),
                       ("chunk_top1_minus_mean", [top(s, "b") - top(s, "a") for s in varied]),
                       ("auc", [auc(s["b"], s["success"]) - auc(s["a"], s["success"]) for s in mixed]),
                       ("top1_points", [top_gain(s["b"], s["success"]) - top_gain(s["a"], s["success"]) for s in mixed])):
        if not diff:
            continue
        d = np.asarray(diff)
        two, greater = sign_flip_p(d, rng)
        line[f"{name}_b_minus_a"] = round(float(d.mean()), 4)
        line[f"{name}_b_minus_a_ci95"] = bootstrap(list(d), rng)
        line[f"{name}_p_two_sided"] = round(two, 4)
        line[f"{name}_p_b_greater"] = round(greater, 4)
    emit(line, args.out)


def noise(args) -> None:
    """`noise_figures` of label files written with `--continuations R`; one JSON line."""
    runs, steps = [], []
    for path in args.labels:
        with h5py.File(path, "r") as f:
            for g in f["states"].values():
                if "success_runs" not in g:
                    raise SystemExit(f"{path}: no success_runs (label it with --continuations R > 1)")
                runs.append(np.asarray(g["success_runs"]).astype(np.float64))
                steps.append(int(g.attrs["t"]) if "t" in g.attrs else None)
    if not runs:
        raise SystemExit("no labelled states in " + ", ".join(args.labels))
    line = {"kind": "label_noise", "labels": args.labels, **noise_figures(runs)}
    # where in the episode the candidate decides: the same figures per step the states were taken at
    by_step = split_by_step(steps, runs, noise_figures)
    if by_step:
        line["by_step"] = by_step
    emit(line, args.out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    lab = sub.add_parser("label", help="simulate every candidate of DP-visited states")
    lab.add_argument("--task", default="Lift")
    lab.add_argument("--robot", default="Panda")
    lab.add_argument("--policy", required=True)
    lab.add_argument("--episodes", type=int, default=40)
    lab.add_argument("--seed", type=int, default=7000, help="environment seed of the held-out episodes")
    lab.add_argument("--candidates", type=int, default=32)
    lab.add_argument("--every", type=int, default=2, help="take a state every N replanning steps")
    lab.add_argument("--first-replan", type=int, default=0, help="the first replanning step a state is taken at")
    lab.add_argument("--states-per-episode", type=int, default=6)
    lab.add_argument("--max-steps", type=int, default=0, help="cap on the steps the DP carries a branch on after its chunk (0: to the end of the episode); success is then success within the cap")
    lab.add_argument("--execute", type=int, default=8)
    lab.add_argument("--horizon", type=int, default=0, help="episode length (0: 200 for Lift, 400 for PickPlaceCan)")
    lab.add_argument("--return-steps", type=int, default=64)
    lab.add_argument("--continuations", type=int, default=1, help="independent DP continuations per candidate (success_runs [C, R]; see `noise`)")
    lab.add_argument("--history", type=int, default=7, help="recent steps (frames and executed actions) stored before each state, for requests that filter over them")
    lab.add_argument("--placements", help="demos file of the DP's training placements: label only episodes whose object starts within --within of one")
    lab.add_argument("--placement-count", type=int, default=3, help="the DP was trained on this file's first N demos")
    lab.add_argument("--within", type=float, default=0.12, help="metres (x, y) from the nearest training placement")
    lab.add_argument("--out", required=True)
    rk = sub.add_parser("rank", help="score the labelled candidates through a real lps server")
    rk.add_argument("--addr", required=True)
    rk.add_argument("--labels", required=True, nargs="+", help="label files (their states are pooled)")
    rk.add_argument("--bundle", required=True, help="the bundle's name in the results")
    rk.add_argument("--history", type=int, default=-1, help="history steps sent with each state (-1: the bundle's context - 1)")
    rk.add_argument("--out")
    rk.add_argument("--scores-out", help="write every state's scores here (JSON), for `paired`")
    rk.add_argument("--work-fraction", type=float, default=0.0, help="score within this fraction of the exact work (0: exact); dropped plans rank below the finished ones")
    nz = sub.add_parser("noise", help="label noise: the ranking ceiling of files labelled with --continuations R")
    nz.add_argument("--labels", required=True, nargs="+")
    nz.add_argument("--out")
    pr = sub.add_parser("paired", help="two bundles' per-state scores on the same labels, compared state by state")
    pr.add_argument("--a", required=True, nargs="+", help="the baseline's `rank --scores-out` files (pooled)")
    pr.add_argument("--b", required=True, nargs="+", help="the other bundle's, on the same label files")
    pr.add_argument("--out")
    en = sub.add_parser("ensemble", help="several bundles' scores on the same labels, combined as lps_client.ensemble steers")
    en.add_argument("--members", required=True, nargs="+", help="each member's `rank --scores-out` file")
    en.add_argument("--bundle", required=True, help="the ensemble's name in the results")
    en.add_argument("--out", required=True)
    rp = sub.add_parser("report", help="Markdown tables of a results file")
    rp.add_argument("results")
    args = parser.parse_args()
    {"label": label, "rank": rank, "noise": noise, "paired": paired, "ensemble": ensemble, "report": report}[args.command](args)


if __name__ == "__main__":
    main()

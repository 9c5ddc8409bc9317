"""What a ranker that knew each chunk's true end state could reach against success (issue 18).

A world model scores a candidate by imagining its chunk and valuing where it ends. The labels of
`ranking.py label` store, per candidate, the simulator's own state where its chunk ended
(`chunk_end/`: end-effector, gripper and object positions) and the shaped reward there
(`chunk_shaped`). Scoring the candidates by these, instead of by a bundle, bounds from above
what any chunk-end valuation of positions reaches on the ranking metric:

- `chunk-end shaped reward`: the task's dense reward where the chunk ends (what the headroom
  oracle picks by, and what the value heads are trained towards);
- `chunk-end probe`: a logistic regression from the chunk-end positions (object minus gripper,
  its length, the finger joints, the object's height) to success (the success rate over the
  continuations, where the labels carried each candidate on more than once), fit on the `--fit` label files
  (tuning seeds) on differences between one state's candidates and read on `--labels`
  (reported seeds): the best a learned value of the imagined positions could do, to first order.

Both are read beside the ceiling of `ranking.py noise` (a ranker that knew each candidate's
success rate). If they fall short of a goal, no imagination of the chunk's positions meets it:
the outcome is decided after the chunk, by the base policy's continuation.

  python chunk_reference.py --labels labels-7100.hdf5 --fit noise-7300.hdf5 noise-7400.hdf5 --out results.jsonl
  python chunk_reference.py report results.jsonl
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

import label_file
import ranking_report
import ranking_stats

# The object's position key per task (`chunk_end/KEY`).
OBJECT_KEYS = ("cube_pos", "Can_pos")
FEATURES = ("object-gripper x", "object-gripper y", "object-gripper z", "object-gripper distance", "finger 1", "finger 2", "object height")


def chunk_features(state: dict) -> np.ndarray:
    """`[C, len(FEATURES)]` features of each candidate's chunk-end positions, centred over the
    state's candidates (only differences within a state rank)."""
    end = state["chunk_end"]
    found = [k for k in OBJECT_KEYS if k in end]
    missing = [k for k in ("robot0_eef_pos", "robot0_gripper_qpos") if k not in end]
    if not found or missing:
        raise ValueError(f"state {state['name']} stores no chunk-end {missing or ' or '.join(OBJECT_KEYS)}")
    obj, eef, fingers = end[found[0]], end["robot0_eef_pos"], end["robot0_gripper_qpos"]
    rel = obj - eef
    x = np.concatenate([rel, np.linalg.norm(rel, axis=1, keepdims=True), fingers[:, :2], obj[:, 2:3]], axis=1)
    return x - x.mean(0)


def fit_logistic(x: np.ndarray, y: np.ndarray, penalty: float = 1.0, iterations: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """L2-penalised logistic regression by Newton's method on standardised features: (mean, scale,
    weights with the intercept last). A few features and a few hundred rows: the pinned simulator
    venv carries no scikit-learn, and 20 lines of Newton steps are exact here."""
    mean, scale = x.mean(0), x.std(0) + 1e-9
    z = np.c_[(x - mean) / scale, np.ones(len(x))]
    w = np.zeros(z.shape[1])
    ridge = penalty * np.eye(len(w))
    ridge[-1, -1] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-(z @ w)))
        gradient = z.T @ (p - y) + ridge @ w
        hessian = (z * (p * (1 - p))[:, None]).T @ z + ridge
        w = w - np.linalg.solve(hessian, gradient)
    return mean, scale, w


def probe_scores(fit_states: list[dict], states: list[dict]) -> None:
    """Sets `probe` on every state of `states`: the logistic probe fit on `fit_states`' mixed states."""
    # Labels carried on R times (`--continuations`) give each candidate's success rate: the
    # probe learns from it rather than from one run.
    rate = lambda s: s["success"] if s.get("success_runs") is None else s["success_runs"].mean(1)  # noqa: E731
    mixed = [s for s in fit_states if np.ptp(rate(s)) > 0]
    if not mixed:
        raise ValueError("the --fit labels hold no state with mixed outcomes")
    x = np.concatenate([chunk_features(s) for s in mixed])
    y = np.concatenate([rate(s) for s in mixed])
    mean, scale, w = fit_logistic(x, y)
    for s in states:
        s["probe"] = np.c_[(chunk_features(s) - mean) / scale, np.ones(len(s["success"]))] @ w


def load(paths: list[str]) -> tuple[set[str], list[dict]]:
    """The tasks named by `paths` and their states, pooled."""
    tasks, states = set(), []
    for path in paths:
        meta, more = label_file.read_states(path)
        tasks.add(str(meta.get("task")))
        states += more
    return tasks, states


def references(states: list[dict], fit_states: list[dict]) -> dict:
    """The ranking figures (`ranking_stats.metrics`) of the chunk-end references on `states`; the probe
    only when `fit_states` is not empty."""
    lacking = [s["name"] for s in states if s["chunk_shaped"] is None or not s["chunk_end"]]
    if lacking:
        raise ValueError(f"{len(lacking)} states store no chunk-end labels (first: {lacking[0]}); relabel with this ranking.py")
    out = {"chunk-end shaped reward": ranking_stats.metrics(states, "chunk_shaped")}
    if fit_states:
        probe_scores(fit_states, states)
        out["chunk-end probe"] = ranking_stats.metrics(states, "probe")
    return out


def report(path: str) -> None:
    rows = ranking_report.rows_of_kind(path, "chunk_reference")
    print("| task | labels | probe fit on | reference score | states (mixed) | AUC vs success | top-1 minus mean, points |\n|---|---|---|---|---|---|---|")
    for r in rows:
        files = ", ".join(pathlib.Path(p).name for p in r["labels"])
        fit = ", ".join(pathlib.Path(p).name for p in r["fit"]) or "-"
        for name, m in r["references"].items():
            print(f"| {r['task']} | {files} | {fit if name == 'chunk-end probe' else '-'} | {name} | {m['states']} ({m['mixed_states']}) | "
                  f"{ranking_report.interval(m['auc'], m['auc_ci95'])} | {ranking_report.points_interval(m['top1_minus_mean_points'], m['top1_minus_mean_ci95'])} |")


def main() -> None:
    if ranking_report.report_command("chunk_reference.py", report):
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--labels", required=True, nargs="+", help="label files scored (the reported seeds; states pooled)")
    parser.add_argument("--fit", nargs="*", default=[], help="label files the probe is fit on (tuning seeds, apart from --labels)")
    parser.add_argument("--out", help="append the JSON line here")
    args = parser.parse_args()
    overlap = {pathlib.Path(p).resolve() for p in args.labels} & {pathlib.Path(p).resolve() for p in args.fit}
    if overlap:
        raise SystemExit(f"--fit and --labels share {sorted(str(p) for p in overlap)}: fit the probe on other seeds")
    tasks, states = load(args.labels)
    fit_tasks, fit_states = load(args.fit)
    if len(tasks | fit_tasks) != 1:
        raise SystemExit(f"the label files mix tasks {sorted(tasks | fit_tasks)}")
    try:
        refs = references(states, fit_states)
    except ValueError as e:
        raise SystemExit(f"{args.labels + args.fit}: {e}") from None
    ranking_report.emit({"kind": "chunk_reference", "task": tasks.pop(), "labels": args.labels, "fit": args.fit, "references": refs}, args.out)


if __name__ == "__main__":
    main()

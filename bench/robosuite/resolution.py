"""Does the world model tell one state's candidates apart? (issue 18)

Steering has to rank B candidates drawn at the same state, which differ by millimetres. This
measures whether the imagination resolves those differences at all, on chunk labels that store
where each candidate's chunk left the robot and the object (`ranking.py label` writes
`chunk_end/*`; `chunk_shaped` is the shaped reward there).

Every candidate is imagined with the bundle's own network (rebuilt in PyTorch from its
safetensors by bench/pytorch/side_by_side.py, checked there against the real server) from the
one-frame posterior, and the imagined feature after the label file's executed steps is taken.
Ridge probes are fitted on the `--fit` files' states and evaluated on the `--eval` files'
(the ridge strength chosen by 5-fold cross-validation over the fit states):

- `pooled`: features to targets across states and candidates (R^2 over all), as `lps gates`;
- `within`: features and targets centred per state, then fitted: R^2 of the within-state
  differences, the part steering needs. Beside it, the same probe from the executed actions
  alone (their sum per dimension: what a model that ignores the image could know);
- for the chunk-end shaped reward, also the per-state Spearman of the within probe's
  prediction with the truth and its top-1 gain (chunk reward of the top-predicted candidate
  minus the mean), beside the bundle's own plan score on the same states.

Targets: end-effector position, object position, gripper opening (robot0_gripper_qpos), and
the chunk-end shaped reward. One JSON line (`--out` appends it).

  python resolution.py --bundle DIR --fit chunk-7000.hdf5 --eval chunk-7100.hdf5 --out results.jsonl
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import h5py
import numpy as np
import torch

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "bench" / "pytorch"))
import diagnose_ranking  # noqa: E402
import label_file  # noqa: E402
import ranking_report  # noqa: E402
import ranking_stats  # noqa: E402
import side_by_side  # noqa: E402

OBJECT_KEYS = ("cube_pos", "Can_pos")
RIDGE_GRID = (1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)


def imagine(net, states: list[dict], execute: int) -> None:
    """Adds `feat` (the imagined feature after `execute` steps, `[C, F]`) and `score` (the
    bundle's plan score, as the server computes it) to every state."""
    with torch.inference_mode():
        for s in states:
            feat = diagnose_ranking.imagined(net, s)
            h = feat.shape[1]
            s["feat"] = feat[:, min(execute, h) - 1].numpy().astype(np.float64)
            values = net.value(feat)
            weights = torch.tensor([net.config["plan_discount"] ** (h - k) for k in range(1, h + 1)])
            s["score"] = ((values * weights).sum(-1) / weights.sum()).numpy().astype(np.float64)
            s["action_sum"] = s["plans"][:, :execute].sum(1).astype(np.float64)


def targets(s: dict) -> dict[str, np.ndarray]:
    """The chunk-end truths of a state's candidates, `[C, D]` each."""
    ends = s["chunk_end"]
    out = {"eef": ends["robot0_eef_pos"], "gripper": ends["robot0_gripper_qpos"], "reward": s["chunk_shaped"][:, None]}
    for k in OBJECT_KEYS:
        if k in ends:
            out["object"] = ends[k]
    return out


def ridge_fit(x: np.ndarray, y: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ridge on standardized features: (mean, std, weights, intercept)."""
    mu, sd = x.mean(0), x.std(0) + 1e-6
    xs = (x - mu) / sd
    w = np.linalg.solve(xs.T @ xs + lam * len(xs) * np.eye(xs.shape[1]) / 100.0, xs.T @ (y - y.mean(0)))
    return mu, sd, w, y.mean(0)


def ridge_predict(model, x: np.ndarray) -> np.ndarray:
    mu, sd, w, b = model
    return ((x - mu) / sd) @ w + b


def r2(y: np.ndarray, p: np.ndarray) -> float:
    """R^2 over all entries of `y` (each column centred on its own mean)."""
    ss = ((y - y.mean(0)) ** 2).sum()
    return float(1.0 - ((y - p) ** 2).sum() / ss) if ss > 0 else float("nan")


def centred(states: list[dict], feature: str, target: str | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-state centred features (and target), stacked over states."""
    xs = np.concatenate([s[feature] - s[feature].mean(0) for s in states])
    if target is None:
        return xs, None
    ys = np.concatenate([targets(s)[target] - targets(s)[target].mean(0) for s in states])
    return xs, ys


def choose_lambda(states: list[dict], feature: str, target: str, within: bool) -> float:
    """The ridge strength of RIDGE_GRID with the best 5-fold (over states) R^2."""
    folds = np.arange(len(states)) % 5
    best, best_lam = -np.inf, RIDGE_GRID[0]
    for lam in RIDGE_GRID:
        ys, ps = [], []
        for f in range(5):
            fit = [s for s, g in zip(states, folds) if g != f]
            held = [s for s, g in zip(states, folds) if g == f]
            if not fit or not held:
                continue
            x, y = stack(fit, feature, target, within)
            xh, yh = stack(held, feature, target, within)
            ys.append(yh)
            ps.append(ridge_predict(ridge_fit(x, y, lam), xh))
        score = r2(np.concatenate(ys), np.concatenate(ps))
        if score > best:
            best, best_lam = score, lam
    return best_lam


def stack(states: list[dict], feature: str, target: str, within: bool) -> tuple[np.ndarray, np.ndarray]:
    if within:
        return centred(states, feature, target)
    return np.concatenate([s[feature] for s in states]), np.concatenate([targets(s)[target] for s in states])


def probe(fit: list[dict], held: list[dict], feature: str, target: str, within: bool) -> dict:
    lam = choose_lambda(fit, feature, target, within)
    model = ridge_fit(*stack(fit, feature, target, within), lam)
    x, y = stack(held, feature, target, within)
    p = ridge_predict(model, x)
    out = {"r2": round(r2(y, p), 4), "ridge": lam}
    if within:
        # Spread of the truth between one state's candidates and the probe's error on it (RMS
        # over candidates and dimensions, in the target's units).
        out["truth_within_rms"] = round(float(np.sqrt((y**2).mean())), 5)
        out["error_within_rms"] = round(float(np.sqrt(((y - p) ** 2).mean())), 5)
    return out, model


def ranking_by(states: list[dict], key: str) -> dict:
    m = ranking_stats.chunk_metrics(states, key)
    return {k: m[k] for k in ("chunk_states", "spearman_chunk", "spearman_chunk_ci95", "chunk_top1_minus_mean", "chunk_top1_minus_mean_ci95")}


def read(paths: list[str]) -> tuple[list[dict], int]:
    states, executes = [], set()
    for path in paths:
        with h5py.File(path, "r") as f:
            executes.add(int(f.attrs["execute"]))
        more = label_file.read_states(path)[1]
        missing = [s["name"] for s in more if "robot0_eef_pos" not in s["chunk_end"] or s["chunk_shaped"] is None]
        if missing:
            raise SystemExit(f"{path}: states {missing[:3]} store no chunk-end positions (label them again with this ranking.py)")
        states += more
    if len(executes) != 1:
        raise SystemExit(f"{paths} were labelled with different --execute {sorted(executes)}")
    return states, executes.pop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bundle", required=True)
    parser.add_argument("--name", help="the bundle's name in the results (default: its directory's)")
    parser.add_argument("--fit", required=True, nargs="+", help="chunk label files the probes are fitted on (tuning seeds)")
    parser.add_argument("--eval", required=True, nargs="+", help="chunk label files they are evaluated on (reported seeds)")
    parser.add_argument("--out")
    parser.add_argument("--stoch", choices=("mode", "probs"), default="mode",
                        help="imagine with the stochastic state's mode (what lps serves) or its class probabilities (an experiment)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    net = side_by_side.Network(pathlib.Path(args.bundle))
    net.stoch = args.stoch
    fit, execute = read(args.fit)
    held, execute_held = read(args.eval)
    if execute != execute_held:
        raise SystemExit(f"the fit files executed {execute} steps per chunk, the eval files {execute_held}")
    imagine(net, fit + held, execute)
    line = {"kind": "resolution", "bundle": args.name or pathlib.Path(args.bundle).name, "stoch": args.stoch, "fit": args.fit, "eval": args.eval,
            "fit_states": len(fit), "eval_states": len(held), "execute": execute, "targets": {}}
    for target in ("eef", "object", "gripper", "reward"):
        pooled, _ = probe(fit, held, "feat", target, within=False)
        within, model = probe(fit, held, "feat", target, within=True)
        actions, _ = probe(fit, held, "action_sum", target, within=True)
        line["targets"][target] = {"pooled": pooled, "within": within, "within_from_actions": actions}
        if target == "reward":
            for s in held:
                s["probe"] = ridge_predict(model, s["feat"] - s["feat"].mean(0))[:, 0]
    line["ranking"] = {"bundle_score": ranking_by(held, "score"), "reward_probe": ranking_by(held, "probe")}
    ranking_report.emit(line, args.out)


if __name__ == "__main__":
    main()

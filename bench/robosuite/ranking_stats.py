"""The statistics of the ranking metric (issue 18): how well a bundle's scores of one state's
candidates order their true outcomes, averaged over states with bootstrap intervals.

Per state: the AUC of score against success (states with mixed outcomes only), the success of
the top-scored candidate minus the mean (points), Spearman with a return; over states: means,
95% bootstrap intervals, sign-flip permutation p-values of paired differences; the fallback and
similarity-threshold curves of a served confidence; and the label-noise ceiling of candidates
carried on more than once. Pure numpy: `ranking.py`, `chunk_reference.py`, `resolution.py` and
the tests read them.
"""

from __future__ import annotations

import numpy as np


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 with ties given their mean rank."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    sorted_x = x[order]
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and sorted_x[j + 1] == sorted_x[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0
        i = j + 1
    return ranks


def auc(scores: np.ndarray, success: np.ndarray) -> float:
    """P(score of a success > score of a failure), ties counting half (Mann-Whitney U / n1 n0)."""
    pos, neg = scores[success > 0], scores[success <= 0]
    greater = (pos[:, None] > neg[None, :]).sum()
    ties = (pos[:, None] == neg[None, :]).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def concordance(scores: np.ndarray, rates: np.ndarray) -> float:
    """P(score of the candidate with the higher success rate > the other's), over candidate pairs
    whose rates differ, ties in score counting half (Harrell's C; the AUC when rates are 0 / 1)."""
    higher = rates[:, None] > rates[None, :]
    if not higher.any():
        raise ValueError("every candidate has the same success rate")
    greater = (scores[:, None] > scores[None, :]) & higher
    ties = (scores[:, None] == scores[None, :]) & higher
    return float((greater.sum() + 0.5 * ties.sum()) / higher.sum())


def rate_metrics(states: list[dict], key: str, seed: int = 0) -> dict:
    """Against each candidate's success rate over its R continuations (labels made with
    `--continuations R`; less noisy than one run's success): the concordance of `key`'s scores
    with it on states whose rates differ, and the top-scored candidate's rate minus the mean, in
    points. Empty when no state carries `success_runs`."""
    rng = np.random.default_rng(seed)
    rated = [s for s in states if s.get("success_runs") is not None]
    varied = [s for s in rated if np.ptp(s["success_runs"].mean(1)) > 0]
    if not rated:
        return {}
    c = [concordance(s[key], s["success_runs"].mean(1)) for s in varied]
    gains = [top_gain(s[key], s["success_runs"].mean(1)) for s in varied]
    mean = lambda v: round(float(np.mean(v)), 4) if v else None  # noqa: E731
    return {"rate_states": len(varied), "rate_concordance": mean(c), "rate_concordance_ci95": bootstrap(c, rng),
            "rate_top1_minus_mean_points": mean(gains), "rate_top1_minus_mean_ci95": bootstrap(gains, rng)}


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = average_ranks(a), average_ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denom = np.sqrt((ra**2).sum() * (rb**2).sum())
    return float((ra * rb).sum() / denom) if denom > 0 else 0.0


def is_mixed(success: np.ndarray) -> bool:
    """Whether a state's candidates disagree on success (some succeed, some fail): only such
    states say anything about how success is ranked."""
    return bool(0 < success.sum() < len(success))


def top_gain(scores: np.ndarray, success: np.ndarray) -> float:
    """Success of the top-scored candidate (ties: their mean) minus the mean success, in points."""
    top = scores == scores.max()
    return float(100.0 * (success[top].mean() - success.mean()))


def bootstrap(values: list[float], rng: np.random.Generator, rounds: int = 2000) -> list[float]:
    if not values:
        return [None, None]
    v = np.asarray(values)
    means = v[rng.integers(0, len(v), size=(rounds, len(v)))].mean(1)
    return [round(float(np.percentile(means, 2.5)), 4), round(float(np.percentile(means, 97.5)), 4)]


def chunk_metrics(states: list[dict], key: str, seed: int = 0) -> dict:
    """Against the shaped reward where each candidate's chunk ends (labels that store it; no DP
    noise after the chunk): Spearman per state whose chunk rewards differ, and the chunk reward
    of the top-scored candidate minus the mean, in reward units (the headroom oracle's criterion)."""
    rng = np.random.default_rng(seed)
    varied = [s for s in states if s.get("chunk_shaped") is not None and np.ptp(s["chunk_shaped"]) > 0]
    rhos = [spearman(s[key], s["chunk_shaped"]) for s in varied]
    gains = [float(s["chunk_shaped"][s[key] == s[key].max()].mean() - s["chunk_shaped"].mean()) for s in varied]
    mean = lambda v: round(float(np.mean(v)), 4) if v else None  # noqa: E731
    return {"chunk_states": len(varied), "spearman_chunk": mean(rhos), "spearman_chunk_ci95": bootstrap(rhos, rng),
            "chunk_top1_minus_mean": mean(gains), "chunk_top1_minus_mean_ci95": bootstrap(gains, rng)}


FALLBACK_THRESHOLDS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5)


def fallback_metrics(states: list[dict], key: str, confidence: str, seed: int = 0, thresholds=FALLBACK_THRESHOLDS, name: str = "margin",
                     curve_key: str = "fallback_curve", with_gains: bool = True) -> dict:
    """Knowing when not to steer (issue 23), on the chunk-end reward: per state, steering's gain
    over the base policy (the chunk reward of the top-scored candidate minus that of candidate 0,
    the base policy's own first sample); the Spearman, across states, of the server's relative
    margin (`confidence`) with that gain (> 0: the signal knows when steering helps); and for
    each threshold t the mean gain of steering with fallback (candidate 0 when the margin is
    below t), beside the fallback rate. t = 0 is steering blindly. ``name`` and ``curve_key``
    name the signal's keys; ``with_gains`` adds the gain summary (once per ranking line)."""
    rng = np.random.default_rng(seed)
    usable = [s for s in states if s.get("chunk_shaped") is not None and confidence in s]
    if not usable:
        return {}
    gains = np.array([float(s["chunk_shaped"][s[key] == s[key].max()].mean() - s["chunk_shaped"][0]) for s in usable])
    margins = np.array([float(s[confidence]) for s in usable])
    curve = []
    for t in thresholds:
        kept = np.where(margins < t, 0.0, gains)
        curve.append({"threshold": t, "fallback_rate": round(float((margins < t).mean()), 4),
                      "gain_vs_base": round(float(kept.mean()), 5), "gain_vs_base_ci95": bootstrap(list(kept), rng)})
    hurt = gains < 0
    block = {f"{name}_spearman_with_gain": round(spearman(margins, gains), 4),
             f"{name}_when_steering_hurts": round(float(margins[hurt].mean()), 4) if hurt.any() else None,
             f"{name}_when_steering_helps": round(float(margins[gains > 0].mean()), 4) if (gains > 0).any() else None,
             curve_key: curve}
    if not with_gains:
        return block
    return {"fallback_states": len(usable), "steer_gain_vs_base": round(float(gains.mean()), 5),
            "steer_hurts_share": round(float(hurt.mean()), 4), **block}


SIMILARITY_THRESHOLDS = (-1.0, 0.5, 0.6, 0.65, 0.7, 0.75, 0.8)


def similarity_fallback(states: list[dict], key: str) -> dict:
    """The same for the data similarity (a bundle with a data bank): fall back to candidate 0
    when the chosen plan's similarity to the data is below t, at fixed thresholds (-1: never)."""
    if not any("data_similarity" in s for s in states):
        return {}
    return fallback_metrics(states, key, "data_similarity", thresholds=SIMILARITY_THRESHOLDS, name="similarity",
                            curve_key="similarity_fallback_curve", with_gains=False)


def metrics(states: list[dict], key: str, seed: int = 0) -> dict:
    """The three figures of `key`'s scores over `states` (each with success, shaped, and key)."""
    rng = np.random.default_rng(seed)
    mixed = [s for s in states if is_mixed(s["success"])]
    varied = [s for s in states if np.ptp(s["shaped"]) > 0]
    aucs = [auc(s[key], s["success"]) for s in mixed]
    gains = [top_gain(s[key], s["success"]) for s in mixed]
    rhos = [spearman(s[key], s["shaped"]) for s in varied]
    mean = lambda v: round(float(np.mean(v)), 4) if v else None  # noqa: E731
    return {
        "states": len(states), "mixed_states": len(mixed), "varied_states": len(varied),
        "auc": mean(aucs), "auc_ci95": bootstrap(aucs, rng),
        "top1_minus_mean_points": mean(gains), "top1_minus_mean_ci95": bootstrap(gains, rng),
        "top1_minus_mean_all_states_points": round(float(sum(gains) / len(states)), 3) if states else None,
        "spearman_shaped": mean(rhos), "spearman_shaped_ci95": bootstrap(rhos, rng),
    }


def split_by_step(steps: list, items: list, figures) -> dict:
    """Where in the episode a figure holds: `figures(the items taken at t)` per step t, keyed
    `str(t)` (`steps[i]` is item i's step, None where unknown); `{}` when the items were taken at
    fewer than two known steps."""
    known = sorted({t for t in steps if t is not None})
    if len(known) < 2:
        return {}
    return {str(t): figures([x for x, at in zip(items, steps) if at == t]) for t in known}


def step_metrics(states: list[dict], key: str) -> dict:
    """The success figures of `metrics` per step `t` the states were taken at (`split_by_step`)."""
    keep = ("states", "mixed_states", "auc", "auc_ci95", "top1_minus_mean_points", "top1_minus_mean_ci95")
    return split_by_step([s.get("t") for s in states], states, lambda taken: {k: v for k, v in metrics(taken, key).items() if k in keep})


def sign_flip_p(diff: np.ndarray, rng: np.random.Generator, rounds: int = 20000) -> tuple[float, float]:
    """Sign-flip permutation p-values of paired differences' mean (the pairing unit is a state):
    two-sided, and one-sided that the mean is greater than zero."""
    flips = rng.choice([-1.0, 1.0], size=(rounds, len(diff)))
    means = (flips * diff).mean(1)
    two = float(((np.abs(means) >= abs(diff.mean()) - 1e-12).sum() + 1) / (rounds + 1))
    greater = float(((means >= diff.mean() - 1e-12).sum() + 1) / (rounds + 1))
    return two, greater


def noise_figures(runs: list[np.ndarray], seed: int = 0) -> dict:
    """Label noise of states whose candidates were each carried on R times (`runs`: per state
    `[C, R]` outcomes): the best AUC any ranker of candidates reaches against one run (each run
    scored by the candidate's success rate over the other R - 1 runs; states mixed in that run)
    and the intraclass correlation ICC(1) of outcomes within a candidate (states with mixed
    outcomes): 1 = the candidate decides the outcome, 0 = the DP's noise after it does."""
    rng = np.random.default_rng(seed)
    ceiling, iccs = [], []
    for x in runs:
        # Files labelled with different C or R pool: each state by its own shape.
        c, r = x.shape
        for held in range(r):
            if 0 < x[:, held].sum() < c:
                ceiling.append(auc(np.delete(x, held, axis=1).mean(1), x[:, held]))
        if 0 < x.sum() < x.size:
            msb = r * np.var(x.mean(1), ddof=1)
            msw = np.mean(np.var(x, axis=1, ddof=1))
            iccs.append(float((msb - msw) / (msb + (r - 1) * msw)))
    mean = lambda v: round(float(np.mean(v)), 4) if v else None  # noqa: E731
    span = lambda v: v[0] if len(v) == 1 else f"{v[0]}-{v[-1]}"  # noqa: E731
    return {"states": len(runs), "candidates": span(sorted({x.shape[0] for x in runs})),
            "continuations": span(sorted({x.shape[1] for x in runs})), "mixed_states": len(iccs),
            "ceiling_auc": mean(ceiling), "ceiling_auc_ci95": bootstrap(ceiling, rng),
            "icc": mean(iccs), "icc_ci95": bootstrap(iccs, rng), "success_rate": round(float(np.mean([x.mean() for x in runs])), 4)}

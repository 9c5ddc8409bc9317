"""Results of the ranking metric (issue 18): one JSON line per result (`emit`) and the Markdown
tables of a results file (`report`, what BENCHMARKS.md quotes), headroom runs pooled per
configuration among them.
"""

from __future__ import annotations

import json
import pathlib
import sys


def emit(line: dict, out: str | None) -> None:
    """Prints one result line as JSON and appends it to `out` when given."""
    text = json.dumps(line)
    print(text)
    if out:
        with open(out, "a") as f:
            f.write(text + "\n")


def rows_of_kind(path: str, kind: str) -> list[dict]:
    """The JSON lines of a results file whose `kind` is `kind`; exits naming the file if none is."""
    rows = [json.loads(line) for line in open(path) if line.strip()]
    rows = [r for r in rows if r.get("kind") == kind]
    if not rows:
        raise SystemExit(f"{path} holds no {kind} lines")
    return rows


def report_command(script: str, report) -> bool:
    """`SCRIPT report RESULTS.jsonl` on the command line: prints `report(RESULTS.jsonl)` and says
    so (True); any other command line is the script's own (False)."""
    if len(sys.argv) < 2 or sys.argv[1] != "report":
        return False
    if len(sys.argv) != 3:
        raise SystemExit(f"usage: {script} report RESULTS.jsonl")
    report(sys.argv[2])
    return True


def interval(value: float | None, ci: list) -> str:
    """A figure with its 95% interval, three decimals ("-" when there is none)."""
    return "-" if value is None else f"{value:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def points_interval(value: float | None, ci: list) -> str:
    """A signed difference in points with its 95% interval ("-" when there is none)."""
    return "-" if value is None else f"{value:+.1f} [{ci[0]:+.1f}, {ci[1]:+.1f}]"


def headroom_pairs(headroom: list[dict]) -> dict:
    """Headroom runs pooled per (task, policy, lookahead, B), paired on the same initial states
    (runs of one configuration over different episodes add up; a greedy and a lookahead oracle
    never mix): success rates in points, the oracle's wins and losses against the DP and the
    exact one-sided McNemar p that the oracle is no better."""
    from closed_loop import one_sided_mcnemar

    pooled: dict = {}
    for r in headroom:
        for b, v in r["oracle"].items():
            key = (r["task"], r["policy"], r.get("lookahead", 0), b)
            dp_o, or_o = pooled.get(key, ([], []))
            pooled[key] = (dp_o + r["dp_outcomes"], or_o + v["outcomes"])
    out = {}
    for key, (dp_o, or_o) in pooled.items():
        won = sum(1 for d, o in zip(dp_o, or_o) if o and not d)
        lost = sum(1 for d, o in zip(dp_o, or_o) if d and not o)
        out[key] = {"pairs": len(dp_o), "dp": 100 * sum(dp_o) / len(dp_o), "oracle": 100 * sum(or_o) / len(or_o), "won": won, "lost": lost,
                    "p": one_sided_mcnemar(won, lost)}
    return out


def report(args) -> None:
    rows = [json.loads(l) for l in open(args.results) if l.strip()]
    ranking = [r for r in rows if r.get("kind") == "ranking"]
    headroom = [r for r in rows if r.get("kind") == "headroom"]
    if headroom:
        print("| task | policy | episodes (seed) | DP success | oracle success by B | lookahead |\n|---|---|---|---|---|---|")
        for r in headroom:
            oracle = ", ".join(f"B={b}: {100 * v['success']:.0f}%" for b, v in r["oracle"].items())
            first = r.get("first_episode", 0)
            episodes = f"{r['episodes']} ({r['seed']}{f', from episode {first}' if first else ''})"
            print(f"| {r['task']} | {r['policy']} | {episodes} | {100 * r['dp_success']:.0f}% | {oracle} | {r['lookahead']} |")
        print()
        print("| task | policy | lookahead | B | pairs | DP | oracle | oracle won / lost | one-sided McNemar p |\n|---|---|---|---|---|---|---|---|---|")
        for (task, policy, lookahead, b), v in headroom_pairs(headroom).items():
            print(f"| {task} | {policy} | {lookahead} | {b} | {v['pairs']} | {v['dp']:.0f}% | {v['oracle']:.0f}% | {v['won']} / {v['lost']} | {v['p']:.3f} |")
        print()
    noise_rows = [r for r in rows if r.get("kind") == "label_noise"]
    if noise_rows:
        # How much of a single-continuation success label is the candidate (ICC) and the best AUC
        # any ranker of candidates reaches against it (success rate over the other runs).
        print("| labels | states (mixed) | candidates x continuations | success | ICC of outcomes within a candidate | ceiling AUC against one run |\n|---|---|---|---|---|---|")
        for r in noise_rows:
            files = ", ".join(pathlib.Path(p).name for p in r["labels"])
            parts = [("", r)] + [(f", step {t}", v) for t, v in r.get("by_step", {}).items()]
            for at, v in parts:
                print(f"| {files}{at} | {v['states']} ({v['mixed_states']}) | {v['candidates']} x {v['continuations']} | {100 * v['success_rate']:.0f}% | "
                      f"{interval(v['icc'], v['icc_ci95'])} | {interval(v['ceiling_auc'], v['ceiling_auc_ci95'])} |")
        print()
    gates = [r for r in rows if r.get("kind") == "gates"]
    if gates:
        print("| task | bundle | windows | open-loop MSE (copy-last-frame) | shuffled / true actions | probe R^2 eef, object | shift penalty at amplitude 0.1 / 0.5 / 1.0 |")
        print("|---|---|---|---|---|---|---|")
        for r in gates:
            g = r["gates"]
            pen = dict((round(a, 2), p) for a, p in g["shift_penalty"])
            r2 = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
            print(f"| {r['task']} | {r['bundle']} | {g['windows']} | {g['model_mse']:.5f} ({g['copy_last_mse']:.5f}) | {g['shuffle_ratio']:.3f} | "
                  f"{r2(g['probe_eef_r2'])}, {r2(g['probe_object_r2'])} | {pen.get(0.1, 0):.4f} / {pen.get(0.5, 0):.4f} / {pen.get(1.0, 0):.4f} |")
        print()
    chunked = [r for r in ranking if r.get("spearman_chunk") is not None]
    if chunked:
        # Against the deterministic chunk-end shaped reward (the headroom oracle's criterion).
        print("| task | bundle | label seed | states (chunk rewards differ) | Spearman with chunk-end shaped reward | chunk reward of top-1 minus mean |")
        print("|---|---|---|---|---|---|")
        for r in chunked:
            name = r["bundle"] + (f" (+{r['history_steps']} history steps)" if r.get("history_steps") else "")
            print(f"| {r['task']} | {name} | {', '.join(str(x) for x in r['label_seeds'])} | {r['chunk_states']} | "
                  f"{interval(r['spearman_chunk'], r['spearman_chunk_ci95'])} | {interval(r['chunk_top1_minus_mean'], r['chunk_top1_minus_mean_ci95'])} |")
        print()
    resolved = [r for r in rows if r.get("kind") == "resolution"]
    if resolved:
        # resolution.py: probes of the imagined chunk-end state (fit on the tuning seed,
        # evaluated on the reported one); `within` = differences between one state's candidates.
        def probed(r: dict) -> str:
            """The bundle, how its imagination read the stochastic state, and the eval labels."""
            files = ", ".join(pathlib.Path(p).stem for p in r["eval"])
            return f"{r['bundle']} | {r.get('stoch', 'mode')} | {files}"

        print("| bundle | stochastic state | evaluated on | target | R^2 pooled | R^2 within a state (imagined) | R^2 within a state (executed actions only) | spread within a state / probe error (RMS) |")
        print("|---|---|---|---|---|---|---|---|")
        for r in resolved:
            for target, t in r["targets"].items():
                w = t["within"]
                print(f"| {probed(r)} | {target} | {t['pooled']['r2']:.3f} | {w['r2']:.3f} | {t['within_from_actions']['r2']:.3f} | "
                      f"{w['truth_within_rms']:.4f} / {w['error_within_rms']:.4f} |")
        print()
        print("| bundle | stochastic state | evaluated on | eval states | ranker | Spearman with chunk-end shaped reward | chunk reward of top-1 minus mean |\n|---|---|---|---|---|---|---|")
        for r in resolved:
            for ranker, m in (("the bundle's plan score", r["ranking"]["bundle_score"]), ("linear probe of the imagined state (fit on the other seed)", r["ranking"]["reward_probe"])):
                print(f"| {probed(r)} | {m['chunk_states']} | {ranker} | {interval(m['spearman_chunk'], m['spearman_chunk_ci95'])} | "
                      f"{interval(m['chunk_top1_minus_mean'], m['chunk_top1_minus_mean_ci95'])} |")
        print()
    for r in (r for r in rows if r.get("kind") == "choice"):
        means = ", ".join(f"{b} {v:.3f}" for b, v in r["mean_auc"].items())
        print(f"Chosen by {r['by']} ({', '.join(map(str, r['seeds']))}): **{r['chosen']}** (of {means}).\n")
    pairs = [r for r in rows if r.get("kind") == "paired"]
    if pairs:
        print("| B against A | labels | states (chunk rewards differ) | Spearman B - A (p) | top-1 chunk reward B - A (p) "
              "| mixed states | AUC B - A (p, B better) | top-1 success B - A, points (p, B better) |\n|---|---|---|---|---|---|---|---|")
        for r in pairs:
            files = ", ".join(pathlib.Path(p).name for p in r["labels"])
            cell = lambda name, fmt: ("-" if f"{name}_b_minus_a" not in r else  # noqa: E731
                                      f"{fmt(r[f'{name}_b_minus_a'], r[f'{name}_b_minus_a_ci95'])} ({r[f'{name}_p_' + side[name]]:.3f})")
            side = {"spearman_chunk": "two_sided", "chunk_top1_minus_mean": "two_sided", "auc": "b_greater", "top1_points": "b_greater"}
            print(f"| {r['b']} against {r['a']} | {files} | {r['states']} | {cell('spearman_chunk', interval)} | "
                  f"{cell('chunk_top1_minus_mean', interval)} | {r.get('mixed_states', '-')} | {cell('auc', interval)} | {cell('top1_points', points_interval)} |")
        print()
    if ranking:
        print("| task | bundle | label seed | states (mixed) | AUC score vs success | top-1 minus mean, points | Spearman with shaped return | shaped return as score: AUC, top-1 gain |")
        print("|---|---|---|---|---|---|---|---|")
        for r in ranking:
            ref = r["reference_shaped_return"]
            reference = "-" if ref["auc"] is None else "{:.3f}, {:+.1f}".format(ref["auc"], ref["top1_minus_mean_points"])
            name = r["bundle"] + (f" (+{r['history_steps']} history steps)" if r.get("history_steps") else "")
            print(f"| {r['task']} | {name} | {', '.join(str(x) for x in r['label_seeds'])} | {r['states']} ({r['mixed_states']}) | {interval(r['auc'], r['auc_ci95'])} | "
                  f"{points_interval(r['top1_minus_mean_points'], r['top1_minus_mean_ci95'])} | {interval(r['spearman_shaped'], r['spearman_shaped_ci95'])} | {reference} |")
        rated = [r for r in ranking if r.get("rate_states")]
        if rated:
            # Against each candidate's success rate over its continuations (noise labels).
            print()
            print("| task | bundle | label seed | states (rates differ) | concordance with success rate | top-1 rate minus mean, points |\n|---|---|---|---|---|---|")
            for r in rated:
                print(f"| {r['task']} | {r['bundle']} | {', '.join(str(x) for x in r['label_seeds'])} | {r['rate_states']} | "
                      f"{interval(r['rate_concordance'], r['rate_concordance_ci95'])} | {points_interval(r['rate_top1_minus_mean_points'], r['rate_top1_minus_mean_ci95'])} |")
        stepped = [r for r in ranking if r.get("by_step")]
        if stepped:
            print()
            print("| task | bundle | label seed | step t | states (mixed) | AUC score vs success | top-1 minus mean, points |\n|---|---|---|---|---|---|---|")
            for r in stepped:
                for t, v in r["by_step"].items():
                    print(f"| {r['task']} | {r['bundle']} | {', '.join(str(x) for x in r['label_seeds'])} | {t} | {v['states']} ({v['mixed_states']}) | "
                          f"{interval(v['auc'], v['auc_ci95'])} | {points_interval(v['top1_minus_mean_points'], v['top1_minus_mean_ci95'])} |")

"""How many paired episodes a closed-loop comparison needs (issue 18, stated before running).

For a one-sided exact McNemar test at level alpha: among n paired episodes, each pair is won
by the steered arm with probability p_win, lost with p_loss, tied otherwise; the test conditions
on the D discordant pairs and rejects when the wins W satisfy P(Binomial(D, 1/2) >= W) <= alpha.
Power is computed exactly by summing over D and W. Prints the smallest n (in steps of 10)
reaching the target power for each assumed (p_win, p_loss); with `--pairs N... --win P --loss Q`,
the power at those n for that one effect instead (a test's power, said before it runs).

  python power.py --alpha 0.05 --power 0.8
  python power.py --pairs 14 20 29 40 50 --win 0.25 --loss 0.05
"""

from __future__ import annotations

import argparse
from math import exp, lgamma, log, log1p


def binomial_pmf(k: int, n: int, p: float) -> float:
    """P(Binomial(n, p) = k), in log space so that n in the thousands does not overflow a float."""
    if p <= 0.0 or p >= 1.0:
        return float(k == (n if p >= 1.0 else 0))
    return exp(lgamma(n + 1) - lgamma(k + 1) - lgamma(n - k + 1) + k * log(p) + (n - k) * log1p(-p))


def power(n: int, p_win: float, p_loss: float, alpha: float) -> float:
    p_disc = p_win + p_loss
    q = p_win / p_disc
    total = 0.0
    for d in range(n + 1):
        pd = binomial_pmf(d, n, p_disc)
        if pd < 1e-12:
            continue
        # the smallest W that rejects: P(Bin(d, 1/2) >= W) <= alpha
        tail, critical = 0.0, d + 1
        for w in range(d, -1, -1):
            tail += binomial_pmf(w, d, 0.5)
            if tail > alpha:
                break
            critical = w
        total += pd * sum(binomial_pmf(w, d, q) for w in range(critical, d + 1))
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--power", type=float, default=0.8)
    parser.add_argument("--pairs", type=int, nargs="+", help="print the power at these numbers of pairs (with --win and --loss)")
    parser.add_argument("--win", type=float, help="P(the steered arm wins a pair), with --pairs")
    parser.add_argument("--loss", type=float, help="P(it loses a pair), with --pairs")
    args = parser.parse_args()
    if args.pairs:
        if args.win is None or args.loss is None or not 0 < args.win + args.loss <= 1:
            parser.error("--pairs needs --win and --loss, with 0 < win + loss <= 1")
        print(f"| pairs | power at P(win) {args.win}, P(loss) {args.loss}, one-sided alpha {args.alpha} |\n|---|---|")
        for n in args.pairs:
            print(f"| {n} | {power(n, args.win, args.loss, args.alpha):.0%} |")
        return
    print(f"| effect (points) | P(win) | P(loss) | pairs for {args.power:.0%} power at one-sided alpha {args.alpha} |\n|---|---|---|---|")
    for p_win, p_loss in [(0.15, 0.05), (0.125, 0.025), (0.20, 0.10), (0.10, 0.04), (0.08, 0.02)]:
        n = next((n for n in range(10, 1001, 10) if power(n, p_win, p_loss, args.alpha) >= args.power), None)
        print(f"| {100 * (p_win - p_loss):+.0f} | {p_win:.3f} | {p_loss:.3f} | {n if n else '> 1000'} |")


if __name__ == "__main__":
    main()

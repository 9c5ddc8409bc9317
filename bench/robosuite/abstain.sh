#!/usr/bin/env bash
# Issue 23, item 3 in the closed loop: steering with fallback against the base policy and against
# steering blindly, on closed_loop.sh's 200 paired episodes (seeds 8000, 8100). The bundle is the
# closed loop's (bundles/lift-panda-small-ol); where its answer says `fallback` (relative margin
# of the best plan over the median below T, `lps serve --fallback-below T`), the arm runs the
# DP's own first sample, as the DP alone would.
#   bash bench/robosuite/abstain.sh [--out DIR] [--results FILE]
# Needs closed_loop.sh's DP and LPS-DP arms (DIR/closed-loop) and the ninth pass's ranking
# results (bench/robosuite/results/imagined-2026-12-18.jsonl). Stated before the run:
# - T is chosen on the tuning labels only (chunk-pos-7000, never a closed-loop seed): the largest
#   of ranking.py's thresholds at which steering with fallback keeps at least 80% of blind
#   steering's mean gain over the base policy's candidate for v-ol-probs (the same weights).
# - The goal's two tests, one-sided exact McNemar, alpha 0.05: the fallback arm against DP
#   (H1: DP succeeds more often: "never worse by a significant margin"), and the share of
#   steering's gain it keeps ((fallback - DP) / (LPS-DP - DP), goal at least 80%), with the
#   fallback arm against LPS-DP (H1: LPS-DP succeeds more often) beside it.
# Results: FILE (evaluate.py's lines + the paired summaries) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
results=""
source bench/robosuite/args.sh
bench_args out results -- "$@"
results="${results:-$out/closed-loop-abstain.jsonl}"
source bench/robosuite/common.sh
require_files "run closed_loop.sh --bundle bundles/lift-panda-small-ol --name LPS-DP and imagined.sh first" "$out"/closed-loop/{DP,LPS-DP}-{8000,8100}.json bench/robosuite/results/imagined-2026-12-18.jsonl
threshold=$("$py" - <<'PY'
import json
rows = [json.loads(l) for l in open("bench/robosuite/results/imagined-2026-12-18.jsonl") if l.strip()]
tuned = [r for r in rows if r.get("bundle") == "v-ol-probs" and "fallback_curve" in r
         and any(l.endswith("chunk-pos-7000.hdf5") for l in r.get("labels", []))]
if len(tuned) != 1:
    raise SystemExit(f"expected one tuning-seed ranking line of v-ol-probs, found {len(tuned)}")
blind = tuned[0]["steer_gain_vs_base"]
keeping = [c["threshold"] for c in tuned[0]["fallback_curve"] if c["gain_vs_base"] >= 0.8 * blind]
print(max(keeping))
PY
)
echo "== the fallback threshold from the tuning labels: --fallback-below $threshold ($(date +%T))"
LPS_BENCH_LANES=2 bash bench/robosuite/closed_loop.sh --out "$out" --bundle "$root/bundles/lift-panda-small-ol" \
  --name LPS-DP-fallback --flags "--fallback-below $threshold" --fallback --results "$out/closed-loop-fallback.jsonl" > /dev/null
: > "$results"
for f in "$out"/closed-loop/{DP,LPS-DP,LPS-DP-fallback}-{8000,8100}.json; do tail -n 1 "$f" >> "$results"; done
md="${results%.jsonl}.md"
{
  echo "Fallback below a relative margin of $threshold (chosen on the tuning labels)."
  echo
  "$py" - "$results" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip() and "outcomes" in l]
fb = [r for r in rows if r["variant"] == "LPS-DP-fallback"]
d, f = sum(r["decisions"] for r in fb), sum(r["fallbacks"] for r in fb)
rate = lambda v: sum(r["successes"] for r in rows if r["variant"] == v) / sum(r["episodes"] for r in rows if r["variant"] == v)
dp, lps, with_fb = rate("DP"), rate("LPS-DP"), rate("LPS-DP-fallback")
kept = (with_fb - dp) / (lps - dp) if lps != dp else float("nan")
print(f"Fell back on {f} of {d} decisions ({100 * f / max(d, 1):.1f}%); share of steering's gain kept: "
      f"({100 * with_fb:.1f} - {100 * dp:.1f}) / ({100 * lps:.1f} - {100 * dp:.1f}) = {100 * kept:.0f}%.")
PY
  echo
  echo "Against the base policy (H1: the arm succeeds more often):"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline DP --arms LPS-DP,LPS-DP-fallback
  echo
  echo "The base policy against the fallback arm (H1: DP succeeds more often):"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline LPS-DP-fallback --arms DP
  echo
  echo "Steering blindly against the fallback arm (H1: LPS-DP succeeds more often):"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline LPS-DP-fallback --arms LPS-DP
} > "$md"
cat "$md"

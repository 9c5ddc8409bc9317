#!/usr/bin/env bash
# Issue 18, seventh pass: the robust value's drift penalty, weighted and shown far plans. Does a
# value head whose r' = r + w (cos(s, s') - 1) / 2 is trained with w > 1 and with perturbed
# demonstrations beside the DP's samples rank the demonstrated chunk above perturbed copies (the
# main job's check) without ranking the DP's own candidates worse (the chunk-end labels)?
#   bash bench/robosuite/shift_weight.sh [--out DIR] [--results FILE]
# Needs resolution.sh's and proprio_ro.sh's data (DIR/Lift: panda.hdf5, chunk-pos-7000/7100.hdf5;
# DIR/p6: panda+ro6100.hdf5, samples-dp3-panda+ro6100.hdf5). Resumable: every stage skips what
# exists. The world model is the previous default bundle's (v-ro3k-ab95: bundles/lift-panda-small
# at commit 935be26); every head uses
# the default's recipe (demos + 40 DP episodes, episode-absorbing returns-to-go, gamma 0.95,
# 1000 updates, one thread) and differs only in the weight w and the plans it is shown:
#   dp   the DP's 4 samples per step (the default's plans);
#   pert the same 4 followed by 4 perturbed copies of the recorded chunk (uniform noise of
#        amplitude 0.1, 0.25, 0.5, 1.0, perturbed_samples.py --with).
# Arms: w1-dp (the control: the default's recipe retrained on this data), w1-pert, w4-dp,
# w4-pert, w16-dp, w16-pert; then w64-dp and w256-dp, added after the first six's tuning
# figures rose with w up to the grid's edge (w16) and perturbed plans never helped (the rule
# below was fixed before either stage and is applied to all eight).
# Tuning (chooses): the demonstrated chunk's mean rank among 399 perturbed copies on 10
# held-out demos of the training demos' expert (heldout.hdf5, seed 17, never trained on; 40
# requests), and the Spearman with the chunk-end reward on seed 7000.
# Decision rule, fixed before the run: the candidate is the arm other than w1-dp with the lowest
# tuning mean rank among those whose tuning Spearman is at least w1-dp's minus 0.03. It
# replaces the default bundle only if, paired with the shipped default on the same tuning
# requests, it ranks the demonstrated chunk better with p < 0.05, and its paired Spearman on
# 7000 is not lower with p < 0.05. Reported, not used to choose: the candidate, the control and
# the shipped default on the shared lift_panda_5.hdf5 demos (another expert; 40 requests) and
# on seed 7100, paired with the default.
# A second rule, the sixth pass's (proprio_ro.sh), added after the first rule's tuning figures
# were seen and before any reported figure of its pick: the arm with the highest tuning Spearman
# replaces the default bundle if its paired Spearman gain over the default on 7000 has p < 0.05
# and it does not rank the tuning demos' demonstrated chunk worse than the default (b - a <= 0).
# Its pick is reported the same way. (An arm picked as the best of eight and tested on the same
# states has an optimistic p; the reported seed is the check.)
# Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
results=""
source bench/robosuite/args.sh
bench_args out results -- "$@"
results="${results:-$out/shift-weight.jsonl}"
source bench/robosuite/common.sh
L="$out/Lift"
P6="$out/p6"
P7="$out/p7"
data="$P6/panda+ro6100.hdf5"
dp_samples="$P6/samples-dp3-panda+ro6100.hdf5"
require_files "run bench/robosuite/resolution.sh and proprio_ro.sh first" "$L/panda.hdf5" "$L/chunk-pos-7000.hdf5" "$L/chunk-pos-7100.hdf5" "$data" "$dp_samples"
mkdir -p "$P7"
# The reference: the default bundle as shipped before this pass (commit 935be26), kept apart
# from bundles/lift-panda-small, which this pass may replace.
default="$P7/v-ro3k-ab95"
shipped_default 935be26 "$default"
echo "== held-out demos and the perturbed plans ($(date +%T))"
[ -f "$L/heldout.hdf5" ] || spawn "$py" "$here/expert.py" --task Lift --robot Panda --episodes 10 --seed 17 --horizon 200 --out "$L/heldout.hdf5"
pert_samples="$P7/samples-dp3+pert.hdf5"
[ -f "$pert_samples" ] || "$py" "$here/perturbed_samples.py" "$data" "$pert_samples" --with "$dp_samples" --amplitudes 0.1,0.25,0.5,1.0
echo "== value heads ($(date +%T))"
arms=(w1-dp w1-pert w4-dp w4-pert w16-dp w16-pert w64-dp w256-dp)
recipe=(--model "$default" --data "$data" --horizon 16 --steps 1000 --gamma 0.95 --data-returns episode-absorbing --threads 1)
for arm in "${arms[@]}"; do
  weight="${arm%%-*}"; weight="${weight#w}"
  samples="$dp_samples"; [ "${arm#*-}" = pert ] && samples="$pert_samples"
  [ -f "$P7/$arm/model.safetensors" ] || spawn "$lps" train-value "${recipe[@]}" --samples "$samples" --shift-weight "$weight" --out "$P7/$arm"
done
join
: > "$results"
# demo_rank NAME BUNDLE DATA TAG: the main job's check, kept per request.
demo_rank() {
  served_demo_rank "$P7/demo-rank-$1-$4.json" "$1" "$3" "$results" "$2"
}
# rank NAME BUNDLE SEED: the chunk-end labels through a real server.
rank() {
  served_ranking "$2" -- --labels "$L/chunk-pos-$3.hdf5" --bundle "$1" --history 0 --out "$results" \
    --scores-out "$P7/scores-$1-$3.json" > /dev/null
}
echo "== tuning: held-out demos of the same expert, seed 7000 ($(date +%T))"
demo_rank v-ro3k-ab95 "$default" "$L/heldout.hdf5" tune
rank v-ro3k-ab95 "$default" 7000
for arm in "${arms[@]}"; do
  demo_rank "$arm" "$P7/$arm" "$L/heldout.hdf5" tune
  rank "$arm" "$P7/$arm" 7000
done
for arm in "${arms[@]}"; do
  "$py" "$here/demo_rank.py" paired --a "$P7/demo-rank-v-ro3k-ab95-tune.json" --b "$P7/demo-rank-$arm-tune.json" --out "$results" > /dev/null
  "$py" "$here/ranking.py" paired --a "$P7/scores-v-ro3k-ab95-7000.json" --b "$P7/scores-$arm-7000.json" --out "$results" > /dev/null
done
echo "== the decision ($(date +%T))"
candidates=$("$py" - "$results" "$here" <<'PY'
import json, sys
sys.path.insert(0, sys.argv[2])
import weight_rule
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
# The sweep's rule, w1-dp (the weight alone) setting the Spearman margin, the default not a candidate.
chosen = weight_rule.decide(rows, baseline="w1-dp", exclude=("v-ro3k-ab95",))
eligible, best, replace = chosen["eligible"], chosen["candidate"], chosen["adopted"]
tune_rank, spear = chosen["tuning_mean_rank"], chosen["tuning_spearman"]
by_spearman = max((a for a in spear if a != "v-ro3k-ab95"), key=lambda a: spear[a])
s_pair = next(r for r in rows if r["kind"] == "paired" and r["b"] == by_spearman and r["labels"][0].endswith("chunk-pos-7000.hdf5"))
r_pair = next(r for r in rows if r["kind"] == "demo_rank_paired" and r["b"].endswith(f"demo-rank-{by_spearman}-tune.json"))
s_replace = s_pair["spearman_chunk_b_minus_a"] > 0 and s_pair["spearman_chunk_p_two_sided"] < 0.05 and r_pair["b_minus_a"] <= 0
with open(sys.argv[1], "a") as f:
    f.write(json.dumps({"kind": "decision", "rule": "highest tuning Spearman; replaces the default if its paired tuning Spearman gain has p < 0.05 and its tuning demo rank is not worse",
                        "candidate": by_spearman, "replaces_default": s_replace}) + "\n")
decision = {"kind": "decision", "rule": "lowest tuning demo rank among arms within 0.03 of w1-dp's tuning Spearman; replaces the default if paired rank gain p < 0.05 and Spearman not significantly lower",
            "eligible": eligible, "candidate": best, "replaces_default": replace,
            "tuning_mean_rank": tune_rank, "tuning_spearman": spear}
with open(sys.argv[1], "a") as f:
    f.write(json.dumps(decision) + "\n")
print(json.dumps(decision), file=sys.stderr)
print(" ".join(sorted({a for a in (best, by_spearman) if a})))
PY
)
echo "== reported: lift_panda_5 (another expert), seed 7100 ($(date +%T))"
shared="$root/../shared/data/robosuite/lift_panda_5.hdf5"
# shellcheck disable=SC2206 # the picks are words
report_arms=(w1-dp $candidates)
demo_rank v-ro3k-ab95 "$default" "$shared" report
rank v-ro3k-ab95 "$default" 7100
for arm in "${report_arms[@]}"; do
  demo_rank "$arm" "$P7/$arm" "$shared" report
  rank "$arm" "$P7/$arm" 7100
  "$py" "$here/demo_rank.py" paired --a "$P7/demo-rank-v-ro3k-ab95-report.json" --b "$P7/demo-rank-$arm-report.json" --out "$results" > /dev/null
  "$py" "$here/ranking.py" paired --a "$P7/scores-v-ro3k-ab95-7100.json" --b "$P7/scores-$arm-7100.json" --out "$results" > /dev/null
done
# Each pick against the control (the weight alone, same data and plans).
for arm in "${report_arms[@]:1}"; do
  "$py" "$here/ranking.py" paired --a "$P7/scores-w1-dp-7100.json" --b "$P7/scores-$arm-7100.json" --out "$results" > /dev/null
  "$py" "$here/demo_rank.py" paired --a "$P7/demo-rank-w1-dp-report.json" --b "$P7/demo-rank-$arm-report.json" --out "$results" > /dev/null
done
{ "$py" "$here/ranking.py" report "$results"; "$py" "$here/demo_rank.py" report "$results"; } > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

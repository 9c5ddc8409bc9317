#!/usr/bin/env bash
# The cross-embodiment benchmark on a real simulator (issue 9), one command per scale:
#   bench/robosuite/run.sh --scale smoke|cpu|full [--out DIR] [--tasks "Lift PickPlaceCan"] [--dp-demos N]
#                          [--episodes N] [--seeds "0 1"]   (override the scale's evaluation size)
# 1. scripted experts (+ play episodes) on IIWA, UR5e, Kinova3 for pretraining and Panda demos
#    for the target, robomimic HDF5 (expert.py);
# 2. lps flow + pretrain on the non-Panda video (no actions), finetune on the Panda demos, and
#    finetune --from-scratch;
# 3. the base policy: a small Diffusion Policy on the same Panda demos (dp.py, diffusers);
# 4. DP samples at the demo observations, then lps train-value: LPS, scratch, no-robust,
#    no-shift-penalty;
# 5. closed-loop evaluation in robosuite through the real server and the Python client
#    (evaluate.py): DP alone vs each steered variant, success % over seeds, Steer latency.
# Independent stages run side by side in $LPS_BENCH_LANES lanes (default 2, one per core here;
# every stage uses one thread). Results: $OUT/results.jsonl and $OUT/results.md. `smoke` asserts the pipeline runs end to end
# (minutes; CI), not a success rate. `cpu` is sized for this 2-core machine (hours); `full` is
# the paper's scale for a GPU machine (add --device cuda to the lps training commands there).
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
scale=smoke
out=""
only_tasks=""
dp_demos=0   # the DP trains on the first N Panda demos (0 = all); the world models use all
only_episodes=""
only_seeds=""
source bench/robosuite/args.sh
bench_args scale out tasks=only_tasks dp-demos episodes=only_episodes seeds=only_seeds -- "$@"
out="${out:-$root/target/robosuite-$scale}"
case "$scale" in
  smoke) tasks="Lift"; pre_demos=2; play=1; target_demos=3; preset=tiny; image=32; pre_steps=20; wm_steps=20; wm_batch=4; seq=16
         dp_obs=image; dp_steps=30; dp_batch=16; dp_lr=1e-4; per_step=2; value_steps=20; episodes=1; seeds="0"; plans=8; eval_horizon=40 ;;
  cpu)   tasks="Lift PickPlaceCan"; pre_demos=20; play=5; target_demos=50; preset=tiny; image=64; pre_steps=1000; wm_steps=1000; wm_batch=8; seq=32
         dp_obs=state; dp_steps=6000; dp_batch=128; dp_lr=3e-4; per_step=4; value_steps=500; episodes=20; seeds="0 1"; plans=32; eval_horizon=0 ;;
  full)  tasks="Lift PickPlaceCan"; pre_demos=100; play=20; target_demos=50; preset=small; image=64; pre_steps=100000; wm_steps=50000; wm_batch=16; seq=64
         dp_obs=image; dp_steps=100000; dp_batch=256; dp_lr=1e-4; per_step=16; value_steps=20000; episodes=50; seeds="0 1 2"; plans=400; eval_horizon=0 ;;
  *) echo "--scale must be smoke, cpu or full" >&2; exit 2 ;;
esac
[ -n "$only_tasks" ] && tasks="$only_tasks"
[ -n "$only_episodes" ] && episodes="$only_episodes"
[ -n "$only_seeds" ] && seeds="$only_seeds"
started=$(date +%s)
source bench/robosuite/common.sh
cams=(--camera agentview_image --camera robot0_eye_in_hand_image)
mkdir -p "$out"
: > "$out/results.jsonl"

# The LPS world model: pretrain on the other robots' flow (unless done), then finetune on Panda.
pretrain_then_finetune() {
  [ -f "$d/pre/config.json" ] || "$lps" pretrain "${pre[@]}" --preset "$preset" "${cams[@]}" --image-size "$image" --action-dim 7 --out "$d/pre" --steps "$pre_steps" "${train[@]}"
  "$lps" finetune --from "$d/pre" --data "$d/panda.hdf5" --out "$d/fine" --steps "$wm_steps" "${train[@]}"
}

# One closed-loop evaluation: variant name, bundle ("" = the DP alone), seed; one JSON line.
evaluate() {
  local line
  if [ -z "$2" ]; then
    line=$("$py" "$here/evaluate.py" "${eval_args[@]}" --variant "$1" --seed "$3")
  else
    line=$(LPS="$lps" bash scripts/with-server.sh "$2" -- bash -c '"$0" "$1" --lps "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
      "$py" "$here/evaluate.py" "${eval_args[@]}" --variant "$1" --seed "$3")
  fi
  echo "$line" >> "$out/results.jsonl"
}

for task in $tasks; do
  d="$out/$task"
  mkdir -p "$d"
  task_horizon=$([ "$task" = Lift ] && echo 200 || echo 400)   # episode length (robomimic's)
  horizon=$([ "$eval_horizon" -gt 0 ] && echo "$eval_horizon" || echo "$task_horizon")
  echo "== $task: data ($(date +%T))"
  pre=()
  for robot in IIWA UR5e Kinova3; do
    [ -f "$d/$robot.hdf5" ] || spawn "$py" "$here/expert.py" --task "$task" --robot "$robot" --episodes "$pre_demos" --seed 11 --horizon "$task_horizon" --out "$d/$robot.hdf5"
    [ -f "$d/$robot-play.hdf5" ] || spawn "$py" "$here/expert.py" --task "$task" --robot "$robot" --episodes "$play" --seed 12 --play --horizon 80 --out "$d/$robot-play.hdf5"
    pre+=(--data "$d/$robot.hdf5" --data "$d/$robot-play.hdf5")
  done
  [ -f "$d/panda.hdf5" ] || spawn "$py" "$here/expert.py" --task "$task" --robot Panda --episodes "$target_demos" --seed 13 --horizon "$task_horizon" --out "$d/panda.hdf5"
  join

  echo "== $task: world models and the Diffusion Policy ($(date +%T))"
  [ -f "$d/dp.pt" ] || spawn "$py" "$here/dp.py" train --data "$d/panda.hdf5" --out "$d/dp.pt" --obs "$dp_obs" --demos "$dp_demos" --steps "$dp_steps" --batch "$dp_batch" --lr "$dp_lr"
  train=(--batch "$wm_batch" --seq-len "$seq" --flow-cache "$d/flow")
  "$lps" flow "${cams[@]}" --image-size "$image" --flow-cache "$d/flow" "$d"/IIWA.hdf5 "$d"/UR5e.hdf5 "$d"/Kinova3.hdf5 "$d"/*-play.hdf5
  [ -f "$d/fine/config.json" ] || spawn pretrain_then_finetune
  [ -f "$d/scratch/config.json" ] || spawn "$lps" finetune --from-scratch --preset "$preset" "${cams[@]}" --image-size "$image" --action-dim 7 --data "$d/panda.hdf5" --out "$d/scratch" --steps "$wm_steps" "${train[@]}"
  join
  [ -f "$d/samples.hdf5" ] || "$py" "$here/dp.py" samples --policy "$d/dp.pt" --data "$d/panda.hdf5" --out "$d/samples.hdf5" --per-step "$per_step"

  echo "== $task: value functions ($(date +%T))"
  value=(--data "$d/panda.hdf5" --samples "$d/samples.hdf5" --steps "$value_steps" --horizon 16)
  [ -f "$d/v-lps/config.json" ] || spawn "$lps" train-value --model "$d/fine" --out "$d/v-lps" "${value[@]}"
  [ -f "$d/v-scratch/config.json" ] || spawn "$lps" train-value --model "$d/scratch" --out "$d/v-scratch" "${value[@]}"
  [ -f "$d/v-no-robust/config.json" ] || spawn "$lps" train-value --model "$d/fine" --out "$d/v-no-robust" --no-robust "${value[@]}"
  [ -f "$d/v-no-shift/config.json" ] || spawn "$lps" train-value --model "$d/fine" --out "$d/v-no-shift" --no-shift-penalty "${value[@]}"
  join

  echo "== $task: closed-loop evaluation ($(date +%T))"
  eval_args=(--task "$task" --robot Panda --policy "$d/dp.pt" --episodes "$episodes" --plans "$plans" --horizon "$horizon")
  for seed in $seeds; do
    spawn evaluate DP "" $((1000 + seed))
    for variant in lps:LPS-DP scratch:LPS-DP-scratch no-robust:no-robust no-shift:no-shift-penalty; do
      spawn evaluate "${variant##*:}" "$d/v-${variant%%:*}" $((1000 + seed))
    done
  done
  join
  if [ "$scale" = smoke ]; then
    # A closed-loop arm killed part way goes on from its progress file (closed_loop.sh's arms):
    # one episode recorded, then two asked for; the second run must reuse the first episode and
    # start both from the object poses of an uninterrupted two-episode run.
    echo "== $task: a closed-loop arm resumed from its progress file ($(date +%T))"
    resume=(--task "$task" --robot Panda --policy "$d/dp.pt" --horizon 16 --variant DP --seed 1000)
    rm -f "$d/resume-progress.jsonl"
    "$py" "$here/evaluate.py" "${resume[@]}" --episodes 1 --progress "$d/resume-progress.jsonl" 2> /dev/null > "$d/resume-first.json"
    "$py" "$here/evaluate.py" "${resume[@]}" --episodes 2 --progress "$d/resume-progress.jsonl" 2> /dev/null > "$d/resume-rest.json"
    "$py" "$here/evaluate.py" "${resume[@]}" --episodes 2 2> /dev/null > "$d/resume-whole.json"
    "$py" - "$d" <<'PY'
import json, sys
first, rest, whole = (json.load(open(f"{sys.argv[1]}/resume-{n}.json")) for n in ("first", "rest", "whole"))
lines = [l for l in open(f"{sys.argv[1]}/resume-progress.jsonl") if l.strip()]
problems = [m for ok, m in [
    (rest["resumed_episodes"] == 1, f"the second run resumed {rest['resumed_episodes']} episodes, not 1"),
    (rest["outcomes"][0] == first["outcomes"][0], "the resumed episode's outcome is not the recorded one"),
    (rest["object_poses"] == whole["object_poses"], f"resumed poses {rest['object_poses']} differ from an uninterrupted run's {whole['object_poses']}"),
    (len(lines) == 2, f"the progress file holds {len(lines)} episodes, not 2"),
] if not ok]
if problems:
    sys.exit("resume check: " + "; ".join(problems))
print("resume check: ok (1 episode reused, poses as an uninterrupted run's)")
PY
  fi
done

wall=$(( $(date +%s) - started ))
"$py" - "$out/results.jsonl" "$scale" "$wall" "$preset" "$plans" "$lanes" "$dp_obs" "$dp_demos" > "$out/results.md" <<'PY'
import collections, json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
scale, wall, preset, plans, lanes, dp_obs = sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5], sys.argv[6], sys.argv[7]
dp_demos = "all" if sys.argv[8] == "0" else f"the first {sys.argv[8]}"
by = collections.defaultdict(list)
for r in rows:
    by[(r["task"], r["variant"])].append(r)
tasks = sorted({r["task"] for r in rows})
variants = ["DP", "LPS-DP-scratch", "LPS-DP", "no-robust", "no-shift-penalty"]
print(f"scale {scale}: preset {preset}, DP on {dp_obs} observations trained on {dp_demos} target demos, B = {plans}, h = 16, {lanes} lanes, {wall} s wall in all\n")
print("| task | " + " | ".join(variants) + " |")
print("|---|" + "---|" * len(variants))
for t in tasks:
    cells = []
    for v in variants:
        rs = by.get((t, v), [])
        if not rs:
            cells.append("-")
            continue
        rates = [100 * r["success_rate"] for r in rs]
        mean = sum(rates) / len(rates)
        std = (sum((x - mean) ** 2 for x in rates) / len(rates)) ** 0.5
        cells.append(f"{mean:.0f} ± {std:.0f} ({sum(r['successes'] for r in rs)}/{sum(r['episodes'] for r in rs)}, {len(rs)} seeds)")
    print(f"| {t} | " + " | ".join(cells) + " |")
# Paired with the DP on the same initial states (same seed, same episode index): episodes the
# variant won and the DP lost, and the reverse, with the exact two-sided McNemar p-value.
from math import comb
def outcomes(task, variant):
    return {(r["seed"], i): o for r in by.get((task, variant), []) for i, o in enumerate(r.get("outcomes", []))}
paired = []
for t in tasks:
    base = outcomes(t, "DP")
    for v in variants[1:]:
        mine = outcomes(t, v)
        keys = base.keys() & mine.keys()
        if not keys:
            continue
        wins = sum(1 for k in keys if mine[k] and not base[k])
        losses = sum(1 for k in keys if base[k] and not mine[k])
        n = wins + losses
        p = min(1.0, 2 * sum(comb(n, i) for i in range(min(wins, losses) + 1)) / 2 ** n) if n else 1.0
        paired.append(f"| {t} | {v} | {len(keys)} | {wins} | {losses} | {p:.2f} |")
if paired:
    print("\nPaired with the DP (same initial states): episodes won / lost against it, exact McNemar p\n")
    print("| task | variant | pairs | won | lost | p |\n|---|---|---|---|---|---|")
    print("\n".join(paired))
lat = [r for r in rows if r.get("steer_p50_ms") is not None]
if lat:
    print(f"\nSteer latency seen by the client: p50 {sorted(r['steer_p50_ms'] for r in lat)[len(lat)//2]:.1f} ms (median over runs), p99 max {max(r['steer_p99_ms'] for r in lat):.1f} ms")
PY
cat "$out/results.md"
n=$(wc -l < "$out/results.jsonl")
expected=$(( $(echo $tasks | wc -w) * $(echo $seeds | wc -w) * 5 ))
[ "$n" -eq "$expected" ] || { echo "expected $expected result lines, got $n" >&2; exit 1; }

# Sourced by the simulator scripts of bench/robosuite (run.sh, steering.sh, train_small.sh) from
# the repository root with $root set: the project's set-up, EGL for offscreen rendering, the
# release build, the pinned simulator venv, and the lanes that run independent stages side by
# side. Sets lps, py, here; defines spawn, join, served_ranking, outcome_scores, served_demo_rank,
# served_demo_record, pin_binary, shipped_default, task_value_head and task_gates.
eval "$(bash scripts/setup.sh)"
# Offscreen rendering on the CPU through EGL (Mesa): Debian's libegl1 + libopengl0.
if ! { ldconfig -p | grep -q 'libEGL.so.1' && ldconfig -p | grep -q 'libOpenGL.so.0'; }; then
  echo "installing Debian packages: libegl1 libopengl0 libgl1-mesa-dri" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >&2 && apt-get install -y -q libegl1 libopengl0 libgl1-mesa-dri >&2
fi
# LPS_BIN names a built binary to use instead (a long run keeps its own copy, so a rebuild of
# the tree meanwhile cannot change it).
if [ -n "${LPS_BIN:-}" ]; then
  lps="$LPS_BIN"
else
  cargo build --release --locked -q
  lps="$root/target/release/lps"
fi

# The simulator + DP venv (torch, robosuite, mujoco 3.3.7, diffusers), pinned.
# LPS_BENCH_VENV points at an existing venv with these packages instead (no install).
venv="${LPS_BENCH_VENV:-${LPS_DEPS:-$HOME/.cache/lps}/bench-venv}"
pins="torch==2.13.0 robosuite==1.5.2 mujoco==3.3.7 diffusers==0.43.0 h5py==3.16.0 numpy==1.26.4 grpcio==1.86.0 protobuf==7.37.0"
if [ -z "${LPS_BENCH_VENV:-}" ] && { [ ! -f "$venv/.pins" ] || [ "$(cat "$venv/.pins")" != "$pins" ]; }; then
  rm -rf "$venv"
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q $pins
  echo "$pins" > "$venv/.pins"
fi
py="$venv/bin/python"
export MUJOCO_GL="${MUJOCO_GL:-egl}" PYTHONWARNINGS=ignore
here="$root/bench/robosuite"

# Lanes: `spawn CMD...` runs CMD in the background once fewer than $lanes stages run; `join`
# waits for all of them and fails if any failed.
lanes="${LPS_BENCH_LANES:-2}"
pids=()
spawn() {
  while [ "$(jobs -rp | wc -l)" -ge "$lanes" ]; do sleep 1; done
  "$@" &
  pids+=($!)
}
join() {
  local failed=0 pid
  for pid in "${pids[@]}"; do wait "$pid" || failed=1; done
  pids=()
  [ "$failed" -eq 0 ] || { echo "a stage run in a lane failed (its error is above)" >&2; exit 1; }
}

# served_ranking BUNDLE [SERVE FLAGS...] -- RANKING ARGS...: `ranking.py rank` of BUNDLE through a
# real `lps serve` started with SERVE FLAGS.
served_ranking() {
  local bundle="$1" flags=()
  shift
  while [ $# -gt 0 ] && [ "$1" != "--" ]; do flags+=("$1"); shift; done
  shift
  LPS="$lps" bash scripts/with-server.sh "$bundle" "${flags[@]}" -- bash -c '"$0" "$1" rank --addr "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
    "$py" "$here/ranking.py" "$@"
}

# outcome_scores RESULTS NAME LABELS: where rank_outcomes.sh keeps bundle NAME's per-state scores
# on one label file (`ranking.py rank --scores-out`), beside RESULTS.
outcome_scores() {
  echo "$(dirname "$1")/scores-$2-$(basename "$3" .hdf5).json"
}

# served_demo_rank JSON NAME DATA RESULTS BUNDLE [SERVE FLAGS...]: the main job's check (`lps
# client --observations DATA --plans 400 --requests 40 --json` against a real server of BUNDLE),
# kept per request in JSON (reused when it exists) and recorded under NAME in RESULTS.
served_demo_rank() {
  local json="$1" name="$2" data="$3" results="$4" bundle="$5"
  shift 5
  [ -f "$json" ] || LPS="$lps" bash scripts/with-server.sh "$bundle" "$@" -- "$lps" client --observations "$data" --plans 400 --requests 40 --json > "$json.part"
  [ -f "$json" ] || mv "$json.part" "$json"
  "$py" "$here/demo_rank.py" record --client-json "$json" --bundle "$name" --data "$data" --out "$results" > /dev/null
}

# served_demo_record BUNDLE DATA REQUESTS PLANS RECORD: the main job's check (`lps client
# --observations DATA --plans PLANS`) through a real server of BUNDLE, every request's plans and
# scores kept in RECORD, for demo_oracle.py to replay in the simulator.
served_demo_record() {
  local bundle="$1" data="$2" requests="$3" plans="$4" record="$5"
  LPS="$lps" bash scripts/with-server.sh "$bundle" -- "$lps" client --observations "$data" --plans "$plans" \
    --requests "$requests" --record "$record" > /dev/null
}

# pin_binary DIR: a copy of the binary in use as DIR/lps, exported as LPS_BIN, so that every
# script a long run starts (servers over an hour) uses this one build, whatever is rebuilt
# meanwhile.
pin_binary() {
  mkdir -p "$1"
  cp "$lps" "$1/lps.part" && mv "$1/lps.part" "$1/lps"
  LPS_BIN="$(cd "$1" && pwd)/lps"
  export LPS_BIN
}

# shipped_default COMMIT DIR: the default bundle (bundles/lift-panda-small) as it was at COMMIT,
# written to DIR once (a pass's reference, kept apart from the bundle the pass may replace).
shipped_default() {
  local commit="$1" dir="$2" f
  [ -f "$dir/model.safetensors" ] && return 0
  mkdir -p "$dir.part"
  for f in config.json model.safetensors; do git show "$commit:bundles/lift-panda-small/$f" > "$dir.part/$f"; done
  mv "$dir.part" "$dir"
}

# task_value_head MODEL OUT DATA SAMPLES STEPS [GAMMA]: the task bundles' value head
# (task_bundle.sh, target_bundle.sh, value_gamma.sh; lift-panda-small-ol's recipe):
# episode-absorbing returns-to-go at GAMMA (default 0.95) over 16 imagined steps, the shift
# penalty on the SAMPLES' perturbed plans, imagining with the class probabilities. Skipped when
# OUT holds a model.
task_value_head() {
  local model="$1" head="$2" data="$3" samples="$4" steps="$5" gamma="${6:-0.95}"
  [ -f "$head/model.safetensors" ] && return 0
  "$lps" train-value --model "$model" --out "$head" --data "$data" --samples "$samples" --horizon 16 \
    --steps "$steps" --gamma "$gamma" --data-returns episode-absorbing --imagine probs --threads "${VALUE_THREADS:-2}"
}

# task_gates BUNDLE TASK_DIR NAME TASK RESULTS: the world-model gates of BUNDLE on TASK_DIR's
# held-out demos (probes fit on its training demos), 128 windows, one JSON line in RESULTS.
task_gates() {
  local bundle="$1" dir="$2" name="$3" task="$4" results="$5" gates
  gates=$("$lps" gates --model "$bundle" --data "$dir/heldout.hdf5" --probe-data "$dir/panda.hdf5" --windows 128 --json)
  echo "{\"kind\": \"gates\", \"task\": \"$task\", \"bundle\": \"$name\", \"gates\": $gates}" >> "$results"
}

#!/bin/bash
# The backend table on a GPU machine (run from the repository root; saps-mjx and, for Warp, the warp
# extra importable by $PYTHON):
#   STEPS="info scaling cengine" bash scripts/gpu_backends.sh   # the C engine: threads 1..16, the 50,000 episodes
#   STEPS="warp" bash scripts/gpu_backends.sh                   # Warp: paired check, repeat, the 50,000 episodes
#   STEPS="together" bash scripts/gpu_backends.sh               # Warp and the C engine on one grid
#   STEPS="togetherrate" bash scripts/gpu_backends.sh           # the same, slots sized by this machine's rates
#   STEPS="mjxwarp" bash scripts/gpu_backends.sh                # MJX with Warp's physics: cold, warm twice
# Each step appends to $OUT/table.log (one line per run: backend, threads, episodes, seconds, episodes/s, then
# the manifest's slots, compile and run times; RUN_ARGS="..." adds options to every run) and
# keeps every run's manifest under $OUT/runs.tgz. Results folders stay in $RESULTS.
#
# Steps:
#   info     versions, devices, cores
#   scaling  the default study (libero-distance, $SCALING_EPISODES per cell) on the C engine pinned to
#            $SCALING_CORES cores (default 1, 2, 4, 8 and 16; taskset), JAX on the CPU
#   cengine  the default study at the paper's n (20 per cell) and the 50,000-episode distance study
#            (libero-distance-proxy, 1,000 per cell) on the C engine with every core
#   warp     the default study on Warp twice (run-to-run reproducibility) and against the C engine's run of
#            the cengine step (scripts/paired_check.py); then the 50,000-episode study on Warp, kernels warm
#   together the default study (TOGETHER_DEFAULT=0 leaves it out) and the 50,000-episode study on $TOGETHER (default mjx-warp+mujoco: one grid,
#            both backends taking chunks as they have room)
#   togetherrate  bench --study libero-distance-proxy --episodes $BENCH_EPISODES --backend all (each
#            backend's episodes/s kept for this machine; the combination it times is sized by them), then the
#            50,000-episode study on the first backend of $TOGETHER alone and on $TOGETHER, and each member's
#            share of the grid (slots, episodes, the rate its slots were sized by)
#   benchall bench --study libero-distance-proxy --episodes $BENCH_EPISODES --backend all (kept for auto),
#            then the default study on auto, and what auto chose
#   mjxwarp  the 50,000-episode study on mjx-warp three times ($MJXWARP_RUNS): the first builds Warp's kernels (cold),
#            the second and third are warm; then how many of their rows are equal (run-to-run). The
#            mjx-warp runs leave XLA's memory unreserved (XLA_PYTHON_CLIENT_PREALLOCATE=false), so that
#            Warp's own temporaries find GPU memory beside XLA's buffers
#   mjx      the 50,000-episode study on mjx (MJX's JAX physics)
#   warpbig  the default study on warp (building any kernels missing), then the 50,000-episode study on it
#   slots    the 50,000-episode study on mjx-warp at each of $SLOTS_LIST slots (episodes/s against slots)
#   auto     the default study on auto (after togetherrate or benchall recorded this machine's rates), and what
#            auto chose
#   million  the distance study at $MILLION_EPISODES per cell (20,000: 1,000,000 episodes) on mjx-warp,
#            stopped after $MILLION_LIMIT_S seconds (a stopped run writes no rows: choose the episodes
#            from the warm rate of the mjxwarp step so that it fits)
set -u
PY=${PYTHON:-python3}
OUT=${OUT:-$(mktemp -d)}
RESULTS=${RESULTS:-$(mktemp -d -t gpu_backends_results.XXXX)}
SCALING_EPISODES=${SCALING_EPISODES:-4}
SCALING_CORES=${SCALING_CORES:-1 2 4 8 16}
BIG_EPISODES=${BIG_EPISODES:-1000}
STEPS=${STEPS:-info scaling cengine warp}
SLOTS_LIST=${SLOTS_LIST:-4096 8192 16384}
TOGETHER=${TOGETHER:-mjx-warp+mujoco}
TOGETHER_DEFAULT=${TOGETHER_DEFAULT:-1}   # 0: only the 50,000-episode study
MJXWARP_RUNS=${MJXWARP_RUNS:-cold warm again}   # the runs of the mjxwarp step, in order
BENCH_EPISODES=${BENCH_EPISODES:-100}
MILLION_EPISODES=${MILLION_EPISODES:-20000}
MILLION_LIMIT_S=${MILLION_LIMIT_S:-540}
mkdir -p "$OUT" "$RESULTS"
CLI="$PY -m saps_mjx.cli"

timed_run() {  # timed_run NAME BACKEND STUDY EPISODES [PREFIX...]: one study run, a line in table.log
  local name=$1 backend=$2 study=$3 episodes=$4; shift 4
  local t0=$(date +%s.%N)
  (cd "$RESULTS" && "$@" $CLI run "$study" --backend "$backend" --episodes "$episodes" --out "$RESULTS/$name" --overwrite --quiet \
    ${RUN_ARGS:-} > "$RESULTS/$name.log" 2>&1)  # not from the checkout: its folder would shadow the installed package
  local rc=$? s=$($PY -c "print(round($(date +%s.%N) - $t0, 1))")
  local n=$($PY -c "import csv; print(sum(1 for _ in csv.DictReader(open('$RESULTS/$name/episodes.csv'))))" 2>/dev/null)
  echo "$name backend=$backend study=$study episodes=${n:-?} exit=$rc wall_s=$s eps_per_s=$($PY -c "print(round(${n:-0}/$s, 1))") | $(tail -n 1 "$RESULTS/$name.log")" \
    | tee -a "$OUT/table.log"
  $PY - "$RESULTS/$name/manifest.json" <<'PYEOF' 2>/dev/null | tee -a "$OUT/table.log"
import json, sys
m = json.load(open(sys.argv[1]))
info = m.get("run", m)
keys = ("backend", "batch_size", "slots", "compile_s", "wall_s", "physics_s", "cache_hit", "deterministic_kernels",
        "warp_solver_cap_episodes", "warp_buffer_overflow_episodes", "warp_solver_cap_row_steps",
        "warp_buffer_overflow_row_steps")
found = {k: info[k] for k in keys if k in info}
if "wall_s" in found and "compile_s" in found:
    found["rollout_s"] = round(found["wall_s"] - found["compile_s"], 1)
print("  manifest:", found)
PYEOF
}

shares() {  # shares NAME: how a combined run shared its grid, from its manifest
  $PY - "$RESULTS/$1/manifest.json" "$1" <<'PYEOF' 2>&1 | tee -a "$OUT/table.log"
import json, sys
m = json.load(open(sys.argv[1]))
print(f"{sys.argv[2]}: chunk {m.get('chunk_size')}; {m.get('combination_sizing', 'each backend its own slots')}")
for name, b in m["backends"].items():
    rate, left = b.get("episodes_per_s_measured"), b.get("declined_with_left")
    print(f"  {name}: {b['episodes']} episodes in {b['slots']} slots (own {b.get('own_slots', '?')})"
          + (f", sized by {rate} episodes/s" if rate else "") + (f", took no more with {left} left" if left else "")
          + f", compile {b['compile_s']} s")
PYEOF
}

same_rows() {  # same_rows A B: how many rows of two runs' episodes.csv are equal in every column
  $PY - "$RESULTS/$1/episodes.csv" "$RESULTS/$2/episodes.csv" <<'PYEOF' | tee -a "$OUT/table.log"
import sys
a, b = (open(f).read().splitlines() for f in sys.argv[1:3])
equal = sum(x == y for x, y in zip(a[1:], b[1:]))
print(f"run to run: {equal} of {len(a) - 1} rows equal in every column" + (" (identical files)" if a == b else ""))
PYEOF
}

for step in $STEPS; do
  case $step in
  info)
    { nvidia-smi -L; nproc; $PY -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())"
      $PY -c "import warp; print('warp', warp.__version__)" 2>&1 | tail -n 1; } | tee -a "$OUT/table.log";;
  scaling)
    for n in $SCALING_CORES; do
      timed_run "scaling_$n" mujoco libero-distance "$SCALING_EPISODES" env JAX_PLATFORMS=cpu taskset -c "0-$((n - 1))"
    done;;
  cengine)
    timed_run cengine_default mujoco libero-distance 20 env JAX_PLATFORMS=cpu
    timed_run cengine_big mujoco libero-distance-proxy "$BIG_EPISODES" env JAX_PLATFORMS=cpu;;
  warp)
    timed_run warp_default warp libero-distance 20 env
    timed_run warp_default_again warp libero-distance 20 env
    if cmp -s "$RESULTS/warp_default/episodes.csv" "$RESULTS/warp_default_again/episodes.csv"; then
      echo "warp run to run: identical episodes.csv" | tee -a "$OUT/table.log"
    else
      echo "warp run to run: episodes.csv differ" | tee -a "$OUT/table.log"
    fi
    [ -d "$RESULTS/cengine_default" ] && $PY scripts/paired_check.py "$RESULTS/cengine_default" "$RESULTS/warp_default" \
      --out "$OUT/paired_check.json" | tee -a "$OUT/table.log"
    timed_run warp_big warp libero-distance-proxy "$BIG_EPISODES" env;;
  together)
    [ "$TOGETHER_DEFAULT" = 1 ] && timed_run together_default "$TOGETHER" libero-distance 20 env XLA_PYTHON_CLIENT_PREALLOCATE=false
    timed_run together_big "$TOGETHER" libero-distance-proxy "$BIG_EPISODES" env XLA_PYTHON_CLIENT_PREALLOCATE=false
    shares together_big;;
  togetherrate)
    (cd "$RESULTS" && env XLA_PYTHON_CLIENT_PREALLOCATE=false $CLI bench --study libero-distance-proxy \
      --episodes "$BENCH_EPISODES" --backend all --out "$OUT/bench_rates" --overwrite) 2>&1 | tail -n 25 | tee -a "$OUT/table.log"
    timed_run together_rate_alone "${TOGETHER%%+*}" libero-distance-proxy "$BIG_EPISODES" env XLA_PYTHON_CLIENT_PREALLOCATE=false
    timed_run together_rate_big "$TOGETHER" libero-distance-proxy "$BIG_EPISODES" env XLA_PYTHON_CLIENT_PREALLOCATE=false
    shares together_rate_big;;
  mjxwarp)
    for run in $MJXWARP_RUNS; do
      timed_run "mjxwarp_$run" mjx-warp libero-distance-proxy "$BIG_EPISODES" env XLA_PYTHON_CLIENT_PREALLOCATE=false
    done
    [ -d "$RESULTS/mjxwarp_again" ] && same_rows mjxwarp_warm mjxwarp_again;;
  mjx)
    timed_run mjx_big mjx libero-distance-proxy "$BIG_EPISODES" env;;
  warpbig)
    timed_run warp_default warp libero-distance 20 env  # builds whatever Warp kernels are missing
    timed_run warp_big warp libero-distance-proxy "$BIG_EPISODES" env;;
  slots)
    for n in $SLOTS_LIST; do
      RUN_ARGS="--batch-size $n" timed_run "mjxwarp_slots_$n" mjx-warp libero-distance-proxy "$BIG_EPISODES" env XLA_PYTHON_CLIENT_PREALLOCATE=false
    done;;
  benchall)
    (cd "$RESULTS" && env XLA_PYTHON_CLIENT_PREALLOCATE=false $CLI bench --study libero-distance-proxy \
      --episodes "$BENCH_EPISODES" --backend all --out "$OUT/bench_all") 2>&1 | tail -n 25 | tee -a "$OUT/table.log"
    timed_run auto_default auto libero-distance 20 env XLA_PYTHON_CLIENT_PREALLOCATE=false
    $PY -c "import json; print('auto chose:', json.load(open('$RESULTS/auto_default/manifest.json')).get('backend_chosen'))" \
      | tee -a "$OUT/table.log";;
  auto)
    timed_run auto_default auto libero-distance 20 env XLA_PYTHON_CLIENT_PREALLOCATE=false
    $PY -c "import json; print('auto chose:', json.load(open('$RESULTS/auto_default/manifest.json')).get('backend_chosen'))" \
      | tee -a "$OUT/table.log";;
  million)
    timed_run mjxwarp_million mjx-warp libero-distance-proxy "$MILLION_EPISODES" env XLA_PYTHON_CLIENT_PREALLOCATE=false timeout "$MILLION_LIMIT_S";;
  esac
  (cd "$RESULTS" && tar -czf "$OUT/runs.tgz" --exclude='*.csv' --exclude='*.parquet' --exclude='*.png' --exclude='*.html' .)
done

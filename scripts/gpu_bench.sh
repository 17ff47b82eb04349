#!/bin/bash
# The GPU study benchmark for MJX (run from the repository root on a GPU machine):
#   the distance study with 10,000 episodes per method (5 methods x 10 variants x 1,000 = 50,000 episodes)
#   end to end from a cold compilation cache (target < 60 s) and a warm one (< 30 s), and
#   `bench --study` useful/raw physics at batch >= 8192 (target >= 0.80).
# Everything lands in $OUT: <step>.log, <step>.time (seconds, end to end), manifests and JSON.
#
#   OUT=/some/dir bash gpu_bench.sh                 # every step (about 8-10 minutes on an H100)
#   STEPS="info check cold warm" bash gpu_bench.sh  # a part (the cache survives between parts on a warm machine)
#   STEPS=bench bash gpu_bench.sh
#   STEPS=profile PROFILE_SLOTS="8192 16384" bash gpu_bench.sh   # a warm segment's cost at each slot count
#   EPISODES=200 STEPS="info check cold warm" bash gpu_bench.sh  # 200 episodes per cell (10,000) instead of 1,000
#   SMALL=1 PYTHON=.venv/bin/python bash gpu_bench.sh   # the same steps with tiny numbers (a CPU check)
#   SMALL=1 BACKEND=mujoco ...                      # the script's plumbing on the C engine (minutes, not MJX's hour)
#   ARCHIVE=$HOME/r.tgz bash gpu_bench.sh          # one archive of every step's files, rewritten after each step
#
# Steps: info (versions, devices), check (an episode's numbers do not depend on its slot: the same
# episodes scheduled two ways, compared byte for byte), cold + warm (the 50,000-episode run twice
# into one fresh cache, slots chosen from memory), bench (bench --study at the batches in $BATCHES);
# slots (not in the default steps): the whole study at each slot count in $SLOTS_LIST;
# solver (not in the default steps): raw physics at the solver's iteration cap against its early exit;
# profile (not in the default steps): a segment of the study's program profiled, time by MJX function;
# levers (not in the default steps): the first compile of the streamed program with each lever.
set -u
REPO=${REPO:-$PWD}
PY=${PYTHON:-python3}
OUT=${OUT:-$(mktemp -d -t gpu_bench.XXXX)}
mkdir -p "$OUT"
export PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}"
export SAPS_MJX_CACHE_DIR=${SAPS_MJX_CACHE_DIR:-${TMPDIR:-$(dirname "$(mktemp -u)")}/saps-mjx-gpu-cache}
unset SAPS_MJX_NO_CACHE JAX_PLATFORMS
if [[ ${SMALL:-0} == 1 ]]; then  # a CPU check of the script: 4 episodes, MJX compiles for minutes there
  RUN_ARGS=(--episodes 1 --methods policy,cosine --variants nominal,d0.29_dx-0.08_dy-0.28)
  BENCH_ARGS=(--study oracle --episodes 1); BATCHES=${BATCHES:-4}; CHECK=(1 2 small); T=${T:-1800}
else
  RUN_ARGS=(--episodes "${EPISODES:-1000}"); BENCH_ARGS=(--study libero-distance-proxy --episodes "${EPISODES:-1000}")
  BATCHES=${BATCHES:-8192,16384}; CHECK=(4 64 full); T=${T:-240}
fi
STEPS=${STEPS:-info check cold warm bench}
BACKEND=${BACKEND:-mjx}
# episodes.csv of 50,000 rows stays here, not in $OUT (set RESULTS to share it between invocations)
RESULTS=${RESULTS:-$(mktemp -d -t gpu_bench_results.XXXX)}
CLI="$PY -m saps_mjx.cli"
echo "OUT=$OUT cache=$SAPS_MJX_CACHE_DIR run: ${RUN_ARGS[*]} bench: ${BENCH_ARGS[*]} batches=$BATCHES steps=$STEPS"

timed() {  # timed NAME SECONDS COMMAND...: log, exit status and end-to-end seconds of one step
  local name=$1 limit=$2; shift 2
  local t0=$(date +%s.%N)
  timeout "$limit" "$@" > "$OUT/$name.log" 2>&1
  local rc=$?
  python3 -c "print(round($(date +%s.%N) - $t0, 2))" > "$OUT/$name.time"
  echo "$name: exit $rc, $(cat "$OUT/$name.time") s end to end (log: $OUT/$name.log)"
  tail -n 3 "$OUT/$name.log"
}

keep_run() {  # the small files of a run folder into $OUT/NAME
  mkdir -p "$OUT/$1" && cp "$RESULTS/$1"/{manifest.json,summary.csv,report.md} "$OUT/$1/" 2>/dev/null
  $PY - "$OUT/$1/manifest.json" <<'EOF' 2>/dev/null
import json, sys
m = json.load(open(sys.argv[1]))
info = m.get("run", m)
keys = ("backend", "devices", "batch_size", "episodes_total", "compile_s", "program_kept", "key_s", "trace_s",
        "lower_s", "xla_compile_s",
        "cache_hit", "deterministic_kernels", "wall_s", "slots",
        "segment_steps", "slot_steps", "program_temp_size_in_bytes", "program_argument_size_in_bytes")
print({k: info.get(k) for k in keys})
EOF
}

for step in $STEPS; do
  case $step in
  info)
    { nvidia-smi; $PY -c "import jax, jaxlib, mujoco; print(jax.__version__, jaxlib.__version__, mujoco.__version__); print(jax.devices()); print([d.memory_stats() for d in jax.local_devices()])"; } > "$OUT/info.log" 2>&1
    tail -n 3 "$OUT/info.log";;
  check)
    timed check "$T" $PY - "${CHECK[@]}" "$BACKEND" "$OUT/check.json" <<'EOF'
# The same episodes scheduled two ways through the same per-device slots (all at once, and as two
# hosts' shares, whose chunks fill the slots in another order): byte-identical rows expected.
import json, sys
from saps_mjx.experiments import get_study
from saps_mjx.backends import xla_cache
from saps_mjx.rollout.run import run_study
xla_cache.enable()
episodes, batch, size, backend, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]
study = get_study("libero-distance-proxy").replace(episodes=episodes)
if size == "small":
    study = study.replace(methods=study.methods[:2], variants=("nominal", "d0.29_dx-0.08_dy-0.28"))
whole, info = run_study(study, backend=backend, batch_size=batch, chunk_size=batch // 2)
shares = [run_study(study, backend=backend, batch_size=batch, chunk_size=batch // 2, share=(i, 2))[0] for i in (0, 1)]
key = lambda r: (r["variant"], r["method"], r["episode"])
by_share = {key(r): r for rows in shares for r in rows}
differ = [key(r) for r in whole if by_share.get(key(r)) != r]
result = {"episodes": len(whole), "batch": batch, "identical": not differ and len(by_share) == len(whole),
          "differing": differ[:10], **{k: info.get(k) for k in ("compile_s", "trace_s", "lower_s", "xla_compile_s",
                                                                  "cache_hit", "wall_s", "deterministic_kernels")}}
json.dump(result, open(out, "w"), indent=1)
print(result)
EOF
    ;;
  cold)
    rm -rf "$SAPS_MJX_CACHE_DIR"
    timed cold "$T" $CLI run libero-distance-proxy "${RUN_ARGS[@]}" --backend "$BACKEND" --quiet --out "$RESULTS/cold"
    keep_run cold;;
  warm)
    timed warm "$T" $CLI run libero-distance-proxy "${RUN_ARGS[@]}" --backend "$BACKEND" --quiet --out "$RESULTS/warm"
    keep_run warm
    cmp -s "$RESULTS/cold/episodes.csv" "$RESULTS/warm/episodes.csv" && echo "warm == cold: identical episodes" \
      || echo "warm and cold episodes DIFFER (or one is missing)";;
  slots)  # the whole study at each per-device slot count in $SLOTS_LIST (default: 6144 16384), one
    # process each, warm cache or not: a substep's cost is far from proportional to the slots on a GPU,
    # so fewer waves may pay, unless the drain (the last episodes in emptying slots) eats it
    for slots in ${SLOTS_LIST:-6144 16384}; do
      timed "slots_$slots" "$T" $CLI run libero-distance-proxy "${RUN_ARGS[@]}" --backend "$BACKEND" --batch-size "$slots" \
        --quiet --out "$RESULTS/slots_$slots"
      keep_run "slots_$slots"
    done;;
  bench)
    timed bench "$((2 * T))" $CLI bench "${BENCH_ARGS[@]}" --backend "$BACKEND" --batch-sizes "$BATCHES" --out "$OUT/bench";;
  solver)  # raw physics with the solver's early exit against every substep at the iteration cap (tolerance 0),
    # and at the cap with fewer line-search or Newton iterations: a vmapped while-loop runs its batch's
    # maximum, and a vmapped line search (a scan of conds) always pays all its iterations
    timed solver "$T" $PY - "${BATCHES%%,*}" 10 "$OUT/solver.json" <<'EOF'
# MJX raw physics (the bench's resting arm, same program shape as a study's physics) under solver
# options: the scene's own (early exit at its tolerance), every substep at the iteration cap
# (tolerance 0: what a batch pays when one of its slots needs the cap), and the cap with fewer
# line-search or Newton iterations, to split a substep's time into the fixed part, the Newton
# iterations and their line-search iterations. Same program otherwise; CPU or GPU.
import sys, time, json
import jax
from saps_mjx.backends.mjx_backend import MJXBackend
from saps_mjx.scenes import get_scene
batch, steps, out_path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
scene = get_scene("pick")
opt = scene.model.opt
out = {"platform": jax.default_backend(), "device": str(jax.devices()[0]), "batch": batch, "control_steps": steps,
       "jax": jax.__version__, "scene_iterations": int(opt.iterations), "scene_ls_iterations": int(opt.ls_iterations)}
variants = {"early_exit": {}, "full_cap": dict(tolerance=0.0, ls_tolerance=0.0),
            "full_cap_ls4": dict(tolerance=0.0, ls_tolerance=0.0, ls_iterations=4),
            "full_cap_iter3": dict(tolerance=0.0, ls_tolerance=0.0, iterations=3),
            "full_cap_iter1": dict(tolerance=0.0, ls_tolerance=0.0, iterations=1)}
for name, change in variants.items():
    be = MJXBackend(scene)  # forward_batch reads be.mx when traced: a new backend per variant
    be.mx = be.mx.replace(opt=be.mx.opt.replace(**change))
    fn = be.raw_physics(batch, steps)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    t0 = time.perf_counter(); jax.block_until_ready(fn(keys)); first = time.perf_counter() - t0
    ts = []
    for _ in range(3):
        t0 = time.perf_counter(); jax.block_until_ready(fn(keys)); ts.append(time.perf_counter() - t0)
    out[name] = {"options": change, "first_call_s": round(first, 2), "best_s": round(min(ts), 4),
                 "substeps_per_s": round(batch * steps * scene.n_substeps / min(ts))}
    print(name, out[name], flush=True)
    json.dump(out, open(out_path, "w"), indent=1)  # after every variant: a time-out keeps those done
out["full_cap_over_early_exit_time"] = round(out["full_cap"]["best_s"] / out["early_exit"]["best_s"], 3)
json.dump(out, open(out_path, "w"), indent=1)
print(json.dumps(out))
EOF
    ;;
  profile)  # where a segment of the study's program spends its device time, by MJX function (not in the default
    # steps); at each slot count in $PROFILE_SLOTS (default: the first of $BATCHES), every slot live
    for slots in ${PROFILE_SLOTS:-${BATCHES%%,*}}; do
      # XLA's command buffers (CUDA graphs) hide which op a kernel belongs to (the trace names
      # command_buffer_N): off for the profile, which then also pays a launch per kernel
      XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_command_buffer=" \
        timed "profile_$slots" "$T" $PY scripts/profile_segment.py "$slots" "$OUT/profile_$slots" 3
    done;;
  levers)  # optional: first-compile levers of the streamed program (cache off; seconds to trace and to compile)
    for lever in base model_arg autotune0; do
      SAPS_MJX_NO_CACHE=1 timed "lever_$lever" "$T" $PY - "$lever" <<'EOF'
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
from mujoco import mjx
from saps_mjx.backends import mjx_backend as mb
from saps_mjx.rollout.grid import build_cells, chunk_specs
from saps_mjx.rollout.setup import set_up_study
from saps_mjx.sim.study import MethodSpec, Study
lever = sys.argv[1]
study = Study(name="levers", scene="pick", methods=(MethodSpec("policy"), MethodSpec("cosine")), episodes=2)
setup = set_up_study(study, "mjx")
be, mx = setup.backend, setup.backend.mx
cells, _ = build_cells(study, setup.scene)
one = jax.tree.map(lambda x: x[0], chunk_specs(cells, 0, 2, 0, 1, 4))
run = mb.StreamedRollout(be, setup.controller, setup.horizon)
n = mb.Layout(8192 if jax.default_backend() != "cpu" else 4, 1).n_slots
shaped = lambda x: jax.ShapeDtypeStruct((n,) + tuple(np.shape(x)), x.dtype, sharding=be.sharding)
args = (jax.tree.map(shaped, run._slot_shapes(one)), jax.tree.map(shaped, jax.eval_shape(lambda s: s, one)),
        shaped(jnp.bool_(True)), shaped(jnp.bool_(True)))
prog = lambda slots, specs, fresh, ended: run._advance(specs, slots, fresh, ended)
fn, options = prog, None
if lever == "model_arg":  # the model as an argument, not constants folded into the program
    def fn(model, *a):
        be.mx = model
        return prog(*a)
    args = (mx,) + args
elif lever == "autotune0":  # no autotuning of the GPU's kernels
    options = {"xla_gpu_autotune_level": 0}
t0 = time.perf_counter(); low = jax.jit(fn).lower(*args); t1 = time.perf_counter()
low.compile(compiler_options=options); t2 = time.perf_counter()
print(json.dumps({"lever": lever, "slots": n, "lower_s": round(t1 - t0, 1), "compile_s": round(t2 - t1, 1)}))
EOF
    done;;
  *) echo "unknown step $step (info, check, cold, warm, bench, slots, solver, profile, levers)";;
  esac
  # With ARCHIVE set, everything so far in one file after every step, so that a machine that brings
  # back only a few files, or a time-out, still keeps every step's results
  if [[ -n ${ARCHIVE:-} ]]; then tar czf "$ARCHIVE" -C "$(dirname "$OUT")" "$(basename "$OUT")"; fi
done
echo "results in $OUT"

"""Where a segment of the MJX study program spends its device time.

Compiles the streamed program of the distance study for SLOTS slots (the study's own program), runs a
few segments to warm up, profiles more with ``jax.profiler``, and sums the device's op times by the
part of the program they come from (MJX's named scopes: fwd_position, solve, ...; the rest is the
controller and the scheduler's selects), plus the longest kernels. Writes OUT/profile_segment.json.

    python scripts/profile_segment.py SLOTS OUT [SEGMENTS]
"""

import collections
import gzip
import json
import pathlib
import re
import sys
import tempfile
import time

import jax
import numpy as np

from saps_mjx.experiments import get_study
from saps_mjx.backends import mjx_backend as mb
from saps_mjx.rollout.grid import build_cells, chunk_specs
from saps_mjx.rollout.setup import set_up_study

# MJX's functions given a name scope for the profile (names only: the computation is unchanged), so
# that every op's JAX name stack says which of them it belongs to; an op counts for the innermost.
SCOPED = {"smooth": ("kinematics", "com_pos", "crb", "factor_m", "com_vel", "rne", "transmission", "solve_m"),
          "collision_driver": ("collision",), "constraint": ("make_constraint",), "passive": ("passive",),
          "sensor": ("sensor_pos", "sensor_vel", "sensor_acc"), "derivative": ("deriv_smooth_vel",),
          "solver": ("_linesearch", "_update_constraint", "_update_gradient")}
# MJX's own scopes (forward.py), then ours
PARTS = {f for fns in SCOPED.values() for f in fns} | {
    "forward", "fwd_position", "fwd_velocity", "fwd_actuation", "fwd_acceleration", "solve", "_advance"}


def scope_mjx_functions():
    """Wrap the MJX functions in SCOPED in a name scope of their own name (before anything is traced)."""
    import importlib

    def scoped(fn, name):
        def wrapper(*args, **kwargs):
            with jax.named_scope(name):
                return fn(*args, **kwargs)
        return wrapper

    for module, fns in SCOPED.items():
        mod = importlib.import_module(f"mujoco.mjx._src.{module}")
        for fn in fns:
            setattr(mod, fn, scoped(getattr(mod, fn), fn))


def part_of(op_name: str) -> str:
    """The innermost known scope in a JAX name stack ("jit(f)/vmap(forward)/fwd_position/crb/add" -> crb)."""
    for component in reversed([re.sub(r"^\w+\((.*)\)$", r"\1", c) for c in op_name.split("/")]):
        if component in PARTS:
            return component
    return "controller_and_scheduler" if op_name else "unnamed"


def op_names(hlo_text: str) -> dict:
    """HLO instruction name -> its JAX name stack (op_name metadata), from the compiled module."""
    out = {}
    for m in re.finditer(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{[^}]*op_name=\"([^\"]*)\"", hlo_text, re.M):
        out[m.group(1)] = out[m.group(1).replace(".", "_")] = m.group(2)  # kernels are named with "_"
    return out


def device_events(log_dir: pathlib.Path):
    """(name, args, dur_us) of the device's op events, the lanes they came from, and every lane's total.
    A device has several lanes (XLA modules, XLA ops, CUDA streams) that cover the same time: one kind
    is summed -- XLA's op lane if there is one, else the streams' kernels."""
    trace_file = max(log_dir.rglob("*.trace.json.gz"), key=lambda p: p.stat().st_mtime)
    trace = json.load(gzip.open(trace_file))
    meta = [e for e in trace["traceEvents"] if e.get("ph") == "M"]
    pids = {e["pid"]: e["args"]["name"] for e in meta if e.get("name") == "process_name"}
    lanes = {(e["pid"], e.get("tid")): f"{pids.get(e['pid'], '?')} | {e['args']['name']}"
             for e in meta if e.get("name") == "thread_name"}
    device = {p for p, n in pids.items() if "/device:" in n and not n.split("/device:")[-1].startswith("CPU")}
    events = [e for e in trace["traceEvents"] if e.get("ph") == "X" and "dur" in e and e["pid"] in device]
    totals = collections.Counter()
    for e in events:
        totals[lanes.get((e["pid"], e.get("tid")), f"{e['pid']}/{e.get('tid')}")] += float(e["dur"]) / 1e6
    lane_of = lambda e: lanes.get((e["pid"], e.get("tid")), "")
    for kind in ("XLA Ops", "Stream"):
        chosen = [e for e in events if kind in lane_of(e)]
        if chosen:
            break
    else:
        chosen = events
    return ([(e.get("name", ""), e.get("args", {}), float(e["dur"])) for e in chosen],
            {k: round(v, 3) for k, v in totals.most_common(20)})


def main(slots: int, out_dir: str, segments: int = 3):
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scope_mjx_functions()
    study = get_study("libero-distance-proxy")
    setup = set_up_study(study, "mjx")
    cells, _ = build_cells(study, setup.scene)
    total = len(np.asarray(cells["variant_index"])) * study.episodes
    run = mb.StreamedRollout(setup.backend, setup.controller, setup.horizon)
    one = jax.tree.map(lambda x: x[0], chunk_specs(cells, study.seed, study.episodes, 0, 1, total))
    t0 = time.perf_counter()
    run.compile_for(slots, one)
    compile_s = time.perf_counter() - t0
    n = run.layout.n_slots
    place = lambda x: jax.device_put(x, setup.backend.sharding)
    specs = place(chunk_specs(cells, study.seed, study.episodes, 0, n, total))
    fresh, ended = place(np.ones(n, bool)), place(np.zeros(n, bool))
    not_fresh = place(np.zeros(n, bool))
    state = run.program(run._empty(), specs, fresh, ended)  # the first segment starts every slot
    jax.block_until_ready(state)
    walls = []
    for _ in range(2):  # warm
        t0 = time.perf_counter()
        state = jax.block_until_ready(run.program(state, specs, not_fresh, state.ended))
        walls.append(time.perf_counter() - t0)
    log_dir = pathlib.Path(tempfile.mkdtemp(prefix="saps-profile-"))
    with jax.profiler.trace(str(log_dir)):
        t0 = time.perf_counter()
        for _ in range(segments):
            state = run.program(state, specs, not_fresh, state.ended)
        jax.block_until_ready(state)
        profiled_wall = time.perf_counter() - t0
    names = op_names(run.program.as_text())
    events, lanes = device_events(log_dir)
    samples = [{"name": n, "args": a, "dur_us": d} for n, a, d in events[:: max(1, len(events) // 8)][:8]]
    by_part, by_kernel = collections.Counter(), collections.Counter()
    for name, args, dur in events:
        hlo_op = args.get("hlo_op") or args.get("long_name", "").split(" ")[0] or name
        op_name = args.get("tf_op") or names.get(hlo_op, "") or names.get(name, "")
        by_part[part_of(op_name)] += dur
        by_kernel[f"{name} [{part_of(op_name)}]"] += dur
    device_s = max(sum(by_part.values()) / 1e6, 1e-9)
    result = {
        "platform": jax.default_backend(), "device": str(jax.devices()[0]), "jax": jax.__version__,
        "slots": n, "segment_steps": run.segment, "substeps_per_control_step": setup.scene.n_substeps,
        "compile_s": round(compile_s, 1), "warm_segment_wall_s": [round(w, 3) for w in walls],
        "profiled_segments": segments, "profiled_wall_s": round(profiled_wall, 3),
        "device_op_s": round(device_s, 3), "device_busy_share": round(device_s / profiled_wall, 3),
        "ms_per_substep": round(1e3 * min(walls) / (run.segment * setup.scene.n_substeps), 3),
        "share_by_part": {k: round(v / 1e6 / device_s, 4) for k, v in by_part.most_common()},
        "top_kernels_ms": {k: round(v / 1e3, 2) for k, v in by_kernel.most_common(40)},
        "events": len(events), "lane_seconds": lanes, "named_ops": len(names), "event_samples": samples,
    }
    (out_dir / "profile_segment.json").write_text(json.dumps(result, indent=1))
    # All of it in the log too, the top kernels and a few raw events cut short: a remote machine may
    # not bring the JSON back (on an H100 under jax 0.11.2 every op fell outside the known scopes).
    short = dict(result, top_kernels_ms=dict(list(result["top_kernels_ms"].items())[:15]),
                 event_samples=[{k: str(v)[:300] for k, v in e.items()} for e in samples[:4]])
    print(json.dumps(short, indent=1))


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2], *(int(a) for a in sys.argv[3:4]))

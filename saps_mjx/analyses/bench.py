"""``saps-mjx bench``: physics steps/s for raw physics and for the full closed loop, per batch size.

Raw physics holds fixed controls and calls physics exactly as the loop does (MJX: a jitted scan of
substeps per control step; C engine: one ``mujoco.rollout`` call per control step); the full loop adds
policy, operator, arbitration and metrics. Both are timed in the same process, after compilation,
so their ratio is meaningful on a shared, noisy machine.

``bench --study NAME`` (:func:`bench_study`) times a whole study instead: episodes/s and *useful*
physics steps/s (the control steps episodes were live x substeps, over the rollout's wall time, so
dead steps, padding and scheduling all count against it), against raw physics at the same batch
timed in the same process (before and after the study; the faster is kept), with compile time,
whether the persistent compilation cache served it, the compile once more when the cache is on
(what a second run of the study pays), and peak memory. ``live_share`` is what a fixed scan to the
horizon would have kept of its steps; ``stepped_share`` what the slots kept of theirs (MJX steps
every slot of a segment, live or not; its never-used tail slots are not counted). On the C engine it also says
what share of the rollout was spent in physics calls and how fast the loop's own physics ran
against raw: a moving, grasping arm costs more solver work per step than raw's resting one, so
useful/raw is at most loop-physics/raw, whatever the scheduler does.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import numpy as np

from saps_mjx.rollout.grid import build_cells, chunk_specs
from saps_mjx.io.run_metadata import machine
from saps_mjx.rollout.setup import set_up, set_up_study
from saps_mjx.sim.study import MethodSpec, Study
from saps_mjx.core.run_settings import RunSettings


def _timed(fn, *args, repeats: int = 2) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def peak_memory_mb() -> float:
    """Peak memory so far: the accelerator's allocator peak on GPU/TPU, the process's peak RSS on CPU.

    On CPU the figure is the process peak (it never goes down), so rows are in increasing batch order.
    """
    dev = jax.devices()[0]
    stats = dev.memory_stats() if dev.platform != "cpu" else None
    if stats and "peak_bytes_in_use" in stats:
        return stats["peak_bytes_in_use"] / 2**20
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux


def bench_one(backend_name: str, scene_name: str, batch: int, control_steps: int, repeats: int = 2) -> dict:
    setup = set_up(scene_name, backend=backend_name, horizon=control_steps)
    scene, be = setup.scene, setup.backend
    physics_steps = batch * control_steps * scene.n_substeps

    raw = be.raw_physics(batch, control_steps)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    t0 = time.perf_counter()
    jax.block_until_ready(raw(keys))
    raw_first = time.perf_counter() - t0
    raw_s = _timed(raw, keys, repeats=repeats)

    study = Study(name="bench", scene=scene_name, methods=(MethodSpec("cosine"),), episodes=batch)
    cells, _ = build_cells(study, scene)
    total = len(scene.variants) * batch
    specs = chunk_specs(cells, 0, batch, 0, batch, total)
    loop, compile_s = setup.compile(specs)
    loop_s = _timed(loop, be.place(specs), repeats=repeats)
    setup.close()
    return {
        "backend": be.name, "scene": scene_name, "batch": batch, "control_steps": control_steps,
        "raw_physics_steps_per_s": physics_steps / raw_s,
        "loop_physics_steps_per_s": physics_steps / loop_s,
        "loop_control_steps_per_s": batch * control_steps / loop_s,
        "ratio": raw_s / loop_s,
        "compile_s": compile_s, "raw_first_call_s": raw_first, "peak_mem_mb": peak_memory_mb(),
        "device": str(jax.devices()[0].device_kind), "platform": jax.default_backend(),
        "episodes_by_backend": None,  # a combination's share of the grid (bench_together)
    }


def raw_physics_rate(setup, batch: int, control_steps: int, repeats: int = 2) -> float:
    """Raw physics steps/s of ``setup``'s backend at ``batch`` (compiled first, best of ``repeats``)."""
    raw = setup.backend.raw_physics(batch, control_steps)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    jax.block_until_ready(raw(keys))
    return batch * control_steps * setup.scene.n_substeps / _timed(raw, keys, repeats=repeats)


def study_for_bench(study: Study, episodes: int | None = None) -> Study:
    """``study`` with ``episodes`` per cell when given, validated."""
    return (study.replace(episodes=episodes) if episodes is not None else study).validated()


def bench_study(study: Study, settings: RunSettings, raw_steps: int = 20) -> dict:
    """One whole study with ``settings`` (one backend): throughput, useful physics against raw, compile
    (cold, and again from the persistent cache when it is on), memory."""
    from saps_mjx.backends import xla_cache
    from saps_mjx.rollout.run import compile_cache_info, per_device_batch, run_study

    setup = set_up_study(study, settings.backend)
    setup.controller.batched_programs = None  # compiled for this row, as in a new process (none kept in memory)
    cells, meta = build_cells(study, setup.scene)
    total = len(meta) * study.episodes
    per_device = per_device_batch(setup, study, cells, total, settings.batch_per_device)  # as run_study chooses it
    raws = [raw_physics_rate(setup, per_device, raw_steps)]
    rows, info = run_study(study, dataclasses.replace(settings, batch_per_device=per_device))
    raws.append(raw_physics_rate(setup, info["batch_size"], raw_steps))
    if xla_cache.active_dir():  # the same program once more: what a second run of the study pays
        compiled = info["batch_size"] * info["devices"]
        before = xla_cache.counts()
        setup.controller.batched_programs = None  # traced again, as a second process would (not reused in memory)
        info["compile_cached_s"] = setup.compile(chunk_specs(cells, study.seed, study.episodes, 0, compiled, total,
                                                             study.population))[1]
        # Whether the cache served it: a miss means this compile overstates what a rerun pays.
        info["compile_cached_hit"] = compile_cache_info(before, xla_cache.counts())["cache_hit"]
    setup.close()
    return study_row(study, setup.scene, rows, info, max(raws) * info["devices"])


def study_rows(backends: list[str], study: Study, batches: list[int | None], raw_steps: int = 20,
               log=lambda _: None) -> list[dict]:
    """:func:`bench_study` for every backend x batch (None: the backend's default batch)."""
    from saps_mjx.rollout.run import combination

    rows = []
    for name in backends:
        if not _installed(name):
            log(f"{name}: left out (warp-lang is not installed: pip install -e '.[warp]')")
            continue
        for batch in batches:
            settings = RunSettings(backend=name, batch_per_device=batch)
            rows.append(bench_together(study, settings) if combination(name) else bench_study(study, settings, raw_steps))
            r = rows[-1]
            log(f"  {name} {study.name} batch {r['batch']}: {r['episodes_per_s']:,.1f} episodes/s, useful physics "
                f"{r['ratio']:.2f} of raw")
    return rows


def _installed(name: str) -> bool:
    """Whether a backend (or every backend of a combination) can run here: MuJoCo Warp's need warp-lang."""
    from saps_mjx.backends import warp_backend
    from saps_mjx.backends.base import capabilities_of
    from saps_mjx.core.run_settings import BackendChoice

    needs_warp = any(capabilities_of(n).extra == "warp" for n in BackendChoice.of(name).parts)
    return not needs_warp or warp_backend.available()


def bench_together(study: Study, settings: RunSettings) -> dict:
    """One whole study on a combination of backends (``warp+mujoco``): throughput and compile; raw
    physics is each backend's own, so the useful/raw columns are left empty."""
    from saps_mjx.rollout.run import run_study
    from saps_mjx.scenes import get_scene

    rows, info = run_study(study, settings)
    info = {**info, "slot_steps": None, "physics_s": None}
    row = study_row(study, get_scene(study.scene), rows, info, math.nan)
    shares = ", ".join(f"{n} {b['episodes']}" for n, b in info["backends"].items())
    return {**row, "ratio": math.nan, "raw_physics_steps_per_s": math.nan, "episodes_by_backend": shares}


def fastest(rows: list[dict]) -> str:
    """The line naming the fastest backend (or combination) measured here."""
    best = max(rows, key=lambda r: r["episodes_per_s"])
    return (f"fastest here: --backend {best['backend']} ({best['episodes_per_s']:,.1f} episodes/s, batch "
            f"{best['batch']}) of {len(rows)} measured")


def study_row(study: Study, scene, rows: list[dict], info: dict, raw_rate: float) -> dict:
    """The bench row of a finished study run (``raw_rate``: raw physics steps/s of all devices)."""
    live_steps = sum(int(r["steps"]) for r in rows)
    rollout_s = max(info["wall_s"] - info["compile_s"], 1e-9)
    useful = live_steps * scene.n_substeps / rollout_s
    physics_s = info.get("physics_s")  # C engine: the loop's own physics, apart from the controller
    # C engine: live control steps stepped, the others copied from a bit-identical slot (shared physics)
    stepped = info.get("physics_rows_stepped", live_steps)
    return {
        "backend": info["backend"], "study": study.name, "scene": study.scene, "batch": info["batch_size"],
        "devices": info["devices"], "episodes": len(rows), "horizon": info["horizon"],
        "live_share": live_steps / max(len(rows) * info["horizon"], 1),  # of a fixed scan to the horizon
        # of the control steps the slots were stepped (MJX steps every slot; the C engine only live ones)
        "stepped_share": live_steps / info["slot_steps"] if info.get("slot_steps") else None,
        "episodes_per_s": len(rows) / rollout_s, "useful_physics_steps_per_s": useful,
        "raw_physics_steps_per_s": raw_rate, "ratio": useful / raw_rate,
        "physics_share": physics_s / rollout_s if physics_s else None,
        "loop_physics_steps_per_s": stepped * scene.n_substeps / physics_s if physics_s else None,
        "shared_share": info.get("physics_rows_shared", 0) / max(live_steps, 1),  # live steps given a copy
        "rollout_s": rollout_s, "wall_s": info["wall_s"], "compile_s": info["compile_s"],
        "cache_hit": info["cache_hit"], "compile_cached_s": info.get("compile_cached_s"),
        "compile_cached_hit": info.get("compile_cached_hit"),
        "peak_mem_mb": peak_memory_mb(),
        "device": str(jax.devices()[0].device_kind), "platform": jax.default_backend(),
        "episodes_by_backend": None,  # a combination's share of the grid (bench_together)
    }


def _or_dash(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def _again(row: dict) -> str:
    """The second compile's seconds, marked when the cache did not serve it."""
    return _or_dash(row["compile_cached_s"]) + (" (miss)" if row.get("compile_cached_hit") is False else "")


def format_study_rows(rows: list[dict]):
    from rich.table import Table

    t = Table(title="saps-mjx bench --study")
    for col in ("backend", "study", "batch", "episodes", "episodes/s", "useful phys/s", "raw phys/s", "useful/raw",
                "physics share", "loop phys/raw", "shared", "live share", "live/stepped", "compile s", "cached",
                "again s", "wall s", "peak MB"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(r["backend"], r["study"], str(r["batch"]), str(r["episodes"]), f"{r['episodes_per_s']:,.1f}",
                  f"{r['useful_physics_steps_per_s']:,.0f}", f"{r['raw_physics_steps_per_s']:,.0f}",
                  f"{r['ratio']:.2f}", _or_dash(r["physics_share"]),
                  _or_dash(r["loop_physics_steps_per_s"] and r["loop_physics_steps_per_s"] / r["raw_physics_steps_per_s"]),
                  f"{r['shared_share']:.2f}", f"{r['live_share']:.2f}", _or_dash(r["stepped_share"]), f"{r['compile_s']:.1f}",
                  "yes" if r["cache_hit"] else "no", _again(r), f"{r['wall_s']:.1f}",
                  f"{r['peak_mem_mb']:,.0f}")
    return t


def default_batches() -> list[int]:
    """From 64 (CPU) or 1024 (accelerators) up; on accelerators until memory runs out."""
    if jax.default_backend() == "cpu":
        return [64, 256, 1024]
    return [1024, 4096, 8192, 16384, 32768, 65536, 131072]


def is_out_of_memory(exc: BaseException) -> bool:
    text = str(exc)
    return "RESOURCE_EXHAUSTED" in text or "Out of memory" in text or "out of memory" in text


def format_rows(rows: list[dict]):
    from rich.table import Table

    t = Table(title="saps-mjx bench")
    for col in ("backend", "scene", "batch", "raw phys/s", "loop phys/s", "loop ctrl/s", "loop/raw", "compile s",
                "peak MB"):
        t.add_column(col, justify="right")
    for r in rows:
        t.add_row(r["backend"], r["scene"], str(r["batch"]), f"{r['raw_physics_steps_per_s']:,.0f}",
                  f"{r['loop_physics_steps_per_s']:,.0f}", f"{r['loop_control_steps_per_s']:,.0f}",
                  f"{r['ratio']:.2f}", f"{r['compile_s']:.1f}", f"{r['peak_mem_mb']:,.0f}")
    return t


def summary_line(rows: list[dict]) -> str:
    best = max(rows, key=lambda r: r["loop_physics_steps_per_s"])
    return (f"best loop: {best['loop_physics_steps_per_s']:,.0f} physics steps/s "
            f"({best['backend']}, batch {best['batch']}); median loop/raw ratio "
            f"{np.median([r['ratio'] for r in rows]):.2f}")


def plot_throughput(rows: list[dict]) -> bytes:
    """PNG of raw and full-loop physics steps/s against batch size, one colour per backend x scene."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["backend"], r["scene"]), []).append(r)
    for i, ((backend, scene), rs) in enumerate(groups.items()):
        rs = sorted(rs, key=lambda r: r["batch"])
        color = f"C{i}"
        batches = [r["batch"] for r in rs]
        ax.plot(batches, [r["raw_physics_steps_per_s"] for r in rs], "--o", color=color,
                label=f"{backend} {scene}: raw physics")
        ax.plot(batches, [r["loop_physics_steps_per_s"] for r in rs], "-o", color=color,
                label=f"{backend} {scene}: full loop")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch (episodes)")
    ax.set_ylabel("physics steps / s")
    ax.set_title(f"saps-mjx bench on {machine()['device']}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    return buf.getvalue()

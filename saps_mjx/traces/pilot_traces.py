"""What a folder of pilot traces says about the person who drove them, per method and variant.

:func:`summarize` reads a trace folder (``saps-mjx pilot``'s ``manifest.json`` and
``episode-NNNN.parquet``) and gives, for every (method, variant) cell of its measured episodes
(practice and episodes cut off by the page going away are left out), the numbers a study reports --
success rate, mean completion time, intervention rate -- and the person's own distributions: the
commanded speed while active, the pauses between active runs, when the person first took over, and
how often they let go. Every statistic is a pure function of a trace's columns, so each can be
checked on a hand-made trace.

A calibration target may name a folder (``{ pilot = "DIR", method = "teleop", statistic = ... }``):
:func:`pooled` gives its value and n over the chosen variants.

Watch-and-flag episodes (``saps-mjx pilot --watch``: the person watched the policy alone and held a
key while they would step in) have no shared-autonomy outcome and are left out of all of the above;
:func:`watch_thresholds` turns them into the onset and release thresholds of the releasing operator
(:func:`saps_mjx.traces.watch_traces.fit_watch_thresholds`).
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
from saps_mjx.core.errors import UserError

# The columns a statistic reads; a trace lacking one is not a pilot trace.
COLUMNS = ("time_s", "command", "active", "success")
# The statistics a calibration target may take from a folder: the study's episode metrics.
TARGET_STATISTICS = ("success_rate", "intervention_rate", "completion_time_s")
SUMMARY_COLUMNS = ("method", "variant", "n", "success_rate", "completion_time_s", "completion_time_sd_s",
                   "intervention_rate", "active_speed_mean_m_s", "active_speed_sd_m_s", "pauses",
                   "pause_mean_s", "pause_sd_s", "onset_n", "onset_mean_s", "onset_sd_s", "releases_mean",
                   "releases_sd")


# ---------------------------------------------------------------------------------- one trace

def active_runs(active) -> list[tuple[int, int]]:
    """The ``[start, stop)`` step ranges over which the person was active, in order."""
    a = np.concatenate([[False], np.asarray(active, bool), [False]])
    edges = np.flatnonzero(a[1:] != a[:-1])
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2])]


def pause_steps(active) -> list[int]:
    """The lengths (steps) of the inactive runs between two active runs: the person let go and took
    over again. Idle time before the first or after the last active run is not a pause."""
    runs = active_runs(active)
    return [start - stop for (_, stop), (start, _) in zip(runs, runs[1:])]


def release_count(active) -> int:
    """How often the person let go: active runs that end before the trace does."""
    runs = active_runs(active)
    return sum(stop < len(active) for _, stop in runs)


def onset_s(time_s, active) -> float | None:
    """When the person first counted as active (s into the episode); None if never."""
    hits = np.flatnonzero(np.asarray(active, bool))
    return float(np.asarray(time_s)[hits[0]]) if len(hits) else None


def active_speeds(command, active) -> np.ndarray:
    """The commanded translation speed (m/s) at each step the person was active."""
    command = np.asarray(command, np.float64).reshape(len(active), -1)
    return np.linalg.norm(command[np.asarray(active, bool), :3], axis=1)


def completion_time_s(time_s, success, time_limit_s: float) -> float:
    """The time of the first step counted a success; a failed episode counts as its full time limit,
    as the study's completion time does (the paper's convention for CALVIN)."""
    hits = np.flatnonzero(np.asarray(success, bool))
    return float(np.asarray(time_s)[hits[0]]) if len(hits) else float(time_limit_s)


def episode_statistics(columns: dict, ctrl_dt: float, time_limit_s: float) -> dict:
    """One trace's numbers: success (its last step's), completion time, intervention rate (share of
    steps active), the active speeds, pause lengths (s), onset and release count."""
    active = np.asarray(columns["active"], bool)
    success = np.asarray(columns["success"], bool)
    return {"success": bool(success[-1]) if len(success) else False,
            "completion_time_s": completion_time_s(columns["time_s"], success, time_limit_s),
            "intervention_rate": float(active.mean()) if len(active) else 0.0,
            "active_speeds": active_speeds(columns["command"], active),
            "pauses_s": [n * ctrl_dt for n in pause_steps(active)],
            "onset_s": onset_s(columns["time_s"], active),
            "releases": release_count(active)}


# ---------------------------------------------------------------------------------- pooling

def mean_sd(values) -> tuple[float | None, float | None]:
    """(mean, sample standard deviation) of ``values``; None where there are too few for either."""
    x = np.asarray(values, np.float64)
    if not len(x):
        return None, None
    return float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else None


def cell_statistics(episodes: list[dict]) -> dict:
    """A cell's numbers from its episodes' :func:`episode_statistics`: rates and times averaged over
    episodes (as a study averages its episodes), the person's distributions pooled over them."""
    time_mean, time_sd = mean_sd([e["completion_time_s"] for e in episodes])
    speeds = np.concatenate([e["active_speeds"] for e in episodes]) if episodes else np.zeros(0)
    speed_mean, speed_sd = mean_sd(speeds)
    pauses = [p for e in episodes for p in e["pauses_s"]]
    pause_mean, pause_sd = mean_sd(pauses)
    onsets = [e["onset_s"] for e in episodes if e["onset_s"] is not None]
    onset_mean, onset_sd = mean_sd(onsets)
    releases_mean, releases_sd = mean_sd([e["releases"] for e in episodes])
    return {"n": len(episodes),
            "success_rate": float(np.mean([e["success"] for e in episodes])) if episodes else None,
            "completion_time_s": time_mean, "completion_time_sd_s": time_sd,
            "intervention_rate": float(np.mean([e["intervention_rate"] for e in episodes])) if episodes else None,
            "active_speed_mean_m_s": speed_mean, "active_speed_sd_m_s": speed_sd,
            "pauses": len(pauses), "pause_mean_s": pause_mean, "pause_sd_s": pause_sd,
            "onset_n": len(onsets), "onset_mean_s": onset_mean, "onset_sd_s": onset_sd,
            "releases_mean": releases_mean, "releases_sd": releases_sd}


# ---------------------------------------------------------------------------------- a folder

def measured_episodes(folder) -> list[tuple[dict, dict]]:
    """(manifest entry, :func:`episode_statistics`) of each measured episode in ``folder``: practice
    and interrupted episodes left out. A folder that is not a trace folder is a one-line ValueError."""
    import pyarrow.parquet as pq

    from saps_mjx.pilot import read_manifest

    folder = pathlib.Path(folder)
    path = folder / "manifest.json"
    if not path.is_file():
        raise UserError(f"pilot: {folder} is not a pilot trace folder (no manifest.json)")
    manifest = read_manifest(path)
    out = []
    for entry in manifest["episodes"]:
        if entry.get("practice") or entry.get("outcome") == "interrupted" or is_watch(entry):
            continue
        trace = folder / entry["file"]
        if not trace.is_file():
            raise UserError(f"pilot: {trace} is listed in {path} but missing")
        table = pq.read_table(trace, columns=list(COLUMNS))
        columns = {"time_s": table.column("time_s").to_numpy(), "active": table.column("active").to_numpy(),
                   "success": table.column("success").to_numpy(),
                   "command": np.array(table.column("command").to_pylist(), np.float64).reshape(-1, 7)}
        out.append((entry, episode_statistics(columns, float(manifest["ctrl_dt"]), float(entry["time_limit_s"]))))
    return out


def summarize(folder) -> list[dict]:
    """Per (method, variant) of ``folder``'s measured episodes, in that order: its
    :func:`cell_statistics` with the method and variant."""
    cells: dict[tuple[str, str], list[dict]] = {}
    for entry, stats in measured_episodes(folder):
        cells.setdefault((entry["method"], entry["variant"]), []).append(stats)
    return [{"method": m, "variant": v, **cell_statistics(cells[m, v])} for m, v in sorted(cells)]


def pooled(folder, method: str, variants=None) -> dict:
    """``method``'s :func:`cell_statistics` over its measured episodes on ``variants`` (None: every
    variant it was driven on), with ``variants`` the ones found."""
    chosen = [(e, s) for e, s in measured_episodes(folder)
              if e["method"] == method and (variants is None or e["variant"] in variants)]
    found = tuple(sorted({e["variant"] for e, _ in chosen}))
    return {"variants": found, **cell_statistics([s for _, s in chosen])}


def rate_or_time_se(statistic: str, stats: dict, rate_se) -> float | None:
    """A target's standard error: a rate's from its value and n (``rate_se``), a time's the sample
    sd over the root of n (None with fewer than two episodes, or all the same time: no spread)."""
    if statistic in ("success_rate", "intervention_rate"):
        return rate_se(stats[statistic], stats["n"])
    sd = stats["completion_time_sd_s"]
    return sd / math.sqrt(stats["n"]) if sd else None  # an se of 0 would make the fit's loss infinite


def summary_table(rows: list[dict]) -> str:
    """``rows`` as a fixed-width text table, numbers to 3 decimals, missing ones as "-"."""
    cell = lambda v: "-" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v)
    cells = [list(SUMMARY_COLUMNS)] + [[cell(r[c]) for c in SUMMARY_COLUMNS] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(SUMMARY_COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in cells)


# ---------------------------------------------------------------------------------- distributions

def distribution_episodes(folder, method: str, variants=None) -> list[tuple[dict, dict]]:
    """(manifest entry, :func:`~saps_mjx.core.trace_statistics.episode_samples`) of ``method``'s measured
    episodes in a pilot trace folder on ``variants`` (None: all), in session order; practice and
    interrupted episodes left out."""
    import pyarrow.parquet as pq

    from saps_mjx.core import trace_statistics as T
    from saps_mjx.pilot import read_manifest

    folder = pathlib.Path(folder)
    manifest = read_manifest(folder / "manifest.json")
    out = []
    for entry in sorted(manifest["episodes"], key=lambda e: e.get("entry", 0)):
        if entry.get("practice") or entry.get("outcome") == "interrupted" or entry["method"] != method \
                or is_watch(entry):
            continue
        if variants is not None and entry["variant"] not in variants:
            continue
        table = pq.read_table(folder / entry["file"], columns=["time_s", "command", "active", "done"])
        columns = {"time_s": table.column("time_s").to_numpy(), "active": table.column("active").to_numpy(),
                   "done": table.column("done").to_numpy(),
                   "command": np.array(table.column("command").to_pylist(), np.float64).reshape(-1, 7)}
        out.append((entry, T.episode_samples(columns, float(manifest["ctrl_dt"]))))
    return out


def distribution_target_fields(where: str, entry, scene, study, spec, variants) -> dict:
    """A pilot distribution target's numbers (``variants``, ``value``, ``se``, ``n``, ``distribution``,
    ``samples``, and every distribution's ``held_out`` samples) from its folder's measured episodes
    of the method; one-line errors
    name the field. ``spec`` is the method's registration: only teleoperation is recorded as the
    operator's command in simulation (the executed action is the command only there)."""
    from saps_mjx.core import trace_statistics as T
    from saps_mjx.pilot import read_manifest

    name = entry.distribution
    if not spec.forces_operator_active:
        raise UserError(f"{where}.method: a distribution target is a teleoperation cell (the operator alone, "
                        f"whose executed action is its command); {entry.method!r} is not one")
    for field in ("statistic", "value", "n", "se"):
        if getattr(entry, field) is not None:
            raise UserError(f"{where}.{field}: a distribution target's {field} comes from its traces; leave "
                            f"{field} out")
    folder = pathlib.Path(entry.pilot)
    if not (folder / "manifest.json").is_file():
        raise UserError(f"{where}.pilot: {entry.pilot!r} is not a pilot trace folder (no manifest.json)")
    try:
        traced = read_manifest(folder / "manifest.json")["scene"]
        episodes = distribution_episodes(folder, entry.method, variants)
    except (ValueError, OSError) as exc:
        raise UserError(f"{where}.pilot: {str(exc).split(': ', 1)[-1]}") from None
    if traced != scene.name:
        raise UserError(f"{where}.pilot: the traces are of scene {traced!r}, study {study.name!r} of {scene.name!r}")
    found = tuple(sorted({e["variant"] for e, _ in episodes}))
    outside = [v for v in found if study.variants is not None and v not in study.variants]
    if outside:
        raise UserError(f"{where}.pilot: variant {outside[0]!r} of the traces is not in study {study.name!r}")
    halves = [T.split([s for e, s in episodes if e["variant"] == v]) for v in found]  # each cell split alike
    fitted, held = [s for f, _ in halves for s in f], [s for _, h in halves for s in h]
    samples = T.pooled_samples(fitted, name)
    if len(samples) < 2:
        raise UserError(f"{where}.pilot: {entry.pilot!r} gives {len(samples)} {name} sample(s) of {entry.method!r} "
                        f"in its fitted episodes (every second measured episode is held out); at least 2 are needed")
    unit = T.DISTRIBUTIONS[name].unit
    return {"variants": found, "value": float(np.median(samples)), "n": len(fitted), "distribution": name,
            "se": T.se_of_difference(samples, samples[:0], unit, len(fitted), 1), "samples": tuple(map(float, samples)),
            "held_out": tuple((d, tuple(map(float, T.pooled_samples(held, d)))) for d in T.DISTRIBUTIONS)}


# ---------------------------------------------------------------------------------- watch and flag

def is_watch(entry: dict) -> bool:
    """A manifest entry of a watch-and-flag episode (no shared control, no shared-autonomy outcome)."""
    from saps_mjx.pilot import WATCH

    return entry.get("mode") == WATCH


def watch_episodes(folder) -> tuple[dict, list[tuple[dict, dict]]]:
    """(manifest, [(entry, columns)]) of ``folder``'s measured watch-and-flag episodes in session
    order (practice and interrupted ones left out); a folder that is not a trace folder is a
    one-line ValueError."""
    import pyarrow.parquet as pq

    from saps_mjx.pilot import WATCH_COLUMNS, read_manifest

    folder = pathlib.Path(folder)
    if not (folder / "manifest.json").is_file():
        raise UserError(f"pilot: {folder} is not a pilot trace folder (no manifest.json)")
    manifest = read_manifest(folder / "manifest.json")
    out = []
    for entry in sorted(manifest["episodes"], key=lambda e: e.get("entry", 0)):
        if not is_watch(entry) or entry.get("practice") or entry.get("outcome") == "interrupted":
            continue
        trace = folder / entry["file"]
        if not trace.is_file():
            raise UserError(f"pilot: {trace} is listed in {folder / 'manifest.json'} but missing")
        table = pq.read_table(trace)
        missing = [c for c in (*WATCH_COLUMNS, "action", "policy_action", "done") if c not in table.column_names]
        if missing:
            raise UserError(f"pilot: {trace} is listed as a watch-and-flag trace but has no {missing[0]} column")
        columns = {"done": table.column("done").to_numpy(), "flag": table.column("flag").to_numpy(),
                   "grip": table.column("grip").to_numpy()}
        for name in ("tcp", "subgoal", "objects", "action", "policy_action"):
            columns[name] = np.array(table.column(name).to_pylist(), np.float32)
        out.append((entry, columns))
    return manifest, out


def watch_thresholds(folder, operator: str | None = None, **overrides) -> dict:
    """The releasing operator's ``on_threshold`` and ``release_speed`` from ``folder``'s watch-and-flag
    episodes (:func:`saps_mjx.traces.watch_traces.fit_watch_thresholds`), judged with ``operator``'s
    parameters (default: the traced study's operator and its fixed ``operator_params``; a population's
    draws are not known, its operator's defaults stand in) and ``overrides`` (its evidence rate,
    reaction delay, test release length, hand-off region...). Besides the estimates:
    ``operator_params``, what to give a study (``operator_params = {release = "progress",
    on_threshold = ..., release_speed = ...}``) for each threshold with at least one event."""
    from saps_mjx.traces import watch_traces as W
    from saps_mjx.operators import operator_params

    manifest, episodes = watch_episodes(folder)
    config = manifest.get("config") or {}
    if operator is None:
        operator = config.get("operator", "human")
        fixed = {k: v for k, v in (config.get("operator_params") or {}).items()
                 if k not in ("on_threshold", "release_speed", "release")}
        overrides = {**fixed, **overrides}
    try:
        params = operator_params(operator, **overrides)
    except ValueError as exc:
        raise UserError(f"pilot: {str(exc)}") from None
    fit = W.fit_watch_thresholds([c for _, c in episodes], params, float(manifest["ctrl_dt"]))
    chosen = {name: round(fit[name]["value"], 4) for name in W.WATCH_PARAMETERS if fit[name]["value"] is not None}
    return {**fit, "operator": operator, "overrides": dict(overrides), "scene": manifest["scene"],
            "variants": sorted({e["variant"] for e, _ in episodes}),
            "operator_params": {"release": "progress", **chosen} if chosen else {}}


def watch_table(fit: dict) -> str:
    """A watch fit as a few lines of text: each threshold's estimate, its n and the values at the
    events, and what to give a study."""
    from saps_mjx.traces import watch_traces as W

    lines = [f"watch and flag: {fit['episodes']} episodes of {fit['scene']} ({', '.join(fit['variants']) or '-'}), "
             f"operator {fit['operator']}; {fit['unattributed']} events too near an episode's start"]
    for name, d in W.WATCH_PARAMETERS.items():
        e = fit[name]
        if e["value"] is None:
            lines.append(f"  {name}: no {d.per} to fit it from")
            continue
        at = np.quantile(e["at"], [0.1, 0.5, 0.9])
        lines.append(f"  {name} = {e['value']:.3f} {d.unit} from {e['n']} {d.per}s (at the events: "
                     f"10/50/90% {at[0]:.3f} / {at[1]:.3f} / {at[2]:.3f}; common bracket {e['low']:.3f}..{e['high']:.3f})")
    gaps = fit["region_release_gaps_m"]
    if gaps:
        lines.append(f"  {len(gaps)} releases in the hand-off region (gap to the subgoal, median {np.median(gaps):.3f} m)")
    if fit["operator_params"]:
        lines.append("  operator_params = {" + ", ".join(f"{k} = \"{v}\"" if isinstance(v, str) else f"{k} = {v}"
                                                         for k, v in fit["operator_params"].items()) + "}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- LeRobot

# LeRobot's dataset layout, version 2.1 (its docs' "LeRobotDataset v2.1": meta/info.json,
# meta/episodes.jsonl, meta/tasks.jsonl, meta/episodes_stats.jsonl, one Parquet file per episode).
LEROBOT_VERSION = "v2.1"
LEROBOT_CHUNK = 1000  # episodes per data/chunk-NNN folder, LeRobot's default chunks_size
LEROBOT_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
# trace column -> (LeRobot feature, dtype): the full physics state is the observation (no camera
# frames: the pilot renders none it keeps), the executed action the action; the rest beside them.
LEROBOT_FEATURES = {"physics": ("observation.state", "float32"), "action": ("action", "float32"),
                    "command": ("human.command", "float32"), "policy_action": ("policy.action", "float32"),
                    "alpha": ("policy.alpha", "float32"), "done": ("next.done", "bool"),
                    "success": ("next.success", "bool")}


def lerobot_episodes(folder) -> tuple[dict, list[dict]]:
    """(manifest, the entries a LeRobot dataset of ``folder`` holds): driven episodes that ended or
    were stopped by the person, practice and interrupted ones and watch-and-flag ones left out."""
    from saps_mjx.pilot import read_manifest

    folder = pathlib.Path(folder)
    path = folder / "manifest.json"
    if not path.is_file():
        raise UserError(f"pilot: {folder} is not a pilot trace folder (no manifest.json)")
    manifest = read_manifest(path)
    entries = [e for e in manifest["episodes"]
               if not e.get("practice") and e.get("outcome") != "interrupted" and not is_watch(e)]
    for e in entries:
        if not (folder / e["file"]).is_file():
            raise UserError(f"pilot: {folder / e['file']} is listed in {path} but missing")
    return manifest, entries


def feature_stats(values: np.ndarray) -> dict:
    """LeRobot's per-episode statistics of one feature: min, max, mean, std (per dimension) and count."""
    v = np.asarray(values, np.float64).reshape(len(values), -1)
    return {"min": v.min(0).tolist(), "max": v.max(0).tolist(), "mean": v.mean(0).tolist(),
            "std": v.std(0).tolist(), "count": [len(v)]}


def export_lerobot(folder, out) -> dict:
    """Write ``folder``'s driven episodes (:func:`lerobot_episodes`) to ``out`` in LeRobot's v2.1
    layout; ``out`` must not exist (nothing is half-written over another dataset). Its info.json."""
    import json
    import shutil
    import tempfile

    import pyarrow as pa
    import pyarrow.parquet as pq

    from saps_mjx.io.files import parquet_bytes

    manifest, entries = lerobot_episodes(folder)
    folder, out = pathlib.Path(folder), pathlib.Path(out)
    if out.exists():
        raise UserError(f"--export: {out} exists already; give a new folder")
    if not entries:
        raise UserError(f"--export: {folder} has no driven episode that ended or was stopped")
    from saps_mjx.scenes import get_scene

    fps = round(1.0 / float(manifest["ctrl_dt"]))
    tasks = list(dict.fromkeys(e["variant"] for e in entries))  # a task per variant: its instruction and name
    task_text = {v: f"{get_scene(manifest['scene']).description} ({v})" for v in tasks}
    out.parent.mkdir(parents=True, exist_ok=True)
    work = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        episodes, stats, features, index = [], [], None, 0
        for i, entry in enumerate(entries):
            table = pq.read_table(folder / entry["file"])
            n = table.num_rows
            columns = {"timestamp": pa.array(table.column("time_s").to_numpy().astype(np.float32)),
                       "frame_index": pa.array(np.arange(n, dtype=np.int64)),
                       "episode_index": pa.array(np.full(n, i, np.int64)),
                       "index": pa.array(np.arange(index, index + n, dtype=np.int64)),
                       "task_index": pa.array(np.full(n, tasks.index(entry["variant"]), np.int64))}
            arrays = {}
            for column, (name, dtype) in LEROBOT_FEATURES.items():
                values = table.column(column).to_pylist()
                arrays[name] = np.asarray(values, np.float32 if dtype == "float32" else bool)
                columns[name] = (pa.array(list(arrays[name]), pa.list_(pa.float32())) if arrays[name].ndim == 2
                                 else pa.array(arrays[name]))
            path = work / LEROBOT_DATA_PATH.format(episode_chunk=i // LEROBOT_CHUNK, episode_index=i)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(parquet_bytes(pa.table(columns)))
            if features is None:
                features = {name: {"dtype": dtype, "shape": [arrays[name].shape[1]] if arrays[name].ndim == 2 else [1],
                                   "names": None} for name, dtype in LEROBOT_FEATURES.values()}
                features.update({k: {"dtype": "float32" if k == "timestamp" else "int64", "shape": [1], "names": None}
                                 for k in ("timestamp", "frame_index", "episode_index", "index", "task_index")})
            episodes.append({"episode_index": i, "tasks": [task_text[entry["variant"]]], "length": n,
                             "method": entry["method"], "source_file": entry["file"], "outcome": entry["outcome"]})
            stats.append({"episode_index": i, "stats": {name: feature_stats(a) for name, a in arrays.items()}})
            index += n
        info = {"codebase_version": LEROBOT_VERSION, "robot_type": manifest["scene"], "total_episodes": len(entries),
                "total_frames": index, "total_tasks": len(tasks), "total_videos": 0,
                "total_chunks": (len(entries) - 1) // LEROBOT_CHUNK + 1, "chunks_size": LEROBOT_CHUNK, "fps": fps,
                "splits": {"train": f"0:{len(entries)}"}, "data_path": LEROBOT_DATA_PATH, "video_path": None,
                "features": features}
        meta = work / "meta"
        meta.mkdir()
        (meta / "info.json").write_text(json.dumps(info, indent=2) + "\n")
        lines = lambda rows: "".join(json.dumps(r) + "\n" for r in rows)
        (meta / "episodes.jsonl").write_text(lines(episodes))
        (meta / "tasks.jsonl").write_text(lines({"task_index": t, "task": task_text[v]} for t, v in enumerate(tasks)))
        (meta / "episodes_stats.jsonl").write_text(lines(stats))
        work.rename(out)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return info

"""A session: the episodes a person drives (practice first, then every method x variant x repeat in
a counterbalanced order) and their trace files (every step as Parquet beside the session's manifest,
created exclusively, replayed bit for bit)."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import pathlib

import mujoco
import numpy as np

from saps_mjx.io.results import PILOT_TRACE_FORMAT
from saps_mjx.sim.study import Study
from saps_mjx.core.errors import UserError
from saps_mjx.pilot.controls import (
    BUTTON_A, DEAD_ZONE, GRIPPER_KEY, KeyMap, LEFT_TRIGGER, LEFT_X, LEFT_Y, MOTION_KEYS, RIGHT_TRIGGER,
    RIGHT_Y, speed_cap,
)
from saps_mjx.pilot.episode import PilotEpisode, Step

SESSION_FORMAT = "saps-mjx-pilot-session/1"


@dataclasses.dataclass(frozen=True)
class PlanEntry:
    """One episode of a session: which method and variant, the episode's index in that cell (its
    initial state), its place in the session, whether it is practice, and its round (-1: practice)."""

    index: int
    method: str
    variant: str
    episode: int
    practice: bool
    round: int


def balanced_latin_square(n: int) -> list[list[int]]:
    """A Williams design over ``n`` conditions: rows are orders in which each condition takes each
    position once per ``n`` rows, and each condition follows each other one equally often (once
    over ``n`` rows for even ``n``; for odd ``n`` the square is followed by its mirror, 2n rows)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise UserError(f"methods: need at least one, got {n!r}")
    first, low, high = [0], 1, n - 1
    while len(first) < n:  # 0, 1, n-1, 2, n-2, ...
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [[(c + i) % n for c in first] for i in range(n)]
    return rows + [row[::-1] for row in rows] if n % 2 and n > 1 else rows


def session_plan(methods, variants, repeats: int, practice: int, seed: int, practice_method: str,
                 first_episode: int = 0) -> tuple[PlanEntry, ...]:
    """A session's episodes, drawn before the first: ``practice`` episodes of ``practice_method`` on
    the first variant, then ``repeats`` rounds, each running every method once in the order of the
    next row of a balanced Latin square (methods assigned to its symbols by ``seed``), every variant
    of a method in a seeded shuffled order. Round ``r`` drives episode ``first_episode + r`` of each
    cell, so every method sees the same initial states; practice takes the episodes after them, so
    no measured initial state is practised."""
    import random

    methods, variants = list(methods), list(variants)
    for name, given in (("methods", methods), ("variants", variants)):
        if not given or len(set(given)) != len(given):
            raise UserError(f"{name}: need at least one, each once, got {', '.join(map(str, given)) or 'none'}")
    for name, value in (("repeats", repeats), ("practice", practice)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (1 if name == "repeats" else 0):
            raise UserError(f"{name}: must be an integer >= {1 if name == 'repeats' else 0}, got {value!r}")
    rng = random.Random(seed)  # Python's Mersenne Twister: the same seed, the same plan
    symbols = rng.sample(methods, len(methods))
    square = balanced_latin_square(len(methods))
    entries = [PlanEntry(p, practice_method, variants[0], first_episode + repeats + p, True, -1)
               for p in range(practice)]
    for r in range(repeats):
        for symbol in square[r % len(square)]:
            for variant in rng.sample(variants, len(variants)):
                entries.append(PlanEntry(len(entries), symbols[symbol], variant, first_episode + r, False, r))
    return tuple(entries)


def practice_method_of(labels) -> str:
    """The method a practice block drives: teleoperation where the study has it (no arbitration, so
    the person learns the keys, the view and the arm's speed without a head start on any
    shared-autonomy method), else the first of ``labels``."""
    labels = list(labels)
    return "teleop" if "teleop" in labels else labels[0]


def session_record(study_name: str, plan, settings: dict) -> dict:
    """What ``session.json`` holds: the study, the settings the plan was drawn from, and the plan."""
    return json_ready({"format": SESSION_FORMAT, "study": study_name, **settings,
                       "plan": [dataclasses.asdict(e) for e in plan]})


def read_session(path) -> dict:
    """A ``session.json``, checked to be one; a damaged or foreign file is a one-line ValueError."""
    from saps_mjx.io.files import read_format_json

    return read_format_json(path, "--out", "pilot session", SESSION_FORMAT)


def plan_of(record: dict) -> tuple[PlanEntry, ...]:
    return tuple(PlanEntry(**e) for e in record["plan"])


def done_entries(folder) -> set[int]:
    """The plan entries of ``folder`` whose episode was driven to its end or stopped by the person
    (an episode cut off by the page going away is driven again on resume)."""
    path = pathlib.Path(folder) / "manifest.json"
    if not path.is_file():
        return set()
    return {int(e["entry"]) for e in read_manifest(path)["episodes"] if e.get("outcome") != "interrupted"}


def next_entry(plan, folder) -> PlanEntry | None:
    """The first entry of ``plan`` without a finished trace in ``folder`` (None: the session is done)."""
    done = done_entries(folder)
    return next((e for e in plan if e.index not in done), None)



# 2: a folder holds a session (method and variant per episode), gamepad columns; 1 is refused.
TRACE_FORMAT = PILOT_TRACE_FORMAT
PHYSICS_STATE = "mjSTATE_FULLPHYSICS"


def episode_file(index: int, attempt: int = 1) -> str:
    """The trace file of a session entry's ``attempt``-th drive (an interrupted episode is driven
    again from its start into a file of its own: no trace is ever replaced)."""
    return f"episode-{index:04d}.parquet" if attempt == 1 else f"episode-{index:04d}-{attempt}.parquet"


def write_new_file(path: pathlib.Path, data: bytes) -> None:
    """Write ``data`` to ``path``, which must not exist yet: the bytes go to a temporary file in the
    same folder, then are hard-linked into place, so the file appears whole or not at all and an
    existing one is never replaced (a one-line ValueError says so)."""
    import os
    import tempfile

    from saps_mjx.io.files import FILE_MODE

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
            os.fchmod(f.fileno(), FILE_MODE)
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise UserError(f"--out: {path} exists already; a trace is never replaced") from None
    finally:
        os.unlink(tmp)


def trace_table(steps: list[Step], held_keys: list[list[str]] | None = None,
                key_events: list[list[dict]] | None = None, pads: list[tuple] | None = None):
    """The steps as a pyarrow Table, one row per control step (its physics state is the one after the
    step's control); ``held_keys[i]`` are the keys held for step ``i``, ``key_events[i]`` the
    ``{"code", "down", "time_s"}`` presses and releases since the step before, ``time_s`` the episode
    time they arrived at, and ``pads[i]`` the gamepad's raw ``(axes, button values)`` (all empty when
    the command came from elsewhere or no pad was connected)."""
    import pyarrow as pa

    n = len(steps)
    held_keys = held_keys if held_keys is not None else [[] for _ in range(n)]
    key_events = key_events if key_events is not None else [[] for _ in range(n)]
    pads = pads if pads is not None else [((), ()) for _ in range(n)]
    if len(held_keys) != n or len(key_events) != n or len(pads) != n:
        raise UserError(f"held_keys/key_events/pads: one entry per step ({n}), "
                        f"got {len(held_keys)}/{len(key_events)}/{len(pads)}")
    vec = lambda field, dtype: pa.array([np.asarray(getattr(s, field), dtype) for s in steps],
                                        pa.list_(pa.from_numpy_dtype(dtype)))
    event = pa.struct([("code", pa.string()), ("down", pa.bool_()), ("time_s", pa.float64())])
    # a watch-and-flag episode's own columns (WATCH_COLUMNS): the flag and what the operator judges
    watch = {} if not steps or steps[0].flag is None else {
        "flag": pa.array([bool(s.flag) for s in steps], pa.bool_()), "tcp": vec("tcp", np.float32),
        "subgoal": vec("subgoal", np.float32), "grip": pa.array([float(s.grip) for s in steps], pa.float32()),
        "objects": pa.array([np.asarray(s.objects, np.float32).ravel() for s in steps], pa.list_(pa.float32()))}
    return pa.table({
        "step": pa.array([s.step for s in steps], pa.int32()),
        "time_s": pa.array([s.time_s for s in steps], pa.float64()),
        "held_keys": pa.array([sorted(k) for k in held_keys], pa.list_(pa.string())),
        "key_events": pa.array([[{"code": e["code"], "down": bool(e["down"]), "time_s": float(e.get("time_s", 0.0))}
                                 for e in evs] for evs in key_events], pa.list_(event)),
        "gamepad_axes": pa.array([[float(a) for a in axes] for axes, _ in pads], pa.list_(pa.float32())),
        "gamepad_buttons": pa.array([[float(b) for b in buttons] for _, buttons in pads], pa.list_(pa.float32())),
        "command": vec("command", np.float32),
        "active": pa.array([s.active for s in steps], pa.bool_()),
        "alpha": pa.array([s.alpha for s in steps], pa.float32()),
        "action": vec("action", np.float32),
        "policy_action": vec("policy_action", np.float32),
        "stage": pa.array([s.stage for s in steps], pa.int32()),
        "done": pa.array([s.done for s in steps], pa.bool_()),
        "success": pa.array([s.success for s in steps], pa.bool_()),
        "diverged": pa.array([s.diverged for s in steps], pa.bool_()),
        "physics": vec("physics", np.float64),
        **watch,
    })


OUTCOMES = ("ended", "stopped", "interrupted")  # the episode ran out; the person stopped it; the page went away
# A watch-and-flag trace's columns beside the others: the flag, the gripper, the expert machine's
# subgoal (3 each), its gripper command and the objects (n_objects x 3, flattened) when each step began.
WATCH_COLUMNS = ("flag", "tcp", "subgoal", "grip", "objects")
WATCH = "watch"  # a manifest's (and its entries') ``mode`` for watch-and-flag traces; none for driven ones


def manifest_entry(episode: PilotEpisode, file: str, entry: PlanEntry, outcome: str, code: dict | None = None) -> dict:
    """One episode's line in the manifest: its place in the session, its cell, how it ended, its
    results and the code it ran (a replay needs the same): ``code`` as
    :func:`~saps_mjx.io.run_metadata.code_version` gives it (None: read it now)."""
    from saps_mjx.io.run_metadata import code_version

    res = episode.result()
    limit_s = min(int(episode.slots.specs.variant["time_limit"][0]), episode.horizon) * episode.scene.ctrl_dt
    head = {"file": file, "entry": entry.index, "method": episode.method, "variant": episode.variant,
            "episode": episode.episode, "practice": entry.practice, "round": entry.round, "outcome": outcome,
            "steps": len(episode.steps), "ended": episode.finished, "time_limit_s": float(limit_s)}
    code = code if code is not None else code_version()
    if episode.watch:  # no shared control, so no shared-autonomy outcome: the policy's own, and the flags
        flags = np.array([bool(s.flag) for s in episode.steps])
        return {**head, "mode": WATCH, "policy_success": bool(res["success"]),
                "flagged_share": float(flags.mean()) if len(flags) else 0.0,
                "flag_onsets": int(np.sum(flags[1:] & ~flags[:-1]) + (flags[:1].sum() if len(flags) else 0)),
                "code": code}
    return {**head, "success": bool(res["success"]), "completion_time_s": float(res["completion_time_s"]),
            "intervention_rate": float(res["intervention_rate"]), "mean_alpha": float(res["mean_alpha"]),
            "code": code}


def session_manifest(episode: PilotEpisode, key_map: KeyMap | None = None) -> dict:
    """What a trace folder records of its episodes' set-up (every episode in it shares this; each
    episode's method and variant are in its own entry), as JSON reads it back."""
    from saps_mjx.io.run_metadata import versions

    study = episode.given_study
    return json_ready({
        "format": TRACE_FORMAT, "scene": study.scene, "study": study.name, "seed": study.seed,
        "ctrl_dt": episode.scene.ctrl_dt,
        "physics_state": PHYSICS_STATE,
        "physics_size": int(mujoco.mj_stateSize(episode.scene.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)),
        "speed_cap_m_s": speed_cap(), "motion_keys": MOTION_KEYS, "gripper_key": GRIPPER_KEY,
        "gamepad": {"left_x": LEFT_X, "left_y": LEFT_Y, "right_y": RIGHT_Y, "button_a": BUTTON_A,
                    "left_trigger": LEFT_TRIGGER, "right_trigger": RIGHT_TRIGGER, "dead_zone": DEAD_ZONE},
        "key_map": dataclasses.asdict(key_map) if key_map is not None else None,
        "config": study.to_dict(), "versions": versions(),
        **({"mode": WATCH} if episode.watch else {}), "episodes": []})


def json_ready(obj):
    """``obj`` as JSON reads it back (tuples as lists), so a stored config compares equal to a fresh one."""
    return json.loads(json.dumps(obj, default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x)))


def write_episode(folder, episode: PilotEpisode, held_keys=None, key_events=None,
                  key_map: KeyMap | None = None, pads=None, entry: PlanEntry | None = None,
                  outcome: str = "ended", code: dict | None = None) -> pathlib.Path:
    """Write ``episode``'s steps as ``folder/episode-NNNN.parquet`` (NNNN its ``entry``'s place in
    the session; without one, a one-episode entry numbered by the episode; a drive again of an
    interrupted entry gets ``episode-NNNN-K.parquet``, its K-th) and list it in
    ``folder/manifest.json``. The trace file is created exclusively (never replaced) and the manifest
    atomically. A folder holds one session: another study, seed, key map, configuration or versions
    is refused, and so are an entry as another cell and an entry already driven to its end or
    stopped. ``key_map`` is how held keys became commands (None: they came otherwise); ``code`` the
    code version to record (None: read now; a server reads it once, as git in a checkout is slow and
    takes its index lock)."""
    from saps_mjx.io.files import parquet_bytes, write_json

    if outcome not in OUTCOMES:
        raise UserError(f"outcome: one of {', '.join(OUTCOMES)}, got {outcome!r}")
    entry = entry if entry is not None else PlanEntry(episode.episode, episode.method, episode.variant,
                                                      episode.episode, False, 0)
    folder = pathlib.Path(folder)
    fresh = session_manifest(episode, key_map)
    path = folder / "manifest.json"
    manifest = read_manifest(path) if path.is_file() else fresh
    for field in ("format", "study", "seed", "key_map", "config", "versions", "mode"):
        if manifest.get(field) != fresh.get(field):
            shown = f" ({manifest.get(field)!r})" if field in ("study", "seed") else ""
            raise UserError(f"--out: {folder} holds traces of another {field}{shown}; choose another folder")
    before = [e for e in manifest["episodes"] if int(e["entry"]) == entry.index]
    for e in before:
        if (e["method"], e["variant"], e["episode"]) != (episode.method, episode.variant, episode.episode):
            raise UserError(f"--out: {folder}/{e['file']} is episode {e['episode']} of {e['method']} on "
                            f"{e['variant']}; choose another folder")
        if e.get("outcome") != "interrupted":
            raise UserError(f"--out: {folder}/{e['file']} holds entry {entry.index} of the session, "
                            f"{e.get('outcome')}; a trace is never replaced")
    name = episode_file(entry.index, len(before) + 1)
    write_new_file(folder / name, parquet_bytes(trace_table(episode.steps, held_keys, key_events, pads)))
    manifest["episodes"] = manifest["episodes"] + [manifest_entry(episode, name, entry, outcome, code)]
    manifest["written_at"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    write_json(path, manifest)
    return folder / name


def read_manifest(path: pathlib.Path) -> dict:
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"manifest: {path} is damaged (not JSON: {exc})") from None
    if isinstance(manifest, dict) and manifest.get("format") == "saps-mjx pilot trace 1":
        raise UserError(f"manifest: {path} is a pilot trace of format 1 (one method per folder); this "
                        f"saps-mjx reads {TRACE_FORMAT!r} only: replay it with the version that wrote it")
    if not isinstance(manifest, dict) or manifest.get("format") != TRACE_FORMAT:
        raise UserError(f"manifest: {path} is not a pilot trace manifest ({TRACE_FORMAT!r})")
    return manifest


def read_trace(path) -> tuple[dict, dict, dict]:
    """(the folder's manifest, this episode's entry in it, the trace's columns as numpy arrays)."""
    import pyarrow.parquet as pq

    path = pathlib.Path(path)
    manifest_path = path.parent / "manifest.json"
    if not path.is_file():
        raise UserError(f"--replay: no such trace file {str(path)!r}")
    if not manifest_path.is_file():
        raise UserError(f"--replay: no manifest.json beside {str(path)!r}")
    try:
        manifest = read_manifest(manifest_path)
    except ValueError as exc:
        raise UserError(f"--replay: {str(exc).removeprefix('manifest: ')}") from None
    entry = next((e for e in manifest["episodes"] if e["file"] == path.name), None)
    if entry is None:
        raise UserError(f"--replay: {manifest_path} does not list {path.name}")
    table = pq.read_table(path)
    columns = {name: table.column(name).to_pylist()
               for name in ("held_keys", "key_events", "gamepad_axes", "gamepad_buttons")}
    for name in ("command", "action", "policy_action", "physics"):
        columns[name] = np.array(table.column(name).to_pylist(), np.float64 if name == "physics" else np.float32)
    for name in ("step", "time_s", "active", "alpha", "stage", "done", "success", "diverged"):
        columns[name] = table.column(name).to_numpy()
    return manifest, entry, columns


@dataclasses.dataclass
class ReplayResult:
    matched: bool
    steps: int
    first_mismatch: int | None  # the first step whose action or physics differs (None: all equal)
    what: str                    # "action", "physics", "length" or ""


def study_from_config(config: dict) -> Study:
    """The study a manifest's ``config`` (``Study.to_dict()`` as JSON holds it) describes, validated."""
    from saps_mjx.sim.study import MethodSpec

    fields = dict(config)
    fields["methods"] = tuple(MethodSpec(**m) for m in fields["methods"])
    for name in ("variants", "calibrated"):
        if fields.get(name) is not None:
            fields[name] = tuple(fields[name])
    return Study(**fields).validated()


def replay(path) -> ReplayResult:
    """Drive a fresh episode of the trace's study with its recorded commands; compare the executed
    actions and physics states with the recorded ones, bit for bit."""
    manifest, entry, columns = read_trace(path)
    try:
        study = study_from_config(manifest["config"])
    except (TypeError, KeyError, ValueError) as exc:
        raise UserError(f"--replay: the manifest's study configuration does not load ({exc})") from None
    with PilotEpisode(study, entry["method"], entry["variant"], int(entry["episode"])) as episode:
        for i, command in enumerate(columns["command"]):
            if episode.finished:
                return ReplayResult(False, i, i, "length")
            s = episode.step(command)
            if not np.array_equal(s.action, columns["action"][i]):
                return ReplayResult(False, i + 1, i, "action")
            if not np.array_equal(s.physics, columns["physics"][i]):
                return ReplayResult(False, i + 1, i, "physics")
    return ReplayResult(True, len(columns["command"]), None, "")



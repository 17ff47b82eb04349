"""Every step of chosen episodes, kept beside a run's results: ``trajectories.parquet``.

``saps-mjx run --trajectories SPEC`` names the episodes. SPEC is a comma-separated list of items,
each ``EPISODE`` (that episode index of every variant the study runs) or ``VARIANT:EPISODE`` (that
episode of one variant): ``0,1`` or ``nominal:0,d0.29_dx-0.08_dy-0.28:3``. Every method of the
study is recorded for each chosen episode: the methods share its initial state and operator noise
(common random numbers), so their steps compare one to one.

An episode is determined by the study's seed and its indices, whatever the batch, so the chosen
episodes are rolled out again after the run, on the C engine, which records each control step's
physics state (:func:`saps_mjx.traces.render.record_episodes`). They are the run's episodes when the run
was on that engine too.

The file is a long table, one row per (variant, method, episode, step); :data:`COLUMNS` says what
each column holds. The scene, study and physics-state layout are columns and Parquet metadata, so
``saps-mjx render --from FILE`` draws an episode from the file alone, with no rollout.
"""

from __future__ import annotations

import json
import pathlib
import re
from collections.abc import Iterable, Sequence

import numpy as np
from saps_mjx.core.errors import UserError

FILE = "trajectories.parquet"
# The Parquet schema metadata key under which the file says what it holds (JSON).
METADATA_KEY = b"saps_mjx.traces.trajectories"
# What a row's ``physics`` holds: MuJoCo's full physics state (mj_getState/mj_setState), what the
# C engine records and what the renderer sets.
PHYSICS_STATE = "mjSTATE_FULLPHYSICS"
# Episodes rolled out in one batch while recording (a choice: render's scan for a default episode
# records this many in one batch; the trace of a batch is held in memory until it ends).
RECORD_BATCH_EPISODES = 32

COLUMNS = {
    "study": "the study's name",
    "scene": "the scene's name",
    "variant": "the variant (a cell's perturbation)",
    "method": "the method's label, as in episodes.csv",
    "episode": "the episode index within the (variant, method) cell",
    "step": "the control step, from 0",
    "time_s": "step x the scene's control period (s)",
    "alpha": "the policy's weight in the executed action at this step (NaN once the episode is done)",
    "human_active": "whether the operator's input counted as active at this step",
    "done": "whether the episode had ended by this step's observation (the controller no longer acts)",
    "stage": "task stages completed as of this step's observation",
    "success": "whether the task was complete as of this step (stage reached the variant's n_stages)",
    "ee_x": "end-effector (tool centre point) position x (m) that the step observed",
    "ee_y": "end-effector position y (m)",
    "ee_z": "end-effector position z (m)",
    "action": "the executed action: linear (3, m/s) and angular (3, rad/s) velocity, gripper (0 open .. 1 closed)",
    "physics": f"MuJoCo's {PHYSICS_STATE} state the step acted on (what render --from draws)",
}
NAME_COLUMNS = ("study", "scene", "variant", "method")
EPISODE_INDEX = re.compile(r"[0-9]+")  # ASCII digits only: str.isdigit also takes superscripts
ITEM_FORMS = "items EPISODE (that episode of every variant) or VARIANT:EPISODE, comma-separated, e.g. 0,1 or nominal:0"


# ---- the spec ----------------------------------------------------------------------------------
def parse_spec(spec: str, variants: Sequence[str], episodes: int) -> tuple[tuple[str, int], ...]:
    """The (variant, episode) pairs that ``spec`` names among a study's ``variants`` and
    ``episodes`` per cell, in the study's variant order then by episode, each once. Raises
    ``ValueError`` in one line naming ``--trajectories`` and what is allowed."""
    chosen: set[tuple[str, int]] = set()
    items = [item.strip() for item in spec.split(",")]
    if not any(items):
        raise UserError(f"--trajectories: empty; give {ITEM_FORMS}")
    for item in items:
        variant, colon, index = item.rpartition(":")  # variant names hold no colon; rpartition keeps it so
        if not EPISODE_INDEX.fullmatch(index) or (colon and not variant):
            raise UserError(f"--trajectories: {item!r} is neither EPISODE nor VARIANT:EPISODE; give {ITEM_FORMS}")
        episode = int(index)
        if episode >= episodes:
            raise UserError(f"--trajectories: episode {episode} in {item!r} is past the study's {episodes} "
                            f"episode(s) per cell (0 to {episodes - 1})")
        if colon and variant not in variants:
            raise UserError(f"--trajectories: unknown variant {variant!r}; the study runs {', '.join(variants)}")
        chosen.update((v, episode) for v in ([variant] if colon else variants))
    order = {v: i for i, v in enumerate(variants)}
    return tuple(sorted(chosen, key=lambda pair: (order[pair[0]], pair[1])))


def spec_text(pairs: Iterable[tuple[str, int]]) -> str:
    """``pairs`` as a spec of ``VARIANT:EPISODE`` items (what parse_spec reads back)."""
    return ",".join(f"{variant}:{episode}" for variant, episode in pairs)


def chosen_episodes(spec: str, study) -> tuple[tuple[str, int], ...]:
    """:func:`parse_spec` against the variants and episodes ``study`` runs."""
    from saps_mjx.scenes import get_scene

    variants = [v.name for v in get_scene(study.scene).select_variants(study.variants)]
    return parse_spec(spec, variants, study.episodes)


# ---- recording ---------------------------------------------------------------------------------
def n_stages(scene, variant: str) -> int:
    """The stages an episode of ``variant`` has to complete."""
    return int(scene.select_variants([variant])[0].params["n_stages"])


def episode_columns(labels: list[str], trace: list[dict], *, ctrl_dt: float, stages: int,
                    ee: slice | None) -> dict[str, np.ndarray]:
    """One recorded episode (:func:`saps_mjx.traces.render.record_episodes`' trace, leading method axis) as
    columns of its rows, method-major: every step of the first method, then of the next."""
    from saps_mjx.traces.render import per_step

    steps = per_step(trace)
    n_methods, n_steps = steps["alpha"].shape

    def stacked(key):  # (methods, steps, ...) flattened to rows
        values = np.stack([step[key] for step in trace], 1)
        return values.reshape(n_methods * n_steps, *values.shape[2:])

    stage = stacked("stage").astype(np.int64)
    columns = {
        "method": np.repeat(np.asarray(labels, dtype=object), n_steps),
        "step": np.tile(np.arange(n_steps, dtype=np.int64), n_methods),
        "time_s": np.tile(np.arange(n_steps) * ctrl_dt, n_methods),
        "alpha": steps["alpha"].astype(np.float64).ravel(),
        "human_active": steps["active"].ravel(),
        "done": steps["done"].ravel(),
        "stage": stage,
        "success": stage >= stages,
    }
    if ee is not None:
        position = stacked("sensordata")[:, ee].astype(np.float64)
        columns.update(ee_x=position[:, 0], ee_y=position[:, 1], ee_z=position[:, 2])
    columns["action"] = stacked("action").astype(np.float64)
    columns["physics"] = stacked("physics").astype(np.float64)
    return columns


def record(study, pairs: Sequence[tuple[str, int]]):
    """The trajectories of ``pairs`` (every method of ``study`` each) as one long DataFrame, rows in
    the order of ``pairs``, then method, then step."""
    from saps_mjx.traces.render import record_episodes
    from saps_mjx.scenes import get_scene

    scene = get_scene(study.scene)
    ee = scene.sensors.get("tcp_pos")
    parts: dict[tuple[str, int], dict] = {}
    for variant in dict.fromkeys(v for v, _ in pairs):
        episodes = [e for v, e in pairs if v == variant]
        stages = n_stages(scene, variant)
        for start in range(0, len(episodes), RECORD_BATCH_EPISODES):
            batch = episodes[start:start + RECORD_BATCH_EPISODES]
            labels, traces = record_episodes(study, variant, batch)
            for episode, trace in zip(batch, traces):
                columns = episode_columns(labels, trace, ctrl_dt=scene.ctrl_dt, stages=stages, ee=ee)
                parts[variant, episode] = {"variant": variant, "episode": episode, **columns}
    return trajectory_frame(study.name, scene.name, [parts[pair] for pair in pairs])


def trajectory_frame(study_name: str, scene_name: str, parts: list[dict]):
    """The long table of :data:`COLUMNS` from per-episode columns (``variant`` and ``episode`` scalar)."""
    import pandas as pd

    n_rows = [len(p["step"]) for p in parts]
    data = {"study": [study_name] * sum(n_rows), "scene": [scene_name] * sum(n_rows),
            "variant": np.repeat([p["variant"] for p in parts], n_rows),
            "episode": np.repeat(np.asarray([p["episode"] for p in parts], np.int64), n_rows)}
    for key in parts[0]:
        if key not in data:
            values = [p[key] for p in parts]
            data[key] = list(np.concatenate(values)) if values[0].ndim > 1 else np.concatenate(values)
    frame = pd.DataFrame({c: data[c] for c in COLUMNS if c in data})
    for column in NAME_COLUMNS:
        frame[column] = frame[column].astype(str).astype("category")
    return frame


# ---- the file ----------------------------------------------------------------------------------
def trajectory_bytes(frame, info: dict) -> bytes:
    """``frame`` as Parquet, the list columns fixed-width (their width is the state's size) and
    ``info`` under :data:`METADATA_KEY` in the schema metadata."""
    import pyarrow as pa

    from saps_mjx.io.files import parquet_bytes

    lists = [c for c in ("action", "physics") if c in frame.columns]
    table = pa.Table.from_pandas(frame.drop(columns=lists), preserve_index=False)
    for column in lists:
        values = np.stack(frame[column].to_numpy()) if len(frame) else np.zeros((0, 0))
        table = table.append_column(column, pa.FixedSizeListArray.from_arrays(
            pa.array(values.ravel()), values.shape[1]))
    return parquet_bytes(table, {METADATA_KEY: json.dumps(info, sort_keys=True).encode()})


def file_info(study, pairs: Sequence[tuple[str, int]], frame) -> dict:
    """What the file says of itself: enough to render it with nothing else at hand."""
    import mujoco

    from saps_mjx.scenes import get_scene

    scene = get_scene(study.scene)
    return {"study": study.name, "scene": scene.name, "seed": study.seed, "ctrl_dt": scene.ctrl_dt,
            "engine": "mujoco", "mujoco": mujoco.__version__, "physics_state": PHYSICS_STATE,
            "physics_size": len(frame["physics"].iloc[0]), "episodes": spec_text(pairs),
            "methods": [str(m) for m in frame["method"].unique()]}


def write(path, study, pairs: Sequence[tuple[str, int]], frame) -> dict:
    """``frame`` (:func:`record`) as ``path``, atomically (a temporary file beside it, then renamed,
    with a normal file's mode); returns the file's :func:`file_info`."""
    from saps_mjx.io.files import atomic_write_bytes

    info = file_info(study, pairs, frame)
    atomic_write_bytes(path, trajectory_bytes(frame, info))
    return info


def keep(folder, study, pairs: Sequence[tuple[str, int]], spec: str) -> dict:
    """Record ``pairs`` of ``study`` into ``folder``/:data:`FILE`; returns what the run's manifest
    records of it: the spec as given, the episodes it named, the file and the engine."""
    info = write(pathlib.Path(folder) / FILE, study, pairs, record(study, pairs))
    return {"spec": spec, "episodes": info["episodes"], "file": FILE, "engine": info["engine"]}


def read(path) -> tuple[object, dict]:
    """(the long table, the file's info); ``ValueError`` in one line naming ``--from`` when
    ``path`` is no trajectories file."""
    import pandas as pd
    import pyarrow.parquet as pq

    path = pathlib.Path(path)
    try:
        metadata = pq.read_schema(path).metadata or {}
    except (OSError, ValueError) as exc:  # missing, unreadable or not Parquet (pyarrow's errors are both)
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise UserError(f"--from {path}: cannot read it as Parquet ({reason})") from None
    if METADATA_KEY not in metadata:
        raise UserError(f"--from {path}: not a trajectories file (written by saps-mjx run --trajectories)")
    return pd.read_parquet(path), json.loads(metadata[METADATA_KEY])


def stored_episodes(frame) -> list[tuple[str, int]]:
    """The (variant, episode) pairs the table holds, in its order."""
    pairs = frame[["variant", "episode"]].drop_duplicates()
    return [(str(v), int(e)) for v, e in pairs.itertuples(index=False)]


def pick_episode(stored: Sequence[tuple[str, int]], variant: str | None, episode: int | None) -> tuple[str, int]:
    """The first stored pair matching ``variant`` and ``episode`` (either may be None: any);
    ``ValueError`` in one line listing what is stored when none does."""
    for pair in stored:
        if variant in (None, pair[0]) and episode in (None, pair[1]):
            return pair
    asked = (f"{variant}:{episode}" if variant is not None and episode is not None
             else f"variant {variant!r}" if variant is not None else f"episode {episode}")
    raise UserError(f"--from: {asked} is not stored; the file holds {spec_text(stored)}")


def stored_trace(frame, variant: str, episode: int) -> tuple[list[str], list[dict]]:
    """(method labels, a trace as :func:`saps_mjx.traces.render.record_episodes` gives it, with the keys
    rendering reads) of one stored episode."""
    rows = frame[(frame["variant"] == variant) & (frame["episode"] == episode)]
    labels = [str(m) for m in dict.fromkeys(rows["method"])]
    by_method = [rows[rows["method"] == label].sort_values("step") for label in labels]
    alpha = np.stack([np.nan_to_num(r["alpha"].to_numpy(np.float64)) for r in by_method])
    active = np.stack([r["human_active"].to_numpy(bool) for r in by_method])
    done = np.stack([r["done"].to_numpy(bool) for r in by_method])
    physics = np.stack([np.stack(r["physics"].to_numpy()) for r in by_method])
    # render.per_step reads running sums (what the controller keeps); their steps give back alpha
    # and the active steps
    alpha_sum, active_steps = np.cumsum(alpha, 1), np.cumsum(active, 1)
    trace = [{"alpha_sum": alpha_sum[:, t], "active_steps": active_steps[:, t], "done": done[:, t],
              "physics": physics[:, t]} for t in range(physics.shape[1])]
    return labels, trace

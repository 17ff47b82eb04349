"""Results as the field analyses them: pandas DataFrames, and Parquet files beside the CSV.

``saps_mjx.load(DIR)`` reads any results folder a command wrote (run, sweep, screen, validate's
prediction runs) into one DataFrame of episodes with proper dtypes: flags as booleans, names as
categories, counts as integers, and the folder's manifest in ``DataFrame.attrs``.
``saps_mjx.load_sweep(DIR)`` adds the sweep's arms and names the parameters swept, so that
``df.groupby(parameters).success.mean()`` is the sweep's table.

Parquet keeps those dtypes on disk (CSV loses them: booleans come back as 0/1); every results folder
gets ``episodes.parquet`` beside ``episodes.csv``, and a folder with only the CSV still loads.
"""

from __future__ import annotations

import json
import os
import pathlib
import tempfile

from saps_mjx.io.files import FILE_MODE
from saps_mjx.io.results import FLAG_FIELDS, ROW_KEYS
from saps_mjx.core.errors import UserError

EPISODES_CSV = "episodes.csv"
EPISODES_PARQUET = "episodes.parquet"
MANIFEST = "manifest.json"

COUNT_COLUMNS = ("episode", "seed", "variant_index", "stages_done", "n_stages", "steps")  # whole numbers
NAME_COLUMNS = (*[k for k in ROW_KEYS if k != "episode"], "method_name", "operator_type", "interface", "arm")


def episodes_frame(rows: list[dict]):
    """One row per episode, typed: flags bool, counts int64, names categorical, the rest float."""
    import pandas as pd

    frame = pd.DataFrame(rows)
    for col in frame.columns:
        if col in FLAG_FIELDS:
            frame[col] = frame[col].astype(bool)
        elif col in COUNT_COLUMNS:
            frame[col] = frame[col].astype("int64")
        elif col in NAME_COLUMNS:
            frame[col] = frame[col].fillna("").astype(str).astype("category")
        elif frame[col].dtype == object:
            numeric = pd.to_numeric(frame[col], errors="coerce")
            blank = frame[col].isna() | (frame[col].astype(str) == "")
            frame[col] = numeric if bool((numeric.notna() | blank).all()) else frame[col].astype(str)
    return frame


def write_parquet(path, rows: list[dict]) -> None:
    """``rows`` as a Parquet file of :func:`episodes_frame`'s dtypes, written atomically."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        episodes_frame(rows).to_parquet(tmp, index=False)
        os.chmod(tmp, FILE_MODE)  # mkstemp's 0600 would make the file private
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def _episodes_file(path: pathlib.Path) -> pathlib.Path:
    if path.is_file():
        return path
    for name in (EPISODES_PARQUET, EPISODES_CSV):
        if (path / name).is_file():
            return path / name
    raise FileNotFoundError(f"{path}: no {EPISODES_PARQUET} or {EPISODES_CSV} (is it a results folder?)")


def load(path):
    """The episodes of a results folder (or of one episodes file) as a typed DataFrame; the folder's
    manifest, when there is one, is in ``frame.attrs["manifest"]``. A pilot trace folder gives its
    steps (:func:`pilot_steps`)."""
    import pandas as pd

    from saps_mjx.io.results import read_episodes

    if pilot_manifest(pathlib.Path(path)) is not None:
        return pilot_steps(path)
    file = _episodes_file(pathlib.Path(path))
    frame = pd.read_parquet(file) if file.suffix == ".parquet" else episodes_frame(read_episodes(file))
    manifest = file.parent / MANIFEST
    if manifest.is_file():
        frame.attrs["manifest"] = json.loads(manifest.read_text(encoding="utf-8"))
    return frame


# What a pilot step row carries of its episode's manifest entry, before the trace's own columns.
PILOT_EPISODE_COLUMNS = ("file", "entry", "method", "variant", "episode", "practice", "round", "outcome")


def pilot_manifest(folder: pathlib.Path) -> dict | None:
    """A pilot trace folder's manifest (None: the folder is not one)."""
    from saps_mjx.io.results import PILOT_TRACE_FORMAT

    path = folder / MANIFEST
    if not folder.is_dir() or not path.is_file():
        return None
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return manifest if isinstance(manifest, dict) and manifest.get("format") == PILOT_TRACE_FORMAT else None


def pilot_steps(folder):
    """A pilot trace folder's steps, one row per control step of every episode in the manifest's
    order (interrupted and practice ones included: ``outcome`` and ``practice`` tell them), led by
    the episode's :data:`PILOT_EPISODE_COLUMNS`; vectors (command, action, physics...) are lists.
    The manifest is in ``frame.attrs["manifest"]``."""
    import pandas as pd

    folder = pathlib.Path(folder)
    manifest = pilot_manifest(folder)
    if manifest is None:
        raise UserError(f"pilot: {folder} is not a pilot trace folder (no manifest.json of its format)")
    parts = []
    for entry in manifest["episodes"]:
        trace = folder / entry["file"]
        if not trace.is_file():
            raise UserError(f"pilot: {trace} is listed in {folder / MANIFEST} but missing")
        steps = pd.read_parquet(trace)
        for i, name in enumerate(PILOT_EPISODE_COLUMNS):
            steps.insert(i, name, entry[name])
        parts.append(steps)
    frame = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=list(PILOT_EPISODE_COLUMNS))
    for name in ("file", "method", "variant", "outcome"):
        frame[name] = frame[name].astype(str).astype("category")
    frame.attrs["manifest"] = manifest
    return frame


def load_sweep(path):
    """:func:`load` with the sweep's ``arm`` column and ``frame.attrs["parameters"]``: the columns
    that take more than one value (the parameters the sweep varied). Group by ``arm`` for one row
    per method setting: grouping by the parameters alone mixes methods, because parameters a method
    does not use are filled with their defaults. An arm label that covers two settings of a
    parameter is refused (ValueError naming both), so an ``arm`` group never mixes settings."""
    from saps_mjx.statistics.rows import ARM, param_columns, swept_columns, value_key, with_arms

    frame = load(path)
    records = frame.to_dict("records")
    if ARM not in frame.columns:
        records = with_arms(records)
        frame[ARM] = pd_categorical([r[ARM] for r in records])
    settings: dict[tuple, object] = {}
    columns = param_columns(records)
    for r in records:
        for column in columns:
            if column in r:
                seen = settings.setdefault((r[ARM], column), r[column])
                if value_key(seen) != value_key(r[column]):
                    raise UserError(f"{path}: arm {r[ARM]!r} has two values of {column} ({seen!r} and "
                                    f"{r[column]!r}); give each setting its own method label")
    frame.attrs["parameters"] = swept_columns(records)
    return frame


def pd_categorical(values):
    """``values`` as a pandas categorical, its categories in first-appearance order."""
    import pandas as pd

    return pd.Categorical(values, categories=list(dict.fromkeys(values)))


def write_episodes(folder, rows: list[dict]) -> None:
    """A results folder's episodes, as ``episodes.csv`` (any tool reads it) and ``episodes.parquet``
    (dtypes kept)."""
    from saps_mjx.io.files import write_csv

    folder = pathlib.Path(folder)
    write_csv(folder / EPISODES_CSV, rows)
    write_parquet(folder / EPISODES_PARQUET, rows)

"""The results catalogue: what one episode's row holds, the metrics read from rows, and reading rows back.

Every command that writes or reads episodes (run, sweep, screen, calibrate, sensitivity, validate,
report) names its columns from here, so a metric is spelled once.
"""

from __future__ import annotations

from saps_mjx.core.errors import UserError

ROW_KEYS = ("scene", "variant", "method", "episode")  # what names an episode in a results file
RESULT_FIELDS = ("success", "diverged", "stages_done", "n_stages", "completion_time_s", "intervention_rate",
                 "ee_path_m", "mean_alpha", "steps")  # what the controller measures of each episode
FLAG_FIELDS = ("success", "diverged")  # booleans, written 0/1
# A pilot trace folder's manifest format (saps_mjx.pilot writes it; saps_mjx.load reads its steps).
PILOT_TRACE_FORMAT = "saps-mjx pilot trace 2"

# A metric that targets, outputs and claims speak of -> the result column whose mean it is.
METRIC_COLUMNS = {"success_rate": "success", "intervention_rate": "intervention_rate",
                  "completion_time_s": "completion_time_s"}
RATE_METRICS = ("success_rate", "intervention_rate")  # fractions in [0, 1]; the others are seconds


def read_episodes(path) -> list[dict]:
    """The rows of an ``episodes.csv``, checked: every column a report needs, flags 0/1 and numbers
    where numbers belong; a damaged file is a one-line ValueError naming the line and the column."""
    from saps_mjx.io.files import read_csv

    rows = read_csv(path)
    if not rows:
        raise UserError(f"{path}: no episodes")
    missing = [c for c in (*ROW_KEYS, *RESULT_FIELDS) if c not in rows[0]]
    if missing:
        raise UserError(f"{path}: not an episodes file (no column {', '.join(missing)})")
    for line, row in enumerate(rows, start=2):
        for field in RESULT_FIELDS:
            ok = row[field] in (0, 1) if field in FLAG_FIELDS else isinstance(row[field], (int, float))
            if not ok:
                raise UserError(f"{path}: line {line}: {field} is {row[field]!r}, not a "
                                f"{'0/1 flag' if field in FLAG_FIELDS else 'number'}")
        row["success"], row["diverged"] = bool(row["success"]), bool(row["diverged"])
    return rows

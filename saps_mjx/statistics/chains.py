"""The SAPS paper's CALVIN long-horizon columns, computed from run_study rows of chain episodes.

A chain is five subtasks run in order with persistent state; it stops at its first failure. From a
row's ``stages_done`` (subtasks completed, 0..n_stages) and ``n_stages``:

- a chain *attempted* ``stages_done + 1`` subtasks if it failed, all ``n_stages`` if it completed;
- ST-SR = subtasks succeeded / subtasks attempted (pooled over the method's chains);
- Mean/5 = mean subtasks completed per chain;
- ST-k = fraction of chains with ``stages_done >= k`` (k = 1..5);
- EE path (m) and Timesteps are per attempted subtask (pooled): the paper's Teleoperation row has
  299.7 timesteps under a 360-step subtask timeout and its 3x-timeout row 484.8 > 360, so its
  columns are per subtask, not per chain;
- Human % = mean per-episode fraction of steps with active human input (``intervention_rate``).
"""

from __future__ import annotations

from saps_mjx.statistics.rows import group_rows

N_POSITIONS = 5  # subtasks per chain in the paper's CALVIN evaluation


def attempted(row: dict) -> int:
    """Subtasks a chain attempted: up to and including its first failure."""
    done, n = int(row["stages_done"]), int(row["n_stages"])
    return n if done >= n else done + 1


def _method_row(method: str, rows: list[dict]) -> dict:
    n = len(rows)
    done = [int(r["stages_done"]) for r in rows]
    tries = sum(attempted(r) for r in rows)
    out = {"method": method, "chains": n,
           "st_sr": sum(done) / tries,
           "mean_completed": sum(done) / n}
    for k in range(1, N_POSITIONS + 1):
        out[f"st_{k}"] = sum(d >= k for d in done) / n
    out["ee_path_m"] = sum(float(r["ee_path_m"]) for r in rows) / tries
    out["timesteps"] = sum(float(r["steps"]) for r in rows) / tries
    out["human_pct"] = 100.0 * sum(float(r["intervention_rate"]) for r in rows) / n
    return out


def chain_table(rows: list[dict]) -> list[dict]:
    """One dict of the paper's CALVIN columns per method, in the order methods first appear."""
    return [_method_row(m, rs) for m, rs in group_rows(rows, lambda r: r["method"]).items()]

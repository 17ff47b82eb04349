"""The synthetic operator's steps, recorded on the C engine, as a pilot trace reads them.

``calibrate`` fits an operator to a person's distributions (:mod:`saps_mjx.core.trace_statistics`) by
rolling out candidate studies with every control step recorded (the C engine's ``trace``, as
``render`` and ``run --trajectories`` record), and reducing each episode to the same statistics a
pilot trace gives. :class:`StepRoller` has :class:`~saps_mjx.rollout.candidates.CandidateRoller`'s
interface: a list of candidate studies in, one list of episode rows per candidate out, each row
with the study's metrics and its episode's ``samples``.

:func:`write_pilot_folder` records a study's synthetic operator as a pilot trace folder (the
pilot's own trace table and manifest format): a "person" whose parameters are known, to check that
a fit recovers them.
"""

from __future__ import annotations

import numpy as np

from saps_mjx.sim.study import Study


_KEPT: dict = {}
# Episodes recorded in one batch at most (a choice: a batch's trace keeps every step's physics state
# and sensors in memory until it ends, slots x steps x values x 8 B; on libero-pro at twice its time
# limits, 128 x 1040 x (138 + 70) x 8 B = 220 MB).
MAX_RECORD_SLOTS = 128


def _engine(scene: str, policy: str, operator: str, horizon: int, time_limit_scale: float):
    """One C-engine set-up and rollout, kept for the process (one at a time: another closes it), so
    that a fit's generations, its held-out check and a folder recorded beforehand compile the
    rollout once per batch size."""
    from saps_mjx.rollout.setup import set_up

    key = (scene, policy, operator, horizon, time_limit_scale)
    if key not in _KEPT:
        for setup, _ in _KEPT.values():
            setup.close()
        _KEPT.clear()
        setup = set_up(scene, policy=policy, operator=operator, backend="mujoco", horizon=horizon,
                       time_limit_scale=time_limit_scale)
        _KEPT[key] = (setup, setup.rollout())
    return _KEPT[key]


def engine_for(study: Study, variants=None):
    """The kept set-up and rollout for ``study`` on ``variants`` (default: the study's)."""
    from saps_mjx.scenes import get_scene
    from saps_mjx.rollout.setup import horizon_for

    variants = tuple(variants) if variants is not None else study.variants
    horizon = horizon_for(get_scene(study.scene), variants, study.time_limit_scale)
    return _engine(study.scene, study.policy, study.operator, horizon, study.time_limit_scale)


def recorded_rows(study: Study, candidates: list[Study], episodes: range, size: int | None = None,
                  variants=None) -> list[list[dict]]:
    """Episodes ``episodes`` of every cell of each candidate (studies of ``study``'s shape), rolled
    out in batches of ``size`` slots (at most :data:`MAX_RECORD_SLOTS`; padding repeats the last
    episode), every step recorded; one list of rows per candidate: the cell, the episode, the
    study's metrics, ``samples`` and the episode's ``_columns``."""
    import jax
    import jax.numpy as jnp

    from saps_mjx.rollout.grid import build_cells

    setup, engine = engine_for(study, variants)
    built = [build_cells(s.replace(episodes=episodes.stop), setup.scene) for s in candidates]
    cells = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[c for c, _ in built])
    meta = [dict(m, _owner=k) for k, (_, ms) in enumerate(built) for m in ms]
    flat = np.array([c * episodes.stop + e for c in range(len(meta)) for e in episodes])
    batch = min(max(size or len(flat), len(flat)), MAX_RECORD_SLOTS)
    by_owner: list[list[dict]] = [[] for _ in candidates]
    for start in range(0, len(flat), batch):
        part = flat[start:start + batch]
        for f, row in zip(part, recorded_batch(setup, engine, study, cells, episodes.stop, len(meta), part, batch)):
            m = meta[f // episodes.stop]
            row.update({k: v for k, v in m.items() if k != "_owner"}, episode=int(f % episodes.stop))
            by_owner[m["_owner"]].append(row)
    return by_owner


def recorded_batch(setup, engine, study: Study, cells, episodes: int, n_cells: int, flat, size: int) -> list[dict]:
    """One batch of grid elements ``flat`` (padded to ``size`` slots) rolled out with every step
    recorded: per element, the study's metrics, its ``samples`` and its ``_columns``."""
    from saps_mjx.core import trace_statistics as T
    from saps_mjx.rollout.grid import chunk_specs
    from saps_mjx.traces.render import per_step

    padded = np.concatenate([flat, np.repeat(flat[-1:], size - len(flat))])
    specs = chunk_specs(cells, study.seed, episodes, 0, size, n_cells * episodes, study.population, flat=padded)
    trace: list = []
    results = engine(specs, trace=trace)
    steps = per_step(trace)
    action = np.stack([t["action"] for t in trace], 1)
    stage = np.stack([t["stage"] for t in trace], 1)
    n_stages = np.asarray(specs.variant["n_stages"])
    dt = setup.scene.ctrl_dt
    limit_s = np.minimum(np.asarray(specs.variant["time_limit"]), setup.horizon) * dt
    rows = []
    for i in range(len(flat)):
        columns = T.simulated_columns(action[i], steps["active"][i], steps["done"][i], dt)
        row = {k: np.asarray(v)[i].item() for k, v in results.items()}
        row.update(samples=T.episode_samples(columns, dt), time_limit_s=float(limit_s[i]))
        columns.update(stage=stage[i], success=stage[i] >= n_stages[i])
        rows.append({**row, "_columns": columns})
    return rows


class StepRoller:
    """Rolls lists of candidate studies of ``study``'s shape with every step recorded, in batches of
    one size (``per_round`` episodes), so the rollout compiles once. Whatever ``setup``'s backend
    and ``settings``' batch size, it records on the C engine (only it records every step) in one
    batch per round."""

    backend_name = "mujoco"

    def __init__(self, setup, study: Study, per_round: int, settings=None, log=lambda _: None):
        self.study, self.compiled, self.log = study, per_round, log

    def rows(self, candidates: list[Study]) -> list[list[dict]]:
        rows = recorded_rows(self.study, candidates, range(self.study.episodes), self.compiled)
        for owner in rows:
            for r in owner:
                r.pop("_columns")
        return rows


# ---------------------------------------------------------------------------------- as a pilot folder

def pilot_steps(columns: dict) -> list:
    """A recorded episode's columns as the pilot's :class:`~saps_mjx.pilot.Step` records, up to and
    including the step that saw the episode end (where a pilot stops driving)."""
    from saps_mjx.pilot import Step

    done = np.asarray(columns["done"], bool)
    n = int(np.argmax(done)) + 1 if done.any() else len(done)
    zeros = np.zeros(7, np.float32)
    return [Step(step=t, time_s=float(columns["time_s"][t]), command=np.asarray(columns["command"][t], np.float32),
                 active=bool(columns["active"][t]), alpha=0.0, action=np.asarray(columns["command"][t], np.float32),
                 policy_action=zeros, stage=int(columns["stage"][t]), done=bool(done[t]), success=bool(columns["success"][t]), diverged=False,
                 physics=np.zeros(0)) for t in range(n)]


def write_pilot_folder(folder, study: Study, method: str, variant: str, episodes: range, size: int | None = None):
    """Record ``method`` (a teleoperation method) of ``study`` on ``variant`` for ``episodes`` and write
    them to ``folder`` as a pilot session would: ``episode-NNNN.parquet`` (the pilot's trace table;
    its physics, stage and policy columns are left empty: the statistics never read them) and a
    ``manifest.json`` of the pilot's trace format. Returns the recorded rows (with ``_columns``)."""
    import pathlib

    from saps_mjx import pilot
    from saps_mjx.io.files import atomic_write_bytes, parquet_bytes, write_json
    from saps_mjx.scenes import get_scene

    one = study.replace(methods=(pilot.method_of(study, method),), variants=(variant,))
    (rows,) = recorded_rows(one, [one], episodes, size, variants=study.variants)
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, row in enumerate(rows):
        name = pilot.episode_file(i)
        atomic_write_bytes(folder / name, parquet_bytes(pilot.trace_table(pilot_steps(row["_columns"]))))
        entries.append({"file": name, "entry": i, "method": method, "variant": variant, "episode": row["episode"],
                        "practice": False, "round": i, "outcome": "ended", "steps": len(row["_columns"]["done"]),
                        "time_limit_s": row["time_limit_s"],
                        "success": bool(row["success"]), "completion_time_s": float(row["completion_time_s"]),
                        "intervention_rate": float(row["intervention_rate"]), "synthetic": True})
    write_json(folder / "manifest.json", pilot.json_ready({
        "format": pilot.TRACE_FORMAT, "scene": study.scene, "study": study.name, "seed": study.seed,
        "ctrl_dt": get_scene(study.scene).ctrl_dt, "config": one.to_dict(), "episodes": entries,
        "recorded_from": "the synthetic operator (saps_mjx.traces.step_records.write_pilot_folder)"}))
    return rows


def held_out(study: Study, targets, size: int) -> list[dict]:
    """Every distribution of each cell with a distribution target, compared
    (:func:`saps_mjx.core.trace_statistics.compare`): the person's held-out episodes against the fitted
    ``study``'s operator on episodes the fit never rolled out (the next ``study.episodes`` of each
    cell, same seed), one rollout per cell; ``fitted`` says whether it was a target."""
    from saps_mjx.core import trace_statistics as T

    cells: dict[tuple, list] = {}
    for t in targets:
        cells.setdefault((t.method, t.variants, t.held_out), []).append(t)  # one person's cell
    out = []
    for (method, variants, _), ts in cells.items():
        one = study.replace(methods=tuple(m for m in study.methods if m.display == method), variants=variants)
        (rows,) = recorded_rows(one, [one], range(study.episodes, 2 * study.episodes), size, variants=study.variants)
        person = dict(ts[0].held_out)
        where = variants[0] if len(variants) == 1 else f"{len(variants)} variants"
        for name in T.DISTRIBUTIONS:
            simulated = T.pooled_samples([r["samples"] for r in rows], name)
            out.append({"label": f"{method} {name} on {where}", "method": method, "variants": list(variants),
                        "fitted": any(t.distribution == name for t in ts),
                        **T.compare(name, np.asarray(person[name], np.float64), simulated)})
    return out

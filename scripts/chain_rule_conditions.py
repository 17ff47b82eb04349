"""Why the passing rule did not fire: at each step of a broken Cosine chain's stopping stage where the
operator watches with the robot within 6 cm of its subgoal, the rule's conditions (the gap against the
tolerance, the speed along the plan's next leg, whether the waypoint follows the objects), recomputed
from the recorded operator states. A diagnosis only; it changes nothing::

    python scripts/chain_rule_conditions.py > experiments/chains/calvin-chains-offset-in-passing/rule_conditions.json
"""
import csv, json, pathlib
import numpy as np
import jax, jax.numpy as jnp

ROOT = pathlib.Path(__file__).resolve().parents[1]
from saps_mjx.backends import mujoco_backend
from saps_mjx.experiments import get_study
from saps_mjx.rollout.grid import build_cells, chunk_specs
from saps_mjx.rollout.setup import set_up_study
from saps_mjx.scenes.base import stage_row
from saps_mjx.operators import get_operator

plain = mujoco_backend.trace_step


def with_state(sensordata, physics_state, state):
    """The backend's step record with the operator's state beside it."""
    return {**plain(sensordata, physics_state, state), "op": jax.tree.map(np.asarray, state.operator)}


mujoco_backend.trace_step = with_state

STUDY = "calvin-chains-offset-in-passing"
seed = json.loads((ROOT / "experiments/chains" / STUDY / "preregistration.json").read_text())["seed"]
rows = {(r["method"], r["variant"], int(r["episode"])): r for r in csv.DictReader(open(ROOT / "experiments/chains" / STUDY / STUDY / "episodes.csv"))}
out = {}
for variant, episode in (("chain_06", 1), ("chain_09", 1)):
    study = get_study(STUDY)
    study = study.replace(seed=seed, episodes=3, variants=(variant,),
                          methods=tuple(x for x in study.methods if x.name == "cosine")).validated()
    setup = set_up_study(study, backend="mujoco")
    cells, meta = build_cells(study, setup.scene)
    specs = chunk_specs(cells, study.seed, study.episodes, 0, 1, study.episodes, study.population,
                        flat=np.array([episode]))
    trace = []
    with setup:
        setup.rollout()(specs, trace=trace)
    scene = setup.scene
    op = get_operator("human", scene)  # perception is the human preset's, whichever subgoal rule it runs
    p = jax.tree.map(lambda x: x[0], specs.operator)
    var = jax.tree.map(lambda x: x[0], specs.variant)
    stage_done = int(rows[("cosine", variant, episode)]["stages_done"])
    report = []
    for t in range(1, len(trace)):
        if int(trace[t]["stage"][0]) != stage_done:
            continue
        st = jax.tree.map(lambda x: jnp.asarray(x[0]), trace[t - 1]["op"])
        obs = scene.observe(jnp.asarray(trace[t]["sensordata"][0]))
        watched = jnp.asarray(trace[t - 1]["action"][0][:3])
        hands_on = bool(st.trigger.active & (st.trigger.test_steps == 0))
        objects, tol = op.perceive(p, st, obs, jax.random.PRNGKey(t))
        row, follow = stage_row(var["task"], stage_done), st.phase.follow(stage_done)
        alignment = jnp.where(st.phase.stage == stage_done, st.alignment, 0.0)
        phase, target, grip = scene.expert(follow, obs, objects + alignment, row)
        offset = obs.tcp_pos - target
        if hands_on or float(jnp.linalg.norm(offset)) > 0.06:
            continue
        moved = alignment + offset
        phase2, target2, _ = scene.expert(follow, obs, objects + moved, row)
        leg = target2 - obs.tcp_pos
        along = float(jnp.dot(watched, leg) / jnp.maximum(jnp.linalg.norm(leg), 1e-9))
        report.append({"t": t, "op_phase": int(phase.phase), "phase_if_taken": int(phase2.phase),
                       "gap": round(float(jnp.linalg.norm(offset)), 3), "gap_xyz": np.round(np.asarray(offset), 3).tolist(),
                       "tolerance": round(float(tol), 3), "speed": round(float(jnp.linalg.norm(watched)), 3),
                       "along_next_leg": round(along, 3), "next_leg": np.round(np.asarray(leg), 3).tolist(),
                       "follows_objects": bool(jnp.any(target[:2] != obs.tcp_pos[:2])),
                       "velocity": np.round(np.asarray(watched), 3).tolist()})
    out[f"{variant}/{episode}"] = report
print(json.dumps(out, indent=1))

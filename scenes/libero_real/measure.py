"""Measure what the scene needs of the real tasks without libero: ``layouts.json``.

Run with libero installed (``LIBERO_CONFIG_PATH`` set to a folder of yours):
``python -m saps_mjx.scenes.libero_real.measure``. For each task and its original it records the
instruction, the parsed goal and, in the table frame (:mod:`saps_mjx.scenes.libero_real.env`), every named
point's position at init state 0 in the original task (``train_points``: the policy stand-in's
training-time memory of where things are) and in the task itself (``points_at_rest``), and each
named object's collision bounding box about its position (``extents``: ``[lo, hi]``, zeros for a
region site) and every body's box in the table frame (``scene_boxes``: what the hand must clear), from which the expert's grasp, release and carry heights follow
(:func:`saps_mjx.scenes.libero_real.grasp_geometry`).
"""

from __future__ import annotations

import json
import os

import numpy as np

from saps_mjx.scenes.libero_real.env import LiberoAdapter, table_origin
from saps_mjx.scenes.libero_real.tasks import TASKS, point_names, stages_from_goal

LAYOUTS = os.path.join(os.path.dirname(__file__), "layouts.json")


def body_subtree(model, root: int) -> set[int]:
    """The body ``root`` and every body below it."""
    inside = {root}
    for b in range(root + 1, model.nbody):  # MuJoCo numbers a body after its parent
        if int(model.body_parentid[b]) in inside:
            inside.add(b)
    return inside


def collision_box(model, data, bodies: set[int]) -> tuple[np.ndarray, np.ndarray]:
    """World-frame bounding box of the colliding geoms of ``bodies`` (MuJoCo's per-geom ``geom_aabb``)."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) not in bodies or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        corners = (signs * model.geom_aabb[g, 3:] + model.geom_aabb[g, :3]) @ data.geom_xmat[g].reshape(3, 3).T \
            + data.geom_xpos[g]
        lo, hi = np.minimum(lo, corners.min(0)), np.maximum(hi, corners.max(0))
    return lo, hi


def extents(env, names) -> list:
    """Each named object's collision box about its position, ``[lo, hi]`` (a site: zeros)."""
    e = env.env
    model, data = e.sim.model._model, e.sim.data._data
    out = []
    for n in names:
        thing = e.objects_dict.get(n) or e.fixtures_dict.get(n)
        if thing is None:  # a region site
            out.append([[0.0] * 3, [0.0] * 3])
            continue
        pos = e.object_states_dict[n].get_geom_state()["pos"]
        lo, hi = collision_box(model, data, body_subtree(model, model.body(thing.root_body).id))
        out.append([(lo - pos).round(4).tolist(), (hi - pos).round(4).tolist()])
    return out


def scene_boxes(env) -> dict:
    """Every object's and fixture's collision box at rest, in the table frame: what the hand must clear."""
    e = env.env
    model, data = e.sim.model._model, e.sim.data._data
    origin = table_origin(env)
    out = {}
    for n, thing in list(e.objects_dict.items()) + list(e.fixtures_dict.items()):
        lo, hi = collision_box(model, data, body_subtree(model, model.body(thing.root_body).id))
        if np.all(np.isfinite(lo)):
            out[n] = [(lo - origin).round(4).tolist(), (hi - origin).round(4).tolist()]
    return out


def measure() -> dict:
    adapter = LiberoAdapter(tuple((s, i) for s, i, _, _ in TASKS.values()))
    out = {}
    for name, (suite, index, orig_suite, orig_index) in TASKS.items():
        goals = {}
        for key, (s, i) in (("task", (suite, index)), ("original", (orig_suite, orig_index))):
            env = adapter.create(s, i)
            adapter.start(env, 0)
            env.env.sim.forward()
            goals[key] = {"language": env.language_instruction, "goal": env.env.parsed_problem["goal_state"],
                          "env": env}
        names = point_names(stages_from_goal(goals["task"]["goal"]), stages_from_goal(goals["original"]["goal"]))
        task_env = goals["task"]["env"]
        out[name] = {"suite": suite, "index": index, "language": goals["task"]["language"],
                     "goal": goals["task"]["goal"], "original_goal": goals["original"]["goal"], "points": names,
                     "train_points": adapter.points(goals["original"]["env"], names).round(4).tolist(),
                     "points_at_rest": adapter.points(task_env, names).round(4).tolist(),
                     "extents": extents(task_env, names), "scene_boxes": scene_boxes(task_env)}
        for g in goals.values():
            g["env"].close()
    return out


if __name__ == "__main__":
    layouts = measure()  # before opening the file: the scene reads it meanwhile
    with open(LAYOUTS, "w") as f:
        json.dump(layouts, f, indent=1)
    print(LAYOUTS)

"""Measure what the scene needs of the real tasks without libero: ``layouts.json``.

Run with libero installed (``LIBERO_CONFIG_PATH`` set to a folder of yours):
``python -m scenes.libero_real.measure``. For each task and its original it records the
instruction, the parsed goal and, in the table frame (:mod:`scenes.libero_real.env`), every named
point's position at init state 0 (the policy stand-in's training-time memory of where things are).
"""

from __future__ import annotations

import json
import os

from scenes.libero_real.env import LiberoAdapter
from scenes.libero_real.tasks import TASKS, point_names, stages_from_goal

LAYOUTS = os.path.join(os.path.dirname(__file__), "layouts.json")


def measure() -> dict:
    adapter = LiberoAdapter(tuple((s, i) for s, i, _, _ in TASKS.values()))
    out = {}
    for name, (suite, index, orig_suite, orig_index) in TASKS.items():
        goals = {}
        for key, (s, i) in (("task", (suite, index)), ("original", (orig_suite, orig_index))):
            env = adapter.create(s, i)
            adapter.start(env, 0)
            goals[key] = {"language": env.language_instruction, "goal": env.env.parsed_problem["goal_state"],
                          "env": env}
        names = point_names(stages_from_goal(goals["task"]["goal"]), stages_from_goal(goals["original"]["goal"]))
        out[name] = {"suite": suite, "index": index, "language": goals["task"]["language"],
                     "goal": goals["task"]["goal"], "original_goal": goals["original"]["goal"], "points": names,
                     "train_points": adapter.points(goals["original"]["env"], names).round(4).tolist()}
        for g in goals.values():
            g["env"].close()
    return out


if __name__ == "__main__":
    with open(LAYOUTS, "w") as f:
        json.dump(measure(), f, indent=1)
    print(LAYOUTS)

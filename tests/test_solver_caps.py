"""scripts/solver_caps.py: the caps it accepts, and the scene's options restored whatever happens."""

import argparse

import pytest

from saps_mjx.scenes import get_scene
from tests.helpers import load_script

solver_caps = load_script("solver_caps")


def test_caps_are_solver_iteration_counts():
    assert solver_caps.parse_cap("ls_iterations=4") == {"ls_iterations": 4}
    for bad in ("tolerance=0", "iterations=0", "iterations=x", "iterations"):
        with pytest.raises(argparse.ArgumentTypeError, match="iterations, ls_iterations"):
            solver_caps.parse_cap(bad)


def test_the_scene_options_come_back_after_a_failed_run(monkeypatch):
    from saps_mjx.experiments import get_study

    study = get_study("libero-distance-proxy")
    opt = get_scene(study.scene).model.opt
    before, seen = (opt.iterations, opt.ls_iterations), []

    def failing_run(study, settings):
        seen.append((opt.iterations, opt.ls_iterations, settings.backend.parts))
        raise RuntimeError("stop")

    monkeypatch.setattr(solver_caps, "run_study", failing_run)
    with pytest.raises(RuntimeError):
        solver_caps.run_with(study, {"iterations": 2, "ls_iterations": 3})
    assert seen == [(2, 3, ("mujoco",))] and (opt.iterations, opt.ls_iterations) == before

"""A pre-registration binds: it is committed alone on a clean tree, the seed comes from the plan's
content, and the prediction run refuses a plan that is not committed, was changed, or differs from the
run, and names every model file changed since."""

import json
import pathlib
import subprocess

import pytest

from saps_mjx.analyses import preregistration as prereg

PLAN = {"name": "demo", "study": "libero-pro-human", "episodes_per_cell": 25, "budget": 0.3,
        "calibration": {"seed": 1000}, "cells": ["task_a/cosine/success_rate"]}


def git(root, *args):
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout.strip()


@pytest.fixture
def checkout(tmp_path):
    """A checkout with one model file, committed."""
    git(tmp_path, "init", "-q")
    git(tmp_path, "config", "user.email", "t@example.org")
    git(tmp_path, "config", "user.name", "t")
    (tmp_path / "operators").mkdir()
    (tmp_path / "operators" / "human.py").write_text("GAIN = 1.0\n")
    (tmp_path / "README.md").write_text("docs\n")
    git(tmp_path, "add", ".")
    git(tmp_path, "commit", "-qm", "model")
    return tmp_path


def test_the_seed_moves_with_the_plan_and_nothing_else():
    a = prereg.with_seed(PLAN)
    assert a == prereg.with_seed(dict(reversed(list(PLAN.items()))))  # key order is not content
    assert prereg.with_seed({**PLAN, "budget": 0.5})["seed"] != a["seed"]
    assert a["seed"] != PLAN["calibration"]["seed"] and 0 <= a["seed"] < 2**31


def test_a_plan_is_committed_alone_and_then_binds(checkout):
    (checkout / "notes.txt").write_text("untracked, not the model\n")
    plan = prereg.with_seed(PLAN)
    path = prereg.path_for("demo", checkout)
    commit = prereg.commit(path, plan, checkout)
    assert git(checkout, "show", "--name-only", "--format=", commit).splitlines() == [
        "experiments/preregistrations/demo.json"]
    found = prereg.binding(path, plan, checkout)
    assert found["commit"] == commit == found["run_commit"] and found["changed_since"] == []


def test_a_dirty_model_refuses_the_pre_registration(checkout):
    (checkout / "operators" / "human.py").write_text("GAIN = 2.0\n")
    with pytest.raises(ValueError, match="uncommitted changes .*operators/human.py"):
        prereg.commit(prereg.path_for("demo", checkout), prereg.with_seed(PLAN), checkout)
    assert not (checkout / "experiments").exists()


def test_a_pre_registration_is_never_rewritten(checkout):
    plan = prereg.with_seed(PLAN)
    prereg.commit(prereg.path_for("demo", checkout), plan, checkout)
    with pytest.raises(ValueError, match="never rewritten"):
        prereg.commit(prereg.path_for("demo", checkout), prereg.with_seed({**PLAN, "budget": 0.5}), checkout)


def test_an_uncommitted_or_edited_or_other_plan_does_not_bind(checkout):
    plan = prereg.with_seed(PLAN)
    path = prereg.path_for("demo", checkout)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(plan))
    with pytest.raises(ValueError, match="not committed"):
        prereg.binding(path, plan, checkout)
    path.unlink()
    prereg.commit(path, plan, checkout)
    with pytest.raises(ValueError, match="differs from its pre-registration .* in budget, seed, sha256"):
        prereg.binding(path, prereg.with_seed({**PLAN, "budget": 0.5}), checkout)
    path.write_text(json.dumps({**plan, "episodes_per_cell": 50}))
    with pytest.raises(ValueError, match="changed since it was committed"):
        prereg.binding(path, plan, checkout)


def test_the_run_names_every_model_change_since_and_refuses_uncommitted_ones(checkout):
    plan = prereg.with_seed(PLAN)
    path = prereg.path_for("demo", checkout)
    commit = prereg.commit(path, plan, checkout)
    (checkout / "operators" / "human.py").write_text("GAIN = 2.0\n")
    with pytest.raises(ValueError, match="model has uncommitted changes"):
        prereg.binding(path, plan, checkout)
    git(checkout, "commit", "-qam", "a model change after the plan")
    (checkout / "README.md").write_text("more docs\n")  # not the model
    git(checkout, "commit", "-qam", "docs")
    found = prereg.binding(path, plan, checkout)
    assert found["commit"] == commit != found["run_commit"]
    assert found["changed_since"] == ["operators/human.py"]


def test_a_name_that_is_a_path_is_refused(checkout):
    with pytest.raises(ValueError, match="plain name"):
        prereg.path_for("../escape", checkout)


def test_validate_refuses_to_predict_without_a_binding_pre_registration(tmp_path, capsys):
    from saps_mjx.cli import main

    assert main(["validate", "libero-distance-human", "--name", "never-registered-plan", "--episodes", "1",
                 "--out", str(tmp_path / "v")]) == 2
    assert "no pre-registration at experiments/preregistrations/never-registered-plan.json" in capsys.readouterr().err
    assert not (tmp_path / "v").exists()
    assert main(["validate", "libero-distance-human", "--seed", "5", "--out", str(tmp_path / "v")]) == 2
    assert "--seed: a pre-registered run" in capsys.readouterr().err

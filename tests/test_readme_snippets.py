"""README's DataFrame example and docs/reports.md's, run as written: a sweep grouped by arm gives one
row per arm."""

from __future__ import annotations

import ast
import pathlib
import re

import pytest

from saps_mjx.reports.dataframes import write_episodes
from saps_mjx.io.files import write_json
from tests.sweep_helpers import synthetic_sweep
from tests.test_run_report import synthetic_rows

REPORTS_DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "reports.md"


def python_blocks(path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


README = pathlib.Path(__file__).resolve().parents[1] / "README.md"
LOAD_SNIPPET = next(b for b in python_blocks(README) if "load_sweep" in b)  # README's DataFrame example


def expression_values(source: str, namespace: dict) -> list:
    """Run ``source`` statement by statement; the value of each bare expression, in order."""
    values = []
    for node in ast.parse(source).body:
        if isinstance(node, ast.Expr):
            values.append(eval(compile(ast.Expression(node.value), "<snippet>", "eval"), namespace))
        else:
            exec(compile(ast.Module([node], []), "<snippet>", "exec"), namespace)
    return values


@pytest.fixture
def results(tmp_path, monkeypatch):
    run_rows = [{**r, "stages_done": int(r["success"]), "n_stages": 1} for r in synthetic_rows()]
    run_dir = tmp_path / "results" / "libero-distance"
    run_dir.mkdir(parents=True)
    write_episodes(run_dir, run_rows)
    # policy and takeover carry cosine's default k and eps, as a sweep fills parameters a method does not use.
    sweep_rows = synthetic_sweep(episodes=3)
    sweep_dir = tmp_path / "results" / "sweeps" / "cosine-k-eps"
    sweep_dir.mkdir(parents=True)
    write_episodes(sweep_dir, sweep_rows)
    write_json(sweep_dir / "manifest.json", {"sweep": "cosine-k-eps"})
    monkeypatch.chdir(tmp_path)
    return run_rows, sweep_rows


def test_the_load_example_gives_one_row_per_cell_and_per_arm(results):
    run_rows, sweep_rows = results
    by_cell, by_arm = expression_values(LOAD_SNIPPET, {})
    assert len(by_cell) == len({(r["variant"], r["method"]) for r in run_rows})
    arms = {r["method"] for r in sweep_rows}
    assert set(by_arm.index) == arms
    for arm in ("policy", "takeover", "cosine_k6_eps0.001"):  # the three that share k = 6, eps = 0.001
        own = [r["success"] for r in sweep_rows if r["method"] == arm]
        assert by_arm[arm] == pytest.approx(sum(own) / len(own))


def test_grouping_by_the_swept_parameters_would_mix_arms(results):
    import saps_mjx

    sweep = saps_mjx.load_sweep("results/sweeps/cosine-k-eps")
    assert sweep.groupby(sweep.attrs["parameters"]).ngroups < sweep["arm"].nunique()  # why the example says "arm"


def test_an_arm_label_over_two_settings_is_refused(results, tmp_path):
    import saps_mjx

    _, sweep_rows = results
    folder = tmp_path / "mixed"
    folder.mkdir()
    write_episodes(folder, [{**r, "arm": "cosine", "k": 2.0 + i % 2} for i, r in enumerate(sweep_rows)
                            if r["method_name"] == "cosine"])
    with pytest.raises(ValueError, match=r"arm 'cosine' has two values of k \(2.0 and 3.0\)"):
        saps_mjx.load_sweep(folder)


def test_the_reports_doc_example_runs_as_written(results):
    _, sweep_rows = results
    (block,) = python_blocks(REPORTS_DOC)
    (by_arm,) = expression_values(block, {})
    assert set(by_arm.index) == {r["method"] for r in sweep_rows}


RUN_SNIPPET = next(b for b in python_blocks(README) if "run_to_folder" in b)  # README's Python API example
TIMINGS = re.compile(r"[\d.]+ s\b|\d{4}-\d\d-\d\dT[\d:]+\+00:00|compile [\d.]+")


def test_the_python_api_example_writes_what_saps_mjx_run_writes(tmp_path, monkeypatch):
    """README's example, on one box position with fewer episodes, against the command on the same study."""
    import saps_mjx.experiments as experiments
    from saps_mjx.cli import main

    real = experiments.get_study
    small = lambda name: real(name).replace(variants=("nominal",))  # as written, but on one variant
    monkeypatch.setattr(experiments, "get_study", small)
    monkeypatch.chdir(tmp_path)
    # 2 methods x 2 episodes: the batch of the decision map's points (cosine x its 4 episodes), so the
    # study's programs, compiled for a batch, serve the map and the command's run too.
    exec(RUN_SNIPPET.replace("episodes=50", "episodes=2").replace("print(", "(") , {})
    assert main(["run", "libero-distance", "--variants", "nominal", "--episodes", "2", "--methods", "policy,cosine",
                 "--k", "3", "--out", "results/by-command", "--quiet"]) == 0
    api, cli = tmp_path / "results" / "my-study", tmp_path / "results" / "by-command"
    assert sorted(p.name for p in api.iterdir()) == sorted(p.name for p in cli.iterdir())
    for name in ("episodes.csv", "summary.csv"):
        assert (api / name).read_bytes() == (cli / name).read_bytes(), name
    api_report, cli_report = (TIMINGS.sub("T", (f / "report.md").read_text()) for f in (api, cli))
    assert api_report.replace("results/my-study", "OUT") == cli_report.replace("results/by-command", "OUT")


EXTENDING = pathlib.Path(__file__).resolve().parents[1] / "docs" / "extending.md"
# A stand-in for PyTorch with what docs/extending.md's host-policy example calls (torch is not a dependency).
FAKE_TORCH = '''
import contextlib, sys, types
import numpy as np
torch = types.ModuleType("torch")
class _Net:
    def eval(self): return self
    def __call__(self, x): return types.SimpleNamespace(reshape=lambda *s: types.SimpleNamespace(numpy=lambda: np.zeros(s)))
torch.jit = types.SimpleNamespace(load=lambda path: _Net())
torch.as_tensor = np.asarray
torch.no_grad = contextlib.nullcontext
sys.modules["torch"] = torch
'''


def test_the_extending_doc_s_examples_register_what_they_say(tmp_path):
    """Every Python block of docs/extending.md runs (the first, a user's rule, is run end to end by
    tests/test_user_method.py) and registers its policy or study."""
    import subprocess
    import sys

    blocks = python_blocks(EXTENDING)
    assert len(blocks) == 5 and "register_method" in blocks[0]
    registered = {1: "from saps_mjx.core.parameters import declared\nassert set(declared(MyParams)) == "
                     "{f.name for f in __import__('dataclasses').fields(MyParams)}\n",
                  2: "from saps_mjx.policies import POLICIES\nassert 'mine' in POLICIES\n",
                  3: "from saps_mjx.policies import POLICIES\nassert 'mine' in POLICIES\n",
                  4: "from saps_mjx.experiments import STUDIES\nassert STUDIES.get('my-study').validated().episodes == 20\n"}
    for i, check in registered.items():
        fake = FAKE_TORCH if "import torch" in blocks[i] else ""
        done = subprocess.run([sys.executable, "-c", fake + blocks[i] + "\n" + check], cwd=tmp_path,
                              capture_output=True, text=True)
        assert done.returncode == 0, (i, done.stderr[-2000:])

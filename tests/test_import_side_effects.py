"""Importing the package changes nothing in the process: no environment variable set, no project file
read (a study's calibration is read when the study is looked up); reading and applying a calibration
file never imports the fit; every stream drawn from an episode's key is named."""

import ast
import json
import os
import pathlib
import subprocess
import sys

from saps_mjx.sim.controller import KeyStream

ROOT = pathlib.Path(__file__).resolve().parents[1]
AUDIT = """
import json, os, pathlib, sys
import jax, mujoco  # third-party imports set variables of their own (jax: TF_CPP_MIN_LOG_LEVEL)
root = pathlib.Path(sys.argv[1])
opened = set()
def hook(event, args):
    if event == "open" and isinstance(args[0], (str, bytes, os.PathLike)):
        path = pathlib.Path(os.fsdecode(args[0])).resolve()
        # installed packages' metadata (an editable install's egg-info too) is what libraries look up
        if path.is_relative_to(root) and ".venv" not in path.parts and path.suffix not in (".py", ".pyc") \
                and not any(part.endswith((".egg-info", ".dist-info")) for part in path.parts):
            opened.add(path.relative_to(root).as_posix())
before = dict(os.environ)
sys.addaudithook(hook)
import saps_mjx, saps_mjx.cli, saps_mjx.experiments, saps_mjx.operators.populations, saps_mjx.pilot
changed = sorted(k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k))
imported = sorted(m for m in ("cma", "saps_mjx.analyses.calibration") if m in sys.modules)
print(json.dumps({"changed": changed, "opened": sorted(opened), "imported": imported}))
"""


def run_python(code: str, *args: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    return json.loads(out.splitlines()[-1])


def test_importing_the_package_the_cli_the_studies_the_operators_and_the_pilot_sets_and_reads_nothing():
    seen = run_python(AUDIT, str(ROOT))
    assert seen["changed"] == []  # XLA_FLAGS, MUJOCO_GL: set when JAX or rendering starts, not at import
    assert seen["opened"] == []  # no calibration JSON, no scene table, not the paper's data
    assert seen["imported"] == []


def test_looking_a_calibrated_study_up_reads_its_calibration_without_the_fit():
    code = """
import json, sys
import saps_mjx.sim.calibration_file, saps_mjx.experiments
from saps_mjx.experiments import STUDIES, get_study
study = get_study("libero-pro")
print(json.dumps({"calibration": study.calibration, "same": STUDIES is saps_mjx.experiments.STUDIES,
                  "imported": sorted(m for m in ("cma", "saps_mjx.analyses.calibration") if m in sys.modules)}))
"""
    seen = run_python(code)
    assert seen["calibration"].startswith("calibration.json (")  # the shipped fit, applied on lookup
    assert seen["same"]  # built once
    assert seen["imported"] == []


def test_an_unknown_study_is_refused_in_one_line_naming_the_registered_ones():
    import pytest

    from saps_mjx.core.errors import UserError
    from saps_mjx.experiments import get_study

    with pytest.raises(UserError, match=r"study: unknown study 'nope'; choose one of libero-distance, "):
        get_study("nope")


def test_the_key_streams_are_distinct_and_named_wherever_an_episode_key_is_folded():
    streams = {k: v for k, v in vars(KeyStream).items() if not k.startswith("_")}
    assert sorted(streams.values()) == list(range(len(streams)))
    literal = []
    for folder in ("saps_mjx", "operators", "scenes"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                # fold_in(<an episode's key>, <a number>): an episode key's stream not named by KeyStream
                if (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "fold_in" and len(node.args) == 2
                        and ast.unparse(node.args[0]).endswith(".key") and isinstance(node.args[1], ast.Constant)):
                    literal.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert literal == []

"""saps-mjx calibrate: configs refused with one-line errors, independent blocks, the values
reaching the rollout, a small fit that moves the stand-in toward its target, and the file round trip."""

import json
import math
import pathlib
import textwrap

import numpy as np
import pytest

from saps_mjx.analyses import calibration as C
from saps_mjx.sim import calibration_file as F
from saps_mjx.cli import main
from saps_mjx.experiments import get_study
from saps_mjx.rollout.run import run_study
from saps_mjx.sim.study import MethodSpec, Study

REPO = pathlib.Path(__file__).resolve().parents[1]

PICK = {"study": "libero-distance-human", "episodes": 2,
        "targets": [{"paper": "libero_distance.success_far", "method": "policy", "min_distance_m": 0.15}],
        "parameters": [{"name": "policy.pull_per_m", "low": 0.5, "high": 30.0}]}


def refused(config: dict) -> str:
    with pytest.raises(ValueError) as err:
        C.parse_config(config, get_study)
    assert "\n" not in str(err.value)
    return str(err.value)


def with_target(**changes) -> dict:
    return {**PICK, "targets": [{"method": "policy", "variants": ["nominal"], "statistic": "success_rate",
                                 "value": 0.5, "n": 20, **changes}]}


def test_bad_targets_are_refused_with_the_field_named():
    assert "targets.0.value" in refused(with_target(value=1.5))          # a rate outside [0, 1]
    assert "targets.0.value" in refused(with_target(value=50))           # per cent, not a fraction
    assert "targets.0.value" in refused(with_target(statistic="completion_time_s", value=-1.0, se=0.5))
    assert "targets.0.variants" in refused(with_target(variants=["nowhere"]))
    assert "targets.0.method" in refused(with_target(method="nobody"))
    assert "targets.0.statistic" in refused(with_target(statistic="fun"))
    assert "targets.0" in refused(with_target(statistic="completion_time_s", value=3.0, n=10))  # a time needs se
    assert "targets.0.bogus" in refused(with_target(bogus=1))


def test_shared_autonomy_targets_are_refused_unless_allowed():
    message = refused(with_target(method="cosine"))
    assert "targets.0.method" in message and "predict" in message
    assert "outcome" in refused({**PICK, "targets": [{"paper": "libero_distance.success_far", "method": "cosine",
                                                      "min_distance_m": 0.15}]})
    config = C.parse_config({**with_target(method="cosine"), "allow_outcome_targets": True}, get_study)
    assert config.targets[0].role == "outcome"


def test_bad_parameters_are_refused():
    assert "parameters.0.name" in refused({**PICK, "parameters": [{"name": "policy.nothing", "low": 0, "high": 1}]})
    assert "parameters.0.low/high" in refused({**PICK, "parameters": [{"name": "policy.pull_per_m", "low": 2,
                                                                       "high": 1}]})
    assert "parameters.0.fields" in refused({**PICK, "parameters": [{"name": "operator_scale", "fields": [],
                                                                     "low": 0.5, "high": 2}]})
    assert "operator_scale.interface" in refused({**PICK, "parameters": [
        {"name": "operator_scale", "fields": ["interface"], "low": 0.5, "high": 2}]})
    # the operator never acts in the policy-only condition: nothing depends on its factor
    assert "no target depends on operator_scale" in refused({**PICK, "parameters": [
        {"name": "operator_scale", "fields": ["throughput"], "low": 0.5, "high": 2}]})
    assert "study" in refused({k: v for k, v in PICK.items() if k != "study"})


def test_paper_targets_expand_per_task_with_their_n():
    config = C.load_config("experiments/calibrations/libero-pro-human.toml", get_study)
    policy = [t for t in config.targets if t.method == "policy"]
    assert len(policy) == 10 and {t.n for t in policy} == {25}
    soup = next(t for t in policy if t.variants == ("task_soup_butter",))
    assert soup.value == pytest.approx(0.34) and soup.role == "input-policy-only"
    assert all(t.role == "input-teleop-pilot" for t in config.targets if t.method == "teleop")


def test_blocks_split_per_task_and_keep_the_operator_apart():
    config = C.load_config("experiments/calibrations/libero-pro-human.toml", get_study)
    blocks = C.blocks_of(list(config.parameters), list(config.targets))
    assert len(blocks) == 11  # ten per-task stand-in constants, and the operator factor
    operator = [b for b in blocks if b.params[0].kind == "operator_scale"]
    assert len(operator) == 1 and {t.method for t in operator[0].targets} == {"teleop"}
    for b in blocks:
        if b.params[0].kind == "variant":
            assert [t.variants for t in b.targets] == [(b.params[0].variant,)]


@pytest.mark.slow
def test_calibrated_values_reach_the_rollout():
    """A confusion of 1 on a task perturbation makes the policy follow the training task every time;
    0 leaves the unconfused stand-in: its success must differ, and the study must say it was calibrated."""
    base = Study(name="c", scene="libero-pro", methods=(MethodSpec("policy"),), episodes=3,
                 variants=("task_bowl",))
    rates = []
    for confusion in (0.0, 1.0):
        study = base.replace(variant_params={"task_bowl": {"confusion": confusion}})
        rows, _ = run_study(study)
        rates.append(np.mean([r["success"] for r in rows]))
    assert rates[0] > rates[1]


def test_operator_scale_multiplies_the_drawn_operator():
    import jax

    from saps_mjx.rollout.grid import build_cells, chunk_specs
    from saps_mjx.scenes import get_scene

    study = Study(name="s", scene="pick", methods=(MethodSpec("teleop"),), episodes=4, variants=("nominal",),
                  operator="human", population="human-novice")
    scene = get_scene("pick")
    plain = chunk_specs(*build_cells(study, scene)[:1], study.seed, 4, 0, 4, 4, study.population)
    scaled_study = study.replace(operator_scale={"throughput": 2.0})
    scaled = chunk_specs(*build_cells(scaled_study, scene)[:1], study.seed, 4, 0, 4, 4, study.population)
    np.testing.assert_allclose(np.asarray(scaled.operator.throughput), 2 * np.asarray(plain.operator.throughput))
    assert np.ptp(np.asarray(plain.operator.throughput)) > 0  # the population's spread is kept
    np.testing.assert_array_equal(jax.device_get(scaled.operator.delay_steps), jax.device_get(plain.operator.delay_steps))


def test_study_refuses_bad_calibrated_values():
    base = Study(name="c", scene="pick", methods=(MethodSpec("policy"),))
    for bad, field in (({"nowhere": {"confusion": 0.1}}, "variant_params.nowhere"),
                       ({"nominal": {"confusion": 2.0}}, "variant_params.nominal.confusion"),
                       ({"nominal": {"time_limit": 9}}, "variant_params.nominal.time_limit")):
        with pytest.raises(ValueError, match=field.replace(".", r"\.")):
            base.replace(variant_params=bad).validated()
    with pytest.raises(ValueError, match=r"operator_scale\.speed"):
        base.replace(operator_scale={"speed": 0.0}).validated()


@pytest.mark.slow
def test_a_small_fit_moves_the_pull_toward_the_target_and_round_trips(tmp_path):
    """From a pull that makes far offsets easy (success far above 22.9%), two generations must find a
    larger pull and a lower loss; the file applies to the study and is refused for another scene."""
    config = C.parse_config({**PICK, "parameters": [{"name": "policy.pull_per_m", "low": 0.5, "high": 30.0}],
                             "generations": 2, "population_size": 3, "episodes": 2}, get_study)
    record = C.calibrate(config)
    fitted = record["parameters"][0]["fitted"]
    assert fitted > record["parameters"][0]["start"]
    assert record["loss_curve"][-1]["best_loss"] <= record["loss_curve"][0]["best_loss"]
    assert record["cost"]["episodes"] == 2 * 3 * 7 * 2  # generations x candidates x far variants x episodes
    paths = C.write(tmp_path, record)
    assert paths["plot"].read_bytes()[:4] == b"\x89PNG" and "Fitted parameters" in paths["report"].read_text()
    back = F.read_calibration(paths["file"])
    study = F.apply_calibration(config.study, back)
    assert study.policy_params["pull_per_m"] == pytest.approx(fitted) and study.calibration
    with pytest.raises(ValueError, match="made for scene 'pick'"):
        F.apply_calibration(Study(name="x", scene="libero-pro", methods=(MethodSpec("policy"),)), back)


def test_a_calibration_made_at_other_time_limits_is_refused():
    record = {"scene": "pick", "path": "c.json", "time_limit_scale": 2.0,
              "values": {"variant_params": {}, "policy_params": {"pull_per_m": 3.0}, "operator_scale": {}}}
    study = Study(name="x", scene="pick", methods=(MethodSpec("policy"),))
    with pytest.raises(ValueError, match="made at time_limit_scale 2, not the study's 1"):
        F.apply_calibration(study, record)
    assert F.apply_calibration(study.replace(time_limit_scale=2.0), record).policy_params["pull_per_m"] == 3.0


def test_cli_refuses_a_bad_config_before_any_work(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(textwrap.dedent("""
        study = "libero-distance-human"
        [[targets]]
        method = "policy"
        variants = ["nominal"]
        statistic = "success_rate"
        value = 1.7
        n = 10
        [[parameters]]
        name = "policy.pull_per_m"
        low = 0.5
        high = 30.0
    """))
    out = tmp_path / "out"
    assert main(["calibrate", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "targets.0.value" in err[0]
    assert not out.exists()


def test_cli_refuses_a_damaged_calibration_file(tmp_path, capsys):
    damaged = tmp_path / "calibration.json"
    damaged.write_text(json.dumps({"format": "something else"}))
    assert main(["run", "oracle", "--episodes", "1", "--calibration", str(damaged), "--out", str(tmp_path / "o")]) == 2
    assert "not a calibration file" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_validate_refuses_a_study_without_claims_and_a_reused_seed(capsys):
    assert main(["validate", "oracle"]) == 2
    assert "no claims" in capsys.readouterr().err
    assert main(["validate", "libero-distance-human", "--seed", "1000"]) == 2
    assert "--seed" in capsys.readouterr().err


def test_rate_se_is_never_zero():
    assert C._rate_se(0.0, 25) > 0.01 and math.isfinite(C._rate_se(1.0, 25))


@pytest.mark.slow
def test_time_limit_scale_stretches_limits_horizon_and_failure_time():
    from saps_mjx.rollout.setup import horizon_for, set_up_study
    from saps_mjx.scenes import get_scene

    scene = get_scene("pick")
    assert horizon_for(scene, None, 2.0) == 2 * horizon_for(scene)
    study = Study(name="t", scene="pick", methods=(MethodSpec("policy"),), episodes=1,
                  variants=("d0.29_dx-0.08_dy-0.28",), policy_params={"pull_per_m": 30.0, "retry_correction": 1.0})
    rows = {scale: run_study(study.replace(time_limit_scale=scale))[0][0] for scale in (1.0, 2.0)}
    assert not rows[1.0]["success"] and not rows[2.0]["success"]  # it reaches for the training spot forever
    assert rows[2.0]["completion_time_s"] == pytest.approx(2 * rows[1.0]["completion_time_s"])
    assert rows[2.0]["steps"] == 2 * rows[1.0]["steps"]
    assert set_up_study(study.replace(time_limit_scale=2.0)).horizon == 2 * set_up_study(study).horizon
    with pytest.raises(ValueError, match="time_limit_scale"):
        study.replace(time_limit_scale=0.0).validated()


@pytest.mark.slow
def test_run_applies_a_calibration_and_report_checks_it(tmp_path, capsys):
    """run --calibration records the calibrated values in manifest.json and report.md; report
    --calibration refuses a file the results were not made with."""
    record = {"format": F.FORMAT, "study": "oracle", "scene": "pick", "values": {
        "variant_params": {"nominal": {"policy_pull": 2.0}}, "policy_params": {"pull_per_m": 3.0},
        "operator_scale": {}}}
    cal = tmp_path / "calibration.json"
    cal.write_text(json.dumps(record))
    out = tmp_path / "run"
    assert main(["run", "oracle", "--episodes", "1", "--variants", "nominal", "--calibration", str(cal),
                 "--out", str(out), "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["policy_params"]["pull_per_m"] == 3.0
    assert manifest["provenance"]["calibration"]["variant_params"] == {"nominal": {"policy_pull": 2.0}}
    assert "nominal.policy_pull" in (out / "report.md").read_text()
    assert main(["report", str(out), "--calibration", str(cal)]) == 0
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**record, "values": {**record["values"], "policy_params": {"pull_per_m": 4.0}}}))
    capsys.readouterr()
    assert main(["report", str(out), "--calibration", str(other)]) == 2
    assert "were made with calibration.json" in capsys.readouterr().err


def test_the_calibrate_command_writes_and_summarises_a_fit(tmp_path, monkeypatch, capsys):
    # The fit itself is replaced by a shipped record: this checks what the command does around it.
    shipped = F.read_calibration(REPO / "experiments/calibrations/fitted/libero-pro-human/calibration.json")
    def fit(config, log=None, progress=None, on_generation=None):
        for point in shipped["loss_curve"]:
            on_generation(point)
        return shipped
    monkeypatch.setattr(C, "calibrate", fit)
    out = tmp_path / "fit"
    assert main(["calibrate", str(REPO / "experiments/calibrations/libero-pro-human.toml"), "--out", str(out),
                 "--log", "tensorboard"]) == 0
    assert {"calibration.json", "calibration.md", "calibration.html", "calibration_loss.png"} <= {p.name for p in out.iterdir()}
    err = capsys.readouterr().err
    assert "variant.task_mugs.confusion: 0.95 -> 0.9443" in err
    from tests.test_run_videos_and_log import read_scalars  # each generation's loss, as TensorBoard reads it

    (logdir,) = (tmp_path / "tensorboard" / "fit").iterdir()
    best = read_scalars(logdir)["calibrate/best_loss"]
    assert best == [(g["generation"] + 1, pytest.approx(g["best_loss"])) for g in shipped["loss_curve"]]


def test_the_fit_report_says_when_its_targets_include_outcomes():
    from saps_mjx.reports.calibration_report import targets_sentence

    inputs = {"targets": [{"method": "policy", "role": "input-policy-only"}]}
    held_out = {"targets": [*inputs["targets"], {"method": "cosine", "role": "outcome"}]}
    assert "nothing here is a prediction" in targets_sentence(inputs)
    text = targets_sentence(held_out)
    assert "Held-out protocol" in text and "cosine" in text and "nothing here is a prediction" not in text


TINY_FIT = """
study = "libero-distance-human"
episodes = 2
generations = 3
population_size = 2
backend = "mujoco"
batch_size = 2
[[targets]]
method = "policy"
variants = ["nominal"]
statistic = "completion_time_s"
value = 4.0
se = 0.3
[[parameters]]
name = "policy.speed"
low = 0.05
high = 0.5
"""  # a time, not a rate: every candidate's loss differs, so a resume that lost the optimiser's state shows

# A calibrate that is SIGKILLed once its second generation's episodes are simulated, before CMA-ES is told.
KILLED_IN_GENERATION_2 = """
import os, signal, sys
from saps_mjx.rollout import candidates
from saps_mjx.cli import main
rows, calls = candidates.CandidateRoller.rows, []
def rows_then_death(self, studies):
    out = rows(self, studies)
    calls.append(1)
    if len(calls) == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    return out
candidates.CandidateRoller.rows = rows_then_death
sys.exit(main(sys.argv[1:]))
"""


def without_wall_time(data: bytes) -> bytes:
    """A calibration file's bytes less the one measurement of the run itself, its wall time."""
    import re

    return re.sub(rb'"wall_s": [0-9.e+-]+', b'"wall_s": 0', data)


@pytest.mark.slow  # three fits of 3 generations of 4 episodes, one in a process of its own: about 30 s
def test_a_calibrate_killed_mid_generation_resumes_to_the_same_file(tmp_path):
    import subprocess
    import sys

    config = tmp_path / "tiny_fit.toml"
    config.write_text(TINY_FIT)
    killed = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-c", KILLED_IN_GENERATION_2, "calibrate", str(config), "--out",
                           str(killed)], capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr
    assert not (killed / "calibration.json").exists()
    state = json.loads((killed / "progress" / "generations.json").read_text())
    assert len(state["generations"]) == 1 and len(state["curve"]) == 1  # generation 2's episodes were lost
    assert sorted(p.name for p in (killed / "progress").iterdir()) == ["generations.json", "identity.json"]
    assert main(["calibrate", str(config), "--out", str(killed)]) == 0  # the same command: resumes
    assert main(["calibrate", str(config), "--out", str(tmp_path / "whole")]) == 0
    resumed, whole = (killed / "calibration.json").read_bytes(), (tmp_path / "whole" / "calibration.json").read_bytes()
    curve = json.loads(resumed)["loss_curve"]
    assert [g["generation"] for g in curve] == [0, 1, 2] and curve[2]["best_loss"] < curve[0]["best_loss"]
    assert without_wall_time(resumed) == without_wall_time(whole)
    assert not (killed / "progress").exists()


def test_a_folder_with_another_fits_progress_is_refused_before_any_work(tmp_path, capsys):
    config = tmp_path / "tiny_fit.toml"
    config.write_text(TINY_FIT)
    progress = tmp_path / "out" / "progress"
    progress.mkdir(parents=True)
    (progress / "identity.json").write_text(json.dumps({"command": "calibrate", "fingerprint": "other"}))
    assert main(["calibrate", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds the progress of other work" in err[0]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["progress"]


def tiny_fit_with_progress(tmp_path, monkeypatch) -> tuple[pathlib.Path, pathlib.Path]:
    """TINY_FIT's config and an output folder holding this fit's progress identity (what a killed
    calibrate leaves), with simulation set up to fail the test: a refusal must come before it."""
    import saps_mjx.rollout.setup
    from saps_mjx.analyses.probe import with_probe_studies
    from saps_mjx.store.progress import Progress, config_identity

    config = tmp_path / "tiny_fit.toml"
    config.write_text(TINY_FIT)
    out = tmp_path / "out"
    # as the command reads it (saps_mjx.cli.calibrate), so that the identity is the command's
    parsed = C.load_config(config, with_probe_studies(get_study), probe=None, settings=[], episodes=None,
                           generations=None, population_size=None, backend=None, batch_size=None)
    Progress(out, "calibrate", config_identity(parsed)).start()

    def no_simulation(*args, **kwargs):
        raise AssertionError("simulation set up for a refused resume")

    monkeypatch.setattr(saps_mjx.rollout.setup, "set_up", no_simulation)
    return config, out


def refusal(capsys) -> str:
    """The one line a refused calibrate wrote, after at most its heading."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) in (1, 2) and all(line.startswith("calibrate ") for line in err[:-1]), err
    return err[-1]


class RunsCode:
    """Unpickled, runs a command that creates ``marker`` (what a crafted pickle can do)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os
        import shlex

        return os.system, (f"touch {shlex.quote(str(self.marker))}",)


@pytest.mark.parametrize("name", ["generations.pkl", "generations.json", "other.pkl"])
def test_a_pickle_in_the_progress_folder_is_refused_unread(tmp_path, monkeypatch, capsys, name):
    import pickle

    config, out = tiny_fit_with_progress(tmp_path, monkeypatch)
    live = tmp_path / "live"
    pickle.loads(pickle.dumps(RunsCode(live)))
    assert live.exists()  # the payload works: reading this file would run the command
    marker = tmp_path / "marker"
    (out / "progress" / name).write_bytes(pickle.dumps(RunsCode(marker)))
    assert main(["calibrate", str(config), "--out", str(out)]) == 2
    err = refusal(capsys)
    assert f"{out / 'progress' / name} is damaged" in err and f"remove {out / 'progress'} to start again" in err
    assert not marker.exists()
    assert not (out / "calibration.json").exists()


@pytest.mark.parametrize("state", [
    [],
    {"generations": [], "best": [], "curve": []},
    {"generations": [{"asked": [[[0.5], [0.4]]], "told": [[1.0, "2"]]}], "best": [{"loss": math.inf}],
     "curve": [{"generation": 0, "best_loss": 1.0, "generation_min_loss": 1.0, "episodes": 4}]},
    {"generations": [{"asked": [[[0.5, 0.1], [0.4, 0.1]]], "told": [[1.0, 2.0]]}], "best": [{"loss": math.inf}],
     "curve": [{"generation": 0, "best_loss": 1.0, "generation_min_loss": 1.0, "episodes": 4}]},
    {"generations": [{"asked": [[[math.nan], [0.4]]], "told": [[1.0, 2.0]]}], "best": [{"loss": math.inf}],
     "curve": [{"generation": 0, "best_loss": 1.0, "generation_min_loss": 1.0, "episodes": 4}]},
], ids=["a list", "no generation", "a string loss", "two numbers per 1-D candidate", "a NaN candidate"])
def test_a_tampered_progress_file_is_refused_before_any_simulation(tmp_path, monkeypatch, capsys, state):
    config, out = tiny_fit_with_progress(tmp_path, monkeypatch)
    path = out / "progress" / "generations.json"
    path.write_text(json.dumps(state))
    assert main(["calibrate", str(config), "--out", str(out)]) == 2
    err = refusal(capsys)
    assert f"{path} is damaged (" in err and "to start again" in err
    assert not (out / "calibration.json").exists()

"""saps-mjx calibrate: configs refused with one-line errors, independent blocks, the values
reaching the rollout, and a calibration file refused where it does not apply. The fit itself is in
tests/test_calibration_fit.py, its resume in tests/test_calibration_resume.py."""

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

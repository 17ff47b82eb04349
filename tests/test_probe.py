"""saps-mjx probe: no-human probes of a policy's steerability (hand-over curve, nudge, blend authority)."""

import json

import jax
import numpy as np
import pytest

from saps_mjx.analyses import probe
from saps_mjx.cli import main
from saps_mjx.experiments import get_study
from saps_mjx.operators import get_operator, operator_params
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs
from tests.test_steerability import _step

FAR = "d0.29_dx-0.08_dy-0.28"


def test_the_probe_study_has_an_arm_per_radius_duration_and_rule():
    plan = probe.ProbePlan(get_study("steerability"), radii_m=(0.02, 0.08), nudge_s=(1.0,))
    study = probe.probe_study(plan)
    labels = [m.display for m in study.methods]
    assert labels == ["policy", "handover_r2cm", "handover_r8cm", "nudge_t1s", "authority_takeover",
                      "authority_blending", "authority_cosine"]
    assert study.operator == "handover"
    nudge = next(m for m in study.methods if m.display == "nudge_t1s")
    assert nudge.operator_params["release_after_s"] == 1.0 and nudge.operator_params["handover_m"] < 1e-3
    with pytest.raises(ValueError, match="--radii"):
        probe.ProbePlan(get_study("steerability"), radii_m=(0.0,))
    with pytest.raises(ValueError, match="--probes"):
        probe.ProbePlan(get_study("steerability"), probes=("wiggle",))


def test_the_nudge_lets_go_after_its_time_wherever_the_gripper_is():
    scene = get_scene("pick")
    op = get_operator("handover", scene)
    params = operator_params("handover", delay_steps=0, dir_noise=0.0, mag_noise=0.0, handover_m=1e-4,
                             release_after_s=2 * scene.ctrl_dt)
    box = [0.45, -0.20, 0.02]
    state = op.init(params, jax.random.PRNGKey(0), fake_obs([0.40, 0.0, 0.30], [box]), None)
    pushed = []
    for t in range(4):  # the gripper stays far from the box: only the time can let go
        state, command = _step(op, params, state, [0.40, 0.0, 0.30], box, t)
        pushed.append(float(np.linalg.norm(np.asarray(command[:3]))))
    assert pushed[0] > 0.05 and pushed[1] > 0.05 and pushed[2:] == [0.0, 0.0]


def test_probe_writes_a_probe_file_that_reads_back(tmp_path):
    out = tmp_path / "probe"
    assert main(["probe", "steerability", "--episodes", "1", "--variants", FAR, "--probes", "handover,authority",
                 "--radii", "0.02,0.16", "--backend", "mujoco", "--out", str(out), "--quiet"]) == 0
    record = probe.read_probe(out / "probe.json")
    assert [p["radius_m"] for p in record["handover"]] == [0.02, 0.16]
    assert [p["rule"] for p in record["authority"]] == ["takeover", "blending", "cosine"]
    assert all(p["n"] == 1 and 0 <= p["success_rate"] <= 1 for p in record["handover"] + record["authority"])
    assert record["policy_alone"]["n"] == 1 and "nudge" not in record
    assert (out / "probe.png").read_bytes()[:4] == b"\x89PNG" and "Hand-over curve" in (out / "probe.md").read_text()
    assert json.loads((out / "manifest.json").read_text())["study"] == "steerability-probe"
    with pytest.raises(ValueError, match="not a probe file"):
        probe.read_probe(out / "manifest.json")


def test_a_bad_radius_is_a_one_line_error(capsys):
    assert main(["probe", "steerability", "--radii", "0.02,-1"]) == 2
    assert "--radii" in capsys.readouterr().err


def test_a_probe_file_is_a_calibration_input_for_the_stand_ins_steerability(tmp_path):
    from saps_mjx.analyses import calibration

    arm = {"arm": "handover_r2cm", "n": 20, "successes": 9, "success_rate": 0.45, "ci": [0.26, 0.66],
           "active_s_mean": 1.0, "never_reached": 0, "radius_m": 0.02}
    (tmp_path / "probe.json").write_text(json.dumps({"format": probe.FORMAT, "scene": "pick", "variants": [FAR],
                                                     "handover": [arm]}))
    config = {"study": "probe:steerability", "episodes": 1,
              "targets": [{"probe": str(tmp_path / "probe.json"), "method": "handover_r2cm"}],
              "parameters": [{"name": "policy.near_sight_m", "low": 0.01, "high": 0.2}]}
    parsed = calibration.parse_config(config, probe.with_probe_studies(get_study))
    (target,) = parsed.targets
    assert (target.role, target.value, target.n, target.variants) == ("input-probe", 0.45, 20, (FAR,))
    assert parsed.parameters[0].moves(target)  # the policy's steerability moves a hand-over's success
    with pytest.raises(ValueError, match="no arm 'handover_r9cm'"):
        calibration.parse_config({**config, "targets": [{"probe": str(tmp_path / "probe.json"),
                                                         "method": "handover_r9cm"}]},
                                 probe.with_probe_studies(get_study))


def test_a_host_policy_is_probed_the_same_way(tmp_path):
    """A user's NumPy callable (the host path through jax.pure_callback) on the C engine: a policy that
    never moves finishes nothing alone, and nothing after a hand-over either."""
    from saps_mjx.policies import register_host_policy

    register_host_policy("probe-still", lambda obs: np.zeros((len(obs["tcp_pos"]), 10, 7), np.float32))
    out = tmp_path / "probe"
    assert main(["probe", "steerability", "--policy", "probe-still", "--episodes", "1", "--variants", "nominal",
                 "--probes", "handover", "--radii", "0.02", "--backend", "mujoco", "--out", str(out), "--quiet"]) == 0
    record = probe.read_probe(out / "probe.json")
    assert record["policy"] == "probe-still" and record["policy_alone"]["success_rate"] == 0.0
    assert record["handover"][0]["success_rate"] == 0.0

"""The carry-over probe (``saps-mjx probe --probes stages``): the operator does the first stage of a
two-stage task and lets go for good as the second begins; which row the policy then binds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.analyses import probe
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.experiments import get_study
from saps_mjx.operators import get_operator, operator_params
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs


def _commands(release_stage, stages):
    """The operator's command size at each step, the task at ``stages[t]`` on step t."""
    scene = get_scene("pick")
    op = get_operator("handover", scene)
    params = operator_params("handover", delay_steps=0, dir_noise=0.0, mag_noise=0.0, handover_m=1e-4,
                             release_stage=release_stage)
    variant = jax.tree.map(jnp.asarray, scene.variants[0].params)
    box = [0.45, -0.20, 0.02]
    obs = fake_obs([0.40, 0.0, 0.30], [box], tcp_quat=scene.down_quat)
    state = op.init(params, jax.random.PRNGKey(0), obs, None)
    out = []
    for t, stage in enumerate(stages):
        state, command = op.act(params, state, obs, jnp.zeros(7), jax.random.PRNGKey(t), variant, jnp.int32(stage),
                                jnp.zeros(7))
        out.append(float(np.linalg.norm(np.asarray(command[:3]))))
    return out


def test_the_operator_lets_go_for_good_as_the_release_stage_begins():
    pushed = _commands(1, [0, 0, 1, 0])
    assert pushed[0] > 0.05 and pushed[1] > 0.05 and pushed[2:] == [0.0, 0.0]
    assert min(_commands(0, [0, 0, 1, 1])) > 0.05  # 0: never by stage
    with pytest.raises(ValueError, match=r"^operator\.release_stage: must be an integer >= 0"):
        operator_params("handover", release_stage=-1)


def test_the_carry_over_arm_is_asked_for_by_name_and_not_run_by_default():
    study = get_study("libero-pro-goal-choice-4")
    assert "stages" not in probe.ProbePlan(study).probes
    arms = probe.probe_study(probe.ProbePlan(study, probes=("stages",))).methods
    assert [m.display for m in arms] == ["policy", "stages_released_at_1"]
    assert arms[1].name == "takeover" and arms[1].operator_params["release_stage"] == 1
    assert arms[1].operator_params["handover_m"] < 1e-3  # only the stage lets go


@pytest.mark.slow
def test_the_probe_tells_a_stand_in_that_carries_its_correction_from_one_that_does_not():
    """task_mugs (confusion 0.944 after calibration: nearly every draw misreads both stages): done for it
    at the first stage, G4's stand-in finishes the second; G3's reads it from its prior again and
    carries the yellow mug to the white one's plate."""
    rates = {}
    for name in ("libero-pro-goal-choice-3", "libero-pro-goal-choice-4"):
        study = get_study(name).replace(variants=("task_mugs",), episodes=6, seed=11)
        record, _, _ = probe.run_probe(probe.ProbePlan(study, probes=("stages",)), RunSettings(backend="mujoco"))
        (arm,) = record["stages"]
        rates[name] = (record["policy_alone"]["success_rate"], arm["success_rate"])
    assert rates["libero-pro-goal-choice-3"][1] <= 2 / 6
    assert rates["libero-pro-goal-choice-4"][1] >= 5 / 6

"""The carried goal-choice stand-in: a correction of one stage counts at the next stage's first look.

Kinematic checks, no physics, as for ``goal-choice-steered``: LIBERO-PRO's task_choco (the chocolate
pudding instructed, the orange juice memorised, in both rows of its task table: the scene pads its one
stage to two, so the stand-in's second look here is a kinematic case, not one of the task's) replanned
along given hand positions; "the person held the hand back" means the hand stays where the stage began however the
chunks send it. Then the policy alone, with physics: exactly G3's episodes.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.core.parameters import declared
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.experiments import get_study
from saps_mjx.policies import POLICIES, get_policy, policy_params
from saps_mjx.policies.goal_choice_carried import CarriedGoalChoicePolicy, carried_evidence
from saps_mjx.policies.goal_choice_steered import SteeredGoalChoicePolicy
from saps_mjx.rollout.run import run_study
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs

VARIANT = "task_choco"
REPLANS = 8  # replans of the first stage: 2 s of a 5-step chunking policy at 20 Hz
CONFUSED = np.array([0.05, 0.3, 0.6, 0.71])  # draws below the confusion 0.72: the memorised binding first
START = (0.40, 0.0, 0.30)


def _variant(confusion=0.72):
    params = dict(get_scene("libero-pro").select_variants([VARIANT])[0].params)
    params["confusion"] = np.float32(confusion)
    return jax.tree.map(jnp.asarray, params)


def _obs(variant, tcp):
    return fake_obs(tcp, jnp.concatenate([variant["start"], variant["train_objects"][-1:]]), n_joints=1)


def _two_stages(policy_cls, name, held, **overrides):
    """Per draw: (memorised and evidence at the first stage's last replan, memorised at the second
    stage's first look and the evidence it starts from). ``held[i]`` says whether the person held the
    hand back at replan i of the first stage (the hand where the stage began), else it is where the last
    chunk would have taken it; the second stage's first look is from where the first stage ended."""
    params = policy_params(name, **overrides)
    held = jnp.asarray(held, bool)
    assert held.shape == (REPLANS,)
    return tuple(np.asarray(x) for x in _program(policy_cls)(params, held, jnp.asarray(CONFUSED, jnp.float32)))


@functools.cache
def _program(policy_cls):
    """One compiled program per stand-in, shared by every case here: the parameters and where the hand
    is at each replan are its inputs (not constants of a program each), and the first stage's replans
    are one scanned step, not unrolled, so that XLA compiles the policy's replan a few times, not dozens."""
    policy = policy_cls(get_scene("libero-pro"))
    variant = _variant()
    start = jnp.array(START)

    @jax.jit
    def run(params, held, draws):
        @jax.vmap
        def one(draw):
            obs = _obs(variant, start)
            state = policy.init(params, jax.random.PRNGKey(0), obs, variant).replace(draw=draw)

            def replan(carry, held_here):
                state, expected, _ = carry
                obs = _obs(variant, jnp.where(held_here, start, expected))
                state = policy.plan(params, state, obs, jax.random.PRNGKey(1), variant, jnp.int32(0))
                expected = obs.tcp_pos + jnp.sum(state.chunk[:params.exec_steps, :3], axis=0) * policy.scene.ctrl_dt
                return (state, expected, obs), None

            (state, _, obs), _ = jax.lax.scan(replan, (state, start, obs), held)
            first, end = state.memorised, state.evidence
            state = policy.plan(params, state, obs, jax.random.PRNGKey(2), variant, jnp.int32(1))
            return first, end, state.memorised, state.evidence

        return one(draws)

    return run


HELD_BACK = (True,) * REPLANS  # the person holds the hand where the stage began at every replan
WHERE_SENT = (False,) * REPLANS  # the hand lands where each chunk sent it


def test_registered_beside_g3_with_its_retention_sourced_and_checked():
    assert isinstance(get_policy("goal-choice-carried", get_scene("libero-pro")), CarriedGoalChoicePolicy)
    assert POLICIES.get("goal-choice-steered") is SteeredGoalChoicePolicy  # G3's stand-in kept as it was
    assert "correction_retention" not in {f.name for f in dataclasses.fields(SteeredGoalChoicePolicy.Params)}
    assert all(p.source and p.what for p in declared(CarriedGoalChoicePolicy.Params).values())
    with pytest.raises(ValueError, match=r"^policy\.correction_retention: must be a finite number in \[0, 1\]"):
        policy_params("goal-choice-carried", correction_retention=1.5)


def test_carried_evidence_only_from_a_stage_that_ended_corrected_between_differing_rows():
    kw = dict(evidence=jnp.float32(-4.0), retention=0.5)
    assert float(carried_evidence(memorised=False, prior_choice=True, both_differ=True, **kw)) == -2.0
    assert float(carried_evidence(memorised=True, prior_choice=True, both_differ=True, **kw)) == 0.0
    assert float(carried_evidence(memorised=False, prior_choice=True, both_differ=False, **kw)) == 0.0
    assert float(carried_evidence(memorised=False, prior_choice=False, both_differ=True, **kw)) == 0.0


def test_a_first_stage_flip_carries_to_the_second_stages_first_look():
    first, end, second, start = _two_stages(CarriedGoalChoicePolicy, "goal-choice-carried", HELD_BACK)
    assert not first.any()  # the person's holding the hand back flipped every confused draw at stage 1 ...
    assert not second.any()  # ... and the second stage's first look reads the instruction as corrected,
    assert (end < 0.0).all() and (start == end).all()  # from all of the first stage's evidence, not from 0
    half = _two_stages(CarriedGoalChoicePolicy, "goal-choice-carried", HELD_BACK, correction_retention=0.5)
    np.testing.assert_allclose(half[3], 0.5 * half[1], rtol=1e-6)
    # G3's stand-in, flipped the same way, reads the second stage from its prior again: the memorised row
    g3_first, _, g3_second, g3_start = _two_stages(SteeredGoalChoicePolicy, "goal-choice-steered", HELD_BACK)
    assert not g3_first.any() and g3_second.all() and (g3_start == 0.0).all()
    # and so does the carried one at retention 0
    _, _, kept_none, none_start = _two_stages(CarriedGoalChoicePolicy, "goal-choice-carried", HELD_BACK,
                                              correction_retention=0.0)
    assert kept_none.all() and (none_start == 0.0).all()


def test_no_flip_carries_nothing():
    # the hand lands where each chunk sent it: no correction at stage 1, the prior's reading at stage 2
    first, end, second, start = _two_stages(CarriedGoalChoicePolicy, "goal-choice-carried", WHERE_SENT)
    assert first.all() and (end == 0.0).all() and second.all() and (start == 0.0).all()
    # nor does a stage the person pushed toward the instruction without flipping it (held back once)
    nudged = tuple(i == 1 for i in range(REPLANS))
    first, end, second, start = _two_stages(CarriedGoalChoicePolicy, "goal-choice-carried", nudged)
    unflipped = first & (end < 0.0)
    assert unflipped.any()
    assert second[unflipped].all() and (start[unflipped] == 0.0).all()


def _policy_alone(study_name, variants, episodes, seed):
    study = get_study(study_name)
    study = study.replace(methods=tuple(m for m in study.methods if m.name == "policy"), variants=variants,
                          episodes=episodes, seed=seed).validated()
    rows, _ = run_study(study, RunSettings(backend="mujoco"))
    return sorted(rows, key=lambda r: (r["variant"], r["episode"]))


@pytest.mark.slow
def test_the_policy_alone_runs_g3s_episodes():
    """With no person nothing corrects it, so nothing carries: the same episodes, field for field, on
    task_mugs (the one task whose two stages both choose between the instructed and the memorised
    row; on the others nothing can carry) and the one-stage task_choco and task_bowl, with G3's
    shipped input calibration."""
    variants = ("task_mugs", "task_choco", "task_bowl")
    g3 = _policy_alone("libero-pro-goal-choice-3", variants, 4, 3)
    g4 = _policy_alone("libero-pro-goal-choice-4", variants, 4, 3)
    assert len(g3) == len(g4) == 12
    outcome = lambda r: {k: v for k, v in r.items() if k not in ("policy",)}
    for a, b in zip(g3, g4):
        assert outcome(a) == outcome(b)


def test_g4s_studies_are_g3s_with_the_carried_stand_in_and_g3s_input_calibration():
    g3, g4 = get_study("libero-pro-human-goal-choice-3"), get_study("libero-pro-human-goal-choice-4")
    assert g4.policy == "goal-choice-carried" and g3.policy == "goal-choice-steered"
    assert g4.replace(name=g3.name, policy=g3.policy, description=g3.description) == g3
    shipped3, shipped4 = get_study("libero-pro-goal-choice-3"), get_study("libero-pro-goal-choice-4")
    assert shipped4.variant_params == shipped3.variant_params and shipped4.operator_scale == shipped3.operator_scale
    assert shipped4.calibration == shipped3.calibration


def test_g4s_distance_fit_is_g3s_protocol_where_no_stage_carries():
    from saps_mjx.analyses import calibration
    from saps_mjx.cli.validate import PROTOCOLS
    from saps_mjx.experiments.claims import CALIBRATIONS
    from saps_mjx.policies.goal_choice import rows_differ
    from saps_mjx.scenes.base import stage_row

    g3 = calibration.load_config(CALIBRATIONS / PROTOCOLS["fit-distance"]["libero-pro-human-goal-choice-3"].config,
                                 get_study)
    protocol = PROTOCOLS["fit-distance"]["libero-pro-human-goal-choice-4"]
    g4 = calibration.load_config(CALIBRATIONS / protocol.config, get_study)
    assert g4.study.policy == "goal-choice-carried" and g4.study.replace(
        name=g3.study.name, policy=g3.study.policy, description=g3.study.description) == g3.study
    assert (g4.study.seed, g4.study.episodes) == (g3.study.seed, g3.study.episodes)  # G3's fit seed and n
    assert (g4.generations, g4.population_size, g4.sigma) == (g3.generations, g3.population_size, g3.sigma)
    assert [(t.method, t.role, t.value) for t in g4.targets] == [(t.method, t.role, t.value) for t in g3.targets]
    assert [(p.name, p.low, p.high) for p in g4.parameters] == [(p.name, p.low, p.high) for p in g3.parameters]
    assert get_study(protocol.base).policy == "goal-choice-carried"
    # every stage of every distance setup binds the same row instructed and memorised: nothing carries
    scene = get_scene(g4.study.scene)
    for variant in scene.variants:
        task, memorised = variant.params["task"], variant.params["policy_task"]
        for stage in range(jax.tree.leaves(task)[0].shape[0]):
            assert not bool(rows_differ(stage_row(task, stage), stage_row(memorised, stage))), variant.name

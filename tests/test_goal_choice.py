"""The goal-choice stand-in: a prior the policy alone fixes, a proximity the hand-over probe fixes.

The physics tests share one batch (one compile, common random numbers) on LIBERO-PRO's task_choco
(the chocolate pudding instructed, the orange juice memorised, 14 cm apart; one stage), C engine:
the policy alone and the hand-over probe at 1 and 2 cm, at each (confusion, proximity) of a small
grid; each candidate's episodes 0..N-1 are the fit's, N..2N-1 its "measured truth" (other episodes).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.core.parameters import declared
from saps_mjx.policies import POLICIES, declared_assumptions, get_policy, policy_params
from saps_mjx.policies.goal_choice import GoalChoiceParams, GoalChoicePolicy, column_distance, logit, update_choice
from saps_mjx.policies.scripted import ScriptedPolicyParams
from saps_mjx.scenes import get_scene
from tests.helpers import fake_obs

VARIANT = "task_choco"
CHOCO, JUICE = 3, 4  # libero-pro's object indices (scenes/libero_pro.py)


def _variant(confusion=None):
    params = dict(get_scene("libero-pro").select_variants([VARIANT])[0].params)
    if confusion is not None:
        params["confusion"] = np.float32(confusion)
    return jax.tree.map(jnp.asarray, params)


def _obs(variant, tcp):
    return fake_obs(tcp, jnp.concatenate([variant["start"], variant["train_objects"][-1:]]), n_joints=1)


# ---- declaration ---------------------------------------------------------------------------------
def test_registered_beside_scripted_with_every_assumption_sourced():
    assert isinstance(get_policy("goal-choice", get_scene("pick")), GoalChoicePolicy)
    assert POLICIES.get("scripted").Params is ScriptedPolicyParams  # today's stand-in kept as it was
    assert ScriptedPolicyParams().near_sight_m == 0.06 and ScriptedPolicyParams().rebind_m == 0.04
    fields = {f.name: f for f in dataclasses.fields(GoalChoiceParams)}
    assert not {"near_sight_m", "rebind_m"} & set(fields)  # no xy radius
    assert all(p.source and p.what for p in declared(GoalChoiceParams).values())
    names = {p.name: p for p in declared_assumptions("goal-choice", {"proximity_per_m": 30.0})}
    assert names["policy.goal-choice.proximity_per_m"].value == 30.0
    assert "saps-mjx probe" in names["policy.goal-choice.proximity_per_m"].source
    assert "Jeffreys" in names["policy.goal-choice.hysteresis"].source
    assert "policy.goal-choice.held_reach_m" in names
    with pytest.raises(ValueError, match=r"^policy\.proximity_per_m: must be a finite number >= 0"):
        policy_params("goal-choice", proximity_per_m=-1.0)


# ---- the choice, without physics ------------------------------------------------------------------
def test_the_column_distance_is_horizontal_above_a_point_and_grows_below_it():
    point = jnp.array([0.4, 0.1, 0.23])  # a bowl on the cabinet
    assert float(column_distance(jnp.array([0.4, 0.0, 0.5]), point)) == pytest.approx(0.1)
    assert float(column_distance(jnp.array([0.4, 0.0, 0.03]), point)) == pytest.approx(np.hypot(0.1, 0.2))


def test_a_switch_needs_the_hysteresis_margin():
    z = jnp.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    kept_memorised = update_choice(jnp.ones(5, bool), False, False, z, 1.5)
    kept_instructed = update_choice(jnp.zeros(5, bool), False, False, z, 1.5)
    assert kept_memorised.tolist() == [False, True, True, True, True]
    assert kept_instructed.tolist() == [False, False, False, False, True]
    assert update_choice(jnp.ones(5, bool), True, False, z, 1.5).tolist() == [False] * 5  # a first look


def _choices(confusion, proximity, draws, path):
    """Per draw, (memorised, evidence) after each tcp of ``path`` (replans of one stage), jit and vmap."""
    policy = GoalChoicePolicy(get_scene("libero-pro"))
    params = policy_params("goal-choice", proximity_per_m=proximity)
    variant = _variant(confusion)
    obs = [_obs(variant, tcp) for tcp in path]

    @jax.jit
    @jax.vmap
    def run(draw):
        state = policy.init(params, jax.random.PRNGKey(0), obs[0], variant).replace(draw=draw)
        out = []
        for o in obs:
            state = policy.plan(params, state, o, jax.random.PRNGKey(1), variant, jnp.int32(0))
            out.append((state.memorised, state.evidence))
        return out

    return [(np.asarray(m), np.asarray(e)) for m, e in run(jnp.asarray(draws, jnp.float32))]


def test_the_first_look_is_the_prior_and_its_own_path_only_strengthens_it():
    variant = _variant()
    juice = np.asarray(variant["start"][JUICE])
    start = np.array([0.40, 0.0, 0.30])
    # Toward the memorised juice: over it at hover height, then down onto it.
    path = [start, start + 0.5 * (juice + [0, 0, 0.10] - start), juice + [0, 0, 0.10], juice + [0, 0, 0.02]]
    draws = np.linspace(0.01, 0.99, 25)
    steps = _choices(0.72, 400.0, draws, path)
    first, _ = steps[0]
    np.testing.assert_array_equal(first, draws < 0.72)  # the prior alone: memorised with p = confusion
    for memorised, evidence in steps[1:]:
        assert memorised[first].all()  # heading for the memorised object never rescues a confused policy
    assert steps[-1][0].all()  # and the unconfused, taken there, are drawn to it too
    assert np.all(np.diff([e for _, e in steps], axis=0) >= -1e-4)  # evidence for the memorised grows
    assert steps[2][1][0] > 20  # ~ 400/m x 7 cm


def test_a_gripper_brought_over_the_instructed_object_flips_the_choice():
    variant = _variant()
    choco = np.asarray(variant["start"][CHOCO])
    start = np.array([0.40, 0.0, 0.30])
    path = [start, choco + [0.0, 0.01, 0.12]]  # 1 cm from it, at hover height: the hand-over probe's point
    draws = np.array([0.05, 0.5, 0.6, 0.71])  # all confused at 0.72
    steerable = _choices(0.72, 55.0, draws, path)
    assert steerable[0][0].all() and not steerable[1][0].any()
    rigid = _choices(0.72, 0.0, draws, path)
    assert rigid[1][0].all()  # proximity 0: unsteerable
    # 30/m x 9.6 cm nearer (relative to the start) = 2.9 logit against a prior logit(0.72) - logit(u)
    # and the hysteresis 1.1: only the most confident draw (0.05: 3.9) stays wrong.
    weak = _choices(0.72, 30.0, draws, path)
    assert weak[1][0].tolist() == [True, False, False, False]


# ---- with physics: identification ----------------------------------------------------------------
PRIORS = (0.3, 0.9)        # confusion: policy-alone success about 0.7 and 0.1
PROXIMITIES = (5.0, 150.0)  # logit/m: all but unsteerable, and a hand-over within 2 cm flips it
EXTREMES = (0.0, 400.0)    # the policy alone only: unsteerable and far past the grid
RADII = (0.01, 0.02)       # hand-over radii (task_choco's start is 6 cm from the pudding: wider is no hand-over)
N = 12                     # episodes per arm for the fit (and N more as the measured truth)


def _arms(rows):
    """{arm: (fit successes (N,), truth successes (N,))} of one candidate's rows."""
    out = {}
    for r in rows:
        out.setdefault(r["method"], {})[r["episode"]] = bool(r["success"])
    return {arm: (np.array([e[i] for i in range(N)]), np.array([e[i] for i in range(N, 2 * N)]))
            for arm, e in out.items()}


@pytest.fixture(scope="module")
def probed():
    """{(confusion, proximity): arms} on the C engine, one batch."""
    from saps_mjx.analyses import probe
    from saps_mjx.rollout.candidates import CandidateRoller
    from saps_mjx.core.run_settings import RunSettings
    from saps_mjx.rollout.setup import set_up
    from saps_mjx.sim.study import MethodSpec, Study

    base = Study(name="goal-choice", scene="libero-pro", methods=(MethodSpec("policy"),), episodes=2 * N,
                 variants=(VARIANT,), policy="goal-choice")
    study = probe.probe_study(probe.ProbePlan(base, probes=("handover",), radii_m=RADII))
    grid = [(c, p) for c in PRIORS for p in PROXIMITIES] + [(PRIORS[1], p) for p in EXTREMES]
    candidates = [study.replace(policy_params={"proximity_per_m": p}, variant_params={VARIANT: {"confusion": c}},
                                methods=study.methods if p in PROXIMITIES else study.methods[:1])
                  for c, p in grid]
    setup = set_up("libero-pro", policy="goal-choice", operator="handover", backend="mujoco", variants=(VARIANT,))
    try:
        per_round = sum(len(c.methods) for c in candidates) * 2 * N
        rows = CandidateRoller(setup, study, per_round, RunSettings(backend="mujoco")).rows(candidates)
    finally:
        setup.close()
    return {key: _arms(r) for key, r in zip(grid, rows)}


def _rate(probed, c, p, arm, part=0):
    return probed[c, p][arm][part].mean()


def test_the_policy_alone_moves_with_the_prior_and_not_with_proximity(probed):
    low, high = PRIORS
    for c in PRIORS:
        alone = [probed[c, p]["policy"] for p in PROXIMITIES + (EXTREMES if c == high else ())]
        for fit, truth in alone[1:]:  # the same episodes: the same outcome at every proximity
            np.testing.assert_array_equal(fit, alone[0][0])
            np.testing.assert_array_equal(truth, alone[0][1])
    both = lambda c: np.concatenate(probed[c, PROXIMITIES[0]]["policy"]).mean()
    assert both(low) - both(high) > 0.35, (both(low), both(high))
    # No self-rescue: a confused policy alone stays near 1 - confusion (0.1) at any proximity.
    assert both(high) <= 0.25


def test_the_hand_over_curve_moves_with_proximity_and_flips_a_confused_policy(probed):
    c = PRIORS[1]
    alone = _rate(probed, c, PROXIMITIES[1], "policy")
    for r in ("handover_r1cm", "handover_r2cm"):
        steered, rigid = _rate(probed, c, PROXIMITIES[1], r), _rate(probed, c, PROXIMITIES[0], r)
        assert steered >= 0.75 and steered - alone >= 0.5, (r, steered, alone)  # steerable
        assert rigid - alone <= 0.25, (r, rigid, alone)  # all but unsteerable at 5/m


def test_a_grid_search_on_the_two_inputs_recovers_the_true_pair(probed):
    """Each grid point's measured truth (its episodes N..2N-1) against every point's simulation
    (episodes 0..N-1): the policy-alone rate and the hand-over curve, a binomial z-score each."""
    arms = ("policy",) + tuple(f"handover_r{r * 100:g}cm" for r in RADII)
    grid = [(c, p) for c in PRIORS for p in PROXIMITIES]

    def loss(sim, truth):
        total = 0.0
        for arm in arms:
            a, b = probed[sim][arm][0].mean(), probed[truth][arm][1].mean()
            pooled = (a + b) / 2
            total += (a - b) ** 2 / max(pooled * (1 - pooled) * 2 / N, 1.0 / N ** 2)
        return total

    for truth in grid:
        best = min(grid, key=lambda sim: loss(sim, truth))
        assert best == truth, (truth, {sim: round(loss(sim, truth), 2) for sim in grid})


def test_the_prior_is_the_confusion_a_calibration_fits():
    """logit(confusion) is the prior: the policy alone fixes it through variant.TASK.confusion, the
    parameter existing calibration configs fit."""
    from saps_mjx.sim.fit_parameters import parameters
    from saps_mjx.sim.study import MethodSpec, Study

    study = Study(name="t", scene="libero-pro", methods=(MethodSpec("policy"),), variants=(VARIANT,),
                  policy="goal-choice")
    scene = get_scene("libero-pro")
    (p,) = parameters("p", {"name": "variant.confusion", "variants": [VARIANT], "low": 0.0, "high": 1.0}, scene, study)
    assert p.kind == "variant" and p.fields == ("confusion",)
    (q,) = parameters("q", {"name": "policy.proximity_per_m", "low": 0.0, "high": 200.0}, scene, study)
    assert q.kind == "policy"
    assert float(logit(0.5)) == 0.0 and float(logit(0.0)) < -9


def test_calibration_configs_name_the_goal_choice_stand_in_on_a_study(tmp_path):
    """``NAME@POLICY`` (and ``probe:NAME@POLICY``) is study NAME with another stand-in: the shipped
    configs fit goal-choice's proximity to a probe file and its priors to the policy alone."""
    import json
    import pathlib

    from saps_mjx.analyses import calibration

    from saps_mjx.analyses import probe
    from saps_mjx.experiments import get_study

    resolve = probe.with_probe_studies(get_study)
    study = resolve("probe:libero-pro@goal-choice")
    assert study.policy == "goal-choice" and study.policy_params == {"retry_correction": 1.0}
    assert study.variant_params == get_study("libero-pro").variant_params  # its policy-alone fits kept
    assert [m.display for m in study.methods][:3] == ["policy", "handover_r1cm", "handover_r2cm"]
    arms = [{"arm": f"handover_r{r}cm", "n": 20, "successes": 10, "success_rate": 0.5, "ci": [0.3, 0.7],
             "active_s_mean": 1.0, "never_reached": 0, "radius_m": r / 100} for r in (1, 2, 4)]
    (tmp_path / "probe.json").write_text(json.dumps({"format": probe.FORMAT, "scene": "libero-pro",
                                                     "variants": [VARIANT, "task_bowl"], "handover": arms}))
    shipped = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "calibrations"
    fit = calibration.load_config(shipped / "libero-pro-fit-probe-goal-choice.toml", resolve,
                                  probe=str(tmp_path / "probe.json"))
    assert [p.name for p in fit.parameters] == ["policy.proximity_per_m"]
    assert {t.role for t in fit.targets} == {"input-probe"} and fit.study.name == "libero-pro-goal-choice-probe"
    human = calibration.load_config(shipped / "libero-pro-human-goal-choice.toml", resolve)
    assert human.study.policy == "goal-choice" and human.study.name == "libero-pro-human-goal-choice"
    assert "variant.task_choco.confusion" in [p.name for p in human.parameters]
    with pytest.raises(ValueError, match="^policy: unknown policy 'nope'"):
        resolve("libero-pro@nope")

"""The goal-choice stand-in on the CALVIN chains: confusions per chain position fixed by the policy
alone's row of Table 1 (an input), recovered by the policy alone; a nudge flips a misread stage."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.core.paper_data import paper_results
from saps_mjx.core.parameters import declared
from saps_mjx.core.run_settings import RunSettings
from saps_mjx.experiments import get_study
from saps_mjx.policies import get_policy, policy_params
from saps_mjx.policies.chain_goal_choice import ChainGoalChoiceParams, ChainGoalChoicePolicy, position_confusion
from saps_mjx.rollout.run import run_study
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.calvin import SKILL
from saps_mjx.statistics.chains import chain_table
from tests.helpers import fake_obs

TABLE_1_POLICY = [v / 100 for v in paper_results()["calvin_chains"]["st_k"]["values"]["policy"]]


def test_the_confusions_are_table_1s_policy_row_in_closed_form():
    defaults = ChainGoalChoiceParams().confusions()
    np.testing.assert_allclose(defaults, position_confusion(TABLE_1_POLICY), atol=1e-4)
    assert position_confusion([0.9, 0.9, 0.45]) == pytest.approx((0.1, 0.0, 0.5))
    assert all(p.source and p.what for p in declared(ChainGoalChoiceParams).values())
    with pytest.raises(ValueError, match=r"^policy\.confusion_st3: must be a finite number in \[0, 1\]"):
        policy_params("goal-choice-chains", confusion_st3=1.5)


def test_only_a_scene_that_names_both_bindings_takes_it():
    assert isinstance(get_policy("goal-choice-chains", get_scene("calvin")), ChainGoalChoicePolicy)
    with pytest.raises(ValueError, match="scene 'pick' names no wrong_rows or contact_point"):
        get_policy("goal-choice-chains", get_scene("pick"))


@pytest.mark.slow
def test_the_policy_alone_recovers_table_1s_policy_row():
    """30 chains (the paper's n) of the policy alone on the shipped confusions: every ST-k within the
    protocol's 10-point margin of the row that fixed them, ST-SR within 5."""
    study = get_study("calvin-chains-goal-choice")
    study = study.replace(methods=tuple(m for m in study.methods if m.name == "policy"), episodes=3,
                          seed=1).validated()
    rows, _ = run_study(study, RunSettings(backend="mujoco"))
    (table,) = chain_table(rows)
    assert table["chains"] == 30
    simulated = [table[f"st_{k}"] for k in range(1, 6)]
    np.testing.assert_allclose(simulated, TABLE_1_POLICY, atol=0.10)
    assert table["st_sr"] == pytest.approx(paper_results()["calvin_chains"]["st_sr"]["values"]["policy"] / 100,
                                           abs=0.05)


# ---- a nudge, without physics: chain_04 opens with lift_pink_block (misread as lift_red_block) ------
def _choices(draws, path, chain="chain_04"):
    """Per draw, the choice (memorised?) after each tcp of ``path`` (replans of the chain's first stage)."""
    scene = get_scene("calvin")
    policy = ChainGoalChoicePolicy(scene)
    params = policy_params("goal-choice-chains")
    variant = jax.tree.map(jnp.asarray, dict(scene.select_variants([chain])[0].params))
    objects = jnp.concatenate([variant["blocks"], variant["train_objects"][3:] + variant["offset"]])
    obs = [fake_obs(tcp, objects, n_joints=4) for tcp in path]

    @jax.jit
    @jax.vmap
    def run(draw):
        state = policy.init(params, jax.random.PRNGKey(0), obs[0], variant)
        state = state.replace(draw=jnp.full_like(state.draw, draw))
        out = []
        for o in obs:
            state = policy.plan(params, state, o, jax.random.PRNGKey(1), variant, jnp.int32(0))
            out.append(state.memorised)
        return out

    return variant, objects, [np.asarray(m) for m in run(jnp.asarray(draws, jnp.float32))]


def test_its_own_path_keeps_a_misreading_and_a_nudge_to_the_instructed_block_flips_it():
    variant, objects, _ = _choices([0.5], [np.array([0.40, 0.0, 0.30])])
    assert int(variant["task"]["skill"][0]) == SKILL["lift_pink_block"]
    pink, red = np.asarray(objects[1]), np.asarray(objects[0])
    start = np.array([0.40, 0.0, 0.30])
    draws = np.array([0.01, 0.05, 0.09, 0.5, 0.9])  # the first three misread it (confusion_st1 0.1)
    # No person: the policy heads for the red block it misread (over it, then down onto it).
    _, _, own = _choices(draws, [start, red + [0, 0, 0.10], red + [0, 0, 0.02]])
    assert own[0].tolist() == [True, True, True, False, False]  # the first look is the prior alone
    assert all(m[:3].all() for m in own[1:])  # its own path never rescues it
    # A person brings the gripper over the pink block (1 cm off, at hover height): every misreading flips.
    _, _, nudged = _choices(draws, [start, pink + [0.0, 0.01, 0.12]])
    assert nudged[0][:3].all() and not nudged[1].any()


# ---- the held-out run (experiments/revision-log.md, C2) ---------------------------------------------
ROOT = pathlib.Path(__file__).resolve().parents[1]
KEPT = ROOT / "experiments" / "chains" / "calvin-chains-goal-choice" / "chains.json"


def test_the_study_is_c1s_with_the_new_stand_in_and_its_protocol_is_pre_registered_as_planned():
    from saps_mjx.analyses.preregistration import seed_of, with_seed
    from saps_mjx.analyses.validate import study_sha256
    from saps_mjx.experiments.calvin import CHAIN_PROTOCOLS

    goal_choice, release = (get_study(n).validated() for n in ("calvin-chains-goal-choice", "calvin-chains-release"))
    assert (goal_choice.policy, release.policy) == ("goal-choice-chains", "scripted")
    strip = lambda s: {k: v for k, v in s.to_dict().items() if k not in ("name", "description", "policy",
                                                                          "policy_params")}
    assert strip(goal_choice) == strip(release)
    found = json.loads((ROOT / "experiments" / "preregistrations" / "calvin-chains-goal-choice.json").read_text())
    assert with_seed({k: v for k, v in found.items() if k not in ("seed", "sha256", "format")}) == found
    assert found["seed"] == seed_of(found) and found["episodes_per_cell"] == 3
    protocol = CHAIN_PROTOCOLS["calvin-chains-goal-choice"]
    assert found["decides"] == protocol["decides"] and found["comparison"]["study"] == "calvin-chains-release"
    for name, sha in ((found["study"], found["config_sha256"]),
                      (found["comparison"]["study"], found["comparison"]["config_sha256"])):
        assert study_sha256(get_study(name).replace(episodes=3).validated()) == sha, f"{name} changed since"


def test_the_kept_run_held_its_registration_and_the_rule_kept_calvin_chains():
    recorded = json.loads(KEPT.read_text())
    assert recorded["preregistration"]["held"] and recorded["preregistration"]["seed"] == 738337239
    assert recorded["decision"]["default"] == "calvin-chains-release"
    assert get_study("calvin-chains-release").validated().policy == "scripted"  # what it kept, still by name
    # the revision log's chain table carries the run's numbers
    log = (ROOT / "experiments" / "revision-log.md").read_text()
    row = next(ln for ln in log.splitlines() if ln.startswith("| C2 | 2026-12-24 |"))
    scored = recorded["scores"]["calvin-chains-goal-choice"]
    cosine = next(t for t in scored["table"] if t["method"] == "cosine")
    assert f"{100 * cosine['st_sr']:.2f}% / {cosine['mean_completed']:.3f}" in row
    assert f"| {scored['skill']['success']['mae']['skill']:+.2f} |" in row
    assert scored["input_gate"]["passed"] and row.rstrip(" |").endswith("passes")


def test_the_kept_choice_state_says_what_the_log_reads_from_it():
    """scripts/chain_choice_state.py's output: in the chains Cosine breaks the stand-in never held the
    memorised binding; in those it improves, every misread stage flipped to the instructed one."""
    kept = json.loads((KEPT.parent / "choice_state.json").read_text())
    recorded = json.loads(KEPT.read_text())
    assert kept["seed"] == recorded["preregistration"]["seed"]
    paired = recorded["scores"]["calvin-chains-goal-choice"]["paired"]
    broken = [e for e in kept["episodes"] if e["cosine"] < e["policy_alone"]]
    improved = [e for e in kept["episodes"] if e["cosine"] > e["policy_alone"]]
    assert (len(broken), len(improved)) == (paired["method_fewer"], paired["method_more"]) == (11, 5)
    assert all(s["memorised_share"] == 0 for e in broken for s in e["stages"])
    assert all(e["stages"][-1]["engaged_share"] > 0.6 for e in broken)
    misread = [s for e in improved for s in e["stages"] if s["memorised_share"] > 0]
    assert misread and all(s["flips"] == 1 for s in misread)

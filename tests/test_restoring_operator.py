"""The operator who restores a finished stage the robot undid (``human-restoring``), without physics.

LIBERO-PRO's task_mugs (stage 0: the white mug to its plate; stage 1: the yellow mug, checked with the
white one still placed) and task_drwr_cheese (stage 0: open the drawer).
"""

import jax
import jax.numpy as jnp
import numpy as np

from saps_mjx.operators import OPERATORS, composable_params, human_params
from saps_mjx.operators.composable import ComposableOperator, RestoringOperator
from saps_mjx.scenes import get_scene
from saps_mjx.scenes.libero_pro import Q_GOAL, WHITE_MUG
from tests.helpers import fake_obs

START = jnp.array([0.40, 0.0, 0.30])


def _variant(name):
    return jax.tree.map(jnp.asarray, dict(get_scene("libero-pro").select_variants([name])[0].params))


def _objects(variant):
    return jnp.concatenate([variant["start"], variant["train_objects"][-1:]])


def _white_mug_placed(scene, variant):
    """task_mugs' objects with the white mug resting on its stage-0 place point."""
    row = jax.tree.map(lambda x: x[0], variant["task"])
    obs = fake_obs(START, _objects(variant), n_joints=1)
    place = scene.place_point(row, obs)
    return _objects(variant).at[WHITE_MUG].set(place.at[2].add(scene._obj(scene.half, row)[2]))


def test_registered_with_the_human_preset_and_its_populations():
    entry = OPERATORS.get("human-restoring")
    assert entry.takes_populations and entry.params is human_params
    assert isinstance(entry.make(get_scene("libero-pro")), RestoringOperator)
    assert type(OPERATORS.get("human").make(get_scene("libero-pro"))) is ComposableOperator  # kept as it was


def test_an_undone_first_stage_is_found_and_only_then():
    scene, variant = get_scene("libero-pro"), _variant("task_mugs")
    placed = fake_obs(START, _white_mug_placed(scene, variant), n_joints=1)
    off = fake_obs(START, _objects(variant), n_joints=1)  # the white mug at its start, off its plate
    assert int(scene.undone_stage(variant, placed, 1)) == 1
    assert int(scene.undone_stage(variant, off, 1)) == 0
    assert int(scene.undone_stage(variant, off, 0)) == 0
    one_stage = _variant("task_choco")  # nothing finished before it to undo
    assert int(scene.undone_stage(one_stage, fake_obs(START, _objects(one_stage), n_joints=1), 0)) == 0
    drawer = _variant("task_drwr_cheese")
    shut = fake_obs(START, _objects(drawer), n_joints=1)
    opened = shut.replace(joints=jnp.array([Q_GOAL]))
    assert int(scene.undone_stage(drawer, shut, 1)) == 0 and int(scene.undone_stage(drawer, opened, 1)) == 1


def test_the_restoring_operator_works_on_the_undone_stage_and_otherwise_as_the_human_preset():
    scene, variant = get_scene("libero-pro"), _variant("task_mugs")
    params = composable_params()  # the true state: the subgoal is where the objects are
    restoring, plain = RestoringOperator(scene), ComposableOperator(scene)
    for objects, undone in ((_objects(variant), True), (_white_mug_placed(scene, variant), False)):
        obs = fake_obs(START, objects, n_joints=1)
        state = restoring.init(params, None, obs, variant)
        phase, target, *_ = restoring.intent(params, state, obs, variant, jnp.int32(1))
        phase0, target0, *_ = plain.intent(params, plain.init(params, None, obs, variant), obs, variant, jnp.int32(1))
        if undone:
            assert int(phase.stage) == 0 and int(phase0.stage) == 1
            # over the white mug, where the plain operator heads for the yellow one
            assert np.linalg.norm(np.asarray(target - objects[WHITE_MUG])[:2]) < 0.02
            assert np.linalg.norm(np.asarray(target0 - objects[WHITE_MUG])[:2]) > 0.05
        else:
            assert int(phase.stage) == 1
            np.testing.assert_array_equal(np.asarray(target), np.asarray(target0))


def test_the_restoring_operator_acts_through_the_whole_step_as_the_human_preset_where_nothing_is_undone():
    """``act`` passes the executed action on to ``intent`` (the full operator step, not the subgoal alone):
    with the first mug on its plate the restoring operator's command is the plain one's."""
    scene, variant = get_scene("libero-pro"), _variant("task_mugs")
    params = human_params()
    restoring, plain = (OPERATORS.get(name).make(scene) for name in ("human-restoring", "human"))
    obs = fake_obs(START, _white_mug_placed(scene, variant), n_joints=1)
    a_policy, key = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), jax.random.PRNGKey(3)
    commands = []
    for op in (restoring, plain):
        state = op.init(params, jax.random.PRNGKey(1), obs, variant)
        for t in range(5):
            state, command = op.act(params, state, obs, a_policy, jax.random.fold_in(key, t), variant, jnp.int32(1),
                                    a_policy)
        commands.append(np.asarray(command))
    np.testing.assert_array_equal(commands[0], commands[1])

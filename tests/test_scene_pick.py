import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import saps_mjx.scenes.pick_place_machine as ppm
from saps_mjx.operators import get_operator
from saps_mjx.policies import get_policy, policy_params
from saps_mjx.scenes import SCENES, get_scene
from saps_mjx.scenes.base import Obs, Phase, Scene, load_model
from saps_mjx.scenes.pick_place import RELEASE_Z, paper_offsets
from tests.helpers import ORACLE_OVERRIDES, fake_obs, oracle_operator_params, rates, run, small_study
from tests.policy_helpers import drive

PAPER_TABLE = [(0.00, 0.08), (0.10, 0.08), (0.00, 0.18), (0.18, 0.05), (0.13, 0.15), (0.05, 0.23),
               (0.06, 0.23), (0.20, 0.16), (0.08, 0.28)]


@pytest.fixture(scope="module")
def scene():
    return get_scene("pick")


def test_variants_follow_the_paper_table(scene):
    assert scene.variants[0].name == "nominal" and scene.variants[0].distance_m == 0.0
    offsets = [tuple(np.abs(v.params["offset"][:2]).round(3)) for v in scene.variants[1:]]
    assert offsets == [tuple(round(x, 3) for x in p) for p in PAPER_TABLE]
    for v, (dx, dy, _label) in zip(scene.variants[1:], paper_offsets()):
        assert v.distance_m == pytest.approx(math.hypot(dx, dy), abs=1e-4)
    assert 0.08 <= min(v.distance_m for v in scene.variants[1:]) and max(v.distance_m for v in scene.variants) < 0.3


def test_model_is_small_and_explicit(scene):
    m = scene.model
    assert m.nu == 2 and m.nmocap == 1 and m.npair == 4
    assert all(m.geom_contype[i] == 0 and m.geom_conaffinity[i] == 0 for i in range(m.ngeom))
    assert scene.n_substeps == 10 and scene.ctrl_dt == pytest.approx(0.05)


def _obs(scene, obj, fingers=(0.04, 0.04), vel=(0, 0, 0), tcp=(0.45, 0.25, 0.2)):
    return Obs(tcp_pos=jnp.array(tcp, jnp.float32), tcp_quat=jnp.array(scene.down_quat),
               fingers=jnp.array(fingers, jnp.float32), objects=jnp.array(obj, jnp.float32)[None],
               object_vels=jnp.array(vel, jnp.float32)[None], joints=jnp.zeros((0,)), finite=jnp.bool_(True))


def test_success_test_on_hand_made_states(scene):
    bx, by = scene.basket_pos[:2]
    resting_z = scene.basket_floor_top + scene.obj_half[2]
    assert bool(scene.success(_obs(scene, (bx, by, resting_z))))
    assert bool(scene.success(_obs(scene, (bx + 0.05, by - 0.03, resting_z))))
    # still gripped, moving, outside the basket, on the table beside it, lifted above it
    assert not bool(scene.success(_obs(scene, (bx, by, resting_z), fingers=(0.025, 0.025))))
    assert not bool(scene.success(_obs(scene, (bx, by, resting_z), vel=(0.2, 0, 0))))
    assert not bool(scene.success(_obs(scene, (bx, by - 0.2, scene.obj_half[2]))))
    assert not bool(scene.success(_obs(scene, (bx + 0.09, by, resting_z))))
    assert not bool(scene.success(_obs(scene, (bx, by, resting_z + 0.05))))


def test_in_hand_on_hand_made_states(scene):
    obj = (0.45, 0.0, 0.1)
    assert bool(scene.in_hand(_obs(scene, obj, fingers=(0.025, 0.025), tcp=obj)))
    assert not bool(scene.in_hand(_obs(scene, obj, fingers=(0.0, 0.0), tcp=obj)))   # closed on nothing
    assert not bool(scene.in_hand(_obs(scene, obj, fingers=(0.04, 0.04), tcp=obj)))  # open
    assert not bool(scene.in_hand(_obs(scene, obj, fingers=(0.025, 0.025), tcp=(0.45, 0.1, 0.1))))


def test_bad_model_file_gives_one_line_error(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><geom type='box' size='1'/></worldbody>")
    with pytest.raises(ValueError) as err:
        load_model(str(bad))
    assert str(bad) in str(err.value) and "\n" not in str(err.value)


def test_every_registered_scene_is_a_scene_built_once():
    assert set(SCENES) >= {"pick", "libero-pro", "calvin"}
    for name in SCENES:
        scene = get_scene(name)
        assert isinstance(scene, Scene) and scene.name == name and get_scene(name) is scene
        assert scene.model is None or scene.n_substeps * scene.model.opt.timestep == pytest.approx(scene.ctrl_dt)
        assert scene.horizon == max(int(v.params["time_limit"]) for v in scene.variants)
    with pytest.raises(ValueError, match=r"^scene: unknown scene 'nope'; choose one of .*pick"):
        get_scene("nope")


def test_a_scene_must_implement_the_protocol():
    class Half(Scene):  # no variants, reset, observe, success test or expert
        name, description, asset = "half", "", "x.xml"
    with pytest.raises(TypeError, match="abstract"):
        Half()

    class NoAsset(Scene):
        name, description = "no-asset", ""
        make_variants = reset = observe = stage_success = expert = lambda self, *a: None
    with pytest.raises(TypeError, match=r"missing class attribute\(s\) asset"):
        NoAsset()


def test_variant_selection_refuses_unknown_names(scene):
    assert [v.name for v in scene.select_variants(["nominal"])] == ["nominal"]
    assert scene.variant_params(["nominal", scene.variants[3].name])["offset"].shape == (2, 3)
    with pytest.raises(ValueError, match="unknown variant 'far' of scene 'pick'"):
        scene.select_variants(["far"])


def _machine(scene, phase, timer=0, tcp=(0.45, 0.0, 0.1), obj=(0.45, 0.0, 0.02), holding=False, placed=False):
    ph = Phase.start().replace(phase=jnp.int32(phase), timer=jnp.int32(timer))
    o = _obs(scene, obj, tcp=tcp)
    release = jnp.array([0.5, 0.2, RELEASE_Z])
    nxt, target, grip, failed = ppm.pick_place_step(ph, o, o.objects[0], release, obj=0, half_z=scene.obj_half[2],
                                                    holding=jnp.bool_(holding), placed=jnp.bool_(placed))
    return int(nxt), np.asarray(target), float(grip), bool(failed), ph.advance(nxt, failed)


def test_pick_place_machine_on_hand_made_states(scene):
    obj = np.array([0.45, 0.0, 0.02])
    # Above the box at the hover height: descend to it, fingers open.
    nxt, target, grip, failed, _ = _machine(scene, ppm.APPROACH, tcp=obj + [0, 0, ppm.HOVER])
    assert nxt == ppm.DESCEND and np.allclose(target, obj) and grip == 0.0 and not failed
    # Beside it and high: approach above it, not down to it.
    nxt, target, _, _, _ = _machine(scene, ppm.APPROACH, tcp=(0.3, 0.1, 0.3))
    assert nxt == ppm.APPROACH and np.allclose(target, obj + [0, 0, ppm.HOVER])
    # Grasping: keep closing until the timer runs out, then lift (the timer restarts).
    nxt, _, grip, _, ph = _machine(scene, ppm.GRASP, timer=ppm.GRASP_STEPS - 1, tcp=obj)
    assert nxt == ppm.GRASP and grip == 1.0 and int(ph.timer) == ppm.GRASP_STEPS - 1
    assert int(ph.follow(0).timer) == ppm.GRASP_STEPS  # the next call, one control step later
    assert int(Phase.start(steps_per_call=5).follow(0).timer) == 5 and int(ph.follow(1).timer) == 0
    nxt, target, grip, _, ph = _machine(scene, ppm.GRASP, timer=ppm.GRASP_STEPS, tcp=obj)
    assert nxt == ppm.LIFT and grip == 1.0 and target[2] == pytest.approx(ppm.CARRY_Z) and int(ph.timer) == 0
    # Carrying with an empty hand: a failure, back to the approach.
    nxt, _, grip, failed, ph = _machine(scene, ppm.TRANSPORT, timer=4, tcp=(0.5, 0.1, ppm.CARRY_Z))
    assert nxt == ppm.APPROACH and failed and grip == 0.0 and int(ph.failures) == 1
    nxt, target, _, failed, _ = _machine(scene, ppm.TRANSPORT, timer=4, tcp=(0.5, 0.1, ppm.CARRY_Z), holding=True)
    assert nxt == ppm.TRANSPORT and not failed and np.allclose(target, (0.5, 0.2, ppm.CARRY_Z))
    # The operator put the box in the hand and lifted it: carry on from the lift.
    lifted = (0.45, 0.0, 0.1)
    assert _machine(scene, ppm.APPROACH, tcp=lifted, obj=lifted, holding=True)[0] == ppm.LIFT
    # After the release: placed is done; neither placed nor held is a lost object.
    assert _machine(scene, ppm.RETREAT, timer=11, placed=True)[3] is False
    assert _machine(scene, ppm.RETREAT, timer=11)[0] == ppm.APPROACH


def _grasp_dwell(gripper, vz) -> int:
    """Control steps with the gripper closing and the tcp held still, before the first lift command."""
    closed_still = (np.asarray(gripper) > 0.5) & (np.abs(np.asarray(vz)) < 1e-6)
    first = int(np.argmax(closed_still))
    lift = first + int(np.argmax(np.asarray(vz)[first:] > 1e-4))
    return lift - first


def test_grasp_dwell_counts_control_steps_for_the_operator_and_the_chunking_policy(scene):
    """A dwell of GRASP_STEPS is that many control steps whoever runs the machine: the operator
    every step, the scripted policy only at its replans (every exec_steps steps)."""
    box = np.asarray(scene.nominal_obj)
    at_box = fake_obs(box, box, tcp_quat=scene.down_quat)  # the tcp at the grasp point, fingers open
    commands = _operator_commands(get_operator("goal-directed", scene), scene, at_box, 30)
    assert _grasp_dwell(commands[:, 6], commands[:, 2]) == ppm.GRASP_STEPS
    for exec_steps in (1, 3, 5):
        params = policy_params("scripted", exec_steps=exec_steps)
        _, actions = drive(get_policy("scripted", scene), params, scene.variants[0].params, [at_box] * 40,
                           [0] * 40)
        dwell = _grasp_dwell(actions[:, 6], actions[:, 2])  # rounded up to whole chunks
        assert ppm.GRASP_STEPS <= dwell < ppm.GRASP_STEPS + exec_steps, (exec_steps, dwell)


def _operator_commands(op, scene, obs, steps) -> np.ndarray:
    """The oracle operator's commands, step by step, on one fixed observation (policy proposing 0)."""
    params, variant = oracle_operator_params(), jax.tree.map(jnp.asarray, scene.variants[0].params)
    act = jax.jit(lambda state, key: op.act(params, state, obs, jnp.zeros(7), key, variant, 0))
    state, out = op.init(params, None, obs), []
    for t in range(steps):
        state, a_h = act(state, jax.random.PRNGKey(t))
        out.append(np.asarray(a_h))
    return np.stack(out)


@pytest.mark.slow
def test_oracle_solves_every_variant():
    """A noise-free, delay-free operator alone succeeds in >= 95% of episodes at every offset."""
    rows, _ = run(small_study(methods=("teleop",), episodes=4, operator_params=ORACLE_OVERRIDES))
    per_variant = rates(rows)
    assert len(per_variant) == 10
    assert all(rate >= 0.95 for rate in per_variant.values()), per_variant
    assert not any(r["diverged"] for r in rows)

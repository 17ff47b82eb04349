import math

import jax.numpy as jnp
import numpy as np
import pytest

from scenes import get_scene
from scenes.base import Obs, load_model
from scenes.pick_place import PAPER_OFFSETS
from tests.helpers import rates, run, small_study

PAPER_TABLE = [(0.00, 0.08), (0.10, 0.08), (0.00, 0.18), (0.18, 0.05), (0.13, 0.15), (0.05, 0.23),
               (0.06, 0.23), (0.20, 0.16), (0.08, 0.28)]


@pytest.fixture(scope="module")
def scene():
    return get_scene("pick")


def test_variants_follow_the_paper_table(scene):
    assert scene.variants[0].name == "nominal" and scene.variants[0].distance_m == 0.0
    offsets = [tuple(np.abs(v.params["offset"][:2]).round(3)) for v in scene.variants[1:]]
    assert offsets == [tuple(round(x, 3) for x in p) for p in PAPER_TABLE]
    for v, (dx, dy, _label) in zip(scene.variants[1:], PAPER_OFFSETS):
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


def test_oracle_solves_every_variant():
    """A noise-free, delay-free operator alone succeeds in >= 95% of episodes at every offset."""
    oracle = {"dir_noise": 0.0, "mag_noise": 0.0, "delay_steps": 0, "always_active": True}
    rows, _ = run(small_study(methods=("teleop",), episodes=4, operator_params=oracle))
    per_variant = rates(rows)
    assert len(per_variant) == 10
    assert all(rate >= 0.95 for rate in per_variant.values()), per_variant
    assert not any(r["diverged"] for r in rows)

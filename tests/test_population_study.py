"""Studies over operator populations: sampled per episode, shared by every method, reported per type."""

import collections

import numpy as np
import pytest

from saps_mjx.evaluate import build_cells, chunk_specs
from saps_mjx.study import MethodSpec, Study
from scenes import get_scene
from tests.helpers import run


def _study(**kw):
    base = dict(name="pop", scene="pick", operator="composable", population="mixed", episodes=8,
                variants=("nominal",), methods=(MethodSpec("teleop"), MethodSpec("takeover", interface="keyboard"),
                                                MethodSpec("cosine", interface="gamepad")))
    base.update(kw)
    return Study(**base)


def test_every_method_meets_the_same_sampled_operator_with_its_own_interface():
    study = _study(operator_params={"delay_steps": 5})
    cells, meta = build_cells(study.validated(), get_scene("pick"))
    specs = chunk_specs(cells, study.seed, study.episodes, 0, 24, 24, study.population)
    ops, types = specs.operator, np.asarray(specs.operator_type)
    per_method = lambda x: np.asarray(x).reshape(3, 8, *np.shape(x)[1:])
    # same person (type and sampled aim noise) in episode e of every method: common random numbers
    assert (per_method(types) == per_method(types)[0]).all()
    assert np.allclose(per_method(ops.dir_noise), per_method(ops.dir_noise)[0])
    assert len(set(types.tolist())) > 1  # a mixed population has several types in 8 episodes
    assert (np.asarray(ops.delay_steps) == 5).all()  # fixed by the study, never drawn
    interface = per_method(ops.interface)
    assert (interface[1] == 1).all() and (interface[2] == 2).all()  # keyboard, gamepad (paper pairing)
    assert [m["interface"] for m in meta] == ["", "keyboard", "gamepad"]


def test_population_rows_name_their_operator_type():
    rows, _ = run(_study(episodes=4, methods=(MethodSpec("teleop"),)))
    assert {r["operator_type"] for r in rows} <= {"expert", "typical", "novice"}
    by_type = collections.Counter(r["operator_type"] for r in rows)
    assert sum(by_type.values()) == 4


def test_population_needs_the_composable_operator():
    with pytest.raises(ValueError, match=r"^operator: a population"):
        _study(operator="goal-directed").validated()
    with pytest.raises(ValueError, match=r"^population: unknown population"):
        _study(population="aliens").validated()
    with pytest.raises(ValueError, match=r"^operator.interface: unknown choice"):
        _study(methods=(MethodSpec("cosine", interface="joystick"),)).validated()

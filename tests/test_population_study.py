"""Studies over operator populations: sampled per episode, shared by every method, reported per type."""

import numpy as np
import pytest

from saps_mjx.operators.populations import get_population, type_names
from saps_mjx.rollout.run import build_cells, chunk_specs
from saps_mjx.sim.study import MethodSpec, Study
from saps_mjx.scenes import get_scene
from tests.helpers import run


def _study(**kw):
    base = dict(name="pop", scene="pick", operator="composable", population="mixed", episodes=8,
                variants=("nominal",), methods=(MethodSpec("teleop"), MethodSpec("takeover", interface="keyboard"),
                                                MethodSpec("cosine", interface="gamepad")))
    base.update(kw)
    return Study(**base)


def _sampled(study):
    """The episode specs of the whole grid (cells x episodes, method-major) and the cell metadata."""
    study = study.validated()
    cells, meta = build_cells(study, get_scene(study.scene))
    total = len(meta) * study.episodes
    return chunk_specs(cells, study.seed, study.episodes, 0, total, total, study.population), meta


def test_every_method_meets_the_same_sampled_operator_with_its_own_interface():
    specs, meta = _sampled(_study(operator_params={"delay_steps": 5}))
    ops, types = specs.operator, np.asarray(specs.operator_type)
    per_method = lambda x: np.asarray(x).reshape(3, 8, *np.shape(x)[1:])
    # same person (type and sampled aim noise) in episode e of every method: common random numbers
    assert (per_method(types) == per_method(types)[0]).all()
    assert np.array_equal(per_method(ops.dir_noise), np.broadcast_to(per_method(ops.dir_noise)[0], (3, 8)))
    assert len(set(types.tolist())) > 1  # a mixed population has several types in 8 episodes
    assert len(np.unique(per_method(ops.dir_noise)[0])) == 8  # a fresh person per episode
    assert (np.asarray(ops.delay_steps) == 5).all()  # fixed by the study, never drawn
    interface = per_method(ops.interface)
    assert (interface[0] == 0).all() and (interface[1] == 1).all() and (interface[2] == 2).all()  # paper pairing
    assert [m["interface"] for m in meta] == ["", "keyboard", "gamepad"]


def test_sampled_types_follow_the_population_weights():
    n = 2000
    specs, _ = _sampled(_study(episodes=n, methods=(MethodSpec("teleop"),)))
    weights = np.array([t.weight for t in get_population("mixed").types])
    weights = weights / weights.sum()
    freq = np.bincount(np.asarray(specs.operator_type), minlength=len(weights)) / n
    assert np.all(np.abs(freq - weights) < 4 * np.sqrt(weights * (1 - weights) / n))  # 4 binomial sigmas


@pytest.mark.slow
def test_population_rows_name_the_type_sampled_for_their_episode():
    study = _study(episodes=4, methods=(MethodSpec("teleop"), MethodSpec("policy")))
    rows, _ = run(study)
    specs, _ = _sampled(study)
    sampled = [type_names("mixed")[t] for t in np.asarray(specs.operator_type)[:4]]  # the first method's episodes
    assert len(rows) == 8
    for r in rows:  # both methods' rows of episode e name the person sampled for e
        assert r["operator_type"] == sampled[r["episode"]]


def test_population_needs_the_composable_operator():
    with pytest.raises(ValueError, match=r"^operator: a population"):
        _study(operator="goal-directed").validated()
    with pytest.raises(ValueError, match=r"^population: unknown population"):
        _study(population="aliens").validated()
    with pytest.raises(ValueError, match=r"^operator.interface: unknown choice"):
        _study(methods=(MethodSpec("cosine", interface="joystick"),)).validated()


@pytest.mark.parametrize("population", ["human-novice", "paper-pilots"])
def test_compiled_draws_are_the_bits_of_draws_made_op_by_op(population):
    # one program would fuse a spread's multiply with its place's add into a single rounding
    import jax

    from saps_mjx.operators.populations import sample

    specs, _ = _sampled(_study(population=population, episodes=200, methods=(MethodSpec("teleop"),)))
    op_by_op = jax.vmap(lambda k: sample(population, jax.random.fold_in(k, 3)))(specs.key)[0]
    for field in ("evidence_rate", "depth_bias_m", "throughput", "dir_noise", "delay_steps"):
        compiled, reference = np.asarray(getattr(specs.operator, field)), np.asarray(getattr(op_by_op, field))
        assert compiled.dtype == reference.dtype and compiled.tobytes() == reference.tobytes(), field

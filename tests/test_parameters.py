"""One way to declare a parameter (saps_mjx/core/parameters.py): every method, policy, operator and study
parameter is declared through it, and a bad value of each kind is refused in one line that names the
field and what is allowed."""

import dataclasses
import math
import pathlib
import re

import jax.numpy as jnp
import numpy as np
import pytest

from saps_mjx.sim.arbitration import METHODS, PARAMS, make_method
from saps_mjx.core.errors import UserError
from saps_mjx.operators.composable import CHOICES, ComposableParams, composable_params, validate
from saps_mjx.operators.handover import HandoverParams, handover_params
from saps_mjx.core.parameters import Allowed, Param, check_fields, check_values, declared, param, undeclared
from saps_mjx.policies import POLICIES, policy_params
from saps_mjx.sim.study import MethodSpec, Study

ROOT = pathlib.Path(__file__).resolve().parents[1]
DECLARED_CLASSES = {"operator": (ComposableParams, HandoverParams), "study": (Study, MethodSpec)}


def policy_classes():
    return {name: entry.Params for name, entry in POLICIES.items()}


def every_declaration():
    """``(where, Param)`` for every declared parameter of every method, policy, operator and study."""
    out = [(name, PARAMS.get(name)) for name in PARAMS.names()]
    out += [(f"policy.{name}", p) for cls in policy_classes().values() for name, p in declared(cls).items()]
    for where, classes in DECLARED_CLASSES.items():
        out += [(f"{where}.{name}", p) for cls in classes for name, p in declared(cls).items()]
    return out


def bad_value(a: Allowed):
    """A value ``a`` refuses, of the kind it declares."""
    if a.types:
        return object()
    if a.vector:
        return [0.0] * a.vector
    if a.integer and math.isinf(a.high):
        return a.low - 1
    if a.integer:
        return int(a.high) + 1
    return a.low if a.low_open else a.low - 0.5


# ---------------------------------------------------------------- every parameter is declared so


def test_every_method_policy_operator_and_study_parameter_is_declared_through_the_one_idiom():
    assert PARAMS.names() and all(isinstance(PARAMS.get(n), Param) and PARAMS.get(n).name == n for n in PARAMS.names())
    assert {p for m in METHODS.names() for p in METHODS.get(m).params} <= set(PARAMS.names())
    classes = [*policy_classes().values(), *(c for cs in DECLARED_CLASSES.values() for c in cs)]
    assert {"scripted", "goal-choice", "learned"} <= set(policy_classes())
    for cls in classes:
        assert undeclared(cls) == [], cls.__name__
        assert declared(cls), cls.__name__
    for where, p in every_declaration():
        assert isinstance(p.allowed, Allowed), where
        if p.default is not None or type(None) in p.allowed.types:  # a required study field has no default
            assert p.allowed.admits(p.default, whole=p.static), (where, p.default)
    # the operator's choice fields are codes of their named choices
    assert all(declared(ComposableParams)[f].allowed.names == names for f, names in CHOICES.items())


def test_one_class_is_named_allowed():
    found = [str(path.relative_to(ROOT)) for folder in ("saps_mjx", "operators", "scenes", "experiments")
             for path in (ROOT / folder).rglob("*.py") if re.search(r"^class Allowed\b", path.read_text(), re.M)]
    assert found == ["saps_mjx/core/parameters.py"]


# ---------------------------------------------------------------- the error texts


@pytest.mark.parametrize("where, p", every_declaration(), ids=[w for w, _ in every_declaration()])
def test_a_bad_value_of_each_parameter_names_the_field_and_what_is_allowed(where, p):
    value = bad_value(p.allowed)
    with pytest.raises(UserError) as err:
        p.check(value, where)
    message = str(err.value)
    assert message.startswith(f"{where}: must be {p.describe()}, got "), message
    assert "\n" not in message


@pytest.mark.parametrize("allowed, words", [
    (Allowed(0), "a finite number >= 0"),
    (Allowed(0, low_open=True), "a finite number > 0"),
    (Allowed(0, 1), "a finite number in [0, 1]"),
    (Allowed(0, 1, high_open=True), "a finite number in [0, 1)"),
    (Allowed(0, 1, low_open=True), "a finite number in (0, 1]"),
    (Allowed(1, integer=True), "an integer >= 1"),
    (Allowed(0, 15, integer=True), "an integer in [0, 15]"),
    (Allowed.code(("a", "b")), "an integer in [0, 1] (0=a, 1=b)"),
    (Allowed(0, low_open=True, infinite=True, note="inf: never"), "a number > 0 (inf: never)"),
    (Allowed(vector=3), "a non-zero 3-vector"),
    (Allowed.of(str, "a scene name"), "a scene name"),
])
def test_each_kind_says_what_is_allowed(allowed, words):
    assert allowed.describe() == words


def test_the_entry_points_refuse_with_the_declared_words():
    cases = [
        (lambda: make_method("cosine", k=-1.0), r"^k: must be a finite number >= 0, got -1\.0$"),
        (lambda: MethodSpec("blending", alpha=1.5), r"^alpha: must be a finite number in \[0, 1\], got 1\.5$"),
        (lambda: policy_params("scripted", speed=0.0), r"^policy\.speed: must be a finite number > 0, got 0\.0$"),
        # a static count fixes a shape: 5.0 is no integer there, while an operator's count may be written so
        (lambda: policy_params("scripted", exec_steps=5.0), r"^policy\.exec_steps: must be an integer in \[1, 100\]"),
        (lambda: policy_params("scripted", nope=1), r"^policy\.nope: unknown parameter; allowed: belief_noise_m, "),
        (lambda: composable_params(noise=9), r"^operator\.noise: must be an integer in \[0, 5\] \(0=none, 1=direction"),
        (lambda: composable_params(view_axis=(0.0, 0.0, 0.0)), r"^operator\.view_axis: must be a non-zero 3-vector, "
                                                               r"got \[0\.0, 0\.0, 0\.0\]$"),
        (lambda: composable_params(always_active=1), r"^operator\.always_active: must be true or false, got 1$"),
        (lambda: handover_params(release_after_s=math.nan),
         r"^operator\.release_after_s: must be a number > 0 \(inf: never by time\), got nan$"),
        (lambda: Study(name="x", scene=5, methods=(MethodSpec("policy"),)).validated(),
         r"^scene: must be a scene name, got 5$"),
        (lambda: Study(name="x", scene="pick", methods=(MethodSpec("policy"),), episodes=True).validated(),
         r"^episodes: must be a positive integer below 2\^31, got True$"),
        (lambda: Study(name="x", scene="pick", methods=(MethodSpec("policy", label=3),)).validated(),
         r"^methods\.label: must be a string, got 3$"),
    ]
    for call, pattern in cases:
        with pytest.raises(UserError, match=pattern):
            call()
    assert composable_params(delay_steps=4.0).delay_steps == 4.0
    assert handover_params(release_after_s=math.inf).release_after_s == math.inf


def test_a_batch_is_checked_element_by_element_and_the_bad_element_is_named():
    batch = ComposableParams(lag_prob=jnp.array([0.0, 0.5, 1.25]), delay_steps=np.array([0, 3, 4]))
    with pytest.raises(UserError, match=r"^operator\.lag_prob: must be a finite number in \[0, 1\], got 1\.25$"):
        validate(batch)
    with pytest.raises(UserError, match=r"^operator\.delay_steps: must be an integer in \[0, 15\], got 2\.5$"):
        check_fields(ComposableParams(delay_steps=jnp.array([1.0, 2.5])), "operator")
    with pytest.raises(UserError, match=r"^operator\.view_axis: must be a non-zero 3-vector"):
        check_fields(ComposableParams(view_axis=jnp.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])), "operator")
    ok = ComposableParams(lag_prob=jnp.array([0.0, 1.0]), always_active=jnp.array([True, False]))
    assert check_fields(ok, "operator") is ok


def test_a_declared_dataclass_reads_its_declarations_back():
    @dataclasses.dataclass(frozen=True)
    class Knobs:
        size: int = param(3, Allowed(1, 8, integer=True), static=True, what="how many", source="a choice")
        names: tuple = param(factory=tuple, allowed=Allowed.of(tuple, "a tuple of names"))

    knobs = declared(Knobs)
    assert (knobs["size"].name, knobs["size"].default, knobs["size"].source) == ("size", 3, "a choice")
    assert knobs["names"].default == ()
    assert check_values(Knobs, {"size": 8}, "knobs") == {"size": 8}
    with pytest.raises(UserError, match=r"^knobs\.size: must be an integer in \[1, 8\], got 9$"):
        check_values(Knobs, {"size": 9}, "knobs")
    with pytest.raises(TypeError, match="allowed"):
        param(1)

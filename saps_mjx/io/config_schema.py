"""The structure of the TOML config files, as pydantic models: a sweep (with its optional ``[screen]``
table), a calibration and a sensitivity config.

A model says what its file may hold -- the fields, their types, which are required, the ranges that
hold whatever the registries contain -- and describes each field; the same models give the JSON
Schema an editor checks the TOML with as it is typed (``saps-mjx schema KIND``). A file is parsed
through its model first (:func:`validated`); what needs the running code (method names and their
parameters, scenes and their variants, policy and operator parameters, a study's methods) and rules
between fields are checked afterwards, where the config is used.

Errors keep the project's one-line form, ``FIELD: what is wrong; what is allowed``, with FIELD the
dotted path (``screen.confidence``, ``targets.1.method``): :func:`one_line` writes it from pydantic's
first error, saying what is allowed from the field's type and bounds.
"""

import json
import types
import typing
from typing import Annotated, Any, Literal, Union

import annotated_types
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    TypeAdapter,
    ValidationError,
    WithJsonSchema,
)
from pydantic.fields import FieldInfo
from pydantic.json_schema import GenerateJsonSchema
from pydantic_core import PydanticCustomError

from saps_mjx.io.files import PLAIN_NAME, PLAIN_NAME_RULE
from saps_mjx.io.results import METRIC_COLUMNS
from saps_mjx.core.trace_statistics import DISTRIBUTIONS
from saps_mjx.core.errors import UserError

RULE = "config_rule"  # the error type of the rules these models state in the project's own words


class RuleText:
    """What an error says a field may be, where its type and bounds would say it badly."""

    def __init__(self, text: str):
        self.text = text


# ---------------------------------------------------------------- values

# Strict: TOML's true is no integer and 2.0 no count; a number may be written 1 or 1.0, never nan or inf.
Integer = Annotated[int, Strict()]
Number = Annotated[float, Strict(), AllowInfNan(False)]
Text = Annotated[str, Strict()]
Flag = Annotated[bool, Strict()]
PositiveInt = Annotated[Integer, Field(gt=0, lt=2**31)]
Seed = Annotated[Integer, Field(ge=0, lt=2**31)]
PositiveNumber = Annotated[Number, Field(gt=0)]
Fraction = Annotated[Number, Field(ge=0, le=1)]
Confidence = Annotated[Number, Field(ge=0.5, lt=1)]
Names = Annotated[list[Text], Field(min_length=1)]
# A name that becomes a folder (results/sweeps/NAME): never a path, never a line of a job script.
PlainName = Annotated[Text, Field(pattern=f"^{PLAIN_NAME.pattern}$"), RuleText(PLAIN_NAME_RULE)]
Statistic = Literal[tuple(METRIC_COLUMNS)]
Distribution = Literal[tuple(DISTRIBUTIONS)]


class Table(BaseModel):
    """A TOML table: a field it does not declare is an error; each field's docstring describes it."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, frozen=True)

    def given(self) -> dict:
        """The fields the file gives, as the table it wrote (for code that reads tables)."""
        return self.model_dump(exclude_unset=True)


# ---------------------------------------------------------------- sweep grids


class LinearRange(Table):
    """``{range = [lo, hi, n]}``: n evenly spaced values from lo to hi."""

    range: Annotated[tuple[Number, Number, PositiveInt], RuleText("[lo, hi, n]: two numbers and an integer n >= 1")]
    """[lo, hi, n]: the first and last value and how many."""


class LogRange(Table):
    """``{log = [lo, hi, n]}``: n log-spaced values from lo to hi."""

    log: Annotated[tuple[PositiveNumber, PositiveNumber, PositiveInt],
                   RuleText("[lo, hi, n]: two numbers > 0 and an integer n >= 1")]
    """[lo, hi, n]: the first and last value (both > 0) and how many."""


def each_once(values: list) -> list:
    if len(set(map(repr, values))) != len(values):  # one value twice would be one arm run twice
        raise PydanticCustomError(RULE, "each value at most once, got {values}", {"values": repr(values)})
    return values


def grid_form(value) -> str | None:
    """Which form a grid axis takes: a range or log table, a list or one value (None: another table)."""
    if isinstance(value, dict):
        keys = list(value)
        return keys[0] if keys in (["range"], ["log"]) else None
    return "list" if isinstance(value, list) else "value"


GRID_TABLES = "a table must be {range = [lo, hi, n]} or {log = [lo, hi, n]}"
GridAxis = Annotated[
    Union[Annotated[LinearRange, Tag("range")], Annotated[LogRange, Tag("log")],
          Annotated[list[Any], Field(min_length=1, json_schema_extra={"uniqueItems": True}), AfterValidator(each_once),
                    Tag("list")],
          # one value of any kind: the method or operator that takes it checks it
          Annotated[Any, WithJsonSchema({"type": ["number", "string", "boolean"]}), Tag("value")]],
    Discriminator(grid_form, custom_error_type=RULE, custom_error_message=GRID_TABLES),
    RuleText("a value, a list of values, {range = [lo, hi, n]} or {log = [lo, hi, n]}")]
GRID_AXIS = TypeAdapter(GridAxis)


# ---------------------------------------------------------------- sweep


class ScreenTable(Table):
    """``saps-mjx screen``'s schedule for this sweep's arms (a sweep ignores it)."""

    rounds: Annotated[list[PositiveInt], Field(min_length=1)] | None = None
    """Cumulative episodes per cell after each round, increasing and ending at the sweep's episodes
    (default: 2, 4, 8, ... up to them)."""
    confidence: Confidence = 0.95
    """The chance that no arm is dropped wrongly over the whole screen, in [0.5, 1)."""


class MethodTable(Table):
    """One arm of the grid: a registered method (``saps-mjx list``), and a grid axis for each parameter
    it declares (``k = { log = [0.5, 20, 6] }``, ``eps = [0.001, 0.01]`` or one value)."""

    model_config = ConfigDict(extra="allow")  # the method's own parameters, which its registry names
    __pydantic_extra__: dict[str, GridAxis]

    name: Text
    """A registered method (cosine, takeover, blending, policy, teleop...)."""
    label: Text | None = None
    """How results name its arms (default: the method's name), with the swept values appended."""
    interface: Text = ""
    """An input device for this method's operator (keyboard, gamepad...; needs the composable operator)."""


class SweepFile(Table):
    """A sweep config (``saps-mjx sweep`` and ``saps-mjx screen``): a grid of methods and operator
    parameters on one scene, expanded into one study."""

    model_config = ConfigDict(title="saps-mjx sweep config")

    name: PlainName
    """The sweep's name (its results go to results/sweeps/NAME): letters, digits, -, _ and ., not starting with a dot."""
    description: Text = ""
    """What the sweep asks, for its report."""
    scene: Text
    """A registered scene (pick, libero-pro, calvin...)."""
    variants: Names | None = None
    """The scene's variants to run (default: all of them)."""
    episodes: PositiveInt = 20
    """Episodes per arm and variant."""
    seed: Seed = 0
    """The seed every episode's random numbers derive from."""
    budget: Fraction | None = None
    """The intervention-rate budget of the recommendation, a fraction of steps (default 0.3)."""
    policy: Text = "scripted"
    """A registered policy (scripted, learned...)."""
    policy_params: dict[str, Any] = {}
    """The policy's parameters that differ from its defaults."""
    operator: Text = "goal-directed"
    """A registered operator (goal-directed, composable, human...)."""
    operator_params: dict[str, Any] = {}
    """The operator's parameters that differ from its defaults."""
    population: Text | None = None
    """An operator population to draw each episode's operator from (needs an operator that takes one)."""
    operator_grid: dict[str, GridAxis] = {}
    """A grid axis per operator parameter (``delay_steps = [2, 4, 6]``), crossed with every method's grid."""
    methods: Annotated[list[MethodTable], Field(min_length=1)]
    """The arms: one [[methods]] table per method, each with its parameter grid."""
    screen: ScreenTable | None = None
    """The schedule of ``saps-mjx screen`` for this grid."""


# ---------------------------------------------------------------- calibration and sensitivity


class TargetTable(Table):
    """One number to fit: the paper's (``paper``), a probe's (``probe``) or a measurement of your own
    (``statistic`` and ``value``, with ``se`` or, for a rate, ``n``)."""

    method: Text
    """The study's label of the method the number is for (a probe's arm for a probe target)."""
    paper: Annotated[Text, Field(pattern=r"^[^.]+\.[^.]+$"),
                     RuleText("STUDY.BLOCK of saps_mjx/data/saps_paper_results.toml")] | None = None
    """The paper's reported numbers, STUDY.BLOCK of saps_mjx/data/saps_paper_results.toml."""
    probe: Text | None = None
    """A probe file (saps-mjx probe) whose arm ``method`` is the target."""
    pilot: Text | None = None
    """A pilot trace folder (saps-mjx pilot) whose measured episodes of ``method`` give ``statistic``."""
    statistic: Statistic | None = None
    """What the measured value is the mean of."""
    distribution: Distribution | None = None
    """With pilot: the person's distribution to fit (saps_mjx.core.trace_statistics), a teleoperation input."""
    value: Number | None = None
    """The measured value: rates as fractions in [0, 1], times in seconds."""
    n: PositiveInt | None = None
    """Episodes behind the value (gives a rate's standard error)."""
    se: PositiveNumber | None = None
    """The value's standard error."""
    variants: Names | None = None
    """The variants the value is over."""
    min_distance_m: Annotated[Number, Field(ge=0)] | None = None
    """Instead of variants: every variant at least this far (m)."""
    source: Text = ""
    """Where the number comes from, for the fit report."""
    row: Any = None
    """A note of the table row the number is copied from (not read)."""


class ParameterTable(Table):
    """One free parameter with its range: ``variant.confusion`` or ``variant.policy_pull`` (with
    ``variants``), ``policy.FIELD``, or ``operator_scale`` (with ``fields``)."""

    name: Text
    """variant.confusion, variant.policy_pull, policy.FIELD or operator_scale."""
    low: Number
    """The lowest value tried."""
    high: Number
    """The highest value tried (above low)."""
    variants: Names | None = None
    """For variant.FIELD: the variants that each get a value of their own."""
    fields: Names | None = None
    """For operator_scale: the operator fields the one factor multiplies."""


class FactorTable(ParameterTable):
    """One factor with its range: a method parameter (k, eps, alpha...), or a nuisance assumption
    (``policy.FIELD``, ``operator.FIELD``, ``operator_scale`` with ``fields``, ``variant.FIELD``)."""

    name: Text
    """A method parameter, policy.FIELD, operator.FIELD, operator_scale or variant.FIELD."""


class CalibrationFile(Table):
    """A calibration config (``saps-mjx calibrate``): a registered study, the targets to fit and the
    free parameters with their ranges."""

    model_config = ConfigDict(title="saps-mjx calibration config")

    study: Text
    """A registered study (see ``saps-mjx list``)."""
    description: Text = ""
    """What is fitted to what, for the report."""
    episodes: PositiveInt = 8
    """Episodes per variant, method and candidate."""
    seed: Seed = 1000
    """The calibration's seed (best another than the prediction's)."""
    generations: Annotated[Integer, Field(ge=1, lt=1000)] = 6
    """CMA-ES generations."""
    population_size: Annotated[Integer, Field(ge=2, lt=1000)] = 6
    """CMA-ES candidates per block and generation."""
    sigma: Annotated[Number, Field(gt=0, le=1)] = 0.3
    """CMA-ES's first step, as a fraction of each parameter's range."""
    batch_size: PositiveInt | None = None
    """Episodes per device per call (default: the backend's choice)."""
    backend: Text = "auto"
    """auto or a registered backend."""
    allow_outcome_targets: Flag = False
    """Let shared-autonomy results be targets (they are then no longer predictions)."""
    targets: Annotated[list[TargetTable], Field(min_length=1)]
    """The numbers to fit: one [[targets]] table each."""
    parameters: Annotated[list[ParameterTable], Field(min_length=1)]
    """The free parameters: one [[parameters]] table each."""


class SensitivityFile(Table):
    """A sensitivity config (``saps-mjx sensitivity``): a registered study, the outputs, the design and
    the factors with their ranges."""

    model_config = ConfigDict(title="saps-mjx sensitivity config")

    study: Text
    """A registered study (see ``saps-mjx list``)."""
    description: Text = ""
    """What is screened, for the report."""
    methods: Names | None = None
    """The study's methods to keep, by label (default: all)."""
    variants: Names | None = None
    """The scene's variants to run (default: the study's)."""
    episodes: PositiveInt = 6
    """Episodes per variant, method and point."""
    seed: Seed = 0
    """The seed of the episodes and of the design."""
    budget: Fraction | None = None
    """The intervention-rate budget of the recommendation, a fraction of steps (default 0.3)."""
    outputs: Annotated[list[Statistic], Field(min_length=1)] = list(METRIC_COLUMNS)
    """The outputs whose sensitivity is measured."""
    design: Literal["morris", "sobol"] = "morris"
    """Morris elementary effects, or Sobol indices from Saltelli's scheme."""
    samples: Annotated[Integer, Field(ge=1, lt=10_000)] = 4
    """Morris trajectories (at least 2) or Sobol base samples (a power of 2)."""
    levels: Annotated[Integer, Field(ge=2, lt=100, multiple_of=2)] = 4
    """Morris grid levels, an even number."""
    stability_samples: Annotated[Integer, Field(ge=0, le=10_000)] = 8
    """Nuisance points at which the recommendation's stability is measured (0: none)."""
    resamples: Annotated[Integer, Field(ge=1, lt=100_000)] = 1000
    """Bootstrap resamples of the indices' intervals."""
    confidence: Confidence = 0.95
    """The level of the intervals and of the recommendation, in [0.5, 1)."""
    batch_size: PositiveInt | None = None
    """Episodes per device per call (default: the backend's choice)."""
    backend: Text = "auto"
    """auto or a registered backend."""
    factors: Annotated[list[FactorTable], Field(min_length=1)]
    """The inputs varied: one [[factors]] table each."""


SCHEMAS = {"sweep": SweepFile, "calibration": CalibrationFile, "sensitivity": SensitivityFile}


# ---------------------------------------------------------------- parsing, with one-line errors


def validated(schema: type[Table], data, where: str = ""):
    """``data`` parsed through ``schema`` (a table at ``where``), or a one-line ValueError naming the field."""
    try:
        return schema.model_validate(data)
    except ValidationError as exc:
        raise UserError(one_line(exc.errors()[0], schema, where)) from None


def grid_axis(where: str, spec):
    """A grid axis's TOML value, parsed: a :class:`LinearRange`, a :class:`LogRange`, a list or one value."""
    try:
        return GRID_AXIS.validate_python(spec)
    except ValidationError as exc:
        raise UserError(one_line(exc.errors()[0], GridAxis, where)) from None


def one_line(error: dict, schema, where: str = "") -> str:
    """``FIELD: what is wrong; what is allowed`` for one of pydantic's errors about ``schema``."""
    path, nodes = field_path(schema, error["loc"])
    kind = error["type"]
    if kind == "missing" and isinstance(error["loc"][-1], int):  # [lo, hi, n] too short: the list is wrong
        path, nodes, kind = path[:-1], nodes[:-1], "short"
    name = ".".join([where] * bool(where) + path) or "config"
    if kind == RULE:
        return f"{name}: {error['msg']}"
    if kind == "missing":
        return f"{name}: required field is missing"
    if kind == "extra_forbidden":
        return f"{name}: unknown field; allowed: {', '.join(sorted(nodes[-2][0].model_fields))}"
    return f"{name}: must be {describe(*nodes[-1], path[-1] if path else '')}, got {short(ascii(error['input']))}"


def short(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[:limit - 3] + "..."


def key_text(part) -> str:
    """One part of a field's path as shown in an error: a plain word as it is, anything a file or page
    made up (a newline, a long or odd key) quoted, escaped and cut short, so the error stays one line."""
    if isinstance(part, int) or (isinstance(part, str) and part.isascii() and part.isidentifier() and len(part) <= 40):
        return str(part)
    quoted = json.dumps(str(part))
    return quoted if len(quoted) <= 44 else quoted[:40] + '..."'


def field_path(schema, loc) -> tuple[list[str], list[tuple]]:
    """The dotted parts of pydantic's ``loc`` (less the tags of unions) and the (type, constraints)
    reached at each step, the schema first."""
    nodes, path = [unwrap(schema)], []
    for part in loc:
        node, is_tag = step(*nodes[-1], part)
        nodes.append(node)
        if not is_tag:
            path.append(key_text(part))
    return path, nodes


def unwrap(tp, constraints: tuple = ()) -> tuple:
    """``tp`` without Annotated and Optional, with the constraints they carried."""
    while True:
        args = typing.get_args(tp)
        if typing.get_origin(tp) is Annotated:
            tp = args[0]
            constraints += tuple(m for extra in args[1:]
                                 for m in (extra.metadata if isinstance(extra, FieldInfo) else [extra]))
        elif is_union(tp) and type(None) in args and len(args) == 2:
            tp = next(a for a in args if a is not type(None))
        else:
            return tp, constraints


def is_union(tp) -> bool:
    return typing.get_origin(tp) in (Union, types.UnionType)


def step(tp, constraints: tuple, part) -> tuple[tuple, bool]:
    """Where ``part`` of an error's location leads from ``tp``, and whether it is a union's tag."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        if part in tp.model_fields:
            field = tp.model_fields[part]
            return unwrap(field.annotation, tuple(field.metadata)), False
        extra = typing.get_type_hints(tp, include_extras=True).get("__pydantic_extra__", dict[str, Any])
        return unwrap(typing.get_args(extra)[1]), False
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        return unwrap(args[0]), False
    if origin is tuple:
        return unwrap(args[part]), False
    if origin is dict:
        return unwrap(args[1]), False
    if is_union(tp):  # a tagged union (the models have no other): the part names the member
        member = next(a for a in args if Tag(part) in typing.get_args(a)[1:])
        return unwrap(member), True
    return (Any, ()), False


def describe(tp, constraints: tuple, name: str = "") -> str:
    """What a value of ``tp`` with ``constraints`` may be, in the project's words (``a positive integer``)."""
    allowed = next((c.text for c in constraints if isinstance(c, RuleText)), None)
    if allowed:
        return allowed
    origin = typing.get_origin(tp)
    if origin is Literal:
        return f"one of {', '.join(map(str, typing.get_args(tp)))}"
    if tp is bool:
        return "true or false"
    if tp in (int, float):
        return number_phrase(tp is int, constraints)
    if tp is str:
        return "a string"
    if origin is dict or (isinstance(tp, type) and issubclass(tp, BaseModel)):
        return "a table"
    if origin is list:
        return list_phrase(unwrap(typing.get_args(tp)[0]), constraints, name)
    return "a valid value"


def list_phrase(item: tuple, constraints: tuple, name: str) -> str:
    size = "a non-empty list" if any(isinstance(c, annotated_types.MinLen) for c in constraints) else "a list"
    tp = item[0]
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return f"{size} of [[{name}]] tables"
    if typing.get_origin(tp) is Literal:
        return f"{size} of {', '.join(map(str, typing.get_args(tp)))}"
    if tp is str:
        return f"{size} of strings"
    return f"{size}, each {describe(*item)}" if tp is not Any else f"{size} of values"


def bound(x) -> str:
    return "2^31" if x == 2**31 else f"{x:g}"


def number_phrase(integer: bool, constraints: tuple) -> str:
    """``a positive integer``, ``an integer in [0, 2^31)``, ``a number in (0, 1]``..."""
    low = high = None
    low_open = high_open = even = False
    for c in constraints:
        if isinstance(c, (annotated_types.Gt, annotated_types.Ge)):
            low, low_open = (c.gt, True) if isinstance(c, annotated_types.Gt) else (c.ge, False)
        elif isinstance(c, (annotated_types.Lt, annotated_types.Le)):
            high, high_open = (c.lt, True) if isinstance(c, annotated_types.Lt) else (c.le, False)
        elif isinstance(c, annotated_types.MultipleOf):
            even = c.multiple_of == 2
    if integer and low_open:  # an integer above 0 is one of 1 or more
        low, low_open = low + 1, False
    kind = ("even integer" if even else "integer") if integer else "number"
    article = "an" if kind[0] in "aeiou" else "a"
    if integer and low == 1 and (high is None or high == 2**31) and not even:  # 2^31: what a count may be
        return "a positive integer"
    unbounded = high is None
    if low == 0 and unbounded:
        return "a positive number" if low_open else f"a non-negative {kind}"
    if low is None and unbounded:
        return f"{article} {kind}"
    if unbounded:
        return f"{article} {kind} {'>' if low_open else '>='} {bound(low)}"
    if low is None:
        return f"{article} {kind} {'<' if high_open else '<='} {bound(high)}"
    return f"{article} {kind} in {'(' if low_open else '['}{bound(low)}, {bound(high)}{')' if high_open else ']'}"


# ---------------------------------------------------------------- JSON Schema, for editors


class TomlJsonSchema(GenerateJsonSchema):
    """The JSON Schema of a TOML file: TOML has no null, so a field that may be left out is just optional."""

    def nullable_schema(self, schema):
        return self.generate_inner(schema["schema"])

    def default_schema(self, schema):
        json_schema = super().default_schema(schema)
        if json_schema.get("default", ...) is None:  # "left out", which the description says
            del json_schema["default"]
        return json_schema


def json_schema(kind: str) -> dict:
    """The JSON Schema of a ``kind`` config file (sweep, calibration or sensitivity)."""
    return SCHEMAS[kind].model_json_schema(schema_generator=TomlJsonSchema)

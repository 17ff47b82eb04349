"""A parameter declared once: its default, what it may be, what it means and where its number comes from.

Methods, policies, operators and studies all declare their parameters this way:

- :class:`Allowed`: what a value may be (a number in a range, an integer, the code of a named choice,
  a non-zero vector, or a value of given Python types), with :meth:`~Allowed.describe` (the words of
  every error), :meth:`~Allowed.admits` and :meth:`~Allowed.check` (a one-line :class:`UserError`
  naming the field and what is allowed).
- :class:`Param`: the declaration (name, default, allowed, ``what`` it is, ``kind`` and ``source`` of its
  number); :func:`param` puts one on a dataclass or ``flax.struct`` field, :func:`declared` reads a
  class's back.
- :func:`check_values` checks overrides given by name against a class's declarations; :func:`check_fields`
  checks every declared field of an instance, batched numpy or JAX arrays included (a sampled
  population of operators is one instance with a leading axis).

The provenance section of every report (:mod:`saps_mjx.core.paper_data`) and the CLI's options read the
same declarations.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any

import numpy as np
from flax import struct

from saps_mjx.core.errors import UserError

# A vector shorter than this has no direction (the camera's viewing axis): a float32 rounding scale.
MIN_NORM = 1e-6
METADATA_KEY = "param"


@dataclasses.dataclass(frozen=True)
class Allowed:
    """What a parameter's value may be.

    A number by default: finite (``infinite``: +inf too) in ``[low, high]``, either end excluded by
    ``low_open`` / ``high_open``, an integer if ``integer`` (``names``: the integer codes of named
    choices, 0 .. len - 1). ``vector``: instead a non-zero vector of that many finite numbers. ``types``:
    instead any value of those Python types (a flag, a name, a table), said by ``text``. ``text`` also
    replaces the words of a number's range where a rule says it better; ``note`` is added to them.
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    infinite: bool = False
    names: tuple[str, ...] = ()
    vector: int = 0
    types: tuple[type, ...] = ()
    text: str = ""
    note: str = ""

    @classmethod
    def code(cls, names) -> "Allowed":
        """The integer code of one of ``names`` (its index)."""
        return cls(0, len(names) - 1, integer=True, names=tuple(names))

    @classmethod
    def of(cls, types, text: str) -> "Allowed":
        """A value of ``types`` (a type or a tuple of them), said as ``text`` (``a list of variant names``)."""
        return cls(types=types if isinstance(types, tuple) else (types,), text=text)

    def describe(self) -> str:
        """What a value may be, in the words of an error (``a finite number in [0, 1]``)."""
        if self.text:
            return self.text
        if self.vector:
            return f"a non-zero {self.vector}-vector"
        kind = "an integer" if self.integer else "a number" if self.infinite else "a finite number"
        if math.isinf(self.low) and math.isinf(self.high):
            words = kind
        elif math.isinf(self.high):
            words = f"{kind} {'>' if self.low_open else '>='} {self.low:g}"
        elif math.isinf(self.low):
            words = f"{kind} {'<' if self.high_open else '<='} {self.high:g}"
        else:
            words = (f"{kind} in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}"
                     f"{')' if self.high_open else ']'}")
        if self.names:
            words += f" ({', '.join(f'{i}={n}' for i, n in enumerate(self.names))})"
        return words + (f" ({self.note})" if self.note else "")

    def _bad(self, x: np.ndarray) -> np.ndarray:
        """Elementwise: which numbers of ``x`` (float64) are not allowed."""
        bad = np.isnan(x) | (x == -math.inf) | ((x == math.inf) if not self.infinite else False)
        bad |= (x <= self.low) if self.low_open else (x < self.low)
        bad |= (x >= self.high) if self.high_open else (x > self.high)
        if self.integer:
            bad |= np.isfinite(x) & (x != np.round(x))
        return bad

    def admits(self, value, *, whole: bool = True) -> bool:
        """Whether ``value`` is allowed: a Python value, or every element of an array. ``whole``: an
        integer given as a Python value must be a Python integer (``4.0`` is refused: a static count
        fixes a shape); a pytree leaf passes ``whole=False`` and may be written ``4.0``."""
        return self._first_bad(value, whole) is None

    def _first_bad(self, value, whole: bool):
        """``None`` if ``value`` is allowed, else how to show the offending value in an error."""
        if self.types:
            if isinstance(value, self.types):
                return None
            if bool in self.types and _is_array(value) and np.asarray(value).dtype == np.bool_:
                return None
            return repr(value)
        if isinstance(value, (bool, str)) or value is None:  # no number here, even where numpy converts it
            return repr(value)
        if self.vector or _is_array(value):
            try:
                x = np.asarray(value, np.float64)
            except (TypeError, ValueError):
                return repr(value)
            if self.vector:
                if x.shape[-1:] != (self.vector,) or np.any(~np.isfinite(x)) \
                        or np.any(np.linalg.norm(x, axis=-1) < MIN_NORM):
                    return repr(x.tolist())
                return None
            bad = self._bad(x)
            if self.integer and whole and not np.issubdtype(np.asarray(value).dtype, np.integer):
                bad |= True
            return f"{x.ravel()[np.argmax(bad.ravel())]:g}" if np.any(bad) else None
        if not isinstance(value, numbers.Integral if self.integer and whole else numbers.Real):
            return repr(value)
        return repr(value) if np.any(self._bad(np.float64(value))) else None

    def check(self, value, where: str, *, whole: bool = True):
        """``value`` itself if allowed, else a one-line UserError: ``WHERE: must be ..., got VALUE``."""
        shown = self._first_bad(value, whole)
        if shown is not None:
            raise UserError(f"{where}: must be {self.describe()}, got {shown}")
        return value


def _is_array(value) -> bool:
    """A numpy or JAX array, or a numpy scalar."""
    return hasattr(value, "shape") and hasattr(value, "dtype")


@dataclasses.dataclass(frozen=True)
class Param:
    """A parameter declared once: its ``default``, what it may be (``allowed``), ``what`` it is, and
    where its default comes from (``kind``: ``choice`` or ``calibrated-policy-only``, ``source``; the
    provenance of :mod:`saps_mjx.core.paper_data` lists those that say their source). ``static``: not a
    pytree leaf (e.g. a length that fixes an array shape). A dataclass field's ``name`` is its own."""

    name: str
    default: Any
    allowed: Allowed
    what: str = ""
    kind: str = "choice"
    source: str = ""
    static: bool = False

    # The command line's help and listing read a method parameter's range and words under these names.
    @property
    def low(self) -> float:
        return self.allowed.low

    @property
    def high(self) -> float:
        return self.allowed.high

    @property
    def doc(self) -> str:
        return self.what

    def describe(self) -> str:
        return self.allowed.describe()

    def check(self, value, where: str | None = None):
        """``value`` itself if allowed, else a one-line UserError naming ``where`` (default: the name)."""
        return self.allowed.check(value, where or self.name, whole=self.static)


def param(default=dataclasses.MISSING, allowed: Allowed | None = None, *, factory=dataclasses.MISSING,
          static: bool = False, what: str = "", kind: str = "choice", source: str = ""):
    """A dataclass (or ``flax.struct``) field declared as a :class:`Param`: ``default`` (or a ``factory``
    of it; neither for a required field) and what it may be; ``static`` fields are not pytree leaves."""
    if allowed is None:
        raise TypeError("param: say what the value may be (allowed=Allowed(...))")
    declaration = Param("", None if default is dataclasses.MISSING else default, allowed, what, kind, source, static)
    return struct.field(pytree_node=not static, default=default, default_factory=factory,
                        metadata={METADATA_KEY: declaration})


def declared(cls) -> dict[str, Param]:
    """``{field name: Param}`` of a dataclass (class or instance) whose fields are declared with
    :func:`param`, in field order; a field without a declaration is left out (see :func:`undeclared`)."""
    out = {}
    for f in dataclasses.fields(cls):
        p = f.metadata.get(METADATA_KEY)
        if p is not None:
            default = f.default_factory() if f.default_factory is not dataclasses.MISSING else p.default
            out[f.name] = dataclasses.replace(p, name=f.name, default=default)
    return out


def undeclared(cls) -> list[str]:
    """The fields of ``cls`` that :func:`param` did not declare (a test keeps this empty)."""
    return [f.name for f in dataclasses.fields(cls) if METADATA_KEY not in f.metadata]


def check_values(cls, values: dict, where: str) -> dict:
    """``values`` (overrides by field name) if every one is a declared field of ``cls`` and allowed,
    else a one-line UserError naming the first bad one (``WHERE.FIELD: ...``)."""
    params = declared(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for name, value in values.items():
        if name not in names:
            raise UserError(f"{where}.{name}: unknown parameter; allowed: {', '.join(sorted(names))}")
        if name in params:
            params[name].check(value, f"{where}.{name}")
    return values


def check_fields(instance, where: str, names=None):
    """``instance`` itself if every declared field (or those of ``names``) holds an allowed value,
    any element of a batch included; else a one-line UserError naming the first bad field."""
    for name, p in declared(instance).items():
        if names is None or name in names:
            p.check(getattr(instance, name), f"{where}.{name}" if where else name)
    return instance

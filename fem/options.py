"""Option fields that carry their own schema: default, type, valid range and unit.

A field made with :func:`option` keeps in its metadata what a reader of a case file needs
to check and document it, in plain keys that any package may use (``rev`` writes the same
keys without importing this module)::

    "range": (low, high, low_open, high_open)   valid values of a number
    "unit":  "Pa"                                unit or note printed after the range
    "case":  False                               not a case-file key (API only)

:func:`check_options` applies the ranges in ``__post_init__``; ``coupling.case`` reads the
same metadata to build the case schema (defaults, types, ranges, units), so a bound is
written once, beside the field it bounds.
"""
from __future__ import annotations

import dataclasses
import math
import numbers

__all__ = ["option", "range_text", "in_range", "check_range", "check_options", "field_type"]


def option(default=dataclasses.MISSING, *, low=None, high=None, low_open=False,
           high_open=False, unit: str = "", case: bool = True):
    """A dataclass field with its valid range ``low``–``high`` (open ends as flagged) and
    its ``unit``; ``case=False`` keeps it out of the case schema."""
    metadata = {"unit": unit, "case": case}
    if low is not None or high is not None:
        metadata["range"] = (low, high, low_open, high_open)
    return dataclasses.field(default=default, metadata=metadata)


def range_text(spec, unit: str = "") -> str:
    """``[lo, hi]`` / ``(lo, hi)`` of a range, integers as integers, then its unit."""
    lo, hi, lo_open, hi_open = spec
    fmt = (lambda v: str(v)) if isinstance(lo, int) and isinstance(hi, int) else \
        (lambda v: f"{v:g}")
    text = f"{'(' if lo_open else '['}{fmt(lo)}, {fmt(hi)}{')' if hi_open else ']'}"
    return f"{text} {unit}" if unit else text


def in_range(value, spec) -> bool:
    """Whether ``value`` lies in the range ``spec`` (low, high, low open, high open)."""
    lo, hi, lo_open, hi_open = spec
    return (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)


def check_range(where: str, value, spec, unit: str = "") -> None:
    """ValueError ``<where> = value is out of range: valid is [lo, hi] unit``."""
    if not in_range(value, spec):
        raise ValueError(f"{where} = {value!r} is out of range: valid is "
                         f"{range_text(spec, unit)}")


def field_type(f: dataclasses.Field) -> str:
    """The annotation of a field as a name: "float", "int", "bool", "str", "tuple"..."""
    kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
    return kind.split("[")[0]


def check_options(obj) -> None:
    """Check every field of the dataclass ``obj`` that has a range: an ``int`` field holds
    an integer (not a bool, not 3.0), a ``float`` field a number, finite unless its range
    reaches +inf, and within the range (a ``tuple`` field: each entry a number within it);
    ValueError naming the field otherwise."""
    for f in dataclasses.fields(obj):
        spec = f.metadata.get("range")
        if spec is None:
            continue
        value, unit = getattr(obj, f.name), f.metadata.get("unit", "")
        if field_type(f) in ("tuple", "list"):
            for i, v in enumerate(value):
                _check_number(f"{f.name}[{i}]", v, "float", spec, unit)
            continue
        _check_number(f.name, value, field_type(f), spec, unit)


def _check_number(where: str, value, kind: str, spec, unit: str) -> None:
    """One value of a ranged field: a number of its kind (an ``int`` field an integer, never
    a bool), not NaN, finite unless the range reaches +inf, within the range."""
    valid = range_text(spec, unit)
    if kind == "int":
        valid = f"an integer in {valid}"
    number = isinstance(value, numbers.Integral if kind == "int" else numbers.Real) \
        and not isinstance(value, bool)
    if not (number and not math.isnan(value)
            and (math.isfinite(value) or (value > 0 and math.isinf(spec[1])))
            and in_range(value, spec)):
        raise ValueError(f"{where} = {value!r} is out of range: valid is {valid}")

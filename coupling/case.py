"""Case files: the TOML schema of a scene, its validation and defaults, and the writer.

A case has the sections below; every key is checked up front, and an unknown or mistyped
key is an error naming it (a typo never falls back to a default). Every value is checked
for its type (a bool is not a number), finiteness and a physically meaningful range
(:data:`RANGES`) before any work; ``name`` is a folder name, never a path
(:func:`check_name`); the built-in material kinds get their dataclass defaults written
out, so the ``case.toml`` of a run holds every parameter. The schema is not written
here: each table's keys, defaults, types, ranges and units are read from the fields of
its option dataclass (:data:`TABLES`; the ranges in the fields' metadata,
:mod:`fem.options`), ``[material]``'s from its kind's parameter dataclass
(:mod:`coupling.material_kinds`). :func:`coupling.sizes.check_memory` refuses a case
whose estimated size exceeds the available memory::

    name = "biaxial_softening"
    [mesh]      element ("Q1"|"Q2"|"T3"|"T6"), width [m], height [m], nx, ny,
                layout ("structured"|"jittered": triangles only, :mod:`fem.mesh`), mesh_seed
    [material]  kind (see :mod:`coupling.material_kinds`) and that kind's parameters (SI)
    [loading]   confining_pressure σ3 [Pa], platens ("smooth"|"rough"),
                axial_strain = [targets...] (negative in compression), visited from 0
    [steps]     initial_increment, min_increment, max_increment, cut_factor, grow_factor,
                strategy (strict|certified|floor|carry|viscous|dissipation|
                dissipation_plastic), accept_cap,
                certify_factor, accept_stress_cap [Pa], floor_factor, floor_probes,
                viscosity, accept_max_increment, predictor (tangent|extrapolate),
                easy_iterations, grow_after (K > 0: grow also after K uncut steps at
                one increment; 0 off), max_steps   (increments in axial strain)
    [newton]    atol [N/m], rtol, stol, stol_rtol, max_iterations, stagnation_iterations,
                line_search, tangent_every (1 full Newton, K > 1 modified, 0 once per solve),
                anderson (m > 0: Anderson acceleration of the corrections, depth m; 0 off),
                stress_tol [Pa], rate_window, rate_stop, divergence_factor, secant (none|increment|iterate),
                relaxation (ω in (0, 1]: corrections after the first scaled by ω; 1 off)
    [output]    xdmf (bool), figures (bool)
    [regularization]  optional, absent = off: kind ("second_gradient"), modulus D [N],
                penalty α [Pa] (default λ + 2μ of the material's young_modulus and
                poisson_ratio; required for kind = "rev"); needs element Q2 or T6
                (:mod:`fem.second_gradient`)

The default case (``fe2dem run`` without CASE) is the one file ``cases/biaxial_rev.toml``,
shipped as package data of ``cases`` (pyproject ``[tool.setuptools.package-data]``) and
read with :mod:`importlib.resources`, so an installed or editable ``fe2dem`` finds it from
any directory.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from fem.mesh import MeshOptions
from fem.newton import NewtonOptions
from fem.options import check_range as _check_range, field_type, range_text
from fem.problem import LoadingOptions
from fem.stepping import StepOptions
from coupling.material_kinds import MATERIAL_KINDS, material_kind

__all__ = ["SCHEMA", "RANGES", "TYPES", "TABLES", "OutputOptions", "resolve_case",
           "load_case", "read_text", "default_case", "default_case_text", "build_options",
           "dump_toml", "check_name", "check_range"]


@dataclass(frozen=True)
class OutputOptions:
    """The ``[output]`` table: the XDMF fields and the figures of a run."""

    xdmf: bool = True
    figures: bool = True


#: the option dataclass of each table of a case, in the order of a ``case.toml``: the
#: schema below (defaults, types, ranges and units) is read from their fields
TABLES = {"mesh": MeshOptions, "loading": LoadingOptions, "steps": StepOptions,
          "newton": NewtonOptions, "output": OutputOptions}
REQUIRED = object()


def _case_fields(cls):
    return [f for f in dataclasses.fields(cls) if f.metadata.get("case", True)]


def _type_of(f) -> type:
    name = field_type(f)
    return {"float": float, "int": int, "bool": bool, "str": str, "tuple": list,
            "list": list}[name]


def _spec(f):
    """(low, high, low open, high open, unit) of a field with a range, else None."""
    return (*f.metadata["range"], f.metadata.get("unit", "")) if "range" in f.metadata \
        else None


#: {table: {key: default or REQUIRED}}
SCHEMA: dict[str, dict] = {
    table: {f.name: REQUIRED if f.default is dataclasses.MISSING else f.default
            for f in _case_fields(cls)} for table, cls in TABLES.items()}
#: {key: Python type} of every key whose type is not float
TYPES = {f.name: _type_of(f) for cls in TABLES.values() for f in _case_fields(cls)
         if _type_of(f) is not float}
#: {key: (low, high, low open, high open, unit)}: the physically meaningful ranges, checked
#: after the type. Bounds are generous on purpose: they stop an absurd value (a 1e308 m
#: specimen, a -1e9 strain, an int64 mesh) before any allocation, not an unusual study.
RANGES = {f.name: _spec(f) for cls in TABLES.values() for f in _case_fields(cls)
          if _spec(f) is not None}

DEFAULT_CASE = ("cases", "biaxial_rev.toml")  # (package, file): cases/biaxial_rev.toml
MAX_CASE_BYTES = 1 << 20  # a case file is a page of TOML, not a data set
NAME_MAX = 100


def _range_text(lo, hi, lo_open, hi_open, unit) -> str:
    return range_text((lo, hi, lo_open, hi_open), unit)


def check_range(where: str, value, spec) -> None:
    """ValueError ``'<where>' = value is out of range: valid is [lo, hi] unit``."""
    _check_range(where, value, spec[:4], spec[4])


def _number(where: str, value, want=float, spec=None):
    """``value`` as a finite float (or an int for ``want=int``); a bool is not a number.
    ``spec``: the key's range (:data:`RANGES`), named when an integer is too large to be
    a float."""
    if want is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where} must be a number, got {value!r}")
    try:
        value = float(value)
    except OverflowError:  # an integer of hundreds of digits
        try:
            digits = len(str(abs(value)))
        except ValueError:  # more digits than Python converts
            digits = int(value.bit_length() * math.log10(2)) + 1
        valid = f"valid is {_range_text(*spec)}" if spec else "valid is a finite number"
        raise ValueError(f"{where} = an integer of {digits} digits is out of range: "
                         f"{valid}") from None
    if math.isnan(value):
        raise ValueError(f"{where} = nan is not a number (valid: a finite number)")
    return value


def _check_value(where: str, value, want: type, spec):
    """``value`` of a key checked for its type ``want`` and its range ``spec``."""
    if want in (float, int):
        value = _number(where, value, want, spec)
        if want is float and math.isinf(value) and not (spec and math.isinf(spec[1])
                                                        and value > 0):
            raise ValueError(f"{where} = {value!r} is out of range: valid is a finite number")
        if spec:
            check_range(where, value, spec)
        return value
    if want is list:
        if not isinstance(value, (list, tuple)) or not value:
            raise ValueError(f"{where} must be a non-empty list of numbers, got {value!r}")
        if len(value) > 10_000:
            raise ValueError(f"{where} has {len(value)} entries: valid is at most 10000")
        out = []
        for i, v in enumerate(value):
            v = _number(f"{where}[{i}]", v, float, spec)
            if spec:
                check_range(f"{where}[{i}]", v, spec)
            out.append(v)
        return out
    if not isinstance(value, want):
        raise ValueError(f"{where} must be a {want.__name__}, got {value!r}")
    return value


def _check_type(section: str, key: str, value):
    return _check_value(f"'{section}.{key}'", value, TYPES.get(key, float), RANGES.get(key))


#: Unicode categories never in a name: controls (C0, DEL, C1), format characters
#: (zero-width spaces, direction marks; but the zero-width joiner of emoji sequences),
#: line and paragraph separators (U+2028 splits a terminal line), surrogates
_NAME_REFUSED_CATEGORIES = {"Cc": "a control character", "Cf": "an invisible format character",
                            "Zl": "a line separator", "Zp": "a paragraph separator",
                            "Cs": "a lone surrogate (not text)"}
_ZWJ = "\u200d"  # joins emoji into one (a family, a flag): part of a visible name


def _refused_character(name: str) -> str | None:
    """Why a character of ``name`` is refused, naming it; None if none is."""
    import unicodedata
    for i, c in enumerate(name):
        if c == _ZWJ:
            continue
        category = unicodedata.category(c)
        if category in _NAME_REFUSED_CATEGORIES:
            what = unicodedata.name(c, "") or ("DELETE" if c == "\x7f" else "")
            label = f"U+{ord(c):04X}{' ' + what if what else ''}"
            return f"{label} at position {i}, {_NAME_REFUSED_CATEGORIES[category]}"
    return None


def check_name(name) -> str:
    """A case ``name`` is a folder name (the default ``runs/<name>``), never a path, and
    holds no control, invisible format or separator character (:func:`_refused_character`:
    DEL, U+200B, U+2028 ... are named)."""
    if not isinstance(name, str):
        raise ValueError(f"'name' must be a string, got {name!r}")
    why = _refused_character(name)
    if why is not None:
        raise ValueError(f"'name' = {name!r} holds {why}: valid is a name of visible "
                         f"characters (use --out for a folder of any name)")
    bad = (not name or name in (".", "..") or len(name) > NAME_MAX
           or any(c in name for c in "/\\:") or any(ord(c) < 32 for c in name)
           or name != name.strip())
    if bad:
        raise ValueError(f"'name' = {name!r} is not a name: valid is 1 to {NAME_MAX} "
                         f"characters without '/', '\\', ':', control characters or "
                         f"surrounding spaces, not '.' or '..' (use --out for a path)")
    return name


def _resolve_material(material: dict) -> dict:
    """The ``[material]`` table typed key by key against its kind's dataclass (ranges and
    units from its fields' metadata), with the dataclass defaults filled in (so
    ``case.toml`` of a run holds every parameter)."""
    kind = material["kind"]
    cls = material_kind(kind).params if kind in MATERIAL_KINDS else None
    if cls is None:
        return dict(material)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out = {"kind": kind}
    for key, value in material.items():
        if key == "kind" or key not in fields:
            continue  # unknown keys: the factory names them with the valid ones
        where = f"'material.{key}'"
        want, spec = field_type(fields[key]), _spec(fields[key])
        if want in ("float", "int"):
            value = _number(where, value, float if want == "float" else int, spec)
            if want == "float" and math.isinf(value):
                raise ValueError(f"{where} = {value!r} is out of range: valid is a finite number")
            if spec:
                check_range(where, value, spec)
        elif want == "bool" and not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        elif want == "str" and not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        elif want == "tuple":  # a TOML array (e.g. staircase.jump_direction)
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"{where} must be an array of numbers, got {value!r}")
            value = [_number(f"{where}[{i}]", v, float) for i, v in enumerate(value)]
        out[key] = value
    ordered = {"kind": kind}  # the dataclass's order, its defaults written out
    for name, f in fields.items():
        if name in out:
            ordered[name] = out[name]
        elif f.default is not dataclasses.MISSING:
            ordered[name] = list(f.default) if isinstance(f.default, tuple) else f.default
    ordered.update({k: v for k, v in material.items() if k != "kind" and k not in fields})
    return ordered


def resolve_case(raw: dict, extra_materials=None) -> dict:
    """Validate a parsed case and fill in defaults; ValueError names any bad key.

    ``extra_materials``: {kind: factory} of material kinds besides the built-in ones
    (:func:`coupling.material_kinds.material_kind`).
    """
    if not isinstance(raw, dict):
        raise ValueError("a case must be a TOML table")
    known = set(SCHEMA) | {"name", "material", "regularization"}
    for key in raw:
        if key not in known:
            raise ValueError(f"unknown key '{key}' (valid: {sorted(known)})")
    case: dict = {"name": check_name(raw.get("name", "case"))}
    for section, defaults in SCHEMA.items():
        given = raw.get(section, {})
        if not isinstance(given, dict):
            raise ValueError(f"'{section}' must be a table")
        for key in given:
            if key not in defaults:
                raise ValueError(f"unknown key '{section}.{key}' (valid: {sorted(defaults)})")
        resolved = {}
        for key, default in defaults.items():
            if key in given:
                resolved[key] = _check_type(section, key, given[key])
            elif default is REQUIRED:
                raise ValueError(f"missing key '{section}.{key}'")
            else:
                resolved[key] = default
        case[section] = resolved
    material = raw.get("material")
    if not isinstance(material, dict):
        raise ValueError("missing table 'material'")
    if "kind" not in material:
        raise ValueError("missing key 'material.kind'")
    material_kind(material["kind"], extra_materials)
    case["material"] = _resolve_material(material)
    if "regularization" in raw:
        case["regularization"] = _resolve_regularization(raw["regularization"], case,
                                                         extra_materials)
    build_options(case)  # range checks of every dataclass now, not mid-run
    return case


REGULARIZATION_KEYS = ("kind", "modulus", "penalty")
REGULARIZATION_RANGES = {"modulus": (0.0, 1e15, True, False, "N"),
                         "penalty": (0.0, 1e13, True, False, "Pa")}


def _resolve_regularization(table, case: dict, extra_materials=None) -> dict:
    """The ``[regularization]`` table checked key by key, ``penalty`` filled in from the
    material's moduli (λ + 2μ) where it has them (:func:`fem.second_gradient.regularize`)."""
    from fem.second_gradient import REGULARIZATION_KINDS
    if not isinstance(table, dict):
        raise ValueError("'regularization' must be a table")
    for key in table:
        if key not in REGULARIZATION_KEYS:
            raise ValueError(f"unknown key 'regularization.{key}' (valid: "
                             f"{sorted(REGULARIZATION_KEYS)})")
    for key in ("kind", "modulus"):
        if key not in table:
            raise ValueError(f"missing key 'regularization.{key}'")
    kind = table["kind"]
    if kind not in REGULARIZATION_KINDS:
        raise ValueError(f"'regularization.kind' = {kind!r} is not one of "
                         f"{list(REGULARIZATION_KINDS)}")
    out = {"kind": kind}
    for key in ("modulus", "penalty"):
        if key in table:
            where = f"'regularization.{key}'"
            value = _number(where, table[key], float, REGULARIZATION_RANGES[key])
            check_range(where, value, REGULARIZATION_RANGES[key])
            out[key] = value
    element = case["mesh"]["element"]
    if element not in ("Q2", "T6"):
        raise ValueError(f"'regularization' (second gradient) needs a quadratic displacement: "
                         f"'mesh.element' = {element!r}, valid is 'Q2' or 'T6'")
    if "penalty" not in out:
        m = case["material"]
        moduli = material_kind(m.get("kind"), extra_materials).moduli(m)
        if moduli is None:
            raise ValueError(f"missing key 'regularization.penalty' [Pa]: material.kind = "
                             f"{m.get('kind')!r} has no young_modulus/poisson_ratio to take "
                             f"it from (valid: {_range_text(*REGULARIZATION_RANGES['penalty'])}"
                             f", about the material's P-wave modulus λ + 2μ)")
        E, nu = moduli
        out["penalty"] = float(E * (1 - nu) / ((1 + nu) * (1 - 2 * nu)))
    return out


def read_text(path, what: str = "case file") -> str:
    """The UTF-8 text of a small regular file; ValueError naming the file otherwise
    (missing, a directory, a device such as /dev/zero, too large, not text)."""
    path = Path(path)
    try:
        st = path.stat()
    except OSError as exc:
        raise ValueError(f"{what} {path}: {exc.strerror or exc}") from None
    import stat
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{what} {path} is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{what} {path} is not a regular file")
    if st.st_size > MAX_CASE_BYTES:
        raise ValueError(f"{what} {path} has {st.st_size} bytes: valid is at most "
                         f"{MAX_CASE_BYTES} (a case is a page of TOML)")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"{what} {path}: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what} {path} is not UTF-8 text (byte {exc.start})") from None


def load_case(path, extra_materials=None) -> dict:
    """The resolved case of a TOML file (:func:`resolve_case`); ValueError names the file."""
    path = Path(path)
    text = read_text(path)
    try:
        raw = tomllib.loads(text)
    except RecursionError:
        raise ValueError(f"{path}: not a case: its arrays or tables are nested too deeply "
                         f"to be read (a case nests them two levels at most: [table] and "
                         f"key = [numbers]); remove the nesting") from None
    except ValueError as exc:  # TOMLDecodeError, an integer of over 4300 digits
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    try:
        return resolve_case(raw, extra_materials)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def default_case_text() -> str:
    """The text of the default case, ``cases/biaxial_rev.toml`` (package data)."""
    package, name = DEFAULT_CASE
    return resources.files(package).joinpath(name).read_text(encoding="utf-8")


def default_case() -> dict:
    """The resolved default case: what ``fe2dem run`` runs without CASE."""
    return resolve_case(tomllib.loads(default_case_text()))


def build_options(case: dict) -> dict:
    """{"steps": StepOptions, "newton": NewtonOptions, "loading": LoadProgram} of a case,
    after checking the mesh element and the platens; ValueError names the section."""
    from fem import LoadProgram, NewtonOptions, StepOptions

    built = {}
    for section, cls, kwargs in (
            ("steps", StepOptions, case["steps"]),
            ("newton", NewtonOptions, case["newton"]),
            ("loading", LoadProgram, {"targets": tuple(case["loading"]["axial_strain"]),
                                       "name": "axial strain"})):
        try:
            built[section] = cls(**kwargs)
        except ValueError as exc:
            raise ValueError(f"[{section}] {exc}") from None
    _check_reachable(built["steps"], built["loading"])
    strategy = built["steps"].strategy
    if strategy.startswith("dissipation") and len(built["loading"].targets) != 1:
        raise ValueError(f"[steps] strategy = {strategy!r} follows one target: "
                         f"'loading.axial_strain' = {list(built['loading'].targets)!r} "
                         f"(valid: a list of one value)")
    from fem.mesh import ELEMENTS, check_layout
    from fem.problem import PLATENS
    if case["mesh"]["element"] not in ELEMENTS:
        raise ValueError(f"'mesh.element' = {case['mesh']['element']!r} is not one of {sorted(ELEMENTS)}")
    check_layout(case["mesh"].get("layout", "structured"), case["mesh"]["element"],
                 "'mesh.layout'")
    if case["loading"]["platens"] not in PLATENS:
        raise ValueError(f"'loading.platens' = {case['loading']['platens']!r} is not one of {PLATENS}")
    return built


def _check_reachable(steps, program) -> None:
    """Refuse a step budget that cannot reach the end of the load program: every step
    advances at most ``max_increment`` and ends at a target at the latest, so the run
    needs at least max(targets, path / max_increment) steps; more than ``max_steps``
    (min = max = initial increment = 1e-12 asked for 1e10 against 1e5) is refused."""
    import numpy as np
    path = float(program.duration)
    needed = max(int(np.count_nonzero(np.diff(program.knots[0]) > 0)),
                 path / steps.max_increment)
    if needed > steps.max_steps:
        more = RANGES["max_steps"][1]
        other = f" (or max_steps >= {math.ceil(needed)})" if needed <= more else ""
        raise ValueError(
            f"[steps] max_increment = {steps.max_increment!r}: the load program's path of "
            f"{path:g} needs at least {needed:.3g} steps, more than max_steps = "
            f"{steps.max_steps}; valid is max_increment >= {path / steps.max_steps:.3g}"
            f"{other}")


_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n",
                 "\f": "\\f", "\r": "\\r"}


def _toml_string(text: str) -> str:
    """``text`` as a TOML basic string: every character as itself (UTF-8), but the quote,
    the backslash and the control characters TOML forbids (U+0000-U+001F, U+007F), which
    are escaped; a lone surrogate (no character at all) is a ValueError. (JSON's escapes
    are not TOML's: an emoji became a pair of surrogate escapes, which TOML refuses.)"""
    out = []
    for c in text:
        if c in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[c])
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04X}")
        elif 0xD800 <= ord(c) <= 0xDFFF:
            raise ValueError(f"cannot write {text!r} to TOML: it holds a lone surrogate "
                             f"U+{ord(c):04X}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ValueError(f"cannot write {value!r} to TOML")


def dump_toml(case: dict) -> str:
    """TOML text of a resolved case (scalars first, then one table per section)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in case.items() if not isinstance(v, dict)]
    for key, table in case.items():
        if isinstance(table, dict):
            lines += ["", f"[{key}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"

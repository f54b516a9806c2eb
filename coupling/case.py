"""Case files: the TOML schema of a scene, its validation and defaults, and the writer.

A case has the sections below; every key is checked up front, and an unknown or mistyped
key is an error naming it (a typo never falls back to a default)::

    name = "biaxial_softening"
    [mesh]      element ("Q1"|"Q2"|"T3"|"T6"), width [m], height [m], nx, ny
    [material]  kind (see :mod:`coupling.material_kinds`) and that kind's parameters (SI)
    [loading]   confining_pressure σ3 [Pa], platens ("smooth"|"rough"),
                axial_strain = [targets...] (negative in compression), visited from 0
    [steps]     initial_increment, min_increment, max_increment, cut_factor, grow_factor,
                easy_iterations, max_steps   (increments in axial strain)
    [newton]    atol [N/m], rtol, stol, max_iterations, line_search
    [output]    xdmf (bool), figures (bool)

The default case (``fe2dem run`` without CASE) is the one file ``cases/biaxial_rev.toml``,
shipped as package data of ``cases`` (pyproject ``[tool.setuptools.package-data]``) and
read with :mod:`importlib.resources`, so an installed or editable ``fe2dem`` finds it from
any directory.
"""
from __future__ import annotations

import json
import math
import tomllib
from importlib import resources
from pathlib import Path

from coupling.material_kinds import material_factory

__all__ = ["SCHEMA", "resolve_case", "load_case", "default_case", "default_case_text",
           "build_options", "dump_toml"]

REQUIRED = object()

SCHEMA: dict[str, dict] = {
    "mesh": {"element": "Q1", "width": REQUIRED, "height": REQUIRED, "nx": REQUIRED,
             "ny": REQUIRED},
    "loading": {"confining_pressure": REQUIRED, "platens": "smooth", "axial_strain": REQUIRED},
    "steps": {"initial_increment": REQUIRED, "min_increment": REQUIRED,
              "max_increment": math.inf, "cut_factor": 0.5, "grow_factor": 1.5,
              "easy_iterations": 4, "max_steps": 100_000,
              # through the peak (fem.stepping): strict | floor | carry | viscous
              "strategy": "strict", "accept_cap": 2e-2, "floor_factor": 8.0,
              "floor_probes": 6, "viscosity": 0.0, "accept_max_increment": math.inf},
    "newton": {"atol": 1e-10, "rtol": 1e-8, "stol": 0.0, "stol_rtol": 1e-6,
               "max_iterations": 20, "stagnation_iterations": 0, "line_search": False},
    "output": {"xdmf": True, "figures": True},
}
TYPES = {"element": str, "platens": str, "axial_strain": list, "line_search": bool,
         "xdmf": bool, "figures": bool, "nx": int, "ny": int, "easy_iterations": int,
         "max_steps": int, "max_iterations": int, "strategy": str, "floor_probes": int,
         "stagnation_iterations": int}

DEFAULT_CASE = ("cases", "biaxial_rev.toml")  # (package, file): cases/biaxial_rev.toml


def _check_type(section: str, key: str, value):
    want = TYPES.get(key, float)
    where = f"'{section}.{key}'"
    if want is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} must be a number, got {value!r}")
        return float(value)
    if want is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return value
    if want is list:
        if not isinstance(value, list) or not value or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ValueError(f"{where} must be a non-empty list of numbers, got {value!r}")
        return [float(v) for v in value]
    if not isinstance(value, want):
        raise ValueError(f"{where} must be a {want.__name__}, got {value!r}")
    return value


def resolve_case(raw: dict, extra_materials=None) -> dict:
    """Validate a parsed case and fill in defaults; ValueError names any bad key.

    ``extra_materials``: {kind: factory} of material kinds besides the built-in ones
    (:func:`coupling.material_kinds.material_factory`).
    """
    if not isinstance(raw, dict):
        raise ValueError("a case must be a TOML table")
    known = set(SCHEMA) | {"name", "material"}
    for key in raw:
        if key not in known:
            raise ValueError(f"unknown key '{key}' (valid: {sorted(known)})")
    case: dict = {"name": raw.get("name", "case")}
    if not isinstance(case["name"], str):
        raise ValueError(f"'name' must be a string, got {case['name']!r}")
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
    material_factory(material["kind"], extra_materials)
    case["material"] = dict(material)
    build_options(case)  # range checks of every dataclass now, not mid-run
    return case


def load_case(path, extra_materials=None) -> dict:
    """The resolved case of a TOML file (:func:`resolve_case`)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return resolve_case(raw, extra_materials)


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
            ("loading", LoadProgram, {"targets": tuple(case["loading"]["axial_strain"])})):
        try:
            built[section] = cls(**kwargs)
        except ValueError as exc:
            raise ValueError(f"[{section}] {exc}") from None
    from fem.mesh import ELEMENTS
    from fem.problem import PLATENS
    if case["mesh"]["element"] not in ELEMENTS:
        raise ValueError(f"'mesh.element' = {case['mesh']['element']!r} is not one of {sorted(ELEMENTS)}")
    if case["loading"]["platens"] not in PLATENS:
        raise ValueError(f"'loading.platens' = {case['loading']['platens']!r} is not one of {PLATENS}")
    return built


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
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

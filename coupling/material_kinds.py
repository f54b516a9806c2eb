"""The material kinds a case can name: ``[material] kind`` → what fe2dem needs of it.

Each kind is a :class:`MaterialKind`: the factory of its points, called as
``factory(params: dict, context: MaterialContext)`` (``params``: the ``[material]`` table
without ``kind``), which must reject unknown parameters with a ValueError naming them; the
dataclass of its parameters (the case schema reads their defaults, types, ranges and
units from it, :mod:`coupling.case`); and what the generic code asks of a kind — whether
its points are farmed to MPI ranks, its DEM kernels to compile, its (E, ν) for the
second gradient's penalty, its memory, the [material] keys a resume may change, its
one-line summary. The built-in kinds are fixed (:data:`MATERIAL_KINDS`, the one
registry); a caller with a kind of its own passes it explicitly,
``extra_materials={"name": factory}`` (a bare factory or a :class:`MaterialKind`), to
:func:`coupling.case.resolve_case` and :func:`coupling.driver.run_case` (as
:mod:`bench.fe2_cost` does): there is no registry to mutate.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np

__all__ = ["MaterialContext", "MaterialFactory", "MaterialKind", "MATERIAL_KINDS",
           "material_kind", "material_factory"]


@dataclass(frozen=True)
class MaterialContext:
    """What a material factory gets besides its own parameters."""

    n_points: int  # ngp = elements × quadrature points
    gauss_point_ids: np.ndarray  # (ngp,) int, g = e·nqp + q (seed REVs from these)
    coordinates: np.ndarray  # (ngp, 2) [m]
    initial_stress: np.ndarray  # (3,) [Pa] Voigt, −σ3·I in plane
    initial_sigma_zz: float  # [Pa]
    case: dict  # the whole resolved case


MaterialFactory = Callable[[dict, MaterialContext], object]


def _dataclass_params(cls, params: dict, kind: str):
    names = {f.name for f in dataclasses.fields(cls)}
    for key in params:
        if key not in names:
            raise ValueError(f"unknown key 'material.{key}' for kind = {kind!r} "
                             f"(valid: {sorted(names)})")
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.name not in params]
    if required:
        raise ValueError(f"missing key 'material.{required[0]}' for kind = {kind!r}")
    return cls(**params)


def _elastic_params(params: dict):
    from fem import ElasticParams
    return _dataclass_params(ElasticParams, params, "elastic")


def _softening_params(params: dict):
    from fem import DamageParams
    return _dataclass_params(DamageParams, params, "softening")


def _staircase_params(params: dict):
    from fem import StaircaseParams
    return _dataclass_params(StaircaseParams, params, "staircase")


def _elastic(params: dict, ctx: MaterialContext):
    from fem import LinearElastic
    return LinearElastic(_elastic_params(params), ctx.n_points, ctx.initial_stress,
                         ctx.initial_sigma_zz)


def _softening(params: dict, ctx: MaterialContext):
    from fem import DeviatoricDamage
    return DeviatoricDamage(_softening_params(params), ctx.n_points, ctx.initial_stress,
                            ctx.initial_sigma_zz)


def _staircase(params: dict, ctx: MaterialContext):
    from fem import StaircaseSoftening
    return StaircaseSoftening(_staircase_params(params), ctx.n_points, ctx.initial_stress,
                              ctx.initial_sigma_zz)


def _rev(params: dict, ctx: MaterialContext):
    from coupling.material import rev_factory
    return rev_factory(params, ctx)


def _rev_params(params: dict):
    from rev.point import RevParams
    return RevParams.from_dict(params)


def _moduli(material: dict):
    """(E, ν) of a continuum kind's [material] table, None where they are not numbers."""
    E, nu = material.get("young_modulus"), material.get("poisson_ratio")
    ok = isinstance(E, (int, float)) and isinstance(nu, (int, float)) and -1 < nu < 0.5
    return (float(E), float(nu)) if ok else None


def _rev_memory(material: dict, n_points: int) -> int:
    from rev.point import PREPARE_BYTES_PER_SPHERE, REV_BYTES_PER_SPHERE
    spheres = int(material.get("particles", 100))
    return REV_BYTES_PER_SPHERE * spheres * n_points + PREPARE_BYTES_PER_SPHERE * spheres


def _rev_summary(material: dict) -> list:
    g = (lambda v: f"{v:.4g}" if isinstance(v, float) else str(v))
    parts = [f"χ* = {g(material['chi_star'])}"] if "chi_star" in material else []
    if "particles" in material:
        parts.append(f"{material['particles']} spheres/REV")
    if "realizations" in material:
        parts.append(f"{material['realizations']} packing(s)")
    return parts


def _rev_compile(case: dict, stream):
    from coupling.progress import warm_up_kernels
    return warm_up_kernels(case, stream)


def _rev_preparing(material: dict, n_points: int) -> str:
    return (f"preparing {n_points} REVs ({material['realizations']} packing(s) of "
            f"{material['particles']} spheres, cached on disk)")


@dataclass(frozen=True)
class MaterialKind:
    """What fe2dem knows of a material kind; calling it calls its factory."""

    factory: MaterialFactory
    params: type | None = None  # dataclass of the [material] keys (the case schema's)
    check: Callable[[dict], object] | None = None  # params dict -> checked parameters
    farmed: bool = False  # its points run on MPI ranks (else a run is one process)
    # (E, ν) of a [material] table, for the second gradient's penalty; None: none
    moduli: Callable[[dict], tuple | None] = staticmethod(lambda material: None)
    # bytes its n points hold (coupling.sizes.case_size), and the key that sizes them
    memory: Callable[[dict, int], int] = staticmethod(lambda material, n_points: 0)
    memory_key: str = ""
    compile: Callable | None = None  # (case, stream) -> compiles its kernels, said on stream
    preparing: Callable[[dict, int], str] | None = None  # what its preparation says
    resume_note: str = ""  # what a resume adds to "resuming from step K ..."
    summary: Callable[[dict], list] = staticmethod(lambda material: [])  # key parameters
    resume_keys: tuple = ()  # [material] keys `--resume --with` may change

    def __call__(self, params: dict, ctx: MaterialContext):
        return self.factory(params, ctx)


def _continuum(factory, params_class: str, check) -> MaterialKind:
    import fem
    return MaterialKind(factory, getattr(fem, params_class), check, moduli=_moduli)


def _builtin_kinds() -> dict:
    from rev.point import RevParams
    return {
        "elastic": _continuum(_elastic, "ElasticParams", _elastic_params),
        "softening": _continuum(_softening, "DamageParams", _softening_params),
        "staircase": _continuum(_staircase, "StaircaseParams", _staircase_params),
        "rev": MaterialKind(
            _rev, RevParams, _rev_params, farmed=True, memory=_rev_memory,
            memory_key="particles", compile=_rev_compile, preparing=_rev_preparing,
            resume_note=": rebuilding the REVs, then loading their states", summary=_rev_summary,
            # the REV call's numerical settings: they change how a call is computed, not
            # the material
            resume_keys=("rate_pressure_floor", "inertial_number", "min_load_steps",
                         "max_load_steps", "relax_tol", "relax_max_steps", "check_every",
                         "tangent", "sliding_band", "coulomb_coupling", "perturbation",
                         "tangent_solver", "tangent_tol", "shortcut", "shortcut_tolerance",
                         "shortcut_max_skip", "shortcut_reach")),
    }


MATERIAL_KINDS: Mapping[str, MaterialKind] = MappingProxyType(_builtin_kinds())


def material_kind(kind, extra_materials: Mapping | None = None) -> MaterialKind:
    """The :class:`MaterialKind` of ``kind``: a built-in kind or one of
    ``extra_materials`` ({kind: factory or MaterialKind}, which may not redefine a
    built-in kind); ValueError otherwise."""
    extra = dict(extra_materials or {})
    clash = sorted(set(extra) & set(MATERIAL_KINDS))
    if clash:
        raise ValueError(f"extra material kind {clash[0]!r} is a built-in kind "
                         f"(built-in: {sorted(MATERIAL_KINDS)})")
    kinds = {**MATERIAL_KINDS, **extra}
    if not isinstance(kind, str) or kind not in kinds:
        raise ValueError(f"'material.kind' = {kind!r} is not one of {sorted(kinds)}")
    found = kinds[kind]
    return found if isinstance(found, MaterialKind) else MaterialKind(found)


def material_factory(kind, extra_materials: Mapping | None = None) -> MaterialFactory:
    """The factory of ``kind`` (:func:`material_kind`)."""
    return material_kind(kind, extra_materials).factory

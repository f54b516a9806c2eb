"""The material kinds a case can name: ``[material] kind`` → the factory of its points.

A factory is called as ``factory(params: dict, context: MaterialContext)`` (``params``: the
``[material]`` table without ``kind``) and must reject unknown parameters with a
ValueError naming them. The built-in kinds are fixed (:data:`MATERIAL_KINDS`); a caller
with a kind of its own passes it explicitly, ``extra_materials={"name": factory}``, to
:func:`coupling.case.resolve_case` and :func:`coupling.driver.run_case` (as
:mod:`bench.fe2_cost` does): there is no registry to mutate.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np

__all__ = ["MaterialContext", "MaterialFactory", "MATERIAL_KINDS", "material_factory"]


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


def _elastic(params: dict, ctx: MaterialContext):
    from fem import ElasticParams, LinearElastic

    return LinearElastic(_dataclass_params(ElasticParams, params, "elastic"), ctx.n_points,
                         ctx.initial_stress, ctx.initial_sigma_zz)


def _softening(params: dict, ctx: MaterialContext):
    from fem import DamageParams, DeviatoricDamage

    return DeviatoricDamage(_dataclass_params(DamageParams, params, "softening"), ctx.n_points,
                           ctx.initial_stress, ctx.initial_sigma_zz)


def _staircase(params: dict, ctx: MaterialContext):
    from fem import StaircaseParams, StaircaseSoftening

    return StaircaseSoftening(_dataclass_params(StaircaseParams, params, "staircase"),
                              ctx.n_points, ctx.initial_stress, ctx.initial_sigma_zz)


def _rev(params: dict, ctx: MaterialContext):
    from coupling.material import rev_factory

    return rev_factory(params, ctx)


MATERIAL_KINDS: Mapping[str, MaterialFactory] = MappingProxyType(
    {"elastic": _elastic, "softening": _softening, "staircase": _staircase, "rev": _rev})


def material_factory(kind, extra_materials: Mapping[str, MaterialFactory] | None = None
                     ) -> MaterialFactory:
    """The factory of ``kind``: a built-in kind or one of ``extra_materials``
    ({kind: factory}, which may not redefine a built-in kind); ValueError otherwise."""
    extra = dict(extra_materials or {})
    clash = sorted(set(extra) & set(MATERIAL_KINDS))
    if clash:
        raise ValueError(f"extra material kind {clash[0]!r} is a built-in kind "
                         f"(built-in: {sorted(MATERIAL_KINDS)})")
    kinds = {**MATERIAL_KINDS, **extra}
    if not isinstance(kind, str) or kind not in kinds:
        raise ValueError(f"'material.kind' = {kind!r} is not one of {sorted(kinds)}")
    return kinds[kind]

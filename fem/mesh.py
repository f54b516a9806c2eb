"""Meshes, element kinds and — in one place — the quadrature rules.

Every Gauss point of the macro problem may be a whole REV, so the number of points is a
modelling decision, not a default: ``ngp = n_elements × n_quadrature_points`` with the
rules of :data:`ELEMENTS` (scikit-fem's defaults would give Q1 nine points).

Element kinds: ``"Q1"`` (bilinear quad, 2×2 Gauss), ``"Q2"`` (biquadratic on straight
quads, 3×3 Gauss), ``"T3"`` (linear triangle, 1 centroid point), ``"T6"`` (quadratic
triangle, 3 points, exact for degree 2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import skfem
from skfem.quadrature import get_quadrature

from fem.options import check_options, option

__all__ = ["ELEMENTS", "ElementKind", "MeshOptions", "quadrature", "biaxial_mesh", "make_basis",
           "gauss_point_coordinates"]


@dataclass(frozen=True)
class ElementKind:
    mesh_type: type  # scikit-fem mesh class (linear geometry)
    element_type: type  # scalar scikit-fem element, wrapped in ElementVector
    n_quadrature_points: int  # points per element
    quadrature_order: int  # polynomial degree integrated exactly by the rule


ELEMENTS: dict[str, ElementKind] = {
    "Q1": ElementKind(skfem.MeshQuad, skfem.ElementQuad1, 4, 3),
    "Q2": ElementKind(skfem.MeshQuad, skfem.ElementQuad2, 9, 5),
    "T3": ElementKind(skfem.MeshTri, skfem.ElementTriP1, 1, 1),
    "T6": ElementKind(skfem.MeshTri, skfem.ElementTriP2, 3, 2),
}


@dataclass(frozen=True, kw_only=True)
class MeshOptions:
    """The ``[mesh]`` table of a case: a ``width`` × ``height`` rectangle of ``nx`` × ``ny``
    cells of ``element`` (ranges and units in the metadata, :mod:`fem.options`)."""

    element: str = "Q1"  # a key of ELEMENTS
    width: float = option(low=1e-9, high=1e3, unit="m")
    height: float = option(low=1e-9, high=1e3, unit="m")
    nx: int = option(low=1, high=100_000)
    ny: int = option(low=1, high=100_000)

    def __post_init__(self):
        _kind(self.element)
        check_options(self)


def _kind(element: str) -> ElementKind:
    try:
        return ELEMENTS[element]
    except KeyError:
        raise ValueError(f"element = {element!r} is not one of {sorted(ELEMENTS)}") from None


def quadrature(element: str) -> tuple[np.ndarray, np.ndarray]:
    """The quadrature rule ``(points (2, nqp), weights (nqp,))`` on the reference cell."""
    kind = _kind(element)
    if element == "T3":  # scikit-fem's order-1 triangle rule has 3 points; we want 1
        points, weights = np.array([[1.0 / 3.0], [1.0 / 3.0]]), np.array([0.5])
    else:
        points, weights = get_quadrature(kind.element_type.refdom, kind.quadrature_order)
    if weights.size != kind.n_quadrature_points:  # guard against a changed skfem rule
        raise RuntimeError(
            f"{element}: quadrature has {weights.size} points, expected {kind.n_quadrature_points}"
        )
    return points, weights


def biaxial_mesh(width: float, height: float, nx: int, ny: int, element: str = "Q1"):
    """A ``width × height`` [m] rectangle with lower-left corner at the origin.

    ``nx × ny`` cells (each split in two for triangles); boundaries named ``"bottom"``,
    ``"top"``, ``"left"``, ``"right"``.
    """
    for name, value in (("width", width), ("height", height)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r} is outside the valid range (0, inf)")
    for name, value in (("nx", nx), ("ny", ny)):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} = {value!r} must be an integer >= 1")
    kind = _kind(element)
    mesh = kind.mesh_type.init_tensor(
        np.linspace(0.0, width, int(nx) + 1), np.linspace(0.0, height, int(ny) + 1)
    )
    tol_x, tol_y = 1e-9 * width, 1e-9 * height
    return mesh.with_boundaries(
        {
            "bottom": lambda x: np.abs(x[1]) < tol_y,
            "top": lambda x: np.abs(x[1] - height) < tol_y,
            "left": lambda x: np.abs(x[0]) < tol_x,
            "right": lambda x: np.abs(x[0] - width) < tol_x,
        }
    )


def make_basis(mesh, element: str = "Q1") -> skfem.CellBasis:
    """The vector (u_x, u_y) basis of ``element`` on ``mesh`` with the rule of :func:`quadrature`."""
    kind = _kind(element)
    if not isinstance(mesh, kind.mesh_type):
        raise ValueError(
            f"element {element!r} needs a {kind.mesh_type.__name__}, got {type(mesh).__name__}"
        )
    return skfem.Basis(mesh, skfem.ElementVector(kind.element_type()), quadrature=quadrature(element))


def gauss_point_coordinates(basis) -> np.ndarray:
    """(ngp, 2) physical coordinates [m] of the Gauss points, ordered g = e·nqp + q."""
    x = basis.mapping.F(basis.X)  # (2, nel, nqp)
    return x.reshape(2, -1).T.copy()

"""Meshes, element kinds and — in one place — the quadrature rules.

Every Gauss point of the macro problem may be a whole REV, so the number of points is a
modelling decision, not a default: ``ngp = n_elements × n_quadrature_points`` with the
rules of :data:`ELEMENTS` (scikit-fem's defaults would give Q1 nine points).

Element kinds: ``"Q1"`` (bilinear quad, 2×2 Gauss), ``"Q2"`` (biquadratic on straight
quads, 3×3 Gauss), ``"T3"`` (linear triangle, 1 centroid point), ``"T6"`` (quadratic
triangle, 3 points, exact for degree 2).

Layouts (:data:`LAYOUTS`): ``"structured"``, the tensor grid of ``nx × ny`` cells (a
triangle mesh splits every cell along the same diagonal, so all its diagonals are
parallel); ``"jittered"`` (triangles only), the same nodes with every interior node moved
by a uniform random fraction of at most :data:`JITTER` of the cell size in x and in y
(boundary nodes slide along their side only, corners stay), each moved cell split along
the diagonal that gives the larger smallest angle (the Delaunay choice for a convex
quadrilateral; the only valid one for a non-convex one). Node and element counts are
the structured mesh's (2·nx·ny triangles); the element edges have no common direction —
the mesh of a study that asks whether the band follows the element diagonals
(:func:`edge_angle_spread`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import skfem
from skfem.quadrature import get_quadrature

from fem.options import check_options, option

__all__ = ["ELEMENTS", "LAYOUTS", "JITTER", "ElementKind", "MeshOptions", "edge_angle_spread", "quadrature", "biaxial_mesh", "make_basis",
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
    layout: str = "structured"  # a key of LAYOUTS: "structured" | "jittered" (triangles)
    mesh_seed: int = option(0, low=0, high=2**32 - 1)  # the jittered layout's random nodes

    def __post_init__(self):
        _kind(self.element)
        check_options(self)
        check_layout(self.layout, self.element)


#: the node layouts of :func:`biaxial_mesh`
LAYOUTS = ("structured", "jittered")
#: the jittered layout's largest node move, a fraction of the cell size per direction
JITTER = 0.3


def check_layout(layout: str, element: str, where: str = "layout") -> None:
    """ValueError naming the key (``where``) unless ``layout`` is one of :data:`LAYOUTS` and
    allowed for ``element`` (the jittered layout is a triangle mesh)."""
    if layout not in LAYOUTS:
        raise ValueError(f"{where} = {layout!r} is not one of {list(LAYOUTS)}")
    if layout == "jittered" and _kind(element).mesh_type is not skfem.MeshTri:
        raise ValueError(f"{where} = 'jittered' needs a triangle element ('T3' or 'T6'), "
                         f"not element {element!r}")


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


def biaxial_mesh(width: float, height: float, nx: int, ny: int, element: str = "Q1",
                 layout: str = "structured", seed: int = 0):
    """A ``width × height`` [m] rectangle with lower-left corner at the origin.

    ``nx × ny`` cells (each split in two for triangles) in ``layout`` (:data:`LAYOUTS`;
    ``seed`` draws the jittered layout's nodes, the same mesh for the same seed);
    boundaries named ``"bottom"``, ``"top"``, ``"left"``, ``"right"``.
    """
    for name, value in (("width", width), ("height", height)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} = {value!r} is outside the valid range (0, inf)")
    for name, value in (("nx", nx), ("ny", ny)):
        if int(value) != value or value < 1:
            raise ValueError(f"{name} = {value!r} must be an integer >= 1")
    kind = _kind(element)
    check_layout(layout, element)
    if layout == "jittered":
        mesh = _jittered(width, height, int(nx), int(ny), seed)
    else:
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


def _jittered(width: float, height: float, nx: int, ny: int, seed: int) -> skfem.MeshTri:
    """The jittered triangle mesh of :func:`biaxial_mesh` (module doc)."""
    if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)
            and 0 <= seed < 2**32):
        raise ValueError(f"mesh_seed = {seed!r} must be an integer in [0, 4294967295]")
    rng = np.random.default_rng(int(seed))
    ix, iy = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    ix, iy = ix.ravel(), iy.ravel()
    jx = rng.uniform(-JITTER, JITTER, ix.size)
    jy = rng.uniform(-JITTER, JITTER, ix.size)
    jx[(ix == 0) | (ix == nx)] = 0.0  # a side node slides along its side only
    jy[(iy == 0) | (iy == ny)] = 0.0
    x = (ix + jx) * (width / nx)
    y = (iy + jy) * (height / ny)
    x[ix == nx], y[iy == ny] = width, height  # exact sides
    p = np.vstack([x, y])
    node = lambda i, j: i * (ny + 1) + j  # noqa: E731
    tris = []
    for i in range(nx):
        for j in range(ny):
            a, b, c, d = node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)
            split_ac = [(a, b, c), (a, c, d)]
            split_bd = [(a, b, d), (b, c, d)]
            tris.extend(max((split_ac, split_bd), key=lambda t: _quality(p, t)))
    t = np.array(tris, dtype=np.int64).T
    area = _areas(p, t)
    if not np.all(area > 0.0):  # cannot happen for JITTER < 0.5; a guard, not a branch
        raise RuntimeError(f"jittered mesh {nx}x{ny} (seed {seed}): an inverted triangle")
    return skfem.MeshTri(p, t)


def _areas(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Signed areas (counter-clockwise positive) of the triangles ``t`` (3, n) of ``p``."""
    a, b, c = p[:, t[0]], p[:, t[1]], p[:, t[2]]
    return 0.5 * ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _quality(p: np.ndarray, split) -> float:
    """The smallest interior angle [rad] of the two triangles of a split; −1 where one of
    them is inverted or flat (a split of a non-convex quadrilateral through its outside)."""
    t = np.array(split, dtype=np.int64).T
    if np.any(_areas(p, t) <= 0.0):
        return -1.0
    worst = np.pi
    for k in range(3):
        u = p[:, t[(k + 1) % 3]] - p[:, t[k]]
        v = p[:, t[(k + 2) % 3]] - p[:, t[k]]
        cos = np.sum(u * v, axis=0) / (np.linalg.norm(u, axis=0) * np.linalg.norm(v, axis=0))
        worst = min(worst, float(np.min(np.arccos(np.clip(cos, -1.0, 1.0)))))
    return worst


def edge_angle_spread(mesh, bin_deg: float = 5.0) -> dict:
    """How the element edges of ``mesh`` are oriented: ``largest_bin_share``, the largest
    share of the edges whose angle from the x axis (folded into [0°, 180°)) falls in one
    ``bin_deg`` bin (1/36 for evenly spread edges at 5°, one third for a structured
    triangle mesh's diagonals), and ``diagonal_share``, the share of the non-axis edges
    (more than 10° from 0° and 90°) rising to the right (1 or 0 for a structured triangle
    mesh, about one half when no diagonal direction is preferred)."""
    e = mesh.facets
    d = mesh.p[:, e[1]] - mesh.p[:, e[0]]
    ang = np.degrees(np.arctan2(d[1], d[0])) % 180.0
    counts = np.bincount(np.minimum((ang // bin_deg).astype(np.int64),
                                    int(round(180.0 / bin_deg)) - 1))
    off_axis = (np.abs(ang - 90.0) > 10.0) & (ang > 10.0) & (ang < 170.0)
    rising = (ang < 90.0) & off_axis
    return {"largest_bin_share": float(counts.max() / ang.size),
            "diagonal_share": float(rising.sum() / max(int(off_axis.sum()), 1)),
            "n_edges": int(ang.size)}

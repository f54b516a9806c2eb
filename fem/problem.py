"""The discrete boundary-value problem that Newton solves, and the biaxial specimen.

A :class:`Problem` is data: the assembler, the constrained DOFs with their prescribed
values ``u_D = load · dirichlet_rate`` (plus ``dirichlet_base``), a dead external force
vector and the DOFs whose reaction is reported. ``load`` is the scalar the step controller
advances; for the biaxial specimen it is the axial strain (top displacement / height).

A :class:`NonlinearProblem` is a problem with its material points: the residual ``R(u)``
and its stiffness ``K(u)`` that Newton (:mod:`fem.newton`) and the path-following strategy
(:mod:`fem.pathfollowing`) solve, DOLFINx ``NonlinearProblem`` style.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import skfem
from skfem.helpers import dot

from fem.assembly import Assembler
from fem.mesh import make_basis
from fem.options import check_options, option
from fem.state import State, assemble_stiffness, evaluate_state, form_tangent

__all__ = ["Problem", "NonlinearProblem", "biaxial_problem", "PLATENS", "LoadingOptions"]

PLATENS = ("smooth", "rough")


@dataclass(frozen=True, kw_only=True)
class LoadingOptions:
    """The ``[loading]`` table of a case: the confining pressure σ3 on the free sides, the
    platens, and the axial strain targets visited in turn from 0 (ranges and units in the
    metadata, :mod:`fem.options`)."""

    confining_pressure: float = option(low=0.0, high=1e12, unit="Pa")
    platens: str = "smooth"  # one of PLATENS
    axial_strain: tuple = option(low=-1.0, high=1.0,
                                 unit="(each target; negative in compression)")

    def __post_init__(self):
        if self.platens not in PLATENS:
            raise ValueError(f"platens = {self.platens!r} is not one of {PLATENS}")
        check_options(self)


@dataclass
class Problem:
    assembler: Assembler
    dirichlet_dofs: np.ndarray  # (nD,) int, constrained DOFs
    dirichlet_rate: np.ndarray  # (nD,) [m per unit load]
    external_force: np.ndarray  # (n_dofs,) [N/m], independent of the load
    reaction_dofs: np.ndarray  # (nR,) int, DOFs whose reactions are summed
    dirichlet_base: np.ndarray | None = None  # (nD,) [m], prescribed at load 0
    info: dict = field(default_factory=dict)  # geometry etc. for reports

    def __post_init__(self):
        n = self.assembler.n_dofs
        self.dirichlet_dofs = np.asarray(self.dirichlet_dofs, dtype=np.int64)
        self.dirichlet_rate = np.asarray(self.dirichlet_rate, dtype=np.float64)
        if self.dirichlet_base is None:
            self.dirichlet_base = np.zeros_like(self.dirichlet_rate)
        if self.dirichlet_rate.shape != self.dirichlet_dofs.shape:
            raise ValueError("dirichlet_rate must have one value per dirichlet dof")
        if np.unique(self.dirichlet_dofs).size != self.dirichlet_dofs.size:
            raise ValueError("dirichlet_dofs contains duplicates")
        if np.asarray(self.external_force).shape != (n,):
            raise ValueError(f"external_force must have shape ({n},)")
        self.free_dofs = np.setdiff1d(np.arange(n), self.dirichlet_dofs)
        self._mass_lu = None  # LU of M_ff = (∫BᵀB dΩ)_ff, see stress_residual

    @property
    def n_points(self) -> int:
        return self.assembler.n_points

    @property
    def area(self) -> float:
        """Ω [m²] per unit thickness: the sum of the quadrature weights."""
        return float(np.sum(self.assembler.weights))

    def stress_residual(self, residual: np.ndarray) -> float:
        """The stress-equivalent norm of a nodal force vector [Pa]: ``sqrt(R_fᵀ M_ff⁻¹ R_f / Ω)``.

        ``residual`` (n_dofs,) [N/m]; only its free DOFs enter. ``M = ∫ BᵀB dΩ`` is the
        stiffness of a unit Voigt modulus, so ``τ = B M_ff⁻¹ R_f`` is the smallest
        (L2) compatible stress field whose nodal forces are ``R_f`` and the norm is its
        RMS over the specimen. Independent of the mesh: a stress noise of RMS s per Gauss
        point gives about the same figure on any refinement (tests/fem/test_residual_measure.py),
        where the Euclidean nodal norm falls with h. ``M_ff`` is factorised once.
        """
        r = np.asarray(residual, dtype=np.float64)[self.free_dofs]
        if self._mass_lu is None:
            import scipy.sparse.linalg as spla
            eye = np.broadcast_to(np.eye(3), (self.assembler.n_points, 3, 3))
            M = self.assembler.stiffness(eye).tocsc()[self.free_dofs][:, self.free_dofs]
            self._mass_lu = spla.splu(M)
        if not np.all(np.isfinite(r)):
            return float("nan")
        value = float(r @ self._mass_lu.solve(r)) / self.area
        return float(np.sqrt(max(value, 0.0)))

    def dirichlet_values(self, load: float) -> np.ndarray:
        return self.dirichlet_base + load * self.dirichlet_rate

    def reaction(self, internal_force: np.ndarray) -> float:
        """Σ (f_int − f_ext) over ``reaction_dofs`` [N/m]: the force the support exerts."""
        return float(np.sum((internal_force - self.external_force)[self.reaction_dofs]))


class NonlinearProblem:
    """``R(u)`` and ``K(u)`` of ``problem`` with ``material`` (DOLFINx ``NonlinearProblem``
    style). :meth:`evaluate` is F: the material at ``u``, residual only for a material that
    forms its tangent later (:mod:`fem.material`), as a :class:`fem.state.State`;
    :meth:`residual` the vector Newton drives to zero (n_dofs,) [N/m] and :meth:`merit` its
    norm on the free DOFs; :meth:`jacobian` the stiffness of a state whose tangent
    :meth:`form_tangent` formed. ``regularization``: None, or a term with ``force(u)``
    [N/m] and ``matrix`` added to R and K (:class:`fem.acceleration.Viscous`); the states
    keep the true out-of-balance force. ``evaluations`` and ``tangents`` count the
    material evaluations and tangent formings asked of it."""

    def __init__(self, problem: Problem, material, regularization=None):
        self.problem = problem
        self.material = material
        self.regularization = regularization
        self.evaluations = 0
        self.tangents = 0

    def evaluate(self, u: np.ndarray) -> State:
        self.evaluations += 1
        return evaluate_state(self.problem, self.material, u, tangent=False)

    def residual(self, state: State) -> np.ndarray:
        r = state.internal_force - self.problem.external_force
        return r if self.regularization is None else r + self.regularization.force(state.u)

    def merit(self, state: State) -> float:
        if self.regularization is None:
            return state.residual_norm
        return float(np.linalg.norm(self.residual(state)[self.problem.free_dofs]))

    def form_tangent(self, state: State) -> float:
        """Form the tangent of ``state`` (the material's last evaluation); seconds."""
        self.tangents += 1
        return form_tangent(self.material, state)

    def jacobian(self, state: State, reference: State | None = None):
        """The stiffness of ``state``'s formed tangent (secant-corrected towards
        ``reference`` when given), plus the regularization's matrix."""
        K = assemble_stiffness(self.problem, state, reference)
        return K if self.regularization is None else K + self.regularization.matrix


def pressure_force(basis, mesh, boundaries, pressure: float) -> np.ndarray:
    """Dead load of a normal pressure (positive in compression) on named boundaries."""
    facets = np.concatenate([mesh.boundaries[name] for name in boundaries])
    fbasis = skfem.FacetBasis(mesh, basis.elem, facets=facets, intorder=4)

    @skfem.LinearForm
    def traction(v, w):
        return -pressure * dot(v, w.n)

    return skfem.asm(traction, fbasis)


def biaxial_problem(mesh, element: str = "Q1", confining_pressure: float = 0.0,
                    platens: str = "smooth") -> Problem:
    """Biaxial (plane-strain compression) specimen on ``mesh``.

    The mesh needs boundaries ``bottom``, ``top``, ``left``, ``right`` (bottom and top
    horizontal). Bottom platen fixed vertically, top platen displaced vertically by
    ``load · height`` (so ``load`` is the axial strain, negative in compression); lateral
    confining pressure σ3 = ``confining_pressure`` [Pa] ≥ 0 as a traction on left/right.
    ``platens = "rough"``: no horizontal motion on either platen; ``"smooth"``: free, with
    the bottom-left node pinned horizontally.
    """
    if platens not in PLATENS:
        raise ValueError(f"platens = {platens!r} is not one of {PLATENS}")
    if not (np.isfinite(confining_pressure) and confining_pressure >= 0):
        raise ValueError(
            f"confining_pressure = {confining_pressure!r} is outside the valid range [0, inf)"
        )
    missing = [b for b in ("bottom", "top", "left", "right") if b not in (mesh.boundaries or {})]
    if missing:
        raise ValueError(f"mesh lacks the named boundaries {missing}")
    basis = make_basis(mesh, element)
    assembler = Assembler(basis)
    y_bottom = mesh.p[1, mesh.facets[:, mesh.boundaries["bottom"]]].mean()
    y_top = mesh.p[1, mesh.facets[:, mesh.boundaries["top"]]].mean()
    height = y_top - y_bottom
    bottom, top = basis.get_dofs("bottom"), basis.get_dofs("top")
    fixed = [bottom.all("u^2")]
    if platens == "rough":
        fixed += [bottom.all("u^1"), top.all("u^1")]
    else:
        corner = np.argmin((mesh.p[0] - mesh.p[0].min()) ** 2 + (mesh.p[1] - y_bottom) ** 2)
        fixed.append(np.array([basis.nodal_dofs[0, corner]]))
    fixed = np.concatenate(fixed)
    top_y = top.all("u^2")
    dofs = np.concatenate([fixed, top_y])
    rate = np.concatenate([np.zeros(fixed.size), np.full(top_y.size, height)])
    f_ext = pressure_force(basis, mesh, ("left", "right"), confining_pressure)
    width = mesh.p[0].max() - mesh.p[0].min()
    info = {"width": float(width), "height": float(height), "element": element,
            "platens": platens, "confining_pressure": float(confining_pressure)}
    return Problem(assembler, dofs, rate, f_ext, top_y, info=info)

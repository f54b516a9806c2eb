"""Local second-gradient regularisation of the macro problem (Chambon, Caillerie &
Matsushima 2001; the element of Matsushima, Chambon & Caillerie 2002).

The continuum
-------------
Besides the displacement ``u`` the body carries a microkinematic gradient ``v_ij``
(4 components in 2D, the full gradient, rotation included), tied to ``∂u_i/∂x_j`` by a
Lagrange multiplier field ``λ_ij`` [Pa]. The internal virtual work is

    ∫ σ(ε(u)) : ε(δu) dΩ  +  ∫ D ∇v ⋮ ∇δv dΩ  +  ∫ δλ : (∇u − v) + λ : (∇δu − δv) dΩ,

    + ∫ α (∇u − v) : (∇δu − δv) dΩ,

the first term the classical material (any :class:`fem.material.MaterialPoints`: elastic,
softening, staircase, REV, untouched), the second an elastic second-gradient law with one
modulus ``D`` [N] (double stress ``Σ_ijk = D ∂v_ij/∂x_k``), the third the constraint and
the fourth its penalty (an augmented Lagrangian, α [Pa]).
Where the constraint holds, ``v = ∇u`` and the second-gradient energy is
``½ D |∇∇u|²``: an internal length ``ℓ = sqrt(D / G)`` against a modulus ``G`` of the
classical law. A homogeneous field (``∇u`` constant) has ``∇v = 0`` and ``λ = 0``: the
classical solution, whatever ``D`` (the patch test).

The element
-----------
``u`` on the quadratic element of the classical problem (Q2 or T6, its quadrature rule for
σ), ``v`` on the linear element of the same mesh (Q1 or P1, continuous, 4 components) and
``λ`` constant per element (4 components): Matsushima's element with the 9-node Q2 in
place of the 8-node serendipity quad. The second-gradient and constraint integrals use the
rule exact for them on straight cells (2×2 Gauss on quads, the degree-2 rule on
triangles: ``∇u`` of Q2 is at most cubic per direction and linear for T6, ``v`` bilinear,
``λ`` constant).

How Newton sees it
------------------
The extra terms are exact quadratic forms of the unknowns, so they enter as *pseudo
points*: a Gauss point of the second-gradient rule carries, per component k = (i, j),

- a gradient point with "strain" ``(∂v_k/∂x, ∂v_k/∂y, 0)``, "stress" ``D`` times it and
  tangent ``diag(D, D, 0)``;
- a constraint point with "strain" ``(λ_k, g_k = ∂u_i/∂x_j − v_k, 0)``, "stress"
  ``(g_k, λ_k + α g_k, 0)`` and tangent ``[[0, 1, 0], [1, α, 0], [0, 0, 0]]`` (energy
  ``λ_k g_k + ½ α g_k²``).

:class:`SecondGradientAssembler` maps the extended unknowns to the classical points
followed by these pseudo points (``strain``, ``internal_force = Σ w Bᵀ s``,
``stiffness = Σ w Bᵀ T B``) and :class:`SecondGradientPoints` evaluates the classical
material on the first ``n_classical`` rows and the linear law on the rest. So
:func:`fem.newton.newton_solve` and :func:`fem.stepping.run_steps` run unchanged: the
residual is the exact one of the mixed problem and the tangent its exact derivative
(the classical tangent plus constant second-gradient and constraint blocks). A secant
correction of the tangent leaves the pseudo points as they are (their secant is their
tangent); the viscous strategy's ``K0`` includes the constant blocks, which keeps the
constraint and the double-stress balance exact at its solutions.

Unknowns and units: ``U = (u, v̂, λ̂)``, u first in the classical numbering (so the
classical Dirichlet, reaction and output DOFs are unchanged), then ``v̂ = L v`` [m] and
``λ̂ = (L / E) λ`` [m] with ``L`` the mean element size and ``E`` a modulus of the
classical law (``multiplier_scale``): every unknown is a length and every residual row a
force per thickness [N/m], so the Euclidean norms Newton tests are dimensionally
consistent and the saddle-point blocks are of the order of the elastic stiffness. The
auxiliary rows are linear: after any full Newton correction they vanish to round-off, so
the stress-equivalent residual (:meth:`SecondGradientProblem.stress_residual`) is the
classical one of the displacement rows.

Why the penalty: with ``λ`` constant per element the constraint ties only the element
*mean* of ``∇u`` to ``v``; the zero-mean variation of ``∇u`` inside an element (linear for
Q2 in the layer's direction) is then resisted by the classical tangent alone, which is
negative where the law softens, so the band collapses into that mode: measured on the
softening layer of ``cases/mesh_study.py`` without α, a loading zone of 1.74 h on meshes
of 20, 40 and 80 rows (8.7, 4.4, 2.2 mm against the closed form's 30 mm). The penalty
gives that mode the stiffness α + (classical tangent) and changes nothing else: its
virtual work vanishes wherever ``v = ∇u`` pointwise, so a field of the continuum (``v =
∇u``) solves the penalised equations as it solves the unpenalised ones, the patch test
stays exact and ``λ`` keeps its meaning. α must exceed the softening modulus: measured on
the same layer (H = 8 MPa), α = 12 MPa still gives 18.9/24.4/27.2 mm, α = 0.12, 1.2 and
12 GPa give 30.8–29.8, 30.9–30.0 and 30.9–30.0 mm. :func:`regularize` takes α = the
multiplier scale by default (the P-wave modulus λ + 2μ of an elastic or damage law).

Boundary conditions: none on ``v`` or ``λ`` (zero double traction on the whole boundary,
the natural condition).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import skfem
from skfem.quadrature import get_quadrature

from fem.assembly import Assembler
from fem.material import Status, forms_tangent_later
from fem.problem import Problem

__all__ = ["SecondGradientAssembler", "SecondGradientPoints", "SecondGradientProblem",
           "regularize", "band_width_closed_form", "REGULARIZATION_KINDS"]

REGULARIZATION_KINDS = ("second_gradient",)
_N_COMP = 4  # v_ij, λ_ij: (i, j) = (1,1), (1,2), (2,1), (2,2)
_COMPONENTS = ((0, 0), (0, 1), (1, 0), (1, 1))
# per SG quadrature point: 4 gradient points then 4 constraint points
_PER_QP = 2 * _N_COMP
_LINEAR = {skfem.ElementQuad2: (skfem.ElementQuad1, 3), skfem.ElementTriP2: (skfem.ElementTriP1, 2)}


def band_width_closed_form(modulus: float, softening_modulus: float,
                           unloading_modulus: float) -> float:
    """Width [m] of the loading zone of a 1D second-gradient softening layer.

    The shear layer ``τ(γ) − D γ'' = T`` with a linear softening ``dτ = −H dγ`` where it
    loads and an elastic unloading ``dτ = G dγ`` outside: the rate ``dγ`` is
    ``−dT/H + A cos(k x)`` in the band (``k = sqrt(H/D)``) and decays as
    ``exp(−sqrt(G/D)|x|)`` outside; ``dγ`` vanishes at the band edges (the loading/unloading
    boundary of a rate-independent law) and ``dγ'`` is continuous there, so
    ``tan(k w / 2) = −sqrt(H/G)`` with ``k w / 2`` in (π/2, π):
    ``w = 2 sqrt(D/H) (π − arctan sqrt(H/G))`` (→ ``2π sqrt(D/H)`` for H ≪ G).
    ``modulus`` D [N], ``softening_modulus`` H > 0 [Pa], ``unloading_modulus`` G > 0 [Pa].
    """
    D, H, G = float(modulus), float(softening_modulus), float(unloading_modulus)
    if not (D > 0 and H > 0 and G > 0 and np.isfinite(D * H * G)):
        raise ValueError("modulus, softening_modulus and unloading_modulus must be > 0")
    return 2.0 * np.sqrt(D / H) * (np.pi - np.arctan(np.sqrt(H / G)))


def _linear_partner(basis):
    """(scalar linear element class, quadrature order) of the quadratic ``basis``."""
    elem = basis.elem
    inner = getattr(elem, "elem", None)
    for quad, partner in _LINEAR.items():
        if type(inner) is quad:
            return partner
    name = type(inner if inner is not None else elem).__name__
    raise ValueError(f"the second-gradient regularisation needs a quadratic displacement "
                     f"element (Q2 or T6), got {name}")


class _Block:
    """Points of one rule: ``B`` (nel, npts, 3, nloc) [1/m or -], ``w`` (nel, npts) [m²],
    ``dofs`` (nel, nloc) global unknowns."""

    def __init__(self, B, w, dofs):
        self.B = np.ascontiguousarray(B, dtype=np.float64)
        self.w = np.ascontiguousarray(w, dtype=np.float64)
        self.dofs = np.ascontiguousarray(dofs, dtype=np.int64)
        self.Bw = self.B * self.w[:, :, None, None]
        self.n_points = self.w.size


class SecondGradientAssembler:
    """The operators of the mixed problem on ``U = (u, v̂, λ̂)`` (module docstring).

    Same interface as :class:`fem.assembly.Assembler` (``strain``, ``internal_force``,
    ``stiffness``, ``element_average``, ``n_dofs``, ``n_points``, ``weights``, ``basis``),
    with ``n_points = n_classical + n_pseudo``: rows ``[0, n_classical)`` are the classical
    Gauss points in their order (``g = e·nqp + q``), the rest the pseudo points
    (``n_classical + (e·nq + q)·8 + m``: m < 4 gradient, m ≥ 4 constraint of component
    ``m mod 4``). ``element_average`` and ``weights`` are the classical ones (the output
    writer's cell fields). ``pseudo_tangent(D)`` is the (n_pseudo, 3, 3) tangent of the
    linear law.
    """

    def __init__(self, classical: Assembler, multiplier_scale: float,
                 length_scale: float | None = None):
        self.classical = classical
        self.basis = classical.basis
        mesh = self.basis.mesh
        linear_cls, order = _linear_partner(self.basis)
        refdom = linear_cls.refdom
        rule = get_quadrature(refdom, order)
        quad_u = skfem.Basis(mesh, self.basis.elem, quadrature=rule)
        quad_v = skfem.Basis(mesh, linear_cls(), quadrature=rule)
        if not np.array_equal(quad_u.element_dofs, self.basis.element_dofs):
            raise RuntimeError("second gradient: the displacement numbering differs between "
                               "the two rules")
        nel = mesh.t.shape[1]
        self.n_elements = nel
        self.n_classical = classical.n_points
        self.n_u = classical.n_dofs
        self.n_v = quad_v.N  # scalar linear DOFs per component
        if length_scale is None:
            length_scale = float(np.sqrt(np.sum(classical.weights) / nel))
        if not (np.isfinite(multiplier_scale) and multiplier_scale > 0):
            raise ValueError(f"multiplier_scale = {multiplier_scale!r} is outside the valid "
                             f"range (0, inf) Pa")
        self.length_scale = L = float(length_scale)
        self.multiplier_scale = E = float(multiplier_scale)
        self.n_dofs = self.n_u + _N_COMP * self.n_v + _N_COMP * nel
        # local unknowns of an element: u (nbu), v̂ components (4 × nbv), λ̂ (4)
        nbu = len(quad_u.basis)
        nbv = len(quad_v.basis)
        v_dofs = [self.n_u + k * self.n_v + quad_v.element_dofs.T for k in range(_N_COMP)]
        lam_dofs = [self.n_u + _N_COMP * self.n_v + k * nel + np.arange(nel)[:, None]
                    for k in range(_N_COMP)]
        dofs = np.concatenate([quad_u.element_dofs.T] + v_dofs + lam_dofs, axis=1)
        nloc = dofs.shape[1]
        off_v = nbu
        off_l = nbu + _N_COMP * nbv
        nq = rule[1].size
        grad_u = np.stack([quad_u.basis[i][0].grad for i in range(nbu)], axis=-1)
        # grad_u[c, d, e, q, i] = ∂(u_c of shape i)/∂x_d
        val_v = np.stack([quad_v.basis[i][0].value for i in range(nbv)], axis=-1)  # (e,q,i)
        grad_v = np.stack([quad_v.basis[i][0].grad for i in range(nbv)], axis=-1)  # (d,e,q,i)
        B = np.zeros((nel, nq, _PER_QP, 3, nloc))
        for k, (i, j) in enumerate(_COMPONENTS):
            cols_v = slice(off_v + k * nbv, off_v + (k + 1) * nbv)
            # gradient point: (∂v_k/∂x, ∂v_k/∂y), v_k = v̂_k / L
            B[:, :, k, 0, cols_v] = grad_v[0] / L
            B[:, :, k, 1, cols_v] = grad_v[1] / L
            # constraint point: (λ_k, ∂u_i/∂x_j − v_k), λ_k = (E/L) λ̂_k
            B[:, :, _N_COMP + k, 0, off_l + k] = E / L
            B[:, :, _N_COMP + k, 1, :nbu] = grad_u[i, j]
            B[:, :, _N_COMP + k, 1, cols_v] = -val_v / L
        w = np.repeat(np.asarray(quad_v.dx, dtype=np.float64)[:, :, None], _PER_QP, axis=2)
        self._pseudo = _Block(B.reshape(nel, nq * _PER_QP, 3, nloc),
                              w.reshape(nel, nq * _PER_QP), dofs)
        self.n_pseudo = self._pseudo.n_points
        self.n_points = self.n_classical + self.n_pseudo
        self._classical_block = _Block(classical.B, classical.weights,
                                       classical.element_dofs)
        self.weights = classical.weights
        self.pseudo_rule = rule
        # one CSR pattern for both blocks
        keys, sizes = [], []
        for blk in (self._classical_block, self._pseudo):
            n = blk.dofs.shape[1]
            rows = np.repeat(blk.dofs, n, axis=1).ravel()
            cols = np.tile(blk.dofs, (1, n)).ravel()
            keys.append(rows * self.n_dofs + cols)
            sizes.append(rows.size)
        unique, self._scatter = np.unique(np.concatenate(keys), return_inverse=True)
        self._indices = (unique % self.n_dofs).astype(np.int32)
        self._indptr = np.searchsorted(unique // self.n_dofs,
                                       np.arange(self.n_dofs + 1)).astype(np.int32)

    # -- the pseudo points' law -------------------------------------------------------
    def pseudo_tangent(self, modulus: float, penalty: float = 0.0) -> np.ndarray:
        """(n_pseudo, 3, 3): ``diag(D, D, 0)`` at gradient points [N]; at constraint points
        ``[[0, 1, 0], [1, α, 0], [0, 0, 0]]`` (energy ``λ g + ½ α g²``, α = ``penalty``
        [Pa])."""
        per = np.zeros((_PER_QP, 3, 3))
        per[:_N_COMP, 0, 0] = per[:_N_COMP, 1, 1] = float(modulus)
        per[_N_COMP:, 0, 1] = per[_N_COMP:, 1, 0] = 1.0
        per[_N_COMP:, 1, 1] = float(penalty)
        return np.tile(per, (self.n_pseudo // _PER_QP, 1, 1))

    # -- the Assembler interface ----------------------------------------------------
    def _check(self, name, array, shape):
        array = np.asarray(array, dtype=np.float64)
        if array.shape != shape:
            raise ValueError(f"{name} has shape {array.shape}, expected {shape}")
        return array

    def _split(self, rows):
        return rows[:self.n_classical], rows[self.n_classical:]

    def strain(self, u: np.ndarray) -> np.ndarray:
        """(n_points, 3): the classical Voigt strain, then the pseudo points' "strains"."""
        u = self._check("u", u, (self.n_dofs,))
        out = []
        for blk in (self._classical_block, self._pseudo):
            out.append(np.einsum("eqai,ei->eqa", blk.B, u[blk.dofs]).reshape(-1, 3))
        return np.concatenate(out)

    def internal_force(self, stress: np.ndarray) -> np.ndarray:
        """Σ w Bᵀ s (n_dofs,) [N/m] over the classical and the pseudo points."""
        stress = self._check("stress", stress, (self.n_points, 3))
        f = np.zeros(self.n_dofs)
        for blk, s in zip((self._classical_block, self._pseudo), self._split(stress)):
            s = s.reshape(blk.w.shape + (3,))
            f_e = np.einsum("eqai,eqa->ei", blk.Bw, s)
            f += np.bincount(blk.dofs.ravel(), weights=f_e.ravel(), minlength=self.n_dofs)
        return f

    def stiffness(self, tangent: np.ndarray) -> sp.csr_matrix:
        """Σ w Bᵀ T B (n_dofs, n_dofs) CSR from ``tangent`` (n_points, 3, 3)."""
        tangent = self._check("tangent", tangent, (self.n_points, 3, 3))
        parts = []
        for blk, c in zip((self._classical_block, self._pseudo), self._split(tangent)):
            c = c.reshape(blk.w.shape + (3, 3))
            cb = np.einsum("eqab,eqbj->eqaj", c, blk.B)
            parts.append(np.einsum("eqai,eqaj->eij", blk.Bw, cb).ravel())
        data = np.bincount(self._scatter, weights=np.concatenate(parts),
                           minlength=self._indices.size)
        return sp.csr_matrix((data, self._indices, self._indptr),
                             shape=(self.n_dofs, self.n_dofs))

    def element_average(self, values: np.ndarray) -> np.ndarray:
        """The classical points' volume-weighted mean per element: (n_points or
        n_classical, ...) -> (nel, ...); the pseudo points are left out."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape[0] not in (self.n_points, self.n_classical):
            raise ValueError(f"values have {values.shape[0]} rows, expected {self.n_points} "
                             f"or {self.n_classical}")
        return self.classical.element_average(values[:self.n_classical])

    # -- views of a solution --------------------------------------------------------
    def relaxed_gradient(self, U: np.ndarray) -> np.ndarray:
        """(4, n_v) nodal ``v_ij`` [-], components (11, 12, 21, 22) (v = v̂ / L)."""
        U = self._check("U", U, (self.n_dofs,))
        return U[self.n_u:self.n_u + _N_COMP * self.n_v].reshape(_N_COMP, self.n_v) / \
            self.length_scale

    def multipliers(self, U: np.ndarray) -> np.ndarray:
        """(4, nel) ``λ_ij`` [Pa] per element (λ = (E/L) λ̂)."""
        U = self._check("U", U, (self.n_dofs,))
        start = self.n_u + _N_COMP * self.n_v
        return U[start:].reshape(_N_COMP, self.n_elements) * \
            (self.multiplier_scale / self.length_scale)


class SecondGradientPoints:
    """The classical material on the first ``n_classical`` points, the linear
    second-gradient and constraint law on the pseudo points (:class:`SecondGradientAssembler`).

    Stateless beyond the classical material: ``commit``, ``state_dict``,
    ``load_state_dict``, ``suggested_step_factor`` and the REV farm's checkpoint and
    ``close`` are the classical material's. ``form_tangent`` and ``initial_tangent``
    exist iff the classical material has them. Diagnostics are the classical ones padded
    with NaN on the pseudo points (the output writer averages the classical rows only).
    """

    _FORWARDED = ("save_checkpoint", "load_checkpoint", "close", "describe_status", "farm",
                  "params", "tangents_formed", "rev_calls", "last_diagnostics",
                  "flagged_points")

    def __init__(self, classical, modulus: float, pseudo_tangent: np.ndarray):
        if not (np.isfinite(modulus) and modulus > 0):
            raise ValueError(f"modulus = {modulus!r} is outside the valid range (0, inf) N")
        self.classical = classical
        self.modulus = float(modulus)
        self.n_classical = int(classical.n_points)
        self._pseudo_tangent = np.asarray(pseudo_tangent, dtype=np.float64)
        self.n_pseudo = self._pseudo_tangent.shape[0]
        self.n_points = self.n_classical + self.n_pseudo
        if forms_tangent_later(classical):
            self.form_tangent = self._form_tangent
        if callable(getattr(classical, "initial_tangent", None)):
            self.initial_tangent = self._initial_tangent

    def __getattr__(self, name):
        if name in SecondGradientPoints._FORWARDED:
            return getattr(self.__dict__["classical"], name)
        raise AttributeError(name)

    @property
    def suggested_step_factor(self) -> float:
        return float(getattr(self.classical, "suggested_step_factor", 1.0))

    def _pad(self, diagnostics: dict) -> dict:
        pad = np.full(self.n_pseudo, np.nan)
        return {k: np.concatenate([np.asarray(v, dtype=np.float64), pad])
                for k, v in diagnostics.items()}

    def _pseudo_response(self, strain):
        s = np.einsum("gab,gb->ga", self._pseudo_tangent, strain)
        return s, np.where(np.all(np.isfinite(strain), axis=1), Status.OK,
                           Status.NOT_FINITE).astype(np.int64)

    def evaluate(self, strain, tangent: bool = True):
        strain = np.asarray(strain, dtype=np.float64)
        if strain.shape != (self.n_points, 3):
            raise ValueError(f"strain has shape {strain.shape}, expected ({self.n_points}, 3)")
        cl = strain[:self.n_classical]
        if forms_tangent_later(self.classical) and not tangent:
            response = self.classical.evaluate(cl, tangent=False)
        else:
            response = self.classical.evaluate(cl)
        stress, tan, status, diagnostics = response
        s_p, st_p = self._pseudo_response(strain[self.n_classical:])
        return (np.concatenate([np.asarray(stress, dtype=np.float64), s_p]),
                np.concatenate([np.asarray(tan, dtype=np.float64), self._pseudo_tangent]),
                np.concatenate([np.asarray(status).astype(np.int64), st_p]),
                self._pad(diagnostics))

    def _form_tangent(self):
        tan, status, diagnostics = self.classical.form_tangent()
        return (np.concatenate([np.asarray(tan, dtype=np.float64), self._pseudo_tangent]),
                np.concatenate([np.asarray(status).astype(np.int64),
                                np.zeros(self.n_pseudo, dtype=np.int64)]),
                self._pad(diagnostics))

    def _initial_tangent(self):
        return np.concatenate([np.asarray(self.classical.initial_tangent(), dtype=np.float64),
                               self._pseudo_tangent])

    def initial_stress(self) -> np.ndarray:
        return np.concatenate([np.asarray(self.classical.initial_stress(), dtype=np.float64),
                               np.zeros((self.n_pseudo, 3))])

    def commit(self) -> None:
        self.classical.commit()

    def state_dict(self) -> dict:
        return self.classical.state_dict()

    def load_state_dict(self, state) -> None:
        self.classical.load_state_dict(state)


@dataclass
class SecondGradientProblem(Problem):
    """A :class:`fem.problem.Problem` on ``U = (u, v̂, λ̂)``: the classical problem's
    Dirichlet, reaction and external-force DOFs (u first, same numbering), nothing
    prescribed on v̂ or λ̂. ``n_points`` is the classical material's point count (what a
    checkpoint or a run summary counts); ``assembler.n_points`` counts the pseudo points
    too."""

    classical: Problem | None = None
    modulus: float = 0.0

    @property
    def n_points(self) -> int:
        return self.classical.n_points

    @property
    def area(self) -> float:
        return self.classical.area

    def stress_residual(self, residual: np.ndarray) -> float:
        """The classical stress-equivalent norm [Pa] of the displacement rows of
        ``residual`` (n_dofs,) (:meth:`fem.problem.Problem.stress_residual`); the
        auxiliary rows are linear and vanish after every full correction (module
        docstring)."""
        r = np.asarray(residual, dtype=np.float64)
        return self.classical.stress_residual(r[:self.classical.assembler.n_dofs])


def regularize(problem: Problem, material, modulus: float,
               multiplier_scale: float | None = None, penalty: float | None = None):
    """``(SecondGradientProblem, SecondGradientPoints)`` of ``problem`` (Q2 or T6
    displacement) and its classical ``material`` with the second-gradient modulus D =
    ``modulus`` [N].

    ``multiplier_scale`` [Pa]: the E of ``λ̂ = (L/E) λ``; by default the mean of
    ``(C11 + C22)/2`` of ``material.initial_tangent()`` if it has one, else of the
    tangent of its first evaluation at zero strain (an MPI REV farm: give it, the
    driver does). ``penalty`` α [Pa] (module docstring): by default ``multiplier_scale``.
    """
    if isinstance(modulus, bool) or not (np.isfinite(modulus) and modulus > 0):
        raise ValueError(f"modulus = {modulus!r} is outside the valid range (0, inf) N")
    if multiplier_scale is None:
        if callable(getattr(material, "initial_tangent", None)):
            tangent = np.asarray(material.initial_tangent())
        else:
            _, tangent, _, _ = material.evaluate(np.zeros((material.n_points, 3)))
        multiplier_scale = float(np.mean(0.5 * (tangent[:, 0, 0] + tangent[:, 1, 1])))
        if not (np.isfinite(multiplier_scale) and multiplier_scale > 0):
            multiplier_scale = 1.0
    asm = SecondGradientAssembler(problem.assembler, multiplier_scale)
    n_extra = asm.n_dofs - asm.n_u
    sg = SecondGradientProblem(
        asm, problem.dirichlet_dofs, problem.dirichlet_rate,
        np.concatenate([problem.external_force, np.zeros(n_extra)]), problem.reaction_dofs,
        dirichlet_base=problem.dirichlet_base,
        info={**problem.info, "regularization": "second_gradient",
              "second_gradient_modulus": float(modulus)},
        classical=problem, modulus=float(modulus))
    penalty = multiplier_scale if penalty is None else float(penalty)
    points = SecondGradientPoints(material, modulus, asm.pseudo_tangent(modulus, penalty))
    return sg, points

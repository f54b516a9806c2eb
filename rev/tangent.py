"""Tangent operators of an REV: dσ = C·dε as 6×6 matrices, from the current contact network.

Every function here is a pure function of an :class:`rev.Assembly` (read only: no array of
the assembly is written, no history advanced).

Voigt convention (3D): strain (εxx, εyy, εzz, γyz, γxz, γxy) with ENGINEERING shear
γ = 2ε; stress (σxx, σyy, σzz, σyz, σxz, σxy) — the symmetric part of the Love–Weber
stress, tension positive, SI [Pa]. ``C6[a, b] = ∂σ_a/∂e_b``. With engineering shear in the
columns the minor-symmetric 4th-order tensor is simply ``C_ijkl = C6[v(ij), v(kl)]``, v
the Voigt index of (ij). The plane-strain 3×3 of the FE side is rows/columns
(xx, yy, xy) of C6 (:func:`coupling.voigt.tangent6_to_plane`, the one place of that
convention). The switch between the operators is :attr:`rev.point.RevParams.tangent`.

Kinematics shared by both operators (the same as :mod:`rev.forces`): for an interaction
(i, j) with branch vector d (i → j, minimum image), n = d/|d|, lever arms
r_i' = (|d| + r_i − r_j)/2, r_j' = (|d| − r_i + r_j)/2 (= r − overlap/2 for a contact,
r + gap/2 for a bond), the relative displacement of j's contact point w.r.t. i's is

    Δ = u_j − u_i + E·d − (r_i' θ_i + r_j' θ_j) × n,

and the force on i grows as dF_i = k·Δ with the interaction's 3×3 stiffness k. The stress
increment is V·dσ = Σ dF_i ⊗ d, whose symmetric part is ∂W/∂e with W = ½ Σ Δ·kΔ; so the
6×6 E-block of the assembled stiffness is V·C_affine, and the condensed operator is its
Schur complement after equilibrium of the particles (forces and torques).

Interaction stiffnesses k (a contact's from its contact law at its overlap:
:func:`rev.contact.pair_stiffness` with the law's kn, kt, μ·kn, :func:`rev.contact.tangent_terms`;
constants Kn, Kt for the linear law):

* contact, sticking: kn n⊗n + kt (I − n⊗n) (full tangent-plane projector);
* contact, sliding (condensed with ``include_sliding``: the contacts the Coulomb cap held
  at the last step when the caller passes that mask, else those with |Ft| ≥ μ·Fn up to
  1e-12 relative; with ``cone_band`` also those within that fraction of their cone):
  kn n⊗n + kt (I − n⊗n − s⊗s), s = Ft/|Ft| the slip direction — no tangential stiffness
  along the slip — and, with ``coulomb_coupling``, the Mohr–Coulomb coupling −μ·kn s⊗n of
  the consistent Coulomb tangent (the cap μ·Fn follows the overlap), which makes k
  non-symmetric; the condensation handles that. The coupling is on by default, here
  (:class:`TangentOptions`) as in :class:`rev.point.RevParams` (``coulomb_coupling =
  True``, which also passes ``cone_band = sliding_band = 0.1``). A contact with μ·Fn = 0
  (μ = 0) has no tangential stiffness at all;
* intact bond (mode −1, bonds active): (1 − D)(kn_coh n⊗n + kt_coh (I − n⊗n)), in
  parallel with the contact of the same pair if they touch;
* bond whose damage is growing (condensed with ``include_damage``): the consistent tangent
  of the damage law along a loading direction, see :func:`rev.interactions._bond_k`.

Geometric (initial-stress) terms — the rotation of n and of the carried tangential force
with the branch vector, the change of d in Σ F ⊗ d, the change of volume — are omitted.
They are of relative size σ/C (≈ 20 MPa / 15–35 GPa ≈ 0.1 % for the default scene);
without them the condensed operator already matches central finite differences of
``rev.deform`` to 0.25–0.36 % per plane-strain column on the bonded 150-sphere REV
(tests/rev/test_tangent.py), so no improvement could be shown; leaving them out
keeps the sticking operators symmetric.

No contact network: when an assembly has no contact and no intact bond (a dilute gas, all
bonds broken), both operators raise :class:`NoContactNetwork` (a ``ValueError``) with a
message saying so; a caller turns that into a Gauss-point status.

Where the parts are: the interactions and their 3×3 stiffnesses in :mod:`rev.interactions`,
K in 6×6 particle blocks in :mod:`rev.blocks`, the direct solve (exact minimum-degree
ordering, supernodes, multifrontal block LU with E carried in every front, SuperLU as the
fallback) in :mod:`rev.multifrontal`, the iterative one (D-ILU-preconditioned block
GMRES) in :mod:`rev.krylov`; this module holds the operators and their options.

Cost (bench/tangent.md, ``python -m bench.tangent``): the condensation is most of an
REV call, and the last front of the multifrontal LU (the dense clique the ordering ends
on: ≈ 94 particles at N = 300, 280 at N = 1000) most of the condensation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from .blocks import (affine_block, assemble_blocks, drop_dofs, pair_index, particle_graph,
                     strain_operator)
from .interactions import SURFACE_TOL, NoContactNetwork, interactions
from .krylov import gmres
from .multifrontal import regularised, schur_complement

__all__ = ["NoContactNetwork", "TangentOptions", "SOLVERS", "affine_tangent", "affine_norm",
           "condensed_tangent", "condensed_tangent_and_affine_norm", "iterative_schur"]


#: the solvers of K_uu X = K_uE (:attr:`TangentOptions.solver`)
SOLVERS = ("direct", "iterative")
#: the iterative solver (``TangentOptions(solver="iterative")``): default relative
#: residual, and the GMRES iterations after which the direct path answers instead
ITERATIVE_TOL = 1e-4
ITERATIVE_MAX_IT = 200


def _check(name, value, ok, valid):
    if not ok:
        raise ValueError(f"TangentOptions.{name} = {value!r} is out of range: valid is {valid}")


def _real(v) -> bool:
    """A finite real number (not a bool)."""
    return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and math.isfinite(v))


@dataclass(frozen=True)
class TangentOptions:
    """How :func:`condensed_tangent` forms K and solves the condensation; every field is
    checked on construction (a ValueError naming it and its valid range).

    The defaults are :class:`rev.point.RevParams`' where it has the option
    (``coulomb_coupling``, ``solver`` and ``tol`` as ``tangent_solver`` and
    ``tangent_tol``); ``cone_band`` is 0 here (the standard sliding test), RevParams'
    ``sliding_band`` (0.1) is what :func:`rev.point.form_tangent` passes."""

    #: sliding contacts lose kt along their slip (else every contact sticks)
    include_sliding: bool = True
    #: damaging bonds get the consistent damage tangent (else every bond its secant)
    include_damage: bool = True
    #: without a ``damaging`` mask, the bonds with G_D > −damage_surface_tol are damaging
    damage_surface_tol: float = SURFACE_TOL
    #: also sliding: the contacts within this fraction of their Coulomb cone, in [0, 1)
    cone_band: float = 0.0
    #: sliding contacts gain the Mohr–Coulomb coupling −μ·kn s⊗n (k non-symmetric)
    coulomb_coupling: bool = True
    #: how K_uu X = K_uE is solved, one of :data:`SOLVERS`
    solver: str = "direct"
    #: the iterative solver's relative residual, in (0, 1)
    tol: float = ITERATIVE_TOL
    #: the iterative solver's Voigt columns (distinct, in 0..5; None: all six)
    columns: tuple[int, ...] | None = None

    def __post_init__(self):
        for name in ("include_sliding", "include_damage", "coulomb_coupling"):
            v = getattr(self, name)
            _check(name, v, isinstance(v, (bool, np.bool_)), "true or false")
            object.__setattr__(self, name, bool(v))
        v = self.damage_surface_tol
        _check("damage_surface_tol", v, _real(v) and v >= 0, "a finite number >= 0")
        v = self.cone_band
        _check("cone_band", v, _real(v) and 0 <= v < 1, "in [0, 1)")
        _check("solver", self.solver, isinstance(self.solver, str) and self.solver in SOLVERS,
               f"one of {SOLVERS}")
        v = self.tol
        _check("tol", v, _real(v) and 0 < v < 1, "in (0, 1)")
        if self.columns is not None:
            try:
                cols = tuple(self.columns)
            except TypeError:
                cols = None
            ok = cols is not None and all(
                isinstance(c, (int, np.integer)) and not isinstance(c, (bool, np.bool_))
                and 0 <= c <= 5 for c in cols) and len(set(cols)) == len(cols)
            _check("columns", self.columns, ok, "None or distinct integers in 0..5")
            object.__setattr__(self, "columns", tuple(int(c) for c in cols))


class Blocks(NamedTuple):
    """The REV stiffness in 6×6 particle blocks (:func:`rev.blocks.assemble_blocks`), with
    its distinct interacting pairs and, where asked, the affine norm."""

    diag: np.ndarray          # (N,6,6) a diagonal block per particle
    k_ab: np.ndarray          # (P,6,6) rows of pair_a, columns of pair_b
    k_ba: np.ndarray          # (P,6,6) rows of pair_b, columns of pair_a
    k_ue: np.ndarray          # (N,6,6) rows u, columns E
    k_eu: np.ndarray          # (N,6,6) rows E, columns u
    k_ee: np.ndarray          # (6,6)
    pair_a: np.ndarray        # (P,) pair_a <= pair_b
    pair_b: np.ndarray        # (P,)
    #: :func:`affine_norm` of the asked columns from the same geometry pass, None where
    #: not asked or where it would raise NoContactNetwork
    affine_norm: float | None



def affine_tangent(assembly) -> np.ndarray:
    """Affine (Kruyt / Voigt-bound) tangent, (6,6) [Pa]:

        C_ijkl = (1/V) Σ_c [kn n_i d_j n_k d_l + kt (δ_ik − n_i n_k) d_j d_l]
               + (1/V) Σ_bonds (1 − D)[kn_coh n_i d_j n_k d_l + kt_coh (δ_ik − n_i n_k) d_j d_l],

    symmetrised over (ij) and (kl), in Voigt form (engineering shear columns). Every
    contact counts as sticking (full tangent-plane projector), bonds with their secant
    (1 − D); no particle relaxation: an upper bound of the condensed operator for a
    sticking network. Raises :class:`NoContactNetwork` without contacts and bonds.
    """
    B, k = _affine_terms(assembly)
    return np.einsum("mka,mkl,mlb->ab", B, k, B) / assembly.volume


def _affine_terms(a):
    """B_E (M,3,6) and k (M,3,3) of every interaction as the affine tangent counts it."""
    _, _, d, _, _, _, k = interactions(a)
    return strain_operator(d), k


def affine_norm(assembly, columns=None) -> float:
    """Frobenius norm of :func:`affine_tangent` (of its principal block of the Voigt
    ``columns`` — those rows and columns — when given), by one numba pass over the
    interactions that forms only that block (:func:`rev.blocks.affine_block`): the same value to
    round-off, not bitwise. For a comparison with the norm of a condensed tangent
    (:func:`rev.point.form_tangent`'s check of the refined sliding branch, on every call
    of the default scene)."""
    _, _, d, _, _, _, k = interactions(assembly)
    return _affine_norm_of(d, k, assembly.volume, columns)


def _affine_norm_of(d, k, volume, columns):
    """:func:`affine_norm` from the branch vectors d (M,3) and stiffnesses k (M,3,3)."""
    cols = np.arange(6) if columns is None else np.arange(6)[np.asarray(columns, np.int64)]
    C = affine_block(np.ascontiguousarray(d), np.ascontiguousarray(k), cols)
    return float(np.sqrt(np.sum(C * C))) / volume


def condensed_tangent(assembly, options: TangentOptions | None = None, *, damaging=None,
                      sliding=None) -> np.ndarray:
    """Non-affine tangent by static condensation of the REV stiffness, (6,6) [Pa].

    Unknowns: translations u_i and small rotations θ_i of every particle and the macro
    strain E (Voigt, engineering shear). K = Σ Bᵀ k B over contacts and intact bonds
    (see the module doc for Δ = B·q and the stiffnesses k; ``options``, a
    :class:`TangentOptions` (None: its defaults), selects the branches and the solver:
    ``include_sliding`` and ``include_damage`` the plastic sliding and the consistent
    damage tangents, otherwise every contact sticks and every bond has its secant
    (1 − D)·K; ``damaging``: bool per bond (all ``n_bonds``), the bonds whose χ grew
    during the call that produced the state — they get the damage tangent; without it,
    the bonds with G_D > −``damage_surface_tol`` do; ``sliding``: bool per Verlet pair of
    the assembly (``pair_i.size``), the contacts whose tangential force the Coulomb cap
    hit — they get the sliding stiffness; without it, those with |Ft| ≥ μ·Fn do). The
    particles are brought to equilibrium at fixed E:

        C = (K_EE − K_Eu K_uu⁻¹ K_uE) / V.

    Singular DOFs: DOFs with a zero diagonal (rattlers, spins without any tangential
    stiffness) are dropped; the translation of the best-connected particle is pinned
    (global translation); the remaining zero-energy modes (floating clusters, free
    spins about n of two-contact particles) are handled by adding REGULARISATION × its
    own diagonal to each DOF of K_uu (:data:`rev.multifrontal.REGULARISATION`) — their
    right-hand sides vanish, so C is unaffected to O(REGULARISATION).

    ``solver = "direct"``: K is assembled in 6×6 particle blocks straight from the
    interaction list (:func:`rev.blocks.assemble_blocks`) and the Schur complement on E
    formed by the multifrontal block LU of :func:`rev.multifrontal.schur_complement`
    (minimum-degree ordering, E kept in every front; its backward error checked, SuperLU
    with partial pivoting where it is not small, then larger regularisations).

    ``solver = "iterative"``: K_uu X = K_uE is solved for the Voigt ``columns`` only
    (all six when None) by D-ILU-preconditioned GMRES (:mod:`rev.krylov`) to the
    relative residual ``tol``; the other columns of C are zero. Where GMRES does not
    converge in :data:`ITERATIVE_MAX_IT` iterations, the direct path above answers
    (all six columns). C differs from the direct one by ≈ 0.1·tol relative on most
    states, up to ≈ 2·tol where K_uu is ill-conditioned (``bench/tangent.md``).

    Symmetric for a sticking network with secant bonds; non-symmetric with damaging
    bonds or the Coulomb coupling of sliding contacts. Raises :class:`NoContactNetwork` without contacts and bonds, and
    ``numpy.linalg.LinAlgError`` when K_uu cannot be factorised.
    """
    return _condensed(assembly, _options(options), damaging, sliding, False)[0]


def condensed_tangent_and_affine_norm(assembly, options: TangentOptions | None = None, *,
                                      damaging=None, sliding=None, norm_columns=None):
    """(:func:`condensed_tangent` (``options``, ``damaging``, ``sliding``),
    :func:`affine_norm` (``columns = norm_columns``)): the same bits as the two calls, the
    interactions' geometry formed once (the refined sliding branch's check,
    :func:`rev.point.form_tangent`, needs both on every call). The norm is None where
    :func:`affine_norm` would raise :class:`NoContactNetwork` (no contact and no bond with
    a secant stiffness)."""
    return _condensed(assembly, _options(options), damaging, sliding, norm_columns)


_DEFAULT_OPTIONS = TangentOptions()


def _options(options):
    """``options``, or the defaults for None; anything else is a TypeError."""
    if options is None:
        return _DEFAULT_OPTIONS
    if not isinstance(options, TangentOptions):
        raise TypeError(f"options must be a TangentOptions or None, got {type(options).__name__}")
    return options


def _blocks(a, options: TangentOptions, damaging=None, sliding=None,
            affine_columns=False) -> Blocks:
    """The REV stiffness in 6×6 blocks with its pairs (:class:`Blocks`); unless
    ``affine_columns`` is False, :func:`affine_norm` (``columns=affine_columns``) from the
    same geometry pass as its ``affine_norm`` (else None)."""
    lists = interactions(a, options, damaging=damaging, sliding=sliding,
                         with_affine=affine_columns is not False)
    i, j, d, n, ri, rj, k = lists[:7]
    anorm = None
    if affine_columns is not False and lists[7] is not None:
        anorm = _affine_norm_of(lists[7], lists[8], a.volume, affine_columns)
    N = a.n_particles
    i = i.astype(np.int64, copy=False)
    j = j.astype(np.int64, copy=False)
    pair_a, pair_b, pair_of = pair_index(i, j, N)
    blocks = assemble_blocks(i, j, np.ascontiguousarray(d), np.ascontiguousarray(n), ri,
                             rj, np.ascontiguousarray(k), pair_of, N, pair_a.size)
    return Blocks(*blocks, pair_a, pair_b, anorm)


def _condensed(a, options: TangentOptions, damaging, sliding, affine_columns):
    """(C6, the affine norm of :func:`_blocks`'s ``affine_columns`` or None)."""
    b = _blocks(a, options, damaging, sliding, affine_columns)
    diag, k_ab, k_ba, k_ue, k_eu, k_ee = b.diag, b.k_ab, b.k_ba, b.k_ue, b.k_eu, b.k_ee
    pair_a, pair_b, anorm = b.pair_a, b.pair_b, b.affine_norm
    d = np.diagonal(diag, axis1=1, axis2=2)                     # (N,6)
    scale = np.max(np.abs(d), axis=0)                           # per DOF kind
    live = np.abs(d) > 1e-12 * scale[None, :]
    pin = int(np.argmax(d[:, :3].sum(axis=1)))
    live[pin, :3] = False
    if not live.any():
        return k_ee / a.volume, anorm
    drop_dofs(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b)
    if options.solver == "iterative":
        cols = np.arange(6) if options.columns is None else np.asarray(options.columns,
                                                                        np.int64)
        schur = iterative_schur(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, cols,
                                options.tol)
        if schur is not None:
            c6 = np.zeros((6, 6))
            c6[:, cols] = (k_ee[:, cols] + schur) / a.volume
            return c6, anorm
    schur = schur_complement(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b)
    return (k_ee + schur) / a.volume, anorm


def iterative_schur(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, cols, tol):
    """−K_Eu X (6, len(cols)) with K_uu X = K_uE[:, cols] by :func:`rev.krylov.gmres`
    (K_uu regularised as the direct path's first try), or None where it did not converge."""
    N = live.shape[0]
    ptr, nbr, pair, first = particle_graph(pair_a, pair_b, N)
    dreg = regularised(live, diag, 1.0)
    B = np.ascontiguousarray(k_ue[:, :, cols].transpose(2, 0, 1))       # (m, N, 6)
    X, _, ok = gmres(dreg, k_ab, k_ba, pair_a, pair_b, ptr, nbr, pair, first, B,
                     float(tol), ITERATIVE_MAX_IT)
    if not ok or not np.all(np.isfinite(X)):
        return None
    return _relaxation(k_eu, X)


@njit(cache=True)
def _relaxation(k_eu, X):
    """−K_Eu·X (6, m) for X (m, N, 6): the relaxation term of the Schur complement."""
    m = X.shape[0]
    S = np.zeros((6, m))
    for c in range(m):
        for p in range(X.shape[1]):
            for a_ in range(6):
                s_ = 0.0
                for b in range(6):
                    s_ += k_eu[p, a_, b] * X[c, p, b]
                S[a_, c] -= s_
    return S

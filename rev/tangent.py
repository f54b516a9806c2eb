"""Tangent operators of an REV: dσ = C·dε as 6×6 matrices, from the current contact network.

Every function here is a pure function of an :class:`rev.Assembly` (read only: no array of
the assembly is written, no history advanced).

Voigt convention (3D): strain (εxx, εyy, εzz, γyz, γxz, γxy) with ENGINEERING shear
γ = 2ε; stress (σxx, σyy, σzz, σyz, σxz, σxy) — the symmetric part of the Love–Weber
stress, tension positive, SI [Pa]. ``C6[a, b] = ∂σ_a/∂e_b``. With engineering shear in the
columns the minor-symmetric 4th-order tensor is simply ``C_ijkl = C6[v(ij), v(kl)]``
(:func:`voigt6_to_tensor`). The plane-strain 3×3 of the FE side is rows/columns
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
  non-symmetric; the condensation handles that. :class:`rev.point.RevParams` turns the
  coupling on by default (``coulomb_coupling = True``, ``sliding_band = 0.1``); the
  functions here default to the symmetric form. A contact with μ·Fn = 0 (μ = 0) has no
  tangential stiffness at all;
* intact bond (mode −1, bonds active): (1 − D)(kn_coh n⊗n + kt_coh (I − n⊗n)), in
  parallel with the contact of the same pair if they touch;
* bond whose damage is growing (condensed with ``include_damage``): the consistent tangent
  of the damage law along a loading direction, see :func:`bond_stiffness`.

Geometric (initial-stress) terms — the rotation of n and of the carried tangential force
with the branch vector, the change of d in Σ F ⊗ d, the change of volume — are omitted.
They are of relative size σ/C (≈ 20 MPa / 15–35 GPa ≈ 0.1 % for the default scene);
without them the condensed operator already matches central finite differences of
``rev.deform`` to 0.25–0.36 % per plane-strain column on the bonded 150-sphere REV
(tests/coupling/test_tangent.py), so no improvement could be shown; leaving them out
keeps the sticking operators symmetric.

No contact network: when an assembly has no contact and no intact bond (a dilute gas, all
bonds broken), both operators raise :class:`NoContactNetwork` (a ``ValueError``) with a
message saying so; a caller turns that into a Gauss-point status.

Cost (bench/tangent.md, ``python -m rev.bench_tangent``): the condensation is most of an
REV call. K is assembled in 6×6 particle blocks straight from the interaction list
(numba), the particles are ordered by exact minimum degree on the particle graph, and a
multifrontal block LU eliminates them with the strain E carried in every front, so the
6×6 Schur complement is what the roots leave — no separate solve. Its dense kernels are
LAPACK/BLAS on one thread; the last front (the dense clique the ordering ends on: ≈ 94
particles at N = 300, 280 at N = 1000) dominates.
"""
from __future__ import annotations

import inspect

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit
from numba.typed import List

from .contact import law_params, pair_stiffness, tangent_terms
from .krylov import gmres
from .neighbors import cell_list_pairs, transfer_history

__all__ = ["NoContactNetwork", "affine_tangent", "affine_norm", "condensed_tangent",
           "condensed_tangent_and_affine_norm",
           "voigt6_to_tensor", "bond_stiffness", "VOIGT_PAIRS"]

#: (i, j) tensor indices of the six 3D Voigt components (xx, yy, zz, yz, xz, xy)
VOIGT_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))

#: a bond is "on its damage surface" (damage grows under further loading) when
#: G_D(δn, |δt|, χ) > −SURFACE_TOL. Relaxation after a damaging increment leaves the
#: damaged bonds slightly inside their surface (measured: G ≈ −3e-4 … −3e-3 on the
#: bonded 150-sphere REV after εxx = 0.4 %), and a strain increment of 1e-5 moves G by
#: ≈ ε·d/δn0 ≈ 2.4e-3 in the default scene: 1e-2 counts as "loading" the bonds that a
#: Newton increment of a few 1e-5 would bring back onto their surface.
SURFACE_TOL = 1e-2
#: Tikhonov-like regularisation of K_uu, relative to each DOF's own diagonal entry; it
#: only touches zero-energy modes (floating clusters, free spins), whose right-hand
#: sides vanish, so its effect on C is O(REGULARISATION).
REGULARISATION = 1e-12
#: the iterative solver (``condensed_tangent(solver="iterative")``): default relative
#: residual, and the GMRES iterations after which the direct path answers instead
ITERATIVE_TOL = 1e-4
ITERATIVE_MAX_IT = 200


class NoContactNetwork(ValueError):
    """The REV has no contact and no intact bond: it carries no stress, no tangent."""


# --------------------------------------------------------------------------- geometry
def _branch(a, i, j):
    """Branch vectors d (M,3) from i to j (minimum image), |d| (M,)."""
    ds = a.pos[j] - a.pos[i]
    ds -= np.floor(ds + 0.5)
    d = ds @ a.h.T
    return d, np.sqrt(np.einsum("mk,mk->m", d, d))


def _pairs(a):
    """Verlet pairs and their tangential histories, as :func:`rev.diagnostics.evaluate_forces`
    sees them (a fresh list for a never-stepped assembly); never writes ``a``."""
    if a.needs_list:
        skin = a.dynamics.skin * a.particles.radius_mean
        pi, pj = cell_list_pairs(a.pos, a.radius, a.h, skin)
        tang = transfer_history(a.pair_i, a.pair_j, a.tang, pi, pj)
        return pi, pj, tang
    return a.pair_i, a.pair_j, a.tang


@njit(cache=True)
def _contact_stiffness(pi, pj, d, dist, tang, radius, sliding, use_mask, law, cone_band,
                       coulomb_coupling, refine):
    """The touching Verlet pairs and their stiffnesses, in the list's order: (i, j (M,),
    d, n (M,3), ri, rj (M,), k (M,3,3), k_affine (M,3,3): the sticking stiffness the
    affine tangent counts), each k the contact law's :func:`rev.contact.pair_stiffness`
    at the pair's overlap (``law`` the law's ``Params``). ``refine``: the sliding contacts
    (the Coulomb cap's mask ``sliding`` per Verlet pair where ``use_mask``, else |t| ≥ μFn;
    also those within ``cone_band`` of their cone) lose kt along their tangential force
    and, with ``coulomb_coupling``, gain −μ·kn s⊗n; a contact without normal force (μ = 0)
    keeps kn n⊗n only."""
    P = pi.shape[0]
    M = 0
    for q in range(P):
        if dist[q] < radius[pi[q]] + radius[pj[q]]:
            M += 1
    ii = np.empty(M, np.int64)
    jj = np.empty(M, np.int64)
    dd = np.empty((M, 3))
    nv = np.empty((M, 3))
    ri = np.empty(M)
    rj = np.empty(M)
    k = np.empty((M, 3, 3))
    ka = np.empty((M, 3, 3))
    m = 0
    for q in range(P):
        a = pi[q]
        b = pj[q]
        rsum = radius[a] + radius[b]
        r = dist[q]
        if not r < rsum:
            continue
        ii[m] = a
        jj[m] = b
        for c in range(3):
            dd[m, c] = d[q, c]
            nv[m, c] = d[q, c] / r
        n0 = nv[m, 0]
        n1 = nv[m, 1]
        n2 = nv[m, 2]
        kn, kt, mu_kn, fmax = tangent_terms(law, rsum - r, radius[a], radius[b])
        pair_stiffness(ka, m, n0, n1, n2, kn, kt, False, 0.0, 0.0, 0.0, mu_kn, False, False)
        slide = False
        s0 = s1 = s2 = 0.0
        if refine:
            t0 = tang[q, 0]
            t1 = tang[q, 1]
            t2c = tang[q, 2]
            # |t|² summed as numpy's einsum('mk,mk->m') sums three terms (numpy 2.4):
            # (t0² + t2²) + t1², the order of the sliding test's reference
            t2 = (t0 * t0 + t2c * t2c) + t1 * t1
            if use_mask:
                slide = sliding[q] and fmax > 0.0 and t2 > 0.0
            else:
                slide = t2 >= fmax * fmax * (1.0 - 1e-12) and fmax > 0.0
            if cone_band > 0.0:
                g = fmax * (1.0 - cone_band)
                slide = slide or (t2 >= g * g and fmax > 0.0 and t2 > 0.0)
            if slide:
                st = np.sqrt(t2)
                s0 = t0 / st   # the sliding direction
                s1 = t1 / st
                s2 = t2c / st
        pair_stiffness(k, m, n0, n1, n2, kn, kt, slide, s0, s1, s2, mu_kn,
                       coulomb_coupling, refine and fmax <= 0.0)
        ri[m] = 0.5 * (r + radius[a] - radius[b])
        rj[m] = 0.5 * (r - radius[a] + radius[b])
        m += 1
    return ii, jj, dd, nv, ri, rj, k, ka


def _interactions(a, *, affine, include_sliding, include_damage, surface_tol=SURFACE_TOL,
                  damaging=None, sliding=None, cone_band=0.0, coulomb_coupling=False,
                  with_affine=False):
    """All interactions with their stiffness: i, j (M,), d, n (M,3), lever arms ri, rj (M,),
    k (M,3,3) (dF_i = k·Δ). Contacts first, then intact bonds. ``sliding``: bool per
    Verlet pair of ``a`` (the contacts the Coulomb cap hit), replacing the |t| ≥ μFn test.
    ``with_affine``: two more, d and k of the interactions as ``affine=True`` lists them
    (the same bits), from the same geometry pass."""
    out = []
    aff = []
    pi, pj, tang = _pairs(a)
    if sliding is not None:
        sliding = np.asarray(sliding, bool).reshape(-1)
        if a.needs_list or sliding.shape != a.pair_i.shape:
            raise ValueError(f"sliding has {sliding.size} entries for the "
                             f"{0 if a.needs_list else a.pair_i.size} Verlet pairs of the "
                             "assembly (a mask needs the assembly's own, current pair list)")
    if pi.size:
        d, dist = _branch(a, pi, pj)
        use_mask = sliding is not None
        i, j, d, n, ri, rj, k, k_aff = _contact_stiffness(
            pi.astype(np.int64, copy=False), pj.astype(np.int64, copy=False), d, dist,
            np.ascontiguousarray(tang),
            a.radius, sliding if use_mask else np.zeros(1, np.bool_), use_mask,
            law_params(a), float(cone_band), bool(coulomb_coupling),
            bool(not affine and include_sliding))
        if i.size:
            if with_affine:
                aff.append((d, k_aff))
            out.append((i, j, d, n, ri, rj, k))
    b = a.bonds
    if b.active and a.n_bonds:
        alive = np.flatnonzero(a.bond_mode < 0)
        if alive.size:
            i, j = a.bond_i[alive], a.bond_j[alive]
            d, dist = _branch(a, i, j)
            use_mask = damaging is not None
            if use_mask:
                damaging = np.asarray(damaging, bool)
                if damaging.shape != (a.n_bonds,):
                    raise ValueError(f"damaging has {damaging.size} entries for the "
                                     f"{a.n_bonds} bonds of the assembly")
            got = _bond_stiffnesses(
                i.astype(np.int64, copy=False), j.astype(np.int64, copy=False), d, dist,
                a.bond_ref[alive], a.bond_disp[alive], a.bond_chi[alive],
                a.bond_damage[alive],
                damaging[alive] if use_mask else np.zeros(1, np.bool_),
                use_mask, a.radius, *_bond_constants(b), bool((not affine) and include_damage),
                float(surface_tol), bool(with_affine))
            out.append(got[:7])
            if with_affine:
                aff.append(got[7:])
    if not out or sum(x[0].size for x in out) == 0:
        raise NoContactNetwork(_NO_NETWORK)
    lists = tuple(np.concatenate([x[m] for x in out]) for m in range(7))
    if not with_affine:
        return lists
    if not aff or sum(x[0].shape[0] for x in aff) == 0:
        return lists + (None, None)   # affine=True would raise NoContactNetwork
    return lists + tuple(np.concatenate([x[m] for x in aff]) for m in range(2))


_NO_NETWORK = ("REV tangent: the assembly has no contact and no intact bond (a dilute gas or "
               "every bond broken) — there is no contact network to give a tangent")


def bond_stiffness(n, opening, disp, chi, damage, bonds, *, consistent=True,
                   surface_tol=SURFACE_TOL, damaging=None):
    """3×3 stiffnesses (B,3,3) of intact bonds, dF_i = k·Δ (Δ: relative displacement of
    j's contact point w.r.t. i's; F_i the bond force on i).

    Secant/unloading: (1 − D)·K, K = kn_coh n⊗n + kt_coh (I − n⊗n).

    ``consistent``: for a bond whose damage is growing with χ* > 1 — the bonds of the
    mask ``damaging`` when it is given (exact: :func:`rev.respond` passes the bonds whose
    χ grew during the call), else those on their current damage surface,
    G_D(δn, |δt|, χ) > −surface_tol (a heuristic in units of G, kept for a state without
    a call history) — the consistent tangent of F = (1 − D(χ(δ)))·K·δ for a
    loading increment (one that raises χ; an unloading increment sees the secant):
    with a = δn/δn0, b = |δt|/δt0, G = a/χ + (b/χ)^α − 1 = 0 kept on the surface,

        ∂G/∂δn = 1/(χ δn0),  ∂G/∂|δt| = α (b/χ)^α / |δt|,
        ∂G/∂χ  = −(a/χ + α (b/χ)^α)/χ = −(1 + (α − 1)(b/χ)^α)/χ  (< 0 on the surface),
        dχ = g·Δ,  g = −(∂G/∂δn · n + ∂G/∂|δt| · t̂) / (∂G/∂χ),  t̂ = δt/|δt|,

    (dδn = n·Δ, d|δt| = t̂·Δ), and D = (χ − 1)/(χ* − 1), so

        k = (1 − D)·K − (1/(χ* − 1)) · (K·δ) ⊗ g,   K·δ = kn_coh δn n + kt_coh δt.

    Non-symmetric in general. The brittle law (χ* = 1) has no continuous tangent at the
    surface (the bond breaks on the next loading increment): the secant is returned.
    Geometric terms (rotation of n) are not included.
    """
    n = np.ascontiguousarray(np.asarray(n, float).reshape(-1, 3))
    B = n.shape[0]

    def per_bond(x):                        # a scalar stands for every bond, as before
        return np.ascontiguousarray(np.broadcast_to(np.asarray(x, float).reshape(-1), (B,)))

    disp = np.ascontiguousarray(np.broadcast_to(np.asarray(disp, float).reshape(-1, 3),
                                                (B, 3)))
    opening, chi, damage = per_bond(opening), per_bond(chi), per_bond(damage)
    use_mask = damaging is not None
    if use_mask:
        on = np.asarray(damaging, bool).reshape(-1)
        if on.shape != chi.shape:
            raise ValueError(f"damaging has {on.size} entries for {chi.size} bonds")
    else:
        on = np.zeros(B, np.bool_)
    return _bond_ks(n, opening, disp, chi, damage, on, use_mask, *_bond_constants(bonds),
                    bool(consistent), float(surface_tol))


@njit(cache=True)
def _bond_ks(n, opening, disp, chi, damage, on, use_mask, kn, kt, dn0, dt0, alpha, chi_star,
             consistent, surface_tol):
    """:func:`bond_stiffness`'s loop over the bonds (:func:`_bond_k`)."""
    k = np.empty((n.shape[0], 3, 3))
    ks = np.empty((3, 3))
    for b in range(n.shape[0]):
        _bond_k(n[b, 0], n[b, 1], n[b, 2], opening[b], disp[b, 0], disp[b, 1], disp[b, 2],
                chi[b], damage[b], on[b], use_mask, kn, kt, dn0, dt0, alpha, chi_star,
                consistent, surface_tol, k[b], ks)
    return k


def _bond_constants(bonds):
    """(kn, kt, δn0, δt0, α, χ*) of BondParams as floats, :func:`_bond_k`'s order."""
    return (float(bonds.kn), float(bonds.kt), float(bonds.delta_n0), float(bonds.delta_t0),
            float(bonds.alpha), float(bonds.chi_star))


@njit(cache=True, inline="always")
def _pow(x, alpha):
    """x**α as the replaced array code's ``array ** α`` gave it on this project's
    machine (α ≥ 1): numpy's power loop squares for an exponent of 2.0 (pow can differ
    in the last bit) and otherwise calls the C library's pow, as this does. (On a CPU
    with AVX512 numpy's loop calls SVML's pow instead: there the replaced code's bits
    could differ from these in the last place.)"""
    if alpha == 2.0:
        return x * x
    return x ** alpha


@njit(cache=True)
def _bond_k(nx, ny, nz, opening, u0, u1, u2, chi, damage, damaging, use_mask, kn, kt, dn0,
            dt0, alpha, chi_star, consistent, surface_tol, k, ks):
    """One bond's :func:`bond_stiffness` into k (3,3), its secant (1 − D)·K into ks
    (3,3): the operations, and their order, of the array expressions this replaced (the
    same bits; |δt|² summed as numpy 2.4's einsum sums three terms, (u0² + u2²) + u1²).
    ``damaging`` (with ``use_mask``): this bond's entry of the mask; without the mask the
    damage-surface test G_D > −surface_tol decides."""
    nv = (nx, ny, nz)
    uv = (u0, u1, u2)
    keep = 1.0 - damage
    for x in range(3):
        for y in range(3):
            nn = nv[x] * nv[y]
            K = kn * nn + kt * ((1.0 if x == y else 0.0) - nn)
            ks[x, y] = keep * K
            k[x, y] = ks[x, y]
    if not (consistent and chi_star > 1.0):
        return
    ut = np.sqrt((u0 * u0 + u2 * u2) + u1 * u1)
    aa = opening / dn0
    bb = ut / dt0
    chi = max(chi, 1.0)
    pw = _pow(bb / chi, alpha)
    if use_mask:
        on = damaging
    else:
        on = aa / chi + pw - 1.0 > -surface_tol
    if not on:
        return
    g_chi = -(aa / chi + alpha * pw) / chi
    g_dn = 1.0 / (chi * dn0)
    if ut > 0.0:
        that = (u0 / ut, u1 / ut, u2 / ut)
        g_ut = alpha * pw / ut
    else:
        that = (0.0, 0.0, 0.0)
        g_ut = 0.0
    c = chi_star - 1.0
    for x in range(3):
        f_el = kn * opening * nv[x] + kt * uv[x]
        for y in range(3):
            grad = -(g_dn * nv[y] + g_ut * that[y]) / g_chi
            k[x, y] -= f_el * grad / c


@njit(cache=True, inline="always")
def _any_nonzero(k):
    """Whether a 3×3 stiffness has an entry that is not 0 (a NaN counts, as in
    ``np.any(k != 0.0)``)."""
    for x in range(3):
        for y in range(3):
            if k[x, y] != 0.0:
                return True
    return False


@njit(cache=True)
def _bond_stiffnesses(bi, bj, d, dist, ref, disp, chi, damage, damaging, use_mask, radius,
                      kn, kt, dn0, dt0, alpha, chi_star, consistent, surface_tol, with_secant):
    """The intact bonds (bi, bj with their branch vectors d, |d|) and their stiffnesses in
    one pass, as :func:`_interactions` lists them: (i, j, d, n, ri, rj, k) of the bonds
    whose k is not all zero, and (d, ks) of those whose secant ks is not (with
    ``with_secant``, else empty) — each entry formed as by the array code this replaced."""
    B = bi.shape[0]
    ii = np.empty(B, np.int64)
    jj = np.empty(B, np.int64)
    dd = np.empty((B, 3))
    nv = np.empty((B, 3))
    ri = np.empty(B)
    rj = np.empty(B)
    k = np.empty((B, 3, 3))
    ds = np.empty((B, 3) if with_secant else (0, 3))
    ks = np.empty((B, 3, 3) if with_secant else (0, 3, 3))
    kb = np.empty((3, 3))
    kbs = np.empty((3, 3))
    m = 0
    ms = 0
    for b in range(B):
        r = dist[b]
        n0 = d[b, 0] / r
        n1 = d[b, 1] / r
        n2 = d[b, 2] / r
        _bond_k(n0, n1, n2, r - ref[b], disp[b, 0], disp[b, 1], disp[b, 2], chi[b],
                damage[b], use_mask and damaging[b], use_mask, kn, kt, dn0, dt0, alpha,
                chi_star, consistent, surface_tol, kb, kbs)
        if _any_nonzero(kb):
            a_ = bi[b]
            c_ = bj[b]
            ii[m] = a_
            jj[m] = c_
            for x in range(3):
                dd[m, x] = d[b, x]
                for y in range(3):
                    k[m, x, y] = kb[x, y]
            nv[m, 0] = n0
            nv[m, 1] = n1
            nv[m, 2] = n2
            ri[m] = 0.5 * (r + radius[a_] - radius[c_])
            rj[m] = 0.5 * (r - radius[a_] + radius[c_])
            m += 1
        if with_secant and _any_nonzero(kbs):
            for x in range(3):
                ds[ms, x] = d[b, x]
                for y in range(3):
                    ks[ms, x, y] = kbs[x, y]
            ms += 1
    return (ii[:m], jj[:m], dd[:m], nv[:m], ri[:m], rj[:m], k[:m], ds[:ms], ks[:ms])


# ----------------------------------------------------------------------- assembly
def _strain_operator(d):
    """B_E (M,3,6): E·d as a function of the Voigt strain (engineering shear)."""
    m = d.shape[0]
    B = np.zeros((m, 3, 6))
    B[:, 0, 0] = d[:, 0]
    B[:, 1, 1] = d[:, 1]
    B[:, 2, 2] = d[:, 2]
    B[:, 1, 3] = 0.5 * d[:, 2]   # γyz
    B[:, 2, 3] = 0.5 * d[:, 1]
    B[:, 0, 4] = 0.5 * d[:, 2]   # γxz
    B[:, 2, 4] = 0.5 * d[:, 0]
    B[:, 0, 5] = 0.5 * d[:, 1]   # γxy
    B[:, 1, 5] = 0.5 * d[:, 0]
    return B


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
    _, _, d, _, _, _, k = _interactions(a, affine=True, include_sliding=False,
                                        include_damage=False)
    return _strain_operator(d), k


def affine_norm(assembly, columns=None) -> float:
    """Frobenius norm of :func:`affine_tangent` (of its principal block of the Voigt
    ``columns`` — those rows and columns — when given), by one numba pass over the
    interactions that forms only that block (:func:`_affine_block`): the same value to
    round-off, not bitwise. For a comparison with the norm of a condensed tangent
    (:func:`rev.point.form_tangent`'s check of the refined sliding branch, on every call
    of the default scene)."""
    _, _, d, _, _, _, k = _interactions(assembly, affine=True, include_sliding=False,
                                        include_damage=False)
    return _affine_norm_of(d, k, assembly.volume, columns)


def _affine_norm_of(d, k, volume, columns):
    """:func:`affine_norm` from the branch vectors d (M,3) and stiffnesses k (M,3,3)."""
    cols = np.arange(6) if columns is None else np.arange(6)[np.asarray(columns, np.int64)]
    C = _affine_block(np.ascontiguousarray(d), np.ascontiguousarray(k), cols)
    return float(np.sqrt(np.sum(C * C))) / volume


@njit(cache=True)
def _affine_block(d, k, cols):
    """Σ B_Eᵀ k B_E over the interactions, rows and columns ``cols`` of the Voigt strain
    (B_E of :func:`_strain_operator`; its nonzeros as :func:`_assemble_blocks` forms
    them)."""
    nc = cols.shape[0]
    C = np.zeros((nc, nc))
    v0 = np.zeros(18)
    v1 = np.zeros(18)
    kB = np.empty((3, 6))
    loc = np.empty((6, 6))
    for m in range(d.shape[0]):
        _strain_columns(d[m, 0], d[m, 1], d[m, 2], v0, v1)
        _btkb(k[m], v0, v1, 12, 6, kB, loc)      # the six strain columns, then the block
        for a_ in range(nc):
            for q in range(nc):
                C[a_, q] += loc[cols[a_], cols[q]]
    return C


# ------------------------------------------------------------- block assembly (numba)
# The stiffness is kept in 6×6 blocks per particle ([u_p, θ_p]): a diagonal block per
# particle, two blocks per interacting pair (rows a cols b, rows b cols a; a < b), and the
# coupling blocks with the strain E (rows u cols E, rows E cols u). Summation runs in the
# order of the interaction list: the same bits every call.
#: the structure of B (3×18): column c has its nonzeros in rows _B_ROW0[c] and, where
#: _B_ROW1[c] ≥ 0, _B_ROW1[c] (ascending) — translations one, rotations two, the strain
#: columns (xx, yy, zz) one and (yz, xz, xy) two
_B_ROW0 = np.array([0, 1, 2, 1, 0, 0] * 3, np.int64)
_B_ROW1 = np.array([-1, -1, -1, 2, 2, 1] * 3, np.int64)


@njit(cache=True, inline="always")
def _strain_columns(d0, d1, d2, v0, v1):
    """B's strain columns 12–17 (Voigt xx, yy, zz, yz, xz, xy; E·d, engineering shear)
    as their nonzeros: v0[c] = B[_B_ROW0[c], c], v1[c] = B[_B_ROW1[c], c]."""
    v0[12] = d0
    v0[13] = d1
    v0[14] = d2
    v0[15] = 0.5 * d2        # B[1, 15]
    v1[15] = 0.5 * d1        # B[2, 15]
    v0[16] = 0.5 * d2        # B[0, 16]
    v1[16] = 0.5 * d0        # B[2, 16]
    v0[17] = 0.5 * d1        # B[0, 17]
    v1[17] = 0.5 * d0        # B[1, 17]


@njit(cache=True, inline="always")
def _btkb(k, v0, v1, c0, nc, kB, loc):
    """loc[a, q] = (Bᵀ k B)[c0 + a, c0 + q] for the columns c0 … c0 + nc − 1 of B (3×18,
    its nonzeros v0, v1 in rows _B_ROW0, _B_ROW1), skipping B's structural zeros;
    kB[:, q] holds (k B)[:, c0 + q]."""
    r0 = _B_ROW0
    r1 = _B_ROW1
    for r_ in range(3):
        for q in range(nc):
            c = c0 + q
            t = k[r_, r0[c]] * v0[c]
            if r1[c] >= 0:
                t = t + k[r_, r1[c]] * v1[c]
            kB[r_, q] = t
    for a_ in range(nc):
        c = c0 + a_
        s0 = r0[c]
        s1 = r1[c]
        a0 = v0[c]
        a1 = v1[c]
        if s1 >= 0:
            for q in range(nc):
                loc[a_, q] = a0 * kB[s0, q] + a1 * kB[s1, q]
        else:
            for q in range(nc):
                loc[a_, q] = a0 * kB[s0, q]


@njit(cache=True)
def _assemble_blocks(i, j, d, n, ri, rj, k, pair_of, n_particles, n_pairs):
    """Bᵀ k B of every interaction (see the module doc for B: Δ = B·[u_i θ_i u_j θ_j E])
    summed into blocks: diag (N,6,6), K_ab, K_ba (P,6,6), K_uE (N,6,6) rows u cols E,
    K_Eu (N,6,6) rows E cols u, K_EE (6,6).

    k·B and Bᵀ·(k·B) skip B's structural zeros (:func:`_btkb`): each
    entry is the sum of the one or two nonzero terms in row order, which is what the sum
    of all three terms rounds to (a zero product adds nothing) — the same bits as the
    dense 3×18 products this replaced for a finite k (an inf or NaN in k no longer
    spreads into every column through 0·inf), checked on the states of a 300- and a
    1000-sphere path (``bench/tangent.md``)."""
    diag = np.zeros((n_particles, 6, 6))
    k_ab = np.zeros((n_pairs, 6, 6))
    k_ba = np.zeros((n_pairs, 6, 6))
    k_ue = np.zeros((n_particles, 6, 6))
    k_eu = np.zeros((n_particles, 6, 6))
    k_ee = np.zeros((6, 6))
    v0 = np.empty(18)          # B[_B_ROW0[c], c]
    v1 = np.empty(18)          # B[_B_ROW1[c], c] where _B_ROW1[c] >= 0
    kB = np.empty((3, 18))
    loc = np.empty((18, 18))
    for m in range(i.shape[0]):
        nx, ny, nz = n[m, 0], n[m, 1], n[m, 2]
        for c in range(3):
            v0[c] = -1.0
            v0[6 + c] = 1.0
            v1[c] = 0.0
            v1[6 + c] = 0.0
        # −(r θ) × n = r·[n]×·θ (the columns of θ_i, θ_j)
        for side in range(2):
            c = 3 if side == 0 else 9
            r = ri[m] if side == 0 else rj[m]
            v0[c] = nz * r            # B[1, c]
            v1[c] = -ny * r           # B[2, c]
            v0[c + 1] = -nz * r       # B[0, c + 1]
            v1[c + 1] = nx * r        # B[2, c + 1]
            v0[c + 2] = ny * r        # B[0, c + 2]
            v1[c + 2] = -nx * r       # B[1, c + 2]
        _strain_columns(d[m, 0], d[m, 1], d[m, 2], v0, v1)
        _btkb(k[m], v0, v1, 0, 18, kB, loc)
        a, b, p = i[m], j[m], pair_of[m]
        for r_ in range(6):
            for c in range(6):
                diag[a, r_, c] += loc[r_, c]
                diag[b, r_, c] += loc[6 + r_, 6 + c]
                k_ue[a, r_, c] += loc[r_, 12 + c]
                k_ue[b, r_, c] += loc[6 + r_, 12 + c]
                k_eu[a, r_, c] += loc[12 + r_, c]
                k_eu[b, r_, c] += loc[12 + r_, 6 + c]
                k_ee[r_, c] += loc[12 + r_, 12 + c]
        if a < b:
            for r_ in range(6):
                for c in range(6):
                    k_ab[p, r_, c] += loc[r_, 6 + c]
                    k_ba[p, r_, c] += loc[6 + r_, c]
        elif a > b:
            for r_ in range(6):
                for c in range(6):
                    k_ab[p, r_, c] += loc[6 + r_, c]
                    k_ba[p, r_, c] += loc[r_, 6 + c]
        else:         # a particle with its own periodic image (a tiny cell)
            for r_ in range(6):
                for c in range(6):
                    diag[a, r_, c] += loc[r_, 6 + c] + loc[6 + r_, c]
    return diag, k_ab, k_ba, k_ue, k_eu, k_ee


@njit(cache=True)
def _drop_dofs(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b):
    """Removes the dead DOFs (live (N,6) False) in place: their rows and columns become
    those of the identity (the same solution for every other DOF as deleting them)."""
    for p in range(live.shape[0]):
        for r_ in range(6):
            if not live[p, r_]:
                for c in range(6):
                    diag[p, r_, c] = 0.0
                    diag[p, c, r_] = 0.0
                    k_ue[p, r_, c] = 0.0
                    k_eu[p, c, r_] = 0.0
                diag[p, r_, r_] = 1.0
    for q in range(pair_a.shape[0]):
        a, b = pair_a[q], pair_b[q]
        for r_ in range(6):
            for c in range(6):
                if not live[a, r_] or not live[b, c]:
                    k_ab[q, r_, c] = 0.0
                if not live[b, r_] or not live[a, c]:
                    k_ba[q, r_, c] = 0.0


# ------------------------------------------------------------- ordering (numba)
@njit(cache=True, inline="always")
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@njit(cache=True)
def _minimum_degree(adj_ptr, adj_q, n_particles):
    """Exact minimum-degree elimination of the particle graph (ties: lowest index), on
    bit sets of the elimination graph. Returns the order (N,), and for every particle the
    particles still uneliminated and adjacent to it when it is eliminated (its
    structure: ``struct_idx[struct_ptr[p]:struct_ptr[p+1]]``, ascending index)."""
    N = n_particles
    W = (N + 63) // 64
    one = np.uint64(1)
    adj = np.zeros((N, W), np.uint64)
    for p in range(N):
        for e in range(adj_ptr[p], adj_ptr[p + 1]):
            q = adj_q[e]
            adj[p, q >> 6] |= one << np.uint64(q & 63)
    big = N + 1
    deg = np.empty(N, np.int64)
    for p in range(N):
        c = 0
        for w in range(W):
            c += _popcount(adj[p, w])
        deg[p] = c
    order = np.empty(N, np.int64)
    struct_ptr = np.zeros(N + 1, np.int64)
    cap = max(16, 8 * N)
    struct_idx = np.empty(cap, np.int64)
    fill = 0
    nbr = np.empty(N, np.int64)
    row = np.empty(W, np.uint64)
    pos = np.zeros(N + 1, np.int64)
    for step in range(N):
        p = 0
        best = big + 1
        for q in range(N):
            if deg[q] < best:
                best = deg[q]
                p = q
        order[step] = p
        ns = 0
        for w in range(W):
            x = adj[p, w]
            row[w] = x
            while x:
                low = x & (~x + one)
                nbr[ns] = w * 64 + int(_popcount(low - one))
                ns += 1
                x ^= low
        if fill + ns > cap:
            cap = 2 * (fill + ns)
            grown = np.empty(cap, np.int64)
            grown[:fill] = struct_idx[:fill]
            struct_idx = grown
        struct_idx[fill:fill + ns] = nbr[:ns]
        pos[p] = fill
        fill += ns
        struct_ptr[p + 1] = ns            # a count for now
        pbit = ~(one << np.uint64(p & 63))
        for t in range(ns):
            q = nbr[t]
            c = 0
            for w in range(W):
                adj[q, w] |= row[w]
            adj[q, q >> 6] &= ~(one << np.uint64(q & 63))
            adj[q, p >> 6] &= pbit
            for w in range(W):
                c += _popcount(adj[q, w])
            deg[q] = c
        deg[p] = big + 2
    # pointers in particle order
    counts = struct_ptr[1:].copy()
    flat = np.empty(fill, np.int64)
    for p in range(N):
        struct_ptr[p + 1] = struct_ptr[p] + counts[p]
        flat[struct_ptr[p]:struct_ptr[p + 1]] = struct_idx[pos[p]:pos[p] + counts[p]]
    return order, struct_ptr, flat


@njit(cache=True)
def _children(parent):
    """Children lists (CSR, ascending) of a forest given by ``parent`` (−1: a root)."""
    n = parent.shape[0]
    count = np.zeros(n + 1, np.int64)
    for s in range(n):
        if parent[s] >= 0:
            count[parent[s] + 1] += 1
    ptr = np.cumsum(count)
    idx = np.empty(max(ptr[n], 1), np.int64)
    fill = ptr[:n].copy()
    for s in range(n):
        if parent[s] >= 0:
            idx[fill[parent[s]]] = s
            fill[parent[s]] += 1
    return ptr, idx


@njit(cache=True)
def _supernodes(order, struct_ptr, struct_idx):
    """Groups the elimination into supernodes: a particle is merged with its parent in the
    elimination tree when its structure is the parent's plus the parent. Returns, in a
    post-order of the supernode tree: member pointers/ids, structure pointers/ids, parent
    supernode (−1: a root) and the first child pointers/ids."""
    N = order.shape[0]
    rank = np.empty(N, np.int64)
    for t in range(N):
        rank[order[t]] = t
    parent = -np.ones(N, np.int64)
    for p in range(N):
        best = N
        for e in range(struct_ptr[p], struct_ptr[p + 1]):
            q = struct_idx[e]
            if rank[q] < best:
                best = rank[q]
                parent[p] = q
    snode_of = -np.ones(N, np.int64)
    mem = np.empty(N, np.int64)
    mem_ptr = np.zeros(N + 1, np.int64)
    top = np.empty(N, np.int64)           # last member: its structure is the supernode's
    n_s = 0
    filled = 0
    for t in range(N):
        p = order[t]
        if snode_of[p] >= 0:
            continue
        snode_of[p] = n_s
        mem[filled] = p
        filled += 1
        cur = p
        while True:
            q = parent[cur]
            if q < 0 or snode_of[q] >= 0:
                break
            if struct_ptr[cur + 1] - struct_ptr[cur] != struct_ptr[q + 1] - struct_ptr[q] + 1:
                break
            snode_of[q] = n_s
            mem[filled] = q
            filled += 1
            cur = q
        top[n_s] = cur
        n_s += 1
        mem_ptr[n_s] = filled
    sparent = -np.ones(n_s, np.int64)
    for s in range(n_s):
        q = parent[top[s]]
        if q >= 0:
            sparent[s] = snode_of[q]
    # children lists (in creation order) and an iterative post-order
    ch_ptr, ch = _children(sparent)
    post = np.empty(n_s, np.int64)
    stack = np.empty(n_s, np.int64)
    nxt = np.zeros(n_s, np.int64)
    n_post = 0
    for root in range(n_s):
        if sparent[root] >= 0:
            continue
        depth = 0
        stack[0] = root
        while depth >= 0:
            s = stack[depth]
            if nxt[s] < ch_ptr[s + 1] - ch_ptr[s]:
                c = ch[ch_ptr[s] + nxt[s]]
                nxt[s] += 1
                depth += 1
                stack[depth] = c
            else:
                post[n_post] = s
                n_post += 1
                depth -= 1
    new_id = np.empty(n_s, np.int64)
    for t in range(n_s):
        new_id[post[t]] = t
    # relabel everything in post-order
    m_ptr = np.zeros(n_s + 1, np.int64)
    m_idx = np.empty(N, np.int64)
    s_ptr = np.zeros(n_s + 1, np.int64)
    for t in range(n_s):
        s = post[t]
        cnt = mem_ptr[s + 1] - mem_ptr[s]
        m_ptr[t + 1] = m_ptr[t] + cnt
        m_idx[m_ptr[t]:m_ptr[t + 1]] = mem[mem_ptr[s]:mem_ptr[s + 1]]
        p = top[s]
        s_ptr[t + 1] = s_ptr[t] + struct_ptr[p + 1] - struct_ptr[p]
    s_idx = np.empty(s_ptr[n_s], np.int64)
    par = -np.ones(n_s, np.int64)
    for t in range(n_s):
        p = top[post[t]]
        s_idx[s_ptr[t]:s_ptr[t + 1]] = struct_idx[struct_ptr[p]:struct_ptr[p + 1]]
        if sparent[post[t]] >= 0:
            par[t] = new_id[sparent[post[t]]]
    c_ptr, c_idx = _children(par)      # children in post-order: ascending
    return m_ptr, m_idx, s_ptr, s_idx, par, c_ptr, c_idx


# ------------------------------------------------------------- factorisation (numba)
@njit(cache=True)
def _add_block(F, r0, c0, blk):
    """F[r0:r0+6, c0:c0+6] += blk."""
    for r_ in range(6):
        for c in range(6):
            F[r0 + r_, c0 + c] += blk[r_, c]


@njit(cache=True)
def _small_solve(A, B):
    """A⁻¹B for a small dense A (a pivot block of a few particles, where LAPACK's call
    overhead would dominate): LU with partial pivoting, then the two triangular solves;
    raises LinAlgError on an exactly zero pivot."""
    n = A.shape[0]
    M = A.copy()
    Y = B.copy()
    m = Y.shape[1]
    for c in range(n):
        piv = c
        big = abs(M[c, c])
        for r_ in range(c + 1, n):
            if abs(M[r_, c]) > big:
                big = abs(M[r_, c])
                piv = r_
        if big == 0.0:
            raise np.linalg.LinAlgError("singular pivot block")
        if piv != c:
            for k_ in range(n):
                M[c, k_], M[piv, k_] = M[piv, k_], M[c, k_]
            for k_ in range(m):
                Y[c, k_], Y[piv, k_] = Y[piv, k_], Y[c, k_]
        for r_ in range(c + 1, n):
            g = M[r_, c] / M[c, c]
            M[r_, c] = g
            if g != 0.0:
                for k_ in range(c + 1, n):
                    M[r_, k_] -= g * M[c, k_]
                for k_ in range(m):
                    Y[r_, k_] -= g * Y[c, k_]
    for c in range(n - 1, -1, -1):
        for r_ in range(c + 1, n):
            g = M[c, r_]
            if g != 0.0:
                for k_ in range(m):
                    Y[c, k_] -= g * Y[r_, k_]
        f = 1.0 / M[c, c]
        for k_ in range(m):
            Y[c, k_] *= f
    return Y


#: pivot blocks up to this many DOFs are inverted in numba, larger ones by LAPACK
_SMALL_PIVOTS = 24


@njit(cache=True)
def _eliminate(F, pv):
    """Partial factorisation of a front F (m,m) on its first ``pv`` rows/columns:
    returns Y = A⁻¹ [B] (pv, m − pv) and leaves the Schur update D − C·Y in
    F[pv:, pv:] (A, B, C, D: the blocks of F)."""
    A = np.ascontiguousarray(F[:pv, :pv])
    B = np.ascontiguousarray(F[:pv, pv:])
    C = np.ascontiguousarray(F[pv:, :pv])
    m = F.shape[0]
    r = m - pv
    if pv <= _SMALL_PIVOTS:
        Y = _small_solve(A, B)
        for i_ in range(r):               # rank-pv update in place, one pass over D
            for k_ in range(pv):
                c = C[i_, k_]
                if c != 0.0:
                    for j_ in range(r):
                        F[pv + i_, pv + j_] -= c * Y[k_, j_]
        return Y
    Y = np.ascontiguousarray(np.linalg.solve(A, B))
    F[pv:, pv:] -= C @ Y
    return Y


@njit(cache=True)
def _multifrontal(m_ptr, m_idx, s_ptr, s_idx, c_ptr, c_idx, diag, k_ab, k_ba, k_ue, k_eu,
                  adj_ptr, adj_q, adj_pair, adj_first):
    """Multifrontal block LU (partial pivoting inside each supernode's pivot block) of
    [[K_uu, K_uE], [K_Eu, 0]], the strain E a member of every front and never eliminated:
    the update left on E by the roots is −K_Eu K_uu⁻¹ K_uE. Returns it (6,6), the
    per-supernode multipliers Y = A⁻¹[B_u B_E] (flat, for the back substitution) and
    their offsets; raises LinAlgError on an exactly singular pivot block."""
    n_s = m_ptr.shape[0] - 1
    N = diag.shape[0]
    where = -np.ones(N, np.int64)
    y_off = np.zeros(n_s + 1, np.int64)
    for s in range(n_s):
        pv = 6 * (m_ptr[s + 1] - m_ptr[s])
        y_off[s + 1] = y_off[s] + pv * (6 * (s_ptr[s + 1] - s_ptr[s]) + 6)
    Y = np.empty(y_off[n_s])
    updates = List()
    for s in range(n_s):
        updates.append(np.zeros((0, 0)))
    schur = np.zeros((6, 6))
    for s in range(n_s):
        n_m = m_ptr[s + 1] - m_ptr[s]
        n_st = s_ptr[s + 1] - s_ptr[s]
        nb = n_m + n_st
        e0 = 6 * nb
        size = e0 + 6
        F = np.zeros((size, size))
        for t in range(n_m):
            where[m_idx[m_ptr[s] + t]] = t
        for t in range(n_st):
            where[s_idx[s_ptr[s] + t]] = n_m + t
        for t in range(n_m):
            p = m_idx[m_ptr[s] + t]
            r0 = 6 * t
            _add_block(F, r0, r0, diag[p])
            _add_block(F, r0, e0, k_ue[p])
            _add_block(F, e0, r0, k_eu[p])
            for e in range(adj_ptr[p], adj_ptr[p + 1]):
                lq = where[adj_q[e]]
                if lq < 0:                 # eliminated before: in a child's update
                    continue
                q_ = adj_pair[e]
                if adj_first[e]:           # p is the pair's a
                    _add_block(F, r0, 6 * lq, k_ab[q_])
                    if lq >= n_m:
                        _add_block(F, 6 * lq, r0, k_ba[q_])
                else:
                    _add_block(F, r0, 6 * lq, k_ba[q_])
                    if lq >= n_m:
                        _add_block(F, 6 * lq, r0, k_ab[q_])
        for e in range(c_ptr[s], c_ptr[s + 1]):
            c = c_idx[e]
            U = updates[c]                 # the child's front; its update is past row u0
            u0 = 6 * (m_ptr[c + 1] - m_ptr[c])
            n_c = s_ptr[c + 1] - s_ptr[c]
            loc = np.empty(n_c + 1, np.int64)
            for t in range(n_c):
                loc[t] = 6 * where[s_idx[s_ptr[c] + t]]
            loc[n_c] = e0
            for bi in range(n_c + 1):
                ri_ = loc[bi]
                for bj in range(n_c + 1):
                    ci_ = loc[bj]
                    for r_ in range(6):
                        for cc in range(6):
                            F[ri_ + r_, ci_ + cc] += U[u0 + 6 * bi + r_, u0 + 6 * bj + cc]
            updates[c] = np.zeros((0, 0))
        pv = 6 * n_m
        Ys = _eliminate(F, pv)
        Y[y_off[s]:y_off[s + 1]] = Ys.ravel()
        if n_st == 0:
            schur += F[pv:, pv:]
        else:
            updates[s] = F
        for t in range(n_m):
            where[m_idx[m_ptr[s] + t]] = -1
        for t in range(n_st):
            where[s_idx[s_ptr[s] + t]] = -1
    return schur, Y, y_off


@njit(cache=True)
def _back_substitution(m_ptr, m_idx, s_ptr, s_idx, Y, y_off, n_particles):
    """X = K_uu⁻¹ K_uE (N,6,6) from the multipliers of :func:`_multifrontal`."""
    X = np.zeros((n_particles, 6, 6))
    n_s = m_ptr.shape[0] - 1
    for s in range(n_s - 1, -1, -1):
        n_m = m_ptr[s + 1] - m_ptr[s]
        n_st = s_ptr[s + 1] - s_ptr[s]
        pv = 6 * n_m
        Ys = Y[y_off[s]:y_off[s + 1]].reshape(pv, 6 * n_st + 6)
        Xs = np.empty((6 * n_st, 6))
        for t in range(n_st):
            Xs[6 * t:6 * t + 6] = X[s_idx[s_ptr[s] + t]]
        Xp = np.ascontiguousarray(Ys[:, 6 * n_st:]) - np.ascontiguousarray(Ys[:, :6 * n_st]) @ Xs
        for t in range(n_m):
            X[m_idx[m_ptr[s] + t]] = Xp[6 * t:6 * t + 6]
    return X


@njit(cache=True)
def _residual(X, diag, k_ab, k_ba, k_ue, pair_a, pair_b):
    """max |K_uu·X − K_uE| over all DOFs (blocks as after :func:`_drop_dofs`)."""
    N = X.shape[0]
    R = -k_ue.copy()
    for p in range(N):
        R[p] += diag[p] @ X[p]
    for q in range(pair_a.shape[0]):
        a, b = pair_a[q], pair_b[q]
        if a != b:
            R[a] += k_ab[q] @ X[b]
            R[b] += k_ba[q] @ X[a]
    return np.abs(R).max()


# ------------------------------------------------------------------- the operator
def _blocks(a, include_sliding, include_damage, surface_tol=SURFACE_TOL, damaging=None,
            sliding=None, cone_band=0.0, coulomb_coupling=False, affine_columns=False):
    """The REV stiffness in 6×6 blocks (see :func:`_assemble_blocks`) with its pairs:
    (diag, k_ab, k_ba, k_ue, k_eu, k_ee, pair_a, pair_b); and, unless ``affine_columns``
    is False, :func:`affine_norm` (``columns=affine_columns``) from the same geometry
    pass as a ninth."""
    lists = _interactions(a, affine=False, include_sliding=include_sliding,
                          include_damage=include_damage, surface_tol=surface_tol,
                          damaging=damaging, sliding=sliding, cone_band=cone_band,
                          coulomb_coupling=coulomb_coupling,
                          with_affine=affine_columns is not False)
    i, j, d, n, ri, rj, k = lists[:7]
    extra = ()
    if affine_columns is not False:
        extra = (None if lists[7] is None else
                 _affine_norm_of(lists[7], lists[8], a.volume, affine_columns),)
    N = a.n_particles
    i = i.astype(np.int64, copy=False)
    j = j.astype(np.int64, copy=False)
    pair_a, pair_b, pair_of = _pair_index(i, j, N)
    blocks = _assemble_blocks(i, j, np.ascontiguousarray(d), np.ascontiguousarray(n), ri,
                              rj, np.ascontiguousarray(k), pair_of, N, pair_a.size)
    return blocks + (pair_a, pair_b) + extra


@njit(cache=True)
def _pair_index(i, j, n_particles):
    """The distinct particle pairs of the interactions (i, j) and each interaction's
    pair: (pair_a, pair_b (P,), pair_a < pair_b or equal for a particle's own image,
    ascending by (pair_a, pair_b); pair_of (M,)) — what ``np.unique`` of the keys
    min·N + max gives, by a counting sort on the smaller particle and an insertion sort
    within each (O(M + N + Σ deg²), deg a particle's interactions as the smaller one)."""
    M = i.shape[0]
    lo = np.empty(M, np.int64)
    hi = np.empty(M, np.int64)
    start = np.zeros(n_particles + 1, np.int64)
    for m in range(M):
        lo[m] = min(i[m], j[m])
        hi[m] = max(i[m], j[m])
        start[lo[m] + 1] += 1
    for p in range(n_particles):
        start[p + 1] += start[p]
    fill = start[:-1].copy()
    order = np.empty(M, np.int64)
    for m in range(M):
        order[fill[lo[m]]] = m
        fill[lo[m]] += 1
    for p in range(n_particles):         # a few interactions per particle: insertion sort
        for t in range(start[p] + 1, start[p + 1]):
            m = order[t]
            u = t
            while u > start[p] and hi[order[u - 1]] > hi[m]:
                order[u] = order[u - 1]
                u -= 1
            order[u] = m
    pair_a = np.empty(M, np.int64)
    pair_b = np.empty(M, np.int64)
    pair_of = np.empty(M, np.int64)
    P = 0
    for t in range(M):
        m = order[t]
        if P == 0 or pair_a[P - 1] != lo[m] or pair_b[P - 1] != hi[m]:
            pair_a[P] = lo[m]
            pair_b[P] = hi[m]
            P += 1
        pair_of[m] = P - 1
    return pair_a[:P].copy(), pair_b[:P].copy(), pair_of


def _particle_graph(pair_a, pair_b, n_particles):
    """Adjacency of the particle graph (CSR by particle, ascending neighbour): neighbour,
    pair index, whether the particle is the pair's a."""
    off = pair_a != pair_b
    pid = np.flatnonzero(off)
    src = np.concatenate([pair_a[off], pair_b[off]])
    dst = np.concatenate([pair_b[off], pair_a[off]])
    pair = np.concatenate([pid, pid])
    first = np.concatenate([np.ones(pid.size, bool), np.zeros(pid.size, bool)])
    o = np.argsort(src * n_particles + dst, kind="stable")
    ptr = np.zeros(n_particles + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=n_particles), out=ptr[1:])
    return ptr, dst[o], pair[o], first[o]


def condensed_tangent(assembly, *, include_sliding: bool = True,
                      include_damage: bool = True,
                      damage_surface_tol: float = SURFACE_TOL,
                      damaging=None, sliding=None, cone_band: float = 0.0,
                      coulomb_coupling: bool = False, solver: str = "direct",
                      tol: float = ITERATIVE_TOL, columns=None) -> np.ndarray:
    """Non-affine tangent by static condensation of the REV stiffness, (6,6) [Pa].

    Unknowns: translations u_i and small rotations θ_i of every particle and the macro
    strain E (Voigt, engineering shear). K = Σ Bᵀ k B over contacts and intact bonds
    (see the module doc for Δ = B·q and the stiffnesses k; ``include_sliding`` and
    ``include_damage`` select the plastic sliding and the consistent damage tangents,
    otherwise every contact sticks and every bond has its secant (1 − D)·K;
    ``damaging``: bool per bond (all ``n_bonds``), the bonds whose χ grew during the call
    that produced the state — they get the damage tangent; without it, the bonds with
    G_D > −``damage_surface_tol`` do; ``sliding``: bool per Verlet pair of the assembly
    (``pair_i.size``), the contacts whose tangential force the Coulomb cap hit — they get
    the sliding stiffness; without it, those with |Ft| ≥ μ·Fn do). The particles are
    brought to equilibrium at fixed E:

        C = (K_EE − K_Eu K_uu⁻¹ K_uE) / V.

    Singular DOFs: DOFs with a zero diagonal (rattlers, spins without any tangential
    stiffness) are dropped; the translation of the best-connected particle is pinned
    (global translation); the remaining zero-energy modes (floating clusters, free
    spins about n of two-contact particles) are handled by adding REGULARISATION × its
    own diagonal to each DOF of K_uu — their right-hand sides vanish, so C is unaffected
    to O(REGULARISATION).

    Factorisation (:func:`_solve`): K is assembled in 6×6 particle blocks straight from
    the interaction list (no COO sort, no sparse fancy indexing), the particles are
    ordered by minimum degree on the particle graph, and a multifrontal block LU
    eliminates them with E kept in every front — the Schur complement on E is what is
    left at the roots, no separate solve of the six right-hand sides. Its backward error
    is checked (K_uu·X = K_uE from the stored multipliers); where it is not small, SuperLU
    with partial pivoting takes over, then larger regularisations, as before.

    ``solver = "iterative"``: K_uu X = K_uE is solved for the Voigt ``columns`` only
    (all six when None) by D-ILU-preconditioned GMRES (:mod:`rev.krylov`) to the
    relative residual ``tol``; the other columns of C are zero. Where GMRES does not
    converge in :data:`ITERATIVE_MAX_IT` iterations, the direct path above answers
    (all six columns). C differs from the direct one by ≈ 0.1·tol relative on most
    states, up to ≈ 2·tol where K_uu is ill-conditioned (``bench/tangent.md``).

    Symmetric for a sticking network with secant bonds; non-symmetric with damaging
    bonds. Raises :class:`NoContactNetwork` without contacts and bonds, and
    ``numpy.linalg.LinAlgError`` when K_uu cannot be factorised.
    """
    return _condensed(assembly, include_sliding, include_damage, damage_surface_tol,
                      damaging, sliding, cone_band, coulomb_coupling, solver, tol, columns,
                      False)[0]


def condensed_tangent_and_affine_norm(assembly, *, norm_columns=None, **kwargs):
    """(:func:`condensed_tangent` (``kwargs``), :func:`affine_norm` (``columns =
    norm_columns``)): the same bits as the two calls, the interactions' geometry formed
    once (the refined sliding branch's check, :func:`rev.point.form_tangent`, needs
    both on every call). The norm is None where :func:`affine_norm` would raise
    :class:`NoContactNetwork` (no contact and no bond with a secant stiffness)."""
    unknown = set(kwargs) - set(_CONDENSED_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown keyword(s) {sorted(unknown)}")
    return _condensed(assembly, affine_columns=norm_columns,
                      **{**_CONDENSED_DEFAULTS, **kwargs})



#: condensed_tangent's keywords with their defaults (the one place they are written)
_CONDENSED_DEFAULTS = {name: p.default for name, p in
                       inspect.signature(condensed_tangent).parameters.items()
                       if p.kind is inspect.Parameter.KEYWORD_ONLY}

def _condensed(a, include_sliding, include_damage, damage_surface_tol, damaging, sliding,
               cone_band, coulomb_coupling, solver, tol, columns, affine_columns):
    """(C6, the affine norm of :func:`_blocks`'s ``affine_columns`` or None)."""
    blocks = _blocks(a, include_sliding, include_damage, damage_surface_tol, damaging,
                     sliding, cone_band, coulomb_coupling, affine_columns)
    diag, k_ab, k_ba, k_ue, k_eu, k_ee, pair_a, pair_b = blocks[:8]
    anorm = blocks[8] if len(blocks) > 8 else None
    N = a.n_particles
    d = np.diagonal(diag, axis1=1, axis2=2)                     # (N,6)
    scale = np.max(np.abs(d), axis=0)                           # per DOF kind
    live = np.abs(d) > 1e-12 * scale[None, :]
    pin = int(np.argmax(d[:, :3].sum(axis=1)))
    live[pin, :3] = False
    if not live.any():
        return k_ee / a.volume, anorm
    _drop_dofs(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b)
    if solver == "iterative":
        cols = np.arange(6) if columns is None else np.asarray(columns, np.int64)
        schur = _iterative(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, cols, tol)
        if schur is not None:
            c6 = np.zeros((6, 6))
            c6[:, cols] = (k_ee[:, cols] + schur) / a.volume
            return c6, anorm
    elif solver != "direct":
        raise ValueError(f"solver must be 'direct' or 'iterative', got {solver!r}")
    schur = _solve(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b)
    return (k_ee + schur) / a.volume, anorm


def _regularised(live, diag, factor):
    """The diagonal blocks with ``factor`` × REGULARISATION × its own diagonal added to
    each live DOF (see :func:`condensed_tangent`); ``diag`` is not written."""
    reg = np.where(live, REGULARISATION * np.abs(np.diagonal(diag, axis1=1, axis2=2)), 0.0)
    idx = np.arange(6)
    dreg = diag.copy()
    dreg[:, idx, idx] += factor * reg
    return dreg


def _iterative(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, cols, tol):
    """−K_Eu X (6, len(cols)) with K_uu X = K_uE[:, cols] by :func:`rev.krylov.gmres`
    (K_uu regularised as the direct path's first try), or None where it did not converge."""
    N = live.shape[0]
    ptr, nbr, pair, first = _particle_graph(pair_a, pair_b, N)
    dreg = _regularised(live, diag, 1.0)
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


def _solve(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b):
    """−K_Eu K_uu⁻¹ K_uE (6,6) with the regularisation of :func:`condensed_tangent`.

    The multifrontal factorisation pivots (partially) inside each supernode, so an
    indefinite or non-symmetric K_uu (sliding, damage) is in general factorised as is;
    its backward error ‖K_uu X − K_uE‖ is still checked, and where it is not small, or
    a pivot block is singular, SuperLU with partial pivoting is used, then larger
    regularisations.
    """
    N = live.shape[0]
    ptr, nbr, pair, first = _particle_graph(pair_a, pair_b, N)
    order, struct_ptr, struct_idx = _minimum_degree(ptr, nbr, N)
    tree = _supernodes(order, struct_ptr, struct_idx)
    m_ptr, m_idx, s_ptr, s_idx, _, c_ptr, c_idx = tree
    scale = np.abs(k_ue).max()
    for factor in (1.0, 1e4, 1e8):
        dreg = _regularised(live, diag, factor)
        try:
            schur, Y, y_off = _multifrontal(m_ptr, m_idx, s_ptr, s_idx, c_ptr, c_idx, dreg,
                                            k_ab, k_ba, k_ue, k_eu, ptr, nbr, pair, first)
            if np.all(np.isfinite(schur)):
                X = _back_substitution(m_ptr, m_idx, s_ptr, s_idx, Y, y_off, N)
                if np.all(np.isfinite(X)) and \
                        _residual(X, dreg, k_ab, k_ba, k_ue, pair_a, pair_b) <= 1e-8 * scale:
                    return schur
        except np.linalg.LinAlgError:      # an exactly singular pivot block
            pass
        schur = _superlu(live, dreg, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, scale)
        if schur is not None:
            return schur
    raise np.linalg.LinAlgError("condensed_tangent: K_uu could not be factorised "
                                "(singular even after regularisation)")


def _superlu(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, scale):
    """The fallback: SuperLU (COLAMD, partial pivoting) on the live DOFs; −K_Eu X or None."""
    N = live.shape[0]
    off = pair_a != pair_b
    r6 = np.arange(6)
    base = 6 * np.arange(N)[:, None, None]
    rows = [np.broadcast_to(base + r6[None, :, None], diag.shape)]
    cols = [np.broadcast_to(base + r6[None, None, :], diag.shape)]
    vals = [diag]
    for blk, ra, cb in ((k_ab, pair_a, pair_b), (k_ba, pair_b, pair_a)):
        rows.append(np.broadcast_to(6 * ra[off][:, None, None] + r6[None, :, None], blk[off].shape))
        cols.append(np.broadcast_to(6 * cb[off][:, None, None] + r6[None, None, :], blk[off].shape))
        vals.append(blk[off])
    keep = np.flatnonzero(live.ravel())
    K = sp.coo_matrix((np.concatenate([v.ravel() for v in vals]),
                       (np.concatenate([x.ravel() for x in rows]),
                        np.concatenate([x.ravel() for x in cols]))),
                      shape=(6 * N, 6 * N)).tocsr()[keep][:, keep].tocsc()
    rhs = k_ue.reshape(6 * N, 6)[keep]
    try:
        X = spla.splu(K).solve(rhs)
    except RuntimeError:                    # exactly singular
        return None
    if not np.all(np.isfinite(X)) or np.abs(K @ X - rhs).max() > 1e-8 * scale:
        return None
    k_eu_flat = k_eu.transpose(1, 0, 2).reshape(6, 6 * N)[:, keep]
    return -k_eu_flat @ X

# ---------------------------------------------------------------------- conversions
def voigt6_to_tensor(C6) -> np.ndarray:
    """The minor-symmetric tensor C_ijkl (3,3,3,3) of a 6×6 Voigt tangent whose columns
    are engineering strains: σ_ij = C_ijkl ε_kl with C_ijkl = C6[v(ij), v(kl)]
    (the two shear terms ε_kl + ε_lk = γ make the factor 2 of γ cancel)."""
    C6 = np.asarray(C6, float)
    if C6.shape != (6, 6):
        raise ValueError(f"C6 must be (6, 6), got {C6.shape}")
    idx = np.empty((3, 3), int)
    for a_, (p, q) in enumerate(VOIGT_PAIRS):
        idx[p, q] = idx[q, p] = a_
    return C6[idx[:, :, None, None], idx[None, None, :, :]]

"""The interactions of an REV and their 3×3 stiffnesses, as the tangent operators count them.

Contacts (touching Verlet pairs) from their contact law (:func:`rev.contact.tangent_terms`,
:func:`rev.contact.pair_stiffness`), intact bonds from the bond law with its consistent
damage tangent (:func:`_bond_k`); the stiffness k of an interaction gives the force on i
as dF_i = k·Δ, Δ the relative displacement of j's contact point w.r.t. i's (see
:mod:`rev.tangent` for the kinematics and what each branch means). Nothing here writes
the assembly.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .contact import law_params, pair_stiffness, tangent_terms
from .neighbors import cell_list_pairs, transfer_history

__all__ = ["NoContactNetwork", "SURFACE_TOL", "interactions"]

#: a bond is "on its damage surface" (damage grows under further loading) when
#: G_D(δn, |δt|, χ) > −SURFACE_TOL. Relaxation after a damaging increment leaves the
#: damaged bonds slightly inside their surface (measured: G ≈ −3e-4 … −3e-3 on the
#: bonded 150-sphere REV after εxx = 0.4 %), and a strain increment of 1e-5 moves G by
#: ≈ ε·d/δn0 ≈ 2.4e-3 in the default scene: 1e-2 counts as "loading" the bonds that a
#: Newton increment of a few 1e-5 would bring back onto their surface.
SURFACE_TOL = 1e-2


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


def interactions(a, options=None, *, damaging=None, sliding=None, with_affine=False):
    """All interactions with their stiffness: i, j (M,), d, n (M,3), lever arms ri, rj (M,),
    k (M,3,3) (dF_i = k·Δ). Contacts first, then intact bonds.

    ``options``: a :class:`rev.tangent.TangentOptions` (its ``include_sliding``,
    ``include_damage``, ``damage_surface_tol``, ``cone_band``, ``coulomb_coupling``), or
    None for the affine listing: every contact sticking, every bond with its secant.
    ``damaging``: bool per bond (all ``n_bonds``), the bonds that get the damage tangent,
    replacing the damage-surface test. ``sliding``: bool per Verlet pair of ``a`` (the
    contacts the Coulomb cap hit), replacing the |t| ≥ μFn test. ``with_affine``: two
    more, d and k of the interactions as the affine listing has them (the same bits),
    from the same geometry pass."""
    affine = options is None
    include_sliding = (not affine) and options.include_sliding
    include_damage = (not affine) and options.include_damage
    surface_tol = SURFACE_TOL if affine else options.damage_surface_tol
    cone_band = 0.0 if affine else options.cone_band
    coulomb_coupling = False if affine else options.coulomb_coupling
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
            law_params(a), float(cone_band), bool(coulomb_coupling), bool(include_sliding))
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
                use_mask, a.radius, *_bond_constants(b), bool(include_damage),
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
        return lists + (None, None)   # the affine listing would raise NoContactNetwork
    return lists + tuple(np.concatenate([x[m] for x in aff]) for m in range(2))


_NO_NETWORK = ("REV tangent: the assembly has no contact and no intact bond (a dilute gas or "
               "every bond broken) — there is no contact network to give a tangent")


def _bond_constants(bonds):
    """(kn, kt, δn0, δt0, α, χ*) of BondParams as floats, :func:`_bond_k`'s order."""
    return (float(bonds.kn), float(bonds.kt), float(bonds.delta_n0), float(bonds.delta_t0),
            float(bonds.alpha), float(bonds.chi_star))


@njit(cache=True, inline="always")
def _pow(x, alpha):
    """x**α as numpy's ``array ** α`` gives it on this project's machine (α ≥ 1): numpy's
    power loop squares for an exponent of 2.0 (pow can differ in the last bit) and
    otherwise calls the C library's pow, as this does. (On a CPU with AVX512 numpy's loop
    calls SVML's pow instead: there numpy's bits could differ from these in the last
    place.)"""
    if alpha == 2.0:
        return x * x
    return x ** alpha


@njit(cache=True)
def _bond_k(nx, ny, nz, opening, u0, u1, u2, chi, damage, damaging, use_mask, kn, kt, dn0,
            dt0, alpha, chi_star, consistent, surface_tol, k, ks):
    """One intact bond's 3×3 stiffness into k (3,3), dF_i = k·Δ (Δ: relative displacement
    of j's contact point w.r.t. i's; F_i the bond force on i), and its secant (1 − D)·K
    into ks (3,3); n its normal, ``opening`` δn, (u0, u1, u2) its tangential displacement
    δt, kn, kt, dn0, dt0, alpha, chi_star the bond law's (:func:`_bond_constants`).

    Secant/unloading: (1 − D)·K, K = kn_coh n⊗n + kt_coh (I − n⊗n).

    ``consistent``: for a bond whose damage is growing with χ* > 1 — ``damaging`` (this
    bond's entry of the mask, with ``use_mask``: exact, :func:`rev.respond` passes the
    bonds whose χ grew during the call), else when it is on its current damage surface,
    G_D(δn, |δt|, χ) > −surface_tol (a heuristic in units of G, for a state without a
    call history) — the consistent tangent of F = (1 − D(χ(δ)))·K·δ for a loading
    increment (one that raises χ; an unloading increment sees the secant): with
    a = δn/δn0, b = |δt|/δt0, G = a/χ + (b/χ)^α − 1 = 0 kept on the surface,

        ∂G/∂δn = 1/(χ δn0),  ∂G/∂|δt| = α (b/χ)^α / |δt|,
        ∂G/∂χ  = −(a/χ + α (b/χ)^α)/χ = −(1 + (α − 1)(b/χ)^α)/χ  (< 0 on the surface),
        dχ = g·Δ,  g = −(∂G/∂δn · n + ∂G/∂|δt| · t̂) / (∂G/∂χ),  t̂ = δt/|δt|,

    (dδn = n·Δ, d|δt| = t̂·Δ), and D = (χ − 1)/(χ* − 1), so

        k = (1 − D)·K − (1/(χ* − 1)) · (K·δ) ⊗ g,   K·δ = kn_coh δn n + kt_coh δt.

    Non-symmetric in general. The brittle law (χ* = 1) has no continuous tangent at the
    surface (the bond breaks on the next loading increment): the secant is returned.
    Geometric terms (rotation of n) are not included. Each entry is formed by the
    operations, in the order, of the array expressions in tests/rev/test_tangent.py
    (|δt|² summed as numpy 2.4's einsum sums three terms, (u0² + u2²) + u1²)."""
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
    one pass, as :func:`interactions` lists them: (i, j, d, n, ri, rj, k) of the bonds
    whose k is not all zero, and (d, ks) of those whose secant ks is not (with
    ``with_secant``, else empty) — each entry the bits of the array expressions of
    tests/rev/test_tangent.py."""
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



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

Interaction stiffnesses k:

* contact, sticking: kn n⊗n + kt (I − n⊗n) (full tangent-plane projector);
* contact, sliding (condensed with ``include_sliding``; detected as in
  :mod:`rev.forces`: |Ft| ≥ μ·Kn·overlap up to 1e-12 relative): kn n⊗n +
  kt (I − n⊗n − s⊗s), s = Ft/|Ft| the slip direction. This is the *simple* plastic
  tangent: no tangential stiffness along the slip and none of the Mohr–Coulomb coupling
  μ·kn s⊗n of the fully consistent Coulomb tangent (it would make k non-symmetric; the
  condensation below would accept it, but it is omitted). A contact with μ·Fn = 0 (μ = 0)
  has no tangential stiffness at all;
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
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .neighbors import cell_list_pairs, transfer_history

__all__ = ["NoContactNetwork", "affine_tangent", "condensed_tangent", "voigt6_to_tensor",
           "bond_stiffness", "VOIGT_PAIRS"]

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


def _projector(n):
    """I − n⊗n, (M,3,3)."""
    return np.eye(3)[None] - n[:, :, None] * n[:, None, :]


def _interactions(a, *, affine, include_sliding, include_damage, surface_tol=SURFACE_TOL,
                  damaging=None):
    """All interactions with their stiffness: i, j (M,), d, n (M,3), lever arms ri, rj (M,),
    k (M,3,3) (dF_i = k·Δ). Contacts first, then intact bonds."""
    c = a.contact
    out = []
    pi, pj, tang = _pairs(a)
    if pi.size:
        d, dist = _branch(a, pi, pj)
        rsum = a.radius[pi] + a.radius[pj]
        touch = dist < rsum
        i, j, d, dist, t = pi[touch], pj[touch], d[touch], dist[touch], tang[touch]
        if i.size:
            n = d / dist[:, None]
            nn = n[:, :, None] * n[:, None, :]
            P = _projector(n)
            k = c.kn * nn + c.kt * P
            if not affine and include_sliding:
                fmax = c.friction * c.kn * (rsum[touch] - dist)
                t2 = np.einsum("mk,mk->m", t, t)
                sliding = (t2 >= fmax * fmax * (1.0 - 1e-12)) & (fmax > 0.0)
                free = fmax <= 0.0            # μ = 0: no tangential force, no stiffness
                if np.any(sliding):
                    s = t[sliding] / np.sqrt(t2[sliding])[:, None]
                    k[sliding] -= c.kt * s[:, :, None] * s[:, None, :]
                if np.any(free):
                    k[free] = c.kn * nn[free]
            ri = 0.5 * (dist + a.radius[i] - a.radius[j])
            rj = 0.5 * (dist - a.radius[i] + a.radius[j])
            out.append((i, j, d, n, ri, rj, k))
    b = a.bonds
    if b.active and a.n_bonds:
        alive = a.bond_mode < 0
        if np.any(alive):
            i, j = a.bond_i[alive], a.bond_j[alive]
            d, dist = _branch(a, i, j)
            n = d / dist[:, None]
            opening = dist - a.bond_ref[alive]
            k = bond_stiffness(n, opening, a.bond_disp[alive], a.bond_chi[alive],
                               a.bond_damage[alive], b,
                               consistent=(not affine) and include_damage,
                               surface_tol=surface_tol,
                               damaging=None if damaging is None else damaging[alive])
            ri = 0.5 * (dist + a.radius[i] - a.radius[j])
            rj = 0.5 * (dist - a.radius[i] + a.radius[j])
            keep = np.any(k != 0.0, axis=(1, 2))
            out.append((i[keep], j[keep], d[keep], n[keep], ri[keep], rj[keep], k[keep]))
    if not out or sum(x[0].size for x in out) == 0:
        raise NoContactNetwork(
            "REV tangent: the assembly has no contact and no intact bond (a dilute gas or "
            "every bond broken) — there is no contact network to give a tangent")
    return tuple(np.concatenate([x[m] for x in out]) for m in range(7))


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
    n = np.asarray(n, float).reshape(-1, 3)
    disp = np.asarray(disp, float).reshape(-1, 3)
    opening = np.asarray(opening, float).reshape(-1)
    chi = np.asarray(chi, float).reshape(-1)
    keep = 1.0 - np.asarray(damage, float).reshape(-1)
    nn = n[:, :, None] * n[:, None, :]
    K = bonds.kn * nn + bonds.kt * _projector(n)
    k = keep[:, None, None] * K
    if not (consistent and bonds.chi_star > 1.0):
        return k
    dn0, dt0, alpha = bonds.delta_n0, bonds.delta_t0, bonds.alpha
    ut = np.sqrt(np.einsum("bk,bk->b", disp, disp))
    aa = opening / dn0
    bb = ut / dt0
    chi = np.maximum(chi, 1.0)
    pw = (bb / chi) ** alpha
    if damaging is not None:
        on = np.asarray(damaging, bool).reshape(-1)
        if on.shape != chi.shape:
            raise ValueError(f"damaging has {on.size} entries for {chi.size} bonds")
    else:
        on = aa / chi + pw - 1.0 > -surface_tol
    if not np.any(on):
        return k
    chi_o = chi[on]
    g_chi = -(aa[on] / chi_o + alpha * pw[on]) / chi_o
    g_dn = 1.0 / (chi_o * dn0)
    that = np.zeros((chi_o.size, 3))
    g_ut = np.zeros(chi_o.size)
    pos = ut[on] > 0.0
    that[pos] = disp[on][pos] / ut[on][pos, None]
    g_ut[pos] = alpha * pw[on][pos] / ut[on][pos]
    grad = -(g_dn[:, None] * n[on] + g_ut[:, None] * that) / g_chi[:, None]
    f_el = bonds.kn * opening[on][:, None] * n[on] + bonds.kt * disp[on]
    k[on] -= f_el[:, :, None] * grad[:, None, :] / (bonds.chi_star - 1.0)
    return k


# ----------------------------------------------------------------------- assembly
def _cross_matrix(n):
    """[n]× (M,3,3): [n]×·v = n × v."""
    z = np.zeros(n.shape[0])
    return np.stack([np.stack([z, -n[:, 2], n[:, 1]], 1),
                     np.stack([n[:, 2], z, -n[:, 0]], 1),
                     np.stack([-n[:, 1], n[:, 0], z], 1)], 1)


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
    a = assembly
    _, _, d, _, _, _, k = _interactions(a, affine=True, include_sliding=False,
                                        include_damage=False)
    B = _strain_operator(d)
    return np.einsum("mka,mkl,mlb->ab", B, k, B) / a.volume


def _stiffness(a, include_sliding, include_damage, surface_tol=SURFACE_TOL, damaging=None):
    """Sparse stiffness (6N+6)² over [u_0, θ_0, u_1, θ_1, …, E(6)] and the DOF count."""
    i, j, d, n, ri, rj, k = _interactions(a, affine=False, include_sliding=include_sliding,
                                          include_damage=include_damage,
                                          surface_tol=surface_tol, damaging=damaging)
    m = i.size
    N = a.n_particles
    B = np.zeros((m, 3, 18))
    eye = np.eye(3)
    X = _cross_matrix(n)
    B[:, :, 0:3] = -eye
    B[:, :, 3:6] = ri[:, None, None] * X
    B[:, :, 6:9] = eye
    B[:, :, 9:12] = rj[:, None, None] * X
    B[:, :, 12:18] = _strain_operator(d)
    kloc = np.matmul(B.transpose(0, 2, 1), np.matmul(k, B))     # Bᵀ k B, (M,18,18)
    idx = np.empty((m, 18), np.int64)
    off = np.arange(6)
    idx[:, 0:6] = 6 * i[:, None].astype(np.int64) + off
    idx[:, 6:12] = 6 * j[:, None].astype(np.int64) + off
    idx[:, 12:18] = 6 * N + off
    rows = np.broadcast_to(idx[:, :, None], (m, 18, 18)).ravel()
    cols = np.broadcast_to(idx[:, None, :], (m, 18, 18)).ravel()
    ndof = 6 * N + 6
    K = sp.coo_matrix((kloc.ravel(), (rows, cols)), shape=(ndof, ndof)).tocsr()
    K.sum_duplicates()
    return K, N


def condensed_tangent(assembly, *, include_sliding: bool = True,
                      include_damage: bool = True,
                      damage_surface_tol: float = SURFACE_TOL,
                      damaging=None) -> np.ndarray:
    """Non-affine tangent by static condensation of the REV stiffness, (6,6) [Pa].

    Unknowns: translations u_i and small rotations θ_i of every particle and the macro
    strain E (Voigt, engineering shear). K = Σ Bᵀ k B over contacts and intact bonds
    (see the module doc for Δ = B·q and the stiffnesses k; ``include_sliding`` and
    ``include_damage`` select the plastic sliding and the consistent damage tangents,
    otherwise every contact sticks and every bond has its secant (1 − D)·K;
    ``damaging``: bool per bond (all ``n_bonds``), the bonds whose χ grew during the call
    that produced the state — they get the damage tangent; without it, the bonds with
    G_D > −``damage_surface_tol`` do). The
    particles are brought to equilibrium at fixed E:

        C = (K_EE − K_Eu K_uu⁻¹ K_uE) / V.

    Singular DOFs: DOFs with a zero diagonal (rattlers, spins without any tangential
    stiffness) are dropped; the translation of the best-connected particle is pinned
    (global translation); the remaining zero-energy modes (floating clusters, free
    spins about n of two-contact particles) are handled by adding REGULARISATION × its
    own diagonal to each DOF of K_uu — their right-hand sides vanish, so C is unaffected
    to O(REGULARISATION). Factorisation: SuperLU (``scipy.sparse.linalg.splu``, see
    :func:`_solve`).

    Symmetric for a sticking network with secant bonds; non-symmetric with damaging
    bonds. Raises :class:`NoContactNetwork` without contacts and bonds.
    """
    a = assembly
    K, N = _stiffness(a, include_sliding, include_damage, damage_surface_tol, damaging)
    nu = 6 * N
    diag = K.diagonal()[:nu]
    scale = np.max(np.abs(diag[:nu].reshape(N, 6)), axis=0)   # per DOF kind
    kinds = np.tile(np.arange(6), N)
    live = np.abs(diag) > 1e-12 * scale[kinds]
    trans_diag = diag.reshape(N, 6)[:, :3].sum(axis=1)
    pin = int(np.argmax(trans_diag))
    live[6 * pin: 6 * pin + 3] = False
    keep = np.flatnonzero(live)
    E = np.arange(nu, nu + 6)
    K_EE = K[E][:, E].toarray()
    if keep.size == 0:
        return K_EE / a.volume
    Kr = K[keep]
    K_uu = Kr[:, keep].tocsc()
    K_uE = Kr[:, E].toarray()
    K_Eu = K[E][:, keep]
    X = _solve(K_uu, K_uE)
    C = (K_EE - K_Eu @ X) / a.volume
    return np.asarray(C)


def _solve(K_uu, rhs):
    """K_uu⁻¹·rhs with the regularisation of :func:`condensed_tangent`.

    First SuperLU with a symmetric ordering (minimum degree on Aᵀ + A) and diagonal
    pivots — 3–10× less fill than the default COLAMD with partial pivoting on these
    3D periodic networks (N = 1000: 4.7e6 vs 1.3e7 factor entries). Its backward error
    is checked; if it is not small (an indefinite or non-symmetric K_uu from sliding or
    damage may not tolerate diagonal pivoting), or the factor is singular, the default
    partial-pivoting factorisation is used, then larger regularisations.
    """
    reg = REGULARISATION * np.abs(K_uu.diagonal())
    scale = np.abs(rhs).max()
    for factor in (1.0, 1e4, 1e8):
        Kr = (K_uu + sp.diags(factor * reg)).tocsc()
        for kw in (dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                        options=dict(SymmetricMode=True)), {}):
            try:
                X = spla.splu(Kr, **kw).solve(rhs)
            except RuntimeError:      # exactly singular
                continue
            if not np.all(np.isfinite(X)):
                continue
            res = np.abs(Kr @ X - rhs).max()
            if res <= 1e-8 * scale:
                return X
    raise np.linalg.LinAlgError("condensed_tangent: K_uu could not be factorised "
                                "(singular even after regularisation)")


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

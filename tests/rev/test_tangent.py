"""Oracles of the REV tangent operators (rev.tangent).

- analytic affine tangent of a simple cubic lattice, and condensed == affine there (every
  particle is a centre of symmetry: no non-affine relaxation);
- symmetry and positive definiteness on jammed REVs;
- central finite differences of rev.deform on a bonded 150-sphere REV in its elastic
  range: condensed within a few %, affine measurably stiffer (measured when written:
  condensed 0.2–0.4 %, affine 25–36 % per plane-strain column, for h = 3e-6 and 1e-5);
- sliding lowers the condensed tangent;
- the consistent damage tangent of one bond against finite differences of the damage law;
- no contact network -> NoContactNetwork (a ValueError).
"""
import copy
import math

import numpy as np
import pytest
from numba import njit

import rev
from rev import BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams
from rev.contact import law_params
from rev.damage import damage_update

from bonds import bond_stiffness
from rev.interactions import _branch, _contact_stiffness
from rev.tangent import (NoContactNetwork, TangentOptions, affine_norm, affine_tangent,
                         condensed_tangent)

#: (i, j) tensor indices of the six 3D Voigt components (xx, yy, zz, yz, xz, xy)
VOIGT_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


def voigt6_to_tensor(C6) -> np.ndarray:
    """The minor-symmetric tensor C_ijkl (3,3,3,3) of a 6×6 Voigt tangent whose columns
    are engineering strains: σ_ij = C_ijkl ε_kl with C_ijkl = C6[v(ij), v(kl)]
    (the two shear terms ε_kl + ε_lk = γ make the factor 2 of γ cancel)."""
    C6 = np.asarray(C6, float)
    assert C6.shape == (6, 6), C6.shape
    idx = np.empty((3, 3), int)
    for a_, (p, q) in enumerate(VOIGT_PAIRS):
        idx[p, q] = idx[q, p] = a_
    return C6[idx[:, :, None, None], idx[None, None, :, :]]


def condensed(a, *, damaging=None, sliding=None, coulomb_coupling=False, **options):
    """rev.tangent.condensed_tangent with its TangentOptions as keywords; the Coulomb
    coupling off unless asked (the symmetric sliding branch these oracles hold)."""
    return condensed_tangent(a, TangentOptions(coulomb_coupling=coulomb_coupling, **options),
                             damaging=damaging, sliding=sliding)


def plane_strain(C6):
    """Rows/columns (xx, yy, xy) of a 6×6 Voigt tangent: the FE's plane-strain block."""
    ix = np.array([0, 1, 5])
    return np.asarray(C6)[np.ix_(ix, ix)]


# ------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def bonded():
    return rev.prepare(ParticleParams(n_particles=150), bonds=BondParams(chi_star=2.0),
                       sigma0=20e6, seed=11)


@pytest.fixture(scope="module")
def frictional():
    return rev.prepare(ParticleParams(n_particles=150), bonds=BondParams(enabled=False),
                       sigma0=20e6, seed=11)


def simple_cubic(n=5, radius=1e-3, spacing=1.998e-3, kn=1e7, kt=4e6, friction=0.5):
    g = np.arange(n)
    s = (np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T + 0.5) / n
    pp = ParticleParams(n_particles=n ** 3, radius_min=radius, radius_max=radius)
    cp = ContactParams(kn=kn, kt=kt, friction=friction)
    return rev.Assembly(pp, cp, BondParams(enabled=False), DynamicsParams(), ServoParams(),
                        np.full(n ** 3, radius), s, n * spacing * np.eye(3))


def arrays_of(a):
    return {k: v.copy() for k, v in a.state_dict().items() if k != "meta_json"}


# ------------------------------------------------------------------ lattice oracle
def test_simple_cubic_affine_is_analytic_and_condensed_equals_affine():
    kn, kt, spacing = 1e7, 4e6, 1.998e-3
    a = simple_cubic(kn=kn, kt=kt, spacing=spacing)
    rev.run(a, rev.CellControl.fixed(), 1)          # builds the Verlet list
    assert a.pair_i.size == 3 * a.n_particles
    before = arrays_of(a)
    C_aff = affine_tangent(a)
    C_con = condensed(a)
    # per particle: 3 contacts, d = spacing along an axis; V = N·spacing³
    expected = np.diag([kn / spacing] * 3 + [kt / (2 * spacing)] * 3)
    np.testing.assert_allclose(C_aff, expected, rtol=1e-12, atol=1e-9 * kn / spacing)
    np.testing.assert_allclose(C_con, C_aff, rtol=1e-9, atol=1e-9 * kn / spacing)
    # read-only
    after = arrays_of(a)
    assert all(np.array_equal(before[k], after[k]) for k in before)
    # a never-stepped assembly (no Verlet list yet) gives the same
    fresh = simple_cubic(kn=kn, kt=kt, spacing=spacing)
    np.testing.assert_allclose(affine_tangent(fresh), C_aff, rtol=1e-12)
    # conversions: tensor entries and the plane-strain block
    T = voigt6_to_tensor(C_aff)
    assert T.shape == (3, 3, 3, 3)
    assert T[0, 0, 0, 0] == pytest.approx(kn / spacing)
    assert T[0, 1, 0, 1] == T[1, 0, 0, 1] == T[0, 1, 1, 0] == pytest.approx(kt / (2 * spacing))
    P = plane_strain(C_aff)
    np.testing.assert_allclose(P, np.diag([kn / spacing, kn / spacing, kt / (2 * spacing)]))


def test_voigt_conventions_engineering_shear():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    C6 = A @ A.T
    T = voigt6_to_tensor(C6)
    # minor and major symmetry of the tensor
    np.testing.assert_array_equal(T, T.transpose(1, 0, 2, 3))
    np.testing.assert_array_equal(T, T.transpose(0, 1, 3, 2))
    # σ_ij = C_ijkl ε_kl equals C6 · (ε with engineering shear)
    e = rng.normal(size=(3, 3))
    e = 0.5 * (e + e.T)
    sig = np.einsum("ijkl,kl->ij", T, e)
    ev = np.array([e[0, 0], e[1, 1], e[2, 2], 2 * e[1, 2], 2 * e[0, 2], 2 * e[0, 1]])
    sv = C6 @ ev
    np.testing.assert_allclose(sv, [sig[0, 0], sig[1, 1], sig[2, 2], sig[1, 2], sig[0, 2],
                                    sig[0, 1]], rtol=1e-12, atol=1e-12)
    # plane strain: (εxx, εyy, γxy) with εzz = γxz = γyz = 0
    e2 = np.array([ev[0], ev[1], ev[5]])
    ev2 = np.array([ev[0], ev[1], 0, 0, 0, ev[5]])
    np.testing.assert_allclose(plane_strain(C6) @ e2, (C6 @ ev2)[[0, 1, 5]], rtol=1e-12)


# --------------------------------------------------- symmetry, definiteness, switch
@pytest.mark.parametrize("which", ["frictional", "bonded"])
def test_symmetric_and_positive_definite_on_jammed_rev(which, request):
    a = request.getfixturevalue(which)
    C_aff = affine_tangent(a)
    C_con = condensed(a, include_sliding=False)       # sticking by construction
    for C in (C_aff, C_con):
        assert np.abs(C - C.T).max() <= 1e-10 * np.abs(C).max()
        assert np.linalg.eigvalsh(0.5 * (C + C.T)).min() > 0.0
    # the affine operator bounds the relaxed one (Voigt bound): C_aff − C_con is PSD
    assert np.linalg.eigvalsh(C_aff - 0.5 * (C_con + C_con.T)).min() > -1e-9 * np.abs(C_aff).max()


@pytest.mark.parametrize("which", ["frictional", "bonded"])
def test_affine_norm_is_the_norm_of_the_affine_tangent(which, request):
    """The refined sliding branch's check compares norms with affine_norm (a faster
    contraction): it must be the Frobenius norm of affine_tangent to round-off."""
    a = request.getfixturevalue(which)
    assert affine_norm(a) == pytest.approx(np.linalg.norm(affine_tangent(a)), rel=1e-13)
    plane = np.ix_((0, 1, 5), (0, 1, 5))       # the principal block, for the iterative solver
    assert affine_norm(a, columns=(0, 1, 5)) == pytest.approx(
        np.linalg.norm(affine_tangent(a)[plane]), rel=1e-13)


def test_frictionless_rotation_dofs_do_not_break_the_factorisation(frictional):
    a = frictional.replace(contact=ContactParams(friction=0.0))
    C = condensed(a)               # every contact free tangentially: no spin stiffness
    assert np.all(np.isfinite(C))
    assert np.abs(C - C.T).max() <= 1e-8 * np.abs(C).max()
    assert np.linalg.eigvalsh(0.5 * (C + C.T))[[0, 1, 2]].max() > 0
    assert np.linalg.norm(C) < np.linalg.norm(condensed(frictional, include_sliding=False))


# ----------------------------------------------------------- finite differences
def _fd_plane_strain(a, h, relax_tol=1e-5, relax_max_steps=100000):
    cols = []
    for c in range(3):
        E = np.zeros((3, 3))
        if c == 0:
            E[0, 0] = h
        elif c == 1:
            E[1, 1] = h
        else:
            E[0, 1] = E[1, 0] = h / 2        # γxy = h
        s = []
        for sign in (1.0, -1.0):
            b = a.copy()
            out = rev.deform(b, sign * E, 200, relax_tol=relax_tol,
                             relax_max_steps=relax_max_steps)
            assert out["status"] == 0 and out["broken_opening_call"] + out["broken_shear_call"] == 0
            st = out["stress"]
            s.append(np.array([st[0, 0], st[1, 1], st[0, 1]]))
        cols.append((s[0] - s[1]) / (2 * h))
    return np.array(cols).T


def test_against_finite_differences_of_deform(bonded):
    C_con = plane_strain(condensed(bonded))
    C_aff = plane_strain(affine_tangent(bonded))
    fds = [_fd_plane_strain(bonded, h) for h in (3e-6, 1e-5)]
    # the FD itself is stable across perturbation sizes
    spread = np.linalg.norm(fds[0] - fds[1], axis=0) / np.linalg.norm(fds[1], axis=0)
    assert spread.max() < 0.01, spread
    C_fd = 0.5 * (fds[0] + fds[1])
    err_con = np.linalg.norm(C_con - C_fd, axis=0) / np.linalg.norm(C_fd, axis=0)
    err_aff = np.linalg.norm(C_aff - C_fd, axis=0) / np.linalg.norm(C_fd, axis=0)
    print("FD relative error per column (exx, eyy, gxy): condensed", err_con,
          "affine", err_aff, "FD spread", spread)
    assert err_con.max() < 0.03, err_con
    assert np.all(err_con < err_aff)
    assert np.all(err_aff > 0.1)
    assert np.all(np.diag(C_aff) > 1.1 * np.diag(C_fd))   # affine overestimates


# ---------------------------------------------------------------------- sliding
def test_sliding_reduces_the_condensed_tangent(frictional):
    b = frictional.copy()
    rate = np.diag([-1.0, 1.0, 0.0]) * 0.004 / (4000 * b.time_step)
    assert rev.run(b, rev.CellControl.strain_rate(rate), 4000).ok    # ε = ∓0.4 %, no relaxation
    m = rev.measure(b)
    assert m["n_sliding"] >= 0.05 * m["n_contacts"]
    C_slide = condensed(b)
    C_stick = condensed(b, include_sliding=False)
    assert np.linalg.norm(C_slide) < 0.97 * np.linalg.norm(C_stick)
    # removing stiffness can only soften: C_stick − C_slide is PSD (both symmetric)
    assert np.abs(C_slide - C_slide.T).max() <= 1e-8 * np.abs(C_slide).max()
    assert np.linalg.eigvalsh(C_stick - C_slide).min() > -1e-8 * np.abs(C_stick).max()
    # sliding does not enter the affine operator
    assert np.linalg.norm(affine_tangent(b)) > np.linalg.norm(C_stick)


# ----------------------------------------------------------------------- damage
def _bond_force(n, opening, u, chi_old, bp):
    chi, dmg = damage_update(opening, np.linalg.norm(u), chi_old, bp.delta_n0,
                             bp.delta_t0, bp.alpha, bp.chi_star)
    return (1.0 - dmg) * (bp.kn * opening * n + bp.kt * u)


@pytest.mark.parametrize("ratio, chi", [(0.7, 1.3), (0.2, 1.0), (0.95, 1.7), (0.0, 1.2)])
def test_consistent_damage_tangent_of_one_bond(ratio, chi):
    bp = BondParams(chi_star=2.0, kn=1e7, kt=5e6, alpha=4.0)
    rng = np.random.default_rng(7)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    t = np.cross(n, rng.normal(size=3))
    t /= np.linalg.norm(t)
    # a state on the surface of χ: a/χ + (b/χ)^α = 1
    b_ = ratio * chi
    a_ = chi * (1.0 - ratio ** bp.alpha)
    opening, u = a_ * bp.delta_n0, b_ * bp.delta_t0 * t
    D = (chi - 1.0) / (bp.chi_star - 1.0)
    k = bond_stiffness(n[None], [opening], u[None], [chi], [D], bp)[0]
    k_sec = bond_stiffness(n[None], [opening], u[None], [chi], [D], bp, consistent=False)[0]
    assert not np.allclose(k, k_sec)
    P = np.eye(3) - np.outer(n, n)
    f0 = _bond_force(n, opening, u, chi, bp)
    h = 1e-7 * bp.delta_n0
    checked = 0
    for _ in range(12):
        delta = rng.normal(size=3)
        # loading increments only (χ grows): where the bond is pulled further out
        f1 = _bond_force(n, opening + h * n @ delta, u + h * P @ delta, chi, bp)
        chi_new, _ = damage_update(opening + h * n @ delta, np.linalg.norm(u + h * P @ delta),
                                   chi, bp.delta_n0, bp.delta_t0, bp.alpha, bp.chi_star)
        fd = (f1 - f0) / h
        if chi_new > chi:
            np.testing.assert_allclose(k @ delta, fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())
        else:   # unloading: the secant
            np.testing.assert_allclose(k_sec @ delta, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
        checked += chi_new > chi
    assert checked >= 3
    # off the surface the consistent tangent is the secant
    k_in = bond_stiffness(n[None], [0.5 * opening], 0.5 * u[None], [chi], [D], bp)[0]
    np.testing.assert_array_equal(k_in, k_sec)


def test_damage_tangent_against_finite_differences_of_a_damaging_rev(bonded):
    """Uniaxial extension εxx = 0.35 % (bonds damaging, none broken), relaxed; then a
    forward FD in the same (loading) direction. Measured on the protocol-4 packing: FD
    17.05 GPa, condensed with damage 18.52 GPa (8.6 %), secant 20.18 GPa (18 %). (On the
    protocol-3 packing, at 0.4 %: FD 15.1, damage 15.4, secant 19.0 GPa; that packing
    breaks two bonds at 0.4 % now.) The forward FD also sees bonds that start damaging
    inside the increment, which no tangent of the state can: hence 10 %, not less."""
    b = bonded.copy()
    e0, h = 0.0035, 1e-5
    out0 = rev.deform(b, np.diag([e0, 0.0, 0.0]), 4000, relax_tol=1e-5, relax_max_steps=100000)
    assert out0["status"] == 0 and out0["bonds_damaged"] > 0 and out0["bonds_broken"] == 0
    C_dmg = condensed(b)
    C_sec = condensed(b, include_damage=False)
    c = b.copy()
    out1 = rev.deform(c, np.diag([e0 + h, 0.0, 0.0]), 200, relax_tol=1e-5,
                      relax_max_steps=100000)
    assert out1["status"] == 0
    fd = (out1["stress"][0, 0] - out0["stress"][0, 0]) / h
    err_dmg = abs(C_dmg[0, 0] - fd) / fd
    err_sec = abs(C_sec[0, 0] - fd) / fd
    print("damaging REV, C_xxxx: FD", fd, "damage", C_dmg[0, 0], "secant", C_sec[0, 0])
    assert C_dmg[0, 0] < C_sec[0, 0] < affine_tangent(b)[0, 0]
    assert err_dmg < 0.10 and err_dmg < 0.5 * err_sec
    assert np.abs(C_dmg - C_dmg.T).max() > 1e-6 * np.abs(C_dmg).max()   # non-symmetric


# ----------------------------------------------------------- no contact network
def test_no_contact_network_is_reported():
    rng = np.random.default_rng(0)
    gas = rev.Assembly(ParticleParams(n_particles=8), ContactParams(), BondParams(enabled=False),
                       DynamicsParams(), ServoParams(), np.full(8, 3e-4),
                       (np.indices((2, 2, 2)).reshape(3, -1).T + 0.5) / 2
                       + 0.01 * rng.random((8, 3)), 1e-2 * np.eye(3))
    for f in (affine_tangent, affine_norm, condensed_tangent):
        with pytest.raises(NoContactNetwork, match="no contact network"):
            f(gas)
    assert issubclass(NoContactNetwork, ValueError)


def test_broken_and_separated_rev_is_reported(bonded):
    b = bonded.copy()
    b.bond_mode[:] = 0
    b.bond_damage[:] = 1.0
    b.bond_chi[:] = 2.0
    b.h = 1.2 * b.h               # every contact opened (dilute)
    b.needs_list = True
    with pytest.raises(ValueError, match="no contact network"):
        condensed(b)
    with pytest.raises(ValueError, match="no contact network"):
        affine_tangent(b)


def _contacts_by_arrays(a, sliding, cone_band, coulomb_coupling, refine):
    """The contact stiffnesses as the array expressions that rev.interactions._contact_stiffness
    replaced computed them (the reference for its bits)."""
    c = a.contact
    pi, pj, tang = a.pair_i, a.pair_j, a.tang
    d, dist = _branch(a, pi, pj)
    rsum = a.radius[pi] + a.radius[pj]
    touch = dist < rsum
    i, j, d, dist, t = pi[touch], pj[touch], d[touch], dist[touch], tang[touch]
    n = d / dist[:, None]
    nn = n[:, :, None] * n[:, None, :]
    k = c.kn * nn + c.kt * (np.eye(3)[None] - nn)
    k_aff = k.copy()
    if refine:
        fmax = c.friction * c.kn * (rsum[touch] - dist)
        t2 = np.einsum("mk,mk->m", t, t)
        if sliding is None:
            slide = (t2 >= fmax * fmax * (1.0 - 1e-12)) & (fmax > 0.0)
        else:
            slide = sliding[touch] & (fmax > 0.0) & (t2 > 0.0)
        if cone_band > 0.0:
            slide |= (t2 >= (fmax * (1.0 - cone_band)) ** 2) & (fmax > 0.0) & (t2 > 0.0)
        s = t[slide] / np.sqrt(t2[slide])[:, None]
        k[slide] -= c.kt * s[:, :, None] * s[:, None, :]
        if coulomb_coupling:
            k[slide] -= (c.friction * c.kn) * s[:, :, None] * n[slide][:, None, :]
        free = fmax <= 0.0
        k[free] = c.kn * nn[free]
    ri = 0.5 * (dist + a.radius[i] - a.radius[j])
    rj = 0.5 * (dist - a.radius[i] + a.radius[j])
    return i, j, d, n, ri, rj, k, k_aff


@pytest.fixture(scope="module")
def sheared_bonded(bonded_rev):
    """The bonded REV after a γ = 1 % shear (bonds damage, a few contacts slide)."""
    from rev.point import RevParams, respond
    E = np.zeros((3, 3))
    E[0, 1] = E[1, 0] = 0.5e-2
    return respond(bonded_rev, E, RevParams(particles=150, chi_star=2.0)).trial


@pytest.mark.parametrize("refine, mask, cone_band, coulomb",
                         [(True, True, 0.1, True), (True, False, 0.0, False),
                          (True, False, 0.1, True), (False, True, 0.1, True)])
def test_contact_stiffness_kernel_gives_the_bits_of_the_array_expressions(
        sheared_bonded, refine, mask, cone_band, coulomb):
    """The numba pass over the Verlet pairs (rev.interactions._contact_stiffness) against the
    array code it replaced, bitwise (signs of zeros included), on a sheared bonded REV with
    sliding contacts, both from the same branch vectors."""
    a = sheared_bonded
    sliding = a.sliding.astype(bool)
    assert sliding.any()                         # the Coulomb cap held some contacts
    if not mask and cone_band == 0.0:
        # the kernel's own test |Ft| >= μ·Fn: whether a contact the cap held during the
        # call still sits on its cone at the final positions is the last bits of the
        # trajectory (none did on an AVX-512 machine while numpy's pow set the masses),
        # so the tangential forces of those contacts are put 1e-6 outside their cones,
        # for the kernel and the array code alike
        a = copy.copy(a)
        a.tang = a.tang.copy()
        _, dist = _branch(a, a.pair_i, a.pair_j)
        fmax = a.contact.friction * a.contact.kn * (a.radius[a.pair_i] + a.radius[a.pair_j]
                                                    - dist)
        norm = np.linalg.norm(a.tang, axis=1)
        on = sliding & (fmax > 0.0) & (norm > 0.0)
        a.tang[on] *= ((1.0 + 1e-6) * fmax[on] / norm[on])[:, None]
    ref = _contacts_by_arrays(a, sliding if mask else None, cone_band, coulomb, refine)
    pi, pj = a.pair_i.astype(np.int64), a.pair_j.astype(np.int64)
    d, dist = _branch(a, pi, pj)
    got = _contact_stiffness(pi, pj, d, dist, np.ascontiguousarray(a.tang), a.radius,
                             sliding if mask else np.zeros(1, np.bool_), mask,
                             law_params(a), cone_band, coulomb, refine)
    if refine:
        assert not np.array_equal(got[6], got[7])  # some contacts slide
    for name, x, y in zip("i j d n ri rj k k_affine".split(), got, ref):
        assert x.shape == y.shape and np.array_equal(x, y), name
        assert np.array_equal(np.signbit(x), np.signbit(y)), name


def _bonds_by_arrays(n, opening, disp, chi, damage, bonds, consistent, surface_tol, damaging):
    """Intact bonds' stiffnesses as the array expressions that rev.interactions._bond_k
    replaced computed them (the reference for its bits)."""
    keep = 1.0 - damage
    nn = n[:, :, None] * n[:, None, :]
    k = keep[:, None, None] * (bonds.kn * nn + bonds.kt * (np.eye(3)[None] - nn))
    if not (consistent and bonds.chi_star > 1.0):
        return k
    dn0, dt0, alpha = bonds.delta_n0, bonds.delta_t0, bonds.alpha
    ut = np.sqrt(np.einsum("bk,bk->b", disp, disp))
    aa, bb = opening / dn0, ut / dt0
    chi = np.maximum(chi, 1.0)
    # numpy's power loop squares for α = 2 and otherwise calls the C library's pow here
    # (on an AVX512 CPU it calls SVML's: the reference is the C library's)
    base = bb / chi
    pw = base ** alpha if alpha == 2.0 else np.array([math.pow(x, alpha) for x in base])
    on = damaging if damaging is not None else aa / chi + pw - 1.0 > -surface_tol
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


@pytest.mark.parametrize("alpha", [4.0, 2.0, 1.5, 1.0])
def test_bond_stiffness_kernel_gives_the_bits_of_the_array_expressions(sheared_bonded,
                                                                        alpha):
    """rev.interactions.bond_stiffness (one numba pass, _bond_k) and the bond list of
    interactions (_bond_stiffnesses) against the array code they replaced, bitwise
    (signs of zeros included): secant and consistent, the damage-surface test and the
    mask, a bond without tangential displacement, α on and off numpy's fast path of
    ``**`` (α = 2: a square, not pow)."""
    from dataclasses import replace

    from rev.interactions import SURFACE_TOL, _bond_constants, _bond_stiffnesses
    a = sheared_bonded
    bonds = replace(a.bonds, alpha=alpha)
    alive = np.flatnonzero(a.bond_mode < 0)
    i, j = a.bond_i[alive].astype(np.int64), a.bond_j[alive].astype(np.int64)
    d, dist = _branch(a, i, j)
    n = d / dist[:, None]
    opening = dist - a.bond_ref[alive]
    chi, damage = a.bond_chi[alive], a.bond_damage[alive]
    mask = chi > 1.0
    assert 0 < mask.sum() < mask.size             # some bonds damaged, some not
    disp = a.bond_disp[alive].copy()
    z = np.flatnonzero(mask)[0]
    disp[z] = 0.0                  # a damaging bond with |δt| = 0: t̂ and its term are zero
    for consistent, damaging in ((False, None), (True, None), (True, mask)):
        ref = _bonds_by_arrays(n, opening, disp, chi, damage, bonds, consistent,
                               SURFACE_TOL, damaging)
        got = bond_stiffness(n, opening, disp, chi, damage, bonds, consistent=consistent,
                             damaging=damaging)
        assert np.array_equal(got, ref) and np.array_equal(np.signbit(got), np.signbit(ref))
        use = damaging is not None
        lists = _bond_stiffnesses(i, j, d, dist, a.bond_ref[alive], disp, chi, damage,
                                  damaging if use else np.zeros(1, np.bool_), use, a.radius,
                                  *_bond_constants(bonds), consistent, SURFACE_TOL, True)
        keep = np.any(ref != 0.0, axis=(1, 2))
        sec = _bonds_by_arrays(n, opening, disp, chi, damage, bonds, False, 0.0, None)
        keep_s = np.any(sec != 0.0, axis=(1, 2))
        expect = (i[keep], j[keep], d[keep], n[keep],
                  0.5 * (dist + a.radius[i] - a.radius[j])[keep],
                  0.5 * (dist - a.radius[i] + a.radius[j])[keep], ref[keep],
                  d[keep_s], sec[keep_s])
        for name, x, y in zip("i j d n ri rj k d_secant k_secant".split(), lists, expect):
            assert x.shape == y.shape and np.array_equal(x, y), (name, consistent)
            assert np.array_equal(np.signbit(x), np.signbit(y)), (name, consistent)
        assert consistent == (not np.array_equal(ref, sec))   # the damage terms act
        if damaging is not None:
            assert not np.array_equal(ref[z], sec[z])             # also on bond z


def test_pair_index_is_numpy_unique_of_the_pair_keys():
    """rev.blocks.pair_index (a counting sort) against np.unique of min·N + max:
    the same pairs in the same order and the same inverse, with repeated pairs, both
    orientations and a particle paired with its own periodic image."""
    from rev.blocks import pair_index as _pair_index
    rng = np.random.default_rng(5)
    N = 40
    i = rng.integers(0, N, 300)
    j = rng.integers(0, N, 300)
    j[:5] = i[:5]                                 # own images
    i[10:20], j[10:20] = j[20:30], i[20:30]       # the same pairs reversed
    key = np.minimum(i, j) * N + np.maximum(i, j)
    pairs, inv = np.unique(key, return_inverse=True)
    pa, pb, of = _pair_index(i.astype(np.int64), j.astype(np.int64), N)
    assert np.array_equal(pa, pairs // N) and np.array_equal(pb, pairs % N)
    assert np.array_equal(of, inv.reshape(-1))



@njit
def _dense_assembly(i, j, d, n, ri, rj, k, pair_of, n_particles, n_pairs):
    """rev.blocks.assemble_blocks as it was before it skipped B's zeros: the
    dense 3×18 products (the reference for its bits)."""
    diag = np.zeros((n_particles, 6, 6))
    k_ab = np.zeros((n_pairs, 6, 6))
    k_ba = np.zeros((n_pairs, 6, 6))
    k_ue = np.zeros((n_particles, 6, 6))
    k_eu = np.zeros((n_particles, 6, 6))
    k_ee = np.zeros((6, 6))
    B = np.zeros((3, 18))
    kB = np.zeros((3, 18))
    loc = np.zeros((18, 18))
    for m in range(i.shape[0]):
        nx, ny, nz = n[m, 0], n[m, 1], n[m, 2]
        B[:, :] = 0.0
        for c in range(3):
            B[c, c] = -1.0
            B[c, 6 + c] = 1.0
        # −(r θ) × n = r·[n]×·θ (the columns of θ_i, θ_j)
        for side in range(2):
            c = 3 if side == 0 else 9
            r = ri[m] if side == 0 else rj[m]
            B[0, c + 1] = -nz * r
            B[0, c + 2] = ny * r
            B[1, c + 0] = nz * r
            B[1, c + 2] = -nx * r
            B[2, c + 0] = -ny * r
            B[2, c + 1] = nx * r
        B[0, 12] = d[m, 0]
        B[1, 13] = d[m, 1]
        B[2, 14] = d[m, 2]
        B[1, 15] = 0.5 * d[m, 2]
        B[2, 15] = 0.5 * d[m, 1]
        B[0, 16] = 0.5 * d[m, 2]
        B[2, 16] = 0.5 * d[m, 0]
        B[0, 17] = 0.5 * d[m, 1]
        B[1, 17] = 0.5 * d[m, 0]
        for r_ in range(3):
            for c in range(18):
                kB[r_, c] = k[m, r_, 0] * B[0, c] + k[m, r_, 1] * B[1, c] + k[m, r_, 2] * B[2, c]
        for r_ in range(18):
            for c in range(18):
                loc[r_, c] = B[0, r_] * kB[0, c] + B[1, r_] * kB[1, c] + B[2, r_] * kB[2, c]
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
                    k_ab[p, r_, c] += loc[r_, 6 + c]
                    k_ba[p, r_, c] += loc[6 + r_, c]
                elif a > b:
                    k_ab[p, r_, c] += loc[6 + r_, c]
                    k_ba[p, r_, c] += loc[r_, 6 + c]
                else:         # a particle with its own periodic image (a tiny cell)
                    diag[a, r_, c] += loc[r_, 6 + c] + loc[6 + r_, c]
    return diag, k_ab, k_ba, k_ue, k_eu, k_ee



def test_block_assembly_gives_the_bits_of_the_dense_products(sheared_bonded):
    """rev.blocks.assemble_blocks, which skips B's structural zeros, against the dense
    3×18 products it replaced, bitwise (signs of zeros included), on the interactions of
    a sheared bonded REV (contacts sliding, bonds damaging) — and on the same list with
    every interaction's i and j swapped (the K_ab / K_ba branch) and one pair made a
    particle's own image."""
    from rev.blocks import assemble_blocks as _assemble_blocks, pair_index as _pair_index
    from rev.interactions import interactions
    a = sheared_bonded
    i, j, d, n, ri, rj, k = interactions(a, TangentOptions(cone_band=0.1,
                                                           coulomb_coupling=True))
    N = a.n_particles
    for swap in (False, True):
        ii, jj = (j, i) if swap else (i, j)
        ii, jj = ii.astype(np.int64).copy(), jj.astype(np.int64).copy()
        if swap:
            jj[0] = ii[0]
        pa, pb, of = _pair_index(ii, jj, N)
        args = (ii, jj, np.ascontiguousarray(d), np.ascontiguousarray(n), ri, rj,
                np.ascontiguousarray(k), of, N, pa.size)
        got, ref = _assemble_blocks(*args), _dense_assembly(*args)
        for name, x, y in zip("diag k_ab k_ba k_ue k_eu k_ee".split(), got, ref):
            assert np.array_equal(x, y), (name, swap)
            assert np.array_equal(np.signbit(x), np.signbit(y)), (name, swap)


def test_a_damage_mask_of_the_wrong_length_is_refused(bonded):
    """``damaging`` must hold one entry per bond of the assembly (n_bonds)."""
    with pytest.raises(ValueError, match="damaging has"):
        condensed(bonded, damaging=np.zeros(bonded.n_bonds + 1, bool))
    with pytest.raises(IndexError):
        affine_norm(bonded, columns=(0, 6))


def test_tangent_options_default_to_rev_params_and_name_each_bad_field():
    """One default for each option the REV call also has (RevParams), and a ValueError
    naming the field and its valid range for a bad value; columns normalised to a tuple."""
    from rev.point import RevParams
    o, p = TangentOptions(), RevParams()
    assert (o.coulomb_coupling, o.solver, o.tol) == (p.coulomb_coupling, p.tangent_solver,
                                                     p.tangent_tol)
    assert TangentOptions(columns=np.array([0, 1, 5])).columns == (0, 1, 5)
    for field, value, valid in [("include_sliding", 1, "true or false"),
                                ("coulomb_coupling", "yes", "true or false"),
                                ("damage_surface_tol", -1e-3, ">= 0"),
                                ("cone_band", 1.0, "[0, 1)"), ("cone_band", np.nan, "[0, 1)"),
                                ("solver", "cholesky", "'direct', 'iterative'"),
                                ("tol", 0.0, "(0, 1)"), ("tol", True, "(0, 1)"),
                                ("columns", (0, 6), "0..5"), ("columns", (1, 1), "distinct"),
                                ("columns", 3, "None or")]:
        with pytest.raises(ValueError, match=f"TangentOptions.{field} = .* out of range") as e:
            TangentOptions(**{field: value})
        assert valid in str(e.value), (field, str(e.value))
    with pytest.raises(TypeError, match="TangentOptions or None"):
        condensed_tangent(None, {"solver": "direct"})

"""The block-multifrontal condensed tangent (rev.tangent.condensed_tangent) against the
COO + SuperLU implementation it replaced, kept here (and only here) as the oracle.

Agreement is asked to round-off — relative 1e-10 of the largest entry of the 6×6 — on:
a sticking and a sliding network, damaging bonds (χ* = 2 and 3, after a damaging
increment through rev.respond, with its ``damaging`` mask), frictionless contacts
(μ = 0: free spins), rattlers (dropped DOFs); the no-contact-network error and the
LinAlgError of a stiffness that cannot be factorised are the same; the new ``sliding``
mask reproduces the |Ft| ≥ μFn test; and a repeated call gives the same bits.
"""
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import rev
from rev import BondParams, ContactParams, ParticleParams
from rev.point import RevParams, respond
from rev.blocks import strain_operator as _strain_operator
from bonds import bond_stiffness
from rev.interactions import SURFACE_TOL, _branch, _pairs
from rev.multifrontal import REGULARISATION
from rev.tangent import NoContactNetwork, TangentOptions, condensed_tangent

RTOL = 1e-10


def condensed(a, *, damaging=None, sliding=None, coulomb_coupling=False, **options):
    """rev.tangent.condensed_tangent with its TangentOptions as keywords; the Coulomb
    coupling off unless asked (the symmetric sliding branch these oracles hold)."""
    return condensed_tangent(a, TangentOptions(coulomb_coupling=coulomb_coupling, **options),
                             damaging=damaging, sliding=sliding)


# ------------------------------------------------- the replaced implementation (oracle)
def _projector(n):
    """I − n⊗n, (M,3,3)."""
    return np.eye(3)[None] - n[:, :, None] * n[:, None, :]


def _cross_matrix(n):
    """[n]× (M,3,3): [n]×·v = n × v."""
    z = np.zeros(n.shape[0])
    return np.stack([np.stack([z, -n[:, 2], n[:, 1]], 1),
                     np.stack([n[:, 2], z, -n[:, 0]], 1),
                     np.stack([-n[:, 1], n[:, 0], z], 1)], 1)


def _old_interactions(a, *, include_sliding, include_damage, surface_tol=SURFACE_TOL,
                      damaging=None):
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
            k = c.kn * nn + c.kt * _projector(n)
            if include_sliding:
                fmax = c.friction * c.kn * (rsum[touch] - dist)
                t2 = np.einsum("mk,mk->m", t, t)
                sliding = (t2 >= fmax * fmax * (1.0 - 1e-12)) & (fmax > 0.0)
                free = fmax <= 0.0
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
            k = bond_stiffness(n, dist - a.bond_ref[alive], a.bond_disp[alive],
                               a.bond_chi[alive], a.bond_damage[alive], b,
                               consistent=include_damage, surface_tol=surface_tol,
                               damaging=None if damaging is None else damaging[alive])
            ri = 0.5 * (dist + a.radius[i] - a.radius[j])
            rj = 0.5 * (dist - a.radius[i] + a.radius[j])
            keep = np.any(k != 0.0, axis=(1, 2))
            out.append((i[keep], j[keep], d[keep], n[keep], ri[keep], rj[keep], k[keep]))
    if not out or sum(x[0].size for x in out) == 0:
        raise NoContactNetwork("no contact network")
    return tuple(np.concatenate([x[m] for x in out]) for m in range(7))


def _old_stiffness(a, include_sliding, include_damage, surface_tol, damaging):
    i, j, d, n, ri, rj, k = _old_interactions(a, include_sliding=include_sliding,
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
    kloc = np.matmul(B.transpose(0, 2, 1), np.matmul(k, B))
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


def _old_solve(K_uu, rhs):
    reg = REGULARISATION * np.abs(K_uu.diagonal())
    scale = np.abs(rhs).max()
    for factor in (1.0, 1e4, 1e8):
        Kr = (K_uu + sp.diags(factor * reg)).tocsc()
        for kw in (dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                        options=dict(SymmetricMode=True)), {}):
            try:
                X = spla.splu(Kr, **kw).solve(rhs)
            except RuntimeError:
                continue
            if not np.all(np.isfinite(X)):
                continue
            if np.abs(Kr @ X - rhs).max() <= 1e-8 * scale:
                return X
    raise np.linalg.LinAlgError("K_uu could not be factorised")


def old_condensed_tangent(a, *, include_sliding=True, include_damage=True,
                          damage_surface_tol=SURFACE_TOL, damaging=None):
    """rev.tangent.condensed_tangent as of b764521 (COO assembly, SuperLU)."""
    K, N = _old_stiffness(a, include_sliding, include_damage, damage_surface_tol, damaging)
    nu = 6 * N
    diag = K.diagonal()[:nu]
    scale = np.max(np.abs(diag[:nu].reshape(N, 6)), axis=0)
    kinds = np.tile(np.arange(6), N)
    live = np.abs(diag) > 1e-12 * scale[kinds]
    pin = int(np.argmax(diag.reshape(N, 6)[:, :3].sum(axis=1)))
    live[6 * pin: 6 * pin + 3] = False
    keep = np.flatnonzero(live)
    E = np.arange(nu, nu + 6)
    K_EE = K[E][:, E].toarray()
    if keep.size == 0:
        return K_EE / a.volume
    Kr = K[keep]
    X = _old_solve(Kr[:, keep].tocsc(), Kr[:, E].toarray())
    return np.asarray((K_EE - K[E][:, keep] @ X) / a.volume)


# ------------------------------------------------------------------------ helpers
def assert_same_tangent(a, **kw):
    C_old = old_condensed_tangent(a, **kw)
    C_new = condensed(a, **kw)
    err = np.abs(C_new - C_old).max() / np.abs(C_old).max()
    print("relative difference to the replaced implementation:", err)
    assert err <= RTOL, err
    return C_new


def shear(gamma):
    E = np.zeros((3, 3))
    E[0, 1] = E[1, 0] = 0.5 * gamma
    return E


@pytest.fixture(scope="module", params=[2.0, 3.0], ids=["chi2", "chi3"])
def damaged(request, bonded_rev):
    """(trial state, damaging mask) after a shear increment γ = 1 % that damages bonds."""
    chi_star = request.param
    a = bonded_rev if chi_star == 2.0 else rev.prepare(
        ParticleParams(n_particles=150), bonds=BondParams(chi_star=chi_star), sigma0=20e6,
        seed=11)
    r = respond(a, shear(1e-2), RevParams(particles=150, chi_star=chi_star))
    assert r.status == rev.RevStatus.OK
    damaging = r.trial.bond_chi > a.bond_chi
    assert damaging.sum() >= 5
    return r.trial, damaging


@pytest.fixture(scope="module")
def sheared(frictional_rev):
    """The frictional REV sheared without relaxation: many sliding contacts."""
    b = frictional_rev.copy()
    rate = np.diag([-1.0, 1.0, 0.0]) * 0.004 / (4000 * b.time_step)
    assert rev.run(b, rev.CellControl.strain_rate(rate), 4000).ok
    assert rev.measure(b)["n_sliding"] >= 0.05 * rev.measure(b)["n_contacts"]
    return b


# -------------------------------------------------------------------------- tests
def test_sticking_and_secant(bonded_rev, frictional_rev):
    for a in (bonded_rev, frictional_rev):
        assert_same_tangent(a, include_sliding=False, include_damage=False)
        assert_same_tangent(a)


def test_sliding(sheared):
    C = assert_same_tangent(sheared)
    assert np.linalg.norm(C) < np.linalg.norm(condensed(sheared, include_sliding=False))


def test_damaging_bonds_with_the_mask(damaged):
    a, damaging = damaged
    C = assert_same_tangent(a, damaging=damaging)
    assert np.abs(C - C.T).max() > 1e-6 * np.abs(C).max()      # non-symmetric
    assert_same_tangent(a)                                       # surface-tolerance rule
    assert_same_tangent(a, include_damage=False)


def test_frictionless_free_spins(frictional_rev):
    """μ = 0: every spin about a contact normal is a zero-energy mode, held by the 1e-12
    regularisation alone. Measured when written: 4.3e-11 from the replaced one, whose own
    two pivotings (diagonal, partial) differ by 1.1e-11 here — round-off of this
    conditioning, inside RTOL."""
    a = frictional_rev.replace(contact=ContactParams(friction=0.0))
    assert_same_tangent(a)


def test_rattlers_are_dropped(frictional_rev):
    a = frictional_rev.copy()
    a.radius[0] *= 0.5          # every contact of particle 0 opened: a rattler
    d, dist = _branch(a, a.pair_i, a.pair_j)
    touch = dist < a.radius[a.pair_i] + a.radius[a.pair_j]
    assert 0 not in a.pair_i[touch] and 0 not in a.pair_j[touch]
    assert_same_tangent(a)
    assert_same_tangent(a, include_sliding=False)


def test_no_contact_network_is_reported(bonded_rev):
    b = bonded_rev.copy()
    b.bond_mode[:] = 0
    b.h = 1.2 * b.h
    b.needs_list = True
    for f in (condensed, old_condensed_tangent):
        with pytest.raises(NoContactNetwork, match="no contact network"):
            f(b)


def test_superlu_fallback_and_linalgerror(damaged, monkeypatch):
    """A failed multifrontal factorisation (singular pivot block, or a backward error
    too large) falls back to SuperLU with partial pivoting — the same tangent; when that
    fails too, at every regularisation, LinAlgError (rev.respond: TANGENT_FAILED)."""
    import rev.multifrontal as multifrontal
    a, damaging = damaged
    C = condensed(a, damaging=damaging)

    def singular(*args):
        raise np.linalg.LinAlgError("singular pivot block")

    monkeypatch.setattr(multifrontal, "_multifrontal", singular)
    C_fallback = condensed(a, damaging=damaging)
    assert np.abs(C_fallback - C).max() <= RTOL * np.abs(C).max()
    monkeypatch.undo()
    monkeypatch.setattr(multifrontal, "_residual", lambda *args: np.inf)
    C_fallback = condensed(a, damaging=damaging)
    assert np.abs(C_fallback - C).max() <= RTOL * np.abs(C).max()

    def exactly_singular(*args, **kwargs):
        raise RuntimeError("Factor is exactly singular")

    monkeypatch.setattr(multifrontal.spla, "splu", exactly_singular)
    for f in (condensed, old_condensed_tangent):
        with pytest.raises(np.linalg.LinAlgError):
            f(a, damaging=damaging)
    r = respond(a, a.strain(), RevParams(particles=150))
    assert r.status == rev.RevStatus.TANGENT_FAILED


def test_sliding_mask_replaces_the_coulomb_test(sheared):
    a = sheared
    assert not a.needs_list
    c = a.contact
    d, dist = _branch(a, a.pair_i, a.pair_j)
    fmax = c.friction * c.kn * (a.radius[a.pair_i] + a.radius[a.pair_j] - dist)
    t2 = np.einsum("mk,mk->m", a.tang, a.tang)
    coulomb = (t2 >= fmax * fmax * (1.0 - 1e-12)) & (fmax > 0.0)
    C = condensed(a)
    np.testing.assert_array_equal(condensed(a, sliding=coulomb), C)
    none = np.zeros(a.pair_i.size, bool)
    np.testing.assert_array_equal(condensed(a, sliding=none),
                                  condensed(a, include_sliding=False))
    with pytest.raises(ValueError, match="sliding has"):
        condensed(a, sliding=none[:-1])


def test_same_bits_every_call(damaged):
    a, damaging = damaged
    C = condensed(a, damaging=damaging)
    for _ in range(2):
        np.testing.assert_array_equal(condensed(a, damaging=damaging), C)

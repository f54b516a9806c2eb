"""The Hertz–Mindlin contact law (rev/contact/hertz_mindlin.py) against its formulas.

Two spheres through the force kernel (forces, tangential spring, Coulomb cap, the normal
stiffness the servo sums), the condensed tangent's pair stiffness against finite
differences of that kernel, the stiffness bound that sets the time step, the network's
ω_max, a prepared REV, the condensed tangent of a bonded REV against finite differences
of its strain response, and the parameter checks. The reference formulas are written
here from LAMMPS ``pair_style granular`` (hertz/material, tangential mindlin with
k_t = 8 G_eff, one material for both grains), not taken from the module.
"""
import math

import numpy as np
import pytest

from kinematic import Pair
from rev import (Assembly, BondParams, ContactParams, DynamicsParams, ParticleParams,
                 RevParams, ServoParams, prepare)
from rev.contact import LAWS, law_params, normal_force, stiffness_bound
from rev.stability import omega_max
from rev.interactions import _contact_stiffness

E, NU, MU = 70e9, 0.25, 0.5
HM = ContactParams(law="hertz_mindlin", young_modulus=E, poisson_ratio=NU, friction=MU)
E_STAR = 1.0 / (2.0 * (1.0 - NU ** 2) / E)                 # (Σ (1 − ν²)/E)⁻¹
G_STAR = 1.0 / (2.0 * 2.0 * (2.0 - NU) * (1.0 + NU) / E)   # (Σ 2(2 − ν)(1 + ν)/E)⁻¹
R0, R1 = 1e-3, 0.6e-3
R_STAR = R0 * R1 / (R0 + R1)


def hertz_force(overlap, r_star=R_STAR):
    return 4.0 / 3.0 * E_STAR * math.sqrt(r_star) * overlap ** 1.5


def hertz_kn(overlap, r_star=R_STAR):
    return 2.0 * E_STAR * math.sqrt(r_star * overlap)


def mindlin_kt(overlap, r_star=R_STAR):
    return 8.0 * G_STAR * math.sqrt(r_star * overlap)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


N = unit([1.0, 2.0, -0.5])                       # the contact normal of the tests
T1 = unit(np.cross(N, [0.0, 0.0, 1.0]))          # two tangent directions
T2 = np.cross(N, T1)


def pair(overlap, tang=(0.0, 0.0, 0.0), shift=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)):
    """Spheres R0 at the origin and R1 along N at this overlap, sphere 1 moved by
    ``shift`` with ``velocity``, the stored tangential force ``tang``."""
    p = Pair(r0=R0, r1=R1, x1=tuple((R0 + R1 - overlap) * N + np.asarray(shift)),
             contact=HM, mu=MU)
    p.tang[0] = tang
    p.vel[1] = velocity
    return p


def seen_by_the_kernel(p):
    """(overlap δ, normal n, branch d) of the pair as the kernel computes them from the
    reduced positions (at δ ≪ |d| the rounding of |d| matters: δ = 1e-9 m of |d| = 1.6 mm
    is known to ≈ 4e-10 relative only)."""
    pos = np.mod(p.x / p.box + 0.5, 1.0)
    a = pos[1] - pos[0]
    a -= np.floor(a + 0.5)
    d = p.box * a
    dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    return (p.radius[0] + p.radius[1]) - dist, d / dist, d


@pytest.mark.parametrize("overlap", [1e-9, 1e-7, 2e-6, 1e-5])
def test_two_spheres_normal_force_and_stiffness_are_hertz(overlap):
    p = pair(overlap)
    force, torque, _, counts = p.forces()
    delta, n, d = seen_by_the_kernel(p)
    assert delta == pytest.approx(overlap, rel=1e-8)
    fn = hertz_force(delta)
    np.testing.assert_allclose(force[0], -fn * n, rtol=1e-12, atol=1e-12 * fn)
    np.testing.assert_allclose(force[1], fn * n, rtol=1e-12, atol=1e-12 * fn)
    assert np.all(torque == 0.0) and counts[0] == 1 and counts[1] == 0
    # the servo's affine stiffness Σ kn (n_a d_a)²: kn = dFn/dδ = 2 E* sqrt(R* δ)
    np.testing.assert_allclose(p.out.stiff_diag, hertz_kn(delta) * (n * d) ** 2, rtol=1e-12)
    # and kn is dFn/dδ
    law = LAWS["hertz_mindlin"].params(HM, (0.0, 0.0, 1.0, 1.0, 1.0, 1.0), 1e-8)
    h = 1e-6 * overlap
    fd = (normal_force(law, overlap + h, R0, R1)
          - normal_force(law, overlap - h, R0, R1)) / (2 * h)
    np.testing.assert_allclose(fd, hertz_kn(overlap), rtol=1e-8)


def test_tangential_spring_is_mindlin_and_capped_by_coulomb():
    overlap, dt, v = 2e-6, 1e-8, 0.01
    p = pair(overlap, velocity=v * T1)
    force, _, _, counts = p.forces(dt=dt)
    delta, n, _ = seen_by_the_kernel(p)
    ft = mindlin_kt(delta) * v * dt             # on i, towards j's displacement
    np.testing.assert_allclose(p.tang[0], ft * T1, rtol=1e-12, atol=1e-12 * ft)
    np.testing.assert_allclose(force[0], -hertz_force(delta) * n + ft * T1, rtol=1e-12,
                               atol=1e-12 * hertz_force(delta))
    assert counts[1] == 0
    # a slip far beyond the cap: |Ft| = μ Fn, counted as sliding
    p = pair(overlap, velocity=1e3 * T2)
    _, _, _, counts = p.forces(dt=dt)
    np.testing.assert_allclose(p.tang[0], MU * hertz_force(delta) * T2, rtol=1e-12,
                               atol=1e-12 * hertz_force(delta))
    assert counts[1] == 1


def _tangent_k(overlap, tang):
    """The condensed tangent's 3×3 stiffness of the pair (rev.interactions._contact_stiffness,
    sliding detected by |t| ≥ μFn, Coulomb coupling on)."""
    p = pair(overlap, tang)
    d = (p.x[1] - p.x[0])[None, :]
    law = LAWS["hertz_mindlin"].params(HM, (0.0, 0.0, 1.0, 1.0, 1.0, 1.0), 1e-8)
    got = _contact_stiffness(np.array([0]), np.array([1]), d, np.sqrt((d * d).sum(axis=1)),
                             p.tang.copy(), p.radius, np.zeros(1, np.bool_), False, law, 0.0,
                             True, True)
    return got[6][0]


def _force_on_i(overlap, tang, delta, dt=1e-8):
    """The force on sphere 0 after one step in which sphere 1 moved by ``delta``."""
    p = pair(overlap, tang, shift=delta, velocity=np.asarray(delta) / dt)
    return p.forces(dt=dt)[0][0]


def test_pair_stiffness_sticking_is_the_derivative_of_the_force():
    """dF_i = k·Δ for Δ the displacement of j: central differences of the force kernel,
    each direction. The tangent omits the geometric terms (the rotation of n with a
    transverse Δ), of relative size ≈ Fn/(kt·|d|) ≈ 2e-4 here."""
    overlap = 1e-3 * R_STAR
    tang = 0.3 * MU * hertz_force(overlap) * T1     # sticking, inside the cone
    k = _tangent_k(overlap, tang)
    np.testing.assert_allclose(k, hertz_kn(overlap) * np.outer(N, N)
                               + mindlin_kt(overlap) * (np.eye(3) - np.outer(N, N)),
                               rtol=1e-12, atol=1e-12 * hertz_kn(overlap))
    h = 1e-4 * overlap
    for e in (N, T1, T2):
        fd = (_force_on_i(overlap, tang, h * e) - _force_on_i(overlap, tang, -h * e)) / (2 * h)
        np.testing.assert_allclose(fd, k @ e, rtol=0, atol=1e-3 * np.abs(k).max())


def test_pair_stiffness_sliding_is_the_derivative_of_the_capped_force():
    """On the cone (|t| = μFn, slipping along s): no stiffness along s, kt across it in the
    tangent plane, and the Coulomb coupling −μ·kn s⊗n (the cap follows Fn). Finite
    differences in directions that keep the contact sliding: forward along s (further
    slip) and along n (separation: the cap shrinks), central across s."""
    overlap = 1e-3 * R_STAR
    s = T1
    fn = normal_force(law_params_hm(), overlap, R0, R1)
    tang = MU * fn * s
    k = _tangent_k(overlap, tang)
    kn, kt = hertz_kn(overlap), mindlin_kt(overlap)
    expected = (kn * np.outer(N, N) + kt * (np.eye(3) - np.outer(N, N) - np.outer(s, s))
                - MU * kn * np.outer(s, N))
    np.testing.assert_allclose(k, expected, rtol=1e-12, atol=1e-12 * kn)
    h = 1e-4 * overlap
    f0 = _force_on_i(overlap, tang, np.zeros(3))
    for e in (N, s):
        fd = (_force_on_i(overlap, tang, h * e) - f0) / h
        np.testing.assert_allclose(fd, k @ e, rtol=0, atol=1e-3 * np.abs(k).max())
    fd = (_force_on_i(overlap, tang, h * T2) - _force_on_i(overlap, tang, -h * T2)) / (2 * h)
    np.testing.assert_allclose(fd, k @ T2, rtol=0, atol=1e-3 * np.abs(k).max())


def law_params_hm():
    return LAWS["hertz_mindlin"].params(HM, (0.0, 0.0, 1.0, 1.0, 1.0, 1.0), 1e-8)


def test_stiffness_bound_is_the_largest_pair_at_dt_overlap():
    particles = ParticleParams(n_particles=50, radius_min=250e-6, radius_max=350e-6)
    for f in (0.01, 0.05, 0.2):
        contact = ContactParams(law="hertz_mindlin", young_modulus=E, poisson_ratio=NU,
                                dt_overlap=f)
        r_star = 0.5 * particles.radius_max
        kn, kt = stiffness_bound(contact, particles)
        np.testing.assert_allclose((kn, kt), (hertz_kn(f * r_star, r_star),
                                              mindlin_kt(f * r_star, r_star)), rtol=1e-13)
        # the kernel's kn of two largest spheres at that overlap is the bound
        r = particles.radius_max
        p = Pair(r0=r, r1=r, x1=tuple((2 * r - f * r_star) * N), contact=contact)
        p.forces()
        d = (2 * r - f * r_star) * N
        np.testing.assert_allclose(p.out.stiff_diag, kn * (N * d) ** 2, rtol=1e-11)


def test_time_step_is_set_by_the_hertz_mindlin_bound():
    particles = ParticleParams(n_particles=2)
    radius = np.array([particles.radius_min, particles.radius_max])
    box = 20 * particles.radius_max
    for bonds in (BondParams(enabled=False), BondParams()):
        a = Assembly(particles, HM, bonds, DynamicsParams(), ServoParams(), radius,
                     np.array([[0.1, 0.1, 0.1], [0.6, 0.6, 0.6]]), box * np.eye(3))
        kn, kt = stiffness_bound(HM, particles)
        k_max = max(kn + (bonds.kn if bonds.active else 0.0),
                    kt + (bonds.kt if bonds.active else 0.0))
        assert a.stable_time_step() == pytest.approx(
            DynamicsParams().dt_fraction * math.sqrt(a.mass.min() / k_max), rel=1e-14)
        assert a.time_step == a.stable_time_step()


def test_network_omega_uses_each_contacts_hertz_mindlin_stiffness():
    """ω_max of one Hertz–Mindlin contact equals that of a linear contact whose Kn, Kt
    are the Hertz–Mindlin stiffnesses at its overlap."""
    particles = ParticleParams(n_particles=2, radius_min=R1, radius_max=R0)
    box = 0.05
    overlap = 4e-6
    pos = np.array([[0.5, 0.5, 0.5], 0.5 + (R0 + R1 - overlap) * N / box])
    radius = np.array([R0, R1])

    def omega(contact):
        a = Assembly(particles, contact, BondParams(enabled=False), DynamicsParams(),
                     ServoParams(), radius, pos, box * np.eye(3))
        a.pair_i = np.array([0], np.int32)
        a.pair_j = np.array([1], np.int32)
        return omega_max(a)

    linear = ContactParams(kn=hertz_kn(overlap), kt=mindlin_kt(overlap), friction=MU)
    np.testing.assert_allclose(omega(HM), omega(linear), rtol=1e-12)
    assert omega(HM) > 0


@pytest.fixture(scope="module")
def hm_rev():
    return prepare(ParticleParams(n_particles=60), HM, BondParams(enabled=False),
                   sigma0=20e6, seed=4)


def test_a_prepared_hertz_mindlin_rev_runs_under_its_bound(hm_rev):
    """Prepared at 20 MPa (E = 70 GPa: overlaps of 2.6 % of R* at the median, 5.8 % at
    most), the REV's measured ω_max admits its time step with room to spare, and its
    Love–Weber stress is that of Hertz normal forces plus the stored tangential forces."""
    from rev import measure
    a = hm_rev
    assert a.contact.law == "hertz_mindlin" and a.time_step_stable()
    kn_max, kt_max = stiffness_bound(HM, a.particles)
    assert a.time_step == pytest.approx(
        a.dynamics.dt_fraction * math.sqrt(a.mass.min() / max(kn_max, kt_max)), rel=1e-14)
    assert a.omega_ref * a.time_step < 0.5 * 2.0 / 1.1
    i, j = a.pair_i, a.pair_j
    ds = a.pos[j] - a.pos[i]
    ds -= np.floor(ds + 0.5)
    d = ds @ a.h.T
    dist = np.linalg.norm(d, axis=1)
    overlap = a.radius[i] + a.radius[j] - dist
    t = overlap > 0
    r_star = a.radius[i[t]] * a.radius[j[t]] / (a.radius[i[t]] + a.radius[j[t]])
    assert t.sum() > 60 and np.median(overlap[t] / r_star) < HM.dt_overlap
    fn = 4.0 / 3.0 * E_STAR * np.sqrt(r_star) * overlap[t] ** 1.5
    n = d[t] / dist[t, None]
    f = -fn[:, None] * n + a.tang[t]                      # on i
    sigma = np.einsum("mk,ml->kl", f, d[t]) / a.volume
    np.testing.assert_allclose(measure(a)["stress"], 0.5 * (sigma + sigma.T), rtol=0,
                               atol=1e-9 * 20e6)
    assert -np.trace(sigma) / 3 == pytest.approx(20e6, rel=0.02)
    assert law_params(a).e_star == pytest.approx(E_STAR, rel=1e-15)


def _plane_fd(a, h):
    """Central differences of the relaxed plane-strain stress (σxx, σyy, σxy) of
    ``rev.deform`` per plane-strain strain column (εxx, εyy, γxy), (3,3)."""
    import rev
    cols = []
    for c in range(3):
        E = np.zeros((3, 3))
        if c < 2:
            E[c, c] = h
        else:
            E[0, 1] = E[1, 0] = h / 2
        s = []
        for sign in (1.0, -1.0):
            out = rev.deform(a.copy(), sign * E, 200, relax_tol=1e-5, relax_max_steps=100000)
            assert out["status"] == 0
            assert out["broken_opening_call"] + out["broken_shear_call"] == 0
            st = out["stress"]
            s.append(np.array([st[0, 0], st[1, 1], st[0, 1]]))
        cols.append((s[0] - s[1]) / (2 * h))
    return np.array(cols).T


def test_condensed_tangent_of_a_hertz_mindlin_rev_against_finite_differences():
    """A bonded 40-sphere Hertz–Mindlin REV at 20 MPa in its elastic range: the condensed
    tangent's plane-strain block (every contact's stiffness from the law at its overlap)
    against central differences of rev.deform — measured when written: 0.12–0.17 % per
    column, the affine one 20–29 %, the FD's spread between h = 3e-6 and 1e-5 ≤ 1.2e-5."""
    from rev.tangent import affine_tangent, condensed_tangent
    a = prepare(ParticleParams(n_particles=40), HM, BondParams(chi_star=2.0), sigma0=20e6,
                seed=5)
    assert a.contact.law == "hertz_mindlin" and a.n_bonds > 0
    ix = np.ix_([0, 1, 5], [0, 1, 5])
    C_con, C_aff = condensed_tangent(a)[ix], affine_tangent(a)[ix]
    fds = [_plane_fd(a, h) for h in (3e-6, 1e-5)]
    spread = np.linalg.norm(fds[0] - fds[1], axis=0) / np.linalg.norm(fds[1], axis=0)
    assert spread.max() < 1e-3, spread
    C_fd = 0.5 * (fds[0] + fds[1])
    err_con = np.linalg.norm(C_con - C_fd, axis=0) / np.linalg.norm(C_fd, axis=0)
    err_aff = np.linalg.norm(C_aff - C_fd, axis=0) / np.linalg.norm(C_fd, axis=0)
    assert err_con.max() < 0.01, err_con
    assert np.all(err_aff > 0.1), err_aff


@pytest.mark.parametrize("key, value, valid", [
    ("law", "hertz", "one of 'linear', 'hertz_mindlin'"),
    ("young_modulus", 0.0, "> 0 Pa"),
    ("poisson_ratio", 0.6, "in (-1, 0.5]"),
    ("poisson_ratio", -1.0, "in (-1, 0.5]"),
    ("dt_overlap", 0.0, "in (0, 1]"),
    ("dt_overlap", 1.5, "in (0, 1]"),
])
def test_parameters_are_range_checked_with_their_names(key, value, valid):
    with pytest.raises(ValueError) as err:
        ContactParams(**{key: value})
    assert str(err.value) == f"{key} = {value!r} is out of range: valid is {valid}"
    case_key = "contact_law" if key == "law" else key
    # RevParams' young_modulus carries the case file's physical range (its field metadata)
    rev_valid = "[1, 1e+13] Pa" if key == "young_modulus" else valid
    with pytest.raises(ValueError) as err:
        RevParams(**{case_key: value})
    assert str(err.value) == f"{case_key} = {value!r} is out of range: valid is {rev_valid}"


def test_rev_params_select_the_law():
    params = RevParams(contact_law="hertz_mindlin", young_modulus=3e9, poisson_ratio=0.4,
                       dt_overlap=0.1)
    contact = params.scene()[1]
    assert (contact.law, contact.young_modulus, contact.poisson_ratio,
            contact.dt_overlap) == ("hertz_mindlin", 3e9, 0.4, 0.1)
    assert RevParams().scene()[1].law == "linear"

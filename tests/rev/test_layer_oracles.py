"""One oracle per layer of the REV, each able to fail for its own bug: the Love–Weber
stress on a deformed cell (÷ det h, symmetrised), a damaged bond's force through the
stepping kernel (the (1 − D) factor) agreeing with the diagnostics' force evaluation, and
the sign of Cundall's local damping."""
import numpy as np
import pytest

import rev
from rev import BondParams, CellControl, ContactParams, DynamicsParams, ParticleParams, \
    ServoParams
from rev.diagnostics import evaluate_forces

R = 1e-3
KN, KT, KN_COH = 1e7, 1e7, 2e7


def two_spheres(d, h, bonds=BondParams(enabled=False), h_ref=None, damping=0.4):
    """Spheres 0 and 1 with branch vector d (real space, 0 → 1) in the cell h."""
    pp = ParticleParams(n_particles=2, radius_min=R, radius_max=R)
    cp = ContactParams(kn=KN, kt=KT, friction=0.5)
    h = np.asarray(h, float)
    s0 = np.array([0.3, 0.4, 0.5])
    s1 = s0 + np.linalg.solve(h, d)
    a = rev.Assembly(pp, cp, bonds, DynamicsParams(local_damping=damping), ServoParams(),
                     np.full(2, R), np.array([s0, s1]), h_ref if h_ref is not None else h)
    a.h[:] = h  # the deformed cell (h_ref stays the cell of zero strain)
    a.pos[:] = np.mod([s0, s1], 1.0)
    return a


def test_love_weber_divides_by_the_deformed_volume_and_symmetrises():
    h_ref = 0.02 * np.eye(3)
    h = h_ref @ np.array([[1.1, 0.05, 0.0], [0.0, 0.95, 0.02], [0.0, 0.0, 1.0]])
    d = np.array([1.9e-3, 0.3e-3, 0.1e-3])
    a = two_spheres(d, h, h_ref=h_ref)
    dist = np.linalg.norm(d)
    n = d / dist
    t = 0.2 * KN * (2 * R - dist) * np.cross(n, [0.0, 0.0, 1.0])  # below the Coulomb cap
    t /= np.linalg.norm(np.cross(n, [0.0, 0.0, 1.0]))
    a.pair_i, a.pair_j, a.tang = np.array([0], np.int32), np.array([1], np.int32), t[None]
    f_on_0 = -KN * (2 * R - dist) * n + t        # the force on sphere 0
    M = np.outer(f_on_0, d)                       # Σ F ⊗ d: not symmetric (tangential part)
    assert abs(M[0, 1] - M[1, 0]) > 1e-3 * abs(M).max()
    expected = 0.5 * (M + M.T) / np.linalg.det(h)
    sigma = rev.stress(a)
    np.testing.assert_allclose(sigma, expected, rtol=1e-12, atol=1e-12 * abs(expected).max())
    assert np.linalg.det(h) != pytest.approx(np.linalg.det(h_ref), rel=1e-3)  # has force
    np.testing.assert_array_equal(sigma, sigma.T)


@pytest.mark.parametrize("chi", [1.0, 1.7, 2.8])
def test_a_damaged_bond_pulls_with_one_minus_d_in_the_stepping_kernel(chi):
    chi_star = 3.0
    damage = (chi - 1.0) / (chi_star - 1.0)           # D = 0, 0.35, 0.9
    bp = BondParams(kn=KN_COH, kt=KN_COH, delta_n0=2e-4, delta_t0=2e-4, chi_star=chi_star,
                    gap=1e-3)
    d = np.array([2.2e-3, 0.0, 0.0])                  # apart: no contact, bond only
    a = two_spheres(d, 0.02 * np.eye(3), bonds=bp)
    ref = 2.1e-3                                      # bonded at 2.1 mm: opening 0.1 mm
    a.bond_i, a.bond_j = np.array([0], np.int32), np.array([1], np.int32)
    a.bond_ref = np.array([ref])
    a.bond_disp = np.zeros((1, 3))
    a.bond_chi = np.array([chi])
    a.bond_damage = np.array([damage])
    a.bond_mode = -np.ones(1, np.int8)
    opening = 2.2e-3 - ref
    # inside the current surface (G = δn/(χ δn0) − 1 < 0): the step does not damage
    assert opening / (chi * bp.delta_n0) < 1.0
    expected = (1.0 - damage) * KN_COH * opening      # pulls sphere 0 towards sphere 1 (+x)
    f_diag = evaluate_forces(a)[0]
    assert f_diag[0, 0] == pytest.approx(expected, rel=1e-12)
    run = rev.run(a, CellControl.fixed(), 1)
    assert run.status == 0
    # from rest the damping does nothing (sgn 0 = 0): v = F·dt/m after one step
    f_step = a.vel * (a.mass[:, None] / a.time_step)
    assert f_step[0, 0] == pytest.approx(expected, rel=1e-12)
    assert f_step[1, 0] == pytest.approx(-expected, rel=1e-12)
    np.testing.assert_allclose(f_step[:, 1:], 0.0, atol=1e-12 * expected)
    assert a.bond_damage[0] == pytest.approx(damage, rel=1e-14)  # inside: D unchanged
    assert a.bond_chi[0] == chi


def test_local_damping_opposes_the_velocity():
    bp = BondParams(kn=KN_COH, kt=KN_COH, delta_n0=1e-3, delta_t0=1e-3, chi_star=1.0,
                    gap=1e-3)
    d = np.array([2.2e-3, 0.0, 0.0])
    a = two_spheres(d, 0.02 * np.eye(3), bonds=bp, damping=0.4)
    a.bond_i, a.bond_j = np.array([0], np.int32), np.array([1], np.int32)
    a.bond_ref = np.array([2.1e-3])
    a.bond_disp = np.zeros((1, 3))
    a.bond_chi = np.ones(1)
    a.bond_damage = np.zeros(1)
    a.bond_mode = -np.ones(1, np.int8)
    v0 = 1e-4
    a.vel[:, 0] = v0               # both move along +x: the bond pulls 0 forwards, 1 back
    force = KN_COH * 1e-4          # on sphere 0, +x (accelerating it); −force on sphere 1
    rev.run(a, CellControl.fixed(), 1)
    dtm = a.time_step / a.mass
    # Cundall: F − α|F| sgn(v): 0.6 F where F drives v, 1.4 F where it brakes it
    assert a.vel[0, 0] == pytest.approx(v0 + 0.6 * force * dtm[0], rel=1e-9)
    assert a.vel[1, 0] == pytest.approx(v0 - 1.4 * force * dtm[1], rel=1e-9)

"""The time-step guard bounds dt by the network's stiffest mode (issue 12, defect 6).

Oracles: the exact ω_max of a two-sphere bond against its closed form; leapfrog on a
prepared bonded packing, undamped, stays bounded just below 2/ω_max and blows up just
above it (so ω_max is the limit, whatever the formula for dt says); preparation refuses
a dt_fraction above the measured limit, naming it.
"""
import numpy as np
import pytest

import rev
from rev import BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams
from rev.engine import CellControl, run
from rev.point import RevParams, prepare_realization
from rev.stability import NETWORK_MARGIN, omega_max


def _pair(kn=1e7, kt=3e6, r=3e-4):
    """Two equal spheres bonded at contact (no overlap: only the bond is stiff)."""
    pp = ParticleParams(n_particles=2, radius_min=r, radius_max=r)
    bp = BondParams(kn=kn, kt=kt)
    box = 10 * r
    pos = np.array([[0.4, 0.5, 0.5], [0.4 + 2 * r * (1 - 1e-9) / box, 0.5, 0.5]])
    a = rev.Assembly(pp, ContactParams(), bp, DynamicsParams(), ServoParams(),
                     np.full(2, r), pos, box * np.eye(3))
    from rev.prepare import create_bonds
    create_bonds(a)
    return a


def test_two_sphere_bond_modes():
    """Axial mode ω² = 2kn/m; the stiffest transverse mode couples translation and
    rotation: ω² = kt·(2/m + 2r²/I) = 2kt/m·(1 + 2.5) for I = 0.4·m·r²."""
    kn, kt = 1e7, 3e6
    a = _pair(kn, kt)
    m = a.mass[0]
    expected = max(np.sqrt(2 * kn / m), np.sqrt(2 * kt / m * 3.5))
    assert omega_max(a) == pytest.approx(expected, rel=1e-8)
    a2 = _pair(kn, 1e7)  # kt = kn: the rotational mode is the stiffest
    assert omega_max(a2) == pytest.approx(np.sqrt(2 * 1e7 / m * 3.5), rel=1e-8)


@pytest.fixture(scope="module")
def packing():
    return prepare_realization(RevParams(particles=40, chi_star=3.0), 0, 20e6)


def _kinetic_growth(packing, omega_dt):
    a = packing.replace(dynamics=DynamicsParams(local_damping=0.0))
    a.time_step = omega_dt / omega_max(a)
    rng = np.random.default_rng(0)
    a.vel[:] = 1e-6 * rng.standard_normal(a.vel.shape)
    a.spin[:] = 1e-6 / a.radius[:, None] * rng.standard_normal(a.spin.shape)
    e0 = float(np.sum(a.mass[:, None] * a.vel ** 2) + np.sum(a.inertia[:, None] * a.spin ** 2))
    run(a, CellControl.fixed(), 1500)
    if not a.is_finite():
        return np.inf
    e1 = float(np.sum(a.mass[:, None] * a.vel ** 2) + np.sum(a.inertia[:, None] * a.spin ** 2))
    return e1 / e0


def test_leapfrog_limit_is_the_measured_omega(packing):
    """The residual imbalance of the packing turns into motion at any dt; an unstable dt
    amplifies it exponentially (1500 steps at ω·dt = 2.1 grow the highest mode by
    ≈ e^{0.64 per step}), a stable one keeps it at the level of a safe dt."""
    safe = _kinetic_growth(packing, 1.0)
    assert _kinetic_growth(packing, 1.9) < 10.0 * safe
    assert _kinetic_growth(packing, 2.1) > 1e6 * safe


def test_rotational_mode_sets_the_limit(packing):
    """On the bonded packing ω_max·sqrt(m_min/k_max) ≈ 4, far above a lone spring's √2:
    the old bound dt ≤ 0.5·sqrt(m_min/k_max) admitted unstable steps."""
    scale = np.sqrt(packing.mass.min() / packing._k_max())
    assert 3.5 < packing.omega_ref * scale < 5.0
    assert packing.omega_ref == pytest.approx(omega_max(packing), rel=1e-12)
    limit = packing.max_stable_time_step()
    assert limit == pytest.approx(2.0 / (NETWORK_MARGIN * packing.omega_ref), rel=1e-12)
    assert limit < 0.5 * scale


def test_preparation_refuses_an_unstable_dt_fraction():
    with pytest.raises(ValueError, match=r"dt_fraction = 0\.5 is out of range for this packing"):
        prepare_realization(RevParams(particles=40, chi_star=3.0, dt_fraction=0.5), 0, 20e6)


def test_guard_refuses_a_call_above_the_limit(packing):
    a = packing.copy()
    a.time_step = 1.01 * a.max_stable_time_step()
    out = rev.deform(a, np.zeros((3, 3)), 10)
    assert out["status"] == rev.RevStatus.UNSTABLE_TIME_STEP and out["load_steps"] == 0
    a.time_step = 0.99 * packing.max_stable_time_step()
    assert rev.deform(a, np.zeros((3, 3)), 10)["status"] != rev.RevStatus.UNSTABLE_TIME_STEP

"""Invariance of the REV under stiffness-and-stress scaling and under a change of length
unit (issue 12, defect 4): every rate, gain and tolerance of preparation and loading is
dimensionless, so the scaled scene follows the same trajectory in its own units.

Scaling by powers of two keeps every product exact in floating point (dt halves exactly
when every stiffness is ×4, forces ×4, velocities ×2, positions unchanged), so the oracle
is bitwise: the reduced positions are identical and the stress is ×4 (to the rounding of
the stress sums). A hidden
dimensional constant (a strain rate in 1/s, a tolerance in m or Pa) breaks it; the
fixed 2000 /s compaction rate of protocol 3 moved positions by up to 0.7 of the cell.
"""
import numpy as np
import pytest

import rev
from rev import BondParams, ContactParams, ParticleParams, prepare
from rev.diagnostics import measure

N = 40


def _scene(stiffness=1.0, length=1.0):
    """The default bonded scene (χ* = 3) with every stiffness × ``stiffness`` and every
    length × ``length``; κ = Kn/(σ·d) kept by scaling Kn with the length too."""
    k = 1e7 * stiffness * length
    return (ParticleParams(n_particles=N, radius_min=250e-6 * length, radius_max=350e-6 * length),
            ContactParams(kn=k, kt=k),
            BondParams(kn=k, kt=k, delta_n0=2.5e-6 * length, delta_t0=2.5e-6 * length,
                       chi_star=3.0))


def _prepared(stiffness=1.0, length=1.0):
    pp, cp, bp = _scene(stiffness, length)
    return prepare(pp, cp, bp, sigma0=20e6 * stiffness, seed=1, cache=False)


@pytest.fixture(scope="module")
def reference():
    return _prepared()


@pytest.mark.parametrize("stiffness, length", [(4.0, 1.0), (1.0, 2.0)],
                         ids=["stiffness-and-stress-x4", "length-unit-x2"])
def test_preparation_is_invariant(reference, stiffness, length):
    scaled = _prepared(stiffness, length)
    assert scaled.n_bonds == reference.n_bonds
    assert np.array_equal(scaled.pos, reference.pos)
    assert np.array_equal(scaled.h, reference.h * length)
    # the stress sums round differently when lengths scale (positions are bitwise equal)
    np.testing.assert_allclose(measure(scaled)["stress"], measure(reference)["stress"] * stiffness,
                               rtol=1e-13, atol=0)
    assert measure(scaled)["coordination"] == measure(reference)["coordination"]


@pytest.mark.parametrize("stiffness, length", [(4.0, 1.0), (1.0, 2.0)],
                         ids=["stiffness-and-stress-x4", "length-unit-x2"])
def test_biaxial_is_invariant(reference, stiffness, length):
    """The servo (σzz held at −σ3) and the inertial-number loading rate follow the scene."""
    a = reference.copy()
    b = _prepared(stiffness, length)
    ta = rev.biaxial(a, sigma3=20e6, axial_strain=0.004, n_records=4)
    tb = rev.biaxial(b, sigma3=20e6 * stiffness, axial_strain=0.004, n_records=4)
    for key in ("eps_xx", "eps_zz", "coordination", "bonds_damaged", "bonds_broken"):
        np.testing.assert_array_equal(tb[key], ta[key], err_msg=key)
    for key in ("sig_xx", "sig_zz"):
        np.testing.assert_allclose(tb[key], ta[key] * stiffness, rtol=1e-12, atol=0, err_msg=key)

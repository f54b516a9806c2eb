"""rev.deform on a state whose exact answer is the affine motion: a bonded simple-cubic
lattice (spheres apart, bonds only). The response must not depend on how many DEM steps
the increment is spread over (issue: the last loading step's cell motion was lost from
every tangential spring, a factor 1 − 1/n_steps)."""
import numpy as np
import pytest

import rev
from rev import BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams
from rev.prepare import create_bonds

RADIUS, SPACING, KT_COH = 1e-3, 2.2e-3, 1e7


def bonded_lattice(n=4):
    g = np.arange(n)
    s = (np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T + 0.5) / n
    pp = ParticleParams(n_particles=n ** 3, radius_min=RADIUS, radius_max=RADIUS)
    bp = BondParams(kn=1e7, kt=KT_COH, delta_n0=1e-3, delta_t0=1e-3, chi_star=2.0,
                    gap=(SPACING - 2 * RADIUS) + 1e-6)
    a = rev.Assembly(pp, ContactParams(), bp, DynamicsParams(), ServoParams(),
                     np.full(n ** 3, RADIUS), s, n * SPACING * np.eye(3))
    create_bonds(a)
    assert a.n_bonds == 3 * n ** 3  # the six neighbours at one spacing, no diagonals
    return a


@pytest.mark.parametrize("component", ["shear", "normal"])
def test_the_response_does_not_depend_on_the_number_of_dem_steps(component):
    gamma = 1e-4
    strain = np.zeros((3, 3))
    if component == "shear":
        strain[0, 1] = strain[1, 0] = 0.5 * gamma
        # each bond along x and y shears by γ·s/2: σxy = Kt_coh·γ/(2 s)
        exact, ij = KT_COH * gamma / (2 * SPACING), (0, 1)
    else:
        strain[0, 0] = gamma
        # bonds along x stretch by γ·s: σxx = Kn_coh·γ/s
        exact, ij = 1e7 * gamma / SPACING, (0, 0)
    stresses = {}
    for n in (20, 200):
        a = bonded_lattice()
        out = rev.deform(a, strain, n, relax_tol=1e-6, relax_max_steps=2000, check_every=10)
        assert out["status"] == 0
        stresses[n] = out["stress"][ij]
        assert np.all(a.hdot == 0.0)  # the state returned keeps no cell motion
        assert np.abs(a.spin).max() * a.time_step < 1e-12  # affine = equilibrium: no spin
    for n, s in stresses.items():
        assert abs(s) == pytest.approx(exact, rel=2e-4), n  # geometric terms are O(γ)
    assert stresses[20] == pytest.approx(stresses[200], rel=1e-9)

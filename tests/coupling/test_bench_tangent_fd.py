"""The FD-vs-tangent check of bench.tangent_fd on a sticking REV (a few seconds).

A 50-sphere bonded REV (χ* = 3, production RevParams: relax_tol 1e-2), committed as
prepared, probed at a small step ε = 1e-5·(−1, 0.3, 0) from it; forward FD at h = 1e-6
(what the benchmark's noise rule picks there). Measured when written on seeds 0–4: FD
noise error √2·noise/(h·‖FD‖) ≤ 0.76 %, FD spread h vs 2h ≤ 1.6 %; condensed error per
column ≤ 2.85 % (seed 0, γxy; 1.06 % in Frobenius), affine ≥ 18.8 % per column
(24–42 % on seed 0). Tolerance 5 % per column / 3 % Frobenius: above the measured
condensed error plus the FD's own noise and spread, below every affine column — and a
γxy column with tensor instead of engineering shear (a factor 2) is 50 % off.
"""
import numpy as np
import pytest

from bench.tangent_fd import H_GRID, choose_h, relative_errors, validate
from rev.point import RevParams, prepare_realization, pressure_of

TOL_COLUMN = 0.05
TOL_FROBENIUS = 0.03


@pytest.fixture(scope="module")
def sticking():
    params = RevParams(particles=50, seed=0, chi_star=3.0)
    prepared = prepare_realization(params, 0, 20e6)
    out = validate(prepared, 1e-5 * np.array([-1.0, 0.3, 0.0]), params, pressure_of(prepared),
                   [-1.0, 1.0, 1.0], h=1e-6, extras=False)
    return out


def test_condensed_tangent_matches_fd_of_the_rev_call(sticking):
    out = sticking
    assert out["n_sliding"] == 0 and out["damaging"] == 0      # the regime it claims
    assert np.all(out["noise_error"] < 0.01), out["noise_error"]  # the FD is resolved
    per, frob = out["errors"]["condensed"]
    print("condensed per column", per, "Frobenius", frob)
    assert np.all(per < TOL_COLUMN), per
    assert frob < TOL_FROBENIUS, frob


def test_the_check_fails_for_a_wrong_tangent(sticking):
    out = sticking
    per_aff, frob_aff = out["errors"]["affine"]
    assert np.all(per_aff > TOL_COLUMN) and frob_aff > TOL_FROBENIUS, per_aff
    wrong = out["operators"]["condensed"].copy()
    wrong[:, 2] *= 0.5                     # tensor shear ε_xy in place of γxy
    per, _ = relative_errors(wrong, out["fd"])
    assert per[2] > TOL_COLUMN and np.all(per[:2] < TOL_COLUMN)


def test_choose_h_from_noise():
    scale = np.array([3e10, 3e10, 1e10])
    # noise 100 Pa: √2·100/(0.01·1e10) = 1.4e-6 → 2e-6
    assert choose_h([100.0, 100.0, 100.0], scale) == 2e-6
    assert choose_h([0.0, 0.0, 0.0], scale) == 1e-6               # the floor h_min
    assert choose_h([0.0, 0.0, 0.0], scale, h_min=0.0) == H_GRID[0]
    assert choose_h([1e9, 0.0, 0.0], scale) == H_GRID[-1]         # none fits: the largest

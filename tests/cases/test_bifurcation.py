"""cases.bifurcation: the acoustic tensor of a plane tangent and its critical orientation."""
import numpy as np
import pytest

from cases.bifurcation import (acoustic_determinant, acoustic_tensor, critical_orientation,
                               plane_of_test, summary)
from fem.materials import plane_strain_stiffness

E, NU = 1e9, 0.25
LAM, MU = E * NU / ((1 + NU) * (1 - 2 * NU)), E / (2 * (1 + NU))


def test_the_acoustic_tensor_is_the_explicit_two_by_two_formula():
    """A_ik = n_j C_ijkl n_l written out entry by entry for a non-symmetric Voigt C with
    engineering shear (C_ij12 = C_ij21 = C[., 2])."""
    C = np.random.default_rng(1).normal(size=(3, 3))
    for theta in (0.0, 17.0, 45.0, 123.4):
        n1, n2 = np.cos(np.radians(theta)), np.sin(np.radians(theta))
        A = np.array([
            [n1**2 * C[0, 0] + n1 * n2 * (C[0, 2] + C[2, 0]) + n2**2 * C[2, 2],
             n1**2 * C[0, 2] + n1 * n2 * (C[0, 1] + C[2, 2]) + n2**2 * C[2, 1]],
            [n1**2 * C[2, 0] + n1 * n2 * (C[2, 2] + C[1, 0]) + n2**2 * C[1, 2],
             n1**2 * C[2, 2] + n1 * n2 * (C[2, 1] + C[1, 2]) + n2**2 * C[1, 1]]])
        assert np.allclose(acoustic_tensor(C, theta), A, rtol=1e-13, atol=1e-13)


def test_isotropic_elasticity_has_no_preferred_orientation():
    C = plane_strain_stiffness(E, NU)
    det = acoustic_determinant(C, np.linspace(0, 180, 181))
    assert np.allclose(det, MU * (LAM + 2 * MU), rtol=1e-12)


@pytest.mark.parametrize("angle", [12.5, 33.7, 57.5, 80.0])
def test_a_tangent_singular_on_a_known_plane_is_found(angle):
    """C = C_el − 4μ t⊗t, t = sym(m ⊗ n0) with m ⟂ n0: A(n0) = (λ + 2μ) n0 n0ᵀ is singular
    (and A(m), the conjugate plane); det ≥ 0 elsewhere. The band plane of normal n0 at
    ``angle`` from the first axis lies at ``angle`` from the second."""
    a = np.radians(angle)
    n0, m = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    t = 0.5 * (np.outer(m, n0) + np.outer(n0, m))
    tv = np.array([t[0, 0], t[1, 1], t[0, 1]])
    C = plane_strain_stiffness(E, NU) - 4 * MU * np.outer(tv, tv)
    crit = critical_orientation(C)
    scale = MU * (LAM + 2 * MU)
    assert abs(crit["det_min"]) <= 1e-9 * scale
    assert min(abs(crit["normal_angle_deg"] - angle),
               abs(crit["normal_angle_deg"] - (angle + 90.0) % 180.0)) <= 1e-4
    assert crit["band_angle_deg"] == pytest.approx(angle, abs=1e-4) or \
        crit["band_angle_deg"] == pytest.approx(90.0 - angle, abs=1e-4)
    assert np.all(acoustic_determinant(C, np.linspace(0, 180, 721)) >= -1e-9 * scale)


def test_the_minimum_is_the_scans_or_better_on_a_softened_tangent():
    """A consistent tangent of the damage law past its peak in simple shear (negative
    shear modulus): the refined minimum is below every value of a 0.01° scan + 1e-12."""
    C = plane_strain_stiffness(E, NU)
    C[2, 2] = -0.05 * MU
    crit = critical_orientation(C)
    fine = acoustic_determinant(C, np.arange(0, 180, 0.01))
    assert crit["det_min"] <= fine.min() + 1e-12 * abs(fine.min())
    assert crit["det_min"] < 0  # past the peak: a band can form


def test_the_plane_of_the_biaxial_test_is_x_and_z():
    c6 = np.arange(36.0).reshape(6, 6)  # Voigt (xx, yy, zz, yz, xz, xy)
    assert np.array_equal(plane_of_test(c6), c6[np.ix_([0, 2, 4], [0, 2, 4])])


def test_summary_reads_the_window_around_the_peak():
    rows = [{"q": q, "eps1": e, "band_angle_deg": b, "det_ratio": d}
            for q, e, b, d in [(1, 0.002, 80, 1.0), (3, 0.006, 60, 0.5), (5, 0.01, 55, 0.2),
                               (4, 0.014, 50, 0.1), (2, 0.02, 40, 0.05)]]
    s = summary(rows)
    assert s["peak_record"] == 2 and s["records_in_window"] == 3
    assert s["median_band_angle_deg"] == 55 and s["min_det_ratio"] == 0.1

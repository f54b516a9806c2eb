"""Reference materials: tangents vs finite differences, commit semantics, parameter checks."""
import numpy as np
import pytest

from fem import (DamageParams, DeviatoricDamage, ElasticParams, LinearElastic, MaterialPoints,
                 plane_strain_stiffness)

N = 40


def damaged_material(tangent="consistent", seed=0):
    rng = np.random.default_rng(seed)
    mat = DeviatoricDamage(DamageParams(1e9, 0.3, 1e-3, 2e-3, tangent=tangent), N,
                           initial_stress=[-1e6, -2e6, 0.0], initial_sigma_zz=-1e6)
    mat.evaluate(rng.normal(size=(N, 3)) * 1.5e-3)
    mat.commit()
    return mat, rng


def test_protocol_is_satisfied():
    assert isinstance(LinearElastic(ElasticParams(1e9, 0.2), 3), MaterialPoints)
    assert isinstance(DeviatoricDamage(DamageParams(1e9, 0.2, 1e-3, 1e-3), 3), MaterialPoints)


def test_consistent_tangent_equals_central_differences():
    mat, rng = damaged_material()
    strain = rng.normal(size=(N, 3)) * 2.5e-3  # a mix of loading and unloading points
    _, tangent, status, diag = mat.evaluate(strain)
    assert np.all(status == 0) and diag["damage"].max() > 0.05
    h = 1e-9
    for j in range(3):
        dp, dm = strain.copy(), strain.copy()
        dp[:, j] += h
        dm[:, j] -= h
        fd = (mat.evaluate(dp)[0] - mat.evaluate(dm)[0]) / (2 * h)
        np.testing.assert_allclose(tangent[:, :, j], fd, rtol=0, atol=1e-5 * abs(tangent).max())


def test_undamaged_law_is_plane_strain_elasticity_with_initial_stress():
    E, nu = 1e9, 0.3
    mat = DeviatoricDamage(DamageParams(E, nu, 1.0, 1.0), N, initial_stress=[-1e6, -1e6, 0])
    strain = np.random.default_rng(3).normal(size=(N, 3)) * 1e-4
    stress, tangent, _, diag = mat.evaluate(strain)
    C = plane_strain_stiffness(E, nu)
    np.testing.assert_allclose(stress, [-1e6, -1e6, 0] + strain @ C, rtol=1e-13, atol=1e-6)
    np.testing.assert_allclose(tangent, np.broadcast_to(C, (N, 3, 3)), rtol=1e-13)
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    np.testing.assert_allclose(diag["sigma_zz"], lam * (strain[:, 0] + strain[:, 1]), rtol=1e-12, atol=1e-6)
    el = LinearElastic(ElasticParams(E, nu), N, initial_stress=[-1e6, -1e6, 0])
    np.testing.assert_allclose(el.evaluate(strain)[0], stress, rtol=1e-13, atol=1e-6)


def test_evaluate_is_idempotent_and_only_commit_changes_state():
    mat, rng = damaged_material()
    strain = rng.normal(size=(N, 3)) * 3e-3
    first = mat.evaluate(strain)
    mat.evaluate(strain * 2.0)  # a trial that must leave no trace
    second = mat.evaluate(strain)
    for a, b in zip(first[:3], second[:3]):
        assert np.array_equal(a, b)
    saved = mat.state_dict()
    mat.commit()
    assert not np.array_equal(mat.state_dict()["kappa"], saved["kappa"])
    mat.load_state_dict(saved)
    assert np.array_equal(mat.evaluate(strain)[0], first[0])


def test_damage_is_irreversible_and_unloading_is_secant():
    mat = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 2e-3), 1)
    peak = np.array([[0.0, -4e-3, 0.0]])
    _, _, _, d_peak = mat.evaluate(peak)
    mat.commit()
    stress, tangent, _, d = mat.evaluate(0.5 * peak)
    assert d["damage"][0] == d_peak["damage"][0] > 0
    np.testing.assert_allclose(stress[0], tangent[0] @ (0.5 * peak[0]), rtol=1e-12)


def test_large_damage_growth_asks_for_a_smaller_step():
    mat = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 2e-3, max_damage_increment=0.1), 1)
    mat.evaluate(np.array([[0.0, -1.1e-3, 0.0]]))
    assert mat.suggested_step_factor == 1.0
    _, _, _, d = mat.evaluate(np.array([[0.0, -6e-3, 0.0]]))
    assert d["damage"][0] > 0.2
    assert mat.suggested_step_factor == pytest.approx(0.1 / d["damage"][0])


@pytest.mark.parametrize("kwargs, name", [
    ({"young_modulus": -1.0}, "young_modulus"),
    ({"poisson_ratio": 0.5}, "poisson_ratio"),
    ({"kappa0": 0.0}, "kappa0"),
    ({"residual_stiffness": 1.0}, "residual_stiffness"),
    ({"tangent": "exact"}, "tangent"),
])
def test_parameter_ranges_are_checked_with_the_name(kwargs, name):
    base = dict(young_modulus=1e9, poisson_ratio=0.3, kappa0=1e-3, kappa_f=1e-3)
    with pytest.raises(ValueError, match=name):
        DamageParams(**{**base, **kwargs})


# --- the staircase law: known jumps ---------------------------------------------------

STAIRS = dict(young_modulus=1e9, poisson_ratio=0.25, kappa0=1e-3, kappa_step=2e-4, jump=0.5e6)


def stairs(n=1, **kwargs):
    from fem import StaircaseParams, StaircaseSoftening
    params = StaircaseParams(**{**STAIRS, **kwargs})
    return StaircaseSoftening(params, n, initial_stress=[-1e6, -1e6, 0.0]), params


def shear(kappa):
    """Pure shear (0, 0, γ): the 3D strain deviator has norm κ = γ/√2."""
    return np.array([[0.0, 0.0, np.sqrt(2.0) * kappa]])


def test_staircase_jumps_by_exactly_J_d_at_each_threshold():
    from fem import StaircaseParams
    mat, p = stairs()
    assert isinstance(mat, MaterialPoints)
    C = plane_strain_stiffness(1e9, 0.25)
    d = np.array(p.jump_direction)
    assert np.linalg.norm(d) == pytest.approx(1.0) and d[1] == pytest.approx(2 * d[0])
    for n in (1, 2, 5):
        t = p.threshold(n)
        below, above = shear(t * (1 - 1e-9)), shear(t * (1 + 1e-9))
        s_below, tan_below, _, diag_below = mat.evaluate(below)
        s_above, tan_above, _, diag_above = mat.evaluate(above)
        assert diag_below["jumps"][0] == n - 1 and diag_above["jumps"][0] == n
        jump = (s_above - above @ C) - (s_below - below @ C)
        np.testing.assert_allclose(jump[0], p.jump * d, rtol=1e-9, atol=1e-6)
        assert np.array_equal(tan_below, tan_above)  # C on both sides
        np.testing.assert_array_equal(tan_above[0], C)
    assert mat.evaluate(shear(1e-3 + 2.5 * 2e-4))[3]["jumps"][0] == 3
    capped, _ = stairs(max_jumps=4)
    assert capped.evaluate(shear(0.1))[3]["jumps"][0] == 4
    assert np.array_equal(p.jumps([0.0, 9.99e-4, 1e-3, 1.2001e-3]), [0, 0, 1, 2])
    assert isinstance(p, StaircaseParams)


def test_staircase_jumps_are_irreversible_and_only_commit_changes_state():
    mat, p = stairs(2)
    strain = np.vstack([shear(p.threshold(3) * 1.01), shear(p.threshold(1) * 0.5)])
    first = mat.evaluate(strain)
    mat.evaluate(strain * 3.0)  # a trial that must leave no trace
    second = mat.evaluate(strain)
    for a, b in zip(first[:3], second[:3]):
        assert np.array_equal(a, b)
    saved = mat.state_dict()
    mat.commit()
    unloaded = mat.evaluate(np.zeros((2, 3)))
    np.testing.assert_array_equal(unloaded[3]["jumps"], [3, 0])  # kept after unloading
    np.testing.assert_allclose(unloaded[0][0], [-1e6, -1e6, 0.0] + 3 * p.jump * np.array(p.jump_direction))
    mat.load_state_dict(saved)
    assert np.array_equal(mat.evaluate(strain)[0], first[0])
    np.testing.assert_array_equal(mat.initial_tangent()[1], plane_strain_stiffness(1e9, 0.25))


@pytest.mark.parametrize("kwargs, name", [
    ({"kappa_step": 0.0}, "kappa_step"),
    ({"jump": -1.0}, "jump"),
    ({"kappa0": -1e-3}, "kappa0"),
    ({"max_jumps": 1.5}, "max_jumps"),
    ({"jump_direction": (0.0, 0.0, 0.0)}, "jump_direction"),
])
def test_staircase_parameters_are_checked_with_the_name(kwargs, name):
    from fem import StaircaseParams
    with pytest.raises(ValueError, match=name):
        StaircaseParams(**{**STAIRS, **kwargs})

"""Anderson acceleration of the Newton corrections (``[newton] anderson = m``).

Oracle: a tangent off by a factor s at every other Gauss point makes plain Newton a linear
iteration whose contraction is at most 1 − 1/s (the error of K⁻¹ against the true K), so
it needs tens of iterations to 1e-9; Anderson mixing must reach the same solution (same tolerance) in far fewer
iterations, and with ``anderson = 0`` nothing changes (the default path's bits).
"""
import numpy as np
import pytest

from fem import (DamageParams, DeviatoricDamage, ElasticParams, LinearElastic, NewtonOptions,
                 biaxial_mesh, biaxial_problem, newton_solve)
from fem.newton import Reason

S3 = 20e6


class StiffTangent:
    """An analytic law whose reported tangent is ``factor`` × its true one at every other
    Gauss point (a uniform factor would cancel in a displacement-driven solve)."""

    def __init__(self, inner, factor):
        self.inner = inner
        self.n_points = inner.n_points
        self.scale = np.where(np.arange(self.n_points) % 2 == 0, factor, 1.0)[:, None, None]

    def evaluate(self, strain):
        stress, c, status, diag = self.inner.evaluate(strain)
        return stress, self.scale * c, status, diag


def solve(material_kind, factor, anderson, load=-1e-3, rtol=1e-9, max_iterations=200):
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 2, 4), "Q1", S3, "rough")
    if material_kind == "elastic":
        inner = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                              initial_stress=[-S3, -S3, 0.0])
    else:  # past the damage threshold: a nonlinear, softening response
        inner = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-4, 3e-3), problem.n_points,
                                 initial_stress=[-S3, -S3, 0.0])
    material = StiffTangent(inner, factor)
    u0 = np.zeros(problem.assembler.n_dofs)
    return newton_solve(problem, material, u0, load,
                        NewtonOptions(rtol=rtol, atol=0.0, max_iterations=max_iterations,
                                      anderson=anderson))


def test_a_tangent_too_stiff_in_places_converges_linearly_without_mixing():
    result = solve("elastic", 3.0, 0)
    assert result.reason == Reason.CONVERGED_RTOL
    # a linear iteration: many iterations, each cutting the residual by a similar factor
    assert result.iterations >= 10, result.iterations
    r = np.array([row["residual_norm"] for row in result.history[1:]])
    ratios = r[1:] / r[:-1]
    assert np.all(ratios < 1) and np.ptp(ratios[len(ratios) // 2:]) < 0.05, ratios


# measured (2×4 Q1): factor 3, m = 3: 29 → 13 (elastic), 28 → 14 (damage); factor 10,
# m = 5: 108 → 9, 104 → 16
@pytest.mark.parametrize("kind", ["elastic", "damage"])
@pytest.mark.parametrize("factor, depth, speedup", [(3.0, 3, 1.7), (10.0, 5, 4.0)])
def test_anderson_reaches_the_same_solution_in_far_fewer_iterations(kind, factor, depth,
                                                                     speedup):
    plain = solve(kind, factor, 0)
    mixed = solve(kind, factor, depth)
    assert plain.reason == mixed.reason == Reason.CONVERGED_RTOL
    assert mixed.iterations <= plain.iterations / speedup, (mixed.iterations,
                                                            plain.iterations)
    scale = np.max(np.abs(plain.state.u))
    np.testing.assert_allclose(mixed.state.u, plain.state.u, atol=1e-6 * scale)


def test_with_an_exact_tangent_anderson_costs_nothing_in_iterations():
    exact = solve("damage", 1.0, 0)
    mixed = solve("damage", 1.0, 3)
    assert exact.reason == mixed.reason == Reason.CONVERGED_RTOL
    assert mixed.iterations <= exact.iterations + 1


def test_anderson_off_never_touches_the_mixing(monkeypatch):
    """anderson = 0 builds no mixer and never calls one: the plain path, bit for bit."""
    import fem.newton

    class Refuse:
        def __init__(self, *args):
            raise AssertionError("an Anderson mixer was built with anderson = 0")
    plain = solve("damage", 3.0, 0)
    monkeypatch.setattr(fem.newton, "Anderson", Refuse)
    again = solve("damage", 3.0, 0)
    np.testing.assert_array_equal(again.state.u, plain.state.u)
    assert [r["residual_norm"] for r in again.history] == \
        [r["residual_norm"] for r in plain.history]
    with pytest.raises(AssertionError, match="mixer was built"):
        solve("damage", 3.0, 2)


@pytest.mark.parametrize("bad", [-1, 11, 1.5, 3.0, True, "3"])
def test_anderson_depth_out_of_range_is_refused_by_name(bad):
    with pytest.raises(ValueError, match=r"anderson = .* valid is an integer in \[0, 10\]"):
        NewtonOptions(anderson=bad)

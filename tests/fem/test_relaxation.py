"""Under-relaxed Newton (``[newton] relaxation = ω``).

Oracle: a linear elastic specimen whose stress carries a fixed offset (an out-of-balance
at the start) and whose reported tangent is twice its stiffness everywhere. Each correction
with u_D imposed is then ω/2 of the exact one, so it leaves exactly (1 − ω/2) of the
residual: the ratio of successive residuals is 1 − ω/2 (to round-off), 0.5 for ω = 1.
The solution does not depend on ω.
"""
import numpy as np
import pytest

from fem import (ElasticParams, LinearElastic, NewtonOptions, biaxial_mesh, biaxial_problem,
                 newton_solve)
from fem.newton import Reason

S3 = 20e6


class Offset:
    """A linear elastic law whose stress has a constant offset at every Gauss point and
    whose tangent is reported twice too stiff."""

    def __init__(self, inner):
        self.inner = inner
        self.n_points = inner.n_points
        rng = np.random.default_rng(3)
        self.offset = rng.normal(0.0, 1e5, (inner.n_points, 3))

    def evaluate(self, strain):
        stress, c, status, diag = self.inner.evaluate(strain)
        return stress + self.offset, 2.0 * c, status, diag


def solve(omega=None):
    """Newton on the specimen, with ``relaxation = omega`` (None: the option not given)."""
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 2, 4), "Q1", S3, "rough")
    material = Offset(LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                                    initial_stress=[-S3, -S3, 0.0]))
    u0 = np.zeros(problem.assembler.n_dofs)
    result = newton_solve(problem, material, u0, -1e-3,
                          NewtonOptions(rtol=1e-10, atol=0.0, max_iterations=200,
                                        **({} if omega is None else {"relaxation": omega})))
    return result, problem


@pytest.mark.parametrize("omega", [0.3, 0.7, 1.0, 1.5])
def test_each_relaxed_correction_leaves_one_minus_half_omega_of_the_residual(omega):
    result, _ = solve(omega)
    assert result.reason == Reason.CONVERGED_RTOL
    r = np.array([row["residual_norm"] for row in result.history])
    # rows: 0 the start (u_D not imposed), 1 after the imposing correction, then relaxed
    ratios = r[2:] / r[1:-1]
    # (the first ten: near rtol = 1e-10 round-off enters the ratio)
    assert len(ratios) >= 10
    np.testing.assert_allclose(ratios[:10], 1.0 - omega / 2.0, rtol=1e-6)


def test_the_relaxed_solution_is_the_full_one():
    full, problem = solve(1.0)
    relaxed, _ = solve(0.5)
    assert full.reason == relaxed.reason == Reason.CONVERGED_RTOL
    # contraction 0.5 against 0.75 per correction: log 0.75 / log 0.5 = 0.42 as many
    assert relaxed.iterations > 2 * full.iterations - 2, (full.iterations, relaxed.iterations)
    free = problem.free_dofs
    scale = np.max(np.abs(full.state.u[free]))
    np.testing.assert_allclose(relaxed.state.u[free], full.state.u[free], atol=1e-8 * scale)


def test_relaxation_one_leaves_the_plain_path_bitwise():
    a, _ = solve(1.0)
    b, _ = solve()
    np.testing.assert_array_equal(a.state.u, b.state.u)
    assert [r["residual_norm"] for r in a.history] == [r["residual_norm"] for r in b.history]


@pytest.mark.parametrize("bad", [0.0, -0.5, 2.0, 2.5, float("nan")])
def test_relaxation_outside_its_range_is_refused_by_name(bad):
    with pytest.raises(ValueError, match=r"relaxation = .* out of range: valid is \(0, 2\)"):
        NewtonOptions(relaxation=bad)

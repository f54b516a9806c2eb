"""The divergence test (``NewtonOptions.divergence_factor``, DIVERGED_DTOL).

A softening law seen through its elastic tangent converges linearly over several iterates
(as Newton with a REV's condensed tangent does past the peak). A wrapper throws one
evaluation far off the path — a bond avalanche that the next iterates would have to creep
back from. With the divergence test the attempt stops at that iterate and the step
controller cuts; without it Newton spends iterates creeping back.
"""
import numpy as np
import pytest

from fem import (DamageParams, DeviatoricDamage, LoadProgram, NewtonOptions, Reason,
                 StepOptions, biaxial_mesh, biaxial_problem, newton_solve, run_steps)

S3 = 20e6
BASE = dict(rtol=0.0, atol=0.0, stress_tol=1e3, max_iterations=60, rate_window=8)


class Kick:
    """Adds ``size`` [Pa] to σ_xx at every point on evaluation number ``at`` only."""

    def __init__(self, inner, at, size):
        self.inner, self.n_points, self.at, self.size = inner, inner.n_points, at, size
        self.calls = 0
        self.suggested_step_factor = 1.0

    def evaluate(self, strain):
        stress, c, status, diag = self.inner.evaluate(strain)
        self.calls += 1
        if self.calls == self.at:
            stress = stress.copy()
            stress[:, 0] += self.size
        return stress, c, status, diag

    def commit(self):
        self.inner.commit()


def specimen(at, size):
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 2, 4), "Q1", S3, "smooth")
    inner = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3, tangent="elastic"),
                             problem.n_points, initial_stress=[-S3, -S3, 0.0])
    return problem, Kick(inner, at, size)


def solve(factor, at=4, size=3e7):
    problem, material = specimen(at, size)
    u0 = np.zeros(problem.assembler.n_dofs)
    return newton_solve(problem, material, u0, -3e-3,
                        NewtonOptions(**BASE, divergence_factor=factor))


def test_a_kicked_iterate_stops_the_attempt_at_once():
    calm, plain = solve(0.0, size=0.0), solve(0.0)
    assert calm.converged and plain.converged  # plain Newton crept back, at a price
    assert plain.iterations >= calm.iterations + 4
    kicked = solve(10.0)
    assert kicked.reason == Reason.DIVERGED_DTOL
    # evaluation 4 is iterate 3 (1: the committed state, iterate 0; 2: the prescribed
    # displacement imposed, merits[0]): it stops there, not later
    assert kicked.iterations == 3 and len(kicked.merits) == 3
    assert kicked.merits[-1] > 10.0 * kicked.merits[0]
    assert max(kicked.merits[:-1]) <= 10.0 * kicked.merits[0]


def test_an_unkicked_solve_is_bit_for_bit_the_plain_one():
    a, b = solve(0.0, size=0.0), solve(10.0, size=0.0)
    assert a.converged and b.reason == a.reason and b.iterations == a.iterations
    assert np.array_equal(a.state.u, b.state.u)


def test_the_step_controller_cuts_a_diverged_attempt_and_goes_on():
    problem, material = specimen(at=4, size=3e7)
    rows = []

    class Log:
        def on_attempt(self, row):
            rows.append(row)

    result = run_steps(problem, material, LoadProgram([-3e-3]),
                       StepOptions(3e-3, 1e-6, 3e-3),
                       NewtonOptions(**BASE, divergence_factor=10.0), observers=[Log()])
    assert result.completed
    assert rows[0]["reason"] == "DIVERGED_DTOL" and not rows[0]["committed"]
    assert rows[1]["increment"] == pytest.approx(1.5e-3)
    assert all(r["reason"].startswith("CONVERGED") for r in rows[1:])


@pytest.mark.parametrize("factor", [-1.0, 0.5, 1.0, np.inf, np.nan])
def test_the_divergence_factor_is_checked_with_its_name(factor):
    with pytest.raises(ValueError, match="divergence_factor"):
        NewtonOptions(**BASE, divergence_factor=factor)

"""Newton: quadratic with the exact tangent, linear with the elastic one; reason codes."""
import numpy as np
import pytest

from fem import (DamageParams, DeviatoricDamage, ElasticParams, LinearElastic, NewtonOptions,
                 Reason, Status, biaxial_mesh, biaxial_problem, newton_solve)

S3 = 20e6


def damaged_specimen(tangent):
    """Rough platens (a non-uniform field), loaded into damage and committed at −1.5e-3."""
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 4, 8), "Q1", S3, "rough")
    material = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3, tangent=tangent),
                                problem.n_points, initial_stress=[-S3, -S3, 0.0])
    first = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), -1.5e-3,
                         NewtonOptions(max_iterations=100))
    assert first.converged
    material.commit()
    return problem, material, first.state.u


def residuals(result):
    return np.array([row["relative_residual"] for row in result.history[1:]])


def orders(r):
    return np.log(r[2:] / r[1:-1]) / np.log(r[1:-1] / r[:-2])


def test_exact_tangent_converges_quadratically_elastic_tangent_linearly():
    problem, material, u = damaged_specimen("consistent")
    exact = newton_solve(problem, material, u, -2.0e-3, NewtonOptions(rtol=1e-13, max_iterations=50))
    problem, material_e, u_e = damaged_specimen("elastic")
    slow = newton_solve(problem, material_e, u_e, -2.0e-3, NewtonOptions(rtol=1e-13, max_iterations=200))
    assert exact.converged and slow.converged
    np.testing.assert_allclose(exact.state.u, slow.state.u, rtol=0, atol=1e-9 * abs(exact.state.u).max())
    assert exact.state.diagnostics["damage"].max() > 0.1  # the law is really nonlinear here
    r = residuals(exact)
    assert np.all(r[1:] < r[:-1])
    assert orders(r)[-1] > 1.8, r  # quadratic: r_{k+1} ~ r_k²
    r = residuals(slow)
    ratios = r[1:] / r[:-1]
    assert slow.iterations > 3 * exact.iterations
    assert np.all((ratios[3:] > 0.1) & (ratios[3:] < 0.9)), ratios  # linear: constant ratio
    assert np.all(np.abs(orders(r)[3:] - 1.0) < 0.1)


def test_line_search_reaches_the_same_solution():
    problem, material, u = damaged_specimen("consistent")
    plain = newton_solve(problem, material, u, -2.0e-3, NewtonOptions(rtol=1e-12))
    searched = newton_solve(problem, material, u, -2.0e-3, NewtonOptions(rtol=1e-12, line_search=True))
    assert plain.converged and searched.converged
    np.testing.assert_allclose(searched.state.u, plain.state.u, rtol=0, atol=1e-10 * abs(u).max())


def test_max_iterations_is_a_reason_and_nothing_is_committed():
    problem, material, u = damaged_specimen("elastic")
    kappa = material.state_dict()["kappa"].copy()
    result = newton_solve(problem, material, u, -2.5e-3, NewtonOptions(rtol=1e-12, max_iterations=3))
    assert result.reason == Reason.DIVERGED_MAX_IT and result.iterations == 3
    assert len(result.history) == 4
    assert np.array_equal(material.state_dict()["kappa"], kappa)


class Broken(LinearElastic):
    """Elastic, but reports a status or NaN stress beyond a strain magnitude."""

    def __init__(self, *args, limit, mode, **kwargs):
        super().__init__(*args, **kwargs)
        self.limit, self.mode = limit, mode

    def evaluate(self, strain):
        stress, tangent, status, diag = super().evaluate(strain)
        bad = np.abs(strain).max(axis=1) > self.limit
        if self.mode == "status":
            status = np.where(bad, Status.FAILED, status)
        else:
            stress = np.where(bad[:, None], np.nan, stress)
        return stress, tangent, status, diag


@pytest.mark.parametrize("mode, reason", [("status", Reason.DIVERGED_MATERIAL_FAILURE),
                                          ("nan", Reason.DIVERGED_NAN)])
def test_material_failure_and_nan_are_reasons_not_exceptions(mode, reason):
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 2, 4), "Q1", S3)
    material = Broken(ElasticParams(1e9, 0.25), problem.n_points, initial_stress=[-S3, -S3, 0],
                      limit=1e-3, mode=mode)
    ok = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), -5e-4)
    assert ok.converged
    bad = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), -2e-3)
    assert bad.reason == reason and not bad.converged


def test_singular_system_is_a_linear_solve_failure():
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 2, 2), "Q1", S3)
    material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points, initial_stress=[-S3, -S3, 0])
    material.stiffness = np.zeros((3, 3))  # zero tangent: K is singular
    result = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), -1e-3)
    assert result.reason == Reason.DIVERGED_LINEAR_SOLVE


def test_options_are_checked():
    with pytest.raises(ValueError, match="rtol"):
        NewtonOptions(rtol=-1.0)
    with pytest.raises(ValueError, match="max_iterations"):
        NewtonOptions(max_iterations=0)


def test_a_converged_solve_stops_at_the_first_iterate_that_meets_the_tolerance():
    problem, material, u = damaged_specimen("consistent")
    for rtol in (1e-6, 1e-9, 1e-12):
        result = newton_solve(problem, material, u, -2.0e-3, NewtonOptions(rtol=rtol, atol=0.0))
        assert result.reason == Reason.CONVERGED_RTOL
        r = [row["relative_residual"] for row in result.history]
        assert r[-1] <= rtol < r[-2], (rtol, r)
        assert result.history[-1]["residual_norm"] == result.state.residual_norm
        assert result.best is result.state  # the converged iterate is the lowest
        assert result.evaluations == result.iterations + 1  # no line search


def stalled(staircase, **options):
    """One Newton solve from rest into the first no-root window of the smooth specimen."""
    from staircase_cases import WINDOW_LOAD, jump_residual
    problem, material = staircase()
    result = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), WINDOW_LOAD,
                          NewtonOptions(**options))
    return problem, material, result, jump_residual(problem, material.params)


def test_newton_cycles_across_a_jump_with_the_residual_of_the_jump(staircase):
    problem, material, result, r_jump = stalled(staircase, max_iterations=10)
    assert result.reason == Reason.DIVERGED_MAX_IT
    # every iterate after the first correction sits on one side of the threshold, at the
    # root of the other side's linear law: its residual is exactly the jump's
    norms = np.array([row["residual_norm"] for row in result.history[1:]])
    np.testing.assert_allclose(norms, r_jump, rtol=1e-9)
    jumps = [material.evaluate(problem.assembler.strain(u))[3]["jumps"] for u, _ in result.trail]
    assert {int(j.min()) for j in jumps} == {0, 1} and all(j.min() == j.max() for j in jumps)
    assert result.best.residual_norm == min(r for _, r in result.trail)
    assert len(result.trail) == result.iterations == result.evaluations - 1


def test_stagnation_stops_early_with_its_own_reason(staircase):
    problem, material, result, r_jump = stalled(staircase, max_iterations=20,
                                                stagnation_iterations=3)
    assert result.reason == Reason.DIVERGED_STAGNATION and not result.reason.committed
    assert result.iterations == 4  # iterate 1 is the best; 2, 3, 4 bring nothing better
    assert result.best.residual_norm == pytest.approx(r_jump, rel=1e-9)


def test_stol_no_longer_declares_a_stalled_iteration_converged(staircase):
    problem, material, result, r_jump = stalled(staircase, max_iterations=8, stol=0.2)
    assert result.reason == Reason.DIVERGED_MAX_IT
    rows = result.history
    u_norm = np.linalg.norm(result.state.u)
    # the former test ‖δu‖ <= stol·‖u‖ (total u, platen included) held from iterate 2 on,
    # at a relative residual of about 1e-2: it would have "converged" there
    assert all(row["increment_norm"] <= 0.2 * u_norm for row in rows[1:-1])
    assert min(row["relative_residual"] for row in rows[1:]) > 5e-3
    # on the free DOFs the corrections are not small, and the residual bound holds anyway
    free = problem.free_dofs
    assert result.state.residual_norm > 1e-6 * result.state.reference_norm
    assert np.linalg.norm(result.trail[-1][0][free] - result.trail[-2][0][free]) > 0


def test_stol_converges_where_the_residual_is_at_round_off():
    problem, material, u = damaged_specimen("consistent")
    result = newton_solve(problem, material, u, -2.0e-3,
                          NewtonOptions(atol=0.0, rtol=0.0, stol=1e-10, max_iterations=30))
    assert result.reason == Reason.CONVERGED_STOL and result.reason.converged
    assert result.history[-1]["relative_residual"] <= 1e-6
    strict = newton_solve(problem, material, u, -2.0e-3,
                          NewtonOptions(atol=0.0, rtol=0.0, stol=1e-10, stol_rtol=1e-30,
                                        max_iterations=30))
    assert strict.reason == Reason.DIVERGED_MAX_IT  # the residual bound is part of STOL


def test_reason_classes():
    """The solver's reasons hold no step-controller verdict; StepReason holds both, with the
    solver's names and codes unchanged and the verdicts' codes those the records carry."""
    from fem import StepReason
    assert [r.name for r in Reason if r.converged] == ["CONVERGED_ATOL", "CONVERGED_RTOL",
                                                       "CONVERGED_STOL", "CONVERGED_STRESS"]
    assert [r.name for r in Reason if r.accepted] == []
    assert "DIVERGED_ABOVE_CAP" not in Reason.__members__
    assert [(r.name, int(r)) for r in StepReason if r.accepted] == [
        ("ACCEPTED_AT_FLOOR", 10), ("ACCEPTED_CARRIED", 11), ("ACCEPTED_REGULARIZED", 12),
        ("ACCEPTED_CERTIFIED", 13)]
    assert int(StepReason.DIVERGED_ABOVE_CAP) == -11
    assert all(int(StepReason[r.name]) == int(r) for r in Reason)
    for enum in (Reason, StepReason):
        assert all(r.committed == (r.converged or r.accepted) for r in enum)
        assert not any(r.committed for r in enum if r.name.startswith("DIVERGED"))


def test_linear_solve_is_public():
    import fem
    from fem.newton import linear_solve
    assert fem.linear_solve is linear_solve


@pytest.mark.parametrize("kwargs, name", [({"stol_rtol": -1.0}, "stol_rtol"),
                                          ({"stagnation_iterations": -1}, "stagnation_iterations"),
                                          ({"stagnation_iterations": 1.5}, "stagnation_iterations")])
def test_new_newton_options_are_checked(kwargs, name):
    with pytest.raises(ValueError, match=name):
        NewtonOptions(**kwargs)

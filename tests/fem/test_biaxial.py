"""Biaxial specimen: initial equilibrium under σ3 and the analytic linear-elastic answer."""
import numpy as np
import pytest

from fem import (ElasticParams, LinearElastic, LoadProgram, StepOptions, biaxial_mesh,
                 biaxial_problem, run_steps)

W, H, S3, E, NU = 0.05, 0.1, 20e6, 1.0e9, 0.25


def run(element, platens, targets=(-0.01, -0.004), nx=3, ny=5):
    problem = biaxial_problem(biaxial_mesh(W, H, nx, ny, element), element, S3, platens)
    material = LinearElastic(ElasticParams(E, NU), problem.n_points, initial_stress=[-S3, -S3, 0.0])
    result = run_steps(problem, material, LoadProgram(list(targets)), StepOptions(2.5e-3, 1e-6))
    return problem, result


@pytest.mark.parametrize("element", ["Q1", "Q2", "T3", "T6"])
def test_smooth_platens_give_the_analytic_reaction_and_lateral_strain(element):
    problem, result = run(element, "smooth")
    assert result.completed
    records = result.steps
    assert records[0]["relative_residual"] < 1e-13  # σ0 = −σ3·I balances the confinement
    assert records[0]["top_reaction"] == pytest.approx(-S3 * W, rel=1e-13)
    right = problem.assembler.basis.get_dofs("right").all("u^1")
    for rec in records[1:]:
        eps = rec["axial_strain"]
        assert rec["top_reaction"] == pytest.approx((-S3 + E / (1 - NU**2) * eps) * W, rel=1e-12)
    eps = records[-1]["axial_strain"]
    assert eps == pytest.approx(-0.004, rel=1e-14)  # the program's last target is hit exactly
    lateral = result.u[right] / W
    np.testing.assert_allclose(lateral, -NU / (1 - NU) * eps, rtol=1e-11)


def test_rough_platens_hold_the_platens_and_stiffen_the_specimen():
    problem, result = run("Q1", "rough", targets=(-0.01,))
    _, smooth = run("Q1", "smooth", targets=(-0.01,))
    basis = problem.assembler.basis
    for side in ("top", "bottom"):
        assert np.all(result.u[basis.get_dofs(side).all("u^1")] == 0.0)
    assert abs(result.steps[-1]["top_reaction"]) > abs(smooth.steps[-1]["top_reaction"]) * 1.001


def test_bad_biaxial_inputs_are_refused():
    mesh = biaxial_mesh(W, H, 2, 2)
    with pytest.raises(ValueError, match="platens"):
        biaxial_problem(mesh, "Q1", S3, "sticky")
    with pytest.raises(ValueError, match="confining_pressure"):
        biaxial_problem(mesh, "Q1", -1.0)
    with pytest.raises(ValueError, match="element"):
        biaxial_problem(mesh, "Q3", S3)
    with pytest.raises(ValueError, match="nx"):
        biaxial_mesh(W, H, 0, 2)

"""Patch test on distorted meshes and convergence order in h on a known solution."""
import numpy as np
import pytest

from fem import (ELEMENTS, Assembler, ElasticParams, LinearElastic, NewtonOptions, Problem,
                 biaxial_mesh, make_basis, newton_solve)


E, NU = 2.0e9, 0.3


def dirichlet_problem(mesh, element, exact):
    """All boundary DOFs prescribed to ``exact(x, y) -> (ux, uy)`` at load 1."""
    basis = make_basis(mesh, element)
    dofs = basis.get_dofs().all()
    x = basis.doflocs[:, dofs]
    values = np.where(dofs % 2 == 0, exact(*x)[0], exact(*x)[1])
    return Problem(Assembler(basis), dofs, values, np.zeros(basis.N), dofs), basis


def solve_elastic(problem):
    material = LinearElastic(ElasticParams(E, NU), problem.n_points)
    result = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), 1.0,
                          NewtonOptions(rtol=1e-12))
    assert result.converged
    return result


@pytest.mark.parametrize("element", sorted(ELEMENTS))
def test_patch_uniform_strain_reproduced_to_round_off(element, distorted_mesh):
    grad = np.array([[2e-3, -1e-3], [3e-3, -4e-3]])
    exact = lambda x, y: (grad[0, 0] * x + grad[0, 1] * y, grad[1, 0] * x + grad[1, 1] * y)
    problem, basis = dirichlet_problem(distorted_mesh(element), element, exact)
    result = solve_elastic(problem)
    u_exact = np.where(np.arange(basis.N) % 2 == 0, exact(*basis.doflocs)[0], exact(*basis.doflocs)[1])
    interior = problem.free_dofs
    assert interior.size > 0
    np.testing.assert_allclose(result.state.u[interior], u_exact[interior], rtol=0, atol=1e-14)
    expected = np.array([grad[0, 0], grad[1, 1], grad[0, 1] + grad[1, 0]])
    np.testing.assert_allclose(result.state.strain, np.broadcast_to(expected, (problem.n_points, 3)),
                               rtol=0, atol=1e-14)


def harmonic_gradient(x, y):
    """u = 1e-3 ∇(eˣ cos y): div u = 0 and Δu = 0, so it solves Navier's equations."""
    return 1e-3 * np.exp(x) * np.cos(y), -1e-3 * np.exp(x) * np.sin(y)


def l2_error(basis, u):
    uh = np.asarray(basis.interpolate(u))  # (2, nel, nqp)
    ux, uy = harmonic_gradient(*np.asarray(basis.global_coordinates()))
    return np.sqrt(np.sum(((uh[0] - ux) ** 2 + (uh[1] - uy) ** 2) * basis.dx))


@pytest.mark.parametrize("element, order", [("Q1", 2), ("T3", 2), ("Q2", 3), ("T6", 3)])
def test_convergence_order_in_h(element, order):
    errors = []
    for n in (4, 8, 16):
        problem, basis = dirichlet_problem(biaxial_mesh(1.0, 1.0, n, n, element), element,
                                           harmonic_gradient)
        errors.append(l2_error(basis, solve_elastic(problem).state.u))
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(rates - order) < 0.25), rates

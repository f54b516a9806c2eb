"""Assembly against scikit-fem's own forms; quadrature counts; shape checks."""
import numpy as np
import pytest
import skfem
from skfem.helpers import sym_grad
from skfem.models.elasticity import lame_parameters, linear_elasticity

from fem import ELEMENTS, Assembler, biaxial_mesh, make_basis, plane_strain_stiffness

E, NU = 3.0e9, 0.3


def voigt(f):
    g = sym_grad(f)
    return [g[0, 0], g[1, 1], 2.0 * g[0, 1]]


@pytest.mark.parametrize("element", sorted(ELEMENTS))
def test_elastic_tangent_equals_skfem_linear_elasticity(element, distorted_mesh):
    basis = make_basis(distorted_mesh(element), element)
    asm = Assembler(basis)
    C = np.broadcast_to(plane_strain_stiffness(E, NU), (asm.n_points, 3, 3))
    K = asm.stiffness(C)
    K_ref = skfem.asm(linear_elasticity(*lame_parameters(E, NU)), basis)
    assert abs(K - K_ref).max() <= 1e-13 * abs(K_ref).max()


@pytest.mark.parametrize("element", sorted(ELEMENTS))
def test_quadrature_count_is_explicit(element):
    mesh = biaxial_mesh(1.0, 2.0, 3, 4, element)
    asm = Assembler(make_basis(mesh, element))
    assert asm.n_points == mesh.t.shape[1] * ELEMENTS[element].n_quadrature_points
    # weights integrate the area exactly
    assert np.isclose(asm.weights.sum(), 2.0, rtol=1e-13)


def test_nonsymmetric_tangent_and_internal_force_match_skfem_forms(distorted_mesh):
    rng = np.random.default_rng(1)
    basis = make_basis(distorted_mesh("Q1"), "Q1")
    asm = Assembler(basis)
    tangent = rng.normal(size=(asm.n_points, 3, 3)) * 1e9
    stress = rng.normal(size=(asm.n_points, 3)) * 1e6
    # scikit-fem wants arrays shaped (..., nel, nqp); ours are ordered g = e*nqp + q
    C = tangent.reshape(asm.n_elements, asm.n_quadrature_points, 3, 3).transpose(2, 3, 0, 1)
    S = stress.reshape(asm.n_elements, asm.n_quadrature_points, 3).transpose(2, 0, 1)

    @skfem.BilinearForm
    def tangent_form(u, v, w):
        eu, ev = voigt(u), voigt(v)
        return sum(ev[a] * w["C"][a, b] * eu[b] for a in range(3) for b in range(3))

    @skfem.LinearForm
    def force_form(v, w):
        ev = voigt(v)
        return sum(ev[a] * w["S"][a] for a in range(3))

    K_ref = skfem.asm(tangent_form, basis, C=C)
    f_ref = skfem.asm(force_form, basis, S=S)
    K = asm.stiffness(tangent)
    assert abs(K - K.T).max() > 1e-3 * abs(K).max()  # really non-symmetric
    assert abs(K - K_ref).max() <= 1e-12 * abs(K_ref).max()
    np.testing.assert_allclose(asm.internal_force(stress), f_ref, rtol=0, atol=1e-12 * abs(f_ref).max())


def test_strain_of_linear_field_is_exact(distorted_mesh):
    basis = make_basis(distorted_mesh("Q2"), "Q2")
    asm = Assembler(basis)
    grad = np.array([[1e-3, -2e-3], [4e-3, 5e-4]])
    u = np.where(np.arange(basis.N) % 2 == 0, (grad @ basis.doflocs)[0], (grad @ basis.doflocs)[1])
    eps = asm.strain(u)
    expected = [grad[0, 0], grad[1, 1], grad[0, 1] + grad[1, 0]]
    np.testing.assert_allclose(eps, np.broadcast_to(expected, eps.shape), atol=1e-15)


def test_shapes_are_checked_at_the_boundary():
    asm = Assembler(make_basis(biaxial_mesh(1.0, 1.0, 2, 2), "Q1"))
    with pytest.raises(ValueError, match=r"stress has shape \(15, 3\), expected \(16, 3\)"):
        asm.internal_force(np.zeros((15, 3)))
    with pytest.raises(ValueError, match="tangent has shape"):
        asm.stiffness(np.zeros((16, 3)))
    with pytest.raises(ValueError, match="u has shape"):
        asm.strain(np.zeros(3))

"""The stress-equivalent residual ``sqrt(R_fᵀ M_ff⁻¹ R_f / Ω)`` [Pa] (Problem.stress_residual).

Oracles: (1) for nodal forces of a compatible stress field τ = B v the measure is exactly
the RMS of τ over the specimen (the minimum-norm field producing those forces is τ
itself); (2) the same independent 1 MPa noise per Gauss point gives the same figure,
within 10 %, on four refinements of the specimen (measured 0.74 / 0.76 / 0.73 / 0.72
MPa), where the relative residual of the Euclidean nodal norm grows by 2.8× over them.
"""
import numpy as np
import pytest

from fem import biaxial_mesh, biaxial_problem

MESHES = ((2, 4), (4, 8), (8, 16), (16, 32))


def specimen(nx, ny, platens="rough", element="Q1"):
    return biaxial_problem(biaxial_mesh(0.05, 0.1, nx, ny, element), element, 20e6, platens)


@pytest.mark.parametrize("element", ["Q1", "Q2", "T3"])
@pytest.mark.parametrize("platens", ["rough", "smooth"])
def test_forces_of_a_compatible_stress_field_measure_its_rms(element, platens):
    problem = specimen(3, 5, platens, element)
    asm = problem.assembler
    v = np.zeros(asm.n_dofs)
    v[problem.free_dofs] = np.random.default_rng(1).normal(size=problem.free_dofs.size)
    tau = asm.strain(v)  # B v, Voigt with engineering shear: the unit-modulus stress
    rms = np.sqrt(np.sum(asm.weights.ravel() * np.sum(tau ** 2, axis=1)) / problem.area)
    forces = asm.internal_force(tau)
    assert problem.stress_residual(forces) == pytest.approx(rms, rel=1e-9)
    # constrained DOFs carry reactions, not out-of-balance: they do not enter
    forces[problem.dirichlet_dofs] += 1e9
    assert problem.stress_residual(forces) == pytest.approx(rms, rel=1e-9)


def test_the_same_gauss_point_noise_measures_the_same_on_every_mesh():
    stress_measure, relative = [], []
    for nx, ny in MESHES:
        problem = specimen(nx, ny)
        asm, rng = problem.assembler, np.random.default_rng(0)
        base = np.tile([-20e6, -140e6, 0.0], (problem.n_points, 1))  # near the REV peak
        f0 = asm.internal_force(base)
        r0 = f0 - problem.external_force
        reference = np.sqrt(np.sum(problem.external_force[problem.free_dofs] ** 2)
                            + np.sum(r0[problem.dirichlet_dofs] ** 2))
        s, rel = [], []
        for _ in range(40):
            noise = asm.internal_force(base + rng.normal(0.0, 1e6, base.shape)) - f0
            s.append(problem.stress_residual(noise))
            rel.append(np.linalg.norm(noise[problem.free_dofs]) / reference)
        stress_measure.append(np.mean(s))
        relative.append(np.mean(rel))
    stress_measure = np.array(stress_measure)
    assert stress_measure.max() <= 1.10 * stress_measure.min(), stress_measure
    assert np.all((0.6e6 < stress_measure) & (stress_measure < 0.9e6)), stress_measure
    # the relative residual is not objective: it grows as the mesh is refined
    assert relative[-1] > 2.0 * relative[0], relative

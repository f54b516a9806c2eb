"""The staircase specimen shared by the fem strategy tests (imported as ``staircase_cases``,
a name no other test folder uses)."""
import numpy as np

from fem import biaxial_mesh

S3 = 20e6
STAIRS = dict(young_modulus=1e9, poisson_ratio=0.25, kappa0=1e-3, kappa_step=2e-4, jump=0.5e6,
              max_jumps=10)
WINDOW_LOAD = -1.06e-3  # inside the first no-root window of the smooth specimen below


def make_staircase(nx=2, ny=4, platens="smooth", **params):
    """A biaxial specimen of the staircase law under σ3: smooth platens keep it homogeneous,
    so every Gauss point jumps at once and Newton cycles across each threshold."""
    from fem import StaircaseParams, StaircaseSoftening, biaxial_problem
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, nx, ny), "Q1", S3, platens)
    p = StaircaseParams(**{**STAIRS, **params})
    return problem, StaircaseSoftening(p, problem.n_points, initial_stress=[-S3, -S3, 0.0])


def jump_residual(problem, params) -> float:
    """‖J (∫Bᵀ d dΩ)_free‖ [N/m]: the residual change when every Gauss point jumps once."""
    d = params.jump * np.array(params.jump_direction)
    f = problem.assembler.internal_force(np.tile(d, (problem.n_points, 1)))
    return float(np.linalg.norm(f[problem.free_dofs]))

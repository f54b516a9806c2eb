"""fem: implicit 2D plane-strain small-strain Newton solver on scikit-fem.

Knows materials only through :class:`MaterialPoints`; never imports ``rev`` or
``coupling``. Typical use::

    mesh = biaxial_mesh(0.05, 0.1, 8, 16, "Q1")
    problem = biaxial_problem(mesh, "Q1", confining_pressure=20e6, platens="smooth")
    material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                             initial_stress=[-20e6, -20e6, 0.0])
    result = run_steps(problem, material, LoadProgram([-0.01]), StepOptions(1e-3, 1e-6))
"""
from fem.assembly import Assembler
from fem.material import MaterialPoints, Status, check_response
from fem.materials import (DamageParams, ElasticParams, DeviatoricDamage, LinearElastic,
                           plane_strain_stiffness)
from fem.mesh import ELEMENTS, biaxial_mesh, gauss_point_coordinates, make_basis, quadrature
from fem.newton import NewtonOptions, NewtonResult, Reason, newton_solve
from fem.problem import Problem, biaxial_problem
from fem.stepping import LoadProgram, RunResult, StepOptions, run_steps

__all__ = [
    "Assembler", "MaterialPoints", "Status", "check_response",
    "DamageParams", "ElasticParams", "DeviatoricDamage", "LinearElastic",
    "plane_strain_stiffness", "ELEMENTS", "biaxial_mesh", "gauss_point_coordinates",
    "make_basis", "quadrature", "NewtonOptions", "NewtonResult", "Reason", "newton_solve",
    "Problem", "biaxial_problem", "LoadProgram", "RunResult", "StepOptions", "run_steps",
]

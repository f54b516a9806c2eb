"""fem: implicit 2D plane-strain small-strain Newton solver on scikit-fem.

Knows materials only through :class:`MaterialPoints`; never imports ``rev`` or
``coupling``. Typical use::

    mesh = biaxial_mesh(0.05, 0.1, 8, 16, "Q1")
    problem = biaxial_problem(mesh, "Q1", confining_pressure=20e6, platens="smooth")
    material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                             initial_stress=[-20e6, -20e6, 0.0])
    result = run_steps(problem, material, LoadProgram([-0.01]), StepOptions(1e-3, 1e-6))

Through a peak where the material response jumps (REV avalanches), a strategy of
:mod:`fem.strategies` (``StepOptions(..., strategy="certified")``) commits a stalled step
only with its own ACCEPTED_* reason (:class:`StepReason`), and :func:`step_summary` counts
such steps (:mod:`fem.stepping`). The pieces: :class:`NonlinearProblem` (R and K),
:class:`NewtonSolver` (no strategy), the line searches of :mod:`fem.linesearch`, the
Anderson mixing and viscous term of :mod:`fem.acceleration`.
"""
from fem.assembly import Assembler
from fem.material import MaterialPoints, Status, check_response
from fem.floor import Floor, measure_floor, noise_level
from fem.materials import (DamageParams, ElasticParams, DeviatoricDamage, LinearElastic,
                           StaircaseParams, StaircaseSoftening, plane_strain_stiffness)
from fem.mesh import ELEMENTS, biaxial_mesh, gauss_point_coordinates, make_basis, quadrature
from fem.newton import (NewtonOptions, NewtonResult, NewtonSolver, Reason, linear_solve,
                        newton_solve)
from fem.problem import NonlinearProblem, Problem, biaxial_problem
from fem.stepping import (STRATEGIES, LoadProgram, RunResult, StepOptions, controller_state,
                          run_steps, step_summary)
from fem.strategies import StepReason, Strategy

__all__ = [
    "Assembler", "MaterialPoints", "Status", "check_response",
    "DamageParams", "ElasticParams", "DeviatoricDamage", "LinearElastic", "StaircaseParams",
    "StaircaseSoftening", "plane_strain_stiffness", "ELEMENTS", "biaxial_mesh",
    "gauss_point_coordinates", "make_basis", "quadrature", "NewtonOptions", "NewtonResult",
    "NewtonSolver", "NonlinearProblem", "Reason", "StepReason", "Strategy", "linear_solve",
    "newton_solve", "Floor", "measure_floor", "noise_level",
    "Problem", "biaxial_problem", "LoadProgram", "RunResult", "StepOptions", "STRATEGIES",
    "controller_state", "run_steps", "step_summary",
]

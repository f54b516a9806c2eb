"""The extrapolating predictor (``StepOptions(predictor="extrapolate")``): the first
iterate of a step continues the committed path, ``u + (dt/dt_last)(u − u_previous)``.

Oracles: on a linear elastic specimen the path is a straight line, so the guess is the
solution and every step after the second converges at its first iterate (the tangent
predictor needs one correction); a load program that turns is never extrapolated across
the turn; a restart from a controller state continues bit for bit.
"""
import numpy as np
import pytest

from fem import (DamageParams, DeviatoricDamage, ElasticParams, LinearElastic, LoadProgram,
                 NewtonOptions, StepOptions, biaxial_mesh, biaxial_problem, run_steps)
from fem.stepping import _extrapolated

S3 = 20e6
NEWTON = NewtonOptions(rtol=0.0, atol=0.0, stress_tol=1e3, max_iterations=60, rate_window=8)


def specimen(kind="elastic"):  # "elastic", or "<tangent>-damage"
    # rough platens for elasticity; smooth for the softening law, which would localise
    platens = "rough" if kind == "elastic" else "smooth"
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 3, 6), "Q1", S3, platens)
    if kind == "elastic":  # linear elasticity
        material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                                 initial_stress=[-S3, -S3, 0.0])
    else:  # softening seen through its elastic tangent, as Newton sees an REV's
        material = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3, tangent=kind.split("-")[0]),
                                    problem.n_points, initial_stress=[-S3, -S3, 0.0])
    return problem, material


def run(predictor, kind="elastic", targets=(-4e-3,), start=None, observers=()):
    problem, material = specimen(kind)
    if start is not None:
        material.load_state_dict(start[1])
        start = start[0]
    return run_steps(problem, material, LoadProgram(list(targets)),
                     StepOptions(5e-4, 1e-6, 5e-4, predictor=predictor), NEWTON,
                     observers=observers, start=start), material


def test_a_straight_path_is_predicted_exactly():
    tangent, _ = run("tangent")
    extra, _ = run("extrapolate")
    assert tangent.completed and extra.completed
    it_t = [int(r["iterations"]) for r in tangent.steps[1:]]
    it_e = [int(r["iterations"]) for r in extra.steps[1:]]
    assert all(i == 1 for i in it_t), it_t
    assert it_e[0] == 1 and all(i == 0 for i in it_e[1:]), it_e
    for a, b in zip(tangent.steps, extra.steps):
        assert a["top_reaction"] == pytest.approx(b["top_reaction"], rel=1e-9)


def test_a_softening_path_is_the_same_answer_in_fewer_iterations():
    tangent, _ = run("tangent", "elastic-damage", targets=(-6e-3,))
    extra, _ = run("extrapolate", "elastic-damage", targets=(-6e-3,))
    assert tangent.completed and extra.completed
    n_t = sum(int(r["iterations"]) for r in tangent.steps)
    n_e = sum(int(r["iterations"]) for r in extra.steps)
    assert n_e < n_t, (n_e, n_t)
    np.testing.assert_allclose([r["top_reaction"] for r in extra.steps],
                               [r["top_reaction"] for r in tangent.steps], rtol=1e-4)  # stress_tol


def test_no_extrapolation_across_a_turn_of_the_program():
    problem, _ = specimen()
    program = LoadProgram([-1e-3, 0.0])
    u, u_prev = np.ones(problem.assembler.n_dofs), np.zeros(problem.assembler.n_dofs)
    # 0 → −1e-3 at t = 1e-3, then back: a step from t = 1e-3 turns
    assert _extrapolated(problem, program, u, u_prev, 1e-3, 0.5e-3, 1e-4, -0.9e-3) is None
    guess = _extrapolated(problem, program, u, u_prev, 0.8e-3, 0.6e-3, 1e-4, -0.9e-3)
    assert guess is not None
    np.testing.assert_array_equal(guess[problem.dirichlet_dofs],
                                  problem.dirichlet_values(-0.9e-3))
    free = problem.free_dofs
    np.testing.assert_allclose(guess[free], 1.5)  # u + (1e-4 / 2e-4)(u − u_prev)
    assert _extrapolated(problem, program, u, None, 0.8e-3, 0.6e-3, 1e-4, -0.9e-3) is None


def test_a_restart_continues_the_extrapolated_path_bit_for_bit():
    saved = {}

    class Keep:
        def __init__(self, material):
            self.material = material

        def on_commit(self, ctrl):
            if ctrl["step"] == 4:
                saved["start"] = (ctrl, self.material.state_dict())

    problem, material = specimen("elastic-damage")
    keep = Keep(material)
    whole = run_steps(problem, material, LoadProgram([-6e-3]),
                      StepOptions(5e-4, 1e-6, 5e-4, predictor="extrapolate"), NEWTON,
                      observers=[keep])
    assert saved["start"][0]["u_previous"] is not None
    rest, _ = run("extrapolate", "elastic-damage", targets=(-6e-3,), start=saved["start"])
    assert len(rest.steps) == len(whole.steps)
    for a, b in zip(rest.steps, whole.steps):
        assert {k: v for k, v in a.items() if k != "wall_time"} == \
            {k: v for k, v in b.items() if k != "wall_time"}


def test_the_predictor_option_is_checked_with_its_name():
    with pytest.raises(ValueError, match="predictor"):
        StepOptions(1e-3, 1e-6, predictor="secant")

"""Step strategies through a jumping response: strict refuses, floor and carry accept with
honest books (decisions checked against the known jump J), viscous regularises; restart."""
import math

import numpy as np
import pytest
from staircase_cases import S3, STAIRS, WINDOW_LOAD, jump_residual

from fem import (LinearElastic, ElasticParams, LoadProgram, NewtonOptions, Reason, StepReason, StepOptions,
                 noise_level, run_steps, step_summary)
from fem.stepping import controller_state

NEWTON = NewtonOptions(max_iterations=10)
M, C = 6, 8.0  # the default floor_probes and floor_factor
# a single jump crossing the probe line: ‖σ₂‖/‖ΔR‖ in [1/√(6(m−1)), 1/√(3(m−1))] (fem.floor)
FLOOR_RANGE = (C / math.sqrt(6 * (M - 1)), C / math.sqrt(3 * (M - 1)))


class Log:
    def __init__(self):
        self.attempts, self.jumps = [], []

    def on_attempt(self, row):
        self.attempts.append(row)

    def on_step(self, record, state):
        self.jumps.append(state.diagnostics["jumps"].copy())


def one_step(staircase, **step_options):
    """From rest straight into the first no-root window, no cut allowed."""
    problem, material = staircase()
    log = Log()
    inc = abs(WINDOW_LOAD)
    result = run_steps(problem, material, LoadProgram([WINDOW_LOAD]),
                       StepOptions(inc, inc, **step_options), NEWTON, observers=[log])
    return problem, material, result, log


def relative_jump(problem, material):
    """The jump's residual relative to the reference of the stalled iterates."""
    from fem import newton_solve
    r = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), WINDOW_LOAD, NEWTON)
    return jump_residual(problem, material.params) / r.best.reference_norm


def test_the_jump_residual_is_the_boundary_traction_of_J_d(staircase):
    problem, material = staircase()
    p = material.params
    h = 0.1 / 4  # ny = 4 elements over the height
    side = (4 - 1) * h ** 2 + 2 * (h / 2) ** 2  # Σ tributary² of one side's x-DOFs
    analytic = p.jump * p.jump_direction[0] * math.sqrt(2 * side - (h / 2) ** 2)  # corner pinned
    assert jump_residual(problem, p) == pytest.approx(analytic, rel=1e-12)


def test_strict_refuses_and_stops_at_the_jump(staircase):
    problem, material, result, log = one_step(staircase)
    assert not result.completed and "minimum increment" in result.message
    assert result.reason == Reason.DIVERGED_MAX_IT and len(result.steps) == 1
    assert not log.attempts[0]["committed"] and log.attempts[0]["floor_method"] == "none"
    assert result.failed_step_evaluations == log.attempts[-1]["material_evaluations"] == 11
    assert StepOptions(1e-3, 1e-6).strategy == "strict"  # the default


def test_floor_accepts_when_the_cap_allows_and_the_floor_relates_to_J(staircase):
    problem, material = staircase()
    rel_jump = relative_jump(problem, material)
    assert 5e-3 < rel_jump < 2e-2  # the default cap allows it
    problem, material, result, log = one_step(staircase, strategy="floor",
                                              accept_cap=2 * rel_jump)
    assert result.completed
    rec = result.steps[-1]
    r_jump = jump_residual(problem, material.params)
    assert rec["reason"] == "ACCEPTED_AT_FLOOR" and StepReason[rec["reason"]].accepted
    assert not StepReason[rec["reason"]].converged
    assert rec["residual_norm"] == pytest.approx(r_jump, rel=1e-9)  # the best iterate
    assert rec["relative_residual"] == pytest.approx(rel_jump, rel=1e-9)
    assert rec["floor_method"] == f"ecnoise-k2-m{M}"
    lo, hi = FLOOR_RANGE
    assert lo * (1 - 1e-6) <= rec["floor"] / r_jump <= hi * (1 + 1e-6)
    assert rec["residual_norm"] <= rec["floor"]
    assert rec["floor_evaluations"] == M
    assert rec["material_evaluations"] == (rec["iterations"] + 1) + M + 1  # + re-evaluation
    assert log.jumps[-1].min() == log.jumps[-1].max() in (0.0, 1.0)  # a committed side
    summary = step_summary(result.steps)
    assert summary["accepted_steps"] == 1 and summary["converged_steps"] == 0
    assert summary["max_accepted_relative_residual"] == rec["relative_residual"]
    assert summary["floor_evaluations"] == M


def test_floor_refuses_when_the_cap_is_below_the_jump(staircase):
    problem, material = staircase()
    rel_jump = relative_jump(problem, material)
    problem, material, result, log = one_step(staircase, strategy="floor",
                                              accept_cap=0.5 * rel_jump)
    assert not result.completed and result.reason == Reason.DIVERGED_MAX_IT
    assert log.attempts[0]["floor_evaluations"] == 0  # refused before any probe


def test_floor_refuses_when_the_residual_is_above_the_measured_floor(staircase):
    # floor_factor 1: the floor is 0.18–0.26 × the jump, below the stalled residual
    problem, material, result, log = one_step(staircase, strategy="floor", floor_factor=1.0)
    assert not result.completed
    a = log.attempts[0]
    r_jump = jump_residual(problem, material.params)
    assert not a["committed"] and a["floor_evaluations"] == M
    assert FLOOR_RANGE[0] / C * (1 - 1e-6) <= a["floor"] / r_jump <= FLOOR_RANGE[1] / C * (1 + 1e-6)


def test_floor_is_round_off_where_the_probe_line_crosses_no_jump(staircase):
    from fem import NewtonOptions as NO, measure_floor, newton_solve
    problem, material = staircase()
    # an elastic step, stopped after one correction: the line between iterates 0 and 1
    r = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), -5e-4,
                     NO(rtol=1e-300, atol=1e-300, max_iterations=1))
    floor = measure_floor(problem, material, r.best, [(np.zeros(problem.assembler.n_dofs), 0.0)]
                          + r.trail, M, C)
    assert floor.value < 1e-9 * r.best.reference_norm


def test_carry_accepts_under_the_cap_without_a_floor(staircase):
    problem, material = staircase()
    rel_jump = relative_jump(problem, material)
    problem, material, result, log = one_step(staircase, strategy="carry", accept_cap=2 * rel_jump)
    rec = result.steps[-1]
    assert result.completed and rec["reason"] == "ACCEPTED_CARRIED"
    assert rec["floor"] == 0.0 and rec["floor_method"] == "none"
    assert rec["floor_evaluations"] == 0
    problem, material, result, log = one_step(staircase, strategy="carry", accept_cap=0.5 * rel_jump)
    assert not result.completed


def analytic_reaction(load, jumps, params) -> float:
    """Top reaction [N/m] of the homogeneous smooth specimen in equilibrium with n jumps."""
    from fem import plane_strain_stiffness
    Cm = plane_strain_stiffness(params.young_modulus, params.poisson_ratio)
    d = params.jump * np.array(params.jump_direction)
    exx = -(Cm[0, 1] * load + jumps * d[0]) / Cm[0, 0]  # σxx = −σ3
    syy = -S3 + Cm[1, 0] * exx + Cm[1, 1] * load + jumps * d[1]
    return syy * 0.05


@pytest.mark.parametrize("strategy", ["carry", "floor"])
def test_accepted_out_of_balance_does_not_accumulate(staircase, strategy):
    runs = {}
    for inc in (1e-4, 5e-5):
        problem, material = staircase()
        log = Log()
        result = run_steps(problem, material, LoadProgram([-0.004]),
                           StepOptions(inc, 1e-6, inc, strategy=strategy), NEWTON, observers=[log])
        assert result.completed
        runs[inc] = result, log
        recs = result.steps
        assert step_summary(recs)["accepted_steps"] >= 5
        assert all(math.isfinite(v) for r in recs for v in r.values() if isinstance(v, float))
        assert step_summary(recs)["max_accepted_relative_residual"] < 2e-2
        for prev, rec, jumps in zip(recs[1:-1], recs[2:], log.jumps[2:]):
            if StepReason[rec["reason"]].converged:
                # small again after an accepted step; and an exact equilibrium of its jumps:
                # nothing of the out-of-balance force carried before is left over
                assert rec["relative_residual"] < 1e-12
                assert jumps.min() == jumps.max()
                assert rec["top_reaction"] == pytest.approx(
                    analytic_reaction(rec["load"], jumps[0], material.params), rel=1e-12)
        assert log.jumps[-1].max() == STAIRS["max_jumps"]  # through every jump
    (coarse, _), (fine, _) = runs[1e-4], runs[5e-5]
    fine_at = {round(r["load"], 12): r for r in fine.steps}
    shared = [(r, fine_at[round(r["load"], 12)]) for r in coarse.steps[1:] if round(r["load"], 12) in fine_at]
    assert len(shared) == len(coarse.steps) - 1
    both = [(a, b) for a, b in shared if StepReason[a["reason"]].converged and StepReason[b["reason"]].converged]
    assert len(both) > 20
    for a, b in both:  # halving the increments does not make the curve drift
        assert a["top_reaction"] == pytest.approx(b["top_reaction"], rel=1e-12)
    assert coarse.steps[-1]["top_reaction"] == pytest.approx(fine.steps[-1]["top_reaction"], rel=1e-12)


def test_floor_and_carry_change_nothing_where_newton_converges(staircase):
    """Rough platens: this specimen converges at every step; the records are strict's."""
    runs = []
    for strategy in ("strict", "floor", "carry"):
        problem, material = staircase(platens="rough")
        runs.append(run_steps(problem, material, LoadProgram([-0.003]),
                              StepOptions(1e-4, 1e-6, 1e-4, strategy=strategy), NEWTON))
    for other in runs[1:]:
        same_records(other.steps, runs[0].steps)
        assert other.u.tobytes() == runs[0].u.tobytes()
    assert step_summary(runs[0].steps)["converged_steps"] == 30


def test_viscous_regularisation_changes_the_answer_with_eta(staircase):
    """Rough platens: strict converges, so the viscous runs can be compared with it."""
    problem, material = staircase(platens="rough")
    ref = run_steps(problem, material, LoadProgram([-0.004]), StepOptions(1e-4, 1e-6, 1e-4), NEWTON)
    assert ref.completed and step_summary(ref.steps)["accepted_steps"] == 0
    deviation = {}
    for eta in (0.01, 1.0):
        problem, material = staircase(platens="rough")
        result = run_steps(problem, material, LoadProgram([-0.004]),
                           StepOptions(1e-4, 1e-6, 1e-4, strategy="viscous", viscosity=eta), NEWTON)
        assert result.completed
        assert {r["reason"] for r in result.steps[1:]} == {"ACCEPTED_REGULARIZED"}
        assert len(result.steps) == len(ref.steps)
        deviation[eta] = max(abs(a["top_reaction"] / b["top_reaction"] - 1)
                             for a, b in zip(result.steps, ref.steps))
        # the true out-of-balance force (the viscous force) is what the records show
        assert 0 < step_summary(result.steps)["max_accepted_relative_residual"] <= 2e-2
    assert 1e-4 < deviation[0.01] < deviation[1.0] < 5e-2


def test_viscous_does_not_pass_a_no_root_window_at_small_eta(staircase):
    problem, material = staircase()
    result = run_steps(problem, material, LoadProgram([-0.004]),
                       StepOptions(1e-4, 1e-6, 1e-4, strategy="viscous", viscosity=0.1), NEWTON)
    assert not result.completed and result.reason == Reason.DIVERGED_MAX_IT
    assert -1.03e-3 < result.steps[-1]["load"] < -1.0e-3  # stopped at the first threshold


def same_records(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            if k == "wall_time":
                continue
            assert ra[k] == rb[k], k


def test_restart_on_the_floor_path_is_bitwise(staircase):
    steps = StepOptions(1e-4, 1e-6, 1e-4, strategy="floor")
    program = LoadProgram([-0.002])
    problem, material = staircase()
    full = run_steps(problem, material, program, steps, NEWTON)
    first = next(r["step"] for r in full.steps[1:] if r["reason"] == "ACCEPTED_AT_FLOOR")

    class StopAt:
        def on_commit(self, ctrl):
            if ctrl["step"] == first:
                self.ctrl, self.state = ctrl, material.state_dict()
                return "test stop"

    stop = StopAt()
    problem, material = staircase()
    part = run_steps(problem, material, program, steps, NEWTON, [stop])
    assert part.interrupted == "test stop" and part.steps[-1]["reason"] == "ACCEPTED_AT_FLOOR"
    problem, material = staircase()
    material.load_state_dict(stop.state)
    ctrl = controller_state(stop.ctrl["step"], stop.ctrl["time"], stop.ctrl["increment"],
                            StepReason[stop.ctrl["reason"]], stop.ctrl["u"], stop.ctrl["records"])
    rest = run_steps(problem, material, program, steps, NEWTON, start=ctrl)
    assert rest.completed and step_summary(rest.steps)["accepted_steps"] >= 2
    same_records(rest.steps, full.steps)
    assert rest.u.tobytes() == full.u.tobytes()


def test_noise_level_of_a_jump_and_of_independent_noise():
    m, n = 6, 5
    step = np.arange(1.0, n + 1.0)
    line = np.linspace(0, 1, m + 1)[:, None] * np.ones(n) * 3.0  # a linear trend: no noise
    for j0, q in ((3, 2), (1, 1), (m, 1)):  # jump between points j0 − 1 and j0
        values = line + (np.arange(m + 1) >= j0)[:, None] * step
        sigma, k = noise_level(values)
        assert k == 2
        assert sigma == pytest.approx(np.linalg.norm(step) * math.sqrt(q / (6 * (m - 1))), rel=1e-12)
    rng = np.random.default_rng(0)
    trend = np.linspace(0, 1, m + 1)[:, None] * rng.normal(size=400)
    sigma, k = noise_level(trend + rng.normal(scale=0.1, size=(m + 1, 400)))
    assert k == 2 and sigma == pytest.approx(0.1 * math.sqrt(400), rel=0.1)  # ‖σ‖ = √n σ


@pytest.mark.parametrize("kwargs, name", [
    ({"strategy": "lenient"}, "strategy"),
    ({"accept_cap": 0.0}, "accept_cap"),
    ({"accept_cap": 1.5}, "accept_cap"),
    ({"floor_factor": 0.0}, "floor_factor"),
    ({"floor_probes": 3}, "floor_probes"),
    ({"viscosity": -1.0, "strategy": "viscous"}, "viscosity"),
    ({"viscosity": 0.1}, "viscosity"),  # only with strategy 'viscous'
    ({"strategy": "viscous"}, "viscosity"),  # which needs viscosity > 0
])
def test_strategy_options_are_checked_with_the_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        StepOptions(1e-3, 1e-6, **kwargs)


def test_viscous_needs_the_initial_tangent(staircase):
    problem, _ = staircase()

    class NoInitialTangent(LinearElastic):
        initial_tangent = None

    material = NoInitialTangent(ElasticParams(1e9, 0.25), problem.n_points,
                                initial_stress=[-S3, -S3, 0.0])
    with pytest.raises(ValueError, match="initial_tangent"):
        run_steps(problem, material, LoadProgram([-1e-3]),
                  StepOptions(1e-4, 1e-6, strategy="viscous", viscosity=0.1))


def test_relative_residual_of_gauss_point_noise_grows_as_one_over_root_h():
    """Why the cases' accept_cap scales with the mesh: the same independent stress noise at
    every Gauss point (an REV avalanche per point, of a given size) gives a relative
    residual that grows as 1/√h — the free-DOF norm of the noise forces is independent of
    h, the reference (the norm of the nodal reactions) shrinks as √h. Measured: 8.4e-3,
    1.26e-2, 1.67e-2, 2.41e-2 on 2×4 … 16×32 for 1 % noise at σ3 = 20 MPa."""
    from fem import biaxial_mesh, biaxial_problem
    rel = []
    for n in (2, 4, 8, 16):
        problem = biaxial_problem(biaxial_mesh(0.05, 0.1, n, 2 * n), "Q1", 20e6, "rough")
        asm, rng = problem.assembler, np.random.default_rng(0)
        stress = np.tile([-20e6, -26e6, 0.0], (problem.n_points, 1))
        f0 = asm.internal_force(stress)
        r0 = f0 - problem.external_force
        reference = np.sqrt(np.sum(problem.external_force[problem.free_dofs] ** 2)
                            + np.sum(r0[problem.dirichlet_dofs] ** 2))
        noise = [np.linalg.norm((asm.internal_force(stress + 0.2e6 * rng.normal(
            size=stress.shape)) - f0)[problem.free_dofs]) for _ in range(30)]
        rel.append(np.mean(noise) / reference)
    ratios = np.array(rel[1:]) / np.array(rel[:-1])  # h halves at each
    np.testing.assert_allclose(ratios, np.sqrt(2), rtol=0.12)
    assert rel[2] / rel[0] == pytest.approx(2.0, rel=0.15)  # 2×4 → 8×16: twice

"""Past the peak: iterate while it converges, accept only with a certificate.

Strategy "certified" (fem.stepping._certify) with the rate test (fem.newton, rate_window)
and the stress-equivalent tolerance. Each test below fails for the measured-floor
acceptance it replaces (the floor strategy accepts the first three; see issue 30):

- a staircase whose tangent is ×30 at half the points converges (no acceptance);
- a response biased by how often it was called is refused (not repeatable);
- a smooth softening law whose tangent is its elastic stiffness completes, every step
  converged, where the old budget (15 iterations, stagnation after 3) stops;
- a jump above the stress cap is refused, and the run stops;
- an honest no-root window is certified, after a cut, with the jump it reports equal to
  the analytic one.
"""
import numpy as np
import pytest
from staircase_cases import S3, STAIRS, make_staircase

from fem import (DamageParams, DeviatoricDamage, LoadProgram, NewtonOptions, Reason, StepReason,
                 StepOptions, biaxial_mesh, biaxial_problem, run_steps, step_summary)
from fem.newton import stopped_converging, secant_corrected

NEW = dict(rtol=0.0, atol=0.0, stress_tol=1e3, max_iterations=60, rate_window=8,
           rate_stop=0.98)
OLD = dict(rtol=5e-4, atol=100.0, max_iterations=15, stagnation_iterations=3)


class Log:
    def __init__(self):
        self.attempts = []

    def on_attempt(self, row):
        self.attempts.append(row)


class ScaledTangent:
    """A law whose reported tangent is ``factor`` × its own at every other Gauss point."""

    def __init__(self, inner, factor):
        self.inner, self.n_points = inner, inner.n_points
        self.scale = np.where(np.arange(self.n_points) % 2 == 0, factor, 1.0)[:, None, None]
        self.suggested_step_factor = 1.0

    def evaluate(self, strain):
        stress, c, status, diag = self.inner.evaluate(strain)
        return stress, self.scale * c, status, diag

    def commit(self):
        self.inner.commit()


class CallBias(ScaledTangent):
    """σ + (−1)^calls · b: a deterministic bias that alternates with the evaluation count."""

    def __init__(self, inner, bias):
        super().__init__(inner, 1.0)
        self.bias, self.calls = bias, 0

    def evaluate(self, strain):
        stress, c, status, diag = self.inner.evaluate(strain)
        self.calls += 1
        return stress + (-1.0) ** self.calls * self.bias, c, status, diag


def staircase_run(material_wrap=None, target=-1.6e-3, platens="smooth", newton=NEW, **steps):
    problem, material = make_staircase(platens=platens)
    if material_wrap is not None:
        material = material_wrap(material)
    log = Log()
    options = dict(initial_increment=2e-4, min_increment=1e-6, max_increment=4e-4,
                   strategy="certified")
    options.update(steps)
    result = run_steps(problem, material, LoadProgram([target]), StepOptions(**options),
                       NewtonOptions(**newton), observers=[log])
    return problem, result, log


def test_the_rate_test_lets_linear_convergence_run_and_stops_a_creep():
    linear = list(1e6 * 0.92 ** np.arange(20))
    assert not any(stopped_converging(linear[:k], 8, 0.98) for k in range(1, 21))
    creep = list(1e6 * 0.995 ** np.arange(20))
    assert stopped_converging(creep, 8, 0.98) and not stopped_converging(creep[:8], 8, 0.98)
    cycle = [1e6, 5e5] + [4e5, 6e5] * 5  # a cycle: no new best over the window
    assert stopped_converging(cycle, 8, 0.98)


def test_the_secant_correction_reproduces_the_secant_and_keeps_the_rest():
    rng = np.random.default_rng(3)
    c = rng.normal(size=(5, 3, 3))
    eps0, eps = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    sig0, sig = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    eps[4] = eps0[4]  # a point that did not move keeps its tangent
    out = secant_corrected(c, eps, sig, eps0, sig0)
    d = eps - eps0
    np.testing.assert_allclose(np.einsum("gab,gb->ga", out[:4], d[:4]), (sig - sig0)[:4],
                               rtol=1e-12, atol=1e-12)
    v = np.cross(d[:4], rng.normal(size=(4, 3)))  # ⟂ Δε
    np.testing.assert_allclose(np.einsum("gab,gb->ga", out[:4], v),
                               np.einsum("gab,gb->ga", c[:4], v), rtol=1e-12, atol=1e-12)
    assert np.array_equal(out[4], c[4])


def test_a_tangent_thirty_times_too_stiff_converges_and_is_not_accepted():
    """Rough platens, tangent ×30 at half the points: the floor strategy accepted it at
    9.6× rtol; with the rate test and 60 iterations Newton converges."""
    _, result, log = staircase_run(lambda m: ScaledTangent(m, 30.0), target=-0.9e-3,
                                   platens="rough")
    s = step_summary(result.steps)
    assert result.completed, result.message
    assert s["converged_steps"] == s["steps"] and s["accepted_steps"] == 0, s
    assert max(int(r["iterations"]) for r in result.steps[1:]) > 15  # the old budget's


def test_a_bias_that_depends_on_the_call_count_is_refused():
    bias = np.array([0.05e6, 0.0, 0.0])  # lateral: uniform σyy would only load the platen
    _, result, log = staircase_run(lambda m: CallBias(m, bias), target=-0.6e-3, accept_cap=1.0)
    certified = [a for a in log.attempts if a["certificate"] != "none"]
    assert certified and all(a["certificate"] == "refused-not-repeatable" for a in certified)
    assert step_summary(result.steps)["accepted_steps"] == 0
    assert not result.completed


def softening(tangent):
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 4, 8), "Q1", S3, "smooth")
    material = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3, tangent=tangent),
                                problem.n_points, initial_stress=[-S3, -S3, 0.0])
    return problem, material


@pytest.mark.parametrize("secant", ["none", "increment", "iterate"])
def test_smooth_softening_with_an_elastic_tangent_converges_every_step(secant):
    program, steps = LoadProgram([-0.01]), StepOptions(5e-4, 1e-6, 2e-3, strategy="certified")
    problem, material = softening("elastic")
    result = run_steps(problem, material, program, steps,
                       NewtonOptions(**NEW, secant=secant))
    s = step_summary(result.steps)
    assert result.completed and s["accepted_steps"] == 0, result.message
    reactions = [-r["top_reaction"] for r in result.steps]
    assert reactions[-1] < 0.95 * max(reactions)  # it did soften
    problem, material = softening("consistent")  # the same answer as the exact tangent
    exact = run_steps(problem, material, LoadProgram([-0.01]), StepOptions(5e-4, 1e-6, 2e-3),
                      NewtonOptions(rtol=1e-10, atol=0.0, max_iterations=30))
    assert reactions[-1] == pytest.approx(-exact.steps[-1]["top_reaction"], rel=1e-3)


def test_the_secant_correction_saves_iterations_on_a_blind_tangent():
    iterations = {}
    for secant in ("none", "increment", "iterate"):
        problem, material = softening("elastic")
        result = run_steps(problem, material, LoadProgram([-0.01]),
                           StepOptions(5e-4, 1e-6, 2e-3, strategy="certified"),
                           NewtonOptions(**NEW, secant=secant))
        assert result.completed and step_summary(result.steps)["accepted_steps"] == 0
        iterations[secant] = sum(int(r["iterations"]) for r in result.steps)
    # measured: 79 / 41 / 20
    assert iterations["increment"] < 0.7 * iterations["none"], iterations
    assert iterations["iterate"] < 0.7 * iterations["none"], iterations


def test_a_blind_and_wrong_tangent_is_never_certified_and_the_iterate_secant_converges():
    """Elastic tangent (blind to the softening) ×10 at half the points: no root is ever
    missing, so nothing may be certified; the old budget (15 iterations, stagnation after
    3) and plain Newton with the rate test stop at the minimum increment, the per-point
    secant between iterates completes every step converged (measured: 26 iterations)."""
    def blind():
        problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 4, 8), "Q1", S3, "smooth")
        inner = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3, tangent="elastic"),
                                 problem.n_points, initial_stress=[-S3, -S3, 0.0])
        return problem, ScaledTangent(inner, 10.0)
    program, tol = LoadProgram([-0.01]), dict(stress_tol=1e3, rtol=0.0, atol=0.0)
    runs = {}
    for name, strategy, newton in (
            ("old", "floor", dict(tol, max_iterations=15, stagnation_iterations=3)),
            ("none", "certified", dict(NEW)), ("increment", "certified", dict(NEW, secant="increment")),
            ("iterate", "certified", dict(NEW, secant="iterate"))):
        problem, material = blind()
        runs[name] = run_steps(problem, material, program,
                               StepOptions(5e-4, 1e-6, 2e-3, strategy=strategy),
                               NewtonOptions(**newton))
    for name in ("none", "increment", "iterate"):
        assert step_summary(runs[name].steps)["accepted_steps"] == 0, name
    assert not runs["old"].completed and not runs["none"].completed
    assert runs["iterate"].completed, runs["iterate"].message
    assert sum(int(r["iterations"]) for r in runs["iterate"].steps) < 60


def jump_stress(problem, params):
    d = params.jump * np.array(params.jump_direction)
    return problem.stress_residual(problem.assembler.internal_force(
        np.tile(d, (problem.n_points, 1))))


def test_an_honest_no_root_window_is_certified_after_a_cut_with_its_jump():
    problem, result, log = staircase_run(target=-3e-3)
    s = step_summary(result.steps)
    assert result.completed, result.message
    accepted = [r for r in result.steps[1:] if r["reason"] == "ACCEPTED_CERTIFIED"]
    assert accepted and s["accepted_steps"] == len(accepted)
    steps = StepOptions(2e-4, 1e-6, 4e-4, strategy="certified")
    analytic = jump_stress(problem, make_staircase()[1].params)
    for r in accepted:
        assert r["cuts"] >= 1 and r["certificate"] == "located-jump"
        increment = r["time"] - result.steps[r["step"] - 1]["time"]
        assert increment <= steps.acceptance_increment * (1 + 1e-9)
        # a homogeneous specimen: every point jumps once, the residual is the jump's
        # located to within the smooth change left over the last bisected segment, which
        # the stopping rule (j_k ≥ 0.8 j_(k-1)) bounds by J/3
        assert analytic * (1 - 1e-6) <= r["jump_stress"] <= analytic * 4 / 3
        assert r["stress_residual"] <= 2.0 * r["jump_stress"]
        assert r["repeat_stress"] == r["stress_residual"]
        assert r["certificate_evaluations"] >= 5  # end, 2 bisections, 2 repeats
    refused = [a for a in log.attempts if not a["committed"]]
    assert refused  # a larger increment was tried first


def test_a_jump_above_the_stress_cap_is_refused():
    problem, material = make_staircase()
    cap = 0.5 * jump_stress(problem, material.params)
    _, result, log = staircase_run(target=-3e-3, accept_stress_cap=cap)
    assert not result.completed and step_summary(result.steps)["accepted_steps"] == 0
    assert any(a["certificate"] == "refused-above-cap" for a in log.attempts)


def test_certified_changes_nothing_where_newton_converges():
    a = staircase_run(target=-0.9e-3)[1]
    b = staircase_run(target=-0.9e-3, strategy="strict")[1]
    assert [r["top_reaction"] for r in a.steps] == [r["top_reaction"] for r in b.steps]
    assert all(StepReason[r["reason"]].converged for r in a.steps[1:])


@pytest.mark.parametrize("kwargs, name", [
    (dict(certify_factor=0.0), "certify_factor"), (dict(accept_stress_cap=-1.0),
                                                    "accept_stress_cap")])
def test_certificate_options_are_checked_with_the_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        StepOptions(1e-3, 1e-6, strategy="certified", **kwargs)


@pytest.mark.parametrize("kwargs, name", [
    (dict(rate_window=-1), "rate_window"), (dict(rate_stop=1.5), "rate_stop"),
    (dict(secant="broyden"), "secant"), (dict(stress_tol=-1.0), "stress_tol")])
def test_newton_options_are_checked_with_the_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        NewtonOptions(**kwargs)

"""Fast tests of fem/'s acceptance rules that a loosened rule fails (bench.mutation_fem).

Oracle: the residual sequence of the same Newton solve run to a far tighter tolerance —
the tolerance under test is placed inside it, so a rule loosened by a factor 3 stops at
an earlier iterate than the rule itself."""
import numpy as np
import pytest

from fem import (DamageParams, DeviatoricDamage, NewtonOptions, biaxial_mesh, biaxial_problem,
                 newton_solve)

S3 = 20e6


def damaged_specimen():
    """Rough platens, loaded into damage and committed at -1.5e-3 (tests/fem/test_newton)."""
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 4, 8), "Q1", S3, "rough")
    material = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3, tangent="elastic"),
                                problem.n_points, initial_stress=[-S3, -S3, 0.0])
    first = newton_solve(problem, material, np.zeros(problem.assembler.n_dofs), -1.5e-3,
                         NewtonOptions(max_iterations=100))
    assert first.converged
    material.commit()
    return problem, material, first.state.u


def test_rtol_stops_at_the_first_iterate_below_it_and_not_before():
    """Newton with the elastic tangent contracts linearly (ratio ~0.46): rtol is put just
    above the relative residual of iterate j + 1 of the tight solve, so that iterate j is
    above rtol but below 3 rtol. The solve at rtol must stop at the first iterate
    below rtol (j + 1 or later), with the same iterates as the tight one up to there."""
    problem, material, u = damaged_specimen()
    tight = newton_solve(problem, material, u, -2.0e-3,
                         NewtonOptions(rtol=1e-13, max_iterations=200))
    assert tight.converged
    r = np.array([row["relative_residual"] for row in tight.history])
    j = 6
    rtol = r[j + 1] * (1 + 1e-9)  # iterate j + 1 is the first below it
    assert rtol < r[j] <= 2.9 * rtol  # iterate j in (rtol, 3 rtol]
    first_below = 1 + int(np.flatnonzero(r[1:] <= rtol)[0])  # row 0: before the load
    result = newton_solve(problem, material, u, -2.0e-3,
                          NewtonOptions(rtol=rtol, max_iterations=200))
    assert result.converged and result.reason.name == "CONVERGED_RTOL"
    got = np.array([row["relative_residual"] for row in result.history])
    assert len(got) == first_below + 1, (len(got), first_below)
    np.testing.assert_array_equal(got, r[:first_below + 1])
    assert got[-1] <= rtol < got[-2]


def test_floor_commits_only_a_state_that_passes_the_floor_and_the_cap_itself(staircase):
    """The state a floor strategy commits is the best iterate evaluated once more; a
    response that changes when called again (a DEM REV re-run, here the staircase with
    its re-evaluation shifted by 2 jumps at alternate Gauss points) must not be committed
    on the strength of the first evaluation: whatever is committed has its own residual at
    or below the floor and the cap (the books of the record)."""
    from staircase_cases import WINDOW_LOAD

    from fem import LoadProgram, StepOptions, run_steps

    def run(shift_call=None):
        problem, material = staircase()
        inc = abs(WINDOW_LOAD)
        evaluate, calls = material.evaluate, [0]

        def changing(strain, *args, **kwargs):
            out = evaluate(strain, *args, **kwargs)
            calls[0] += 1
            if calls[0] == shift_call:
                stress = np.array(out[0], copy=True)
                stress[::2] += 2 * material.params.jump
                out = (stress, *out[1:])
            return out
        material.evaluate = changing
        result = run_steps(problem, material, LoadProgram([WINDOW_LOAD]),
                           StepOptions(inc, inc, strategy="floor", accept_cap=0.05),
                           NewtonOptions(max_iterations=10))
        return result

    plain = run()
    rec = plain.steps[-1]
    assert plain.completed and rec["reason"] == "ACCEPTED_AT_FLOOR"
    last = 1 + int(rec["material_evaluations"])  # step 0's, then the step's: the re-evaluation
    changed = run(shift_call=last)
    for r in changed.steps[1:]:
        if r["reason"] == "ACCEPTED_AT_FLOOR":
            assert r["residual_norm"] <= r["floor"], r
            assert r["relative_residual"] <= 0.05, r
    assert not changed.completed  # refused (no smaller increment allowed)


def test_carry_commits_only_a_state_whose_own_residual_is_under_the_cap(staircase):
    """As above for "carry" (no floor: the cap alone): the re-evaluated state is shifted
    above the cap, the step is refused; whatever is committed is under the cap."""
    from staircase_cases import WINDOW_LOAD

    from fem import LoadProgram, StepOptions, run_steps

    def run(cap, shift_call=None):
        problem, material = staircase()
        inc = abs(WINDOW_LOAD)
        evaluate, calls = material.evaluate, [0]

        def changing(strain, *args, **kwargs):
            out = evaluate(strain, *args, **kwargs)
            calls[0] += 1
            if calls[0] == shift_call:
                stress = np.array(out[0], copy=True)
                stress[::2] += 2 * material.params.jump
                out = (stress, *out[1:])
            return out
        material.evaluate = changing
        return run_steps(problem, material, LoadProgram([WINDOW_LOAD]),
                         StepOptions(inc, inc, strategy="carry", accept_cap=cap),
                         NewtonOptions(max_iterations=10))

    plain = run(0.05)
    rec = plain.steps[-1]
    assert plain.completed and rec["reason"] == "ACCEPTED_CARRIED"
    cap = 1.5 * rec["relative_residual"]
    assert run(cap).completed  # the cap alone lets the unchanged response through
    last = 1 + int(rec["material_evaluations"])
    changed = run(cap, shift_call=last)
    for r in changed.steps[1:]:
        if r["reason"] == "ACCEPTED_CARRIED":
            assert r["relative_residual"] <= cap, r
    assert not changed.completed


def test_floor_accepts_only_at_increments_up_to_accept_max_increment(staircase):
    """The stalled attempt of the no-root window is accepted with accept_max_increment at
    its increment, refused with it at a fifth of that (and no cut allowed)."""
    from staircase_cases import WINDOW_LOAD

    from fem import LoadProgram, StepOptions, run_steps
    inc = abs(WINDOW_LOAD)
    for largest, accepted in ((inc, True), (0.2 * inc, False)):
        problem, material = staircase()
        result = run_steps(problem, material, LoadProgram([WINDOW_LOAD]),
                           StepOptions(inc, inc, strategy="floor", accept_cap=0.05,
                                       accept_max_increment=largest),
                           NewtonOptions(max_iterations=10))
        assert result.completed is accepted, largest
        assert any(r["reason"] == "ACCEPTED_AT_FLOOR" for r in result.steps) is accepted


def test_certified_refuses_a_residual_above_certify_factor_times_the_jump():
    """The honest no-root window is certified (test_certified), its residual s and jump j
    recorded; with certify_factor at half of s / j it is refused."""
    from test_certified import staircase_run
    _, result, _ = staircase_run(target=-3e-3)
    accepted = [r for r in result.steps[1:] if r["reason"] == "ACCEPTED_CERTIFIED"]
    assert result.completed and accepted
    factor = 0.5 * min(r["stress_residual"] / r["jump_stress"] for r in accepted)
    _, strict, log = staircase_run(target=-3e-3, certify_factor=factor)
    assert not any(r["reason"] == "ACCEPTED_CERTIFIED" for r in strict.steps)
    assert any(a["certificate"] == "refused-no-jump" for a in log.attempts)


def ecnoise_sigmas(values):
    """Moré & Wild's estimates σ_k = sqrt(γ_k mean ‖Δ^k‖²), γ_k = (k!)²/(2k)!, k = 1..m."""
    from math import factorial
    out, table = [], np.asarray(values, float)
    for k in range(1, len(values)):
        table = np.diff(table, axis=0)
        gamma = factorial(k) ** 2 / factorial(2 * k)
        out.append(np.sqrt(gamma * np.mean(np.sum(table ** 2, axis=1))))
    return out


def test_noise_level_finds_no_order_when_the_estimates_disagree_by_more_than_four():
    """A quartic trend plus a small independent noise: the low orders carry the trend,
    the high ones the noise; with the noise set so that every trio of successive
    estimates spans a factor 4.5-35 (the oracle: the estimates computed here), no order
    agrees within ECnoise's factor 4: k = 0 (the floor then refuses: fem.floor)."""
    from fem import noise_level
    m = 6
    t = np.linspace(0.0, 1.0, m + 1)[:, None]
    rng = np.random.default_rng(0)
    noise = rng.normal(size=(m + 1, 50))
    for scale in 10.0 ** (-np.arange(0, 40) / 8):
        values = t ** 4 * np.ones(50) + scale * noise
        s = ecnoise_sigmas(values)
        trios = [max(s[k - 1:k + 2]) / min(s[k - 1:k + 2]) for k in range(2, m - 1)]
        if all(4.5 < q < 35 for q in trios):
            break
    else:
        pytest.fail("no scale gives trios spanning 4.5-35")
    sigma, k = noise_level(values)
    assert k == 0 and sigma == pytest.approx(min(s[1:]), rel=1e-12)


def test_certified_refuses_an_attempt_still_converging_when_its_budget_ran_out():
    """Smooth softening with the elastic tangent converges linearly; with 6 iterations an
    eligible attempt (after a cut) ends its budget still converging: the rate test refuses
    it at once ("refused-still-converging", no certificate evaluation), nothing is
    certified."""
    from test_certified import NEW, Log, softening

    from fem import LoadProgram, StepOptions, run_steps
    problem, material = softening("elastic")
    log = Log()
    result = run_steps(problem, material, LoadProgram([-4e-3]),
                       StepOptions(5e-4, 1e-5, 2e-3, strategy="certified"),
                       NewtonOptions(**{**NEW, "max_iterations": 6}), observers=[log])
    still = [a for a in log.attempts if a["certificate"] == "refused-still-converging"]
    assert still, [a["certificate"] for a in log.attempts]
    assert all(a["certificate_evaluations"] == 0 for a in still)
    assert not any(r["reason"] == "ACCEPTED_CERTIFIED" for r in result.steps)


def test_newton_stops_with_diverged_rate_where_the_best_residual_contracts_too_little():
    """The elastic tangent's linear contraction (~0.46 per iterate) counts as stopped
    against rate_stop = 0.3 over a window of 3: Newton stops with DIVERGED_RATE at the
    first iterate where (b_k / b_(k-3))^(1/3) >= 0.3 in the tight solve's residuals."""
    problem, material, u = damaged_specimen()
    tight = newton_solve(problem, material, u, -2.0e-3,
                         NewtonOptions(rtol=1e-13, max_iterations=200))
    merits = [row["residual_norm"] for row in tight.history[1:]]  # row 0: before the load
    best = np.minimum.accumulate(merits)
    k = next(i for i in range(3, len(best)) if (best[i] / best[i - 3]) ** (1 / 3) >= 0.3)
    result = newton_solve(problem, material, u, -2.0e-3,
                          NewtonOptions(rtol=1e-13, max_iterations=200, rate_window=3,
                                        rate_stop=0.3))
    assert result.reason.name == "DIVERGED_RATE"
    assert len(result.history) - 1 == k + 1, (len(result.history), k)

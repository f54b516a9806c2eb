"""Residual-only evaluations and modified Newton (``tangent_every``), on analytic materials.

A material that offers ``form_tangent`` (the REVs) is evaluated without its tangent and
has it formed only where Newton assembles a stiffness: the records must be bitwise those
of the plain material with full Newton, the NaN tangent of a residual-only evaluation
must never be assembled, and modified Newton must reach the full-Newton solution with
the number of tangent formations that K says.
"""
import math

import numpy as np
import pytest

from fem import (DamageParams, DeviatoricDamage, ElasticParams, LinearElastic, LoadProgram,
                 NewtonOptions, StepOptions, biaxial_mesh, biaxial_problem, newton_solve,
                 run_steps)
from fem.newton import assemble_stiffness as _stiffness, evaluate_state, form_tangent

S3 = 20e6


class Lazy:
    """A material with ``form_tangent``: what the REVs do, around an analytic law.

    ``evaluate(strain, tangent=False)`` returns a NaN tangent; ``form_tangent()`` the
    tangent of the last evaluation. Counts both kinds of call."""

    def __init__(self, inner):
        self.inner = inner
        self.n_points = inner.n_points
        self.suggested_step_factor = 1.0
        self.evaluations = 0
        self.residual_only = 0
        self.formed = 0
        self._last = None

    def evaluate(self, strain, tangent=True):
        stress, c, status, diag = self.inner.evaluate(strain)
        self.evaluations += 1
        self._last = c
        if not tangent:
            self.residual_only += 1
            c = np.full_like(c, np.nan)
        return stress, c, status, diag

    def form_tangent(self):
        self.formed += 1
        return self._last.copy(), np.zeros(self.n_points, np.int64), {}

    def commit(self):
        self.inner.commit()

    def state_dict(self):
        return self.inner.state_dict()

    def load_state_dict(self, state):
        self.inner.load_state_dict(state)

    def initial_stress(self):
        return self.inner.initial_stress()

    def initial_tangent(self):
        return self.inner.initial_tangent()


def specimen(kind, nx=3, ny=6, platens="rough"):
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, nx, ny), "Q1", S3, platens)
    if kind == "elastic":
        material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                                 initial_stress=[-S3, -S3, 0.0])
    else:
        material = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3), problem.n_points,
                                    initial_stress=[-S3, -S3, 0.0])
    return problem, material


class Rows:
    def __init__(self):
        self.newton, self.steps, self.attempts = [], [], []

    def on_iteration(self, row):
        self.newton.append(row)

    def on_step(self, record, state):
        self.steps.append(record)

    def on_attempt(self, record):
        self.attempts.append(record)


TIMING = ("wall_time", "t_material", "t_assembly_solve")


def untimed(rows, *drop):
    return [{k: v for k, v in r.items() if k not in TIMING + drop} for r in rows]


def run(kind, every=1, lazy=False, target=-0.0024, line_search=False, **steps):
    problem, material = specimen(kind)
    if lazy:
        material = Lazy(material)
    rows = Rows()
    result = run_steps(problem, material, LoadProgram([target]),
                       StepOptions(**{"initial_increment": 1e-3, "min_increment": 1e-6,
                                      "max_increment": 1e-3, **steps}),
                       NewtonOptions(rtol=1e-10, max_iterations=60, tangent_every=every,
                                     line_search=line_search),
                       observers=[rows])
    assert result.completed, result.message
    return result, rows, material


@pytest.mark.parametrize("line_search", [False, True])
def test_residual_only_evaluations_change_no_bit_of_full_newton(line_search):
    # through the peak with rough platens: cut attempts, long solves
    plain, rows, _ = run("softening", line_search=line_search, target=-0.006)
    lazy, lazy_rows, material = run("softening", lazy=True, line_search=line_search,
                                    target=-0.006)
    for a, b in ((rows.newton, lazy_rows.newton), (rows.steps, lazy_rows.steps),
                 (rows.attempts, lazy_rows.attempts)):
        # tangent_formations aside: the plain material's committed state has its tangent
        assert untimed(a, "tangent_formations") == untimed(b, "tangent_formations")
    np.testing.assert_array_equal(plain.u, lazy.u)
    assert sum(r["cuts"] for r in lazy_rows.steps) > 0  # cut attempts are in the test
    # every evaluation is residual-only; a tangent is formed per correction (Newton's, in
    # every attempt) and per committed state — never for the initial state, a probe or
    # the last iterate of an attempt
    assert material.residual_only == material.evaluations
    corrections = sum(not np.isnan(r["increment_norm"]) for r in lazy_rows.newton)
    assert all(r["tangent_formed"] == (not np.isnan(r["increment_norm"]))
               for r in lazy_rows.newton)
    assert material.formed == corrections + len(lazy_rows.steps) - 1
    assert material.formed == sum(r["tangent_formations"] for r in lazy_rows.steps)
    assert material.evaluations == 1 + sum(r["material_evaluations"] for r in lazy_rows.steps[1:])


def test_a_residual_only_state_has_a_nan_tangent_that_is_never_assembled():
    problem, material = specimen("elastic")
    material = Lazy(material)
    u = np.zeros(problem.assembler.n_dofs)
    state = evaluate_state(problem, material, u, tangent=False)
    assert not state.tangent_formed and np.all(np.isnan(state.tangent)) and state.finite
    with pytest.raises(RuntimeError, match="not formed"):
        _stiffness(problem, state)
    form_tangent(material, state)
    assert state.tangent_formed and np.all(np.isfinite(state.tangent)) and material.formed == 1
    _stiffness(problem, state)
    # a material without form_tangent is evaluated with its tangent whatever is asked
    plain = evaluate_state(problem, specimen("elastic")[1], u, tangent=False)
    assert plain.tangent_formed and np.all(np.isfinite(plain.tangent))


@pytest.mark.parametrize("kind", ["elastic", "softening"])
@pytest.mark.parametrize("every", [2, 3, 0])
def test_modified_newton_reaches_the_full_newton_solution(kind, every):
    full, full_rows, _ = run(kind)  # into damage (softening), no cut: the same steps
    modified, rows, material = run(kind, every, lazy=True)
    assert [r["load"] for r in rows.steps] == [r["load"] for r in full_rows.steps]
    scale = np.abs(full.u).max()
    np.testing.assert_allclose(modified.u, full.u, rtol=0, atol=1e-7 * scale)
    reactions = [r["top_reaction"] for r in rows.steps]
    np.testing.assert_allclose(reactions, [r["top_reaction"] for r in full_rows.steps],
                               rtol=1e-6)
    iterations = sum(r["iterations"] for r in rows.steps[1:])
    full_iterations = sum(r["iterations"] for r in full_rows.steps[1:])
    assert iterations >= full_iterations  # the penalty, never a gain
    if kind == "softening":
        assert iterations > full_iterations  # nonlinear: reuse costs iterations


@pytest.mark.parametrize("every", [1, 2, 3, 0])
def test_tangents_are_formed_where_tangent_every_says(every):
    _, rows, material = run("softening", every, lazy=True)
    by_solve = {}
    for r in rows.newton:
        by_solve.setdefault((r["step"], r["attempt"]), []).append(r)
    assert any(len(solve) >= 4 for solve in by_solve.values())  # long enough to show K
    newton_formations = 0
    for solve in by_solve.values():
        formed = [r["tangent_formed"] for r in solve]
        corrections = len(solve) - 1
        assert formed[-1] is False  # the last iterate: no correction, no tangent
        expect = [k == 0 if every == 0 else k % every == 0 for k in range(corrections)]
        assert formed[:-1] == expect
        assert sum(formed) == (1 if every == 0 else math.ceil(corrections / every))
        newton_formations += sum(formed)
    commits = len(rows.steps) - 1
    assert material.formed == newton_formations + commits
    assert sum(r["tangent_formations"] for r in rows.steps) == material.formed


def test_the_reused_stiffness_does_not_outlive_a_solve():
    """Two solves from the same committed state give the same bits: nothing of the first
    one's stiffness reaches the second (the restart property of a checkpoint)."""
    problem, material = specimen("softening")
    material = Lazy(material)
    u = np.zeros(problem.assembler.n_dofs)
    options = NewtonOptions(rtol=1e-10, max_iterations=60, tangent_every=0)
    first = newton_solve(problem, material, u, -2e-3, options)
    newton_solve(problem, material, u, -1e-3, options)  # a different solve in between
    again = newton_solve(problem, material, u, -2e-3, options)
    assert first.converged and again.converged
    np.testing.assert_array_equal(first.state.u, again.state.u)
    assert [r["residual_norm"] for r in first.history] == \
        [r["residual_norm"] for r in again.history]
    assert first.tangents == again.tangents == 1


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_a_bad_tangent_every_is_refused(bad):
    with pytest.raises(ValueError, match="tangent_every"):
        NewtonOptions(tangent_every=bad)

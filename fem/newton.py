"""Newton–Raphson for one load increment, with a reason code instead of a bool.

Residual ``R(u) = f_int(u) − f_ext`` on the free DOFs. Stated reference for the relative
tolerance: ``‖[f_ext on free DOFs, f_int − f_ext on constrained DOFs]‖₂`` at the current
iterate, i.e. the norm of the external plus reaction forces (nonzero whenever anything
loads the body, including a pre-stressed specimen at rest).

Convergence, checked once the prescribed displacements are imposed (after the first
correction, or at once if they do not change):
``‖R_free‖ ≤ atol`` → CONVERGED_ATOL; ``‖R_free‖ ≤ rtol · reference`` → CONVERGED_RTOL;
``‖δu_free‖ ≤ stol · ‖u_free‖`` *and* ``‖R_free‖ ≤ stol_rtol · reference`` →
CONVERGED_STOL. (A step test alone says only that the iterates stopped moving — which an
iteration stalled on a jumping material response also does — and measured against the
whole ``‖u‖`` it is met by any small correction once the prescribed platen displacement
dominates; so it needs the free DOFs and a residual bound of its own.) Divergence:
non-finite residual or material response → DIVERGED_NAN; a Gauss point with nonzero
status → DIVERGED_MATERIAL_FAILURE; singular or non-finite linear solve →
DIVERGED_LINEAR_SOLVE (see below); no sufficient decrease in the backtracking line search
→ DIVERGED_LINE_SEARCH; with ``stagnation_iterations = w > 0``, the lowest residual of the
last w iterates not below ``STAGNATION_DECREASE`` × the lowest before them →
DIVERGED_STAGNATION; the rate test below → DIVERGED_RATE; ``max_iterations`` corrections
without convergence →
DIVERGED_MAX_IT. Nothing here commits the material; the caller does that. Whatever the
reason, the result carries the iterate with the lowest residual (``best``) and the trail
of iterates, for a step controller that accepts a step unconverged
(:mod:`fem.stepping`); the ACCEPTED_* verdicts are the step controller's
(:class:`fem.strategies.StepReason`), never this solver's.

The pieces (PETSc SNES style): :class:`NewtonSolver` iterates on a
:class:`fem.problem.NonlinearProblem` (R and K), with a line search from
:mod:`fem.linesearch` and the Anderson mixing and viscous term of :mod:`fem.acceleration`;
it knows no step strategy. :func:`newton_solve` builds them from the options.

Units (``stress_tol`` [Pa]): besides the Euclidean nodal norm ``‖R_free‖`` [N/m] and its
ratio to the reference, every state carries its stress-equivalent residual
``sqrt(R_fᵀ M_ff⁻¹ R_f / Ω)`` [Pa] (:meth:`fem.problem.Problem.stress_residual`, ``M = ∫BᵀB
dΩ``): the RMS of the smallest compatible stress field whose nodal forces are the
out-of-balance. It does not depend on the mesh (the same Gauss-point stress noise gives
the same figure on any refinement, where the relative residual grows as 1/√h), so a
tolerance in it can be stated against σ3 and against the REV noise at a point.
``‖R‖_σ ≤ stress_tol`` → CONVERGED_STRESS.

The rate test (``rate_window = w > 0``): with ``b_k`` the lowest residual up to iterate k,
Newton stops with DIVERGED_RATE when ``(b_k / b_{k−w})^(1/w) ≥ rate_stop`` (0.98 by
default: less than 15 % gained over 8 iterates) — a sequence that still contracts,
however slowly (a tangent blind to the REV's softening converges linearly at 0.7–0.95
per iterate), goes on to the budget; one that cycles or creeps stops.

The divergence test (``divergence_factor = d > 0``, PETSc's ``divtol``): Newton stops with
DIVERGED_DTOL as soon as ‖R_free‖ exceeds ``d`` × its first value with the prescribed
displacements imposed — an attempt thrown off by a bond avalanche (a REV jumping to a
branch far from the path) is cut at once instead of creeping back for a whole rate window.

Secant corrections of the tangent (``secant``): ``"increment"`` corrects every Gauss
point's tangent by the rank-1 (Broyden) update that makes it reproduce the secant from the
committed state to the iterate, ``"iterate"`` the secant from the previous iterate
(:func:`secant_corrected`); ``"none"`` (the default) assembles the tangent as it is. They
cost no evaluation. Measured (``cases/README.md``): on a smooth softening law seen through
its elastic tangent they cut the iterations 2–4×; on the REV specimen both are worse than
none (the REV's secants carry its avalanches).

Regularisation (``viscous = η K0``, a sparse matrix): Newton then solves
``R(u) + η K0 (u − u_start) = 0`` with the tangent ``K + η K0`` — a macro viscous force
that pulls the iterate towards the committed displacement. Convergence and line search use
that regularised residual; ``State.residual_norm`` and the rows' ``residual_norm`` stay the
true out-of-balance force ``‖R_free‖`` (the rows add ``regularized_residual_norm``).

Tangents (``tangent_every = K``): full Newton (K = 1, the default) assembles the stiffness
from the tangent of every iterate; modified Newton re-forms it at the iterates
k = 0, K, 2K, ... of the solve (K > 1) or only at k = 0 (K = 0) and reuses the last one
in between — never across solves: each attempt of a step starts with a fresh tangent, so
nothing of it outlives the step (or a checkpoint). A material with ``form_tangent``
(:mod:`fem.material`: the REVs) is evaluated without its tangent everywhere here, and
the tangent of an iterate is formed (:func:`form_tangent`) only where a stiffness is
assembled from it: line-search trials that are not taken, the last iterate and the
iterates that reuse a stiffness cost no tangent. A tangent that cannot be formed is a
material failure of that iterate. A material without ``form_tangent`` is evaluated with
its tangent as always. The rows say where one was formed (``tangent_formed``).

Anderson acceleration (``anderson = m > 0``): every correction after the one that imposes
the prescribed displacements is mixed with the last m corrections and iterates
(:class:`fem.acceleration.Anderson`, type II: the least-squares combination of the past corrections that
best cancels the current one), for a tangent that is systematically off — a damaged
REV's, a reused one of modified Newton — where plain Newton converges only linearly. It
costs no material evaluation (a small least-squares problem on the free DOFs); a mixed
correction that is not finite or is over ANDERSON_GROWTH times the plain one falls back
to the plain one. ``anderson = 0`` (the default) leaves every bit of the plain path.

Relaxation (``relaxation = ω`` in (0, 2)): every correction after the one that
imposes the prescribed displacements is scaled by ω (after Anderson mixing, where it is
on) — the correction of a tangent uniformly stiffer (ω < 1) or softer (ω > 1) by 1/ω on
the free DOFs; for a linear problem with its exact tangent each correction leaves 1 − ω
of the residual, a contraction for every ω in (0, 2). For a residual with jumps (a REV's
avalanches) a full correction can cycle between branches, where a shorter one contracts;
for a tangent stiffer than the response (a REV's condensed tangent past its peak) a longer
one reaches further. Measured on the default case's five pools
(``bench/log/relaxation_2026-12-24.md``): ω = 0.7, 1.3 and 1.6 cost ×1.55 [0.79, 3.07],
×1.01 [0.71, 1.44] and ×1.82 [1.23, 2.70] the REV evaluations of ω = 1, every step
converged (one, at ω = 1.6, certified). ``relaxation = 1`` (the default) leaves every bit of the plain path.

Singular tangent (e.g. every REV of a region broken, a zero-stiffness law): SuperLU's
"exactly singular" error, a non-finite solution, or a solution whose linear residual
``‖A·x − b‖ > LINEAR_RESIDUAL_TOL · ‖b‖`` (a numerically singular matrix: the factors
are garbage) all give DIVERGED_LINEAR_SOLVE, which the step controller treats like any
divergence (a cut, then a clean stop at the minimum increment with that reason). There
is no fallback tangent: a wrong tangent would only hide the failure. An indefinite but
regular tangent is *not* an error (a softening law is indefinite past its peak); whether
Newton converges with it decides.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Callable

import numpy as np
import scipy.sparse.linalg as spla
from skfem import condense

from fem.acceleration import ANDERSON_MAX, Anderson, Viscous
from fem.options import check_options, option
from fem.linesearch import Backtracking, FullStep
from fem.problem import NonlinearProblem
from fem.state import (State, assemble_stiffness, evaluate_state, form_tangent,
                       material_response, secant_corrected)

__all__ = ["Reason", "ReasonCode", "NewtonOptions", "NewtonResult", "NewtonSolver",
           "newton_solve", "stop_test", "evaluate_state", "form_tangent", "linear_solve",
           "State", "material_response", "secant_corrected", "assemble_stiffness"]


class ReasonCode(IntEnum):
    """The meaning of a reason's integer code (no members: :class:`Reason` holds the
    solver's, :class:`fem.strategies.StepReason` the step controller's): 0 still
    iterating, 2–5 converged at the stated tolerance, 10–13 committed without convergence
    under an explicit criterion, negative diverged or refused."""

    @property
    def converged(self) -> bool:
        """Strictly converged: the residual met atol, rtol, stress_tol or (stol and
        stol_rtol)."""
        return 0 < self < 10

    @property
    def accepted(self) -> bool:
        """Committed short of convergence, under one of the ACCEPTED_* criteria."""
        return self >= 10

    @property
    def committed(self) -> bool:
        """Converged or accepted: the step controller commits the state."""
        return self > 0


class Reason(ReasonCode):
    """Why Newton stopped (PETSc-SNES-like)."""

    ITERATING = 0
    CONVERGED_ATOL = 2
    CONVERGED_RTOL = 3
    CONVERGED_STOL = 4
    CONVERGED_STRESS = 5  # the stress-equivalent residual met stress_tol [Pa]
    DIVERGED_LINEAR_SOLVE = -3
    DIVERGED_NAN = -4
    DIVERGED_MAX_IT = -5
    DIVERGED_LINE_SEARCH = -6
    DIVERGED_STAGNATION = -7
    DIVERGED_RATE = -8  # the best residual's contraction over rate_window ≥ rate_stop
    DIVERGED_DTOL = -9  # the residual rose above divergence_factor × the attempt's first
    DIVERGED_MATERIAL_FAILURE = -10


STAGNATION_DECREASE = 0.99  # a new best residual must be below this × the previous best
SECANTS = ("none", "increment", "iterate")
FULL_STEP = FullStep()


@dataclass(frozen=True)
class NewtonOptions:
    """Newton's options, the ``[newton]`` table of a case (each field's range and unit in
    its metadata, :mod:`fem.options`)."""

    atol: float = option(1e-10, low=0.0, high=1e30, unit="N/m")  # on ‖R_free‖
    rtol: float = option(1e-8, low=0.0, high=1.0)  # relative to the stated reference [-]
    stol: float = option(0.0, low=0.0, high=1.0)  # ‖δu_free‖ ≤ stol·‖u_free‖ [-]; 0 off
    # CONVERGED_STOL also needs ‖R_free‖ ≤ stol_rtol·reference [-]
    stol_rtol: float = option(1e-6, low=0.0, high=1.0)
    max_iterations: int = option(20, low=1, high=10_000)  # corrections per increment
    # w > 0: stop when w iterates bring no new best; 0 = off
    stagnation_iterations: int = option(0, low=0, high=10_000, unit="(0 = off)")
    line_search: bool = False  # backtracking on ‖R_free‖ (halving)
    # 1 full Newton; K > 1 re-form every K iterates; 0 only at k = 0
    tangent_every: int = option(1, low=0, high=10_000,
                                unit="(0 = once per solve, 1 = full Newton)")
    # m > 0: Anderson-mix each correction with the last m; 0 = off
    anderson: int = option(0, low=0, high=ANDERSON_MAX, unit="(history depth; 0 = off)")
    # converged when the stress-equivalent residual ≤ this; 0 off
    stress_tol: float = option(0.0, low=0.0, high=1e12, unit="Pa (0 = off)")
    # w > 0: stop when the best residual contracts by ≥ rate_stop per iterate over the
    # last w iterates (it stopped converging); 0 = off
    rate_window: int = option(0, low=0, high=10_000, unit="(iterates; 0 = off)")
    # the contraction factor per iterate that counts as stopped [-]
    rate_stop: float = option(0.98, low=0.0, high=1.0, low_open=True,
                              unit="(contraction per iterate)")
    # d > 0: stop when the residual exceeds d × the first residual with u_D imposed
    # (DIVERGED_DTOL); 0 = off
    divergence_factor: float = option(0.0, low=0.0, high=1e12, unit="(0 = off, else > 1)")
    secant: str = "none"  # per-point rank-1 secant correction of the tangent (module doc)
    # ω: every correction after the one imposing u_D is scaled by ω (under-relaxed Newton,
    # module doc); 1 = the full correction
    relaxation: float = option(1.0, low=0.0, high=2.0, low_open=True, high_open=True,
                               unit="(1 = off)")
    line_search_max_halvings: int = option(6, low=1, high=64, case=False)

    def __post_init__(self):
        check_options(self)
        if self.atol == 0 and self.rtol == 0 and self.stress_tol == 0 and \
                (self.stol == 0 or self.stol_rtol == 0):
            raise ValueError("atol, rtol, stress_tol and stol (or stol_rtol) are all 0: "
                             "Newton could never converge")
        if not (self.divergence_factor == 0 or self.divergence_factor > 1):
            raise ValueError(f"divergence_factor = {self.divergence_factor!r} is outside the "
                             f"valid range: 0 (off) or (1, 1e12]")
        if self.secant not in SECANTS:
            raise ValueError(f"secant = {self.secant!r} is not one of {SECANTS}")


@dataclass
class NewtonResult:
    reason: Reason
    state: State  # the last evaluated iterate (the solution if converged)
    iterations: int  # corrections applied
    history: list = field(default_factory=list)  # one dict per row, see newton_solve
    best: State | None = None  # lowest ‖R_free‖ among the candidates (see newton_solve)
    trail: list = field(default_factory=list)  # (u, ‖R_free‖) of every candidate, in order
    evaluations: int = 0  # material evaluations (line-search trials included)
    tangents: int = 0  # iterates whose tangent was formed and assembled
    merits: list = field(default_factory=list)  # the residuals the rate test saw, in order
    # (every iterate with the prescribed displacements imposed)

    @property
    def converged(self) -> bool:
        return self.reason.converged


def stopped_converging(merits: list, window: int, stop: float) -> bool:
    """The rate test: over the last ``window`` iterates the lowest residual so far fell by
    less than ``stop`` per iterate, ``(b_k / b_{k−w})^(1/w) ≥ stop`` with ``b`` the running
    minimum — a sequence that still contracts (linearly, from an approximate tangent) goes
    on; one that cycles or creeps stops."""
    if len(merits) <= window:
        return False
    best = np.minimum.accumulate(np.asarray(merits, dtype=np.float64))
    old, new = best[-1 - window], best[-1]
    if not (old > 0):
        return False
    return bool((new / old) ** (1.0 / window) >= stop)


LINEAR_RESIDUAL_TOL = 1e-6  # relative residual of the linear solve beyond which K is singular


def linear_solve(K, rhs, x, dofs):
    """Solve ``K x = rhs`` for the DOFs not in ``dofs``, ``x[dofs]`` prescribed.

    ``K`` sparse (n, n), ``rhs`` (n,), ``x`` (n,) holding the prescribed values, ``dofs``
    the constrained indices. Returns the full (n,) solution, or ``None`` when the system is
    singular: SuperLU's error, a non-finite solution, or a linear residual above
    ``LINEAR_RESIDUAL_TOL`` relative to the right-hand side.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("error", spla.MatrixRankWarning)
        try:
            A, b, x_full, free = condense(K, rhs, x=x, D=dofs)
            x_full = x_full.copy()
            # FE matrices have a symmetric pattern even when C is not: order on A + Aᵀ
            x_free = spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A").solve(b)
        except (RuntimeError, spla.MatrixRankWarning, ValueError):
            return None
    if not np.all(np.isfinite(x_free)):
        return None
    b_norm = float(np.linalg.norm(b))
    if b_norm > 0 and np.linalg.norm(A @ x_free - b) > LINEAR_RESIDUAL_TOL * b_norm:
        return None  # numerically singular: the factors do not solve the system
    x_full[free] = x_free
    return x_full if np.all(np.isfinite(x_full)) else None


def stop_test(o: NewtonOptions, state: State, r_k: float, merits: list, k: int,
              imposed: bool, previous_step: float, free) -> Reason:
    """Why Newton stops at iterate k with merit ``r_k`` (``merits``: those of the iterates
    with u_D imposed, this one's last when ``imposed``), or ITERATING (the module
    docstring's tests, in its order)."""
    w = o.stagnation_iterations
    if np.any(state.status != 0):
        return Reason.DIVERGED_MATERIAL_FAILURE
    if not state.finite:
        return Reason.DIVERGED_NAN
    if imposed:
        ref = state.reference_norm
        if r_k <= o.atol:
            return Reason.CONVERGED_ATOL
        if r_k <= o.rtol * ref:
            return Reason.CONVERGED_RTOL
        if o.stress_tol > 0 and state.stress_residual <= o.stress_tol:
            return Reason.CONVERGED_STRESS
        if k >= 2 and previous_step <= o.stol * np.linalg.norm(state.u[free]) \
                and r_k <= o.stol_rtol * ref:
            return Reason.CONVERGED_STOL
        if w and len(merits) > w and \
                min(merits[-w:]) > STAGNATION_DECREASE * min(merits[:-w]):
            return Reason.DIVERGED_STAGNATION
        if o.rate_window and stopped_converging(merits, o.rate_window, o.rate_stop):
            return Reason.DIVERGED_RATE
        if o.divergence_factor and r_k > o.divergence_factor * merits[0]:
            return Reason.DIVERGED_DTOL
    return Reason.DIVERGED_MAX_IT if k == o.max_iterations else Reason.ITERATING


class _Solve:
    """One call of :meth:`NewtonSolver.solve`: the iterates, their rows and candidates."""

    def __init__(self, solver, nl, u_start, u_D, on_iteration):
        self.options = solver.options
        self.line_search = solver.line_search
        self.nl = nl
        self.problem = nl.problem
        self.u_ref = np.array(u_start, dtype=np.float64)
        self.u_D = u_D
        self.on_iteration = on_iteration
        self.e0, self.t0 = nl.evaluations, nl.tangents
        self.history: list = []
        self.merits: list = []
        self.trail: list = []
        self.best = None
        self.anderson = Anderson(self.options.anderson) if self.options.anderson else None
        self.stiffness = None  # the last assembled stiffness, reused between formings
        self.state = self.start_state = self.previous_state = None
        self.t_material = 0.0

    def candidate(self, s):
        """Every evaluated state with u_D imposed, a finite response and every status 0
        is a candidate for ``best`` and ``trail``."""
        if s.finite and np.all(s.status == 0):
            self.trail.append((s.u, s.residual_norm))
            if self.best is None or s.residual_norm < self.best.residual_norm:
                self.best = s

    def evaluate(self, u, candidate=True):
        s = self.nl.evaluate(u)
        if candidate:
            self.candidate(s)
        return s

    def first_iterate(self, guess):
        """The start (``u_start`` with the tangent predictor, or the guess); whether u_D
        is already imposed."""
        dofs = self.problem.dirichlet_dofs
        if guess is None or self.options.secant == "increment":
            self.start_state = self.evaluate(self.u_ref.copy(), candidate=False)
        state = None
        if guess is not None:
            guess = np.array(guess, dtype=np.float64)
            if guess.shape != self.u_ref.shape or not np.array_equal(guess[dofs], self.u_D):
                raise ValueError("guess must be a (n_dofs,) displacement with u_D imposed")
            state = self.evaluate(guess, candidate=False)
            if not (state.finite and np.all(state.status == 0)):
                # the extrapolation left the material's range: the tangent predictor instead,
                # from u_start evaluated again (the material's last evaluation must be it)
                state = None
                self.start_state = self.evaluate(self.u_ref.copy(), candidate=False)
        self.state = state if state is not None else self.start_state
        self.t_material = self.state.t_material
        self.du_D = self.u_D - self.state.u[dofs]
        return not np.any(self.du_D)

    def test(self, k, imposed, previous_step) -> Reason:
        """The reason to stop at iterate k (ITERATING: go on)."""
        r_k = self.nl.merit(self.state)
        if imposed:
            self.merits.append(r_k)
        return stop_test(self.options, self.state, r_k, self.merits, k, imposed,
                         previous_step, self.problem.free_dofs)

    def row(self, k, inc, t_solve, formed=False):
        state = self.state
        rec = {"iteration": k, "residual_norm": state.residual_norm,
               "relative_residual": state.residual_norm / state.reference_norm
               if state.reference_norm > 0 else np.nan,
               "stress_residual": state.stress_residual,
               "increment_norm": inc, "t_material": self.t_material,
               "t_assembly_solve": t_solve, "tangent_formed": bool(formed)}
        if self.nl.regularization is not None:
            rec["regularized_residual_norm"] = self.nl.merit(state)
        self.history.append(rec)
        if self.on_iteration is not None:
            self.on_iteration(rec)

    def correction(self, k, imposed):
        """``(δu or a failure Reason, formed, seconds)`` at iterate k: the tangent formed
        where due, the (reused) stiffness solved, Anderson-mixed once u_D is imposed."""
        every, state = self.options.tangent_every, self.state
        formed = self.stiffness is None or (every > 0 and k % every == 0)
        if formed:
            self.t_material += self.nl.form_tangent(state)
            if np.any(state.status != 0):
                return Reason.DIVERGED_MATERIAL_FAILURE, formed, 0.0
            if not state.finite:
                return Reason.DIVERGED_NAN, formed, 0.0
        t0 = time.perf_counter()
        if formed:
            secant = self.options.secant
            reference = self.start_state if secant == "increment" else \
                self.previous_state if secant == "iterate" else None
            self.stiffness = self.nl.jacobian(state, reference)
        dofs = self.problem.dirichlet_dofs
        x = np.zeros(self.problem.assembler.n_dofs)
        x[dofs] = self.du_D if not imposed else 0.0
        du = linear_solve(self.stiffness, -self.nl.residual(state), x, dofs)
        if du is None:
            return Reason.DIVERGED_LINEAR_SOLVE, formed, time.perf_counter() - t0
        if self.anderson is not None and imposed:  # not the correction imposing u_D
            free = self.problem.free_dofs
            du[free] = self.anderson.correction(state.u[free], du[free])
        if self.options.relaxation != 1.0 and imposed:
            du *= self.options.relaxation  # u_D imposed: du is zero on the Dirichlet DOFs
        return du, formed, time.perf_counter() - t0

    def finish(self, reason, k):
        return NewtonResult(reason, self.state, k, self.history, self.best, self.trail,
                            self.nl.evaluations - self.e0, self.nl.tangents - self.t0,
                            list(self.merits))

    def run(self, guess) -> NewtonResult:
        imposed = self.first_iterate(guess)
        if imposed:
            self.candidate(self.state)
        previous_step = np.inf
        for k in range(self.options.max_iterations + 1):
            reason = self.test(k, imposed, previous_step)
            if reason != Reason.ITERATING:
                self.row(k, np.nan, 0.0)
                return self.finish(reason, k)
            du, formed, t_solve = self.correction(k, imposed)
            if isinstance(du, Reason):
                self.row(k, np.nan, t_solve, formed)
                return self.finish(du, k)
            step_norm = float(np.linalg.norm(du))
            self.row(k, step_norm, t_solve, formed)
            search = self.line_search if imposed else FULL_STEP
            t_trials = [0.0]

            def trial_at(u):
                s = self.evaluate(u)
                t_trials[0] += s.t_material
                return s
            trial, alpha, ok = search.search(trial_at, self.state, du, self.nl.merit,
                                             self.nl.merit(self.state))
            self.t_material = t_trials[0]
            if not ok:
                self.state = trial
                self.row(k + 1, np.nan, 0.0)
                return self.finish(Reason.DIVERGED_LINE_SEARCH, k + 1)
            self.previous_state, self.state = self.state, trial
            previous_step = step_norm * alpha
            imposed = True
        raise AssertionError("unreachable")  # pragma: no cover


class NewtonSolver:
    """Newton–Raphson for one load increment on a :class:`fem.problem.NonlinearProblem`
    (the module docstring): ``options`` its tolerances and tests, ``line_search`` an
    object of :mod:`fem.linesearch` (by default from ``options.line_search``), applied to
    every correction after the one that imposes u_D."""

    def __init__(self, options: NewtonOptions = NewtonOptions(), line_search=None):
        self.options = options
        if line_search is None:
            line_search = Backtracking(options.line_search_max_halvings) \
                if options.line_search else FULL_STEP
        self.line_search = line_search

    def solve(self, nl: NonlinearProblem, u_start: np.ndarray, load: float,
              on_iteration: Callable[[dict], None] | None = None,
              guess: np.ndarray | None = None) -> NewtonResult:
        """Solve ``nl.residual = 0`` with ``u_D = dirichlet_values(load)`` from
        ``u_start`` (see :func:`newton_solve`)."""
        u_D = nl.problem.dirichlet_values(load)
        return _Solve(self, nl, u_start, u_D, on_iteration).run(guess)


def newton_solve(problem, material, u_start: np.ndarray, load: float,
                 options: NewtonOptions = NewtonOptions(),
                 on_iteration: Callable[[dict], None] | None = None,
                 viscous=None, guess: np.ndarray | None = None) -> NewtonResult:
    """Solve ``R(u) = 0`` with ``u_D = problem.dirichlet_values(load)``, from ``u_start``.

    ``u_start`` is the committed displacement; the first correction imposes the change of
    prescribed displacement through the tangent at ``u_start`` (a consistent predictor).
    One row per iterate ``k`` is passed to ``on_iteration`` and kept in ``history``:
    ``iteration`` k, ``residual_norm`` ‖R_free(u_k)‖ [N/m], ``relative_residual``
    (÷ reference), ``increment_norm`` ‖δu_k‖ [m] of the correction computed at u_k (NaN
    for the last row), ``t_material`` [s] (material evaluations at u_k, line search
    included, and the forming of its tangent), ``t_assembly_solve`` [s] and
    ``tangent_formed`` (whether the stiffness of the correction at u_k was assembled from
    u_k's tangent; False where it was reused, ``options.tangent_every``, and in the last
    row); with ``viscous``, also ``regularized_residual_norm`` [N/m].

    ``viscous``: None, or a sparse (n_dofs, n_dofs) matrix η K0 [N/m²] (see the module
    docstring; :class:`fem.acceleration.Viscous` around ``u_start``). Candidates for
    ``best`` and ``trail``: every evaluated state (line-search trials included) whose
    prescribed displacements are imposed and whose response is finite with every status 0.

    ``guess``: None, or a first iterate (n_dofs,) with the prescribed displacements
    ``u_D`` already imposed (the step controller's extrapolation of the path,
    :mod:`fem.stepping`, ``predictor = "extrapolate"``); Newton then starts there instead
    of at ``u_start`` with the tangent predictor. A guess whose response is not finite, or
    has a failed Gauss point, is dropped for the tangent predictor (one more evaluation).
    """
    regularization = None if viscous is None else \
        Viscous(viscous, np.array(u_start, dtype=np.float64))
    nl = NonlinearProblem(problem, material, regularization)
    return NewtonSolver(options).solve(nl, u_start, load, on_iteration, guess)

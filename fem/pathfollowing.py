"""Path following by dissipation: strategy ``"dissipation"`` (Gutiérrez 2004; Verhoosel,
Remmers & Gutiérrez 2009), arc length on the energy dissipated per step.

The load λ (the step controller's ``load``: the biaxial's axial strain) prescribes the
platen, ``u_D = λ ĝ`` (``ĝ = problem.dirichlet_rate``). With a displacement-controlled
platen there is no load vector f̂: the work-conjugate of λ is the reaction,
``P(u) = ĝᵀ r_D(u) = h · problem.reaction(f_int)`` [N per unit thickness and unit λ], with
``h`` the rate on the reaction DOFs (the specimen's height; :func:`reaction_scale` checks
that the rate is that one value there and 0 on every other constrained DOF). For a secant
(damage) response measured from the prepared state (λ₀, P₀) — the dead lateral load is
balanced there by the prestress and does no net work on the free DOFs — the energy
released in a step from the committed (λ_n, P_n) is the force-controlled
``G = ½(λ_n Δu − Δλ u_n)ᵀ f̂`` with the roles of force and displacement exchanged:

    ΔD(λ, P) = ½ [(P_n − P₀)(λ − λ_n) − (P − P_n)(λ_n − λ₀)]    [J/m]

(zero on any elastic line through (λ₀, P₀); ½(P_n − P₀)Δλ at a force plateau; positive
along a snap-back, where λ goes back while P falls faster). It assumes secant unloading:
a response that unloads along a stiffer line (friction, plasticity: the REVs) "dissipates"
by it when it merely unloads elastically. The plastic form (strategy
``"dissipation_plastic"``, :class:`PlasticDissipation`) counts the work less the elastic
energy at the specimen's initial stiffness ``S0 = dP/dλ`` of ``material.initial_tangent()``
(:func:`initial_stiffness`):

    ΔD(λ, P) = ½(P + P_n − 2P₀)(λ − λ_n) − [(P − P₀)² − (P_n − P₀)²] / (2 S0),

zero on any line of slope S0, so an elastic unloading at the initial stiffness does not
meet the constraint.

The bordered system (unknowns u_free and λ; :func:`solve_dissipation`): ``R_f(u) = 0`` and
``g = ΔD(λ, P(u)) − τ = 0``. With the full stiffness K of the iterate, two solves with
K_ff: ``a`` (K_ff a = −R_f, a_D = 0) and ``b`` (K_ff b_f = −K_fD ĝ, b_D = ĝ: the response
to a unit load); then δu = a + δλ b, the reaction moves by ``δP = p_a + δλ S`` with
``p_a = ĝᵀ(K a)_D`` and ``S = ĝᵀ(K b)_D`` (the structural stiffness dP/dλ), and the
linearised constraint gives

    δλ = −(g + g_P p_a) / (g_λ + g_P S),   g_λ = ½(P_n − P₀),  g_P = −½(λ_n − λ₀)

(the plastic form: g_λ = ½(P + P_n − 2P₀), g_P = ½(λ − λ_n) − (P − P₀)/S0 at the
iterate, :func:`dissipation_gradient`). For the secant form the denominator is ½(λ_n − λ₀)(s_n − S), with s_n = (P_n − P₀)/(λ_n − λ₀) the secant:
zero on an elastic path (S = s_n), where nothing dissipates and the constraint fixes no λ.
So each run starts under load control (the plain Newton of :mod:`fem.newton`), and a step
is dissipation-controlled when the step before it dissipated at least SWITCH_FRACTION of
its work ``W = ½|(P + P_prev − 2P₀) Δλ|`` (read from the records: a restart decides as
the uninterrupted run). The dissipation per step is then ``τ = ½|P_n − P₀| · increment``,
what the controller's increment (cut and grown as for any strategy, so ``[steps]`` keeps
its meaning) would dissipate at a plateau of the committed force. A dissipation attempt
that does not converge (e.g. nothing left to dissipate: a residual branch that is
elastic), whose λ would pass the program's target, or would move forwards by more than
``max_increment`` (a branch that dissipates little: λ would run away) is redone under
load control at the controller's load; backwards, along a snap-back, λ moves as far as
the constraint says. A load-controlled step after one that did not dissipate, converged
but dissipating over JUMP_FRACTION of its work (it jumped across a snap-back), is refused
as DIVERGED_JUMP and cut, unless at the minimum increment. Convergence: Newton's tests
(:func:`fem.newton.stop_test`) and ``|g| ≤ CONSTRAINT_TOL · τ``. The records' ``time`` is
``|λ − start|``, which falls along a snap-back, and ``load`` the λ found; attempts.csv's
``increment`` is |Δλ|. Needs a program with one target.

S comes from the material's tangent: with a tangent that never softens (the REVs',
issue 30) it stays near the elastic stiffness, s_n − S is small and of the wrong sign
past the peak, and the constraint's Newton wanders (measured on the default case: the
load of such iterates leaves the program, in tension); those attempts then cost their
budget before the load-controlled redo.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fem.newton import NewtonResult, Reason, linear_solve, newton_solve, stop_test
from fem.problem import NonlinearProblem
from fem.strategies import Strategy, StepReason, Verdict, register

__all__ = ["Dissipation", "PlasticDissipation", "PathResult", "dissipation",
           "dissipation_gradient", "initial_stiffness", "reaction_scale", "dissipating",
           "solve_dissipation", "SWITCH_FRACTION", "JUMP_FRACTION", "CONSTRAINT_TOL"]

SWITCH_FRACTION = 0.05  # a step dissipating this share of its work switches the run
JUMP_FRACTION = 0.5  # a load-controlled step dissipating more jumped a snap-back: refused
CONSTRAINT_TOL = 1e-6  # the dissipation constraint met: |ΔD − τ| ≤ this × τ


@dataclass
class PathResult(NewtonResult):
    """A Newton result with the load it reached and its dissipation [J/m]."""
    load: float = np.nan
    dissipation: float = np.nan
    controlled: str = "load"  # "load" or "dissipation"


def reaction_scale(problem) -> float:
    """``h`` with ``P = ĝᵀ r_D = h · problem.reaction``; ValueError when the rate is not one
    value on the reaction DOFs and 0 on the other constrained ones."""
    rate = np.asarray(problem.dirichlet_rate, dtype=np.float64)
    on = np.isin(problem.dirichlet_dofs, problem.reaction_dofs)
    values = np.unique(rate[on])
    if values.size != 1 or values[0] == 0 or np.any(rate[~on] != 0):
        raise ValueError("strategy 'dissipation' needs a platen whose prescribed rate is one "
                         "nonzero value on the reaction DOFs and 0 on every other "
                         "constrained DOF")
    return float(values[0])


def dissipation(lam0, P0, lam_n, P_n, lam, P, S0=None) -> float:
    """ΔD [J/m] from (λ_n, P_n) to (λ, P), measured from (λ₀, P₀): the secant (damage)
    form, or with ``S0`` the plastic form (module docstring)."""
    if S0 is None:
        return 0.5 * ((P_n - P0) * (lam - lam_n) - (P - P_n) * (lam_n - lam0))
    return 0.5 * (P + P_n - 2 * P0) * (lam - lam_n) - \
        ((P - P0) ** 2 - (P_n - P0) ** 2) / (2 * S0)


def dissipation_gradient(lam0, P0, lam_n, P_n, lam, P, S0=None) -> tuple[float, float]:
    """(∂ΔD/∂λ, ∂ΔD/∂P) at (λ, P)."""
    if S0 is None:
        return 0.5 * (P_n - P0), -0.5 * (lam_n - lam0)
    return 0.5 * (P + P_n - 2 * P0), 0.5 * (lam - lam_n) - (P - P0) / S0


def _path(records, h):
    return [(float(r["load"]), h * float(r["top_reaction"])) for r in records]


def dissipating(records, h, S0=None) -> bool:
    """Whether the last committed step dissipated at least SWITCH_FRACTION of its work
    ``W = ½|(P + P_prev − 2P₀) Δλ|`` (then the next step is dissipation-controlled)."""
    if len(records) < 2:
        return False
    path = _path(records, h)
    (lam0, P0), (lam_p, P_p), (lam, P) = path[0], path[-2], path[-1]
    work = 0.5 * abs((P + P_p - 2 * P0) * (lam - lam_p))
    return bool(work > 0 and
                dissipation(lam0, P0, lam_p, P_p, lam, P, S0) >= SWITCH_FRACTION * work)


def solve_dissipation(nl: NonlinearProblem, u_n, lam_n, path0, P_n, tau, options,
                      on_iteration, h, S0=None) -> PathResult:
    """The bordered Newton of the module docstring from the committed ``u_n`` at ``lam_n``
    (reaction P_n), ``path0 = (λ₀, P₀)``, for a dissipation ``tau`` [J/m] (``S0``: the
    plastic form)."""
    problem = nl.problem
    dofs, free, rate = problem.dirichlet_dofs, problem.free_dofs, problem.dirichlet_rate
    lam0, P0 = path0
    e0, t0 = nl.evaluations, nl.tangents
    state, lam = nl.evaluate(np.array(u_n, dtype=np.float64)), float(lam_n)
    history, merits, trail, best = [], [], [], None
    previous_step = np.inf

    def finish(reason, k, d):
        return PathResult(reason, state, k, history, best, trail, nl.evaluations - e0,
                          nl.tangents - t0, list(merits), load=lam, dissipation=d,
                          controlled="dissipation")

    def row(k, inc):
        rec = {"iteration": k, "load": lam, "residual_norm": state.residual_norm,
               "relative_residual": state.residual_norm / state.reference_norm
               if state.reference_norm > 0 else np.nan,
               "stress_residual": state.stress_residual, "increment_norm": inc,
               "t_material": state.t_material, "t_assembly_solve": 0.0,
               "tangent_formed": bool(np.isfinite(inc))}
        history.append(rec)
        if on_iteration is not None:
            on_iteration(rec)

    for k in range(options.max_iterations + 1):
        P = h * problem.reaction(state.internal_force)
        d = dissipation(lam0, P0, lam_n, P_n, lam, P, S0)
        if k >= 1:
            merits.append(state.residual_norm)
            if state.finite and np.all(state.status == 0):
                trail.append((state.u, state.residual_norm))
                if best is None or state.residual_norm < best.residual_norm:
                    best = state
        reason = stop_test(options, state, state.residual_norm, merits, k, k >= 1,
                           previous_step, free)
        if reason.converged and not abs(d - tau) <= CONSTRAINT_TOL * tau:
            reason = Reason.DIVERGED_MAX_IT if k == options.max_iterations else Reason.ITERATING
        if reason == Reason.ITERATING:
            nl.form_tangent(state)
            reason = Reason.DIVERGED_MATERIAL_FAILURE if np.any(state.status != 0) else \
                Reason.DIVERGED_NAN if not state.finite else Reason.ITERATING
        if reason != Reason.ITERATING:
            row(k, np.nan)
            return finish(reason, k, d)
        K = nl.jacobian(state)
        x = np.zeros(problem.assembler.n_dofs)
        a = linear_solve(K, -nl.residual(state), x, dofs)
        x[dofs] = rate
        b = linear_solve(K, np.zeros_like(x), x, dofs)
        denominator = np.nan
        if a is not None and b is not None:
            p_a, S = rate @ (K @ a)[dofs], rate @ (K @ b)[dofs]
            g_lam, g_P = dissipation_gradient(lam0, P0, lam_n, P_n, lam, P, S0)
            denominator = g_lam + g_P * S
        if not (np.isfinite(denominator) and denominator != 0):
            row(k, np.nan)
            return finish(Reason.DIVERGED_LINEAR_SOLVE, k, d)
        d_lam = -((d - tau) + g_P * p_a) / denominator
        du = a + d_lam * b
        previous_step = float(np.linalg.norm(du))
        row(k, previous_step)
        lam = float(lam + d_lam)  # a Python float: the records write repr()
        u = state.u + du
        u[dofs] = problem.dirichlet_values(lam)
        state = nl.evaluate(u)
    raise AssertionError("unreachable")  # pragma: no cover


@register
class Dissipation(Strategy):
    """Strategy ``"dissipation"``: load control until a step dissipates, then arc length
    on the dissipated energy (module docstring)."""

    name = "dissipation"
    S0 = None  # the secant form

    def prepare(self, problem, material, program) -> None:
        self.h = reaction_scale(problem)
        if len(program.targets) != 1:
            raise ValueError(f"strategy 'dissipation' follows a program with one target, "
                             f"got targets = {list(program.targets)!r}")
        self.start, self.target = float(program.start), float(program.targets[0])
        self.direction = np.sign(self.target - self.start)

    def _load_control(self, problem, material, attempt, on_iteration, guess):
        result = newton_solve(problem, material, attempt.u, attempt.load, self.newton,
                              on_iteration, guess=guess)
        return PathResult(**vars(result), load=attempt.load)

    def solve(self, problem, material, attempt, on_iteration, guess):
        if not dissipating(attempt.records, self.h, self.S0):
            return self._load_control(problem, material, attempt, on_iteration, guess)
        path = _path(attempt.records, self.h)
        lam_n, P_n = path[-1]
        tau = 0.5 * abs(P_n - path[0][1]) * attempt.increment
        nl = NonlinearProblem(problem, material)
        result = solve_dissipation(nl, attempt.u, lam_n, path[0], P_n, tau, self.newton,
                                   on_iteration, self.h, self.S0)
        ahead = self.direction * (result.load - lam_n)
        if not result.converged or self.direction * (result.load - self.target) > 0 or \
                ahead > self.steps.max_increment * (1 + 1e-9):
            # nothing left to dissipate, past the target, or running away forwards on a
            # branch that dissipates little: this attempt under load control
            redo = self._load_control(problem, material, attempt, on_iteration, None)
            redo.evaluations += result.evaluations
            redo.tangents += result.tangents
            return redo
        return result

    def judge(self, problem, material, result, attempt) -> Verdict:
        verdict = Verdict(StepReason(int(result.reason)), result.state, result.load,
                          time=None if result.controlled == "load" else
                          float(abs(result.load - self.start)))
        if result.controlled == "load" and result.converged and \
                not dissipating(attempt.records, self.h, self.S0) and \
                attempt.dt > self.steps.min_increment * (1 + 1e-9):
            path = _path(attempt.records, self.h)
            (lam0, P0), (lam_n, P_n) = path[0], path[-1]
            P = self.h * problem.reaction(result.state.internal_force)
            work = 0.5 * abs((P + P_n - 2 * P0) * (result.load - lam_n))
            if dissipation(lam0, P0, lam_n, P_n, result.load, P, self.S0) > \
                    JUMP_FRACTION * work:
                verdict.reason = StepReason.DIVERGED_JUMP
        return verdict


@register
class PlasticDissipation(Dissipation):
    """Strategy ``"dissipation_plastic"``: as ``"dissipation"`` with the plastic form of
    the dissipated energy (the work less the elastic energy at the specimen's initial
    stiffness ``S0``, from ``material.initial_tangent()``; module docstring)."""

    name = "dissipation_plastic"

    def prepare(self, problem, material, program) -> None:
        super().prepare(problem, material, program)
        if getattr(material, "initial_tangent", None) is None:
            raise ValueError("strategy 'dissipation_plastic' needs material.initial_tangent() "
                             "(the (ngp, 3, 3) tangent of the prepared state) for S0")
        self.S0 = initial_stiffness(problem, material.initial_tangent())


def initial_stiffness(problem, tangent) -> float:
    """S0 = dP/dλ [J/m] of the specimen with the Gauss-point tangents ``tangent``: the
    reaction's response to a unit load, ``ĝᵀ(K b)_D`` (module docstring)."""
    K = problem.assembler.stiffness(tangent)
    x = np.zeros(problem.assembler.n_dofs)
    x[problem.dirichlet_dofs] = problem.dirichlet_rate
    b = linear_solve(K, np.zeros_like(x), x, problem.dirichlet_dofs)
    if b is None:
        raise ValueError("the initial tangent's stiffness is singular: no S0")
    return float(problem.dirichlet_rate @ (K @ b)[problem.dirichlet_dofs])

"""The strategies through the peak: how an attempt of a step is solved and what it commits.

Each strategy is a class behind one interface (:class:`Strategy`), chosen by name from the
case (``[steps] strategy``, :data:`STRATEGIES`); the step controller (:mod:`fem.stepping`)
cuts, grows and commits, and asks the strategy, per attempt, for

- :meth:`Strategy.solve`: the Newton solve of the attempt (its options and regularization
  chosen by the strategy), a :class:`fem.newton.NewtonResult`;
- :meth:`Strategy.judge`: the verdict on it, a :class:`Verdict`: the
  :class:`StepReason` (the solver's reason, or the controller's own ACCEPTED_* or
  DIVERGED_ABOVE_CAP), the state to commit and the figures of a floor or certificate.

:class:`StepReason` holds every reason a record may carry: the solver's
(:class:`fem.newton.Reason`, the same names and codes) and the step controller's verdicts
(10–13 ACCEPTED_*, −11 DIVERGED_ABOVE_CAP, −12 DIVERGED_JUMP of
:mod:`fem.pathfollowing`). The strategies:

- ``"strict"`` (default): only converged attempts are committed; a refused attempt is cut.
- ``"certified"``: as strict, except that a step may be committed unconverged, as
  ACCEPTED_CERTIFIED, when all of these hold: it was cut at least once (or is at the
  minimum increment) and its increment is ≤
  :attr:`fem.stepping.StepOptions.acceptance_increment`
  (a quarter of ``max_increment`` unless ``accept_max_increment`` is smaller); that
  attempt ran its whole Newton budget (the rate test does not stop it) and the rate
  test says its residual had stopped falling at the end; its best iterate is repeatable
  (evaluated twice more, the same out-of-balance force); and a jump located by per-point
  bisection of the region Newton explored explains its residual
  (:func:`certify`). The
  certificate's figures (``certificate``, ``jump_stress`` and ``repeat_stress`` [Pa],
  ``bracket_strain``, ``certificate_evaluations``) are in steps.csv and attempts.csv.
- ``"floor"``: when Newton stops on DIVERGED_MAX_IT, DIVERGED_STAGNATION or
  DIVERGED_LINE_SEARCH, its best iterate (lowest ‖R_free‖) is committed as
  ACCEPTED_AT_FLOOR iff its relative residual ≤ ``accept_cap`` and its residual ≤ a floor
  measured at that step by probes (:func:`fem.floor.measure_floor`, ``floor_probes``
  evaluations, ``floor_factor``); otherwise the attempt is cut as in strict mode.
  With ``accept_max_increment`` < inf, a stalled attempt at a larger increment is cut
  first (as in strict mode) and acceptance is considered only once the increment is at
  most that value.
- ``"carry"``: as ``"floor"`` with the cap only, no floor (ACCEPTED_CARRIED): the
  out-of-balance force of the committed state is carried into the next step, whose
  residual is again computed against total forces, so it is corrected there.
- ``"viscous"``: every solve adds ``η K0 (u − u_n)`` to the residual and ``η K0`` to the
  tangent (η = ``viscosity``, K0 assembled from ``material.initial_tangent()``, u_n the
  committed displacement); a converged attempt is committed as ACCEPTED_REGULARIZED if its
  true relative residual (the viscous force left out of balance) is ≤ ``accept_cap``, and
  is otherwise refused as DIVERGED_ABOVE_CAP and cut.
- ``"dissipation"`` (:class:`fem.pathfollowing.Dissipation`, registered by its module):
  path following by the energy dissipated per step — load control until a step
  dissipates, then the load is an unknown fixed by a constraint on the step's
  dissipation (arc length, the bordered system of :mod:`fem.pathfollowing`), so a
  snap-back is followed; only converged attempts are committed. ``"dissipation_plastic"``
  (:class:`fem.pathfollowing.PlasticDissipation`): the same with the plastic form of the
  dissipated energy (elastic unloading at the initial stiffness dissipates nothing).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fem.floor import measure_floor
from fem.newton import Reason, ReasonCode, stopped_converging, newton_solve
from fem.state import evaluate_state, material_response

__all__ = ["StepReason", "Attempt", "Verdict", "Strategy", "Strict", "Certified", "Floor",
           "Carry", "ViscousStrategy", "STRATEGY_CLASSES", "register", "make_strategy",
           "accept_at_floor", "certify", "NO_CERTIFICATE"]

_CONTROLLER_CODES = {"ACCEPTED_AT_FLOOR": 10,  # best iterate at or below a measured floor
                     "ACCEPTED_CARRIED": 11,  # best iterate under a cap, carried on
                     "ACCEPTED_REGULARIZED": 12,  # converged on the viscous residual
                     "ACCEPTED_CERTIFIED": 13,  # stopped converging, repeatable, a jump
                     "DIVERGED_ABOVE_CAP": -11,  # regularised, true residual above the cap
                     "DIVERGED_JUMP": -12}  # dissipation: a load step jumped a snap-back
StepReason = ReasonCode("StepReason", [(r.name, int(r)) for r in Reason if r >= 0]
                        + [(k, v) for k, v in _CONTROLLER_CODES.items() if v > 0]
                        + [(r.name, int(r)) for r in Reason if r < 0]
                        + [(k, v) for k, v in _CONTROLLER_CODES.items() if v < 0],
                        module=__name__)
StepReason.__doc__ = ("A step's or attempt's reason: the solver's (fem.newton.Reason) and "
                      "the step controller's verdicts (ACCEPTED_*, DIVERGED_ABOVE_CAP, "
                      "DIVERGED_JUMP).")

# Newton stops after which "certified", "floor" and "carry" may accept the best iterate
ACCEPTABLE = (Reason.DIVERGED_MAX_IT, Reason.DIVERGED_STAGNATION, Reason.DIVERGED_LINE_SEARCH,
              Reason.DIVERGED_RATE)
REPEAT_TOL = 1e-9  # certified: re-evaluating the best iterate moves its residual by ≤ this × it
CERTIFICATE_TRAIL = 8  # certified: the bracket goes to the farthest of this many last iterates
BISECTIONS = 10  # certified: at most this many halvings of each point's bracket ...
JUMP_PERSISTS = 0.8  # ... ended once the located change falls by less than this factor
NO_CERTIFICATE = {"certificate": "none", "jump_stress": 0.0, "repeat_stress": 0.0,
                  "bracket_strain": 0.0, "certificate_evaluations": 0}


@dataclass(frozen=True)
class Attempt:
    """What a strategy knows of an attempt: the step, the attempt's number in it, the
    committed pseudo-time ``t``, the increment ``dt`` (clipped at the program's next
    target) and the ``load`` it aims at, the nominal ``increment`` (before clipping), the
    cuts so far, the committed displacement ``u`` and the step records so far."""
    step: int
    number: int
    t: float
    dt: float
    load: float
    increment: float
    cuts: int
    u: np.ndarray
    records: list


@dataclass
class Verdict:
    """A strategy's judgement of an attempt: its reason, the state it would commit, the
    load that state is at and the program's pseudo-time there (the attempt's; a path
    following strategy finds them, ``time`` None: the attempt's ``t + dt``), a measured
    floor (:class:`fem.floor.Floor`) or certificate columns, and the evaluations they
    cost."""
    reason: StepReason
    state: object
    load: float
    time: float | None = None
    floor: object = None
    certificate: dict | None = None
    probe_evaluations: int = 0
    certificate_evaluations: int = 0
    evaluations: int = 0  # material evaluations beyond Newton's (probes included)


def _at_most(value: float, bound: float) -> bool:
    return value <= bound * (1 + 1e-9)


class Strategy:
    """The interface, and strategy "strict": only converged attempts are committed.

    ``stalls``: the ACCEPTED_* reasons it gives that count as a stalled step (no easy
    step, :func:`fem.stepping.run_steps` grows the increment only by ``grow_after``)."""

    name = "strict"
    stalls: tuple = ()

    def __init__(self, steps, newton):
        self.steps = steps
        self.newton = newton

    def prepare(self, problem, material, program) -> None:
        """Once per run, before step 0 (or a restart); ``program`` the
        :class:`fem.stepping.LoadProgram`."""

    def options(self, attempt: Attempt):
        """The Newton options of an attempt."""
        return self.newton

    def solve(self, problem, material, attempt: Attempt, on_iteration, guess):
        """Newton for the attempt, from its committed displacement."""
        return newton_solve(problem, material, attempt.u, attempt.load, self.options(attempt),
                            on_iteration, guess=guess)

    def judge(self, problem, material, result, attempt: Attempt) -> Verdict:
        """The verdict on a solve: here its own reason (converged: commit)."""
        return Verdict(StepReason(int(result.reason)), result.state, attempt.load)


class Certified(Strategy):
    """As strict; a step may be committed unconverged as ACCEPTED_CERTIFIED
    (:func:`certify`) after a cut, at an increment ≤ ``acceptance_increment``, its whole
    budget spent (no rate, stagnation or divergence stop in such an attempt)."""

    name = "certified"
    stalls = (StepReason.ACCEPTED_CERTIFIED,)

    def eligible(self, attempt: Attempt) -> bool:
        steps = self.steps
        return _at_most(attempt.dt, steps.acceptance_increment) \
            and (attempt.cuts > 0 or _at_most(attempt.dt, steps.min_increment))

    def options(self, attempt: Attempt):
        # an attempt that could be accepted spends its whole budget (the rate test
        # decides at its end whether it had stopped converging)
        if self.eligible(attempt):
            return replace(self.newton, rate_window=0, stagnation_iterations=0,
                           divergence_factor=0.0)
        return self.newton

    def judge(self, problem, material, result, attempt: Attempt) -> Verdict:
        verdict = super().judge(problem, material, result, attempt)
        if result.converged or not self.eligible(attempt):
            return verdict
        accepted, state, cert, n = certify(problem, material, result, self.steps, self.newton)
        verdict.certificate, verdict.certificate_evaluations, verdict.evaluations = cert, n, n
        if accepted is not None:
            verdict.reason, verdict.state = accepted, state
        return verdict


class Floor(Strategy):
    """A stalled attempt's best iterate committed as ACCEPTED_AT_FLOOR at a measured
    floor and under ``accept_cap`` (:func:`accept_at_floor`)."""

    name = "floor"
    stalls = (StepReason.ACCEPTED_AT_FLOOR,)

    def judge(self, problem, material, result, attempt: Attempt) -> Verdict:
        verdict = super().judge(problem, material, result, attempt)
        if result.converged or not _at_most(attempt.dt, self.steps.accept_max_increment):
            return verdict
        accepted, state, floor, n_probe, n_eval = accept_at_floor(problem, material, result,
                                                                  self.steps)
        verdict.floor, verdict.probe_evaluations, verdict.evaluations = floor, n_probe, n_eval
        if accepted is not None:
            verdict.reason, verdict.state = accepted, state
        return verdict


class Carry(Floor):
    """As "floor" with the cap only (ACCEPTED_CARRIED)."""

    name = "carry"
    stalls = (StepReason.ACCEPTED_CARRIED,)


class ViscousStrategy(Strategy):
    """Every solve regularised by ``η K0 (u − u_n)`` (:class:`fem.acceleration.Viscous`);
    a converged attempt is ACCEPTED_REGULARIZED under ``accept_cap``, else
    DIVERGED_ABOVE_CAP."""

    name = "viscous"

    def prepare(self, problem, material, program) -> None:
        if getattr(material, "initial_tangent", None) is None:
            raise ValueError("strategy 'viscous' needs material.initial_tangent() (the "
                             "(ngp, 3, 3) tangent of the prepared state) for K0")
        self.matrix = self.steps.viscosity * \
            problem.assembler.stiffness(material.initial_tangent())

    def solve(self, problem, material, attempt: Attempt, on_iteration, guess):
        return newton_solve(problem, material, attempt.u, attempt.load, self.newton,
                            on_iteration, self.matrix, guess=guess)

    def judge(self, problem, material, result, attempt: Attempt) -> Verdict:
        verdict = super().judge(problem, material, result, attempt)
        if result.converged:
            state = result.state
            relative = state.residual_norm / state.reference_norm \
                if state.reference_norm > 0 else np.inf
            verdict.reason = StepReason.ACCEPTED_REGULARIZED \
                if relative <= self.steps.accept_cap else StepReason.DIVERGED_ABOVE_CAP
        return verdict


STRATEGY_CLASSES: dict = {}


def register(cls):
    """Make a strategy class selectable by its ``name``."""
    STRATEGY_CLASSES[cls.name] = cls
    return cls


for _cls in (Strategy, Certified, Floor, Carry, ViscousStrategy):
    register(_cls)
Strict = Strategy


def make_strategy(steps, newton) -> Strategy:
    """The strategy ``steps.strategy`` names, for ``steps`` and ``newton``."""
    return STRATEGY_CLASSES[steps.strategy](steps, newton)


def accept_at_floor(problem, material, result, steps):
    """Decide on the best iterate of a stalled solve (strategies "floor" and "carry").

    Returns ``(reason or None, state to commit, floor or None, probe evaluations, all
    evaluations)``; on acceptance the material's trial state is that state.
    """
    best = result.best
    if best is None or result.reason not in ACCEPTABLE:
        return None, None, None, 0, 0
    relative = best.residual_norm / best.reference_norm if best.reference_norm > 0 else np.inf
    if not relative <= steps.accept_cap:
        return None, None, None, 0, 0  # above the cap: no probe can make it acceptable
    floor, probe_evaluations = None, 0
    if steps.strategy == "floor":
        floor = measure_floor(problem, material, best, result.trail, steps.floor_probes,
                              steps.floor_factor)
        probe_evaluations = floor.evaluations
        if not best.residual_norm <= floor.value:
            return None, None, floor, probe_evaluations, probe_evaluations
    state, evaluations = best, probe_evaluations
    if probe_evaluations or best is not result.state:
        # the trial state to commit (its tangent is formed before the commit)
        state = evaluate_state(problem, material, best.u, tangent=False)
        evaluations += 1
    relative = state.residual_norm / state.reference_norm if state.reference_norm > 0 else np.inf
    ok = state.finite and np.all(state.status == 0) and relative <= steps.accept_cap and \
        (floor is None or state.residual_norm <= floor.value)
    if not ok:
        return None, None, floor, probe_evaluations, evaluations
    reason = StepReason.ACCEPTED_AT_FLOOR if floor is not None else StepReason.ACCEPTED_CARRIED
    return reason, state, floor, probe_evaluations, evaluations


def evaluate_strain(material, strain: np.ndarray):
    """The material's stress at a strain field (ngp, 3) that need not be compatible (a
    bracket per point), residual only; ``(stress, ok)``."""
    stress, _, status, _, _ = material_response(material, strain, tangent=False)
    return stress, bool(np.all(np.isfinite(stress)) and np.all(np.asarray(status) == 0))


def certify(problem, material, result, steps, newton):
    """Decide on the best iterate of a solve that stopped converging.

    Returns ``(reason or None, state to commit, certificate columns, evaluations)``. Only
    an attempt after a cut, at an increment ≤ ``acceptance_increment``, gets here, and it
    has run its whole Newton budget (no rate stop); it is refused at once if the rate test
    (``rate_window``, ``rate_stop``) says its residual was still falling at the end. The
    evaluations are new ones, none of them one of Newton's residuals:

    - *repeatable*: ``u*`` (the best iterate) is evaluated again, twice in a row and
      last (it is then the material's trial state, to be committed); both out-of-balance
      forces must equal the best iterate's to REPEAT_TOL — a response that depends on
      how often it was called (at least one that alternates with it) is refused;
    - *a located jump explains the residual*: per Gauss point, the strain segment from
      ``ε*`` to the strain of the farthest of Newton's last CERTIFICATE_TRAIL iterates
      (the region Newton explored; a jump it cycles across lies in it) is bisected, up
      to BISECTIONS times, every point its own segment in one evaluation of the field
      per bisection, keeping the half over which that point's stress changes more. The
      located changes ``Δσ_g``, mapped through Bᵀ to nodal forces, have a stress-equivalent norm ``j_k`` [Pa] at bisection k: a
      smooth or kinked response halves it at every bisection, a jump keeps its whole
      size, so the bisections stop once ``j_k ≥ JUMP_PERSISTS · j_{k−1}`` (k ≥ 2: what
      is left is jumps), and ``j = j_k`` is the jump that the response makes within
      the region; a change that still halves after BISECTIONS is no jump (refused).
      The step is accepted iff the residual
      ``s`` [Pa] ≤ ``certify_factor · j``, ``s ≤ accept_stress_cap`` and the relative
      residual ≤ ``accept_cap``.

    A response that Newton merely approaches slowly, or whose kinks (loading/unloading)
    it cycles across, has ``j ≪ s`` and is refused (then cut, as in strict mode).
    """
    def refused(why, **figures):
        return None, None, {**NO_CERTIFICATE, "certificate": f"refused-{why}", **figures}

    best = result.best
    if best is None or result.reason not in ACCEPTABLE:
        return (*refused("no-best"), 0)
    if newton.rate_window and not stopped_converging(result.merits, newton.rate_window,
                                                      newton.rate_stop):
        return (*refused("still-converging"), 0)  # the budget ran out, not the progress
    relative = best.residual_norm / best.reference_norm if best.reference_norm > 0 else np.inf
    if not (relative <= steps.accept_cap and best.stress_residual <= steps.accept_stress_cap):
        return (*refused("above-cap"), 0)
    recent = [u for u, _ in result.trail[-CERTIFICATE_TRAIL:]]
    gaps = [float(np.linalg.norm(u - best.u)) for u in recent]
    if not gaps or max(gaps) == 0.0:
        return (*refused("no-spread"), 0)
    asm = problem.assembler
    lo = best.strain.copy()
    hi = asm.strain(recent[int(np.argmax(gaps))])
    bracket = float(np.max(np.abs(hi - lo)))
    s_lo = best.stress.copy()
    s_hi, ok = evaluate_strain(material, hi)
    n = 1
    located = [problem.stress_residual(asm.internal_force(s_hi - s_lo))]
    persists = False
    for level in range(1, BISECTIONS + 1):
        if not ok:
            break
        mid = 0.5 * (lo + hi)
        s_mid, ok = evaluate_strain(material, mid)
        n += 1
        left = np.sum((s_mid - s_lo) ** 2, axis=1) >= np.sum((s_hi - s_mid) ** 2, axis=1)
        hi, s_hi = np.where(left[:, None], mid, hi), np.where(left[:, None], s_mid, s_hi)
        lo, s_lo = np.where(left[:, None], lo, mid), np.where(left[:, None], s_lo, s_mid)
        located.append(problem.stress_residual(asm.internal_force(s_hi - s_lo)))
        if level >= 2 and located[-1] >= JUMP_PERSISTS * located[-2]:
            persists = True  # the change no longer halves with the segment: a jump
            break
    figures = {"bracket_strain": bracket}
    if not ok:
        return (*refused("bracket-failed", **figures), n)
    # twice in a row: a response that alternates with the call count differs in one of them
    twice = [evaluate_state(problem, material, best.u, tangent=False) for _ in range(2)]
    again = twice[-1]
    n += 2
    if not all(a.finite and np.all(a.status == 0) for a in twice):
        return (*refused("bracket-failed", **figures), n)
    free = problem.free_dofs
    drift = max(float(np.linalg.norm((a.internal_force - best.internal_force)[free]))
                for a in twice)
    figures["repeat_stress"] = again.stress_residual
    if not drift <= REPEAT_TOL * max(best.residual_norm, 1e-300):
        return (*refused("not-repeatable", **figures), n)
    jump = located[-1]
    figures["jump_stress"] = jump
    if not (persists and again.stress_residual <= steps.certify_factor * jump):
        return (*refused("no-jump", **figures), n)
    cert = {**NO_CERTIFICATE, "certificate": "located-jump", **figures}
    return StepReason.ACCEPTED_CERTIFIED, again, cert, n



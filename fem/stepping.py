"""Adaptive load stepping: cut on divergence, grow after easy steps, stop cleanly.

The load program is a list of targets of the scalar ``load`` (the axial strain of the
biaxial specimen) visited in turn from ``start``; the controller advances a pseudo-time
``time`` = cumulative |Δload| and never steps over a target. Each attempt runs Newton from
the committed state; only a converged attempt is committed (material ``commit()`` and the
displacement). A diverged attempt is retried with ``increment · cut_factor``; an attempt at
the minimum increment that fails stops the run with ``completed = False`` and the reason,
after the observers have seen every committed step. After a converged attempt, a material
whose ``suggested_step_factor`` is < 1 gets the step redone with that fraction (not below
the minimum increment). After ``easy_iterations`` or fewer iterations the increment grows
by ``grow_factor`` up to ``max_increment``, and never past the program's largest span
between two consecutive targets (every attempt is clipped at its target by then: the
bound changes no step, it keeps the increment finite over many targets). With ``grow_after`` = K > 0 it also grows after
K consecutive steps committed without a cut at the same increment, however many iterations
they took and whatever their reason (a run past its peak, whose steps are never "easy",
otherwise keeps the smallest increment a cut ever gave it); the K steps are read from the
records (each step's time increment and cuts), so a resumed run decides as the
uninterrupted one. A step clipped at a target, or redone smaller at the material's
request, ends such a run of steps. Steps accepted at a floor count: a run past its peak
may then grow into increments that stall above the cap again and be cut (one failed
attempt every K + 1 steps at worst), which on the default specimen at χ* = 2 still cost
16 % fewer REV evaluations than staying small (cases/README.md).

Restart: after every committed step, observers with ``on_commit(controller)`` get the
controller state (:func:`controller_state`: ``step``, ``time``, ``increment``, ``reason``,
``u`` and the ``records`` so far); ``run_steps(..., start=controller)`` continues from
such a state (the material must hold the matching committed state) and reproduces the
uninterrupted run bit for bit. An ``on_commit`` that returns a non-empty string stops the
run there (``RunResult.interrupted`` holds it): that is how a signal ends a run cleanly.

Guards: a program going nowhere (zero duration) and a problem without Dirichlet DOFs are
refused up front; a converged solve whose displacement is not finite is treated as
``DIVERGED_NAN`` and cut, so a NaN never reaches a committed state.

Strategies (``StepOptions.strategy``) for a response that makes convergence impossible
(DEM REVs near their peak; :class:`fem.materials.StaircaseSoftening`). None of them hides
anything: a step committed without convergence gets its own reason, and every record
carries the true out-of-balance force of its committed state against the *total* external
and reaction forces (``residual_norm``, ``relative_residual``).

- ``"strict"`` (default): only converged attempts are committed (the behaviour above).
- ``"certified"``: as strict, except that a step may be committed unconverged, as
  ACCEPTED_CERTIFIED, when all of these hold: it was cut at least once (or is at the
  minimum increment) and its increment is ≤ :attr:`StepOptions.acceptance_increment`
  (a quarter of ``max_increment`` unless ``accept_max_increment`` is smaller); that
  attempt ran its whole Newton budget (the rate test does not stop it) and the rate
  test says its residual had stopped falling at the end; its best iterate is repeatable
  (evaluated twice more, the same out-of-balance force); and a jump located by per-point
  bisection of the region Newton explored explains its residual (:func:`_certify`). The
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

Predictor (``StepOptions.predictor``): ``"tangent"`` (default) starts every attempt at the
committed state and imposes the prescribed increment through its tangent;
``"extrapolate"`` starts at ``u + (dt/dt_last)(u − u_previous)`` with ``u_D`` imposed —
the committed path continued, softening included, which the REV's stiff tangent cannot
predict (one evaluation and one solve fewer per attempt, and fewer iterations: −30 % REV
evaluations on the default case, cases/README.md). Not across a turn of the load
program, nor at step 1; ``u_previous`` is part of the controller state, so a restart
continues bit for bit.

An accepted state that is not the material's last evaluation (after probes, or when the
best iterate was not the last one) is evaluated once more before ``commit()``; the
decision is taken on that evaluation. Tangents (:mod:`fem.newton`): the initial state,
the probes and that re-evaluation are residual-only evaluations of a material with
``form_tangent``; the state about to be committed gets its tangent formed (the next
step's first iterate starts from it), and a tangent that fails there makes the attempt
a DIVERGED_MATERIAL_FAILURE, cut like any other. Step records: the columns of
:func:`_step_record` plus ``relative_residual``, ``floor`` [N/m] (the floor if it was
measured for the committed attempt; 0.0 and ``floor_method`` "none" otherwise, so that
every number in a record is finite), ``floor_method``, ``floor_evaluations`` (probe
evaluations of the step, all attempts), ``material_evaluations`` (every material
evaluation of the step: Newton, line search, probes, re-evaluation) and
``tangent_formations`` (tangents the step formed: Newton's, all attempts, and the
committed state's). :func:`step_summary` counts them.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from fem.floor import measure_floor
from fem.newton import (NewtonOptions, Reason, _stopped_converging, evaluate_state,
                        form_tangent, material_response, newton_solve)

__all__ = ["LoadProgram", "StepOptions", "RunResult", "run_steps", "controller_state",
           "step_summary", "material_failure", "STRATEGIES"]

STRATEGIES = ("strict", "certified", "floor", "carry", "viscous")
PREDICTORS = ("tangent", "extrapolate")
# Newton stops after which "certified", "floor" and "carry" may accept the best iterate
ACCEPTABLE = (Reason.DIVERGED_MAX_IT, Reason.DIVERGED_STAGNATION, Reason.DIVERGED_LINE_SEARCH,
              Reason.DIVERGED_RATE)
REPEAT_TOL = 1e-9  # certified: re-evaluating the best iterate moves its residual by ≤ this × it
CERTIFICATE_TRAIL = 8  # certified: the bracket goes to the farthest of this many last iterates
BISECTIONS = 10  # certified: at most this many halvings of each point's bracket ...
JUMP_PERSISTS = 0.8  # ... ended once the located change falls by less than this factor


@dataclass(frozen=True)
class LoadProgram:
    targets: tuple  # successive values of the load reached in turn [load units]
    start: float = 0.0  # load at time 0
    name: str = "load"  # what the load is, in the run's messages (e.g. "axial strain")

    def __post_init__(self):
        targets = tuple(float(t) for t in np.atleast_1d(self.targets))
        if not targets:
            raise ValueError("targets must hold at least one load value")
        if not all(np.isfinite(t) for t in targets) or not np.isfinite(self.start):
            raise ValueError("targets and start must be finite")
        object.__setattr__(self, "targets", targets)
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name = {self.name!r} must be a non-empty string")
        if all(t == float(self.start) for t in targets):
            raise ValueError(f"targets = {list(targets)!r} all equal the start load "
                             f"{float(self.start)!r}: the program goes nowhere (valid: at "
                             f"least one target different from the start)")

    @property
    def knots(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, loads) of the piecewise-linear program, both (n_targets + 1,)."""
        loads = np.array((self.start,) + self.targets)
        times = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(loads)))])
        return times, loads

    @property
    def duration(self) -> float:
        return float(self.knots[0][-1])

    def load(self, t: float) -> float:
        times, loads = self.knots
        return float(np.interp(t, times, loads))

    def next_knot(self, t: float) -> float:
        times, _ = self.knots
        later = times[times > t * (1 + 1e-12) + 1e-300]
        return float(later[0]) if later.size else self.duration


@dataclass(frozen=True)
class StepOptions:
    initial_increment: float  # first |Δload| tried [load units]
    min_increment: float  # below this the run stops [load units]
    max_increment: float = np.inf  # [load units]
    cut_factor: float = 0.5  # increment multiplier after a failure, in (0, 1)
    grow_factor: float = 1.5  # increment multiplier after an easy step, >= 1
    easy_iterations: int = 4  # a step with at most this many iterations is easy
    max_steps: int = 100_000  # committed steps before giving up
    strategy: str = "strict"  # "strict" | "floor" | "carry" | "viscous" (module docstring)
    accept_cap: float = 2e-2  # floor, carry, viscous: largest relative residual accepted [-]
    floor_factor: float = 8.0  # floor: floor = floor_factor · ECnoise noise level [-]
    floor_probes: int = 6  # floor: m, residual evaluations along the probe line
    viscosity: float = 0.0  # viscous: η of η·K0·(u − u_n) [-]
    accept_max_increment: float = np.inf  # floor, carry: accept only at increments ≤ this
    grow_after: int = 0  # K > 0: also grow after K uncut steps at one increment; 0 off
    predictor: str = "tangent"  # first iterate: "tangent" | "extrapolate" (module docstring)
    certify_factor: float = 2.0  # certified: residual ≤ this × the bracketed jump [-]
    accept_stress_cap: float = np.inf  # certified: largest stress residual accepted [Pa]

    def __post_init__(self):
        for name in ("initial_increment", "min_increment", "max_increment"):
            value = getattr(self, name)
            if not (value > 0):
                raise ValueError(f"{name} = {value!r} is outside the valid range (0, inf]")
        if not (self.min_increment <= self.initial_increment <= self.max_increment):
            raise ValueError(
                f"need min_increment <= initial_increment <= max_increment, got "
                f"{self.min_increment!r}, {self.initial_increment!r}, {self.max_increment!r}"
            )
        if not (0 < self.cut_factor < 1):
            raise ValueError(f"cut_factor = {self.cut_factor!r} is outside the valid range (0, 1)")
        if not (self.grow_factor >= 1 and np.isfinite(self.grow_factor)):
            raise ValueError(f"grow_factor = {self.grow_factor!r} is outside the valid range [1, inf)")
        for name in ("easy_iterations", "max_steps"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name} = {value!r} must be an integer >= 1")
        if int(self.grow_after) != self.grow_after or self.grow_after < 0:
            raise ValueError(f"grow_after = {self.grow_after!r} must be an integer >= 0 "
                             f"(0 = off)")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy = {self.strategy!r} is not one of {STRATEGIES}")
        if not (0 < self.accept_cap <= 1):
            raise ValueError(f"accept_cap = {self.accept_cap!r} is outside the valid range (0, 1]")
        if not (self.floor_factor > 0 and np.isfinite(self.floor_factor)):
            raise ValueError(f"floor_factor = {self.floor_factor!r} is outside the valid range "
                             f"(0, inf)")
        if int(self.floor_probes) != self.floor_probes or not (4 <= self.floor_probes <= 64):
            raise ValueError(f"floor_probes = {self.floor_probes!r} must be an integer in [4, 64]")
        if not (self.accept_max_increment > 0):
            raise ValueError(f"accept_max_increment = {self.accept_max_increment!r} is outside "
                             f"the valid range (0, inf]")
        if self.predictor not in PREDICTORS:
            raise ValueError(f"predictor = {self.predictor!r} is not one of {PREDICTORS}")
        if not (self.certify_factor > 0 and np.isfinite(self.certify_factor)):
            raise ValueError(f"certify_factor = {self.certify_factor!r} is outside the valid "
                             f"range (0, inf)")
        if not (self.accept_stress_cap > 0):
            raise ValueError(f"accept_stress_cap = {self.accept_stress_cap!r} is outside the "
                             f"valid range (0, inf] Pa")
        if not (self.viscosity >= 0 and np.isfinite(self.viscosity)):
            raise ValueError(f"viscosity = {self.viscosity!r} is outside the valid range [0, inf)")
        if (self.strategy == "viscous") != (self.viscosity > 0):
            raise ValueError(f"viscosity = {self.viscosity!r} with strategy = {self.strategy!r}: "
                             f"valid is viscosity in (0, inf) with strategy 'viscous' and "
                             f"viscosity = 0 otherwise")

    @property
    def acceptance_increment(self) -> float:
        """The largest increment at which a step may be accepted unconverged: for
        "floor" and "carry" ``accept_max_increment``; for "certified" the smaller of it and
        a quarter of ``max_increment`` (of ``initial_increment`` when that is infinite),
        so that a smaller increment is always tried before an acceptance."""
        if self.strategy != "certified":
            return float(self.accept_max_increment)
        scale = self.max_increment if np.isfinite(self.max_increment) else self.initial_increment
        return float(min(self.accept_max_increment, 0.25 * scale))


@dataclass
class RunResult:
    completed: bool  # the whole program was traversed
    reason: Reason  # the reason of the last Newton solve
    message: str
    u: np.ndarray  # committed displacement [m]
    steps: list = field(default_factory=list)  # committed step records (step 0 = initial)
    interrupted: str = ""  # why an on_commit observer stopped the run ("" = it did not)
    failed_step_evaluations: int = 0  # material evaluations of the step that stopped the run
    # (its attempts are in no step record; 0 when the run completed or was interrupted)


def _where(program: LoadProgram, t: float) -> str:
    """Where a run stands, in its messages: the load by its name and the share of the
    program's path (time ÷ duration) — the load alone is ambiguous once a program turns."""
    return (f"{program.name} {program.load(t):.6g}, {100 * t / program.duration:.3g} % of "
            f"the load program")


def _notify(observers, method, *args):
    for obs in observers:
        fn = getattr(obs, method, None)
        if fn is not None:
            fn(*args)


def _step_record(problem, step, t, load, state, iterations, cuts, reason, wall):
    height = problem.info.get("height")
    return {"step": step, "time": t, "load": load,
            "axial_strain": float(np.mean(state.u[problem.reaction_dofs])) / height
            if height else np.nan,
            "top_reaction": problem.reaction(state.internal_force),
            "iterations": iterations, "cuts": cuts, "reason": reason,
            "residual_norm": state.residual_norm, "stress_residual": state.stress_residual,
            "wall_time": wall}


def material_failure(material, state) -> str:
    """Which Gauss point failed and why: ``"gauss point 5: NOT_BALANCED (+2 more)"``.

    The reason is the material's own name for its status code
    (``material.describe_status(code)``, optional; else ``"status <code>"``)."""
    bad = np.flatnonzero(np.asarray(state.status))
    if bad.size == 0:
        return ""
    g = int(bad[0])
    code = int(state.status[g])
    describe = getattr(material, "describe_status", None)
    name = describe(code) if describe is not None else f"status {code}"
    more = f" (+{bad.size - 1} more)" if bad.size > 1 else ""
    return f"gauss point {g}: {name}{more}"


def _relative(state) -> float:
    return state.residual_norm / max(state.reference_norm, 1e-300)  # as step 0's


def _floor_columns(floor, floor_evaluations: int, material_evaluations: int,
                   tangent_formations: int = 0) -> dict:
    return {"floor": 0.0 if floor is None else float(floor.value),
            "floor_method": "none" if floor is None else floor.method,
            "floor_evaluations": int(floor_evaluations),
            "material_evaluations": int(material_evaluations),
            "tangent_formations": int(tangent_formations)}


NO_CERTIFICATE = {"certificate": "none", "jump_stress": 0.0, "repeat_stress": 0.0,
                  "bracket_strain": 0.0, "certificate_evaluations": 0}


def _certificate_columns(cert: dict | None, evaluations: int) -> dict:
    """The certificate of the committed (or refused) attempt, and the step's evaluations
    spent on certificates (:func:`_certify`); finite numbers everywhere."""
    out = dict(NO_CERTIFICATE if cert is None else cert)
    out["certificate_evaluations"] = int(evaluations)
    return out


def step_summary(records) -> dict:
    """Counts over step records (step 0 left out): ``steps``, ``converged_steps``,
    ``accepted_steps`` (any ACCEPTED_* reason), ``accepted_by_reason`` {name: count},
    ``max_accepted_relative_residual`` (0.0 when none), ``material_evaluations`` and
    ``floor_evaluations`` and ``tangent_formations`` (totals)."""
    steps = [r for r in records if r["step"] > 0]
    accepted = [r for r in steps if Reason[r["reason"]].accepted]
    by_reason: dict = {}
    for r in accepted:
        by_reason[r["reason"]] = by_reason.get(r["reason"], 0) + 1
    return {"steps": len(steps),
            "converged_steps": sum(Reason[r["reason"]].converged for r in steps),
            "accepted_steps": len(accepted), "accepted_by_reason": by_reason,
            "max_accepted_relative_residual":
                max((float(r["relative_residual"]) for r in accepted), default=0.0),
            "max_accepted_stress_residual":
                max((float(r.get("stress_residual", np.nan)) for r in accepted), default=0.0),
            "max_stress_residual":
                max((float(r.get("stress_residual", np.nan)) for r in steps), default=0.0),
            "certificate_evaluations":
                sum(int(r.get("certificate_evaluations", 0)) for r in steps),
            "material_evaluations": sum(int(r.get("material_evaluations", 0)) for r in steps),
            "floor_evaluations": sum(int(r.get("floor_evaluations", 0)) for r in steps),
            "tangent_formations": sum(int(r.get("tangent_formations", 0)) for r in steps)}


def _accept(problem, material, result, steps: StepOptions):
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
    reason = Reason.ACCEPTED_AT_FLOOR if floor is not None else Reason.ACCEPTED_CARRIED
    return reason, state, floor, probe_evaluations, evaluations


def _evaluate_strain(material, strain: np.ndarray):
    """The material's stress at a strain field (ngp, 3) that need not be compatible (a
    bracket per point), residual only; ``(stress, ok)``."""
    stress, _, status, _, _ = material_response(material, strain, tangent=False)
    return stress, bool(np.all(np.isfinite(stress)) and np.all(np.asarray(status) == 0))


def _certify(problem, material, result, steps: StepOptions, newton: NewtonOptions):
    """Strategy "certified": decide on the best iterate of a solve that stopped converging.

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
    if newton.rate_window and not _stopped_converging(result.merits, newton.rate_window,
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
    s_hi, ok = _evaluate_strain(material, hi)
    n = 1
    located = [problem.stress_residual(asm.internal_force(s_hi - s_lo))]
    persists = False
    for level in range(1, BISECTIONS + 1):
        if not ok:
            break
        mid = 0.5 * (lo + hi)
        s_mid, ok = _evaluate_strain(material, mid)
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
    return Reason.ACCEPTED_CERTIFIED, again, cert, n


def calm_steps(records, increment: float, limit: int) -> int:
    """How many of the last committed steps (at most ``limit``) were taken at
    ``increment`` without a cut: the trailing run of records whose time step equals it
    (to 1e-9) and whose ``cuts`` is 0 (step 0, the initial state, never counts)."""
    n = 0
    for i in range(len(records) - 1, 0, -1):
        rec, prev = records[i], records[i - 1]
        dt = float(rec["time"]) - float(prev["time"])
        if int(rec["cuts"]) != 0 or not abs(dt - increment) <= 1e-9 * increment:
            break  # (a NaN time ends the run of calm steps too)
        n += 1
        if n >= limit:
            break
    return n


def controller_state(step: int, t: float, increment: float, reason: Reason, u, records,
                     u_previous=None) -> dict:
    """The step controller between two steps: all :func:`run_steps` needs to continue
    (``u_previous``: the committed displacement of the step before, which the
    extrapolating predictor needs; None before step 2)."""
    return {"step": int(step), "time": float(t), "increment": float(increment),
            "reason": Reason(reason).name, "u": np.array(u, dtype=np.float64),
            "records": [dict(r) for r in records],
            "u_previous": None if u_previous is None else np.array(u_previous,
                                                                   dtype=np.float64)}


def _extrapolated(problem, program: LoadProgram, u, u_previous, t: float, t_previous: float,
                  dt: float, load: float):
    """The first iterate along the committed path: ``u + (dt/dt_last)(u − u_previous)``
    with ``u_D(load)`` imposed, or None where there is no path to follow (no step before,
    or the load turns at ``t``)."""
    if u_previous is None or not (t > t_previous):
        return None
    before, now = program.load(t_previous), program.load(t)
    if np.sign(load - now) != np.sign(now - before) or now == before:
        return None  # the program turned: the last step's direction is no guide
    guess = u + (dt / (t - t_previous)) * (u - u_previous)
    guess[problem.dirichlet_dofs] = problem.dirichlet_values(load)
    return guess if np.all(np.isfinite(guess)) else None


def run_steps(problem, material, program: LoadProgram, steps: StepOptions,
              newton: NewtonOptions = NewtonOptions(), observers=(),
              start: dict | None = None) -> RunResult:
    """Traverse ``program`` with adaptive increments; see the module docstring.

    ``observers`` may define ``on_iteration(row: dict)`` (every Newton row, with ``step``,
    ``attempt``, ``time``, ``load`` added) and ``on_step(record: dict, state)`` (every
    committed step, and step 0 for the initial state; ``state`` is a
    :class:`fem.newton.State`), ``on_attempt(record: dict)`` (every attempt: ``step``,
    ``attempt``, ``time``, ``load``, ``increment``, ``iterations``, ``reason``,
    ``material_step_factor``, ``committed``, ``relative_residual`` of the state it would
    commit, ``failure`` (for DIVERGED_MATERIAL_FAILURE: the first failed Gauss point and
    its reason, :func:`material_failure`; else ""), ``floor``, ``floor_method``, and the
    step's ``floor_evaluations`` and
    ``material_evaluations`` so far) and ``on_commit(controller: dict) -> str | None``
    (after every committed step, see the module docstring). ``start``: a
    :func:`controller_state` to continue from (step 0 is then neither evaluated nor
    reported again).
    """
    if np.asarray(problem.dirichlet_dofs).size == 0:
        raise ValueError("the problem has no Dirichlet boundary (no prescribed DOF): its "
                         "stiffness is singular and no load can be applied")
    viscous = None
    if steps.strategy == "viscous":
        if getattr(material, "initial_tangent", None) is None:
            raise ValueError("strategy 'viscous' needs material.initial_tangent() (the "
                             "(ngp, 3, 3) tangent of the prepared state) for K0")
        viscous = steps.viscosity * problem.assembler.stiffness(material.initial_tangent())
    if start is None:
        u = np.zeros(problem.assembler.n_dofs)
        u[problem.dirichlet_dofs] = problem.dirichlet_values(program.start)
        t0 = time.perf_counter()
        state0 = evaluate_state(problem, material, u, tangent=False)  # never committed
        rec0 = _step_record(problem, 0, 0.0, program.start, state0, 0, 0, "INITIAL",
                            time.perf_counter() - t0)
        rec0["relative_residual"] = _relative(state0)
        rec0.update(_floor_columns(None, 0, 1))
        rec0.update(_certificate_columns(None, 0))
        records = [rec0]
        u_previous = None
        _notify(observers, "on_step", rec0, state0)
        t, increment, step = 0.0, steps.initial_increment, 0
        reason = Reason.CONVERGED_ATOL
    else:
        u = np.array(start["u"], dtype=np.float64)
        if u.shape != (problem.assembler.n_dofs,) or not np.all(np.isfinite(u)):
            raise ValueError(f"start: u must be finite with shape ({problem.assembler.n_dofs},)")
        records = [dict(r) for r in start["records"]]
        t, increment, step = float(start["time"]), float(start["increment"]), int(start["step"])
        reason = Reason[start["reason"]]
        if len(records) != step + 1:
            raise ValueError(f"start: {len(records)} records for step {step}")
        u_previous = start.get("u_previous")
        if u_previous is not None:
            u_previous = np.array(u_previous, dtype=np.float64)
            if u_previous.shape != u.shape or not np.all(np.isfinite(u_previous)):
                raise ValueError(f"start: u_previous must be finite with shape {u.shape}")

    end = program.duration
    tiny = 1e-12 * max(end, steps.min_increment)
    # the increment never grows past the program's largest span between two knots: every
    # attempt is clipped at the next knot already (knot - t <= span), so this changes no
    # step, only keeps the nominal increment finite (it grew to inf over many targets)
    span = max(float(np.max(np.diff(program.knots[0]))), steps.min_increment)
    while t < end - tiny:
        if step >= steps.max_steps:
            return RunResult(False, reason, f"stopped: max_steps = {steps.max_steps} reached "
                             f"at {_where(program, t)}", u, records)
        step += 1
        cuts, attempt = 0, 0
        evaluations, probe_evaluations, tangents, certificate_evaluations = 0, 0, 0, 0
        t_step = time.perf_counter()
        try_inc = min(increment, steps.max_increment)
        while True:
            attempt += 1
            knot = program.next_knot(t)
            clipped = try_inc >= knot - t - tiny
            dt = knot - t if clipped else try_inc
            load = program.load(t + dt)

            def on_iteration(row, _a=attempt, _t=t + dt, _l=load):
                _notify(observers, "on_iteration",
                        {"step": step, "attempt": _a, "time": _t, "load": _l, **row})

            guess = None
            if steps.predictor == "extrapolate" and step >= 2:
                guess = _extrapolated(problem, program, u, u_previous, t,
                                      float(records[-2]["time"]), dt, load)
            # certified: an attempt that could be accepted spends its whole budget (the
            # rate test decides at its end whether it had stopped converging)
            eligible = steps.strategy == "certified" \
                and dt <= steps.acceptance_increment * (1 + 1e-9) \
                and (cuts > 0 or dt <= steps.min_increment * (1 + 1e-9))
            options = replace(newton, rate_window=0, stagnation_iterations=0,
                              divergence_factor=0.0) if eligible else newton
            result = newton_solve(problem, material, u, load, options, on_iteration, viscous,
                                  guess=guess)
            evaluations += result.evaluations
            tangents += result.tangents
            if result.converged and not np.all(np.isfinite(result.state.u)):
                result.reason = Reason.DIVERGED_NAN  # never commit a non-finite state
            reason, state, floor, cert = result.reason, result.state, None, None
            if result.converged and viscous is not None:
                relative = state.residual_norm / state.reference_norm \
                    if state.reference_norm > 0 else np.inf
                reason = Reason.ACCEPTED_REGULARIZED if relative <= steps.accept_cap \
                    else Reason.DIVERGED_ABOVE_CAP
            elif not result.converged and eligible:
                accepted, accepted_state, cert, n_eval = _certify(problem, material, result,
                                                                   steps, newton)
                certificate_evaluations += n_eval
                evaluations += n_eval
                if accepted is not None:
                    reason, state = accepted, accepted_state
            elif not result.converged and steps.strategy in ("floor", "carry") \
                    and dt <= steps.accept_max_increment * (1 + 1e-9):
                accepted, accepted_state, floor, n_probe, n_eval = _accept(
                    problem, material, result, steps)
                probe_evaluations += n_probe
                evaluations += n_eval
                if accepted is not None:
                    reason, state = accepted, accepted_state
            factor = float(getattr(material, "suggested_step_factor", 1.0))
            retry_smaller = reason.committed and factor < 1.0 and dt > steps.min_increment * (1 + 1e-9)
            if reason.committed and not retry_smaller and not state.tangent_formed:
                form_tangent(material, state)  # the next step's first iterate needs it
                tangents += 1
                if np.any(state.status != 0):
                    reason = Reason.DIVERGED_MATERIAL_FAILURE
                elif not state.finite:
                    reason = Reason.DIVERGED_NAN
            failure = material_failure(material, state) \
                if reason == Reason.DIVERGED_MATERIAL_FAILURE else ""
            _notify(observers, "on_attempt",
                    {"step": step, "attempt": attempt, "time": t + dt, "load": load,
                     "increment": dt, "iterations": result.iterations, "reason": reason.name,
                     "material_step_factor": factor,
                     "committed": bool(reason.committed and not retry_smaller),
                     "relative_residual": _relative(state),
                     "stress_residual": state.stress_residual, "failure": failure,
                     **_floor_columns(floor, probe_evaluations, evaluations, tangents),
                     **_certificate_columns(cert, certificate_evaluations)})
            if reason.committed and not retry_smaller:
                break
            cuts += 1
            if retry_smaller:
                try_inc = max(dt * max(factor, 1e-3), steps.min_increment)
                continue
            if dt <= steps.min_increment * (1 + 1e-9):
                why = f" ({failure})" if failure else ""
                msg = (f"stopped: Newton {reason.name}{why} at the minimum increment "
                       f"{steps.min_increment:.3g} (step {step}, from {_where(program, t)}, "
                       f"towards {load:.6g}); {len(records) - 1} steps committed")
                return RunResult(False, reason, msg, u, records,
                                 failed_step_evaluations=evaluations)
            try_inc = max(dt * steps.cut_factor, steps.min_increment)

        material.commit()
        u_previous, u = u, state.u.copy()
        t = t + dt
        rec = _step_record(problem, step, t, load, state, result.iterations, cuts,
                           reason.name, time.perf_counter() - t_step)
        rec["relative_residual"] = _relative(state)
        rec.update(_floor_columns(floor, probe_evaluations, evaluations, tangents))
        rec.update(_certificate_columns(cert, certificate_evaluations))
        records.append(rec)
        _notify(observers, "on_step", rec, state)
        increment = try_inc  # the nominal increment, not one clipped at a target
        stalled = reason in (Reason.ACCEPTED_AT_FLOOR, Reason.ACCEPTED_CARRIED,
                             Reason.ACCEPTED_CERTIFIED)
        easy = result.iterations <= steps.easy_iterations and cuts == 0 and not stalled
        if easy or (steps.grow_after and increment < steps.max_increment and
                    calm_steps(records, increment, steps.grow_after) >= steps.grow_after):
            increment = min(increment * steps.grow_factor, steps.max_increment, span)
        stop = None
        if any(getattr(obs, "on_commit", None) is not None for obs in observers):
            ctrl = controller_state(step, t, increment, reason, u, records, u_previous)
            for obs in observers:
                fn = getattr(obs, "on_commit", None)
                said = fn(ctrl) if fn is not None else None
                stop = stop or said
        if stop:
            return RunResult(False, reason, f"interrupted: {stop} after step {step} "
                             f"({_where(program, t)})", u, records, interrupted=str(stop))
    return RunResult(True, reason, f"completed: {len(records) - 1} steps to "
                     f"{program.name} {program.load(t):.6g}", u, records)

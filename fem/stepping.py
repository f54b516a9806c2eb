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
(DEM REVs near their peak): classes of :mod:`fem.strategies` chosen by name, whose rules
that module states ("strict", the default, commits converged attempts only). None of them
hides anything: a step committed without convergence gets its own reason, and every record
carries the true out-of-balance force of its committed state against the *total* external
and reaction forces (``residual_norm``, ``relative_residual``).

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

import math
import time
from dataclasses import dataclass, field

import numpy as np

import fem.pathfollowing  # noqa: F401  (registers strategy "dissipation")
from fem.newton import NewtonOptions, Reason
from fem.options import check_options, option
from fem.state import evaluate_state, form_tangent
from fem.strategies import (NO_CERTIFICATE, STRATEGY_CLASSES, Attempt, StepReason, Verdict,
                            make_strategy)

__all__ = ["LoadProgram", "StepOptions", "RunResult", "run_steps", "controller_state",
           "step_summary", "material_failure", "STRATEGIES", "StepReason"]

STRATEGIES = tuple(STRATEGY_CLASSES)
PREDICTORS = ("tangent", "extrapolate")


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
    """The step controller's options, the ``[steps]`` table of a case (each field's range
    and unit in its metadata, :mod:`fem.options`; increments in load units)."""

    initial_increment: float = option(low=0.0, high=1.0, low_open=True)  # first |Δload| tried
    min_increment: float = option(low=1e-12, high=1.0)  # below this the run stops
    max_increment: float = option(np.inf, low=0.0, high=math.inf, low_open=True)
    cut_factor: float = option(0.5, low=0.0, high=1.0, low_open=True, high_open=True)
    # increment multiplier after an easy step (and after grow_after uncut steps)
    grow_factor: float = option(1.5, low=1.0, high=100.0)
    easy_iterations: int = option(4, low=1, high=10_000)  # at most this many: easy
    grow_after: int = option(0, low=0, high=10_000, unit="(0 = off)")  # K uncut steps: grow
    max_steps: int = option(100_000, low=1, high=10_000_000)  # committed steps before giving up
    strategy: str = "strict"  # a name of STRATEGIES (fem.strategies, module docstring)
    # floor, carry, viscous: largest relative residual accepted [-]
    accept_cap: float = option(2e-2, low=0.0, high=1.0, low_open=True)
    floor_factor: float = option(8.0, low=0.0, high=1e6, low_open=True)  # × ECnoise level
    floor_probes: int = option(6, low=4, high=64)  # floor: residual evaluations on the line
    viscosity: float = option(0.0, low=0.0, high=1e6)  # viscous: η of η·K0·(u − u_n) [-]
    # floor, carry, certified: accept only at increments ≤ this
    accept_max_increment: float = option(np.inf, low=0.0, high=math.inf, low_open=True)
    # certified: residual ≤ this × the bracketed jump [-]
    certify_factor: float = option(2.0, low=0.0, high=1e6, low_open=True)
    # certified: largest stress residual accepted
    accept_stress_cap: float = option(np.inf, low=0.0, high=math.inf, low_open=True, unit="Pa")
    predictor: str = "tangent"  # first iterate: "tangent" | "extrapolate" (module docstring)

    def __post_init__(self):
        check_options(self)
        if not (self.min_increment <= self.initial_increment <= self.max_increment):
            raise ValueError(
                f"need min_increment <= initial_increment <= max_increment, got "
                f"{self.min_increment!r}, {self.initial_increment!r}, {self.max_increment!r}"
            )
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy = {self.strategy!r} is not one of {STRATEGIES}")
        if self.predictor not in PREDICTORS:
            raise ValueError(f"predictor = {self.predictor!r} is not one of {PREDICTORS}")
        if (self.strategy == "viscous") != (self.viscosity > 0):
            raise ValueError(f"viscosity = {self.viscosity!r} with strategy = {self.strategy!r}: "
                             f"valid is viscosity in (0, 1e6] with strategy 'viscous' and "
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
    reason: StepReason  # the reason of the last attempt (or of the last committed step)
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


def flagged_points(material, state) -> int:
    """steps.csv's ``dynamic_points``: ``material.flagged_points(diagnostics)`` (optional;
    0 for a material that flags nothing)."""
    flag = getattr(material, "flagged_points", None)
    return int(flag(state.diagnostics)) if flag is not None else 0


def _relative(state) -> float:
    return state.residual_norm / max(state.reference_norm, 1e-300)  # as step 0's


def _floor_columns(floor, floor_evaluations: int, material_evaluations: int,
                   tangent_formations: int = 0) -> dict:
    return {"floor": 0.0 if floor is None else float(floor.value),
            "floor_method": "none" if floor is None else floor.method,
            "floor_evaluations": int(floor_evaluations),
            "material_evaluations": int(material_evaluations),
            "tangent_formations": int(tangent_formations)}


def _certificate_columns(cert: dict | None, evaluations: int) -> dict:
    """The certificate of the committed (or refused) attempt, and the step's evaluations
    spent on certificates (:func:`fem.strategies.certify`); finite numbers everywhere."""
    out = dict(NO_CERTIFICATE if cert is None else cert)
    out["certificate_evaluations"] = int(evaluations)
    return out


def step_summary(records) -> dict:
    """Counts over step records (step 0 left out): ``steps``, ``converged_steps``,
    ``accepted_steps`` (any ACCEPTED_* reason), ``accepted_by_reason`` {name: count},
    ``max_accepted_relative_residual`` (0.0 when none), ``material_evaluations`` and
    ``floor_evaluations`` and ``tangent_formations`` (totals)."""
    steps = [r for r in records if r["step"] > 0]
    accepted = [r for r in steps if StepReason[r["reason"]].accepted]
    by_reason: dict = {}
    for r in accepted:
        by_reason[r["reason"]] = by_reason.get(r["reason"], 0) + 1
    return {"steps": len(steps),
            "converged_steps": sum(StepReason[r["reason"]].converged for r in steps),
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


def controller_state(step: int, t: float, increment: float, reason, u, records,
                     u_previous=None) -> dict:
    """The step controller between two steps: all :func:`run_steps` needs to continue
    (``u_previous``: the committed displacement of the step before, which the
    extrapolating predictor needs; None before step 2)."""
    return {"step": int(step), "time": float(t), "increment": float(increment),
            "reason": StepReason(int(reason)).name, "u": np.array(u, dtype=np.float64),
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


@dataclass
class _Run:
    """The step controller between two steps (what :func:`controller_state` saves)."""
    u: np.ndarray
    records: list
    t: float
    increment: float
    step: int
    reason: StepReason
    u_previous: np.ndarray | None


@dataclass
class _Step:
    """The attempts of one step so far, and the one taken."""
    cuts: int = 0
    attempt: int = 0
    evaluations: int = 0
    probe_evaluations: int = 0
    tangents: int = 0
    certificate_evaluations: int = 0
    verdict: Verdict | None = None
    result: object = None
    dt: float = 0.0
    try_inc: float = 0.0
    wall: float = 0.0

    def columns(self) -> dict:
        v = self.verdict
        return {**_floor_columns(v.floor, self.probe_evaluations, self.evaluations,
                                 self.tangents),
                **_certificate_columns(v.certificate, self.certificate_evaluations)}


def _time(run: _Run, taken: _Step) -> float:
    """The pseudo-time of the state an attempt would commit."""
    time_ = taken.verdict.time
    return run.t + taken.dt if time_ is None else time_


def _begin(problem, material, program, observers, start, initial_increment) -> _Run:
    """Step 0 evaluated and reported, or the controller state ``start`` checked."""
    if start is None:
        u = np.zeros(problem.assembler.n_dofs)
        u[problem.dirichlet_dofs] = problem.dirichlet_values(program.start)
        t0 = time.perf_counter()
        state0 = evaluate_state(problem, material, u, tangent=False)  # never committed
        rec0 = _step_record(problem, 0, 0.0, program.start, state0, 0, 0, "INITIAL",
                            time.perf_counter() - t0)
        rec0["relative_residual"] = _relative(state0)
        rec0["dynamic_points"] = flagged_points(material, state0)
        rec0.update(_floor_columns(None, 0, 1))
        rec0.update(_certificate_columns(None, 0))
        _notify(observers, "on_step", rec0, state0)
        return _Run(u, [rec0], 0.0, initial_increment, 0, StepReason.CONVERGED_ATOL, None)
    u = np.array(start["u"], dtype=np.float64)
    if u.shape != (problem.assembler.n_dofs,) or not np.all(np.isfinite(u)):
        raise ValueError(f"start: u must be finite with shape ({problem.assembler.n_dofs},)")
    records = [dict(r) for r in start["records"]]
    run = _Run(u, records, float(start["time"]), float(start["increment"]),
               int(start["step"]), StepReason[start["reason"]], None)
    if len(records) != run.step + 1:
        raise ValueError(f"start: {len(records)} records for step {run.step}")
    u_previous = start.get("u_previous")
    if u_previous is not None:
        u_previous = np.array(u_previous, dtype=np.float64)
        if u_previous.shape != u.shape or not np.all(np.isfinite(u_previous)):
            raise ValueError(f"start: u_previous must be finite with shape {u.shape}")
    run.u_previous = u_previous
    return run


def _attempt(problem, material, program, steps, strategy, observers, run: _Run,
             taken: _Step, try_inc: float, tiny: float):
    """One attempt of step ``run.step`` at ``try_inc``: solved and judged by the strategy,
    the committed state's tangent formed, reported to ``on_attempt``. Returns whether it
    commits and the material's step factor."""
    taken.attempt += 1
    knot = program.next_knot(run.t)
    dt = knot - run.t if try_inc >= knot - run.t - tiny else try_inc
    load = program.load(run.t + dt)
    step, number = run.step, taken.attempt

    def on_iteration(row, _t=run.t + dt, _l=load):
        _notify(observers, "on_iteration",
                {"step": step, "attempt": number, "time": _t, "load": _l, **row})

    guess = None
    if steps.predictor == "extrapolate" and step >= 2:
        guess = _extrapolated(problem, program, run.u, run.u_previous, run.t,
                              float(run.records[-2]["time"]), dt, load)
    attempt = Attempt(step, number, run.t, dt, load, try_inc, taken.cuts, run.u, run.records)
    result = strategy.solve(problem, material, attempt, on_iteration, guess)
    taken.evaluations += result.evaluations
    taken.tangents += result.tangents
    if result.converged and not np.all(np.isfinite(result.state.u)):
        result.reason = Reason.DIVERGED_NAN  # never commit a non-finite state
    verdict = strategy.judge(problem, material, result, attempt)
    taken.probe_evaluations += verdict.probe_evaluations
    taken.certificate_evaluations += verdict.certificate_evaluations
    taken.evaluations += verdict.evaluations
    taken.verdict, taken.result, taken.dt = verdict, result, dt
    state = verdict.state
    factor = float(getattr(material, "suggested_step_factor", 1.0))
    retry_smaller = verdict.reason.committed and factor < 1.0 and \
        dt > steps.min_increment * (1 + 1e-9)
    if verdict.reason.committed and not retry_smaller and not state.tangent_formed:
        form_tangent(material, state)  # the next step's first iterate needs it
        taken.tangents += 1
        if np.any(state.status != 0):
            verdict.reason = StepReason.DIVERGED_MATERIAL_FAILURE
        elif not state.finite:
            verdict.reason = StepReason.DIVERGED_NAN
    commits = bool(verdict.reason.committed and not retry_smaller)
    failure = material_failure(material, state) \
        if verdict.reason == StepReason.DIVERGED_MATERIAL_FAILURE else ""
    _notify(observers, "on_attempt",
            {"step": step, "attempt": number, "time": _time(run, taken), "load": verdict.load,
             "increment": dt if verdict.time is None else abs(verdict.time - run.t), "iterations": result.iterations, "reason": verdict.reason.name,
             "material_step_factor": factor, "committed": commits,
             "relative_residual": _relative(state), "stress_residual": state.stress_residual,
             "failure": failure, **taken.columns()})
    return commits, retry_smaller, factor, failure


def _take_step(problem, material, program, steps, strategy, observers, run: _Run,
               tiny: float):
    """The attempts of the next step until one commits (a :class:`_Step`), cutting on a
    refusal; a :class:`RunResult` when it fails at the minimum increment."""
    taken = _Step()
    t_step = time.perf_counter()
    try_inc = min(run.increment, steps.max_increment)
    while True:
        commits, retry_smaller, factor, failure = _attempt(
            problem, material, program, steps, strategy, observers, run, taken, try_inc, tiny)
        if commits:
            break
        taken.cuts += 1
        dt = taken.dt
        if retry_smaller:
            try_inc = max(dt * max(factor, 1e-3), steps.min_increment)
            continue
        if dt <= steps.min_increment * (1 + 1e-9):
            why = f" ({failure})" if failure else ""
            reason = taken.verdict.reason
            msg = (f"stopped: Newton {reason.name}{why} at the minimum increment "
                   f"{steps.min_increment:.3g} (step {run.step}, from {_where(program, run.t)}, "
                   f"towards {taken.verdict.load:.6g}); {len(run.records) - 1} steps committed")
            return RunResult(False, reason, msg, run.u, run.records,
                             failed_step_evaluations=taken.evaluations)
        try_inc = max(dt * steps.cut_factor, steps.min_increment)
    taken.try_inc = try_inc
    taken.wall = time.perf_counter() - t_step
    return taken


def _commit(problem, material, steps, strategy, observers, run: _Run, taken: _Step,
            span: float) -> None:
    """Commit the step taken, record it, and set the next nominal increment."""
    verdict = taken.verdict
    material.commit()
    run.u_previous, run.u = run.u, verdict.state.u.copy()
    run.t = _time(run, taken)
    run.reason = verdict.reason
    rec = _step_record(problem, run.step, run.t, verdict.load, verdict.state,
                       taken.result.iterations, taken.cuts, verdict.reason.name, taken.wall)
    rec["relative_residual"] = _relative(verdict.state)
    rec["dynamic_points"] = flagged_points(material, verdict.state)
    rec.update(taken.columns())
    run.records.append(rec)
    _notify(observers, "on_step", rec, verdict.state)
    increment = taken.try_inc  # the nominal increment, not one clipped at a target
    stalled = verdict.reason in strategy.stalls
    easy = taken.result.iterations <= steps.easy_iterations and taken.cuts == 0 \
        and not stalled
    if easy or (steps.grow_after and increment < steps.max_increment and
                calm_steps(run.records, increment, steps.grow_after) >= steps.grow_after):
        increment = min(increment * steps.grow_factor, steps.max_increment, span)
    run.increment = increment


def _ask_to_stop(observers, run: _Run):
    """The first non-empty answer of the observers' ``on_commit`` (None: go on)."""
    stop = None
    if any(getattr(obs, "on_commit", None) is not None for obs in observers):
        ctrl = controller_state(run.step, run.t, run.increment, run.reason, run.u,
                                run.records, run.u_previous)
        for obs in observers:
            fn = getattr(obs, "on_commit", None)
            said = fn(ctrl) if fn is not None else None
            stop = stop or said
    return stop


def run_steps(problem, material, program: LoadProgram, steps: StepOptions,
              newton: NewtonOptions = NewtonOptions(), observers=(),
              start: dict | None = None) -> RunResult:
    """Traverse ``program`` with adaptive increments; see the module docstring.

    ``observers`` may define ``on_iteration(row: dict)`` (every Newton row, with ``step``,
    ``attempt``, ``time``, ``load`` added) and ``on_step(record: dict, state)`` (every
    committed step, and step 0 for the initial state; ``state`` is a
    :class:`fem.state.State`), ``on_attempt(record: dict)`` (every attempt: ``step``,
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
    strategy = make_strategy(steps, newton)
    strategy.prepare(problem, material, program)
    run = _begin(problem, material, program, observers, start, steps.initial_increment)
    end = program.duration
    tiny = 1e-12 * max(end, steps.min_increment)
    # the increment never grows past the program's largest span between two knots: every
    # attempt is clipped at the next knot already (knot - t <= span), so this changes no
    # step, only keeps the nominal increment finite (it grew to inf over many targets)
    span = max(float(np.max(np.diff(program.knots[0]))), steps.min_increment)
    while run.t < end - tiny:
        if run.step >= steps.max_steps:
            return RunResult(False, run.reason, f"stopped: max_steps = {steps.max_steps} "
                             f"reached at {_where(program, run.t)}", run.u, run.records)
        run.step += 1
        taken = _take_step(problem, material, program, steps, strategy, observers, run, tiny)
        if isinstance(taken, RunResult):
            return taken
        _commit(problem, material, steps, strategy, observers, run, taken, span)
        stop = _ask_to_stop(observers, run)
        if stop:
            return RunResult(False, run.reason, f"interrupted: {stop} after step {run.step} "
                             f"({_where(program, run.t)})", run.u, run.records,
                             interrupted=str(stop))
    return RunResult(True, run.reason, f"completed: {len(run.records) - 1} steps to "
                     f"{program.name} {program.load(run.t):.6g}", run.u, run.records)

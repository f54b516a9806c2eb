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
by ``grow_factor`` up to ``max_increment``.

Restart: after every committed step, observers with ``on_commit(controller)`` get the
controller state (:func:`controller_state`: ``step``, ``time``, ``increment``, ``reason``,
``u`` and the ``records`` so far); ``run_steps(..., start=controller)`` continues from
such a state (the material must hold the matching committed state) and reproduces the
uninterrupted run bit for bit. An ``on_commit`` that returns a non-empty string stops the
run there (``RunResult.interrupted`` holds it): that is how a signal ends a run cleanly.

Guards: a program going nowhere (zero duration) and a problem without Dirichlet DOFs are
refused up front; a converged solve whose displacement is not finite is treated as
``DIVERGED_NAN`` and cut, so a NaN never reaches a committed state.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fem.newton import NewtonOptions, Reason, evaluate_state, newton_solve

__all__ = ["LoadProgram", "StepOptions", "RunResult", "run_steps", "controller_state"]


@dataclass(frozen=True)
class LoadProgram:
    targets: tuple  # successive values of the load reached in turn [load units]
    start: float = 0.0  # load at time 0

    def __post_init__(self):
        targets = tuple(float(t) for t in np.atleast_1d(self.targets))
        if not targets:
            raise ValueError("targets must hold at least one load value")
        if not all(np.isfinite(t) for t in targets) or not np.isfinite(self.start):
            raise ValueError("targets and start must be finite")
        object.__setattr__(self, "targets", targets)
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


@dataclass
class RunResult:
    completed: bool  # the whole program was traversed
    reason: Reason  # the reason of the last Newton solve
    message: str
    u: np.ndarray  # committed displacement [m]
    steps: list = field(default_factory=list)  # committed step records (step 0 = initial)
    interrupted: str = ""  # why an on_commit observer stopped the run ("" = it did not)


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
            "residual_norm": state.residual_norm, "wall_time": wall}


def controller_state(step: int, t: float, increment: float, reason: Reason, u, records) -> dict:
    """The step controller between two steps: all :func:`run_steps` needs to continue."""
    return {"step": int(step), "time": float(t), "increment": float(increment),
            "reason": Reason(reason).name, "u": np.array(u, dtype=np.float64),
            "records": [dict(r) for r in records]}


def run_steps(problem, material, program: LoadProgram, steps: StepOptions,
              newton: NewtonOptions = NewtonOptions(), observers=(),
              start: dict | None = None) -> RunResult:
    """Traverse ``program`` with adaptive increments; see the module docstring.

    ``observers`` may define ``on_iteration(row: dict)`` (every Newton row, with ``step``,
    ``attempt``, ``time``, ``load`` added) and ``on_step(record: dict, state)`` (every
    committed step, and step 0 for the initial state; ``state`` is a
    :class:`fem.newton.State`), ``on_attempt(record: dict)`` (every attempt) and
    ``on_commit(controller: dict) -> str | None`` (after every committed step, see the
    module docstring). ``start``: a :func:`controller_state` to continue from (step 0 is
    then neither evaluated nor reported again).
    """
    if np.asarray(problem.dirichlet_dofs).size == 0:
        raise ValueError("the problem has no Dirichlet boundary (no prescribed DOF): its "
                         "stiffness is singular and no load can be applied")
    if start is None:
        u = np.zeros(problem.assembler.n_dofs)
        u[problem.dirichlet_dofs] = problem.dirichlet_values(program.start)
        t0 = time.perf_counter()
        state0 = evaluate_state(problem, material, u)
        rec0 = _step_record(problem, 0, 0.0, program.start, state0, 0, 0, "INITIAL",
                            time.perf_counter() - t0)
        rec0["relative_residual"] = state0.residual_norm / max(state0.reference_norm, 1e-300)
        records = [rec0]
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

    end = program.duration
    tiny = 1e-12 * max(end, steps.min_increment)
    while t < end - tiny:
        if step >= steps.max_steps:
            return RunResult(False, reason, f"stopped: max_steps = {steps.max_steps} reached "
                             f"at time {t:.6g} of {end:.6g}", u, records)
        step += 1
        cuts, attempt = 0, 0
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

            result = newton_solve(problem, material, u, load, newton, on_iteration)
            if result.converged and not np.all(np.isfinite(result.state.u)):
                result.reason = Reason.DIVERGED_NAN  # never commit a non-finite state
            reason = result.reason
            factor = float(getattr(material, "suggested_step_factor", 1.0))
            retry_smaller = result.converged and factor < 1.0 and dt > steps.min_increment * (1 + 1e-9)
            _notify(observers, "on_attempt",
                    {"step": step, "attempt": attempt, "time": t + dt, "load": load,
                     "increment": dt, "iterations": result.iterations, "reason": reason.name,
                     "material_step_factor": factor,
                     "committed": bool(result.converged and not retry_smaller)})
            if result.converged and not retry_smaller:
                break
            cuts += 1
            if retry_smaller:
                try_inc = max(dt * max(factor, 1e-3), steps.min_increment)
                continue
            if dt <= steps.min_increment * (1 + 1e-9):
                msg = (f"stopped: Newton {reason.name} at the minimum increment "
                       f"{steps.min_increment:.3g} (step {step}, from time {t:.6g}, load "
                       f"{program.load(t):.6g}, towards load {load:.6g}); "
                       f"{len(records) - 1} steps committed")
                return RunResult(False, reason, msg, u, records)
            try_inc = max(dt * steps.cut_factor, steps.min_increment)

        material.commit()
        u = result.state.u.copy()
        t = t + dt
        rec = _step_record(problem, step, t, load, result.state, result.iterations, cuts,
                           reason.name, time.perf_counter() - t_step)
        records.append(rec)
        _notify(observers, "on_step", rec, result.state)
        increment = try_inc  # the nominal increment, not one clipped at a target
        if result.iterations <= steps.easy_iterations and cuts == 0:
            increment = min(increment * steps.grow_factor, steps.max_increment)
        stop = None
        if any(getattr(obs, "on_commit", None) is not None for obs in observers):
            ctrl = controller_state(step, t, increment, reason, u, records)
            for obs in observers:
                fn = getattr(obs, "on_commit", None)
                said = fn(ctrl) if fn is not None else None
                stop = stop or said
        if stop:
            return RunResult(False, reason, f"interrupted: {stop} after step {step} (time "
                             f"{t:.6g} of {end:.6g})", u, records, interrupted=str(stop))
    return RunResult(True, reason, f"completed: {len(records) - 1} steps to time {t:.6g}",
                     u, records)

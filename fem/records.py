"""CSV records written as the run goes: one row per Newton iteration, per step, per attempt.

:class:`CsvRecorder` is a step observer for :func:`fem.stepping.run_steps`; every row is
flushed at once, so a run that stops (or is killed) leaves every row written so far intact.
Floats are written as ``repr`` (read back bit for bit).

Columns and units (plane strain: forces are per unit thickness, [N/m]; ``‖R‖`` is the
Euclidean norm of the out-of-balance nodal forces on the free DOFs, see
:mod:`fem.newton`):

``steps.csv`` (:data:`STEP_COLUMNS`, one row per committed step, row 0 the initial state):
  ``step`` (0, 1, ...); ``time`` [-] the load program's pseudo-time (cumulative |Δload|);
  ``load`` [-] the prescribed load (the axial strain of the platen); ``axial_strain`` [-]
  (mean top displacement ÷ height); ``top_reaction`` [N/m]; ``iterations`` (Newton
  iterations of the committed attempt); ``cuts`` (refused attempts of the step);
  ``reason`` (:class:`fem.newton.Reason` name: CONVERGED_* converged, ACCEPTED_*
  committed without converging under the named criterion); ``residual_norm`` ‖R‖ [N/m];
  ``relative_residual`` [-] ‖R‖ ÷ the reference norm (external and reaction forces);
  ``stress_residual`` [Pa] the stress-equivalent residual
  (:meth:`fem.problem.Problem.stress_residual`); ``floor`` [N/m] the measured residual
  floor (in the unit of ``residual_norm``: its relative value is ``floor ×
  relative_residual ÷ residual_norm``; 0.0 when none was measured); ``floor_method``
  ("none" when not measured); ``floor_evaluations`` (count); ``certificate`` (the
  certified strategy's verdict, "none" when not tried); ``jump_stress`` and
  ``repeat_stress`` [Pa]; ``bracket_strain`` [-] (the largest strain segment of the
  jump's bisection); ``certificate_evaluations``, ``material_evaluations`` (every
  evaluation of all Gauss points in the step, all attempts), ``tangent_formations``
  (counts); ``dynamic_points`` (count: the Gauss points whose committed response the
  material flags as loaded in the dynamic regime, ``material.flagged_points``; for an REV
  a call that reached 10× its ``inertial_number``; 0 for the analytic materials);
  ``wall_time`` [s] of the step.
``attempts.csv`` (:data:`ATTEMPT_COLUMNS`, one row per attempt, refused ones included):
  as in steps.csv, and ``attempt`` (1, 2, ... within the step), ``increment`` [-] of the
  load, ``material_step_factor`` [-] (< 1: the material asked for a smaller step),
  ``committed`` (True/False), ``failure`` (the failed Gauss point and why, else empty).
``newton.csv`` (:data:`NEWTON_COLUMNS`, one row per Newton iterate of every attempt):
  ``step``, ``attempt``, ``iteration`` (0: the attempt's starting iterate); ``load`` [-];
  ``residual_norm`` [N/m]; ``relative_residual`` [-]; ``stress_residual`` [Pa];
  ``increment_norm`` [m] ‖δu‖ of the correction computed there (NaN in the last row);
  ``t_material`` and ``t_assembly_solve`` [s]; ``tangent_formed`` (True/False).
"""
from __future__ import annotations

import csv
import math

__all__ = ["NEWTON_COLUMNS", "STEP_COLUMNS", "ATTEMPT_COLUMNS", "CsvRecorder"]

NEWTON_COLUMNS = ("step", "attempt", "iteration", "load", "residual_norm", "relative_residual",
                  "stress_residual", "increment_norm", "t_material", "t_assembly_solve",
                  "tangent_formed")
STEP_COLUMNS = ("step", "time", "load", "axial_strain", "top_reaction", "iterations", "cuts",
                "reason", "residual_norm", "relative_residual", "stress_residual", "floor",
                "floor_method", "floor_evaluations", "certificate", "jump_stress",
                "repeat_stress", "bracket_strain", "certificate_evaluations",
                "material_evaluations", "tangent_formations", "dynamic_points", "wall_time")
#: columns a run folder of an earlier fe2dem may lack: a resume appends its rows without
#: them (the file keeps the columns it was started with)
ADDED_COLUMNS = {"steps.csv": ("dynamic_points",)}
ATTEMPT_COLUMNS = ("step", "attempt", "load", "increment", "iterations", "reason",
                   "material_step_factor", "committed", "relative_residual", "stress_residual",
                   "failure", "floor", "floor_method", "floor_evaluations", "certificate",
                   "jump_stress", "repeat_stress", "bracket_strain", "certificate_evaluations",
                   "material_evaluations", "tangent_formations")


def _fmt(value):
    # repr: the shortest text that reads back to the same float (records compare bitwise)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return value


def _header(path, columns) -> tuple:
    """The columns of an existing record file's header: ``columns`` less those of
    :data:`ADDED_COLUMNS` it lacks (``coupling.driver`` refuses any other difference)."""
    try:
        with open(path, newline="") as fh:
            header = next(csv.reader(fh), [])
    except (OSError, csv.Error):
        return tuple(columns)
    return tuple(c for c in columns if c in header) if header else tuple(columns)


class CsvRecorder:
    """Writes ``newton.csv`` (``on_iteration``), ``steps.csv`` (``on_step``) and, given
    ``attempts_path``, ``attempts.csv`` (``on_attempt``).

    ``append``: continue existing files (no header; after
    :func:`coupling.manifest.truncate_outputs` on a resume) instead of starting them,
    with the columns of each file's own header (a file of an earlier version lacks the
    :data:`ADDED_COLUMNS`).
    """

    def __init__(self, newton_path, steps_path, attempts_path=None, *, append: bool = False):
        tables = [("newton", newton_path, NEWTON_COLUMNS), ("steps", steps_path, STEP_COLUMNS)]
        if attempts_path is not None:
            tables.append(("attempts", attempts_path, ATTEMPT_COLUMNS))
        self._files, self._writers = {}, {}
        for name, path, columns in tables:
            if append:
                columns = _header(path, columns)
            self._files[name] = open(path, "a" if append else "w", newline="")
            self._writers[name] = csv.DictWriter(self._files[name], columns,
                                                 extrasaction="ignore")
            if not append:
                self._writers[name].writeheader()
                self._files[name].flush()

    def _write(self, name: str, row: dict) -> None:
        self._writers[name].writerow({k: _fmt(v) for k, v in row.items()})
        self._files[name].flush()

    def on_iteration(self, row: dict) -> None:
        self._write("newton", row)

    def on_step(self, record: dict, state) -> None:
        self._write("steps", record)

    def on_attempt(self, record: dict) -> None:
        if "attempts" in self._files:
            self._write("attempts", record)

    def close(self) -> None:
        for f in self._files.values():
            f.close()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()

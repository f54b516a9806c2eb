"""CSV records written as the run goes: one row per Newton iteration, one per step.

Both are step observers for :func:`fem.stepping.run_steps`; every row is flushed at once,
so a run that stops (or is killed) leaves every row written so far intact.
"""
from __future__ import annotations

import csv
import math

__all__ = ["NEWTON_COLUMNS", "STEP_COLUMNS", "CsvRecorder"]

NEWTON_COLUMNS = ("step", "attempt", "iteration", "load", "residual_norm", "relative_residual",
                  "increment_norm", "t_material", "t_assembly_solve")
STEP_COLUMNS = ("step", "time", "load", "axial_strain", "top_reaction", "iterations", "cuts",
                "reason", "residual_norm", "wall_time")


def _fmt(value):
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return value


class CsvRecorder:
    """Writes ``newton.csv`` (``on_iteration``) and ``steps.csv`` (``on_step``)."""

    def __init__(self, newton_path, steps_path):
        self._files = [open(newton_path, "w", newline=""), open(steps_path, "w", newline="")]
        self._newton = csv.DictWriter(self._files[0], NEWTON_COLUMNS, extrasaction="ignore")
        self._steps = csv.DictWriter(self._files[1], STEP_COLUMNS, extrasaction="ignore")
        self._newton.writeheader()
        self._steps.writeheader()
        for f in self._files:
            f.flush()

    def on_iteration(self, row: dict) -> None:
        self._newton.writerow({k: _fmt(v) for k, v in row.items()})
        self._files[0].flush()

    def on_step(self, record: dict, state) -> None:
        self._steps.writerow({k: _fmt(v) for k, v in record.items()})
        self._files[1].flush()

    def close(self) -> None:
        for f in self._files:
            f.close()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()

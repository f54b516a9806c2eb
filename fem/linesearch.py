"""Line searches along a Newton correction, as small objects (PETSc ``SNESLineSearch``
style): ``search(evaluate, state, du, merit, r0)`` returns ``(trial, alpha, ok)``, the
state taken, the step length and whether it was accepted. ``evaluate(u)`` evaluates a
state (and counts it as a candidate); ``merit(state)`` is the norm Newton drives to zero
and ``r0`` its value at ``state``.

- :class:`FullStep` (``basic``): the full correction, always taken.
- :class:`Backtracking` (``bt`` with halving): the full correction, then halvings until
  ``merit < (1 − 1e-4 α) r0`` (sufficient decrease), at most ``max_halvings``; none that
  decreases enough is a failure (the last trial is returned).
"""
from __future__ import annotations

import numpy as np

__all__ = ["FullStep", "Backtracking", "SUFFICIENT_DECREASE"]

SUFFICIENT_DECREASE = 1e-4  # Armijo's constant on the residual norm


class FullStep:
    def search(self, evaluate, state, du, merit, r0):
        return evaluate(state.u + du), 1.0, True


class Backtracking:
    def __init__(self, max_halvings: int):
        self.max_halvings = int(max_halvings)

    def search(self, evaluate, state, du, merit, r0):
        alpha = 1.0
        trial = evaluate(state.u + du)
        for halving in range(self.max_halvings + 1):
            if trial.finite and np.all(trial.status == 0) and \
                    merit(trial) < (1.0 - SUFFICIENT_DECREASE * alpha) * r0:
                return trial, alpha, True
            if halving == self.max_halvings:
                break
            alpha *= 0.5
            trial = evaluate(state.u + alpha * du)
        return trial, alpha, False

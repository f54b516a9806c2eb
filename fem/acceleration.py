"""Corrections of Newton's step and residual, as small objects (PETSc SNES style).

- :class:`Anderson`: Anderson acceleration (type II) of the corrections;
- :class:`Viscous`: the macro viscous term ``η K0 (u − u_ref)`` added to the residual and
  ``η K0`` to the stiffness (a :class:`fem.problem.NonlinearProblem` regularization).
"""
from __future__ import annotations

import numpy as np

__all__ = ["Anderson", "Viscous", "ANDERSON_MAX", "ANDERSON_GROWTH"]

ANDERSON_MAX = 10  # the deepest Anderson history accepted
ANDERSON_GROWTH = 10.0  # a mixed correction longer than this × the plain one is not used


class Anderson:
    """Anderson acceleration (type II, mixing 1) of the fixed-point map u ↦ u + δu(u), δu
    the Newton correction, on the free DOFs: with the last m pairs (u_i, f_i = δu_i),
    γ = argmin ‖f_k − ΔF γ‖₂ and the correction used is f_k − (ΔU + ΔF) γ (Walker & Ni
    2011). A tangent off by a factor (a damaged REV's, a reused one) leaves plain Newton
    converging linearly; the mixing recovers the missing part from the corrections seen.
    Safeguard: a mixed correction that is not finite or longer than ANDERSON_GROWTH × the
    plain one is replaced by the plain one and the history restarts."""

    def __init__(self, depth: int):
        self.depth = int(depth)
        self.u: list = []
        self.f: list = []

    def correction(self, u: np.ndarray, f: np.ndarray) -> np.ndarray:
        mixed = f
        if self.u:
            dU = np.column_stack([b - a for a, b in zip(self.u, self.u[1:] + [u])])
            dF = np.column_stack([b - a for a, b in zip(self.f, self.f[1:] + [f])])
            gamma = np.linalg.lstsq(dF, f, rcond=1e-10)[0]
            mixed = f - (dU + dF) @ gamma
            if not (np.all(np.isfinite(mixed))
                    and np.linalg.norm(mixed) <= ANDERSON_GROWTH * np.linalg.norm(f)):
                mixed = f
                self.u, self.f = [], []
        # m differences need m + 1 pairs: the current one and the m before it
        self.u = (self.u + [u.copy()])[-self.depth:]
        self.f = (self.f + [f.copy()])[-self.depth:]
        return mixed


class Viscous:
    """``force(u) = matrix (u − u_ref)``, ``matrix = η K0`` [N/m²] sparse (n_dofs, n_dofs):
    a viscous force that pulls the iterate towards ``u_ref`` (the committed displacement)."""

    def __init__(self, matrix, u_ref: np.ndarray):
        self.matrix = matrix
        self.u_ref = u_ref

    def force(self, u: np.ndarray) -> np.ndarray:
        return self.matrix @ (u - self.u_ref)

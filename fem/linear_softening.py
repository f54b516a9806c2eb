"""Deviatoric damage with *linear* softening: the law whose band width has a closed form.

:class:`fem.materials.DeviatoricDamage` with another damage function: the deviatoric
stress norm ``s = 2μ (1 − D) κ`` is ``2μκ`` up to the threshold ``κ0`` and then falls on a
straight line, ``s = 2μ (κ0 − r (κ − κ0))``, with the softening ratio
``r = params.kappa0 / params.kappa_f`` (``κ_f``: the κ span past the peak over which the
stress would vanish) the same at every point, whatever a per-point ``kappa0`` (an
imperfection moves the peak, not the slope). In simple shear (``γ = √2 κ``) the shear
stress loads with ``μ`` up to ``τ_p = √2 μ κ0`` and softens with the constant modulus
``H = r μ``; unloading is secant (damage), so a point that never passed its peak unloads
with ``μ``. ``1 − D`` is floored at ``residual_stiffness`` (where the line would go below
it). The tangent is the base class's consistent tangent of this ``D(κ)``.
"""
from __future__ import annotations

import numpy as np

from fem.materials import DeviatoricDamage

__all__ = ["LinearSofteningDamage"]


class LinearSofteningDamage(DeviatoricDamage):
    """``1 − D(κ) = ((1 + r) κ0 − r κ) / κ`` for ``κ > κ0`` (1 below), floored.

    Same constructor as :class:`fem.materials.DeviatoricDamage` (``kappa0`` per point
    optional); ``softening_ratio`` r = ``kappa0 / kappa_f`` of ``params`` [-].
    """

    @property
    def softening_ratio(self) -> float:
        return float(self.params.kappa0 / self.params.kappa_f)

    def damage(self, kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """D(κ_h) and dD/dκ_h, both (n,) [-]."""
        r = self.softening_ratio
        k0 = self.kappa0
        kappa = np.asarray(kappa, dtype=np.float64)
        past = kappa > k0
        safe = np.where(past, kappa, 1.0)
        intact = np.where(past, ((1.0 + r) * k0 - r * safe) / safe, 1.0)
        d_intact = np.where(past, -(1.0 + r) * k0 / safe ** 2, 0.0)
        floored = intact <= self.params.residual_stiffness
        intact = np.where(floored, self.params.residual_stiffness, intact)
        d_intact = np.where(floored, 0.0, d_intact)
        return 1.0 - intact, -d_intact

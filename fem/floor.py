"""The residual floor of a stalled Newton solve, measured by probes (ECnoise-like).

When Newton cannot reach its tolerance because the material response itself jumps (bond
avalanches in an REV, the thresholds of :class:`fem.materials.StaircaseSoftening`), the
residual it stalls at is no sign of a too-large step: cutting does not lower it. This
module measures the level of that "noise" independently of the stalled iterates, so that
the step controller can accept the best iterate when — and only when — its residual is at
that level (:mod:`fem.stepping`, strategy ``"floor"``).

Probes (Moré & Wild, SIAM J. Sci. Comput. 33, 2011, "ECnoise"): along the direction ``p``
from the best iterate ``u_b`` to the farthest of the last :data:`TRAIL` iterates ``u_f``
(so the scale is the spread of the iterates), the residual vector on the free DOFs is
evaluated at ``u_b + (i/m)(u_f − u_b)``, ``i = 0..m`` (``m`` new material evaluations,
``i = 0`` is known). Its difference table ``Δ^k R`` gives, per order k,
``‖σ_k‖² = γ_k · mean_i ‖Δ^k R_i‖²`` with ``γ_k = (k!)²/(2k)!`` — for independent noise
of standard deviation σ_j on DOF j this estimates ``Σ_j σ_j²``. The order is the lowest
``k ≥ 2`` (k = 1 keeps the linear trend of the residual) at which ``‖σ_k‖``,
``‖σ_{k+1}‖``, ``‖σ_{k+2}‖`` agree within a factor 4 (ECnoise's rule; its sign-change
test is left out); if none does, the smallest ``‖σ_k‖``, k ≥ 2 (the conservative choice).
The floor is ``floor_factor · ‖σ_k‖``.

What the floor is for a jump: if the probe line crosses one jump of the residual, a step
``ΔR`` (vector) between two neighbouring probes, and the response is linear elsewhere on
the line (as for the staircase law), then ``Δ²R`` is ``ΔR, −ΔR`` at the one or two rows
that straddle it and 0 elsewhere, so

    ‖σ_2‖ = ‖ΔR‖ · sqrt(q / (6 (m − 1))),   q ∈ {1, 2} (1 when the jump is next to an end)

i.e. ``‖σ_2‖/‖ΔR‖ ∈ [1/√(6(m−1)), 1/√(3(m−1))]`` = [0.183, 0.258] for m = 6, and the
floor is ``[1.46, 2.07] · ‖ΔR‖`` with the defaults (m = 6, floor_factor = 8). A Newton
iteration that cycles across such a jump has residuals of about ``‖ΔR‖`` (exactly
``‖ΔR‖`` on a homogeneous specimen, where the law is linear on both sides), so it is
accepted when ``‖ΔR‖/reference`` is below the cap. For the staircase law, a jump of every
Gauss point of a homogeneous specimen gives ``ΔR = J · (∫Bᵀ d dΩ)_free``. If the line
crosses no jump the floor is at round-off level and the step is refused.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import numpy as np

from fem.state import evaluate_state

__all__ = ["TRAIL", "Floor", "noise_level", "measure_floor"]

TRAIL = 8  # the probe direction goes to the farthest of this many last iterates
CONSISTENT = 4.0  # three successive noise estimates within this factor agree (ECnoise)


@dataclass(frozen=True)
class Floor:
    value: float  # floor_factor · ‖σ‖ [N/m]
    noise: float  # ‖σ‖, the noise level of the residual on the free DOFs [N/m]
    order: int  # k of the difference table that gave ‖σ‖ (0: none agreed, or no probes)
    spacing: float  # ‖u_{i+1} − u_i‖ of the probes [m]
    evaluations: int  # material evaluations the probes cost
    method: str  # "ecnoise-k2-m6" and the like; "ecnoise-no-spread" (nothing to probe) and
    # "ecnoise-probe-failed" (a probe's response failed) give a floor of 0: refused


def noise_level(values: np.ndarray) -> tuple[float, int]:
    """ECnoise on ``values`` (m + 1, n): ``(‖σ‖, k)``, k = 0 when no order agreed.

    ``values[i]`` is the residual vector at the i-th of m + 1 equally spaced points; needs
    m ≥ 4 (orders 2, 3, 4 at least).
    """
    values = np.asarray(values, dtype=np.float64)
    m = values.shape[0] - 1
    if m < 4:
        raise ValueError(f"noise_level needs at least 5 points, got {m + 1}")
    sigma = [np.nan]  # sigma[k], k = 1..m
    table = values
    for k in range(1, m + 1):
        table = np.diff(table, axis=0)
        gamma = factorial(k) ** 2 / factorial(2 * k)
        sigma.append(float(np.sqrt(gamma * np.mean(np.sum(table ** 2, axis=1)))))
    for k in range(2, m - 1):
        trio = sigma[k:k + 3]
        if max(trio) <= CONSISTENT * min(trio):
            return sigma[k], k
    return min(sigma[2:]), 0


def measure_floor(problem, material, best, trail, probes: int, factor: float) -> Floor:
    """Probe the residual around the best iterate ``best`` (a :class:`fem.newton.State`).

    ``trail``: the (u, ‖R‖) of the iterates, in order (:class:`fem.newton.NewtonResult`);
    ``probes`` = m. Leaves the material's trial state at the last probe: the caller
    re-evaluates the state it commits.
    """
    free = problem.free_dofs
    recent = [u for u, _ in trail[-TRAIL:]]
    spread = [float(np.linalg.norm(u - best.u)) for u in recent]
    if not spread or max(spread) == 0.0:
        return Floor(0.0, 0.0, 0, 0.0, 0, "ecnoise-no-spread")
    far = recent[int(np.argmax(spread))]
    rows = [(best.internal_force - problem.external_force)[free]]
    for i in range(1, probes + 1):
        s = evaluate_state(problem, material, best.u + (i / probes) * (far - best.u),
                           tangent=False)  # a residual is all a probe needs
        if not (s.finite and np.all(s.status == 0)):  # no noise level from a failed point
            return Floor(0.0, np.nan, 0, max(spread) / probes, i, "ecnoise-probe-failed")
        rows.append((s.internal_force - problem.external_force)[free])
    noise, order = noise_level(np.array(rows))
    method = f"ecnoise-k{order}-m{probes}" if order else f"ecnoise-kmin-m{probes}"
    return Floor(factor * noise, noise, order, max(spread) / probes, probes, method)

"""The contact law of eq. 1, written once: the per-pair functions every kernel calls.

Conventions (``DESIGN.md``): for a pair (i, j) the branch vector d points from i to j,
n = d/|d|; ``overlap`` = r_i + r_j − |d| > 0 in compression for contacts; ``opening``
δn = |d| − d_ref > 0 in tension for bonds. Forces are those exerted *on i by j*.

Granular part: Fn = Kn·overlap (:func:`normal_force`, repulsive); incremental
tangential spring Ft += Kt·v_t·dt, its history first carried into the current tangent
plane (:func:`carried`: projection, the rigid twist of the pair about n, rescaling to the
former magnitude), then the Coulomb cap |Ft| ≤ μ·Fn (:func:`tangential_force`).

Cohesive part: the tangential displacement δt accumulated objectively by the same
carrying rule (:func:`bond_shear`), damage by :func:`rev.damage.damage_update`
(eqs. 4–5, :func:`bond_damage`), forces Kn_coh·δn along n and Kt_coh·δt weighted by
(1 − D) (:func:`bond_force`).

The run-constant parameters travel as one typed pack, :class:`LawParams` (float64
fields), built from an Assembly by :func:`law_params`; a law parameter added is a field
added there. Every function is a small ``njit`` kernel on float64 scalars with the
operation order of the original kernels (no fastmath: a DEM trajectory amplifies any
rounding change), inlined into its callers.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from .damage import damage_update, breakage_mode, unchanged_state

LawParams = namedtuple("LawParams", ("kn", "kt", "mu", "kn_coh", "kt_coh", "delta_n0",
                                     "delta_t0", "alpha", "chi_star", "dt"))
LawParams.__doc__ = """Run-constant parameters of the contact law (all float64).

kn, kt: Kn, Kt [N/m]; mu: μ [-]; kn_coh, kt_coh: Kn_coh, Kt_coh [N/m]; delta_n0,
delta_t0: δn0, δt0 [m]; alpha: α [-]; chi_star: χ* [-]; dt: the time step [s] (the
increments of the tangential spring and of δt are v_t·dt). Without bonds (``enabled``
false, a zero strength, or no bond created) the cohesive fields are the neutral
(0, 0, 1, 1, 1, 1): no bond is ever evaluated then."""

# the cohesive fields of a scene without bonds
_NO_BONDS = (0.0, 0.0, 1.0, 1.0, 1.0, 1.0)


def bond_constants(assembly) -> tuple:
    """(Kn_coh, Kt_coh, δn0, δt0, α, χ*) of ``assembly``, the neutral values without bonds."""
    b = assembly.bonds
    if not b.active or assembly.n_bonds == 0:
        return _NO_BONDS
    return b.kn, b.kt, b.delta_n0, b.delta_t0, b.alpha, b.chi_star


def law_params(assembly) -> LawParams:
    """The :class:`LawParams` of an :class:`~rev.state.Assembly` (its contact and bond
    parameters and its time step), every field a float64."""
    c = assembly.contact
    return LawParams(*(float(v) for v in (c.kn, c.kt, c.friction, *bond_constants(assembly),
                                           assembly.time_step)))


@njit(cache=True, inline="always", error_model="numpy")
def carried(t0, t1, t2, n0, n1, n2, twist):
    """A tangential history t (a force or a displacement) carried into the current
    tangent plane (objective).

    Projection removes the component along the new normal, ``twist`` (= dt·ω̄·n, the
    pair's mean spin about n) rotates it about n, and the result is rescaled to the
    former magnitude so that rigid rotations neither create nor destroy force. Zero where
    t is zero or its rotated projection vanishes. Written with selects, not branches, so
    that a loop over contacts vectorises (:func:`rev.forces.step_forces`); the bits are
    those of the branching form.
    """
    mag2 = t0 * t0 + t1 * t1 + t2 * t2
    dot = t0 * n0 + t1 * n1 + t2 * n2
    t0 -= dot * n0
    t1 -= dot * n1
    t2 -= dot * n2
    # rotation about n by the angle `twist` (first order; the rescale restores |t|)
    r0 = t0 + twist * (n1 * t2 - n2 * t1)
    r1 = t1 + twist * (n2 * t0 - n0 * t2)
    r2 = t2 + twist * (n0 * t1 - n1 * t0)
    new2 = r0 * r0 + r1 * r1 + r2 * r2
    scale = np.sqrt(mag2 / new2)
    zero = (mag2 == 0.0) | (new2 == 0.0)
    return (0.0 if zero else r0 * scale, 0.0 if zero else r1 * scale,
            0.0 if zero else r2 * scale)


@njit(cache=True, inline="always", error_model="numpy")
def normal_force(law, overlap):
    """Fn = Kn·overlap [N], > 0 repulsive (for a touching pair, overlap > 0 [m])."""
    return law.kn * overlap


@njit(cache=True, inline="always", error_model="numpy")
def tangential_force(law, h0, h1, h2, n0, n1, n2, twist, v0, v1, v2, vn, fn):
    """One step of the tangential spring of a contact whose stored force is h [N]:
    (Ft0, Ft1, Ft2, capped), the new force to store.

    h is carried (:func:`carried`), incremented by Kt·dt·(v − vn·n) (v the relative
    velocity of j w.r.t. i at the contact [m/s], vn its normal part) and capped to μ·fn
    (Coulomb). ``capped`` is True where the cap was applied (the contact slides).
    """
    t0, t1, t2 = carried(h0, h1, h2, n0, n1, n2, twist)
    t0 += law.kt * law.dt * (v0 - vn * n0)
    t1 += law.kt * law.dt * (v1 - vn * n1)
    t2 += law.kt * law.dt * (v2 - vn * n2)
    ft2 = t0 * t0 + t1 * t1 + t2 * t2
    fmax = law.mu * fn
    # Coulomb cap without a branch (sliding is frequent and unpredictable): the ratio is
    # computed for every contact, selected only where the cap is exceeded
    capped = ft2 > fmax * fmax
    ratio = fmax / np.sqrt(ft2)
    scale = ratio if capped else 1.0
    return t0 * scale, t1 * scale, t2 * scale, capped


@njit(cache=True, inline="always", error_model="numpy")
def at_coulomb_limit(law, fn, t0, t1, t2):
    """True when a stored tangential force t [N] sits on the Coulomb limit μ·fn (up to
    1e-12 relative): the sliding test of a state evaluated without a step."""
    fmax = law.mu * fn
    return t0 * t0 + t1 * t1 + t2 * t2 >= fmax * fmax * (1.0 - 1e-12) and fmax > 0.0


@njit(cache=True, inline="always", error_model="numpy")
def bond_shear(law, h0, h1, h2, n0, n1, n2, twist, v0, v1, v2, vn):
    """One step of the tangential displacement δt of a bond whose stored δt is h [m]:
    carried (:func:`carried`), incremented by dt·(v − vn·n); returns the new δt."""
    u0, u1, u2 = carried(h0, h1, h2, n0, n1, n2, twist)
    u0 += law.dt * (v0 - vn * n0)
    u1 += law.dt * (v1 - vn * n1)
    u2 += law.dt * (v2 - vn * n2)
    return u0, u1, u2


@njit(cache=True, inline="always", error_model="numpy")
def bond_unchanged(law, opening, ut, chi):
    """(unchanged, D) of :func:`rev.damage.unchanged_state` at opening δn [m], |δt| = ut
    [m] and the stored χ: where ``unchanged``, :func:`bond_damage` would return (χ, D,
    −1); branch-free."""
    return unchanged_state(opening, ut, chi, law.delta_n0, law.delta_t0, law.chi_star)


@njit(cache=True, inline="always", error_model="numpy")
def bond_damage(law, opening, u0, u1, u2, chi):
    """The damage rule (eqs. 4–5) at opening δn [m] and δt = u [m] from the stored χ:
    (χ_new, D, mode), mode −1 while the bond holds, else 0 (broken by opening) or 1 (by
    shear); D = 1.0 exactly when broken."""
    ut = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    chi_new, damage = damage_update(opening, ut, chi, law.delta_n0, law.delta_t0, law.alpha,
                                    law.chi_star)
    mode = -1
    if damage >= 1.0:
        mode = breakage_mode(opening, ut, law.chi_star, law.delta_n0, law.delta_t0, law.alpha)
    return chi_new, damage, mode


@njit(cache=True, inline="always", error_model="numpy")
def bond_force(law, damage, opening, u0, u1, u2):
    """The (1 − D)-weighted cohesive force of a holding bond: (k, fn, ft0, ft1, ft2).

    k = (1 − D)·Kn_coh [N/m] (its normal stiffness), fn = k·δn [N] (> 0 in tension:
    pulls i towards j), ft = (1 − D)·Kt_coh·δt [N] (on i, towards j's displacement).
    """
    keep = 1.0 - damage
    k = keep * law.kn_coh
    return (k, k * opening, keep * law.kt_coh * u0, keep * law.kt_coh * u1,
            keep * law.kt_coh * u2)

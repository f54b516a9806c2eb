"""The cohesive bond in parallel with the contact (paper eqs. 1–5): per-bond functions of
the kernels.

The tangential displacement δt accumulated objectively by the carrying rule of the
contacts (:func:`bond_shear`, :func:`rev.contact.carried`), damage by
:func:`rev.damage.damage_update` (eqs. 4–5, :func:`bond_damage`), forces Kn_coh·δn along
n and Kt_coh·δt weighted by (1 − D) (:func:`bond_force`). ``law`` is the scene's law
parameters (:func:`rev.contact.law_params`), whichever contact law: the functions read
its fields kn_coh, kt_coh, delta_n0, delta_t0, alpha, chi_star and dt by name.

Every function is a small ``njit`` kernel on float64 scalars with the operation order of
the original kernels (no fastmath), inlined into its callers.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..damage import damage_update, breakage_mode, unchanged_state
from . import carried

# the cohesive fields of a scene without bonds
_NO_BONDS = (0.0, 0.0, 1.0, 1.0, 1.0, 1.0)


def bond_constants(assembly) -> tuple:
    """(Kn_coh, Kt_coh, δn0, δt0, α, χ*) of ``assembly``, the neutral values without bonds
    (no bond is ever evaluated then)."""
    b = assembly.bonds
    if not b.active or assembly.n_bonds == 0:
        return _NO_BONDS
    return b.kn, b.kt, b.delta_n0, b.delta_t0, b.alpha, b.chi_star


@njit(cache=True, inline="always", error_model="numpy")
def bond_shear(law, h0, h1, h2, n0, n1, n2, twist, v0, v1, v2, vn):
    """One step of the tangential displacement δt of a bond whose stored δt is h [m]:
    carried (:func:`rev.contact.carried`), incremented by dt·(v − vn·n); returns the new
    δt."""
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

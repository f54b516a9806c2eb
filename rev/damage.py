"""The damage rule of the cohesive bond (paper eqs. 2–5): the one place it lives.

Units: displacements δn, |δt| and intercepts δn0, δt0 in metres (any common length unit
works: only the ratios δn/δn0, |δt|/δt0 enter); α, χ, χ*, D are dimensionless.

Criterion (eq. 4), a homothety of the initial surface (eq. 2, χ = 1)::

    G_D(δn, |δt|, χ) = δn/(χ·δn0) + (|δt|/(χ·δt0))**α − 1

δn > 0 in tension (measured from the bond's reference distance), < 0 in compression.
The surface is open along −δn: no compression alone reaches it, but any compression can
be sheared to failure.

State and evolution (eq. 5). χ starts at 1 and never decreases. If G_D(δ, χ_old) > 0,
χ is raised to the unique root χ > χ_old of G_D(δ, χ) = 0. With u = 1/χ,
a = δn/δn0, b = |δt|/δt0, g(u) = a·u + (b·u)**α is convex (α >= 1) with g(0) = 0, so
g(u) = 1 has exactly one positive root, also when a < 0. Then

    D = (χ − 1)/(χ* − 1)          while χ < χ*        (cases 1–3 of eq. 5)
    D = 1, broken for good         once the root χ >= χ*  (case 4)

χ* = 1 is the brittle rule of eq. 3: D = 0 while G <= 0, D = 1 as soon as G > 0. (A point
exactly on the surface, G = 0, is intact: eq. 5 case 1 "G_D <= 0", which is also the
χ* > 1 rule; eq. 3's "G < 0" differs only on that measure-zero set.)

Broken-state convention (what a caller stores in χ):

* a stored χ with ``χ >= χ*`` and ``χ > 1`` means broken; :func:`damage_update` then
  returns ``(χ, 1.0)`` unchanged, whatever the displacement (no healing, even at δ = 0);
* on breakage :func:`damage_update` returns ``χ_new = χ*`` if χ* > 1, and
  ``χ_new = CHI_BROKEN_BRITTLE`` (the double just above 1) if χ* = 1, so that the stored
  χ alone tells a broken brittle bond (χ > 1 = χ*) from an intact one (χ = 1);
* the returned damage is exactly 1.0 if and only if the bond is broken.

All functions are numba ``njit`` kernels on float64 scalars, callable from Python and from
other kernels; none allocates.
"""
from __future__ import annotations

import math

from numba import njit

#: χ returned for a bond broken under the brittle rule (χ* = 1): the double after 1.0.
CHI_BROKEN_BRITTLE = 1.0 + 2.0 ** -52

#: Iteration cap of the safeguarded Newton solve (bisection fallback); 100 covers even
#: pure bisection from a bracket [1/χ*, 1] with χ* = 1e300 down to 1e-14 relative.
MAX_ITER = 100

#: Convergence of the root in u = 1/χ: the last step is below this, relative.
REL_TOL = 1e-14


@njit(cache=True, fastmath=False)
def criterion(opening, tangential, chi, delta_n0, delta_t0, alpha):
    """G_D(δn, |δt|, χ) of eq. 4 (eq. 2 when χ = 1) [-].

    opening δn [m] (> 0 tension), tangential |δt| [m] (its absolute value is used),
    chi χ >= 1 [-], intercepts δn0, δt0 > 0 [m], exponent α >= 1 [-].
    Returns G_D: < 0 inside the current surface, 0 on it, > 0 outside.
    """
    a = opening / delta_n0
    b = abs(tangential) / delta_t0
    return a / chi + (b / chi) ** alpha - 1.0


@njit(cache=True, fastmath=False)
def breakage_mode(opening, tangential, chi, delta_n0, delta_t0, alpha):
    """Mode of a bond's state at χ: 0 = opening, 1 = shear [int].

    0 if the opening term δn/(χ·δn0) of eq. 4 is >= the shear term (|δt|/(χ·δt0))**α,
    else 1. Evaluate it where the bond broke: pass χ* (or the χ returned by
    :func:`damage_update`), i.e. on the breaking surface.
    """
    a = opening / (chi * delta_n0)
    s = (abs(tangential) / (chi * delta_t0)) ** alpha
    if a >= s:
        return 0
    return 1


@njit(cache=True, fastmath=False)
def is_broken(chi, chi_star):
    """True if a stored χ encodes a broken bond (χ > 1 and χ >= χ*, see module doc)."""
    return chi > 1.0 and chi >= chi_star


@njit(cache=True, fastmath=False)
def damage_from_chi(chi, chi_star):
    """D [-] of a stored χ (eq. 5): (χ − 1)/(χ* − 1), 1 if broken, 0 if χ* = 1 and intact."""
    if chi > 1.0 and chi >= chi_star:
        return 1.0
    if chi_star > 1.0 and chi > 1.0:
        return (chi - 1.0) / (chi_star - 1.0)
    return 0.0


@njit(cache=True, fastmath=False)
def _solve_u(a, b, alpha, lo, hi):
    """Root u in (lo, hi) of f(u) = a·u + (b·u)**α − 1, given f(lo) < 0 < f(hi).

    f is convex, so Newton started at the right end (f > 0) descends monotonically onto
    the root; it is safeguarded as in Numerical Recipes' rtsafe: a bisection step
    replaces any Newton step that leaves the bracket, is not finite (overflow of
    (b·u)**α far from the root) or does not halve the step before last. At most
    MAX_ITER iterations (deterministic). Stops when

    * a Newton step du is below REL_TOL·u with f <= 1e-12: by convexity the relative
      error is then <= |du|/u from the left (f < 0) and <= f/(u·f'(root)) <= f from the
      right (u·f'(root) = 1 + (α − 1)(b·u)**α >= 1 at the root), or
    * the bracket is narrower than REL_TOL·u.
    """
    u = hi
    dx_old = hi - lo
    for _ in range(MAX_ITER):
        p = (b * u) ** alpha
        f = a * u + p - 1.0
        if f > 0.0:
            hi = u
        elif f < 0.0:
            lo = u
        else:
            return u
        fp = a + alpha * p / u
        du = f / fp                     # NaN when p overflowed: fails every test below
        if abs(du) <= REL_TOL * u and f <= 1e-12:
            return u - du
        un = u - du
        if not (lo < un < hi) or abs(2.0 * f) > abs(dx_old * fp):
            un = 0.5 * (lo + hi)
        dx_old = abs(un - u)
        u = un
        if hi - lo <= REL_TOL * u:
            return u
    return u


@njit(cache=True, inline="always", fastmath=False)
def _surely_inside(opening, tangential, chi, delta_n0, delta_t0):
    """(a, b, ta, tb, inside): a = δn/δn0, b = |δt|/δt0, ta = a/χ, tb = b/χ, and whether
    G_D(δ, χ) < 0 is certain without a pow: for tb <= 1 and α >= 1, tb**α <= tb, so
    G <= ta + tb − 1 < 0."""
    a = opening / delta_n0
    b = abs(tangential) / delta_t0
    ta = a / chi
    tb = b / chi
    return a, b, ta, tb, (tb <= 1.0) & (ta + tb <= 0.999999)


@njit(cache=True, inline="always", fastmath=False)
def unchanged_state(opening, tangential, chi, delta_n0, delta_t0, chi_star):
    """(unchanged, D): whether :func:`damage_update` surely returns (χ, D) with χ as
    stored (χ >= 1, intact, strengths > 0, and inside the current surface by the
    pow-free bound), and that D. Without a branch, so that a loop over bonds vectorises
    (:func:`rev.forces.step_forces`); where ``unchanged`` is False, call
    :func:`damage_update`. D is only meaningful where ``unchanged``."""
    cs = 1.0 if chi_star < 1.0 else chi_star
    intact = (chi >= 1.0) & (not ((chi > 1.0) & (chi >= cs)))
    strong = (delta_n0 > 0.0) & (delta_t0 > 0.0)
    inside = _surely_inside(opening, tangential, chi, delta_n0, delta_t0)[4]
    d = (chi - 1.0) / (cs - 1.0) if cs > 1.0 else 0.0
    return intact & strong & inside, d


@njit(cache=True, fastmath=False)
def damage_update(opening, tangential, chi, delta_n0, delta_t0, alpha, chi_star):
    """One step of the damage rule (eqs. 4–5): (χ_new, D).

    Parameters (float64 scalars)
        opening    δn [m], > 0 in tension, from the bond's reference distance
        tangential |δt| [m] (its absolute value is used)
        chi        χ_old [-], the stored state: 1 for a fresh bond; see the module doc for
                   the broken convention (χ > 1 and χ >= χ* means broken)
        delta_n0, delta_t0   intercepts of the initial surface (eq. 2) [m], > 0
        alpha      α >= 1 [-];  chi_star  χ* >= 1 [-] (1 = brittle, eq. 3; may be huge)

    Returns
        chi_new    χ_new >= χ_old [-]: unchanged if G_D(δ, χ_old) <= 0, else the root of
                   G_D(δ, χ) = 0 (relative accuracy ~1e-14), or χ* (CHI_BROKEN_BRITTLE
                   when χ* = 1) when the bond breaks
        damage     D in [0, 1] [-]; exactly 1.0 if and only if the bond is broken

    Robustness: χ_old < 1 is read as 1; χ* < 1 as 1; δn0 <= 0 or δt0 <= 0 (a bond with
    no strength, BondParams.active False) breaks at once; NaN displacements give
    (NaN, NaN) so that they are not hidden. Cost when G_D(δ, χ_old) <= 0: three
    divisions and at most one pow.
    """
    if chi_star < 1.0:
        chi_star = 1.0
    if chi < 1.0:
        chi = 1.0
    # broken stays broken
    if chi > 1.0 and chi >= chi_star:
        return chi, 1.0
    brittle = not (chi_star > 1.0)
    chi_b = CHI_BROKEN_BRITTLE if brittle else chi_star
    if not (delta_n0 > 0.0 and delta_t0 > 0.0):
        return chi_b, 1.0
    a, b, ta, tb, inside = _surely_inside(opening, tangential, chi, delta_n0, delta_t0)
    if not inside:
        g = ta + tb ** alpha - 1.0
        if g != g:
            return math.nan, math.nan
        if g > 0.0:
            if brittle:
                return chi_b, 1.0
            # outside the current surface: broken if the root χ >= χ*, i.e. G_D(χ*) >= 0
            sa = a / chi_star
            sb = b / chi_star
            if sa + sb ** alpha - 1.0 >= 0.0:
                return chi_b, 1.0
            if b == 0.0:                # pure opening: χ = δn/δn0
                chi_new = a
            elif a == 0.0:              # pure shear at δn = 0: χ = |δt|/δt0
                chi_new = b
            elif alpha == 1.0:          # linear criterion: χ = a + b
                chi_new = a + b
            else:
                chi_new = 1.0 / _solve_u(a, b, alpha, 1.0 / chi_star, 1.0 / chi)
            if chi_new < chi:           # rounding of 1/(1/χ) when G_D(χ_old) ~ +1e-16
                chi_new = chi
            if chi_new >= chi_star:     # rounding right at the breaking surface
                return chi_b, 1.0
            return chi_new, (chi_new - 1.0) / (chi_star - 1.0)
    if brittle:
        return chi, 0.0
    return chi, (chi - 1.0) / (chi_star - 1.0)

"""The contact model of the REV: one contact law per scene, chosen by name, and the bond law.

Conventions: for a pair (i, j) the branch vector d points from i to j, n = d/|d|;
``overlap`` δ = r_i + r_j − |d| > 0 in compression for contacts; ``opening`` δn = |d| −
d_ref > 0 in tension for bonds. Forces are those exerted *on i by j*.

**A contact law** (LAMMPS ``pair_style granular`` style: a normal model, a tangential
model and Coulomb friction, one choice per scene) is a module of this package, named by
:attr:`rev.params.ContactParams.law` (one of :data:`rev.params.CONTACT_LAWS`). It provides

``Params``
    a namedtuple class of float64 fields: the law's own constants, ``mu`` (μ), then the
    fields every law carries, read by name by the shared functions here and in
    :mod:`rev.contact.bond`: ``kn_coh, kt_coh, delta_n0, delta_t0, alpha, chi_star, dt``;
``params(contact, bond_fields, dt)``
    its ``Params`` from a ContactParams, the six bond fields and the time step;
``normal_force(law, overlap, rad_i, rad_j)``
    Fn [N] (> 0 repulsive) at overlap δ > 0 [m] of spheres of radii r_i, r_j [m];
``stiffness(law, overlap, rad_i, rad_j)``
    (kn, kt) [N/m]: the normal stiffness dFn/dδ and the stiffness of the tangential
    spring there (the force history grows by kt·v_t·dt, :func:`tangential_force`);
``tangent_terms(law, overlap, rad_i, rad_j)``
    (kn, kt, μ·kn, the Coulomb limit μ·Fn): what the condensed tangent's pair stiffness
    (:func:`pair_stiffness`) and its sliding test need, in the law's own rounding;
``stiffness_bound(contact, particles)``
    (kn_max, kt_max) [N/m]: the stiffnesses that set the time step,
    dt = dt_fraction·sqrt(m_min/k_max) (:meth:`rev.state.Assembly.stable_time_step`).

The per-contact functions are plain Python on float64 scalars (numpy arrays work as well:
:func:`pair_stiffnesses` calls ``stiffness`` on arrays). The kernels call them through the
dispatchers of the same names below, which numba resolves at compile time from the type
of ``law``: each kernel is compiled once per law, the law's functions inlined, so that a
kernel is the one that would be written for its law alone. A new law is a module
here plus its name in ``CONTACT_LAWS`` (with its parameters in ContactParams and
RevParams).

**Shared by every law**: the tangential spring — the history carried into the current
tangent plane (:func:`carried`: projection, the rigid twist of the pair about n,
rescaling to the former magnitude), incremented by kt·v_t·dt, capped at μ·Fn
(:func:`tangential_force`) — the sliding test of a state (:func:`at_coulomb_limit`) and
the 3×3 stiffness of a contact from the law's scalars (:func:`pair_stiffness`).

**Cohesive part**: :mod:`rev.contact.bond`.

Every function is a small ``njit`` kernel on float64 scalars with the operation order of
the original kernels (no fastmath: a DEM trajectory amplifies any rounding change),
inlined into its callers.
"""
from __future__ import annotations

import importlib

import numpy as np
from numba import njit
from numba.extending import overload

from ..params import CONTACT_LAWS

#: the law modules by name (:data:`rev.params.CONTACT_LAWS`)
LAWS = {name: importlib.import_module(f"{__name__}.{name}") for name in CONTACT_LAWS}


def law_module(law):
    """The law module of a ``Params`` instance, of its numba type, or of a law's name."""
    if isinstance(law, str):
        return LAWS[law]
    cls = getattr(law, "instance_class", type(law))  # a numba NamedTuple type, or a value
    for module in LAWS.values():
        if module.Params is cls:
            return module
    raise TypeError(f"{law!r} is not the parameter pack of a contact law "
                    f"(one of {', '.join(LAWS)})")


def law_params(assembly):
    """The law's ``Params`` for an :class:`~rev.state.Assembly`: its contact and bond
    parameters and its time step, every field a float64."""
    from .bond import bond_constants
    c = assembly.contact
    return LAWS[c.law].params(c, bond_constants(assembly), assembly.time_step)


def stiffness_bound(contact, particles):
    """(kn_max, kt_max) [N/m] of the contact law of ``contact`` for these particles: the
    stiffnesses that set the time step."""
    return LAWS[contact.law].stiffness_bound(contact, particles)


def pair_stiffnesses(law, overlap, rad_i, rad_j):
    """(kn, kt) (M,) [N/m] of M touching contacts (numpy arrays of overlaps and radii),
    as the kernels see them."""
    kn, kt = law_module(law).stiffness(law, overlap, rad_i, rad_j)
    shape = np.shape(overlap)
    return np.broadcast_to(kn, shape), np.broadcast_to(kt, shape)


# ------------------------------------------------------------------- the law dispatchers
def normal_force(law, overlap, rad_i, rad_j):
    """Fn [N] (> 0 repulsive) of a contact of overlap δ > 0 [m] between spheres of radii
    r_i, r_j [m], by the law of ``law``."""
    return law_module(law).normal_force(law, overlap, rad_i, rad_j)


def stiffness(law, overlap, rad_i, rad_j):
    """(kn, kt) [N/m] of a contact: dFn/dδ and the tangential spring's stiffness."""
    return law_module(law).stiffness(law, overlap, rad_i, rad_j)


def tangent_terms(law, overlap, rad_i, rad_j):
    """(kn, kt, μ·kn, μ·Fn) of a contact, as the condensed tangent uses them."""
    return law_module(law).tangent_terms(law, overlap, rad_i, rad_j)


def _dispatch(stub):
    """Compile ``stub`` inside a kernel as the function of the same name of the law of its
    first argument's type (resolved once per compiled kernel, then inlined)."""
    def typing(law, overlap, rad_i, rad_j):
        return getattr(law_module(law), stub.__name__)
    overload(stub, inline="always", jit_options={"error_model": "numpy"})(typing)


for _stub in (normal_force, stiffness, tangent_terms):
    _dispatch(_stub)


# ----------------------------------------------------------- shared by every contact law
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
def tangential_force(law, h0, h1, h2, n0, n1, n2, twist, v0, v1, v2, vn, fn, kt):
    """One step of the tangential spring of a contact whose stored force is h [N]:
    (Ft0, Ft1, Ft2, capped), the new force to store.

    h is carried (:func:`carried`), incremented by kt·dt·(v − vn·n) (kt the spring's
    stiffness at this overlap [N/m], :func:`stiffness`; v the relative velocity of j
    w.r.t. i at the contact [m/s], vn its normal part) and capped to μ·fn (Coulomb).
    ``capped`` is True where the cap was applied (the contact slides).
    """
    t0, t1, t2 = carried(h0, h1, h2, n0, n1, n2, twist)
    t0 += kt * law.dt * (v0 - vn * n0)
    t1 += kt * law.dt * (v1 - vn * n1)
    t2 += kt * law.dt * (v2 - vn * n2)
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
def pair_stiffness(k, m, n0, n1, n2, kn, kt, slide, s0, s1, s2, mu_kn, coupling,
                   normal_only):
    """The 3×3 stiffness k[m] of a contact (dF_i = k·Δ, Δ the relative displacement of
    j's contact point w.r.t. i's) from the law's scalars at its overlap
    (:func:`tangent_terms`), n its normal:

    * sticking: kn n⊗n + kt (I − n⊗n);
    * sliding along s (``slide``; s = Ft/|Ft|, the direction of the capped force): less
      kt s⊗s (the *simple* plastic tangent: no tangential stiffness along the slip) and,
      with ``coupling``, less μ·kn s⊗n (``mu_kn``): the Mohr–Coulomb coupling of the
      consistent Coulomb tangent, the change of the cap μ·Fn with the overlap (it makes
      k non-symmetric);
    * ``normal_only`` (a contact without normal force, hence without friction, e.g.
      μ = 0): kn n⊗n.

    Geometric terms (the rotation of n and of the carried force) are not included.
    """
    nv = (n0, n1, n2)
    for x in range(3):
        for y in range(3):
            nn = nv[x] * nv[y]
            pr = (1.0 if x == y else 0.0) - nn
            k[m, x, y] = kn * nn + kt * pr
    if slide:
        sv = (s0, s1, s2)
        for x in range(3):
            for y in range(3):
                k[m, x, y] -= kt * sv[x] * sv[y]
        if coupling:
            for x in range(3):
                for y in range(3):
                    k[m, x, y] -= mu_kn * sv[x] * nv[y]
    if normal_only:
        for x in range(3):
            for y in range(3):
                k[m, x, y] = kn * (nv[x] * nv[y])


from .bond import (bond_constants, bond_shear, bond_unchanged, bond_damage,  # noqa: E402
                   bond_force)

__all__ = ["LAWS", "law_module", "law_params", "stiffness_bound", "pair_stiffnesses",
           "normal_force", "stiffness", "tangent_terms", "carried", "tangential_force",
           "at_coulomb_limit", "pair_stiffness", "bond_constants", "bond_shear",
           "bond_unchanged", "bond_damage", "bond_force"]

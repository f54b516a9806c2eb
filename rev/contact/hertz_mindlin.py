"""The Hertz–Mindlin contact law: Hertz's normal force, Mindlin's no-slip tangential
stiffness, Coulomb.

For spheres of radii r_i, r_j at overlap δ > 0, with the effective radius
R* = r_i r_j/(r_i + r_j) and the contact radius a = sqrt(R*·δ):

* normal force Fn = (4/3)·E*·sqrt(R*)·δ^{3/2} = (4/3)·E*·a·δ, normal stiffness
  kn = dFn/dδ = 2·E*·a;
* tangential spring of stiffness kt = 8·G*·a: the tangential force history is incremented
  by kt·v_t·dt at the current overlap (:func:`rev.contact.tangential_force`: carried
  objectively, no rescaling when the contact unloads), capped at μ·Fn (Coulomb);
* the grains are of one material, Young's modulus E and Poisson ratio ν
  (:class:`~rev.params.ContactParams` ``young_modulus``, ``poisson_ratio``), so that
  E* = (2(1 − ν²)/E)⁻¹ = E/(2(1 − ν²)) and G* = (2·2(2 − ν)(1 + ν)/E)⁻¹ =
  E/(4(2 − ν)(1 + ν)).

These are LAMMPS ``pair_style granular``'s ``hertz/material`` normal model and
``tangential mindlin`` with k_t = 8·G_eff (its mixing rules for E_eff and G_eff with both
particles of one material), without damping (the REV damps by Cundall's local rule); the
history is the tangential force, as in its ``mindlin/force`` variant. The friction
coefficient μ is ContactParams' ``friction``; ``kn`` and ``kt`` are not used.

The stiffness grows as sqrt(δ) without bound, so the time step is set at a chosen
overlap: :func:`stiffness_bound` is the stiffness of two spheres of the largest radius at
δ = ``dt_overlap``·R* (R* = r_max/2), and dt = dt_fraction·sqrt(m_min/k_max) from it
(:meth:`rev.state.Assembly.stable_time_step`). The guard of every call is, as for every
law, the measured stiffest mode of the prepared network (:mod:`rev.stability`, with each
contact's kn, kt at its own overlap).

The functions follow the interface of :mod:`rev.contact` (see there).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

HertzMindlinParams = namedtuple("HertzMindlinParams", (
    "e_star", "g_star", "mu", "kn_coh", "kt_coh", "delta_n0", "delta_t0", "alpha", "chi_star",
    "dt"))
HertzMindlinParams.__doc__ = """Run-constant parameters of the Hertz–Mindlin law (float64).

e_star, g_star: E*, G* [Pa]; mu: μ [-]; then the bond and time-step fields of every law
(:mod:`rev.contact`): kn_coh, kt_coh [N/m], delta_n0, delta_t0 [m], alpha, chi_star [-],
dt [s]."""
Params = HertzMindlinParams


def moduli(contact):
    """(E*, G*) [Pa] of two grains of the material of ``contact``."""
    e, nu = float(contact.young_modulus), float(contact.poisson_ratio)
    return e / (2.0 * (1.0 - nu * nu)), e / (4.0 * (2.0 - nu) * (1.0 + nu))


def params(contact, bond_fields, dt) -> HertzMindlinParams:
    """The :class:`HertzMindlinParams` of a ContactParams, the bond fields (Kn_coh, Kt_coh,
    δn0, δt0, α, χ*) and the time step [s]."""
    return HertzMindlinParams(*(float(v) for v in (*moduli(contact), contact.friction,
                                                   *bond_fields, dt)))


@njit(cache=True, inline="always", error_model="numpy")
def contact_radius(overlap, rad_i, rad_j):
    """a = sqrt(R*·δ) [m], R* = r_i r_j/(r_i + r_j)."""
    return np.sqrt(rad_i * rad_j / (rad_i + rad_j) * overlap)


def normal_force(law, overlap, rad_i, rad_j):
    """Fn = (4/3)·E*·a·δ [N]."""
    return (4.0 / 3.0) * law.e_star * contact_radius(overlap, rad_i, rad_j) * overlap


def stiffness(law, overlap, rad_i, rad_j):
    """(kn, kt) = (2·E*·a, 8·G*·a) [N/m]."""
    a = contact_radius(overlap, rad_i, rad_j)
    return 2.0 * law.e_star * a, 8.0 * law.g_star * a


def tangent_terms(law, overlap, rad_i, rad_j):
    """(kn, kt, μ·kn, μ·Fn), Fn as :func:`normal_force` rounds it."""
    a = contact_radius(overlap, rad_i, rad_j)
    kn = 2.0 * law.e_star * a
    return (kn, 8.0 * law.g_star * a, law.mu * kn,
            law.mu * ((4.0 / 3.0) * law.e_star * a * overlap))


def stiffness_bound(contact, particles):
    """(kn, kt) [N/m] of two spheres of radius r_max at the overlap dt_overlap·R*,
    R* = r_max/2: the stiffnesses that set the time step."""
    r = float(particles.radius_max)
    law = HertzMindlinParams(*moduli(contact), *([0.0] * 8))  # stiffness reads E*, G*
    kn, kt = stiffness(law, float(contact.dt_overlap) * (r * r / (r + r)), r, r)
    return float(kn), float(kt)

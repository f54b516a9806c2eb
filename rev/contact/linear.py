"""The linear contact law (the paper's eq. 1, granular part): Hooke springs and Coulomb.

Normal force Fn = Kn·δ (δ = r_i + r_j − |d| the overlap), normal stiffness Kn; tangential
spring of stiffness Kt (the force history incremented by Kt·v_t·dt,
:func:`rev.contact.tangential_force`), capped at μ·Fn. Kn, Kt and μ are
:class:`~rev.params.ContactParams`' ``kn``, ``kt`` and ``friction``; the radii play no
part. LAMMPS ``pair_style granular``: ``hooke`` with ``tangential linear_history``, no
damping (the REV damps by Cundall's local rule).

The functions follow the interface of :mod:`rev.contact` (see there); each fixes its
floating-point operation order, on which the trajectories' bits depend
(``bench/dem_pair.py`` compares them between commits).
"""
from __future__ import annotations

from collections import namedtuple

LinearParams = namedtuple("LinearParams", ("kn", "kt", "mu", "kn_coh", "kt_coh", "delta_n0",
                                           "delta_t0", "alpha", "chi_star", "dt"))
LinearParams.__doc__ = """Run-constant parameters of the linear law (all float64).

kn, kt: Kn, Kt [N/m]; mu: μ [-]; then the bond and time-step fields of every law
(:mod:`rev.contact`): kn_coh, kt_coh: Kn_coh, Kt_coh [N/m]; delta_n0, delta_t0: δn0, δt0
[m]; alpha: α [-]; chi_star: χ* [-]; dt: the time step [s]."""
Params = LinearParams


def params(contact, bond_fields, dt) -> LinearParams:
    """The :class:`LinearParams` of a ContactParams, the bond fields (Kn_coh, Kt_coh, δn0,
    δt0, α, χ*) and the time step [s], every field a float64."""
    return LinearParams(*(float(v) for v in (contact.kn, contact.kt, contact.friction,
                                             *bond_fields, dt)))


def normal_force(law, overlap, rad_i, rad_j):
    """Fn = Kn·δ [N]."""
    return law.kn * overlap


def stiffness(law, overlap, rad_i, rad_j):
    """(Kn, Kt) [N/m], whatever the overlap."""
    return law.kn, law.kt


def tangent_terms(law, overlap, rad_i, rad_j):
    """(Kn, Kt, μ·Kn, the Coulomb limit μ·Kn·δ) — the limit as (μ·Kn)·δ, the tangent's
    own rounding of μ·Fn."""
    mu_kn = law.mu * law.kn
    return law.kn, law.kt, mu_kn, mu_kn * overlap


def stiffness_bound(contact, particles):
    """(Kn, Kt) [N/m]: the law's stiffnesses are constant."""
    return contact.kn, contact.kt


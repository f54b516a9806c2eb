"""Diagnostics of an REV state: homogenised stress and the quasi-static indicators.

Everything here is a pure function of the :class:`~rev.state.Assembly` (the contact law
is evaluated without advancing any history), so measuring never changes the future.
"""
from __future__ import annotations

import numpy as np

from .forces import compute_forces, kernel_packs, output_buffers, N_CONTACTS, N_SLIDING, \
    SUM_CONTACT_FORCE, SUM_BOND_FORCE, N_BOND_FORCES
from .neighbors import cell_list_pairs, transfer_history
from .state import Assembly


def evaluate_forces(a: Assembly):
    """Forces of the current state without advancing any history:
    (force (N,3) [N], torque (N,3) [N·m], stress_sum (3,3) = Σ F_i ⊗ d [N·m], counts, sums).
    ``counts[N_SLIDING]`` counts the contacts whose stored tangential force sits on the
    Coulomb limit (not the engine's record ``a.sliding`` of the last step)."""
    law, particles, contacts, bonds = kernel_packs(a)
    pair_i = contacts.pair_i
    if a.needs_list:  # never stepped: evaluate on a fresh list (no history yet)
        skin = a.dynamics.skin * a.particles.radius_mean
        pair_i, pair_j = cell_list_pairs(a.pos, a.radius, a.h, skin)
        contacts = contacts._replace(
            pair_i=pair_i, pair_j=pair_j,
            tang=transfer_history(a.pair_i, a.pair_j, a.tang, pair_i, pair_j))
    # the evaluation writes only its sliding flags: into a scratch array, not the state's
    contacts = contacts._replace(sliding=np.zeros(pair_i.shape[0], np.int8))
    out = output_buffers(a.n_particles)
    compute_forces(law, particles, a.h, np.zeros((3, 3)), contacts, bonds, out, False)
    return out.force, out.torque, out.stress_sum, out.counts, out.sums


def stress(a: Assembly) -> np.ndarray:
    """Love–Weber stress (contacts and bonds) / V, symmetric part, (3,3) [Pa], tension +."""
    _, _, stress_sum, _, _ = evaluate_forces(a)
    s = stress_sum / a.volume
    return 0.5 * (s + s.T)


def measure(a: Assembly) -> dict:
    """Stress and diagnostics of the current state.

    Keys: ``stress`` (3,3) [Pa]; ``strain`` (3,3) relative to h_ref; ``unbalanced`` =
    mean |net force| / mean |interaction force| [-]; ``coordination`` = 2·contacts/N
    (geometric contacts only, rattlers included); ``mechanical_coordination`` over
    particles with ≥ 2 contacts; ``n_contacts``, ``n_sliding`` (contacts at the Coulomb
    limit at the kernel's last step); ``kinetic_energy`` of the
    fluctuating motion (translation + rotation) [J]; bond counts ``bonds_intact``
    (D = 0), ``bonds_damaged`` (0 < D < 1), ``bonds_broken``, split
    ``broken_opening``/``broken_shear``, ``mean_damage`` (over all bonds created,
    broken ones counting D = 1); ``mean_pressure`` = −tr σ/3 [Pa].
    """
    force, torque, stress_sum, counts, sums = evaluate_forces(a)
    n = a.n_particles
    s = stress_sum / a.volume
    s = 0.5 * (s + s.T)
    n_forces = counts[N_CONTACTS] + sums[N_BOND_FORCES]
    mean_force = (sums[SUM_CONTACT_FORCE] + sums[SUM_BOND_FORCE]) / n_forces if n_forces else 0.0
    net = np.sqrt((force ** 2).sum(axis=1)).mean()
    unbalanced = net / mean_force if mean_force > 0 else float("inf")
    ke = 0.5 * float((a.mass[:, None] * a.vel ** 2).sum() + (a.inertia[:, None] * a.spin ** 2).sum())
    contacts_per_particle = _contacts_per_particle(a)
    mech = contacts_per_particle >= 2
    mech_z = contacts_per_particle[mech].sum() / mech.sum() if mech.any() else 0.0
    d = a.bond_damage
    mode = a.bond_mode
    nb = a.n_bonds
    return {
        "stress": s,
        "strain": a.strain(),
        "mean_pressure": float(-np.trace(s) / 3.0),
        "unbalanced": float(unbalanced),
        "n_contacts": int(counts[N_CONTACTS]),
        # the contacts the kernel's Coulomb cap held at its last step (renumbered with the
        # pairs by sort_spatially); without that record, the stored histories are tested
        # against the cap at the current positions
        "n_sliding": int(np.count_nonzero(a.sliding))
        if a.sliding.shape == a.pair_i.shape and a.counters[0] > 0 else int(counts[N_SLIDING]),
        "coordination": 2.0 * counts[N_CONTACTS] / n,
        "mechanical_coordination": float(mech_z),
        "kinetic_energy": ke,
        "n_bonds": nb,
        "bonds_intact": int(np.count_nonzero((mode < 0) & (d == 0.0))),
        "bonds_damaged": int(np.count_nonzero((mode < 0) & (d > 0.0))),
        "bonds_broken": int(np.count_nonzero(mode >= 0)),
        "broken_opening": int(np.count_nonzero(mode == 0)),
        "broken_shear": int(np.count_nonzero(mode == 1)),
        "mean_damage": float(d.mean()) if nb else 0.0,
        "step": a.step,
    }


def _contacts_per_particle(a: Assembly) -> np.ndarray:
    """Number of geometric contacts (overlaps) of each particle."""
    x = a.pos
    counts = np.zeros(a.n_particles, np.int64)
    if a.pair_i.size:
        ds = x[a.pair_j] - x[a.pair_i]
        ds -= np.floor(ds + 0.5)
        dist = np.sqrt(((ds @ a.h.T) ** 2).sum(axis=1))
        touching = dist < a.radius[a.pair_i] + a.radius[a.pair_j]
        np.add.at(counts, a.pair_i[touching], 1)
        np.add.at(counts, a.pair_j[touching], 1)
    return counts


#: the least mean pressure a loading rate is set with [Pa] (rev.point.load_steps): an REV
#: that lost its pressure is loaded, and its inertial number reported, as if at this one
PRESSURE_FLOOR = 1.0


def inertial_number(a: Assembly, strain_rate: float, pressure: float) -> float:
    """I = ε̇·d_mean·sqrt(ρ/p) [-]; quasi-static when I ≲ 1e-3."""
    if pressure <= 0:
        return float("inf") if strain_rate > 0 else 0.0
    d = 2.0 * a.particles.radius_mean
    return float(strain_rate * d * np.sqrt(a.particles.density / pressure))

"""The force kernels: the contact law of :mod:`rev.contact` summed over the Verlet list
and the bond list (eq. 1).

Conventions: for a pair (i, j) the branch vector d points from i to j,
n = d/|d|; ``overlap`` = r_i + r_j − |d| > 0 in compression for contacts; ``opening``
δn = |d| − d_ref > 0 in tension for bonds. Forces are those exerted *on i by j*; j gets
the opposite. The homogenised (Love–Weber) stress is σ = (1/V) Σ F_i ⊗ d, tension
positive.

Granular part: one entry of the Verlet list, evaluated while the pair overlaps; its
tangential history is zeroed when the pair separates. Cohesive part: a static bond list,
independent of contact detection; once broken a bond is never evaluated again.

The kernels take typed packs (namedtuples, which numba accepts as arguments): the law's
constants (the ``Params`` of the scene's law, :func:`rev.contact.law_params`; each kernel is
compiled once per law), the particle arrays :class:`Particles`,
the Verlet list with its history :class:`Contacts`, the bonds with theirs
:class:`Bonds`, and the outputs :class:`Outputs`. :func:`kernel_packs` builds them from
an :class:`~rev.state.Assembly` (views of its arrays: the kernels advance them in place).
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from .contact import law_params, normal_force, stiffness, at_coulomb_limit, bond_damage, \
    bond_force
from .pair_kernels import (BLOCK, G_D, G_DIST2, G_RI, G_RJ, G_DV, G_WI, G_WJ, G_TANG, N_GIN,
                           O_F, O_T, O_TI, O_TJ, O_N, O_FN, O_CAPPED, N_GOUT, BI_A, BI_RI,
                           BI_RJ, BI_REF, BI_DV, BI_WI, BI_WJ, BI_DISP, BI_CHI, N_BIN, BO_D,
                           BO_N, BO_OPEN, BO_LI, BO_LJ, BO_U, BO_F, BO_TI, BO_TJ, BO_K,
                           BO_SAME, BO_DAMAGE, N_BOUT, branch, flat, gather_motion,
                           contact_block, bond_block, torques, accumulate, add_forces,
                           love_weber)

# indices of the per-call counters (``counts`` array)
N_CONTACTS, N_SLIDING, N_BROKEN_OPENING, N_BROKEN_SHEAR = 0, 1, 2, 3
N_COUNTS = 4
# indices of the per-call sums (``sums`` array): Σ|F_contact|, Σ|F_bond|, n bond forces
SUM_CONTACT_FORCE, SUM_BOND_FORCE, N_BOND_FORCES = 0, 1, 2
N_SUMS = 3

Particles = namedtuple("Particles", ("pos", "vel", "spin", "radius", "mass", "inertia"))
Particles.__doc__ = """The N particles: pos (N,3) reduced coordinates, vel (N,3) fluctuating
velocity [m/s], spin (N,3) [rad/s], radius, mass, inertia (N,) [m, kg, kg·m²]."""

Contacts = namedtuple("Contacts", ("pair_i", "pair_j", "tang", "sliding", "ref_pos", "ref_h"))
Contacts.__doc__ = """The Verlet list and its history: pair_i, pair_j (M,) int32, tang (M,3)
tangential force [N], sliding (M,) int8 (1 where the Coulomb cap held the contact at the
last force evaluation, else 0), and the configuration of its build, ref_pos (N,3) and
ref_h (3,3)."""

Bonds = namedtuple("Bonds", ("bond_i", "bond_j", "ref", "disp", "chi", "damage", "mode",
                             "chi_grew"))
Bonds.__doc__ = """The B bonds and their history: bond_i, bond_j (B,) int32, ref (B,)
reference distance [m], disp (B,3) tangential displacement δt [m], chi (B,) χ, damage (B,)
D, mode (B,) int8 (−1 alive, 0 broken by opening, 1 by shear), chi_grew (B,) int8 (1
where χ grew during the current kernel call: cleared by :func:`compute_forces` and by the
engine's loop at their start)."""

Outputs = namedtuple("Outputs", ("force", "torque", "stress_sum", "stiff_diag", "counts",
                                 "sums"))
Outputs.__doc__ = """The force kernels' outputs (overwritten): force, torque (N,3) [N, N·m];
stress_sum (3,3) = Σ F_i ⊗ d [N·m]; stiff_diag (3,) = Σ k (n_a d_a)² [N·m] (k the normal
stiffness of each interaction), the affine stiffness of each normal component times V
(used by the servo); counts (N_COUNTS,) int64
and sums (N_SUMS,) (see the module constants)."""

Scratch = namedtuple("Scratch", ("touch", "geom", "was", "gin", "gout", "alive", "bin",
                                 "bout"))
Scratch.__doc__ = """Work arrays of :func:`step_forces` for a list of M pairs and B bonds:
touch int64 and geom (·,4) the compacted touching pairs, was int8 the pairs that touched
at the previous call (1 for every pair when the list or its histories come from
elsewhere), each ≥ M long; alive int64 (≥ B) the compacted intact bonds; gin, gout one
block's inputs and outputs of the contact law, bin, bout of the bond law (BLOCK values
per row, the rows ``G_*``, ``O_*``, ``BI_*``, ``BO_*`` of :mod:`rev.pair_kernels`)."""


def output_buffers(n: int) -> Outputs:
    """Zeroed :class:`Outputs` of the force kernels for n particles."""
    return Outputs(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((3, 3)), np.zeros(3),
                   np.zeros(N_COUNTS, np.int64), np.zeros(N_SUMS))


@njit(cache=True, error_model="numpy")
def scratch_of(m, nb):
    """:class:`Scratch` for a list of m pairs and nb bonds, every pair flagged as
    possibly touching."""
    # the lanes of a block past the last contact or bond are computed too, on finite inputs
    return Scratch(np.empty(m, np.int64), np.empty((m, 4)), np.ones(m, np.int8),
                   np.ones(N_GIN * BLOCK), np.zeros(N_GOUT * BLOCK), np.empty(nb, np.int64),
                   np.ones(N_BIN * BLOCK), np.zeros(N_BOUT * BLOCK))


def kernel_packs(a):
    """(law, particles, contacts, bonds) of an :class:`~rev.state.Assembly`: its law's
    ``Params`` (:func:`rev.contact.law_params`) and views of its arrays, which the kernels advance
    in place. The one place the kernels' inputs are read from an Assembly."""
    if a.sliding.shape != a.pair_i.shape:
        a.sliding = np.zeros(a.pair_i.shape[0], np.int8)
    if a.bond_chi_grew.shape != a.bond_i.shape:
        a.bond_chi_grew = np.zeros(a.bond_i.shape[0], np.int8)
    return (law_params(a),
            Particles(a.pos, a.vel, a.spin, a.radius, a.mass, a.inertia),
            Contacts(a.pair_i, a.pair_j, a.tang, a.sliding, a.ref_pos, a.ref_h),
            Bonds(a.bond_i, a.bond_j, a.bond_ref, a.bond_disp, a.bond_chi, a.bond_damage,
                  a.bond_mode, a.bond_chi_grew))


@njit(cache=True, inline="always", error_model="numpy")
def _store(out, acc, n_contacts, n_sliding, n_broken_opening, n_broken_shear, sum_f, sum_b,
           n_bond_forces):
    """Write a kernel call's Love–Weber sums (``acc``, as
    :func:`rev.pair_kernels.love_weber`), counts and sums into ``out``."""
    for a in range(3):
        for b in range(3):
            out.stress_sum[a, b] = acc[3 * a + b]
        out.stiff_diag[a] = acc[9 + a]
    out.counts[N_CONTACTS] = n_contacts
    out.counts[N_SLIDING] = n_sliding
    out.counts[N_BROKEN_OPENING] = n_broken_opening
    out.counts[N_BROKEN_SHEAR] = n_broken_shear
    out.sums[SUM_CONTACT_FORCE] = sum_f
    out.sums[SUM_BOND_FORCE] = sum_b
    out.sums[N_BOND_FORCES] = n_bond_forces


@njit(cache=True, error_model="numpy")
def compute_forces(law, particles, h, vgrad, contacts, bonds, out, update):
    """Net force and torque on every particle, and the Love–Weber sums, into ``out``.

    ``law`` the law's ``Params`` (:func:`rev.contact.law_params`), ``particles``
    :class:`Particles`, h (3,3) cell [m], vgrad (3,3) velocity gradient L [1/s],
    ``contacts`` :class:`Contacts`,
    ``bonds`` :class:`Bonds`, ``out`` :class:`Outputs`. ``update``: advance histories (a
    time step: the engine's kernel :func:`step_forces`, so that every test of this
    function tests the production kernel; ``bonds.chi_grew`` is cleared first) or only
    evaluate the current state (diagnostics: the stored tangential forces and damage, no
    history changes; ``contacts.sliding`` then flags the contacts whose stored force sits
    on the Coulomb limit, and is the only array written besides ``out``).
    """
    pos = particles.pos
    radius = particles.radius
    if update:
        bonds.chi_grew[:] = 0
        step_forces(law, particles, h, vgrad, contacts, bonds, out,
                    scratch_of(contacts.pair_i.shape[0], bonds.bond_i.shape[0]), True, True)
        return
    pair_i = contacts.pair_i
    pair_j = contacts.pair_j
    tang = contacts.tang
    sliding = contacts.sliding
    hc = flat(h)
    out.force[:, :] = 0.0
    out.torque[:, :] = 0.0
    acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    n_contacts = 0
    n_sliding = 0
    sum_f = 0.0
    for c in range(pair_i.shape[0]):
        i = pair_i[c]
        j = pair_j[c]
        sliding[c] = 0
        d0, d1, d2 = branch(pos, hc, i, j)
        dist2 = d0 * d0 + d1 * d1 + d2 * d2
        rsum = radius[i] + radius[j]
        if dist2 >= rsum * rsum:
            continue
        dist = np.sqrt(dist2)
        n0 = d0 / dist
        n1 = d1 / dist
        n2 = d2 / dist
        overlap = rsum - dist
        fn = normal_force(law, overlap, radius[i], radius[j])
        kn, kt = stiffness(law, overlap, radius[i], radius[j])
        t0 = tang[c, 0]
        t1 = tang[c, 1]
        t2 = tang[c, 2]
        if at_coulomb_limit(law, fn, t0, t1, t2):
            sliding[c] = 1
            n_sliding += 1
        n_contacts += 1
        sum_f += np.sqrt(fn * fn + t0 * t0 + t1 * t1 + t2 * t2)
        f0 = -fn * n0 + t0
        f1 = -fn * n1 + t1
        f2 = -fn * n2 + t2
        add_forces(out.force, out.torque, i, j, f0, f1, f2, t0, t1, t2, n0, n1, n2,
                   radius[i] - 0.5 * overlap, radius[j] - 0.5 * overlap)
        acc = love_weber(acc, f0, f1, f2, d0, d1, d2, n0, n1, n2, kn)
    sum_b = 0.0
    n_bond_forces = 0
    for b in range(bonds.bond_i.shape[0]):
        if bonds.mode[b] >= 0:
            continue
        i = bonds.bond_i[b]
        j = bonds.bond_j[b]
        d0, d1, d2 = branch(pos, hc, i, j)
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        n0 = d0 / dist
        n1 = d1 / dist
        n2 = d2 / dist
        opening = dist - bonds.ref[b]
        gap = dist - radius[i] - radius[j]
        kb, fnc, u0, u1, u2 = bond_force(law, bonds.damage[b], opening, bonds.disp[b, 0],
                                         bonds.disp[b, 1], bonds.disp[b, 2])
        f0 = fnc * n0 + u0
        f1 = fnc * n1 + u1
        f2 = fnc * n2 + u2
        add_forces(out.force, out.torque, i, j, f0, f1, f2, u0, u1, u2, n0, n1, n2,
                   radius[i] + 0.5 * gap, radius[j] + 0.5 * gap)
        acc = love_weber(acc, f0, f1, f2, d0, d1, d2, n0, n1, n2, kb)
        sum_b += np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        n_bond_forces += 1
    _store(out, acc, n_contacts, n_sliding, 0, 0, sum_f, sum_b, n_bond_forces)


@njit(cache=True, error_model="numpy")
def step_forces(law, particles, h, vgrad, contacts, bonds, out, work, need_stress,
                need_sums):
    """The time-step kernel of the engine: :func:`compute_forces` with ``update = True``
    and the same result bit for bit, organised for speed (packs as there; ``work`` a
    :class:`Scratch`).

    Pass 1 streams over the Verlet list and compacts the touching pairs (their indices
    into ``work.touch`` and their branch vectors into ``work.geom``), zeroing the
    history and the sliding flag of pairs that separated. ``work.was`` flags the pairs
    that touched at the previous call (only those can hold a history; 1 for every pair
    when the list or its histories come from elsewhere, e.g. after a rebuild), so that
    the history array is not read for the others; pass 2 evaluates the contact law on
    the touching pairs only and writes their ``contacts.sliding`` flag, by blocks of
    BLOCK contacts: a scalar loop gathers a block's inputs into rows (``work.gin``), the
    law runs on the whole block as one branch-free loop that LLVM vectorises
    (:func:`rev.pair_kernels.contact_block`: its three square roots and three divisions, a
    fifth of the kernel's time when scalar, run four lanes at a time with AVX2), and a
    scalar loop scatters the forces, torques and histories in list order. Vectorising changes no
    bit: IEEE sqrt, division, product and sum round the same in a vector lane, and no
    sum is reordered. The bond pass runs by blocks of intact bonds the same way
    (:func:`rev.pair_kernels.bond_block`; the damage rule runs in the scatter, only for the
    bonds whose χ may grow) and marks ``bonds.chi_grew`` where χ grows (never clears it).
    ``need_stress``: fill stress_sum and stiff_diag (else zero); ``need_sums``: fill
    ``sums`` (Σ|F|, used by the balance check; else zero).

    No fastmath: the flags contract, arcp, nsz, afn gain ~13 % here but change the
    rounding, and a DEM trajectory amplifies any rounding change (a damaging-REV test
    then sees bonds break that do not break with IEEE arithmetic).
    """
    pos = particles.pos
    vel = particles.vel
    spin = particles.spin
    radius = particles.radius
    pair_i = contacts.pair_i
    pair_j = contacts.pair_j
    tang = contacts.tang
    sliding = contacts.sliding
    touch = work.touch
    geom = work.geom
    was = work.was
    force = out.force
    torque = out.torque
    dt = law.dt
    force[:, :] = 0.0
    torque[:, :] = 0.0
    hc = flat(h)
    lc = flat(vgrad)
    # ---- pass 1: geometry of every Verlet pair, compaction of the touching ones
    m = 0
    for c in range(pair_i.shape[0]):
        i = pair_i[c]
        j = pair_j[c]
        d0, d1, d2 = branch(pos, hc, i, j)
        dist2 = d0 * d0 + d1 * d1 + d2 * d2
        rsum = radius[i] + radius[j]
        # branch-free compaction: always write, advance only when touching
        touch[m] = c
        geom[m, 0] = d0
        geom[m, 1] = d1
        geom[m, 2] = d2
        geom[m, 3] = dist2
        hit = np.int8(dist2 < rsum * rsum)
        m += hit
        # a pair that just separated loses its history (rare: a predictable branch)
        if was[c] > hit:
            tang[c, 0] = 0.0
            tang[c, 1] = 0.0
            tang[c, 2] = 0.0
            sliding[c] = 0
        was[c] = hit
    # ---- pass 2: the contact law on the touching pairs, by blocks of BLOCK: gather the
    # block's inputs, evaluate the law on all its lanes at once (vectorised), scatter the
    # forces in list order (the sums' order, hence their bits, are those of a plain loop)
    acc = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    sum_f = 0.0
    n_sliding = 0
    gin = work.gin
    gout = work.gout
    for q0 in range(0, m, BLOCK):
        nb = min(BLOCK, m - q0)
        for k in range(nb):
            q = q0 + k
            c = touch[q]
            i = pair_i[c]
            j = pair_j[c]
            gin[(G_D + 0) * BLOCK + k] = geom[q, 0]
            gin[(G_D + 1) * BLOCK + k] = geom[q, 1]
            gin[(G_D + 2) * BLOCK + k] = geom[q, 2]
            gather_motion(gin, G_DV, G_WI, G_WJ, k, i, j, vel, spin)
            gin[(G_TANG + 0) * BLOCK + k] = tang[c, 0]
            gin[(G_TANG + 1) * BLOCK + k] = tang[c, 1]
            gin[(G_TANG + 2) * BLOCK + k] = tang[c, 2]
            gin[G_DIST2 * BLOCK + k] = geom[q, 3]
            gin[G_RI * BLOCK + k] = radius[i]
            gin[G_RJ * BLOCK + k] = radius[j]
        contact_block(law, lc, gin, gout)
        for k in range(nb):
            q = q0 + k
            c = touch[q]
            i = pair_i[c]
            j = pair_j[c]
            f0 = gout[(O_F + 0) * BLOCK + k]
            f1 = gout[(O_F + 1) * BLOCK + k]
            f2 = gout[(O_F + 2) * BLOCK + k]
            tang[c, 0] = gout[(O_T + 0) * BLOCK + k]
            tang[c, 1] = gout[(O_T + 1) * BLOCK + k]
            tang[c, 2] = gout[(O_T + 2) * BLOCK + k]
            capped = np.int8(gout[O_CAPPED * BLOCK + k] != 0.0)
            sliding[c] = capped
            n_sliding += capped
            accumulate(force, torque, i, j, f0, f1, f2, gout[(O_TI + 0) * BLOCK + k],
                       gout[(O_TI + 1) * BLOCK + k], gout[(O_TI + 2) * BLOCK + k],
                       gout[(O_TJ + 0) * BLOCK + k], gout[(O_TJ + 1) * BLOCK + k],
                       gout[(O_TJ + 2) * BLOCK + k])
            if need_stress:
                # the normal stiffness at the block's overlap (same bits); a constant for
                # the linear law, whose kernel then computes no overlap here
                rad_i = radius[i]
                rad_j = radius[j]
                kn = stiffness(law, (rad_i + rad_j) - np.sqrt(geom[q, 3]), rad_i, rad_j)[0]
                acc = love_weber(acc, f0, f1, f2, geom[q, 0], geom[q, 1], geom[q, 2],
                                 gout[(O_N + 0) * BLOCK + k], gout[(O_N + 1) * BLOCK + k],
                                 gout[(O_N + 2) * BLOCK + k], kn)
            if need_sums:
                fn = gout[O_FN * BLOCK + k]
                t0 = tang[c, 0]
                t1 = tang[c, 1]
                t2 = tang[c, 2]
                sum_f += np.sqrt(fn * fn + t0 * t0 + t1 * t1 + t2 * t2)

    # ---- cohesive bonds (none in a scene without bonds: the loops are empty), by blocks
    # of BLOCK intact bonds as the contacts: gather, vectorised law
    # (:func:`rev.pair_kernels.bond_block`), scatter in list order; the damage rule runs in
    # the scatter only for the bonds whose χ may grow
    sum_b = 0.0
    n_bond_forces = 0
    n_broken_opening = 0
    n_broken_shear = 0
    alive = work.alive
    n_alive = 0
    for b in range(bonds.bond_i.shape[0]):
        alive[n_alive] = b
        n_alive += np.int64(bonds.mode[b] < 0)
    bin = work.bin
    bout = work.bout
    disp = bonds.disp
    for q0 in range(0, n_alive, BLOCK):
        nb = min(BLOCK, n_alive - q0)
        for k in range(nb):
            b = alive[q0 + k]
            i = bonds.bond_i[b]
            j = bonds.bond_j[b]
            bin[(BI_A + 0) * BLOCK + k] = pos[j, 0] - pos[i, 0]
            bin[(BI_A + 1) * BLOCK + k] = pos[j, 1] - pos[i, 1]
            bin[(BI_A + 2) * BLOCK + k] = pos[j, 2] - pos[i, 2]
            bin[BI_RI * BLOCK + k] = radius[i]
            bin[BI_RJ * BLOCK + k] = radius[j]
            bin[BI_REF * BLOCK + k] = bonds.ref[b]
            gather_motion(bin, BI_DV, BI_WI, BI_WJ, k, i, j, vel, spin)
            bin[(BI_DISP + 0) * BLOCK + k] = disp[b, 0]
            bin[(BI_DISP + 1) * BLOCK + k] = disp[b, 1]
            bin[(BI_DISP + 2) * BLOCK + k] = disp[b, 2]
            bin[BI_CHI * BLOCK + k] = bonds.chi[b]
        bond_block(law, hc, lc, bin, bout)
        for k in range(nb):
            b = alive[q0 + k]
            i = bonds.bond_i[b]
            j = bonds.bond_j[b]
            u0 = bout[(BO_U + 0) * BLOCK + k]
            u1 = bout[(BO_U + 1) * BLOCK + k]
            u2 = bout[(BO_U + 2) * BLOCK + k]
            disp[b, 0] = u0
            disp[b, 1] = u1
            disp[b, 2] = u2
            n0 = bout[(BO_N + 0) * BLOCK + k]
            n1 = bout[(BO_N + 1) * BLOCK + k]
            n2 = bout[(BO_N + 2) * BLOCK + k]
            if bout[BO_SAME * BLOCK + k] != 0.0:
                bonds.damage[b] = bout[BO_DAMAGE * BLOCK + k]
                kb = bout[BO_K * BLOCK + k]
                f0 = bout[(BO_F + 0) * BLOCK + k]
                f1 = bout[(BO_F + 1) * BLOCK + k]
                f2 = bout[(BO_F + 2) * BLOCK + k]
                ti0 = bout[(BO_TI + 0) * BLOCK + k]
                ti1 = bout[(BO_TI + 1) * BLOCK + k]
                ti2 = bout[(BO_TI + 2) * BLOCK + k]
                tj0 = bout[(BO_TJ + 0) * BLOCK + k]
                tj1 = bout[(BO_TJ + 1) * BLOCK + k]
                tj2 = bout[(BO_TJ + 2) * BLOCK + k]
            else:  # χ may grow: the damage rule, scalar
                opening = bout[BO_OPEN * BLOCK + k]
                chi_old = bonds.chi[b]
                chi_new, damage, mode = bond_damage(law, opening, u0, u1, u2, chi_old)
                bonds.chi[b] = chi_new
                if chi_new > chi_old:
                    bonds.chi_grew[b] = 1
                if mode >= 0:
                    bonds.mode[b] = mode
                    bonds.damage[b] = 1.0
                    if mode == 0:
                        n_broken_opening += 1
                    else:
                        n_broken_shear += 1
                    continue
                bonds.damage[b] = damage
                kb, fnc, ktu0, ktu1, ktu2 = bond_force(law, damage, opening, u0, u1, u2)
                f0 = fnc * n0 + ktu0
                f1 = fnc * n1 + ktu1
                f2 = fnc * n2 + ktu2
                ti0, ti1, ti2, tj0, tj1, tj2 = torques(ktu0, ktu1, ktu2, n0, n1, n2,
                                                       bout[BO_LI * BLOCK + k],
                                                       bout[BO_LJ * BLOCK + k])
            accumulate(force, torque, i, j, f0, f1, f2, ti0, ti1, ti2, tj0, tj1, tj2)
            if need_stress:
                acc = love_weber(acc, f0, f1, f2, bout[(BO_D + 0) * BLOCK + k],
                                 bout[(BO_D + 1) * BLOCK + k], bout[(BO_D + 2) * BLOCK + k],
                                 n0, n1, n2, kb)
            if need_sums:
                sum_b += np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            n_bond_forces += 1

    _store(out, acc, m, n_sliding, n_broken_opening, n_broken_shear, sum_f, sum_b,
           n_bond_forces)

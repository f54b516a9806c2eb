"""The contact law: granular-frictional contacts and damageable cohesive bonds (eq. 1).

Conventions (``DESIGN.md``): for a pair (i, j) the branch vector d points from i to j,
n = d/|d|; ``overlap`` = r_i + r_j − |d| > 0 in compression for contacts; ``opening``
δn = |d| − d_ref > 0 in tension for bonds. Forces are those exerted *on i by j*; j gets
the opposite. The homogenised (Love–Weber) stress is σ = (1/V) Σ F_i ⊗ d, tension
positive.

Granular part (one entry of the Verlet list): Fn = Kn·overlap (repulsive, zero without
overlap); incremental tangential spring Ft += Kt·v_t·dt, its history first carried into
the current tangent plane (projection, then the rigid twist of the pair about n, then
rescaling to its former magnitude: a rigid rotation changes no force); Coulomb cap
|Ft| ≤ μ·Fn. The history is zeroed when the pair separates.

Cohesive part (a static bond list, independent of contact detection): linear elastic in
opening and compression, Fn_coh = Kn_coh·δn towards j, Ft_coh = Kt_coh·δt with δt the
tangential displacement accumulated objectively (same carrying rule) since bonding;
damage by :func:`rev.damage.damage_update` (eqs. 4–5); weighted by (1 − D); once
broken the bond is never evaluated again.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .damage import damage_update, breakage_mode

# indices of the per-call counters (``counts`` array)
N_CONTACTS, N_SLIDING, N_BROKEN_OPENING, N_BROKEN_SHEAR = 0, 1, 2, 3
N_COUNTS = 4
# indices of the per-call sums (``sums`` array): Σ|F_contact|, Σ|F_bond|, n bond forces
SUM_CONTACT_FORCE, SUM_BOND_FORCE, N_BOND_FORCES = 0, 1, 2
N_SUMS = 3


def output_buffers(n: int):
    """Zeroed outputs of the force kernels for n particles:
    (force (n,3), torque (n,3), stress_sum (3,3), stiff_diag (3,), counts, sums)."""
    return (np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((3, 3)), np.zeros(3),
            np.zeros(N_COUNTS, np.int64), np.zeros(N_SUMS))


@njit(cache=True, inline="always", error_model="numpy")
def _carry(hist, c, n0, n1, n2, twist):
    """Carry a tangential history vector into the current tangent plane (objective).

    Projection removes the component along the new normal, ``twist`` (= dt·ω̄·n, the
    pair's mean spin about n) rotates it about n, and the result is rescaled to the
    former magnitude so that rigid rotations neither create nor destroy force.
    """
    t0 = hist[c, 0]
    t1 = hist[c, 1]
    t2 = hist[c, 2]
    mag2 = t0 * t0 + t1 * t1 + t2 * t2
    if mag2 == 0.0:
        return 0.0, 0.0, 0.0
    dot = t0 * n0 + t1 * n1 + t2 * n2
    t0 -= dot * n0
    t1 -= dot * n1
    t2 -= dot * n2
    # rotation about n by the angle `twist` (first order; the rescale restores |t|)
    r0 = t0 + twist * (n1 * t2 - n2 * t1)
    r1 = t1 + twist * (n2 * t0 - n0 * t2)
    r2 = t2 + twist * (n0 * t1 - n1 * t0)
    new2 = r0 * r0 + r1 * r1 + r2 * r2
    if new2 == 0.0:
        return 0.0, 0.0, 0.0
    scale = np.sqrt(mag2 / new2)
    return r0 * scale, r1 * scale, r2 * scale


@njit(cache=True, error_model="numpy")
def compute_forces(pos, vel, spin, radius, h, vgrad,
                   pair_i, pair_j, tang,
                   bond_i, bond_j, bond_ref, bond_disp, bond_chi, bond_damage, bond_mode,
                   kn, kt, mu, kn_coh, kt_coh, delta_n0, delta_t0, alpha, chi_star,
                   dt, update,
                   force, torque, stress_sum, stiff_diag, counts, sums):
    """Net force and torque on every particle, and the Love–Weber sums.

    Inputs: pos (N,3) reduced, vel (N,3) fluctuating velocity [m/s], spin (N,3) [rad/s],
    radius (N,) [m], h (3,3) cell [m], vgrad (3,3) velocity gradient L [1/s];
    Verlet pairs pair_i/pair_j (M,) with tangential history ``tang`` (M,3) [N];
    bonds bond_i/bond_j (B,), reference distance bond_ref (B,) [m], accumulated
    tangential displacement bond_disp (B,3) [m], χ bond_chi (B,), D bond_damage (B,),
    bond_mode (B,) int8 (−1 alive, 0 broken by opening, 1 broken by shear).
    ``update``: advance histories (a time step: the engine's kernel :func:`step_forces`,
    so that every test of this function tests the production kernel) or only evaluate
    the current state (diagnostics: the stored tangential forces and damage, no history
    changes).

    Outputs (overwritten): force, torque (N,3); stress_sum (3,3) = Σ F_i ⊗ d [N·m];
    stiff_diag (3,) = Σ k (n_a d_a)² [N·m], the affine stiffness of each normal
    component times V (used by the servo); counts, sums (see module constants).
    """
    if update:
        m = pair_i.shape[0]
        step_forces(pos, vel, spin, radius, h, vgrad, pair_i, pair_j, tang,
                    bond_i, bond_j, bond_ref, bond_disp, bond_chi, bond_damage, bond_mode,
                    kn, kt, mu, kn_coh, kt_coh, delta_n0, delta_t0, alpha, chi_star,
                    dt, True, True, force, torque, stress_sum, stiff_diag, counts, sums,
                    np.empty(m, np.int64), np.empty((m, 4)), np.ones(m, np.int8))
        return
    force[:, :] = 0.0
    torque[:, :] = 0.0
    stress_sum[:, :] = 0.0
    stiff_diag[:] = 0.0
    counts[:] = 0
    sums[:] = 0.0
    n_contacts = 0
    n_sliding = 0
    sum_f = 0.0
    for c in range(pair_i.shape[0]):
        i = pair_i[c]
        j = pair_j[c]
        d0, d1, d2 = _branch(pos, h, i, j)
        dist2 = d0 * d0 + d1 * d1 + d2 * d2
        rsum = radius[i] + radius[j]
        if dist2 >= rsum * rsum:
            continue
        dist = np.sqrt(dist2)
        n0 = d0 / dist
        n1 = d1 / dist
        n2 = d2 / dist
        overlap = rsum - dist
        fn = kn * overlap
        t0 = tang[c, 0]
        t1 = tang[c, 1]
        t2 = tang[c, 2]
        fmax = mu * fn
        if t0 * t0 + t1 * t1 + t2 * t2 >= fmax * fmax * (1.0 - 1e-12) and fmax > 0.0:
            n_sliding += 1
        n_contacts += 1
        sum_f += np.sqrt(fn * fn + t0 * t0 + t1 * t1 + t2 * t2)
        _apply(force, torque, stress_sum, stiff_diag, i, j, d0, d1, d2, n0, n1, n2,
               -fn * n0 + t0, -fn * n1 + t1, -fn * n2 + t2, t0, t1, t2,
               radius[i] - 0.5 * overlap, radius[j] - 0.5 * overlap, kn)
    sum_b = 0.0
    n_bond_forces = 0
    for b in range(bond_i.shape[0]):
        if bond_mode[b] >= 0:
            continue
        i = bond_i[b]
        j = bond_j[b]
        d0, d1, d2 = _branch(pos, h, i, j)
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        n0 = d0 / dist
        n1 = d1 / dist
        n2 = d2 / dist
        opening = dist - bond_ref[b]
        gap = dist - radius[i] - radius[j]
        keep = 1.0 - bond_damage[b]
        fnc = keep * kn_coh * opening          # > 0 in tension: pulls i towards j
        u0 = keep * kt_coh * bond_disp[b, 0]
        u1 = keep * kt_coh * bond_disp[b, 1]
        u2 = keep * kt_coh * bond_disp[b, 2]
        f0 = fnc * n0 + u0
        f1 = fnc * n1 + u1
        f2 = fnc * n2 + u2
        _apply(force, torque, stress_sum, stiff_diag, i, j, d0, d1, d2, n0, n1, n2,
               f0, f1, f2, u0, u1, u2, radius[i] + 0.5 * gap, radius[j] + 0.5 * gap,
               keep * kn_coh)
        sum_b += np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        n_bond_forces += 1
    counts[N_CONTACTS] = n_contacts
    counts[N_SLIDING] = n_sliding
    sums[SUM_CONTACT_FORCE] = sum_f
    sums[SUM_BOND_FORCE] = sum_b
    sums[N_BOND_FORCES] = n_bond_forces


@njit(cache=True, inline="always", error_model="numpy")
def _branch(pos, h, i, j):
    """Branch vector d from i to j (minimum image in reduced space) [m]."""
    a0 = pos[j, 0] - pos[i, 0]
    a1 = pos[j, 1] - pos[i, 1]
    a2 = pos[j, 2] - pos[i, 2]
    a0 -= np.floor(a0 + 0.5)
    a1 -= np.floor(a1 + 0.5)
    a2 -= np.floor(a2 + 0.5)
    return (h[0, 0] * a0 + h[0, 1] * a1 + h[0, 2] * a2,
            h[1, 0] * a0 + h[1, 1] * a1 + h[1, 2] * a2,
            h[2, 0] * a0 + h[2, 1] * a1 + h[2, 2] * a2)


@njit(cache=True, inline="always", error_model="numpy")
def _apply(force, torque, stress_sum, stiff_diag, i, j, d0, d1, d2, n0, n1, n2,
           f0, f1, f2, t0, t1, t2, ri, rj, k):
    """Add an interaction's force F (on i; −F on j), the torques of its tangential part
    t with levers ri, rj, its Love–Weber term F ⊗ d and affine stiffness k (n_a d_a)²."""
    force[i, 0] += f0
    force[i, 1] += f1
    force[i, 2] += f2
    force[j, 0] -= f0
    force[j, 1] -= f1
    force[j, 2] -= f2
    c0 = n1 * t2 - n2 * t1
    c1 = n2 * t0 - n0 * t2
    c2 = n0 * t1 - n1 * t0
    torque[i, 0] += ri * c0
    torque[i, 1] += ri * c1
    torque[i, 2] += ri * c2
    torque[j, 0] += rj * c0
    torque[j, 1] += rj * c1
    torque[j, 2] += rj * c2
    stress_sum[0, 0] += f0 * d0
    stress_sum[0, 1] += f0 * d1
    stress_sum[0, 2] += f0 * d2
    stress_sum[1, 0] += f1 * d0
    stress_sum[1, 1] += f1 * d1
    stress_sum[1, 2] += f1 * d2
    stress_sum[2, 0] += f2 * d0
    stress_sum[2, 1] += f2 * d1
    stress_sum[2, 2] += f2 * d2
    stiff_diag[0] += k * d0 * d0 * n0 * n0
    stiff_diag[1] += k * d1 * d1 * n1 * n1
    stiff_diag[2] += k * d2 * d2 * n2 * n2


@njit(cache=True, error_model="numpy")
def step_forces(pos, vel, spin, radius, h, vgrad,
                pair_i, pair_j, tang,
                bond_i, bond_j, bond_ref, bond_disp, bond_chi, bond_damage, bond_mode,
                kn, kt, mu, kn_coh, kt_coh, delta_n0, delta_t0, alpha, chi_star,
                dt, need_stress, need_sums,
                force, torque, stress_sum, stiff_diag, counts, sums, touch, geom, was):
    """The time-step kernel of the engine: :func:`compute_forces` with ``update = True``
    and the same result bit for bit, organised for speed.

    Pass 1 streams over the Verlet list and compacts the touching pairs (their indices
    into ``touch`` (≥ M,) int64 and their branch vectors into ``geom`` (≥ M, 4)), zeroing
    the history of pairs that separated. ``was`` (≥ M,) int8 flags the pairs that touched
    at the previous call (only those can hold a history; set it to 1 for every pair when
    the list or its histories come from elsewhere, e.g. after a rebuild), so that the
    history array is not read for the others; pass 2 evaluates the contact law on the
    touching pairs only. ``need_stress``: fill stress_sum and stiff_diag (else zero);
    ``need_sums``: fill ``sums`` (Σ|F|, used by the balance check; else zero).

    No fastmath: the flags contract, arcp, nsz, afn gain ~13 % here but change the rounding, and a
    DEM trajectory amplifies any rounding change (a damaging-REV test then sees bonds
    break that do not break with IEEE arithmetic).
    """
    force[:, :] = 0.0
    torque[:, :] = 0.0
    stress_sum[:, :] = 0.0
    stiff_diag[:] = 0.0
    counts[:] = 0
    sums[:] = 0.0
    h00, h01, h02 = h[0, 0], h[0, 1], h[0, 2]
    h10, h11, h12 = h[1, 0], h[1, 1], h[1, 2]
    h20, h21, h22 = h[2, 0], h[2, 1], h[2, 2]
    L00, L01, L02 = vgrad[0, 0], vgrad[0, 1], vgrad[0, 2]
    L10, L11, L12 = vgrad[1, 0], vgrad[1, 1], vgrad[1, 2]
    L20, L21, L22 = vgrad[2, 0], vgrad[2, 1], vgrad[2, 2]
    # ---- pass 1: geometry of every Verlet pair, compaction of the touching ones
    m = 0
    for c in range(pair_i.shape[0]):
        i = pair_i[c]
        j = pair_j[c]
        a0 = pos[j, 0] - pos[i, 0]
        a1 = pos[j, 1] - pos[i, 1]
        a2 = pos[j, 2] - pos[i, 2]
        # minimum image: a − floor(a + 1/2) for a in (−1, 1), without the rounding call
        x0 = a0 + 0.5
        x1 = a1 + 0.5
        x2 = a2 + 0.5
        a0 -= np.float64(x0 >= 1.0) - np.float64(x0 < 0.0)
        a1 -= np.float64(x1 >= 1.0) - np.float64(x1 < 0.0)
        a2 -= np.float64(x2 >= 1.0) - np.float64(x2 < 0.0)
        d0 = h00 * a0 + h01 * a1 + h02 * a2
        d1 = h10 * a0 + h11 * a1 + h12 * a2
        d2 = h20 * a0 + h21 * a1 + h22 * a2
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
        was[c] = hit
    # ---- pass 2: the contact law on the touching pairs, in list order
    s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
    k0 = k1 = k2 = 0.0
    sum_f = 0.0
    n_sliding = 0
    for q in range(m):
        c = touch[q]
        i = pair_i[c]
        j = pair_j[c]
        d0 = geom[q, 0]
        d1 = geom[q, 1]
        d2 = geom[q, 2]
        dist = np.sqrt(geom[q, 3])
        inv = 1.0 / dist
        n0 = d0 * inv
        n1 = d1 * inv
        n2 = d2 * inv
        rad_i = radius[i]
        rad_j = radius[j]
        overlap = (rad_i + rad_j) - dist
        fn = kn * overlap
        ri = rad_i - 0.5 * overlap
        rj = rad_j - 0.5 * overlap
        wi0 = spin[i, 0]
        wi1 = spin[i, 1]
        wi2 = spin[i, 2]
        wj0 = spin[j, 0]
        wj1 = spin[j, 1]
        wj2 = spin[j, 2]
        w0 = ri * wi0 + rj * wj0
        w1 = ri * wi1 + rj * wj1
        w2 = ri * wi2 + rj * wj2
        v0 = vel[j, 0] - vel[i, 0] + L00 * d0 + L01 * d1 + L02 * d2 - (w1 * n2 - w2 * n1)
        v1 = vel[j, 1] - vel[i, 1] + L10 * d0 + L11 * d1 + L12 * d2 - (w2 * n0 - w0 * n2)
        v2 = vel[j, 2] - vel[i, 2] + L20 * d0 + L21 * d1 + L22 * d2 - (w0 * n1 - w1 * n0)
        vn = v0 * n0 + v1 * n1 + v2 * n2
        twist = 0.5 * dt * ((wi0 + wj0) * n0 + (wi1 + wj1) * n1 + (wi2 + wj2) * n2)
        t0, t1, t2 = _carry(tang, c, n0, n1, n2, twist)
        t0 += kt * dt * (v0 - vn * n0)
        t1 += kt * dt * (v1 - vn * n1)
        t2 += kt * dt * (v2 - vn * n2)
        ft2 = t0 * t0 + t1 * t1 + t2 * t2
        fmax = mu * fn
        # Coulomb cap without a branch (sliding is frequent and unpredictable): the
        # ratio is computed for every contact, selected only where the cap is exceeded
        slide = ft2 > fmax * fmax
        ratio = fmax / np.sqrt(ft2)
        scale = ratio if slide else 1.0
        t0 *= scale
        t1 *= scale
        t2 *= scale
        n_sliding += slide
        tang[c, 0] = t0
        tang[c, 1] = t1
        tang[c, 2] = t2
        f0 = -fn * n0 + t0
        f1 = -fn * n1 + t1
        f2 = -fn * n2 + t2
        force[i, 0] += f0
        force[i, 1] += f1
        force[i, 2] += f2
        force[j, 0] -= f0
        force[j, 1] -= f1
        force[j, 2] -= f2
        c0 = n1 * t2 - n2 * t1
        c1 = n2 * t0 - n0 * t2
        c2 = n0 * t1 - n1 * t0
        torque[i, 0] += ri * c0
        torque[i, 1] += ri * c1
        torque[i, 2] += ri * c2
        torque[j, 0] += rj * c0
        torque[j, 1] += rj * c1
        torque[j, 2] += rj * c2
        if need_stress:
            s00 += f0 * d0
            s01 += f0 * d1
            s02 += f0 * d2
            s10 += f1 * d0
            s11 += f1 * d1
            s12 += f1 * d2
            s20 += f2 * d0
            s21 += f2 * d1
            s22 += f2 * d2
            k0 += kn * d0 * d0 * n0 * n0
            k1 += kn * d1 * d1 * n1 * n1
            k2 += kn * d2 * d2 * n2 * n2
        if need_sums:
            sum_f += np.sqrt(fn * fn + t0 * t0 + t1 * t1 + t2 * t2)

    # ---- cohesive bonds (none in a scene without bonds: the loop is empty)
    sum_b = 0.0
    n_bond_forces = 0
    n_broken_opening = 0
    n_broken_shear = 0
    for b in range(bond_i.shape[0]):
        if bond_mode[b] >= 0:
            continue
        i = bond_i[b]
        j = bond_j[b]
        a0 = pos[j, 0] - pos[i, 0]
        a1 = pos[j, 1] - pos[i, 1]
        a2 = pos[j, 2] - pos[i, 2]
        x0 = a0 + 0.5
        x1 = a1 + 0.5
        x2 = a2 + 0.5
        a0 -= np.float64(x0 >= 1.0) - np.float64(x0 < 0.0)
        a1 -= np.float64(x1 >= 1.0) - np.float64(x1 < 0.0)
        a2 -= np.float64(x2 >= 1.0) - np.float64(x2 < 0.0)
        d0 = h00 * a0 + h01 * a1 + h02 * a2
        d1 = h10 * a0 + h11 * a1 + h12 * a2
        d2 = h20 * a0 + h21 * a1 + h22 * a2
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        inv = 1.0 / dist
        n0 = d0 * inv
        n1 = d1 * inv
        n2 = d2 * inv
        opening = dist - bond_ref[b]
        gap = dist - radius[i] - radius[j]
        ri = radius[i] + 0.5 * gap
        rj = radius[j] + 0.5 * gap
        wi0 = spin[i, 0]
        wi1 = spin[i, 1]
        wi2 = spin[i, 2]
        wj0 = spin[j, 0]
        wj1 = spin[j, 1]
        wj2 = spin[j, 2]
        w0 = ri * wi0 + rj * wj0
        w1 = ri * wi1 + rj * wj1
        w2 = ri * wi2 + rj * wj2
        v0 = vel[j, 0] - vel[i, 0] + L00 * d0 + L01 * d1 + L02 * d2 - (w1 * n2 - w2 * n1)
        v1 = vel[j, 1] - vel[i, 1] + L10 * d0 + L11 * d1 + L12 * d2 - (w2 * n0 - w0 * n2)
        v2 = vel[j, 2] - vel[i, 2] + L20 * d0 + L21 * d1 + L22 * d2 - (w0 * n1 - w1 * n0)
        vn = v0 * n0 + v1 * n1 + v2 * n2
        twist = 0.5 * dt * ((wi0 + wj0) * n0 + (wi1 + wj1) * n1 + (wi2 + wj2) * n2)
        u0, u1, u2 = _carry(bond_disp, b, n0, n1, n2, twist)
        u0 += dt * (v0 - vn * n0)
        u1 += dt * (v1 - vn * n1)
        u2 += dt * (v2 - vn * n2)
        bond_disp[b, 0] = u0
        bond_disp[b, 1] = u1
        bond_disp[b, 2] = u2
        ut = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        chi_new, damage = damage_update(opening, ut, bond_chi[b], delta_n0, delta_t0,
                                        alpha, chi_star)
        if damage >= 1.0:
            mode = breakage_mode(opening, ut, chi_star, delta_n0, delta_t0, alpha)
            bond_mode[b] = mode
            bond_chi[b] = chi_new
            bond_damage[b] = 1.0
            if mode == 0:
                n_broken_opening += 1
            else:
                n_broken_shear += 1
            continue
        bond_chi[b] = chi_new
        bond_damage[b] = damage
        keep = 1.0 - damage
        fnc = keep * kn_coh * opening          # > 0 in tension: pulls i towards j
        ktu0 = keep * kt_coh * u0
        ktu1 = keep * kt_coh * u1
        ktu2 = keep * kt_coh * u2
        f0 = fnc * n0 + ktu0
        f1 = fnc * n1 + ktu1
        f2 = fnc * n2 + ktu2
        force[i, 0] += f0
        force[i, 1] += f1
        force[i, 2] += f2
        force[j, 0] -= f0
        force[j, 1] -= f1
        force[j, 2] -= f2
        c0 = n1 * ktu2 - n2 * ktu1
        c1 = n2 * ktu0 - n0 * ktu2
        c2 = n0 * ktu1 - n1 * ktu0
        torque[i, 0] += ri * c0
        torque[i, 1] += ri * c1
        torque[i, 2] += ri * c2
        torque[j, 0] += rj * c0
        torque[j, 1] += rj * c1
        torque[j, 2] += rj * c2
        if need_stress:
            s00 += f0 * d0
            s01 += f0 * d1
            s02 += f0 * d2
            s10 += f1 * d0
            s11 += f1 * d1
            s12 += f1 * d2
            s20 += f2 * d0
            s21 += f2 * d1
            s22 += f2 * d2
            kb = keep * kn_coh
            k0 += kb * d0 * d0 * n0 * n0
            k1 += kb * d1 * d1 * n1 * n1
            k2 += kb * d2 * d2 * n2 * n2
        if need_sums:
            sum_b += np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        n_bond_forces += 1

    stress_sum[0, 0] = s00
    stress_sum[0, 1] = s01
    stress_sum[0, 2] = s02
    stress_sum[1, 0] = s10
    stress_sum[1, 1] = s11
    stress_sum[1, 2] = s12
    stress_sum[2, 0] = s20
    stress_sum[2, 1] = s21
    stress_sum[2, 2] = s22
    stiff_diag[0] = k0
    stiff_diag[1] = k1
    stiff_diag[2] = k2
    counts[N_CONTACTS] = m
    counts[N_SLIDING] = n_sliding
    counts[N_BROKEN_OPENING] = n_broken_opening
    counts[N_BROKEN_SHEAR] = n_broken_shear
    sums[SUM_CONTACT_FORCE] = sum_f
    sums[SUM_BOND_FORCE] = sum_b
    sums[N_BOND_FORCES] = n_bond_forces

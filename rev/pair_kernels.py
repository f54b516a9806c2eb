"""The per-pair pieces of the force kernels of :mod:`rev.forces`: the minimum-image branch
vector, the relative motion at a contact point, the torques and the Love–Weber sums of one
interaction, and the contact law and the bond law evaluated on one block of BLOCK pairs
(:func:`contact_block`, :func:`bond_block`), with the row layouts of a block's inputs and
outputs (``G_*``, ``O_*``, ``BI_*``, ``BO_*``).

Conventions as in :mod:`rev.forces`: for a pair (i, j) the branch vector d points from i
to j, n = d/|d|; forces are those exerted *on i by j*; j gets the opposite.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .contact import normal_force, stiffness, tangential_force, bond_shear, bond_unchanged, \
    bond_force

# touching contacts evaluated together by the contact law of :func:`rev.forces.step_forces`
# (its pass 2): the block's inputs and outputs are rows of BLOCK values at fixed offsets
# (``row * BLOCK + lane``), so that LLVM can prove the rows apart and vectorise the law
# across the block; 64 measured fastest (32: −5 %, 128: same)
BLOCK = 64
# rows of a block's inputs (Scratch.gin): branch d (3), |d|², r_i, r_j, v_j − v_i (3),
# ω_i (3), ω_j (3), the stored tangential force (3)
G_D, G_DIST2, G_RI, G_RJ, G_DV, G_WI, G_WJ, G_TANG = 0, 3, 4, 5, 6, 9, 12, 15
N_GIN = 18
# rows of a block's outputs (Scratch.gout): force on i (3), tangential force (3), torque on
# i (3), on j (3), normal n (3), Fn, capped (1.0 where the Coulomb cap held)
O_F, O_T, O_TI, O_TJ, O_N, O_FN, O_CAPPED = 0, 3, 6, 9, 12, 15, 16
N_GOUT = 17

# the same for the intact bonds (:func:`bond_block`). Inputs (Scratch.bin): reduced
# difference s_j − s_i (3), r_i, r_j, reference distance, v_j − v_i (3), ω_i (3), ω_j (3),
# the stored δt (3), the stored χ
BI_A, BI_RI, BI_RJ, BI_REF, BI_DV, BI_WI, BI_WJ, BI_DISP, BI_CHI = \
    0, 3, 4, 5, 6, 9, 12, 15, 18
N_BIN = 19
# outputs (Scratch.bout): branch d (3), n (3), opening δn, levers r_i', r_j', the new δt
# (3), force on i (3), torque on i (3), on j (3), (1 − D)·Kn_coh, unchanged (1.0 where the
# damage rule surely keeps the stored χ: rev.damage.unchanged_state), D
BO_D, BO_N, BO_OPEN, BO_LI, BO_LJ, BO_U, BO_F, BO_TI, BO_TJ, BO_K, BO_SAME, \
    BO_DAMAGE = 0, 3, 6, 7, 8, 9, 12, 15, 18, 21, 22, 23
N_BOUT = 24


@njit(cache=True, inline="always", error_model="numpy")
def image(a0, a1, a2, hc):
    """Branch vector d [m] of the reduced difference a = s_j − s_i ∈ (−1, 1): its minimum
    image a − floor(a + 1/2), without the rounding call (branch-free), times the cell
    matrix ``hc`` as a 9-tuple (row major)."""
    x0 = a0 + 0.5
    x1 = a1 + 0.5
    x2 = a2 + 0.5
    a0 -= np.float64(x0 >= 1.0) - np.float64(x0 < 0.0)
    a1 -= np.float64(x1 >= 1.0) - np.float64(x1 < 0.0)
    a2 -= np.float64(x2 >= 1.0) - np.float64(x2 < 0.0)
    return (hc[0] * a0 + hc[1] * a1 + hc[2] * a2,
            hc[3] * a0 + hc[4] * a1 + hc[5] * a2,
            hc[6] * a0 + hc[7] * a1 + hc[8] * a2)


@njit(cache=True, inline="always", error_model="numpy")
def branch(pos, hc, i, j):
    """Branch vector d from i to j [m] (:func:`image` of their reduced positions)."""
    return image(pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1], pos[j, 2] - pos[i, 2], hc)


@njit(cache=True, inline="always", error_model="numpy")
def flat(m):
    """A 3×3 array as a 9-tuple, row major (held in registers by the loops)."""
    return (m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@njit(cache=True, inline="always", error_model="numpy")
def relative_velocity(dv0, dv1, dv2, wi0, wi1, wi2, wj0, wj1, wj2, d0, d1, d2, n0, n1, n2,
                      ri, rj, lc, dt):
    """Relative velocity v of j w.r.t. i at the contact point [m/s] from the difference
    dv = v_j − v_i of the fluctuating velocities, the affine field L·d (L as a 9-tuple
    ``lc``) and the spins ω_i, ω_j with levers ri, rj; its normal part vn, and the twist
    dt·ω̄·n of the pair about n [rad]: (v0, v1, v2, vn, twist)."""
    w0 = ri * wi0 + rj * wj0
    w1 = ri * wi1 + rj * wj1
    w2 = ri * wi2 + rj * wj2
    v0 = dv0 + lc[0] * d0 + lc[1] * d1 + lc[2] * d2 - (w1 * n2 - w2 * n1)
    v1 = dv1 + lc[3] * d0 + lc[4] * d1 + lc[5] * d2 - (w2 * n0 - w0 * n2)
    v2 = dv2 + lc[6] * d0 + lc[7] * d1 + lc[8] * d2 - (w0 * n1 - w1 * n0)
    vn = v0 * n0 + v1 * n1 + v2 * n2
    twist = 0.5 * dt * ((wi0 + wj0) * n0 + (wi1 + wj1) * n1 + (wi2 + wj2) * n2)
    return v0, v1, v2, vn, twist


@njit(cache=True, inline="always", error_model="numpy")
def relative_motion(vel, spin, i, j, d0, d1, d2, n0, n1, n2, ri, rj, lc, dt):
    """:func:`relative_velocity` of the pair (i, j), read from the particle arrays."""
    return relative_velocity(vel[j, 0] - vel[i, 0], vel[j, 1] - vel[i, 1],
                             vel[j, 2] - vel[i, 2], spin[i, 0], spin[i, 1], spin[i, 2],
                             spin[j, 0], spin[j, 1], spin[j, 2], d0, d1, d2, n0, n1, n2,
                             ri, rj, lc, dt)


@njit(cache=True, inline="always", error_model="numpy")
def gather_motion(buf, dv_row, wi_row, wj_row, k, i, j, vel, spin):
    """Lane k of a block's input rows: v_j − v_i into rows dv_row.., ω_i into wi_row..,
    ω_j into wj_row.. (three rows each; the contact and the bond blocks)."""
    buf[(dv_row + 0) * BLOCK + k] = vel[j, 0] - vel[i, 0]
    buf[(dv_row + 1) * BLOCK + k] = vel[j, 1] - vel[i, 1]
    buf[(dv_row + 2) * BLOCK + k] = vel[j, 2] - vel[i, 2]
    buf[(wi_row + 0) * BLOCK + k] = spin[i, 0]
    buf[(wi_row + 1) * BLOCK + k] = spin[i, 1]
    buf[(wi_row + 2) * BLOCK + k] = spin[i, 2]
    buf[(wj_row + 0) * BLOCK + k] = spin[j, 0]
    buf[(wj_row + 1) * BLOCK + k] = spin[j, 1]
    buf[(wj_row + 2) * BLOCK + k] = spin[j, 2]


@njit(cache=True, error_model="numpy")
def contact_block(law, lc, gin, gout):
    """The contact law on one block of touching contacts: BLOCK lanes of ``gin`` (rows
    ``G_*``) into ``gout`` (rows ``O_*``). No branch and no indirect access, so that
    the loop vectorises (4 lanes with AVX2); each lane's arithmetic is that of the scalar
    law, operation for operation, so the bits are too."""
    for k in range(BLOCK):
        d0 = gin[(G_D + 0) * BLOCK + k]
        d1 = gin[(G_D + 1) * BLOCK + k]
        d2 = gin[(G_D + 2) * BLOCK + k]
        dist = np.sqrt(gin[G_DIST2 * BLOCK + k])
        inv = 1.0 / dist
        n0 = d0 * inv
        n1 = d1 * inv
        n2 = d2 * inv
        rad_i = gin[G_RI * BLOCK + k]
        rad_j = gin[G_RJ * BLOCK + k]
        overlap = (rad_i + rad_j) - dist
        fn = normal_force(law, overlap, rad_i, rad_j)
        kt = stiffness(law, overlap, rad_i, rad_j)[1]
        ri = rad_i - 0.5 * overlap
        rj = rad_j - 0.5 * overlap
        v0, v1, v2, vn, twist = relative_velocity(
            gin[(G_DV + 0) * BLOCK + k], gin[(G_DV + 1) * BLOCK + k],
            gin[(G_DV + 2) * BLOCK + k], gin[(G_WI + 0) * BLOCK + k],
            gin[(G_WI + 1) * BLOCK + k], gin[(G_WI + 2) * BLOCK + k],
            gin[(G_WJ + 0) * BLOCK + k], gin[(G_WJ + 1) * BLOCK + k],
            gin[(G_WJ + 2) * BLOCK + k], d0, d1, d2, n0, n1, n2, ri, rj, lc, law.dt)
        t0, t1, t2, capped = tangential_force(
            law, gin[(G_TANG + 0) * BLOCK + k], gin[(G_TANG + 1) * BLOCK + k],
            gin[(G_TANG + 2) * BLOCK + k], n0, n1, n2, twist, v0, v1, v2, vn, fn, kt)
        gout[(O_F + 0) * BLOCK + k] = -fn * n0 + t0
        gout[(O_F + 1) * BLOCK + k] = -fn * n1 + t1
        gout[(O_F + 2) * BLOCK + k] = -fn * n2 + t2
        gout[(O_T + 0) * BLOCK + k] = t0
        gout[(O_T + 1) * BLOCK + k] = t1
        gout[(O_T + 2) * BLOCK + k] = t2
        ti0, ti1, ti2, tj0, tj1, tj2 = torques(t0, t1, t2, n0, n1, n2, ri, rj)
        gout[(O_TI + 0) * BLOCK + k] = ti0
        gout[(O_TI + 1) * BLOCK + k] = ti1
        gout[(O_TI + 2) * BLOCK + k] = ti2
        gout[(O_TJ + 0) * BLOCK + k] = tj0
        gout[(O_TJ + 1) * BLOCK + k] = tj1
        gout[(O_TJ + 2) * BLOCK + k] = tj2
        gout[(O_N + 0) * BLOCK + k] = n0
        gout[(O_N + 1) * BLOCK + k] = n1
        gout[(O_N + 2) * BLOCK + k] = n2
        gout[O_FN * BLOCK + k] = fn
        gout[O_CAPPED * BLOCK + k] = 1.0 if capped else 0.0


@njit(cache=True, inline="always", error_model="numpy")
def torques(t0, t1, t2, n0, n1, n2, ri, rj):
    """The torques on i and on j of an interaction's tangential force t (on i) with
    levers ri, rj along the normal n: (ti0, ti1, ti2, tj0, tj1, tj2)."""
    c0 = n1 * t2 - n2 * t1
    c1 = n2 * t0 - n0 * t2
    c2 = n0 * t1 - n1 * t0
    return ri * c0, ri * c1, ri * c2, rj * c0, rj * c1, rj * c2


@njit(cache=True, inline="always", error_model="numpy")
def accumulate(force, torque, i, j, f0, f1, f2, ti0, ti1, ti2, tj0, tj1, tj2):
    """Add an interaction's force F (on i; −F on j) and its torques on i and j."""
    force[i, 0] += f0
    force[i, 1] += f1
    force[i, 2] += f2
    force[j, 0] -= f0
    force[j, 1] -= f1
    force[j, 2] -= f2
    torque[i, 0] += ti0
    torque[i, 1] += ti1
    torque[i, 2] += ti2
    torque[j, 0] += tj0
    torque[j, 1] += tj1
    torque[j, 2] += tj2


@njit(cache=True, inline="always", error_model="numpy")
def add_forces(force, torque, i, j, f0, f1, f2, t0, t1, t2, n0, n1, n2, ri, rj):
    """Add an interaction's force F (on i; −F on j) and the torques of its tangential
    part t with levers ri, rj (:func:`torques`)."""
    ti0, ti1, ti2, tj0, tj1, tj2 = torques(t0, t1, t2, n0, n1, n2, ri, rj)
    accumulate(force, torque, i, j, f0, f1, f2, ti0, ti1, ti2, tj0, tj1, tj2)


@njit(cache=True, inline="always", error_model="numpy")
def love_weber(acc, f0, f1, f2, d0, d1, d2, n0, n1, n2, k):
    """The running sums (Σ F ⊗ d row major, Σ k (n_a d_a)²) as a 12-tuple, with one more
    interaction of force F, branch d, normal n and normal stiffness k."""
    return (acc[0] + f0 * d0, acc[1] + f0 * d1, acc[2] + f0 * d2,
            acc[3] + f1 * d0, acc[4] + f1 * d1, acc[5] + f1 * d2,
            acc[6] + f2 * d0, acc[7] + f2 * d1, acc[8] + f2 * d2,
            acc[9] + k * d0 * d0 * n0 * n0, acc[10] + k * d1 * d1 * n1 * n1,
            acc[11] + k * d2 * d2 * n2 * n2)


@njit(cache=True, error_model="numpy")
def bond_block(law, hc, lc, bin, bout):
    """The bond law on one block of intact bonds: BLOCK lanes of ``bin`` (rows ``BI_*``)
    into ``bout`` (rows ``BO_*``), branch-free so that the loop vectorises: geometry,
    the δt update, and the force as if the damage rule kept the stored χ, with the flag
    that says where it surely does (the rule itself, when χ may grow, is left to the
    scalar scatter). Each lane's arithmetic is that of the scalar law, so are its bits."""
    for k in range(BLOCK):
        d0, d1, d2 = image(bin[(BI_A + 0) * BLOCK + k], bin[(BI_A + 1) * BLOCK + k],
                           bin[(BI_A + 2) * BLOCK + k], hc)
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        inv = 1.0 / dist
        n0 = d0 * inv
        n1 = d1 * inv
        n2 = d2 * inv
        rad_i = bin[BI_RI * BLOCK + k]
        rad_j = bin[BI_RJ * BLOCK + k]
        opening = dist - bin[BI_REF * BLOCK + k]
        gap = dist - rad_i - rad_j
        ri = rad_i + 0.5 * gap
        rj = rad_j + 0.5 * gap
        v0, v1, v2, vn, twist = relative_velocity(
            bin[(BI_DV + 0) * BLOCK + k], bin[(BI_DV + 1) * BLOCK + k],
            bin[(BI_DV + 2) * BLOCK + k], bin[(BI_WI + 0) * BLOCK + k],
            bin[(BI_WI + 1) * BLOCK + k], bin[(BI_WI + 2) * BLOCK + k],
            bin[(BI_WJ + 0) * BLOCK + k], bin[(BI_WJ + 1) * BLOCK + k],
            bin[(BI_WJ + 2) * BLOCK + k], d0, d1, d2, n0, n1, n2, ri, rj, lc, law.dt)
        u0, u1, u2 = bond_shear(law, bin[(BI_DISP + 0) * BLOCK + k],
                                bin[(BI_DISP + 1) * BLOCK + k],
                                bin[(BI_DISP + 2) * BLOCK + k], n0, n1, n2, twist, v0, v1,
                                v2, vn)
        same, damage = bond_unchanged(law, opening, np.sqrt(u0 * u0 + u1 * u1 + u2 * u2),
                                      bin[BI_CHI * BLOCK + k])
        kb, fnc, ktu0, ktu1, ktu2 = bond_force(law, damage, opening, u0, u1, u2)
        ti0, ti1, ti2, tj0, tj1, tj2 = torques(ktu0, ktu1, ktu2, n0, n1, n2, ri, rj)
        bout[(BO_D + 0) * BLOCK + k] = d0
        bout[(BO_D + 1) * BLOCK + k] = d1
        bout[(BO_D + 2) * BLOCK + k] = d2
        bout[(BO_N + 0) * BLOCK + k] = n0
        bout[(BO_N + 1) * BLOCK + k] = n1
        bout[(BO_N + 2) * BLOCK + k] = n2
        bout[BO_OPEN * BLOCK + k] = opening
        bout[BO_LI * BLOCK + k] = ri
        bout[BO_LJ * BLOCK + k] = rj
        bout[(BO_U + 0) * BLOCK + k] = u0
        bout[(BO_U + 1) * BLOCK + k] = u1
        bout[(BO_U + 2) * BLOCK + k] = u2
        bout[(BO_F + 0) * BLOCK + k] = fnc * n0 + ktu0
        bout[(BO_F + 1) * BLOCK + k] = fnc * n1 + ktu1
        bout[(BO_F + 2) * BLOCK + k] = fnc * n2 + ktu2
        bout[(BO_TI + 0) * BLOCK + k] = ti0
        bout[(BO_TI + 1) * BLOCK + k] = ti1
        bout[(BO_TI + 2) * BLOCK + k] = ti2
        bout[(BO_TJ + 0) * BLOCK + k] = tj0
        bout[(BO_TJ + 1) * BLOCK + k] = tj1
        bout[(BO_TJ + 2) * BLOCK + k] = tj2
        bout[BO_K * BLOCK + k] = kb
        bout[BO_SAME * BLOCK + k] = 1.0 if same else 0.0
        bout[BO_DAMAGE * BLOCK + k] = damage

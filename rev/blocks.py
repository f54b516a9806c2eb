"""The REV stiffness in 6×6 particle blocks, assembled straight from the interaction list.

An interaction (i, j) with branch vector d, normal n, lever arms r_i', r_j' and 3×3
stiffness k (:mod:`rev.interactions`) adds Bᵀ k B, where Δ = B·[u_i θ_i u_j θ_j E] is the
relative displacement of j's contact point w.r.t. i's (:mod:`rev.tangent`):

    Δ = u_j − u_i + E·d − (r_i' θ_i + r_j' θ_j) × n.

The stiffness is kept in 6×6 blocks per particle ([u_p, θ_p]): a diagonal block per
particle, two blocks per interacting pair (rows a cols b, rows b cols a; a < b), and the
coupling blocks with the strain E (rows u cols E, rows E cols u) — what the direct solve
(:mod:`rev.multifrontal`) and the iterative one (:mod:`rev.krylov`) take. Summation runs
in the order of the interaction list: the same bits every call.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["strain_operator", "affine_block", "assemble_blocks", "drop_dofs", "pair_index",
           "particle_graph"]


def strain_operator(d):
    """B_E (M,3,6): E·d as a function of the Voigt strain (engineering shear)."""
    m = d.shape[0]
    B = np.zeros((m, 3, 6))
    B[:, 0, 0] = d[:, 0]
    B[:, 1, 1] = d[:, 1]
    B[:, 2, 2] = d[:, 2]
    B[:, 1, 3] = 0.5 * d[:, 2]   # γyz
    B[:, 2, 3] = 0.5 * d[:, 1]
    B[:, 0, 4] = 0.5 * d[:, 2]   # γxz
    B[:, 2, 4] = 0.5 * d[:, 0]
    B[:, 0, 5] = 0.5 * d[:, 1]   # γxy
    B[:, 1, 5] = 0.5 * d[:, 0]
    return B


@njit(cache=True)
def affine_block(d, k, cols):
    """Σ B_Eᵀ k B_E over the interactions, rows and columns ``cols`` of the Voigt strain
    (B_E of :func:`strain_operator`; its nonzeros as :func:`assemble_blocks` forms
    them)."""
    nc = cols.shape[0]
    C = np.zeros((nc, nc))
    v0 = np.zeros(18)
    v1 = np.zeros(18)
    kB = np.empty((3, 6))
    loc = np.empty((6, 6))
    for m in range(d.shape[0]):
        _strain_columns(d[m, 0], d[m, 1], d[m, 2], v0, v1)
        _btkb(k[m], v0, v1, 12, 6, kB, loc)      # the six strain columns, then the block
        for a_ in range(nc):
            for q in range(nc):
                C[a_, q] += loc[cols[a_], cols[q]]
    return C


# ------------------------------------------------------------- block assembly (numba)
# The stiffness is kept in 6×6 blocks per particle ([u_p, θ_p]): a diagonal block per
# particle, two blocks per interacting pair (rows a cols b, rows b cols a; a < b), and the
# coupling blocks with the strain E (rows u cols E, rows E cols u). Summation runs in the
# order of the interaction list: the same bits every call.
#: the structure of B (3×18): column c has its nonzeros in rows _B_ROW0[c] and, where
#: _B_ROW1[c] ≥ 0, _B_ROW1[c] (ascending) — translations one, rotations two, the strain
#: columns (xx, yy, zz) one and (yz, xz, xy) two
_B_ROW0 = np.array([0, 1, 2, 1, 0, 0] * 3, np.int64)
_B_ROW1 = np.array([-1, -1, -1, 2, 2, 1] * 3, np.int64)


@njit(cache=True, inline="always")
def _strain_columns(d0, d1, d2, v0, v1):
    """B's strain columns 12–17 (Voigt xx, yy, zz, yz, xz, xy; E·d, engineering shear)
    as their nonzeros: v0[c] = B[_B_ROW0[c], c], v1[c] = B[_B_ROW1[c], c]."""
    v0[12] = d0
    v0[13] = d1
    v0[14] = d2
    v0[15] = 0.5 * d2        # B[1, 15]
    v1[15] = 0.5 * d1        # B[2, 15]
    v0[16] = 0.5 * d2        # B[0, 16]
    v1[16] = 0.5 * d0        # B[2, 16]
    v0[17] = 0.5 * d1        # B[0, 17]
    v1[17] = 0.5 * d0        # B[1, 17]


@njit(cache=True, inline="always")
def _btkb(k, v0, v1, c0, nc, kB, loc):
    """loc[a, q] = (Bᵀ k B)[c0 + a, c0 + q] for the columns c0 … c0 + nc − 1 of B (3×18,
    its nonzeros v0, v1 in rows _B_ROW0, _B_ROW1), skipping B's structural zeros;
    kB[:, q] holds (k B)[:, c0 + q]."""
    r0 = _B_ROW0
    r1 = _B_ROW1
    for r_ in range(3):
        for q in range(nc):
            c = c0 + q
            t = k[r_, r0[c]] * v0[c]
            if r1[c] >= 0:
                t = t + k[r_, r1[c]] * v1[c]
            kB[r_, q] = t
    for a_ in range(nc):
        c = c0 + a_
        s0 = r0[c]
        s1 = r1[c]
        a0 = v0[c]
        a1 = v1[c]
        if s1 >= 0:
            for q in range(nc):
                loc[a_, q] = a0 * kB[s0, q] + a1 * kB[s1, q]
        else:
            for q in range(nc):
                loc[a_, q] = a0 * kB[s0, q]


@njit(cache=True)
def assemble_blocks(i, j, d, n, ri, rj, k, pair_of, n_particles, n_pairs):
    """Bᵀ k B of every interaction (see the module doc for B: Δ = B·[u_i θ_i u_j θ_j E])
    summed into blocks: diag (N,6,6), K_ab, K_ba (P,6,6), K_uE (N,6,6) rows u cols E,
    K_Eu (N,6,6) rows E cols u, K_EE (6,6).

    k·B and Bᵀ·(k·B) skip B's structural zeros (:func:`_btkb`): each entry is the sum of
    the one or two nonzero terms in row order, which is what the sum of all three terms
    rounds to (a zero product adds nothing) — the same bits as the dense 3×18 products
    for a finite k (tests/rev/test_tangent.py holds the dense form); an inf or NaN in k
    stays in the columns where B is nonzero instead of spreading through 0·inf."""
    diag = np.zeros((n_particles, 6, 6))
    k_ab = np.zeros((n_pairs, 6, 6))
    k_ba = np.zeros((n_pairs, 6, 6))
    k_ue = np.zeros((n_particles, 6, 6))
    k_eu = np.zeros((n_particles, 6, 6))
    k_ee = np.zeros((6, 6))
    v0 = np.empty(18)          # B[_B_ROW0[c], c]
    v1 = np.empty(18)          # B[_B_ROW1[c], c] where _B_ROW1[c] >= 0
    kB = np.empty((3, 18))
    loc = np.empty((18, 18))
    for m in range(i.shape[0]):
        nx, ny, nz = n[m, 0], n[m, 1], n[m, 2]
        for c in range(3):
            v0[c] = -1.0
            v0[6 + c] = 1.0
            v1[c] = 0.0
            v1[6 + c] = 0.0
        # −(r θ) × n = r·[n]×·θ (the columns of θ_i, θ_j)
        for side in range(2):
            c = 3 if side == 0 else 9
            r = ri[m] if side == 0 else rj[m]
            v0[c] = nz * r            # B[1, c]
            v1[c] = -ny * r           # B[2, c]
            v0[c + 1] = -nz * r       # B[0, c + 1]
            v1[c + 1] = nx * r        # B[2, c + 1]
            v0[c + 2] = ny * r        # B[0, c + 2]
            v1[c + 2] = -nx * r       # B[1, c + 2]
        _strain_columns(d[m, 0], d[m, 1], d[m, 2], v0, v1)
        _btkb(k[m], v0, v1, 0, 18, kB, loc)
        a, b, p = i[m], j[m], pair_of[m]
        for r_ in range(6):
            for c in range(6):
                diag[a, r_, c] += loc[r_, c]
                diag[b, r_, c] += loc[6 + r_, 6 + c]
                k_ue[a, r_, c] += loc[r_, 12 + c]
                k_ue[b, r_, c] += loc[6 + r_, 12 + c]
                k_eu[a, r_, c] += loc[12 + r_, c]
                k_eu[b, r_, c] += loc[12 + r_, 6 + c]
                k_ee[r_, c] += loc[12 + r_, 12 + c]
        if a < b:
            for r_ in range(6):
                for c in range(6):
                    k_ab[p, r_, c] += loc[r_, 6 + c]
                    k_ba[p, r_, c] += loc[6 + r_, c]
        elif a > b:
            for r_ in range(6):
                for c in range(6):
                    k_ab[p, r_, c] += loc[6 + r_, c]
                    k_ba[p, r_, c] += loc[r_, 6 + c]
        else:         # a particle with its own periodic image (a tiny cell)
            for r_ in range(6):
                for c in range(6):
                    diag[a, r_, c] += loc[r_, 6 + c] + loc[6 + r_, c]
    return diag, k_ab, k_ba, k_ue, k_eu, k_ee


@njit(cache=True)
def drop_dofs(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b):
    """Removes the dead DOFs (live (N,6) False) in place: their rows and columns become
    those of the identity (the same solution for every other DOF as deleting them)."""
    for p in range(live.shape[0]):
        for r_ in range(6):
            if not live[p, r_]:
                for c in range(6):
                    diag[p, r_, c] = 0.0
                    diag[p, c, r_] = 0.0
                    k_ue[p, r_, c] = 0.0
                    k_eu[p, c, r_] = 0.0
                diag[p, r_, r_] = 1.0
    for q in range(pair_a.shape[0]):
        a, b = pair_a[q], pair_b[q]
        for r_ in range(6):
            for c in range(6):
                if not live[a, r_] or not live[b, c]:
                    k_ab[q, r_, c] = 0.0
                if not live[b, r_] or not live[a, c]:
                    k_ba[q, r_, c] = 0.0



@njit(cache=True)
def pair_index(i, j, n_particles):
    """The distinct particle pairs of the interactions (i, j) and each interaction's
    pair: (pair_a, pair_b (P,), pair_a < pair_b or equal for a particle's own image,
    ascending by (pair_a, pair_b); pair_of (M,)) — what ``np.unique`` of the keys
    min·N + max gives, by a counting sort on the smaller particle and an insertion sort
    within each (O(M + N + Σ deg²), deg a particle's interactions as the smaller one)."""
    M = i.shape[0]
    lo = np.empty(M, np.int64)
    hi = np.empty(M, np.int64)
    start = np.zeros(n_particles + 1, np.int64)
    for m in range(M):
        lo[m] = min(i[m], j[m])
        hi[m] = max(i[m], j[m])
        start[lo[m] + 1] += 1
    for p in range(n_particles):
        start[p + 1] += start[p]
    fill = start[:-1].copy()
    order = np.empty(M, np.int64)
    for m in range(M):
        order[fill[lo[m]]] = m
        fill[lo[m]] += 1
    for p in range(n_particles):         # a few interactions per particle: insertion sort
        for t in range(start[p] + 1, start[p + 1]):
            m = order[t]
            u = t
            while u > start[p] and hi[order[u - 1]] > hi[m]:
                order[u] = order[u - 1]
                u -= 1
            order[u] = m
    pair_a = np.empty(M, np.int64)
    pair_b = np.empty(M, np.int64)
    pair_of = np.empty(M, np.int64)
    P = 0
    for t in range(M):
        m = order[t]
        if P == 0 or pair_a[P - 1] != lo[m] or pair_b[P - 1] != hi[m]:
            pair_a[P] = lo[m]
            pair_b[P] = hi[m]
            P += 1
        pair_of[m] = P - 1
    return pair_a[:P].copy(), pair_b[:P].copy(), pair_of


def particle_graph(pair_a, pair_b, n_particles):
    """Adjacency of the particle graph (CSR by particle, ascending neighbour): neighbour,
    pair index, whether the particle is the pair's a."""
    off = pair_a != pair_b
    pid = np.flatnonzero(off)
    src = np.concatenate([pair_a[off], pair_b[off]])
    dst = np.concatenate([pair_b[off], pair_a[off]])
    pair = np.concatenate([pid, pid])
    first = np.concatenate([np.ones(pid.size, bool), np.zeros(pid.size, bool)])
    o = np.argsort(src * n_particles + dst, kind="stable")
    ptr = np.zeros(n_particles + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=n_particles), out=ptr[1:])
    return ptr, dst[o], pair[o], first[o]

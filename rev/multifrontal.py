"""The direct solve of the condensed tangent: −K_Eu K_uu⁻¹ K_uE by a multifrontal block LU.

K_uu comes in the 6×6 particle blocks of :mod:`rev.blocks` (a diagonal block per
particle, K_ab rows a cols b and K_ba rows b cols a per interacting pair, K_uE and K_Eu
per particle). The particles are ordered by exact minimum degree on the particle graph
(:func:`_minimum_degree`, bit sets of the elimination graph), grouped into supernodes
(:func:`_supernodes`), and eliminated by a multifrontal block LU (:func:`_multifrontal`,
partial pivoting inside each supernode's pivot block) with the strain E a member of every
front and never eliminated, so the Schur complement on E is what the roots leave — no
separate solve of the six right-hand sides. Its dense kernels are LAPACK/BLAS on one
thread (pivot blocks of up to :data:`_SMALL_PIVOTS` DOFs in numba); the last front (the
dense clique the ordering ends on: ≈ 94 particles at N = 300, 280 at N = 1000) dominates.

:func:`schur_complement` checks the backward error of the factorisation (K_uu·X = K_uE
from the stored multipliers); where it is not small, or a pivot block is exactly
singular, SuperLU (COLAMD, partial pivoting) on the live DOFs answers, and then both are
tried again with larger regularisations. The iterative alternative is :mod:`rev.krylov`.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import njit
from numba.typed import List

from .blocks import particle_graph

__all__ = ["REGULARISATION", "regularised", "schur_complement"]

#: Tikhonov-like regularisation of K_uu, relative to each DOF's own diagonal entry; it
#: only touches zero-energy modes (floating clusters, free spins), whose right-hand
#: sides vanish, so its effect on C is O(REGULARISATION).
REGULARISATION = 1e-12


# ------------------------------------------------------------- ordering (numba)
@njit(cache=True, inline="always")
def _popcount(x):
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return (x * np.uint64(0x0101010101010101)) >> np.uint64(56)


@njit(cache=True)
def _minimum_degree(adj_ptr, adj_q, n_particles):
    """Exact minimum-degree elimination of the particle graph (ties: lowest index), on
    bit sets of the elimination graph. Returns the order (N,), and for every particle the
    particles still uneliminated and adjacent to it when it is eliminated (its
    structure: ``struct_idx[struct_ptr[p]:struct_ptr[p+1]]``, ascending index)."""
    N = n_particles
    W = (N + 63) // 64
    one = np.uint64(1)
    adj = np.zeros((N, W), np.uint64)
    for p in range(N):
        for e in range(adj_ptr[p], adj_ptr[p + 1]):
            q = adj_q[e]
            adj[p, q >> 6] |= one << np.uint64(q & 63)
    big = N + 1
    deg = np.empty(N, np.int64)
    for p in range(N):
        c = 0
        for w in range(W):
            c += _popcount(adj[p, w])
        deg[p] = c
    order = np.empty(N, np.int64)
    struct_ptr = np.zeros(N + 1, np.int64)
    cap = max(16, 8 * N)
    struct_idx = np.empty(cap, np.int64)
    fill = 0
    nbr = np.empty(N, np.int64)
    row = np.empty(W, np.uint64)
    pos = np.zeros(N + 1, np.int64)
    for step in range(N):
        p = 0
        best = big + 1
        for q in range(N):
            if deg[q] < best:
                best = deg[q]
                p = q
        order[step] = p
        ns = 0
        for w in range(W):
            x = adj[p, w]
            row[w] = x
            while x:
                low = x & (~x + one)
                nbr[ns] = w * 64 + int(_popcount(low - one))
                ns += 1
                x ^= low
        if fill + ns > cap:
            cap = 2 * (fill + ns)
            grown = np.empty(cap, np.int64)
            grown[:fill] = struct_idx[:fill]
            struct_idx = grown
        struct_idx[fill:fill + ns] = nbr[:ns]
        pos[p] = fill
        fill += ns
        struct_ptr[p + 1] = ns            # a count for now
        pbit = ~(one << np.uint64(p & 63))
        for t in range(ns):
            q = nbr[t]
            c = 0
            for w in range(W):
                adj[q, w] |= row[w]
            adj[q, q >> 6] &= ~(one << np.uint64(q & 63))
            adj[q, p >> 6] &= pbit
            for w in range(W):
                c += _popcount(adj[q, w])
            deg[q] = c
        deg[p] = big + 2
    # pointers in particle order
    counts = struct_ptr[1:].copy()
    flat = np.empty(fill, np.int64)
    for p in range(N):
        struct_ptr[p + 1] = struct_ptr[p] + counts[p]
        flat[struct_ptr[p]:struct_ptr[p + 1]] = struct_idx[pos[p]:pos[p] + counts[p]]
    return order, struct_ptr, flat


@njit(cache=True)
def _children(parent):
    """Children lists (CSR, ascending) of a forest given by ``parent`` (−1: a root)."""
    n = parent.shape[0]
    count = np.zeros(n + 1, np.int64)
    for s in range(n):
        if parent[s] >= 0:
            count[parent[s] + 1] += 1
    ptr = np.cumsum(count)
    idx = np.empty(max(ptr[n], 1), np.int64)
    fill = ptr[:n].copy()
    for s in range(n):
        if parent[s] >= 0:
            idx[fill[parent[s]]] = s
            fill[parent[s]] += 1
    return ptr, idx


@njit(cache=True)
def _supernodes(order, struct_ptr, struct_idx):
    """Groups the elimination into supernodes: a particle is merged with its parent in the
    elimination tree when its structure is the parent's plus the parent. Returns, in a
    post-order of the supernode tree: member pointers/ids, structure pointers/ids, parent
    supernode (−1: a root) and the first child pointers/ids."""
    N = order.shape[0]
    rank = np.empty(N, np.int64)
    for t in range(N):
        rank[order[t]] = t
    parent = -np.ones(N, np.int64)
    for p in range(N):
        best = N
        for e in range(struct_ptr[p], struct_ptr[p + 1]):
            q = struct_idx[e]
            if rank[q] < best:
                best = rank[q]
                parent[p] = q
    snode_of = -np.ones(N, np.int64)
    mem = np.empty(N, np.int64)
    mem_ptr = np.zeros(N + 1, np.int64)
    top = np.empty(N, np.int64)           # last member: its structure is the supernode's
    n_s = 0
    filled = 0
    for t in range(N):
        p = order[t]
        if snode_of[p] >= 0:
            continue
        snode_of[p] = n_s
        mem[filled] = p
        filled += 1
        cur = p
        while True:
            q = parent[cur]
            if q < 0 or snode_of[q] >= 0:
                break
            if struct_ptr[cur + 1] - struct_ptr[cur] != struct_ptr[q + 1] - struct_ptr[q] + 1:
                break
            snode_of[q] = n_s
            mem[filled] = q
            filled += 1
            cur = q
        top[n_s] = cur
        n_s += 1
        mem_ptr[n_s] = filled
    sparent = -np.ones(n_s, np.int64)
    for s in range(n_s):
        q = parent[top[s]]
        if q >= 0:
            sparent[s] = snode_of[q]
    # children lists (in creation order) and an iterative post-order
    ch_ptr, ch = _children(sparent)
    post = np.empty(n_s, np.int64)
    stack = np.empty(n_s, np.int64)
    nxt = np.zeros(n_s, np.int64)
    n_post = 0
    for root in range(n_s):
        if sparent[root] >= 0:
            continue
        depth = 0
        stack[0] = root
        while depth >= 0:
            s = stack[depth]
            if nxt[s] < ch_ptr[s + 1] - ch_ptr[s]:
                c = ch[ch_ptr[s] + nxt[s]]
                nxt[s] += 1
                depth += 1
                stack[depth] = c
            else:
                post[n_post] = s
                n_post += 1
                depth -= 1
    new_id = np.empty(n_s, np.int64)
    for t in range(n_s):
        new_id[post[t]] = t
    # relabel everything in post-order
    m_ptr = np.zeros(n_s + 1, np.int64)
    m_idx = np.empty(N, np.int64)
    s_ptr = np.zeros(n_s + 1, np.int64)
    for t in range(n_s):
        s = post[t]
        cnt = mem_ptr[s + 1] - mem_ptr[s]
        m_ptr[t + 1] = m_ptr[t] + cnt
        m_idx[m_ptr[t]:m_ptr[t + 1]] = mem[mem_ptr[s]:mem_ptr[s + 1]]
        p = top[s]
        s_ptr[t + 1] = s_ptr[t] + struct_ptr[p + 1] - struct_ptr[p]
    s_idx = np.empty(s_ptr[n_s], np.int64)
    par = -np.ones(n_s, np.int64)
    for t in range(n_s):
        p = top[post[t]]
        s_idx[s_ptr[t]:s_ptr[t + 1]] = struct_idx[struct_ptr[p]:struct_ptr[p + 1]]
        if sparent[post[t]] >= 0:
            par[t] = new_id[sparent[post[t]]]
    c_ptr, c_idx = _children(par)      # children in post-order: ascending
    return m_ptr, m_idx, s_ptr, s_idx, par, c_ptr, c_idx


# ------------------------------------------------------------- factorisation (numba)
@njit(cache=True)
def _add_block(F, r0, c0, blk):
    """F[r0:r0+6, c0:c0+6] += blk."""
    for r_ in range(6):
        for c in range(6):
            F[r0 + r_, c0 + c] += blk[r_, c]


@njit(cache=True)
def _small_solve(A, B):
    """A⁻¹B for a small dense A (a pivot block of a few particles, where LAPACK's call
    overhead would dominate): LU with partial pivoting, then the two triangular solves;
    raises LinAlgError on an exactly zero pivot."""
    n = A.shape[0]
    M = A.copy()
    Y = B.copy()
    m = Y.shape[1]
    for c in range(n):
        piv = c
        big = abs(M[c, c])
        for r_ in range(c + 1, n):
            if abs(M[r_, c]) > big:
                big = abs(M[r_, c])
                piv = r_
        if big == 0.0:
            raise np.linalg.LinAlgError("singular pivot block")
        if piv != c:
            for k_ in range(n):
                M[c, k_], M[piv, k_] = M[piv, k_], M[c, k_]
            for k_ in range(m):
                Y[c, k_], Y[piv, k_] = Y[piv, k_], Y[c, k_]
        for r_ in range(c + 1, n):
            g = M[r_, c] / M[c, c]
            M[r_, c] = g
            if g != 0.0:
                for k_ in range(c + 1, n):
                    M[r_, k_] -= g * M[c, k_]
                for k_ in range(m):
                    Y[r_, k_] -= g * Y[c, k_]
    for c in range(n - 1, -1, -1):
        for r_ in range(c + 1, n):
            g = M[c, r_]
            if g != 0.0:
                for k_ in range(m):
                    Y[c, k_] -= g * Y[r_, k_]
        f = 1.0 / M[c, c]
        for k_ in range(m):
            Y[c, k_] *= f
    return Y


#: pivot blocks up to this many DOFs are inverted in numba, larger ones by LAPACK
_SMALL_PIVOTS = 24


@njit(cache=True)
def _eliminate(F, pv):
    """Partial factorisation of a front F (m,m) on its first ``pv`` rows/columns:
    returns Y = A⁻¹ [B] (pv, m − pv) and leaves the Schur update D − C·Y in
    F[pv:, pv:] (A, B, C, D: the blocks of F)."""
    A = np.ascontiguousarray(F[:pv, :pv])
    B = np.ascontiguousarray(F[:pv, pv:])
    C = np.ascontiguousarray(F[pv:, :pv])
    m = F.shape[0]
    r = m - pv
    if pv <= _SMALL_PIVOTS:
        Y = _small_solve(A, B)
        for i_ in range(r):               # rank-pv update in place, one pass over D
            for k_ in range(pv):
                c = C[i_, k_]
                if c != 0.0:
                    for j_ in range(r):
                        F[pv + i_, pv + j_] -= c * Y[k_, j_]
        return Y
    Y = np.ascontiguousarray(np.linalg.solve(A, B))
    F[pv:, pv:] -= C @ Y
    return Y


@njit(cache=True)
def _multifrontal(m_ptr, m_idx, s_ptr, s_idx, c_ptr, c_idx, diag, k_ab, k_ba, k_ue, k_eu,
                  adj_ptr, adj_q, adj_pair, adj_first):
    """Multifrontal block LU (partial pivoting inside each supernode's pivot block) of
    [[K_uu, K_uE], [K_Eu, 0]], the strain E a member of every front and never eliminated:
    the update left on E by the roots is −K_Eu K_uu⁻¹ K_uE. Returns it (6,6), the
    per-supernode multipliers Y = A⁻¹[B_u B_E] (flat, for the back substitution) and
    their offsets; raises LinAlgError on an exactly singular pivot block."""
    n_s = m_ptr.shape[0] - 1
    N = diag.shape[0]
    where = -np.ones(N, np.int64)
    y_off = np.zeros(n_s + 1, np.int64)
    for s in range(n_s):
        pv = 6 * (m_ptr[s + 1] - m_ptr[s])
        y_off[s + 1] = y_off[s] + pv * (6 * (s_ptr[s + 1] - s_ptr[s]) + 6)
    Y = np.empty(y_off[n_s])
    updates = List()
    for s in range(n_s):
        updates.append(np.zeros((0, 0)))
    schur = np.zeros((6, 6))
    for s in range(n_s):
        n_m = m_ptr[s + 1] - m_ptr[s]
        n_st = s_ptr[s + 1] - s_ptr[s]
        nb = n_m + n_st
        e0 = 6 * nb
        size = e0 + 6
        F = np.zeros((size, size))
        for t in range(n_m):
            where[m_idx[m_ptr[s] + t]] = t
        for t in range(n_st):
            where[s_idx[s_ptr[s] + t]] = n_m + t
        for t in range(n_m):
            p = m_idx[m_ptr[s] + t]
            r0 = 6 * t
            _add_block(F, r0, r0, diag[p])
            _add_block(F, r0, e0, k_ue[p])
            _add_block(F, e0, r0, k_eu[p])
            for e in range(adj_ptr[p], adj_ptr[p + 1]):
                lq = where[adj_q[e]]
                if lq < 0:                 # eliminated before: in a child's update
                    continue
                q_ = adj_pair[e]
                if adj_first[e]:           # p is the pair's a
                    _add_block(F, r0, 6 * lq, k_ab[q_])
                    if lq >= n_m:
                        _add_block(F, 6 * lq, r0, k_ba[q_])
                else:
                    _add_block(F, r0, 6 * lq, k_ba[q_])
                    if lq >= n_m:
                        _add_block(F, 6 * lq, r0, k_ab[q_])
        for e in range(c_ptr[s], c_ptr[s + 1]):
            c = c_idx[e]
            U = updates[c]                 # the child's front; its update is past row u0
            u0 = 6 * (m_ptr[c + 1] - m_ptr[c])
            n_c = s_ptr[c + 1] - s_ptr[c]
            loc = np.empty(n_c + 1, np.int64)
            for t in range(n_c):
                loc[t] = 6 * where[s_idx[s_ptr[c] + t]]
            loc[n_c] = e0
            for bi in range(n_c + 1):
                ri_ = loc[bi]
                for bj in range(n_c + 1):
                    ci_ = loc[bj]
                    for r_ in range(6):
                        for cc in range(6):
                            F[ri_ + r_, ci_ + cc] += U[u0 + 6 * bi + r_, u0 + 6 * bj + cc]
            updates[c] = np.zeros((0, 0))
        pv = 6 * n_m
        Ys = _eliminate(F, pv)
        Y[y_off[s]:y_off[s + 1]] = Ys.ravel()
        if n_st == 0:
            schur += F[pv:, pv:]
        else:
            updates[s] = F
        for t in range(n_m):
            where[m_idx[m_ptr[s] + t]] = -1
        for t in range(n_st):
            where[s_idx[s_ptr[s] + t]] = -1
    return schur, Y, y_off


@njit(cache=True)
def _back_substitution(m_ptr, m_idx, s_ptr, s_idx, Y, y_off, n_particles):
    """X = K_uu⁻¹ K_uE (N,6,6) from the multipliers of :func:`_multifrontal`."""
    X = np.zeros((n_particles, 6, 6))
    n_s = m_ptr.shape[0] - 1
    for s in range(n_s - 1, -1, -1):
        n_m = m_ptr[s + 1] - m_ptr[s]
        n_st = s_ptr[s + 1] - s_ptr[s]
        pv = 6 * n_m
        Ys = Y[y_off[s]:y_off[s + 1]].reshape(pv, 6 * n_st + 6)
        Xs = np.empty((6 * n_st, 6))
        for t in range(n_st):
            Xs[6 * t:6 * t + 6] = X[s_idx[s_ptr[s] + t]]
        Xp = np.ascontiguousarray(Ys[:, 6 * n_st:]) - np.ascontiguousarray(Ys[:, :6 * n_st]) @ Xs
        for t in range(n_m):
            X[m_idx[m_ptr[s] + t]] = Xp[6 * t:6 * t + 6]
    return X


@njit(cache=True)
def _residual(X, diag, k_ab, k_ba, k_ue, pair_a, pair_b):
    """max |K_uu·X − K_uE| over all DOFs (blocks as after :func:`_drop_dofs`)."""
    N = X.shape[0]
    R = -k_ue.copy()
    for p in range(N):
        R[p] += diag[p] @ X[p]
    for q in range(pair_a.shape[0]):
        a, b = pair_a[q], pair_b[q]
        if a != b:
            R[a] += k_ab[q] @ X[b]
            R[b] += k_ba[q] @ X[a]
    return np.abs(R).max()



def regularised(live, diag, factor):
    """The diagonal blocks with ``factor`` × REGULARISATION × its own diagonal added to
    each live DOF (see :func:`condensed_tangent`); ``diag`` is not written."""
    reg = np.where(live, REGULARISATION * np.abs(np.diagonal(diag, axis1=1, axis2=2)), 0.0)
    idx = np.arange(6)
    dreg = diag.copy()
    dreg[:, idx, idx] += factor * reg
    return dreg


def schur_complement(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b):
    """−K_Eu K_uu⁻¹ K_uE (6,6) with the regularisation of :func:`condensed_tangent`.

    The multifrontal factorisation pivots (partially) inside each supernode, so an
    indefinite or non-symmetric K_uu (sliding, damage) is in general factorised as is;
    its backward error ‖K_uu X − K_uE‖ is still checked, and where it is not small, or
    a pivot block is singular, SuperLU with partial pivoting is used, then larger
    regularisations.
    """
    N = live.shape[0]
    ptr, nbr, pair, first = particle_graph(pair_a, pair_b, N)
    order, struct_ptr, struct_idx = _minimum_degree(ptr, nbr, N)
    tree = _supernodes(order, struct_ptr, struct_idx)
    m_ptr, m_idx, s_ptr, s_idx, _, c_ptr, c_idx = tree
    scale = np.abs(k_ue).max()
    for factor in (1.0, 1e4, 1e8):
        dreg = regularised(live, diag, factor)
        try:
            schur, Y, y_off = _multifrontal(m_ptr, m_idx, s_ptr, s_idx, c_ptr, c_idx, dreg,
                                            k_ab, k_ba, k_ue, k_eu, ptr, nbr, pair, first)
            if np.all(np.isfinite(schur)):
                X = _back_substitution(m_ptr, m_idx, s_ptr, s_idx, Y, y_off, N)
                if np.all(np.isfinite(X)) and \
                        _residual(X, dreg, k_ab, k_ba, k_ue, pair_a, pair_b) <= 1e-8 * scale:
                    return schur
        except np.linalg.LinAlgError:      # an exactly singular pivot block
            pass
        schur = _superlu(live, dreg, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, scale)
        if schur is not None:
            return schur
    raise np.linalg.LinAlgError("condensed_tangent: K_uu could not be factorised "
                                "(singular even after regularisation)")


def _superlu(live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, scale):
    """The fallback: SuperLU (COLAMD, partial pivoting) on the live DOFs; −K_Eu X or None."""
    N = live.shape[0]
    off = pair_a != pair_b
    r6 = np.arange(6)
    base = 6 * np.arange(N)[:, None, None]
    rows = [np.broadcast_to(base + r6[None, :, None], diag.shape)]
    cols = [np.broadcast_to(base + r6[None, None, :], diag.shape)]
    vals = [diag]
    for blk, ra, cb in ((k_ab, pair_a, pair_b), (k_ba, pair_b, pair_a)):
        rows.append(np.broadcast_to(6 * ra[off][:, None, None] + r6[None, :, None], blk[off].shape))
        cols.append(np.broadcast_to(6 * cb[off][:, None, None] + r6[None, None, :], blk[off].shape))
        vals.append(blk[off])
    keep = np.flatnonzero(live.ravel())
    K = sp.coo_matrix((np.concatenate([v.ravel() for v in vals]),
                       (np.concatenate([x.ravel() for x in rows]),
                        np.concatenate([x.ravel() for x in cols]))),
                      shape=(6 * N, 6 * N)).tocsr()[keep][:, keep].tocsc()
    rhs = k_ue.reshape(6 * N, 6)[keep]
    try:
        X = spla.splu(K).solve(rhs)
    except RuntimeError:                    # exactly singular
        return None
    if not np.all(np.isfinite(X)) or np.abs(K @ X - rhs).max() > 1e-8 * scale:
        return None
    k_eu_flat = k_eu.transpose(1, 0, 2).reshape(6, 6 * N)[:, keep]
    return -k_eu_flat @ X


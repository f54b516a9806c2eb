"""An iterative solve for the condensed tangent: K_uu X = K_uE by preconditioned GMRES.

The direct path of :func:`rev.tangent.condensed_tangent` factorises K_uu by a multifrontal
LU. A 3D periodic packing has no small separator, so the factorisation's flops and front
memory grow fast with N (the dense root front alone is 564 DOFs at 300 spheres, 1680 at
1000) and the tangent is most of an REV call (``bench/tangent.md``). The FE side does not
need C to round-off: it is a Newton Jacobian, and the condensed operator itself omits
geometric terms of relative size ≈ 1e-3. So with ``tangent_solver = "iterative"``
(:class:`rev.point.RevParams`) the tangent solves for the Voigt columns a caller needs
only (3 for plane strain) by GMRES, the columns in lockstep, from X0 = 0, to a relative
residual ``‖K_uu x − b‖₂ ≤ tol·‖b‖₂`` per column (the true residual, recomputed at the
end). The preconditioner is a block D-ILU (:func:`dilu`: 6×6 particle blocks, fill on
the diagonal blocks only, particles in their own order), applied in Eisenstat's split
form (:func:`_eisenstat`): because the preconditioner's off-diagonal blocks are K_uu's
own, an iteration costs one sweep each way and no product by K_uu.

Measured (``bench/tangent.md``, ``bench/krylov_pair.py``), against the block ILU(0) with
right preconditioning that it replaced (fill kept on the off-diagonal pattern too), on
the 20 systems of a 300- and a 1000-sphere REV's path: 33.5 against 30.6 iterations (300
spheres), 46.2 against 45.5 (1000), at a third less per iteration: 0.83× and 0.79× the
time; 25–85 iterations to 1e-4,
growing slowly with N, where the factorisation's flops grow as N^2.3. Block Jacobi
needs about three times as many. A two-level variant (rigid-body modes of 2-hop
aggregates as a coarse space) cut the iterations by 40 % at 1000 spheres but its coarse
LU (700+ DOFs) and extra products cost more than they saved.

What makes it safe and deterministic:

- no state: X0 = 0 and the preconditioner are functions of the blocks alone, so the same
  state gives the same bits in serial, MPI and resumed runs;
- a run that does not reach ``tol`` in ``max_it`` iterations (a near-singular K_uu of
  the non-associated sliding branch, a stagnating Krylov space) says so, and the caller
  (:func:`rev.tangent.condensed_tangent`) takes the direct path instead.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["dilu", "matvec", "gmres"]

#: GMRES iterations per cycle. Restarting bounds the orthogonalisation (most of an
#: iteration's cost at 1000 spheres and 50+ iterations) but stagnates here: at 1000
#: spheres past the peak, GMRES(30) took 120–200 iterations (not converging in 200 on
#: one state) where full GMRES took 47–76 (bench/tangent.md). So no restart by default.
RESTART = 200
#: a cycle stops when the split system's residual estimate has fallen by SPLIT_MARGIN ×
#: the reduction the true residual needs (the two norms' ratio moves during the
#: iteration); the true residual is then checked and another cycle follows where it is
#: not yet below tol. On the 40 systems of a 300- and a 1000-sphere path, at 1.0 the
#: first cycle left the true residual at 0.45–0.9 tol on 38 and above tol on 2 (one of
#: them 92 tol: a preconditioner that amplifies the right-hand side 140-fold); 0.7 cost
#: 7 % more iterations in all. (A compile-time constant of the jitted gmres.)
SPLIT_MARGIN = 1.0


@njit(cache=True)
def _inv6(A):
    """Inverse of a 6×6 block by Gauss–Jordan with partial pivoting; a zero or
    non-finite pivot gives a NaN block (the caller sees a failed preconditioner)."""
    M = A.copy()
    I = np.eye(6)
    for c in range(6):
        piv = c
        big = abs(M[c, c])
        for r in range(c + 1, 6):
            if abs(M[r, c]) > big:
                big = abs(M[r, c])
                piv = r
        if not big > 0.0 or not np.isfinite(big):
            return np.full((6, 6), np.nan)
        if piv != c:
            for k in range(6):
                M[c, k], M[piv, k] = M[piv, k], M[c, k]
                I[c, k], I[piv, k] = I[piv, k], I[c, k]
        f = 1.0 / M[c, c]
        for k in range(6):
            M[c, k] *= f
            I[c, k] *= f
        for r in range(6):
            if r != c:
                g = M[r, c]
                if g != 0.0:
                    for k in range(6):
                        M[r, k] -= g * M[c, k]
                        I[r, k] -= g * I[c, k]
    return I


@njit(cache=True)
def _blk_mul(A, B, out):
    """out = A·B for 6×6 blocks."""
    for r in range(6):
        for c in range(6):
            s = 0.0
            for k in range(6):
                s += A[r, k] * B[k, c]
            out[r, c] = s


@njit(cache=True)
def dilu(diag, k_ab, k_ba, adj_ptr, adj_q, adj_pair, adj_first):
    """Block D-ILU of K_uu on the particle graph (rev.tangent._particle_graph: CSR by
    particle, ascending neighbour), in the particles' own order: the preconditioner

        M = (I + L̂)(D̃ + U),   L̂ = L D̃⁻¹,

    L and U the strict block triangles of K_uu, D̃ the diagonal blocks of an incomplete
    factorisation with fill on the diagonal only,

        D̃_i = K_ii − Σ_{k < i, k ~ i} K_ik D̃_k⁻¹ K_ki.

    It is the exact LU wherever eliminating a particle creates no off-diagonal fill (a
    tree numbered leaves first). Returns (F (E,6,6), Dt (N,6,6), Dinv (N,6,6), Er (N,6,6)),
    F[e] for the edge e = (i, j) of row i in edge order (the sweeps read it contiguously):
    L̂_ij = K_ij D̃_j⁻¹ for j < i, K_ij for j > i; Dt = D̃, Dinv = D̃⁻¹, Er = D − 2D̃
    (Eisenstat's term, see :func:`_eisenstat`)."""
    N = diag.shape[0]
    E = adj_q.shape[0]
    F = np.empty((E, 6, 6))
    Dt = np.empty((N, 6, 6))
    Dinv = np.empty((N, 6, 6))
    Er = np.empty((N, 6, 6))
    T1 = np.empty((6, 6))
    T2 = np.empty((6, 6))
    for i in range(N):
        for e in range(adj_ptr[i], adj_ptr[i + 1]):
            q = adj_pair[e]
            F[e] = k_ab[q] if adj_first[e] else k_ba[q]
    for i in range(N):
        W = diag[i].copy()
        for e in range(adj_ptr[i], adj_ptr[i + 1]):
            k = adj_q[e]
            if k >= i:
                break
            q = adj_pair[e]
            # K_ik D̃_k⁻¹ K_ki: K_ki is the block of pair q seen from k
            _blk_mul(F[e], Dinv[k], T1)
            _blk_mul(T1, k_ba[q] if adj_first[e] else k_ab[q], T2)
            F[e] = T1                           # L̂_ik
            for r in range(6):
                for c in range(6):
                    W[r, c] -= T2[r, c]
        Dt[i] = W
        Dinv[i] = _inv6(W)
        for r in range(6):
            for c in range(6):
                Er[i, r, c] = diag[i, r, c] - 2.0 * W[r, c]
    return F, Dt, Dinv, Er


@njit(cache=True, inline="always")
def _mv_block(A, x0, x1, x2, y0, y1, y2, sign):
    """y_c += sign·A·x_c for three columns c (A 6×6): the block is read once for all three."""
    for r in range(6):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for k in range(6):
            a = A[r, k]
            s0 += a * x0[k]
            s1 += a * x1[k]
            s2 += a * x2[k]
        y0[r] += sign * s0
        y1[r] += sign * s1
        y2[r] += sign * s2


@njit(cache=True)
def _forward(F, adj_ptr, adj_q, V, Z):
    """Z = (I + L̂)⁻¹V for V, Z (m, N, 6), m a multiple of 3, three columns at a time."""
    m = V.shape[0]
    N = V.shape[1]
    y0 = np.empty(6)
    y1 = np.empty(6)
    y2 = np.empty(6)
    for c0 in range(0, m, 3):
        V0, V1, V2 = V[c0], V[c0 + 1], V[c0 + 2]
        Z0, Z1, Z2 = Z[c0], Z[c0 + 1], Z[c0 + 2]
        for i in range(N):
            for r in range(6):
                y0[r] = V0[i, r]
                y1[r] = V1[i, r]
                y2[r] = V2[i, r]
            for e in range(adj_ptr[i], adj_ptr[i + 1]):
                k = adj_q[e]
                if k >= i:
                    break
                _mv_block(F[e], Z0[k], Z1[k], Z2[k], y0, y1, y2, -1.0)
            for r in range(6):
                Z0[i, r] = y0[r]
                Z1[i, r] = y1[r]
                Z2[i, r] = y2[r]


@njit(cache=True)
def _backward(F, Dinv, adj_ptr, adj_q, V, Z):
    """Z = (D̃ + U)⁻¹V for V, Z (m, N, 6), m a multiple of 3, three columns at a time.
    (:func:`_forward`'s mirror, kept apart: one kernel with a direction flag ran both
    sweeps 30 % slower.)"""
    m = V.shape[0]
    N = V.shape[1]
    y0 = np.empty(6)
    y1 = np.empty(6)
    y2 = np.empty(6)
    for c0 in range(0, m, 3):
        V0, V1, V2 = V[c0], V[c0 + 1], V[c0 + 2]
        Z0, Z1, Z2 = Z[c0], Z[c0 + 1], Z[c0 + 2]
        for i in range(N - 1, -1, -1):
            for r in range(6):
                y0[r] = V0[i, r]
                y1[r] = V1[i, r]
                y2[r] = V2[i, r]
            for e in range(adj_ptr[i + 1] - 1, adj_ptr[i] - 1, -1):
                j = adj_q[e]
                if j <= i:
                    break
                _mv_block(F[e], Z0[j], Z1[j], Z2[j], y0, y1, y2, -1.0)
            for r in range(6):
                Z0[i, r] = 0.0
                Z1[i, r] = 0.0
                Z2[i, r] = 0.0
            _mv_block(Dinv[i], y0, y1, y2, Z0[i], Z1[i], Z2[i], 1.0)


@njit(cache=True)
def _blockdiag(D, X, Y):
    """Y += D·X per particle for X, Y (m, N, 6), D (N, 6, 6)."""
    m = X.shape[0]
    N = X.shape[1]
    for c0 in range(0, m, 3):
        for p in range(N):
            _mv_block(D[p], X[c0, p], X[c0 + 1, p], X[c0 + 2, p], Y[c0, p], Y[c0 + 1, p],
                      Y[c0 + 2, p], 1.0)


@njit(cache=True)
def _eisenstat(F, Dt, Dinv, Er, adj_ptr, adj_q, V, T, W, out):
    """out = Â·V for the split-preconditioned operator Â = (I + L̂)⁻¹ K_uu (D̃ + U)⁻¹
    (:func:`dilu`) without a product by K_uu (Eisenstat's trick): K_uu = (I + L̂)D̃ +
    (D − 2D̃) + (D̃ + U), so

        Â v = D̃ t + (I + L̂)⁻¹ (v + (D − 2D̃) t),   t = (D̃ + U)⁻¹ v:

    one sweep each way and two block-diagonal products, where the right-preconditioned
    form takes both sweeps and a product by K_uu. T, W: work arrays of V's shape."""
    _backward(F, Dinv, adj_ptr, adj_q, V, T)
    W[:] = V
    _blockdiag(Er, T, W)
    _forward(F, adj_ptr, adj_q, W, out)
    _blockdiag(Dt, T, out)


@njit(cache=True)
def matvec(X, diag, k_ab, k_ba, pair_a, pair_b):
    """K_uu·X for X (m, N, 6), m a multiple of 3, K_uu in the 6×6 particle blocks of
    rev.tangent (a diagonal block per particle, K_ab rows a cols b and K_ba rows b cols a
    per pair)."""
    m = X.shape[0]
    N = X.shape[1]
    R = np.zeros_like(X)
    for c0 in range(0, m, 3):
        X0, X1, X2 = X[c0], X[c0 + 1], X[c0 + 2]
        R0, R1, R2 = R[c0], R[c0 + 1], R[c0 + 2]
        for p in range(N):
            _mv_block(diag[p], X0[p], X1[p], X2[p], R0[p], R1[p], R2[p], 1.0)
        for q in range(pair_a.shape[0]):
            a, b = pair_a[q], pair_b[q]
            if a != b:
                _mv_block(k_ab[q], X0[b], X1[b], X2[b], R0[a], R1[a], R2[a], 1.0)
                _mv_block(k_ba[q], X0[a], X1[a], X2[a], R0[b], R1[b], R2[b], 1.0)
    return R


@njit(cache=True)
def _cycle(F, Dt, Dinv, Er, adj_ptr, adj_q, R, target, active, X, restart):
    """One GMRES cycle of at most ``restart`` iterations on the split-preconditioned
    system (:func:`_eisenstat`) from its residuals R (m, n) ((I + L̂)⁻¹ times the true ones) of
    the active columns: X += (D̃ + U)⁻¹V·y. A column leaves when its residual estimate is below
    target[c]. Returns the iterations of the cycle."""
    m = R.shape[0]
    n = R.shape[1]
    N = n // 6
    V = np.empty((m, restart + 1, n))     # rows written before they are read
    H = np.zeros((m, restart + 1, restart))
    cs = np.zeros((m, restart))
    sn = np.zeros((m, restart))
    g = np.zeros((m, restart + 1))
    k_c = np.zeros(m, np.int64)           # iterations taken per column
    run = active.copy()
    for c in range(m):
        if run[c]:
            beta = np.sqrt(np.dot(R[c], R[c]))
            if beta > 0.0:
                V[c, 0] = R[c] / beta
                g[c, 0] = beta
            else:
                run[c] = False
    Vk = np.zeros((m, N, 6))
    Wk3 = np.empty((m, N, 6))
    T = np.empty((m, N, 6))
    Wt = np.empty((m, N, 6))
    it = 0
    while it < restart and run.any():
        Vkf = Vk.reshape(m, n)
        for c in range(m):
            if run[c]:
                Vkf[c] = V[c, it]
            else:
                Vkf[c] = 0.0
        _eisenstat(F, Dt, Dinv, Er, adj_ptr, adj_q, Vk, T, Wt, Wk3)
        Wk = Wk3.reshape(m, n)
        for c in range(m):
            if not run[c]:
                continue
            w = Wk[c]
            for j in range(it + 1):             # modified Gram–Schmidt
                vj = V[c, j]
                h = np.dot(w, vj)
                H[c, j, it] = h
                for i in range(n):
                    w[i] -= h * vj[i]
            hn = np.sqrt(np.dot(w, w))
            H[c, it + 1, it] = hn
            for j in range(it):                 # the previous Givens rotations
                t = cs[c, j] * H[c, j, it] + sn[c, j] * H[c, j + 1, it]
                H[c, j + 1, it] = -sn[c, j] * H[c, j, it] + cs[c, j] * H[c, j + 1, it]
                H[c, j, it] = t
            a_, b_ = H[c, it, it], H[c, it + 1, it]
            r_ = np.sqrt(a_ * a_ + b_ * b_)
            cs[c, it] = a_ / r_
            sn[c, it] = b_ / r_
            H[c, it, it] = r_
            H[c, it + 1, it] = 0.0
            g[c, it + 1] = -sn[c, it] * g[c, it]
            g[c, it] = cs[c, it] * g[c, it]
            k_c[c] = it + 1
            # |g| is the 2-norm of the split system's residual at the current iterate
            if abs(g[c, it + 1]) <= target[c] or hn == 0.0:
                run[c] = False
            else:
                V[c, it + 1] = w / hn
        it += 1
    Y = np.zeros((m, N, 6))                     # V·y per column, then X += (D̃ + U)⁻¹(V·y)
    Yf = Y.reshape(m, n)
    for c in range(m):
        k = k_c[c]
        if k == 0:
            continue
        y = np.zeros(k)
        for j in range(k - 1, -1, -1):          # back substitution of the triangular H
            s_ = g[c, j]
            for l in range(j + 1, k):
                s_ -= H[c, j, l] * y[l]
            y[j] = s_ / H[c, j, j]
        for j in range(k):
            vj = V[c, j]
            for i in range(n):
                Yf[c, i] += y[j] * vj[i]
    Z = np.zeros((m, N, 6))
    _backward(F, Dinv, adj_ptr, adj_q, Y, Z)
    X += Z
    return it


@njit(cache=True)
def gmres(diag, k_ab, k_ba, pair_a, pair_b, adj_ptr, adj_q, adj_pair, adj_first, B, tol,
          max_it, restart=RESTART):
    """K_uu X = B (m, N, 6) by GMRES(``restart``) split-preconditioned by :func:`dilu`
    (Eisenstat's form, :func:`_eisenstat`), the m columns in lockstep, from X0 = 0, at
    most ``max_it`` iterations in all. Returns (X, iterations, converged): converged when
    ‖B_c − K_uu X_c‖₂ ≤ tol·‖B_c‖₂ for every column c, the true residual (recomputed
    after every cycle; a cycle whose estimate met its target but whose true residual did
    not is followed by another from that residual; a column with B_c = 0 has X_c = 0); a
    preconditioner with a singular pivot block returns at once, not converged, and so
    does a split residual that is not finite or a cycle that cannot take a step."""
    m_in = B.shape[0]
    N = B.shape[1]
    n = 6 * N
    m = 3 * ((m_in + 2) // 3)          # the kernels take columns three at a time
    if m != m_in:
        Bp = np.zeros((m, N, 6))
        Bp[:m_in] = B
        B = Bp
    X = np.zeros_like(B)
    F, Dt, Dinv, Er = dilu(diag, k_ab, k_ba, adj_ptr, adj_q, adj_pair, adj_first)
    if not np.all(np.isfinite(Dinv)) or not np.all(np.isfinite(Dt)):
        return X[:m_in], 0, False
    Bf = B.reshape(m, n)
    bnorm = np.zeros(m)
    for c in range(m):
        bnorm[c] = np.sqrt(np.dot(Bf[c], Bf[c]))
    R = Bf.copy()
    Rh3 = np.empty((m, N, 6))
    target = np.zeros(m)
    total = 0
    ok = False
    while True:
        active = np.zeros(m, np.bool_)
        rn = np.zeros(m)
        for c in range(m):
            rn[c] = np.sqrt(np.dot(R[c], R[c]))
            active[c] = not rn[c] <= tol * bnorm[c]
        if not active.any():
            ok = True
            break
        if total >= max_it:
            break
        # the split residual (I + L̂)⁻¹R, and its target: the reduction the true residual
        # needs, times SPLIT_MARGIN
        _forward(F, adj_ptr, adj_q, R.reshape(m, N, 6), Rh3)
        Rh = Rh3.reshape(m, n)
        if not np.all(np.isfinite(Rh)):           # the sweep overflowed: no Krylov space
            return X[:m_in], total, False
        for c in range(m):
            if active[c]:
                target[c] = SPLIT_MARGIN * tol * bnorm[c] * np.sqrt(np.dot(Rh[c], Rh[c])) / rn[c]
        its = _cycle(F, Dt, Dinv, Er, adj_ptr, adj_q, Rh, target, active, X,
                     min(restart, max_it - total))
        if its == 0:                              # nothing to iterate on (β = 0): stuck
            return X[:m_in], total, False
        total += its
        R = (B - matvec(X, diag, k_ab, k_ba, pair_a, pair_b)).reshape(m, n)
        for c in range(m):
            if not np.all(np.isfinite(R[c])):
                return X[:m_in], total, False
    return X[:m_in], total, ok

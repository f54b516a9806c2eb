"""An iterative solve for the condensed tangent: K_uu X = K_uE by preconditioned GMRES.

The direct path of :func:`rev.tangent.condensed_tangent` factorises K_uu by a multifrontal
LU. A 3D periodic packing has no small separator, so the factorisation's flops and front
memory grow fast with N (the dense root front alone is 564 DOFs at 300 spheres, 1680 at
1000) and the tangent is most of an REV call (``bench/tangent.md``). The FE side does not
need C to round-off: it is a Newton Jacobian, and the condensed operator itself omits
geometric terms of relative size ≈ 1e-3. So with ``tangent_solver = "iterative"``
(:class:`rev.point.RevParams`) the tangent solves for the Voigt columns a caller needs
only (3 for plane strain) by block GMRES — the columns share one Krylov space, built
by applying the operator to all of them at once — from X0 = 0, to a relative residual
``‖K_uu x − b‖₂ ≤ tol·‖b‖₂`` per column (the true residual, recomputed at the end).
The preconditioner is a block D-ILU (:func:`dilu`: 6×6 particle blocks, fill on
the diagonal blocks only, particles in their own order), applied in Eisenstat's split
form (:func:`_eisenstat`): because the preconditioner's off-diagonal blocks are K_uu's
own, an iteration costs one sweep each way and no product by K_uu.

Measured (``bench/tangent.md``, ``bench/krylov_pair.py``), against a block ILU(0) with
right preconditioning (fill kept on the off-diagonal pattern too), on
the 20 systems of a 300- and a 1000-sphere REV's path: 33.5 against 30.6 iterations (300
spheres), 46.2 against 45.5 (1000), at a third less per iteration: 0.83× and 0.79× the
time; 25–85 iterations to 1e-4,
growing slowly with N, where the factorisation's flops grow as N^2.3. Block Jacobi
needs about three times as many. A two-level variant (rigid-body modes of 2-hop
aggregates as a coarse space) cut the iterations by 40 % at 1000 spheres but its coarse
LU (700+ DOFs) and extra products cost more than they saved.

What makes it safe and deterministic:

- no state: X0 = 0 and the preconditioner are functions of the blocks alone, so the same
  state gives the same bits in serial, MPI and resumed runs on one machine (the
  Gram–Schmidt products are summed in vector lanes whose width is the CPU's, as BLAS
  ``ddot`` sums them);
- a run that does not reach ``tol`` in ``max_it`` iterations (a near-singular K_uu of
  the non-associated sliding branch, a stagnating Krylov space) says so, and the caller
  (:func:`rev.tangent.condensed_tangent`) takes the direct path instead.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .lanes import dot, dot3, subtract_dot3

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
    """Block D-ILU of K_uu on the particle graph (rev.blocks.particle_graph: CSR by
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
    rev.blocks (a diagonal block per particle, K_ab rows a cols b and K_ba rows b cols a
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


@njit(cache=True, inline="always")
def _subtract(W, h, v, p, n):
    """W[l] -= h[l]·v for the p rows of W."""
    for l in range(p):
        w = W[l]
        hl = h[l]
        for t in range(n):
            w[t] -= hl * v[t]


@njit(cache=True, inline="always")
def _project_out(w, Q, count, coef, row, col):
    """Modified Gram–Schmidt of w against the first ``count`` rows of Q: w −= (w·q_i) q_i
    in turn, each product written to coef[row + i, col]."""
    for i in range(count):
        h = np.dot(w, Q[i])
        coef[row + i, col] = h
        for t in range(w.shape[0]):
            w[t] -= h * Q[i, t]


@njit(cache=True)
def _cycle(F, Dt, Dinv, Er, adj_ptr, adj_q, R, target, active, X, restart):
    """One block-GMRES cycle of at most ``restart`` block iterations on the
    split-preconditioned system (:func:`_eisenstat`) from its residuals R (m, n)
    ((I + L̂)⁻¹ times the true ones) of the active columns: the p active columns share
    one Krylov space (block Arnoldi by modified Gram–Schmidt, the block Hessenberg
    reduced by Givens rotations, p right-hand sides), and X += (D̃ + U)⁻¹V·Y. The cycle
    ends when every active column's residual estimate is below target[c], or at a
    breakdown (a new basis vector without a new direction: the block space is
    exhausted). Returns the block iterations of the cycle (each applies the operator to
    the p columns at once).

    Against the columns solved side by side, each in its own Krylov space: 19–26 block
    iterations where those take 25–37 on the states of a 300-sphere REV's path, 39
    against 63 where a second cycle is needed; the Gram–Schmidt work per iteration is p
    times larger (``bench/tangent.md``)."""
    m = R.shape[0]
    n = R.shape[1]
    N = n // 6
    V = np.empty((restart + 1, m, n))          # each block written before it is read
    H = np.empty(((restart + 1) * m, restart * m))   # each column written before it is read
    G = np.zeros(((restart + 1) * m, m))
    rot_i = np.empty(restart * m * m, np.int64)  # rotation r acts on rows (rot_i, rot_i + 1)
    rot_c = np.empty(restart * m * m)
    rot_s = np.empty(restart * m * m)
    nrot = 0
    # the first block: R[act] = V[0]·S0 (modified Gram–Schmidt, S0 in G); a residual in
    # the span of the ones before it sits this cycle out (its turn comes in the next)
    act = np.empty(m, np.int64)
    p = 0
    for c in range(m):
        if not active[c]:
            continue
        nrm = np.sqrt(np.dot(R[c], R[c]))
        if not nrm > 0.0:
            continue
        w = V[0, p]
        w[:] = R[c]
        _project_out(w, V[0], p, G, 0, p)
        hn = np.sqrt(np.dot(w, w))
        if not hn > 1e-12 * nrm:
            for i in range(p):
                G[i, p] = 0.0
            continue
        G[p, p] = hn
        for t in range(n):
            w[t] /= hn
        act[p] = c
        p += 1
    if p == 0:
        return 0
    Vk = np.zeros((m, N, 6))
    Wk3 = np.empty((m, N, 6))
    T = np.empty((m, N, 6))
    Wt = np.empty((m, N, 6))
    W = np.empty((p, n))
    w0 = np.empty(p)                           # |W[l]| before the Gram–Schmidt
    hv = np.empty(p)
    k = 0
    stop = False
    while k < restart and not stop:
        Vkf = Vk.reshape(m, n)
        for l in range(p):
            Vkf[act[l]] = V[k, l]
        _eisenstat(F, Dt, Dinv, Er, adj_ptr, adj_q, Vk, T, Wt, Wk3)
        Wkf = Wk3.reshape(m, n)
        for l in range(p):
            W[l] = Wkf[act[l]]
            w0[l] = np.sqrt(np.dot(W[l], W[l]))
        # block modified Gram–Schmidt against the basis so far (basis vector r is
        # V[r // p, r % p]); with three columns the subtraction of one basis vector
        # runs in the same pass as the products with the next (:func:`_subtract_dot3`)
        nb = (k + 1) * p
        if p == 3:
            w0_, w1_, w2_ = W[0], W[1], W[2]
            h0, h1, h2 = dot3(w0_, w1_, w2_, V[0, 0])
            for r in range(nb):
                H[r, k * p] = h0
                H[r, k * p + 1] = h1
                H[r, k * p + 2] = h2
                if r + 1 < nb:
                    h0, h1, h2 = subtract_dot3(w0_, w1_, w2_, h0, h1, h2, V[r // p, r % p],
                                                V[(r + 1) // p, (r + 1) % p])
                else:
                    hv[0] = h0
                    hv[1] = h1
                    hv[2] = h2
                    _subtract(W, hv, V[r // p, r % p], p, n)
        else:
            for r in range(nb):
                vj = V[r // p, r % p]
                for l in range(p):
                    hv[l] = dot(W[l], vj)
                    H[r, k * p + l] = hv[l]
                _subtract(W, hv, vj, p, n)
        # QR of what is left: the next block and the subdiagonal block of H
        for l in range(p):
            w = W[l]
            _project_out(w, V[k + 1], l, H, (k + 1) * p, k * p + l)
            hn = np.sqrt(np.dot(w, w))
            H[(k + 1) * p + l, k * p + l] = hn
            for i in range(l + 1, p):
                H[(k + 1) * p + i, k * p + l] = 0.0
            if hn > 1e-12 * w0[l]:
                for t in range(n):
                    V[k + 1, l, t] = w[t] / hn
            else:                               # no new direction: the last block
                V[k + 1, l] = 0.0
                stop = True
        # Givens: the previous rotations on the new columns, then new ones (bottom up)
        for l in range(p):
            c = k * p + l
            for r in range(nrot):
                a_ = H[rot_i[r], c]
                b_ = H[rot_i[r] + 1, c]
                H[rot_i[r], c] = rot_c[r] * a_ + rot_s[r] * b_
                H[rot_i[r] + 1, c] = -rot_s[r] * a_ + rot_c[r] * b_
            for i in range(p, 0, -1):
                r0 = c + i - 1
                a_ = H[r0, c]
                b_ = H[r0 + 1, c]
                if b_ == 0.0:
                    continue
                rr = np.sqrt(a_ * a_ + b_ * b_)
                cs = a_ / rr
                sn = b_ / rr
                H[r0, c] = rr
                H[r0 + 1, c] = 0.0
                rot_i[nrot] = r0
                rot_c[nrot] = cs
                rot_s[nrot] = sn
                nrot += 1
                for q in range(p):
                    ga = G[r0, q]
                    gb = G[r0 + 1, q]
                    G[r0, q] = cs * ga + sn * gb
                    G[r0 + 1, q] = -sn * ga + cs * gb
        k += 1
        # residual estimates: what is left of G below the triangle
        done = True
        for q in range(p):
            s_ = 0.0
            for r in range(k * p, (k + 1) * p):
                s_ += G[r, q] * G[r, q]
            if not np.sqrt(s_) <= target[act[q]]:
                done = False
        if done:
            break
    # Y = the triangle⁻¹ G, then X += (D̃ + U)⁻¹ V·Y per column
    nc = k * p
    Y = np.zeros((nc, p))
    for q in range(p):
        for j in range(nc - 1, -1, -1):
            s_ = G[j, q]
            for l in range(j + 1, nc):
                s_ -= H[j, l] * Y[l, q]
            Y[j, q] = s_ / H[j, j]
    Yv = np.zeros((m, N, 6))
    Yf = Yv.reshape(m, n)
    for q in range(p):
        yq = Yf[act[q]]
        for j in range(nc):
            vj = V[j // p, j % p]
            y = Y[j, q]
            for t in range(n):
                yq[t] += y * vj[t]
    Z = np.zeros((m, N, 6))
    _backward(F, Dinv, adj_ptr, adj_q, Yv, Z)
    X += Z
    return k


@njit(cache=True)
def gmres(diag, k_ab, k_ba, pair_a, pair_b, adj_ptr, adj_q, adj_pair, adj_first, B, tol,
          max_it, restart=RESTART):
    """K_uu X = B (m, N, 6) by block GMRES(``restart``) split-preconditioned by
    :func:`dilu` (Eisenstat's form, :func:`_eisenstat`), the m columns in one block
    (:func:`_cycle`), from X0 = 0, at most ``max_it`` block iterations in all. Returns
    (X, iterations, converged): converged when ‖B_c − K_uu X_c‖₂ ≤ tol·‖B_c‖₂ for every column c, the true residual (recomputed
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

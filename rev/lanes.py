"""Dot products summed in an order written in the code, the same bits on every CPU.

Each sum runs in four interleaved partial sums (element t into sum t mod 4, added pairwise
at the end): LLVM may run the four lanes side by side, never reorder them. A reassociating
(fastmath) reduction chooses its lanes at each compile: a kernel numba compiled in the
process summed otherwise than the same kernel loaded from its cache (1e-16 apart, enough
to change an FE² run's bits with a warm or a cold cache). Used by the Gram–Schmidt
products of :mod:`rev.krylov`.
"""
from __future__ import annotations

from numba import njit

__all__ = ["dot", "dot3", "subtract_dot3"]


@njit(cache=True)
def dot(w, v):
    """w·v in four interleaved partial sums."""
    n = v.shape[0]
    m = n - n % 4
    s0 = s1 = s2 = s3 = 0.0
    for t in range(0, m, 4):
        s0 += w[t] * v[t]
        s1 += w[t + 1] * v[t + 1]
        s2 += w[t + 2] * v[t + 2]
        s3 += w[t + 3] * v[t + 3]
    for t in range(m, n):
        s0 += w[t] * v[t]
    return (s0 + s1) + (s2 + s3)


@njit(cache=True)
def dot3(w0, w1, w2, v):
    """(w0·v, w1·v, w2·v), v read once, each in four interleaved partial sums."""
    n = v.shape[0]
    m = n - n % 4
    a0 = a1 = a2 = a3 = b0 = b1 = b2 = b3 = c0 = c1 = c2 = c3 = 0.0
    for t in range(0, m, 4):
        v0, v1, v2, v3 = v[t], v[t + 1], v[t + 2], v[t + 3]
        a0 += w0[t] * v0
        a1 += w0[t + 1] * v1
        a2 += w0[t + 2] * v2
        a3 += w0[t + 3] * v3
        b0 += w1[t] * v0
        b1 += w1[t + 1] * v1
        b2 += w1[t + 2] * v2
        b3 += w1[t + 3] * v3
        c0 += w2[t] * v0
        c1 += w2[t + 1] * v1
        c2 += w2[t + 2] * v2
        c3 += w2[t + 3] * v3
    for t in range(m, n):
        a0 += w0[t] * v[t]
        b0 += w1[t] * v[t]
        c0 += w2[t] * v[t]
    return (a0 + a1) + (a2 + a3), (b0 + b1) + (b2 + b3), (c0 + c1) + (c2 + c3)


@njit(cache=True)
def subtract_dot3(w0, w1, w2, h0, h1, h2, v, x):
    """w_l −= h_l·v, then (w0·x, w1·x, w2·x) of the updated w_l, in one pass: modified
    Gram–Schmidt's step with one basis vector fused with its products with the next
    (each w_l read and written once per basis vector, not twice); the products in four
    interleaved partial sums, as :func:`dot3`."""
    n = v.shape[0]
    m = n - n % 4
    a0 = a1 = a2 = a3 = b0 = b1 = b2 = b3 = c0 = c1 = c2 = c3 = 0.0
    for t in range(0, m, 4):
        for k in range(4):
            u = t + k
            y0 = w0[u] - h0 * v[u]
            y1 = w1[u] - h1 * v[u]
            y2 = w2[u] - h2 * v[u]
            w0[u] = y0
            w1[u] = y1
            w2[u] = y2
            xk = x[u]
            if k == 0:
                a0 += y0 * xk
                b0 += y1 * xk
                c0 += y2 * xk
            elif k == 1:
                a1 += y0 * xk
                b1 += y1 * xk
                c1 += y2 * xk
            elif k == 2:
                a2 += y0 * xk
                b2 += y1 * xk
                c2 += y2 * xk
            else:
                a3 += y0 * xk
                b3 += y1 * xk
                c3 += y2 * xk
    for u in range(m, n):
        y0 = w0[u] - h0 * v[u]
        y1 = w1[u] - h1 * v[u]
        y2 = w2[u] - h2 * v[u]
        w0[u] = y0
        w1[u] = y1
        w2[u] = y2
        a0 += y0 * x[u]
        b0 += y1 * x[u]
        c0 += y2 * x[u]
    return (a0 + a1) + (a2 + a3), (b0 + b1) + (b2 + b3), (c0 + c1) + (c2 + c3)

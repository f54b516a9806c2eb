"""Neighbour search in a periodic triclinic cell: cell list + Verlet list with a skin.

Positions are reduced coordinates s in [0, 1)³, physical x = h·s. The separation of a
pair is the minimum image in reduced space, ds − round(ds), which is the true nearest
image for every pair closer than the cutoff as long as each perpendicular width of the
cell is at least twice the cutoff (checked: :func:`cell_widths`).

The Verlet list holds every pair i < j with |x_j − x_i| < r_i + r_j + skin, sorted by
(i, j). It is rebuilt only when the displacements since the last build — the fluctuating
part of each particle plus the affine stretch of the cell — could have brought a pair
from outside the list into contact (:func:`needs_rebuild`). Contact histories travel
across rebuilds by the key (i, j) (:func:`transfer_history`).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def inverse3(h):
    """Inverse of a 3×3 matrix (explicit cofactors: cheap and deterministic)."""
    a, b, c = h[0, 0], h[0, 1], h[0, 2]
    d, e, f = h[1, 0], h[1, 1], h[1, 2]
    g, k, m = h[2, 0], h[2, 1], h[2, 2]
    co0 = e * m - f * k
    co1 = f * g - d * m
    co2 = d * k - e * g
    det = a * co0 + b * co1 + c * co2
    inv = np.empty((3, 3))
    inv[0, 0] = co0 / det
    inv[0, 1] = (c * k - b * m) / det
    inv[0, 2] = (b * f - c * e) / det
    inv[1, 0] = co1 / det
    inv[1, 1] = (a * m - c * g) / det
    inv[1, 2] = (c * d - a * f) / det
    inv[2, 0] = co2 / det
    inv[2, 1] = (b * g - a * k) / det
    inv[2, 2] = (a * e - b * d) / det
    return inv


@njit(cache=True, error_model="numpy")
def cell_widths(h):
    """Perpendicular widths of the cell (distance between opposite faces) [m], shape (3,)."""
    inv = inverse3(h)
    w = np.empty(3)
    for k in range(3):
        w[k] = 1.0 / np.sqrt(inv[k, 0] ** 2 + inv[k, 1] ** 2 + inv[k, 2] ** 2)
    return w


@njit(cache=True, inline="always", error_model="numpy")
def _image_norm2(h, s0, s1, s2):
    """|h·(s − round(s))|² of a reduced difference s: the squared minimum-image length."""
    s0 -= np.round(s0)
    s1 -= np.round(s1)
    s2 -= np.round(s2)
    d0 = h[0, 0] * s0 + h[0, 1] * s1 + h[0, 2] * s2
    d1 = h[1, 0] * s0 + h[1, 1] * s1 + h[1, 2] * s2
    d2 = h[2, 0] * s0 + h[2, 1] * s1 + h[2, 2] * s2
    return d0 * d0 + d1 * d1 + d2 * d2


@njit(cache=True, error_model="numpy")
def _pair_distance2(pos, h, i, j):
    return _image_norm2(h, pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1], pos[j, 2] - pos[i, 2])


@njit(cache=True, error_model="numpy")
def brute_force_pairs(pos, radius, h, skin):
    """O(N²) oracle: all pairs i < j with distance < r_i + r_j + skin, sorted by (i, j)."""
    n = pos.shape[0]
    count = 0
    for i in range(n):
        for j in range(i + 1, n):
            rc = radius[i] + radius[j] + skin
            if _pair_distance2(pos, h, i, j) < rc * rc:
                count += 1
    out_i = np.empty(count, np.int32)
    out_j = np.empty(count, np.int32)
    c = 0
    for i in range(n):
        for j in range(i + 1, n):
            rc = radius[i] + radius[j] + skin
            if _pair_distance2(pos, h, i, j) < rc * rc:
                out_i[c] = i
                out_j[c] = j
                c += 1
    return out_i, out_j


@njit(cache=True, error_model="numpy")
def cell_list_pairs(pos, radius, h, skin):
    """Verlet pairs by a cell list in reduced space, O(N); same output as the oracle.

    Falls back to the O(N²) search when the cell holds fewer than 3 bins along some
    direction (then the 27 neighbouring bins would not be distinct).
    """
    n = pos.shape[0]
    rmax = 0.0
    for i in range(n):
        if radius[i] > rmax:
            rmax = radius[i]
    cutoff = 2.0 * rmax + skin
    w = cell_widths(h)
    nb = np.empty(3, np.int64)
    for k in range(3):
        nb[k] = int(w[k] / cutoff)
    if nb[0] < 3 or nb[1] < 3 or nb[2] < 3:
        return brute_force_pairs(pos, radius, h, skin)
    nbins = nb[0] * nb[1] * nb[2]
    # counting sort of the particles into bins
    bin_of = np.empty(n, np.int64)
    head = np.zeros(nbins + 1, np.int64)
    for i in range(n):
        b0 = int(pos[i, 0] * nb[0]) % nb[0]
        b1 = int(pos[i, 1] * nb[1]) % nb[1]
        b2 = int(pos[i, 2] * nb[2]) % nb[2]
        b = (b0 * nb[1] + b1) * nb[2] + b2
        bin_of[i] = b
        head[b + 1] += 1
    for b in range(nbins):
        head[b + 1] += head[b]
    fill = head[:-1].copy()
    members = np.empty(n, np.int64)
    for i in range(n):  # ascending i within each bin
        b = bin_of[i]
        members[fill[b]] = i
        fill[b] += 1
    cap = 16 * n
    out_i = np.empty(cap, np.int32)
    out_j = np.empty(cap, np.int32)
    count = 0
    scratch = np.empty(n, np.int64)
    for i in range(n):
        b = bin_of[i]
        b2 = b % nb[2]
        b1 = (b // nb[2]) % nb[1]
        b0 = b // (nb[1] * nb[2])
        m = 0
        for o0 in range(-1, 2):
            c0 = (b0 + o0) % nb[0]
            for o1 in range(-1, 2):
                c1 = (b1 + o1) % nb[1]
                for o2 in range(-1, 2):
                    c2 = (b2 + o2) % nb[2]
                    cb = (c0 * nb[1] + c1) * nb[2] + c2
                    for q in range(head[cb], head[cb + 1]):
                        j = members[q]
                        if j <= i:
                            continue
                        rc = radius[i] + radius[j] + skin
                        if _pair_distance2(pos, h, i, j) < rc * rc:
                            scratch[m] = j
                            m += 1
        # insertion sort of this particle's partners: output sorted by (i, j)
        for a in range(1, m):
            key = scratch[a]
            p = a - 1
            while p >= 0 and scratch[p] > key:
                scratch[p + 1] = scratch[p]
                p -= 1
            scratch[p + 1] = key
        if count + m > cap:
            cap = 2 * (count + m)
            grown_i = np.empty(cap, np.int32)
            grown_j = np.empty(cap, np.int32)
            grown_i[:count] = out_i[:count]
            grown_j[:count] = out_j[:count]
            out_i = grown_i
            out_j = grown_j
        for a in range(m):
            out_i[count] = i
            out_j[count] = scratch[a]
            count += 1
    return out_i[:count].copy(), out_j[:count].copy()


@njit(cache=True, error_model="numpy")
def transfer_history(old_i, old_j, old_hist, new_i, new_j):
    """History rows of the new list: copied from the old list where the key (i, j)
    matches, zero for new pairs. Both lists sorted by (i, j): one linear merge."""
    m_new = new_i.shape[0]
    width = old_hist.shape[1]
    hist = np.zeros((m_new, width))
    p = 0
    m_old = old_i.shape[0]
    for c in range(m_new):
        ki = new_i[c]
        kj = new_j[c]
        while p < m_old and (old_i[p] < ki or (old_i[p] == ki and old_j[p] < kj)):
            p += 1
        if p < m_old and old_i[p] == ki and old_j[p] == kj:
            for k in range(width):
                hist[c, k] = old_hist[p, k]
    return hist


@njit(cache=True, error_model="numpy")
def max_displacement2(pos, ref_pos, h):
    """max_i |h·(s_i − s_ref,i)|² over the particles (minimum image) [m²]."""
    dmax2 = 0.0
    for i in range(pos.shape[0]):
        d = _image_norm2(h, pos[i, 0] - ref_pos[i, 0], pos[i, 1] - ref_pos[i, 1],
                         pos[i, 2] - ref_pos[i, 2])
        if d > dmax2:
            dmax2 = d
    return dmax2


@njit(cache=True, error_model="numpy")
def rebuild_due(dmax2, h, ref_h, rmax, skin):
    """The criterion of :func:`needs_rebuild` given the largest squared fluctuating
    displacement ``dmax2`` (so that the engine can measure it while it moves the
    particles) and the largest radius ``rmax``."""
    # Frobenius norm bounds the spectral norm of F − I, F = h·h_ref⁻¹
    inv = inverse3(ref_h)
    fro2 = 0.0
    for a in range(3):
        for b in range(3):
            v = h[a, 0] * inv[0, b] + h[a, 1] * inv[1, b] + h[a, 2] * inv[2, b]
            if a == b:
                v -= 1.0
            fro2 += v * v
    affine = np.sqrt(fro2) * (2.0 * rmax + skin)
    return 2.0 * np.sqrt(dmax2) + affine >= skin


@njit(cache=True, error_model="numpy")
def needs_rebuild(pos, ref_pos, h, ref_h, radius, skin):
    """True when a pair outside the Verlet list could now be in contact.

    A pair's distance changes by at most 2·max|Δx_fluct| (the two fluctuating
    displacements since the build) plus ||h·h_ref⁻¹ − I||·(cutoff) from the affine
    deformation of the cell; the list stays valid while that is below the skin.
    """
    rmax = 0.0
    for i in range(pos.shape[0]):
        if radius[i] > rmax:
            rmax = radius[i]
    return rebuild_due(max_displacement2(pos, ref_pos, h), h, ref_h, rmax, skin)

"""The time-step bound of the explicit integration from the network's stiffest mode.

Leapfrog (velocity Verlet) on a linear network is stable while ω_max·dt < 2, with ω_max²
the largest eigenvalue of M⁻¹K: K the stiffness of every touching contact (kn, kt of its
contact law at its overlap, :func:`rev.contact.pair_stiffnesses`) and
every holding bond ((1 − D)·Kn_coh, (1 − D)·Kt_coh), on the six degrees of freedom of each
sphere (translation, mass m; rotation, inertia 0.4·m·r²). The highest mode of a bonded
packing is rotational: the tangential springs act at a lever arm ≈ r on an inertia
0.4·m·r², so ω_max·sqrt(m_min/k_max) ≈ 4 on the default REV, not the ≈ 1.4 a single
translational spring would suggest.

:func:`omega_max` is the exact ω_max of the current network (dense or sparse symmetric
eigensolver: 0.1–0.5 s at 100–300 spheres). :func:`rev.prepare` measures it on the
prepared, bonded packing and stores it (``Assembly.omega_ref``); the guard of every REV
call (:meth:`Assembly.max_stable_time_step`) admits dt ≤ 2 / (``NETWORK_MARGIN`` · ω_ref),
the margin covering the stiffening of the network under load (contacts that form; bonds
only lose stiffness). A Gershgorin row-sum bound is no per-call check: it is 1.75× the
exact ω on the default REV (it would refuse stable steps down to dt_fraction 0.27) and
costs 10–60 ms in numpy.

Contacts that are not touching and bonds that broke carry no stiffness.
"""
from __future__ import annotations

import numpy as np

from .contact import law_params, pair_stiffnesses

#: leapfrog's stability limit on ω·dt
OMEGA_DT_LIMIT = 2.0
#: ω of a loaded network over the prepared one that the guard allows for
NETWORK_MARGIN = 1.1


def _springs(a):
    """(i, j, n (M,3), lever_i, lever_j, kn, kt) of every spring of the current state."""
    h = a.h
    rows = []
    if a.pair_i.shape[0]:
        i, j = a.pair_i.astype(np.int64), a.pair_j.astype(np.int64)
        ds = a.pos[j] - a.pos[i]
        ds -= np.floor(ds + 0.5)
        d = ds @ h.T
        dist = np.sqrt((d * d).sum(axis=1))
        overlap = a.radius[i] + a.radius[j] - dist
        t = overlap > 0
        if np.any(t):
            kn, kt = pair_stiffnesses(law_params(a), overlap[t], a.radius[i[t]],
                                      a.radius[j[t]])
            rows.append((i[t], j[t], d[t] / dist[t, None], a.radius[i[t]] - 0.5 * overlap[t],
                         a.radius[j[t]] - 0.5 * overlap[t], kn, kt))
    if a.bonds.active and a.bond_i.shape[0]:
        hold = a.bond_mode < 0
        i, j = a.bond_i[hold].astype(np.int64), a.bond_j[hold].astype(np.int64)
        if i.shape[0]:
            ds = a.pos[j] - a.pos[i]
            ds -= np.floor(ds + 0.5)
            d = ds @ h.T
            dist = np.sqrt((d * d).sum(axis=1))
            gap = dist - a.radius[i] - a.radius[j]
            keep = 1.0 - a.bond_damage[hold]
            rows.append((i, j, d / dist[:, None], a.radius[i] + 0.5 * gap,
                         a.radius[j] + 0.5 * gap, keep * a.bonds.kn, keep * a.bonds.kt))
    if not rows:
        return None
    return tuple(np.concatenate(parts) for parts in zip(*rows))


def _spring_blocks(a, springs):
    """Per-spring 12×12 blocks of M^{-1/2} K M^{-1/2} (dofs: u_i, θ_i, u_j, θ_j) and the
    particle of each dof: (blocks (M,12,12), dof index (M,12))."""
    i, j, n, li, lj, kn, kt = springs
    m = n.shape[0]
    eye = np.eye(3)
    nn = n[:, :, None] * n[:, None, :]
    stiff = kn[:, None, None] * nn + kt[:, None, None] * (eye - nn)       # D (M,3,3)
    skew = np.zeros((m, 3, 3))                                           # [n]×
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -n[:, 2], n[:, 1], -n[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = n[:, 2], -n[:, 1], n[:, 0]
    # relative displacement at the contact point: u_j − u_i + l_j [n]× θ_j + l_i [n]× θ_i
    b = np.empty((m, 3, 12))
    b[:, :, 0:3] = -eye
    b[:, :, 3:6] = li[:, None, None] * skew
    b[:, :, 6:9] = eye
    b[:, :, 9:12] = lj[:, None, None] * skew
    scale = np.empty((m, 12))
    for p, lo in ((i, 0), (j, 6)):
        scale[:, lo:lo + 3] = 1.0 / np.sqrt(a.mass[p])[:, None]
        scale[:, lo + 3:lo + 6] = 1.0 / np.sqrt(a.inertia[p])[:, None]
    b *= scale[:, None, :]
    blocks = np.einsum("mki,mkl,mlj->mij", b, stiff, b)
    dof = np.empty((m, 12), np.int64)
    dof[:, 0:6] = 6 * i[:, None] + np.arange(6)
    dof[:, 6:12] = 6 * j[:, None] + np.arange(6)
    return blocks, dof


def omega_max(a) -> float:
    """The exact ω_max of the current network [rad/s] (0 without a network)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import eigsh
    springs = _springs(a)
    if springs is None:
        return 0.0
    blocks, dof = _spring_blocks(a, springs)
    n = 6 * a.n_particles
    rows = np.repeat(dof, 12, axis=1).ravel()
    cols = np.tile(dof, (1, 12)).ravel()
    k = sp.csr_matrix((blocks.ravel(), (rows, cols)), shape=(n, n))
    if n <= 1200:
        lam = float(np.linalg.eigvalsh(k.toarray())[-1])
    else:
        lam = float(eigsh(k, k=1, which="LA", tol=1e-8, return_eigenvectors=False)[0])
    return float(np.sqrt(max(lam, 0.0)))

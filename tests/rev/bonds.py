"""The bond kernel of the condensed tangent on arrays of bonds: :func:`bond_stiffness`, a
harness around rev.interactions._bond_k (whose docstring derives the consistent damage
tangent) for the tests that drive single bonds."""
import numpy as np
from numba import njit

from rev.interactions import SURFACE_TOL, _bond_constants, _bond_k


def bond_stiffness(n, opening, disp, chi, damage, bonds, *, consistent=True,
                   surface_tol=SURFACE_TOL, damaging=None):
    """3×3 stiffnesses (B,3,3) of intact bonds, dF_i = k·Δ, from their normals n (B,3),
    openings δn, tangential displacements δt (B,3), χ and D (a scalar stands for every
    bond) and the bond law ``bonds``: what rev.interactions._bond_k gives for each, its
    consistent damage tangent with ``consistent`` for the bonds of the mask ``damaging``
    (else those with G_D > −surface_tol)."""
    n = np.ascontiguousarray(np.asarray(n, float).reshape(-1, 3))
    B = n.shape[0]

    def per_bond(x):                        # a scalar stands for every bond
        return np.ascontiguousarray(np.broadcast_to(np.asarray(x, float).reshape(-1), (B,)))

    disp = np.ascontiguousarray(np.broadcast_to(np.asarray(disp, float).reshape(-1, 3),
                                                (B, 3)))
    opening, chi, damage = per_bond(opening), per_bond(chi), per_bond(damage)
    use_mask = damaging is not None
    if use_mask:
        on = np.asarray(damaging, bool).reshape(-1)
        if on.shape != chi.shape:
            raise ValueError(f"damaging has {on.size} entries for {chi.size} bonds")
    else:
        on = np.zeros(B, np.bool_)
    return _bond_ks(n, opening, disp, chi, damage, on, use_mask, *_bond_constants(bonds),
                    bool(consistent), float(surface_tol))


@njit(cache=True)
def _bond_ks(n, opening, disp, chi, damage, on, use_mask, kn, kt, dn0, dt0, alpha, chi_star,
             consistent, surface_tol):
    """:func:`bond_stiffness`'s loop over the bonds (:func:`_bond_k`)."""
    k = np.empty((n.shape[0], 3, 3))
    ks = np.empty((3, 3))
    for b in range(n.shape[0]):
        _bond_k(n[b, 0], n[b, 1], n[b, 2], opening[b], disp[b, 0], disp[b, 1], disp[b, 2],
                chi[b], damage[b], on[b], use_mask, kn, kt, dn0, dt0, alpha, chi_star,
                consistent, surface_tol, k[b], ks)
    return k



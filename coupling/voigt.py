"""Conventions between the plane-strain FE side and the 3D REV: the one place they live.

FE (``fem``): strain (εxx, εyy, γxy) with engineering shear γxy = 2εxy; stress
(σxx, σyy, σxy); tangent ∂σ/∂ε (3,3) in that basis. REV (``rev``): full 3×3 tensors.
FE axes x, y are REV axes 1, 2; z is out of plane with εzz = εxz = εyz = 0.
"""
from __future__ import annotations

import numpy as np


def strain_to_tensor(strain) -> np.ndarray:
    """(..., 3) plane-strain Voigt → (..., 3, 3) symmetric strain tensor, εz* = 0."""
    e = np.asarray(strain, dtype=np.float64)
    out = np.zeros(e.shape[:-1] + (3, 3))
    out[..., 0, 0] = e[..., 0]
    out[..., 1, 1] = e[..., 1]
    out[..., 0, 1] = out[..., 1, 0] = 0.5 * e[..., 2]
    return out


def tensor_to_stress(sigma):
    """(..., 3, 3) stress tensor → ((..., 3) Voigt (σxx, σyy, σxy), σzz (...))."""
    s = np.asarray(sigma, dtype=np.float64)
    voigt = np.stack([s[..., 0, 0], s[..., 1, 1], 0.5 * (s[..., 0, 1] + s[..., 1, 0])], axis=-1)
    return voigt, s[..., 2, 2].copy()


# 3D Voigt order of the REV tangents: (xx, yy, zz, yz, xz, xy), engineering shear
PLANE_ROWS = (0, 1, 5)


def tangent6_to_plane(c6) -> np.ndarray:
    """(…, 6, 6) 3D tangent (Voigt xx, yy, zz, yz, xz, xy; engineering shear strains)
    → (…, 3, 3) plane-strain tangent in (εxx, εyy, γxy) → (σxx, σyy, σxy)."""
    c6 = np.asarray(c6, dtype=np.float64)
    idx = np.array(PLANE_ROWS)
    return c6[..., idx[:, None], idx[None, :]]

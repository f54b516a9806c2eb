"""Internal force ∫Bᵀσ dΩ and tangent ∫BᵀCB dΩ from per-Gauss-point arrays.

The strain–displacement operator B is built once from a scikit-fem basis (its shape
function gradients and quadrature weights); afterwards every operation is a dense einsum
over (element, quadrature point) plus a precomputed scatter into a fixed CSR pattern, so
the FE side stays cheap next to the material. Arrays entering and leaving the layer are
ordered g = e·nqp + q and checked for shape here.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["Assembler"]


class Assembler:
    """Plane-strain small-strain operators on a vector scikit-fem ``basis``.

    Attributes: ``n_elements``, ``n_quadrature_points``, ``n_points`` (= ngp), ``n_dofs``,
    ``B`` (nel, nqp, 3, nbfun) [1/m], ``weights`` (nel, nqp) [m²] (dΩ per unit thickness).
    """

    def __init__(self, basis):
        self.basis = basis
        nbfun = len(basis.basis)
        grads = np.stack([basis.basis[i][0].grad for i in range(nbfun)], axis=-1)
        # grads[c, d, e, q, i] = ∂u_c/∂x_d of local shape function i
        B = np.empty((3,) + grads.shape[2:])
        B[0] = grads[0, 0]
        B[1] = grads[1, 1]
        B[2] = grads[0, 1] + grads[1, 0]
        self.B = np.ascontiguousarray(np.moveaxis(B, 0, 2))  # (nel, nqp, 3, nbfun)
        self.weights = np.asarray(basis.dx, dtype=np.float64)  # (nel, nqp)
        self.element_dofs = np.ascontiguousarray(basis.element_dofs.T)  # (nel, nbfun)
        self.n_elements, self.n_quadrature_points = self.weights.shape
        self.n_points = self.n_elements * self.n_quadrature_points
        self.n_dofs = basis.N
        self._B_weighted = self.B * self.weights[:, :, None, None]
        # fixed CSR pattern: position of every element-matrix entry in the CSR data array
        rows = np.repeat(self.element_dofs, nbfun, axis=1).ravel()
        cols = np.tile(self.element_dofs, (1, nbfun)).ravel()
        keys = rows.astype(np.int64) * self.n_dofs + cols
        unique, self._scatter = np.unique(keys, return_inverse=True)
        self._indices = (unique % self.n_dofs).astype(np.int32)
        self._indptr = np.searchsorted(unique // self.n_dofs, np.arange(self.n_dofs + 1)).astype(np.int32)

    def _check(self, name: str, array, shape: tuple) -> np.ndarray:
        array = np.asarray(array, dtype=np.float64)
        if array.shape != shape:
            raise ValueError(f"{name} has shape {array.shape}, expected {shape}")
        return array

    def strain(self, u: np.ndarray) -> np.ndarray:
        """(ngp, 3) Voigt strain (εxx, εyy, γxy) [-] of the displacement ``u`` (n_dofs,) [m]."""
        u = self._check("u", u, (self.n_dofs,))
        u_e = u[self.element_dofs]  # (nel, nbfun)
        return np.einsum("eqai,ei->eqa", self.B, u_e).reshape(self.n_points, 3)

    def internal_force(self, stress: np.ndarray) -> np.ndarray:
        """∫Bᵀσ dΩ (n_dofs,) [N/m] from ``stress`` (ngp, 3) [Pa]."""
        stress = self._check("stress", stress, (self.n_points, 3))
        s = stress.reshape(self.n_elements, self.n_quadrature_points, 3)
        f_e = np.einsum("eqai,eqa->ei", self._B_weighted, s)
        return np.bincount(self.element_dofs.ravel(), weights=f_e.ravel(), minlength=self.n_dofs)

    def stiffness(self, tangent: np.ndarray) -> sp.csr_matrix:
        """∫BᵀCB dΩ (n_dofs, n_dofs) CSR [N/m²] from ``tangent`` (ngp, 3, 3) [Pa].

        ``tangent[g] = ∂σ/∂ε`` need not be symmetric; row = test function, column = trial.
        """
        tangent = self._check("tangent", tangent, (self.n_points, 3, 3))
        c = tangent.reshape(self.n_elements, self.n_quadrature_points, 3, 3)
        cb = np.einsum("eqab,eqbj->eqaj", c, self.B)
        k_e = np.einsum("eqai,eqaj->eij", self._B_weighted, cb)
        data = np.bincount(self._scatter, weights=k_e.ravel(), minlength=self._indices.size)
        return sp.csr_matrix((data, self._indices, self._indptr), shape=(self.n_dofs, self.n_dofs))

    def element_average(self, values: np.ndarray) -> np.ndarray:
        """Volume-weighted mean over each element's Gauss points: (ngp, ...) -> (nel, ...)."""
        values = np.asarray(values, dtype=np.float64)
        if values.shape[0] != self.n_points:
            raise ValueError(f"values have {values.shape[0]} rows, expected {self.n_points}")
        v = values.reshape((self.n_elements, self.n_quadrature_points) + values.shape[1:])
        w = self.weights.reshape(self.weights.shape + (1,) * (values.ndim - 1))
        return (v * w).sum(axis=1) / w.sum(axis=1)

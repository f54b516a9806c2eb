"""A shear layer: the 1D softening problem on a 2D plane-strain strip.

A ``width × height`` strip (x across, y along the layer's normal) sheared by its top edge:
every ``u_y`` is held at 0, the bottom edge is fixed (``u_x = 0``) and the top edge moves by
``u_x = load · height`` (``load`` the mean shear strain γ̄ [-]); the lateral edges are free
in x. For a deviatoric law (:class:`fem.materials.DeviatoricDamage`) the exact solution is
``u = (u_x(y), 0)``: simple shear ``γ = ∂u_x/∂y`` with ``σ_xx = σ_yy = 0`` and a uniform
shear stress ``τ`` (the lateral edges carry no normal traction and their shear traction is
taken by the held ``u_y``), i.e. the 1D layer ``τ(γ) − D γ'' = T`` once regularised
(:mod:`fem.second_gradient`). The reaction is the top edge's x force, ``T · width`` [N/m].
"""
from __future__ import annotations

import numpy as np

from fem.assembly import Assembler
from fem.mesh import biaxial_mesh, make_basis
from fem.problem import Problem

__all__ = ["shear_strip_problem"]


def shear_strip_problem(width: float, height: float, nx: int, ny: int,
                        element: str = "Q2") -> Problem:
    """The sheared strip on an ``nx × ny`` mesh of ``element`` (module docstring)."""
    mesh = biaxial_mesh(width, height, nx, ny, element)
    basis = make_basis(mesh, element)
    _, all_y = basis.split_indices()
    bottom_x = basis.get_dofs("bottom").all("u^1")
    top_x = basis.get_dofs("top").all("u^1")
    dofs = np.concatenate([all_y, bottom_x, top_x])
    rate = np.concatenate([np.zeros(all_y.size + bottom_x.size), np.full(top_x.size, height)])
    info = {"width": float(width), "height": float(height), "element": element,
            "nx": int(nx), "ny": int(ny), "geometry": "shear_strip"}
    return Problem(Assembler(basis), dofs, rate, np.zeros(basis.N), top_x, info=info)

"""The MaterialPoints protocol: how ``fem`` sees any constitutive law.

An analytic law, an REV farm in one process or an REV farm over MPI all look the same to
the Newton solver: a batch of ``ngp`` Gauss points, ordered ``g = e * nqp + q`` (element
``e``, quadrature point ``q``), that maps a trial total strain to a stress, a tangent and a
status.

Conventions: SI units, tension positive, plane-strain Voigt vectors

- strain  ``(εxx, εyy, γxy)`` with engineering shear ``γxy = 2 εxy`` [-]
- stress  ``(σxx, σyy, σxy)`` [Pa]
- tangent ``∂σ/∂ε`` in that basis, shape (3, 3) per point [Pa]; it may be non-symmetric.

σzz is not part of the FE problem; a material reports it as the diagnostic ``"sigma_zz"``.

Contract
--------
``evaluate(strain)``
    ``strain`` (ngp, 3) is the *total* strain at the end of the current step. Every call
    starts from the committed state, so two calls with the same strain return the same
    bits, and a call never changes the committed state. Returns
    ``(stress (ngp, 3), tangent (ngp, 3, 3), status (ngp,) int, diagnostics)``; the
    diagnostics are a dict ``name -> array (ngp,)`` of floats (damage, σzz, ...).
``commit()``
    The state of the last ``evaluate`` becomes the committed state. Nothing else changes it.
``state_dict()`` / ``load_state_dict(state)``
    Everything needed to restart, as a dict of numpy arrays.
``initial_stress()``
    (ngp, 3): the committed stress at zero strain before any step (e.g. −σ3·I for REVs
    prepared under a confining pressure), so that the first residual is zero.
``suggested_step_factor``
    float attribute, read after each converged Newton solve: 1.0 means "fine"; a value
    in (0, 1) asks the step controller to redo the step with that fraction of the
    increment (it is honoured down to the minimum increment).

``evaluate(strain, tangent=False)`` and ``form_tangent()`` (optional, together)
    Residual only: a material whose tangent is costly (an REV's is most of its call) may
    offer ``form_tangent()``; then ``evaluate`` takes the keyword ``tangent``, and with
    ``tangent=False`` it forms no tangent and returns a NaN one (never to be assembled:
    :func:`fem.newton.form_tangent` guards it). ``form_tangent()`` returns
    ``(tangent (ngp, 3, 3), status (ngp,), diagnostics)`` of the *last* ``evaluate``,
    forming now what it skipped — the same bits as ``tangent=True`` would have given; its
    status is nonzero where the tangent could not be formed, and its diagnostics are that
    evaluation's with the tangent's cost added. ``commit()`` may require the committed
    state's tangent formed (an REV returns it as the next step's predictor). Newton
    evaluates every state of such a material without its tangent and forms it only
    where it assembles a stiffness (:func:`fem.newton.newton_solve`); a material without
    ``form_tangent`` is always evaluated as ``evaluate(strain)``.
``initial_tangent()`` (optional)
    (ngp, 3, 3): the tangent of the prepared, undamaged state [Pa], the same whatever has
    been committed since (it must survive ``load_state_dict``). Only the step strategy
    ``"viscous"`` needs it (for its K0); ``run_steps`` refuses that strategy up front for
    a material without it.

A failed Gauss point reports a nonzero status (see :class:`Status`), never an exception;
Newton turns it into ``Reason.DIVERGED_MATERIAL_FAILURE`` and the step controller cuts.
"""
from __future__ import annotations

from enum import IntEnum
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["MaterialPoints", "Status", "check_response", "forms_tangent_later"]


class Status(IntEnum):
    """Per-Gauss-point status codes. 0 is success; any nonzero value is a failure."""

    OK = 0
    FAILED = 1  # generic failure (an REV that did not relax, a return map that failed)
    NOT_FINITE = 2  # the law produced NaN/inf


@runtime_checkable
class MaterialPoints(Protocol):
    """A batch of ``n_points`` material points; see the module docstring for the contract."""

    n_points: int
    suggested_step_factor: float

    def evaluate(
        self, strain: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]: ...

    def commit(self) -> None: ...

    def state_dict(self) -> dict[str, np.ndarray]: ...

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None: ...

    def initial_stress(self) -> np.ndarray: ...


def forms_tangent_later(material) -> bool:
    """Whether ``material`` offers residual-only evaluations (``form_tangent``)."""
    return callable(getattr(material, "form_tangent", None))


def check_response(response, n_points: int):
    """Validate the shapes of an ``evaluate`` result at the fem/material boundary.

    Returns ``(stress, tangent, status, diagnostics)`` as float64/int arrays; raises
    ``ValueError`` naming the offending array and the expected shape.
    """
    try:
        stress, tangent, status, diagnostics = response
    except (TypeError, ValueError) as exc:
        raise ValueError(
            "material evaluate() must return (stress, tangent, status, diagnostics)"
        ) from exc
    stress = np.asarray(stress, dtype=np.float64)
    tangent = np.asarray(tangent, dtype=np.float64)
    status = np.asarray(status)
    expected = {"stress": (n_points, 3), "tangent": (n_points, 3, 3), "status": (n_points,)}
    for name, arr in (("stress", stress), ("tangent", tangent), ("status", status)):
        if arr.shape != expected[name]:
            raise ValueError(
                f"material {name} has shape {arr.shape}, expected {expected[name]}"
            )
    if not np.issubdtype(status.dtype, np.integer):
        raise ValueError(f"material status must be an integer array, got {status.dtype}")
    if not isinstance(diagnostics, dict):
        raise ValueError("material diagnostics must be a dict name -> array (ngp,)")
    for key, value in diagnostics.items():
        if np.shape(value) != (n_points,):
            raise ValueError(
                f"material diagnostic {key!r} has shape {np.shape(value)}, "
                f"expected ({n_points},)"
            )
    return stress, tangent, status, diagnostics

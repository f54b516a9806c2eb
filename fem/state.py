"""A displacement with its material response: the states Newton and the step controller see.

:func:`evaluate_state` evaluates a material at a displacement and the residual norms of
:mod:`fem.newton` (the Euclidean ``‖R_free‖`` [N/m], its reference and the stress-equivalent
residual [Pa]); :func:`form_tangent` forms the tangent of the material's last evaluation
where a stiffness is assembled from it; :func:`assemble_stiffness` assembles it, optionally
corrected by the per-point secant (:func:`secant_corrected`). Nothing here commits.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from fem.material import check_response, forms_tangent_later

__all__ = ["State", "material_response", "evaluate_state", "form_tangent",
           "secant_corrected", "assemble_stiffness", "SECANT_MIN_STRAIN"]


@dataclass
class State:
    """A displacement with its material response and residual (not committed)."""

    u: np.ndarray
    strain: np.ndarray
    stress: np.ndarray
    tangent: np.ndarray
    status: np.ndarray
    diagnostics: dict
    internal_force: np.ndarray
    residual_norm: float
    reference_norm: float
    stress_residual: float  # sqrt(R_fᵀ M_ff⁻¹ R_f / Ω) [Pa], Problem.stress_residual
    t_material: float
    finite: bool
    tangent_formed: bool = True  # False: ``tangent`` is NaN, see form_tangent


def material_response(material, strain: np.ndarray, tangent: bool = True):
    """The checked response of ``material`` at ``strain`` (ngp, 3), which need not be
    compatible: ``(stress, tangent, status, diagnostics, later)``; ``tangent=False`` asks a
    material with ``form_tangent`` for its stress only (``later`` True: its tangent is
    whatever came back, never to be assembled)."""
    later = not tangent and forms_tangent_later(material)
    response = material.evaluate(strain, tangent=False) if later else material.evaluate(strain)
    return (*check_response(response, strain.shape[0]), later)


def evaluate_state(problem, material, u: np.ndarray, tangent: bool = True) -> State:
    """Evaluate the material at ``u`` and the residual norms (no side effect on commits).

    ``tangent=False``: residual only, for a material with ``form_tangent``
    (:mod:`fem.material`); the state's tangent is then NaN until :func:`form_tangent`.
    Any other material is evaluated with its tangent (the keyword is ignored).
    """
    asm = problem.assembler
    strain = asm.strain(u)
    t0 = time.perf_counter()
    stress, tangent, status, diagnostics, later = material_response(material, strain, tangent)
    t_material = time.perf_counter() - t0
    finite = bool(np.all(np.isfinite(stress)) and (later or np.all(np.isfinite(tangent))))
    f_int = asm.internal_force(np.where(np.isfinite(stress), stress, 0.0))
    r = f_int - problem.external_force
    r_norm = float(np.linalg.norm(r[problem.free_dofs]))
    ref = float(np.sqrt(np.sum(problem.external_force[problem.free_dofs] ** 2)
                        + np.sum(r[problem.dirichlet_dofs] ** 2)))
    if later:
        tangent = np.full_like(tangent, np.nan)  # whatever came back: never assembled
    s_norm = problem.stress_residual(r) if np.isfinite(r_norm) else float("nan")
    return State(u, strain, stress, tangent, status, diagnostics, f_int, r_norm, ref, s_norm,
                 t_material, finite and np.isfinite(r_norm), tangent_formed=not later)


def form_tangent(material, state: State) -> float:
    """Form the tangent of ``state``, the material's *last* evaluation, in place (nothing
    if it has one): ``tangent``, ``status`` (a Gauss point whose tangent failed gets its
    nonzero code), ``finite`` and ``diagnostics`` (the tangent's cost added) are updated.
    Returns the seconds it took."""
    if state.tangent_formed:
        return 0.0
    t0 = time.perf_counter()
    tangent, status, diagnostics = material.form_tangent()
    seconds = time.perf_counter() - t0
    n = state.stress.shape[0]
    _, tangent, status, diagnostics = check_response(
        (state.stress, tangent, status, diagnostics), n)
    state.tangent = tangent
    state.status = np.where(np.asarray(state.status) != 0, state.status, status)
    state.diagnostics = {**state.diagnostics, **diagnostics}
    state.finite = bool(state.finite and np.all(np.isfinite(tangent)))
    state.t_material += seconds
    state.tangent_formed = True
    return seconds


SECANT_MIN_STRAIN = 1e-12  # a point whose strain moved less than this keeps its tangent


def secant_corrected(tangent: np.ndarray, strain: np.ndarray, stress: np.ndarray,
                     strain_ref: np.ndarray, stress_ref: np.ndarray) -> np.ndarray:
    """Per Gauss point, the rank-1 (Broyden) correction of ``tangent`` (ngp, 3, 3) that makes
    it reproduce the secant from a reference: ``C' = C + (Δσ − C Δε) Δεᵀ / (ΔεᵀΔε)``, with
    ``Δε = strain − strain_ref`` and ``Δσ = stress − stress_ref`` (Voigt, engineering
    shear). ``C' Δε = Δσ`` exactly and ``C' v = C v`` for every ``v ⟂ Δε``: the tangent
    keeps what it knows across the path and sees, along the path, what the material did
    over it — a jump, or a softening the tangent is blind to. Points whose strain moved by
    less than SECANT_MIN_STRAIN keep ``C``."""
    d_eps = strain - strain_ref
    d_sig = stress - stress_ref
    norm2 = np.einsum("ga,ga->g", d_eps, d_eps)
    miss = d_sig - np.einsum("gab,gb->ga", tangent, d_eps)
    use = norm2 > SECANT_MIN_STRAIN ** 2
    scale = np.where(use, 1.0 / np.where(use, norm2, 1.0), 0.0)
    return tangent + np.einsum("ga,gb->gab", miss * scale[:, None], d_eps)


def assemble_stiffness(problem, state: State, reference: State | None = None):
    """The FE stiffness of a state's tangent (secant-corrected towards ``reference`` when
    given, :func:`secant_corrected`); refuses a tangent that was never formed."""
    if not state.tangent_formed:
        raise RuntimeError("Newton: assembling a stiffness from a tangent that was not "
                           "formed (an evaluation with tangent=False)")
    tangent = state.tangent
    if reference is not None:
        tangent = secant_corrected(tangent, state.strain, state.stress, reference.strain,
                                   reference.stress)
    return problem.assembler.stiffness(tangent)

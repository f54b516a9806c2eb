"""Newton–Raphson for one load increment, with a reason code instead of a bool.

Residual ``R(u) = f_int(u) − f_ext`` on the free DOFs. Stated reference for the relative
tolerance: ``‖[f_ext on free DOFs, f_int − f_ext on constrained DOFs]‖₂`` at the current
iterate, i.e. the norm of the external plus reaction forces (nonzero whenever anything
loads the body, including a pre-stressed specimen at rest).

Convergence, checked once the prescribed displacements are imposed (after the first
correction, or at once if they do not change):
``‖R_free‖ ≤ atol`` → CONVERGED_ATOL; ``‖R_free‖ ≤ rtol · reference`` → CONVERGED_RTOL;
``‖δu_free‖ ≤ stol · ‖u_free‖`` *and* ``‖R_free‖ ≤ stol_rtol · reference`` →
CONVERGED_STOL. (A step test alone says only that the iterates stopped moving — which an
iteration stalled on a jumping material response also does — and measured against the
whole ``‖u‖`` it is met by any small correction once the prescribed platen displacement
dominates; so it needs the free DOFs and a residual bound of its own.) Divergence:
non-finite residual or material response → DIVERGED_NAN; a Gauss point with nonzero
status → DIVERGED_MATERIAL_FAILURE; singular or non-finite linear solve →
DIVERGED_LINEAR_SOLVE (see below); no sufficient decrease in the backtracking line search
→ DIVERGED_LINE_SEARCH; with ``stagnation_iterations = w > 0``, the lowest residual of the
last w iterates not below ``STAGNATION_DECREASE`` × the lowest before them →
DIVERGED_STAGNATION; the rate test below → DIVERGED_RATE; ``max_iterations`` corrections
without convergence →
DIVERGED_MAX_IT. Nothing here commits the material; the caller does that. Whatever the
reason, the result carries the iterate with the lowest residual (``best``) and the trail
of iterates, for a step controller that accepts a step at a measured floor
(:mod:`fem.stepping`); the ACCEPTED_* reasons are given there, never here.

Units (``stress_tol`` [Pa]): besides the Euclidean nodal norm ``‖R_free‖`` [N/m] and its
ratio to the reference, every state carries its stress-equivalent residual
``sqrt(R_fᵀ M_ff⁻¹ R_f / Ω)`` [Pa] (:meth:`fem.problem.Problem.stress_residual`, ``M = ∫BᵀB
dΩ``): the RMS of the smallest compatible stress field whose nodal forces are the
out-of-balance. It does not depend on the mesh (the same Gauss-point stress noise gives
the same figure on any refinement, where the relative residual grows as 1/√h), so a
tolerance in it can be stated against σ3 and against the REV noise at a point.
``‖R‖_σ ≤ stress_tol`` → CONVERGED_STRESS.

The rate test (``rate_window = w > 0``): with ``b_k`` the lowest residual up to iterate k,
Newton stops with DIVERGED_RATE when ``(b_k / b_{k−w})^(1/w) ≥ rate_stop`` (0.98 by
default: less than 15 % gained over 8 iterates) — a sequence that still contracts,
however slowly (a tangent blind to the REV's softening converges linearly at 0.7–0.95
per iterate), goes on to the budget; one that cycles or creeps stops.

The divergence test (``divergence_factor = d > 0``, PETSc's ``divtol``): Newton stops with
DIVERGED_DTOL as soon as ‖R_free‖ exceeds ``d`` × its first value with the prescribed
displacements imposed — an attempt thrown off by a bond avalanche (a REV jumping to a
branch far from the path) is cut at once instead of creeping back for a whole rate window.

Secant corrections of the tangent (``secant``): ``"increment"`` corrects every Gauss
point's tangent by the rank-1 (Broyden) update that makes it reproduce the secant from the
committed state to the iterate, ``"iterate"`` the secant from the previous iterate
(:func:`secant_corrected`); ``"none"`` (the default) assembles the tangent as it is. They
cost no evaluation. Measured (``cases/README.md``): on a smooth softening law seen through
its elastic tangent they cut the iterations 2–4×; on the REV specimen both are worse than
none (the REV's secants carry its avalanches).

Regularisation (``viscous = η K0``, a sparse matrix): Newton then solves
``R(u) + η K0 (u − u_start) = 0`` with the tangent ``K + η K0`` — a macro viscous force
that pulls the iterate towards the committed displacement. Convergence and line search use
that regularised residual; ``State.residual_norm`` and the rows' ``residual_norm`` stay the
true out-of-balance force ``‖R_free‖`` (the rows add ``regularized_residual_norm``).

Tangents (``tangent_every = K``): full Newton (K = 1, the default) assembles the stiffness
from the tangent of every iterate; modified Newton re-forms it at the iterates
k = 0, K, 2K, ... of the solve (K > 1) or only at k = 0 (K = 0) and reuses the last one
in between — never across solves: each attempt of a step starts with a fresh tangent, so
nothing of it outlives the step (or a checkpoint). A material with ``form_tangent``
(:mod:`fem.material`: the REVs) is evaluated without its tangent everywhere here, and
the tangent of an iterate is formed (:func:`form_tangent`) only where a stiffness is
assembled from it: line-search trials that are not taken, the last iterate and the
iterates that reuse a stiffness cost no tangent. A tangent that cannot be formed is a
material failure of that iterate. A material without ``form_tangent`` is evaluated with
its tangent as always. The rows say where one was formed (``tangent_formed``).

Anderson acceleration (``anderson = m > 0``): every correction after the one that imposes
the prescribed displacements is mixed with the last m corrections and iterates
(:class:`_Anderson`, type II: the least-squares combination of the past corrections that
best cancels the current one), for a tangent that is systematically off — a damaged
REV's, a reused one of modified Newton — where plain Newton converges only linearly. It
costs no material evaluation (a small least-squares problem on the free DOFs); a mixed
correction that is not finite or is over ANDERSON_GROWTH times the plain one falls back
to the plain one. ``anderson = 0`` (the default) leaves every bit of the plain path.

Singular tangent (e.g. every REV of a region broken, a zero-stiffness law): SuperLU's
"exactly singular" error, a non-finite solution, or a solution whose linear residual
``‖A·x − b‖ > LINEAR_RESIDUAL_TOL · ‖b‖`` (a numerically singular matrix: the factors
are garbage) all give DIVERGED_LINEAR_SOLVE, which the step controller treats like any
divergence (a cut, then a clean stop at the minimum increment with that reason). There
is no fallback tangent: a wrong tangent would only hide the failure. An indefinite but
regular tangent is *not* an error (a softening law is indefinite past its peak); whether
Newton converges with it decides.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Callable

import numpy as np
import scipy.sparse.linalg as spla
from skfem import condense

from fem.material import check_response, forms_tangent_later

__all__ = ["Reason", "NewtonOptions", "NewtonResult", "newton_solve", "evaluate_state",
           "form_tangent", "linear_solve"]


class Reason(IntEnum):
    """PETSc-SNES-like reason: 0 still iterating, 2–4 converged at the stated tolerance,
    10–12 committed without convergence under an explicit criterion (given by the step
    controller, :mod:`fem.stepping`), negative diverged."""

    ITERATING = 0
    CONVERGED_ATOL = 2
    CONVERGED_RTOL = 3
    CONVERGED_STOL = 4
    CONVERGED_STRESS = 5  # the stress-equivalent residual met stress_tol [Pa]
    ACCEPTED_AT_FLOOR = 10  # best iterate at or below a measured residual floor, under a cap
    ACCEPTED_CARRIED = 11  # best iterate under a cap, its out-of-balance carried on
    ACCEPTED_REGULARIZED = 12  # converged on the viscous-regularised residual (η > 0)
    ACCEPTED_CERTIFIED = 13  # stopped converging, repeatable, a bracketed jump explains it
    DIVERGED_LINEAR_SOLVE = -3
    DIVERGED_NAN = -4
    DIVERGED_MAX_IT = -5
    DIVERGED_LINE_SEARCH = -6
    DIVERGED_STAGNATION = -7
    DIVERGED_RATE = -8  # the best residual's contraction over rate_window ≥ rate_stop
    DIVERGED_DTOL = -9  # the residual rose above divergence_factor × the attempt's first
    DIVERGED_MATERIAL_FAILURE = -10
    DIVERGED_ABOVE_CAP = -11  # regularised solve converged, true residual above the cap

    @property
    def converged(self) -> bool:
        """Strictly converged: the residual met atol, rtol or (stol and stol_rtol)."""
        return 0 < self < 10

    @property
    def accepted(self) -> bool:
        """Committed short of convergence, under one of the ACCEPTED_* criteria."""
        return self >= 10

    @property
    def committed(self) -> bool:
        """Converged or accepted: the step controller commits the state."""
        return self > 0


STAGNATION_DECREASE = 0.99  # a new best residual must be below this × the previous best
SECANTS = ("none", "increment", "iterate")
ANDERSON_MAX = 10  # the deepest Anderson history accepted
ANDERSON_GROWTH = 10.0  # a mixed correction longer than this × the plain one is not used


class _Anderson:
    """Anderson acceleration (type II, mixing 1) of the fixed-point map u ↦ u + δu(u), δu
    the Newton correction, on the free DOFs: with the last m pairs (u_i, f_i = δu_i),
    γ = argmin ‖f_k − ΔF γ‖₂ and the correction used is f_k − (ΔU + ΔF) γ (Walker & Ni
    2011). A tangent off by a factor (a damaged REV's, a reused one) leaves plain Newton
    converging linearly; the mixing recovers the missing part from the corrections seen.
    Safeguard: a mixed correction that is not finite or longer than ANDERSON_GROWTH × the
    plain one is replaced by the plain one and the history restarts."""

    def __init__(self, depth: int):
        self.depth = int(depth)
        self.u: list = []
        self.f: list = []

    def correction(self, u: np.ndarray, f: np.ndarray) -> np.ndarray:
        mixed = f
        if self.u:
            dU = np.column_stack([b - a for a, b in zip(self.u, self.u[1:] + [u])])
            dF = np.column_stack([b - a for a, b in zip(self.f, self.f[1:] + [f])])
            gamma = np.linalg.lstsq(dF, f, rcond=1e-10)[0]
            mixed = f - (dU + dF) @ gamma
            if not (np.all(np.isfinite(mixed))
                    and np.linalg.norm(mixed) <= ANDERSON_GROWTH * np.linalg.norm(f)):
                mixed = f
                self.u, self.f = [], []
        # m differences need m + 1 pairs: the current one and the m before it
        self.u = (self.u + [u.copy()])[-self.depth:]
        self.f = (self.f + [f.copy()])[-self.depth:]
        return mixed


@dataclass(frozen=True)
class NewtonOptions:
    atol: float = 1e-10  # absolute tolerance on ‖R_free‖ [N/m]
    rtol: float = 1e-8  # tolerance relative to the stated reference [-]
    stol: float = 0.0  # step tolerance ‖δu_free‖ ≤ stol·‖u_free‖ [-]; 0 disables it
    max_iterations: int = 20  # corrections per increment
    line_search: bool = False  # backtracking on ‖R_free‖ (halving)
    line_search_max_halvings: int = 6
    stol_rtol: float = 1e-6  # CONVERGED_STOL also needs ‖R_free‖ ≤ stol_rtol·reference [-]
    stagnation_iterations: int = 0  # w > 0: stop when w iterates bring no new best; 0 = off
    tangent_every: int = 1  # 1 full Newton; K > 1 re-form every K iterates; 0 only at k = 0
    anderson: int = 0  # m > 0: Anderson-mix each correction with the last m; 0 = off
    stress_tol: float = 0.0  # converged when the stress-equivalent residual ≤ this [Pa]; 0 off
    rate_window: int = 0  # w > 0: stop when the best residual contracts by ≥ rate_stop per
    # iterate over the last w iterates (it stopped converging); 0 = off
    rate_stop: float = 0.98  # the contraction factor per iterate that counts as stopped [-]
    secant: str = "none"  # per-point rank-1 secant correction of the tangent (module doc)
    divergence_factor: float = 0.0  # d > 0: stop when the residual exceeds d × the first
    # residual with u_D imposed (DIVERGED_DTOL); 0 = off

    def __post_init__(self):
        for name in ("atol", "rtol", "stol", "stol_rtol"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} = {value!r} is outside the valid range [0, inf)")
        if not (np.isfinite(self.stress_tol) and self.stress_tol >= 0):
            raise ValueError(f"stress_tol = {self.stress_tol!r} is outside the valid range "
                             f"[0, inf) Pa")
        if self.atol == 0 and self.rtol == 0 and self.stress_tol == 0 and \
                (self.stol == 0 or self.stol_rtol == 0):
            raise ValueError("atol, rtol, stress_tol and stol (or stol_rtol) are all 0: "
                             "Newton could never converge")
        if isinstance(self.rate_window, bool) or int(self.rate_window) != self.rate_window \
                or self.rate_window < 0:
            raise ValueError(f"rate_window = {self.rate_window!r} must be an integer >= 0 "
                             f"(0 = off)")
        if not (self.divergence_factor == 0 or
                (self.divergence_factor > 1 and np.isfinite(self.divergence_factor))):
            raise ValueError(f"divergence_factor = {self.divergence_factor!r} is outside the "
                             f"valid range: 0 (off) or (1, inf)")
        if not (0 < self.rate_stop <= 1):
            raise ValueError(f"rate_stop = {self.rate_stop!r} is outside the valid range (0, 1]")
        if self.secant not in SECANTS:
            raise ValueError(f"secant = {self.secant!r} is not one of {SECANTS}")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 1:
            raise ValueError(f"max_iterations = {self.max_iterations!r} must be an integer >= 1")
        if int(self.line_search_max_halvings) != self.line_search_max_halvings or \
                self.line_search_max_halvings < 1:
            raise ValueError(
                f"line_search_max_halvings = {self.line_search_max_halvings!r} must be an integer >= 1"
            )
        if int(self.stagnation_iterations) != self.stagnation_iterations or \
                self.stagnation_iterations < 0:
            raise ValueError(f"stagnation_iterations = {self.stagnation_iterations!r} must be "
                             f"an integer >= 0 (0 = off)")
        if isinstance(self.tangent_every, bool) or \
                int(self.tangent_every) != self.tangent_every or self.tangent_every < 0:
            raise ValueError(f"tangent_every = {self.tangent_every!r} must be an integer >= 0 "
                             f"(1 = full Newton, K > 1 = every K iterations, 0 = once per "
                             f"solve)")
        if not isinstance(self.anderson, (int, np.integer)) or isinstance(self.anderson, bool) \
                or not 0 <= self.anderson <= ANDERSON_MAX:
            raise ValueError(f"anderson = {self.anderson!r} is out of range: valid is an "
                             f"integer in [0, {ANDERSON_MAX}] (0 = off)")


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


def _stiffness(problem, state: State, reference: State | None = None):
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


@dataclass
class NewtonResult:
    reason: Reason
    state: State  # the last evaluated iterate (the solution if converged)
    iterations: int  # corrections applied
    history: list = field(default_factory=list)  # one dict per row, see newton_solve
    best: State | None = None  # lowest ‖R_free‖ among the candidates (see newton_solve)
    trail: list = field(default_factory=list)  # (u, ‖R_free‖) of every candidate, in order
    evaluations: int = 0  # material evaluations (line-search trials included)
    tangents: int = 0  # iterates whose tangent was formed and assembled
    merits: list = field(default_factory=list)  # the residuals the rate test saw, in order
    # (every iterate with the prescribed displacements imposed)

    @property
    def converged(self) -> bool:
        return self.reason.converged


def _stopped_converging(merits: list, window: int, stop: float) -> bool:
    """The rate test: over the last ``window`` iterates the lowest residual so far fell by
    less than ``stop`` per iterate, ``(b_k / b_{k−w})^(1/w) ≥ stop`` with ``b`` the running
    minimum — a sequence that still contracts (linearly, from an approximate tangent) goes
    on; one that cycles or creeps stops."""
    if len(merits) <= window:
        return False
    best = np.minimum.accumulate(np.asarray(merits, dtype=np.float64))
    old, new = best[-1 - window], best[-1]
    if not (old > 0):
        return False
    return bool((new / old) ** (1.0 / window) >= stop)


LINEAR_RESIDUAL_TOL = 1e-6  # relative residual of the linear solve beyond which K is singular


def linear_solve(K, rhs, x, dofs):
    """Solve ``K x = rhs`` for the DOFs not in ``dofs``, ``x[dofs]`` prescribed.

    ``K`` sparse (n, n), ``rhs`` (n,), ``x`` (n,) holding the prescribed values, ``dofs``
    the constrained indices. Returns the full (n,) solution, or ``None`` when the system is
    singular: SuperLU's error, a non-finite solution, or a linear residual above
    ``LINEAR_RESIDUAL_TOL`` relative to the right-hand side.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("error", spla.MatrixRankWarning)
        try:
            A, b, x_full, free = condense(K, rhs, x=x, D=dofs)
            x_full = x_full.copy()
            # FE matrices have a symmetric pattern even when C is not: order on A + Aᵀ
            x_free = spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A").solve(b)
        except (RuntimeError, spla.MatrixRankWarning, ValueError):
            return None
    if not np.all(np.isfinite(x_free)):
        return None
    b_norm = float(np.linalg.norm(b))
    if b_norm > 0 and np.linalg.norm(A @ x_free - b) > LINEAR_RESIDUAL_TOL * b_norm:
        return None  # numerically singular: the factors do not solve the system
    x_full[free] = x_free
    return x_full if np.all(np.isfinite(x_full)) else None




def newton_solve(problem, material, u_start: np.ndarray, load: float,
                 options: NewtonOptions = NewtonOptions(),
                 on_iteration: Callable[[dict], None] | None = None,
                 viscous=None, guess: np.ndarray | None = None) -> NewtonResult:
    """Solve ``R(u) = 0`` with ``u_D = problem.dirichlet_values(load)``, from ``u_start``.

    ``u_start`` is the committed displacement; the first correction imposes the change of
    prescribed displacement through the tangent at ``u_start`` (a consistent predictor).
    One row per iterate ``k`` is passed to ``on_iteration`` and kept in ``history``:
    ``iteration`` k, ``residual_norm`` ‖R_free(u_k)‖ [N/m], ``relative_residual``
    (÷ reference), ``increment_norm`` ‖δu_k‖ [m] of the correction computed at u_k (NaN
    for the last row), ``t_material`` [s] (material evaluations at u_k, line search
    included, and the forming of its tangent), ``t_assembly_solve`` [s] and
    ``tangent_formed`` (whether the stiffness of the correction at u_k was assembled from
    u_k's tangent; False where it was reused, ``options.tangent_every``, and in the last
    row); with ``viscous``, also ``regularized_residual_norm`` [N/m].

    ``viscous``: None, or a sparse (n_dofs, n_dofs) matrix η K0 [N/m²] (see the module
    docstring). Candidates for ``best`` and ``trail``: every evaluated state (line-search
    trials included) whose prescribed displacements are imposed and whose response is
    finite with every status 0.

    ``guess``: None, or a first iterate (n_dofs,) with the prescribed displacements
    ``u_D`` already imposed (the step controller's extrapolation of the path,
    :mod:`fem.stepping`, ``predictor = "extrapolate"``); Newton then starts there instead
    of at ``u_start`` with the tangent predictor. A guess whose response is not finite, or
    has a failed Gauss point, is dropped for the tangent predictor (one more evaluation).
    """
    dofs = problem.dirichlet_dofs
    free = problem.free_dofs
    u_D = problem.dirichlet_values(load)
    u_ref = np.array(u_start, dtype=np.float64)
    evaluations = 0
    start_state = state = None
    if guess is None or options.secant == "increment":
        start_state = evaluate_state(problem, material, u_ref.copy(), tangent=False)
        evaluations += 1
    if guess is not None:
        guess = np.array(guess, dtype=np.float64)
        if guess.shape != u_ref.shape or not np.array_equal(guess[dofs], u_D):
            raise ValueError("guess must be a (n_dofs,) displacement with u_D imposed")
        state = evaluate_state(problem, material, guess, tangent=False)
        evaluations += 1
        if not (state.finite and np.all(state.status == 0)):
            # the extrapolation left the material's range: the tangent predictor instead,
            # from u_start evaluated again (the material's last evaluation must be it)
            state = None
            start_state = evaluate_state(problem, material, u_ref.copy(), tangent=False)
            evaluations += 1
    if state is None:
        state = start_state
    previous_state = None  # the references of options.secant: start_state, previous_state
    tangents = 0
    stiffness = None  # the last assembled (regularised) stiffness, reused between formings
    every = options.tangent_every
    anderson = _Anderson(options.anderson) if options.anderson else None
    history: list[dict] = []
    du_D = u_D - state.u[dofs]
    prescribed_done = not np.any(du_D)
    t_material = state.t_material
    previous_step = np.inf
    best: list = [None]
    trail: list = []
    merits: list = []

    def solved_residual(s):
        """The residual Newton drives to zero (n_dofs,): R, plus the viscous force."""
        r = s.internal_force - problem.external_force
        return r if viscous is None else r + viscous @ (s.u - u_ref)

    def merit(s) -> float:
        if viscous is None:
            return s.residual_norm
        return float(np.linalg.norm(solved_residual(s)[free]))

    def candidate(s):
        if s.finite and np.all(s.status == 0):
            trail.append((s.u, s.residual_norm))
            if best[0] is None or s.residual_norm < best[0].residual_norm:
                best[0] = s

    def finish(reason, k):
        return NewtonResult(reason, state, k, history, best[0], trail, evaluations, tangents,
                            list(merits))

    def row(k, inc, t_solve, formed=False):
        rec = {"iteration": k, "residual_norm": state.residual_norm,
               "relative_residual": state.residual_norm / state.reference_norm
               if state.reference_norm > 0 else np.nan,
               "stress_residual": state.stress_residual,
               "increment_norm": inc, "t_material": t_material, "t_assembly_solve": t_solve,
               "tangent_formed": bool(formed)}
        if viscous is not None:
            rec["regularized_residual_norm"] = merit(state)
        history.append(rec)
        if on_iteration is not None:
            on_iteration(rec)

    if prescribed_done:
        candidate(state)
    for k in range(options.max_iterations + 1):
        reason = Reason.ITERATING
        r_k = merit(state)
        if prescribed_done:
            merits.append(r_k)
        w = options.stagnation_iterations
        rw = options.rate_window
        if np.any(state.status != 0):
            reason = Reason.DIVERGED_MATERIAL_FAILURE
        elif not state.finite:
            reason = Reason.DIVERGED_NAN
        elif prescribed_done:
            if r_k <= options.atol:
                reason = Reason.CONVERGED_ATOL
            elif r_k <= options.rtol * state.reference_norm:
                reason = Reason.CONVERGED_RTOL
            elif options.stress_tol > 0 and state.stress_residual <= options.stress_tol:
                reason = Reason.CONVERGED_STRESS
            elif k >= 2 and previous_step <= options.stol * np.linalg.norm(state.u[free]) \
                    and r_k <= options.stol_rtol * state.reference_norm:
                reason = Reason.CONVERGED_STOL
            elif w and len(merits) > w and \
                    min(merits[-w:]) > STAGNATION_DECREASE * min(merits[:-w]):
                reason = Reason.DIVERGED_STAGNATION
            elif rw and _stopped_converging(merits, rw, options.rate_stop):
                reason = Reason.DIVERGED_RATE
            elif options.divergence_factor and r_k > options.divergence_factor * merits[0]:
                reason = Reason.DIVERGED_DTOL
        if reason == Reason.ITERATING and k == options.max_iterations:
            reason = Reason.DIVERGED_MAX_IT
        if reason != Reason.ITERATING:
            row(k, np.nan, 0.0)
            return finish(reason, k)

        formed = stiffness is None or (every > 0 and k % every == 0)
        if formed:
            t_material += form_tangent(material, state)  # `state` is the last evaluation
            tangents += 1
            reason = Reason.DIVERGED_MATERIAL_FAILURE if np.any(state.status != 0) else \
                Reason.DIVERGED_NAN if not state.finite else Reason.ITERATING
            if reason != Reason.ITERATING:
                row(k, np.nan, 0.0, formed)
                return finish(reason, k)
        t0 = time.perf_counter()
        rhs = -(state.internal_force - problem.external_force)
        if formed:
            reference = start_state if options.secant == "increment" else \
                previous_state if options.secant == "iterate" else None
            stiffness = _stiffness(problem, state, reference)
            if viscous is not None:
                stiffness = stiffness + viscous
        if viscous is not None:
            rhs = -solved_residual(state)
        x = np.zeros(problem.assembler.n_dofs)
        x[dofs] = du_D if not prescribed_done else 0.0
        du = linear_solve(stiffness, rhs, x, dofs)
        t_solve = time.perf_counter() - t0
        if du is None:
            row(k, np.nan, t_solve, formed)
            return finish(Reason.DIVERGED_LINEAR_SOLVE, k)
        if anderson is not None and prescribed_done:  # not the correction imposing u_D
            du[free] = anderson.correction(state.u[free], du[free])
        step_norm = float(np.linalg.norm(du))
        row(k, step_norm, t_solve, formed)

        trial = evaluate_state(problem, material, state.u + du, tangent=False)
        evaluations += 1
        candidate(trial)
        t_material = trial.t_material
        if options.line_search and prescribed_done:
            alpha, accepted = 1.0, False
            for halving in range(options.line_search_max_halvings + 1):
                if trial.finite and np.all(trial.status == 0) and \
                        merit(trial) < (1.0 - 1e-4 * alpha) * r_k:
                    accepted = True
                    break
                if halving == options.line_search_max_halvings:
                    break
                alpha *= 0.5
                trial = evaluate_state(problem, material, state.u + alpha * du, tangent=False)
                evaluations += 1
                candidate(trial)
                t_material += trial.t_material
            if not accepted:
                state = trial
                row(k + 1, np.nan, 0.0)
                return finish(Reason.DIVERGED_LINE_SEARCH, k + 1)
            step_norm *= alpha
        previous_state, state = state, trial
        previous_step = step_norm
        prescribed_done = True
    raise AssertionError("unreachable")  # pragma: no cover

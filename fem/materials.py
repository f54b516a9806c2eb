"""Reference (analytic) materials implementing :class:`fem.material.MaterialPoints`.

Both laws carry a prescribed initial stress σ0 (e.g. −σ3·I), so a specimen prepared under
a confining pressure starts in equilibrium: stress ``σ0 + Δσ(ε)`` with ``ε`` the strain
measured from the prepared state. ``C`` is the plane-strain isotropic stiffness in Voigt
form (engineering shear).

- :class:`LinearElastic`: ``D = 0``.
- :class:`DeviatoricDamage`: a path-dependent softening law with its exact consistent
  tangent. The bulk response stays elastic (confinement is always carried) and a scalar
  damage D softens the shear stiffness:
  ``σ = σ0 + K tr(ε) m + (1 − D) 2μ P ε``, with ``m = (1, 1, 0)``, ``K = λ + 2μ/3`` and
  ``P ε = (e_xx, e_yy, e_xy)`` the in-plane deviator (3D, εzz = 0, e_xy = γ/2).
  Equivalent strain ``κ(ε) = |e| = sqrt(e_xx² + e_yy² + e_zz² + 2 e_xy²)``; history
  ``κ_h = max(κ0, max over the past of κ)``; damage
  ``D(κ_h) = 1 − exp(−((κ_h − κ0)/κ_f)²)`` for ``κ_h > κ0``, with ``1 − D`` floored at
  ``residual_stiffness``. The stress–strain curve is C¹ at the damage onset (D' = 0 there),
  hardens, peaks and softens. Since ∂κ/∂ε = Pε/κ, on loading (κ ≥ κ_h, κ > κ0) the
  consistent tangent is ``K m mᵀ + (1 − D) 2μ P − 2μ D'(κ) (Pε)(Pε)ᵀ / κ``; otherwise the
  secant ``K m mᵀ + (1 − D) 2μ P``. ``tangent = "elastic"`` returns C instead (for tests).
- :class:`StaircaseSoftening`: elasticity with a stress offset that drops by a known amount
  ``J`` each time the same equivalent strain κ crosses one of evenly spaced thresholds
  ``κ0, κ0 + Δκ, ...``: ``σ = σ0 + C ε + n(κ_h) J d``, ``d`` a unit Voigt direction,
  ``n(κ_h) = min(max_jumps, ⌊(κ_h − κ0)/Δκ⌋ + 1)`` for ``κ_h ≥ κ0`` (else 0). The
  response jumps by exactly ``J d`` (norm ``J``) at each threshold, irreversibly like damage,
  and is linear elastic in between, so its tangent is ``C`` everywhere but at the jumps —
  the analytic stand-in for the bond-breaking avalanches of a DEM REV. With the default
  ``d = (0.5, 1, 0)/√1.25`` (compressive stress lost, mostly along y) a specimen
  compressed along y softens in steps, and a jump *raises* the lateral stress σxx that
  equilibrium must bring back to −σ3: the lateral strain, hence κ, must shrink again,
  below the threshold just crossed. So past each threshold there is a window of loads
  where the discrete problem of a homogeneous specimen has no root (κ at the root without
  the jump is above the threshold, with it below) and Newton cycles across the jump, its
  residual stuck at the jump's, as it stalls on REVs; a jump of every Gauss point changes
  the residual by exactly ``J (∫Bᵀ d dΩ)_free``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fem.material import Status
from fem.options import check_options, option

__all__ = ["ElasticParams", "DamageParams", "StaircaseParams", "LinearElastic",
           "DeviatoricDamage", "StaircaseSoftening", "plane_strain_stiffness"]


#: a physical stiffness: 1 Pa (a gel is ~1 kPa) to 1e13 Pa; 5e-324 Pa was accepted and
#: stopped a run with DIVERGED_LINEAR_SOLVE
YOUNG_MODULUS = dict(low=1.0, high=1e13, unit="Pa")
POISSON_RATIO = dict(low=-1.0, high=0.5, low_open=True, high_open=True)
POSITIVE = dict(low=0.0, high=np.inf, low_open=True, high_open=True)


def libm_exp(x: np.ndarray) -> np.ndarray:
    """exp element by element through the C library: numpy's ``np.exp`` has its own
    float64 code on a CPU with AVX-512 (libm's elsewhere), which differs in the last bit
    for some x. With this, the same bits on every x86-64 CPU."""
    x = np.asarray(x, dtype=np.float64)
    return np.fromiter(map(math.exp, x.ravel()), np.float64, x.size).reshape(x.shape)


@dataclass(frozen=True)
class ElasticParams:
    """Isotropic linear elasticity in plane strain."""

    young_modulus: float = option(**YOUNG_MODULUS)  # E
    poisson_ratio: float = option(**POISSON_RATIO)  # ν [-]

    def __post_init__(self):
        check_options(self)

    @property
    def lame(self) -> tuple[float, float]:
        """(λ, μ) [Pa]."""
        E, nu = self.young_modulus, self.poisson_ratio
        return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


@dataclass(frozen=True)
class DamageParams:
    """Deviatoric damage with Gaussian-exponential softening (see the module docstring)."""

    young_modulus: float = option(**YOUNG_MODULUS)  # E
    poisson_ratio: float = option(**POISSON_RATIO)  # ν [-]
    # damage threshold of the deviatoric strain norm κ0 [-]
    kappa0: float = option(**POSITIVE)
    kappa_f: float = option(**POSITIVE)  # softening scale of the deviatoric strain norm κ_f [-]
    residual_stiffness: float = option(1e-3, low=0.0, high=1.0, high_open=True)  # 1 − D ≥ it
    # ΔD per step above which a smaller step is asked [-]
    max_damage_increment: float = option(1.0, low=0.0, high=1.0, low_open=True)
    tangent: str = "consistent"  # "consistent" | "secant" | "elastic"

    def __post_init__(self):
        check_options(self)
        if self.tangent not in ("consistent", "secant", "elastic"):
            raise ValueError(
                f"tangent = {self.tangent!r} is not one of 'consistent', 'secant', 'elastic'"
            )


@dataclass(frozen=True)
class StaircaseParams:
    """Elasticity whose stress offset drops by ``jump`` at evenly spaced thresholds of κ.

    κ is the norm of the 3D strain deviator (as :class:`DamageParams`); see the module
    docstring for the law.
    """

    young_modulus: float = option(**YOUNG_MODULUS)  # E
    poisson_ratio: float = option(**POISSON_RATIO)  # ν [-]
    kappa0: float = option(low=0.0, high=np.inf, high_open=True)  # first threshold of κ [-]
    kappa_step: float = option(**POSITIVE)  # spacing Δκ of the thresholds [-]
    jump: float = option(low=0.0, high=np.inf, high_open=True, unit="Pa")  # J, each jump's norm
    # number of thresholds; past the last one the law is elastic
    max_jumps: int = option(1_000_000, low=0, high=2**63 - 1)
    jump_direction: tuple = (0.5, 1.0, 0.0)  # d (Voigt stress), normalised here [-]

    def __post_init__(self):
        check_options(self)
        d = np.asarray(self.jump_direction, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.any(d):
            raise ValueError(f"jump_direction = {self.jump_direction!r} must be 3 finite "
                             f"numbers, not all 0")
        object.__setattr__(self, "jump_direction", tuple(float(x) for x in d / np.linalg.norm(d)))

    def threshold(self, n: int) -> float:
        """κ at which the n-th jump (n = 1, 2, ...) happens [-]."""
        return self.kappa0 + (n - 1) * self.kappa_step

    def jumps(self, kappa_h: np.ndarray) -> np.ndarray:
        """n(κ_h): the number of thresholds at or below the history κ_h, (n,) int."""
        kappa_h = np.asarray(kappa_h, dtype=np.float64)
        n = np.floor((kappa_h - self.kappa0) / self.kappa_step) + 1.0
        return np.where(kappa_h >= self.kappa0, np.clip(n, 0, self.max_jumps), 0).astype(np.int64)


def plane_strain_stiffness(young_modulus: float, poisson_ratio: float) -> np.ndarray:
    """(3, 3) Voigt stiffness [Pa] for (εxx, εyy, γxy) -> (σxx, σyy, σxy)."""
    lam, mu = ElasticParams(young_modulus, poisson_ratio).lame
    return np.array([[lam + 2 * mu, lam, 0.0], [lam, lam + 2 * mu, 0.0], [0.0, 0.0, mu]])


_M = np.array([1.0, 1.0, 0.0])
# ε (Voigt, engineering shear) -> in-plane deviator (e_xx, e_yy, e_xy) of the 3D strain
_DEVIATOR = np.array([[2.0, -1.0, 0.0], [-1.0, 2.0, 0.0], [0.0, 0.0, 1.5]]) / 3.0


def _initial_stress_array(n_points: int, initial_stress) -> np.ndarray:
    s0 = np.zeros((n_points, 3)) if initial_stress is None else np.asarray(initial_stress, float)
    s0 = np.broadcast_to(s0, (n_points, 3)).copy()
    if not np.all(np.isfinite(s0)):
        raise ValueError("initial_stress must be finite")
    return s0


def _deviator_norm(strain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(in-plane deviator (ngp, 3), κ = |3D strain deviator| (ngp,)) of Voigt strains."""
    volumetric = strain[:, 0] + strain[:, 1]
    dev = strain @ _DEVIATOR
    e_zz = -volumetric / 3.0
    return dev, np.sqrt(dev[:, 0] ** 2 + dev[:, 1] ** 2 + e_zz ** 2 + 2.0 * dev[:, 2] ** 2)


def _check_strain(strain: np.ndarray, n_points: int) -> np.ndarray:
    strain = np.asarray(strain, dtype=np.float64)
    if strain.shape != (n_points, 3):
        raise ValueError(f"strain has shape {strain.shape}, expected ({n_points}, 3)")
    return strain


class LinearElastic:
    """``σ = σ0 + C ε``; stateless apart from the prescribed initial stress.

    ``initial_stress``: (3,) or (n_points, 3) [Pa]; ``initial_sigma_zz``: scalar [Pa].
    """

    def __init__(self, params: ElasticParams, n_points: int, initial_stress=None,
                 initial_sigma_zz: float = 0.0):
        self.params = params
        self.n_points = int(n_points)
        self.stiffness = plane_strain_stiffness(params.young_modulus, params.poisson_ratio)
        self._stress0 = _initial_stress_array(self.n_points, initial_stress)
        self._sigma_zz0 = float(initial_sigma_zz)
        self.suggested_step_factor = 1.0

    def initial_stress(self) -> np.ndarray:
        return self._stress0.copy()

    def initial_tangent(self) -> np.ndarray:
        return np.broadcast_to(self.stiffness, (self.n_points, 3, 3)).copy()

    def evaluate(self, strain):
        strain = _check_strain(strain, self.n_points)
        lam, _ = self.params.lame
        stress = self._stress0 + strain @ self.stiffness
        tangent = np.broadcast_to(self.stiffness, (self.n_points, 3, 3)).copy()
        status = np.where(np.all(np.isfinite(strain), axis=1), Status.OK, Status.NOT_FINITE)
        sigma_zz = self._sigma_zz0 + lam * (strain[:, 0] + strain[:, 1])
        return stress, tangent, status.astype(np.int64), {"sigma_zz": sigma_zz}

    def commit(self) -> None:
        pass

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"initial_stress": self._stress0.copy()}

    def load_state_dict(self, state) -> None:
        self._stress0 = np.array(state["initial_stress"], dtype=np.float64)


class _KappaHistory:
    """Trial/commit of a history variable κ (n_points,) and the initial stress: the
    ``commit``/``state_dict``/``load_state_dict`` of the history-dependent laws below."""

    def commit(self) -> None:
        self._kappa_committed = self._kappa_trial.copy()

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"kappa": self._kappa_committed.copy(), "initial_stress": self._stress0.copy()}

    def load_state_dict(self, state) -> None:
        kappa = np.array(state["kappa"], dtype=np.float64)
        if kappa.shape != (self.n_points,):
            raise ValueError(f"kappa has shape {kappa.shape}, expected ({self.n_points},)")
        self._kappa_committed = kappa
        self._kappa_trial = kappa.copy()
        self._stress0 = np.array(state["initial_stress"], dtype=np.float64)


class DeviatoricDamage(_KappaHistory):
    """Strain-driven deviatoric damage with softening and its exact consistent tangent.

    State: the committed history variable ``kappa`` (n_points,) [-]. ``evaluate`` computes a
    trial state from it; ``commit`` adopts the trial. ``kappa0``: an optional (n_points,)
    threshold per point in place of ``params.kappa0`` (an imperfection, e.g. a weak zone).
    """

    def __init__(self, params: DamageParams, n_points: int, initial_stress=None,
                 initial_sigma_zz: float = 0.0, kappa0=None):
        self.params = params
        self.n_points = int(n_points)
        self.stiffness = plane_strain_stiffness(params.young_modulus, params.poisson_ratio)
        self._stress0 = _initial_stress_array(self.n_points, initial_stress)
        self._sigma_zz0 = float(initial_sigma_zz)
        self.kappa0 = np.full(self.n_points, params.kappa0) if kappa0 is None else \
            np.array(kappa0, dtype=np.float64)
        if self.kappa0.shape != (self.n_points,) or not np.all(np.isfinite(self.kappa0)) \
                or not np.all(self.kappa0 > 0):
            raise ValueError(f"kappa0 must be ({self.n_points},) finite values > 0")
        self._kappa_committed = self.kappa0.copy()
        self._kappa_trial = self._kappa_committed.copy()
        self.suggested_step_factor = 1.0

    def damage(self, kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """D(κ_h) and dD/dκ_h, both (n,) [-]."""
        p = self.params
        x = np.maximum(kappa - self.kappa0, 0.0) / p.kappa_f
        intact = libm_exp(-x * x)
        d_intact = -2.0 * x / p.kappa_f * intact
        floored = intact <= p.residual_stiffness
        intact = np.where(floored, p.residual_stiffness, intact)
        d_intact = np.where(floored, 0.0, d_intact)
        return 1.0 - intact, -d_intact

    def initial_stress(self) -> np.ndarray:
        return self._stress0.copy()

    def initial_tangent(self) -> np.ndarray:
        """C: the undamaged tangent (the ``damage`` of κ0 is 0) [Pa]."""
        return np.broadcast_to(self.stiffness, (self.n_points, 3, 3)).copy()

    def evaluate(self, strain):
        p = self.params
        strain = _check_strain(strain, self.n_points)
        finite = np.all(np.isfinite(strain), axis=1)
        strain = np.where(finite[:, None], strain, 0.0)
        lam, mu = ElasticParams(p.young_modulus, p.poisson_ratio).lame
        bulk = lam + 2.0 * mu / 3.0
        volumetric = strain[:, 0] + strain[:, 1]
        dev = strain @ _DEVIATOR  # (e_xx, e_yy, e_xy); _DEVIATOR is symmetric
        e_zz = -volumetric / 3.0
        kappa = np.sqrt(dev[:, 0] ** 2 + dev[:, 1] ** 2 + e_zz ** 2 + 2.0 * dev[:, 2] ** 2)
        loading = (kappa >= self._kappa_committed) & (kappa > self.kappa0)
        kappa_h = np.where(loading, kappa, self._kappa_committed)
        damage, d_damage = self.damage(kappa_h)
        intact = 1.0 - damage
        stress = self._stress0 + bulk * volumetric[:, None] * _M + (2.0 * mu * intact)[:, None] * dev
        if p.tangent == "elastic":
            tangent = np.broadcast_to(self.stiffness, (self.n_points, 3, 3)).copy()
        else:
            tangent = bulk * np.outer(_M, _M) + (2.0 * mu * intact)[:, None, None] * _DEVIATOR
            if p.tangent == "consistent":
                coef = np.where(loading, 2.0 * mu * d_damage / np.where(loading, kappa, 1.0), 0.0)
                tangent = tangent - coef[:, None, None] * np.einsum("gi,gj->gij", dev, dev)
        self._kappa_trial = kappa_h
        damage_committed, _ = self.damage(self._kappa_committed)
        growth = float(np.max(damage - damage_committed, initial=0.0))
        self.suggested_step_factor = (
            1.0 if growth <= p.max_damage_increment else max(0.1, p.max_damage_increment / growth)
        )
        sigma_zz = self._sigma_zz0 + bulk * volumetric + 2.0 * mu * intact * e_zz
        status = np.where(finite, Status.OK, Status.NOT_FINITE).astype(np.int64)
        diagnostics = {"damage": damage, "kappa": kappa_h, "sigma_zz": sigma_zz}
        return stress, tangent, status, diagnostics



class StaircaseSoftening(_KappaHistory):
    """``σ = σ0 + C ε + n(κ_h) J d``: stress jumps of a known size at κ thresholds.

    State: the committed history ``kappa`` (n_points,) [-]; ``evaluate`` takes
    ``κ_h = max(κ_committed, κ(ε))`` and ``commit`` adopts it, so a jump, once committed,
    stays (unloading below the threshold keeps it). The tangent is ``C`` (exact between the
    thresholds; a jump has no derivative to report). Diagnostics: ``jumps`` n, ``kappa``
    κ_h, ``sigma_zz``.
    """

    def __init__(self, params: StaircaseParams, n_points: int, initial_stress=None,
                 initial_sigma_zz: float = 0.0):
        self.params = params
        self.n_points = int(n_points)
        self.stiffness = plane_strain_stiffness(params.young_modulus, params.poisson_ratio)
        self._stress0 = _initial_stress_array(self.n_points, initial_stress)
        self._sigma_zz0 = float(initial_sigma_zz)
        self._offset = params.jump * np.array(params.jump_direction)  # J d [Pa]
        self._kappa_committed = np.zeros(self.n_points)
        self._kappa_trial = self._kappa_committed.copy()
        self.suggested_step_factor = 1.0

    def initial_stress(self) -> np.ndarray:
        return self._stress0.copy()

    def initial_tangent(self) -> np.ndarray:
        return np.broadcast_to(self.stiffness, (self.n_points, 3, 3)).copy()

    def evaluate(self, strain):
        strain = _check_strain(strain, self.n_points)
        finite = np.all(np.isfinite(strain), axis=1)
        strain = np.where(finite[:, None], strain, 0.0)
        lam, _ = ElasticParams(self.params.young_modulus, self.params.poisson_ratio).lame
        _, kappa = _deviator_norm(strain)
        kappa_h = np.maximum(self._kappa_committed, kappa)
        n = self.params.jumps(kappa_h)
        stress = self._stress0 + strain @ self.stiffness + n[:, None] * self._offset
        tangent = np.broadcast_to(self.stiffness, (self.n_points, 3, 3)).copy()
        self._kappa_trial = kappa_h
        sigma_zz = self._sigma_zz0 + lam * (strain[:, 0] + strain[:, 1])
        status = np.where(finite, Status.OK, Status.NOT_FINITE).astype(np.int64)
        return stress, tangent, status, {"jumps": n.astype(np.float64), "kappa": kappa_h,
                                         "sigma_zz": sigma_zz}


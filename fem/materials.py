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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fem.material import Status

__all__ = ["ElasticParams", "DamageParams", "LinearElastic", "DeviatoricDamage",
           "plane_strain_stiffness"]


def _check_range(name: str, value: float, lo: float, hi: float, lo_open=False, hi_open=False):
    ok_lo = value > lo if lo_open else value >= lo
    ok_hi = value < hi if hi_open else value <= hi
    if not (ok_lo and ok_hi and np.isfinite(value)):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"{name} = {value!r} is outside the valid range {lb}{lo}, {hi}{rb}")


@dataclass(frozen=True)
class ElasticParams:
    """Isotropic linear elasticity in plane strain."""

    young_modulus: float  # E [Pa]
    poisson_ratio: float  # ν [-]

    def __post_init__(self):
        _check_range("young_modulus", self.young_modulus, 0.0, np.inf, lo_open=True, hi_open=True)
        _check_range("poisson_ratio", self.poisson_ratio, -1.0, 0.5, lo_open=True, hi_open=True)

    @property
    def lame(self) -> tuple[float, float]:
        """(λ, μ) [Pa]."""
        E, nu = self.young_modulus, self.poisson_ratio
        return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


@dataclass(frozen=True)
class DamageParams:
    """Deviatoric damage with Gaussian-exponential softening (see the module docstring)."""

    young_modulus: float  # E [Pa]
    poisson_ratio: float  # ν [-]
    kappa0: float  # damage threshold of the deviatoric strain norm κ0 [-]
    kappa_f: float  # softening scale of the deviatoric strain norm κ_f [-]
    residual_stiffness: float = 1e-3  # floor of 1 − D [-]
    max_damage_increment: float = 1.0  # ΔD per step above which a smaller step is asked [-]
    tangent: str = "consistent"  # "consistent" | "secant" | "elastic"

    def __post_init__(self):
        ElasticParams(self.young_modulus, self.poisson_ratio)
        _check_range("kappa0", self.kappa0, 0.0, np.inf, lo_open=True, hi_open=True)
        _check_range("kappa_f", self.kappa_f, 0.0, np.inf, lo_open=True, hi_open=True)
        _check_range("residual_stiffness", self.residual_stiffness, 0.0, 1.0, hi_open=True)
        _check_range("max_damage_increment", self.max_damage_increment, 0.0, 1.0, lo_open=True)
        if self.tangent not in ("consistent", "secant", "elastic"):
            raise ValueError(
                f"tangent = {self.tangent!r} is not one of 'consistent', 'secant', 'elastic'"
            )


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


class DeviatoricDamage:
    """Strain-driven deviatoric damage with softening and its exact consistent tangent.

    State: the committed history variable ``kappa`` (n_points,) [-]. ``evaluate`` computes a
    trial state from it; ``commit`` adopts the trial.
    """

    def __init__(self, params: DamageParams, n_points: int, initial_stress=None,
                 initial_sigma_zz: float = 0.0):
        self.params = params
        self.n_points = int(n_points)
        self.stiffness = plane_strain_stiffness(params.young_modulus, params.poisson_ratio)
        self._stress0 = _initial_stress_array(self.n_points, initial_stress)
        self._sigma_zz0 = float(initial_sigma_zz)
        self._kappa_committed = np.full(self.n_points, params.kappa0)
        self._kappa_trial = self._kappa_committed.copy()
        self.suggested_step_factor = 1.0

    def damage(self, kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """D(κ_h) and dD/dκ_h, both (n,) [-]."""
        p = self.params
        x = np.maximum(kappa - p.kappa0, 0.0) / p.kappa_f
        intact = np.exp(-x * x)
        d_intact = -2.0 * x / p.kappa_f * intact
        floored = intact <= p.residual_stiffness
        intact = np.where(floored, p.residual_stiffness, intact)
        d_intact = np.where(floored, 0.0, d_intact)
        return 1.0 - intact, -d_intact

    def initial_stress(self) -> np.ndarray:
        return self._stress0.copy()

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
        loading = (kappa >= self._kappa_committed) & (kappa > p.kappa0)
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

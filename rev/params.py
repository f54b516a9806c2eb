"""Run-constant parameters of an REV scene, as frozen dataclasses in SI units.

Every field is range-checked in ``__post_init__``; a bad value raises a ``ValueError``
that names the parameter, its value and the valid range. Numba kernels never see these
objects: :mod:`rev.engine` unpacks them into floats and arrays.

Defaults are the paper's Table 1 with one unit corrected (README.md, "Units of the default
scene"): the paper's "10 kN/m" cannot carry σ3 = 20 MPa with 250–350 µm spheres (the overlap would exceed a
diameter); 10 kN/mm = 1e7 N/m gives overlaps ~1e-3 of a diameter and a bond strength
Kn·δn0 ≈ 3.5 σ3·d², the regime of the paper's curves.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, asdict


def _check(name: str, value, ok: bool, valid: str) -> None:
    if not ok:
        raise ValueError(f"{name} = {value!r} is out of range: valid is {valid}")


def _finite(name: str, value) -> None:
    try:
        good = math.isfinite(float(value))
    except (TypeError, ValueError):
        good = False
    _check(name, value, good, "a finite number")


class _Params:
    """Mixin: dict round trip (for case files and cache keys)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = ""):
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            prefix = f"{where}." if where else ""
            raise ValueError(
                f"unknown key(s) {', '.join(prefix + u for u in unknown)}: valid keys are "
                f"{', '.join(sorted(names))}"
            )
        return cls(**data)


@dataclass(frozen=True)
class ParticleParams(_Params):
    """The spheres of an REV."""

    n_particles: int = 1000        # number of spheres [-]
    radius_min: float = 250e-6     # a_min [m]
    radius_max: float = 350e-6     # a_max [m]
    density: float = 2700.0        # ρ [kg/m³]

    def __post_init__(self):
        _check("n_particles", self.n_particles,
               isinstance(self.n_particles, int) and self.n_particles >= 2, "an integer >= 2")
        for name in ("radius_min", "radius_max", "density"):
            _finite(name, getattr(self, name))
        _check("radius_min", self.radius_min, self.radius_min > 0, "> 0 m")
        _check("radius_max", self.radius_max, self.radius_max >= self.radius_min,
               f">= radius_min = {self.radius_min!r} m")
        _check("density", self.density, self.density > 0, "> 0 kg/m^3")

    @property
    def radius_mean(self) -> float:
        return 0.5 * (self.radius_min + self.radius_max)


#: the contact laws, each a module of :mod:`rev.contact` (the interface is described there)
CONTACT_LAWS = ("linear", "hertz_mindlin")


@dataclass(frozen=True)
class ContactParams(_Params):
    """Granular-frictional part of the contact law: which law, its parameters, Coulomb.

    ``law = "linear"`` (:mod:`rev.contact.linear`): Fn = Kn·δ, tangential spring Kt.
    ``law = "hertz_mindlin"`` (:mod:`rev.contact.hertz_mindlin`): Fn = (4/3)E*·sqrt(R*)·δ^{3/2},
    tangential spring 8G*·sqrt(R*·δ), E* and G* from the grains' ``young_modulus`` and
    ``poisson_ratio``; its time step is set by the stiffness at δ = ``dt_overlap``·R*.
    Every field is checked whichever the law; a law reads only its own.
    """

    kn: float = 1e7        # normal stiffness Kn [N/m] (linear law)
    kt: float = 1e7        # tangential stiffness Kt [N/m] (linear law)
    friction: float = 0.5  # Coulomb coefficient μ [-]
    law: str = "linear"    # one of CONTACT_LAWS
    young_modulus: float = 70e9  # E of the grains [Pa] (Hertz–Mindlin)
    poisson_ratio: float = 0.25  # ν of the grains [-] (Hertz–Mindlin)
    dt_overlap: float = 0.05     # δ/R* of the stiffness that sets dt [-] (Hertz–Mindlin)

    def __post_init__(self):
        _check("law", self.law, isinstance(self.law, str) and self.law in CONTACT_LAWS,
               f"one of {', '.join(repr(name) for name in CONTACT_LAWS)}")
        for name in ("kn", "kt", "friction", "young_modulus", "poisson_ratio", "dt_overlap"):
            _finite(name, getattr(self, name))
        _check("kn", self.kn, self.kn > 0, "> 0 N/m")
        _check("kt", self.kt, self.kt >= 0, ">= 0 N/m")
        _check("friction", self.friction, self.friction >= 0, ">= 0")
        _check("young_modulus", self.young_modulus, self.young_modulus > 0, "> 0 Pa")
        _check("poisson_ratio", self.poisson_ratio, -1 < self.poisson_ratio <= 0.5,
               "in (-1, 0.5]")
        _check("dt_overlap", self.dt_overlap, 0 < self.dt_overlap <= 1, "in (0, 1]")


@dataclass(frozen=True)
class BondParams(_Params):
    """Damageable cohesive bond in parallel with the contact (paper eqs. 1-5).

    Bonds exist only if ``enabled`` and both strengths δn0, δt0 are > 0; a scene with
    ``enabled = False`` or δn0 = 0 runs the frictional kernel with no bond cost.
    """

    enabled: bool = True
    kn: float = 1e7           # Kn_coh [N/m]
    kt: float = 1e7           # Kt_coh [N/m]
    delta_n0: float = 2.5e-6  # δn0, opening intercept of the initial surface [m]
    delta_t0: float = 2.5e-6  # δt0, tangential intercept of the initial surface [m]
    alpha: float = 4.0        # α, exponent of the tangential term [-], >= 1
    chi_star: float = 1.0     # χ*, damage threshold [-], >= 1 (1 = brittle, eq. 3)
    gap: float = 0.0          # pairs closer than r_i + r_j + gap are bonded at creation [m]

    def __post_init__(self):
        _check("enabled", self.enabled, isinstance(self.enabled, bool), "true or false")
        for name in ("kn", "kt", "delta_n0", "delta_t0", "alpha", "chi_star", "gap"):
            _finite(name, getattr(self, name))
        _check("kn", self.kn, self.kn >= 0, ">= 0 N/m")
        _check("kt", self.kt, self.kt >= 0, ">= 0 N/m")
        _check("delta_n0", self.delta_n0, self.delta_n0 >= 0, ">= 0 m")
        _check("delta_t0", self.delta_t0, self.delta_t0 >= 0, ">= 0 m")
        _check("alpha", self.alpha, self.alpha >= 1, ">= 1")
        _check("chi_star", self.chi_star, self.chi_star >= 1, ">= 1")
        _check("gap", self.gap, self.gap >= 0, ">= 0 m")

    @property
    def active(self) -> bool:
        return bool(self.enabled and self.delta_n0 > 0 and self.delta_t0 > 0)


@dataclass(frozen=True)
class DynamicsParams(_Params):
    """Time integration, damping and neighbour-list settings.

    dt = dt_fraction · sqrt(m_min / k_max), with k_max = max(Kn + Kn_coh, Kt + Kt_coh)
    (the bond terms only if bonded). That is a scale, not the stability limit: the
    stiffest mode of a bonded packing is rotational, ω_max·sqrt(m_min/k_max) ≈ 4.1–4.3 on
    the default REV, and leapfrog needs ω_max·dt < 2, so dt_fraction ≲ 0.47 there.
    :func:`rev.prepare` measures ω_max on the prepared network and refuses a dt_fraction
    above 2 / (1.1·ω_max·sqrt(m_min/k_max)) (:mod:`rev.stability`); the static range
    below is only the ceiling.
    Damping is Cundall's local non-viscous damping: each component of the net force
    (and torque) on a particle is reduced by ``local_damping·|F|`` against the sign of
    the particle's fluctuating velocity (spin). It acts on the fluctuating motion only,
    never on the affine field imposed by the cell.
    """

    dt_fraction: float = 0.2     # [-], 0 < . <= 0.5
    local_damping: float = 0.4   # Cundall coefficient [-], 0 <= . < 1
    skin: float = 0.1            # Verlet skin as a fraction of the mean radius [-]

    def __post_init__(self):
        for name in ("dt_fraction", "local_damping", "skin"):
            _finite(name, getattr(self, name))
        _check("dt_fraction", self.dt_fraction, 0 < self.dt_fraction <= 0.5, "in (0, 0.5]")
        _check("local_damping", self.local_damping, 0 <= self.local_damping < 1, "in [0, 1)")
        _check("skin", self.skin, 0 < self.skin <= 2, "in (0, 2]")


@dataclass(frozen=True)
class ServoParams(_Params):
    """Stress servo of the cell and the quasi-static speed limit.

    A stress-controlled component gets, per step, the strain increment
    gain · (σ_target − σ) / M, with M the current affine stiffness estimate of the
    packing along that component, plus an integral term (``integral`` · that increment,
    accumulated as a rate) so that a steady dilatancy is followed without lag; the rate
    is clipped to the one whose inertial number I = |ε̇|·d·sqrt(ρ/p) at the servo's
    target pressure p is ``max_inertial_number`` (raised to 4× the fastest prescribed
    rate). Every setting is dimensionless: scaling every stiffness and σ together, or
    changing the length unit, leaves the servo's motion the same in the scene's own
    time unit d·sqrt(ρ/p).
    """

    gain: float = 0.02                 # fraction of the stress error corrected per step [-]
    integral: float = 0.05             # integral gain relative to ``gain``, per step [-]
    max_inertial_number: float = 3.5e-4  # cap on |ε̇| of a servo component, as I [-]

    def __post_init__(self):
        for name in ("gain", "integral", "max_inertial_number"):
            _finite(name, getattr(self, name))
        _check("gain", self.gain, 0 < self.gain <= 1, "in (0, 1]")
        _check("integral", self.integral, 0 <= self.integral <= 1, "in [0, 1]")
        _check("max_inertial_number", self.max_inertial_number,
               0 < self.max_inertial_number <= 1, "in (0, 1]")

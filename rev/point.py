"""The REV as a material point: one call, strain in, stress, tangent and status out.

:func:`respond` is the only way a strain reaches the REV from outside ``rev``: it copies
the committed :class:`~rev.state.Assembly` (never touched), brings the copy to the total
strain over a number of DEM steps set by the inertial number (:func:`load_steps`), relaxes
it by the engine's deterministic rule, and forms the tangent chosen by
:attr:`RevParams.tangent`. Everything comes back in one :class:`Response`: the trial state
(keep it to commit), the 3×3 stress, the 6×6 tangent (3D Voigt, :mod:`rev.tangent`), the
status with its specific reason (:class:`rev.status.RevStatus`), the mean pressure of the
trial state (the next call's loading rate) and the diagnostics of :data:`DIAGNOSTICS`.

Failures are statuses, not exceptions: a state with NaN/Inf or an unstable time step is
not run; an increment needing more than ``max_load_steps`` DEM steps is refused
(``LOAD_STEP_CAP``), or with ``capped_load = "relax"`` loaded in ``max_load_steps`` steps
and relaxed (the cost of a call bounded at any pressure); a relaxation that does not balance, a vanished contact network, a
tangent that cannot be formed, a perturbation probe that fails — each has its own code.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .diagnostics import PRESSURE_FLOOR, stress as _stress_of_state
from .loading import deform, not_run, precheck
from .status import RevStatus

__all__ = ["TANGENTS", "DIAGNOSTICS", "VOIGT_ALL", "RevParams", "Response", "respond",
           "form_tangent", "load_steps", "load_and_relax", "prepare_realization", "pressure_of",
           "pressure_from_stress"]

TANGENTS = ("condensed", "affine", "perturbation")
TANGENT_SOLVERS = ("direct", "iterative")

DIAGNOSTICS = ("sigma_zz", "mean_damage", "broken_fraction", "coordination", "unbalanced",
               "inertial_number", "dem_steps", "rev_seconds", "tangent_seconds", "n_sliding")

#: 3D Voigt columns (xx, yy, zz, yz, xz, xy; engineering shear) of a full tangent
VOIGT_ALL = (0, 1, 2, 3, 4, 5)
_VOIGT_PAIRS = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


CAPPED_LOADS = ("refuse", "relax")
SHORTCUTS = ("none", "measure", "unloading")  # the FE² coupling's elastic shortcut
ASSIGNMENTS = ("cyclic", "random")  # realisation per Gauss point: g mod K, or seeded random


def _check(name, value, ok, valid):
    if not ok:
        raise ValueError(f"{name} = {value!r} is out of range: valid is {valid}")


#: memory of REVs, measured (bench-like probes, 40-200 spheres): a prepared REV's arrays
#: take ~450 B per sphere, held about three times per Gauss point (committed, trial, one
#: being relaxed); the preparation of a packing peaks at ~5 kB per sphere (candidate
#: positions of the random sequential addition)
REV_BYTES_PER_SPHERE = 1500
PREPARE_BYTES_PER_SPHERE = 5000
REV_CALL_STEPS = 10_000_000  # DEM steps of one phase (loading, relaxation) of an REV call


def _ranged(default, low, high, unit=""):
    """A field valid in [low, high] (its ``unit`` printed after): the metadata keys of
    ``fem.options``, which the case reader (coupling.case) reads as well."""
    return field(default=default, metadata={"range": (low, high, False, False), "unit": unit})


def _check_ranges(params) -> None:
    """Every ranged field of ``params``: a number (an integer for an int field, never a
    bool), finite, within its range."""
    for f in fields(params):
        if "range" not in f.metadata:
            continue
        value, (lo, hi, _, _) = getattr(params, f.name), f.metadata["range"]
        integer = f.type in ("int", int)
        fmt = str if integer else (lambda v: f"{v:g}")
        valid = f"[{fmt(lo)}, {fmt(hi)}]" + (f" {f.metadata['unit']}" if f.metadata["unit"] else "")
        number = not isinstance(value, bool) and (isinstance(value, (int, np.integer)) or (
            not integer and isinstance(value, (float, np.floating)) and math.isfinite(value)))
        _check(f.name, value, number and lo <= value <= hi, valid)


@dataclass(frozen=True)
class RevParams:
    """Parameters of an REV material point (the ``[material] kind = "rev"`` keys, SI)."""

    particles: int = _ranged(100, 8, 10_000_000, "spheres per REV")
    realizations: int = _ranged(1, 1, 100_000)  # pool size K of distinct packings
    seed: int = _ranged(0, 0, 2**32 - 1)  # realisation k uses seed + k
    # which realisation a Gauss point g gets (coupling/rev_points.py): "cyclic" g mod K,
    # "random" drawn per g from (seed, g), the same on any number of ranks
    assignment: str = "cyclic"
    radius_min: float = 250e-6       # [m]
    radius_max: float = 350e-6       # [m]
    density: float = 2700.0          # [kg/m^3]
    # the contact law, one of rev.params.CONTACT_LAWS: "linear" (Fn = kn·δ, spring kt) or
    # "hertz_mindlin" (Fn = 4/3 E* sqrt(R*) δ^1.5, spring 8 G* sqrt(R* δ); rev.params)
    contact_law: str = "linear"
    kn: float = 1e7                  # contact normal stiffness [N/m] (linear law)
    kt: float = 1e7                  # contact tangential stiffness [N/m] (linear law)
    friction: float = 0.5            # μ
    young_modulus: float = _ranged(70e9, 1.0, 1e13, "Pa")  # grains' E (Hertz–Mindlin)
    poisson_ratio: float = 0.25      # grains' ν, in (-1, 0.5] (Hertz–Mindlin)
    dt_overlap: float = 0.05         # δ/R* whose stiffness sets dt, in (0, 1] (Hertz–Mindlin)
    bonds: bool = True
    kn_coh: float = 1e7              # [N/m]
    kt_coh: float = 1e7              # [N/m]
    delta_n0: float = 2.5e-6         # [m]
    delta_t0: float = 2.5e-6         # [m]
    alpha: float = 4.0
    chi_star: float = 1.0
    tangent: str = "condensed"       # one of TANGENTS
    # condensed tangent, sliding contacts (bench/tangent_fd.md): count as sliding also the
    # contacts within this fraction of their Coulomb cone (relaxation backs contacts that
    # slid during the call 1-10 % inside it), and add the Coulomb coupling -mu*Kn s(x)n;
    # 0 and false give the standard branch (the contacts the cap held at the last step)
    sliding_band: float = 0.1
    coulomb_coupling: bool = True
    # condensed tangent, how K_uu X = K_uE is solved: "direct" (multifrontal LU, C to
    # round-off) or "iterative" (D-ILU-preconditioned GMRES for the columns the caller
    # needs, to the relative residual tangent_tol; the direct path where it does not
    # converge): 3x cheaper at 300 spheres, 6x at 1000 (bench/tangent.md)
    tangent_solver: str = "direct"
    tangent_tol: float = 1e-4
    inertial_number: float = 1e-3    # sets the DEM steps of a strain increment
    # DEM steps of the loading phase, at least and at most (a Gauss point losing its
    # confinement needs more); each phase of a call is bounded (at 100 spheres 1e7 DEM
    # steps take minutes: 1e9 was accepted and ran for ever)
    min_load_steps: int = _ranged(20, 1, REV_CALL_STEPS, "DEM steps")
    max_load_steps: int = _ranged(200000, 1, REV_CALL_STEPS, "DEM steps")
    # a call whose increment needs more than max_load_steps DEM steps at the rate of
    # inertial_number: "refuse" (status LOAD_STEP_CAP, the step is cut) or "relax" (loaded
    # in max_load_steps steps, faster than the bound, the relaxation at fixed cell carrying
    # the rest: a bounded cost at any pressure; such a call's inertial_number diagnostic,
    # measured at the pressure it reached, shows by how much it exceeded the bound)
    capped_load: str = "refuse"
    # the loading rate is that of inertial_number at the committed pressure, but at least
    # at this pressure [Pa]. The default (diagnostics.PRESSURE_FLOOR, 1 Pa) only keeps the
    # rate finite: an REV that loses its confinement (inside a band, μ = 0) is then loaded
    # ~4500× slower than at 20 MPa and its call is refused (LOAD_STEP_CAP). A floor of
    # about 1 % of σ3 (2e5 Pa at 20 MPa) keeps such an REV ≤ 10× slower; it changes
    # results only where the committed pressure is below it (cases/band_results/8x16_to4pc
    # is the band case with 2e5 Pa).
    rate_pressure_floor: float = PRESSURE_FLOOR
    # unbalanced-force ratio ending the relaxation (below ~1e-10 it is round-off: 1e-300
    # could never be reached)
    relax_tol: float = _ranged(1e-2, 1e-10, 1.0, "(unbalanced-force ratio)")
    relax_max_steps: int = _ranged(20000, 1, REV_CALL_STEPS, "DEM steps")  # relaxation cap
    check_every: int = _ranged(20, 1, REV_CALL_STEPS, "DEM steps")  # relaxation check interval
    perturbation: float = 3e-5       # strain step of the perturbation tangent [-] (bench/roughness.md)
    local_damping: float = 0.4       # Cundall coefficient
    dt_fraction: float = 0.2
    # the elastic shortcut of the FE² coupling (coupling/rev_points.py, "The elastic
    # shortcut"): "none" (every trial strain is an REV call), "measure" (every trial strain
    # is an REV call, and each call's misfit against its committed state's linear
    # prediction is reported), "unloading" (a Gauss point verified elastic answers trial
    # strains inside its verified neighbourhood that unload it by its committed tangent)
    shortcut: str = "none"
    # largest misfit [Pa] of an REV call against the linear prediction (forward from its
    # anchor, and backward by its own tangent) that verifies the point elastic
    shortcut_tolerance: float = _ranged(2.0e4, 1e-3, 1e9, "Pa")
    # consecutive committed steps a point may be answered by the shortcut before an REV
    # call re-verifies it
    shortcut_max_skip: int = _ranged(4, 1, 1000, "steps")
    # radius of the verified ball around the anchor ÷ the strain increment of the step
    # that verified it
    shortcut_reach: float = _ranged(2.0, 1.0, 100.0, "(÷ the verified increment)")

    def __post_init__(self):
        _check_ranges(self)
        _check("tangent", self.tangent, self.tangent in TANGENTS, f"one of {TANGENTS}")
        _check("assignment", self.assignment, self.assignment in ASSIGNMENTS,
               f"one of {ASSIGNMENTS}")
        _check("bonds", self.bonds, isinstance(self.bonds, bool), "true or false")
        _check("shortcut", self.shortcut, self.shortcut in SHORTCUTS, f"one of {SHORTCUTS}")
        _check("capped_load", self.capped_load, self.capped_load in CAPPED_LOADS,
               f"one of {CAPPED_LOADS}")
        _check("coulomb_coupling", self.coulomb_coupling,
               isinstance(self.coulomb_coupling, bool), "true or false")
        _check("tangent_solver", self.tangent_solver, self.tangent_solver in TANGENT_SOLVERS,
               f"one of {TANGENT_SOLVERS}")
        v = self.tangent_tol
        _check("tangent_tol", v, isinstance(v, (int, float)) and not isinstance(v, bool)
               and math.isfinite(v) and 1e-12 <= v <= 1e-1, "in [1e-12, 0.1]")
        _check("sliding_band", self.sliding_band,
               isinstance(self.sliding_band, (int, float)) and 0 <= self.sliding_band < 1,
               "in [0, 1)")
        for name in ("inertial_number", "perturbation"):
            v = getattr(self, name)
            _check(name, v, isinstance(v, (int, float)) and math.isfinite(v) and v > 0, "> 0")
        _check("inertial_number", self.inertial_number, self.inertial_number <= 0.1, "<= 0.1")
        v = self.rate_pressure_floor
        _check("rate_pressure_floor", v, isinstance(v, (int, float)) and not isinstance(v, bool)
               and math.isfinite(v) and v >= PRESSURE_FLOOR, f">= {PRESSURE_FLOOR:g} Pa")
        if isinstance(self.max_load_steps, int) and isinstance(self.min_load_steps, int):
            _check("max_load_steps", self.max_load_steps,
                   self.max_load_steps >= self.min_load_steps,
                   f">= min_load_steps = {self.min_load_steps}")
        try:  # the rev parameter classes check the rest (radii, stiffness, χ*, α, dt)
            self.scene()
        except ValueError as exc:  # name the key as the case file spells it
            raise ValueError(_case_key(str(exc))) from None

    def scene(self):
        """(ParticleParams, ContactParams, BondParams, DynamicsParams) of the REVs."""
        from .params import BondParams, ContactParams, DynamicsParams, ParticleParams
        particles = ParticleParams(n_particles=self.particles, radius_min=self.radius_min,
                                   radius_max=self.radius_max, density=self.density)
        contact = ContactParams(kn=self.kn, kt=self.kt, friction=self.friction,
                                law=self.contact_law, young_modulus=self.young_modulus,
                                poisson_ratio=self.poisson_ratio, dt_overlap=self.dt_overlap)
        try:
            bonds = BondParams(enabled=self.bonds, kn=self.kn_coh, kt=self.kt_coh,
                               delta_n0=self.delta_n0, delta_t0=self.delta_t0,
                               alpha=self.alpha, chi_star=self.chi_star)
        except ValueError as exc:  # BondParams says kn/kt for the bond stiffnesses
            name, sep, rest = str(exc).partition(" = ")
            raise ValueError(f"{_BOND_KEYS.get(name, name)}{sep}{rest}") from None
        return (particles, contact, bonds,
                DynamicsParams(dt_fraction=self.dt_fraction, local_damping=self.local_damping))

    @classmethod
    def from_dict(cls, params: dict) -> "RevParams":
        names = {f.name for f in fields(cls)}
        for key in params:
            if key not in names:
                raise ValueError(f"unknown key 'material.{key}' for kind = 'rev' "
                                 f"(valid: {sorted(names)})")
        return cls(**params)

    def to_dict(self) -> dict:
        return asdict(self)


# rev parameter names that differ from the case keys, by the class that checks them
_SCENE_KEYS = {"n_particles": "particles", "enabled": "bonds", "law": "contact_law"}
_BOND_KEYS = {"kn": "kn_coh", "kt": "kt_coh"}


def _case_key(message: str) -> str:
    name, sep, rest = message.partition(" = ")
    if not sep:
        return message
    if name in _SCENE_KEYS:
        return f"{_SCENE_KEYS[name]} = {rest}"
    return message


def prepare_realization(params: RevParams, k: int, sigma0: float):
    """Prepared REV number k of the pool (deterministic, cached on disk)."""
    from .prepare import prepare
    particles, contact, bonds, dynamics = params.scene()
    return prepare(particles, contact, bonds, dynamics, sigma0=sigma0, seed=params.seed + k)


def pressure_from_stress(sigma) -> float:
    """Mean pressure −tr σ/3 of a stress (3,3) [Pa], at least 1 Pa (it sets a loading rate)."""
    return max(-float(np.trace(sigma)) / 3.0, PRESSURE_FLOOR)


def pressure_of(assembly) -> float:
    """Mean pressure of a state (one force evaluation): :func:`pressure_from_stress`."""
    return pressure_from_stress(_stress_of_state(assembly))


def load_steps(assembly, params: RevParams, increment: np.ndarray, pressure: float) -> int:
    """DEM steps for a strain increment (3,3): the rate that gives ``inertial_number`` at
    the current mean pressure (at least ``rate_pressure_floor``), at least
    ``min_load_steps``."""
    magnitude = float(np.sqrt(np.sum(increment ** 2)))
    rate = assembly.inertial_rate(params.inertial_number,
                                  max(pressure, params.rate_pressure_floor))  # ≥ PRESSURE_FLOOR
    n = int(math.ceil(magnitude / (rate * assembly.time_step)))
    return max(params.min_load_steps, n)


def load_and_relax(trial, strain, params: RevParams, pressure: float) -> dict:
    """Deform ``trial`` (in place) to the total strain (3,3); the deform() output, whose
    ``status`` is a :class:`RevStatus` (a vanished network included). The DEM part of
    :func:`respond`, without the tangent (for studies of the response itself)."""
    n = load_steps(trial, params, strain - trial.strain(), pressure)
    if n > params.max_load_steps:
        if params.capped_load == "refuse":
            # the rate set by the inertial number at this (low) pressure would take too
            # long: a refused call (the step is cut), not an iteration that stalls for hours
            return not_run(trial, RevStatus.LOAD_STEP_CAP)
        n = params.max_load_steps  # "relax": faster than the bound, relaxed after
    out = deform(trial, strain, n, relax_tol=params.relax_tol,
                 relax_max_steps=params.relax_max_steps, check_every=params.check_every)
    if out["status"] in (RevStatus.OK, RevStatus.NOT_BALANCED) and out["n_contacts"] == 0 \
            and out["n_bonds"] - out["bonds_broken"] == 0:
        # zero stiffness (a gas never balances either: the vanished network is the cause)
        out["status"] = RevStatus.NO_CONTACT_NETWORK
    return out


@dataclass
class Response:
    """What one REV call returns (see :func:`respond`)."""

    trial: object            # the deformed, relaxed Assembly (commit it by keeping it)
    stress: np.ndarray       # (3,3) Love–Weber stress [Pa], tension +
    tangent: np.ndarray      # (6,6) ∂σ/∂e in 3D Voigt (xx, yy, zz, yz, xz, xy), eng. shear
    status: RevStatus
    pressure: float          # mean pressure of the trial state [Pa] (NaN if not run)
    diagnostics: dict        # name → float, the names of DIAGNOSTICS


def _perturbation_tangent(committed, strain, sigma, params: RevParams, pressure: float,
                          columns):
    """Finite differences of the REV's own response along the Voigt ``columns``:
    (C6 (6,6), extra DEM steps, status of the first failing probe or OK)."""
    h = params.perturbation
    c6 = np.zeros((6, 6))
    extra = 0
    for col in columns:
        p, q = _VOIGT_PAIRS[col]
        e = np.array(strain, dtype=np.float64)
        if p == q:
            e[p, p] += h
        else:  # engineering shear: γ + h, i.e. ε_pq = (2ε_pq + h)/2 (exact halving)
            e[p, q] = e[q, p] = 0.5 * (2.0 * e[p, q] + h)
        probe = committed.copy()
        out = load_and_relax(probe, e, params, pressure)
        extra += out["load_steps"] + out["relax_steps"]
        if out["status"] != RevStatus.OK:
            return np.zeros((6, 6)), extra, RevStatus(out["status"])
        s_k = out["stress"]
        for row, (i, j) in enumerate(_VOIGT_PAIRS):
            c6[row, col] = (0.5 * (s_k[i, j] + s_k[j, i]) - 0.5 * (sigma[i, j] + sigma[j, i])) / h
    return c6, extra, RevStatus.OK


def _checked_block(columns):
    """The part of a condensed tangent that the refined sliding branch's check compares
    with the same part of the affine one: the principal block of the asked Voigt
    ``columns`` (the block a plane-strain caller uses; a principal block, so the bound of
    a relaxed stiffness by the affine one holds for it too), or all of it (None) where
    all six are asked. It depends on the columns only, so both tangent solvers take the
    same branch; where a whole-6×6 test and this one disagree, this one follows the
    REV's response (the refined plane block the 6×6 test let through was 80–160 % off
    finite differences of the REV call: bench/log/tangent_fd_2026-12-24.md)."""
    if columns is None or len(set(int(c) for c in columns)) == 6:
        return None
    return columns


def _norm(c6, columns):
    """The norm of :func:`_checked_block` of a condensed tangent."""
    part = _checked_block(columns)
    if part is None:
        return np.linalg.norm(c6)
    cols = np.asarray(part, np.int64)
    return np.linalg.norm(c6[np.ix_(cols, cols)])


def _tangent(committed, trial, strain, sigma, params: RevParams, pressure: float, columns):
    """(C6, extra DEM steps, status) of the chosen operator."""
    if params.tangent == "perturbation":
        return _perturbation_tangent(committed, strain, sigma, params, pressure, columns)
    from . import tangent as tangents
    try:
        if params.tangent == "affine":
            c6 = tangents.affine_tangent(trial)
        else:
            # exact loading indicator: the bonds whose χ grew during this call
            damaging = trial.bond_chi > committed.bond_chi if trial.n_bonds else None
            # the contacts the kernel's Coulomb cap held at the last step
            sliding = trial.sliding.astype(bool) \
                if not trial.needs_list and trial.sliding.shape == trial.pair_i.shape else None
            refined = params.sliding_band > 0 or params.coulomb_coupling
            solve = {"solver": params.tangent_solver, "tol": params.tangent_tol,
                     "columns": columns}
            masks = {"damaging": damaging, "sliding": sliding}
            chosen = tangents.TangentOptions(cone_band=params.sliding_band,
                                             coulomb_coupling=params.coulomb_coupling,
                                             **solve)
            if not refined:
                c6 = tangents.condensed_tangent(trial, chosen, **masks)
            else:
                # the refined sliding branch is non-associated: K_uu can come near a
                # singular point and the condensation returns nonsense (once in 15 states,
                # 366 % off against FD: bench/tangent_fd.md). A condensed stiffness relaxes
                # the particles, so it is not stiffer than the affine one; where it is, the
                # standard branch. (Compared on the principal block of the asked
                # columns, :func:`_norm`, whichever solver: the iterative one fills only
                # those, and the block catches what a full norm lets through, e.g. a refined
                # C_xx 11 % above the affine one at 1000 spheres, or a refined plane block
                # 90 % off finite differences, issue 35.) The affine norm comes from the
                # same geometry pass as the tangent.
                c6, affine = tangents.condensed_tangent_and_affine_norm(
                    trial, chosen, norm_columns=_checked_block(columns), **masks)
                finite = np.all(np.isfinite(c6))
                if finite and affine is None:
                    raise tangents.NoContactNetwork("no affine network to check against")
                if not (finite and _norm(c6, columns) <= affine):
                    standard = tangents.TangentOptions(coulomb_coupling=False, **solve)
                    c6 = tangents.condensed_tangent(trial, standard, **masks)
    except (tangents.NoContactNetwork, np.linalg.LinAlgError):
        return np.zeros((6, 6)), 0, RevStatus.TANGENT_FAILED
    return c6, 0, RevStatus.OK


def form_tangent(committed, trial, strain, stress, params: RevParams, *, pressure: float,
                 columns=VOIGT_ALL):
    """The tangent of a :func:`respond` call: ``(C6 (6,6), extra DEM steps, status,
    seconds)``, status OK, TANGENT_FAILED or NON_FINITE (or a perturbation probe's).

    ``committed``, ``strain`` (3,3), ``pressure`` and ``columns`` as given to
    :func:`respond`, ``trial`` and ``stress`` (3,3) what it returned (a call with
    ``columns=()`` whose status is OK): the same bits as the tangent that call would have
    formed. Neither state is modified.
    """
    t1 = time.perf_counter()
    strain = np.asarray(strain, dtype=np.float64)
    tangent, extra, status = _tangent(committed, trial, strain, stress, params, pressure,
                                      columns)
    if status == RevStatus.OK and not np.all(np.isfinite(tangent)):
        status = RevStatus.NON_FINITE
    return tangent, extra, status, time.perf_counter() - t1


def respond(committed, strain, params: RevParams, *, pressure: float | None = None,
            columns=VOIGT_ALL) -> Response:
    """One REV call: the committed state brought to the total strain ``strain`` (3,3)
    (relative to ``h_ref``), relaxed, with its stress, tangent and status.

    ``committed`` is never modified. ``pressure`` is the committed state's mean pressure
    (it sets the loading rate; computed from the state when not given — pass the previous
    :attr:`Response.pressure` to save a force evaluation). ``columns``: the Voigt columns
    of the tangent a caller needs (a plane-strain caller needs (0, 1, 5)); only the
    perturbation tangent pays per column, the others fill all six. ``columns=()``: no
    tangent work at all — :attr:`Response.tangent` is NaN (it cannot be used by mistake)
    and the status says nothing about the tangent; :func:`form_tangent` forms it later,
    the same bits as if it had been asked for here.
    """
    t0 = time.perf_counter()
    strain = np.asarray(strain, dtype=np.float64)
    if strain.shape != (3, 3):
        raise ValueError(f"strain has shape {strain.shape}, expected (3, 3)")
    trial = committed.copy()
    refused = precheck(committed)  # NaN/Inf state, unstable time step: a status, no run
    if refused:
        out = not_run(trial, refused)
        pressure = 1.0
    else:
        if pressure is None:
            pressure = pressure_of(committed)
        out = load_and_relax(trial, strain, params, pressure)
    sigma = out["stress"]
    status = RevStatus(out["status"])
    dem_steps = out["load_steps"] + out["relax_steps"]
    tangent = np.zeros((6, 6)) if len(columns) else np.full((6, 6), np.nan)
    t_tangent = 0.0
    if status == RevStatus.OK and len(columns):
        tangent, extra, status, t_tangent = form_tangent(
            committed, trial, strain, sigma, params, pressure=pressure, columns=columns)
        dem_steps += extra
    if status == RevStatus.OK and not np.all(np.isfinite(sigma)):  # a failure keeps its reason
        status = RevStatus.NON_FINITE
    nb = max(trial.n_bonds, 1)
    diag = {
        "sigma_zz": float(sigma[2, 2]),
        "mean_damage": float(out["mean_damage"]),
        "broken_fraction": float(out["bonds_broken"]) / nb if trial.n_bonds else 0.0,
        "coordination": float(out["coordination"]),
        "unbalanced": float(out["unbalanced"]),
        "inertial_number": float(out["inertial_number"]),
        "dem_steps": float(dem_steps),
        "rev_seconds": time.perf_counter() - t0,       # wall time of this REV call
        "tangent_seconds": t_tangent,                   # of which the tangent operator
        "n_sliding": float(out["n_sliding"]),
    }
    return Response(trial, sigma, tangent, status, max(out["mean_pressure"], PRESSURE_FLOOR), diag)

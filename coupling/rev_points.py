"""REV material points: a 3D periodic REV at every Gauss point, trial/commit state.

Each Gauss point g owns a committed :class:`rev.Assembly`. ``evaluate`` restores a trial
copy of it (in-memory arrays, nothing serialised), brings the cell to the trial total
strain over a number of DEM steps set by the inertial number, relaxes it by the engine's
deterministic rule, and returns stress, tangent, status and diagnostics. ``commit`` makes
the trial states the committed ones. The farm (:mod:`coupling.farm`) decides where the
REVs live (one process or MPI ranks); this module is what runs on each REV.

REVs per Gauss point: ``realizations = K`` prepared packings with seeds ``seed + k``;
Gauss point g gets realisation ``g mod K`` (K = 1: one REV cloned everywhere).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, asdict, fields

import numpy as np

from .voigt import strain_to_tensor, tensor_to_stress, tangent6_to_plane

TANGENTS = ("condensed", "affine", "perturbation")

# per-Gauss-point status (fem.Status values: 0 ok, 1 failed, 2 not finite)
STATUS_OK, STATUS_FAILED, STATUS_NOT_FINITE = 0, 1, 2

DIAGNOSTICS = ("sigma_zz", "mean_damage", "broken_fraction", "coordination", "unbalanced",
               "inertial_number", "dem_steps", "rev_seconds", "tangent_seconds", "n_sliding")


def _check(name, value, ok, valid):
    if not ok:
        raise ValueError(f"{name} = {value!r} is out of range: valid is {valid}")


@dataclass(frozen=True)
class RevParams:
    """Parameters of ``[material] kind = "rev"`` (SI units)."""

    particles: int = 100             # spheres per REV
    realizations: int = 1            # pool size K of distinct packings
    seed: int = 0                    # realisation k uses seed + k
    radius_min: float = 250e-6       # [m]
    radius_max: float = 350e-6       # [m]
    density: float = 2700.0          # [kg/m^3]
    kn: float = 1e7                  # contact normal stiffness [N/m]
    kt: float = 1e7                  # contact tangential stiffness [N/m]
    friction: float = 0.5            # μ
    bonds: bool = True
    kn_coh: float = 1e7              # [N/m]
    kt_coh: float = 1e7              # [N/m]
    delta_n0: float = 2.5e-6         # [m]
    delta_t0: float = 2.5e-6         # [m]
    alpha: float = 4.0
    chi_star: float = 1.0
    tangent: str = "condensed"       # one of TANGENTS
    inertial_number: float = 1e-3    # sets the DEM steps of a strain increment
    min_load_steps: int = 20         # DEM steps of the loading phase, at least
    max_load_steps: int = 200000     # more (a Gauss point losing its confinement) = failed
    relax_tol: float = 1e-2          # unbalanced-force ratio ending the relaxation
    relax_max_steps: int = 20000     # relaxation cap (deterministic)
    check_every: int = 20            # relaxation check interval [steps]
    perturbation: float = 3e-5       # strain step of the perturbation tangent [-] (bench/roughness.md)
    local_damping: float = 0.4       # Cundall coefficient
    dt_fraction: float = 0.2

    def __post_init__(self):
        _check("particles", self.particles, isinstance(self.particles, int) and self.particles >= 8,
               "an integer >= 8")
        _check("realizations", self.realizations,
               isinstance(self.realizations, int) and self.realizations >= 1, "an integer >= 1")
        _check("seed", self.seed, isinstance(self.seed, int) and self.seed >= 0, "an integer >= 0")
        _check("tangent", self.tangent, self.tangent in TANGENTS, f"one of {TANGENTS}")
        _check("bonds", self.bonds, isinstance(self.bonds, bool), "true or false")
        for name in ("inertial_number", "relax_tol", "perturbation"):
            v = getattr(self, name)
            _check(name, v, isinstance(v, (int, float)) and math.isfinite(v) and v > 0, "> 0")
        _check("inertial_number", self.inertial_number, self.inertial_number <= 0.1, "<= 0.1")
        if isinstance(self.max_load_steps, int) and isinstance(self.min_load_steps, int):
            _check("max_load_steps", self.max_load_steps,
                   self.max_load_steps >= self.min_load_steps,
                   f">= min_load_steps = {self.min_load_steps}")
        for name in ("min_load_steps", "max_load_steps", "relax_max_steps", "check_every"):
            v = getattr(self, name)
            _check(name, v, isinstance(v, int) and v >= 1, "an integer >= 1")
        try:  # the rev parameter classes check the rest (radii, stiffness, χ*, α, dt)
            self.scene()
        except ValueError as exc:  # name the key as the case file spells it
            raise ValueError(_case_key(str(exc))) from None

    def scene(self):
        """(ParticleParams, ContactParams, BondParams, DynamicsParams) of the REVs."""
        from rev import BondParams, ContactParams, DynamicsParams, ParticleParams
        particles = ParticleParams(n_particles=self.particles, radius_min=self.radius_min,
                                   radius_max=self.radius_max, density=self.density)
        contact = ContactParams(kn=self.kn, kt=self.kt, friction=self.friction)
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
_SCENE_KEYS = {"n_particles": "particles", "enabled": "bonds"}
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
    from rev import prepare
    particles, contact, bonds, dynamics = params.scene()
    return prepare(particles, contact, bonds, dynamics, sigma0=sigma0, seed=params.seed + k)


def load_steps(assembly, params: RevParams, increment: np.ndarray, pressure: float) -> int:
    """DEM steps for a strain increment (3,3): the rate that gives ``inertial_number`` at
    the current mean pressure, at least ``min_load_steps``."""
    magnitude = float(np.sqrt(np.sum(increment ** 2)))
    d = 2.0 * assembly.particles.radius_mean
    p = max(pressure, 1.0)
    rate = params.inertial_number / (d * math.sqrt(assembly.particles.density / p))
    n = int(math.ceil(magnitude / (rate * assembly.time_step)))
    return max(params.min_load_steps, n)


def _respond(trial, strain3, params: RevParams, pressure: float):
    """Deform ``trial`` (in place) to the total strain; (stress3x3, deform output)."""
    from rev import deform
    from rev.loading import _refused
    n = load_steps(trial, params, strain3 - trial.strain(), pressure)
    if n > params.max_load_steps:
        # the rate set by the inertial number at this (low) pressure would take too long:
        # a failed Gauss point (the step is cut), not an iteration that stalls for hours
        out = _refused(trial, 1)
        return out["stress"], out
    out = deform(trial, strain3, n, relax_tol=params.relax_tol,
                 relax_max_steps=params.relax_max_steps, check_every=params.check_every)
    return out["stress"], out


def evaluate_rev(committed, strain, params: RevParams):
    """One Gauss point: (trial Assembly, stress (3,), tangent (3,3), status, diagnostics).

    ``strain`` (3,) is the total plane-strain Voigt strain; ``committed`` is never touched.
    """
    t0 = time.perf_counter()
    strain3 = strain_to_tensor(strain)
    trial = committed.copy()
    from rev.loading import _refused, precheck
    refused = precheck(committed)  # NaN/Inf state, unstable time step: a status, no run
    if refused:
        out = _refused(trial, refused)
        sigma, pressure = out["stress"], 1.0
    else:
        pressure = _pressure(committed)
        sigma, out = _respond(trial, strain3, params, pressure)
    status = _status(out)
    dem_steps = out["load_steps"] + out["relax_steps"]
    tangent = np.zeros((3, 3))
    t_tangent = 0.0
    if status == STATUS_OK:
        t1 = time.perf_counter()
        tangent, extra, tangent_status = _tangent(committed, trial, strain, sigma, params,
                                                  pressure)
        t_tangent = time.perf_counter() - t1
        dem_steps += extra
        status = tangent_status
        if status == STATUS_OK and not np.all(np.isfinite(tangent)):
            status = STATUS_NOT_FINITE
    stress, sigma_zz = tensor_to_stress(sigma)
    if status == STATUS_OK and not np.all(np.isfinite(stress)):  # a failure keeps its reason
        status = STATUS_NOT_FINITE
    nb = max(trial.n_bonds, 1)
    diag = {
        "sigma_zz": float(sigma_zz),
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
    return trial, stress, tangent, status, diag


def _pressure(assembly) -> float:
    from rev import stress
    return max(-float(np.trace(stress(assembly))) / 3.0, 1.0)


def _status(out) -> int:
    """Per-GP status of a deform() output: 2 (NaN/Inf) → NOT_FINITE; any other engine
    failure (not balanced, cell too small, unstable time step) or a vanished contact
    network (no contact and no intact bond: zero stiffness) → FAILED."""
    if out["status"] == 2:
        return STATUS_NOT_FINITE
    if out["status"] != 0:
        return STATUS_FAILED
    if out["n_contacts"] == 0 and out["n_bonds"] - out["bonds_broken"] == 0:
        return STATUS_FAILED  # no contact network left: zero stiffness
    return STATUS_OK


def _tangent(committed, trial, strain, sigma, params: RevParams, pressure: float):
    """Plane-strain tangent (3,3) by the chosen method, the extra DEM steps it cost, and
    a status: a perturbation probe that fails, or a network the condensation cannot
    factorise, is a failed Gauss point (Newton cuts the step), not a crashed run."""
    if params.tangent == "perturbation":
        base, _ = tensor_to_stress(sigma)
        tangent = np.empty((3, 3))
        extra = 0
        h = params.perturbation
        for k in range(3):
            e = np.array(strain, dtype=np.float64)
            e[k] += h
            probe = committed.copy()
            s_k, out = _respond(probe, strain_to_tensor(e), params, pressure)
            extra += out["load_steps"] + out["relax_steps"]
            probe_status = _status(out)
            if probe_status != STATUS_OK:
                return np.zeros((3, 3)), extra, probe_status
            tangent[:, k] = (tensor_to_stress(s_k)[0] - base) / h
        return tangent, extra, STATUS_OK
    from . import tangent as tangents
    try:
        if params.tangent == "affine":
            c6 = tangents.affine_tangent(trial)
        else:
            c6 = tangents.condensed_tangent(trial)
    except (tangents.NoContactNetwork, np.linalg.LinAlgError):
        return np.zeros((3, 3)), 0, STATUS_FAILED
    return tangent6_to_plane(c6), 0, STATUS_OK


class RevError(RuntimeError):
    """An exception inside one REV, with its Gauss-point id."""

    def __init__(self, gauss_id: int, message: str):
        super().__init__(f"REV at Gauss point {gauss_id}: {message}")
        self.gauss_id = gauss_id


class RevCells:
    """The REVs of a contiguous block of Gauss points [lo, hi), resident in one process."""

    def __init__(self, params: RevParams, gauss_ids, sigma0: float):
        self.params = params
        self.gauss_ids = np.asarray(gauss_ids, dtype=np.int64)
        pool = {}
        self.committed = []
        for g in self.gauss_ids:
            k = int(g) % params.realizations
            if k not in pool:
                pool[k] = prepare_realization(params, k, sigma0)
            self.committed.append(pool[k].copy())
        self.trial = [None] * len(self.committed)
        # the response at the committed strain, returned as is when Newton evaluates the
        # committed state again (its predictor): relaxing an REV a second time from its
        # committed state would not give the committed stress back (an avalanche may be
        # under way), and the residual of a converged step must stay what it was
        self.committed_response = [None] * len(self.committed)
        self.trial_response = [None] * len(self.committed)
        self.stress0 = np.array([tensor_to_stress(_stress_of(a))[0] for a in self.committed]) \
            if self.committed else np.zeros((0, 3))

    def evaluate(self, strain: np.ndarray):
        """strain (n_local, 3) → stress (n,3), tangent (n,3,3), status (n,), diag {name: (n,)}."""
        n = len(self.committed)
        stress = np.zeros((n, 3))
        tangent = np.zeros((n, 3, 3))
        status = np.zeros(n, np.int64)
        diag = {k: np.zeros(n) for k in DIAGNOSTICS}
        fault = _injected_fault()
        for i in range(n):
            try:
                if fault is not None and fault[0] == self.gauss_ids[i]:
                    if fault[1] == "raise":
                        raise RuntimeError("injected fault (FE2DEM_INJECT_FAULT)")
                cached = self.committed_response[i]
                if cached is not None and np.array_equal(cached[0], strain[i]):
                    trial = self.committed[i]
                    s, c, st, d = cached[1], cached[2], cached[3], dict(cached[4])
                    d["dem_steps"] = 0.0
                    d["rev_seconds"] = d["tangent_seconds"] = 0.0
                else:
                    trial, s, c, st, d = evaluate_rev(self.committed[i], strain[i], self.params)
                if fault is not None and fault[0] == self.gauss_ids[i] and fault[1] == "status":
                    st = STATUS_FAILED
            except Exception as exc:  # an REV bug or bad state: name the Gauss point
                raise RevError(int(self.gauss_ids[i]), f"{type(exc).__name__}: {exc}") from exc
            self.trial[i] = trial
            self.trial_response[i] = (np.array(strain[i], dtype=np.float64), s, c, st, d)
            stress[i], tangent[i], status[i] = s, c, st
            for k in DIAGNOSTICS:
                diag[k][i] = d[k]
        return stress, tangent, status, diag

    def commit(self) -> None:
        if any(t is None for t in self.trial):
            raise RuntimeError("commit() before evaluate(): no trial state to commit")
        self.committed = self.trial
        self.committed_response = self.trial_response
        self.trial = [None] * len(self.committed)
        self.trial_response = [None] * len(self.committed)

    def state_dict(self) -> dict:
        out = {}
        for i, (g, a) in enumerate(zip(self.gauss_ids, self.committed)):
            for key, value in a.state_dict().items():
                out[f"rev{int(g)}/{key}"] = value
            cached = self.committed_response[i]
            if cached is not None:
                strain, s, c, st, d = cached
                out[f"rev{int(g)}/response/strain"] = strain
                out[f"rev{int(g)}/response/stress"] = np.asarray(s)
                out[f"rev{int(g)}/response/tangent"] = np.asarray(c)
                out[f"rev{int(g)}/response/status"] = np.asarray(st)
                out[f"rev{int(g)}/response/diagnostics"] = np.array([d[k] for k in DIAGNOSTICS])
        return out

    def load_state_dict(self, state: dict) -> None:
        from rev import Assembly
        for i, g in enumerate(self.gauss_ids):
            prefix = f"rev{int(g)}/"
            mine = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
            self.committed[i] = Assembly.from_state_dict(
                {k: v for k, v in mine.items() if not k.startswith("response/")})
            if "response/strain" in mine:
                self.committed_response[i] = (
                    np.array(mine["response/strain"]), np.array(mine["response/stress"]),
                    np.array(mine["response/tangent"]), int(mine["response/status"]),
                    dict(zip(DIAGNOSTICS, np.asarray(mine["response/diagnostics"]).tolist())))
            else:
                self.committed_response[i] = None
        self.trial = [None] * len(self.committed)
        self.trial_response = [None] * len(self.committed)


def _injected_fault():
    """Fault injection for tests: FE2DEM_INJECT_FAULT = "<gauss id>:raise" (an exception
    inside that REV) or "<gauss id>:status" (that REV reports a failure)."""
    import os
    spec = os.environ.get("FE2DEM_INJECT_FAULT")
    if not spec:
        return None
    gid, _, kind = spec.partition(":")
    return int(gid), kind or "status"


def _stress_of(assembly) -> np.ndarray:
    from rev import stress
    return stress(assembly)

"""The REV state: one object holding every array that determines the future.

``Assembly.copy()`` is an in-memory snapshot (array copies, no serialisation); a run
restored from it reproduces the same bits. ``save(path)`` / ``Assembly.load(path)`` write
and read a single ``.npz`` (parameters as JSON inside it).

Guards: the explicit integration is stable for ω_max·dt < 2, ω_max the stiffest mode of
the network (rotational on a bonded packing; :mod:`rev.stability`).
:meth:`Assembly.max_stable_time_step` is 2 / (1.1·ω_ref), ω_ref measured on the prepared
network (:func:`rev.prepare`; measured on first use for a state built otherwise), and at
most ``MAX_DT_FRACTION``·sqrt(m_min/k_max), the ceiling for a state without a network yet.
Constructing an Assembly with a larger explicit ``time_step`` is a ValueError, and a state
that has one anyway (loaded from a file, or edited) is refused by :func:`rev.deform` with
a status (``UNSTABLE_TIME_STEP``), as is a state with NaN/Inf in its positions,
velocities or cell (:meth:`Assembly.is_finite`).
"""
from __future__ import annotations

import json
import os
import tempfile

import math

import numpy as np

from .contact import stiffness_bound
from .params import BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams

#: the arrays of an Assembly, by name: the whole state (copied, saved, loaded and compared
#: by these names)
STATE_ARRAYS = (
    # particles
    "radius", "mass", "inertia", "pos", "vel", "spin",
    # cell: h (current), hdot (its rate), h_ref (zero-strain reference of the strain measure)
    "h", "hdot", "h_ref", "servo_int",
    # Verlet list and its reference configuration
    "pair_i", "pair_j", "tang", "ref_pos", "ref_h",
    # bonds (static list)
    "bond_i", "bond_j", "bond_ref", "bond_disp", "bond_chi", "bond_damage", "bond_mode",
    # counters: [step, n_rebuilds]
    "counters",
    # outputs of the last kernel call, read by the tangent (no influence on the future):
    # the contacts the Coulomb cap held at the last step, the bonds whose χ grew
    "sliding", "bond_chi_grew",
)
# arrays a state written before they existed may lack: (name, the list it is aligned with)
_OPTIONAL = (("sliding", "pair_i"), ("bond_chi_grew", "bond_i"))
_PARAMS = {
    "particles": ParticleParams,
    "contact": ContactParams,
    "bonds": BondParams,
    "dynamics": DynamicsParams,
    "servo": ServoParams,
}


def _morton(x, y, z) -> np.ndarray:
    """Interleave the bits of three non-negative integer arrays (Z-order key)."""
    key = np.zeros(x.shape, np.int64)
    for bit in range(20):
        key |= ((x >> bit) & 1) << (3 * bit + 2)
        key |= ((y >> bit) & 1) << (3 * bit + 1)
        key |= ((z >> bit) & 1) << (3 * bit)
    return key


MAX_DT_FRACTION = 0.5  # dt ≤ this · sqrt(m_min / k_max) without a network; dt_fraction's cap

_FLOAT_STATE = ("pos", "vel", "spin", "h", "hdot", "h_ref", "servo_int", "tang", "bond_ref",
                "bond_disp", "bond_chi", "bond_damage")


def _layout(n: int, m: int, b: int) -> dict:
    """Shape and dtype of every state array of N particles, M pairs and B bonds."""
    f8, i4, i1 = np.dtype(np.float64), np.dtype(np.int32), np.dtype(np.int8)
    cell = ((3, 3), f8)
    return {"radius": ((n,), f8), "mass": ((n,), f8), "inertia": ((n,), f8),
            "pos": ((n, 3), f8), "vel": ((n, 3), f8), "spin": ((n, 3), f8),
            "h": cell, "hdot": cell, "h_ref": cell, "servo_int": cell,
            "pair_i": ((m,), i4), "pair_j": ((m,), i4), "tang": ((m, 3), f8),
            "ref_pos": ((n, 3), f8), "ref_h": cell,
            "bond_i": ((b,), i4), "bond_j": ((b,), i4), "bond_ref": ((b,), f8),
            "bond_disp": ((b, 3), f8), "bond_chi": ((b,), f8), "bond_damage": ((b,), f8),
            "bond_mode": ((b,), i1), "counters": ((2,), np.dtype(np.int64)),
            "sliding": ((m,), i1), "bond_chi_grew": ((b,), i1)}


def check_state_arrays(arrays: dict) -> None:
    """Refuse state arrays no kernel may see: ValueError naming the first array whose
    dtype, shape or values are not those of a state (the kernels index particles by
    ``pair_i``/``pair_j``/``bond_i``/``bond_j`` without bounds checks, so an index out
    of range would be a segmentation fault, not an error). ``arrays``: name -> array,
    every name of the state (the optional ones may be absent)."""
    optional = {name for name, _ in _OPTIONAL}
    for name in STATE_ARRAYS:
        if name not in arrays and name not in optional:
            raise ValueError(f"state array '{name}' is missing")
    for name in ("radius", "pair_i", "bond_i"):
        if np.ndim(arrays[name]) != 1:
            raise ValueError(f"state array '{name}' has shape {np.shape(arrays[name])}, "
                             f"valid is one dimension")
    n, m, b = (len(arrays[name]) for name in ("radius", "pair_i", "bond_i"))
    if n < 1:
        raise ValueError("state array 'radius' is empty: valid is at least one particle")
    for name, (shape, dtype) in _layout(n, m, b).items():
        if name not in arrays:
            continue
        value = arrays[name]
        if not isinstance(value, np.ndarray) or value.dtype != dtype or value.shape != shape:
            got = f"{value.dtype} {value.shape}" if isinstance(value, np.ndarray) \
                else type(value).__name__
            raise ValueError(f"state array '{name}' is {got}, valid is {dtype} {shape} "
                             f"({n} particles, {m} pairs, {b} bonds)")
        if dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise ValueError(f"state array '{name}' holds non-finite values")
    for name in ("pair_i", "pair_j", "bond_i", "bond_j"):
        value = arrays[name]
        if value.size and (value.min() < 0 or value.max() >= n):
            bad = value[(value < 0) | (value >= n)][0]
            raise ValueError(f"state array '{name}' holds particle index {int(bad)}: "
                             f"valid is in [0, {n - 1}]")
    for name in ("radius", "mass", "inertia"):
        if not np.all(arrays[name] > 0):
            raise ValueError(f"state array '{name}' holds values <= 0: valid is > 0")
    for name in ("pos", "ref_pos"):
        value = arrays[name]
        if value.size and (value.min() < 0.0 or value.max() > 1.0):
            raise ValueError(f"state array '{name}' holds reduced positions outside [0, 1]")
    for name in ("h", "h_ref", "ref_h"):
        if not np.linalg.det(arrays[name]) > 0:
            raise ValueError(f"state array '{name}': the cell matrix must have a positive "
                             f"determinant")
    if not np.all(np.isin(arrays["bond_mode"], (-1, 0, 1))):
        raise ValueError("state array 'bond_mode' holds values outside {-1, 0, 1}")
    for name in ("sliding", "bond_chi_grew"):
        if name in arrays and not np.all(np.isin(arrays[name], (0, 1))):
            raise ValueError(f"state array '{name}' holds values outside {{0, 1}}")
    if arrays["counters"].min() < 0:
        raise ValueError("state array 'counters' holds negative counts")


class Assembly:
    """A periodic assembly of spheres and its contact and bond histories.

    Arrays (SI units; N particles, M Verlet pairs, B bonds):
      radius, mass, inertia (N,); pos (N,3) reduced coordinates in [0,1); vel (N,3)
      fluctuating velocity [m/s] (the affine field L·x is not included); spin (N,3)
      [rad/s]; h (3,3) cell matrix, columns are the cell vectors [m]; hdot (3,3) its
      rate [m/s]; h_ref (3,3) the cell of zero strain; servo_int (3,3) the integral
      term of the stress servo [1/s]; pair_i, pair_j (M,) int32 and
      tang (M,3) tangential contact force history [N]; ref_pos (N,3), ref_h (3,3) the
      configuration of the last neighbour-list build; bond_i, bond_j (B,) int32,
      bond_ref (B,) reference distance [m], bond_disp (B,3) accumulated tangential
      displacement [m], bond_chi (B,) χ, bond_damage (B,) D, bond_mode (B,) int8
      (−1 alive, 0 broken by opening, 1 broken by shear); counters [step, rebuilds];
      sliding (M,) int8, 1 where the Coulomb cap held the contact at the last step of the
      last run; bond_chi_grew (B,) int8, 1 where χ grew during the last run (the engine's
      records for the tangent; they do not change the future).
    ``time_step`` [s] is fixed at construction from the parameters.
    """

    def __init__(self, particles: ParticleParams, contact: ContactParams,
                 bonds: BondParams, dynamics: DynamicsParams, servo: ServoParams,
                 radius, pos, h, time_step: float | None = None):
        self.particles = particles
        self.contact = contact
        self.bonds = bonds
        self.dynamics = dynamics
        self.servo = servo
        radius = np.ascontiguousarray(radius, dtype=np.float64)
        n = radius.shape[0]
        if np.any(~np.isfinite(radius)) or np.any(radius <= 0):
            raise ValueError("radius: every radius must be finite and > 0 m")
        self.radius = radius
        self.mass = particles.density * 4.0 / 3.0 * np.pi * cube(radius)
        self.inertia = 0.4 * self.mass * radius ** 2
        self.pos = np.ascontiguousarray(np.mod(pos, 1.0), dtype=np.float64).reshape(n, 3)
        self.vel = np.zeros((n, 3))
        self.spin = np.zeros((n, 3))
        self.h = np.array(h, dtype=np.float64).reshape(3, 3)
        if not np.linalg.det(self.h) > 0:
            raise ValueError("h: the cell matrix must have a positive determinant")
        self.hdot = np.zeros((3, 3))
        self.h_ref = self.h.copy()
        self.servo_int = np.zeros((3, 3))
        self.pair_i = np.zeros(0, np.int32)
        self.pair_j = np.zeros(0, np.int32)
        self.tang = np.zeros((0, 3))
        self.ref_pos = self.pos.copy()
        self.ref_h = self.h.copy()
        self.bond_i = np.zeros(0, np.int32)
        self.bond_j = np.zeros(0, np.int32)
        self.bond_ref = np.zeros(0)
        self.bond_disp = np.zeros((0, 3))
        self.bond_chi = np.zeros(0)
        self.bond_damage = np.zeros(0)
        self.bond_mode = np.zeros(0, np.int8)
        self.counters = np.zeros(2, np.int64)
        self.sliding = np.zeros(0, np.int8)
        self.bond_chi_grew = np.zeros(0, np.int8)
        self.omega_ref = 0.0  # ω_max of the network [rad/s]; 0: not measured yet
        self.time_step = float(time_step) if time_step is not None else self.stable_time_step()
        if not self.time_step_stable():
            raise ValueError(
                f"time_step = {self.time_step!r} is out of range: valid is in (0, "
                f"{self.max_stable_time_step()!r}] s (= {MAX_DT_FRACTION}·sqrt(m_min/k_max) "
                f"for these masses and stiffnesses, before a network exists)")
        self.needs_list = True  # no Verlet list yet: built before the first step

    # ----------------------------------------------------------------- physics
    @property
    def n_particles(self) -> int:
        return self.radius.shape[0]

    @property
    def n_bonds(self) -> int:
        return self.bond_i.shape[0]

    @property
    def volume(self) -> float:
        return float(np.linalg.det(self.h))

    @property
    def step(self) -> int:
        return int(self.counters[0])

    def inertial_time(self, pressure: float) -> float:
        """The scene's time unit d_mean·sqrt(ρ/p) at mean pressure ``pressure`` [s]: a
        strain rate ε̇ has the inertial number I = ε̇ · this."""
        return 2.0 * self.particles.radius_mean * float(np.sqrt(self.particles.density / pressure))

    def inertial_rate(self, inertial: float, pressure: float) -> float:
        """The strain rate [1/s] whose inertial number is ``inertial`` at ``pressure`` [Pa]."""
        return float(inertial / self.inertial_time(pressure))

    def _k_max(self) -> float:
        kn, kt = stiffness_bound(self.contact, self.particles)
        k = kn + (self.bonds.kn if self.bonds.active else 0.0)
        return max(k, kt + (self.bonds.kt if self.bonds.active else 0.0))

    def stable_time_step(self) -> float:
        """dt = dt_fraction · sqrt(m_min / k_max), k_max = max(kn + Kn_coh, kt + Kt_coh)
        (the bond terms only if bonded) [s], kn, kt the contact law's stiffness bound
        (:func:`rev.contact.stiffness_bound`: Kn, Kt for the linear law)."""
        return self.dynamics.dt_fraction * float(np.sqrt(self.mass.min() / self._k_max()))

    def reference_omega(self) -> float:
        """ω_ref [rad/s]: the stiffest mode of the network, measured once (at preparation,
        or here on first use) and kept with the state; 0 while there is no network."""
        if self.omega_ref == 0.0 and (self.pair_i.size or self.n_bonds):
            from .stability import omega_max
            self.omega_ref = omega_max(self)
        return self.omega_ref

    def max_stable_time_step(self) -> float:
        """The largest admissible dt [s]: 2 / (NETWORK_MARGIN·ω_ref), and at most
        MAX_DT_FRACTION · sqrt(m_min / k_max) (:mod:`rev.stability`)."""
        from .stability import NETWORK_MARGIN, OMEGA_DT_LIMIT
        ceiling = MAX_DT_FRACTION * float(np.sqrt(self.mass.min() / self._k_max()))
        omega = self.reference_omega()
        if omega > 0.0:
            return min(ceiling, OMEGA_DT_LIMIT / (NETWORK_MARGIN * omega))
        return ceiling

    def time_step_stable(self) -> bool:
        dt = self.time_step
        return bool(np.isfinite(dt) and 0 < dt <= self.max_stable_time_step() * (1 + 1e-12))

    def is_finite(self) -> bool:
        """No NaN/Inf in positions, velocities, spins, the cell or the histories."""
        return all(bool(np.all(np.isfinite(getattr(self, name)))) for name in _FLOAT_STATE)

    def strain(self) -> np.ndarray:
        """Small strain of the cell relative to h_ref, sym(h·h_ref⁻¹) − I, (3,3)."""
        f = self.h @ np.linalg.inv(self.h_ref)
        return 0.5 * (f + f.T) - np.eye(3)

    def positions(self) -> np.ndarray:
        """Physical positions x = h·s [m], (N,3)."""
        return self.pos @ self.h.T

    def sort_spatially(self) -> None:
        """Renumber the particles along a space-filling order of the cell's bins, so
        that neighbours are near in memory (the contact loop reads them at random
        otherwise). Pairs and bonds are renumbered with their histories; the Verlet list
        is rebuilt at the next step. The physics is unchanged."""
        nb = max(1, int(round(self.n_particles ** (1.0 / 3.0) / 2.0)))
        cells = np.minimum((self.pos * nb).astype(np.int64), nb - 1)
        key = _morton(cells[:, 0], cells[:, 1], cells[:, 2])
        order = np.argsort(key, kind="stable")
        new_id = np.empty_like(order)
        new_id[order] = np.arange(order.size)
        for name in ("radius", "mass", "inertia", "pos", "vel", "spin", "ref_pos"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[order]))
        if self.n_bonds:
            bi, bj = new_id[self.bond_i], new_id[self.bond_j]
            lo, hi = np.minimum(bi, bj), np.maximum(bi, bj)
            swap = bi > bj
            disp = self.bond_disp.copy()
            disp[swap] *= -1.0  # the relative displacement of j w.r.t. i changes sign
            k = np.lexsort((hi, lo))
            self.bond_i = lo[k].astype(np.int32)
            self.bond_j = hi[k].astype(np.int32)
            for name, values in (("bond_ref", self.bond_ref), ("bond_disp", disp),
                                 ("bond_chi", self.bond_chi), ("bond_damage", self.bond_damage),
                                 ("bond_mode", self.bond_mode),
                                 ("bond_chi_grew", self.bond_chi_grew)):
                setattr(self, name, np.ascontiguousarray(values[k]))
        if self.pair_i.size:
            pi, pj = new_id[self.pair_i], new_id[self.pair_j]
            lo, hi = np.minimum(pi, pj), np.maximum(pi, pj)
            tang = self.tang.copy()
            tang[pi > pj] *= -1.0  # force on the new "i" is the opposite
            k = np.lexsort((hi, lo))
            self.pair_i = lo[k].astype(np.int32)
            self.pair_j = hi[k].astype(np.int32)
            self.tang = np.ascontiguousarray(tang[k])
            self.sliding = np.ascontiguousarray(self.sliding[k])
        self.needs_list = True

    def replace(self, **params) -> "Assembly":
        """A copy with some parameter objects replaced (e.g. ``contact=...``); the time
        step is kept unless the new parameters make it unstable."""
        new = self.copy()
        for key, value in params.items():
            if key not in _PARAMS:
                raise ValueError(f"replace: unknown parameter group {key!r}; valid are "
                                 f"{', '.join(_PARAMS)}")
            if not isinstance(value, _PARAMS[key]):
                raise ValueError(f"replace: {key} must be a {_PARAMS[key].__name__}")
            setattr(new, key, value)
        if {"particles", "contact", "bonds"} & set(params):
            new.omega_ref = 0.0  # other stiffnesses: measured again on first use
        new.time_step = min(new.time_step, new.stable_time_step())
        return new

    # ------------------------------------------------------------------ state
    def copy(self) -> "Assembly":
        new = object.__new__(Assembly)
        for name in STATE_ARRAYS:
            setattr(new, name, getattr(self, name).copy())
        for name in _PARAMS:
            setattr(new, name, getattr(self, name))
        new.time_step = self.time_step
        new.omega_ref = self.omega_ref
        new.needs_list = self.needs_list
        return new

    def restore(self, snapshot: "Assembly") -> None:
        """Overwrite this state with a snapshot's (copies its arrays)."""
        for name in STATE_ARRAYS:
            setattr(self, name, getattr(snapshot, name).copy())
        for name in _PARAMS:
            setattr(self, name, getattr(snapshot, name))
        self.time_step = snapshot.time_step
        self.omega_ref = snapshot.omega_ref
        self.needs_list = snapshot.needs_list

    def state_dict(self) -> dict:
        """Every array and parameter, as a flat dict of numpy arrays (copies)."""
        out = {name: getattr(self, name).copy() for name in STATE_ARRAYS}
        meta = {key: getattr(self, key).to_dict() for key in _PARAMS}
        meta["time_step"] = self.time_step
        meta["omega_ref"] = self.omega_ref
        meta["needs_list"] = self.needs_list
        out["meta_json"] = np.array(json.dumps(meta, sort_keys=True))
        return out

    @classmethod
    def from_state_dict(cls, data) -> "Assembly":
        """The state of :meth:`state_dict`; ValueError, before any kernel sees it, if the
        arrays or parameters are not those of a state (:func:`check_state_arrays`)."""
        check_state_arrays({name: np.asarray(data[name]) for name in STATE_ARRAYS
                            if name in data})
        if "meta_json" not in data:
            raise ValueError("state 'meta_json' is missing")
        try:
            meta = json.loads(str(data["meta_json"]))
            time_step = float(meta["time_step"])
            omega_ref = float(meta.get("omega_ref", 0.0))  # absent before protocol 4
            needs_list = meta["needs_list"]
        except (ValueError, KeyError, TypeError, RecursionError) as exc:
            raise ValueError(f"state 'meta_json' is not a state's parameters "
                             f"({type(exc).__name__}: {exc})") from None
        if not (np.isfinite(time_step) and time_step > 0):
            raise ValueError(f"state time_step = {time_step!r}: valid is finite and > 0 s")
        if not (np.isfinite(omega_ref) and omega_ref >= 0):
            raise ValueError(f"state omega_ref = {omega_ref!r}: valid is finite and >= 0")
        if not isinstance(needs_list, bool):
            raise ValueError(f"state needs_list = {needs_list!r}: valid is true or false")
        new = object.__new__(cls)
        for key, kind in _PARAMS.items():
            if not isinstance(meta.get(key), dict):
                raise ValueError(f"state 'meta_json' lacks the parameters '{key}'")
            try:
                setattr(new, key, kind.from_dict(meta[key], where=key))
            except TypeError as exc:
                raise ValueError(f"state parameters '{key}': {exc}") from None
        optional = dict(_OPTIONAL)
        for name in STATE_ARRAYS:
            if name in optional and name not in data:
                setattr(new, name, np.zeros(len(data[optional[name]]), np.int8))
            else:
                setattr(new, name, np.array(data[name]))
        new.time_step = time_step
        new.omega_ref = omega_ref
        new.needs_list = needs_list
        return new

    def save(self, path) -> None:
        """Write to ``path`` (.npz) atomically: a temporary file renamed into place."""
        path = os.fspath(path)
        directory = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(dir=directory, suffix=".tmp.npz")
        os.close(fd)
        try:
            np.savez(tmp, **self.state_dict())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise

    @classmethod
    def load(cls, path) -> "Assembly":
        with np.load(os.fspath(path), allow_pickle=False) as data:
            return cls.from_state_dict({k: data[k] for k in data.files})

    def bitwise_equal(self, other: "Assembly") -> bool:
        """True when every state array is identical bit for bit."""
        for name in STATE_ARRAYS:
            a, b = getattr(self, name), getattr(other, name)
            if a.shape != b.shape or a.dtype != b.dtype:
                return False
            if a.tobytes() != b.tobytes():
                return False
        return self.time_step == other.time_step


def cube(x) -> np.ndarray:
    """x³ element by element through the C library's pow. numpy's ``x ** 3`` calls it on a
    CPU without AVX-512 and SVML's pow on one with it, which differs in the last bit for
    some x; a packing prepared from such masses and box follows another DEM trajectory
    (the default run: 29 steps and 455 REV evaluations on an AVX-512 machine against the
    committed 22 and 284). With this, the same bits on both."""
    x = np.asarray(x, dtype=np.float64)
    return np.fromiter((math.pow(v, 3.0) for v in x.ravel()), np.float64,
                       x.size).reshape(x.shape)

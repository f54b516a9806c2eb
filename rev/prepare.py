"""Preparation of an REV: random loose packing → isotropic compression → bonds.

Protocol (deterministic by ``seed``):
1. radii uniform in [a_min, a_max] and positions by random sequential addition (no
   overlap) in a cube at solid fraction 0.25;
2. isotropic servo compression to σ0 with μ = 0 (a dense, isotropic packing), first at a
   fast compaction rate (an inertial number), then (particles renumbered along a space-filling curve for
   memory locality) at the quasi-static rate of the scene until balanced;
3. the target μ is switched on and the packing re-balanced at σ0;
4. bonds are created between every pair closer than r_i + r_j + gap, each with its
   current distance as reference (zero cohesive force at creation);
5. the strain reference h_ref is set to the prepared cell.

Prepared assemblies are cached on disk (``$FE2DEM_CACHE`` or ``~/.cache/fe2dem``) under a
hash of every parameter that changes the packing (not the bond strengths δn0, δt0, α, χ*:
:func:`preparing_bond_fields`), the seed, this protocol's version and the code.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import replace as dc_replace

import numpy as np
from numba import njit

from .engine import NON_FINITE, CellControl, run
from .neighbors import cell_list_pairs
from .stability import omega_max
from .params import BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams
from .state import Assembly

PROTOCOL_VERSION = 4
LOOSE_FRACTION = 0.25
#: servo rate cap while the gas compacts, as an inertial number at σ0 [-] (2000 /s at the
#: default scene); every setting of the protocol is dimensionless (ratios, inertial
#: numbers, step counts), so scaling every stiffness and σ0 together or changing the
#: length unit prepares the same packing in the scene's own units
COMPACTION_INERTIAL_NUMBER = 0.014
BALANCE_TOL = 1e-3           # unbalanced-force ratio at the end of each phase
STRESS_TOL = 0.01            # relative stress error at the end of each phase


@njit(cache=True, inline="always")
def _overlaps(s, pos, q, rsum, box):
    """True when a sphere at reduced position ``s`` overlaps placed sphere ``q`` (cubic
    box of side ``box``, minimum image), ``rsum`` the sum of their radii."""
    d2 = 0.0
    for k in range(3):
        ds = s[k] - pos[q, k]
        ds -= np.floor(ds + 0.5)
        d2 += (ds * box) ** 2
    return d2 < rsum * rsum


@njit(cache=True)
def _random_sequential_addition(radius, box, seed_positions):
    """Place spheres one by one at candidate positions (rows of ``seed_positions``,
    reduced coordinates), skipping candidates that overlap an earlier sphere.
    Returns (positions (N,3) reduced, candidates used) or (…, -1) if candidates ran out."""
    n = radius.shape[0]
    rmax = radius.max()
    nb = max(1, int(box / (2.0 * rmax)))
    cell_head = -np.ones(nb * nb * nb, np.int64)
    nxt = -np.ones(n, np.int64)
    pos = np.empty((n, 3))
    used = 0
    placed = 0
    m = seed_positions.shape[0]
    while placed < n:
        if used >= m:
            return pos, -1
        s = seed_positions[used]
        used += 1
        c0 = int(s[0] * nb) % nb
        c1 = int(s[1] * nb) % nb
        c2 = int(s[2] * nb) % nb
        ok = True
        if nb < 3:  # tiny box: the 27 bins would overlap; check every placed sphere
            for q in range(placed):
                if _overlaps(s, pos, q, radius[placed] + radius[q], box):
                    ok = False
                    break
        else:
            for o0 in range(-1, 2):
                for o1 in range(-1, 2):
                    for o2 in range(-1, 2):
                        cb = (((c0 + o0) % nb) * nb + (c1 + o1) % nb) * nb + (c2 + o2) % nb
                        q = cell_head[cb]
                        while q >= 0:
                            if _overlaps(s, pos, q, radius[placed] + radius[q], box):
                                ok = False
                                break
                            q = nxt[q]
                        if not ok:
                            break
                    if not ok:
                        break
                if not ok:
                    break
        if ok:
            for k in range(3):
                pos[placed, k] = s[k]
            cb = (c0 * nb + c1) * nb + c2
            nxt[placed] = cell_head[cb]
            cell_head[cb] = placed
            placed += 1
    return pos, used


def loose_assembly(particles: ParticleParams, contact: ContactParams, bonds: BondParams,
                   dynamics: DynamicsParams, servo: ServoParams, seed: int) -> Assembly:
    """Random non-overlapping spheres in a cube at solid fraction 0.25 (step 1)."""
    rng = np.random.default_rng(seed)
    n = particles.n_particles
    radius = rng.uniform(particles.radius_min, particles.radius_max, n)
    box = float((np.sum(4.0 / 3.0 * np.pi * radius ** 3) / LOOSE_FRACTION) ** (1.0 / 3.0))
    candidates = rng.random((200 * n, 3))
    pos, used = _random_sequential_addition(radius, box, candidates)
    if used < 0:
        raise RuntimeError("random sequential addition ran out of candidates")
    return Assembly(particles, contact, bonds, dynamics, servo, radius, pos, box * np.eye(3))


def unstable_message(a: Assembly) -> str:
    """The error for a dt_fraction above the stability limit of ``a``'s network."""
    from .stability import NETWORK_MARGIN
    scale = float(np.sqrt(a.mass.min() / a._k_max()))
    omega = a.reference_omega()
    limit = a.max_stable_time_step() / scale  # the guard's own bound, as a dt_fraction
    return (f"dt_fraction = {a.dynamics.dt_fraction!r} is out of range for this packing: "
            f"valid is in (0, {limit:.3f}] (its stiffest mode has "
            f"omega_max*sqrt(m_min/k_max) = {omega * scale:.2f}; leapfrog needs "
            f"omega_max*dt < 2, with a {NETWORK_MARGIN - 1:.0%} margin for the network's growth)")


def _balance(a: Assembly, control: CellControl, max_steps: int, what: str):
    result = run(a, control, max_steps, stop="balanced", tol=BALANCE_TOL,
                 stress_tol=STRESS_TOL, check_every=200)
    if result.status == NON_FINITE:
        a.omega_ref = 0.0
        if a.is_finite() and not a.time_step_stable():
            raise ValueError(unstable_message(a))
        raise ValueError(
            f"preparation: {what} diverged (NaN/Inf): dt_fraction = "
            f"{a.dynamics.dt_fraction!r} is probably above the stability limit of the "
            f"packing (valid is typically <= 0.45)")
    if not result.ok:
        raise RuntimeError(
            f"preparation: {what} did not balance within {max_steps} steps "
            f"(unbalanced {result.unbalanced:.2e}, stress error {result.stress_error:.2e})")
    return result


def create_bonds(a: Assembly) -> None:
    """Bond every pair closer than r_i + r_j + gap, reference = current distance."""
    b = a.bonds
    if not b.active:
        return
    skin = max(b.gap, 1e-12 * a.particles.radius_mean)
    pi, pj = cell_list_pairs(a.pos, a.radius, a.h, skin)
    ds = a.pos[pj] - a.pos[pi]
    ds -= np.floor(ds + 0.5)
    dist = np.sqrt(((ds @ a.h.T) ** 2).sum(axis=1))
    keep = dist < a.radius[pi] + a.radius[pj] + b.gap
    a.bond_i = pi[keep].astype(np.int32)
    a.bond_j = pj[keep].astype(np.int32)
    a.bond_ref = dist[keep].copy()
    nb = a.bond_i.shape[0]
    a.bond_disp = np.zeros((nb, 3))
    a.bond_chi = np.ones(nb)
    a.bond_damage = np.zeros(nb)
    a.bond_mode = -np.ones(nb, np.int8)
    a.bond_chi_grew = np.zeros(nb, np.int8)


def _code_fingerprint() -> str:
    """Hash of the sources that decide a prepared state (the kernels, the protocol) and
    of the numba/numpy versions: a cache entry made by other code is never reused."""
    import numba
    here = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256(f"numba {numba.__version__} numpy {np.__version__}".encode())
    contact = sorted(os.path.join("contact", name)
                     for name in os.listdir(os.path.join(here, "contact"))
                     if name.endswith(".py"))  # every contact law
    for name in (*contact, "forces.py", "engine.py", "neighbors.py", "damage.py",
                 "state.py", "prepare.py", "params.py", "stability.py"):
        with open(os.path.join(here, name), "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()[:16]


def preparing_bond_fields(bonds: BondParams) -> dict:
    """The bond parameters that change a prepared packing: whether bonds exist, their
    stiffnesses (through the time step and the measured ω_max) and the creation gap. The
    strengths δn0, δt0, α and χ* act only once the REV is loaded (bonds are created last,
    at zero force, with χ = 1), so a χ* or δ0 series shares one packing per seed."""
    return {"active": bonds.active, "kn": bonds.kn, "kt": bonds.kt, "gap": bonds.gap}


def cache_key(particles, contact, bonds, dynamics, servo, sigma0, seed) -> str:
    payload = {
        "version": PROTOCOL_VERSION,
        "code": _code_fingerprint(),
        "particles": particles.to_dict(), "contact": contact.to_dict(),
        "bonds": preparing_bond_fields(bonds), "dynamics": dynamics.to_dict(),
        "servo": servo.to_dict(), "sigma0": float(sigma0), "seed": int(seed),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


def cache_dir() -> str:
    return os.environ.get("FE2DEM_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "fe2dem"))


def prepare(particles: ParticleParams | None = None, contact: ContactParams | None = None,
            bonds: BondParams | None = None, dynamics: DynamicsParams | None = None,
            servo: ServoParams | None = None, *, sigma0: float = 20e6, seed: int = 0,
            max_steps: int = 2_000_000, cache: bool = True) -> Assembly:
    """A prepared REV at isotropic stress −sigma0·I, bonded if ``bonds.active``.

    Deterministic by ``seed``; cached on disk unless ``cache=False``.
    """
    particles = particles or ParticleParams()
    contact = contact or ContactParams()
    bonds = bonds if bonds is not None else BondParams()
    dynamics = dynamics or DynamicsParams()
    servo = servo or ServoParams()
    if not (np.isfinite(sigma0) and sigma0 > 0):
        raise ValueError(f"sigma0 = {sigma0!r} is out of range: valid is > 0 Pa")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ValueError(f"seed = {seed!r} is out of range: valid is an integer >= 0")
    path = None
    if cache:
        key = cache_key(particles, contact, bonds, dynamics, servo, sigma0, seed)
        path = os.path.join(cache_dir(), f"rev-{key}.npz")
        if os.path.exists(path):
            a = Assembly.load(path)
            # the entry may come from a scene with other bond strengths (same packing)
            a.bonds = bonds
            return a

    a = loose_assembly(particles, dc_replace(contact, friction=0.0), bonds, dynamics,
                       servo, seed)
    iso = CellControl.isotropic(sigma0)
    # 2. fast compaction of the gas, then quasi-static balance at sigma0 (μ = 0)
    a.servo = dc_replace(servo, max_inertial_number=max(COMPACTION_INERTIAL_NUMBER,
                                                        servo.max_inertial_number))
    _balance(a, iso, max_steps, "frictionless compaction")
    a.sort_spatially()  # neighbours near in memory from here on
    a.servo = servo
    _balance(a, iso, max_steps, "frictionless balance at sigma0")
    # 3. the scene's friction
    a.contact = contact
    _balance(a, iso, max_steps, "balance at sigma0 with friction")
    # 4-5. bonds at the prepared state; zero strain here
    create_bonds(a)
    # the stiffest mode of the bonded network bounds the time step of every later call
    a.omega_ref = omega_max(a)
    if not a.time_step_stable():
        raise ValueError(unstable_message(a))
    a.vel[:] = 0.0
    a.spin[:] = 0.0
    a.hdot[:] = 0.0
    a.servo_int[:] = 0.0
    a.h_ref = a.h.copy()
    a.counters[0] = 0
    if path is not None:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        a.save(path)
    return a

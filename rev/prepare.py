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

A cache entry proves its content: it holds its key and a SHA-256 digest of the key and of
every array (:func:`content_digest`), and is read only if it is a regular file (never
opened if it is a FIFO or a device), a complete .npz, of this key, of this digest, with
the parameters asked for and arrays a kernel may see (:func:`rev.state.check_state_arrays`:
indices in range, lengths consistent). Any other entry (truncated, bit-flipped, zeroed,
another packing's, from older code) is prepared again, saying so in one line on stderr, and
replaced. A cache that cannot be written (a read-only folder, ``FE2DEM_CACHE`` a file, a
dangling link or empty) is said so once, and the run goes on without caching.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import stat
import sys
import tempfile
from dataclasses import replace as dc_replace

import numpy as np
from numba import njit

from .engine import NON_FINITE, CellControl, run
from .neighbors import cell_list_pairs
from .stability import omega_max
from .params import BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams
from .state import Assembly, cube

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
    box = float((np.sum(4.0 / 3.0 * np.pi * cube(radius)) / LOOSE_FRACTION) ** (1.0 / 3.0))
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
    for name in (*contact, "forces.py", "pair_kernels.py", "engine.py", "neighbors.py",
                 "damage.py", "state.py", "prepare.py", "params.py", "stability.py"):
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


CACHE_FORMAT = 1  # a cache entry: the state's arrays, "cache_key" and "cache_digest"
_said: set = set()


def _say(message: str) -> None:
    """One line on stderr, once per process."""
    if message not in _said:
        _said.add(message)
        print(message, file=sys.stderr, flush=True)


def cache_dir() -> str:
    """``$FE2DEM_CACHE`` as set (possibly empty), else ``~/.cache/fe2dem``."""
    return os.environ.get("FE2DEM_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "fe2dem"))


def usable_cache_dir() -> str | None:
    """The cache folder, or None (said on stderr) when it cannot hold a cache at all:
    ``FE2DEM_CACHE`` empty, or naming something that is not a folder (a file, a dangling
    link). A folder that cannot be written is still read (:func:`prepare` says so when
    its write fails)."""
    directory = cache_dir()
    if not directory:
        _say("fe2dem: FE2DEM_CACHE is empty: preparing without a packing cache")
        return None
    if os.path.lexists(directory) and not os.path.isdir(directory):
        what = "a dangling symbolic link" if not os.path.exists(directory) \
            else "not a folder"
        _say(f"fe2dem: the packing cache {directory} is {what}: preparing without a "
             f"packing cache")
        return None
    return directory


def content_digest(key: str, arrays: dict) -> str:
    """SHA-256 of a cache entry's key and of every array (name, dtype, shape, bytes)."""
    h = hashlib.sha256(f"fe2dem packing cache {CACHE_FORMAT} {key}".encode())
    for name in sorted(arrays):
        value = np.ascontiguousarray(arrays[name])
        h.update(f"\0{name}\0{value.dtype.str}\0{value.shape}\0".encode())
        h.update(value.tobytes())
    return h.hexdigest()


class DamagedEntry(ValueError):
    """A cache entry that is not the packing of its key (the reason in words)."""


def _read_regular(path: str) -> bytes | None:
    """The bytes of the regular file ``path``; None if there is none. A FIFO, a device or
    a folder there is never opened for reading (DamagedEntry)."""
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError as exc:
        raise DamagedEntry(f"cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else \
            "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        raise DamagedEntry(f"is {kind}")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise DamagedEntry(f"cannot be read ({exc.strerror or exc})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise DamagedEntry("changed while it was opened")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            return fh.read()
    except OSError as exc:
        raise DamagedEntry(f"cannot be read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def load_entry(path: str, key: str) -> Assembly | None:
    """The packing the cache holds under ``key`` at ``path``; None if there is none;
    DamagedEntry if what is there is not the packing of this key."""
    raw = _read_regular(path)
    if raw is None:
        return None
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except Exception as exc:  # truncated, bit-flipped, zeroed, pickled: not an .npz of arrays
        words = str(exc).split(". ")[0]  # numpy's pickle refusal goes on with advice
        raise DamagedEntry(f"is not a complete .npz file ({type(exc).__name__}: {words})") \
            from None
    stored_key = str(arrays.pop("cache_key", ""))
    stored_digest = str(arrays.pop("cache_digest", ""))
    if not stored_digest:
        raise DamagedEntry("holds no digest of its content")
    if stored_key != key:
        raise DamagedEntry(f"holds the packing of another key ({stored_key[:24]!r})")
    if content_digest(key, arrays) != stored_digest:
        raise DamagedEntry("does not match the digest of its content")
    try:
        return Assembly.from_state_dict(arrays)  # checks the arrays (check_state_arrays)
    except ValueError as exc:
        raise DamagedEntry(f"does not hold a valid state ({exc})") from None


def store_entry(a: Assembly, path: str, key: str) -> bool:
    """Write ``a`` as the cache entry ``path`` of ``key`` atomically (a temporary file
    renamed into place, so a reader sees the old entry or the new one). False (said on
    stderr) when the cache cannot be written."""
    directory = os.path.dirname(path)
    arrays = a.state_dict()
    arrays["cache_key"] = np.array(key)
    arrays["cache_digest"] = np.array(content_digest(key, a.state_dict()))
    tmp = None
    try:
        os.makedirs(directory, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".rev-", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
        tmp = None
        return True
    except OSError as exc:
        _say(f"fe2dem: the packing cache {directory} cannot be written "
             f"({exc.strerror or exc}): running without caching")
        return False
    finally:
        if tmp is not None:
            try:
                os.remove(tmp)
            except OSError:
                pass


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
    directory = usable_cache_dir() if cache else None
    if directory is not None:
        key = cache_key(particles, contact, bonds, dynamics, servo, sigma0, seed)
        path = os.path.join(directory, f"rev-{key}.npz")
        try:
            a = load_entry(path, key)
            if a is not None and not _same_scene(a, particles, contact, bonds, dynamics,
                                                 servo):
                raise DamagedEntry("holds the packing of other parameters")
        except DamagedEntry as exc:
            _say(f"fe2dem: packing cache entry {path} {exc}: preparing it again")
            a = None
        if a is not None:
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
        store_entry(a, path, key)
    return a


def _same_scene(a: Assembly, particles, contact, bonds, dynamics, servo) -> bool:
    """True when the prepared ``a`` is of these parameters (its bond strengths aside)."""
    return (a.particles == particles and a.contact == contact and a.dynamics == dynamics
            and a.servo == servo
            and preparing_bond_fields(a.bonds) == preparing_bond_fields(bonds)
            and a.n_particles == particles.n_particles)

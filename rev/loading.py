"""Standalone REV loadings built on :func:`rev.engine.run`.

- :func:`deform` — an FE² call: a prescribed 3×3 strain (total, relative to h_ref) reached
  at constant rate over ``n_steps``, then relaxation at fixed cell until the
  unbalanced-force ratio is below ``relax_tol`` or ``relax_max_steps`` is hit.
- :func:`biaxial` — the paper's biaxial test: ε̇xx prescribed (compression), εyy = 0,
  σzz held at −σ3, no shear; returns a table along the path.
"""
from __future__ import annotations

import csv
import os
import tempfile
import time

import numpy as np

from .diagnostics import PRESSURE_FLOOR, inertial_number, measure
from .engine import CellControl, run
from .state import Assembly
from .status import RevStatus

CURVE_COLUMNS = (
    "step", "eps_xx", "eps_yy", "eps_zz", "sig_xx", "sig_yy", "sig_zz", "sig_xy",
    "sig_xz", "sig_yz", "unbalanced", "inertial_number", "coordination", "n_sliding",
    "kinetic_energy", "bonds_intact", "bonds_damaged", "bonds_broken", "broken_opening",
    "broken_shear", "mean_damage", "servo_error_max", "held_steps",
)
#: biaxial: the axial loading pauses while σzz is further than this from −σ3 (relative)
HOLD_TOL = 0.005
#: biaxial: the pauses of one record may take at most this many times its loading steps
MAX_HOLD_FACTOR = 50


def deform(assembly: Assembly, strain, n_steps: int, *, relax_tol: float = 1e-3,
           relax_max_steps: int = 20000, check_every: int = 50) -> dict:
    """Bring the cell to the total small strain ``strain`` (3,3) [-] (relative to h_ref)
    at constant rate over ``n_steps`` DEM steps, then relax at fixed cell.

    Returns the diagnostics of :func:`rev.diagnostics.measure` plus ``status`` (a
    :class:`rev.status.RevStatus`, 0 ok), ``load_steps``, ``relax_steps``, ``inertial_number``
    of the loading phase and ``broken_opening_call``/``broken_shear_call`` (bonds broken
    during this call).

    Guards (a status, never a crash): a state with NaN/Inf (``NON_FINITE``) or a time
    step above :meth:`Assembly.max_stable_time_step` (``UNSTABLE_TIME_STEP``) is not run
    at all; NaN/Inf appearing in forces or positions during the run gives ``NON_FINITE``.
    """
    strain = np.asarray(strain, float).reshape(3, 3)
    if not np.all(np.isfinite(strain)):
        raise ValueError("strain: every component must be finite")
    if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 1):
        raise ValueError(f"n_steps = {n_steps!r} is out of range: valid is an integer >= 1")
    refused = precheck(assembly)
    if refused:
        return not_run(assembly, refused)
    strain = 0.5 * (strain + strain.T)
    increment = strain - assembly.strain()
    rate = increment / (n_steps * assembly.time_step)
    loading = run(assembly, CellControl.strain_rate(rate), int(n_steps))
    broken_opening, broken_shear = loading.broken_opening, loading.broken_shear
    status = loading.status
    relax_steps = 0
    if status == RevStatus.OK:
        # land exactly on the target cell (the rate integration is exact up to rounding).
        # ḣ is left as the loading set it: the engine applies a step's cell motion to the
        # tangential springs at the next force evaluation, so the relaxation's first step
        # is the one that carries the last loading step's affine increment (zeroing ḣ here
        # would lose 1/n_steps of every tangential and bond-shear increment); the fixed
        # control then sets ḣ = 0 from that step on.
        assembly.h[:] = (np.eye(3) + strain) @ assembly.h_ref
        relax = run(assembly, CellControl.fixed(), int(relax_max_steps), stop="balanced",
                    tol=relax_tol, check_every=check_every)
        relax_steps = relax.steps
        if relax_steps == 0:  # no step took the cell motion: the state keeps none
            assembly.hdot[:] = 0.0
        broken_opening += relax.broken_opening
        broken_shear += relax.broken_shear
        status = relax.status
    out = measure(assembly)
    rate_norm = float(np.sqrt(np.sum(rate ** 2)))
    out.update(status=RevStatus(status), load_steps=loading.steps, relax_steps=relax_steps,
               # at least at the floor the loading rate uses: finite for an REV that lost
               # its pressure (seen: a frictionless debonded packing at 2 % axial strain,
               # whose field was inf)
               inertial_number=inertial_number(assembly, rate_norm,
                                               max(out["mean_pressure"], PRESSURE_FLOOR)),
               broken_opening_call=broken_opening, broken_shear_call=broken_shear)
    if not np.all(np.isfinite(out["stress"])) or not assembly.is_finite():
        out["status"] = RevStatus.NON_FINITE
    return out


def precheck(assembly: Assembly) -> RevStatus:
    """``OK`` if ``assembly`` may be run, else the status that refuses it (see :func:`deform`)."""
    if not assembly.is_finite():
        return RevStatus.NON_FINITE
    if not assembly.time_step_stable():
        return RevStatus.UNSTABLE_TIME_STEP
    return RevStatus.OK


def not_run(assembly: Assembly, status: int) -> dict:
    """The output of a :func:`deform` that did not run, with the ``status`` that refused it
    (no contact search on a bad state)."""
    nan = float("nan")
    return {"stress": np.full((3, 3), nan), "strain": np.full((3, 3), nan),
            "mean_pressure": nan, "unbalanced": nan, "n_contacts": 0, "n_sliding": 0,
            "coordination": 0.0, "mechanical_coordination": 0.0, "kinetic_energy": nan,
            "n_bonds": assembly.n_bonds, "bonds_intact": 0, "bonds_damaged": 0,
            "bonds_broken": 0, "broken_opening": 0, "broken_shear": 0, "mean_damage": nan,
            "step": assembly.step, "status": RevStatus(status), "load_steps": 0, "relax_steps": 0,
            "inertial_number": nan, "broken_opening_call": 0, "broken_shear_call": 0}


def biaxial_rate(assembly: Assembly, sigma3: float, inertial: float) -> float:
    """Axial strain rate [1/s] that gives the inertial number ``inertial`` at p = σ3."""
    return assembly.inertial_rate(inertial, sigma3)


def biaxial(assembly: Assembly, *, sigma3: float = 20e6, axial_strain: float = 0.05,
            strain_rate: float | None = None, steps: int | None = None,
            inertial: float = 1e-3, n_records: int = 100, progress=None,
            hold_tol: float = HOLD_TOL) -> dict:
    """Biaxial compression of ``assembly`` (advanced in place).

    ``axial_strain`` > 0 is the compressive axial strain to reach; the rate is
    ``strain_rate`` [1/s] if given, else the one making the total ``steps``, else the one
    giving inertial number ``inertial`` at p = σ3. Records ``n_records`` + 1 rows
    (including the start); strains are relative to the start of the test, tension
    positive (so eps_xx < 0). ``progress(done, total)`` is called after each record.

    σzz is held at −σ3 through bond avalanches: while it is off by more than ``hold_tol``
    (relative; 0 = never pause) the axial loading pauses and the servo alone acts, so the
    path is the same strain path, travelled with stops. Each row records the largest
    relative servo error over every step since the previous row (``servo_error_max``)
    and the steps paused (``held_steps``).
    Returns a dict of arrays with the keys of ``CURVE_COLUMNS`` plus ``wall_time``.
    """
    for name, value, ok, valid in (
            ("sigma3", sigma3, np.isfinite(sigma3) and sigma3 > 0, "> 0 Pa"),
            ("axial_strain", axial_strain, np.isfinite(axial_strain) and 0 < axial_strain < 0.5,
             "in (0, 0.5)"),
            ("n_records", n_records, isinstance(n_records, int) and n_records >= 1, "an integer >= 1"),
            ("inertial", inertial, np.isfinite(inertial) and 0 < inertial <= 0.1, "in (0, 0.1]"),
            ("hold_tol", hold_tol, np.isfinite(hold_tol) and 0 <= hold_tol < 1, "in [0, 1)")):
        if not ok:
            raise ValueError(f"{name} = {value!r} is out of range: valid is {valid}")
    dt = assembly.time_step
    if strain_rate is not None:
        if not (np.isfinite(strain_rate) and strain_rate > 0):
            raise ValueError(f"strain_rate = {strain_rate!r} is out of range: valid is > 0 1/s")
        rate = float(strain_rate)
    elif steps is not None:
        if not (isinstance(steps, (int, np.integer)) and steps >= n_records):
            raise ValueError(f"steps = {steps!r} is out of range: valid is an integer >= n_records")
        rate = axial_strain / (steps * dt)
    else:
        rate = biaxial_rate(assembly, sigma3, inertial)
    total_steps = max(n_records, int(round(axial_strain / (rate * dt))))
    per_record = total_steps // n_records
    rate = axial_strain / (per_record * n_records * dt)  # land exactly on axial_strain
    control = CellControl.biaxial(-rate, sigma3)
    strain0 = assembly.strain()
    rows = {k: [] for k in CURVE_COLUMNS}
    t0 = time.perf_counter()

    def record(inertial_number_now, servo_error, held):
        m = measure(assembly)
        # the worst over the steps (each measured before its move) and this state
        servo_error = max(servo_error, abs(m["stress"][2, 2] + sigma3) / sigma3)
        e = m["strain"] - strain0
        s = m["stress"]
        values = dict(step=m["step"], eps_xx=e[0, 0], eps_yy=e[1, 1], eps_zz=e[2, 2],
                      sig_xx=s[0, 0], sig_yy=s[1, 1], sig_zz=s[2, 2], sig_xy=s[0, 1],
                      sig_xz=s[0, 2], sig_yz=s[1, 2], unbalanced=m["unbalanced"],
                      inertial_number=inertial_number_now, coordination=m["coordination"],
                      n_sliding=m["n_sliding"], kinetic_energy=m["kinetic_energy"],
                      servo_error_max=servo_error, held_steps=held)
        for key in ("bonds_intact", "bonds_damaged", "bonds_broken", "broken_opening",
                    "broken_shear", "mean_damage"):
            values[key] = m[key]
        for key in CURVE_COLUMNS:
            rows[key].append(values[key])
        return m

    m = record(0.0, 0.0, 0)
    max_hold = MAX_HOLD_FACTOR * per_record if hold_tol > 0 else 0
    for k in range(n_records):
        result = run(assembly, control, per_record, hold_tol=hold_tol, max_hold=max_hold)
        if not result.ok:
            raise RuntimeError(f"biaxial: the REV failed at record {k}: status {result.status}")
        if result.steps - result.held_steps < per_record:
            raise RuntimeError(
                f"biaxial: sigma_zz could not be brought back within hold_tol = {hold_tol} "
                f"of -sigma3 in {max_hold} paused steps at record {k} (servo error "
                f"{result.stress_error:.2e}); a softer or smaller REV, or a larger hold_tol")
        p = max(-float(np.trace(m["stress"])) / 3.0, 1.0)
        m = record(inertial_number(assembly, rate, p), result.worst_servo_error,
                   result.held_steps)
        if progress is not None:
            progress(k + 1, n_records)
    table = {k: np.asarray(v) for k, v in rows.items()}
    table["wall_time"] = time.perf_counter() - t0
    return table


def write_csv(table: dict, path, columns=CURVE_COLUMNS) -> None:
    """Write a curve table as CSV atomically (temporary file renamed into place)."""
    path = os.fspath(path)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".csv.tmp")
    from .files import new_file_mode
    os.fchmod(fd, new_file_mode())  # the user's umask, not mkstemp's 0o600
    with os.fdopen(fd, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for row in zip(*(table[c] for c in columns)):
            writer.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else int(v)
                             for v in row])
    os.replace(tmp, path)

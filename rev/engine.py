"""Time stepping with cell control: the one machinery behind every REV loading.

Each step (leapfrog): forces at the current configuration (:mod:`rev.forces`), Cundall
local damping of the net force and torque, velocities and spins, reduced positions
(s += h⁻¹·v·dt), then the cell. The cell follows ḣ = ε̇·h_ref, with ε̇ symmetric and
each component either prescribed (a strain rate) or servo-controlled to a target stress,
so that the small strain ε = sym(h·h_ref⁻¹) − I evolves exactly linearly under a
prescribed rate. The velocity gradient seen by the contacts is L = ḣ·h⁻¹.

The Verlet list is rebuilt inside the loop when :func:`rev.neighbors.needs_rebuild`
says so; no Python runs per step (only a call every :data:`POLL_EVERY` steps that
lets due signal handlers run, so that a long call can be interrupted).

The kernel :func:`_step_loop` takes typed packs: those of the force kernels
(:func:`rev.forces.kernel_packs`: the law's constants, particles, contacts, bonds, and
the outputs) and its own, :class:`Cell`, :class:`Dynamics` (run-constant integration
parameters) and :class:`Control` (one run's cell control and stop rule), all built by
:func:`run` from the Assembly.

Stop rules (deterministic): ``STOP_STEPS`` runs exactly ``max_steps``; ``STOP_BALANCED``
checks every ``check_every`` steps and stops when the unbalanced-force ratio is below
``tol`` and every stress-controlled component is within ``stress_tol`` (relative) of its
target, or at ``max_steps``.
"""
from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np
from numba import njit, objmode

from .contact import stiffness_bound
from .forces import Contacts, kernel_packs, output_buffers, scratch_of, step_forces, \
    N_CONTACTS, SUM_CONTACT_FORCE, SUM_BOND_FORCE, N_BOND_FORCES
from .neighbors import cell_list_pairs, cell_widths, inverse3, max_displacement2, rebuild_due, \
    transfer_history
from .state import Assembly
from .status import RevStatus, describe

STOP_STEPS, STOP_BALANCED = 0, 1
#: DEM steps between two visits of the interpreter from :func:`_step_loop`, where the
#: signal handlers that are due run (a KeyboardInterrupt from one, the second
#: SIGTERM/SIGINT of a run, leaves the kernel there: :func:`run` raises it); nothing of
#: the state is touched, so the results are those of an uninterrupted loop bit for bit
POLL_EVERY = 256


def _poll_signals() -> None:
    """Nothing: being Python, a call of it lets the interpreter run due signal handlers."""
# status codes of a run: the REV's one vocabulary (rev/status.py)
OK, NOT_BALANCED, NON_FINITE, CELL_TOO_SMALL = (RevStatus.OK, RevStatus.NOT_BALANCED,
                                                RevStatus.NON_FINITE, RevStatus.CELL_TOO_SMALL)
STATUS_NAMES = {s: describe(s) for s in RevStatus}
# the same codes as plain ints, for the compiled kernel (numba freezes module globals)
_OK, _NOT_BALANCED, _NON_FINITE, _CELL_TOO_SMALL = int(OK), int(NOT_BALANCED), \
    int(NON_FINITE), int(CELL_TOO_SMALL)


@dataclass
class CellControl:
    """Per-component control of the cell: ``stress_controlled[a, b]`` selects a servo to
    ``target[a, b]`` [Pa] (tension positive), otherwise ``rate[a, b]`` [1/s] is the
    prescribed strain rate. Only the upper triangle is read (ε̇ is symmetric)."""

    stress_controlled: np.ndarray = field(default_factory=lambda: np.zeros((3, 3), bool))
    rate: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    target: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    def __post_init__(self):
        self.stress_controlled = np.asarray(self.stress_controlled, bool).reshape(3, 3)
        self.rate = np.asarray(self.rate, float).reshape(3, 3)
        self.target = np.asarray(self.target, float).reshape(3, 3)
        if not (np.all(np.isfinite(self.rate)) and np.all(np.isfinite(self.target))):
            raise ValueError("CellControl: rate and target must be finite")

    @classmethod
    def isotropic(cls, pressure: float) -> "CellControl":
        """Servo of the three normal stresses to −pressure, no shear."""
        if not pressure > 0:
            raise ValueError(f"pressure = {pressure!r} is out of range: valid is > 0 Pa")
        mask = np.eye(3, dtype=bool)
        return cls(mask, np.zeros((3, 3)), -pressure * np.eye(3))

    @classmethod
    def fixed(cls) -> "CellControl":
        """No cell motion (relaxation)."""
        return cls()

    @classmethod
    def strain_rate(cls, rate) -> "CellControl":
        """Every component prescribed."""
        rate = np.asarray(rate, float).reshape(3, 3)
        return cls(np.zeros((3, 3), bool), 0.5 * (rate + rate.T), np.zeros((3, 3)))

    @classmethod
    def biaxial(cls, axial_rate: float, sigma3: float) -> "CellControl":
        """ε̇xx prescribed, ε̇yy = 0, σzz servo-controlled to −sigma3, no shear."""
        mask = np.zeros((3, 3), bool)
        mask[2, 2] = True
        rate = np.zeros((3, 3))
        rate[0, 0] = axial_rate
        target = np.zeros((3, 3))
        target[2, 2] = -sigma3
        return cls(mask, rate, target)


Cell = namedtuple("Cell", ("h", "hdot", "h_ref", "servo_int"))
Cell.__doc__ = """The periodic cell: h (3,3) [m], its rate hdot (3,3) [m/s], the zero-strain
reference h_ref (3,3) and the servo's integral term servo_int (3,3) [1/s]."""

Dynamics = namedtuple("Dynamics", ("damping", "skin", "servo_gain", "servo_integral",
                                   "max_rate"))
Dynamics.__doc__ = """Run-constant parameters of the integration (float64): Cundall damping
[-], the Verlet skin [m], the servo's gain, integral gain [-] and rate cap [1/s] (:func:`servo_rate_cap`)."""

Control = namedtuple("Control", ("controlled", "rate", "target", "max_steps", "stop_rule",
                                 "tol", "stress_tol", "check_every", "hold_tol", "max_hold"))
Control.__doc__ = """One run's cell control and stop rule: controlled (3,3) bool, rate (3,3)
[1/s], target (3,3) [Pa] (:class:`CellControl`); max_steps, stop_rule (STOP_STEPS or
STOP_BALANCED) and check_every (int64); tol, stress_tol (float64); hold_tol (float64) and
max_hold (int64): while a servo component is off its target by more than hold_tol
(relative; 0 = never), the prescribed components pause (rate 0) and the step does not
count towards max_steps, for at most max_hold such steps in the run."""


@njit(cache=True, error_model="numpy")
def _step_loop(law, particles, cell, contacts, bonds, dynamics, control, out, counters,
               report):
    """Advance up to ``control.max_steps``; returns (steps_done, status, contacts), the
    last the :class:`~rev.forces.Contacts` of the final Verlet list (rebuilt lists are new
    arrays).

    Packs: ``law`` the law's ``Params`` (:func:`rev.contact.law_params`), ``particles``
    :class:`~rev.forces.Particles`, ``cell`` :class:`Cell`, ``contacts``
    :class:`~rev.forces.Contacts`, ``bonds`` :class:`~rev.forces.Bonds` (its ``chi_grew``
    is cleared here, then marks the bonds whose χ grew during this call), ``dynamics``
    :class:`Dynamics`, ``control`` :class:`Control`, ``out`` :class:`~rev.forces.Outputs`;
    counters (2,) int64 [step, rebuilds] advanced in place.
    ``report`` (8,) receives: [unbalanced ratio at the last check, max stress error of the
    servo components (relative), max |ε̇| used [1/s], number of broken-by-opening, broken-
    by-shear during the call, rebuilds during the call, steps held (prescribed components
    paused, :data:`Control`), the largest relative servo error over every step (servo
    runs only)].
    """
    pos = particles.pos
    vel = particles.vel
    spin = particles.spin
    radius = particles.radius
    h = cell.h
    hdot = cell.hdot
    h_ref = cell.h_ref
    servo_int = cell.servo_int
    ref_pos = contacts.ref_pos
    ref_h = contacts.ref_h
    force = out.force
    torque = out.torque
    stress_sum = out.stress_sum
    stiff_diag = out.stiff_diag
    counts = out.counts
    sums = out.sums
    controlled = control.controlled
    rate = control.rate
    target = control.target
    max_steps = control.max_steps
    stop_rule = control.stop_rule
    tol = control.tol
    stress_tol = control.stress_tol
    check_every = control.check_every
    hold_tol = control.hold_tol
    dt = law.dt
    damping = dynamics.damping
    skin = dynamics.skin
    servo_gain = dynamics.servo_gain
    servo_integral = dynamics.servo_integral
    max_rate = dynamics.max_rate
    bonds.chi_grew[:] = 0
    n = pos.shape[0]
    n_broken_opening = 0
    n_broken_shear = 0
    rebuilds = 0
    max_rate_used = 0.0
    unbalanced = np.inf
    stress_err = 0.0
    edot = np.zeros((3, 3))
    L = np.zeros((3, 3))
    dt_over_mass = dt / particles.mass
    dt_over_inertia = dt / particles.inertia
    status = _NOT_BALANCED  # until proven otherwise (STOP_BALANCED)
    if stop_rule == 0:
        status = _OK
    done = 0
    has_servo = False
    fastest = 0.0
    for a in range(3):
        for b in range(a, 3):
            if controlled[a, b]:
                has_servo = True
            elif abs(rate[a, b]) > fastest:
                fastest = abs(rate[a, b])
    # a servo must be able to outrun the prescribed components (dilatancy)
    max_rate = max(max_rate, 4.0 * fastest)
    # scratch of the force kernel (touching pairs), grown with the Verlet list; ``was``
    # = 1: any pair may hold a history (the list comes from outside this call); a rebuilt
    # list starts with no sliding contact (every pair is re-flagged at the next step)
    work = scratch_of(contacts.pair_i.shape[0], bonds.bond_i.shape[0])
    rmax = 0.0
    for i in range(n):
        if radius[i] > rmax:
            rmax = radius[i]
    # largest squared fluctuating displacement since the last build, measured while the
    # particles move (for the first step: measured here)
    dmax2 = max_displacement2(pos, ref_pos, h)
    held = 0
    progress = 0  # steps that advanced the prescribed components
    worst_servo = 0.0
    for step in range(max_steps + control.max_hold):
        if progress >= max_steps:  # only after held steps
            break
        if step % POLL_EVERY == POLL_EVERY - 1:  # a long call stays interruptible
            with objmode():
                _poll_signals()
        # ---- neighbour list
        if rebuild_due(dmax2, h, ref_h, rmax, skin):
            w = cell_widths(h)
            if w.min() < 2.0 * (2.0 * rmax + skin):
                status = _CELL_TOO_SMALL
                break
            new_i, new_j = cell_list_pairs(pos, radius, h, skin)
            tang = transfer_history(contacts.pair_i, contacts.pair_j, contacts.tang, new_i,
                                    new_j)
            contacts = Contacts(new_i, new_j, tang, np.zeros(new_i.shape[0], np.int8),
                                ref_pos, ref_h)
            if new_i.shape[0] > work.touch.shape[0]:
                work = scratch_of(new_i.shape[0] + new_i.shape[0] // 8, bonds.bond_i.shape[0])
            work.was[:] = 1
            ref_pos[:, :] = pos
            ref_h[:, :] = h
            rebuilds += 1
            counters[1] += 1
        # ---- forces at the current configuration
        hinv = inverse3(h)
        for a in range(3):
            for b in range(3):
                L[a, b] = hdot[a, 0] * hinv[0, b] + hdot[a, 1] * hinv[1, b] + hdot[a, 2] * hinv[2, b]
        # ---- convergence check (before moving, on the forces just computed)
        check = stop_rule == 1 and ((step + 1) % check_every == 0 or step + 1 == max_steps)
        need_stress = has_servo or check
        step_forces(law, particles, h, L, contacts, bonds, out, work, need_stress, check)
        n_broken_opening += counts[2]
        n_broken_shear += counts[3]
        volume = (h[0, 0] * (h[1, 1] * h[2, 2] - h[1, 2] * h[2, 1])
                  - h[0, 1] * (h[1, 0] * h[2, 2] - h[1, 2] * h[2, 0])
                  + h[0, 2] * (h[1, 0] * h[2, 1] - h[1, 1] * h[2, 0]))
        stop_now = False
        if check:
            sum_net = 0.0
            for i in range(n):
                sum_net += np.sqrt(force[i, 0] ** 2 + force[i, 1] ** 2 + force[i, 2] ** 2)
            n_forces = counts[N_CONTACTS] + sums[N_BOND_FORCES]
            if n_forces > 0:
                mean_contact = (sums[SUM_CONTACT_FORCE] + sums[SUM_BOND_FORCE]) / n_forces
                unbalanced = (sum_net / n) / mean_contact if mean_contact > 0 else np.inf
            else:
                unbalanced = np.inf
            stress_err = 0.0
            for a in range(3):
                for b in range(a, 3):
                    if controlled[a, b]:
                        sig = 0.5 * (stress_sum[a, b] + stress_sum[b, a]) / volume
                        scale = max(abs(target[a, b]), 1.0)
                        e = abs(sig - target[a, b]) / scale
                        if e > stress_err:
                            stress_err = e
            # balanced: finish this step (histories were advanced) and stop after it
            stop_now = unbalanced < tol and (not has_servo or stress_err < stress_tol)
        # ---- guard
        bad = False
        for i in range(n):
            if not (np.isfinite(force[i, 0]) and np.isfinite(force[i, 1])
                    and np.isfinite(force[i, 2])):
                bad = True
                break
        if bad:
            status = _NON_FINITE
            done = step
            break
        # ---- cell: strain rate per component, then ḣ = ε̇·h_ref (it needs the stress
        # only, so it is done before the particles move: their loop then measures the
        # displacements in the new cell, for the next rebuild test)
        hold = False
        if has_servo:
            servo_err = 0.0
            for a in range(3):
                for b in range(a, 3):
                    if controlled[a, b]:
                        sig = 0.5 * (stress_sum[a, b] + stress_sum[b, a]) / volume
                        e = abs(sig - target[a, b]) / max(abs(target[a, b]), 1.0)
                        if e > servo_err:
                            servo_err = e
            if servo_err > worst_servo:
                worst_servo = servo_err
            hold = hold_tol > 0.0 and servo_err > hold_tol and held < control.max_hold
        for a in range(3):
            for b in range(a, 3):
                if controlled[a, b]:
                    sig = 0.5 * (stress_sum[a, b] + stress_sum[b, a]) / volume
                    m = 0.5 * (stiff_diag[a] + stiff_diag[b]) / volume
                    if a != b:
                        m *= 0.5
                    err = target[a, b] - sig
                    if m > 0.0:
                        # PI control: the integral (a rate) removes the lag of a pure P servo
                        # when the packing dilates at a steady rate
                        servo_int[a, b] += servo_integral * servo_gain * err / m / dt
                        if servo_int[a, b] > max_rate:
                            servo_int[a, b] = max_rate
                        elif servo_int[a, b] < -max_rate:
                            servo_int[a, b] = -max_rate
                        r = servo_gain * err / m / dt + servo_int[a, b]
                    else:
                        r = max_rate if err > 0 else -max_rate
                    if r > max_rate:
                        r = max_rate
                    elif r < -max_rate:
                        r = -max_rate
                else:
                    r = 0.0 if hold else rate[a, b]
                    servo_int[a, b] = 0.0
                edot[a, b] = r
                edot[b, a] = r
                if abs(r) > max_rate_used:
                    max_rate_used = abs(r)
        for a in range(3):
            for b in range(3):
                hdot[a, b] = (edot[a, 0] * h_ref[0, b] + edot[a, 1] * h_ref[1, b]
                              + edot[a, 2] * h_ref[2, b])
        for a in range(3):
            for b in range(3):
                h[a, b] += dt * hdot[a, b]
        # ---- particles: damping, velocities, positions (with the old cell's inverse)
        h00, h01, h02 = h[0, 0], h[0, 1], h[0, 2]
        h10, h11, h12 = h[1, 0], h[1, 1], h[1, 2]
        h20, h21, h22 = h[2, 0], h[2, 1], h[2, 2]
        dmax2 = 0.0
        for i in range(n):
            dtm = dt_over_mass[i]
            dti = dt_over_inertia[i]
            for k in range(3):
                # Cundall damping without branches on the (random) signs: sgn(v) in
                # {−1, 0, 1} makes f ∓ damping·|f| exactly, and f itself for v = 0
                f = force[i, k]
                v = vel[i, k]
                f -= (damping * abs(f)) * (np.float64(v > 0.0) - np.float64(v < 0.0))
                vel[i, k] = v + f * dtm
                t = torque[i, k]
                w = spin[i, k]
                t -= (damping * abs(t)) * (np.float64(w > 0.0) - np.float64(w < 0.0))
                spin[i, k] = w + t * dti
            v0 = vel[i, 0] * dt
            v1 = vel[i, 1] * dt
            v2 = vel[i, 2] * dt
            for k in range(3):
                s = pos[i, k] + hinv[k, 0] * v0 + hinv[k, 1] * v1 + hinv[k, 2] * v2
                s -= np.floor(s)
                if s >= 1.0:  # floor rounding of tiny negatives
                    s = 0.0
                pos[i, k] = s
            # displacement since the last build, in the new cell (as needs_rebuild)
            s0 = pos[i, 0] - ref_pos[i, 0]
            s1 = pos[i, 1] - ref_pos[i, 1]
            s2 = pos[i, 2] - ref_pos[i, 2]
            s0 -= np.round(s0)
            s1 -= np.round(s1)
            s2 -= np.round(s2)
            e0 = h00 * s0 + h01 * s1 + h02 * s2
            e1 = h10 * s0 + h11 * s1 + h12 * s2
            e2 = h20 * s0 + h21 * s1 + h22 * s2
            d = e0 * e0 + e1 * e1 + e2 * e2
            if d > dmax2:
                dmax2 = d
        counters[0] += 1
        done = step + 1
        if hold:
            held += 1
        else:
            progress += 1
        if stop_now:
            status = _OK
            break
    report[0] = unbalanced
    report[1] = stress_err
    report[2] = max_rate_used
    report[3] = n_broken_opening
    report[4] = n_broken_shear
    report[5] = rebuilds
    report[6] = held
    report[7] = worst_servo
    return done, status, contacts


@dataclass
class RunResult:
    steps: int
    status: int
    unbalanced: float
    stress_error: float
    max_strain_rate: float
    broken_opening: int
    broken_shear: int
    rebuilds: int
    held_steps: int = 0         # steps with the prescribed components paused (hold_tol)
    worst_servo_error: float = 0.0  # largest relative servo error over every step

    @property
    def ok(self) -> bool:
        return self.status == OK


def servo_rate_cap(a: Assembly, control: CellControl) -> float:
    """The cap on a servo component's |ε̇| [1/s]: the rate of inertial number
    ``a.servo.max_inertial_number`` at the largest servo target pressure (no servo: the
    cap is unused; a zero target falls back to 1e-6·kn/d, the stiffness's own stress, kn
    the contact law's normal stiffness bound, :func:`rev.contact.stiffness_bound`)."""
    targets = np.abs(control.target[control.stress_controlled])
    kn = stiffness_bound(a.contact, a.particles)[0]
    floor = 1e-6 * kn / (2.0 * a.particles.radius_mean)
    pressure = max(float(targets.max()) if targets.size else 0.0, floor)
    return a.inertial_rate(a.servo.max_inertial_number, pressure)


def run(assembly: Assembly, control: CellControl, max_steps: int, *,
        stop: str = "steps", tol: float = 1e-3, stress_tol: float = 1e-2,
        check_every: int = 100, hold_tol: float = 0.0, max_hold: int = 0) -> RunResult:
    """Advance ``assembly`` in place under ``control``.

    ``stop = "steps"`` runs exactly ``max_steps``; ``stop = "balanced"`` stops at the first
    check (every ``check_every`` steps) where the unbalanced-force ratio is below ``tol``
    and the servo components are within ``stress_tol`` of their targets.
    ``hold_tol`` > 0 (relative): while a servo component is further than that from its
    target, the prescribed components pause and the step does not count towards
    ``max_steps`` (at most ``max_hold`` such steps; :attr:`RunResult.held_steps`).
    """
    if stop not in ("steps", "balanced"):
        raise ValueError(f"stop = {stop!r} is out of range: valid is 'steps' or 'balanced'")
    if not (isinstance(max_steps, (int, np.integer)) and max_steps >= 0):
        raise ValueError(f"max_steps = {max_steps!r} is out of range: valid is an integer >= 0")
    if not check_every >= 1:
        raise ValueError(f"check_every = {check_every!r} is out of range: valid is >= 1")
    if not (np.isfinite(hold_tol) and hold_tol >= 0):
        raise ValueError(f"hold_tol = {hold_tol!r} is out of range: valid is >= 0")
    if not (isinstance(max_hold, (int, np.integer)) and max_hold >= 0):
        raise ValueError(f"max_hold = {max_hold!r} is out of range: valid is an integer >= 0")
    a = assembly
    if a.needs_list:
        # force a build at the first step: a reference configuration far away
        a.ref_pos[:] = a.pos + 0.5
        a.needs_list = False
    law, particles, contacts, bonds = kernel_packs(a)
    cell = Cell(a.h, a.hdot, a.h_ref, a.servo_int)
    s = a.servo
    dynamics = Dynamics(float(a.dynamics.local_damping),
                        float(a.dynamics.skin * a.particles.radius_mean), float(s.gain),
                        float(s.integral), servo_rate_cap(a, control))
    run_control = Control(control.stress_controlled, control.rate, control.target,
                          int(max_steps), STOP_STEPS if stop == "steps" else STOP_BALANCED,
                          float(tol), float(stress_tol), int(check_every), float(hold_tol),
                          int(max_hold))
    report = np.zeros(8)
    try:
        done, status, contacts = _step_loop(law, particles, cell, contacts, bonds, dynamics,
                                            run_control, output_buffers(a.n_particles),
                                            a.counters, report)
    except SystemError as exc:
        # a signal handler raised KeyboardInterrupt at a poll: numba leaves the kernel
        # then, but reports it as 'returned a result with an exception set' (the state is
        # part-way through the call: the caller's copy, given up with the interrupt)
        if isinstance(exc.__cause__, KeyboardInterrupt):
            raise KeyboardInterrupt from None
        raise
    a.pair_i, a.pair_j, a.tang, a.sliding = (contacts.pair_i, contacts.pair_j, contacts.tang,
                                             contacts.sliding)
    return RunResult(int(done), int(status), float(report[0]), float(report[1]),
                     float(report[2]), int(report[3]), int(report[4]), int(report[5]),
                     int(report[6]), float(report[7]))

"""``fe2dem rev ...``: standalone REV calls from the command line.

Every flag is parsed by a ``type=`` function that checks type, finiteness and range and
names the flag as typed (``--kn-coh``, not the internal ``kn``); a negative value goes
as ``--flag=-1e-6`` (argparse takes ``-1e-6`` for an option otherwise). The output
folder is checked before the REV is prepared and created only when the results are
written, each file replaced atomically: a refused or failed call leaves no folder.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

DEFAULTS = dict(particles=1000, sigma3=20e6, axial_strain=0.05, seed=0, a_min=250e-6,
                a_max=350e-6, density=2700.0, kn=1e7, kt=1e7, friction=0.5, chi_star=1.0,
                delta0=2.5e-6, alpha=4.0, inertial=1e-3, records=100)
MAX_RECORDS = 100_000  # rows of curve.csv; each record is at least one DEM step
MAX_PARTICLES = 10_000_000
# one REV's memory: ~450 B per sphere in its arrays, held a few times, and ~5 kB per
# sphere at the peak of the preparation (candidate positions); see coupling.case
BYTES_PER_SPHERE = 6_500


def _interval(lo, hi, lo_open, hi_open, unit=""):
    text = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    return f"in {text} {unit}".rstrip()


def real(flag, lo, hi, lo_open=False, hi_open=False, unit="", why=""):
    """A ``type=`` for a finite float in a range; the message names ``flag``."""
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        ok = math.isfinite(value) and (value > lo if lo_open else value >= lo) and \
            (value < hi if hi_open else value <= hi)
        if not ok:
            raise argparse.ArgumentTypeError(
                f"{flag} = {text} is out of range: valid is "
                f"{_interval(lo, hi, lo_open, hi_open, unit)}{why}")
        return value
    return parse


def integer(flag, lo, hi, why=""):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{flag} = {text} is out of range: valid is an "
                                             f"integer in [{lo}, {hi}]{why}")
        return value
    return parse


def axial_strain(text):
    """The compressive axial strain, positive: a negative value gets the sign convention."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if math.isfinite(value) and value < 0:
        raise argparse.ArgumentTypeError(
            f"--axial-strain = {text}: here the compressive axial strain is positive "
            f"(0.05 = 5 % shortening; curve.csv then shows eps_xx = -0.05, and the case "
            f"files' loading.axial_strain is negative in compression); valid is in (0, 0.5)")
    if not (math.isfinite(value) and 0 < value < 0.5):
        raise argparse.ArgumentTypeError(f"--axial-strain = {text} is out of range: valid "
                                         f"is in (0, 0.5) (compression positive)")
    return value


STIFFNESS = 1e15  # N/m, far above any grain
NEGATIVE = " (a negative value is written --flag=-1e-6)"


class _DefaultsFormatter(argparse.HelpFormatter):
    """Each option's help with ``(default: X)`` appended, unless the help states its
    default already, the option is required, or it has none to state (None, a flag)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.required or not action.option_strings \
                or action.default in (None, False, argparse.SUPPRESS):
            return text
        return f"{text} (default: %(default)s)"


def add_parser(sub) -> None:
    rev = sub.add_parser("rev", help="standalone REV calls")
    rsub = rev.add_subparsers(dest="rev_command", metavar="REV_COMMAND",
                              parser_class=type(rev))
    rsub.required = True
    p = rsub.add_parser("biaxial", help="biaxial test of one REV (eps_yy = 0, sigma_zz = -sigma3)",
                        formatter_class=_DefaultsFormatter,
                        description="Biaxial test of one REV. Negative values are written "
                                    "--flag=-1e-6.")
    d = DEFAULTS
    p.add_argument("--particles", type=integer("--particles", 8, MAX_PARTICLES),
                   default=d["particles"], help="number of spheres (20 or more prepare reliably)")
    p.add_argument("--sigma3", type=real("--sigma3", 0, 1e12, lo_open=True, unit="Pa"),
                   default=d["sigma3"], help="confining stress [Pa]")
    p.add_argument("--axial-strain", type=axial_strain, default=d["axial_strain"],
                   help="compressive axial strain to reach [-], positive (0.05 = 5 %%)")
    p.add_argument("--seed", type=integer("--seed", 0, 2**32 - 1), default=d["seed"],
                   help="packing seed")
    p.add_argument("--a-min", type=real("--a-min", 0, 1, lo_open=True, unit="m"),
                   default=d["a_min"], help="min radius [m]")
    p.add_argument("--a-max", type=real("--a-max", 0, 1, lo_open=True, unit="m"),
                   default=d["a_max"], help="max radius [m]")
    p.add_argument("--density", type=real("--density", 0, 1e6, lo_open=True, unit="kg/m^3"),
                   default=d["density"], help="[kg/m^3]")
    p.add_argument("--kn", type=real("--kn", 0, STIFFNESS, lo_open=True, unit="N/m"),
                   default=d["kn"], help="contact normal stiffness [N/m]")
    p.add_argument("--kt", type=real("--kt", 0, STIFFNESS, unit="N/m"), default=d["kt"],
                   help="contact tangential stiffness [N/m]")
    p.add_argument("--friction", type=real("--friction", 0, 100), default=d["friction"],
                   help="Coulomb mu [-]")
    from .params import CONTACT_LAWS, ContactParams
    c = ContactParams()
    p.add_argument("--contact-law", choices=CONTACT_LAWS, default=c.law,
                   help="the contact law (rev.contact): linear (--kn, --kt) or hertz_mindlin "
                        "(--young-modulus, --poisson-ratio, --dt-overlap)")
    p.add_argument("--young-modulus", type=real("--young-modulus", 0, 1e15, lo_open=True,
                                                unit="Pa"), default=c.young_modulus,
                   help="grains' Young modulus E [Pa] (hertz_mindlin)")
    p.add_argument("--poisson-ratio", type=real("--poisson-ratio", -1, 0.5, lo_open=True,
                                                why=NEGATIVE), default=c.poisson_ratio,
                   help="grains' Poisson ratio nu [-] (hertz_mindlin)")
    p.add_argument("--dt-overlap", type=real("--dt-overlap", 0, 1, lo_open=True),
                   default=c.dt_overlap,
                   help="overlap/R* whose stiffness sets the time step [-] (hertz_mindlin)")
    p.add_argument("--no-bonds", action="store_true", help="frictional scene without bonds")
    p.add_argument("--chi-star", type=real("--chi-star", 1, 1e6), default=d["chi_star"],
                   help="damage threshold chi* >= 1")
    p.add_argument("--delta0", type=real("--delta0", 0, 1, hi_open=True, unit="m", why=NEGATIVE),
                   default=d["delta0"], help="bond strengths delta_n0 = delta_t0 [m] (0: no bonds)")
    p.add_argument("--delta-n0", type=real("--delta-n0", 0, 1, hi_open=True, unit="m",
                                           why=NEGATIVE), default=None, help="override delta_n0 [m]")
    p.add_argument("--delta-t0", type=real("--delta-t0", 0, 1, hi_open=True, unit="m",
                                           why=NEGATIVE), default=None, help="override delta_t0 [m]")
    p.add_argument("--alpha", type=real("--alpha", 1, 1e3), default=d["alpha"],
                   help="exponent of eq. 4 (>= 1)")
    p.add_argument("--kn-coh", type=real("--kn-coh", 0, STIFFNESS, unit="N/m"), default=None,
                   help="bond normal stiffness [N/m] (default kn)")
    p.add_argument("--kt-coh", type=real("--kt-coh", 0, STIFFNESS, unit="N/m"), default=None,
                   help="bond tangential stiffness [N/m] (default kt)")
    p.add_argument("--inertial", type=real("--inertial", 0, 0.1, lo_open=True),
                   default=d["inertial"], help="inertial number setting the axial strain rate")
    p.add_argument("--hold-tol", type=real("--hold-tol", 0, 1, hi_open=True), default=0.005,
                   help="the axial loading pauses while sigma_zz is off -sigma3 by more than "
                        "this (relative; 0 = never pause; default 0.005)")
    p.add_argument("--records", type=integer("--records", 1, MAX_RECORDS),
                   default=d["records"], help="rows of curve.csv - 1")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty output directory")
    p.set_defaults(func=run_biaxial)


# internal parameter names (rev.params) -> the flags a user typed
_FLAGS = {"n_particles": "--particles", "radius_min": "--a-min", "radius_max": "--a-max",
          "density": "--density", "friction": "--friction", "delta_n0": "--delta-n0",
          "delta_t0": "--delta-t0", "alpha": "--alpha", "chi_star": "--chi-star",
          "sigma0": "--sigma3", "sigma3": "--sigma3", "n_records": "--records",
          "inertial": "--inertial", "axial_strain": "--axial-strain", "seed": "--seed"}


def _flag_message(message: str, bond: bool = False) -> str:
    name, sep, rest = message.partition(" = ")
    if not sep:
        return message
    if bond and name in ("kn", "kt"):
        return f"--{name}-coh = {rest}"
    return f"{_FLAGS.get(name, '--' + name.replace('_', '-'))} = {rest}"


def scene_from_args(args):
    from .params import BondParams, ContactParams, ParticleParams
    if args.a_max < args.a_min:
        raise ValueError(f"--a-max = {args.a_max!r} is out of range: valid is >= --a-min = "
                         f"{args.a_min!r} m")
    try:
        particles = ParticleParams(n_particles=args.particles, radius_min=args.a_min,
                                   radius_max=args.a_max, density=args.density)
        contact = ContactParams(kn=args.kn, kt=args.kt, friction=args.friction,
                                law=args.contact_law, young_modulus=args.young_modulus,
                                poisson_ratio=args.poisson_ratio, dt_overlap=args.dt_overlap)
    except ValueError as exc:
        raise ValueError(_flag_message(str(exc))) from None
    dn0 = args.delta0 if args.delta_n0 is None else args.delta_n0
    dt0 = args.delta0 if args.delta_t0 is None else args.delta_t0
    try:
        bonds = BondParams(enabled=not args.no_bonds,
                           kn=args.kn if args.kn_coh is None else args.kn_coh,
                           kt=args.kt if args.kt_coh is None else args.kt_coh,
                           delta_n0=dn0, delta_t0=dt0, alpha=args.alpha, chi_star=args.chi_star)
    except ValueError as exc:
        raise ValueError(_flag_message(str(exc), bond=True)) from None
    return particles, contact, bonds


def _available_memory():
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_out(out: str, force: bool) -> None:
    """Refuse an output folder that cannot be used; touches nothing."""
    if not out.strip() or "\0" in out:
        raise ValueError(f"--out {out!r} is not a folder name")
    if os.path.lexists(out):
        if not os.path.isdir(out):
            raise ValueError(f"--out {out} exists and is not a directory")
        if os.listdir(out) and not force:
            raise ValueError(f"--out {out!r} exists and is not empty: choose another "
                             "directory or pass --force")
        if not os.access(out, os.W_OK | os.X_OK):
            raise ValueError(f"--out {out} is not writable")
        return
    parent = os.path.dirname(os.path.abspath(out))
    while not os.path.lexists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ValueError(f"--out {out}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: cannot create it, {parent} is not writable")


def _replace(path: str, write) -> None:
    """``write(temporary path)``, then rename it onto ``path`` (never a half file)."""
    stem, ext = os.path.splitext(os.path.basename(path))  # the extension picks the format
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path) or ".", prefix=f".{stem}.",
                               suffix=f".tmp{ext}")
    from .files import new_file_mode
    os.fchmod(fd, new_file_mode())  # the user's umask, not mkstemp's 0o600
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def run_biaxial(args) -> int:
    particles, contact, bonds = scene_from_args(args)  # validates before touching DIR
    out = args.out
    check_out(out, args.force)
    need, have = BYTES_PER_SPHERE * particles.n_particles, _available_memory()
    if have is not None and need > have:
        raise ValueError(f"--particles {particles.n_particles}: one REV needs about "
                         f"{need / 2**30:.3g} GiB ({BYTES_PER_SPHERE} B per sphere) but "
                         f"{have / 2**30:.3g} GiB is available")
    from tqdm import tqdm
    from .loading import biaxial, write_csv
    from .prepare import prepare

    from .jit_cache import CompileWatch, warm_up
    with CompileWatch(sys.stderr):  # a compile said and timed, not in prepare_seconds
        warm_up(particles, contact, bonds, sigma0=args.sigma3)
    t0 = time.perf_counter()
    print(f"preparing {particles.n_particles} spheres at sigma3 = {args.sigma3:g} Pa "
          f"(seed {args.seed}, bonds {'on' if bonds.active else 'off'})", file=sys.stderr)
    try:
        assembly = prepare(particles, contact, bonds, sigma0=args.sigma3, seed=args.seed)
    except RuntimeError as exc:  # a periodic cell too small to balance, an RSA that failed
        raise ValueError(f"--particles {particles.n_particles}: the REV cannot be prepared "
                         f"({exc}); use more spheres (20 or more) or another --seed") from None
    t_prep = time.perf_counter() - t0
    bar = tqdm(total=args.records, desc="biaxial", unit="rec", file=sys.stderr,
               disable=not sys.stderr.isatty())

    def progress(done, total):
        bar.update(done - bar.n)

    try:
        table = biaxial(assembly, sigma3=args.sigma3, axial_strain=args.axial_strain,
                        inertial=args.inertial, n_records=args.records, progress=progress,
                        hold_tol=args.hold_tol)
    except ValueError as exc:
        raise ValueError(_flag_message(str(exc))) from None
    finally:
        bar.close()
    os.makedirs(out, exist_ok=True)  # only now: a refused or failed call leaves no folder
    write_csv(table, os.path.join(out, "curve.csv"))  # atomic itself
    scene = (f"{particles.n_particles} spheres, "
             + (f"χ* = {bonds.chi_star:g}, δ0 = {bonds.delta_n0:g} m" if bonds.active
                else "no bonds") + f", seed {args.seed}")
    _replace(os.path.join(out, "curve.png"),
             lambda p: plot_curve(table, p, args.sigma3, scene))
    meta = {"particles": particles.to_dict(), "contact": contact.to_dict(),
            "bonds": bonds.to_dict(), "sigma3": args.sigma3, "axial_strain": args.axial_strain,
            "seed": args.seed, "inertial": args.inertial, "time_step": assembly.time_step,
            "steps": assembly.step, "prepare_seconds": t_prep,
            "biaxial_seconds": float(table["wall_time"]), "hold_tol": args.hold_tol,
            "servo_error_max": float(table["servo_error_max"].max()),
            # the records' own error (what the curve is made of), not the step transients
            "row_servo_error_max": float(np.max(np.abs(table["sig_zz"] + args.sigma3))
                                         / args.sigma3),
            "held_steps": int(table["held_steps"].sum())}

    def write_meta(path):
        with open(path, "w") as fh:
            json.dump(meta, fh, indent=2)

    _replace(os.path.join(out, "run.json"), write_meta)
    q = table["sig_zz"] - table["sig_xx"]
    k = int(q.argmax())
    print(f"peak deviator {q[k] / 1e6:.2f} MPa at axial strain {-table['eps_xx'][k]:.4f}; "
          f"sigma_zz within {100 * meta['row_servo_error_max']:.2f} % of -sigma3 at every "
          f"row (worst single-step transient {100 * meta['servo_error_max']:.2f} %, "
          f"{meta['held_steps']} steps paused); "
          f"wrote {out}/curve.csv, curve.png ({table['wall_time']:.1f} s)")
    return 0


def plot_curve(table, path, sigma3, scene: str = "") -> None:
    """curve.png: deviator and volumetric strain vs axial strain; the title names σ3 and
    ``scene`` (spheres, χ*, δ0 or no bonds, seed: two runs' figures told apart)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps1 = -table["eps_xx"]
    q = table["sig_zz"] - table["sig_xx"]  # σ1 − σ3 with compression shown positive
    ev = table["eps_xx"] + table["eps_yy"] + table["eps_zz"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.plot(eps1 * 100, q / 1e6)
    ax1.set_xlabel("axial strain −ε_xx [%]")
    ax1.set_ylabel("deviator σ_zz − σ_xx [MPa] (compression +)")
    fig.suptitle(f"REV biaxial, σ3 = {sigma3 / 1e6:g} MPa" + (f", {scene}" if scene else ""),
                 fontsize=10)
    ax2.plot(eps1 * 100, ev * 100)
    ax2.set_xlabel("axial strain −ε_xx [%]")
    ax2.set_ylabel("volumetric strain ε_v [%] (dilation +)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

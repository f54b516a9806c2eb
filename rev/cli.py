"""``fe2dem rev ...``: standalone REV calls from the command line."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

DEFAULTS = dict(particles=1000, sigma3=20e6, axial_strain=0.05, seed=0, a_min=250e-6,
                a_max=350e-6, density=2700.0, kn=1e7, kt=1e7, friction=0.5, chi_star=1.0,
                delta0=2.5e-6, alpha=4.0, inertial=1e-3, records=100)


def add_parser(sub) -> None:
    rev = sub.add_parser("rev", help="standalone REV calls")
    rsub = rev.add_subparsers(dest="rev_command", metavar="REV_COMMAND")
    rsub.required = True
    p = rsub.add_parser("biaxial", help="biaxial test of one REV (eps_yy = 0, sigma_zz = -sigma3)",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--particles", type=int, default=DEFAULTS["particles"], help="number of spheres")
    p.add_argument("--sigma3", type=float, default=DEFAULTS["sigma3"], help="confining stress [Pa]")
    p.add_argument("--axial-strain", type=float, default=DEFAULTS["axial_strain"],
                   help="compressive axial strain to reach [-]")
    p.add_argument("--seed", type=int, default=DEFAULTS["seed"], help="packing seed")
    p.add_argument("--a-min", type=float, default=DEFAULTS["a_min"], help="min radius [m]")
    p.add_argument("--a-max", type=float, default=DEFAULTS["a_max"], help="max radius [m]")
    p.add_argument("--density", type=float, default=DEFAULTS["density"], help="[kg/m^3]")
    p.add_argument("--kn", type=float, default=DEFAULTS["kn"], help="contact normal stiffness [N/m]")
    p.add_argument("--kt", type=float, default=DEFAULTS["kt"], help="contact tangential stiffness [N/m]")
    p.add_argument("--friction", type=float, default=DEFAULTS["friction"], help="Coulomb mu [-]")
    p.add_argument("--no-bonds", action="store_true", help="frictional scene without bonds")
    p.add_argument("--chi-star", type=float, default=DEFAULTS["chi_star"], help="damage threshold chi* >= 1")
    p.add_argument("--delta0", type=float, default=DEFAULTS["delta0"],
                   help="bond strengths delta_n0 = delta_t0 [m] (0: no bonds)")
    p.add_argument("--delta-n0", type=float, default=None, help="override delta_n0 [m]")
    p.add_argument("--delta-t0", type=float, default=None, help="override delta_t0 [m]")
    p.add_argument("--alpha", type=float, default=DEFAULTS["alpha"], help="exponent of eq. 4 (>= 1)")
    p.add_argument("--kn-coh", type=float, default=None, help="bond normal stiffness [N/m] (default kn)")
    p.add_argument("--kt-coh", type=float, default=None, help="bond tangential stiffness [N/m] (default kt)")
    p.add_argument("--inertial", type=float, default=DEFAULTS["inertial"],
                   help="inertial number setting the axial strain rate")
    p.add_argument("--records", type=int, default=DEFAULTS["records"], help="rows of curve.csv - 1")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty output directory")
    p.set_defaults(func=run_biaxial)


def scene_from_args(args):
    from .params import BondParams, ContactParams, ParticleParams
    particles = ParticleParams(n_particles=args.particles, radius_min=args.a_min,
                               radius_max=args.a_max, density=args.density)
    contact = ContactParams(kn=args.kn, kt=args.kt, friction=args.friction)
    dn0 = args.delta0 if args.delta_n0 is None else args.delta_n0
    dt0 = args.delta0 if args.delta_t0 is None else args.delta_t0
    bonds = BondParams(enabled=not args.no_bonds,
                       kn=args.kn if args.kn_coh is None else args.kn_coh,
                       kt=args.kt if args.kt_coh is None else args.kt_coh,
                       delta_n0=dn0, delta_t0=dt0, alpha=args.alpha, chi_star=args.chi_star)
    return particles, contact, bonds


def run_biaxial(args) -> int:
    particles, contact, bonds = scene_from_args(args)  # validates before touching DIR
    out = args.out
    if os.path.isdir(out) and os.listdir(out) and not args.force:
        raise ValueError(f"--out {out!r} exists and is not empty: choose another "
                         "directory or pass --force")
    from tqdm import tqdm
    from .loading import biaxial, write_csv
    from .prepare import prepare

    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    print(f"preparing {particles.n_particles} spheres at sigma3 = {args.sigma3:g} Pa "
          f"(seed {args.seed}, bonds {'on' if bonds.active else 'off'})", file=sys.stderr)
    assembly = prepare(particles, contact, bonds, sigma0=args.sigma3, seed=args.seed)
    t_prep = time.perf_counter() - t0
    bar = tqdm(total=args.records, desc="biaxial", unit="rec", file=sys.stderr,
               disable=not sys.stderr.isatty())

    def progress(done, total):
        bar.update(done - bar.n)

    table = biaxial(assembly, sigma3=args.sigma3, axial_strain=args.axial_strain,
                    inertial=args.inertial, n_records=args.records, progress=progress)
    bar.close()
    write_csv(table, os.path.join(out, "curve.csv"))
    plot_curve(table, os.path.join(out, "curve.png"), args.sigma3)
    meta = {"particles": particles.to_dict(), "contact": contact.to_dict(),
            "bonds": bonds.to_dict(), "sigma3": args.sigma3, "axial_strain": args.axial_strain,
            "seed": args.seed, "inertial": args.inertial, "time_step": assembly.time_step,
            "steps": assembly.step, "prepare_seconds": t_prep,
            "biaxial_seconds": float(table["wall_time"])}
    with open(os.path.join(out, "run.json"), "w") as fh:
        json.dump(meta, fh, indent=2)
    q = table["sig_zz"] - table["sig_xx"]
    k = int(q.argmax())
    print(f"peak deviator {q[k] / 1e6:.2f} MPa at axial strain {-table['eps_xx'][k]:.4f}; "
          f"wrote {out}/curve.csv, curve.png ({table['wall_time']:.1f} s)")
    return 0


def plot_curve(table, path, sigma3) -> None:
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
    ax1.set_title(f"biaxial, σ3 = {sigma3 / 1e6:g} MPa")
    ax2.plot(eps1 * 100, ev * 100)
    ax2.set_xlabel("axial strain −ε_xx [%]")
    ax2.set_ylabel("volumetric strain ε_v [%] (dilation +)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

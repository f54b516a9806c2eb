"""Where the DEM steps of an REV call go, and what the loading rate does to the answer.

An FE² Newton iterate makes one REV call per Gauss point: the committed state brought to
the trial strain in ``load_steps`` DEM steps (the rate that gives ``inertial_number`` at
the committed pressure, :func:`rev.point.load_steps`), then relaxed until the unbalanced
force ratio is below ``relax_tol`` (checked every ``check_every`` steps), then the tangent.
This benchmark walks a strain path the way a converged FE² run does — one call per
increment, each committed — for several inertial numbers, and prints per call:

- DEM steps split into loading and relaxation, DEM and tangent milliseconds;
- the response's distance from the first inertial number of the list, the reference
  (put the slowest, most quasi-static one first): the largest stress difference along the path over the reference's
  peak deviator, the peak deviator's relative difference and the peak strain's shift.

The path is plane strain (εzz = 0) with εyy = −k·Δ and εxx = +``lateral``·k·Δ, the axial
compression with lateral expansion that a Gauss point of the biaxial specimen follows;
it carries the REV through its peak.

    python -m bench.rev_call [--n 100 300 1000] [--seeds 0 1 2] [--chi-star 3]
                             [--inertial 2.5e-4 1e-3 2e-3 5e-3] [--relax-tol 1e-2]
                             [--increment 1e-3] [--strain 0.02] [--lateral 0.3]
                             [--tangent-solver direct iterative] [--tangent-tol 1e-4]
                             [--no-tangent] [--csv FILE]

Every (inertial number, relaxation tolerance, tangent solver) of the three lists is a
setting; the first is the reference (the solver does not change the response, only the
tangent's cost; an iterative one's largest relative distance from the direct plane-strain
tangent along the path is the ``tan err`` column). Prints one row per (N, setting),
medians over the seeds for the costs and the largest over the seeds for the differences,
with the relaxation steps split at the reference's peak (``relax pre`` / ``relax post``: the mean over the calls up
to and after it — past the peak an REV relaxes through avalanches); ``--csv`` writes one
row per (N, seed, setting). The times are wall times of this process (run it on a quiet machine).
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import replace

import numpy as np

from rev.diagnostics import stress
from rev.point import (TANGENT_SOLVERS, RevParams, form_tangent, load_steps,
                    prepare_realization, pressure_from_stress, respond)
from rev.status import RevStatus

SIGMA3 = 20e6
# the Voigt columns a plane-strain caller asks for (coupling.voigt.PLANE_ROWS; rev does not
# import coupling, the layer above it)
PLANE_ROWS = (0, 1, 5)


def strain_path(increment: float, total: float, lateral: float) -> list[np.ndarray]:
    """The total strains (3,3) of the path, one per call (see the module docstring)."""
    n = int(round(total / increment))
    out = []
    for k in range(1, n + 1):
        e = np.zeros((3, 3))
        e[1, 1] = -k * increment
        e[0, 0] = lateral * k * increment
        out.append(e)
    return out


def walk(params: RevParams, seed: int, path, tangent: bool = True) -> dict:
    """One REV (realisation ``seed`` of the pool) along ``path``, committing every call."""
    committed = prepare_realization(replace(params, seed=seed), 0, SIGMA3)
    pressure = None
    sig, load, relax, dem_ms, tan_ms, tan_err = [], [], [], [], [], []
    direct = replace(params, tangent_solver="direct")
    for strain in path:
        p = pressure if pressure is not None else pressure_from_stress(stress(committed))
        n_load = load_steps(committed, params, strain - committed.strain(), p)
        t0 = time.perf_counter()
        r = respond(committed, strain, params, pressure=p,
                    columns=PLANE_ROWS if tangent else ())
        wall = time.perf_counter() - t0
        d = r.diagnostics
        if r.status != RevStatus.OK:
            break
        sig.append(r.stress.copy())
        load.append(n_load)
        relax.append(int(d["dem_steps"]) - n_load)
        tan_ms.append(1e3 * d["tangent_seconds"])
        dem_ms.append(1e3 * wall - tan_ms[-1])
        if tangent and params.tangent_solver != "direct":   # its distance from the direct C
            ref = form_tangent(committed, r.trial, strain, r.stress, direct, pressure=p,
                               columns=PLANE_ROWS)[0]
            plane = np.ix_(PLANE_ROWS, PLANE_ROWS)
            tan_err.append(float(np.abs(r.tangent[plane] - ref[plane]).max()
                                 / np.abs(ref[plane]).max()))
        committed, pressure = r.trial, r.pressure
    return {"stress": np.array(sig), "load_steps": np.array(load),
            "relax_steps": np.array(relax), "dem_ms": np.array(dem_ms),
            "tangent_ms": np.array(tan_ms), "tangent_err": np.array(tan_err)}


def deviator(stress: np.ndarray) -> np.ndarray:
    """σxx − σyy of each (3,3) stress (compression negative: positive past loading)."""
    return stress[:, 0, 0] - stress[:, 1, 1]


def split_at_peak(run: dict, ref: dict) -> dict:
    """Mean loading and relaxation steps per call up to and after the reference's peak
    (its largest deviator); NaN for an empty side."""
    n = len(run["stress"])
    k = int(np.argmax(deviator(ref["stress"]))) + 1 if len(ref["stress"]) else n
    out = {}
    for side, sl in (("pre", slice(0, min(k, n))), ("post", slice(min(k, n), n))):
        for name in ("load", "relax"):
            v = run[f"{name}_steps"][sl]
            out[f"{name}_{side}"] = float(np.mean(v)) if len(v) else float("nan")
    return out


def compare(run: dict, ref: dict, increment: float) -> dict:
    """The differences of ``run`` from ``ref`` over the calls both completed."""
    n = min(len(run["stress"]), len(ref["stress"]))
    if n == 0:
        return {"max_stress_diff": np.nan, "peak_diff": np.nan, "peak_shift": np.nan}
    q_ref, q = deviator(ref["stress"][:n]), deviator(run["stress"][:n])
    scale = np.max(np.abs(q_ref))
    diff = np.max(np.abs(run["stress"][:n] - ref["stress"][:n]).reshape(n, -1), axis=1)
    i_ref, i = int(np.argmax(q_ref)), int(np.argmax(q))
    return {"max_stress_diff": float(np.max(diff) / scale),
            "peak_diff": float((q[i] - q_ref[i_ref]) / q_ref[i_ref]),
            "peak_shift": float((i - i_ref) * increment)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.rev_call", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[100, 300, 1000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--chi-star", type=float, default=3.0)
    ap.add_argument("--inertial", type=float, nargs="+", default=[2.5e-4, 1e-3, 2e-3, 5e-3],
                    help="inertial numbers; the first is the reference")
    ap.add_argument("--relax-tol", type=float, nargs="+", default=[1e-2],
                    help="relaxation tolerances (unbalanced-force ratio); the first is the "
                         "reference")
    ap.add_argument("--tangent-solver", nargs="+", default=["direct"],
                    choices=TANGENT_SOLVERS,
                    help="how the condensed tangent solves K_uu X = K_uE (every one is a "
                         "setting; an iterative one also reports its largest relative "
                         "distance from the direct plane-strain tangent, untimed)")
    ap.add_argument("--tangent-tol", type=float, default=RevParams.tangent_tol,
                    help="relative residual of the iterative solver")
    ap.add_argument("--increment", type=float, default=1e-3, help="axial strain per call")
    ap.add_argument("--strain", type=float, default=0.02, help="axial strain at the end")
    ap.add_argument("--lateral", type=float, default=0.3, help="εxx / −εyy of the path")
    ap.add_argument("--no-tangent", action="store_true", help="residual-only calls")
    ap.add_argument("--csv", help="one row per (N, seed, setting)")
    args = ap.parse_args(argv)
    for tol in args.relax_tol:
        if not (np.isfinite(tol) and tol > 0):
            ap.error(f"--relax-tol = {tol!r} is out of range: valid is > 0")
    if not (np.isfinite(args.tangent_tol) and 1e-12 <= args.tangent_tol <= 0.1):
        ap.error(f"--tangent-tol = {args.tangent_tol!r} is out of range: valid is "
                 "in [1e-12, 0.1]")
    for name in ("increment", "strain"):
        if not getattr(args, name) > 0:
            ap.error(f"--{name} = {getattr(args, name)!r} is out of range: valid is > 0")
    if args.strain < args.increment:
        ap.error(f"--strain = {args.strain!r} is out of range: valid is >= --increment")
    calls = args.strain / args.increment
    if abs(calls - round(calls)) > 1e-9 * calls:
        ap.error(f"--strain = {args.strain!r} is out of range: valid is a whole multiple of "
                 f"--increment = {args.increment!r}")
    path = strain_path(args.increment, args.strain, args.lateral)
    rows = []
    # compile the kernels (numba) before anything is timed: one call of the smallest REV
    for solver in args.tangent_solver:
        walk(RevParams(particles=min(args.n), chi_star=args.chi_star, tangent_solver=solver),
             args.seeds[0], path[:1], not args.no_tangent)
    settings = [(i, t, ts) for i in args.inertial for t in args.relax_tol
                for ts in args.tangent_solver]
    print(f"REV calls along a plane-strain path: {len(path)} calls of {args.increment:g} "
          f"to {args.strain:g} (lateral {args.lateral:g}), chi* = {args.chi_star:g}, "
          f"sigma3 = {SIGMA3 / 1e6:g} MPa, seeds {args.seeds}; reference I = "
          f"{settings[0][0]:g}, relax_tol = {settings[0][1]:g}; tangent_tol = "
          f"{args.tangent_tol:g} (iterative)")
    print(f"{'N':>5} {'I':>8} {'tol':>7} {'solver':>9} {'load':>6} {'relax':>6} {'rx pre':>6} "
          f"{'rx post':>7} {'DEM ms':>8} {'tan ms':>7} {'call ms':>8} {'max dsig':>9} "
          f"{'peak d':>8} {'peak shift':>10} {'tan err':>8} {'calls':>6}")
    for n in args.n:
        base = RevParams(particles=n, chi_star=args.chi_star)
        runs = {}
        for inertial, tol, solver in settings:
            params = replace(base, inertial_number=inertial, relax_tol=tol,
                             tangent_solver=solver, tangent_tol=args.tangent_tol)
            runs[inertial, tol, solver] = [walk(params, s, path, not args.no_tangent)
                                           for s in args.seeds]
        for setting in settings:
            per_seed = []
            for s, run, ref in zip(args.seeds, runs[setting], runs[settings[0]]):
                c = compare(run, ref, args.increment)
                row = {"n": n, "seed": s, "inertial_number": setting[0],
                       "calls": len(run["stress"]), "load_steps": float(np.mean(run["load_steps"])),
                       "relax_steps": float(np.mean(run["relax_steps"])),
                       "dem_ms": float(np.mean(run["dem_ms"])),
                       "tangent_ms": float(np.mean(run["tangent_ms"])) if len(run["tangent_ms"]) else 0.0,
                       **c, "relax_tol": setting[1], **split_at_peak(run, ref),
                       "tangent_solver": setting[2],
                       "tangent_tol": args.tangent_tol if setting[2] != "direct" else "",
                       "tangent_err": float(np.max(run["tangent_err"]))
                       if len(run["tangent_err"]) else ""}
                rows.append(row)
                per_seed.append(row)
            med = {k: float(np.median([r[k] for r in per_seed]))
                   for k in ("load_steps", "relax_steps", "dem_ms", "tangent_ms", "relax_pre",
                             "relax_post")}
            worst = {k: float(np.max(np.abs([r[k] for r in per_seed])))
                     for k in ("max_stress_diff", "peak_diff", "peak_shift")}
            calls = min(r["calls"] for r in per_seed)
            errs = [r["tangent_err"] for r in per_seed if r["tangent_err"] != ""]
            err = f"{max(errs):>8.1e}" if errs else f"{'':>8}"
            print(f"{n:>5} {setting[0]:>8.2g} {setting[1]:>7.2g} {setting[2]:>9} "
                  f"{med['load_steps']:>6.0f} "
                  f"{med['relax_steps']:>6.0f} {med['relax_pre']:>6.0f} {med['relax_post']:>7.0f} "
                  f"{med['dem_ms']:>8.1f} {med['tangent_ms']:>7.1f} "
                  f"{med['dem_ms'] + med['tangent_ms']:>8.1f} {worst['max_stress_diff']:>9.2%} "
                  f"{worst['peak_diff']:>8.2%} {worst['peak_shift']:>10.2g} {err} {calls:>6}",
                  flush=True)
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The speed–accuracy trade: what each setting costs and what it buys, against a reference.

One specimen (``cases/biaxial_rev.toml`` reduced to Q1 1×2 = 8 REVs, 2 realisations,
χ* = 3, to 1.2 % axial strain: through its peak), a quick baseline (the defaults: 100
spheres, inertial number 1e-3, relax_tol 1e-2, condensed tangent, rtol 5e-4) and one
change at a time, against a reference with the slowest settings affordable here (200
spheres, inertial number 3e-4, relax_tol 1e-3, rtol 1e-4):

    python cases/tradeoff.py --out DIR [--jobs 2] [--force] [--axial-strain 0.012]

Past the peak (issue 15 §4): ``--axial-strain 0.03`` carries every run through its peak
(the floor strategy of ``biaxial_rev.toml``), and three more measures of the post-peak
response are computed against the reference (:func:`post_peak`): the softening slope
(least squares over ``SOFT_SPAN`` after the peak), the residual stress (mean over the
last ``RESIDUAL_SPAN`` of the common reach) and the post-peak curve error (RMS of
σ − σ_ref from the reference's peak strain to the common reach); plus the variants of the
through-the-peak strategy (``strict``: refuse every unconverged step; ``grow_after_2``;
``cap_1e-2``: a tighter acceptance cap) and modified Newton (``modified_newton``:
``tangent_every = 0``, the tangent formed once per step). The band angle and width
cannot be measured on this 1×2 specimen (they need the 8×16 band case, hours per run).

Per run (``DIR/tradeoff.csv``): wall time, Newton iterations, DEM steps (from the fields),
the axial strain reached, the peak of the mean axial stress and its error vs the reference,
and the curve error = RMS of (σ − σ_ref) on a common strain grid from 0 to the smaller
reach, divided by the reference peak. ``DIR/pareto.png`` plots error vs wall time;
``DIR/tradeoff.md`` holds the table. Every run is an ``fe2dem run`` in its own process;
finished runs are kept (``--force`` resumes a study; a finished run made with other
settings — another ``--axial-strain``, a changed ``BASELINE`` — stops it with an error).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from cases import fe2_study  # its runner and readers serve here too

HERE = Path(__file__).resolve().parent

BASELINE = dict(particles=100, inertial_number=1e-3, relax_tol=1e-2, tangent="condensed",
                nx=1, ny=2, rtol=5e-4, strategy="floor", grow_after=0, accept_cap=2e-2,
                tangent_every=1)
REFERENCE = dict(BASELINE, particles=200, inertial_number=3e-4, relax_tol=1e-3, rtol=1e-4)
VARIANTS = {
    "baseline": {},
    "rev_50": dict(particles=50),
    "rev_200": dict(particles=200),
    "inertial_3e-4": dict(inertial_number=3e-4),
    "relax_1e-3": dict(relax_tol=1e-3),
    "tangent_affine": dict(tangent="affine"),
    "tangent_perturbation": dict(tangent="perturbation"),
    "mesh_2x4": dict(nx=2, ny=4),
    "rtol_1e-4": dict(rtol=1e-4),
    "strict": dict(strategy="strict"),
    "grow_after_2": dict(grow_after=2),
    "cap_1e-2": dict(accept_cap=1e-2),
    "modified_newton": dict(tangent_every=0),
}
SOFT_SPAN = 0.005       # the softening slope: least squares over ε ∈ [peak, peak + this]
RESIDUAL_SPAN = 0.005   # the residual stress: mean over the last this of the common reach


def make_case(name: str, settings: dict, axial_strain: float) -> dict:
    import tomllib
    from coupling.case import resolve_case

    raw = tomllib.loads((HERE / "biaxial_rev.toml").read_text())
    raw["name"] = name
    raw["mesh"].update(nx=settings["nx"], ny=settings["ny"])
    raw["material"].update(particles=settings["particles"], realizations=2, chi_star=3.0,
                           inertial_number=settings["inertial_number"],
                           relax_tol=settings["relax_tol"], tangent=settings["tangent"])
    raw["loading"]["axial_strain"] = [-axial_strain]
    raw["newton"].update(rtol=settings["rtol"], tangent_every=settings["tangent_every"])
    raw["steps"].update(min_increment=1e-4, strategy=settings["strategy"],
                        grow_after=settings["grow_after"], accept_cap=settings["accept_cap"])
    return resolve_case(raw)


def curve(out: Path, width: float):
    steps = fe2_study.read_csv(out / "steps.csv")
    e = np.array([-float(s["axial_strain"]) for s in steps])
    q = np.array([-float(s["top_reaction"]) / width for s in steps])
    return e, q


def post_peak(e, q, e_ref, q_ref) -> dict:
    """Measures of the response after the peak, against the reference curve (e_ref, q_ref);
    NaN where a curve does not pass its peak (its largest q is its last, or it has not
    fallen 5 % below it).

    - ``softening_slope``: dq/dε by least squares over ε ∈ [ε_peak, ε_peak + SOFT_SPAN]
      (at least two points), in units of the reference's pre-peak secant q_ref,peak/ε_ref,peak;
    - ``residual``: mean q over the last RESIDUAL_SPAN of the common reach (min of the two
      reaches, by interpolation on 20 points), / q_ref,peak;
    - ``post_curve_error``: RMS(q − q_ref) over [ε_ref,peak, common reach] / q_ref,peak.
    """
    nan = dict(softening_slope=math.nan, residual=math.nan, post_curve_error=math.nan)
    e, q, e_ref, q_ref = (np.asarray(x, float) for x in (e, q, e_ref, q_ref))

    def peak_of(e_, q_):
        i = int(np.argmax(q_))
        passed = i < q_.size - 1 and q_[i + 1:].min() < 0.95 * q_[i]
        return i, passed
    i, passed = peak_of(e, q)
    j, passed_ref = peak_of(e_ref, q_ref)
    if not (passed and passed_ref):
        return nan
    qp, ep = q_ref[j], e_ref[j]
    sel = (e >= e[i] - 1e-15) & (e <= e[i] + SOFT_SPAN + 1e-15)
    if sel.sum() < 2:
        return nan
    slope = float(np.polyfit(e[sel], q[sel], 1)[0]) / (qp / ep)
    top = min(e.max(), e_ref.max())
    if top - RESIDUAL_SPAN <= ep:
        return dict(nan, softening_slope=slope)
    tail = np.linspace(top - RESIDUAL_SPAN, top, 20)
    grid = np.linspace(ep, top, 50)
    return dict(softening_slope=slope,
                residual=float(np.interp(tail, e, q).mean() / qp),
                post_curve_error=float(np.sqrt(np.mean(
                    (np.interp(grid, e, q) - np.interp(grid, e_ref, q_ref)) ** 2)) / qp))


def _differs(out: Path, case: dict) -> list[str]:
    """The tables (``material``, ``loading``, ...) in which the finished run in ``out``
    was made with another case than ``case``; [] if it is not finished or the same."""
    from coupling.case import load_case
    if not fe2_study.finished(out):
        return []
    done = load_case(out / "case.toml")
    return sorted(k for k in set(done) | set(case) if done.get(k) != case.get(k))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--axial-strain", type=float, default=0.012)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--force", action="store_true")
    p.add_argument("--tiny", action="store_true",
                   help="CI size: 30 spheres (reference 60), to 0.3 %%")
    args = p.parse_args(argv)
    base, ref = dict(BASELINE), dict(REFERENCE)
    if args.tiny:
        base["particles"], ref["particles"] = 30, 60
        args.axial_strain = min(args.axial_strain, 0.003)
    if args.jobs < 1:
        p.error(f"--jobs = {args.jobs} is out of range: valid is >= 1")
    if not (math.isfinite(args.axial_strain) and 0 < args.axial_strain < 0.5):
        p.error(f"--axial-strain = {args.axial_strain} is out of range: valid is in (0, 0.5)")
    root = Path(args.out)
    if root.exists() and any(root.iterdir()) and not args.force:
        print(f"--out {root} exists and is not empty: pass --force to resume it", file=sys.stderr)
        return 2
    from coupling.case import dump_toml

    settings = {"reference": ref}
    settings.update({v: dict(base, **VARIANTS[v]) for v in args.variants})
    if args.tiny and "rev_200" in settings:
        settings["rev_200"]["particles"] = 60
    cases = {name: make_case(name, s, args.axial_strain) for name, s in settings.items()}
    stale = [f"{name} ({', '.join(diff)})" for name, diff in
             ((name, _differs(root / "runs" / name, case)) for name, case in cases.items())
             if diff]
    if stale:
        print(f"--out {root} holds finished runs made with other settings: "
              f"{'; '.join(stale)}. Use another --out (nothing is overwritten)", file=sys.stderr)
        return 2
    (root / "runs").mkdir(parents=True, exist_ok=True)
    jobs = []
    for name, case in cases.items():
        out = root / "runs" / name
        if fe2_study.finished(out):
            continue
        path = root / "runs" / f"{name}.toml"
        path.write_text(dump_toml(case))
        jobs.append((path, out))
    if jobs:
        from concurrent.futures import ThreadPoolExecutor
        print(f"running {len(jobs)} case(s), {args.jobs} at a time", flush=True)
        with ThreadPoolExecutor(args.jobs) as pool:
            for out, seconds, code in pool.map(fe2_study.run_one, jobs):
                print(f"  {Path(out).name}: exit {code} after {seconds:.0f} s", flush=True)
    width = cases["reference"]["mesh"]["width"]
    ref_out = root / "runs" / "reference"
    if not fe2_study.finished(ref_out):
        print("the reference run did not finish: no errors to compute", file=sys.stderr)
        return 1
    e_ref, q_ref = curve(ref_out, width)
    post_ref = post_peak(e_ref, q_ref, e_ref, q_ref)
    rows = []
    for name in settings:
        out = root / "runs" / name
        if not fe2_study.finished(out):
            continue
        summary = json.loads((out / "summary.json").read_text())
        e, q = curve(out, width)
        top = min(e.max(), e_ref.max())
        grid = np.linspace(0.0, top, 50)
        diff = np.interp(grid, e, q) - np.interp(grid, e_ref, q_ref)
        steps = fe2_study.read_csv(out / "steps.csv")[1:]
        iters = sum(int(s["iterations"]) for s in steps)
        post = post_peak(e, q, e_ref, q_ref)
        rows.append(dict(
            run=name, **{k: settings[name][k] for k in BASELINE},
            completed=summary["completed"], reached=float(e.max()),
            peak_Pa=float(q.max()), peak_error=float(q.max() / q_ref.max() - 1.0),
            curve_error=float(np.sqrt(np.mean(diff ** 2)) / q_ref.max()),
            softening_slope=post["softening_slope"],
            slope_error=post["softening_slope"] / post_ref["softening_slope"] - 1.0,
            residual=post["residual"], residual_error=post["residual"] - post_ref["residual"],
            post_curve_error=post["post_curve_error"],
            accepted=sum(s["reason"] == "ACCEPTED_AT_FLOOR" for s in steps),
            newton_iterations=iters, dem_steps=fe2_study.dem_steps_of(out),
            wall_time=float(summary["wall_time"])))
    columns = list(rows[0])
    with open(root / "tradeoff.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, columns)
        w.writeheader()
        w.writerows(rows)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for r in rows:
        if r["run"] == "reference":  # zero error by definition: a line at its cost
            ax.axvline(r["wall_time"], color="k", lw=0.8, ls="--")
            ax.annotate("reference", (r["wall_time"], 0.5), xycoords=("data", "axes fraction"),
                        rotation=90, fontsize=7, xytext=(-10, 0), textcoords="offset points")
            continue
        err = max(abs(r["peak_error"]), r["curve_error"])
        ax.loglog(r["wall_time"], err, "o", ms=6)
        ax.annotate(r["run"], (r["wall_time"], err), fontsize=7, xytext=(3, 3),
                    textcoords="offset points")
    ax.set_xlabel("wall time of the run [s] (shared 2-core machine)")
    ax.set_ylabel("error vs reference: max(|peak error|, curve RMS / peak)")
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(root / "pareto.png", dpi=110)
    plt.close(fig)
    lines = ["# Speed–accuracy trade", "",
             f"Specimen Q1 1×2 (8 REVs, 2 realisations), χ* = 3, to {args.axial_strain * 100:g} % "
             "axial strain. Reference: " + ", ".join(f"{k} = {v}" for k, v in ref.items()) + ".", "",
             "| run | spheres | I | relax_tol | tangent | mesh | rtol | strategy | reached [%] | peak [MPa] | "
             "peak error | curve error | softening slope | its error | residual / ref. peak | its error | "
             "post-peak curve error | accepted | Newton it. | DEM steps | wall [s] |",
             "|" + "---|" * 21]

    def pct(x, sign=""):
        return "—" if not math.isfinite(x) else f"{x * 100:{sign}.1f} %"
    for r in rows:
        strategy = r["strategy"] + (f", grow {r['grow_after']}" if r["grow_after"] else "") + \
            (f", cap {r['accept_cap']:g}" if r["accept_cap"] != BASELINE["accept_cap"] else "")
        slope = "—" if not math.isfinite(r["softening_slope"]) else f"{r['softening_slope']:.3f}"
        tangent = r["tangent"] + {1: "", 0: ", once per step"}.get(
            r["tangent_every"], f", every {r['tangent_every']} iterations")
        lines.append(f"| {r['run']} | {r['particles']} | {r['inertial_number']:g} | {r['relax_tol']:g} | "
                     f"{tangent} | {r['nx']}×{r['ny']} | {r['rtol']:g} | {strategy} | {r['reached'] * 100:.3f} | "
                     f"{r['peak_Pa'] / 1e6:.1f} | {r['peak_error'] * 100:+.1f} % | {r['curve_error'] * 100:.2f} % | "
                     f"{slope} | {pct(r['slope_error'], '+')} | {pct(r['residual'])} | "
                     f"{pct(r['residual_error'], '+')} | {pct(r['post_curve_error'])} | {r['accepted']} | "
                     f"{r['newton_iterations']} | {r['dem_steps']:.3g} | {r['wall_time']:.0f} |")
    lines += ["", "![pareto](pareto.png)"]
    (root / "tradeoff.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Through the peak: the global strategies of :mod:`fem.stepping` measured on one specimen.

The default FE² specimen (``cases/biaxial_rev.toml``: Q1 2×4, 32 REVs of 100 spheres,
χ* = 3, rough platens, σ3 = 20 MPa), or ``--tiny`` (Q1 1×2, 8 REVs of 40 spheres), loaded
to ``--axial-strain`` (default 3 %, about three times the peak strain) with:

==================  ======================================================================
``strict``          refuse every unconverged step (the behaviour before: stops at the peak)
``floor``           accept a stalled step at a residual floor measured by probes (ECnoise)
                    and below ``accept_cap`` (ACCEPTED_AT_FLOOR)
``floor_cut``       ``floor``, but a stalled step is cut first; acceptance only once the
                    increment is ≤ 2.5e-4
``carry``           accept the best iterate below ``accept_cap`` (ACCEPTED_CARRIED), its
                    out-of-balance force carried into the next step
``viscous``         a numerical viscosity η·K0·(u − u_n), η = 0.1 (ACCEPTED_REGULARIZED)
``floor_half``      ``floor`` with every increment halved: the drift check of accepted steps
==================  ======================================================================

All floor/carry runs stop Newton after 3 iterations without progress
(``stagnation_iterations = 3``). Usage::

    python -m cases.peak_strategies --out DIR [--tiny] [--jobs 2] [--runs floor carry ...]

``DIR/strategies.csv`` and ``DIR/strategies.md``: per run whether it passes the peak (the
reaction falls at least 5 % below its maximum after the peak), the reach (strain reached /
peak strain), committed, converged and accepted steps, the largest accepted relative
residual, Newton iterations, material evaluations and REV calls, wall time, and the
difference of its reaction curve from ``floor_half`` (max over common strains, relative
to the peak reaction). ``DIR/curves.png`` overlays the curves. A finished run is not run
again (delete its folder to redo it).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
STAGNATION = 3
RUNS = {
    "strict": dict(steps=dict(strategy="strict")),
    "floor": dict(steps=dict(strategy="floor"), newton=dict(stagnation_iterations=STAGNATION)),
    "floor_cut": dict(steps=dict(strategy="floor", accept_max_increment=2.5e-4),
                      newton=dict(stagnation_iterations=STAGNATION)),
    "carry": dict(steps=dict(strategy="carry"), newton=dict(stagnation_iterations=STAGNATION)),
    "viscous": dict(steps=dict(strategy="viscous", viscosity=0.1)),
    "floor_half": dict(steps=dict(strategy="floor"), newton=dict(stagnation_iterations=STAGNATION),
                       halve=True),
}
REFERENCE = "floor_half"


def make_case(name: str, args) -> dict:
    from coupling.case import resolve_case

    raw = tomllib.loads((HERE / "biaxial_rev.toml").read_text())
    raw["name"] = name
    raw["loading"]["axial_strain"] = [-abs(args.axial_strain)]
    raw.setdefault("output", {})["xdmf"] = False
    if args.tiny:
        raw["mesh"].update(nx=1, ny=2)
        raw["material"].update(particles=40, realizations=2, seed=5)
        raw["steps"].update(min_increment=2.5e-4)
    spec = RUNS[name]
    raw["steps"].update(spec.get("steps", {}))
    raw["newton"].update(spec.get("newton", {}))
    if spec.get("halve"):
        for key in ("initial_increment", "min_increment", "max_increment"):
            raw["steps"][key] = 0.5 * raw["steps"][key]
        if "accept_max_increment" in raw["steps"]:
            raw["steps"]["accept_max_increment"] *= 0.5
    return resolve_case(raw)


def read_csv(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def curve(out: Path) -> tuple[np.ndarray, np.ndarray]:
    """(−axial strain, −top reaction) of the committed steps."""
    steps = read_csv(out / "steps.csv")
    return (np.array([-float(s["axial_strain"]) for s in steps]),
            np.array([-float(s["top_reaction"]) for s in steps]))


def analyse(out: Path, n_points: int) -> dict:
    """One run's row, from its outputs only."""
    row = {"run": out.name}
    if not (out / "summary.json").exists():
        row.update(completed=False, reason="NO OUTPUT")
        return row
    summary = json.loads((out / "summary.json").read_text())
    steps = read_csv(out / "steps.csv")
    newton = read_csv(out / "newton.csv")
    eps, reaction = curve(out)
    k = int(np.argmax(reaction))
    after = reaction[k:]
    passes = bool(after.size > 1 and after.min() < 0.95 * reaction[k])
    evaluations = summary.get("material_evaluations", 0) + summary.get("failed_step_evaluations", 0)
    row.update(completed=summary["completed"], reason=summary.get("last_step_reason", summary.get("reason")),
               reached=float(eps[-1]), peak_strain=float(eps[k]), peak_reaction=float(reaction[k]),
               reach_over_peak=float(eps[-1] / eps[k]) if eps[k] > 0 else math.nan,
               passes_peak=passes,
               softening=float(1.0 - reaction[-1] / reaction[k]),
               steps=summary.get("steps", len(steps) - 1),
               converged=summary.get("converged_steps"),
               accepted=summary.get("accepted_steps"),
               max_accepted_residual=summary.get("max_accepted_relative_residual"),
               newton_iterations=len(newton), material_evaluations=evaluations,
               rev_calls=evaluations * n_points, wall_time=round(summary["wall_time"], 1),
               message=summary["message"])
    return row


def curve_difference(out: Path, ref: Path) -> float:
    """max |R − R_ref| over the strains both reached, ÷ the reference peak (the reference
    interpolated linearly between its committed steps)."""
    if not ((out / "steps.csv").exists() and (ref / "steps.csv").exists()):
        return math.nan
    e, r = curve(out)
    e_ref, r_ref = curve(ref)
    common = e <= min(e[-1], e_ref[-1])
    return float(np.max(np.abs(r[common] - np.interp(e[common], e_ref, r_ref))) / r_ref.max())


COLUMNS = ("run", "completed", "reason", "passes_peak", "reached", "peak_strain",
           "reach_over_peak", "peak_reaction", "softening", "steps", "converged", "accepted",
           "max_accepted_residual", "newton_iterations", "material_evaluations", "rev_calls",
           "wall_time", "curve_vs_reference", "message")


def figure(root: Path, names: list[str]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name in names:
        if (root / name / "steps.csv").exists():
            e, r = curve(root / name)
            ax.plot(100 * e, r / 1e6, "o-", ms=2.5, label=name)
    ax.set_xlabel("−axial strain [%]")
    ax.set_ylabel("−top reaction [MN/m]")
    ax.set_title("FE² biaxial through the peak: strategies", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(root / "curves.png", dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--tiny", action="store_true", help="1×2 mesh, 40 spheres (CI size)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--axial-strain", type=float, default=0.03)
    p.add_argument("--runs", nargs="+", default=list(RUNS), choices=list(RUNS))
    args = p.parse_args(argv)
    if not (math.isfinite(args.axial_strain) and 0 < abs(args.axial_strain) < 0.5):
        p.error(f"--axial-strain = {args.axial_strain} is out of range: valid is in (0, 0.5)")
    if args.jobs < 1:
        p.error(f"--jobs = {args.jobs} is out of range: valid is >= 1")
    from cases.extremes import run_child
    from coupling.case import dump_toml

    root = Path(args.out)
    cases = {name: make_case(name, args) for name in args.runs}  # validate all first
    root.mkdir(parents=True, exist_ok=True)
    jobs = []
    for name, case in cases.items():
        if (root / name / "summary.json").exists():
            continue  # finished earlier
        path = root / f"{name}.toml"
        path.write_text(dump_toml(case))
        jobs.append((path, root / name))
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(args.jobs) as pool:
        for name, code, seconds in pool.map(run_child, jobs):
            print(f"  {name}: exit {code} after {seconds:.0f} s", flush=True)
    case0 = next(iter(cases.values()))
    n_points = 4 * case0["mesh"]["nx"] * case0["mesh"]["ny"]
    rows = [analyse(root / name, n_points) for name in args.runs]
    for row in rows:
        row["curve_vs_reference"] = curve_difference(root / row["run"], root / REFERENCE) \
            if row["run"] != REFERENCE else 0.0
    with open(root / "strategies.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    figure(root, args.runs)
    lines = ["# Through the peak: strategies", "",
             f"Specimen: {'tiny (1×2 Q1, 40 spheres)' if args.tiny else 'cases/biaxial_rev.toml'}"
             f", target axial strain {100 * abs(args.axial_strain):g} %.", "",
             "| run | outcome | passes peak | reached [%] | peak at [%] | reach/peak | softening | "
             "steps (conv/acc) | max accepted res. | Newton it. | REV calls | wall [s] | "
             "curve vs floor_half |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "reached" not in r:
            lines.append(f"| {r['run']} | {r['reason']} |" + " |" * 11)
            continue
        outcome = "completed" if r["completed"] else f"stopped: {r['reason']}"
        lines.append(
            f"| {r['run']} | {outcome} | {r['passes_peak']} | {100 * r['reached']:.3f} | "
            f"{100 * r['peak_strain']:.3f} | {r['reach_over_peak']:.2f} | {r['softening']:.3f} | "
            f"{r['steps']} ({r['converged']}/{r['accepted']}) | {r['max_accepted_residual']:.2e} | "
            f"{r['newton_iterations']} | {r['rev_calls']} | {r['wall_time']} | "
            f"{r['curve_vs_reference']:.3f} |")
    lines += ["", "Messages:", ""] + [f"- {r['run']}: {r.get('message', '')}" for r in rows]
    lines += ["", "![curves](curves.png)"]
    (root / "strategies.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

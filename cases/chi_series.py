"""The headline figures of the FE² χ* series through the peak (issue 15 §3), from the
committed records of ``cases/chi_series_results/`` (``chi3_floor/`` is the χ* = 3 run at
100 spheres: the default case as it ran with the floor strategy, 2026-12-17, like the
rest of the series): no run is repeated here.

    python -m cases.chi_series --out FIG_DIR [--results cases]

Writes into FIG_DIR:

- ``floor_vs_strain.png`` — (a): the relative residual of every committed step against
  the axial strain, one colour per χ*, converged steps as dots and steps accepted at the
  measured floor as crosses, the acceptance cap dashed; one panel per REV size;
- ``by_chi.png`` — (b): against χ*, the post-peak reach (reached strain / peak strain),
  the Newton iterations per post-peak step and the median accepted residual, at each
  REV size (the χ* series with δ0 = 2.5 µm as lines, the equal-strength runs as open
  markers);
- ``chi_series.md`` and ``chi_series.csv`` — the numbers of both figures, one row per run.

Measures (:func:`measures`): the peak is the largest top reaction; "post-peak" steps are
those after it; ``median_accepted`` is the median relative residual of the post-peak steps
accepted at the floor (ACCEPTED_AT_FLOOR; ``accepted`` and ``max_accepted`` count every
step); ``converged_post`` the post-peak steps converged at
rtol/atol; ``evaluations_per_0.1%`` the REV evaluations after the peak (Newton, floor probes
and the refused attempts) per 0.1 % of axial strain, from attempts.csv.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

#: (label, folder under --results, spheres, χ*, series)
RUNS = (
    ("χ* = 1", "chi_series_results/chi1", 100, 1.0, "chi"),
    ("χ* = 1.5", "chi_series_results/chi1_5", 100, 1.5, "chi"),
    ("χ* = 2", "chi_series_results/chi2", 100, 2.0, "chi"),
    ("χ* = 3", "chi_series_results/chi3_floor", 100, 3.0, "chi"),
    ("χ* = 5", "chi_series_results/chi5", 100, 5.0, "chi"),
    ("χ* = 3, equal strength", "chi_series_results/equalstrength_chi3", 100, 3.0, "equal"),
    ("χ* = 5, equal strength", "chi_series_results/equalstrength_chi5", 100, 5.0, "equal"),
    ("χ* = 1", "chi_series_results/n300_chi1", 300, 1.0, "chi"),
    ("χ* = 3", "chi_series_results/n300_chi3", 300, 3.0, "chi"),
)
COLUMNS = ("label", "folder", "particles", "chi_star", "series", "peak_N_per_m",
           "peak_strain", "reached", "reach_over_peak", "steps", "post_steps",
           "converged_post", "accepted", "median_accepted", "max_accepted",
           "iterations_per_post_step", "evaluations_per_0.1%", "accept_cap")


def _read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def measures(folder: Path) -> dict:
    """The numbers of one run folder (module doc)."""
    steps = _read(folder / "steps.csv")
    attempts = _read(folder / "attempts.csv")
    eps = np.array([-float(s["axial_strain"]) for s in steps])
    reaction = np.array([-float(s["top_reaction"]) for s in steps])
    ip = int(np.argmax(reaction))
    post = steps[ip + 1:]
    accepted = [float(s["relative_residual"]) for s in steps[1:]
                if s["reason"] == "ACCEPTED_AT_FLOOR"]
    accepted_post = [float(s["relative_residual"]) for s in post
                     if s["reason"] == "ACCEPTED_AT_FLOOR"]
    post_steps = {int(s["step"]) for s in post}
    evaluations = sum(int(a["material_evaluations"]) for a in attempts
                      if int(a["step"]) in post_steps)
    span = eps[-1] - eps[ip]
    import tomllib
    case = tomllib.loads((folder / "case.toml").read_text())
    return dict(
        peak_N_per_m=-float(reaction[ip]), peak_strain=float(eps[ip]), reached=float(eps[-1]),
        reach_over_peak=float(eps[-1] / eps[ip]), steps=len(steps) - 1, post_steps=len(post),
        converged_post=sum(s["reason"].startswith("CONVERGED") for s in post),
        accepted=len(accepted),
        median_accepted=float(np.median(accepted_post)) if accepted_post else math.nan,
        max_accepted=max(accepted) if accepted else math.nan,
        iterations_per_post_step=(sum(int(s["iterations"]) for s in post) / len(post)
                                  if post else math.nan),
        **{"evaluations_per_0.1%": evaluations / (span / 1e-3) if span > 0 else math.nan},
        accept_cap=float(case.get("steps", {}).get("accept_cap", math.nan)))


def rows_of(results: Path) -> list[dict]:
    rows = []
    for label, folder, n, chi, series in RUNS:
        path = results / folder
        if not (path / "steps.csv").is_file():
            raise SystemExit(f"chi_series: {path} has no steps.csv (is --results the cases/ "
                             f"folder of the repository?)")
        rows.append(dict(label=label, folder=folder, particles=n, chi_star=chi, series=series,
                         **measures(path)))
    return rows


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def floor_figure(rows, results: Path, path: Path) -> None:
    plt = _pyplot()
    sizes = sorted({r["particles"] for r in rows})
    fig, axes = plt.subplots(1, len(sizes), figsize=(5.5 * len(sizes), 4.2), sharey=True,
                             squeeze=False)
    colours = {1.0: "C3", 1.5: "C1", 2.0: "C2", 3.0: "C0", 5.0: "C4"}
    for ax, n in zip(axes[0], sizes):
        for r in (r for r in rows if r["particles"] == n):
            steps = _read(results / r["folder"] / "steps.csv")[1:]
            e = np.array([-100 * float(s["axial_strain"]) for s in steps])
            res = np.array([float(s["relative_residual"]) for s in steps])
            acc = np.array([s["reason"] == "ACCEPTED_AT_FLOOR" for s in steps])
            c = colours.get(r["chi_star"], "k")
            ls = "-" if r["series"] == "chi" else ":"
            ax.semilogy(e, res, ls, color=c, lw=0.8, alpha=0.7, label=r["label"])
            ax.semilogy(e[~acc], res[~acc], "o", color=c, ms=3)
            ax.semilogy(e[acc], res[acc], "x", color=c, ms=5)
            ax.axvline(100 * r["peak_strain"], color=c, lw=0.5, ls="--", alpha=0.5)
        cap = next(r["accept_cap"] for r in rows if r["particles"] == n)
        ax.axhline(cap, color="k", ls="--", lw=0.8)
        ax.set_title(f"{n} spheres per REV, 32 REVs (o converged, x accepted)", fontsize=10)
        ax.set_xlabel("axial strain [%] (dashed: each run's peak)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("relative residual of the committed step")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def chi_figure(rows, path: Path) -> None:
    plt = _pyplot()
    keys = (("reach_over_peak", "reached strain / peak strain"),
            ("iterations_per_post_step", "Newton iterations per post-peak step"),
            ("median_accepted", "median accepted relative residual"))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, (k, title) in zip(axes, keys):
        for n, marker in ((100, "o"), (300, "s")):
            for series, fill in (("chi", None), ("equal", "none")):
                g = sorted((r for r in rows if r["particles"] == n and r["series"] == series),
                           key=lambda r: r["chi_star"])
                if not g:
                    continue
                x = [r["chi_star"] for r in g]
                y = [r[k] for r in g]
                ax.plot(x, y, marker + ("-" if series == "chi" else ""), mfc=fill,
                        color="C0" if n == 100 else "C3",
                        label=f"{n} spheres" + (", equal strength" if series == "equal" else ""))
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(plt.NullFormatter())
        ax.set_xticks([1, 1.5, 2, 3, 5])
        ax.set_xticklabels(["1", "1.5", "2", "3", "5"])
        ax.set_xlabel("χ*")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, which="both")
    axes[0].axhline(3.0, color="k", ls="--", lw=0.8)
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(rows) -> str:
    lines = ["| run | spheres | peak [MN/m] at | reach / peak strain | steps (post-peak) | "
             "post-peak converged | accepted (max) | median accepted residual | "
             "Newton it. per post-peak step | REV evaluations per 0.1 % past the peak |",
             "|" + "---|" * 10]
    for r in rows:
        lines.append(
            f"| {r['label']} | {r['particles']} | {r['peak_N_per_m'] / 1e6:.2f} at "
            f"{100 * r['peak_strain']:.2f} % | {r['reach_over_peak']:.2f} | {r['steps']} "
            f"({r['post_steps']}) | {r['converged_post']} of {r['post_steps']} | "
            f"{r['accepted']} ({r['max_accepted']:.3f}) | {r['median_accepted']:.4f} | "
            f"{r['iterations_per_post_step']:.1f} | {r['evaluations_per_0.1%']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m cases.chi_series", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="folder for the figures and tables")
    p.add_argument("--results", default=str(Path(__file__).resolve().parent),
                   help="the cases/ folder holding chi_series_results/ (default: this one)")
    args = p.parse_args(argv)
    results, out = Path(args.results), Path(args.out)
    rows = rows_of(results)
    out.mkdir(parents=True, exist_ok=True)
    floor_figure(rows, results, out / "floor_vs_strain.png")
    chi_figure(rows, out / "by_chi.png")
    text = report(rows)
    (out / "chi_series.md").write_text(text)
    with open(out / "chi_series.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    print(text, end="")
    print(json.dumps({"figures": ["floor_vs_strain.png", "by_chi.png"], "out": str(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

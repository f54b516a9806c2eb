"""The elastic shortcut on a localising specimen: how many REV calls it saves, and what it
changes (issue 35, item 3; the shortcut itself is ``coupling/rev_points.py``).

    python -m cases.shortcut_study [--case cases/biaxial_band_4x8.toml] --out DIR
                                   [--tolerance PA] [--jobs 2] [--ranks 1] [--tiny]
    python -m cases.shortcut_study --compare FULL_RUN SHORTCUT_RUN --out DIR
    python -m cases.shortcut_study --measured FULL_RUN --out DIR

Two ``fe2dem run`` of the case, side by side (``--jobs`` at a time, each on ``--ranks``
MPI ranks): ``DIR/runs/measure`` with ``[material] shortcut = "measure"`` — every trial
strain an REV call, the same calls and bits as ``"none"``, so it is the full run — and
``DIR/runs/unloading`` with ``shortcut = "unloading"``; both with ``shortcut_tolerance``
= ``--tolerance`` (default: the case's, else RevParams' 2e4 Pa) and the other shortcut keys
of the case. Resumable as ``cases.chi_stats`` is (a finished run folder is not run again; a
killed one is resumed). Then, from the records (``--compare``: only this, for any two run
folders, the second one's shortcut on):

- ``per_step.csv``: per committed step of the full run, the axial strain, the fraction of
  Gauss points whose last REV call was *quiet* (it verified the point elastic: misfit
  against its committed tangent's prediction ≤ the tolerance, no bond broken or damaged, no
  contact sliding) and the median and 90th percentile of the element-mean misfit [Pa]; and
  per step of the shortcut run, the fraction of Gauss points whose committed state is the
  shortcut's. Fields are element means over the 2×2 Gauss points (``fields.h5``); a
  fraction over the elements' means is the fraction over the Gauss points.
- ``shortcut.json`` and ``shortcut.md``: REV calls of each run (``summary.json``'s
  ``rev_calls``: every trial strain answered by an REV call, cut attempts included) and
  the fraction saved; material evaluations, steps, wall time; the reaction curve of the
  shortcut run against the full one (the largest and the mean difference past the peak,
  ÷ the full run's peak, at the full run's steps, interpolated along the load path); the
  peaks; and the
  band (``cases.band_study``'s definitions: angle, width in mm and in elements,
  localisation index) of both at the strains of ``--at`` [%].

``--measured RUN``: what a ``"measure"`` run says alone (:func:`measured`: per step the
quiet fraction, the element-mean misfit's percentiles and the sliding contacts per REV,
summarised before and after the peak).

``--tiny`` (CI): the tiny REV specimen of ``tests/coupling/rev_cases.py`` with one packing
(the preparation is most of a fresh run's time) loaded to −0.3 % and unloaded to −0.15 %
(the shortcut's branch), tolerance 3e5 Pa, no band.
"""
from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

from cases.chi.outputs import write_csv

DEFAULT_CASE = Path(__file__).parent / "biaxial_band_4x8.toml"
MODES = ("measure", "unloading")
TINY_CASE = """\
name = "shortcut_tiny"
[mesh]
element = "Q1"
width = 0.05
height = 0.1
nx = 1
ny = 2
[material]
kind = "rev"
particles = 40
realizations = 1
seed = 5
chi_star = 2.0
[loading]
confining_pressure = 20.0e6
platens = "rough"
axial_strain = [-0.003, -0.0015]
[steps]
initial_increment = 2.5e-4
min_increment = 1.0e-4
max_increment = 2.5e-4
[newton]
rtol = 1.0e-4
atol = 1.0
max_iterations = 12
"""


class StudyError(Exception):
    """A study that cannot go on (a run folder of another case, a run that failed)."""


def study_cases(base: dict, tolerance: float | None) -> dict:
    """The two cases of the study, by mode."""
    out = {}
    for mode in MODES:
        case = copy.deepcopy(base)
        case["name"] = f"{base.get('name', 'case')}_shortcut_{mode}"
        case["material"]["shortcut"] = mode
        if tolerance is not None:
            case["material"]["shortcut_tolerance"] = float(tolerance)
        out[mode] = case
    return out


def run_study(base: dict, out: Path, tolerance, jobs: int, ranks: int) -> None:
    from cases.chi.design import execute, folder_state
    runs = []
    for mode, case in study_cases(base, tolerance).items():
        folder = out / "runs" / mode
        runs.append(dict(name=mode, case=case, folder=folder,
                         state=folder_state(folder, case)))
    outcomes = execute(runs, jobs, ranks, tool="shortcut_study")
    failed = [o["name"] for o in outcomes if not o["finished"]]
    if failed:
        raise StudyError(f"run(s) {', '.join(failed)} did not finish: see {out / 'logs'}")


def _steps(run: Path) -> list[dict]:
    with open(run / "steps.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _summary(run: Path) -> dict:
    return json.loads((run / "summary.json").read_text())


def _field_steps(run: Path, *names: str) -> list[dict]:
    """Per name of ``names``, {step: element-mean array} of that diagnostic in
    ``fields.h5`` (absent: {}); the file is read once."""
    import h5py
    out = [{} for _ in names]
    with h5py.File(run / "fields.h5", "r") as h5:
        for key in h5:
            if key.startswith("step"):
                for found, name in zip(out, names):
                    if name in h5[key]:
                        found[int(key[4:])] = np.asarray(h5[key][name], dtype=float)
    return out


def per_step(full: Path, short: Path) -> list[dict]:
    quiet, misfit = _field_steps(full, "shortcut_quiet", "shortcut_misfit")
    used, = _field_steps(short, "shortcut")
    strain_short = {int(r["step"]): float(r["axial_strain"]) for r in _steps(short)}
    rows = []
    for r in _steps(full):
        k = int(r["step"])
        m = misfit.get(k)
        m = m[np.isfinite(m)] if m is not None else np.array([])
        rows.append({"step": k, "axial_strain": float(r["axial_strain"]),
                     "quiet_fraction": float(np.mean(quiet[k])) if k in quiet else math.nan,
                     "misfit_p50_Pa": float(np.median(m)) if m.size else math.nan,
                     "misfit_p90_Pa": float(np.percentile(m, 90)) if m.size else math.nan,
                     "shortcut_step": k if k in strain_short else "",
                     "shortcut_axial_strain": strain_short.get(k, math.nan),
                     "shortcut_fraction": float(np.mean(used[k])) if k in used else math.nan})
    return rows


def measured(run: Path, out: Path) -> dict:
    """What a run with ``shortcut = "measure"`` says alone: per committed step the fraction
    of quiet Gauss points, the element-mean misfit's 10th, 50th and 90th percentiles [Pa]
    and the mean sliding contacts per REV (``measured.csv``), and their summary over the
    steps before and after the peak (``measured.json``, ``measured.md``)."""
    quiet, misfit, sliding = _field_steps(run, "shortcut_quiet", "shortcut_misfit",
                                          "n_sliding")
    if not quiet:
        raise StudyError(f"{run}/fields.h5 holds no shortcut_quiet: not a run with "
                         f"shortcut = \"measure\" or \"unloading\"")
    steps = _steps(run)
    reaction = [-float(r["top_reaction"]) for r in steps]
    peak = int(steps[max(range(len(steps)), key=lambda i: reaction[i])]["step"])
    rows = []
    for r in steps:
        k = int(r["step"])
        if k == 0 or k not in quiet:
            continue
        m = misfit[k][np.isfinite(misfit[k])]
        p10, p50, p90 = (np.percentile(m, (10, 50, 90)) if m.size else (math.nan,) * 3)
        rows.append({"step": k, "axial_strain": float(r["axial_strain"]),
                     "past_peak": k > peak, "quiet_fraction": float(np.mean(quiet[k])),
                     "misfit_p10_Pa": float(p10), "misfit_p50_Pa": float(p50),
                     "misfit_p90_Pa": float(p90),
                     "sliding_per_rev": float(np.mean(sliding[k])) if k in sliding else math.nan})
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "measured.csv", rows, list(rows[0]))
    result = {"run": str(run), "peak_step": peak}
    for name, part in (("before_peak", [x for x in rows if not x["past_peak"]]),
                       ("past_peak", [x for x in rows if x["past_peak"]])):
        if not part:
            continue
        q = np.array([x["quiet_fraction"] for x in part])
        result[name] = {
            "steps": len(part), "quiet_fraction_mean": float(q.mean()),
            "quiet_fraction_max": float(q.max()),
            "misfit_p10_Pa_range": [float(np.nanmin([x["misfit_p10_Pa"] for x in part])),
                                    float(np.nanmax([x["misfit_p10_Pa"] for x in part]))],
            "misfit_p50_Pa_range": [float(np.nanmin([x["misfit_p50_Pa"] for x in part])),
                                    float(np.nanmax([x["misfit_p50_Pa"] for x in part]))],
            "sliding_per_rev_mean": float(np.nanmean([x["sliding_per_rev"] for x in part]))}
    (out / "measured.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# What the committed tangent predicts: `{run}`", "",
             "| | steps | quiet Gauss points, mean (largest) | element-mean misfit, 10th "
             "percentile [kPa] | median [kPa] | sliding contacts per REV |",
             "|---|---|---|---|---|---|"]
    for name in ("before_peak", "past_peak"):
        if name in result:
            x = result[name]
            lines.append(f"| {name.replace('_', ' ')} | {x['steps']} | "
                         f"{100 * x['quiet_fraction_mean']:.1f} % "
                         f"({100 * x['quiet_fraction_max']:.1f} %) | "
                         f"{x['misfit_p10_Pa_range'][0] / 1e3:.0f}–"
                         f"{x['misfit_p10_Pa_range'][1] / 1e3:.0f} | "
                         f"{x['misfit_p50_Pa_range'][0] / 1e3:.0f}–"
                         f"{x['misfit_p50_Pa_range'][1] / 1e3:.0f} | "
                         f"{x['sliding_per_rev_mean']:.1f} |")
    (out / "measured.md").write_text("\n".join(lines) + "\n")
    return result


def curve_difference(full: Path, short: Path) -> dict:
    """The shortcut run's reaction against the full run's, at the full run's load times
    (``steps.csv``'s ``time``, the path length of the load program: monotone through any
    turn of the program), interpolated."""
    a, b = _steps(full), _steps(short)
    ta = np.array([float(r["time"]) for r in a])
    fa = np.array([-float(r["top_reaction"]) for r in a])
    ea = np.array([-float(r["axial_strain"]) for r in a])
    tb = np.array([float(r["time"]) for r in b])
    fb = np.array([-float(r["top_reaction"]) for r in b])
    eb = np.array([-float(r["axial_strain"]) for r in b])
    common = (ta >= tb[0]) & (ta <= tb[-1])
    diff = np.interp(ta[common], tb, fb) - fa[common]
    peak = int(np.argmax(fa))
    past = ta[common] > ta[peak]
    scale = float(fa[peak])
    return {"peak_full_N_per_m": scale, "peak_full_strain_pct": 100 * float(ea[peak]),
            "peak_shortcut_N_per_m": float(np.max(fb)),
            "peak_shortcut_strain_pct": 100 * float(eb[int(np.argmax(fb))]),
            "max_abs_difference_over_peak": float(np.max(np.abs(diff)) / scale),
            "mean_difference_past_peak_over_peak":
                float(np.mean(diff[past]) / scale) if past.any() else math.nan,
            "common_time": [float(ta[common][0]), float(ta[common][-1])]}


def costs(run: Path) -> dict:
    s = _summary(run)
    if "rev_calls" not in s:
        raise StudyError(f"{run}/summary.json has no rev_calls (a run of an earlier "
                         f"fe2dem, or not an REV run)")
    return {"rev_calls": int(s["rev_calls"]), "material_evaluations":
            int(s.get("material_evaluations", 0)), "steps": int(s["n_steps"]),
            "wall_time_s": float(s["wall_time"]), "verdict": s.get("verdict", {}).get("run"),
            "final_axial_strain": float(s["final_axial_strain"]),
            "resumed_from_step": s.get("resumed_from_step")}


def bands(full: Path, short: Path, at) -> list[dict]:
    from cases.band.analysis import compare
    from cases.band.measure import THRESHOLD_STD
    return compare([str(full), str(short)], at, THRESHOLD_STD)


def compare_runs(full: Path, short: Path, out: Path, at) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    rows = per_step(full, short)
    write_csv(out / "per_step.csv", rows, list(rows[0]))
    c_full, c_short = costs(full), costs(short)
    result = {"full": str(full), "shortcut": str(short), "costs_full": c_full,
              "costs_shortcut": c_short,
              "rev_calls_saved_fraction": 1.0 - c_short["rev_calls"] / c_full["rev_calls"],
              "curve": curve_difference(full, short)}
    quiet = np.array([r["quiet_fraction"] for r in rows], dtype=float)
    used = np.array([r["shortcut_fraction"] for r in rows], dtype=float)
    result["quiet_fraction_mean"] = float(np.nanmean(quiet)) if np.isfinite(quiet).any() \
        else math.nan
    result["shortcut_fraction_mean"] = float(np.nanmean(used)) if np.isfinite(used).any() \
        else math.nan
    try:
        result["bands"] = bands(full, short, at) if at else []
    except Exception as exc:  # a run without a band (the tiny one) says so
        result["bands"] = []
        result["bands_error"] = f"{type(exc).__name__}: {exc}"
    (out / "shortcut.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    text = report(result)
    (out / "shortcut.md").write_text(text)
    return result


def report(r: dict) -> str:
    a, b, c = r["costs_full"], r["costs_shortcut"], r["curve"]
    lines = ["# The elastic shortcut against the full run", "",
             f"Full run (shortcut = \"measure\"): `{r['full']}`; shortcut run: `{r['shortcut']}`.",
             "", "| | full | shortcut |", "|---|---|---|",
             f"| REV calls | {a['rev_calls']} | {b['rev_calls']} "
             f"({100 * r['rev_calls_saved_fraction']:.1f} % saved) |",
             f"| material evaluations | {a['material_evaluations']} | "
             f"{b['material_evaluations']} |",
             f"| steps | {a['steps']} | {b['steps']} |",
             f"| wall time [s] | {a['wall_time_s']:.0f} | {b['wall_time_s']:.0f} |",
             f"| reached [%] | {-100 * a['final_axial_strain']:.2f} | "
             f"{-100 * b['final_axial_strain']:.2f} |",
             f"| peak [MN/m] at [%] | {c['peak_full_N_per_m'] / 1e6:.3f} at "
             f"{c['peak_full_strain_pct']:.2f} | {c['peak_shortcut_N_per_m'] / 1e6:.3f} at "
             f"{c['peak_shortcut_strain_pct']:.2f} |", "",
             f"Reaction of the shortcut run against the full one: largest |Δ| "
             f"{100 * c['max_abs_difference_over_peak']:.2f} % of the peak, mean past the "
             f"peak {100 * c['mean_difference_past_peak_over_peak']:+.2f} % (at the full "
             f"run's steps, load path {c['common_time'][0]:.4g}–{c['common_time'][1]:.4g}).",
             "",
             f"Gauss points whose last REV call was quiet, mean over the full run's steps: "
             f"{100 * r['quiet_fraction_mean']:.1f} %; committed on the shortcut, mean over "
             f"the shortcut run's steps: {100 * r['shortcut_fraction_mean']:.1f} % "
             f"(`per_step.csv`).", ""]
    if r.get("bands"):
        from cases.band.analysis import compare_report
        lines += ["The band of both runs (`cases.band_study --compare`'s definitions):", "",
                  compare_report(r["bands"])]
    elif r.get("bands_error"):
        lines.append(f"No band compared: {r['bands_error']}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m cases.shortcut_study",
                                description=__doc__.split("\n")[0])
    p.add_argument("--case", default=str(DEFAULT_CASE))
    p.add_argument("--out", required=True)
    p.add_argument("--tolerance", type=float, default=None,
                   help="shortcut_tolerance [Pa] of both runs (default: the case's)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--ranks", type=int, default=1)
    p.add_argument("--at", type=float, nargs="*", default=[1.5, 2.5, 4.0], metavar="PCT")
    p.add_argument("--compare", nargs=2, metavar=("FULL_RUN", "SHORTCUT_RUN"))
    p.add_argument("--measured", metavar="RUN",
                   help="only what one run with shortcut = \"measure\" says (measured.*)")
    p.add_argument("--tiny", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    try:
        if args.measured:
            measured(Path(args.measured), out)
            print((out / "measured.md").read_text(), end="")
            return 0
        if args.compare:
            full, short = (Path(x) for x in args.compare)
        else:
            if args.tiny:
                base, tolerance, at = tomllib.loads(TINY_CASE), 3e5, []
            else:
                base = tomllib.loads(Path(args.case).read_text())
                tolerance, at = args.tolerance, args.at
            args.at = at
            run_study(base, out, tolerance, args.jobs, args.ranks)
            full, short = out / "runs" / "measure", out / "runs" / "unloading"
        result = compare_runs(full, short, out, args.at)
    except (StudyError, OSError, ValueError, KeyError) as exc:
        print(f"shortcut_study: error: {exc}", file=sys.stderr)
        return 2
    print(report(result), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())

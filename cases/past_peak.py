"""Past the peak, run by run: how many committed steps converged, how many were certified
(or accepted by an older strategy), and what that cost — from the records of run folders.

    python -m cases.past_peak DIR [DIR ...] [--csv FILE]

One row per run folder (its ``steps.csv`` and ``attempts.csv``): steps, converged,
accepted (any ACCEPTED_* reason) and certified (ACCEPTED_CERTIFIED), Newton iterations
of the committed attempts, cut attempts, REV (material) evaluations of the whole run, the
peak (largest −top reaction) and its strain, the last reaction ÷ the peak and its strain,
and past the peak: the steps, the fraction converged, Newton iterations per step and REV
evaluations per 0.1 % of axial strain (cut attempts included), the largest committed
stress residual [Pa] (NaN for records written before it was recorded) and the same among
the converged steps. Printed as a Markdown table; ``--csv`` writes the numbers too.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

COLUMNS = ("run", "steps", "converged", "accepted", "certified", "iterations",
           "cut_attempts", "evaluations", "peak", "peak_strain", "end_strain", "end_ratio",
           "post_steps", "post_converged_fraction", "post_iterations_per_step",
           "post_evaluations_per_0.1%", "max_stress_residual",
           "max_converged_stress_residual")


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _stress(row: dict) -> float:
    try:
        return float(row.get("stress_residual") or "nan")
    except ValueError:
        return math.nan


def _max(values) -> float:
    values = [v for v in values if not math.isnan(v)]
    return max(values) if values else math.nan


def measures(run: Path) -> dict:
    """The figures of one run folder (see the module docstring)."""
    steps = _rows(run / "steps.csv")
    attempts = _rows(run / "attempts.csv")
    if len(steps) < 2:
        raise ValueError(f"{run}: steps.csv holds no committed step")
    committed = steps[1:]
    reactions = [-float(s["top_reaction"]) for s in steps]
    peak = max(reactions)
    k = reactions.index(peak)
    peak_strain = -float(steps[k]["axial_strain"])
    end_strain = -float(steps[-1]["axial_strain"])
    post = steps[k + 1:]
    post_evaluations = sum(int(s["material_evaluations"]) for s in post)
    span = end_strain - peak_strain
    converged = [s for s in committed if s["reason"].startswith("CONVERGED")]
    return {
        "run": str(run), "steps": len(committed), "converged": len(converged),
        "accepted": sum(s["reason"].startswith("ACCEPTED") for s in committed),
        "certified": sum(s["reason"] == "ACCEPTED_CERTIFIED" for s in committed),
        "iterations": sum(int(s["iterations"]) for s in committed),
        "cut_attempts": sum(a["committed"] == "False" for a in attempts),
        "evaluations": sum(int(s["material_evaluations"]) for s in committed),
        "peak": peak, "peak_strain": peak_strain, "end_strain": end_strain,
        "end_ratio": reactions[-1] / peak if peak else math.nan,
        "post_steps": len(post),
        "post_converged_fraction": (sum(s["reason"].startswith("CONVERGED") for s in post)
                                    / len(post)) if post else math.nan,
        "post_iterations_per_step": (sum(int(s["iterations"]) for s in post) / len(post))
        if post else math.nan,
        "post_evaluations_per_0.1%": post_evaluations / (span * 1000) if span > 0 else math.nan,
        "max_stress_residual": _max(_stress(s) for s in committed),
        "max_converged_stress_residual": _max(_stress(s) for s in converged),
    }


def _cell(value) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def table(results: list[dict]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in results:
        lines.append("| " + " | ".join(_cell(r[c]) for c in COLUMNS) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cases.past_peak", description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (steps.csv, attempts.csv)")
    parser.add_argument("--csv", type=Path, help="write the numbers to this CSV file")
    args = parser.parse_args(argv)
    try:
        results = [measures(run) for run in args.runs]
    except (OSError, KeyError, ValueError) as exc:
        print(f"past_peak: error: {exc}", file=sys.stderr)
        return 2
    print(table(results))
    if args.csv is not None:
        with open(args.csv, "w", newline="") as fh:
            writer = csv.DictWriter(fh, COLUMNS, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

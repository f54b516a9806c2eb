"""Cost per unit of work past the peak, from run folders (issue 35, item 4).

    python -m bench.cost_per_work LABEL=DIR [LABEL=DIR ...] [--out bench/cost_per_work.csv]

Per run folder (``steps.csv``, ``attempts.csv``, ``summary.json``): the strategy, the
Gauss points, the steps and how far past the peak they went, REV (material) evaluations
per 0.1 % of post-peak axial strain (cut attempts included; one evaluation = every Gauss
point's REV once, :func:`cases.past_peak.measures`), Newton iterations per 0.1 % (every
attempt's), the wall seconds per material evaluation over the whole run (Σ of the
committed steps' ``wall_time``, which includes their cut attempts, ÷ Σ their
evaluations: the cost of one Newton iterate of the whole specimen, certificates and
output included) and the same per Gauss point (÷ the Gauss points: the cost of one REV
call with its share of the rest), and REV calls (``summary.json``'s ``rev_calls``, where
the run recorded it; a resumed run counts from its resume only).

Wall times are those of the run as it ran: a run on a shared machine is slower than a
quiet one, so seconds compare only between runs made in the same conditions (say which);
the evaluation counts do not depend on the machine.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

from cases.past_peak import measures

COLUMNS = ("label", "strategy", "gauss_points", "steps", "peak_strain_pct", "end_strain_pct",
           "post_converged_fraction", "evaluations", "post_evaluations_per_0.1%",
           "post_iterations_per_0.1%", "seconds_per_evaluation",
           "seconds_per_gauss_point_call", "wall_s", "rev_calls", "run")


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def cost(label: str, run: Path) -> dict:
    m = measures(run)
    steps = _rows(run / "steps.csv")[1:]
    attempts = _rows(run / "attempts.csv")
    summary = json.loads((run / "summary.json").read_text()) \
        if (run / "summary.json").is_file() else {}
    gauss = summary.get("n_gauss_points")
    peak_step = max(range(len(steps)), key=lambda i: -float(steps[i]["top_reaction"]))
    post_steps = {s["step"] for s in steps[peak_step + 1:]}
    span = m["end_strain"] - m["peak_strain"]
    post_iterations = sum(int(a["iterations"]) for a in attempts if a["step"] in post_steps)
    wall = sum(float(s.get("wall_time") or "nan") for s in steps)
    evaluations = sum(int(s["material_evaluations"]) for s in steps)
    per_eval = wall / evaluations if evaluations else math.nan
    return {"label": label, "strategy": summary.get("strategy", "?"), "gauss_points": gauss,
            "steps": m["steps"], "peak_strain_pct": 100 * m["peak_strain"],
            "end_strain_pct": 100 * m["end_strain"],
            "post_converged_fraction": m["post_converged_fraction"],
            "evaluations": m["evaluations"],
            "post_evaluations_per_0.1%": m["post_evaluations_per_0.1%"],
            "post_iterations_per_0.1%": post_iterations / (span * 1000) if span > 0 else math.nan,
            "seconds_per_evaluation": per_eval,
            "seconds_per_gauss_point_call": per_eval / gauss if gauss else math.nan,
            "wall_s": wall, "rev_calls": summary.get("rev_calls", ""), "run": str(run)}


def _cell(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.3g}"
    return str(v)


def table(rows) -> str:
    head = "| " + " | ".join(COLUMNS[:-1]) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) - 1)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r[c]) for c in COLUMNS[:-1]) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.cost_per_work",
                                description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", metavar="LABEL=DIR")
    p.add_argument("--out", default=None, help="CSV file of the rows")
    args = p.parse_args(argv)
    rows = []
    for item in args.runs:
        label, sep, folder = item.partition("=")
        if not sep or not label or not folder:
            print(f"cost_per_work: error: {item!r} is not LABEL=DIR", file=sys.stderr)
            return 2
        try:
            rows.append(cost(label, Path(folder)))
        except (OSError, ValueError, KeyError) as exc:
            print(f"cost_per_work: error: {folder}: {exc}", file=sys.stderr)
            return 2
    if args.out:
        with open(args.out, "w", newline="") as fh:
            w = csv.DictWriter(fh, COLUMNS)
            w.writeheader()
            for r in rows:
                w.writerow({k: _cell(v) for k, v in r.items()})
    print(table(rows), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())

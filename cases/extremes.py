"""Numerical stability at the extremes: each scene completes or stops with a clear reason.

The same FE² biaxial specimen (``cases/biaxial_rev.toml``, or ``--tiny``) under:

=================  ==========================================================
``brittle``        χ* = 1
``chi100``         χ* = 100 (an almost ductile bond)
``delta_tiny``     δn0 = δt0 = 1e-9 m: every bond breaks at once
``delta_huge``     δn0 = δt0 = 1e-3 m: no bond ever breaks
``frictionless``   μ = 0
``low_confining``  σ3 = 0.2 MPa with bonds 10× stronger (δ0 = 2.5e-5 m)
``huge_step``      the whole axial strain in one increment (cuts expected)
=================  ==========================================================

Usage::

    python cases/extremes.py --out DIR [--tiny] [--jobs 2] [--axial-strain 0.01]

``DIR/extremes.csv`` and ``DIR/extremes.md``: per scene the outcome (completed, or the
stop reason and message), committed steps, cuts, the steps accepted without converging
(the case's strategy; the default case's is ``floor``) and their largest relative
residual, the axial strain reached, the peak reaction and its strain, the reach as a
multiple of the peak strain, bonds broken at the end, and the NaN check (every committed record and field
finite). A run never commits NaN: the check is an assertion of the study, not a hope.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SCENES = {
    "brittle": dict(material=dict(chi_star=1.0)),
    "chi100": dict(material=dict(chi_star=100.0)),
    "delta_tiny": dict(material=dict(delta_n0=1e-9, delta_t0=1e-9)),
    "delta_huge": dict(material=dict(delta_n0=1e-3, delta_t0=1e-3)),
    "frictionless": dict(material=dict(friction=0.0)),
    "low_confining": dict(material=dict(delta_n0=2.5e-5, delta_t0=2.5e-5),
                          loading=dict(confining_pressure=0.2e6)),
    "huge_step": dict(steps="huge"),
}


def make_case(name: str, args) -> dict:
    from coupling.case import resolve_case

    raw = tomllib.loads((HERE / "biaxial_rev.toml").read_text())
    raw["name"] = name
    strain = abs(args.axial_strain)
    raw["loading"]["axial_strain"] = [-strain]
    if args.tiny:
        raw["mesh"].update(nx=1, ny=2)
        raw["material"].update(particles=30, realizations=2)
        raw["steps"].update(min_increment=2.5e-4)
    spec = SCENES[name]
    raw["material"].update(spec.get("material", {}))
    raw["loading"].update(spec.get("loading", {}))
    if spec.get("steps") == "huge":
        raw["steps"].update(initial_increment=strain, max_increment=strain)
    return resolve_case(raw)


def run_child(job):
    """``fe2dem run CASE --out OUT`` in a child process (one BLAS thread), its output in
    ``OUT.log``: ``(name, exit code, seconds)``. ``job`` = (case path, out folder)."""
    case_path, out = job
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    with open(out.parent / (out.name + ".log"), "w") as log:
        proc = subprocess.run([sys.executable, "-m", "coupling.cli", "run", str(case_path),
                               "--out", str(out), "--quiet", "--force"], stdout=log,
                              stderr=subprocess.STDOUT, env=env)
    return out.name, proc.returncode, time.perf_counter() - t0


def outcome(out: Path, code: int, seconds: float, width: float) -> dict:
    """The row of one scene, from its outputs (nothing is trusted that is not on disk)."""
    import h5py

    row = dict(scene=out.name, exit_code=code, wall_time=round(seconds, 1))
    summary_path = out / "summary.json"
    if not summary_path.exists():
        row.update(completed=False, reason="NO OUTPUT", message=(out.parent / (out.name + ".log")).read_text()[-300:])
        return row
    summary = json.loads(summary_path.read_text())
    with open(out / "steps.csv") as fh:
        steps = list(csv.DictReader(fh))
    with open(out / "attempts.csv") as fh:
        attempts = list(csv.DictReader(fh))
    values = np.array([[float(s["axial_strain"]), float(s["top_reaction"]),
                        float(s["residual_norm"])] for s in steps])
    peak_row = int(values[:, 1].argmin())
    accepted = [s for s in steps[1:] if s["reason"].startswith("ACCEPTED")]
    finite = bool(np.all(np.isfinite(values)))
    broken = math.nan
    if (out / "fields.h5").exists():
        with h5py.File(out / "fields.h5") as f:
            for key in f:
                if key.startswith("step"):
                    for name, data in f[key].items():
                        if not name.endswith("_seconds"):
                            finite &= bool(np.all(np.isfinite(data[()])))
            last = f[f"step{len(steps) - 1}"]
            broken = float(np.mean(last["broken_fraction"][()]))
    row.update(completed=bool(summary["completed"]), reason=summary.get("last_step_reason", summary.get("reason")),
               message=summary["message"], committed_steps=len(steps) - 1,
               failed_attempts=sum(a["committed"] == "False" for a in attempts),
               reached_axial_strain=-float(steps[-1]["axial_strain"]),
               peak_stress_Pa=float(-values[:, 1].min() / width),
               peak_axial_strain=-float(values[peak_row, 0]),
               reach_over_peak=(values[-1, 0] / values[peak_row, 0]) if values[peak_row, 0] else math.nan,
               accepted_steps=len(accepted),
               max_accepted_relative_residual=max(
                   (float(s["relative_residual"]) for s in accepted), default=0.0),
               broken_fraction_end=broken, all_finite=finite)
    return row


COLUMNS = ("scene", "completed", "reason", "committed_steps", "failed_attempts",
           "accepted_steps", "max_accepted_relative_residual", "reached_axial_strain",
           "peak_stress_Pa", "peak_axial_strain", "reach_over_peak", "broken_fraction_end",
           "all_finite", "exit_code", "wall_time", "message")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--tiny", action="store_true", help="1×2 mesh, 30 spheres (CI size)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--axial-strain", type=float, default=0.01)
    p.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    args = p.parse_args(argv)
    if not (math.isfinite(args.axial_strain) and 0 < abs(args.axial_strain) < 0.5):
        p.error(f"--axial-strain = {args.axial_strain} is out of range: valid is in (0, 0.5)")
    if args.jobs < 1:
        p.error(f"--jobs = {args.jobs} is out of range: valid is >= 1")
    root = Path(args.out)
    if root.exists() and any(root.iterdir()) and not args.force:
        print(f"--out {root} exists and is not empty: pass --force", file=sys.stderr)
        return 2
    from coupling.case import dump_toml

    cases = {name: make_case(name, args) for name in args.scenes}  # validate all first
    root.mkdir(parents=True, exist_ok=True)
    jobs = []
    for name, case in cases.items():
        path = root / f"{name}.toml"
        path.write_text(dump_toml(case))
        jobs.append((path, root / name))
    # each job is a child process: threads only wait for them
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(run_child, jobs))
    width = next(iter(cases.values()))["mesh"]["width"]
    rows = [outcome(root / name, code, seconds, width) for name, code, seconds in results]
    with open(root / "extremes.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    lines = ["# Stability at the extremes", "",
             f"Specimen: {'tiny (1×2 Q1, 30 spheres)' if args.tiny else 'cases/biaxial_rev.toml'}, "
             f"axial strain {abs(args.axial_strain) * 100:g} %.", "",
             "| scene | outcome | steps | failed attempts | accepted (max res.) | reached [%] | "
             "peak [MPa] at [%] | reached / peak strain | broken at end | all finite | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        outcome_text = "completed" if r.get("completed") else f"stopped: {r.get('reason')}"
        lines.append(f"| {r['scene']} | {outcome_text} | {r.get('committed_steps', '')} | "
                     f"{r.get('failed_attempts', '')} | {r.get('accepted_steps', '')} "
                     f"({r.get('max_accepted_relative_residual', math.nan):.2g}) | "
                     f"{100 * r.get('reached_axial_strain', math.nan):.3f} | "
                     f"{r.get('peak_stress_Pa', math.nan) / 1e6:.2f} at "
                     f"{100 * r.get('peak_axial_strain', math.nan):.2f} | "
                     f"{r.get('reach_over_peak', math.nan):.2f} | "
                     f"{r.get('broken_fraction_end', math.nan):.3f} | {r.get('all_finite')} | {r['wall_time']} |")
    lines += ["", "Messages:", ""] + [f"- {r['scene']}: {r.get('message', '')}" for r in rows]
    (root / "extremes.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The multiscale biaxial study: does progressive bond damage (χ*) smooth Newton?

One plane-strain specimen (aspect ratio 2, rough platens, σ3 = 20 MPa, a pool of REV
realisations assigned by Gauss-point id so that the field is heterogeneous), the same
mesh, REVs and step control for every run, loaded in axial strain past the peak:

- series ``chistar``: χ* ∈ {1, 1.5, 2, 3} at δn0 = δt0 = 2.5 µm;
- series ``delta0``:  δn0 = δt0 ∈ {1.25, 2.5, 5} µm at χ* = 1 (strength without ductility);
- each with every tangent method of ``--tangents`` (default: condensed, perturbation).

Usage::

    python cases/fe2_study.py --out DIR [--jobs 2] [--tangents condensed perturbation]
        [--chi-stars 1 1.5 2 3] [--deltas 1.25e-6 2.5e-6 5e-6] [--axial-strain 0.02]
        [--nx 2 --ny 4] [--particles 100] [--realizations 4] [--tiny] [--force]

Every run is ``fe2dem run`` on a generated case (``DIR/runs/<name>.toml``) in its
own process (``--jobs`` at a time, one BLAS thread each); on a cluster, run the cases
with ``mpiexec -n K fe2dem run DIR/runs/<name>.toml --out DIR/runs/<name>`` and then this
script with ``--analyse-only``. A finished run (``summary.json`` present, not interrupted)
is never run again; an interrupted one (SIGTERM: it checkpointed) is resumed with
``fe2dem run --resume``; so a study continues with ``--force`` and nothing finished is
overwritten.

Per run (``summary.csv``): completion and the reason; the largest axial strain reached;
committed steps, Newton iterations (total, per step before/around/after the peak),
cuts and failed attempts; the peak of the mean axial stress −reaction/width and its
strain; the mean residual contraction ratio r_{k+1}/r_k of the steps around the peak;
wall time and DEM steps. ``report.md`` holds the tables, the figures
(``iterations.png`` iterations per step vs axial strain per χ*; ``residuals.png`` the
residual history of the peak step; ``curves.png`` the specimen curves; ``maps_<run>.png``
mean damage and deviatoric strain at the peak and at the end) and the conclusions the
numbers support.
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
from pathlib import Path

import numpy as np

from cases.rev_size import equal_strength_delta0

HERE = Path(__file__).resolve().parent
BASE_CASE = HERE / "biaxial_rev.toml"
AROUND_PEAK = 2  # steps on each side of the peak step that count as "around the peak"


def run_name(series: str, chi_star: float, delta0: float, tangent: str) -> str:
    return f"{series}_chi{chi_star:g}_d{delta0 * 1e6:.4g}um_{tangent}"


def plan(args) -> list[dict]:
    """The runs of the study: one dict per run (name, series, chi_star, delta0, tangent)."""
    runs, seen = [], set()
    for tangent in args.tangents:
        for chi in args.chi_stars:
            runs.append(dict(series="chistar", chi_star=chi, delta0=2.5e-6, tangent=tangent))
        for d0 in args.deltas:
            runs.append(dict(series="delta0", chi_star=1.0, delta0=d0, tangent=tangent))
    if args.equal_strength:
        # same peak bond force on a proportional path as χ* ≤ 2 at 2.5 µm: for χ* > 2 the
        # envelope is χ*²/(4(χ*−1)) times the initial surface's, so δ0 is scaled by its
        # inverse — ductility without extra strength
        for tangent in args.tangents:
            for chi in args.chi_stars:
                if chi > 2:
                    runs.append(dict(series="equalstrength", chi_star=chi,
                                     delta0=equal_strength_delta0(chi),
                                     tangent=tangent))
    out = []
    for r in runs:
        key = (r["chi_star"], r["delta0"], r["tangent"])
        if key in seen:  # χ* = 1, δ0 = 2.5 µm is in both series: run it once
            continue
        seen.add(key)
        r["name"] = run_name(r["series"], r["chi_star"], r["delta0"], r["tangent"])
        out.append(r)
    return out


def make_case(args, run: dict) -> dict:
    """The base case with the run's parameters (validated by the driver)."""
    import tomllib
    from coupling.case import resolve_case

    raw = tomllib.loads(BASE_CASE.read_text())
    raw["name"] = run["name"]
    raw["mesh"].update(nx=args.nx, ny=args.ny)
    raw["material"].update(particles=args.particles, realizations=args.realizations,
                           chi_star=float(run["chi_star"]), delta_n0=float(run["delta0"]),
                           delta_t0=float(run["delta0"]), tangent=run["tangent"])
    raw["loading"]["axial_strain"] = [-abs(args.axial_strain)]
    raw["steps"].update(initial_increment=args.initial_increment,
                        max_increment=args.max_increment, min_increment=args.min_increment)
    raw["newton"].update(rtol=args.rtol, max_iterations=args.max_iterations)
    return resolve_case(raw)


def finished(out: Path) -> bool:
    """A run is finished when its summary exists and it was not interrupted (a SIGTERM
    writes a summary too, with a checkpoint to resume from)."""
    path = Path(out) / "summary.json"
    return path.exists() and not json.loads(path.read_text()).get("interrupted")


def run_one(job) -> tuple[str, float, int]:
    """Run one case in a child process (fresh interpreter, one BLAS thread); an
    interrupted run is resumed from its checkpoint."""
    case_path, out = job
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    if (Path(out) / "checkpoint" / "manifest.json").exists() and (Path(out) / "summary.json").exists():
        cmd = ["run", "--resume", str(out), "--quiet"]
    else:
        cmd = ["run", str(case_path), "--out", str(out), "--quiet", "--force"]
    with open(Path(out).parent / (Path(out).name + ".log"), "a") as log:
        proc = subprocess.run([sys.executable, "-m", "coupling.cli"] + cmd,
                              stdout=log, stderr=subprocess.STDOUT, env=env)
    return str(out), time.perf_counter() - t0, proc.returncode


def run_all(args, runs: list[dict], root: Path) -> None:
    from coupling.case import dump_toml

    jobs = []
    for r in runs:
        out = root / "runs" / r["name"]
        if finished(out):
            continue  # finished earlier: never run (or overwrite) it again
        case = make_case(args, r)
        out.mkdir(parents=True, exist_ok=True)
        case_path = root / "runs" / f"{r['name']}.toml"
        tmp = case_path.with_suffix(".toml.tmp")
        tmp.write_text(dump_toml(case))
        os.replace(tmp, case_path)
        jobs.append((case_path, out))
    if not jobs:
        return
    print(f"running {len(jobs)} case(s), {args.jobs} at a time", flush=True)
    # each job is a child process (`fe2dem run`): threads only wait for them
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(args.jobs) as pool:
        for out, seconds, code in pool.map(run_one, jobs):
            print(f"  {Path(out).name}: exit {code} after {seconds:.0f} s", flush=True)


# ---------------------------------------------------------------------------- analysis

def read_csv(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def dem_steps_of(out: Path) -> float:
    """DEM steps of the committed evaluations of a run, summed over its Gauss points and
    steps (the ``dem_steps`` fields of ``fields.h5``; NaN without fields)."""
    path = Path(out) / "fields.h5"
    if not path.exists():
        return math.nan
    import h5py
    with h5py.File(path) as f:
        return float(sum(f[k]["dem_steps"][()].sum() for k in f if k.startswith("step")))


def analyse_run(root: Path, run: dict, width: float) -> dict | None:
    out = root / "runs" / run["name"]
    if not finished(out):
        return None
    summary = json.loads((out / "summary.json").read_text())
    steps = read_csv(out / "steps.csv")
    newton = read_csv(out / "newton.csv")
    attempts = read_csv(out / "attempts.csv")
    strain = np.array([-float(s["axial_strain"]) for s in steps])
    stress = np.array([-float(s["top_reaction"]) / width for s in steps])
    iters = np.array([int(s["iterations"]) for s in steps[1:]])
    cuts = np.array([int(s["cuts"]) for s in steps[1:]])
    k_peak = int(np.argmax(stress))
    committed = len(steps) - 1
    # Newton rows of the committed attempts, by step
    last_attempt = {}
    for a in attempts:
        if a["committed"] == "True":
            last_attempt[int(a["step"])] = int(a["attempt"])
    residuals = {}
    for row in newton:
        s, a = int(row["step"]), int(row["attempt"])
        if last_attempt.get(s) == a:
            residuals.setdefault(s, []).append(float(row["relative_residual"]))
    around = [s for s in range(max(1, k_peak - AROUND_PEAK), min(committed, k_peak + AROUND_PEAK) + 1)]
    ratios = []
    for s in around:
        r = np.array(residuals.get(s, []))
        r = r[r > 0]
        if r.size >= 3:
            ratios.extend((r[2:] / r[1:-1]).tolist())  # skip the predictor jump
    pre = iters[:max(k_peak - AROUND_PEAK - 1, 0)]
    mid = iters[max(k_peak - AROUND_PEAK - 1, 0):k_peak + AROUND_PEAK]
    post = iters[k_peak + AROUND_PEAK:]
    dem_steps = dem_steps_of(out)
    return dict(
        name=run["name"], series=run["series"], chi_star=run["chi_star"], delta0=run["delta0"],
        tangent=run["tangent"], completed=bool(summary["completed"]), reason=summary.get("last_step_reason", summary.get("reason")),
        max_axial_strain=float(strain.max()), committed_steps=committed,
        newton_iterations=int(iters.sum()), iterations_per_step=float(iters.mean()) if iters.size else math.nan,
        iterations_pre_peak=float(pre.mean()) if pre.size else math.nan,
        iterations_around_peak=float(mid.mean()) if mid.size else math.nan,
        iterations_post_peak=float(post.mean()) if post.size else math.nan,
        cuts=int(cuts.sum()), failed_attempts=int(sum(a["committed"] == "False" for a in attempts)),
        peak_stress_Pa=float(stress[k_peak]), strain_at_peak=float(strain[k_peak]),
        peak_step=k_peak, contraction_around_peak=float(np.median(ratios)) if ratios else math.nan,
        wall_time=float(summary["wall_time"]), dem_steps_fields=dem_steps,
    )


def deviatoric_strain_fields(case: dict, fields: Path, steps: list[int]) -> dict:
    """Element-averaged deviatoric strain (second invariant, plane strain) at ``steps``."""
    import h5py
    from fem import biaxial_mesh, biaxial_problem

    m = case["mesh"]
    mesh = biaxial_mesh(m["width"], m["height"], m["nx"], m["ny"], m["element"])
    problem = biaxial_problem(mesh, m["element"], case["loading"]["confining_pressure"],
                              case["loading"]["platens"])
    asm = problem.assembler
    out = {}
    with h5py.File(fields) as f:
        for s in steps:
            u = f[f"step{s}"]["displacement"][()]
            u = np.asarray(u)
            u = u[:, :2].reshape(-1) if u.ndim == 2 else u
            eps = asm.strain(_dofs_from_nodal(problem, u))          # (ngp, 3)
            exx, eyy, gxy = eps[:, 0], eps[:, 1], eps[:, 2]
            mean = (exx + eyy) / 3.0
            dev = np.sqrt(2.0 / 3.0 * ((exx - mean) ** 2 + (eyy - mean) ** 2 + mean ** 2
                                       + 0.5 * gxy ** 2))
            out[s] = asm.element_average(dev)
    return out


def _dofs_from_nodal(problem, nodal: np.ndarray) -> np.ndarray:
    """Nodal (x, y) displacements as written to the XDMF series → the DOF vector."""
    basis = problem.assembler.basis
    u = np.zeros(basis.N)
    n_nodes = basis.mesh.p.shape[1]
    xy = nodal.reshape(-1, 2)[:n_nodes]
    nd = basis.nodal_dofs
    u[nd[0]] = xy[:, 0]
    u[nd[1]] = xy[:, 1]
    return u


def figures(root: Path, args, rows: list[dict], runs: list[dict]) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    width = args.width
    tangents = sorted({r["tangent"] for r in rows})
    chis = sorted({r["chi_star"] for r in rows if r["series"] == "chistar" or r["delta0"] == 2.5e-6})
    colours = {c: plt.cm.viridis(i / max(len(chis) - 1, 1)) for i, c in enumerate(chis)}

    def chistar_rows(t):
        return [r for r in rows if r["tangent"] == t and abs(r["delta0"] - 2.5e-6) < 1e-12]

    fig, axes = plt.subplots(1, len(tangents), figsize=(5 * len(tangents), 3.8), squeeze=False)
    for ax, t in zip(axes[0], tangents):
        for r in chistar_rows(t):
            steps = read_csv(root / "runs" / r["name"] / "steps.csv")[1:]
            e = [-float(s["axial_strain"]) * 100 for s in steps]
            ax.plot(e, [int(s["iterations"]) for s in steps], "o-", ms=3,
                    color=colours[r["chi_star"]], label=f"χ* = {r['chi_star']:g}")
        ax.set_title(f"tangent: {t}")
        ax.set_xlabel("axial strain −ε_yy [%]")
        ax.set_ylabel("Newton iterations of the committed attempt")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(root / "iterations.png", dpi=110)
    plt.close(fig)
    made.append("iterations.png")

    def peak_attempt(r):
        """The committed attempt of the peak step: (step, attempt, label)."""
        rows_peak = [x for x in read_csv(root / "runs" / r["name"] / "newton.csv")
                     if int(x["step"]) == r["peak_step"]]
        if not rows_peak:
            return None
        last = max(int(x["attempt"]) for x in rows_peak)
        return str(r["peak_step"]), str(last), f"step {r['peak_step']}"

    def last_failed_attempt(r):
        """The last attempt that was cut: where (and how) the step control gave up."""
        failed = [a for a in read_csv(root / "runs" / r["name"] / "attempts.csv")
                  if a["committed"] == "False"]
        if not failed:
            return None
        a = failed[-1]
        return a["step"], a["attempt"], f"Δε = {float(a['increment']):.1e}"

    for name, pick, title in (("residuals.png", peak_attempt, "peak step"),
                              ("stall.png", last_failed_attempt, "last failed attempt")):
        fig, axes = plt.subplots(1, len(tangents), figsize=(5 * len(tangents), 3.8), squeeze=False)
        for ax, t in zip(axes[0], tangents):
            for r in chistar_rows(t):
                picked = pick(r)
                if picked is None:
                    continue
                step, attempt, label = picked
                res = [float(x["relative_residual"])
                       for x in read_csv(root / "runs" / r["name"] / "newton.csv")
                       if x["step"] == step and x["attempt"] == attempt]
                ax.semilogy(range(len(res)), res, "o-", ms=3, color=colours[r["chi_star"]],
                            label=f"χ* = {r['chi_star']:g} ({label})")
            ax.axhline(args.rtol, color="k", lw=0.8, ls="--", label="rtol")
            ax.set_title(f"{title}, tangent: {t}")
            ax.set_xlabel("Newton iteration")
            ax.set_ylabel("relative residual")
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3, which="both")
        fig.tight_layout()
        fig.savefig(root / name, dpi=110)
        plt.close(fig)
        made.append(name)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in rows:
        steps = read_csv(root / "runs" / r["name"] / "steps.csv")
        e = [-float(s["axial_strain"]) * 100 for s in steps]
        q = [-float(s["top_reaction"]) / width / 1e6 for s in steps]
        ls = "-" if r["tangent"] == tangents[0] else "--"
        if abs(r["delta0"] - 2.5e-6) < 1e-12:
            axes[0].plot(e, q, ls, color=colours.get(r["chi_star"], "k"),
                         label=f"χ* = {r['chi_star']:g}, {r['tangent']}")
        if r["chi_star"] == 1.0:
            axes[1].plot(e, q, ls, label=f"δ0 = {r['delta0'] * 1e6:g} µm, {r['tangent']}")
    for ax, title in zip(axes, ("χ* series (δ0 = 2.5 µm)", "δ0 series (χ* = 1)")):
        ax.set_title(title)
        ax.set_xlabel("axial strain −ε_yy [%]")
        ax.set_ylabel("mean axial stress −F/W [MPa]")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(root / "curves.png", dpi=110)
    plt.close(fig)
    made.append("curves.png")

    for r in rows:
        if r["tangent"] != tangents[0] or abs(r["delta0"] - 2.5e-6) > 1e-12:
            continue
        made.append(damage_map(root, r))
    return made


def damage_map(root: Path, r: dict) -> str:
    import h5py
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from coupling.case import load_case

    out = root / "runs" / r["name"]
    case = load_case(out / "case.toml")
    last = r["committed_steps"]
    peak = r["peak_step"]
    dev = deviatoric_strain_fields(case, out / "fields.h5", [peak, last])
    with h5py.File(out / "fields.h5") as f:
        points = f["mesh/points"][()][:, :2]
        cells = f["mesh/cells"][()]
        damage = {s: f[f"step{s}"]["mean_damage"][()] for s in (peak, last)}
    polys = points[cells[:, :4]] if cells.shape[1] >= 4 else points[cells]
    fig, axes = plt.subplots(1, 4, figsize=(12, 4.2))
    panels = [(damage[peak], f"mean D, peak (step {peak})"), (damage[last], f"mean D, end (step {last})"),
              (dev[peak], "deviatoric strain, peak"), (dev[last], "deviatoric strain, end")]
    for ax, (values, title) in zip(axes, panels):
        pc = PolyCollection(polys, array=np.asarray(values), cmap="magma", edgecolors="none")
        ax.add_collection(pc)
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(pc, ax=ax, shrink=0.8)
    fig.suptitle(r["name"])
    fig.tight_layout()
    name = f"maps_{r['name']}.png"
    fig.savefig(root / name, dpi=100)
    plt.close(fig)
    return name


COLUMNS = ("name", "series", "chi_star", "delta0", "tangent", "completed", "reason",
           "max_axial_strain", "committed_steps", "newton_iterations", "iterations_per_step",
           "iterations_pre_peak", "iterations_around_peak", "iterations_post_peak", "cuts",
           "failed_attempts", "peak_stress_Pa", "strain_at_peak", "peak_step",
           "contraction_around_peak", "wall_time", "dem_steps_fields")


def write_summary(root: Path, rows: list[dict]) -> None:
    tmp = root / "summary.csv.tmp"
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, root / "summary.csv")


def conclusions(rows: list[dict]) -> list[str]:
    """Statements the numbers support (computed, not written in advance)."""
    lines = []
    for t in sorted({r["tangent"] for r in rows}):
        series = sorted((r for r in rows if r["tangent"] == t and abs(r["delta0"] - 2.5e-6) < 1e-12),
                        key=lambda r: r["chi_star"])
        if len(series) < 2:
            continue
        brittle, most = series[0], series[-1]
        lines.append(
            f"- tangent {t}: χ* = {brittle['chi_star']:g} reached {brittle['max_axial_strain'] * 100:.2f} % "
            f"({'completed' if brittle['completed'] else 'stopped: ' + brittle['reason']}) with "
            f"{brittle['iterations_around_peak']:.1f} iterations/step around the peak, "
            f"{brittle['cuts']} cuts; χ* = {most['chi_star']:g} reached {most['max_axial_strain'] * 100:.2f} % "
            f"({'completed' if most['completed'] else 'stopped: ' + most['reason']}) with "
            f"{most['iterations_around_peak']:.1f} iterations/step around the peak, {most['cuts']} cuts.")
        order = [r["cuts"] + r["failed_attempts"] for r in series]
        its = [r["newton_iterations"] for r in series]
        reach = [round(r["max_axial_strain"] * 100, 3) for r in series]
        if len(set(order)) == 1:
            verdict = "the same for every χ*: no effect of damage on the step control here"
        elif all(a >= b for a, b in zip(order, order[1:])):
            verdict = "non-increasing in χ*: progressive damage needs fewer cuts"
        elif all(a <= b for a, b in zip(order, order[1:])):
            verdict = "non-decreasing in χ*: progressive damage needs MORE cuts"
        else:
            verdict = "not monotone in χ*"
        lines.append(f"  along χ* = {[r['chi_star'] for r in series]}: cuts + failed attempts {order} "
                     f"({verdict}); Newton iterations {its}; largest axial strain reached {reach} %.")
        beyond = [round(r["max_axial_strain"] / r["strain_at_peak"] - 1.0, 3) for r in series]
        lines.append(f"  reach beyond the specimen's peak strain, (ε_max / ε_peak − 1), along χ*: "
                     f"{beyond}; peak stress [MPa] {[round(r['peak_stress_Pa'] / 1e6, 1) for r in series]} "
                     f"at ε_peak [%] {[round(r['strain_at_peak'] * 100, 3) for r in series]}.")
        strength = sorted((r for r in rows if r["tangent"] == t and r["chi_star"] == 1.0),
                          key=lambda r: r["delta0"])
        if len(strength) >= 2:
            lines.append(
                f"  strength alone (χ* = 1, δ0 = {[round(r['delta0'] * 1e6, 2) for r in strength]} µm): "
                f"reach {[round(r['max_axial_strain'] * 100, 3) for r in strength]} %, beyond the peak "
                f"{[round(r['max_axial_strain'] / r['strain_at_peak'] - 1.0, 3) for r in strength]}, "
                f"cuts + failed {[r['cuts'] + r['failed_attempts'] for r in strength]}: a stronger bond moves "
                f"the peak (and the reach) without ductility; compare the reach beyond the peak.")
    for t in sorted({r["tangent"] for r in rows}):
        eq = sorted((r for r in rows if r["tangent"] == t and
                     (r["series"] == "equalstrength" or
                      (r["chi_star"] <= 2 and abs(r["delta0"] - 2.5e-6) < 1e-12))),
                    key=lambda r: r["chi_star"])
        if any(r["series"] == "equalstrength" for r in eq):
            lines.append(
                f"- tangent {t}, equal peak bond force (δ0 scaled by 4(χ*−1)/χ*² for χ* > 2): "
                f"χ* = {[r['chi_star'] for r in eq]}, δ0 = {[round(r['delta0'] * 1e6, 3) for r in eq]} µm: "
                f"peak {[round(r['peak_stress_Pa'] / 1e6, 1) for r in eq]} MPa, reach "
                f"{[round(r['max_axial_strain'] * 100, 3) for r in eq]} %, beyond the peak "
                f"{[round(r['max_axial_strain'] / r['strain_at_peak'] - 1.0, 3) for r in eq]}, "
                f"cuts + failed {[r['cuts'] + r['failed_attempts'] for r in eq]}, completed "
                f"{[r['completed'] for r in eq]}.")
    return lines


def report(root: Path, args, rows: list[dict], made: list[str]) -> None:
    lines = ["# FE² biaxial study: progressive damage (χ*) and global Newton convergence", "",
             f"Specimen {args.width} × {2 * args.width} m, Q1 {args.nx}×{args.ny} "
             f"({4 * args.nx * args.ny} REVs), {args.particles} spheres per REV, "
             f"{args.realizations} realisations by Gauss-point id, rough platens, σ3 = 20 MPa, "
             f"axial strain to {args.axial_strain * 100:g} %, Newton rtol {args.rtol:g}, "
             f"max {args.max_iterations} iterations, increments {args.initial_increment:g} "
             f"(min {args.min_increment:g}, max {args.max_increment:g}).", "",
             "| run | completed | max strain [%] | steps | it/step pre | it/step around peak | "
             "it/step post | cuts | failed | peak [MPa] | ε at peak [%] | contraction | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['completed']} | {r['max_axial_strain'] * 100:.3f} | {r['committed_steps']} | "
            f"{r['iterations_pre_peak']:.1f} | {r['iterations_around_peak']:.1f} | "
            f"{r['iterations_post_peak']:.1f} | {r['cuts']} | {r['failed_attempts']} | "
            f"{r['peak_stress_Pa'] / 1e6:.2f} | {r['strain_at_peak'] * 100:.3f} | "
            f"{r['contraction_around_peak']:.2f} | {r['wall_time']:.0f} |")
    lines += ["", "## What the numbers say", ""] + conclusions(rows) + [""]
    lines += [f"![{m}]({m})" for m in made]
    tmp = root / "report.md.tmp"
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, root / "report.md")


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--tangents", nargs="+", default=["condensed", "perturbation"])
    p.add_argument("--chi-stars", type=float, nargs="+", default=[1.0, 1.5, 2.0, 3.0])
    p.add_argument("--deltas", type=float, nargs="+", default=[1.25e-6, 2.5e-6, 5e-6])
    p.add_argument("--axial-strain", type=float, default=None, help="default 0.02 (--tiny: 0.012)")
    p.add_argument("--nx", type=int, default=2)
    p.add_argument("--ny", type=int, default=4)
    p.add_argument("--width", type=float, default=0.05, help=argparse.SUPPRESS)
    p.add_argument("--particles", type=int, default=100)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--initial-increment", type=float, default=1e-3)
    p.add_argument("--max-increment", type=float, default=2e-3)
    p.add_argument("--min-increment", type=float, default=1e-5)
    p.add_argument("--rtol", type=float, default=5e-4)
    p.add_argument("--max-iterations", type=int, default=15)
    p.add_argument("--equal-strength", action="store_true",
                   help="also run χ* > 2 with δ0 scaled to the same peak bond force")
    p.add_argument("--tiny", action="store_true", help="CI size: 1×2 mesh, 40 spheres")
    p.add_argument("--force", action="store_true", help="resume into a non-empty DIR")
    p.add_argument("--analyse-only", action="store_true")
    args = p.parse_args(argv)
    if args.tiny:
        args.nx, args.ny, args.particles, args.realizations = 1, 2, 40, 2
        args.chi_stars, args.deltas = [1.0, 3.0], [2.5e-6]
    if args.axial_strain is None:
        args.axial_strain = 0.012 if args.tiny else 0.02
    for name in ("jobs", "nx", "ny", "particles", "realizations", "max_iterations"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} = {getattr(args, name)} is out of range: valid is >= 1")
    for name in ("axial_strain", "initial_increment", "max_increment", "min_increment", "rtol"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            p.error(f"--{name.replace('_', '-')} = {v} is out of range: valid is > 0")
    if any(c < 1 for c in args.chi_stars):
        p.error("--chi-stars: every χ* must be >= 1")
    if any(d <= 0 for d in args.deltas):
        p.error("--deltas: every δ0 must be > 0 m")
    return args


def main(argv=None) -> int:
    args = parse(argv)
    root = Path(args.out)
    if root.exists() and any(root.iterdir()) and not (args.force or args.analyse_only):
        print(f"--out {root} exists and is not empty: pass --force to resume it", file=sys.stderr)
        return 2
    root.mkdir(parents=True, exist_ok=True)
    runs = plan(args)
    for r in runs:  # validate every case before running any
        make_case(args, r)
    if not args.analyse_only:
        run_all(args, runs, root)
    rows = [row for row in (analyse_run(root, r, args.width) for r in runs) if row]
    write_summary(root, rows)
    made = figures(root, args, rows, runs) if rows else []
    report(root, args, rows, made)
    print(f"{len(rows)} of {len(runs)} runs analysed; see {root / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

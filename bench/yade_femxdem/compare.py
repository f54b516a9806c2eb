"""bench/yade_femxdem's side-by-side figures: YADE msFEM2D against fe2dem on one specimen.

    .venv/bin/python -m bench.yade_femxdem.compare --yade work/yade2d_s100k \\
        --fe2dem work/fe2dem_s100k --out results/s100k

Reads a run_yade2d.sh folder and a run_fe2dem.sh folder, writes into OUT: ``steps.csv``
(one row per committed step of each code: axial strain, top reaction [N/m], Newton
iterations, REV evaluations (DEM calls of all Gauss points), wall time, the stress
residual [Pa] by fe2dem's measure and relative to the mean axial stress), ``summary.csv``
(the figures per code and per phase before / at / past the peak), ``reaction.png`` (both
reaction curves and both residuals), and copies of the raw records it used. The phase of
a step: "at" within ±0.25 % axial strain of the code's own peak, "before"/"past" either
side; a curve still rising at its last step has only "before" (``peak_is_last_step``).

Per Newton iteration: a step's wall time ÷ its REV evaluations (each evaluation is one
REV call at every Gauss point and one linear solve); CPU: YADE's steps' CPU (its process
and the pool's workers) ÷ evaluations, fe2dem's REV calls' CPU (both ranks) ÷ evaluations
(its FE side, ``t_assembly_solve``, is ~1 ms). Per REV call: YADE's DEM call of all
Gauss points (pool of P processes) × P ÷ the Gauss points; fe2dem's ``rev.respond`` calls
as run_fe2dem.py timed them, the deferred tangent added. Per sphere-step: the same time ÷
(DEM steps × spheres), YADE's DEM steps as simDEM.shear2D sets them.
"""
from __future__ import annotations

import argparse
import csv
import json
import re
import shutil
from pathlib import Path

import numpy as np

from bench.yade_femxdem.residual import run as yade_residuals

AT_PEAK = 2.5e-3  # |axial strain - peak strain| counted as "at the peak"


def _csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def yade_steps(folder: Path) -> tuple[list[dict], dict]:
    res = folder / "result"
    info = json.loads((res / "run.json").read_text())
    calls = _csv(res / "dem_calls.csv")
    iters = {}
    step = 0
    for line in (res / "log.txt").read_text().splitlines():
        m = re.search(r"step (\d+) start", line)
        if m:
            step = int(m.group(1))
        m = re.search(r"Convergence reached after (\d+) iteration", line)
        if m:
            iters[step] = int(m.group(1))
    resid = {r["step"]: r for r in yade_residuals(folder)}
    surf = np.loadtxt(res / "biaxial_surf.dat", comments="#", ndmin=2)
    step_cpu = {k: float(surf[k, 4]) for k in range(len(surf))} if surf.shape[1] > 4 else {}
    cpu_of = lambda r: float(r.get("cpu", "nan"))  # noqa: E731  (absent in older runs)
    rows = []
    for k in sorted(iters):
        c = [r for r in calls if int(r["step"]) == k]
        wall = float(resid[k]["step_wall"])
        rows.append({"code": "yade", "step": k, "axial_strain": resid[k]["axial_strain"],
                     "top_reaction": resid[k]["yade_force_top"], "iterations": iters[k],
                     "evaluations": len(c), "wall": wall, "cpu": step_cpu.get(k, float("nan")),
                     "rev_wall": sum(float(r["wall"]) for r in c),
                     "sphere_steps": sum(int(r["dem_steps_sum"]) for r in c) * int(c[0]["particles"]),
                     "stress_residual": resid[k]["stress_residual"],
                     "stress_residual_over_axial": resid[k]["stress_residual_over_axial"],
                     "relative_residual": resid[k]["relative_residual"]})
    rev = {"calls": len(calls) * info["gauss_points"],
           "wall_per_call": float(np.median([float(r["wall"]) for r in calls]))
           * info["processes"] / info["gauss_points"],
           "per_sphere_step": float(np.median([float(r["wall"]) * info["processes"]
                                               / (int(r["dem_steps_sum"]) * int(r["particles"]))
                                               for r in calls])),
           "dem_steps_per_call": float(np.median([int(r["dem_steps_sum"]) for r in calls]))
           / info["gauss_points"], "particles": int(calls[0]["particles"]),
           "processes": info["processes"],
           "cpu_per_call": float(np.median([cpu_of(r) for r in calls])) / info["gauss_points"],
           "cpu_per_sphere_step": float(np.median([cpu_of(r) / (int(r["dem_steps_sum"])
                                                                 * int(r["particles"])) for r in calls])),
           "cpu_per_iteration": sum(step_cpu.get(r["step"], float("nan")) for r in rows)
           / sum(r["evaluations"] for r in rows)}
    return rows, rev


def fe2dem_steps(folder: Path) -> tuple[list[dict], dict]:
    steps = [r for r in _csv(folder / "steps.csv") if int(r["step"]) > 0]
    width = 0.05
    code = "fe2dem" if folder.name.startswith("fe2dem") else f"fe2dem:{folder.name}"
    code = f"fe2dem:{folder.name[len('fe2dem_'):]}" if folder.name.startswith("fe2dem_") else code
    rows = [{"code": code, "step": int(r["step"]), "axial_strain": float(r["axial_strain"]),
             "top_reaction": float(r["top_reaction"]), "iterations": int(r["iterations"]),
             "evaluations": int(r["material_evaluations"]), "wall": float(r["wall_time"]),
             "cpu": float("nan"),
             "rev_wall": float("nan"), "sphere_steps": float("nan"),
             "stress_residual": float(r["stress_residual"]),
             "stress_residual_over_axial": float(r["stress_residual"]) / (abs(float(r["top_reaction"])) / width),
             "relative_residual": float(r["relative_residual"])} for r in steps]
    calls = []
    for path in sorted(folder.parent.glob(folder.name + ".rev_calls.rank*.csv")):
        calls += _csv(path)
    total_cpu = sum(float(r["cpu"]) for r in calls if r["kind"] in ("respond", "tangent"))
    respond = [r for r in calls if r["kind"] == "respond"]
    tangent = [r for r in calls if r["kind"] == "tangent"]
    t_tan = float(np.mean([float(r["wall"]) for r in tangent])) * len(tangent) / max(len(respond), 1)
    run = [r for r in respond if int(r["dem_steps"]) > 0]
    rev = {"calls": len(run),
           "wall_per_call": float(np.median([float(r["wall"]) for r in run])) + t_tan,
           "per_sphere_step": float(np.median([float(r["wall"]) / (int(r["dem_steps"]) * int(r["particles"]))
                                               for r in run])),
           "dem_steps_per_call": float(np.median([int(r["dem_steps"]) for r in run])),
           "particles": int(run[0]["particles"]), "tangent_per_call": t_tan,
           "processes": len(list(folder.parent.glob(folder.name + ".rev_calls.rank*.csv"))),
           "cpu_per_call": float(np.median([float(r["cpu"]) for r in run]))
           + float(np.mean([float(r["cpu"]) for r in tangent])) * len(tangent) / max(len(respond), 1),
           "cpu_per_sphere_step": float(np.median([float(r["cpu"]) / (int(r["dem_steps"]) * int(r["particles"]))
                                                   for r in run])),
           # the REV calls' CPU (both ranks) per evaluation; the FE side's is t_assembly_solve
           "cpu_per_iteration": total_cpu / sum(r["evaluations"] for r in rows)}
    return rows, rev


def phases(rows: list[dict]) -> dict:
    """Step rows by phase relative to the code's own peak |reaction|."""
    peak = max(rows, key=lambda r: abs(r["top_reaction"]))
    last = rows[-1]
    out = {"before": [], "at": [], "past": []}
    if peak is last:  # still rising: no peak reached
        out["before"] = list(rows)
        rows = []
    for r in rows:
        d = r["axial_strain"] - peak["axial_strain"]  # negative strains: past = more negative
        if abs(d) <= AT_PEAK:
            out["at"].append(r)
        elif d > 0:
            out["before"].append(r)
        else:
            out["past"].append(r)
    out["peak_strain"], out["peak_reaction"] = peak["axial_strain"], peak["top_reaction"]
    out["peak_is_last"] = peak is last
    return out


def summary(rows: list[dict], rev: dict) -> list[dict]:
    ph = phases(rows)
    out = []
    for name in ("all", "before", "at", "past"):
        rs = rows if name == "all" else ph[name]
        if not rs:
            continue
        ev = sum(r["evaluations"] for r in rs)
        out.append({"code": rows[0]["code"], "phase": name, "steps": len(rs),
                    "strain_from": rs[0]["axial_strain"], "strain_to": rs[-1]["axial_strain"],
                    "iterations_mean": np.mean([r["iterations"] for r in rs]),
                    "iterations_max": max(r["iterations"] for r in rs),
                    "evaluations": ev, "wall": sum(r["wall"] for r in rs),
                    "wall_per_iteration": sum(r["wall"] for r in rs) / ev,
                    "stress_residual_median": float(np.median([r["stress_residual"] for r in rs])),
                    "stress_residual_max": max(r["stress_residual"] for r in rs),
                    "over_axial_max": max(r["stress_residual_over_axial"] for r in rs),
                    "peak_strain": ph["peak_strain"], "peak_reaction": ph["peak_reaction"],
                    "peak_is_last_step": ph["peak_is_last"],
                    "cpu_per_iteration": rev["cpu_per_iteration"],
                    "rev_wall_per_call": rev["wall_per_call"],
                    "rev_cpu_per_call": rev["cpu_per_call"],
                    "rev_cpu_per_sphere_step": rev["cpu_per_sphere_step"],
                    "rev_per_sphere_step": rev["per_sphere_step"],
                    "rev_dem_steps_per_call": rev["dem_steps_per_call"],
                    "particles": rev["particles"], "processes": rev["processes"]})
    return out


def _write(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def figure(path: Path, runs, initial: float) -> None:
    """The reaction curves of ``runs`` [(rows, label)] (from ``initial`` [N/m], σ3 × width
    at zero strain) and their committed states' stress residuals."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(6.4, 7.4), sharex=True)
    for (rows, label), style in zip(runs, ("o-", "s-", "^-", "v-", "d-")):
        e = [-100 * r["axial_strain"] for r in rows]
        a.plot([0] + e, [initial / 1e3] + [-r["top_reaction"] / 1e3 for r in rows], style, ms=3,
               label=label)
        b.semilogy(e, [r["stress_residual"] for r in rows], style, ms=3, label=label)
    a.set_ylabel("top reaction, compression [kN/m]")
    a.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.01))
    a.grid(True)
    b.set_xlabel("axial strain, compression [%]")
    b.set_ylabel("stress residual of the\ncommitted state [Pa]")
    b.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--yade", required=True)
    ap.add_argument("--fe2dem", required=True, nargs="+", help="run_fe2dem.sh folders")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    yfolder, out = Path(args.yade), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    yrows, yrev = yade_steps(yfolder)
    info = json.loads((yfolder / "result" / "run.json").read_text())
    rows, summ = list(yrows), summary(yrows, yrev)
    runs = [(yrows, f"YADE msFEM2D, {yrev['particles']}-disc RVEs, |du|/|u| < {info['rtol']:g}")]
    for folder in map(Path, args.fe2dem):
        frows, frev = fe2dem_steps(folder)
        rows += frows
        summ += summary(frows, frev)
        case = (folder / "case.toml").read_text()
        tangent = re.search(r'^tangent = "(\w+)"', case, re.M).group(1)
        tol = re.search(r"^stress_tol = ([\d.e+-]+)", case, re.M).group(1)
        runs.append((frows, f"{frows[0]['code']}, {frev['particles']}-sphere REVs, {tangent} "
                            f"tangent, stress residual <= {float(tol):g} Pa"))
    _write(out / "steps.csv", rows)
    _write(out / "summary.csv", summ)
    figure(out / "reaction.png", runs, info["confining"] * 0.05)
    raw = out / "raw"
    raw.mkdir(exist_ok=True)
    for name in ("biaxial_surf.dat", "dem_calls.csv", "log.txt", "run.json"):
        shutil.copy(yfolder / "result" / name, raw / f"yade_{name}")
    shutil.copy(yfolder / "load.txt", raw / "yade_load.txt")
    _write(raw / "yade_residual.csv", yade_residuals(yfolder))
    for ffolder in map(Path, args.fe2dem):
        for name in ("steps.csv", "newton.csv", "attempts.csv", "summary.json", "case.toml"):
            shutil.copy(ffolder / name, raw / f"{ffolder.name}_{name}")
        for path in ffolder.parent.glob(ffolder.name + ".*"):
            shutil.copy(path, raw / path.name)
    keys = ["code", "phase", "steps", "strain_to", "iterations_mean", "iterations_max",
            "evaluations", "wall_per_iteration", "cpu_per_iteration", "stress_residual_median",
            "stress_residual_max", "over_axial_max", "rev_wall_per_call", "rev_cpu_per_call",
            "rev_cpu_per_sphere_step"]
    print(" ".join(f"{k:>20.20}" if k == "code" else f"{k:>12.12}" for k in keys))
    for r in summ:
        print(" ".join(f"{r[k]:>12.4g}" if isinstance(r[k], float) else f"{r[k]!s:>20.20}" if k == "code" else f"{r[k]!s:>12.12}"
                       for k in keys))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

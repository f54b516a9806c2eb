"""FE² cost breakdown per Newton iteration, MPI strong scaling, and REV cost scaling.

Usage::

    python -m bench.fe2_cost [--case cases/biaxial_rev.toml] [--steps 3] [--ranks 1 2]
        [--repeat 3] [--scaling] [--out bench]

For each rank count R the reduced case (the first ``--steps`` load steps of ``--case`` at
its ``initial_increment``: ``axial_strain = [-steps·initial_increment]``,
``max_increment = initial_increment``, no figures) is run through
:func:`coupling.driver.run_case` — in this process for R = 1, under
``mpiexec -n R python -m bench.fe2_cost --worker ...`` otherwise (the worker does what
``fe2dem run`` does on every rank, with the material wrapped by a timer). Per material
evaluation (= per Newton iterate: one REV call at every Gauss point) the wrapper records

- ``rev``: Σ over rank 0's Gauss points of the diagnostic ``rev_seconds`` (each REV call's
  wall time), split into ``tangent`` (Σ ``tangent_seconds``) and ``dem`` (the rest: state
  copy, loading, relaxation, measurement);
- ``farm_loop``: rank 0's farm ``timings["evaluate"]`` minus its Σ ``rev_seconds`` (the
  per-Gauss-point Python loop of :class:`coupling.rev_points.RevCells`);
- ``communication``: the farm's ``timings["communication"]`` (bcast of the strains + gather
  of the results, *including the wait for the slowest rank*), split into ``wait`` =
  max(0, max_r Σ rev_r − Σ rev_0) (load imbalance, from the per-Gauss-point
  ``rev_seconds`` of every rank) and ``transfer`` = the rest;
- ``fe``: Σ ``t_assembly_solve`` of newton.csv (assembly + sparse solve);
- ``other``: total − all of the above (Newton/stepping Python, residual assembly, CSV and
  XDMF output), with total = ``wall_time`` of summary.json (run_case minus building the
  problem and preparing the REVs).

Efficiency: ``efficiency`` = T1/(R·T_R) from the median walls; ``paired_efficiency`` the
same within each repeat (1- and R-rank runs back to back), median over repeats;
``utilization`` = Σ_r (REV seconds of rank r) / (R · T_R): the efficiency the run would
have if an REV call cost the same at 1 and R ranks — on a shared machine the REV calls
themselves slow down when the ranks compete for cores, and this separates that from what
the code loses (serial FE/Python, communication, imbalance).

With ``--scaling``: standalone REV calls (:func:`coupling.rev_points.evaluate_rev`, the
default scene, χ* = 2, condensed tangent) for N ∈ {50, 100, 200, 400} spheres and inertial
numbers {1e-3, 3e-4, 1e-4}: the first Newton call of a load step (from the prepared state to
Δε = (+3e-4, −1e-3, 0)) and a call one step later; median of ``--repeat`` (≥ 5) calls.

Writes ``<out>/fe2_cost.csv`` (one row per rank count and repeat), ``fe2_cost_summary.csv``,
``fe2_scaling.csv`` and prints markdown tables. Set OPENBLAS_NUM_THREADS=1 (done here for
the worker processes; BLAS threads only oversubscribe the cores).
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
KIND = "rev_bench"
PARTS = ("dem", "tangent", "farm_loop", "wait", "transfer", "fe", "other")


class TimedPoints:
    """MaterialPoints proxy of a :class:`coupling.material.RevPoints` that records timings."""

    def __init__(self, inner):
        self.inner = inner
        self.farm = inner.farm
        self.n_points = inner.n_points
        self.calls = []

    @property
    def suggested_step_factor(self):
        return self.inner.suggested_step_factor

    def evaluate(self, strain):
        from coupling.farm import block
        t = self.farm.timings
        e0, c0 = t["evaluate"], t["communication"]
        w0 = time.perf_counter()
        out = self.inner.evaluate(strain)
        wall = time.perf_counter() - w0
        diag = out[3]
        size = getattr(self.farm, "size", 1)
        rev = np.asarray(diag["rev_seconds"])
        tan = np.asarray(diag["tangent_seconds"])
        per_rank = [float(rev[slice(*block(self.n_points, r, size))].sum()) for r in range(size)]
        per_rank_tan = [float(tan[slice(*block(self.n_points, r, size))].sum())
                        for r in range(size)]
        lo, hi = block(self.n_points, 0, size)
        self.calls.append(dict(wall=wall, local=t["evaluate"] - e0,
                               communication=t["communication"] - c0,
                               rev0=float(rev[lo:hi].sum()), tangent0=float(tan[lo:hi].sum()),
                               rev_per_rank=per_rank, tangent_per_rank=per_rank_tan,
                               dem_steps=float(np.sum(diag["dem_steps"])),
                               dem_steps_per_rank=[
                                   float(np.sum(np.asarray(diag["dem_steps"])[
                                       slice(*block(self.n_points, r, size))]))
                                   for r in range(size)],
                               max_damage=float(np.max(diag["mean_damage"]))))
        return out

    def commit(self):
        self.inner.commit()

    def initial_stress(self):
        return self.inner.initial_stress()

    def state_dict(self):
        return self.inner.state_dict()

    def load_state_dict(self, state):
        self.inner.load_state_dict(state)

    def close(self):
        self.inner.close()


def timed_kind(made: list) -> dict:
    """``{KIND: factory}`` for ``extra_materials``: the ``rev`` points wrapped in a
    :class:`TimedPoints`, each one appended to ``made``."""
    from coupling.material import rev_factory

    def factory(params, ctx):
        points = TimedPoints(rev_factory(params, ctx))
        made.append(points)
        return points

    return {KIND: factory}


def reduced_case(case_path, steps: int, extra_materials: dict) -> dict:
    """The first ``steps`` load steps of the case at its initial increment, with
    ``kind = KIND`` (``extra_materials``: :func:`timed_kind`)."""
    from coupling.case import resolve_case
    raw = tomllib.loads(Path(case_path).read_text())
    if raw["material"]["kind"] != "rev":
        raise ValueError("bench.fe2_cost needs a case with [material] kind = 'rev'")
    raw["material"]["kind"] = KIND
    inc = float(raw["steps"]["initial_increment"])
    raw["loading"]["axial_strain"] = [-steps * inc]
    raw["steps"]["max_increment"] = inc
    raw.setdefault("output", {})["figures"] = False
    return resolve_case(raw, extra_materials)


def _warm_up():
    """Load every numba kernel (from numba's disk cache) before anything is timed."""
    from coupling.rev_points import RevParams, evaluate_rev, prepare_realization
    params = RevParams(particles=50, chi_star=2.0)
    a = prepare_realization(params, 0, 20e6)
    evaluate_rev(a, np.array([3e-4, -1e-3, 0.0]), params)
    evaluate_rev(a, np.array([3e-4, -1e-3, 0.0]), RevParams(particles=50, tangent="affine"))


def worker(case_path, steps: int, out_dir, result_json) -> int:
    """Run the reduced case on every rank of the launcher's world (or serially)."""
    from coupling.driver import build, run_case
    from coupling.farm import world
    made = []
    kinds = timed_kind(made)
    case = reduced_case(case_path, steps, kinds)
    _warm_up()
    comm = world()
    if comm is not None and comm.Get_rank() != 0:
        _, material, *_ = build(case, kinds)
        material.farm.serve()
        return 0
    t0 = time.perf_counter()
    try:
        result = run_case(case, out_dir, force=True, extra_materials=kinds)
    except BaseException as exc:
        if comm is None:
            raise
        print(f"bench.fe2_cost: error: {exc}", file=sys.stderr, flush=True)
        comm.Abort(2)
    t_total = time.perf_counter() - t0
    points = made[-1]
    summary = json.loads((Path(out_dir) / "summary.json").read_text())
    with open(Path(out_dir) / "newton.csv") as fh:
        rows = list(csv.DictReader(fh))
    res = dict(ranks=1 if comm is None else comm.Get_size(), completed=result.completed,
               n_steps=summary["n_steps"], wall=summary["wall_time"], run_case=t_total,
               n_newton_rows=len(rows),
               t_assembly_solve=sum(float(r["t_assembly_solve"]) for r in rows),
               t_material_newton=sum(float(r["t_material"]) for r in rows),
               calls=points.calls, final_top_reaction=summary["final_top_reaction"],
               n_gauss_points=summary["n_gauss_points"])
    Path(result_json).write_text(json.dumps(res))
    return 0


def breakdown(res: dict) -> dict:
    """Seconds per material evaluation (Newton iterate) of each part, and the imbalance."""
    calls = res["calls"]
    n = len(calls)
    tot = {k: 0.0 for k in PARTS}
    per_rank = np.zeros(res["ranks"])
    for c in calls:
        tot["tangent"] += c["tangent0"]
        tot["dem"] += c["rev0"] - c["tangent0"]
        tot["farm_loop"] += max(c["local"] - c["rev0"], 0.0)
        wait = max(0.0, max(c["rev_per_rank"]) - c["rev0"])
        wait = min(wait, c["communication"])
        tot["wait"] += wait
        tot["transfer"] += c["communication"] - wait
        per_rank += np.array(c["rev_per_rank"])
    tot["fe"] = res["t_assembly_solve"]
    tot["other"] = res["wall"] - sum(tot[k] for k in PARTS if k != "other")
    out = {k: v / n for k, v in tot.items()}
    out["total"] = res["wall"] / n
    out["evaluations"] = n
    out["rev_per_rank"] = (per_rank / n).tolist()
    mean = per_rank.mean()
    out["imbalance"] = float(per_rank.max() / mean - 1.0) if mean > 0 else 0.0
    out["dem_steps_per_eval"] = float(np.mean([c["dem_steps"] for c in calls]))
    steps = np.sum([c["dem_steps_per_rank"] for c in calls], axis=0)
    out["step_imbalance"] = float(steps.max() / steps.mean() - 1.0)
    return out


def run_ranks(case_path, steps, ranks, workdir, launcher="inprocess") -> dict:
    """The reduced case on ``ranks`` ranks; ``launcher`` "inprocess" (ranks = 1 only: this
    process, through run_case) or "mpiexec" (``mpiexec -n ranks`` workers)."""
    out_dir = Path(workdir) / f"run_n{ranks}_{launcher}"
    result_json = Path(workdir) / f"result_n{ranks}_{launcher}.json"
    if launcher == "inprocess":
        worker(case_path, steps, out_dir, result_json)
    else:
        mpiexec = str(Path(sys.executable).parent / "mpiexec")
        if not Path(mpiexec).exists():
            mpiexec = shutil.which("mpiexec")
        cmd = [mpiexec, "-n", str(ranks), sys.executable, "-m", "bench.fe2_cost", "--worker",
               "--case", str(case_path), "--steps", str(steps), "--run-dir", str(out_dir),
               "--result", str(result_json)]
        # the workers import this module as bench.fe2_cost: the repository root on their path
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env=env)
    return json.loads(result_json.read_text())


def run_cli(case_path, steps, ranks, workdir) -> float:
    """``mpiexec -n R fe2dem run`` of the reduced case (rev kind): its summary wall_time."""
    from coupling.case import dump_toml
    case = reduced_case(case_path, steps, timed_kind([]))
    case["material"]["kind"] = "rev"
    path = Path(workdir) / "reduced.toml"
    path.write_text(dump_toml(case))
    exe = str(Path(sys.executable).parent / "fe2dem")
    out = Path(workdir) / f"cli_n{ranks}"
    cmd = ([str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] if ranks > 1 else []) \
        + [exe, "run", str(path), "--out", str(out), "--force", "--quiet"]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text())["wall_time"]


def rev_scaling(repeat: int) -> list[dict]:
    from dataclasses import replace
    from coupling.rev_points import RevParams, evaluate_rev, prepare_realization
    rows = []
    step1 = np.array([3e-4, -1e-3, 0.0])
    for n in (50, 100, 200, 400):
        for inertial in (1e-3, 3e-4, 1e-4):
            params = RevParams(particles=n, chi_star=2.0, inertial_number=inertial)
            a0 = prepare_realization(params, 0, 20e6)
            a1, *_ = evaluate_rev(a0, step1, params)
            for label, committed, strain in (("first", a0, step1),
                                             ("second", a1, 2 * step1)):
                evaluate_rev(committed, strain, params)  # warm-up (numba, caches)
                rec = []
                for _ in range(repeat):
                    _, _, _, st, d = evaluate_rev(committed, strain, params)
                    rec.append((d["rev_seconds"], d["tangent_seconds"], d["dem_steps"]))
                rec = np.array(rec)
                rev_s, tan_s = np.median(rec[:, 0]), np.median(rec[:, 1])
                steps = rec[0, 2]
                rows.append(dict(particles=n, inertial_number=inertial, call=label,
                                 dem_steps=int(steps), rev_seconds=rev_s, tangent_seconds=tan_s,
                                 dem_seconds=rev_s - tan_s,
                                 us_per_dem_step=1e6 * (rev_s - tan_s) / steps,
                                 n_contacts_bonds=int(committed.n_bonds)))
                print(f"N={n} I={inertial:g} {label}: {rev_s * 1e3:.1f} ms "
                      f"(tangent {tan_s * 1e3:.1f}, {int(steps)} steps)", file=sys.stderr,
                      flush=True)
    return rows


def fields_imbalance(run_dir, ranks=(2, 4)) -> list[dict]:
    """Per committed step of a finished run (its fields.h5, last Newton iterate of each step,
    element averages over the Gauss points): the imbalance the rank blocks of
    :func:`coupling.farm.block` would have, from ``dem_steps`` (deterministic work) and from
    ``rev_seconds`` (timed, noisy on a shared machine), and the mean damage."""
    import h5py
    from coupling.farm import block
    os.environ.setdefault("HDF5_USE_FILE_LOCKING", "FALSE")
    rows = []
    with h5py.File(Path(run_dir) / "fields.h5", "r") as h5:
        names = sorted((k for k in h5 if k.startswith("step")), key=lambda k: int(k[4:]))
        for name in names:
            g = h5[name]
            steps = np.asarray(g["dem_steps"], float)
            secs = np.asarray(g["rev_seconds"], float)
            tan = np.asarray(g["tangent_seconds"], float)
            row = dict(step=int(name[4:]), mean_damage=float(np.mean(g["mean_damage"])),
                       max_damage=float(np.max(g["mean_damage"])),
                       dem_steps_per_gp=float(steps.mean()), rev_ms_per_gp=1e3 * float(secs.mean()),
                       tangent_fraction=float(tan.sum() / secs.sum()))
            for r in ranks:  # element blocks = Gauss-point blocks when nel % r == 0
                w = [steps[slice(*block(steps.size, k, r))].sum() for k in range(r)]
                t = [secs[slice(*block(secs.size, k, r))].sum() for k in range(r)]
                row[f"step_imbalance_{r}"] = float(max(w) / np.mean(w) - 1)
                row[f"time_imbalance_{r}"] = float(max(t) / np.mean(t) - 1)
            rows.append(row)
    return rows


def _write(path, rows):
    keys = list(rows[0].keys())
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.fe2_cost", description=__doc__.split("\n")[0])
    p.add_argument("--case", default="cases/biaxial_rev.toml")
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--out", default="bench")
    p.add_argument("--scaling", action="store_true", help="also the REV N / inertial scaling")
    p.add_argument("--scaling-only", action="store_true", help="only the REV scaling")
    p.add_argument("--no-cli", action="store_true", help="skip the `fe2dem run` cross-check")
    p.add_argument("--no-mpi-baseline", dest="mpi_baseline", action="store_false",
                   help="do not also run 1 rank under `mpiexec -n 1` (the efficiency baseline: "
                   "same process placement as the R-rank runs)")
    p.add_argument("--fields", help="only the imbalance analysis of a finished run's fields.h5 "
                   "(its directory)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--run-dir", help=argparse.SUPPRESS)
    p.add_argument("--result", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        return worker(args.case, args.steps, args.run_dir, args.result)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.fields:
        fr = fields_imbalance(args.fields)
        _write(out / "fe2_imbalance.csv", fr)
        print("| step | mean D | max D | DEM steps/GP | REV ms/GP | tangent share | "
              "imbalance 2 ranks (steps / time) | 4 ranks (steps / time) |")
        print("|---|---|---|---|---|---|---|---|")
        for r in fr:
            print(f"| {r['step']} | {r['mean_damage']:.3f} | {r['max_damage']:.3f} | "
                  f"{r['dem_steps_per_gp']:.0f} | {r['rev_ms_per_gp']:.1f} | "
                  f"{r['tangent_fraction']:.2f} | {r['step_imbalance_2']:.3f} / "
                  f"{r['time_imbalance_2']:.3f} | {r['step_imbalance_4']:.3f} / "
                  f"{r['time_imbalance_4']:.3f} |")
        return 0
    rows, summary = [], []
    if args.scaling_only:
        args.repeat = 0
    with tempfile.TemporaryDirectory(prefix="fe2bench") as work:
        configs = [(r, "inprocess" if r == 1 else "mpiexec") for r in args.ranks]
        if args.mpi_baseline and 1 in args.ranks:
            configs.insert(1 + [c[0] for c in configs].index(1), (1, "mpiexec"))
        base_cfg = (1, "mpiexec") if (1, "mpiexec") in configs else configs[0]
        for rep in range(args.repeat):
            for ranks, launcher in configs:
                res = run_ranks(args.case, args.steps, ranks, work, launcher)
                b = breakdown(res)
                cli = float("nan") if args.no_cli else run_cli(args.case, args.steps, ranks, work)
                row = dict(repeat=rep, ranks=ranks, launcher=launcher, n_steps=res["n_steps"],
                           evaluations=b["evaluations"], wall=res["wall"], cli_wall=cli,
                           dem_steps_per_eval=b["dem_steps_per_eval"],
                           **{f"{k}_s": b[k] for k in PARTS}, total_s=b["total"],
                           imbalance=b["imbalance"], step_imbalance=b["step_imbalance"],
                           utilization=sum(b["rev_per_rank"]) / (ranks * b["total"]),
                           rev_rank_s=" ".join(f"{x:.4f}" for x in b["rev_per_rank"]),
                           top_reaction=res["final_top_reaction"])
                rows.append(row)
                print(f"repeat {rep} ranks {ranks} ({launcher}): wall {res['wall']:.2f} s, "
                      f"{b['evaluations']} evaluations, cli {cli:.2f} s", file=sys.stderr,
                      flush=True)
                _write(out / "fe2_cost.csv", rows)
    for row in rows:  # 1-rank baseline and R-rank run of the same repeat
        first = [r for r in rows if r["repeat"] == row["repeat"] and r["ranks"] == base_cfg[0]
                 and r["launcher"] == base_cfg[1]]
        row["paired_efficiency"] = (first[0]["wall"] * base_cfg[0] / (row["ranks"] * row["wall"])
                                    if first else float("nan"))
    if rows:
        _write(out / "fe2_cost.csv", rows)
    for ranks, launcher in configs if rows else []:
        sel = [r for r in rows if r["ranks"] == ranks and r["launcher"] == launcher]
        med = {k: float(np.median([r[k] for r in sel])) for k in
               ("wall", "cli_wall", "total_s", "imbalance", "step_imbalance", "evaluations",
                "utilization",
                "paired_efficiency",
                *[f"{k}_s" for k in PARTS])}
        med["ranks"] = ranks
        med["launcher"] = launcher
        med["rev_rank_s"] = " ".join(
            f"{x:.4f}" for x in np.median([[float(v) for v in r["rev_rank_s"].split()]
                                           for r in sel], axis=0))
        summary.append(med)
    ref = [s for s in summary if (s["ranks"], s["launcher"]) == base_cfg]
    for s in summary:
        s["efficiency"] = ref[0]["wall"] * ref[0]["ranks"] / (s["wall"] * s["ranks"])
        cli_ref = [t for t in summary if t["ranks"] == ref[0]["ranks"]][0]["cli_wall"]
        s["cli_efficiency"] = cli_ref * ref[0]["ranks"] / (s["cli_wall"] * s["ranks"])
    if summary:
        _write(out / "fe2_cost_summary.csv", summary)
    if not summary:
        print("(no FE² runs)")
    print("| ranks | part | s / iteration | % of total |")
    print("|---|---|---|---|")
    for s in summary:
        for k in PARTS:
            print(f"| {s['ranks']} ({s['launcher']}) | {k} | {s[f'{k}_s']:.4f} | {100 * s[f'{k}_s'] / s['total_s']:.1f} |")
        print(f"| {s['ranks']} ({s['launcher']}) | **total** | {s['total_s']:.4f} | 100 |")
    print()
    print("| ranks | wall [s] (median) | efficiency (medians) | paired efficiency (median of "
          "repeats) | REV utilization | fe2dem run wall [s] | efficiency (CLI) | "
          "per-rank REV s/iteration | imbalance max/mean−1 (time) | (DEM steps) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in summary:
        print(f"| {s['ranks']} ({s['launcher']}) | {s['wall']:.2f} | {s['efficiency']:.3f} | "
              f"{s['paired_efficiency']:.3f} | {s['utilization']:.3f} | {s['cli_wall']:.2f} | "
              f"{s['cli_efficiency']:.3f} | {s['rev_rank_s']} | {s['imbalance']:.3f} | "
              f"{s['step_imbalance']:.3f} |")
    if args.scaling or args.scaling_only:
        sc = rev_scaling(max(args.repeat, 5))
        _write(out / "fe2_scaling.csv", sc)
        print()
        print("| N | inertial number | call | DEM steps | REV call [ms] | tangent [ms] | "
              "DEM [ms] | µs / DEM step |")
        print("|---|---|---|---|---|---|---|---|")
        for r in sc:
            print(f"| {r['particles']} | {r['inertial_number']:g} | {r['call']} | {r['dem_steps']} | "
                  f"{1e3 * r['rev_seconds']:.1f} | {1e3 * r['tangent_seconds']:.1f} | "
                  f"{1e3 * r['dem_seconds']:.1f} | {r['us_per_dem_step']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

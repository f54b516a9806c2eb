"""The REV call cost table of bench/yade_femxdem: YADE's msFEM3D RVE step (rev3d_yade.py's
CSV) against fe2dem's ``rev.respond`` with and without the tangent (rev_call_fe2dem.py's
CSV), the same N and strain increments; medians over the calls of each.

    .venv/bin/python -m bench.yade_femxdem.rev_call_table --yade Y.csv [Y.csv ...] \\
        --fe2dem F.csv [F.csv ...] [--csv OUT]

CPU seconds (this process's; the machine is shared, so the wall times, also printed, carry
the load) per call and per sphere-step (÷ DEM steps × spheres). YADE's call is
simDEM.shear3D + getStressAndTangent3D on the scene string (msFEM3D's per-Gauss-point
work), its "DEM only" the same steps run on the loaded scene; fe2dem's DEM steps are the
loading and relaxation steps of the call.
"""
from __future__ import annotations

import argparse
import csv

import numpy as np


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def table(yade_paths, fe2dem_paths) -> list[dict]:
    out = []
    for path in yade_paths:
        r = _rows(path)
        n, steps = int(r[0]["particles"]), np.array([float(x["dem_steps"]) for x in r])
        med = lambda key: float(np.median([float(x[key]) for x in r]))  # noqa: E731
        for what, cpu, wall in (("call (shear3D + tangent)", "cpu_call", "wall_call"),
                                ("DEM steps only", "cpu_dem", "wall_dem")):
            out.append({"code": "yade", "n": n, "what": what, "calls": len(r),
                        "dem_steps": float(np.median(steps)), "cpu_ms": 1e3 * med(cpu),
                        "wall_ms": 1e3 * med(wall),
                        "cpu_us_per_sphere_step": 1e6 * float(np.median(
                            [float(x[cpu]) / (float(x["dem_steps"]) * n) for x in r])),
                        "unbalanced": med("unbalanced")})
    for path in fe2dem_paths:
        r = _rows(path)
        for tangent in (1, 0):
            rs = [x for x in r if int(x["tangent"]) == tangent]
            n = int(rs[0]["particles"])
            med = lambda key: float(np.median([float(x[key]) for x in rs]))  # noqa: E731
            out.append({"code": "fe2dem", "n": n,
                        "what": "respond, tangent (0, 1, 5)" if tangent else "respond, no tangent",
                        "calls": len(rs), "dem_steps": med("dem_steps"), "cpu_ms": 1e3 * med("cpu"),
                        "wall_ms": 1e3 * med("wall"),
                        "cpu_us_per_sphere_step": 1e6 * float(np.median(
                            [float(x["cpu"]) / (float(x["dem_steps"]) * n) for x in rs])),
                        "unbalanced": med("unbalanced")})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--yade", nargs="+", required=True)
    ap.add_argument("--fe2dem", nargs="+", required=True)
    ap.add_argument("--csv")
    args = ap.parse_args(argv)
    rows = table(args.yade, args.fe2dem)
    keys = list(rows[0])
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            for r in rows:
                w.writerow({k: f"{v:.4g}" if isinstance(v, float) else v for k, v in r.items()})
    print(f"{'code':7} {'N':>4} {'what':28} {'calls':>5} {'DEM steps':>9} {'CPU ms':>8} "
          f"{'wall ms':>8} {'CPU us/sph-step':>15} {'unbalanced':>10}")
    for r in rows:
        print(f"{r['code']:7} {r['n']:4d} {r['what']:28} {r['calls']:5d} {r['dem_steps']:9.0f} "
              f"{r['cpu_ms']:8.2f} {r['wall_ms']:8.1f} {r['cpu_us_per_sphere_step']:15.3f} "
              f"{r['unbalanced']:10.2g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""fe2dem's side of bench/yade_femxdem's REV call cost: ``rev.respond`` along the path of
rev3d_yade.py (the same N, contact law and strain increments, each call committed), with
the plane-strain tangent (``columns = (0, 1, 5)``, as an FE² iterate asks) and without.

    .venv/bin/python -m bench.yade_femxdem.rev_call_fe2dem [--n 100] [--seed 0] [--calls 10]
        [--increment 1e-3] [--lateral 0.3] [--csv FILE]

The REV parameters are fe2dem_s100k.toml's ``[material]`` (prepared at σ3 = 100 kPa);
per call: wall and CPU time, DEM steps (loading + relaxation + the tangent's), the
unbalanced-force ratio it relaxed to, the stress. The first call of the process is
preceded by one untimed call with the tangent (numba's kernels loaded from the cache).
"""
from __future__ import annotations

import argparse
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np

from rev.point import RevParams, prepare_realization, respond

CASE = Path(__file__).with_name("fe2dem_s100k.toml")
PLANE_ROWS = (0, 1, 5)


def params_of_case(n: int, seed: int) -> tuple[RevParams, float]:
    case = tomllib.loads(CASE.read_text())
    material = {k: v for k, v in case["material"].items() if k not in ("kind", "realizations")}
    material.update(particles=n, seed=seed)
    return RevParams(**material), float(case["loading"]["confining_pressure"])


def walk(n: int, seed: int, calls: int, increment: float, lateral: float, tangent: bool):
    params, sigma3 = params_of_case(n, seed)
    committed = prepare_realization(params, 0, sigma3)
    respond(committed, committed.strain(), params, columns=PLANE_ROWS)  # warm-up, untimed
    rows, pressure = [], None
    for k in range(1, calls + 1):
        e = np.zeros((3, 3))
        e[1, 1], e[0, 0] = -k * increment, lateral * k * increment
        t0, c0 = time.perf_counter(), time.process_time()
        r = respond(committed, e, params, pressure=pressure,
                    columns=PLANE_ROWS if tangent else ())
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        d = r.diagnostics
        rows.append({"call": k, "tangent": int(tangent), "wall": wall, "cpu": cpu,
                     "dem_steps": int(d["dem_steps"]), "particles": committed.n_particles,
                     "tangent_seconds": d["tangent_seconds"], "unbalanced": d["unbalanced"],
                     "status": int(r.status), "sxx": r.stress[0, 0], "syy": r.stress[1, 1],
                     "szz": r.stress[2, 2]})
        committed, pressure = r.trial, r.pressure
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calls", type=int, default=10)
    ap.add_argument("--increment", type=float, default=1e-3)
    ap.add_argument("--lateral", type=float, default=0.3)
    ap.add_argument("--csv")
    args = ap.parse_args(argv)
    rows = []
    for tangent in (True, False):
        rows += walk(args.n, args.seed, args.calls, args.increment, args.lateral, tangent)
    keys = list(rows[0])
    text = "\n".join([",".join(keys)] + [",".join(f"{r[k]:.6g}" if isinstance(r[k], float)
                                                  else str(r[k]) for k in keys) for r in rows])
    if args.csv:
        Path(args.csv).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

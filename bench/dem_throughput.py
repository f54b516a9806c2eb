"""DEM throughput benchmark: the stepping loop under constant-volume shear, one core.

The scene is the one of ``shared/anchors/dem-bench`` (the very packing the other codes
ran): radii 250–350 µm, ρ = 2700, Kn = Kt = 1e4 N/m, μ = 0.5, dt = 8.407e-7 s, local
damping 0.2, a 50 µm neighbour margin on the pair distance, 100 warm-up steps then
constant-volume pure shear ε̇ = diag(+2, −2, 0) 1/s. N = 1000·k³ by tiling the kit's
periodic packing k×k×k (then a seeded random permutation, as the kit does). ``--bonded``
bonds every contact of the initial packing (strengths so large that none breaks).
Particles are renumbered along a space-filling curve first (LAMMPS and LIGGGHTS sort
their atoms too; the kit's files are in random order).

    python -m bench.dem_throughput [--n 1000 8000] [--steps 20000] [--bonded] [--reps R]
                        [--side-by-side [lammps liggghts]] [--csv FILE] [--packing FILE]

Prints particle-steps/s and contact-steps/s (CPU time of the timed steps only; the median
of ``--reps`` runs) and the ratio to the kit's stored LAMMPS / YADE figures on this
machine. ``--side-by-side`` also runs LAMMPS (and/or LIGGGHTS) here on the same scene
with the kit's own input files and driver (the kit is copied to a temporary directory),
alternating fe2dem / LAMMPS / fe2dem / LAMMPS…, one core each, and prints the measured
ratio; without the codes installed it says so and keeps the stored figures.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from rev.engine import CellControl, run
from rev.diagnostics import measure
from rev.params import BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams
from rev.prepare import create_bonds
from rev.state import Assembly

KIT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared",
                   "anchors", "dem-bench", "packings", "packing_N1000.txt")
RHO, KN, KT, MU = 2700.0, 1e4, 1e4, 0.5
RMIN, RMAX = 250e-6, 350e-6
DT = 0.2 * math.sqrt(RHO * 4.0 / 3.0 * math.pi * RMIN ** 3 / KN)
SKIN = 50e-6
RATE = 2.0
# the kit's medians on this machine (shared/anchors/dem-bench/README.md), particle-steps/s
REFERENCE = {
    ("LAMMPS gran/hooke/history", False): {1000: 8.58e6, 8000: 7.61e6, 27000: 7.75e6},
    ("LIGGGHTS hooke/stiffness", False): {1000: 5.63e6, 8000: 5.62e6, 27000: 5.73e6},
    ("YADE FrictMat", False): {1000: 2.21e6, 8000: 1.64e6, 27000: 9.17e5},
    ("YADE CohFrictMat", True): {1000: 1.40e6, 8000: 1.07e6, 27000: 7.12e5},
}


def read_packing(path: str):
    with open(path) as fh:
        rows = [line for line in fh if line.strip() and not line.startswith("#")]
    box = np.array([float(v) for v in rows[0].split()])
    data = np.array([[float(v) for v in line.split()] for line in rows[1:]])
    return box, data[:, :3], data[:, 3]


def tiled_scene(path: str, k: int, bonded: bool, skin: float = SKIN) -> Assembly:
    box, x, r = read_packing(path)
    shifts = np.array([(i, j, m) for i in range(k) for j in range(k) for m in range(k)], float)
    x = (x[None, :, :] + shifts[:, None, :] * box).reshape(-1, 3)
    r = np.tile(r, k ** 3)
    order = np.random.default_rng(12345 + k).permutation(len(r))
    x, r = x[order], r[order]
    n = len(r)
    bonds = BondParams(enabled=bonded, kn=KN, kt=KT, delta_n0=1.0, delta_t0=1.0, alpha=4.0,
                       chi_star=1.0)
    a = Assembly(ParticleParams(n_particles=n, radius_min=RMIN, radius_max=RMAX, density=RHO),
                 ContactParams(kn=KN, kt=KT, friction=MU), bonds,
                 DynamicsParams(local_damping=0.2, skin=skin / (0.5 * (RMIN + RMAX))),
                 ServoParams(), r, x / (k * box), np.diag(k * box), time_step=DT)
    a.sort_spatially()  # as LAMMPS and LIGGGHTS sort their atoms
    if bonded:
        create_bonds(a)
    return a


def bench_one(path: str, k: int, steps: int, bonded: bool, samples: int = 10,
              skin: float = SKIN) -> dict:
    a = tiled_scene(path, k, bonded, skin)
    control = CellControl.strain_rate(np.diag([RATE, -RATE, 0.0]))
    run(a, control, 100)  # warm-up (and JIT compilation on a cold cache)
    chunk = max(1, steps // samples)
    cpu = 0.0
    wall = 0.0
    contacts = []
    done = 0
    while done < steps:
        todo = min(chunk, steps - done)
        c0, w0 = time.process_time(), time.perf_counter()
        run(a, control, todo)
        cpu += time.process_time() - c0
        wall += time.perf_counter() - w0
        done += todo
        m = measure(a)
        contacts.append(m["n_contacts"] + (a.n_bonds - m["bonds_broken"] if bonded else 0))
    n = a.n_particles
    return dict(n=n, bonded=bonded, steps=steps, cpu_s=cpu, wall_s=wall,
                particle_steps_per_s=n * steps / cpu,
                contact_steps_per_s=float(np.mean(contacts)) * steps / cpu,
                mean_contacts=float(np.mean(contacts)), rebuilds=int(a.counters[1]),
                pairs=int(a.pair_i.size))


KIT_BINARIES = {"lammps": "lmp", "liggghts": "liggghts"}


class SideBySide:
    """The kit in a temporary directory: its inputs built once, one run per call."""

    def __init__(self, packing: str, ns):
        kit = os.path.dirname(os.path.dirname(os.path.abspath(packing)))
        for name in ("run_bench.py", "make_inputs.py", "params.py", "cpustamp.sh"):
            if not os.path.exists(os.path.join(kit, name)):
                raise SystemExit(f"--side-by-side: {name} not found in the kit folder {kit}")
        self.dir = tempfile.mkdtemp(prefix="fe2dem-kit-")
        shutil.copytree(kit, self.dir, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("logs", "results"))
        for root, dirs, files in os.walk(self.dir):  # the shared kit is read-only
            for name in dirs + files:
                path = os.path.join(root, name)
                os.chmod(path, os.stat(path).st_mode | 0o200)
        ks = sorted({round((n / 1000) ** (1 / 3)) for n in ns})
        subprocess.run([sys.executable, "make_inputs.py", os.path.join("packings", "packing_N1000.txt")]
                       + [str(k) for k in ks], cwd=self.dir, check=True, stdout=subprocess.DEVNULL)

    def run(self, code: str, n: int, steps: int) -> dict:
        raw = os.path.join(self.dir, "results", "raw.jsonl")
        before = os.path.getsize(raw) if os.path.exists(raw) else 0
        subprocess.run([sys.executable, "run_bench.py", code, str(n), str(steps), "--reps", "1"],
                       cwd=self.dir, check=True, stdout=subprocess.DEVNULL)
        with open(raw) as fh:
            fh.seek(before)
            return json.loads(fh.read().splitlines()[-1])

    @staticmethod
    def version(code: str) -> str:
        try:
            out = subprocess.run([KIT_BINARIES[code], "-h"], capture_output=True, text=True,
                                 timeout=30).stdout
        except (OSError, subprocess.SubprocessError):
            return "?"
        for line in out.splitlines():
            if line.strip().startswith(("Large-scale Atomic", "LIGGGHTS")) or "version" in line.lower():
                return line.strip()
        return "?"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.dem_throughput", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, nargs="+", default=[1000, 8000],
                   help="sizes (1000·k³)")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--bonded", action="store_true", help="also run the bonded scene")
    p.add_argument("--reps", type=int, default=1, help="repetitions (median reported)")
    p.add_argument("--skin", type=float, default=SKIN,
                   help="fe2dem's neighbour margin on the pair distance [m] (the kit's: 5e-5)")
    p.add_argument("--side-by-side", nargs="*", default=None, metavar="CODE",
                   choices=sorted(KIT_BINARIES),
                   help="also run these kit codes here, alternating with fe2dem "
                        "(default: lammps)")
    p.add_argument("--packing", default=KIT, help="the kit's packing_N1000.txt")
    p.add_argument("--csv", default=None, help="append the results to this CSV")
    args = p.parse_args(argv)
    if not os.path.exists(args.packing):
        raise SystemExit(f"packing file not found: {args.packing}")
    others = []
    kit = None
    if args.side_by_side is not None:
        wanted = args.side_by_side or ["lammps"]
        others = [c for c in wanted if shutil.which(KIT_BINARIES[c])]
        for c in wanted:
            if c not in others:
                print(f"{c}: `{KIT_BINARIES[c]}` is not installed here (apt-get install "
                      f"{c}); its stored figure of the kit is the reference", flush=True)
        if others:
            kit = SideBySide(args.packing, args.n)
            for c in others:
                print(f"side by side: {c} = {SideBySide.version(c)} (kit copy in {kit.dir})",
                      flush=True)
    if not others:
        print("reference: the kit's stored medians on this machine "
              "(shared/anchors/dem-bench/README.md)")
    print(f"{'scene':>10} {'N':>6} {'steps':>6} {'contacts':>9} {'p-steps/s':>10} "
          f"{'c-steps/s':>10} {'vs LAMMPS':>9} {'vs YADE':>8}  (median of {args.reps})")
    rows = []
    for bonded in ([False, True] if args.bonded else [False]):
        for n in args.n:
            k = round((n / 1000) ** (1 / 3))
            if 1000 * k ** 3 != n:
                raise SystemExit(f"--n {n}: must be 1000·k³")
            reps, live = [], {c: [] for c in others}
            for _ in range(args.reps):  # A B A B: fe2dem, then each kit code, in turn
                reps.append(bench_one(args.packing, k, args.steps, bonded, skin=args.skin))
                if not bonded:
                    for c in others:
                        live[c].append(kit.run(c, n, args.steps))
            rates = [r["particle_steps_per_s"] for r in reps]
            r = dict(reps[int(np.argsort(rates)[len(rates) // 2])])  # the median run
            r["code"] = "fe2dem"
            r["skin"] = args.skin
            r["reps"] = args.reps
            r["pss_min"], r["pss_max"] = min(rates), max(rates)
            lammps = REFERENCE[("LAMMPS gran/hooke/history", False)].get(n)
            yade = REFERENCE[("YADE CohFrictMat" if bonded else "YADE FrictMat", bonded)].get(n)
            r["ratio_lammps"] = r["particle_steps_per_s"] / lammps if lammps else float("nan")
            r["ratio_yade"] = r["particle_steps_per_s"] / yade if yade else float("nan")
            rows.append(r)
            print(f"{'bonded' if bonded else 'friction':>10} {n:>6} {args.steps:>6} "
                  f"{r['mean_contacts']:>9.0f} {r['particle_steps_per_s']:>10.3e} "
                  f"{r['contact_steps_per_s']:>10.3e} {r['ratio_lammps']:>9.2f} "
                  f"{r['ratio_yade']:>8.2f}  (stored figures)", flush=True)
            for c, runs in live.items():
                if not runs:
                    continue
                pss = float(np.median([x["particle_steps_per_s"] for x in runs]))
                row = dict(n=n, bonded=False, steps=args.steps,
                           cpu_s=float(np.median([x["cpu_s"] for x in runs])),
                           wall_s=float(np.median([x["wall_s"] for x in runs])),
                           particle_steps_per_s=pss,
                           contact_steps_per_s=float(np.median([x["contact_steps_per_s"]
                                                                for x in runs])),
                           mean_contacts=float(np.median([x["mean_contacts"] for x in runs])),
                           rebuilds=int(np.median([x.get("neighbor_builds", 0) for x in runs])),
                           pairs=0, code=c, skin=float(runs[0].get("skin", SKIN)),
                           reps=len(runs),
                           pss_min=min(x["particle_steps_per_s"] for x in runs),
                           pss_max=max(x["particle_steps_per_s"] for x in runs),
                           ratio_lammps=float("nan"), ratio_yade=float("nan"))
                rows.append(row)
                print(f"{c:>10} {n:>6} {args.steps:>6} {row['mean_contacts']:>9.0f} "
                      f"{pss:>10.3e} {row['contact_steps_per_s']:>10.3e}   measured here: "
                      f"fe2dem / {c} = {r['particle_steps_per_s'] / pss:.2f}", flush=True)
    if kit is not None:
        shutil.rmtree(kit.dir, ignore_errors=True)
    if args.csv:
        import csv
        new = not os.path.exists(args.csv)
        with open(args.csv, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            if new:
                w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

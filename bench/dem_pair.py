"""The DEM kernel of this checkout against an earlier commit's: same bits, and how fast.

    OMP_NUM_THREADS=1 python bench/dem_pair.py --against 82b57dd [--pairs 3] [--calls 200]

Extracts ``rev/`` at the commit ``--against`` (``git archive``) as a package of its own,
then, each in a fresh process so that neither code's compiled kernels meet the other's:

* **bits**: runs the same trajectories with both codes and compares the SHA-1 of the final
  state (positions, velocities, spins, tangential histories, cell, Verlet list, bond δt,
  χ, D, modes): the kit's scene (``bench.dem_throughput``: ``shared/anchors/dem-bench``) frictional
  and bonded at N = 1000 and 8000, 100 steps of the kit's shear then a faster mixed one,
  and three 150-sphere bonded REVs loaded until bonds damage and break (χ* = 1, 2, 50).
* **speed**: the time per call of ``step_forces`` on the kit's scene (frictional and
  bonded, N = 1000 and 8000, after 200 steps of shear), the best of 5 × ``--calls``
  calls per process, the two codes' processes alternating (A B B A …) ``--pairs`` times;
  prints the medians and their ratio.

Run it on a quiet machine; only the ratios mean anything across machines.
"""
from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as ``python bench/<name>.py``: the root, for ``import bench``
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]
SCENES = [("frictional", 1), ("frictional", 2), ("bonded", 1), ("bonded", 2)]
REVS = [(1.0, 3), (2.0, 11), (50.0, 5)]  # (χ*, seed) of the damaging 150-sphere REVs


def extract(commit: str, where: Path) -> str:
    """``rev/`` at ``commit`` as the package ``rev_<commit>`` under ``where``."""
    name = "rev_" + commit.replace("-", "_")
    target = where / name
    target.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "rev"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(target), "--strip-components=1"], input=archive,
                   check=True)
    scene = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:bench/dem_throughput.py"],
                           capture_output=True, text=True)
    if scene.returncode == 0:     # the scenes' module, its imports of rev made the package's
        (target / "_dem_throughput.py").write_text(
            re.sub(r"\b(from|import) rev\b", rf"\1 {name}", scene.stdout))
    return name


def scenes(package: str):
    """The kit's scenes (``tiled_scene``, ``RATE``) as the code ``package`` builds them:
    bench.dem_throughput for this checkout, the extracted commit's own module for another
    (``bench/dem_throughput.py`` before the benchmarks moved to ``bench/``)."""
    if package == "rev":
        return importlib.import_module("bench.dem_throughput")
    try:
        return importlib.import_module(package + "._dem_throughput")
    except ModuleNotFoundError:
        return importlib.import_module(package + ".bench")


def _digest(a) -> str:
    h = hashlib.sha1()
    for arr in (a.pos, a.vel, a.spin, a.tang, a.h, a.pair_i, a.pair_j, a.bond_disp, a.bond_chi,
                a.bond_damage, a.bond_mode):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def child(package: str, what: str, calls: int, kit: str) -> dict:
    """One process's work with the package ``package`` (rev or an extracted one) on the
    kit's packing ``kit``."""
    bench = scenes(package)
    engine = importlib.import_module(package + ".engine")
    forces = importlib.import_module(package + ".forces")
    shear = np.diag([bench.RATE, -bench.RATE, 0.0])
    out = {}
    if what == "bits":
        for kind, k in SCENES:
            a = bench.tiled_scene(kit, k, kind == "bonded")
            engine.run(a, engine.CellControl.strain_rate(shear), 100)
            fast = np.diag([40 * bench.RATE, -40 * bench.RATE, 10 * bench.RATE])
            engine.run(a, engine.CellControl.strain_rate(fast), 1500 if k == 1 else 400)
            out[f"{kind} N={a.n_particles}"] = _digest(a)
        rev = importlib.import_module(package)
        loading = importlib.import_module(package + ".loading")
        for chi_star, seed in REVS:
            a = rev.prepare(rev.ParticleParams(n_particles=150),
                            bonds=rev.BondParams(chi_star=chi_star), sigma0=20e6, seed=seed)
            loading.deform(a, np.diag([-0.004, 0.002, 0.001]) + 0.001 * np.eye(3)[[1, 0, 2]],
                           4000)
            loading.deform(a, np.diag([-0.012, 0.006, 0.0]), 4000)
            out[f"REV chi*={chi_star:g} broken {int((a.bond_mode >= 0).sum())} "
                f"damaged {int(((a.bond_damage > 0) & (a.bond_damage < 1)).sum())}"] = _digest(a)
        return out
    for kind, k in SCENES:
        a = bench.tiled_scene(kit, k, kind == "bonded")
        engine.run(a, engine.CellControl.strain_rate(shear), 200)
        law, particles, contacts, bonds = forces.kernel_packs(a)
        buffers = forces.output_buffers(a.n_particles)
        try:
            work = forces.scratch_of(a.pair_i.shape[0], a.bond_i.shape[0])
        except TypeError:  # before the bond blocks: scratch_of(m)
            work = forces.scratch_of(a.pair_i.shape[0])
        args = (law, particles, a.h, np.zeros((3, 3)), contacts, bonds, buffers, work,
                False, False)
        forces.step_forces(*args)
        best = np.inf
        for _ in range(5):
            t = time.process_time()
            for _ in range(calls):
                forces.step_forces(*args)
            best = min(best, (time.process_time() - t) / calls)
        out[f"{kind} N={a.n_particles}"] = 1e3 * best
    return out


def run_child(where: Path, package: str, what: str, calls: int) -> dict:
    from bench.dem_throughput import KIT
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(where), str(ROOT)]))
    res = subprocess.run([sys.executable, __file__, "--child", package, what, str(calls), KIT],
                         env=env, capture_output=True, text=True, cwd=ROOT)
    if res.returncode:
        raise SystemExit(f"{package} ({what}) failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/dem_pair.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--against", help="the earlier commit (required)")
    p.add_argument("--pairs", type=int, default=3, help="A B B A rounds (>= 1)")
    p.add_argument("--calls", type=int, default=200, help="calls per timing (>= 1)")
    p.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        package, what, calls, kit = args.child
        print(json.dumps(child(package, what, int(calls), kit)))
        return 0
    if not args.against:
        p.error("--against COMMIT is required")
    if args.pairs < 1 or args.calls < 1:
        p.error("--pairs and --calls must be >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        where = Path(tmp)
        old = extract(args.against, where)
        codes = (("this checkout", "rev"), (args.against, old))
        bits = {label: run_child(where, pkg, "bits", 0) for label, pkg in codes}
        same = True
        print("bits (SHA-1 of the final state):")
        for scene, digest in bits["this checkout"].items():
            other = bits[args.against].get(scene)
            same &= digest == other
            print(f"  {scene:40s} {'same' if digest == other else 'DIFFERENT'}  {digest[:12]}")
        times = {label: [] for label, _ in codes}
        for r in range(args.pairs):
            for label, pkg in (codes if r % 2 == 0 else codes[::-1]):
                times[label].append(run_child(where, pkg, "speed", args.calls))
        print(f"step_forces ms per call (median of {args.pairs} processes, each the best of "
              f"5 x {args.calls} calls):")
        print(f"  {'scene':22s} {args.against:>12s} {'this checkout':>14s}  speed-up")
        for scene in times["this checkout"][0]:
            new = statistics.median(t[scene] for t in times["this checkout"])
            ref = statistics.median(t[scene] for t in times[args.against])
            print(f"  {scene:22s} {ref:12.4f} {new:14.4f}  {ref / new:7.3f}x")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

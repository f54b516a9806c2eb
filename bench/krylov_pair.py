"""The iterative tangent's Krylov solver against an earlier commit's, side by side.

    python bench/krylov_pair.py --n 300 1000 --against 0ebdd30

Captures the systems K_uu X = K_uE[:, plane columns] that ``tangent_solver = "iterative"``
solves along bench.rev_call's plane-strain path (20 calls to 2 %, χ* = 3, σ3 = 20 MPa,
one seed), then solves each with this checkout's ``rev.krylov.gmres`` and with the one of
``rev/krylov.py`` at the commit ``--against`` (read with ``git show``), interleaved, the
best of ``--reps`` each. Prints per call and in all: iterations, milliseconds, the
distance between the two answers' relaxation terms S = −K_Eu X (the part of C the
solver gives, relative to its largest entry), and the ratio of the times. Run it with OMP_NUM_THREADS=1 on a quiet machine; only the ratio
means anything across machines.
"""
from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as ``python bench/<name>.py``: the root, for ``import bench``
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rev.tangent as tangent  # noqa: E402
from bench.rev_call import PLANE_ROWS, strain_path  # noqa: E402
from rev import blocks, krylov, multifrontal  # noqa: E402
from rev.point import RevParams, prepare_realization, respond  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def reference_module(commit: str, where: Path):
    """rev/krylov.py at ``commit``, imported as its own module (numba caches beside it)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:rev/krylov.py"],
                         check=True, capture_output=True, text=True).stdout
    path = where / f"krylov_{commit}.py"
    path.write_text(src)
    sys.path.insert(0, str(where))
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = mod
    spec.loader.exec_module(mod)
    return mod


def capture(n: int, seed: int):
    """The arguments of every iterative solve along the path, and each call's K_EE."""
    params = RevParams(particles=n, chi_star=3.0, seed=seed, tangent_solver="iterative")
    state = prepare_realization(params, 0, 20e6)
    systems = []
    solve = tangent.iterative_schur

    def record(*args):
        systems.append(tuple(x.copy() if isinstance(x, np.ndarray) else x for x in args))
        return solve(*args)

    tangent.iterative_schur = record
    try:
        pressure = None
        for e in strain_path(1e-3, 0.02, 0.3):
            r = respond(state, e, params, pressure=pressure, columns=PLANE_ROWS)
            state, pressure = r.trial, r.pressure
    finally:
        tangent.iterative_schur = solve
    return systems


def gmres_args(system):
    """The arguments of ``gmres`` for a captured system (both modules take the same), and
    K_Eu to form the relaxation term S = −K_Eu X."""
    live, diag, k_ab, k_ba, k_ue, k_eu, pair_a, pair_b, cols, tol = system
    dreg = multifrontal.regularised(live, diag, 1.0)
    rhs = np.ascontiguousarray(k_ue[:, :, cols].transpose(2, 0, 1))
    graph = blocks.particle_graph(pair_a, pair_b, diag.shape[0])
    return (dreg, k_ab, k_ba, pair_a, pair_b, *graph, rhs, float(tol),
            tangent.ITERATIVE_MAX_IT), k_eu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[300, 1000])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--against", required=True, help="the commit whose rev/krylov.py is "
                    "the reference")
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        ref = reference_module(a.against, Path(tmp))
        mods = (("ref", ref), ("this", krylov))
        print(f"rev.krylov.gmres: this checkout against {a.against}; best of {a.reps}, "
              "interleaved")
        for n in a.n:
            tot = {"ref": 0.0, "this": 0.0}
            its = {"ref": 0, "this": 0}
            worst = 0.0
            systems = capture(n, a.seed)
            print(f"\n  N  call  ref its  ref ms  this its  this ms  |dS|/|S|")
            for c, system in enumerate(systems):
                args, k_eu = gmres_args(system)
                best, out = {}, {}
                for name, mod in mods:                  # the answer, and a warm-up
                    X, iterations, _ = mod.gmres(*args)
                    out[name] = (iterations, -np.einsum("pab,cpb->ac", k_eu, X))
                    best[name] = np.inf
                for r in range(a.reps):
                    for name, mod in (mods if r % 2 == 0 else mods[::-1]):
                        t = time.perf_counter()
                        mod.gmres(*args)
                        best[name] = min(best[name], time.perf_counter() - t)
                scale = np.abs(out["ref"][1]).max()
                diff = np.abs(out["ref"][1] - out["this"][1]).max() / scale
                worst = max(worst, diff)
                for name in tot:
                    tot[name] += best[name]
                    its[name] += out[name][0]
                print(f"{n:5d} {c:4d} {out['ref'][0]:8d} {1e3 * best['ref']:7.2f} "
                      f"{out['this'][0]:9d} {1e3 * best['this']:8.2f}  {diff:.1e}")
            m = len(systems)
            print(f"{n:5d} mean {its['ref'] / m:8.1f} {1e3 * tot['ref'] / m:7.2f} "
                  f"{its['this'] / m:9.1f} {1e3 * tot['this'] / m:8.2f}  max {worst:.1e}"
                  f"  time ratio this/ref {tot['this'] / tot['ref']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: time per Newton iteration spent on the FE side (assembly + linear solve).

    python -m bench.fem_assembly [--sizes 8x16 16x32 32x64 64x128] [--element Q1] [--repeat 5]

For each mesh: the biaxial specimen (rough platens), a damaged-material tangent, and the
median over ``repeat`` iterations of: strain (B u), internal force (∫Bᵀσ), tangent
(∫BᵀCB) and the condensed sparse direct solve. Material time is excluded on purpose —
that is the REVs' share.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fem.materials import DamageParams, DeviatoricDamage
from fem.mesh import biaxial_mesh
from fem.newton import linear_solve
from fem.problem import biaxial_problem


def bench(nx: int, ny: int, element: str = "Q1", repeat: int = 5) -> dict:
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, nx, ny, element), element, 20e6, "rough")
    asm = problem.assembler
    material = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3), asm.n_points,
                                initial_stress=[-20e6, -20e6, 0.0])
    rng = np.random.default_rng(0)
    u = rng.normal(size=asm.n_dofs) * 1e-6
    times = {"strain": [], "internal_force": [], "tangent": [], "solve": []}
    x = np.zeros(asm.n_dofs)
    x[problem.dirichlet_dofs] = 1e-6
    for _ in range(repeat):
        t0 = time.perf_counter()
        eps = asm.strain(u)
        t1 = time.perf_counter()
        stress, tangent, _, _ = material.evaluate(eps)
        t2 = time.perf_counter()
        f = asm.internal_force(stress)
        t3 = time.perf_counter()
        K = asm.stiffness(tangent)
        t4 = time.perf_counter()
        du = linear_solve(K, -(f - problem.external_force), x, problem.dirichlet_dofs)
        t5 = time.perf_counter()
        assert du is not None
        for key, dt in zip(times, (t1 - t0, t3 - t2, t4 - t3, t5 - t4)):
            times[key].append(dt)
    out = {k: float(np.median(v)) for k, v in times.items()}
    out.update(mesh=f"{nx}x{ny}", element=element, n_elements=asm.n_elements,
               n_points=asm.n_points, n_dofs=asm.n_dofs, total=sum(out[k] for k in times))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.fem_assembly", description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["8x16", "16x32", "32x64", "64x128"])
    parser.add_argument("--element", default="Q1")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    print(f"{'mesh':>8} {'elements':>8} {'gauss pts':>9} {'dofs':>7} {'strain':>8} {'f_int':>8} "
          f"{'K':>8} {'solve':>8} {'total':>8}   [ms per Newton iteration]")
    for size in args.sizes:
        nx, ny = (int(v) for v in size.split("x"))
        r = bench(nx, ny, args.element, args.repeat)
        print(f"{r['mesh']:>8} {r['n_elements']:>8} {r['n_points']:>9} {r['n_dofs']:>7} "
              + " ".join(f"{1e3 * r[k]:8.2f}" for k in ("strain", "internal_force", "tangent", "solve", "total")))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

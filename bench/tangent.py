"""Benchmark of the condensed tangent inside an FE² REV call, one core.

    python -m bench.tangent [--n 100 300 1000] [--reps 3] [--preload 1e-2]
                                [--increment 1e-4]

Scene per N: :func:`rev.point.prepare_realization` of ``RevParams(particles=N,
chi_star=3)`` at σ0 = 20 MPa (cached on disk), sheared by ``--preload`` γxy through
:func:`rev.point.respond` (bonds damage; that state is the committed one), then the timed
call: :func:`rev.point.respond` to γxy + ``--increment`` with ``tangent="condensed"``
(a Newton iteration of a damaging step: the call's ``damaging`` mask is not empty).

Timed side by side in each repetition, in this order: the whole call (``respond``), its
DEM part alone (:func:`rev.point.load_and_relax` on a copy of the committed state), the
replaced tangent (the COO + SuperLU implementation kept as the oracle of
``tests/rev/test_tangent_fast.py``, loaded from that file) and the current
:func:`rev.tangent.condensed_tangent`, both on the call's trial state with its mask.
Prints medians over ``--reps`` [ms], the tangent's share of the call (current tangent /
whole call) and the share the replaced tangent would have had (old / (DEM + old)), and
the relative difference of the two 6×6 tangents. Set OMP_NUM_THREADS=1 and
OPENBLAS_NUM_THREADS=1 (as the fe2dem CLI does).
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import time

import numpy as np

from rev.point import RevParams, load_and_relax, prepare_realization, respond
from rev.tangent import TangentOptions, condensed_tangent

ORACLE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests",
                      "rev", "test_tangent_fast.py")
SIGMA0 = 20e6
#: the sliding branch of the replaced tangent (it had no Coulomb coupling)
SYMMETRIC = TangentOptions(coulomb_coupling=False)
CHI_STAR = 3.0


def replaced_tangent():
    """The replaced condensed tangent (``old_condensed_tangent`` of the test file), or
    None where the test tree is not there (an installed package)."""
    if not os.path.exists(ORACLE):
        return None
    spec = importlib.util.spec_from_file_location("_tangent_oracle", ORACLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.old_condensed_tangent


def shear(gamma: float) -> np.ndarray:
    E = np.zeros((3, 3))
    E[0, 1] = E[1, 0] = 0.5 * gamma
    return E


def _timed(f, *args, **kwargs):
    t0 = time.perf_counter()
    out = f(*args, **kwargs)
    return out, time.perf_counter() - t0


def bench(n: int, reps: int, preload: float, increment: float, old) -> dict:
    params = RevParams(particles=n, chi_star=CHI_STAR)
    prepared = prepare_realization(params, 0, SIGMA0)
    first = respond(prepared, shear(preload), params)
    committed = first.trial
    strain = shear(preload + increment)
    rows = []
    for rep in range(reps + 1):                       # the first one warms the JIT cache
        r, t_call = _timed(respond, committed, strain, params, pressure=first.pressure)
        _, t_dem = _timed(load_and_relax, committed.copy(), strain, params, first.pressure)
        damaging = r.trial.bond_chi > committed.bond_chi
        C_new, t_new = _timed(condensed_tangent, r.trial, SYMMETRIC, damaging=damaging)
        C_old, t_old = (_timed(old, r.trial, damaging=damaging) if old is not None
                        else (None, np.nan))
        if rep:
            rows.append((t_call, t_dem, t_old, t_new))
    t_call, t_dem, t_old, t_new = np.median(np.array(rows), axis=0)
    diff = (np.abs(C_new - C_old).max() / np.abs(C_old).max() if C_old is not None
            else np.nan)
    return dict(n=n, status=int(r.status), damaging=int(damaging.sum()),
                dem_steps=int(r.diagnostics["dem_steps"]), call=t_call, dem=t_dem,
                old=t_old, new=t_new, share=t_new / t_call, old_share=t_old / (t_dem + t_old),
                speedup=t_old / t_new, diff=diff)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[100, 300, 1000])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--preload", type=float, default=1e-2, help="committed shear γxy")
    ap.add_argument("--increment", type=float, default=1e-4, help="timed call's Δγxy")
    args = ap.parse_args(argv)
    old = replaced_tangent()
    if old is None:
        print(f"(no {ORACLE}: the replaced tangent is not timed)")
    print(f"median of {args.reps}; χ* = {CHI_STAR}, σ0 = {SIGMA0 / 1e6:g} MPa, "
          f"γxy = {args.preload:g} + {args.increment:g}; times in ms")
    print("| N | damaging bonds | DEM steps | REV call | DEM part | old tangent | "
          "new tangent | speed-up | share of call (new) | share (old) | rel. diff |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.n:
        b = bench(n, args.reps, args.preload, args.increment, old)
        print(f"| {b['n']} | {b['damaging']} | {b['dem_steps']} | {1e3 * b['call']:.1f} | "
              f"{1e3 * b['dem']:.1f} | {1e3 * b['old']:.1f} | {1e3 * b['new']:.1f} | "
              f"{b['speedup']:.1f} | {100 * b['share']:.0f} % | {100 * b['old_share']:.0f} % | "
              f"{b['diff']:.1e} |", flush=True)


if __name__ == "__main__":
    main()

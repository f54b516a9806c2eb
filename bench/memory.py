"""Memory of one REV in an FE² run: the arrays of its committed and trial states.

A Gauss point holds its committed :class:`rev.Assembly` and, during a Newton iterate, a
trial copy brought to the trial strain (``coupling.rev_points.RevCells``; the cached
responses beside them are a few hundred bytes). This benchmark prepares the packing,
walks it ``--calls`` increments of Δε_yy = −1e-3 (ε_xx = +0.3·|Δε_yy|, plane strain,
each committed, without tangents) so that its contact list is the loaded one, then
prints the bytes of every state array (``rev.state.STATE_ARRAYS``) of the committed and
the trial state, the Verlet pairs and bonds they hold, and the peak of one call's temporary
numpy allocations, the tangent included (``tracemalloc``, after a warm-up call; arrays
allocated inside numba kernels — the multifrontal fronts — are not traced, so this is a
lower bound)::

    python -m bench.memory [--n 100 300 1000] [--calls 10] [--seed 0]
"""
from __future__ import annotations

import argparse
import sys
import tracemalloc

import numpy as np

from bench.rev_call import SIGMA3, strain_path
from rev.diagnostics import stress
from rev.point import RevParams, prepare_realization, pressure_from_stress, respond
from rev.state import STATE_ARRAYS


def state_bytes(assembly) -> int:
    """Bytes of the state arrays of one Assembly."""
    return int(sum(np.asarray(getattr(assembly, name)).nbytes for name in STATE_ARRAYS))


def measure(n: int, calls: int, seed: int) -> dict:
    params = RevParams(particles=n, chi_star=3.0)
    committed = prepare_realization(params, seed, SIGMA3)
    pressure = pressure_from_stress(stress(committed))
    *walk, nxt = strain_path(1e-3, (calls + 1) * 1e-3, 0.3)
    for strain in walk:
        r = respond(committed, strain, params, pressure=pressure, columns=())
        committed, pressure = r.trial, r.pressure
    respond(committed, nxt, params, pressure=pressure)  # warm: kernels loaded, not counted
    tracemalloc.start()
    r = respond(committed, nxt, params, pressure=pressure)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return dict(n=n, committed=state_bytes(committed), trial=state_bytes(r.trial),
                pairs=int(committed.pair_i.size), bonds=int(committed.bond_i.size),
                call_peak=int(peak))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, nargs="+", default=[100, 300, 1000])
    p.add_argument("--calls", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.calls < 1:
        p.error(f"--calls = {args.calls} is out of range: valid is >= 1")
    print("| N | Verlet pairs | bonds | committed [kB] | trial [kB] | per Gauss point [kB] | "
          "one call's traced numpy temporaries, tangent included [MB] |")
    print("|---|---|---|---|---|---|---|")
    for n in args.n:
        m = measure(n, args.calls, args.seed)
        print(f"| {n} | {m['pairs']} | {m['bonds']} | {m['committed'] / 1e3:.1f} | "
              f"{m['trial'] / 1e3:.1f} | {(m['committed'] + m['trial']) / 1e3:.1f} | "
              f"{m['call_peak'] / 1e6:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

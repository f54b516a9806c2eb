"""What two busy cores cost each other on this machine: the ceiling of a 2-rank efficiency.

Runs three workloads in one process, then in two processes at once (one per core, started
together), and prints each one's throughput ratio two-at-once / alone — the efficiency a
perfectly balanced, communication-free 2-rank run of that workload would get:

- ``compute``: a register-bound chain of multiply-adds (numba), no memory traffic;
- ``stream``: a triad over arrays of 3 × 32 MiB (memory bandwidth);
- ``rev``: REV calls, the FE² farm's own work — ``rev.respond`` of a prepared
  ``--particles`` REV (χ* = 3, σ3 = 20 MPa) to a plane-strain increment, with its
  condensed tangent, cycling over ``--states`` committed states (distinct copies in
  memory, as a rank cycles over its block of Gauss points: 1 keeps one REV in the
  core's own caches, 256 is a rank's share of the 512-REV band case).

    python bench/two_cores.py [--seconds 8] [--particles 100] [--states 1 256] [--reps 3]

Run it on a quiet machine (nothing else on either core); medians over ``--reps``.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402


@njit(cache=True)
def _fma_chain(n):
    a, b, c, d = 1.0, 1.1, 1.2, 1.3
    for _ in range(n):
        a = a * 0.999999 + 1e-7
        b = b * 0.999999 + 1e-7
        c = c * 0.999999 + 1e-7
        d = d * 0.999999 + 1e-7
    return a + b + c + d


@njit(cache=True)
def _triad(x, y, z):
    for i in range(x.shape[0]):
        x[i] = y[i] + 1.5 * z[i]


def _compute(seconds):
    _fma_chain(10)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _fma_chain(10_000_000)
        n += 1
    return n / (time.perf_counter() - t0)


def _stream(seconds):
    m = 4 * 1024 * 1024          # 32 MiB of float64 per array
    x, y, z = np.zeros(m), np.ones(m), np.ones(m)
    _triad(x, y, z)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _triad(x, y, z)
        n += 1
    return n / (time.perf_counter() - t0)


def _rev(seconds, particles, states):
    from rev.point import RevParams, prepare_realization, respond
    params = RevParams(particles=particles, chi_star=3.0)
    committed = prepare_realization(params, 0, 20e6)
    strain = np.zeros((3, 3))
    strain[1, 1], strain[0, 0] = -1e-3, 3e-4
    pool = [committed.copy() for _ in range(states)]
    respond(committed, strain, params, columns=(0, 1, 5))      # compile
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        respond(pool[n % states], strain, params, columns=(0, 1, 5))
        n += 1
    return n / (time.perf_counter() - t0)


def _work(name, seconds, particles, states, start, out):
    start.wait()
    if name == "compute":
        out.put(_compute(seconds))
    elif name == "stream":
        out.put(_stream(seconds))
    else:
        out.put(_rev(seconds, particles, states))


def _rate(name, seconds, particles, states, n_proc):
    ctx = mp.get_context("spawn")
    start, out = ctx.Barrier(n_proc), ctx.Queue()
    procs = [ctx.Process(target=_work, args=(name, seconds, particles, states, start, out))
             for _ in range(n_proc)]
    for p in procs:
        p.start()
    rates = [out.get() for _ in procs]
    for p in procs:
        p.join()
    return float(np.mean(rates))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/two_cores.py",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--states", type=int, nargs="+", default=[1, 256],
                    help="committed REV states each process cycles over (rev workload)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--only", nargs="+", default=["compute", "stream", "rev"],
                    choices=["compute", "stream", "rev"])
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error(f"--seconds = {args.seconds!r} is out of range: valid is > 0")
    if any(k < 1 for k in args.states):
        ap.error(f"--states = {args.states!r} is out of range: valid is integers >= 1")
    if args.reps < 1:
        ap.error(f"--reps = {args.reps!r} is out of range: valid is an integer >= 1")
    print(f"{'workload':>12} {'alone /s':>12} {'two at once /s (each)':>22} {'efficiency':>10}")
    jobs = [(name, 1) for name in args.only if name != "rev"]
    jobs += [("rev", k) for k in args.states] if "rev" in args.only else []
    for name, states in jobs:
        ratios, alone, both = [], [], []
        for _ in range(args.reps):
            a = _rate(name, args.seconds, args.particles, states, 1)
            b = _rate(name, args.seconds, args.particles, states, 2)
            alone.append(a)
            both.append(b)
            ratios.append(b / a)
        label = name if name != "rev" else f"rev x{states}"
        print(f"{label:>12} {np.median(alone):>12.4g} {np.median(both):>22.4g} "
              f"{np.median(ratios):>10.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""fe2dem's side of bench/yade_femxdem: ``fe2dem run CASE --out OUT`` with every REV call timed.

    [mpiexec -n 2] .venv/bin/python -m bench.yade_femxdem.run_fe2dem CASE OUT

Runs the unchanged ``fe2dem run`` (coupling.cli.main) after wrapping the one function
through which a strain reaches an REV (``rev.point.respond``, as coupling.rev_points
imports it) and the deferred tangent (``form_tangent``) so that each call appends a row
to ``OUT.rev_calls.rank<R>.csv`` (beside OUT: fe2dem writes only into a folder of its own): its wall and CPU time [s], DEM steps (the response's
``dem_steps`` diagnostic) and the REV's spheres. Nothing else changes: the records
(steps/newton/attempts.csv) are fe2dem's own.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path


def _rank() -> int:
    for name in ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK"):
        if name in os.environ:
            return int(os.environ[name])
    return 0


def instrument(out: Path):
    """Wrap coupling.rev_points.respond/form_tangent; returns the log's file object."""
    import coupling.rev_points as rp

    out.parent.mkdir(parents=True, exist_ok=True)
    log = open(f"{out}.rev_calls.rank{_rank()}.csv", "w")
    log.write("kind,t_start,wall,cpu,dem_steps,particles,tangent\n")
    t0 = time.perf_counter()
    respond, form_tangent = rp.respond, rp.form_tangent

    def timed_respond(committed, strain, params, **kw):
        t, c = time.perf_counter(), time.process_time()
        r = respond(committed, strain, params, **kw)
        tangent = int(len(kw.get("columns", (0,))) > 0)
        log.write(f"respond,{t - t0:.5f},{time.perf_counter() - t:.6f},{time.process_time() - c:.6f},"
                  f"{int(r.diagnostics['dem_steps'])},{committed.n_particles},{tangent}\n")
        return r

    def timed_tangent(committed, trial, *args, **kw):
        t, c = time.perf_counter(), time.process_time()
        out_ = form_tangent(committed, trial, *args, **kw)
        log.write(f"tangent,{t - t0:.5f},{time.perf_counter() - t:.6f},{time.process_time() - c:.6f},{int(out_[1])},"
                  f"{committed.n_particles},1\n")
        return out_

    rp.respond, rp.form_tangent = timed_respond, timed_tangent
    return log


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 2:
        print("usage: python -m bench.yade_femxdem.run_fe2dem CASE OUT", file=sys.stderr)
        return 2
    case, out = argv
    log = instrument(Path(out))
    from coupling.cli import main as fe2dem
    t, c = time.perf_counter(), time.process_time()
    try:
        return fe2dem(["run", case, "--out", out, "--force"])
    finally:  # the rank's whole run: wall and CPU seconds
        log.write(f"total,0,{time.perf_counter() - t:.6f},{time.process_time() - c:.6f},0,0,0\n")
        log.close()


if __name__ == "__main__":
    sys.exit(main())

"""Does progressive damage (χ* > 1) make global Newton converge better past the peak? The
FE² study of issue 32, with statistics over packing pools.

    python -m cases.chi_stats [--chi 1 3 ...] [--pools 0 1 2] [--jobs N] [--ranks R]
                              [--out DIR] [--no-run] [--tiny]

One ``fe2dem run`` per (χ*, pool): the specimen, solver and every REV parameter of
``cases/chi_stats_base.toml`` (the default case ``cases/biaxial_rev.toml`` written out in
full, its "certified" solver included, so that a later change of a default does not change
the study), with ``[material] chi_star``, ``delta_n0 = delta_t0`` = the calibrated δ0 of
:data:`DELTA0` (equal FE² strength, see there) and ``seed`` = the pool replaced. Runs go to
``OUT/runs/<name>/`` (``chi3_d1.63um_s0``: χ*, δ0 in µm, pool seed), ``N`` at a time
(``--jobs``), each on ``R`` MPI ranks (``--ranks``: ``mpiexec -n R``; the records are the
same bits on any number of ranks).

Resumable: a run folder whose ``summary.json`` says ``completed`` or ``stopped`` is
finished and never run again (its ``case.toml`` must be the study's, name and
``[output]`` aside, or the tool stops with an error instead of mixing designs); any other
folder (killed, interrupted) is continued with ``fe2dem run --resume``, from its last
checkpoint. A finished run's ``checkpoint/`` is deleted (the records stay). Then, from the
records alone (``--no-run``: only this):

- ``runs.csv`` — one row per run (:func:`run_measures`);
- ``summary.csv`` — one row per χ*: means over the pools with 95 % t-intervals
  (:func:`summarize`);
- ``tests.csv`` — χ* = 1 against each χ* > 1 (:func:`compare`): paired by pool seed (the
  same seed is the same packings: sphere positions and radii; only the bonds differ), a
  paired t-test on the log of each cost (the ratio, with its 95 % interval) and on the
  difference of each fraction; Welch's unpaired t-test beside it;
- ``by_chi.png`` (each measure against χ*: every pool a dot, the mean with its 95 %
  interval drawn) and ``reaction.png`` (every run's curve, the peaks marked);
- ``summary.md`` (the tables) and ``commands.md`` (the exact commands of this output).

Measures of a run (``steps.csv``, ``attempts.csv``; "past the peak" = the committed steps
after the step of the largest −top reaction, over the strain from the peak to the end):
the peak [N/m] and its strain; the fraction of post-peak steps converged
(``CONVERGED_*``; the others certified); Newton iterations per post-peak step (committed
attempts); REV evaluations per 0.1 % of post-peak strain (``calls_per_0p1pc``: every
evaluation of the post-peak steps, cut attempts and certificates included; one evaluation
= every Gauss point's REV once) and the same over the first 0.5 % past the peak
(``calls_window``, a window common to every χ*); the REVs' load passes
(``load_passes`` = Σ evaluations × the attempt's increment ÷ the post-peak strain: how
many times the REVs are driven over each bit of that strain; an evaluation loads every
REV from the committed state over its attempt's increment, so its DEM steps, and the wall
time, grow with the increment: on the committed quiet runs of the default specimen, 2
ranks, 449 and 466 s per unit of Σ evaluations × increment at 0.69 and 0.20 s per
evaluation — the machine-independent measure of the work, where evaluations count the
calls); Newton iterations per 0.1 % (every attempt's); cut attempts per 0.1 %; the stress-equivalent residual [Pa] of every
unconverged state (the last iterate of each cut attempt and each certified step: count,
median, largest); wall time (of the last process; a resumed run's earlier part is not in
it). All in units that do not depend on the mesh: strain, evaluations of the whole
specimen, Pa.

``--tiny`` (CI, about a minute on 2 cores once the kernels are compiled): the 1×2 Q1
specimen of ``cases/regression/`` (8 REVs of 40 spheres, two packings per pool; 1×1 has no
free DOF between rough platens) at σ3 = 5 MPa, where the bonds of both χ* carry the peak,
χ* = 1 and 3 at one δ0, pools 0 and 2, to 1.2 % (just past both peaks); ``--out`` is
required.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from cases.chi.design import (BASE_CASE, DEFAULT_OUT, DELTA0, STUDY_CHI, STUDY_POOLS,
                              TINY_CHI, TINY_DELTA0, TINY_POOLS, StudyError, base_case,
                              delta0_arg, execute, independence_note, plan,
                              resolve_delta0)
from cases.chi.outputs import write_outputs
# imported from here by tests/cases/test_convergence_regression.py
from cases.chi.design import comparable, run_case  # noqa: F401
from cases.chi.stats import read_rows, run_measures  # noqa: F401


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m cases.chi_stats", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--chi", type=float, nargs="+", help="χ* values (default: the study's "
                   "1 2 3 5 10; with --tiny 1 3)")
    p.add_argument("--pools", type=int, nargs="+", help="pool seeds (default 0 4 8; "
                   "with --tiny 0 2). Pool s holds the packings of seeds s … s + "
                   "realizations − 1: pools closer than that share packings and are not "
                   "independent samples (the tool says so)")
    p.add_argument("--delta0", type=delta0_arg, action="append", default=[],
                   metavar="CHI=VALUE", help="δ0 [m] for a χ* (overrides the calibrated one)")
    p.add_argument("--jobs", type=int, default=1, help="runs at a time (default 1)")
    p.add_argument("--ranks", type=int, default=1, help="MPI ranks per run (default 1)")
    p.add_argument("--out", type=Path, help=f"output folder (default {DEFAULT_OUT}; "
                   "required with --tiny)")
    p.add_argument("--no-run", action="store_true", help="only summarise the finished runs")
    p.add_argument("--tiny", action="store_true", help="the CI-sized study (module doc)")
    p.add_argument("--base", type=Path, default=BASE_CASE,
                   help=f"the case every run is made from (default {BASE_CASE.name}); "
                   "with another, give every χ*'s δ0 with --delta0")
    p.add_argument("--partial", action="store_true",
                   help="also summarise unfinished runs past their peak (status partial)")
    args = p.parse_args(argv)
    try:
        if args.jobs < 1 or args.jobs > 64:
            raise StudyError(f"--jobs {args.jobs}: must be in 1..64")
        if args.ranks < 1 or args.ranks > 256:
            raise StudyError(f"--ranks {args.ranks}: must be in 1..256")
        if args.tiny and args.out is None:
            raise StudyError("--tiny needs --out (the study's own folder holds the real runs)")
        out = args.out or DEFAULT_OUT
        chis = args.chi or (TINY_CHI if args.tiny else STUDY_CHI)
        pools = args.pools or (TINY_POOLS if args.tiny else STUDY_POOLS)
        if any(s < 0 for s in pools):
            raise StudyError(f"--pools {pools}: seeds must be ≥ 0")
        if any(not c >= 1.0 or math.isinf(c) for c in chis):
            raise StudyError(f"--chi {chis}: χ* must be a finite number ≥ 1")
        if not args.base.is_file():
            raise StudyError(f"--base {args.base}: no such case file")
        own_base = args.base.resolve() != BASE_CASE.resolve()
        delta0 = resolve_delta0({} if own_base else (TINY_DELTA0 if args.tiny else DELTA0),
                                args.delta0, chis)
        design = [(c, delta0[c], s) for c in chis for s in pools]
        base = base_case(args.tiny, args.base)
        out.mkdir(parents=True, exist_ok=True)
        runs = plan(out, design, base)
        if not args.no_run:
            execute(runs, args.jobs, args.ranks)
            runs = plan(out, design, base)
        note = independence_note(pools, int(base["material"].get("realizations", 1)))
        if note:
            print(f"chi_stats: note: {note}", file=sys.stderr)
        result = write_outputs(out, runs, argv, args.partial, note)
    except StudyError as exc:
        print(f"chi_stats: error: {exc}", file=sys.stderr)
        return 2
    print(result["text"], end="")
    unfinished = [r["name"] for r in runs if r["state"] != "finished"]
    if unfinished:
        print(f"chi_stats: not finished (run again to resume): {', '.join(unfinished)}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

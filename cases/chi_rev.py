"""REV level, explaining the FE² numbers of the χ* study (issue 32, item 3): the stress
jumps near and past the peak, the tangent's path stiffness against the secant and the REV
noise, per sphere count N × χ* × packing seed, with 95 % intervals and tests of χ* = 1
against each χ* > 1.

    python -m cases.chi_rev --out DIR [--particles 100 300 1000] [--chi 1 2 3 5 10]
        [--seeds 0 1 2 3 4] [--delta0 CHI=VALUE ...] [--jobs 2] [--increment 1e-4]
        [--strain 0.03] [--jump-k 5] [--jump-min 0] [--no-run] [--tiny]

**The REVs.** Every REV parameter is the FE² study's (``cases/chi_stats_base.toml``'s
``[material]``: friction, stiffnesses, the certified solver's REV settings; σ3 = its
confining pressure, 20 MPa) with ``particles``, ``chi_star``, ``delta_n0 = delta_t0`` and
``seed`` replaced. δ0 per χ* is :data:`cases.chi.design.DELTA0` (calibrated for equal FE²
strength; ``--delta0 CHI=VALUE`` overrides or adds one); a χ* without one is refused, as
cases.chi_stats does. The REV of seed s is the packing of seed s (the FE² pool of seed s
uses packings s … s+3): the same seed is the same sphere positions and radii at every χ*,
so χ* = 1 and χ* > 1 are paired by seed. Packings are prepared once and cached on disk
(``$FE2DEM_CACHE``, default ``~/.cache/fe2dem``; rev/prepare.py).

**The walk** (:func:`cases.chi.rev_walk.walk`): the biaxial Gauss-point path of
cases/roughness.py (:func:`cases.roughness.loaded_state`): εxx decreased by ``--increment``
(default 1e-4) to ``--strain`` (default 3 %), εyy solved at each increment (Newton on
σyy, |σyy + σ3| < 1e-3 σ3, at most 8 calls) so that σyy = −σ3, γxy = 0, εzz = 0; every
increment evaluated with the production settings (:func:`coupling.rev_points.evaluate_rev`,
condensed tangent) and committed. Per increment ``records.csv`` holds the strain, stress,
the tangent (3×3), the tangent's path stiffness k_t = Δεᵀ C_{n−1} Δε / ΔεᵀΔε (the committed
tangent Newton starts the increment with) and the secant k_s = Δεᵀ Δσ / ΔεᵀΔε
(:func:`cases.path_stiffness.stiffnesses`), DEM steps (the committed call's and all the
increment's calls'), damage. The axial stress s1 is −σxx corrected to first order for the
σyy control's residual r (s1 = −(σxx − C_xy,yy / C_yy,yy · r)): the control's 20 kPa
tolerance would otherwise pass up to ~6 kPa of control noise into s1.

**Measures per REV** (:func:`cases.chi.rev_measures.rev_measures`, from the records alone:
changing a jump option needs no new walk; ``--no-run`` recomputes them):

- the peak: the largest s1 (in σ3; the deviator is s1 − σ3) and its strain ε_p;
- stress jumps (:func:`~cases.chi.rev_measures.detect_jumps`): the excess drop of
  increment n is x_n = t_n − Δs1_n, with t_n the median of Δs1 over the ±5 neighbouring
  increments (the local trend: smooth hardening and softening are no jump); n is a jump
  increment when x_n > max(``--jump-k`` (5) × the increment noise, ``--jump-min`` (0) σ3);
  consecutive jump increments are one jump whose size is their sum. The increment noise
  is the REV's own roughness at the walk's increment: 1.4826 · MAD of x_n over the
  increments up to 0.5 ε_p. Why not k × the noise floor of the tiny-δ probes (the first
  option of the issue): measured on the 100-sphere check, that floor is 1–150 Pa while x_n
  in the quiet first half of the hardening spreads over ±1e4 Pa (5–95 %: −42 … +11 kPa,
  no bond broken) — the roughness of the response grows with the strain step (bench/
  roughness.md) — so 10 × the floor marked 45 % of those quiet increments as jumps. 5 ×
  the increment noise was 45 kPa there, about the FE² Newton's stress tolerance. A drop
  between consecutive increments without the trend would count the softening itself.
  Reported, in two windows, near the peak (0.8–1 ε_p) and past it (1–2 ε_p, or to the end
  of the walk when it stops earlier: ``past_covered`` says whether 2 ε_p was reached):
  the jumps per unit strain, those larger than the FE² study's ``[newton] stress_tol``
  (50 kPa = 2.5e-3 σ3: one such jump alone exceeds the Newton's tolerance at its Gauss
  point) per unit strain, the median size (σ3), the largest past the peak and the sum of
  the sizes per unit strain past it; every jump in ``jumps.csv``;
- past the peak (1–2 ε_p): the share of increments whose tangent path stiffness is
  positive while the secant is negative (the tangent does not see that the step
  softened), the median k_s / k_t, the mean DEM steps per increment (all calls);
- the noise floor (cases/roughness.py's, cheaply) about the committed states nearest to
  0.6, 1.0 and 1.5 ε_p: σ(ε ± δ e_k) − σ(ε) for δ = 1e-9 and 1e-8, k = εxx, εyy, γxy, each
  restarted from the committed state (12 calls + the base), the deviation
  ‖Δσ − C δ e_k‖∞ with C the committed condensed tangent in place of roughness.py's
  measured C_lin (not measured: 4+ calls more per direction; at δ ≤ 1e-8 the difference
  is tens of Pa), the floor = their median, in σ3 (``noise.csv`` holds every probe).
  Kept from roughness.py: the production stress of a call restarted from the committed
  state (:func:`cases.roughness.stress_at`), the ∞-norm deviation, the median over
  δ ≤ 1e-8. Left out: C_lin, δ_lin, the plateau and capture measures, other relax_tol.

**Summary** per (N, χ*): each measure's mean over the seeds with its 95 % Student-t
interval (:func:`cases.chi.stats.t_interval`); χ* = 1 against each χ* > 1 per N
(:func:`cases.chi.stats.compare`): paired by seed (the difference, or for the noise and
cost measures the ratio on a log scale, with its 95 % interval and the paired t-test's p),
Welch's unpaired test beside it.

**Outputs** in DIR: ``revs/<REV>/`` (``n100_chi1_d2.5um_s0``: N, χ*, δ0 in µm, seed) with
``records.csv``, ``noise.csv`` and ``rev.json`` (configuration, timings; written last,
the marker of a finished REV); ``revs.csv`` (one row per REV), ``jumps.csv``,
``summary.csv``, ``tests.csv``, ``summary.md`` (the tables), ``commands.md`` (the
invocations), ``by_chi_<measure>.png`` (one per measure, one panel per N, every seed a
dot, the mean with its interval drawn), ``curves.png``, ``jump_sizes.png`` (jumps larger
than s per unit strain against s).

**Resumable**: an REV whose ``rev.json`` holds this configuration is skipped; one of
another configuration stops the tool (move it away or choose another --out); an
unfinished folder is walked again from the start. Every file is written atomically.
``--jobs N`` walks N REVs at once in forked processes (each single-threaded).

Related: cases/rev_size.py (issue 15) walks the same path without the tangent
(``columns = ()``, lateral tolerance 2.5e-4 σ3) and counts drops below a running median
over 0.5–2 × the peak strain, with the threshold 5 × the median |residual| of that same
window. Here the tangent is needed (path stiffness), and the threshold comes from the
quiet part of the path, so the jumps themselves do not raise it; the two are not unified.

``--tiny`` (CI, well under a minute once the numba kernels are compiled): 40 spheres,
χ* = 1 and 3, seeds 0 and 1, increments of 2.5e-4 to 1.8 %.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from cases.chi.design import DELTA0, StudyError, delta0_arg, resolve_delta0

CHI = (1.0, 2.0, 3.0, 5.0, 10.0)
PARTICLES = (100, 300, 1000)
SEEDS = (0, 1, 2, 3, 4)
TINY = dict(particles=(40,), chi=(1.0, 3.0), seeds=(0, 1), increment=2.5e-4, strain=0.018)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        print(f"chi_rev: error: {message}", file=sys.stderr)
        sys.exit(2)


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m cases.chi_rev", description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--particles", type=int, nargs="+", help="spheres per REV (default "
                   "100 300 1000; --tiny 40)")
    p.add_argument("--chi", type=float, nargs="+", help="χ* values (default 1 2 3 5 10; "
                   "--tiny 1 3)")
    p.add_argument("--seeds", type=int, nargs="+", help="packing seeds (default 0 1 2 3 4; "
                   "--tiny 0 1)")
    p.add_argument("--delta0", type=delta0_arg, action="append", default=[],
                   metavar="CHI=VALUE", help="δ0 [m] for a χ* (overrides the calibrated one)")
    p.add_argument("--jobs", type=int, default=1, help="REVs walked at once (default 1)")
    p.add_argument("--increment", type=float, help="axial strain increment (default 1e-4)")
    p.add_argument("--strain", type=float, help="axial strain walked to (default 0.03)")
    p.add_argument("--jump-k", type=float, default=None,
                   help="jump threshold in increment noises (default 5)")
    p.add_argument("--jump-min", type=float, default=None,
                   help="smallest jump, in σ3 (default 0)")
    p.add_argument("--no-run", action="store_true", help="only summarise the finished REVs")
    p.add_argument("--tiny", action="store_true", help="the CI-sized study (module doc)")
    return p


def resolve(args) -> dict:
    """The validated design (StudyError naming the bad parameter)."""
    from cases.chi.rev_measures import JUMP_K, JUMP_MIN
    t = args.tiny
    particles = list(args.particles or (TINY["particles"] if t else PARTICLES))
    chis = list(args.chi or (TINY["chi"] if t else CHI))
    seeds = list(args.seeds if args.seeds is not None else (TINY["seeds"] if t else SEEDS))
    increment = args.increment if args.increment is not None else (
        TINY["increment"] if t else 1e-4)
    strain = args.strain if args.strain is not None else (TINY["strain"] if t else 0.03)
    if not 1 <= args.jobs <= 64:
        raise StudyError(f"--jobs {args.jobs}: must be in 1..64")
    if any(n < 8 for n in particles) or len(set(particles)) != len(particles):
        raise StudyError(f"--particles {particles}: distinct integers ≥ 8")
    if any(not c >= 1.0 or math.isinf(c) for c in chis) or len(set(chis)) != len(chis):
        raise StudyError(f"--chi {[f'{c:g}' for c in chis]}: χ* must be distinct finite "
                         f"numbers ≥ 1")
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise StudyError(f"--seeds {seeds}: distinct integers ≥ 0")
    if not (math.isfinite(strain) and 0 < strain < 0.5):
        raise StudyError(f"--strain {strain!r}: must be in (0, 0.5)")
    if not (math.isfinite(increment) and 0 < increment <= strain / 10):
        raise StudyError(f"--increment {increment!r}: must be in (0, strain / 10]")
    jump_k = JUMP_K if args.jump_k is None else args.jump_k
    jump_min = JUMP_MIN if args.jump_min is None else args.jump_min
    if not (math.isfinite(jump_k) and jump_k >= 0):
        raise StudyError(f"--jump-k {jump_k!r}: must be a finite number ≥ 0")
    if not (math.isfinite(jump_min) and jump_min >= 0):
        raise StudyError(f"--jump-min {jump_min!r}: must be a finite number ≥ 0")
    delta0 = resolve_delta0(DELTA0, args.delta0, chis)
    if 1.0 not in chis:
        raise StudyError(f"--chi {[f'{c:g}' for c in chis]}: must include 1 (the reference "
                         f"of the tests)")
    return dict(particles=particles, chis=chis, seeds=seeds, increment=increment,
                strain=strain, delta0=delta0, jobs=args.jobs, jump_k=jump_k,
                jump_min=jump_min)


def plan(out: Path, d: dict) -> list[dict]:
    from cases.chi.rev_walk import rev_name, state
    specs = []
    for n in d["particles"]:
        for chi in d["chis"]:
            for seed in d["seeds"]:
                name = rev_name(n, chi, d["delta0"][chi], seed)
                spec = dict(name=name, particles=n, chi=chi, delta0=d["delta0"][chi],
                            seed=seed, increment=d["increment"], strain=d["strain"],
                            folder=str(out / "revs" / name))
                try:
                    spec["state"] = state(Path(spec["folder"]), spec)
                except ValueError as exc:
                    raise StudyError(str(exc)) from None
                specs.append(spec)
    return specs


def _worker(spec):
    from cases.chi.rev_walk import walk
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        return spec["name"], walk(spec), None
    except Exception as exc:  # one failed REV is reported, never fatal to the others
        return spec["name"], None, f"{type(exc).__name__}: {exc}"


def execute(specs: list[dict], jobs: int, log) -> list[tuple[str, str]]:
    """Walks the unfinished REVs, ``jobs`` at a time; returns the failures."""
    todo = [s for s in specs if s["state"] != "finished"]
    log(f"chi_rev: {len(specs)} REVs ({len(specs) - len(todo)} finished, {len(todo)} to "
        f"walk), {jobs} at a time")
    failed = []

    def done(name, meta, err):
        if err:
            failed.append((name, err))
            log(f"chi_rev: {name}: FAILED {err}")
        else:
            log(f"chi_rev: {name}: {meta['increments']} increments in "
                f"{meta['walk_seconds']:.1f} s (+ {meta['noise_seconds']:.1f} s noise, "
                f"{meta['prepare_seconds']:.1f} s preparation)")
    if jobs == 1 or len(todo) <= 1:
        for s in todo:
            done(*_worker(s))
    elif todo:
        import multiprocessing as mp
        with mp.get_context("fork").Pool(min(jobs, len(todo))) as pool:
            for result in pool.imap_unordered(_worker, todo):
                done(*result)
    return failed


def study(argv=None, log=None) -> dict:
    """The study (module doc); StudyError for a problem the user can fix."""
    import json
    from cases.chi.rev_measures import rev_measures
    from cases.chi.rev_outputs import write_outputs
    from cases.chi.rev_walk import material, read_csv
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(argv)
    d = resolve(args)
    out = args.out
    if out.exists() and not out.is_dir():
        raise StudyError(f"--out {out}: exists and is not a folder")
    (out / "revs").mkdir(parents=True, exist_ok=True)
    specs = plan(out, d)
    t0 = time.perf_counter()
    failed = [] if args.no_run else execute(specs, d["jobs"], log)
    _, sigma3, big = material(8, 1.0, 1e-6, 0)
    rows, jumps = [], []
    for s in plan(out, d):
        if s["state"] != "finished":
            continue
        folder = Path(s["folder"])
        meta = json.loads((folder / "rev.json").read_text())
        r, j = rev_measures(meta, read_csv(folder / "records.csv"),
                            read_csv(folder / "noise.csv"), sigma3, big, d["jump_k"],
                            d["jump_min"])
        rows.append(r)
        jumps += j
    if not rows:
        raise StudyError(f"{out}: no finished REV to summarise")
    settings = dict(sigma3=sigma3, big=big, increment=d["increment"], strain=d["strain"],
                    jump_k=d["jump_k"], jump_min=d["jump_min"])
    result = write_outputs(out, rows, jumps, argv, settings)
    log(f"chi_rev: wrote {out}/summary.md and {len(result['figures'])} figures "
        f"({time.perf_counter() - t0:.0f} s)")
    unfinished = [s["name"] for s in plan(out, d) if s["state"] != "finished"]
    return dict(result, rows=rows, failed=failed, unfinished=unfinished)


def main(argv=None) -> int:
    try:
        result = study(argv)
    except SystemExit as exc:  # argparse: its one error line is printed, or --help
        return int(exc.code or 0)
    except StudyError as exc:
        print(f"chi_rev: error: {exc}", file=sys.stderr)
        return 2
    if result["unfinished"]:
        print(f"chi_rev: not finished (run again to resume): "
              f"{', '.join(result['unfinished'])}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

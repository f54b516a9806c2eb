"""Modified Newton on the default FE² case: the iteration penalty against the tangent saved.

Usage::

    python -m bench.modified_newton [--case cases/biaxial_rev.toml]
        [--targets -0.005] [--particles 100 300] [--every 1 3 0] [--nx NX --ny NY]
        [--work DIR] [--out bench/modified_newton.md]

Every combination of ``--targets`` (one load program ``axial_strain = [target]`` each),
``--particles`` and ``--every`` (``[newton] tangent_every``) runs ``--case`` otherwise
unchanged (``--nx``/``--ny`` shrink the mesh; no figures or XDMF) through
:func:`coupling.driver.run_case` in this process, serially, one after the other. Per run:
(after one unreported warm-up step per sphere count: packings prepared, numba loaded)
committed steps, cuts, Newton corrections (every attempt's, from newton.csv), stiffness
formations (newton.csv ``tangent_formed``), REV tangents formed (calls of
:func:`rev.point.form_tangent`, i.e. per Gauss point; divided by the Gauss points), the
REV seconds (Σ newton.csv ``t_material``: DEM and tangents) of which tangent seconds
(timed around ``form_tangent``), the run's wall time, and the reaction curve against
``tangent_every = 1``: max |ΔR| / max |R| with K's reaction interpolated at the
full-Newton run's committed axial strains (common range), and the final reactions.

Writes a markdown table to ``--out`` (with the command line and the machine load at the
start) and one CSV beside it. A shared machine makes the wall times noisy: compare ratios
within one invocation, not across.
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

COLUMNS = ("particles", "target", "tangent_every", "completed", "reached", "steps", "cuts",
           "accepted", "corrections", "stiffness_formations", "rev_tangents_per_point",
           "rev_seconds", "tangent_seconds", "wall_seconds", "iterations_ratio",
           "wall_ratio", "rev_ratio", "reaction_max_rel_diff", "final_reaction")


class _TangentClock:
    """Counts and times :func:`rev.point.form_tangent` (every REV tangent goes through it)."""

    def __init__(self):
        from rev import point
        self.point = point
        self.real = point.form_tangent
        self.calls, self.seconds = 0, 0.0

    def __enter__(self):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return self.real(*args, **kwargs)
            finally:
                self.calls += 1
                self.seconds += time.perf_counter() - t0
        self.point.form_tangent = timed
        import coupling.rev_points as rp
        self._rp_real = rp.form_tangent
        rp.form_tangent = timed
        return self

    def __exit__(self, *_):
        import coupling.rev_points as rp
        self.point.form_tangent = self.real
        rp.form_tangent = self._rp_real


def _read(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def run_one(case: dict, work: Path) -> dict:
    from coupling import driver
    from coupling.sizes import case_size
    if work.exists():
        shutil.rmtree(work)
    with _TangentClock() as clock:
        t0 = time.perf_counter()
        result = driver.run_case(case, work)
        wall = time.perf_counter() - t0
    steps = _read(work / "steps.csv")
    newton = _read(work / "newton.csv")
    n_points = case_size(case)["n_gauss_points"]
    return {
        "completed": bool(result.completed),
        "reached": float(steps[-1]["axial_strain"]),
        "steps": len(steps) - 1,
        "cuts": sum(int(s["cuts"]) for s in steps[1:]),
        "accepted": sum(s["reason"].startswith("ACCEPTED") for s in steps[1:]),
        "corrections": sum(r["increment_norm"] not in ("nan", "") for r in newton),
        "stiffness_formations": sum(r["tangent_formed"] == "True" for r in newton),
        "rev_tangents_per_point": clock.calls / n_points,
        "rev_seconds": sum(float(r["t_material"]) for r in newton),
        "tangent_seconds": clock.seconds,
        "wall_seconds": wall,
        "curve": (np.array([float(s["axial_strain"]) for s in steps]),
                  np.array([float(s["top_reaction"]) for s in steps])),
        "final_reaction": float(steps[-1]["top_reaction"]),
    }


def _curve_difference(ref, other) -> float:
    """max |R_K − R_1| / max |R_1| at the full-Newton strains inside both ranges."""
    (e1, r1), (ek, rk) = ref, other
    order = np.argsort(-ek)  # compression: strains decrease; np.interp wants increasing
    ek, rk = -ek[order], rk[order]
    x = -e1
    inside = (x >= ek.min()) & (x <= ek.max())
    if not np.any(inside):
        return float("nan")
    diff = np.abs(np.interp(x[inside], ek, rk) - r1[inside])
    return float(diff.max() / np.abs(r1).max())


def main(argv=None) -> int:
    from coupling.case import load_case
    parser = argparse.ArgumentParser(prog="python -m bench.modified_newton",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", default="cases/biaxial_rev.toml")
    parser.add_argument("--targets", type=float, nargs="+", default=[-0.005])
    parser.add_argument("--particles", type=int, nargs="+", default=[100, 300])
    parser.add_argument("--every", type=int, nargs="+", default=[1, 3, 0])
    parser.add_argument("--nx", type=int)
    parser.add_argument("--ny", type=int)
    parser.add_argument("--work", help="folder for the runs (default: a temporary one)")
    parser.add_argument("--out", default="bench/modified_newton.md")
    args = parser.parse_args(argv)
    every = list(dict.fromkeys([1] + args.every))  # full Newton first: the reference
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="fe2dem-mn-"))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows = []
    def case_for(particles, target, k):
        case = load_case(args.case)
        case["material"]["particles"] = particles
        case["loading"]["axial_strain"] = [target]
        case["newton"]["tangent_every"] = k
        case["output"].update(xdmf=False, figures=False)
        if args.nx:
            case["mesh"]["nx"] = args.nx
        if args.ny:
            case["mesh"]["ny"] = args.ny
        return case

    for particles in args.particles:
        # warm-up, not reported: packings prepared (disk cache), numba and imports loaded,
        # so that the first reported run pays nothing the others do not
        first = case_for(particles, args.targets[0], 1)
        first["loading"]["axial_strain"] = [-first["steps"]["initial_increment"]]
        print(f"[bench_modified_newton] warm-up, {particles} spheres ...", file=sys.stderr,
              flush=True)
        run_one(first, work / f"warmup_n{particles}")
        for target in args.targets:
            ref = None
            for k in every:
                case = case_for(particles, target, k)
                tag = f"n{particles}_e{abs(target):g}_k{k}"
                print(f"[bench_modified_newton] {tag} ...", file=sys.stderr, flush=True)
                r = run_one(case, work / tag)
                r.update(particles=particles, target=target, tangent_every=k)
                if ref is None:
                    ref = r
                r["iterations_ratio"] = r["corrections"] / max(ref["corrections"], 1)
                r["wall_ratio"] = r["wall_seconds"] / ref["wall_seconds"]
                r["rev_ratio"] = r["rev_seconds"] / ref["rev_seconds"]
                r["reaction_max_rel_diff"] = _curve_difference(ref["curve"], r["curve"])
                print(f"[bench_modified_newton] {tag}: " + ", ".join(
                    f"{c}={r[c]}" for c in COLUMNS[3:]), file=sys.stderr, flush=True)
                rows.append(r)
                _write(out, rows, args, load)
    return 0


def _write(out: Path, rows, args, load) -> None:
    with open(out.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    mesh = f", mesh {args.nx} x {args.ny}" if args.nx or args.ny else ""
    lines = [
        "# Modified Newton: iterations against tangents (issue 13)", "",
        f"Case `{args.case}`{mesh}, serial, measured by "
        f"`python -m bench.modified_newton {' '.join(sys.argv[1:])}` "
        f"(load average {load:.2f} at the start; wall times on a shared 2-core machine).",
        "", "K = `[newton] tangent_every` (1 full Newton; 3: the tangent every 3 "
        "iterations; 0: once per solve). corrections: Newton corrections of every attempt; "
        "stiffness: stiffnesses assembled from a fresh tangent; REV tangents: tangents "
        "formed per Gauss point (the committed state's included); REV s: material time "
        "(DEM + tangents), of which tangent s; ratios against K = 1 of the same row group; "
        "ΔR: max |R_K − R_1| / max |R_1| along the full-Newton curve.", "",
        "| spheres | target | K | done | reached | steps | cuts | accepted | corrections "
        "| stiffness | REV tangents | REV s | tangent s | wall s | corr. ratio | REV ratio "
        "| wall ratio | ΔR |",
        "|" + "---|" * 18]
    for r in rows:
        lines.append(
            f"| {r['particles']} | {r['target']:g} | {r['tangent_every']} | "
            f"{'yes' if r['completed'] else 'no'} | {r['reached']:.4g} | {r['steps']} | "
            f"{r['cuts']} | {r['accepted']} | {r['corrections']} | "
            f"{r['stiffness_formations']} | {r['rev_tangents_per_point']:.0f} | "
            f"{r['rev_seconds']:.1f} | {r['tangent_seconds']:.1f} | {r['wall_seconds']:.1f} | "
            f"{r['iterations_ratio']:.2f} | {r['rev_ratio']:.2f} | {r['wall_ratio']:.2f} | "
            f"{r['reaction_max_rel_diff']:.2e} |")
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

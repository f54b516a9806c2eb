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
χ* = 1 and 3 at one δ0, pools 0 and 1, to 1.2 % (just past both peaks); ``--out`` is
required.
"""
from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
BASE_CASE = HERE / "chi_stats_base.toml"
DEFAULT_OUT = HERE / "chi_stats_results"

#: the design: χ* values, pools (``[material] seed``)
STUDY_CHI = (1.0, 2.0, 3.0, 5.0, 10.0)
STUDY_POOLS = (0, 1, 2)
#: δ0 [m] per χ* for equal FE² strength: χ* = 1 at the default δ0 = 2.5 µm is the
#: reference (its peak, the mean over pools 0-2, is the target). The others are
#: calibrated on FE² runs of this specimen (cases/README.md, "χ* with statistics"):
#: a first δ0 interpolated linearly in δ0 between committed FE² peaks (pool 0), then the
#: study's own runs' mean peak checked against the target (within 3 %), δ0 corrected
#: once if it is off. χ* without an entry have no calibrated δ0 yet: the tool refuses
#: to run them unless one is given (``--delta0 CHI=VALUE``).
DELTA0 = {1.0: 2.5e-6, 3.0: 1.78e-6}
#: the equal-strength tolerance of the design
STRENGTH_RTOL = 0.03
#: the common window past the peak for ``calls_window`` [axial strain]
WINDOW = 5e-3

TINY_CHI = (1.0, 3.0)
TINY_POOLS = (0, 1)
TINY_DELTA0 = {1.0: 2.5e-6, 3.0: 2.5e-6}

RUN_COLUMNS = ("name", "chi_star", "delta0", "seed", "status", "reached", "peak",
               "peak_strain", "end_ratio", "steps", "post_steps", "post_converged",
               "post_certified", "converged_fraction", "iterations_per_step",
               "calls_per_0p1pc", "calls_window", "load_passes", "newton_per_0p1pc",
               "cuts_per_0p1pc",
               "post_cut_attempts", "post_evaluations", "evaluations", "unconverged_states",
               "unconverged_stress_median", "unconverged_stress_max", "wall_time")
#: the measures summarised per χ* and compared (name, kind: "cost" on a log scale, or
#: "level" on a linear one)
MEASURES = (("peak", "level"), ("converged_fraction", "level"),
            ("iterations_per_step", "cost"), ("calls_per_0p1pc", "cost"),
            ("calls_window", "cost"), ("load_passes", "cost"), ("newton_per_0p1pc", "cost"),
            ("cuts_per_0p1pc", "level"))


class StudyError(Exception):
    """A problem the user can fix (printed as one ``chi_stats: error:`` line)."""


# --- the design -----------------------------------------------------------------------

def run_name(chi: float, delta0: float, seed: int) -> str:
    return f"chi{chi:g}_d{delta0 * 1e6:g}um_s{seed}"


def base_case(tiny: bool = False, path: Path = BASE_CASE) -> dict:
    case = tomllib.loads(Path(path).read_text())
    if tiny:  # the smallest specimen with free DOFs and a bonded peak, a short run
        case["mesh"].update(nx=1, ny=2)
        case["material"].update(particles=40, realizations=2)
        case["loading"].update(confining_pressure=5.0e6, axial_strain=[-0.012])
    return case


def run_case(base: dict, chi: float, delta0: float, seed: int) -> dict:
    """The case of one run: ``base`` with χ*, δ0 (normal = tangential) and the pool."""
    case = copy.deepcopy(base)
    case["name"] = "chi_stats_" + run_name(chi, delta0, seed)
    case["material"].update(chi_star=float(chi), delta_n0=float(delta0),
                            delta_t0=float(delta0), seed=int(seed))
    return case


def _comparable(case: dict) -> dict:
    """The case with its defaults filled in (an older record lacks keys added since with
    a default that keeps its results), name and [output] aside."""
    from coupling.case import resolve_case
    return {k: v for k, v in resolve_case(copy.deepcopy(case)).items()
            if k not in ("name", "output")}


def folder_state(folder: Path, case: dict) -> str:
    """``new`` (nothing there), ``finished`` (completed or stopped by itself: never run
    again) or ``resume`` (killed or interrupted: continue from its checkpoint). A
    finished folder of another case is an error."""
    if not folder.exists() or not any(folder.iterdir()):
        return "new"
    summary = folder / "summary.json"
    if summary.is_file():
        try:
            verdict = json.loads(summary.read_text()).get("verdict", {}).get("run")
        except (OSError, ValueError):
            verdict = None
        if verdict in ("completed", "stopped"):
            recorded = _comparable(tomllib.loads((folder / "case.toml").read_text()))
            case = _comparable(case)
            if recorded != case:
                diff = sorted(f"[{s}] {k}" for s in set(recorded) | set(case)
                              if s not in ("name", "output")
                              for k in set(recorded.get(s, {})) | set(case.get(s, {}))
                              if isinstance(recorded.get(s), dict)
                              and recorded.get(s, {}).get(k) != case.get(s, {}).get(k))
                raise StudyError(f"{folder} is a finished run of another case (differs in "
                                 f"{', '.join(diff) or 'its sections'}); move it away or "
                                 f"choose another --out")
            return "finished"
    return "resume"


def command(folder: Path, case_path: Path, state: str, ranks: int) -> list[str]:
    cli = [sys.executable, "-m", "coupling.cli", "run"]
    cmd = cli + (["--resume", str(folder)] if state == "resume"
                 else [str(case_path), "--out", str(folder)]) + ["--quiet"]
    if ranks > 1:
        exe = shutil.which("mpiexec", path=os.path.dirname(sys.executable)) or "mpiexec"
        cmd = [exe, "-n", str(ranks)] + cmd
    return cmd


def plan(out: Path, design: list[tuple[float, float, int]], base: dict) -> list[dict]:
    """Every run of the design with its folder, case and state (:func:`folder_state`)."""
    runs = []
    for chi, delta0, seed in design:
        name = run_name(chi, delta0, seed)
        case = run_case(base, chi, delta0, seed)
        folder = out / "runs" / name
        runs.append(dict(name=name, chi=chi, delta0=delta0, seed=seed, case=case,
                         folder=folder, state=folder_state(folder, case)))
    return runs


def code_version() -> str:
    """The commit of the fe2dem code these runs import, and whether its fem/, rev/ or
    coupling/ differ from it (a run of uncommitted code is not reproducible)."""
    import coupling
    root = Path(coupling.__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--",
                                "fem", "rev", "coupling"], capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return f"{root} (not a git checkout)"
    return f"{root} at {head}" + (" with uncommitted changes in fem/rev/coupling"
                                  if dirty else "")


def execute(runs: list[dict], jobs: int, ranks: int, log=print) -> list[dict]:
    """Runs every unfinished run, ``jobs`` at a time; returns their outcomes. Each run's
    output goes to ``OUT/logs/<name>.log``, after a line naming the code it runs."""
    from coupling.case import dump_toml
    version = code_version() if any(r["state"] != "finished" for r in runs) else ""
    todo = [r for r in runs if r["state"] != "finished"]
    for r in runs:
        if r["state"] == "finished":
            log(f"chi_stats: {r['name']}: finished, not run again")
            shutil.rmtree(r["folder"] / "checkpoint", ignore_errors=True)
    outcomes, active = [], []
    with tempfile.TemporaryDirectory(prefix="chi_stats_") as tmp:
        while todo or active:
            while todo and len(active) < jobs:
                r = todo.pop(0)
                case_path = Path(tmp) / f"{r['name']}.toml"
                case_path.write_text(dump_toml(r["case"]))
                r["folder"].parent.mkdir(parents=True, exist_ok=True)
                logs = r["folder"].parent.parent / "logs"
                logs.mkdir(parents=True, exist_ok=True)
                cmd = command(r["folder"], case_path, r["state"], ranks)
                log(f"chi_stats: {r['name']}: {'resumed' if r['state'] == 'resume' else 'started'}")
                fh = open(logs / f"{r['name']}.log", "a")
                fh.write(f"chi_stats: {time.strftime('%Y-%m-%d %H:%M:%S')} "
                         f"{' '.join(cmd[-4:])}; code: {version}\n")
                fh.flush()
                proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
                active.append((r, proc, fh, time.monotonic()))
            for item in list(active):
                r, proc, fh, t0 = item
                if proc.poll() is None:
                    continue
                fh.close()
                active.remove(item)
                ok = folder_state(r["folder"], r["case"]) == "finished"
                if ok:
                    shutil.rmtree(r["folder"] / "checkpoint", ignore_errors=True)
                log(f"chi_stats: {r['name']}: exit {proc.returncode} after "
                    f"{time.monotonic() - t0:.0f} s" + ("" if ok else " (not finished)"))
                outcomes.append(dict(name=r["name"], returncode=proc.returncode, finished=ok))
            time.sleep(0.5)
    return outcomes


# --- measures of one run ----------------------------------------------------------------

def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _float(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def run_measures(folder: Path, partial: bool = False) -> dict:
    """The figures of one run folder (module docstring); ``partial``: of a run still
    going or killed (status ``partial``, attempts of steps not committed left out)."""
    steps = _rows(folder / "steps.csv")
    if len(steps) < 2:
        raise StudyError(f"{folder}: steps.csv holds no committed step")
    last = int(steps[-1]["step"])
    attempts = [a for a in _rows(folder / "attempts.csv") if int(a["step"]) <= last]
    case = tomllib.loads((folder / "case.toml").read_text())
    summary = ({"verdict": {"run": "partial"}} if partial
               else json.loads((folder / "summary.json").read_text()))
    if partial:
        summary["wall_time"] = sum(float(s.get("wall_time") or 0.0) for s in steps)
    m = case["material"]
    eps = [-float(s["axial_strain"]) for s in steps]
    reaction = [-float(s["top_reaction"]) for s in steps]
    k = int(np.argmax(reaction))
    post = steps[k + 1:]
    post_ids = {int(s["step"]) for s in post}
    span = eps[-1] - eps[k]
    per = (lambda x: x / (span / 1e-3)) if span > 0 else (lambda x: math.nan)
    post_attempts = [a for a in attempts if int(a["step"]) in post_ids]
    converged = [s for s in post if s["reason"].startswith("CONVERGED")]
    # unconverged states: the last iterate of every cut attempt and of every step
    # committed without converging
    unconverged = [_float(a["stress_residual"]) for a in post_attempts
                   if a["committed"] == "False"]
    unconverged += [_float(s["stress_residual"]) for s in post
                    if not s["reason"].startswith("CONVERGED")]
    unconverged = [u for u in unconverged if not math.isnan(u)]
    window, calls = [], 0
    for s, e in zip(steps[k + 1:], eps[k + 1:]):
        calls += int(s["material_evaluations"])
        window.append(e)
        if e >= eps[k] + WINDOW - 1e-12:
            break
    calls_window = (calls / ((window[-1] - eps[k]) / 1e-3)
                    if window and window[-1] - eps[k] >= WINDOW - 1e-12 else math.nan)
    post_evaluations = sum(int(s["material_evaluations"]) for s in post)
    # the REVs' load path: each evaluation drives every REV from the committed state over
    # its attempt's increment (attempts.csv counts evaluations cumulatively in a step)
    travel, before = 0.0, {}
    for a in post_attempts:
        n = int(a["material_evaluations"]) - before.get(a["step"], 0)
        before[a["step"]] = int(a["material_evaluations"])
        travel += n * abs(float(a["increment"]))
    return dict(
        name=folder.name, chi_star=float(m["chi_star"]), delta0=float(m["delta_n0"]),
        seed=int(m["seed"]), status=summary.get("verdict", {}).get("run", ""),
        reached=eps[-1], peak=reaction[k], peak_strain=eps[k],
        end_ratio=reaction[-1] / reaction[k], steps=len(steps) - 1, post_steps=len(post),
        post_converged=len(converged),
        post_certified=sum(s["reason"] == "ACCEPTED_CERTIFIED" for s in post),
        converged_fraction=len(converged) / len(post) if post else math.nan,
        iterations_per_step=(sum(int(s["iterations"]) for s in post) / len(post)
                             if post else math.nan),
        calls_per_0p1pc=per(post_evaluations), calls_window=calls_window,
        load_passes=travel / span if span > 0 else math.nan,
        newton_per_0p1pc=per(sum(int(a["iterations"]) for a in post_attempts)),
        cuts_per_0p1pc=per(sum(a["committed"] == "False" for a in post_attempts)),
        post_cut_attempts=sum(a["committed"] == "False" for a in post_attempts),
        post_evaluations=post_evaluations,
        evaluations=sum(int(s["material_evaluations"]) for s in steps[1:]),
        unconverged_states=len(unconverged),
        unconverged_stress_median=float(np.median(unconverged)) if unconverged else math.nan,
        unconverged_stress_max=max(unconverged) if unconverged else math.nan,
        wall_time=float(summary.get("wall_time", math.nan)))


# --- statistics -----------------------------------------------------------------------

def t_interval(values, level: float = 0.95) -> tuple[float, float, float]:
    """Mean and the two-sided ``level`` Student-t interval of the mean of ``values``
    (NaN bounds for fewer than two values; the mean itself for zero spread)."""
    from scipy import stats
    x = np.asarray([v for v in values if not math.isnan(v)], dtype=float)
    if len(x) == 0:
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if len(x) < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.5 + level / 2, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return mean, mean - half, mean + half


def summarize(rows: list[dict], reference_chi: float = 1.0) -> list[dict]:
    """One row per χ*: pools, δ0, every measure's mean over the pools with its 95 %
    t-interval (``<m>``, ``<m>_ci_low``, ``<m>_ci_high``), ``peak_ci`` the interval's
    half-width, the converged fraction's interval clipped to [0, 1] as
    ``converged_ci_low/high``, and ``peak_vs_reference`` (the mean peak ÷ χ* = 1's)."""
    out = []
    by_chi = {}
    for r in rows:
        by_chi.setdefault(r["chi_star"], []).append(r)
    ref = by_chi.get(reference_chi)
    ref_peak = float(np.mean([r["peak"] for r in ref])) if ref else math.nan
    for chi in sorted(by_chi):
        g = sorted(by_chi[chi], key=lambda r: r["seed"])
        row = dict(chi_star=chi, delta0=g[0]["delta0"], pools=len(g),
                   seeds=" ".join(str(r["seed"]) for r in g),
                   completed=sum(r["status"] == "completed" for r in g))
        if len({r["delta0"] for r in g}) != 1:
            raise StudyError(f"χ* = {chi:g}: runs with different δ0 "
                             f"({sorted({r['delta0'] for r in g})})")
        for m, _ in MEASURES:
            mean, lo, hi = t_interval([r[m] for r in g])
            row[m], row[f"{m}_ci_low"], row[f"{m}_ci_high"] = mean, lo, hi
        row["peak_ci"] = row["peak_ci_high"] - row["peak"]
        row["peak_mean"] = row["peak"]
        row["converged_ci_low"] = max(0.0, row["converged_fraction_ci_low"])
        row["converged_ci_high"] = min(1.0, row["converged_fraction_ci_high"])
        if math.isnan(row["converged_fraction_ci_low"]):
            row["converged_ci_low"] = row["converged_ci_high"] = math.nan
        row["peak_vs_reference"] = row["peak"] / ref_peak
        row["post_steps"] = sum(r["post_steps"] for r in g)
        row["post_converged"] = sum(r["post_converged"] for r in g)
        row["wall_time_mean"] = float(np.mean([r["wall_time"] for r in g]))
        out.append(row)
    return out


SUMMARY_COLUMNS = ["chi_star", "delta0", "pools", "seeds", "completed", "peak_mean",
                   "peak_ci", "peak_vs_reference", "converged_fraction", "converged_ci_low",
                   "converged_ci_high", "post_steps", "post_converged"]
for _m, _ in MEASURES:
    if _m not in ("peak", "converged_fraction"):
        SUMMARY_COLUMNS += [_m, f"{_m}_ci_low", f"{_m}_ci_high"]
SUMMARY_COLUMNS += ["wall_time_mean"]


def _spread(values) -> bool:
    """Whether the values differ by more than round-off (scipy's tests warn otherwise)."""
    x = np.asarray(values, dtype=float)
    return bool(np.ptp(x) > 1e-12 * max(1.0, float(np.max(np.abs(x)))))


def compare(rows: list[dict], reference_chi: float = 1.0) -> list[dict]:
    """χ* = ``reference_chi`` against each other χ*, per measure. Paired by pool seed (the
    seeds both have): for a cost, the paired t-test of log(cost_χ / cost_ref) (``ratio``
    = the geometric mean of the paired ratios, with its 95 % interval); for a level, of
    the difference (``difference`` with its interval). ``p_paired`` is the two-sided
    p-value of that test; ``p_welch`` that of Welch's unpaired t-test on the same scale
    (every run of both). ``pairs`` = the number of seeds both have."""
    from scipy import stats
    by = {}
    for r in rows:
        by.setdefault(r["chi_star"], {})[r["seed"]] = r
    ref = by.get(reference_chi, {})
    out = []
    for chi in sorted(c for c in by if c != reference_chi):
        other = by[chi]
        seeds = sorted(set(ref) & set(other))
        for m, kind in MEASURES:
            f = (lambda v: math.log(v) if v > 0 else math.nan) if kind == "cost" else float
            a = [f(ref[s][m]) for s in seeds]
            b = [f(other[s][m]) for s in seeds]
            d = [y - x for x, y in zip(a, b) if not (math.isnan(x) or math.isnan(y))]
            mean, lo, hi = t_interval(d)
            if len(d) >= 2 and _spread(d):
                p_paired = float(stats.ttest_1samp(d, 0.0).pvalue)
            else:
                p_paired = math.nan if len(d) < 2 or mean != 0 else 1.0
            xa = [f(r[m]) for r in ref.values()]
            xb = [f(r[m]) for r in other.values()]
            xa = [v for v in xa if not math.isnan(v)]
            xb = [v for v in xb if not math.isnan(v)]
            if len(xa) >= 2 and len(xb) >= 2 and (_spread(xa) or _spread(xb)):
                p_welch = float(stats.ttest_ind(xb, xa, equal_var=False).pvalue)
            else:
                p_welch = math.nan
            row = dict(chi_star=chi, reference_chi=reference_chi, measure=m, kind=kind,
                       pairs=len(d), reference_mean=float(np.mean([ref[s][m] for s in seeds]))
                       if seeds else math.nan,
                       mean=float(np.mean([other[s][m] for s in seeds])) if seeds else math.nan,
                       p_paired=p_paired, p_welch=p_welch)
            if kind == "cost":
                row.update(ratio=math.exp(mean), ratio_ci_low=math.exp(lo),
                           ratio_ci_high=math.exp(hi), difference=math.nan,
                           difference_ci_low=math.nan, difference_ci_high=math.nan)
            else:
                row.update(ratio=math.nan, ratio_ci_low=math.nan, ratio_ci_high=math.nan,
                           difference=mean, difference_ci_low=lo, difference_ci_high=hi)
            out.append(row)
    return out


TEST_COLUMNS = ("chi_star", "reference_chi", "measure", "kind", "pairs", "reference_mean",
                "mean", "ratio", "ratio_ci_low", "ratio_ci_high", "difference",
                "difference_ci_low", "difference_ci_high", "p_paired", "p_welch")


# --- outputs ----------------------------------------------------------------------------

def _write_csv(path: Path, rows: list[dict], columns) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def _g(v, fmt=".3g") -> str:
    return "nan" if isinstance(v, float) and math.isnan(v) else format(v, fmt)


def report(rows, summary, tests) -> str:
    lines = ["| χ* | δ0 [µm] | pools | peak [MN/m] (95 % CI) | ÷ χ* = 1 | post-peak steps "
             "converged | converged fraction (CI) | Newton it. per post-peak step (CI) | "
             "REV evaluations per 0.1 % past the peak (CI) | … over the first 0.5 % (CI) | "
             "REV load passes (CI) | Newton it. per 0.1 % (CI) | cut attempts per 0.1 % "
             "(CI) |", "|" + "---|" * 13]

    def ci(s, m, scale=1.0, fmt=".3g"):
        return (f"{_g(s[m] * scale, fmt)} [{_g(s[m + '_ci_low'] * scale, fmt)}, "
                f"{_g(s[m + '_ci_high'] * scale, fmt)}]")
    for s in summary:
        lines.append(
            f"| {s['chi_star']:g} | {s['delta0'] * 1e6:g} | {s['pools']} | "
            f"{ci(s, 'peak', 1e-6, '.2f')} | {_g(s['peak_vs_reference'], '.3f')} | "
            f"{s['post_converged']} of {s['post_steps']} | "
            f"{_g(s['converged_fraction'], '.3f')} [{_g(s['converged_ci_low'], '.3f')}, "
            f"{_g(s['converged_ci_high'], '.3f')}] | {ci(s, 'iterations_per_step')} | "
            f"{ci(s, 'calls_per_0p1pc')} | {ci(s, 'calls_window')} | "
            f"{ci(s, 'load_passes')} | {ci(s, 'newton_per_0p1pc')} | "
            f"{ci(s, 'cuts_per_0p1pc')} |")
    lines += ["", "| run | status | reached [%] | peak [MN/m] at [%] | post-peak steps | "
              "converged | certified | it. per step | evaluations per 0.1 % | first 0.5 % | "
              "load passes | Newton it. per 0.1 % | cut attempts | unconverged states: "
              "median / max stress residual [kPa] | evaluations | wall [s] |",
              "|" + "---|" * 16]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['status']} | {100 * r['reached']:.2f} | "
            f"{r['peak'] / 1e6:.2f} at {100 * r['peak_strain']:.2f} | {r['post_steps']} | "
            f"{r['post_converged']} | {r['post_certified']} | "
            f"{_g(r['iterations_per_step'])} | {_g(r['calls_per_0p1pc'])} | "
            f"{_g(r['calls_window'])} | {_g(r['load_passes'])} | "
            f"{_g(r['newton_per_0p1pc'])} | "
            f"{r['post_cut_attempts']} | {r['unconverged_states']}: "
            f"{_g(r['unconverged_stress_median'] / 1e3)} / "
            f"{_g(r['unconverged_stress_max'] / 1e3)} | {r['evaluations']} | "
            f"{r['wall_time']:.0f} |")
    lines += ["", "| χ* vs 1 | measure | pairs | mean (χ* = 1) | mean (χ*) | ratio or "
              "difference [95 % CI] | p (paired t) | p (Welch) |", "|" + "---|" * 8]
    for t in tests:
        if t["kind"] == "cost":
            eff = (f"×{_g(t['ratio'])} [{_g(t['ratio_ci_low'])}, "
                   f"{_g(t['ratio_ci_high'])}]")
        else:
            eff = (f"{_g(t['difference'])} [{_g(t['difference_ci_low'])}, "
                   f"{_g(t['difference_ci_high'])}]")
        lines.append(f"| {t['chi_star']:g} | {t['measure']} | {t['pairs']} | "
                     f"{_g(t['reference_mean'])} | {_g(t['mean'])} | {eff} | "
                     f"{_g(t['p_paired'], '.2g')} | {_g(t['p_welch'], '.2g')} |")
    return "\n".join(lines) + "\n"


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


PANELS = (("peak", "peak −top reaction [MN/m]", 1e-6),
          ("converged_fraction", "post-peak steps converged (fraction)", 1.0),
          ("iterations_per_step", "Newton iterations per post-peak step", 1.0),
          ("calls_per_0p1pc", "REV evaluations per 0.1 % past the peak", 1.0),
          ("calls_window", "… over the first 0.5 % past the peak", 1.0),
          ("load_passes", "REV load passes past the peak (work, ∝ DEM steps)", 1.0),
          ("cuts_per_0p1pc", "cut attempts per 0.1 % past the peak", 1.0))


def figures(rows, summary, out: Path) -> list[str]:
    plt = _pyplot()
    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5))
    chis = [s["chi_star"] for s in summary]
    for ax, (m, title, scale) in zip(axes.flat, PANELS):
        for s in summary:
            x = s["chi_star"]
            pools = [r for r in rows if r["chi_star"] == x]
            ax.plot([x] * len(pools), [r[m] * scale for r in pools], "o", mfc="none",
                    color="0.5", ms=5, zorder=2)
            lo, hi = s[f"{m}_ci_low"] * scale, s[f"{m}_ci_high"] * scale
            y = s[m] * scale
            if not (math.isnan(lo) or math.isnan(hi)):
                ax.errorbar([x], [y], yerr=[[y - lo], [hi - y]], fmt="s", color="C0",
                            capsize=5, ms=7, zorder=3)
            else:
                ax.plot([x], [y], "s", color="C0", ms=7)
        ax.set_xscale("log")
        ax.set_xticks(chis)
        ax.set_xticklabels([f"{c:g}" for c in chis])
        ax.xaxis.set_minor_formatter(plt.NullFormatter())
        ax.set_xlim(min(chis) / 1.4, max(chis) * 1.4)
        ax.set_xlabel("χ*")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(PANELS):]:
        ax.set_visible(False)
    fig.suptitle("χ* study: each pool (open circles); mean over pools with its 95 % "
                 "t-interval (squares)", fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.98, top=0.9, bottom=0.08, hspace=0.35, wspace=0.28)
    fig.savefig(out / "by_chi.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7.5, 5))
    colours = {c: f"C{i}" for i, c in enumerate(chis)}
    styles = ("-", "--", ":", "-.")
    for r in rows:
        steps = _rows(out / "runs" / r["name"] / "steps.csv")
        e = [-100 * float(s["axial_strain"]) for s in steps]
        f = [-float(s["top_reaction"]) / 1e6 for s in steps]
        ax.plot(e, f, styles[r["seed"] % len(styles)], color=colours[r["chi_star"]], lw=1,
                label=f"χ* = {r['chi_star']:g}, δ0 = {r['delta0'] * 1e6:g} µm, pool {r['seed']}")
        ax.plot([100 * r["peak_strain"]], [r["peak"] / 1e6], "*", color=colours[r["chi_star"]],
                ms=9)
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("−top reaction [MN/m] (★ peak)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.97, bottom=0.1)
    fig.savefig(out / "reaction.png", dpi=110)
    plt.close(fig)
    return ["by_chi.png", "reaction.png"]


def commands_text(out: Path, runs: list[dict], argv: list[str]) -> str:
    """commands.md: every invocation that wrote into ``out`` (kept from the file as it
    was, this one added), and one command per run."""
    root = HERE.parent
    shown = []
    for a in argv:
        try:
            shown.append(str(Path(a).resolve().relative_to(root)) if os.sep in a else a)
        except ValueError:
            shown.append(a)
    line = "    python -m cases.chi_stats " + " ".join(shown)
    old = []
    if (out / "commands.md").is_file():
        old = [x for x in (out / "commands.md").read_text().splitlines()
               if x.startswith("    python -m cases.chi_stats")]
    lines = old + ([line] if line not in old else [])
    return ("# The commands of this output\n\nInvocations that wrote into this folder, in "
            "order (from the repository root; each run's first launch is in "
            "`logs/<run>.log`):\n\n" + "\n".join(lines) + "\n\n"
            "Each run alone (`runs/<name>/case.toml` holds its every parameter):\n\n"
            + "".join(f"    fe2dem run runs/{r['name']}/case.toml --out DIR\n" for r in runs)
            + "\n(the same bits on any number of ranks: prefix `mpiexec -n 2`).\n")


def write_outputs(out: Path, runs: list[dict], argv: list[str], partial: bool = False) -> dict:
    """The tables, figures and commands of the finished runs (with ``partial``, also of
    the unfinished ones that have committed a step past their peak, as status
    ``partial``: their figures are over the part they have run)."""
    rows = []
    for r in runs:
        if r["state"] == "finished":
            rows.append(run_measures(r["folder"]))
        elif partial and (r["folder"] / "steps.csv").is_file():
            try:
                m = run_measures(r["folder"], partial=True)
            except StudyError:
                continue
            if m["post_steps"] > 0:
                rows.append(m)
    if not rows:
        raise StudyError(f"{out}: no finished run to summarise")
    summary = summarize(rows)
    tests = compare(rows)
    _write_csv(out / "runs.csv", rows, RUN_COLUMNS)
    _write_csv(out / "summary.csv", summary, SUMMARY_COLUMNS)
    _write_csv(out / "tests.csv", tests, TEST_COLUMNS)
    text = report(rows, summary, tests)
    (out / "summary.md").write_text(text)
    figs = figures(rows, summary, out)
    (out / "commands.md").write_text(commands_text(out, runs, argv))
    return dict(rows=rows, summary=summary, tests=tests, figures=figs, text=text)


# --- the command ----------------------------------------------------------------------

def _delta0_arg(text: str) -> tuple[float, float]:
    try:
        chi, value = text.split("=")
        return float(chi), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--delta0 {text!r}: expected CHI=VALUE, e.g. 5=1.2e-6")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m cases.chi_stats", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--chi", type=float, nargs="+", help="χ* values (default: the study's "
                   "1 2 3 5 10; with --tiny 1 3)")
    p.add_argument("--pools", type=int, nargs="+", help="pool seeds (default 0 1 2; "
                   "with --tiny 0 1)")
    p.add_argument("--delta0", type=_delta0_arg, action="append", default=[],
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
        delta0 = {} if own_base else dict(TINY_DELTA0 if args.tiny else DELTA0)
        for chi, value in args.delta0:
            if not 0 < value < 1e-3:
                raise StudyError(f"--delta0 {chi:g}={value!r}: δ0 must be in (0, 1e-3) m")
            delta0[chi] = value
        missing = [c for c in chis if c not in delta0]
        if missing:
            raise StudyError(f"χ* = {', '.join(f'{c:g}' for c in missing)}: no calibrated "
                             f"δ0 (give one with --delta0 CHI=VALUE)")
        design = [(c, delta0[c], s) for c in chis for s in pools]
        base = base_case(args.tiny, args.base)
        out.mkdir(parents=True, exist_ok=True)
        runs = plan(out, design, base)
        if not args.no_run:
            execute(runs, args.jobs, args.ranks)
            runs = plan(out, design, base)
        result = write_outputs(out, runs, argv, args.partial)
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

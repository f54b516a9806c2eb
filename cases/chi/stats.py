"""The χ* study's measures and statistics: the measures of one run folder from its
records (:func:`run_measures`), the per-χ* means with their t-intervals
(:func:`summarize`) and χ* = 1 against each χ* > 1 (:func:`compare`)."""
from __future__ import annotations

import csv
import json
import math
import tomllib
from pathlib import Path

import numpy as np

from cases.chi.design import StudyError

#: the common window past the peak for ``calls_window`` [axial strain]
WINDOW = 5e-3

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


# --- measures of one run ----------------------------------------------------------------

def read_rows(path: Path) -> list[dict]:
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
    steps = read_rows(folder / "steps.csv")
    if len(steps) < 2:
        raise StudyError(f"{folder}: steps.csv holds no committed step")
    last = int(steps[-1]["step"])
    attempts = [a for a in read_rows(folder / "attempts.csv") if int(a["step"]) <= last]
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


def compare(rows: list[dict], reference_chi: float = 1.0, measures=MEASURES) -> list[dict]:
    """χ* = ``reference_chi`` against each other χ*, per measure. Paired by pool seed (the
    seeds both have): for a cost, the paired t-test of log(cost_χ / cost_ref) (``ratio``
    = the geometric mean of the paired ratios, with its 95 % interval); for a level, of
    the difference (``difference`` with its interval). ``p_paired`` is the two-sided
    p-value of that test; ``p_welch`` that of Welch's unpaired t-test on the same scale
    (every run of both). ``pairs`` = the number of seeds both have. ``measures``: the
    (name, kind) pairs compared (default :data:`MEASURES`, the FE² study's)."""
    from scipy import stats
    by = {}
    for r in rows:
        by.setdefault(r["chi_star"], {})[r["seed"]] = r
    ref = by.get(reference_chi, {})
    out = []
    for chi in sorted(c for c in by if c != reference_chi):
        other = by[chi]
        seeds = sorted(set(ref) & set(other))
        for m, kind in measures:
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

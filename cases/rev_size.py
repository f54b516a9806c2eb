"""The REV-size axis, REV by REV (issue 15 §2): how rough the REV response is near its
peak, for N spheres × χ* × packings, and the Newton residual floor that roughness implies.

What an FE² Gauss point sees is not the DEM biaxial curve of ``cases/rev_study.py`` (one
continuous loading) but a sequence of REV calls: from the committed state to a trial
strain, loaded at the production rate and relaxed (``rev.point.respond``). This study walks
exactly that: a biaxial Gauss-point path in plane strain, εxx decreased by ``--increment``
per committed call to ``--end``, εyy solved at every increment so that σyy = −σ3 (to
``LATERAL_TOL`` · σ3, secant iterations on the lateral stiffness), γxy = 0, εzz = 0 — the
path of ``cases/roughness.py``'s ``loaded`` state, finer and past the peak, and without the
tangent (columns = (): the stress is the same bits, the call is the DEM part only).

REVs: the default bonded scene (``coupling.rev_points.RevParams``) with ``--particles`` N
spheres, ``--chi`` χ* at δn0 = δt0 = 2.5 µm, and the equal-strength series ``--equal``
(χ* with δ0 scaled by 4(χ* − 1)/χ*², which keeps the peak bond force of the damage law
equal to χ* = 2's at 2.5 µm: the scale is 1 there), each on the packings ``--seeds``
(realisation 0 of ``RevParams(seed=s)``, the FE² pool's first packing of that seed).

Measures per path (:func:`analyse`; q = σyy − σxx, the deviator, > 0 in compression;
ε1 = −εxx):

- ``peak_Pa``, ``peak_strain``: the peak q and its ε1 — the largest q before q first falls
  5 % below its running maximum (a REV that hardens again by friction later keeps its
  bonded peak); ``softened`` = 1 if it did fall, 0 if the path ends before its peak (its
  "peak" is then its last point and the near-peak measures are pre-peak ones);
- ``linear_strain``: the ε1 at which the secant q/ε1 first falls below ``LINEAR_FRACTION``
  (90 %) of the first increment's secant (the linear range);
- the increments Δq_k of q between committed calls, their trend (a running median over
  ``TREND_WINDOW`` increments) and the residual r_k = Δq_k − trend_k, over the near-peak
  window ε1 ∈ [``WINDOW[0]``, ``WINDOW[1]``] × peak_strain;
- ``plateau``: median |r_k| / peak (the noise plateau between events);
- jumps: the drops r_k < −max(``JUMP_FACTOR`` × median |r_k|, ``JUMP_MIN`` × peak) (bond
  avalanches release stress; a smooth path has median |r_k| = 0, and a drop below 2e-4
  of the peak is within the REV's noise, bench/roughness.md); ``jump_rate`` = how many
  per 0.1 % of ε1, ``jump_median`` and ``max_drop`` = their median and largest size /
  peak (0 without a jump);
- ``roughness`` = RMS(r_k) / peak: the non-smooth content of one increment, size and
  frequency together;
- ``implied_floor`` = ``FLOOR_PER_JUMP`` × jump_median: the FE² residual floor these jumps
  imply, calibrated, not derived. :func:`calibrate` matches each REV series (N, χ*,
  δ0) with the FE² run of the same REVs in ``cases/chi_series_results`` (the default
  2×4 specimen, 32 REVs; :mod:`cases.chi_series`) and takes the median over the matched
  runs of (median accepted relative residual past the peak) / jump_median. The report
  prints every ratio, so the spread of the calibration is on the page; the rows without
  an FE² run of their own (1000 spheres, χ* = 10) are modelled and say so. (A first-
  principles map — the iid-noise gain of the mesh times √(increments per load step) times
  the roughness — overestimated the measured floors 10–30×: a Newton iterate does not
  see a step's whole jump content, only the jumps its changes of strain switch.)

Usage::

    OPENBLAS_NUM_THREADS=1 python -m cases.rev_size --out DIR [--particles 100 300 1000]
        [--chi 1 2 3 5 10] [--equal 3 5 10] [--seeds 0 1 2] [--increment 1e-4]
        [--end 0.02] [--sigma3 20e6] [--jobs 1] [--analyze-only] [--tiny]

Outputs in DIR: ``paths/<name>.csv`` (one row per committed call) with ``<name>.json``
(its configuration and wall time) — a finished path is never recomputed, so a killed
study continues where it stopped (a path whose configuration differs is refused);
``summary.csv`` (one row per path), ``rev_size.md`` (the tables: medians over the
packings), ``rev_size.png``.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time

from pathlib import Path

import numpy as np

SIGMA3 = 20e6
DELTA0 = 2.5e-6
LATERAL_TOL = 2.5e-4      # |σyy + σ3| ≤ this × σ3 at every committed call
LATERAL_ITERATIONS = 24
LINEAR_FRACTION = 0.9
TREND_WINDOW = 9
WINDOW = (0.5, 2.0)       # × peak strain: "near the peak"
JUMP_FACTOR = 5.0
JUMP_MIN = 2e-4           # × peak: a smaller drop is not an avalanche (noise ≈ 3e-5, bench/roughness.md)
SOFTENED = 0.95           # the peak: the largest q before q first falls below this × its running max

PATH_COLUMNS = ("exx", "eyy", "sxx", "syy", "szz", "q", "lateral_error", "calls",
                "dem_steps", "seconds", "mean_damage", "broken_fraction")
MEASURES = ("peak_Pa", "peak_strain", "linear_strain", "plateau", "jump_rate",
            "jump_median", "max_drop", "roughness", "implied_floor", "reached",
            "calls", "seconds_per_call", "lateral_misses", "softened")
SUMMARY_COLUMNS = ("name", "particles", "series", "chi_star", "delta0", "seed") + MEASURES


def equal_strength_delta0(chi: float, delta0: float = DELTA0) -> float:
    """δ0 of the equal-strength series: δ0 × 4(χ* − 1)/χ*² for χ* ≥ 2 (1 at χ* = 2). The peak
    bond force on a proportional path is k δ0 χ*²/(4(χ* − 1)) for χ* ≥ 2 and k δ0 below,
    so the scaling holds the strength of χ* ≤ 2 only from χ* = 2 on."""
    if not chi >= 2.0:
        raise ValueError(f"equal strength: chi_star = {chi} is out of range: valid is >= 2 "
                         f"(below 2 the peak bond force does not depend on χ*)")
    return delta0 * 4.0 * (chi - 1.0) / chi ** 2


def path_name(particles: int, series: str, chi: float, seed: int) -> str:
    return f"n{particles}_{series}_chi{chi:g}_s{seed}"


def plan(particles, chis, equal, seeds):
    """Every path of the study: dicts of particles, series, chi_star, delta0, seed, name."""
    specs = []
    for n in particles:
        for series, values in (("chi", chis), ("equal", equal)):
            for chi in values:
                d0 = DELTA0 if series == "chi" else equal_strength_delta0(chi)
                for s in seeds:
                    specs.append(dict(particles=n, series=series, chi_star=float(chi),
                                      delta0=d0, seed=s,
                                      name=path_name(n, series, chi, s)))
    return specs


def walk(spec: dict, sigma3: float, increment: float, end: float) -> list[dict]:
    """The committed biaxial Gauss-point path of one REV (see the module doc)."""
    from coupling.rev_points import RevParams
    from coupling.voigt import strain_to_tensor
    from rev.point import prepare_realization, respond
    from rev.status import RevStatus

    params = RevParams(particles=spec["particles"], chi_star=spec["chi_star"],
                       delta_n0=spec["delta0"], delta_t0=spec["delta0"], seed=spec["seed"])
    committed = prepare_realization(params, 0, sigma3)
    first = respond(committed, strain_to_tensor(np.zeros(3)), params, columns=(0, 1, 5))
    if first.status != RevStatus.OK:
        raise RuntimeError(f"{spec['name']}: the prepared REV fails ({first.status.name})")
    slope0 = float(first.tangent[1, 1])
    if not slope0 > 0.0:
        raise RuntimeError(f"{spec['name']}: lateral stiffness {slope0} ≤ 0 at ε = 0")
    rows = [_row(0.0, 0.0, first, first.stress[1, 1] + sigma3, 1,
                 first.diagnostics["dem_steps"], first.diagnostics["rev_seconds"])]
    committed, pressure = first.trial, first.pressure
    eyy, ratio = 0.0, 0.3
    n = int(round(end / increment))
    for k in range(1, n + 1):
        exx = -increment * k
        e_try = eyy + ratio * increment

        def call(e):
            return respond(committed, strain_to_tensor(np.array([exx, e, 0.0])), params,
                           pressure=pressure, columns=())
        found = _lateral(call, e_try, slope0, sigma3)
        if found is None:
            return rows  # the path ends where the REV fails (its reach says so)
        e_try, r, err, calls, steps, seconds = found
        rows.append(_row(exx, e_try, r, err, calls, steps, seconds))
        ratio = (e_try - eyy) / increment
        eyy = e_try
        committed, pressure = r.trial, r.pressure
    return rows


def _row(exx, eyy, response, lateral_error, calls, dem_steps, seconds) -> dict:
    """One committed call of a path (PATH_COLUMNS)."""
    s = response.stress
    return dict(exx=exx, eyy=eyy, sxx=s[0, 0], syy=s[1, 1], szz=s[2, 2], q=s[1, 1] - s[0, 0],
                lateral_error=lateral_error, calls=calls, dem_steps=dem_steps, seconds=seconds,
                mean_damage=response.diagnostics["mean_damage"],
                broken_fraction=response.diagnostics["broken_fraction"])


def _lateral(call, e, slope0, sigma3):
    """εyy with σyy(εyy) = −σ3 at fixed εxx: secant steps on the lateral stiffness until
    the root is bracketed, then regula falsi alternating with bisection. At most
    ``LATERAL_ITERATIONS`` calls; where the REV response jumps across the root (an
    avalanche between two neighbouring εyy) the tolerance cannot be met, and the call of
    smallest |σyy + σ3| is kept (its lateral_error says by how much; summary.csv counts
    them). (εyy, response, error, calls, DEM steps, seconds), or None if the REV fails."""
    from rev.status import RevStatus
    slope, prev, lo, hi, best = slope0, None, None, None, None
    calls, steps, seconds = 0, 0.0, 0.0
    for it in range(LATERAL_ITERATIONS):
        r = call(e)
        calls += 1
        steps += r.diagnostics["dem_steps"]
        seconds += r.diagnostics["rev_seconds"]
        if r.status != RevStatus.OK:
            return None
        err = float(r.stress[1, 1]) + sigma3   # grows with εyy (extension relieves σyy)
        if best is None or abs(err) < abs(best[2]):
            best = (e, r, err)
        if abs(err) <= LATERAL_TOL * sigma3:
            break
        if err < 0.0:
            lo = (e, err)
        else:
            hi = (e, err)
        if lo is not None and hi is not None:
            if it % 2 and hi[1] != lo[1]:
                e = lo[0] - lo[1] * (hi[0] - lo[0]) / (hi[1] - lo[1])
            else:
                e = 0.5 * (lo[0] + hi[0])
            continue
        if prev is not None and e != prev[0]:
            secant = (err - prev[1]) / (e - prev[0])
            if 0.05 * slope0 <= secant <= 2.0 * slope0:
                slope = secant
        prev = (e, err)
        e = e - err / slope
    e, r, err = best
    return e, r, err, calls, steps, seconds


def _running_median(x, window):
    h = window // 2
    return np.array([np.median(x[max(0, i - h):i + h + 1]) for i in range(x.size)])


def analyse(strain, q, increment: float) -> dict:
    """The measures of one path (module doc) from ε1 (≥ 0, increasing) and q [Pa]."""
    strain, q = np.asarray(strain, float), np.asarray(q, float)
    out = dict.fromkeys(MEASURES, float("nan"))
    out["reached"] = float(strain[-1])
    if strain.size < TREND_WINDOW + 2:
        return out
    running = np.maximum.accumulate(q)
    fell = np.flatnonzero((running > 0.0) & (q < SOFTENED * running))
    i_peak = int(np.argmax(q[:fell[0]])) if fell.size else int(np.argmax(q))
    peak, eps_p = float(q[i_peak]), float(strain[i_peak])
    out.update(peak_Pa=peak, peak_strain=eps_p, softened=float(fell.size > 0))
    secant = (q[1:] - q[0]) / strain[1:]
    below = np.flatnonzero(secant < LINEAR_FRACTION * secant[0])
    out["linear_strain"] = float(strain[1 + below[0]]) if below.size else float(strain[-1])
    dq = np.diff(q)
    r = dq - _running_median(dq, TREND_WINDOW)
    at = strain[1:]
    sel = (at >= WINDOW[0] * eps_p - 1e-15) & (at <= WINDOW[1] * eps_p + 1e-15)
    if sel.sum() < 3 or peak <= 0.0:
        return out
    rw = r[sel]
    med = float(np.median(np.abs(rw)))
    drops = -rw[rw < -max(JUMP_FACTOR * med, JUMP_MIN * peak)]
    span = float(at[sel][-1] - at[sel][0]) + increment
    out.update(plateau=med / peak,
               jump_rate=drops.size / (span / 1e-3),
               jump_median=float(np.median(drops)) / peak if drops.size else 0.0,
               max_drop=float(drops.max()) / peak if drops.size else 0.0,
               roughness=float(np.sqrt(np.mean(rw ** 2))) / peak)
    return out


def _read_path(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in PATH_COLUMNS}


def _atomic_write(path, write):
    tmp = f"{path}.tmp"
    with open(tmp, "w", newline="") as fh:
        write(fh)
    os.replace(tmp, path)


class ConfigMismatch(ValueError):
    """A path of the output folder was walked with another configuration."""


def path_config(spec, cfg) -> dict:
    return dict(spec, **{k: cfg[k] for k in ("sigma3", "increment", "end")})


def done_config(out, name):
    """The configuration a finished path was walked with, or None if it is not there."""
    base = os.path.join(out, "paths", name)
    if not os.path.exists(base + ".csv"):
        return None
    with open(base + ".json") as fh:
        return json.load(fh)["config"]


def check_done(specs, cfg, out) -> None:
    """Refuse (ConfigMismatch) a folder whose finished paths disagree with this study."""
    for spec in specs:
        done = done_config(out, spec["name"])
        if done is not None and done != path_config(spec, cfg):
            raise ConfigMismatch(f"{os.path.join(out, 'paths', spec['name'])}.csv was made "
                                 f"with another configuration ({done}); use another --out")


def run_path(spec, cfg, out) -> str:
    """Walk one path unless its CSV is there (with the same configuration); its name."""
    base = os.path.join(out, "paths", spec["name"])
    check_done([spec], cfg, out)
    if os.path.exists(base + ".csv"):
        return spec["name"]
    t0 = time.perf_counter()
    rows = walk(spec, cfg["sigma3"], cfg["increment"], cfg["end"])

    def write(fh):
        w = csv.DictWriter(fh, fieldnames=PATH_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: repr(float(r[k])) for k in PATH_COLUMNS})
    # the configuration first: a path counts as done once its CSV exists (done_config)
    _atomic_write(base + ".json", lambda fh: json.dump(
        dict(config=path_config(spec, cfg), wall_seconds=time.perf_counter() - t0), fh,
        indent=1))
    _atomic_write(base + ".csv", write)
    return spec["name"]


def summary_rows(specs, out) -> list[dict]:
    """One row per finished path, each analysed with the configuration it was walked with."""
    rows = []
    for spec in specs:
        conf = done_config(out, spec["name"])
        if conf is None:
            continue
        p = _read_path(os.path.join(out, "paths", spec["name"] + ".csv"))
        m = analyse(-p["exx"], p["q"], conf["increment"])
        m["calls"] = float(p["calls"][1:].mean()) if p["calls"].size > 1 else float("nan")
        m["seconds_per_call"] = float(p["seconds"].sum() / p["calls"].sum())
        m["lateral_misses"] = float(np.sum(np.abs(p["lateral_error"][1:])
                                           > LATERAL_TOL * conf["sigma3"]))
        rows.append({**{k: spec[k] for k in SUMMARY_COLUMNS[:6]}, **m})
    return rows


def _fmt(x, digits=2):
    if x is None or not math.isfinite(x):
        return "—"
    return f"{x:.{digits}e}" if (abs(x) < 1e-2 or abs(x) >= 1e4) and x != 0 else f"{x:.{digits + 1}g}"


def _groups(rows):
    """{(N, series, χ*): the rows of its packings}, in report order."""
    groups = {}
    for r in rows:
        groups.setdefault((r["particles"], r["series"], r["chi_star"]), []).append(r)
    return dict(sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] != "chi", kv[0][2])))


def _medians(g):
    return {k: float(np.nanmedian([x[k] for x in g])) if any(
        math.isfinite(x[k]) for x in g) else float("nan") for k in MEASURES}


def calibrate(rows, results, ratio: float | None = None) -> dict:
    """FLOOR_PER_JUMP from the FE² χ* series (module doc): {"ratio": the median, "points":
    [(N, series, χ*, REV median jump, FE² median accepted residual, their ratio)]}; sets
    every row's ``implied_floor``. Without matched runs the ratio is NaN; ``ratio`` given
    (another study's calibration) is used instead of the median, the points still listed."""
    from cases import chi_series
    fe2 = {}
    try:
        for r in chi_series.rows_of(Path(results)):
            fe2[(r["particles"], r["series"], r["chi_star"])] = r["median_accepted"]
    except SystemExit:  # no committed χ* series there: nothing to calibrate against
        pass
    points = []
    for key, g in _groups(rows).items():
        jump = _medians(g)["jump_median"]
        if key in fe2 and math.isfinite(jump) and jump > 0:
            points.append((*key, jump, fe2[key], fe2[key] / jump))
    if ratio is None:
        ratio = float(np.median([p[-1] for p in points])) if points else float("nan")
    for r in rows:
        r["implied_floor"] = ratio * r["jump_median"]
    return {"ratio": ratio, "points": points}


def report(rows, calibration=None) -> str:
    """Markdown: per N × series × χ*, the median over packings of every measure; then the
    calibration of the implied floor."""
    head = ("| N | series | χ* | δ0 [µm] | packings | peak q [MPa] | ε1 at peak | linear to | "
            "plateau / peak | jumps per 0.1 % | median jump / peak | largest jump / peak | "
            "roughness | implied floor | reached | calls per increment | ms per call |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    matched = {p[:3] for p in (calibration or {}).get("points", [])}
    for (n, series, chi), g in _groups(rows).items():
        med = _medians(g)
        soft = sum(x["softened"] for x in g)
        at = f"{100 * med['peak_strain']:.2f} %" + (
            "" if soft == len(g) else f" ({len(g) - int(soft)} not past it)")
        floor = _fmt(med["implied_floor"]) + ("" if (n, series, chi) in matched else
                                               " (modelled)")
        lines.append(
            f"| {n} | {series} | {chi:g} | {g[0]['delta0'] * 1e6:.3g} | {len(g)} | "
            f"{med['peak_Pa'] / 1e6:.1f} | {at} | "
            f"{100 * med['linear_strain']:.2f} % | {_fmt(med['plateau'])} | "
            f"{med['jump_rate']:.2f} | {_fmt(med['jump_median'])} | {_fmt(med['max_drop'])} | "
            f"{_fmt(med['roughness'])} | {floor} | "
            f"{100 * med['reached']:.2f} % | {med['calls']:.2f} | "
            f"{1e3 * med['seconds_per_call']:.0f} |")
    if calibration and math.isfinite(calibration["ratio"]) and not calibration["points"]:
        lines += ["", f"Implied floor = {calibration['ratio']:.3f} × median jump / peak "
                  "(--floor-ratio: no FE² run of these REVs to calibrate on here)."]
    if calibration and calibration["points"]:
        lines += ["", f"Implied floor = {calibration['ratio']:.3f} × median jump / peak: the "
                  "median over the FE² runs of the same REVs (cases/chi_series_results) of",
                  "", "| N | series | χ* | REV median jump / peak | FE² median accepted "
                  "residual past the peak | ratio |", "|---|---|---|---|---|---|"]
        for n, series, chi, jump, res, ratio in calibration["points"]:
            lines.append(f"| {n} | {series} | {chi:g} | {_fmt(jump)} | {_fmt(res)} | "
                         f"{ratio:.3f} |")
    return "\n".join(lines) + "\n"


def plot(rows, path, ratio=float("nan")) -> None:
    """Against N: the median jump (and the implied floor, its multiple), the jump rate and
    the roughness, one line per χ* (equal strength dashed), medians over the packings."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    keys = ("jump_median", "jump_rate", "roughness")
    for series, marker in (("chi", "o-"), ("equal", "s--")):
        for chi in sorted({r["chi_star"] for r in rows if r["series"] == series}):
            g = [r for r in rows if r["series"] == series and r["chi_star"] == chi
                 and r["softened"]]  # paths that passed their peak
            ns = sorted({r["particles"] for r in g})
            if not ns:
                continue
            label = f"χ* = {chi:g}" + (", equal strength" if series == "equal" else "")
            for ax, k in zip(axes, keys):
                y = [float(np.nanmedian([r[k] for r in g if r["particles"] == n])) for n in ns]
                ax.plot(ns, y, marker, label=label)
    titles = ("median jump / peak" + (f"  (× {ratio:.3f} = implied floor)"
                                      if math.isfinite(ratio) else ""),
              "jumps per 0.1 % of axial strain", "roughness RMS(r) / peak")
    for ax, title in zip(axes, titles):
        ax.set_xscale("log")
        ax.set_xlabel("spheres per REV")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    for ax in (axes[0], axes[2]):
        if any(line.get_ydata().size and np.nanmin(line.get_ydata()) > 0 for line in ax.lines):
            ax.set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build_parser():
    p = argparse.ArgumentParser(prog="python -m cases.rev_size", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--particles", type=int, nargs="+", default=[100, 300, 1000])
    p.add_argument("--chi", type=float, nargs="+", default=[1, 2, 3, 5, 10])
    p.add_argument("--equal", type=float, nargs="*", default=[3, 5, 10])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--increment", type=float, default=1e-4)
    p.add_argument("--end", type=float, default=0.02)
    p.add_argument("--sigma3", type=float, default=SIGMA3)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--analyze-only", action="store_true")
    p.add_argument("--floor-ratio", type=float, default=None,
                   help="implied floor = this × median jump, instead of the calibration on "
                        "the FE² runs matched here (e.g. the ratio another --out printed)")
    p.add_argument("--results", default=os.path.dirname(os.path.abspath(__file__)),
                   help="the cases/ folder whose chi_series_results calibrate the implied "
                        "floor (default: this one)")
    p.add_argument("--tiny", action="store_true",
                   help="40-sphere REVs (seed 5, the packing of the other tests), χ* 1 and 3, to 0.8 %% in 2e-4")
    return p


def resolve(args) -> dict:
    if args.tiny:
        args.particles, args.chi, args.equal, args.seeds = [40], [1.0, 3.0], [], [5]
        args.increment, args.end = 2e-4, 0.008
    bad = []
    if any(n < 8 for n in args.particles):
        bad.append("--particles must be ≥ 8")
    if any(c < 1 for c in args.chi + args.equal):
        bad.append("--chi and --equal: χ* must be ≥ 1")
    if any(c < 2 for c in args.equal):
        bad.append("--equal: χ* must be ≥ 2 (below 2 the peak bond force does not depend "
                   "on χ*, so there is no δ0 to scale)")
    if not 0 < args.increment <= 1e-2:
        bad.append("--increment must be in (0, 0.01]")
    if not args.increment < args.end <= 0.2:
        bad.append("--end must be in (increment, 0.2]")
    if not args.sigma3 > 0:
        bad.append("--sigma3 must be > 0 Pa")
    if args.jobs < 1:
        bad.append("--jobs must be ≥ 1")
    if bad:
        raise SystemExit("rev_size: " + "; ".join(bad))
    return dict(sigma3=args.sigma3, increment=args.increment, end=args.end)


def _job(job):
    spec, cfg, out = job
    t0 = time.perf_counter()
    try:
        return run_path(spec, cfg, out), None, time.perf_counter() - t0
    except Exception as exc:  # one failed REV does not end the study
        return spec["name"], f"{type(exc).__name__}: {exc}", time.perf_counter() - t0


def study(argv=None, log=print) -> dict:
    args = build_parser().parse_args(argv)
    cfg = resolve(args)
    specs = plan(args.particles, args.chi, args.equal, args.seeds)
    os.makedirs(os.path.join(args.out, "paths"), exist_ok=True)
    failed = {}
    if not args.analyze_only:
        try:
            check_done(specs, cfg, args.out)  # before any work, in this process
        except ConfigMismatch as exc:
            raise SystemExit(f"rev_size: {exc}") from None
        jobs = [(s, cfg, args.out) for s in specs]
        if args.jobs > 1:
            from multiprocessing import get_context
            with get_context("spawn").Pool(args.jobs) as pool:
                results = pool.imap(_job, jobs)
                for name, err, sec in results:
                    log(f"{name}: {'failed: ' + err if err else 'done'} ({sec:.0f} s)")
                    if err:
                        failed[name] = err
        else:
            for job in jobs:
                name, err, sec = _job(job)
                log(f"{name}: {'failed: ' + err if err else 'done'} ({sec:.0f} s)")
                if err:
                    failed[name] = err
    rows = summary_rows(specs, args.out)
    calibration = calibrate(rows, args.results, args.floor_ratio)
    _atomic_write(os.path.join(args.out, "summary.csv"), lambda fh: (
        (w := csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS)).writeheader(),
        [w.writerow(r) for r in rows]))
    text = report(rows, calibration)
    _atomic_write(os.path.join(args.out, "rev_size.md"), lambda fh: fh.write(text))
    if rows:
        plot(rows, os.path.join(args.out, "rev_size.png"), calibration["ratio"])
    log(text)
    return dict(rows=rows, failed=failed)


def main(argv=None) -> int:
    result = study(argv)
    return 1 if result["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())

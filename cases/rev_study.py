"""The standalone REV study of the paper's figure 4 (issue 3: "the paper's REV results").

Biaxial compression of the default scene (ε̇xx prescribed in compression, εyy = 0,
σzz = −σ3 = −20 MPa) for

(a) the series ``delta0``:  δn0 = δt0 ∈ {0, 1.25, 2.5, 5} µm at χ* = 1 (δ0 = 0: no bonds,
    frictional only), the paper's figure 4a;
(b) the series ``chistar``: χ* ∈ {1, 1.5, 2, 3, 5} at δn0 = δt0 = 2.5 µm, figure 4b.

The run (δ0 = 2.5 µm, χ* = 1) belongs to both series and is run once per seed (series
``delta0+chistar`` in summary.csv). Every run is independent and deterministic by its seed
(the packing seed of :func:`rev.prepare`).

Usage::

    python cases/rev_study.py --out DIR [--particles 1000] [--seeds 0 1 2]
        [--axial-strain 0.05] [--jobs 2] [--records 200] [--tiny] [--force]

Outputs in DIR:

- ``runs/<name>/curve.csv`` (the :func:`rev.biaxial` table) and ``runs/<name>/run.json``
  (configuration, metrics, timings), ``<name>`` = ``d<δ0 in µm>um_chi<χ*>_s<seed>``;
- ``summary.csv``: one row per run (columns below);
- ``delta0.png``, ``chistar.png``: deviator vs axial strain, one colour per parameter
  value, the first seed bold and the other seeds thin;
- ``report.md``: per series and parameter value, mean ± sample standard deviation across
  seeds of every metric.

Metrics (computed from curve.csv, so a resumed study gives the same summary):

- ε1 = −eps_xx (axial strain, compression positive), q = sig_zz − sig_xx (deviator σ1 − σ3,
  positive in compression);
- ``peak_deviator_Pa`` = max q, ``strain_at_peak`` = ε1 at that record;
- ``fluctuation`` — the fluctuation measure of the curve around and after the peak:
  q is smoothed by a Savitzky–Golay filter (polynomial order 2) over a window of
  ``FLUCT_WINDOW`` = 0.5 % axial strain (the odd number of records closest to that, at
  least 5); the residual r = q − q_smooth is taken over the records with
  ε1 ≥ 0.5 × strain_at_peak up to the end of the test, and
  ``fluctuation`` = RMS(r) / peak_deviator [-] (``fluctuation_Pa`` = RMS(r) [Pa]). It measures the stress jumps (bond
  breakage avalanches, force-chain collapses) that a smooth curve does not have; a
  smooth hardening/softening curve gives ~0.
- ``max_drop`` = the largest drop of q between two consecutive records over the same
  range, / peak_deviator [-] (the single largest avalanche);
- ``broken_fraction`` = bonds broken at the end / bonds created (0 without bonds);
  ``damaged_fraction`` = bonds damaged (0 < D < 1) at the end / bonds created;
- ``prepare_seconds`` (0 when the prepared REV came from the cache), ``biaxial_seconds``,
  ``wall_time`` = their sum [s].

Existing directories: a non-empty DIR is refused unless ``--force`` (alias ``--resume``):
then every run whose ``curve.csv`` exists (and whose run.json has the same configuration)
is kept and skipped, the others are run, and summary/figures/report are rewritten. Each
run's files are written atomically (temporary file renamed into place, curve.csv last), so
a failed or interrupted run never destroys earlier ones.

``--tiny``: 80 spheres, δ0 ∈ {0, 2.5} µm, χ* ∈ {1, 3}, 1 seed, 1 % axial strain,
50 records — a CI-sized study (3 runs, a few seconds each).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

SIGMA3 = 20e6                 # confining stress σ3 [Pa]
INERTIAL = 1e-3               # inertial number setting the axial strain rate
FLUCT_WINDOW = 0.005          # Savitzky-Golay window for the fluctuation measure [axial strain]
FLUCT_FROM = 0.5              # fluctuation measured from FLUCT_FROM × strain_at_peak to the end
SERIES_CHI_DELTA0_UM = 2.5    # δ0 of the χ* series [µm]

FULL = dict(particles=1000, seeds=[0, 1, 2], axial_strain=0.05, records=200,
            delta0=[0.0, 1.25, 2.5, 5.0], chi_star=[1.0, 1.5, 2.0, 3.0, 5.0])
TINY = dict(particles=80, seeds=[0], axial_strain=0.01, records=50,
            delta0=[0.0, 2.5], chi_star=[1.0, 3.0])

SUMMARY_COLUMNS = (
    "name", "series", "delta0_m", "chi_star", "seed", "n_particles", "n_bonds",
    "peak_deviator_Pa", "strain_at_peak", "fluctuation", "fluctuation_Pa", "max_drop", "final_deviator_Pa",
    "broken_fraction", "damaged_fraction", "prepare_seconds", "biaxial_seconds", "wall_time",
)


# ----------------------------------------------------------------------------- arguments

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rev_study.py",
        description="REV study of the paper's figure 4: biaxial tests vs delta0 (chi* = 1) "
                    "and vs chi* (delta0 = 2.5 um).")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--particles", type=int, default=None,
                   help=f"spheres per REV (default {FULL['particles']}, tiny {TINY['particles']})")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help=f"packing seeds (default {FULL['seeds']}, tiny {TINY['seeds']})")
    p.add_argument("--axial-strain", type=float, default=None,
                   help=f"compressive axial strain to reach (default {FULL['axial_strain']}, "
                        f"tiny {TINY['axial_strain']})")
    p.add_argument("--records", type=int, default=None,
                   help=f"records along each curve (default {FULL['records']}, tiny {TINY['records']})")
    p.add_argument("--delta0", type=float, nargs="+", default=None,
                   help=f"delta_n0 = delta_t0 values of the delta0 series [um] (default {FULL['delta0']})")
    p.add_argument("--chi-star", type=float, nargs="+", default=None,
                   help=f"chi* values of the chi* series (default {FULL['chi_star']})")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--tiny", action="store_true",
                   help="CI-sized study: 80 spheres, 2 values per series, 1 seed, 1%% strain")
    p.add_argument("--force", "--resume", dest="force", action="store_true",
                   help="accept a non-empty DIR: keep and skip finished runs, run the rest")
    return p


def resolve(args) -> dict:
    """Validated study configuration from parsed arguments (raises ValueError)."""
    base = TINY if args.tiny else FULL
    cfg = {k: (getattr(args, k) if getattr(args, k) is not None else base[k])
           for k in ("particles", "seeds", "axial_strain", "records", "delta0", "chi_star")}

    def bad(name, value, valid):
        raise ValueError(f"--{name.replace('_', '-')} = {value!r} is out of range: valid is {valid}")

    if cfg["particles"] < 2:
        bad("particles", cfg["particles"], "an integer >= 2")
    if any(s < 0 for s in cfg["seeds"]) or len(set(cfg["seeds"])) != len(cfg["seeds"]):
        bad("seeds", cfg["seeds"], "distinct integers >= 0")
    if not (math.isfinite(cfg["axial_strain"]) and 0 < cfg["axial_strain"] < 0.5):
        bad("axial_strain", cfg["axial_strain"], "in (0, 0.5)")
    if cfg["records"] < 10:
        bad("records", cfg["records"], "an integer >= 10")
    if (not all(math.isfinite(v) and v >= 0 for v in cfg["delta0"])
            or len(set(cfg["delta0"])) != len(cfg["delta0"])):
        bad("delta0", cfg["delta0"], "distinct finite values >= 0 um")
    if (not all(math.isfinite(v) and v >= 1 for v in cfg["chi_star"])
            or len(set(cfg["chi_star"])) != len(cfg["chi_star"])):
        bad("chi_star", cfg["chi_star"], "distinct finite values >= 1")
    if not (isinstance(args.jobs, int) and args.jobs >= 1):
        bad("jobs", args.jobs, "an integer >= 1")
    cfg["delta0"] = sorted(cfg["delta0"])
    cfg["chi_star"] = sorted(cfg["chi_star"])
    cfg["jobs"] = args.jobs
    return cfg


# ----------------------------------------------------------------------------- the runs

def run_name(delta0_um: float, chi_star: float, seed: int) -> str:
    return f"d{delta0_um:g}um_chi{chi_star:g}_s{seed}"


def plan(cfg: dict) -> list[dict]:
    """The runs of the study, in a deterministic order, the shared run once per seed."""
    runs = {}
    for seed in cfg["seeds"]:
        points = [(d, 1.0, "delta0") for d in cfg["delta0"]]
        points += [(SERIES_CHI_DELTA0_UM, c, "chistar") for c in cfg["chi_star"]]
        for d, c, series in points:
            if d == 0:
                c = 1.0  # χ* is meaningless without bonds
            name = run_name(d, c, seed)
            if name in runs:
                if series not in runs[name]["series"]:
                    runs[name]["series"].append(series)
                continue
            runs[name] = dict(name=name, series=[series], delta0_um=d, chi_star=c, seed=seed,
                              particles=cfg["particles"], axial_strain=cfg["axial_strain"],
                              records=cfg["records"])
    return list(runs.values())


def run_config(spec: dict) -> dict:
    """What makes a run's result: compared on resume."""
    return {k: spec[k] for k in ("delta0_um", "chi_star", "seed", "particles", "axial_strain",
                                 "records")} | {"sigma3": SIGMA3, "inertial": INERTIAL}


def _atomic_json(obj, path) -> None:
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".json.tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(obj, fh, indent=2)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def execute(spec: dict, out: str) -> dict:
    """Prepare and load one REV; write runs/<name>/run.json then curve.csv (the marker)."""
    import rev

    d = spec["delta0_um"] * 1e-6
    bonds = rev.BondParams(enabled=d > 0, delta_n0=d, delta_t0=d, chi_star=spec["chi_star"])
    t0 = time.perf_counter()
    assembly = rev.prepare(rev.ParticleParams(n_particles=spec["particles"]), rev.ContactParams(),
                           bonds, sigma0=SIGMA3, seed=spec["seed"])
    t_prep = time.perf_counter() - t0
    n_bonds = int(assembly.bond_i.shape[0]) if bonds.active else 0
    table = rev.biaxial(assembly, sigma3=SIGMA3, axial_strain=spec["axial_strain"],
                        inertial=INERTIAL, n_records=spec["records"])
    run_dir = os.path.join(out, "runs", spec["name"])
    os.makedirs(run_dir, exist_ok=True)
    meta = dict(config=run_config(spec), n_bonds=n_bonds, time_step=assembly.time_step,
                steps=int(assembly.step), prepare_seconds=t_prep,
                biaxial_seconds=float(table["wall_time"]))
    meta["metrics"] = metrics(table, n_bonds)
    _atomic_json(meta, os.path.join(run_dir, "run.json"))
    rev.write_csv(table, os.path.join(run_dir, "curve.csv"))
    return meta


def _worker(job):
    spec, out = job
    try:
        return spec["name"], execute(spec, out), None
    except Exception as exc:  # a failed run is reported, never fatal to the others
        return spec["name"], None, f"{type(exc).__name__}: {exc}"


# ----------------------------------------------------------------------------- metrics

def read_curve(path) -> dict:
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = np.array([[float(v) for v in row] for row in reader])
    return {k: rows[:, i] for i, k in enumerate(header)}


def metrics(table: dict, n_bonds: int) -> dict:
    """The study's metrics of one curve (see the module docstring for definitions)."""
    from scipy.signal import savgol_filter

    eps1 = -np.asarray(table["eps_xx"], float)
    q = np.asarray(table["sig_zz"], float) - np.asarray(table["sig_xx"], float)
    k = int(np.argmax(q))
    peak = float(q[k])
    spacing = (eps1[-1] - eps1[0]) / max(len(eps1) - 1, 1)
    window = int(round(FLUCT_WINDOW / spacing)) if spacing > 0 else 5
    window = max(5, window | 1)                      # odd, >= 5
    if window > len(q):
        window = len(q) if len(q) % 2 else len(q) - 1
    smooth = savgol_filter(q, window, 2, mode="interp")
    sel = eps1 >= FLUCT_FROM * eps1[k]
    resid = (q - smooth)[sel]
    rms = float(np.sqrt(np.mean(resid ** 2)))
    fluct = rms / peak if peak > 0 else float("nan")
    drops = -np.diff(q[sel]) if sel.sum() > 1 else np.zeros(1)
    max_drop = float(max(drops.max(), 0.0) / peak) if peak > 0 else float("nan")
    broken = float(table["bonds_broken"][-1]) / n_bonds if n_bonds else 0.0
    damaged = float(table["bonds_damaged"][-1]) / n_bonds if n_bonds else 0.0
    return dict(peak_deviator_Pa=peak, strain_at_peak=float(eps1[k]), fluctuation=fluct,
                fluctuation_Pa=rms,
                max_drop=max_drop, final_deviator_Pa=float(q[-1]), broken_fraction=broken,
                damaged_fraction=damaged, fluct_window_records=window)


# ----------------------------------------------------------------------------- outputs

def summary_rows(runs: list[dict], out: str) -> list[dict]:
    rows = []
    for spec in runs:
        run_dir = os.path.join(out, "runs", spec["name"])
        curve = os.path.join(run_dir, "curve.csv")
        if not os.path.exists(curve):
            continue
        with open(os.path.join(run_dir, "run.json")) as fh:
            meta = json.load(fh)
        m = metrics(read_curve(curve), meta["n_bonds"])
        rows.append(dict(
            name=spec["name"], series="+".join(spec["series"]), delta0_m=spec["delta0_um"] * 1e-6,
            chi_star=spec["chi_star"], seed=spec["seed"], n_particles=spec["particles"],
            n_bonds=meta["n_bonds"], **{k: m[k] for k in SUMMARY_COLUMNS if k in m},
            prepare_seconds=meta["prepare_seconds"], biaxial_seconds=meta["biaxial_seconds"],
            wall_time=meta["prepare_seconds"] + meta["biaxial_seconds"]))
    return rows


def write_summary(rows: list[dict], path) -> None:
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".csv.tmp")
    with os.fdopen(fd, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(SUMMARY_COLUMNS)
        for r in rows:
            w.writerow([repr(r[c]) if isinstance(r[c], float) else r[c] for c in SUMMARY_COLUMNS])
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def _series_members(rows, series):
    return [r for r in rows if series in r["series"].split("+")]


def plot_series(rows: list[dict], out: str, series: str, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key, label, fmt = (("delta0_m", "δn0 = δt0", lambda v: f"{v * 1e6:g} µm") if series == "delta0"
                       else ("chi_star", "χ*", lambda v: f"{v:g}"))
    members = _series_members(rows, series)
    values = sorted({r[key] for r in members})
    seeds = sorted({r["seed"] for r in members})
    cmap = plt.get_cmap("viridis")
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for i, v in enumerate(values):
        color = cmap(i / max(len(values) - 1, 1) * 0.9)
        for r in sorted((r for r in members if r[key] == v), key=lambda r: r["seed"]):
            c = read_curve(os.path.join(out, "runs", r["name"], "curve.csv"))
            first = r["seed"] == seeds[0]
            ax.plot(-c["eps_xx"] * 100, (c["sig_zz"] - c["sig_xx"]) / 1e6, color=color,
                    lw=1.8 if first else 0.6, alpha=1.0 if first else 0.6,
                    label=f"{label} = {fmt(v)}" if first else None)
    fixed = "χ* = 1" if series == "delta0" else f"δn0 = δt0 = {SERIES_CHI_DELTA0_UM:g} µm"
    ax.set_title(f"biaxial, σ3 = {SIGMA3 / 1e6:g} MPa, {fixed}\n"
                 f"seed {seeds[0]} bold, seeds {', '.join(map(str, seeds[1:])) or '—'} thin",
                 fontsize=10)
    ax.set_xlabel("axial strain ε1 = −ε_xx [%]")
    ax.set_ylabel("deviator q = σ_zz − σ_xx [MPa] (compression +)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _mean_spread(values, scale=1.0, digits=2):
    v = np.asarray(values, float) * scale
    if len(v) == 1:
        return f"{v[0]:.{digits}f}"
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1):.{digits}f}"


def report_tables(rows: list[dict]) -> str:
    lines = []
    for series, key, head, fmt in (
            ("delta0", "delta0_m", "δ0 [µm] (χ* = 1)", lambda v: f"{v * 1e6:g}"),
            ("chistar", "chi_star", f"χ* (δ0 = {SERIES_CHI_DELTA0_UM:g} µm)", lambda v: f"{v:g}")):
        members = _series_members(rows, series)
        if not members:
            continue
        lines += [f"| {head} | seeds | peak q [MPa] | ε1 at peak [%] | fluctuation [%] | RMS(r) [MPa] | "
                  "max drop [%] | broken at end [%] | damaged at end [%] | wall [s] |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for v in sorted({r[key] for r in members}):
            g = [r for r in members if r[key] == v]
            col = lambda k, s=1.0, d=2: _mean_spread([r[k] for r in g], s, d)  # noqa: E731
            lines.append(
                f"| {fmt(v)} | {len(g)} | {col('peak_deviator_Pa', 1e-6, 1)} | "
                f"{col('strain_at_peak', 100)} | {col('fluctuation', 100)} | "
                f"{col('fluctuation_Pa', 1e-6)} | "
                f"{col('max_drop', 100)} | {col('broken_fraction', 100, 1)} | "
                f"{col('damaged_fraction', 100, 1)} | {col('wall_time', 1, 0)} |")
        lines.append("")
    return "\n".join(lines)


def write_report(rows, cfg, failed, path, elapsed) -> None:
    text = [
        "# REV study (paper figure 4)", "",
        f"{cfg['particles']} spheres, biaxial (εyy = 0, σ3 = {SIGMA3 / 1e6:g} MPa) to "
        f"{cfg['axial_strain'] * 100:g} % axial strain, inertial number {INERTIAL:g}, "
        f"{cfg['records']} records; seeds {cfg['seeds']}. Values are mean ± sample standard "
        "deviation across seeds.", "",
        f"Fluctuation = RMS(q − SavGol(q; order 2, window {FLUCT_WINDOW * 100:g} % strain)) over "
        f"ε1 ≥ {FLUCT_FROM:g}·ε1(peak) … end, / peak q. Max drop = largest record-to-record "
        "fall of q over the same range, / peak q.", "",
        report_tables(rows),
        f"{len(rows)} runs in the summary; this invocation took {elapsed:.0f} s.",
    ]
    if failed:
        text += ["", "FAILED runs:", ""] + [f"- {n}: {e}" for n, e in failed]
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".md.tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write("\n".join(text) + "\n")
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- driver

def study(argv=None, log=None) -> dict:
    """Run the study; returns dict(ran=[names], skipped=[names], failed=[(name, error)],
    rows=[summary rows]). Raises ValueError on bad arguments or a non-empty DIR without
    --force (before anything is written)."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    args = build_parser().parse_args(argv)
    cfg = resolve(args)
    out = args.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f"--out {out!r} exists and is not a directory")
    if os.path.isdir(out) and os.listdir(out) and not args.force:
        raise ValueError(f"--out {out!r} exists and is not empty: choose another directory, "
                         "or pass --force (alias --resume) to keep its finished runs and run "
                         "the rest")
    runs = plan(cfg)
    todo, skipped = [], []
    for spec in runs:
        run_dir = os.path.join(out, "runs", spec["name"])
        if os.path.exists(os.path.join(run_dir, "curve.csv")):
            with open(os.path.join(run_dir, "run.json")) as fh:
                old = json.load(fh)["config"]
            if old != run_config(spec):
                raise ValueError(f"{run_dir} was made with another configuration ({old}); "
                                 "use another --out")
            skipped.append(spec["name"])
        else:
            todo.append(spec)
    os.makedirs(os.path.join(out, "runs"), exist_ok=True)
    _atomic_json(dict(cfg, sigma3=SIGMA3, inertial=INERTIAL, fluct_window=FLUCT_WINDOW,
                      fluct_from=FLUCT_FROM), os.path.join(out, "study.json"))
    log(f"rev_study: {len(runs)} runs ({len(skipped)} finished, {len(todo)} to run) "
        f"with {cfg['jobs']} job(s) into {out}")
    t0 = time.perf_counter()
    ran, failed = [], []
    jobs = [(spec, out) for spec in todo]

    def done(name, meta, err):
        if err is not None:
            failed.append((name, err))
            log(f"  [{len(ran) + len(failed)}/{len(todo)}] {name}: FAILED {err}")
            return
        ran.append(name)
        m = meta["metrics"]
        log(f"  [{len(ran) + len(failed)}/{len(todo)}] {name}: peak {m['peak_deviator_Pa'] / 1e6:.1f} MPa "
            f"at {m['strain_at_peak'] * 100:.2f} %, fluctuation {m['fluctuation'] * 100:.2f} %, "
            f"broken {m['broken_fraction'] * 100:.1f} % "
            f"({meta['prepare_seconds'] + meta['biaxial_seconds']:.0f} s)")

    if cfg["jobs"] == 1 or len(jobs) <= 1:
        for job in jobs:
            done(*_worker(job))
    elif jobs:
        import multiprocessing as mp
        ctx = mp.get_context("fork")  # the workers inherit this module, however it was loaded
        with ctx.Pool(min(cfg["jobs"], len(jobs))) as pool:
            for result in pool.imap_unordered(_worker, jobs):
                done(*result)
    rows = summary_rows(runs, out)
    write_summary(rows, os.path.join(out, "summary.csv"))
    if rows:
        plot_series(rows, out, "delta0", os.path.join(out, "delta0.png"))
        plot_series(rows, out, "chistar", os.path.join(out, "chistar.png"))
    write_report(rows, cfg, failed, os.path.join(out, "report.md"), time.perf_counter() - t0)
    log(f"rev_study: wrote {out}/summary.csv, delta0.png, chistar.png, report.md "
        f"({time.perf_counter() - t0:.0f} s)")
    return dict(ran=ran, skipped=skipped, failed=failed, rows=rows)


def main(argv=None) -> int:
    try:
        result = study(argv)
    except ValueError as exc:
        print(f"rev_study.py: error: {exc}", file=sys.stderr)
        return 2
    return 1 if result["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())

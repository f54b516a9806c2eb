"""Does the response of an REV that loses its pressure depend on the loading rate?
(issue 35, item 2: a quasi-static REV at any pressure, at a bounded cost.)

    python -m cases.low_pressure --out DIR [--packings 3] [--particles 100] [--tiny]

Each packing (seeds 0 .. P-1, the default case's REV: 100 spheres, χ* = 3, prepared at
σ0 = 20 MPa) is driven by REV calls (:func:`rev.respond`, no tangent) along a dilating
plane-strain path that takes its pressure away — ``Δε_xx = −Δ``, ``Δε_yy = +3 Δ``,
``ε_zz = 0``, no shear, increments of ``--increment`` to ``--to`` — the path of a Gauss
point inside a dilating band. Four settings, all with ``capped_load = "relax"``:

- ``fast``: ``inertial_number = 1e-3``, ``max_load_steps = 1000``;
- ``capped8k``: ``inertial_number = 1e-3``, ``max_load_steps = 8000`` (only the capped
  calls differ from ``fast``: the cap's own effect);
- ``slow``: ``inertial_number = 2.5e-4``, ``max_load_steps = 4000`` (4× slower everywhere);
- ``control``: ``fast`` with the relaxation checked every 21 DEM steps instead of 20 — a
  perturbation that is not a rate: how far two runs drift apart on this path anyway.

Where the pressure is still there, the inertial number sets the rate; where it is gone,
the cap does, and the relaxation at fixed cell (to ``relax_tol``) carries the rest. The
question is whether the relaxed states are the same: per packing and pair of settings
the largest difference of the stress along the path, against the spread between packings
at the same strain. With ``capped_load = "refuse"`` (the default) and the
default ``max_load_steps`` the same path is refused where the pressure is gone (counted).

Writes ``DIR/low_pressure.csv`` (one row per call: packing, rate, strain, stress,
pressure, inertial number reached, DEM steps, capped) and ``DIR/low_pressure.md`` (the
comparison), and ``DIR/low_pressure.png``.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

RATES = {"fast": dict(inertial_number=1e-3, max_load_steps=1000),
         "capped8k": dict(inertial_number=1e-3, max_load_steps=8000),
         "slow": dict(inertial_number=2.5e-4, max_load_steps=4000),
         "control": dict(inertial_number=1e-3, max_load_steps=1000, check_every=21)}
#: (label, rate a, rate b): the cap alone (same inertial number), and the rate as a whole
PAIRS = (("cap 1000 vs 8000 (I = 1e-3)", "fast", "capped8k"),
         ("I = 1e-3, cap 1000 vs I = 2.5e-4, cap 4000", "fast", "slow"),
         ("control: check_every 20 vs 21", "fast", "control"))
COLUMNS = ("packing", "rate", "call", "eps_xx", "eps_yy", "sig_xx", "sig_yy", "sig_zz",
           "pressure", "inertial_number", "dem_steps", "capped", "status", "seconds")
SIGMA0 = 20e6


def path(increment: float, to: float) -> np.ndarray:
    """(n, 3, 3) total strains of the dilating path (relative to the prepared state)."""
    n = int(round(to / increment))
    out = np.zeros((n, 3, 3))
    t = increment * np.arange(1, n + 1)
    out[:, 0, 0] = -t
    out[:, 1, 1] = 3.0 * t
    return out


def walk(committed, strains, params, packing: int, rate: str) -> list[dict]:
    """REV calls along ``strains`` from ``committed``; one row per call."""
    from rev.point import pressure_of, respond
    from rev.status import RevStatus
    base = committed.strain()
    pressure = pressure_of(committed)
    rows = []
    for k, e in enumerate(strains):
        t0 = time.perf_counter()
        r = respond(committed, base + e, params, pressure=pressure, columns=())
        needed = _needed_steps(committed, base + e, params, pressure)
        row = dict(packing=packing, rate=rate, call=k + 1, eps_xx=float(e[0, 0]),
                   eps_yy=float(e[1, 1]), sig_xx=float(r.stress[0, 0]),
                   sig_yy=float(r.stress[1, 1]), sig_zz=float(r.stress[2, 2]),
                   pressure=float(r.pressure),
                   inertial_number=float(r.diagnostics["inertial_number"]),
                   dem_steps=int(r.diagnostics["dem_steps"]),
                   capped=int(needed > params.max_load_steps), status=r.status.name,
                   seconds=time.perf_counter() - t0)
        rows.append(row)
        if r.status != RevStatus.OK:
            break
        committed, pressure = r.trial, r.pressure
    return rows


def _needed_steps(committed, strain, params, pressure) -> int:
    from rev.point import load_steps
    return load_steps(committed, params, strain - committed.strain(), pressure)


def compare(rows: list[dict]) -> dict:
    """Per pair of rates and packing: the largest stress difference on the calls both
    completed, on the calls where the pressure was lost (p < 1 % σ0 in either) and on the
    others; against the spread between packings at the same strain (slow rate)."""
    by = {}
    for r in rows:
        if r["status"] == "OK":
            by.setdefault((r["packing"], r["rate"]), {})[r["call"]] = r
    packings = sorted({p for p, _ in by})
    out = {"packings": packings, "pairs": [], "spread": None}
    for label, ra, rb in PAIRS:
        for p in packings:
            a, b = by.get((p, ra), {}), by.get((p, rb), {})
            calls = sorted(set(a) & set(b))
            diff = {c: max(abs(a[c][k] - b[c][k]) for k in ("sig_xx", "sig_yy", "sig_zz"))
                    for c in calls}
            lost = [c for c in calls if min(a[c]["pressure"], b[c]["pressure"]) < 0.01 * SIGMA0]
            kept = [c for c in calls if c not in lost]
            out["pairs"].append(dict(
                pair=label, packing=p, calls=len(calls), lost_calls=len(lost),
                max_lost=max((diff[c] for c in lost), default=np.nan),
                max_kept=max((diff[c] for c in kept), default=np.nan),
                median_kept=float(np.median([diff[c] for c in kept])) if kept else np.nan,
                capped=f"{sum(a[c]['capped'] for c in calls)}/{sum(b[c]['capped'] for c in calls)}",
                steps=f"{sum(a[c]['dem_steps'] for c in calls)}/"
                      f"{sum(b[c]['dem_steps'] for c in calls)}",
                max_inertial=f"{max(a[c]['inertial_number'] for c in calls):.2g}/"
                             f"{max(b[c]['inertial_number'] for c in calls):.2g}"))
    common = None
    for p in packings:
        calls = set(by.get((p, "slow"), {}))
        common = calls if common is None else common & calls
    if common and len(packings) > 1:
        spread = [float(np.std([by[(p, "slow")][c][k] for p in packings], ddof=1))
                  for c in sorted(common) for k in ("sig_xx", "sig_yy", "sig_zz")]
        out["spread"] = dict(median=float(np.median(spread)), max=float(np.max(spread)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cases.low_pressure", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--packings", type=int, default=3)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--increment", type=float, default=2.5e-4)
    ap.add_argument("--to", type=float, default=0.02)
    ap.add_argument("--tiny", action="store_true", help="30 spheres, 1 packing, 6 calls")
    a = ap.parse_args(argv)
    from rev.point import RevParams, prepare_realization
    if a.tiny:
        a.particles, a.packings, a.to, a.increment = 30, 1, 0.006, 1e-3
    base = RevParams(particles=a.particles, chi_star=3.0, capped_load="relax")
    strains = path(a.increment, a.to)
    rows = []
    for k in range(a.packings):
        committed = prepare_realization(base, k, SIGMA0)
        for rate, over in RATES.items():
            rows += walk(committed, strains, replace(base, **over), k, rate)
            last = rows[-1]
            print(f"packing {k} {rate}: {last['call']} calls, p {last['pressure']:.3g} Pa, "
                  f"{sum(r['dem_steps'] for r in rows if r['packing'] == k and r['rate'] == rate)}"
                  f" DEM steps", flush=True)
        refused = walk(committed, strains, replace(base, capped_load="refuse"), k, "refuse")
        rows += refused
        print(f"packing {k} refuse (default max_load_steps): {refused[-1]['status']} "
              f"at call {refused[-1]['call']}", flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    with open(a.out / "low_pressure.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS)
        w.writeheader()
        w.writerows(rows)
    result = compare(rows)
    text = _markdown(result, rows, a)
    (a.out / "low_pressure.md").write_text(text)
    _figure(rows, a.out / "low_pressure.png")
    print(text)
    return 0


def _markdown(result, rows, a) -> str:
    lines = [f"# REVs losing their pressure under four loading settings ({a.particles} spheres, "
             f"χ* = 3, σ0 = 20 MPa; Δε_xx = −Δ, Δε_yy = +3 Δ, Δ = {a.increment:g} to "
             f"{a.to:g})", "",
             "Largest difference of a stress component between the two settings of a pair "
             "[Pa], on the calls where the pressure was lost (p < 1 % σ0 in either run) and "
             "on the others; capped calls, DEM steps and the largest inertial number reached, "
             "a/b.", "",
             "| pair | packing | calls | lost | max where lost | max elsewhere | "
             "median elsewhere | capped | DEM steps | max I |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["pairs"]:
        lines.append(f"| {r['pair']} | {r['packing']} | {r['calls']} | {r['lost_calls']} | "
                     f"{r['max_lost']:.3g} | {r['max_kept']:.3g} | {r['median_kept']:.3g} | "
                     f"{r['capped']} | {r['steps']} | {r['max_inertial']} |")
    if result["spread"]:
        lines += ["", f"Spread between packings (standard deviation of a stress component "
                      f"at one strain, slow rate): median {result['spread']['median']:.3g} Pa, "
                      f"largest {result['spread']['max']:.3g} Pa."]
    refused = [r for r in rows if r["rate"] == "refuse"]
    last = {}
    for r in refused:
        last[r["packing"]] = r
    lines += ["", "With `capped_load = \"refuse\"` and the default `max_load_steps`: " +
              ", ".join(f"packing {p} {r['status']} at call {r['call']}"
                        for p, r in sorted(last.items())) + "."]
    lines += ["", f"Command: `python -m cases.low_pressure --out DIR --packings {a.packings} "
                  f"--particles {a.particles} --increment {a.increment:g} --to {a.to:g}`"]
    return "\n".join(lines) + "\n"


def _figure(rows, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for r_name, style in (("fast", "-"), ("capped8k", ":"), ("slow", "--"), ("control", "-.")):
        for p in sorted({r["packing"] for r in rows}):
            mine = [r for r in rows if r["packing"] == p and r["rate"] == r_name
                    and r["status"] == "OK"]
            e = [100 * r["eps_yy"] for r in mine]
            axes[0].plot(e, [r["pressure"] / 1e6 for r in mine], style, color=f"C{p}",
                         label=f"packing {p}, {r_name}")
            axes[1].semilogy(e, [max(r["inertial_number"], 1e-8) for r in mine], style,
                             color=f"C{p}")
    axes[0].set_xlabel("ε_yy [%] (ε_xx = −ε_yy/3)")
    axes[0].set_ylabel("mean pressure [MPa]")
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel("ε_yy [%]")
    axes[1].set_ylabel("inertial number reached [-]")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())

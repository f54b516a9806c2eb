"""The χ* REV study's outputs (cases/chi_rev.py): revs.csv, jumps.csv, summary.csv,
tests.csv, summary.md, commands.md and the figures (by_chi_<measure>.png, curves.png,
jump_sizes.png) of an output folder (:func:`write_outputs`)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cases.chi.outputs import invocation_lines
from cases.chi.rev_measures import LABELS, MEASURES, ROW_COLUMNS
from cases.chi.rev_walk import atomic_write, csv_text, read_csv
from cases.chi.stats import TEST_COLUMNS, compare, t_interval

JUMP_COLUMNS = ("name", "particles", "chi_star", "seed", "window", "strain",
                "strain_over_peak", "size", "increments")


def summarize(rows: list[dict]) -> list[dict]:
    """One row per (N, χ*): REVs, seeds, every measure's mean over the seeds with its
    95 % t-interval (``<m>``, ``<m>_ci_low``, ``<m>_ci_high``; NaN seeds left out)."""
    out = []
    for n in sorted({r["particles"] for r in rows}):
        for chi in sorted({r["chi_star"] for r in rows if r["particles"] == n}):
            g = sorted((r for r in rows if r["particles"] == n and r["chi_star"] == chi),
                       key=lambda r: r["seed"])
            row = dict(particles=n, chi_star=chi, delta0=g[0]["delta0"], revs=len(g),
                       seeds=" ".join(str(r["seed"]) for r in g),
                       past_covered=sum(bool(r["past_covered"]) for r in g))
            for m, _ in MEASURES:
                row[m], row[f"{m}_ci_low"], row[f"{m}_ci_high"] = t_interval(
                    [float(r[m]) for r in g])
            out.append(row)
    return out


def tests(rows: list[dict]) -> list[dict]:
    """χ* = 1 against each χ* > 1 per N (:func:`cases.chi.stats.compare`: paired by
    seed, Welch beside it)."""
    out = []
    for n in sorted({r["particles"] for r in rows}):
        for t in compare([r for r in rows if r["particles"] == n], 1.0, MEASURES):
            out.append(dict(particles=n, **t))
    return out


def _g(v, fmt=".3g") -> str:
    return "nan" if isinstance(v, float) and math.isnan(v) else format(v, fmt)


def _ci(s, m, scale=1.0):
    return (f"{_g(s[m] * scale)} [{_g(s[m + '_ci_low'] * scale)}, "
            f"{_g(s[m + '_ci_high'] * scale)}]")


def report(rows, summary, tested, settings: dict) -> str:
    lines = ["# χ* REV study: stress jumps, path stiffness and noise near and past the peak",
             "", f"σ3 = {settings['sigma3'] / 1e6:g} MPa; walk increments "
             f"{settings['increment']:g} to {100 * settings['strain']:g} %; jump threshold "
             f"max({settings['jump_k']:g} × increment noise, {settings['jump_min']:g} σ3); "
             f"big jump > {settings['big'] / 1e3:g} kPa (the FE² Newton's stress_tol, "
             f"{settings['big'] / settings['sigma3']:.2g} σ3). Means over the seeds with "
             "their 95 % t-intervals.", ""]
    names = [m for m, _ in MEASURES]
    groups = (names[:3], names[3:12], names[12:])  # peak; jumps; path stiffness, noise
    for n in sorted({s["particles"] for s in summary}):
        lines += [f"## N = {n}", ""]
        for head in groups:
            lines += ["| χ* | δ0 [µm] | REVs | past window covered | "
                      + " | ".join(LABELS[m][0] for m in head) + " |",
                      "|" + "---|" * (4 + len(head))]
            for s in (s for s in summary if s["particles"] == n):
                cells = [_ci(s, m, LABELS[m][1] or 1.0) for m in head]
                lines.append(f"| {s['chi_star']:g} | {s['delta0'] * 1e6:g} | {s['revs']} | "
                             f"{s['past_covered']} of {s['revs']} | " + " | ".join(cells)
                             + " |")
            lines.append("")
    lines += ["## χ* = 1 against each χ* > 1 (paired by seed; Welch beside)", "",
              "| N | χ* | measure | pairs | mean (χ* = 1) | mean (χ*) | difference or ratio "
              "[95 % CI] | p (paired t) | p (Welch) |", "|" + "---|" * 9]
    for t in tested:
        eff = (f"×{_g(t['ratio'])} [{_g(t['ratio_ci_low'])}, {_g(t['ratio_ci_high'])}]"
               if t["kind"] == "cost" else
               f"{_g(t['difference'])} [{_g(t['difference_ci_low'])}, "
               f"{_g(t['difference_ci_high'])}]")
        lines.append(f"| {t['particles']} | {t['chi_star']:g} | {t['measure']} | "
                     f"{t['pairs']} | {_g(t['reference_mean'])} | {_g(t['mean'])} | {eff} | "
                     f"{_g(t['p_paired'], '.2g')} | {_g(t['p_welch'], '.2g')} |")
    short = [r["name"] for r in rows if not r["past_covered"]]
    lines += ["", "## Per REV", "", "| REV | peak / σ3 at [%] | reached [%] | jumps near / "
              "past | big past | largest past / σ3 | k_t > 0 > k_s past | walk [s] |",
              "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['name']} | {r['peak_s1']:.2f} at {100 * r['peak_strain']:.2f} | "
                     f"{100 * r['reached']:.2f} | {r['near_jumps']} / {r['past_jumps']} | "
                     f"{r['past_big']} | "
                     f"{_g(r['past_size_max'])} | {_g(r['blind_fraction'], '.2f')} | "
                     f"{_g(r['walk_seconds'], '.1f')} |")
    if short:
        lines += ["", f"**Path too short** (ends before 2 × its peak strain, or at its peak; "
                  f"the past window is truncated): {', '.join(short)}"]
    return "\n".join(lines) + "\n"


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> None:
    """The figure into ``path`` atomically (a temporary file renamed into place)."""
    import os
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=100)
    os.replace(tmp, path)
    _pyplot().close(fig)


def by_chi_figure(rows, summary, m: str, path: Path) -> None:
    """Measure ``m`` against χ*, one panel per N: every seed a dot, the mean with its
    95 % interval."""
    plt = _pyplot()
    ns = sorted({s["particles"] for s in summary})
    label, scale = LABELS[m]
    scale = scale or 1.0
    fig, axes = plt.subplots(1, len(ns), figsize=(max(6.0, 4.2 * len(ns)), 3.8),
                             squeeze=False)
    for ax, n in zip(axes[0], ns):
        chis = [s["chi_star"] for s in summary if s["particles"] == n]
        for s in (s for s in summary if s["particles"] == n):
            x = s["chi_star"]
            ys = [float(r[m]) * scale for r in rows if r["particles"] == n and r["chi_star"] == x]
            ax.plot([x] * len(ys), ys, "o", mfc="none", color="0.5", ms=5, zorder=2)
            y, lo, hi = (s[m] * scale, s[f"{m}_ci_low"] * scale, s[f"{m}_ci_high"] * scale)
            if not (math.isnan(lo) or math.isnan(hi)):
                ax.errorbar([x], [y], yerr=[[y - lo], [hi - y]], fmt="s", color="C0",
                            capsize=5, ms=6, zorder=3)
            elif not math.isnan(y):
                ax.plot([x], [y], "s", color="C0", ms=6)
        ax.set_xscale("log")
        ax.set_xticks(chis)
        ax.set_xticklabels([f"{c:g}" for c in chis])
        ax.xaxis.set_minor_formatter(plt.NullFormatter())
        ax.set_xlim(min(chis) / 1.4, max(chis) * 1.4)
        ax.set_xlabel("χ*")
        ax.set_title(f"N = {n}", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(label, fontsize=9)
    fig.suptitle(f"{label}\nseeds (circles); mean with its 95 % t-interval (squares)",
                 fontsize=9)
    fig.tight_layout()
    _save(fig, path)


def curves_figure(rows, out: Path, sigma3: float) -> None:
    plt = _pyplot()
    ns = sorted({r["particles"] for r in rows})
    chis = sorted({r["chi_star"] for r in rows})
    colours = {c: f"C{i}" for i, c in enumerate(chis)}
    fig, axes = plt.subplots(1, len(ns), figsize=(5 * len(ns), 4), squeeze=False)
    for ax, n in zip(axes[0], ns):
        for r in (r for r in rows if r["particles"] == n):
            rec = read_csv(out / "revs" / r["name"] / "records.csv")
            ax.plot([-100 * x["exx"] for x in rec], [x["s1"] / sigma3 for x in rec], lw=0.8,
                    color=colours[r["chi_star"]], label=f"χ* = {r['chi_star']:g}"
                    if r["seed"] == min(q["seed"] for q in rows) else None)
        ax.set_title(f"N = {n}", fontsize=10)
        ax.set_xlabel("axial strain −εxx [%]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("axial stress / σ3 (σyy = −σ3, εzz = 0)")
    fig.tight_layout()
    _save(fig, out / "curves.png")


def sizes_figure(jumps, rows, out: Path) -> None:
    """Per N and window: the number of jumps per unit strain larger than s against s
    (all seeds of a χ* pooled: their jumps over the sum of their windows' strain)."""
    plt = _pyplot()
    ns = sorted({r["particles"] for r in rows})
    chis = sorted({r["chi_star"] for r in rows})
    fig, axes = plt.subplots(2, len(ns), figsize=(4.5 * len(ns), 7), squeeze=False)
    for j, n in enumerate(ns):
        for i, window in enumerate(("near", "past")):
            ax = axes[i][j]
            for c, chi in enumerate(chis):
                g = [r for r in rows if r["particles"] == n and r["chi_star"] == chi]
                width = sum(max(r[f"{window}_width"], 0.0) for r in g)
                s = np.sort([q["size"] for q in jumps if q["particles"] == n
                             and q["chi_star"] == chi and q["window"] == window])[::-1]
                if s.size and width > 0:
                    ax.step(s, np.arange(1, s.size + 1) / width, where="post", color=f"C{c}",
                            marker=".", ms=4, label=f"χ* = {chi:g}")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"N = {n}, {window} the peak", fontsize=10)
            ax.set_xlabel("jump size s / σ3")
            ax.grid(alpha=0.3, which="both")
            if j == 0:
                ax.set_ylabel("jumps larger than s per unit strain")
            ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, out / "jump_sizes.png")


def commands_text(out: Path, argv: list[str]) -> str:
    """commands.md: every invocation that wrote into ``out`` (those already in the file
    kept, this one added)."""
    lines = invocation_lines(out, "cases.chi_rev", argv)
    return ("# The commands of this output\n\nInvocations that wrote into this folder, in "
            "order (from the repository root; `revs/<REV>/rev.json` holds each REV's every "
            "parameter):\n\n" + "\n".join(lines) + "\n")


def write_outputs(out: Path, rows: list[dict], jumps: list[dict], argv: list[str],
                  settings: dict) -> dict:
    summary = summarize(rows)
    tested = tests(rows)
    atomic_write(out / "revs.csv", csv_text(rows, ROW_COLUMNS))
    atomic_write(out / "jumps.csv", csv_text(jumps, JUMP_COLUMNS))
    cols = ["particles", "chi_star", "delta0", "revs", "seeds", "past_covered"]
    for m, _ in MEASURES:
        cols += [m, f"{m}_ci_low", f"{m}_ci_high"]
    atomic_write(out / "summary.csv", csv_text(summary, cols))
    atomic_write(out / "tests.csv", csv_text(tested, ("particles",) + TEST_COLUMNS))
    text = report(rows, summary, tested, settings)
    atomic_write(out / "summary.md", text)
    figures = []
    for m, _ in MEASURES:
        by_chi_figure(rows, summary, m, out / f"by_chi_{m}.png")
        figures.append(f"by_chi_{m}.png")
    curves_figure(rows, out, settings["sigma3"])
    sizes_figure(jumps, rows, out)
    atomic_write(out / "commands.md", commands_text(out, argv))
    return dict(summary=summary, tests=tested, text=text,
                figures=figures + ["curves.png", "jump_sizes.png"])

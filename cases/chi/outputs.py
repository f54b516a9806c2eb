"""The χ* study's outputs: runs.csv, summary.csv, tests.csv, summary.md, the figures
(by_chi.png, reaction.png) and commands.md of an output folder (:func:`write_outputs`)."""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path

from cases.chi.design import HERE, StudyError
from cases.chi.stats import (RUN_COLUMNS, SUMMARY_COLUMNS, TEST_COLUMNS, read_rows, compare,
                             run_measures, summarize)


def write_csv(path: Path, rows: list[dict], columns) -> None:
    """``rows`` as CSV under ``columns`` (other keys ignored), floats to 6 significant
    digits."""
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
        steps = read_rows(out / "runs" / r["name"] / "steps.csv")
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


def repository_root(path: Path) -> Path | None:
    """The nearest folder above ``path`` (or itself) holding a ``.git`` (a checkout or a
    worktree), None if there is none."""
    for d in (path, *path.parents):
        if (d / ".git").exists():
            return d
    return None


def shown_path(arg: str) -> str:
    """``arg`` as commands.md shows it: relative to the checkout it lies in (this code's,
    or, when the study runs from another worktree, the one the path is in), so that the
    command reads the same from any clone; unchanged when it lies in no checkout."""
    path = Path(arg).resolve()
    for root in (HERE.parent, repository_root(path)):
        if root is not None:
            try:
                return str(path.relative_to(root))
            except ValueError:
                pass
    return arg


def invocation_lines(out: Path, module: str, argv: list[str]) -> list[str]:
    """The ``python -m <module> ...`` lines of ``out/commands.md`` (every invocation that
    wrote into ``out``, in order), with this one (``argv``, paths shown by
    :func:`shown_path`) added unless it is there already."""
    shown = [shown_path(a) if os.sep in a else a for a in argv]
    prefix = f"    python -m {module}"
    line = f"{prefix} " + " ".join(shown)
    old = []
    if (out / "commands.md").is_file():
        old = [x for x in (out / "commands.md").read_text().splitlines()
               if x.startswith(prefix)]
    return old + ([line] if line not in old else [])


def commands_text(out: Path, runs: list[dict], argv: list[str]) -> str:
    """commands.md: every invocation that wrote into ``out`` (kept from the file as it
    was, this one added), and one command per run."""
    lines = invocation_lines(out, "cases.chi_stats", argv)
    return ("# The commands of this output\n\nInvocations that wrote into this folder, in "
            "order (from the repository root; each run's first launch is in "
            "`logs/<run>.log`):\n\n" + "\n".join(lines) + "\n\n"
            "Each run alone (`runs/<name>/case.toml` holds its every parameter):\n\n"
            + "".join(f"    fe2dem run runs/{r['name']}/case.toml --out DIR\n" for r in runs)
            + "\n(the same bits on any number of ranks: prefix `mpiexec -n 2`).\n")


def write_outputs(out: Path, runs: list[dict], argv: list[str], partial: bool = False,
                  note: str = "") -> dict:
    """The tables, figures and commands of the finished runs (with ``partial``, also of
    the unfinished ones that have committed a step past their peak, as status
    ``partial``: their figures are over the part they have run). ``note``: a caveat of
    the design (:func:`cases.chi.design.independence_note`), written under the tables."""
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
    write_csv(out / "runs.csv", rows, RUN_COLUMNS)
    write_csv(out / "summary.csv", summary, SUMMARY_COLUMNS)
    write_csv(out / "tests.csv", tests, TEST_COLUMNS)
    text = report(rows, summary, tests) + (f"\n**Note:** {note}\n" if note else "")
    (out / "summary.md").write_text(text)
    figs = figures(rows, summary, out)
    (out / "commands.md").write_text(commands_text(out, runs, argv))
    return dict(rows=rows, summary=summary, tests=tests, figures=figs, text=text)

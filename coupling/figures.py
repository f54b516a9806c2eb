"""The figures of a run, and of several runs side by side, read from their run folders.

A run folder is read by :func:`coupling.run_records.read_run` into a
:class:`~coupling.run_records.Run` (only the columns the figures draw).
Each figure is built by a function that returns the matplotlib ``Figure`` (nothing
saved), so that what a reader sees — titles, axis labels, plotted data — can be checked:

- :func:`reaction_figure`: −top reaction [MN/m] vs −axial strain [%], steps accepted
  without converging ringed, the peak (the largest −reaction that a later step falls
  below, :func:`peak_index`) starred with its value;
- :func:`iterations_figure`: Newton iterations per step (integer step ticks), the
  committed attempt's and, stacked on it and drawn distinctly, those spent by refused
  (cut) attempts, including the attempts of a last step that was never committed; steps
  committed without converging drawn apart (orange for one run, hatched in the run's
  colour for several); the caption (:func:`iterations_caption`) counts the steps by how
  they were committed, each kind by its own words (converged; accepted at a measured
  floor, carried, regularised, certified: never "below rtol", which they are not);
- :func:`residuals_figure`: the relative residual of every Newton iterate along the run
  (``newton.csv``), iterates of refused attempts marked ×, the committed iterate of a
  step accepted without converging ringed, step boundaries drawn, and the case's
  ``rtol`` and (for a strategy that accepts) ``accept_cap`` as horizontal lines.

Every title names the run (the case's name, and the folder when it differs) and its key
parameters (:func:`coupling.run_records.case_parameters`: material kind, χ* and spheres
per REV for ``rev``, σ3, mesh, strategy). ``fe2dem run`` writes :data:`RUN_FIGURES` of its own folder
(:func:`write_figures`); ``fe2dem compare`` overlays runs (:func:`write_comparison`,
:mod:`coupling.compare`). Legends sit below the axes at a readable size (8 pt) and the
figure grows to hold them. A run of more than :data:`DENSE_STEPS` steps gets no patch, label
or boundary line per step (each kind is one path), so that its figures take seconds, not
minutes (``compare`` of 200 000 steps: 125 s before).
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from coupling.run_records import Records, Run, read_run

__all__ = ["reaction_figure", "iterations_figure", "iterations_caption", "peak_index",
           "residuals_figure", "write_figures", "write_comparison", "RUN_FIGURES",
           "COMPARE_FIGURES", "COMMITTED_WORDS"]

RUN_FIGURES = ("reaction.png", "iterations.png", "residuals.png")
COMPARE_FIGURES = ("reaction.png", "iterations.png", "residuals.png")
REFUSED = "refused (cut) attempts"
#: how a step committed without converging was committed, in the captions' words
COMMITTED_WORDS = {
    "ACCEPTED_AT_FLOOR": "accepted at a measured residual floor",
    "ACCEPTED_CARRIED": "accepted under the cap, their out-of-balance carried on",
    "ACCEPTED_REGULARIZED": "accepted on the viscous-regularised residual",
    "ACCEPTED_CERTIFIED": "certified (a located jump explains the residual)",
}
LEGEND_POINTS = 8  # font size of legends and captions
#: above this many steps a run's iterations are drawn as step outlines, not as bars (a
#: bar would be narrower than about two pixels), and its step boundaries are not drawn
DENSE_STEPS = 300
ACCEPTED_LABEL = "accepted, not converged (the committed attempt or iterate)"


def _title(runs: list[Run], what: str) -> str:
    if len(runs) == 1:
        return f"{runs[0].name} — {what}\n{runs[0].parameters}"
    return f"{len(runs)} runs — {what}"


def _accepted(steps: Records) -> np.ndarray:
    """Per step record: committed without converging (an ``ACCEPTED_*`` reason)."""
    return np.array([w.startswith("ACCEPTED") for w in steps.words("reason")], bool)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _legend(ax, extra=()):
    """Lay the figure out, its legend below the axes where it hides no data and no
    label: the figure grows by the legend's height (:data:`LEGEND_POINTS` per entry) and
    by the title's lines, the axes keep the rest. Fixed margins [in] (not
    ``tight_layout``, nor ``bbox_inches="tight"``: each costs another rendering, and a run
    draws its figures at every end). ``extra``: (handle, label) pairs of proxy artists
    added to the plotted ones."""
    fig = ax.figure
    handles, labels = ax.get_legend_handles_labels()
    handles, labels = handles + [h for h, _ in extra], labels + [t for _, t in extra]
    width, height = fig.get_size_inches()
    chars = int(width * 72 / (0.62 * LEGEND_POINTS)) - 8  # what a line of the legend holds
    labels = [textwrap.fill(t, chars, subsequent_indent="  ") for t in labels]
    lines = sum(t.count("\n") + 1 for t in labels)
    title = (ax.get_title().count("\n") + 1) * 1.25 * LEGEND_POINTS / 72 + 0.15
    legend = (lines * 1.25 * LEGEND_POINTS + len(labels) * 0.5 * LEGEND_POINTS + 6) / 72 \
        if handles else 0.0
    bottom = legend + 0.6  # the tick labels and the axis label
    total = height + legend + title - 0.4
    fig.set_figheight(total)
    fig.subplots_adjust(left=0.95 / width, right=1 - 0.2 / width, bottom=bottom / total,
                        top=1 - title / total)
    if handles:
        fig.legend(handles, labels, fontsize=LEGEND_POINTS, loc="lower left",
                   bbox_to_anchor=(0.01, 0.0), frameon=False)


def peak_index(run: Run) -> int | None:
    """The row of ``run.steps`` with the largest −top reaction, if a later step falls
    below it (a peak that the run went past); None when the largest is the last step
    (no peak reached yet)."""
    reaction = -run.steps.numbers("top_reaction")
    if reaction.size < 2:
        return None
    k = int(np.argmax(reaction))
    return k if k < reaction.size - 1 and reaction[k + 1:].min() < reaction[k] else None


def reaction_figure(runs: list[Run]):
    """−top reaction [MN/m] vs −axial strain [%] of every run (one line each, labelled
    with :attr:`Run.label` when several); steps accepted without converging ringed; the
    peak (:func:`peak_index`) starred, its value and strain in the legend."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4) if len(runs) > 1 else (6, 4))
    for run in runs:
        strain = -100.0 * run.steps.numbers("axial_strain")
        reaction = -1e-6 * run.steps.numbers("top_reaction")
        line, = ax.plot(strain, reaction, "o-", ms=3,
                        label=run.label if len(runs) > 1 else None)
        accepted = _accepted(run.steps)
        if accepted.any():
            ax.plot(strain[accepted], reaction[accepted], "o", ms=7, mfc="none",
                    color="tab:orange" if len(runs) == 1 else line.get_color(),
                    label="accepted without converging" if run is runs[0] else None)
        k = peak_index(run)
        if k is not None:
            ax.plot(strain[k], reaction[k], "*", ms=12, color=line.get_color(), mec="black",
                    mew=0.5, zorder=5,
                    label=f"peak {reaction[k]:.4g} MN/m at {strain[k]:.3g} %"
                    + (f" ({run.name})" if len(runs) > 1 else ""))
    ax.set_xlabel("−axial strain [%]")
    ax.set_ylabel("−top reaction [MN/m]")
    ax.set_title(_title(runs, "reaction vs axial strain"), fontsize=8)
    ax.grid(alpha=0.3)
    _legend(ax)
    return fig


def iteration_counts(run: Run) -> dict:
    """Per step (1, 2, ...): the committed attempt's Newton iterations, those of the
    refused attempts, and the number of refused attempts (from ``attempts.csv``; without
    it, from ``steps.csv``, which does not count the refused attempts' iterations). A
    step that was attempted but never committed (the run stopped there) has 0 committed
    iterations and ``committed`` False."""
    steps = run.steps[1:]
    n = len(steps)
    attempts = run.attempts
    if len(attempts):
        n = max(n, int(attempts.numbers("step").max()))
    counts = {"step": np.arange(1, n + 1), "committed_iterations": np.zeros(n),
              "refused_iterations": np.zeros(n), "refused_attempts": np.zeros(n, int),
              "accepted": np.zeros(n, bool), "committed": np.zeros(n, bool)}
    i = steps.numbers("step").astype(int) - 1
    counts["committed"][i] = True
    counts["accepted"][i] = _accepted(steps)
    counts["committed_iterations"][i] = steps.numbers("iterations")
    counts["refused_attempts"][i] = steps.numbers("cuts").astype(int)
    if len(attempts):
        i = attempts.numbers("step").astype(int) - 1
        iterations = attempts.numbers("iterations")
        committed = attempts.words("committed") == "True"
        counts["refused_attempts"][:] = 0
        counts["committed_iterations"][i[committed]] = iterations[committed]
        np.add.at(counts["refused_iterations"], i[~committed], iterations[~committed])
        np.add.at(counts["refused_attempts"], i[~committed], 1)
    return counts


def iterations_caption(run: Run) -> str:
    """The books of a run in words, from its records: refused attempts and their
    iterations; the committed steps by how they were committed — converged, then each
    ACCEPTED_* reason in its own words (:data:`COMMITTED_WORDS`) with the largest
    relative and stress-equivalent residual [Pa] among those steps; and a last step
    that was attempted but never committed (the run stopped there)."""
    c = iteration_counts(run)
    lines = [f"{int(c['refused_attempts'].sum())} refused attempts "
             f"({int(c['refused_iterations'].sum())} iterations)"]
    steps = run.steps[1:]
    reasons = steps.words("reason")
    converged = sum(w.startswith("CONVERGED") for w in reasons)
    books = f"{converged} of {len(steps)} steps converged"
    relative, stress = steps.numbers("relative_residual"), steps.numbers("stress_residual")
    for reason in sorted(set(reasons[_accepted(steps)])):
        rows = reasons == reason
        words = COMMITTED_WORDS.get(reason, reason)
        worst = relative[rows].max()
        known = stress[rows & steps.is_number("stress_residual")]
        books += f"\n{rows.sum()} {words}, not converged:\nlargest relative residual " \
                 f"{worst:.2e}" + (f", {known.max():.3g} Pa" if known.size else "")
    lines.append(books)
    never = c["step"][~c["committed"]]
    if never.size:
        lines.append(f"step {never[-1]} attempted, never committed (the run stopped there)")
    return "\n".join(lines)


def iterations_figure(runs: list[Run]):
    """Newton iterations per step (integer step ticks): the committed attempt's as a
    solid bar — for one run orange when the step was committed without converging, for
    several hatched (``..``) in the run's colour — the refused attempts' stacked on it,
    hatched and red-edged, with the number of refused attempts above (``×n``); nothing is
    drawn for a step without cuts. One run's title carries :func:`iterations_caption`.
    Where a run has more than :data:`DENSE_STEPS` steps (a bar would be narrower than
    about two pixels) the bars are vertical lines that colour what the bars would, at the
    figure's resolution (:func:`_iterations_lines`), without the ``×n`` labels (the
    caption counts them)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4) if len(runs) > 1 else (6, 4))
    width = 0.8 / len(runs)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    counts = [iteration_counts(run) for run in runs]
    most = max(c["step"].size for c in counts)
    dense = most > DENSE_STEPS
    per_column = -(-most // DENSE_COLUMNS)  # steps per column of a dense figure
    refused_labelled = False
    any_accepted = False
    for k, (run, c) in enumerate(zip(runs, counts)):
        color = colors[k % len(colors)]
        if dense:
            any_accepted |= _iterations_lines(ax, run, c, color, len(runs),
                                              None if refused_labelled else REFUSED,
                                              per_column)
            refused_labelled |= bool((c["refused_attempts"] > 0).any())
            continue
        x = c["step"] + (k - (len(runs) - 1) / 2) * width
        if len(runs) == 1:
            face = ["tab:orange" if a else "tab:blue" for a in c["accepted"]]
            label = "committed attempt (orange: accepted, not converged)"
            ax.bar(x, c["committed_iterations"], width, color=face, label=label)
        else:
            bars = ax.bar(x, c["committed_iterations"], width, color=color, label=run.label)
            for bar, accepted in zip(bars, c["accepted"]):
                if accepted:
                    bar.set_hatch("..")
                    bar.set_edgecolor("black")
                    any_accepted = True
        cut = c["refused_attempts"] > 0
        if cut.any():
            ax.bar(x[cut], c["refused_iterations"][cut], width,
                   bottom=c["committed_iterations"][cut], color="white",
                   edgecolor="tab:red", hatch="///", linewidth=0.8,
                   label=None if refused_labelled else REFUSED)
            refused_labelled = True
            for xi, top, n in zip(x[cut], (c["committed_iterations"] + c["refused_iterations"])[cut],
                                  c["refused_attempts"][cut]):
                ax.annotate(f"×{n}", (xi, top), ha="center", va="bottom", fontsize=6,
                            color="tab:red")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True, nbins=6 if dense else 10))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("step")
    ax.set_ylabel("Newton iterations")
    title = _title(runs, "Newton iterations per step")
    if len(runs) == 1:
        title += "\n" + iterations_caption(runs[0])
    ax.set_title(title, fontsize=LEGEND_POINTS)
    proxy = Line2D([], [], marker="o", mfc="none", ls="none", color="black") if dense \
        else Patch(facecolor="white", edgecolor="black", hatch="..")
    _legend(ax, [(proxy, ACCEPTED_LABEL)] if any_accepted else ())
    return fig


#: a dense run's steps are gathered into at most this many columns of the iterations
#: figure (each under half a pixel wide), where a column draws the union of its steps' bars
DENSE_COLUMNS = 2048


def _uprights(step, low, high, per_column: int):
    """(xs, ys) of one Line2D path (NaN between segments) that covers, per column of
    ``per_column`` consecutive steps, exactly the union of the intervals low..high of its
    steps, drawn at the column's middle: what the steps' own bars would colour, at the
    resolution of the figure (a column is under half a pixel wide)."""
    low, high = np.broadcast_to(np.asarray(low, float), np.shape(step)), np.asarray(high, float)
    column = (np.asarray(step) - 1) // per_column
    order = np.lexsort((low, column))
    column, low, high = column[order], low[order], high[order]
    new_column = np.r_[True, column[1:] != column[:-1]]
    # the highest top so far within the column (columns apart by more than any top)
    offset = column * (float(np.abs(high).max(initial=0) + np.abs(low).max(initial=0)) * 2 + 1)
    reach = np.maximum.accumulate(high + offset) - offset
    start = new_column | (low > np.r_[-np.inf, reach[:-1]])  # a gap: a new interval
    first = np.flatnonzero(start)
    tops = np.maximum.reduceat(high, first)
    x = (column[first] + 0.5) * per_column + 0.5
    xs = np.column_stack([x, x, np.full(x.size, np.nan)]).ravel()
    ys = np.column_stack([low[first], tops, np.full(x.size, np.nan)]).ravel()
    return xs, ys


def _iterations_lines(ax, run: Run, c: dict, color, n_runs: int, refused_label,
                      per_column: int) -> bool:
    """:func:`iterations_figure` of a dense run: vertical lines of the committed attempt's
    iterations, orange where a step was committed without converging (one run; for
    several the run's colour, ringed at its top), and of the refused attempts' in red
    stacked on them, each kind one Line2D path of :func:`_uprights` (what the bars would
    colour: a patch per bar, or a segment per step, costs minutes at 10⁵ steps). True if
    a step of several runs' was committed without converging (the legend then says what
    the ring is)."""
    step, committed = c["step"], c["committed_iterations"]
    accepted = c["accepted"]
    one = n_runs == 1
    ax.plot(*_uprights(step, 0, committed, per_column), lw=0.5,
            color="tab:blue" if one else color,
            label="committed attempt (orange: accepted, not converged)" if one else run.label)
    if accepted.any():
        if one:
            ax.plot(*_uprights(step[accepted], 0, committed[accepted], per_column),
                    color="tab:orange", lw=0.5)
        else:
            ax.plot(step[accepted], committed[accepted], "o", ms=4, mfc="none", color=color,
                    ls="none")
    cut = c["refused_attempts"] > 0
    if cut.any():
        ax.plot(*_uprights(step[cut], committed[cut],
                           committed[cut] + c["refused_iterations"][cut], per_column),
                color="tab:red", lw=0.5, label=refused_label)
    return not one and bool(accepted.any())


def residual_history(run: Run) -> dict:
    """Every Newton iterate of ``newton.csv`` in order: ``iterate`` (0, 1, ...),
    ``relative_residual``, ``refused`` (the iterate belongs to an attempt that was not
    committed, by ``attempts.csv``), ``step``, ``boundaries`` (the iterates where a step
    begins) and ``accepted`` (per step committed without converging: the iterate index of
    its committed attempt's last row and the relative residual of the state committed,
    from ``steps.csv``)."""
    rows = run.newton.where(run.newton.is_number("relative_residual"))
    step = rows.numbers("step").astype(int)
    attempt = rows.numbers("attempt").astype(int)
    if len(run.attempts):
        done = run.attempts.words("committed") == "True"
        a_step = run.attempts.numbers("step").astype(int)[done]
        a_attempt = run.attempts.numbers("attempt").astype(int)[done]
        span = int(max(attempt.max(initial=0), a_attempt.max(initial=0))) + 1
        refused = ~np.isin(step * span + attempt, a_step * span + a_attempt)
    else:
        refused = np.zeros(step.size, bool)
    boundaries = np.flatnonzero(np.r_[True, step[1:] != step[:-1]]) if step.size \
        else np.zeros(0, int)
    steps = run.steps[1:]
    mark = _accepted(steps)
    accepted_steps = steps.numbers("step")[mark].astype(int)
    ours = np.flatnonzero(~refused & np.isin(step, accepted_steps))
    last = dict(zip(step[ours].tolist(), ours.tolist()))  # its committed attempt's last row
    accepted = [(last[s], r) for s, r in zip(accepted_steps.tolist(),
                                             steps.numbers("relative_residual")[mark].tolist())
                if s in last]
    return {"iterate": np.arange(step.size),
            "relative_residual": rows.numbers("relative_residual"),
            "refused": refused, "step": step, "boundaries": boundaries, "accepted": accepted}


def tolerances(run: Run) -> dict:
    """{label: value} of the relative tolerances of a run's case: ``rtol`` ([newton],
    converged below it) and, for a strategy that commits unconverged steps (any but
    strict), ``accept_cap`` ([steps], nothing is accepted above it); {} without a case."""
    newton = run.case.get("newton") if isinstance(run.case.get("newton"), dict) else {}
    steps = run.case.get("steps") if isinstance(run.case.get("steps"), dict) else {}
    found = {}
    if isinstance(newton.get("rtol"), (int, float)) and newton["rtol"] > 0:
        found["rtol"] = float(newton["rtol"])
    if steps.get("strategy", "strict") != "strict" and \
            isinstance(steps.get("accept_cap"), (int, float)) and steps["accept_cap"] > 0:
        found["accept_cap"] = float(steps["accept_cap"])
    return found


def residuals_figure(runs: list[Run]):
    """The relative residual ‖R‖/‖R_ref‖ of every Newton iterate along each run (log
    scale): iterates of refused attempts marked ×, the state committed by a step accepted
    without converging ringed (at its attempt's last iterate), step boundaries as faint
    vertical lines (not for a run of more than :data:`DENSE_STEPS` steps, where they
    would fill the axes), ``rtol`` (dashed) and ``accept_cap`` (dotted) of each case
    (:func:`tolerances`) as horizontal lines in the run's colour."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4) if len(runs) > 1 else (6, 4))
    refused_labelled = accepted_labelled = boundary_labelled = False
    sharing: dict = {}  # (tolerance, value) -> the runs whose case has it
    for run in runs:
        for key in tolerances(run).items():
            sharing.setdefault(key, []).append(run.name)
    drawn = set()
    for run in runs:
        h = residual_history(run)
        y = np.where(h["relative_residual"] > 0, h["relative_residual"], np.nan)
        line, = ax.plot(h["iterate"], y, ".-", ms=2, lw=0.7, label=run.label)
        color = line.get_color()
        if 0 < h["boundaries"].size <= DENSE_STEPS:  # a LineCollection: not in ax.lines
            ax.vlines(h["boundaries"], 0, 1, transform=ax.get_xaxis_transform(),
                      color=color, lw=0.4, alpha=0.3,
                      label=None if boundary_labelled else "step boundaries")
            boundary_labelled = True
        if h["refused"].any():
            ax.plot(h["iterate"][h["refused"]], y[h["refused"]], "x", ms=4, color=color,
                    label=None if refused_labelled else f"iterates of {REFUSED}")
            refused_labelled = True
        if h["accepted"]:
            xs, ys = zip(*h["accepted"])
            ax.plot(xs, ys, "o", ms=7, mfc="none", color="tab:orange",
                    label=None if accepted_labelled else ACCEPTED_LABEL)
            accepted_labelled = True
        for name, value in tolerances(run).items():
            if (name, value) in drawn:
                continue
            drawn.add((name, value))
            ax.hlines(value, 0, 1, transform=ax.get_yaxis_transform(), color=color,
                      lw=1.0, ls="--" if name == "rtol" else ":",
                      label=f"{name} = {value:.3g}" + (
                          "" if len(sharing[name, value]) == len(runs)
                          else f" ({', '.join(sharing[name, value])})"))
    ax.set_yscale("log")
    ax.set_xlabel("Newton iterate along the run (every attempt)")
    ax.set_ylabel("relative residual ‖R‖ / reference [-]")
    ax.set_title(_title(runs, "residual history"), fontsize=LEGEND_POINTS)
    ax.grid(alpha=0.3)  # major decades only: the minor grid doubles the drawing time
    _legend(ax)
    return fig


def _save(fig, path: Path) -> None:
    """Save ``fig`` as ``path``; an OSError names the figure (a full disk: PIL's own
    error names no file)."""
    import matplotlib.pyplot as plt
    try:
        fig.savefig(path, dpi=120)
    except OSError as exc:
        raise OSError(exc.errno, f"{exc.strerror or exc}: cannot write the figure "
                                 f"{path}") from exc
    finally:
        plt.close(fig)


def write_figures(out, run_folder=None) -> None:
    """Write :data:`RUN_FIGURES` (``reaction.png``, ``iterations.png``,
    ``residuals.png``) of the run in ``run_folder`` (default: ``out``) into directory
    ``out``."""
    run = read_run(out if run_folder is None else run_folder)
    out = Path(out)
    for name, draw in zip(RUN_FIGURES, (reaction_figure, iterations_figure,
                                        residuals_figure)):
        _save(draw([run]), out / name)


def write_comparison(out, runs: list[Run]) -> list[Path]:
    """Write :data:`COMPARE_FIGURES` of ``runs`` overlaid into directory ``out``."""
    out = Path(out)
    paths = []
    for name, draw in zip(COMPARE_FIGURES, (reaction_figure, iterations_figure,
                                            residuals_figure)):
        _save(draw(runs), out / name)
        paths.append(out / name)
    return paths

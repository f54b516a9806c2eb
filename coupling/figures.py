"""The figures of a run, and of several runs side by side, read from their run folders.

A run folder (what ``fe2dem run`` writes) holds ``case.toml``, ``steps.csv``,
``attempts.csv`` and ``newton.csv``; :func:`read_run` reads them into a :class:`Run`.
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
parameters (:func:`case_parameters`: material kind, χ* and spheres per REV for ``rev``,
σ3, mesh, strategy). ``fe2dem run`` writes :data:`RUN_FIGURES` of its own folder
(:func:`write_figures`); ``fe2dem compare`` overlays runs (:func:`write_comparison`,
:mod:`coupling.compare`). Legends sit below the axes at a readable size (8 pt) and the
figure grows to hold them.
"""
from __future__ import annotations

import csv
import textwrap
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Run", "read_run", "case_parameters", "reaction_figure", "iterations_figure",
           "iterations_caption", "peak_index", "residuals_figure", "write_figures",
           "write_comparison", "RUN_FIGURES", "COMPARE_FIGURES", "COMMITTED_WORDS"]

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
ACCEPTED_LABEL = "accepted, not converged (the committed attempt or iterate)"


def _number(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return text


def _open_record(path: Path, missing_ok: bool = True):
    """A text file object of the record file ``path`` (a regular file, or a link to one),
    None if it is absent and ``missing_ok``. Never blocks: a FIFO, a device or a folder in
    its place is a ValueError naming it (checked before it is opened, which is
    non-blocking, and again on the open file)."""
    import os
    import stat

    from coupling.checkpoint import _kind
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if missing_ok and not os.path.lexists(path):
            return None
        raise ValueError(f"{path} is missing (or a broken link)") from None
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
    why = f"{path} is {_kind(st.st_mode)}, not a regular file (a run folder's files are " \
          f"regular files: put the run's own back, or leave that folder out)"
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(why)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
    now = os.fstat(fd)
    if not stat.S_ISREG(now.st_mode):
        os.close(fd)
        raise ValueError(why)
    return open(fd, newline="", encoding="utf-8")


def _read_csv(path: Path, missing_ok: bool = False) -> list[dict]:
    """The rows of CSV file ``path`` (a regular file; [] if absent and ``missing_ok``)."""
    fh = _open_record(path, missing_ok)
    if fh is None:
        return []
    with fh:
        return [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(fh)]


@dataclass
class Run:
    """One run folder's records. ``steps``: rows of ``steps.csv`` (row 0: the initial
    state); ``attempts``/``newton``: rows of ``attempts.csv``/``newton.csv`` ([] when
    absent); ``case``: the parsed ``case.toml`` ({} when absent or unreadable)."""

    folder: Path
    steps: list[dict]
    attempts: list[dict] = field(default_factory=list)
    newton: list[dict] = field(default_factory=list)
    case: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        """The case's name, and the folder's in parentheses when it differs."""
        name = self.case.get("name") if isinstance(self.case.get("name"), str) else None
        folder = self.folder.resolve().name or str(self.folder)
        if not name:
            return folder
        return name if name == folder else f"{name} ({folder})"

    @property
    def parameters(self) -> str:
        return case_parameters(self.case)

    @property
    def label(self) -> str:
        p = self.parameters
        return f"{self.name}: {p}" if p else self.name


def read_run(folder) -> Run:
    """The records of run folder ``folder``; ValueError if it is not one (no
    ``steps.csv``, or one that cannot be read as a run's), or if one of its files is not
    a regular file (:func:`_open_record`: a FIFO is named, never opened)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder} is not a run folder (no such folder)")
    path = folder / "steps.csv"
    if not path.exists() and not path.is_symlink():
        raise ValueError(f"{folder} is not a run folder (no steps.csv)")
    try:
        steps = _read_csv(path)
    except ValueError as exc:  # a FIFO, a folder, a device: named, never opened
        raise ValueError(f"{folder} is not a run folder: {exc}") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{folder} is not a run folder ({path} cannot be read: {exc})") from None
    needed = ("step", "axial_strain", "top_reaction", "iterations", "cuts", "reason")
    complete = lambda r: all(isinstance(r.get(k), float) for k in needed if k != "reason")
    if steps and not complete(steps[-1]):
        steps = steps[:-1]  # a row cut short by a kill
    if not steps or any(k not in steps[0] for k in needed) or not all(map(complete, steps)):
        raise ValueError(f"{folder} is not a run folder ({path} holds no step records with "
                         f"the columns {', '.join(needed)})")
    for i, row in enumerate(steps):  # a committed state is always finite
        bad = [k for k in needed if k != "reason" and not np.isfinite(row[k])]
        if bad:
            raise ValueError(f"{path}, record {i + 1} (step {row['step']:g}): {bad[0]} = "
                             f"{row[bad[0]]} is not a committed step's value (a run records "
                             f"finite states only): the file is damaged; leave that run out")
    tables = {}
    for name in ("attempts", "newton"):  # absent in a run of an early fe2dem: []
        try:
            tables[name] = _read_csv(folder / f"{name}.csv", missing_ok=True)
        except (OSError, UnicodeDecodeError, csv.Error):
            tables[name] = []
    case = {}
    fh = _open_record(folder / "case.toml")  # a FIFO is an error, never a hang
    if fh is not None:
        try:
            with fh:
                case = tomllib.loads(fh.read(1 << 20))
        except (OSError, ValueError, RecursionError):  # UTF-8, TOML, nesting
            case = {}
    return Run(folder, steps, tables["attempts"], tables["newton"], case)


def _g(value, unit: str = "", scale: float = 1.0) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    return f"{value / scale:.4g}{unit}"


def case_parameters(case: dict) -> str:
    """The key parameters of a (resolved or raw) case in one line: material kind (χ*,
    spheres per REV and realizations for ``rev``), σ3, mesh, strategy; keys missing from
    ``case`` are left out."""
    parts = []
    material = case.get("material") if isinstance(case.get("material"), dict) else {}
    kind = material.get("kind")
    if kind is not None:
        parts.append(f"material {kind}")
    if kind == "rev":
        if "chi_star" in material:
            parts.append(f"χ* = {_g(material['chi_star'])}")
        if "particles" in material:
            parts.append(f"{material['particles']} spheres/REV")
        if "realizations" in material:
            parts.append(f"{material['realizations']} packing(s)")
    loading = case.get("loading") if isinstance(case.get("loading"), dict) else {}
    if "confining_pressure" in loading:
        parts.append(f"σ3 = {_g(loading['confining_pressure'], ' MPa', 1e6)}")
    mesh = case.get("mesh") if isinstance(case.get("mesh"), dict) else {}
    if all(k in mesh for k in ("nx", "ny")):
        parts.append(f"{mesh['nx']}×{mesh['ny']} {mesh.get('element', '')}".rstrip())
    steps = case.get("steps") if isinstance(case.get("steps"), dict) else {}
    parts.append(f"strategy {steps.get('strategy', 'strict')}" if case else "")
    return ", ".join(p for p in parts if p)


def _title(runs: list[Run], what: str) -> str:
    if len(runs) == 1:
        return f"{runs[0].name} — {what}\n{runs[0].parameters}"
    return f"{len(runs)} runs — {what}"


def _accepted(row) -> bool:
    return str(row.get("reason", "")).startswith("ACCEPTED")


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
    reaction = np.array([-float(r["top_reaction"]) for r in run.steps])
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
        strain = np.array([-100.0 * r["axial_strain"] for r in run.steps])
        reaction = np.array([-1e-6 * r["top_reaction"] for r in run.steps])
        line, = ax.plot(strain, reaction, "o-", ms=3,
                        label=run.label if len(runs) > 1 else None)
        accepted = np.array([_accepted(r) for r in run.steps])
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
    committed_steps = run.steps[1:]
    n = len(committed_steps)
    if run.attempts:
        n = max(n, max(int(a["step"]) for a in run.attempts))
    counts = {"step": np.arange(1, n + 1), "committed_iterations": np.zeros(n),
              "refused_iterations": np.zeros(n), "refused_attempts": np.zeros(n, int),
              "accepted": np.zeros(n, bool), "committed": np.zeros(n, bool)}
    for r in committed_steps:
        i = int(r["step"]) - 1
        counts["committed"][i] = True
        counts["accepted"][i] = _accepted(r)
        counts["committed_iterations"][i] = r["iterations"]
        counts["refused_attempts"][i] = int(r["cuts"])
    if run.attempts:
        counts["refused_attempts"][:] = 0
        for a in run.attempts:
            i = int(a["step"]) - 1
            if str(a.get("committed")) == "True":
                counts["committed_iterations"][i] = a["iterations"]
            else:
                counts["refused_iterations"][i] += a["iterations"]
                counts["refused_attempts"][i] += 1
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
    converged = sum(str(r.get("reason", "")).startswith("CONVERGED") for r in steps)
    books = f"{converged} of {len(steps)} steps converged"
    for reason in sorted({str(r.get("reason")) for r in steps if _accepted(r)}):
        rows = [r for r in steps if r.get("reason") == reason]
        words = COMMITTED_WORDS.get(reason, reason)
        worst = max(float(r["relative_residual"]) for r in rows)
        stress = [float(r["stress_residual"]) for r in rows
                  if isinstance(r.get("stress_residual"), float)]
        books += f"\n{len(rows)} {words}, not converged:\nlargest relative residual " \
                 f"{worst:.2e}" + (f", {max(stress):.3g} Pa" if stress else "")
    lines.append(books)
    never = [int(s) for s, done in zip(c["step"], c["committed"]) if not done]
    if never:
        lines.append(f"step {never[-1]} attempted, never committed (the run stopped there)")
    return "\n".join(lines)


def iterations_figure(runs: list[Run]):
    """Newton iterations per step (integer step ticks): the committed attempt's as a
    solid bar — for one run orange when the step was committed without converging, for
    several hatched (``..``) in the run's colour — the refused attempts' stacked on it,
    hatched and red-edged, with the number of refused attempts above (``×n``); nothing is
    drawn for a step without cuts. One run's title carries :func:`iterations_caption`."""
    from matplotlib.patches import Patch
    from matplotlib.ticker import MaxNLocator

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4) if len(runs) > 1 else (6, 4))
    width = 0.8 / len(runs)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    refused_labelled = False
    any_accepted = False
    for k, run in enumerate(runs):
        c = iteration_counts(run)
        x = c["step"] + (k - (len(runs) - 1) / 2) * width
        color = colors[k % len(colors)]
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
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("step")
    ax.set_ylabel("Newton iterations")
    title = _title(runs, "Newton iterations per step")
    if len(runs) == 1:
        title += "\n" + iterations_caption(runs[0])
    ax.set_title(title, fontsize=LEGEND_POINTS)
    _legend(ax, [(Patch(facecolor="white", edgecolor="black", hatch=".."),
                  ACCEPTED_LABEL)] if any_accepted else ())
    return fig


def residual_history(run: Run) -> dict:
    """Every Newton iterate of ``newton.csv`` in order: ``iterate`` (0, 1, ...),
    ``relative_residual``, ``refused`` (the iterate belongs to an attempt that was not
    committed, by ``attempts.csv``), ``step``, ``boundaries`` (the iterates where a step
    begins) and ``accepted`` (per step committed without converging: the iterate index of
    its committed attempt's last row and the relative residual of the state committed,
    from ``steps.csv``)."""
    committed = {(int(a["step"]), int(a["attempt"])) for a in run.attempts
                 if str(a.get("committed")) == "True"}
    rows = [r for r in run.newton if isinstance(r.get("relative_residual"), float)]
    refused = np.array([bool(run.attempts) and (int(r["step"]), int(r["attempt"]))
                        not in committed for r in rows], bool)
    step = np.array([int(r["step"]) for r in rows], int)
    boundaries = [i for i in range(len(rows)) if i == 0 or step[i] != step[i - 1]]
    last = {}  # step -> index of the last row of its committed attempt
    for i, r in enumerate(rows):
        if not refused[i]:
            last[int(r["step"])] = i
    accepted = [(last[int(r["step"])], float(r["relative_residual"])) for r in run.steps[1:]
                if _accepted(r) and int(r["step"]) in last]
    return {"iterate": np.arange(len(rows)),
            "relative_residual": np.array([r["relative_residual"] for r in rows]),
            "refused": refused, "step": step, "boundaries": np.array(boundaries, int),
            "accepted": accepted}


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
    vertical lines, ``rtol`` (dashed) and ``accept_cap`` (dotted) of each case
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
        if h["boundaries"].size:  # a LineCollection: ax.lines holds the data only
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
    import matplotlib.pyplot as plt
    try:
        fig.savefig(path, dpi=120)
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

"""``fe2dem compare DIR1 DIR2 ... --out FIG_DIR``: overlay the records of several runs.

Writes into ``FIG_DIR`` (:data:`coupling.figures.COMPARE_FIGURES`): ``reaction.png``
(−top reaction vs −axial strain [%], each run's peak starred), ``iterations.png``
(Newton iterations per step on integer step ticks, refused (cut) attempts stacked and
hatched, steps accepted without converging hatched ``..``) and ``residuals.png`` (the
relative residual of every Newton iterate, from ``newton.csv``, with each case's
``rtol`` and ``accept_cap`` and the step boundaries), one colour per run, each labelled
with its case name, folder and key parameters (:mod:`coupling.figures`).

Every ``DIR`` must be a run folder (a ``steps.csv`` of step records; each record file and
``case.toml`` a regular file, or absent where an early fe2dem wrote none: a FIFO, a
device or a folder in its place is an error naming it, never opened); ``FIG_DIR`` must be
new or empty, or ``--force`` (only the figures of the same names are replaced), and may
not be one of the runs. All of it is checked before anything is written: a refused call
leaves no folder behind, and a failure while drawing removes what it created.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["compare_command", "add_parser"]


def _check(args) -> tuple[list, Path]:
    from coupling.figures import read_run
    from coupling.runfolder import check_out, real_out

    runs = []
    for folder in args.runs:
        if not folder.strip() or "\0" in folder:
            raise ValueError(f"compare: {folder!r} is not a folder name")
        runs.append(read_run(folder))  # ValueError: "DIR is not a run folder (...)"
    text = args.out
    if not text.strip() or "\0" in text:
        raise ValueError(f"--out {text!r} is not a folder name")
    out = real_out(text)  # 'a/new/../b' is a/b: a/new is never created
    for run in runs:
        if out.exists() and out.resolve() == run.folder.resolve():
            raise ValueError(f"--out {out} is the run folder {run.folder}: its own figures "
                             f"would be replaced; give another folder")
    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise ValueError(f"--out {out} exists and is not empty (use --force to replace the "
                         f"comparison figures in it; other files are left alone)")
    check_out(out, force=True)  # a file, a folder that cannot be created or written
    return runs, out


def compare_command(args) -> int:
    """``fe2dem compare``: check every folder, then draw the overlays."""
    from coupling.figures import write_comparison
    from coupling.runfolder import make_out, remove_created

    runs, out = _check(args)
    created = make_out(out)
    tmp = None
    try:
        tmp = Path(tempfile.mkdtemp(dir=out, prefix=".compare."))
        paths = write_comparison(tmp, runs)
        for p in paths:  # each figure replaced only by a complete one
            os.replace(p, out / p.name)
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            tmp = None
        remove_created(created)
        raise
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if not args.quiet:
        for run in runs:
            last = run.steps[-1]
            print(f"{run.label}: {len(run.steps) - 1} steps to axial strain "
                  f"{100 * last['axial_strain']:+.4g} %")
        print(f"figures: {', '.join(str(out / p.name) for p in paths)}")
    return 0


def add_parser(sub) -> None:
    """Register ``compare`` on an argparse sub-parsers object (called by
    :mod:`coupling.cli`)."""
    p = sub.add_parser("compare", help="overlay the records of several run folders",
                       description="Overlay runs written by fe2dem run: reaction vs axial "
                                   "strain [%], Newton iterations per step (refused (cut) "
                                   "attempts hatched) and the residual history, one colour "
                                   "per run, labelled with its case name and folder.")
    p.add_argument("runs", nargs="+", metavar="DIR", help="run folders (each with steps.csv)")
    p.add_argument("--out", required=True, metavar="FIG_DIR",
                   help="folder for reaction.png, iterations.png and residuals.png (new or "
                        "empty, or --force)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty FIG_DIR (its figures of the same names are "
                        "replaced; nothing else is touched)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=compare_command)

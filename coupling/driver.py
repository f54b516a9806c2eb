"""``fe2dem run CASE.toml --out DIR``: run a scene described in TOML.

The case file and its validation are :mod:`coupling.case`; the material kinds
:mod:`coupling.material_kinds`; this module builds the problem, runs it with its records,
figures and checkpoints, and holds the ``run`` sub-command (MPI worker ranks included).

``DIR`` receives ``case.toml`` (the resolved case, runnable again), ``steps.csv``,
``newton.csv``, ``attempts.csv`` (:class:`fem.records.CsvRecorder`), ``fields.xdmf`` +
``fields.h5``, ``summary.json``, the figures ``reaction.png`` and ``iterations.png``
(:mod:`coupling.figures`), and ``checkpoint/`` (see :mod:`coupling.checkpoint`).

Checkpoint/restart: ``--checkpoint-every K`` (default 10; 0 = only on a signal) writes a
checkpoint every K committed steps; SIGTERM/SIGINT write one at the next committed step
and stop (exit code 143/130). ``fe2dem run --resume DIR`` continues the run in ``DIR``
from its last checkpoint (the case is ``DIR/case.toml``), serially or on any number of
MPI ranks, and its records and fields are bitwise those of an uninterrupted run (wall
times aside). Every input is validated before ``DIR`` is touched.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from coupling.case import build_options, default_case, dump_toml, load_case
from coupling.material_kinds import MaterialContext, material_factory

__all__ = ["RUN_CSV_FILES", "build", "run_case", "run_command", "add_parser", "main"]

# in CsvRecorder's argument order; a resume cuts them back to the checkpoint
RUN_CSV_FILES = ("newton.csv", "steps.csv", "attempts.csv")


class _Progress:
    def __init__(self, stream):
        self.stream = stream

    def on_step(self, record, state):
        if self.stream is not None and record["step"] > 0:
            floor = f" floor {record['floor']:.3g}" if record.get("floor") else ""
            print(f"step {record['step']:4d}  axial strain {record['axial_strain']:+.4e}  "
                  f"reaction {record['top_reaction']:+.4e} N/m  it {record['iterations']:2d}  "
                  f"cuts {record['cuts']}  {record['reason']}  "
                  f"residual {record.get('relative_residual', float('nan')):.2e}{floor}",
                  file=self.stream, flush=True)


def _prepare_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(f"--out {out} exists and is not empty (use --force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)


def build(case: dict, extra_materials=None):
    """(problem, material, program, step options, newton options) of a resolved case;
    ``extra_materials``: {kind: factory} besides the built-in kinds."""
    from fem import biaxial_mesh, biaxial_problem, gauss_point_coordinates

    m = case["mesh"]
    try:
        mesh = biaxial_mesh(m["width"], m["height"], m["nx"], m["ny"], m["element"])
    except ValueError as exc:
        raise ValueError(f"[mesh] {exc}") from None
    load = case["loading"]
    try:
        problem = biaxial_problem(mesh, m["element"], load["confining_pressure"], load["platens"])
    except ValueError as exc:
        raise ValueError(f"[loading] {exc}") from None
    if problem.dirichlet_dofs.size == 0:
        raise ValueError("[mesh] the mesh has no Dirichlet boundary (no prescribed DOF)")
    s3 = load["confining_pressure"]
    ctx = MaterialContext(problem.n_points, np.arange(problem.n_points),
                          gauss_point_coordinates(problem.assembler.basis),
                          np.array([-s3, -s3, 0.0]), -s3, case)
    params = {k: v for k, v in case["material"].items() if k != "kind"}
    try:
        material = material_factory(case["material"]["kind"], extra_materials)(params, ctx)
    except ValueError as exc:
        raise ValueError(f"[material] {exc}") from None
    except TypeError as exc:
        raise ValueError(f"[material] {exc}") from None
    opts = build_options(case)
    return problem, material, opts["loading"], opts["steps"], opts["newton"]


def run_case(case: dict, out, force: bool = False, progress=None, *,
             checkpoint_every: int = 0, resume: bool = False, signals: bool = False,
             extra_materials=None):
    """Run a resolved case into directory ``out``; returns the :class:`fem.RunResult`.

    ``checkpoint_every`` K > 0: a checkpoint every K committed steps; ``signals``: SIGTERM
    and SIGINT write a checkpoint at the next committed step and stop the run
    (``result.interrupted``, ``result.signal``). ``resume``: continue the run in ``out``
    from its last checkpoint (``case`` must be the run's ``case.toml``).
    ``extra_materials``: {kind: factory} besides the built-in kinds
    (:mod:`coupling.material_kinds`).
    """
    from fem import run_steps, step_summary
    from fem.output import XdmfSeries
    from fem.records import CsvRecorder

    from . import checkpoint as ckpt

    out = Path(out)
    if not (isinstance(checkpoint_every, int) and not isinstance(checkpoint_every, bool)
            and checkpoint_every >= 0):
        raise ValueError(f"checkpoint_every = {checkpoint_every!r} is out of range: valid is "
                         f"an integer >= 0")
    manifest = ckpt.load_manifest(out) if resume else None  # validated, nothing touched
    problem, material, program, steps, newton = build(case, extra_materials)
    closers = []
    start = None
    checkpointer = None
    try:
        if manifest is not None:
            if manifest["n_points"] != problem.n_points:
                raise ValueError(f"--resume {out}: the checkpoint has {manifest['n_points']} "
                                 f"Gauss points, the case {problem.n_points}")
            ckpt.load_material(material, ckpt.checkpoint_dir(out), manifest["material"])
            start = ckpt.load_state(out, manifest)
            ckpt.truncate_outputs(out, manifest)
        else:
            _prepare_out(out, force)
            stale = ckpt.checkpoint_dir(out)
            if stale.is_dir():  # a previous run's checkpoint must not be resumed into this one
                shutil.rmtree(stale)
            (out / "case.toml").write_text(dump_toml(case))
        t0 = time.perf_counter()
        recorder = CsvRecorder(*(out / name for name in RUN_CSV_FILES),
                               append=manifest is not None)
        closers.append(recorder)
        observers = [recorder, _Progress(progress)]
        if case["output"]["xdmf"]:
            series = XdmfSeries(out / "fields.xdmf", problem,
                                resume_steps=manifest["xdmf_steps"] if manifest else None)
            closers.append(series)
            observers.append(series)
        if checkpoint_every > 0 or signals:
            checkpointer = ckpt.Checkpointer(out, material, checkpoint_every,
                                             outputs=RUN_CSV_FILES,
                                             xdmf=case["output"]["xdmf"],
                                             n_points=problem.n_points, signals=signals)
            if manifest is not None:
                checkpointer.last_step = manifest["step"]
            observers.append(checkpointer)
        result = run_steps(problem, material, program, steps, newton, observers, start=start)
    finally:
        if checkpointer is not None:
            checkpointer.restore_signals()
        for c in closers:
            c.close()
        close = getattr(material, "close", None)
        if close is not None:  # an MPI farm releases its worker ranks here
            close()
    result.signal = checkpointer.signal if checkpointer is not None else None
    if case["output"]["figures"]:
        from coupling.figures import write_figures
        write_figures(out, result.steps)
    summary = {"name": case["name"], "completed": result.completed, "reason": result.reason.name,
               "message": result.message, "n_steps": len(result.steps) - 1,
               "n_gauss_points": problem.n_points, "n_dofs": int(problem.assembler.n_dofs),
               "final_axial_strain": result.steps[-1]["axial_strain"],
               "final_top_reaction": result.steps[-1]["top_reaction"],
               "interrupted": result.interrupted,
               "resumed_from_step": manifest["step"] if manifest else None,
               "last_checkpoint_step": checkpointer.last_step if checkpointer else None,
               "wall_time": time.perf_counter() - t0,
               "strategy": case["steps"]["strategy"],
               "failed_step_evaluations": result.failed_step_evaluations,
               **step_summary(result.steps)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return result


# --- command line ---------------------------------------------------------------------

def run_command(args) -> int:
    """``fe2dem run``: rank 0 (or the only process) runs the case, worker ranks serve it."""
    from . import checkpoint as ckpt

    if args.resume is not None:
        out = Path(args.resume)
        if args.case is not None:
            raise ValueError(f"--resume {out} continues the case of {out / 'case.toml'}; "
                             f"do not give a CASE ({args.case})")
        if args.out is not None and Path(args.out).resolve() != out.resolve():
            raise ValueError(f"--resume {out} writes into {out}; --out {args.out} differs")
        if not (out / "case.toml").is_file():
            raise ValueError(f"--resume {out}: {out / 'case.toml'} does not exist")
        case = load_case(out / "case.toml")
        ckpt.load_manifest(out)  # every rank checks it before any REV is built
    elif args.case is None:
        case = default_case()
        out = Path(args.out) if args.out else Path("runs") / case["name"]
    else:
        case = load_case(args.case)
        out = Path(args.out) if args.out else Path("runs") / case["name"]
    from coupling.farm import world
    comm = world()
    if comm is not None and case["material"]["kind"] != "rev":
        # only REVs are farmed: N ranks would run N copies into the same directory
        raise ValueError(f"material.kind = {case['material']['kind']!r} runs in one process; "
                         f"launch it without mpiexec (only kind = 'rev' uses MPI ranks)")
    if comm is not None and comm.Get_rank() != 0:
        # a worker rank: hold a block of REVs and serve rank 0 until it says stop; signals
        # are rank 0's business (it checkpoints, with the workers' help, then stops them)
        import signal
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)
        _, material, *_ = build(case)
        material.farm.serve()
        return 0
    try:
        result = run_case(case, out, force=args.force,
                          progress=None if args.quiet else sys.stdout,
                          checkpoint_every=args.checkpoint_every,
                          resume=args.resume is not None, signals=True)
    except BaseException as exc:
        if comm is None:
            raise
        # never leave worker ranks waiting: report, then end every rank
        print(f"fe2dem: error: {exc}", file=sys.stderr, flush=True)
        comm.Abort(2)
    from fem import step_summary
    books = step_summary(result.steps)
    if books["accepted_steps"]:
        print(f"{books['accepted_steps']} of {books['steps']} steps accepted without "
              f"converging ({', '.join(f'{k} {v}' for k, v in books['accepted_by_reason'].items())}); "
              f"largest accepted relative residual {books['max_accepted_relative_residual']:.3g}")
    print(f"{result.message}; output in {out}")
    if result.interrupted:
        print(f"fe2dem: continue with: fe2dem run --resume {out}", file=sys.stderr)
        return 128 + int(result.signal) if result.signal else 1
    return 0 if result.completed else 1


def _count(text: str) -> int:
    import argparse
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: valid is an integer >= 0")
    return value


def add_parser(sub) -> None:
    """Register ``run`` on an argparse sub-parsers object (called by :mod:`coupling.cli`)."""
    p = sub.add_parser("run", help="run a case (TOML) of the FE solver",
                       description="Run a scene described in TOML; without CASE, the "
                                   "built-in FE² biaxial (cases/biaxial_rev.toml).")
    p.add_argument("case", nargs="?", help="case file (TOML); default: the built-in FE² "
                   "biaxial of REVs (cases/biaxial_rev.toml)")
    p.add_argument("--out", help="output directory (default: runs/<name>)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no per-step progress lines")
    p.add_argument("--checkpoint-every", type=_count, default=10, metavar="K",
                   help="write a checkpoint every K committed steps (default 10; 0: only "
                        "on SIGTERM/SIGINT, which always write one and stop)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last "
                   "checkpoint (serially or on any number of MPI ranks)")
    p.set_defaults(func=run_command)


def main(argv=None) -> int:
    """Stand-alone entry (same as ``fe2dem run``), usable without the rest of the CLI."""
    import argparse

    parser = argparse.ArgumentParser(prog="fe2dem")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"fe2dem: error: {exc}", file=sys.stderr)
        return 2

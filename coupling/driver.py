"""``fe2dem run CASE.toml --out DIR``: run a scene described in TOML.

The case file and its validation are :mod:`coupling.case`; the material kinds
:mod:`coupling.material_kinds`; this module builds the problem, runs it with its records,
figures and checkpoints, and holds the ``run`` sub-command (MPI worker ranks included).

``DIR`` receives ``case.toml`` (the resolved case with every default written out:
``fe2dem run DIR/case.toml`` runs it again), ``steps.csv``, ``newton.csv``,
``attempts.csv`` (:class:`fem.records.CsvRecorder`), ``fields.xdmf`` + ``fields.h5``,
``summary.json``, the figures ``reaction.png``, ``iterations.png`` and
``residuals.png`` (:mod:`coupling.figures`), and ``checkpoint/`` (see :mod:`coupling.checkpoint`).
``summary.json`` opens with the run's ``verdict`` (:func:`run_verdict`: completed,
stopped or interrupted, and the committed steps converged / certified / accepted), then
``completed``, ``last_step_reason`` (the reason of the last step attempted: the last
committed step's, or on a stopped run the refused step's; a run folder of an older
fe2dem calls it ``reason``), ``message``, the run's sizes, its final strain and reaction
[N/m], and the counts of :func:`fem.step_summary` (residuals in Pa and relative).

Checkpoint/restart: a checkpoint of step 0 right after the REVs are prepared and
evaluated, then one every ``--checkpoint-every K`` committed steps (default 10) and one
whenever ``--checkpoint-seconds S`` of wall time (default 300) have passed since the last
one; ``K = 0`` and ``S = 0`` together mean only on a signal. SIGTERM/SIGINT write one at
the next committed step and stop (exit code 143/130). ``fe2dem run --resume DIR``
continues the run in ``DIR`` from its last checkpoint (the case is ``DIR/case.toml``),
serially or on any number of MPI ranks, and its records and fields are bitwise those of
an uninterrupted run (wall times aside); a run that already finished is reported as such
and left alone; a run stopped before its first checkpoint (killed in its step-0
evaluation, or run without checkpoints) starts again from ``DIR/case.toml``, as a fresh
run of it, and says so.

Every input (case, flags, the manifest of a resume) is validated before ``DIR`` is
touched or any REV prepared, and the case's estimated memory is checked against the
available memory: a refused call changes nothing. The folder's rules (a run folder's
marker, ``--force``, one process per run folder) are :mod:`coupling.runfolder`'s, a
resume's checks :mod:`coupling.resume`'s, the MPI launch's :mod:`coupling.launch`'s.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import stat
import sys
import time
from pathlib import Path

import numpy as np

from coupling.case import build_options, default_case, dump_toml, load_case
from coupling.errors import describe, report_error
from coupling.files import file_kind
from coupling.launch import abort, local_share, mpi_world, worker_failed
from coupling.manifest import (MANIFEST, checkpoint_dir, has_manifest, load_manifest,
                               truncate_outputs)
from coupling.material_kinds import MATERIAL_KINDS, MaterialContext, material_factory, material_kind
# the progress lines of a run (one permanent line per committed step, a live line on a
# terminal)
from coupling.progress import Progress
from coupling.resume import (case_toml_changes, check_before_writing, finished_run,
                             lost_steps, previous_case_name, resume_changes)
from coupling.runfolder import (MARKER, RUN_CSV_FILES, atomic_write, check_run_folder,
                                discard, holds_lock, lock_run_folder, make_out, move_aside,
                                put_back, real_out, remove_created, run_marker,
                                unlock_run_folder, write_marker)
from coupling.sizes import check_memory

__all__ = ["build", "run_case", "run_command", "add_parser"]


def say(stream, text: str) -> None:
    if stream is not None:
        print(text, file=stream, flush=True)


def _write_figures(out: Path) -> None:
    """The figures of the run in ``out`` (from its records on disk, titled with its case:
    :mod:`coupling.figures`), each rendered to a temporary folder and renamed into place:
    an existing figure is replaced only by a complete one."""
    import tempfile

    from coupling.figures import write_figures

    tmp = Path(tempfile.mkdtemp(dir=out, prefix=".figures."))
    try:
        write_figures(tmp, out)
        for p in tmp.iterdir():
            os.replace(p, out / p.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


#: where :func:`build` says that the DEM kernels compile: the progress stream of the run
#: :func:`run_case` builds (None otherwise: a worker rank, a study)
_build_stream = None


def build(case: dict, extra_materials=None):
    """(problem, material, program, step options, newton options) of a resolved case;
    ``extra_materials``: {kind: factory} besides the built-in kinds."""
    from fem import biaxial_mesh, biaxial_problem, gauss_point_coordinates

    m = case["mesh"]
    try:
        mesh = biaxial_mesh(m["width"], m["height"], m["nx"], m["ny"], m["element"],
                            m.get("layout", "structured"), m.get("mesh_seed", 0))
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
    kind = material_kind(case["material"]["kind"], extra_materials)
    if kind.compile is not None:  # the kernels first: a compile is said and timed
        kind.compile(case, _build_stream)
    try:
        material = material_factory(case["material"]["kind"], extra_materials)(params, ctx)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"[material] {exc}") from None
    except RuntimeError as exc:
        if "preparation" not in str(exc) and "random sequential addition" not in str(exc):
            raise
        # a packing that cannot be prepared (too few spheres to fill a periodic cell)
        raise ValueError(f"[material] the REVs cannot be prepared with 'material.particles' "
                         f"= {case['material'].get('particles')}: {exc} (use more "
                         f"spheres; 20 or more)") from None
    reg = case.get("regularization")
    if reg is not None:  # the second gradient on top of the classical problem
        from fem.second_gradient import regularize
        try:
            problem, material = regularize(problem, material, reg["modulus"],
                                           multiplier_scale=reg["penalty"],
                                           penalty=reg["penalty"])
        except ValueError as exc:
            raise ValueError(f"[regularization] {exc}") from None
    opts = build_options(case)
    return problem, material, opts["loading"], opts["steps"], opts["newton"]


def check_material_parameters(case: dict, extra_materials=None) -> None:
    """The [material] keys and values as the kind's points will take them
    (:attr:`MaterialKind.check`, e.g. ``RevParams.from_dict``), checked before a point is
    prepared or a word about one printed; ValueError naming the key otherwise."""
    kind = material_kind(case["material"]["kind"], extra_materials)
    if kind.check is None:
        return
    try:
        kind.check({k: v for k, v in case["material"].items() if k != "kind"})
    except (ValueError, TypeError) as exc:
        raise ValueError(f"[material] {exc}") from None


def run_case(case: dict, out, *args, **kwargs):
    """Run a resolved case into directory ``out``; returns the :class:`fem.RunResult`.
    The folder is locked for the whole call (:func:`coupling.runfolder.lock_run_folder`);
    the rest is :func:`_run_case`'s."""
    out = real_out(out)
    held = holds_lock(out)  # by the caller: the caller releases it
    if out.is_dir():  # before its state is read
        lock_run_folder(out, "--resume" if kwargs.get("resume") else "--out")
    try:
        return _run_case(case, out, *args, **kwargs)
    finally:
        if not held:
            unlock_run_folder(out)


def _run_case(case: dict, out, force: bool = False, progress=None, *,
              checkpoint_every: int = 0, checkpoint_seconds: float = 0.0,
              resume: bool = False, signals: bool = False, extra_materials=None,
              resumed_with: list[str] | None = None,
              memory_share: float = 1.0):
    """Run a resolved case into directory ``out``; returns the :class:`fem.RunResult`.

    Checkpoints (:mod:`coupling.checkpoint`): with ``checkpoint_every`` K > 0 or
    ``checkpoint_seconds`` S > 0, one of step 0 right after preparation, then one every K
    committed steps and one at the first committed step S seconds of wall time after the
    last; ``signals``: SIGTERM and SIGINT write a checkpoint at the next committed step
    and stop the run (``result.interrupted``, ``result.signal``). ``resume``: continue the
    run in ``out`` from its last checkpoint (``case`` must be the run's ``case.toml``).
    ``force``: write into a non-empty ``out``, the previous run moved aside until the new
    one's first checkpoint (:mod:`coupling.runfolder`). ``extra_materials``: {kind: factory}
    besides the built-in kinds (:mod:`coupling.material_kinds`). ``memory_share``: the
    fraction of the REVs this machine holds (MPI ranks elsewhere hold the rest).

    Everything is validated before ``out`` is touched: a refused call changes nothing.
    """
    from fem import run_steps, step_summary
    from fem.output import XdmfSeries
    from fem.records import CsvRecorder

    from . import checkpoint as ckpt

    out = real_out(out)
    if not (isinstance(checkpoint_every, int) and not isinstance(checkpoint_every, bool)
            and checkpoint_every >= 0):
        raise ValueError(f"checkpoint_every = {checkpoint_every!r} is out of range: valid is "
                         f"an integer >= 0")
    if isinstance(checkpoint_seconds, bool) or not isinstance(checkpoint_seconds, (int, float)) \
            or not (math.isfinite(checkpoint_seconds) and checkpoint_seconds >= 0):
        raise ValueError(f"checkpoint_seconds = {checkpoint_seconds!r} is out of range: "
                         f"valid is a finite number >= 0 [s]")
    size = check_memory(case, memory_share)
    check_material_parameters(case, extra_materials)  # a [material] typo, before anything
    kind = material_kind(case["material"]["kind"], extra_materials)
    manifest = check_before_writing(case, out, force, resume, resumed_with)
    created = [] if resume else make_out(out)
    if lock_run_folder(out):  # a folder new at the check: locked once it exists, and
        check_run_folder(out, force)  # checked again (another run may have been first)
    if manifest is not None:
        say(progress, f"resuming from step {manifest['step']} of {out} (its last "
                      f"checkpoint)" + kind.resume_note)
    if kind.preparing is not None:
        say(progress, kind.preparing(case["material"], size["n_gauss_points"]) + " ...")
    t_build = time.perf_counter()
    global _build_stream
    _build_stream = progress  # build() says there when the kernels compile
    try:
        problem, material, program, steps, newton = build(case, extra_materials)
    except BaseException:
        remove_created(created)
        raise
    finally:
        _build_stream = None
    if kind.preparing is not None:
        say(progress, f"prepared in {time.perf_counter() - t_build:.1f} s; "
                      f"{size['n_gauss_points']} Gauss points, {problem.assembler.n_dofs} DOFs")
    closers = []
    start = None
    checkpointer = None
    failure = None  # the exception the run failed with, if any
    aside = None
    first_checkpoint = {"step": None}
    reporter = Progress(progress, program)
    try:
        if manifest is not None:
            where = f"--resume {out}: checkpoint manifest " \
                    f"{checkpoint_dir(out) / MANIFEST}:"
            if manifest["n_points"] != problem.n_points:
                raise ValueError(f"{where} the checkpoint has {manifest['n_points']} "
                                 f"Gauss points, the case {problem.n_points}")
            inc = manifest["increment"]
            if not (steps.min_increment * (1 - 1e-9) <= inc
                    <= steps.max_increment * (1 + 1e-9)):
                raise ValueError(f"{where} the checkpoint's increment {inc!r} is outside "
                                 f"[min_increment, max_increment] = [{steps.min_increment!r}, "
                                 f"{steps.max_increment!r}] of the case")
            if manifest["time"] > program.duration * (1 + 1e-9):
                raise ValueError(f"{where} the checkpoint's time {manifest['time']!r} is past "
                                 f"the end of the load program ({program.duration!r})")
            start = ckpt.load_state(out, manifest)
            if start["u"].shape != (problem.assembler.n_dofs,):
                raise ValueError(f"{where} the checkpoint has {start['u'].size} DOFs, the "
                                 f"case {problem.assembler.n_dofs}")
            try:
                ckpt.load_material(material, checkpoint_dir(out), manifest["material"])
            except ValueError as exc:
                raise ValueError(f"--resume {out}: {exc}: the checkpoint is damaged; "
                                 f"nothing was changed (restore {checkpoint_dir(out)} "
                                 f"from a copy, or start the case again in a new folder)") \
                    from None
            truncate_outputs(out, manifest)  # only now is anything changed
            if resumed_with:  # --with: the case the steps after the checkpoint run under
                previous = out / previous_case_name(manifest["step"])
                if not previous.exists():
                    os.replace(out / "case.toml", previous)
                atomic_write(out / "case.toml", dump_toml(case))
        else:
            if force:
                aside = move_aside(out)
            write_marker(out)  # before any other file: the folder is a run's
            atomic_write(out / "case.toml", dump_toml(case))
        t0 = time.perf_counter()
        recorder = CsvRecorder(*(out / name for name in RUN_CSV_FILES),
                               append=manifest is not None)
        closers.append(recorder)
        observers = [recorder, reporter]
        if case["output"]["xdmf"]:
            series = XdmfSeries(out / "fields.xdmf", problem,
                                resume_steps=manifest["xdmf_steps"] if manifest else None)
            closers.append(series)
            observers.append(series)

        def written(step):
            if first_checkpoint["step"] is None:
                first_checkpoint["step"] = step
                discard(aside)

        periodic = checkpoint_every > 0 or checkpoint_seconds > 0
        if periodic or signals:
            checkpointer = ckpt.Checkpointer(out, material, checkpoint_every,
                                             outputs=RUN_CSV_FILES,
                                             xdmf=case["output"]["xdmf"],
                                             n_points=problem.n_points, signals=signals,
                                             seconds=checkpoint_seconds,
                                             initial=periodic and manifest is None,
                                             increment=steps.initial_increment,
                                             on_written=written, case=case,
                                             stream=reporter.side_stream(sys.stderr))
            if manifest is not None:
                checkpointer.last_step = manifest["step"]
            observers.append(checkpointer)
        result = run_steps(problem, material, program, steps, newton, observers, start=start)
    except BaseException as exc:
        failure = exc
        if aside is not None and first_checkpoint["step"] is None:
            for c in closers:  # the new run's files are closed before they go
                c.close()
            closers = []
            put_back(out, aside)  # nothing of the previous run is lost
        raise
    finally:
        reporter.close()
        if checkpointer is not None:
            checkpointer.restore_signals()
        for c in closers:
            c.close()
        # REV calls of this process's run (since its start or resume), before the farm goes
        try:
            rev_calls = getattr(material, "rev_calls", None) if failure is None else None
        except Exception:  # a farm that cannot answer: the count is lost, not the close
            rev_calls = None
        close = getattr(material, "close", None)
        if close is not None:  # an MPI farm releases its worker ranks here
            released = close()  # False: a worker did not answer (MPI_Abort ends it)
            if failure is not None and released is not False:
                failure.fe2dem_ranks_released = True  # no MPI_Abort needed
    discard(aside)
    result.signal = checkpointer.signal if checkpointer is not None else None
    if case["output"]["figures"]:
        _write_figures(out)
    marker = run_marker(out)
    summary = {"name": case["name"], "run_id": marker["run_id"] if marker else None,
               "verdict": run_verdict(result), "completed": result.completed,
               "last_step_reason": result.reason.name,
               "message": result.message, "n_steps": len(result.steps) - 1,
               "n_gauss_points": problem.n_points, "n_dofs": int(problem.assembler.n_dofs),
               "final_axial_strain": result.steps[-1]["axial_strain"],
               "final_top_reaction": result.steps[-1]["top_reaction"],
               "interrupted": result.interrupted,
               "resumed_from_step": manifest["step"] if manifest else None,
               **({"resumed_with": {"step": manifest["step"], "changed": resumed_with,
                                    "previous_case": previous_case_name(manifest["step"])}}
                  if resumed_with and manifest else {}),
               "last_checkpoint_step": checkpointer.last_step if checkpointer else None,
               "wall_time": time.perf_counter() - t0,
               "strategy": case["steps"]["strategy"],
               "failed_step_evaluations": result.failed_step_evaluations,
               **({"rev_calls": int(rev_calls)} if rev_calls is not None else {}),
               **step_summary(result.steps)}
    atomic_write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return result


def run_verdict(result) -> dict:
    """The run's own verdict, ``summary.json``'s ``verdict``: ``run`` is "completed" (the
    whole load program traversed), "interrupted" (stopped by a signal at a committed
    step: ``--resume`` continues it) or "stopped" (the step controller could not go on:
    ``message`` says where and why; ``last_step_reason`` is then the refused step's); and
    the committed ``steps`` (step 0 left out) by how they were committed: ``converged``
    (CONVERGED_*), ``certified`` (ACCEPTED_CERTIFIED) and ``accepted`` (the other
    ACCEPTED_* reasons: at a measured floor, carried, regularised), which add up to
    ``steps``."""
    from fem import step_summary
    books = step_summary(result.steps)
    certified = books["accepted_by_reason"].get("ACCEPTED_CERTIFIED", 0)
    run = "completed" if result.completed else "interrupted" if result.interrupted \
        else "stopped"
    return {"run": run, "steps": books["steps"], "converged": books["converged_steps"],
            "certified": certified, "accepted": books["accepted_steps"] - certified}


def run_command(args) -> int:
    """``fe2dem run``: rank 0 (or the only process) runs the case, worker ranks serve it."""
    for flag, value in (("--out", args.out), ("--resume", args.resume)):
        if value is not None and (not value.strip() or "\0" in value):
            raise ValueError(f"{flag} {value!r} is not a folder name")
    changed = None  # the keys --with changes, on a resume
    if args.resume is not None:
        out = real_out(args.resume)
        if args.case is not None:
            raise ValueError(f"--resume {out} continues the case of {out / 'case.toml'}; "
                             f"do not give a CASE ({args.case})")
        if args.force:
            raise ValueError(f"--resume {out} continues the run in place; --force does not "
                             f"apply (start a new run with CASE --out DIR --force)")
        if args.out is not None and Path(args.out).resolve() != out.resolve():
            raise ValueError(f"--resume {out} writes into {out}; --out {args.out} differs")
        if not out.is_dir():
            raise ValueError(f"--resume {out}: no such run folder")
        try:
            mode = os.lstat(out / "case.toml").st_mode
        except FileNotFoundError:
            raise ValueError(f"--resume {out}: {out / 'case.toml'} does not exist") from None
        if not stat.S_ISREG(mode):  # never opened: a FIFO would block
            raise ValueError(f"--resume {out}: {out / 'case.toml'} is {file_kind(mode)}, not "
                             f"the regular file fe2dem wrote there; nothing was changed")
        case = own_case = load_case(out / "case.toml")
        if args.with_case is not None:
            new_case = load_case(args.with_case)
            changed = resume_changes(case, new_case, f"--resume {out} --with {args.with_case}:")
            if not changed:
                raise ValueError(f"--resume {out} --with {args.with_case}: the case is the "
                                 f"run's own; resume without --with")
            case = new_case
        done = finished_run(out)
        if done is not None and changed is None:
            print(f"--resume {out}: the run has finished ({done.get('message', '')}); "
                  f"nothing to do, nothing changed")
            return 0 if done.get("completed") else 1
        # no checkpoint: the run was stopped before its first one (in its step-0
        # evaluation, or it ran with none asked for). Nothing committed can be continued,
        # so it starts again from its case.toml: the same bits as a fresh run of it, its
        # files set aside as --force does. Every rank decides alike (rank 0 changes
        # nothing before the workers have built their REVs).
        restart = not has_manifest(out)  # a FIFO, a folder, a link: an error
        if restart and changed is not None:
            raise ValueError(f"--resume {out} --with {args.with_case}: the run has no "
                             f"checkpoint to continue from; start CASE as a new run")
        if restart and run_marker(out) is None:
            raise ValueError(f"--resume {out}: no checkpoint to continue from, and no run "
                             f"marker {out / MARKER}: the folder was not made by this "
                             f"fe2dem (a run of an older fe2dem, or not a run), so "
                             f"restarting would replace files fe2dem cannot tell are its "
                             f"own; nothing was changed; start the case again in a new "
                             f"folder: fe2dem run {out / 'case.toml'} --out NEW_DIR")
        if not restart:
            # every rank checks it before any REV is built
            manifest = load_manifest(out, RUN_CSV_FILES)
            pending = case_toml_changes(out, manifest, own_case)
            if pending is not None and changed is None:
                changed = pending  # a --with stopped before its first checkpoint
    elif args.with_case is not None:
        raise ValueError(f"--with {args.with_case} changes the case of a resumed run: give "
                         f"--resume DIR too")
    elif args.case is None:
        restart = False
        case = default_case()
        out = Path(args.out) if args.out else Path("runs") / case["name"]
    else:
        restart = False
        case = load_case(args.case)
        out = Path(args.out) if args.out else Path("runs") / case["name"]
    share = local_share()
    check_memory(case, share)
    comm = mpi_world()
    if comm is not None:
        from coupling.farm import rank_timeout
        rank_timeout()  # FE2DEM_RANK_TIMEOUT checked alike on every rank
    if comm is not None and not material_kind(case["material"]["kind"]).farmed:
        # only farmed points use ranks: N ranks would run N copies into the same directory
        farmed = [name for name, k in MATERIAL_KINDS.items() if k.farmed]
        raise ValueError(f"material.kind = {case['material']['kind']!r} runs in one process; "
                         f"launch it without mpiexec (only kind = "
                         f"{' or '.join(map(repr, farmed))} uses MPI ranks)")
    resume = args.resume is not None and not restart
    if comm is not None and comm.Get_rank() != 0:
        # a worker rank: hold a block of REVs and serve rank 0 until it says stop; signals
        # are rank 0's business (it checkpoints, with the workers' help, then stops them)
        import signal
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)
        refused = comm.bcast(None, root=0)  # rank 0's verdict on the folder
        if refused:
            return refused  # rank 0 reports it, once
        try:
            _, material, *_ = build(case)
            material.farm.serve()
        except BaseException as exc:  # noqa: BLE001 - a worker never returns with it
            worker_failed(comm, exc, getattr(args, "debug", False))
        return 0
    if comm is not None:
        # rank 0 alone writes the folder: it checks it before any rank builds a REV and
        # tells the workers, so that a refusal is one line and no MPI_Abort
        try:
            if Path(out).is_dir():  # held until this process ends
                lock_run_folder(out, "--resume" if args.resume is not None else "--out")
            check_before_writing(case, out, args.force or restart, resume, changed)
        except BaseException as exc:
            comm.bcast(describe(exc)[1], root=0)
            raise
        comm.bcast(0, root=0)
    if restart:
        print(f"--resume {out}: no checkpoint yet (the run stopped before its first one, "
              f"e.g. during its step-0 evaluation{lost_steps(out)}): starting it again "
              f"from {out / 'case.toml'}, as a fresh run of it", flush=True)
    try:
        result = run_case(case, out, force=args.force or restart,
                          progress=None if args.quiet else sys.stdout,
                          checkpoint_every=args.checkpoint_every,
                          checkpoint_seconds=args.checkpoint_seconds,
                          resume=resume, signals=True,
                          resumed_with=changed,
                          memory_share=share)
    except BaseException as exc:
        if comm is None:
            raise
        # never leave worker ranks waiting: report as the serial run's top level does
        # (one line, the same exit code; a second signal is a KeyboardInterrupt:
        # "interrupted", 130, and the last checkpoint stands), then end every rank
        code = report_error(exc, getattr(args, "debug", False))
        if isinstance(exc, KeyboardInterrupt):
            print(f"fe2dem: continue with: fe2dem run --resume {out}", file=sys.stderr,
                  flush=True)
        sys.stderr.flush()
        if getattr(exc, "fe2dem_ranks_released", False):
            return code  # the farm released every worker: every rank ends by itself
        abort(comm, code)
    from fem import step_summary
    books = step_summary(result.steps)
    if books["accepted_steps"]:
        print(f"{books['accepted_steps']} of {books['steps']} steps accepted without "
              f"converging ({', '.join(f'{k} {v}' for k, v in books['accepted_by_reason'].items())}); "
              f"largest accepted residual {books['max_accepted_stress_residual']:.3g} Pa "
              f"(relative {books['max_accepted_relative_residual']:.3g})")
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
    if value is None or value < 0 or value > 10**9:
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: valid is an integer >= 0")
    return value


def _seconds(text: str) -> float:
    import argparse
    try:
        value = float(text)
    except ValueError:
        value = None
    if value is None or not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: valid is a finite "
                                         f"number >= 0 [s] (0: no time-based checkpoints)")
    return value


def add_parser(sub) -> None:
    """Register ``run`` on an argparse sub-parsers object (called by :mod:`coupling.cli`)."""
    p = sub.add_parser("run", help="run a case (TOML) of the FE solver",
                       description="Run a scene described in TOML; without CASE, the "
                                   "built-in FE² biaxial (cases/biaxial_rev.toml). "
                                   "Checkpoints: one of step 0 right after the REVs are "
                                   "prepared, then every K committed steps and every S "
                                   "seconds of wall time, and on SIGTERM/SIGINT; resume a "
                                   "run killed at any moment after preparation with "
                                   "--resume DIR.")
    p.add_argument("case", nargs="?", help="case file (TOML); default: the built-in FE² "
                   "biaxial of REVs (cases/biaxial_rev.toml)")
    p.add_argument("--out", help="output directory (default: runs/<name>)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out: the "
                   "previous run's files are moved to OUT/.previous-<n> and deleted once "
                   "the new run has written its first checkpoint (put back if it fails "
                   "before); other files are left alone")
    p.add_argument("--quiet", action="store_true", help="no start-up or per-step progress lines")
    p.add_argument("--checkpoint-every", type=_count, default=10, metavar="K",
                   help="write a checkpoint every K committed steps (default 10)")
    p.add_argument("--checkpoint-seconds", type=_seconds, default=300.0, metavar="S",
                   help="also write one at the first committed step S seconds of wall time "
                        "after the last (default 300). With K = 0 and S = 0: only on "
                        "SIGTERM/SIGINT, which always write one and stop, and no step-0 "
                        "checkpoint")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last "
                   "checkpoint (serially or on any number of MPI ranks); a finished run is "
                   "reported and left unchanged; a run stopped before its first checkpoint "
                   "starts again from DIR/case.toml")
    p.add_argument("--with", dest="with_case", metavar="CASE", help="with --resume: continue "
                   "under CASE, which may differ from DIR/case.toml only in [steps], "
                   "[newton], [output], loading.axial_strain (e.g. further) and the REV call's "
                   "numerical settings in [material] (rate_pressure_floor, inertial_number, "
                   "relax_tol, max_load_steps, tangent, ...); also continues a run that "
                   "stopped by itself. DIR/case.toml becomes CASE, the old one is kept as "
                   "DIR/case.to-step-K.toml, and summary.json says what changed at step K")
    p.set_defaults(func=run_command)

"""``fe2dem run CASE.toml --out DIR``: run a scene described in TOML.

The case file and its validation are :mod:`coupling.case`; the material kinds
:mod:`coupling.material_kinds`; this module builds the problem, runs it with its records,
figures and checkpoints, and holds the ``run`` sub-command (MPI worker ranks included).

``DIR`` receives ``case.toml`` (the resolved case with every default written out:
``fe2dem run DIR/case.toml`` runs it again), ``steps.csv``, ``newton.csv``,
``attempts.csv`` (:class:`fem.records.CsvRecorder`), ``fields.xdmf`` + ``fields.h5``,
``summary.json``, the figures ``reaction.png`` and ``iterations.png``
(:mod:`coupling.figures`), and ``checkpoint/`` (see :mod:`coupling.checkpoint`).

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

Safety: every input (case, flags, the manifest of a resume) is validated before ``DIR``
is touched or any REV prepared; the case's estimated memory is checked against the
available memory; a refused call leaves no folder behind. ``--force`` moves the previous
run's files aside into ``DIR/.previous-<n>`` and deletes them only once the new run has
written its first checkpoint (or finished); if the new run fails before that, they are
put back. Files other than a run's own are never moved or deleted.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from coupling.case import build_options, check_memory, default_case, dump_toml, load_case
from coupling.material_kinds import MaterialContext, material_factory

__all__ = ["RUN_CSV_FILES", "RUN_FILES", "build", "run_case", "run_command", "add_parser",
           "main"]

# in CsvRecorder's argument order; a resume cuts them back to the checkpoint
RUN_CSV_FILES = ("newton.csv", "steps.csv", "attempts.csv")
# everything a run writes into its folder (what --force moves aside; nothing else is)
RUN_FILES = ("case.toml", *RUN_CSV_FILES, "fields.xdmf", "fields.h5", "fields.h5.corrupt",
             "summary.json", "reaction.png", "iterations.png", "checkpoint")
PREVIOUS = ".previous-"  # DIR/.previous-<n>: a run moved aside by --force
MPI_HINT = ("use the MPI launcher of this environment, the MPICH of the mpich wheel: "
            f"{Path(sys.prefix) / 'bin' / 'mpiexec'} -n N fe2dem run ... (see README, "
            f"'Reliability')")


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s" if m else f"{s}s"


class _Progress:
    """One line per committed step: step, strain, reaction, Newton books, then the target
    of the current leg, the percentage of the program done and an ETA from this process's
    pace; a line per refused (cut) attempt as it happens. On a TTY the line is rewritten
    in place and follows every Newton iteration (attempt, iteration, residual); elsewhere
    (a log) plain lines, one per step and per cut.""" 

    def __init__(self, stream, program=None):
        self.stream = stream
        self.program = program
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self._t0 = time.perf_counter()
        self._time0 = None  # program time at this process's first step
        self._open = False

    def _where(self, record) -> str:
        if self.program is None:
            return ""
        t, end = float(record["time"]), self.program.duration
        target = self.program.load(self.program.next_knot(t)) if t < end else \
            self.program.targets[-1]
        if self._time0 is None:
            self._time0, self._t0 = t, time.perf_counter()
            eta = float("nan")
        else:
            done = t - self._time0
            eta = (time.perf_counter() - self._t0) * (end - t) / done if done > 0 \
                else float("nan")
        return f"  target {target:+.4g}  {100.0 * t / end if end else 100.0:5.1f}%  " \
               f"ETA {_duration(eta)}"

    def on_step(self, record, state):
        if self.stream is None:
            return
        if record["step"] == 0:
            self._where(record)  # the clock starts at the prepared state
            return
        floor = f" floor {record['floor']:.3g}" if record.get("floor") else ""
        line = (f"step {record['step']:4d}  axial strain {record['axial_strain']:+.4e}  "
                f"reaction {record['top_reaction']:+.4e} N/m  it {record['iterations']:2d}  "
                f"cuts {record['cuts']}  {record['reason']}  "
                f"residual {record.get('relative_residual', float('nan')):.2e}{floor}"
                f"{self._where(record)}")
        if self.tty:
            print(f"\r{line}\033[K", end="", file=self.stream, flush=True)
            self._open = True
        else:
            print(line, file=self.stream, flush=True)

    def on_iteration(self, row):
        """On a TTY, the live line follows Newton: step, attempt, iteration, residual."""
        if self.stream is None or not self.tty:
            return
        line = (f"step {row['step']:4d}  attempt {row['attempt']}  load {row['load']:+.4e}  "
                f"Newton it {row['iteration']:2d}  residual "
                f"{row.get('relative_residual', float('nan')):.2e}")
        print(f"\r{line}\033[K", end="", file=self.stream, flush=True)
        self._open = True

    def on_attempt(self, record):
        """A refused (cut) attempt gets its own line as it happens, on a TTY and in logs."""
        if self.stream is None or record["committed"]:
            return
        why = f" ({record['failure']})" if record.get("failure") else ""
        line = (f"step {record['step']:4d}  attempt {record['attempt']} refused: "
                f"{record['reason']}{why} after {record['iterations']} iterations at "
                f"increment {record['increment']:.3g}; cutting")
        if self.tty:
            print(f"\r{line}\033[K", file=self.stream, flush=True)
            self._open = False
        else:
            print(line, file=self.stream, flush=True)

    def close(self):
        if self._open:
            print(file=self.stream, flush=True)
            self._open = False


def say(stream, text: str) -> None:
    if stream is not None:
        print(text, file=stream, flush=True)


# --- the output folder ----------------------------------------------------------------

def check_out(out, force: bool, flag: str = "--out") -> None:
    """Refuse an output folder that cannot be used; touches nothing. ``flag`` names the
    option in the message."""
    text = os.fspath(out)
    if not text.strip() or "\0" in text:
        raise ValueError(f"{flag} {text!r} is not a folder name")
    out = Path(text)
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise ValueError(f"{flag} {out} exists and is not a directory")
        if any(out.iterdir()) and not force:
            raise ValueError(f"{flag} {out} exists and is not empty (use --force to "
                             f"overwrite: the previous run is moved aside first)")
        if not os.access(out, os.W_OK | os.X_OK):
            raise ValueError(f"{flag} {out} is not writable")
        return
    parent = out.absolute().parent
    while not parent.exists():
        if parent.is_symlink():
            raise ValueError(f"{flag} {out}: {parent} is a broken symbolic link")
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{flag} {out}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {out}: cannot create it, {parent} is not writable")


def _make_out(out: Path, flag: str = "--out") -> list[Path]:
    """Create ``out`` (and missing parents); the folders created, outermost first."""
    created = []
    for p in reversed([out, *out.parents]):
        if not p.exists():
            created.append(p)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_created(created)
        raise ValueError(f"{flag} {out}: cannot create it ({exc.strerror or exc})") from None
    return created


def _remove_created(created: list[Path]) -> None:
    """Remove the folders this call created, if they are still empty (a refused call
    leaves nothing behind)."""
    for p in reversed(created):
        try:
            p.rmdir()
        except OSError:
            return


def _move_aside(out: Path) -> Path | None:
    """Move the run files (:data:`RUN_FILES`) of ``out`` into ``out/.previous-<n>``;
    nothing else is moved. None if there were none. ValueError (all moves undone) if a
    move fails."""
    present = [n for n in RUN_FILES if os.path.lexists(out / n)]
    if not present:
        return None
    n = 1
    while os.path.lexists(out / f"{PREVIOUS}{n}"):
        n += 1
    aside = out / f"{PREVIOUS}{n}"
    moved = []
    try:
        aside.mkdir()
        for name in present:
            os.rename(out / name, aside / name)
            moved.append(name)
    except OSError as exc:
        for name in reversed(moved):
            os.rename(aside / name, out / name)
        if aside.exists():
            aside.rmdir()
        raise ValueError(f"--force: cannot move the previous run in {out} aside "
                         f"({exc.strerror or exc}); nothing was changed") from None
    return aside


def _put_back(out: Path, aside: Path | None) -> None:
    """Undo :func:`_move_aside` after a new run failed before its first checkpoint: the
    new run's files go, the previous ones come back."""
    if aside is None or not aside.is_dir():
        return
    for name in RUN_FILES:
        p = out / name
        if os.path.lexists(p):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
    for p in aside.iterdir():
        os.rename(p, out / p.name)
    aside.rmdir()


def _discard(aside: Path | None, stream=None) -> None:
    if aside is not None and aside.is_dir():
        try:
            shutil.rmtree(aside)
        except OSError as exc:
            print(f"fe2dem: warning: could not delete the previous run {aside} ({exc})",
                  file=sys.stderr)


def _atomic_write(path: Path, text: str) -> None:
    from coupling.checkpoint import _atomic_text
    _atomic_text(path, text)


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
    except (ValueError, TypeError) as exc:
        raise ValueError(f"[material] {exc}") from None
    except RuntimeError as exc:
        if "preparation" not in str(exc) and "random sequential addition" not in str(exc):
            raise
        # a packing that cannot be prepared (too few spheres to fill a periodic cell)
        raise ValueError(f"[material] the REVs cannot be prepared with 'material.particles' "
                         f"= {case['material'].get('particles')}: {exc} (use more "
                         f"spheres; 20 or more)") from None
    opts = build_options(case)
    return problem, material, opts["loading"], opts["steps"], opts["newton"]


def run_case(case: dict, out, force: bool = False, progress=None, *,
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
    one's first checkpoint (module docstring). ``extra_materials``: {kind: factory}
    besides the built-in kinds (:mod:`coupling.material_kinds`). ``memory_share``: the
    fraction of the REVs this machine holds (MPI ranks elsewhere hold the rest).

    Everything is validated before ``out`` is touched: a refused call changes nothing.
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
    if isinstance(checkpoint_seconds, bool) or not isinstance(checkpoint_seconds, (int, float)) \
            or not (math.isfinite(checkpoint_seconds) and checkpoint_seconds >= 0):
        raise ValueError(f"checkpoint_seconds = {checkpoint_seconds!r} is out of range: "
                         f"valid is a finite number >= 0 [s]")
    size = check_memory(case, memory_share)
    if resume:
        manifest = ckpt.load_manifest(out, RUN_CSV_FILES)  # validated, nothing touched
        for name in RUN_FILES:  # a resume writes these: none may lead outside the run
            if os.path.lexists(out / name):
                ckpt._inside(out, name, f"--resume {out}:")
    else:
        manifest = None
        check_out(out, force)
    created = [] if resume else _make_out(out)
    if case["material"]["kind"] == "rev":
        m = case["material"]
        say(progress, f"preparing {size['n_gauss_points']} REVs ({m['realizations']} "
                      f"packing(s) of {m['particles']} spheres, cached on disk) ...")
    t_build = time.perf_counter()
    try:
        problem, material, program, steps, newton = build(case, extra_materials)
    except BaseException:
        _remove_created(created)
        raise
    if case["material"]["kind"] == "rev":
        say(progress, f"prepared in {time.perf_counter() - t_build:.1f} s; "
                      f"{size['n_gauss_points']} Gauss points, {problem.assembler.n_dofs} DOFs")
    closers = []
    start = None
    checkpointer = None
    aside = None
    first_checkpoint = {"step": None}
    reporter = _Progress(progress, program)
    try:
        if manifest is not None:
            where = f"--resume {out}: checkpoint manifest " \
                    f"{ckpt.checkpoint_dir(out) / ckpt.MANIFEST}:"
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
            ckpt.load_material(material, ckpt.checkpoint_dir(out), manifest["material"])
            ckpt.truncate_outputs(out, manifest)  # only now is anything changed
            if resumed_with:  # --with: the case the steps after the checkpoint run under
                previous = out / previous_case_name(manifest["step"])
                if not previous.exists():
                    os.replace(out / "case.toml", previous)
                _atomic_write(out / "case.toml", dump_toml(case))
        else:
            if force:
                aside = _move_aside(out)
            _atomic_write(out / "case.toml", dump_toml(case))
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
                _discard(aside)

        periodic = checkpoint_every > 0 or checkpoint_seconds > 0
        if periodic or signals:
            checkpointer = ckpt.Checkpointer(out, material, checkpoint_every,
                                             outputs=RUN_CSV_FILES,
                                             xdmf=case["output"]["xdmf"],
                                             n_points=problem.n_points, signals=signals,
                                             seconds=checkpoint_seconds,
                                             initial=periodic and manifest is None,
                                             increment=steps.initial_increment,
                                             on_written=written)
            if manifest is not None:
                checkpointer.last_step = manifest["step"]
            observers.append(checkpointer)
        result = run_steps(problem, material, program, steps, newton, observers, start=start)
    except BaseException:
        if aside is not None and first_checkpoint["step"] is None:
            for c in closers:  # the new run's files are closed before they go
                c.close()
            closers = []
            _put_back(out, aside)  # nothing of the previous run is lost
        raise
    finally:
        reporter.close()
        if checkpointer is not None:
            checkpointer.restore_signals()
        for c in closers:
            c.close()
        close = getattr(material, "close", None)
        if close is not None:  # an MPI farm releases its worker ranks here
            close()
    _discard(aside)
    result.signal = checkpointer.signal if checkpointer is not None else None
    if case["output"]["figures"]:
        _write_figures(out)
    summary = {"name": case["name"], "completed": result.completed, "reason": result.reason.name,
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
               **step_summary(result.steps)}
    _atomic_write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return result


# --- command line ---------------------------------------------------------------------

#: what ``--resume DIR --with CASE`` may change: how the run is solved and how far it
#: goes, not the specimen or its material. Whole tables, and these keys of [material] (the
#: REV's loading rate, relaxation and tangent: numerical settings of the REV call)
RESUME_TABLES = ("steps", "newton", "output")
RESUME_MATERIAL_KEYS = ("rate_pressure_floor", "inertial_number", "min_load_steps",
                        "max_load_steps", "relax_tol", "relax_max_steps", "check_every",
                        "tangent", "sliding_band", "coulomb_coupling", "perturbation",
                        "tangent_solver", "tangent_tol")
_RESUME_ALLOWED = (f"--with may change only [{'], ['.join(RESUME_TABLES)}], "
                   f"loading.axial_strain and material.{{{', '.join(RESUME_MATERIAL_KEYS)}}}")


def previous_case_name(step: int) -> str:
    """The file, in a run folder, of the case a ``--resume --with`` replaced at ``step``."""
    return f"case.to-step-{step}.toml"


def resume_changes(old: dict, new: dict, where: str) -> list[str]:
    """The keys (``table.key``) in which ``new`` differs from the run's case ``old``;
    raises ValueError naming the first change ``--resume --with`` does not allow: the
    specimen, the material (but :data:`RESUME_MATERIAL_KEYS`), the loading but its
    target ``axial_strain``, the name."""
    changed = []
    for table in sorted(set(old) | set(new)):
        a, b = old.get(table), new.get(table)
        if a == b:
            continue
        if not (isinstance(a, dict) and isinstance(b, dict)):
            raise ValueError(f"{where} '{table}' differs from the run's; {_RESUME_ALLOWED}")
        for key in sorted(set(a) | set(b)):
            if a.get(key) == b.get(key):
                continue
            allowed = (table in RESUME_TABLES
                       or (table == "loading" and key == "axial_strain")
                       or (table == "material" and key in RESUME_MATERIAL_KEYS))
            if not allowed:
                raise ValueError(f"{where} '{table}.{key}' = {b.get(key)!r} differs from the "
                                 f"run's {a.get(key)!r}: a resumed run keeps its specimen, "
                                 f"material and loading; {_RESUME_ALLOWED}")
            changed.append(f"{table}.{key}")
    return changed


def finished_run(out: Path) -> dict | None:
    """The summary of a run in ``out`` that ended by itself (completed, or stopped by its
    step controller): resuming it would change nothing. None if it was interrupted, killed
    (no summary) or the summary is unreadable."""
    path = out / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("interrupted") \
            or "completed" not in summary:
        return None
    return summary


def _launched_ranks() -> tuple[int, str | None]:
    """(ranks, variable) the launcher's environment announces (1, None without one)."""
    from coupling.farm import _LAUNCHER_SIZE_VARS
    for var in _LAUNCHER_SIZE_VARS:
        try:
            n = int(os.environ.get(var, ""))
        except ValueError:
            continue
        if n > 1:
            return n, var
    return 1, None


def _local_share() -> float:
    """The fraction of the MPI ranks on this machine (their REVs share its memory)."""
    n, _ = _launched_ranks()
    for var in ("MPI_LOCALNRANKS", "OMPI_COMM_WORLD_LOCAL_SIZE"):
        try:
            return min(1.0, int(os.environ[var]) / n)
        except (KeyError, ValueError, ZeroDivisionError):
            pass
    return 1.0


def mpi_world():
    """:func:`coupling.farm.world`, or a ValueError saying why MPI cannot start and which
    launcher to use (an Open MPI ``mpiexec`` on PATH starting this MPICH-linked mpi4py
    makes MPICH abort with 'unsupported PMI version', or gives N singletons that would
    each run the whole case into the same folder)."""
    from coupling.farm import world

    n, var = _launched_ranks()
    if n > 1 and os.environ.get("FE2DEM_MPI_CHECK", "1") != "0":
        launcher = "openmpi" if any(k.startswith("OMPI_") for k in os.environ) else \
            "mpich" if "PMI_RANK" in os.environ or "PMI_FD" in os.environ else None
        try:
            from mpi4py import _mpiabi
            library = _mpiabi._get_mpiabi()
        except Exception:  # private API: best effort only
            library = None
        if launcher and library and launcher != library:
            raise ValueError(f"this process was started by an {launcher} mpiexec "
                             f"({shutil.which('mpiexec') or 'on PATH'}) but mpi4py uses "
                             f"{library}: MPI cannot start ('unsupported PMI version'); "
                             f"{MPI_HINT}; set FE2DEM_MPI_CHECK=0 to skip this check")
    try:
        comm = world()
    except Exception as exc:  # mpi4py without a usable MPI library, MPI_Init failing
        raise ValueError(f"MPI could not start ({type(exc).__name__}: {exc}); "
                         f"{MPI_HINT}") from None
    if comm is None and n > 1:
        raise ValueError(f"launched as {n} ranks ({var} = {n}) but MPI sees one process: "
                         f"the mpiexec that started it ({shutil.which('mpiexec') or '?'}) "
                         f"is not the MPI of mpi4py; {MPI_HINT}")
    return comm


def _lost_steps(out: Path) -> str:
    """', its N committed steps recomputed' when ``out/steps.csv`` holds steps past 0."""
    try:
        with open(out / "steps.csv", newline="") as fh:
            n = sum(1 for _ in fh) - 2  # the header and step 0
    except OSError:
        return ""
    return f"; its {n} committed step(s) are recomputed" if n > 0 else ""


def run_command(args) -> int:
    """``fe2dem run``: rank 0 (or the only process) runs the case, worker ranks serve it."""
    from . import checkpoint as ckpt

    for flag, value in (("--out", args.out), ("--resume", args.resume)):
        if value is not None and (not value.strip() or "\0" in value):
            raise ValueError(f"{flag} {value!r} is not a folder name")
    changed = None  # the keys --with changes, on a resume
    if args.resume is not None:
        out = Path(args.resume)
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
        if not (out / "case.toml").is_file():
            raise ValueError(f"--resume {out}: {out / 'case.toml'} does not exist")
        case = load_case(out / "case.toml")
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
        restart = not (ckpt.checkpoint_dir(out) / ckpt.MANIFEST).is_file()
        if restart and changed is not None:
            raise ValueError(f"--resume {out} --with {args.with_case}: the run has no "
                             f"checkpoint to continue from; start CASE as a new run")
        if not restart:
            ckpt.load_manifest(out, RUN_CSV_FILES)  # every rank checks it before any REV is built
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
    share = _local_share()
    check_memory(case, share)
    comm = mpi_world()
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
    if restart:
        print(f"--resume {out}: no checkpoint yet (the run stopped before its first one, "
              f"e.g. during its step-0 evaluation{_lost_steps(out)}): starting it again "
              f"from {out / 'case.toml'}, as a fresh run of it", flush=True)
    try:
        result = run_case(case, out, force=args.force or restart,
                          progress=None if args.quiet else sys.stdout,
                          checkpoint_every=args.checkpoint_every,
                          checkpoint_seconds=args.checkpoint_seconds,
                          resume=args.resume is not None and not restart, signals=True,
                          resumed_with=changed,
                          memory_share=share)
    except BaseException as exc:
        if comm is None:
            raise
        # never leave worker ranks waiting: report as the serial run's top level does
        # (one line, the same exit code; a second signal is a KeyboardInterrupt:
        # "interrupted", 130, and the last checkpoint stands), then end every rank
        from .cli import report_error
        code = report_error(exc, getattr(args, "debug", False))
        if isinstance(exc, KeyboardInterrupt):
            print(f"fe2dem: continue with: fe2dem run --resume {out}", file=sys.stderr,
                  flush=True)
        sys.stderr.flush()
        comm.Abort(code)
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


def main(argv=None) -> int:
    """Same as ``fe2dem`` (:func:`coupling.cli.main`), kept for callers of this module."""
    from coupling.cli import main as cli_main
    return cli_main(argv)

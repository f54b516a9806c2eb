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

Safety: every input (case, flags, the manifest of a resume) is validated before ``DIR``
is touched or any REV prepared; the case's estimated memory is checked against the
available memory; a refused call leaves no folder behind (``a/new/../b`` is ``a/b``: no
``a/new`` is created). A run writes ``DIR/.fe2dem-run`` (its run id, also in
``summary.json``) before any other file: ``DIR`` must be new, empty, or a run folder so
marked, and never a filesystem root or a home directory. ``--force`` writes only into a
marked folder: it moves the previous run's own files (:data:`RUN_FILES` and the
``case.to-step-K.toml`` of a ``--with``) aside into ``DIR/.previous-<n>`` and deletes
them only once the new run has written its first checkpoint (or finished); if the new run
fails before that, they are put back. Files other than a run's own are never moved or
deleted (a ``checkpoint/`` holding other files, or a run file that is a link, a folder or
a FIFO, is refused). ``--resume`` refuses, before anything is touched, a manifest that is
not a regular file or whose digest does not match, record files (CSV) that are links or
whose checkpointed bytes differ from their digests, a ``case.toml`` that differs from the
case the checkpoint ran (the keys named; a ``--with`` stopped before its first
checkpoint is recognised by its ``case.to-step-K.toml``), and a checkpoint of an older
fe2dem (no digests). Under MPI every rank validates the input alike and rank 0 alone
reports a refusal, once; rank 0 checks the folder (or the checkpoint) before any rank
builds a REV and tells the workers, so that a refusal needs no MPI_Abort; nothing runs
past an MPI_Abort.

One process per run folder: a run (rank 0 under MPI) holds an exclusive ``flock`` on
``DIR`` itself (its directory descriptor; no file is written for it) from before it
reads the folder's state until it returns, released by the kernel however the process
ends; a second ``fe2dem run --out DIR`` or ``--resume DIR`` meanwhile is refused, naming
the process that holds it, and changes nothing.
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import stat
import sys
import time
from pathlib import Path

import numpy as np

from coupling.case import build_options, default_case, dump_toml, load_case
from coupling.sizes import check_memory
from coupling.files import file_kind, inside, open_regular
from coupling.manifest import (CHECKPOINT_DIR, CHECKPOINT_FILE, MANIFEST, canonical,
                               case_differences, checkpoint_dir, has_manifest, load_manifest,
                               truncate_outputs)
from coupling.material_kinds import MaterialContext, material_factory

__all__ = ["RUN_CSV_FILES", "RUN_FILES", "build", "run_case", "run_command", "add_parser",
           "main"]

# in CsvRecorder's argument order; a resume cuts them back to the checkpoint
RUN_CSV_FILES = ("newton.csv", "steps.csv", "attempts.csv")
# everything a run writes into its folder (what --force moves aside; nothing else is)
RUN_FILES = ("case.toml", *RUN_CSV_FILES, "fields.xdmf", "fields.h5", "fields.h5.corrupt",
             "summary.json", "reaction.png", "iterations.png", "residuals.png", "checkpoint")
PREVIOUS = ".previous-"  # DIR/.previous-<n>: a run moved aside by --force
MPI_HINT = ("use the MPI launcher of this environment, the MPICH of the mpich wheel: "
            f"{Path(sys.prefix) / 'bin' / 'mpiexec'} -n N fe2dem run ... (see README, "
            f"'Reliability')")


# the progress lines of a run (one permanent line per committed step, a live line on
# a terminal): coupling.progress
from coupling.progress import Progress as _Progress  # noqa: E402
from coupling.progress import duration as _duration  # noqa: E402,F401
from coupling.progress import warm_up_kernels as _warm_up_kernels  # noqa: E402


def say(stream, text: str) -> None:
    if stream is not None:
        print(text, file=stream, flush=True)


# --- the output folder ----------------------------------------------------------------

def real_out(out) -> Path:
    """``out`` as the folder it names: a path with ``..`` is resolved first (the kernel
    resolves ``a/b/../c`` through ``a/b``, which may not exist yet: creating it would leave
    an empty ``a/b`` behind, and ``a/c`` would be taken for new when it exists)."""
    out = Path(out)
    return Path(os.path.realpath(out)) if ".." in out.parts else out


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def check_out(out, force: bool, flag: str = "--out") -> None:
    """Refuse an output folder that cannot be used; touches nothing. ``flag`` names the
    option in the message."""
    text = os.fspath(out)
    if not text.strip() or "\0" in text:
        raise ValueError(f"{flag} {text!r} is not a folder name")
    shown, out = Path(text), real_out(text)
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise ValueError(f"{flag} {shown} exists and is not a directory")
        if any(out.iterdir()) and not force:
            raise ValueError(f"{flag} {shown} exists and is not empty (use --force to "
                             f"overwrite: the previous run is moved aside first)")
        if not os.access(out, os.W_OK | os.X_OK):
            raise ValueError(f"{flag} {shown} is not writable")
        return
    parent, missing = out.absolute().parent, [out.absolute().name]
    while not parent.exists():
        if parent.is_symlink():
            raise ValueError(f"{flag} {shown}: {parent} is a broken symbolic link")
        missing.append(parent.name)
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{flag} {shown}: {parent} is a file, not a folder")
    limit = _name_max(parent)
    for name in missing:
        if len(os.fsencode(name)) > limit:
            raise ValueError(f"{flag} {shown}: the folder name {name[:20]!r}... is "
                             f"{len(os.fsencode(name))} bytes long, longer than the file "
                             f"system allows ({limit}): use a shorter name")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {shown}: cannot create it, {parent} is not writable")


#: DIR/.fe2dem-run: written into a run folder before anything else of a run; only a
#: folder holding it (or a new or empty one) is ever written into by ``--force``
MARKER = ".fe2dem-run"
#: files of a run besides :data:`RUN_FILES`: the cases a ``--resume --with`` replaced
_RUN_FILE_PATTERN = re.compile(r"^case\.to-step-\d+\.toml$")


def run_marker(folder) -> dict | None:
    """The marker of a run folder fe2dem made (``{"run_id": ...}``), or None: no marker,
    or something else in its place (never opened unless a small regular file)."""
    path = Path(folder) / MARKER
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > 4096:
            return None
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        with os.fdopen(fd, "rb") as fh:
            marker = json.loads(fh.read(4097).decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(marker, dict) or marker.get("fe2dem") != "run folder" \
            or not isinstance(marker.get("run_id"), str):
        return None
    return marker


def _write_marker(out: Path) -> dict:
    """Mark ``out`` as a run folder fe2dem made (kept as it is if already marked)."""
    marker = run_marker(out)
    if marker is None:
        import uuid
        marker = {"fe2dem": "run folder", "run_id": uuid.uuid4().hex,
                  "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        _atomic_write(out / MARKER, json.dumps(marker) + "\n")
    return marker


def _protected(folder: Path) -> str | None:
    """Why ``folder`` (resolved) can never be a run folder: a filesystem root or a home
    directory; None otherwise."""
    if folder.parent == folder:
        return "a filesystem root"
    homes = {Path.home()}
    try:
        import pwd
        homes |= {Path(p.pw_dir) for p in pwd.getpwall() if p.pw_dir not in ("", "/")}
    except (ImportError, KeyError, OSError):
        pass
    if os.environ.get("HOME"):
        homes.add(Path(os.environ["HOME"]))
    for home in homes:
        try:
            if folder == home.resolve():
                return "a home directory"
        except (OSError, RuntimeError):
            continue
    return None


def _own_files(out: Path) -> list[str]:
    """The names of the files a run wrote in ``out`` (what ``--force`` moves aside)."""
    return [n for n in sorted(os.listdir(out)) if n in RUN_FILES or _RUN_FILE_PATTERN.match(n)]


def check_run_folder(out, force: bool, flag: str = "--out") -> None:
    """:func:`check_out`, and a run folder's own rules (touches nothing): never a
    filesystem root or a home directory; a folder that holds anything must be a run
    folder fe2dem made (:data:`MARKER`), and is written into only with ``force``, which
    then moves aside only the run's own files: a look-alike of a run file that fe2dem did
    not write (a user's ``case.toml`` or ``steps.csv``, a ``checkpoint/`` holding other
    files) is never moved or deleted."""
    check_out(out, force, flag)
    shown, out = Path(os.fspath(out)), real_out(out)
    real = Path(os.path.realpath(out))
    why = _protected(real)
    if why is not None:
        raise ValueError(f"{flag} {shown} is {why} ({real}): a run needs a folder of its "
                         f"own; give a new one, e.g. {flag} {shown / 'runs' / 'NAME'}")
    if not real.is_dir():
        return  # new
    entries = sorted(os.listdir(real))
    if not entries:
        return
    if run_marker(real) is None:
        listed = ", ".join(entries[:4]) + (", ..." if len(entries) > 4 else "")
        raise ValueError(f"{flag} {shown} is not a run folder fe2dem made (no {MARKER} "
                         f"in it; a run of an older fe2dem has none either) and holds "
                         f"{listed}: --force replaces only a run folder of fe2dem's; give "
                         f"a new or empty folder, or move those files away; nothing was "
                         f"changed")
    for name in _own_files(real):
        st = os.lstat(real / name)
        want_dir = name == CHECKPOINT_DIR
        if stat.S_ISLNK(st.st_mode) or stat.S_ISDIR(st.st_mode) != want_dir \
                or not (want_dir or stat.S_ISREG(st.st_mode)):
            raise ValueError(f"{flag} {shown}: {name} is {file_kind(st.st_mode)}, not what "
                             f"fe2dem writes there: --force does not move it; move it "
                             f"away first; nothing was changed")
        if want_dir:
            foreign = sorted(p for p in os.listdir(real / name)
                             if not CHECKPOINT_FILE.match(p))
            if foreign:
                raise ValueError(f"{flag} {shown}: {name}/ holds files that are not "
                                 f"fe2dem's checkpoint files ({', '.join(foreign[:4])}): "
                                 f"--force would delete them; move them away first; "
                                 f"nothing was changed")


def _make_out(out: Path, flag: str = "--out") -> list[Path]:
    """Create ``out`` (and missing parents); the folders created, outermost first."""
    out = real_out(out)
    created = []
    for p in reversed([out, *out.parents]):
        if not os.path.lexists(p):
            created.append(p)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_created(created)
        raise ValueError(f"{flag} {out}: cannot create it ({exc.strerror or exc})") from None
    return created


def _remove_created(created: list[Path]) -> None:
    """Remove the folders this call created, if they are still empty (a refused call
    leaves nothing behind); one never created (mkdir failed before it) is skipped."""
    for p in reversed(created):
        try:
            p.rmdir()
        except FileNotFoundError:
            continue
        except OSError:
            return


def _move_aside(out: Path) -> Path | None:
    """Move the run files (:data:`RUN_FILES`, and the cases a ``--with`` replaced) of
    ``out`` into ``out/.previous-<n>``; nothing else is moved. None if there were none.
    ValueError (all moves undone) if a move fails."""
    present = _own_files(out)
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
    for name in _own_files(out):
        p = out / name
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
    from coupling import checkpoint
    checkpoint.atomic_text(path, text)


_FOLDER_LOCKS: dict = {}  # resolved folder -> descriptor holding its flock (this process)


def _lock_holder(fd: int) -> str:
    """' (process N)' for the process holding a flock on the file of ``fd``, from
    /proc/locks where there is one; '' otherwise."""
    st = os.fstat(fd)
    want = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open("/proc/locks") as fh:
            for line in fh:
                parts = line.split()
                if len(parts) > 5 and parts[1] == "FLOCK" and parts[5] == want \
                        and parts[4] != str(os.getpid()):
                    return f" (process {parts[4]})"
    except OSError:
        pass
    return ""


def lock_run_folder(out, flag: str = "--out") -> bool:
    """Take this process's exclusive lock on the run folder ``out`` (an existing folder),
    held until :func:`unlock_run_folder` or the end of the process. True if taken now,
    False if this process holds it already; ValueError naming the holder if another
    process does (nothing is changed)."""
    import fcntl

    key = os.path.realpath(out)
    if key in _FOLDER_LOCKS:
        return False
    try:
        fd = os.open(key, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError as exc:
        raise ValueError(f"{flag} {out}: cannot open the folder to lock it "
                         f"({exc.strerror or exc})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _lock_holder(fd)
        os.close(fd)
        raise ValueError(f"{flag} {out}: another fe2dem run is writing into this folder"
                         f"{holder}; one process per run folder: wait for it to end (then "
                         f"--resume it if it was stopped), or use another folder; nothing "
                         f"was changed") from None
    except OSError:  # a file system without flock: nothing to hold
        os.close(fd)
        return False
    _FOLDER_LOCKS[key] = fd
    return True


def unlock_run_folder(out) -> None:
    fd = _FOLDER_LOCKS.pop(os.path.realpath(out), None)
    if fd is not None:
        os.close(fd)  # releases the flock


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
    if case["material"]["kind"] == "rev":  # the kernels first: a compile is said and timed
        _warm_up_kernels(case, _build_stream)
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


def check_rev_parameters(case: dict) -> None:
    """For ``material.kind = "rev"``: the [material] keys and values as the REVs will
    take them (:meth:`coupling.material.RevParams.from_dict`), checked before a REV is
    prepared or a word about one printed; ValueError naming the key otherwise."""
    if case["material"]["kind"] != "rev":
        return
    from coupling.material import RevParams
    try:
        RevParams.from_dict({k: v for k, v in case["material"].items() if k != "kind"})
    except (ValueError, TypeError) as exc:
        raise ValueError(f"[material] {exc}") from None


def run_case(case: dict, out, *args, **kwargs):
    """Run a resolved case into directory ``out``; returns the :class:`fem.RunResult`.
    The folder is locked for the whole call (:func:`lock_run_folder`); the rest is
    :func:`_run_case`'s."""
    out = real_out(out)
    held = os.path.realpath(out) in _FOLDER_LOCKS  # by the caller: the caller releases it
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
    one's first checkpoint (module docstring). ``extra_materials``: {kind: factory}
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
    check_rev_parameters(case)  # a typo in [material] before anything is said or made
    manifest = check_before_writing(case, out, force, resume, resumed_with)
    created = [] if resume else _make_out(out)
    if lock_run_folder(out):  # a folder new at the check: locked once it exists, and
        check_run_folder(out, force)  # checked again (another run may have been first)
    if manifest is not None:
        say(progress, f"resuming from step {manifest['step']} of {out} (its last "
                      f"checkpoint)" + (": rebuilding the REVs, then loading their states"
                                        if case["material"]["kind"] == "rev" else ""))
    if case["material"]["kind"] == "rev":
        m = case["material"]
        say(progress, f"preparing {size['n_gauss_points']} REVs ({m['realizations']} "
                      f"packing(s) of {m['particles']} spheres, cached on disk) ...")
    t_build = time.perf_counter()
    global _build_stream
    _build_stream = progress  # build() says there when the kernels compile
    try:
        problem, material, program, steps, newton = build(case, extra_materials)
    except BaseException:
        _remove_created(created)
        raise
    finally:
        _build_stream = None
    if case["material"]["kind"] == "rev":
        say(progress, f"prepared in {time.perf_counter() - t_build:.1f} s; "
                      f"{size['n_gauss_points']} Gauss points, {problem.assembler.n_dofs} DOFs")
    closers = []
    start = None
    checkpointer = None
    failure = None  # the exception the run failed with, if any
    aside = None
    first_checkpoint = {"step": None}
    reporter = _Progress(progress, program)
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
                _atomic_write(out / "case.toml", dump_toml(case))
        else:
            if force:
                aside = _move_aside(out)
            _write_marker(out)  # before any other file: the folder is a run's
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
            released = close()  # False: a worker did not answer (MPI_Abort ends it)
            if failure is not None and released is not False:
                failure.fe2dem_ranks_released = True  # no MPI_Abort needed
    _discard(aside)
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
               **step_summary(result.steps)}
    _atomic_write(out / "summary.json", json.dumps(summary, indent=2) + "\n")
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


def check_before_writing(case: dict, out, force: bool = False, resume: bool = False,
                         resumed_with: list[str] | None = None) -> dict | None:
    """What :func:`run_case` refuses before it touches ``out``: the folder
    (:func:`check_run_folder`), or for ``resume`` the checkpoint's manifest, its case and
    the run's own files; touches nothing. The manifest of a resume (None otherwise)."""
    out = real_out(out)
    if not resume:
        check_run_folder(out, force)
        return None
    manifest = load_manifest(out, RUN_CSV_FILES)  # validated, nothing touched
    check_resumed_case(out, manifest, case, resumed_with)
    _check_run_files(out)
    _check_csv_headers(out)
    return manifest


def _check_run_files(out: Path) -> None:
    """Before a resume writes into ``out``: each of the run's own files is what fe2dem
    wrote there (a regular file; ``checkpoint`` a folder), inside the run, never a
    symbolic link (a resume would write through it) nor a FIFO (it would block)."""
    for name in _own_files(out):
        path = out / name
        inside(out, name, f"--resume {out}:")  # a link out of the run, named so
        st = os.lstat(path)
        ok = stat.S_ISDIR(st.st_mode) if name == CHECKPOINT_DIR else stat.S_ISREG(st.st_mode)
        if not ok:
            raise ValueError(f"--resume {out}: {path} is {file_kind(st.st_mode)}, not the "
                             f"{'folder' if name == CHECKPOINT_DIR else 'regular file'} "
                             f"fe2dem wrote there; nothing was changed")


def _check_csv_headers(out: Path) -> None:
    """Before a resume appends rows: each CSV file's header names the columns this
    version records (rows of other columns under it would misalign every later row)."""
    import csv
    import io

    from fem.records import ADDED_COLUMNS, ATTEMPT_COLUMNS, NEWTON_COLUMNS, STEP_COLUMNS
    for name, columns in zip(RUN_CSV_FILES, (NEWTON_COLUMNS, STEP_COLUMNS, ATTEMPT_COLUMNS)):
        try:
            head = _read_regular(out / name, 1 << 16).split(b"\n", 1)[0].decode("utf-8")
            header = next(csv.reader(io.StringIO(head)), [])
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise ValueError(f"--resume {out}: cannot read the header of {name} ({exc})") \
                from None
        older = tuple(c for c in columns if c in header or c not in ADDED_COLUMNS.get(name, ()))
        if tuple(header) not in (tuple(columns), older):  # an earlier version's file: older
            lacks = [c for c in columns if c not in header]
            how = f"it lacks {', '.join(lacks[:5])}" if lacks else "other or more columns"
            raise ValueError(f"--resume {out}: {name} was written with other columns than "
                             f"this fe2dem records ({how}): rows appended to it would not "
                             f"line up; start the case again in a new folder; nothing was "
                             f"changed")


def _with_new_defaults(ran: dict) -> dict:
    """The case a checkpoint ran, with the defaults of keys this fe2dem has and its
    version had not (a key is added with the default that keeps the earlier behaviour, e.g.
    ``material.capped_load = "refuse"``): resolved again, as ``case.toml`` is on a resume.
    As it was where it no longer resolves (then every difference is reported)."""
    from coupling.case import resolve_case
    try:
        return resolve_case(json.loads(json.dumps(ran)))
    except (ValueError, TypeError, KeyError):
        return ran


def check_resumed_case(out: Path, manifest: dict, case: dict, resumed_with=None) -> None:
    """The case a resume continues under against the case its checkpoint ran (the
    manifest's ``case``): the same, or (``resumed_with``: a ``--resume --with``) changed
    only where ``--with`` may change it. ValueError naming the keys otherwise."""
    ran = canonical(_with_new_defaults(manifest["case"]))
    if resumed_with:
        resume_changes(ran, canonical(case), f"--resume {out} --with:")
        return
    changed = case_differences(ran, case)
    if changed:
        raise ValueError(f"--resume {out}: {out / 'case.toml'} differs from the case its "
                         f"checkpoint (step {manifest['step']}) ran, in "
                         f"{', '.join(changed[:8])}{', ...' if len(changed) > 8 else ''}: "
                         f"a run's case.toml is not edited (the case it ran is in "
                         f"{checkpoint_dir(out) / MANIFEST}, 'case'); to "
                         f"continue under other solver settings, restore it and give "
                         f"--resume {out} --with CASE; nothing was changed")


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


def _case_toml_changes(out: Path, manifest: dict, case: dict) -> list[str] | None:
    """None where ``DIR/case.toml`` (``case``) is the case the checkpoint ran; the keys
    it changes where it is the case of a ``--resume --with`` stopped before its first
    checkpoint (the case it replaced, ``DIR/case.to-step-K.toml``, is the checkpoint's,
    and it changes only what ``--with`` may); ValueError naming the keys otherwise (an
    edited ``case.toml``)."""
    if not case_differences(manifest["case"], case):
        return None
    previous = out / previous_case_name(manifest["step"])
    try:
        if stat.S_ISREG(os.lstat(previous).st_mode) and \
                not case_differences(manifest["case"], load_case(previous)):
            return resume_changes(canonical(manifest["case"]), canonical(case),
                                  f"--resume {out}:")
    except (OSError, ValueError):
        pass
    check_resumed_case(out, manifest, case)  # raises, naming the keys
    return None


def _read_regular(path: Path, limit: int = 1 << 26) -> bytes:
    """The bytes of regular file ``path`` (OSError otherwise: never blocks on a FIFO)."""
    try:
        fd = open_regular(path, str(path))
    except ValueError as exc:
        raise OSError(str(exc)) from None
    with os.fdopen(fd, "rb") as fh:
        return fh.read(limit)


def finished_run(out: Path) -> dict | None:
    """The summary of a run in ``out`` that ended by itself (completed, or stopped by its
    step controller): resuming it would change nothing. None if it was interrupted, killed
    (no summary) or the summary is unreadable."""
    path = out / "summary.json"
    try:
        summary = json.loads(_read_regular(path).decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(summary, dict) or summary.get("interrupted") \
            or "completed" not in summary:
        return None
    return summary


def _launched_ranks() -> tuple[int, str | None]:
    """(ranks, variable) the launcher's environment announces (1, None without one)."""
    from coupling.farm import LAUNCHER_SIZE_VARS
    for var in LAUNCHER_SIZE_VARS:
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
        n = _read_regular(out / "steps.csv", 1 << 30).count(b"\n") - 2  # header, step 0
    except OSError:
        return ""
    return f"; its {n} committed step(s) are recomputed" if n > 0 else ""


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
            pending = _case_toml_changes(out, manifest, own_case)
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
    share = _local_share()
    check_memory(case, share)
    comm = mpi_world()
    if comm is not None:
        from coupling.farm import rank_timeout
        rank_timeout()  # FE2DEM_RANK_TIMEOUT checked alike on every rank
    if comm is not None and case["material"]["kind"] != "rev":
        # only REVs are farmed: N ranks would run N copies into the same directory
        raise ValueError(f"material.kind = {case['material']['kind']!r} runs in one process; "
                         f"launch it without mpiexec (only kind = 'rev' uses MPI ranks)")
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
            _worker_failed(comm, exc, getattr(args, "debug", False))
        return 0
    if comm is not None:
        # rank 0 alone writes the folder: it checks it before any rank builds a REV and
        # tells the workers, so that a refusal is one line and no MPI_Abort
        try:
            if Path(out).is_dir():  # held until this process ends
                lock_run_folder(out, "--resume" if args.resume is not None else "--out")
            check_before_writing(case, out, args.force or restart, resume, changed)
        except BaseException as exc:
            from .cli import _describe
            comm.bcast(_describe(exc)[1], root=0)
            raise
        comm.bcast(0, root=0)
    if restart:
        print(f"--resume {out}: no checkpoint yet (the run stopped before its first one, "
              f"e.g. during its step-0 evaluation{_lost_steps(out)}): starting it again "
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
        from .cli import report_error
        code = report_error(exc, getattr(args, "debug", False))
        if isinstance(exc, KeyboardInterrupt):
            print(f"fe2dem: continue with: fe2dem run --resume {out}", file=sys.stderr,
                  flush=True)
        sys.stderr.flush()
        if getattr(exc, "fe2dem_ranks_released", False):
            return code  # the farm released every worker: every rank ends by itself
        _abort(comm, code)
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


#: seconds a worker rank that failed waits for rank 0 to report and end the run (rank 0
#: fails alike: building the REVs is collective, its errors reach every rank) before it
#: reports its own error and ends the run itself
WORKER_GRACE = 30.0
ABORT_FLUSH = 0.5  # seconds between a rank's last line and its MPI_Abort


def _abort(comm, code: int):
    """End every rank with ``code``; never returns (MPI_Abort may return before the
    launcher has ended this process: nothing may run after it)."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        # let the launcher forward what this rank wrote before MPI_Abort tears the job
        # down (MPICH's proxies may drop a rank's last lines otherwise)
        time.sleep(ABORT_FLUSH)
        comm.Abort(code)
    finally:
        os._exit(code)


def _worker_failed(comm, exc: BaseException, debug: bool = False):
    """A worker rank's exception: rank 0 has the same one (the case is validated alike
    on every rank, the REV preparation's errors are gathered to every rank) and reports
    it once, then ends every rank; should it not within :data:`WORKER_GRACE` seconds,
    this rank reports its own and ends the run. Never returns."""
    from .cli import _describe, _error_line
    deadline = time.monotonic() + WORKER_GRACE
    while time.monotonic() < deadline:
        time.sleep(0.05)
    message, code = _describe(exc)
    _error_line(f"rank {comm.Get_rank()}: {message}")
    if debug:
        import traceback
        traceback.print_exception(exc)
    _abort(comm, code)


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

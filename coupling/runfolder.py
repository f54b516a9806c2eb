"""A run's output folder: what may be written into, made, moved aside, and locked.

A refused call leaves no folder behind (``a/new/../b`` is ``a/b``: no ``a/new`` is
created: :func:`real_out`). A run writes ``DIR/.fe2dem-run`` (:data:`MARKER`: its run id,
also in ``summary.json``) before any other file: ``DIR`` must be new, empty, or a run
folder so marked, and never a filesystem root or a home directory
(:func:`check_run_folder`). ``--force`` writes only into a marked folder: it moves the
previous run's own files (:data:`RUN_FILES` and the ``case.to-step-K.toml`` of a
``--with``) aside into ``DIR/.previous-<n>`` (:func:`move_aside`) and deletes them only
once the new run has written its first checkpoint (or finished: :func:`discard`); if the
new run fails before that, they are put back (:func:`put_back`). Files other than a run's
own are never moved or deleted (a ``checkpoint/`` holding other files, or a run file that
is a link, a folder or a FIFO, is refused).

One process per run folder: a run (rank 0 under MPI) holds an exclusive ``flock`` on
``DIR`` itself (its directory descriptor; no file is written for it) from before it
reads the folder's state until it returns, released by the kernel however the process
ends (:func:`lock_run_folder`); a second ``fe2dem run --out DIR`` or ``--resume DIR``
meanwhile is refused, naming the process that holds it, and changes nothing.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import stat
import sys
import time
from pathlib import Path

from coupling import checkpoint
from coupling.files import file_kind, open_regular
from coupling.manifest import CHECKPOINT_DIR, CHECKPOINT_FILE

__all__ = ["RUN_CSV_FILES", "RUN_FILES", "PREVIOUS", "MARKER", "real_out", "check_out",
           "run_marker", "write_marker", "own_files", "check_run_folder", "make_out",
           "remove_created", "move_aside", "put_back", "discard", "atomic_write",
           "read_regular", "lock_run_folder", "holds_lock", "unlock_run_folder"]

# in CsvRecorder's argument order; a resume cuts them back to the checkpoint
RUN_CSV_FILES = ("newton.csv", "steps.csv", "attempts.csv")
# everything a run writes into its folder (what --force moves aside; nothing else is)
RUN_FILES = ("case.toml", *RUN_CSV_FILES, "fields.xdmf", "fields.h5", "fields.h5.corrupt",
             "summary.json", "reaction.png", "iterations.png", "residuals.png", "checkpoint")
PREVIOUS = ".previous-"  # DIR/.previous-<n>: a run moved aside by --force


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


def write_marker(out: Path) -> dict:
    """Mark ``out`` as a run folder fe2dem made (kept as it is if already marked)."""
    marker = run_marker(out)
    if marker is None:
        import uuid
        marker = {"fe2dem": "run folder", "run_id": uuid.uuid4().hex,
                  "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        atomic_write(out / MARKER, json.dumps(marker) + "\n")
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


def own_files(out: Path) -> list[str]:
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
    for name in own_files(real):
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


def make_out(out: Path, flag: str = "--out") -> list[Path]:
    """Create ``out`` (and missing parents); the folders created, outermost first."""
    out = real_out(out)
    created = []
    for p in reversed([out, *out.parents]):
        if not os.path.lexists(p):
            created.append(p)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        remove_created(created)
        raise ValueError(f"{flag} {out}: cannot create it ({exc.strerror or exc})") from None
    return created


def remove_created(created: list[Path]) -> None:
    """Remove the folders this call created, if they are still empty (a refused call
    leaves nothing behind); one never created (mkdir failed before it) is skipped."""
    for p in reversed(created):
        try:
            p.rmdir()
        except FileNotFoundError:
            continue
        except OSError:
            return


def move_aside(out: Path) -> Path | None:
    """Move the run files (:data:`RUN_FILES`, and the cases a ``--with`` replaced) of
    ``out`` into ``out/.previous-<n>``; nothing else is moved. None if there were none.
    ValueError (all moves undone) if a move fails."""
    present = own_files(out)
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


def put_back(out: Path, aside: Path | None) -> None:
    """Undo :func:`move_aside` after a new run failed before its first checkpoint: the
    new run's files go, the previous ones come back."""
    if aside is None or not aside.is_dir():
        return
    for name in own_files(out):
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    for p in aside.iterdir():
        os.rename(p, out / p.name)
    aside.rmdir()


def discard(aside: Path | None, stream=None) -> None:
    """Delete the previous run :func:`move_aside` kept (a warning if it cannot)."""
    if aside is not None and aside.is_dir():
        try:
            shutil.rmtree(aside)
        except OSError as exc:
            print(f"fe2dem: warning: could not delete the previous run {aside} ({exc})",
                  file=sys.stderr)


def atomic_write(path: Path, text: str) -> None:
    """``text`` to ``path`` atomically (:func:`coupling.checkpoint.atomic_text`)."""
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


def holds_lock(out) -> bool:
    """Whether this process holds the lock of run folder ``out`` (:func:`lock_run_folder`)."""
    return os.path.realpath(out) in _FOLDER_LOCKS


def unlock_run_folder(out) -> None:
    fd = _FOLDER_LOCKS.pop(os.path.realpath(out), None)
    if fd is not None:
        os.close(fd)  # releases the flock


def read_regular(path: Path, limit: int = 1 << 26) -> bytes:
    """The bytes of regular file ``path`` (OSError otherwise: never blocks on a FIFO)."""
    try:
        fd = open_regular(path, str(path))
    except ValueError as exc:
        raise OSError(str(exc)) from None
    with os.fdopen(fd, "rb") as fh:
        return fh.read(limit)

"""Checkpoint and restart of a run: nothing is lost to a killed job.

Layout (``DIR`` is the run's output directory, files of committed step ``s``)::

    DIR/checkpoint/manifest.json           written last; names every file below
    DIR/checkpoint/fe_s<s>.npz             u: the committed FE displacement
    DIR/checkpoint/rev_s<s>_g<lo>-<hi>.npz REV states of Gauss points lo..hi-1 (one file
                                           per rank block; keys "rev<g>/<array>")
    DIR/checkpoint/material_s<s>.npz       state_dict() of a material without blocks

Protocol (:meth:`Checkpointer.write`): every rank writes its own REV block (under MPI
through the farm's ``checkpoint`` command, so worker ranks take part), then rank 0 writes
the FE file and finally the manifest; every file goes to a temporary name, is fsync'ed and
renamed (``os.replace``), so a kill at any moment leaves the previous manifest and every
file it names intact. Files of older checkpoints are deleted only after the new manifest
is in place. The manifest holds the step controller state (step, time, increment, last
reason, every step record so far), the resolved case the run ran, for each CSV file its
byte size, row count and SHA-256 digest of those bytes at that step, the number of XDMF
steps, the Gauss-point ranges of the REV files, and a SHA-256 digest of all of it
(``digest``): on resume every rank reads the Gauss points it owns from whichever files
hold them, so any number of ranks can continue a checkpoint written by any other number.

Resume (:func:`load_manifest`, :func:`truncate_outputs`): the manifest must be a regular
file (never opened if it is a FIFO, a folder or a symbolic link) whose digest matches its
content; every CSV file must be a regular file (never a symbolic link) at least as long as
at the checkpoint, whose checkpointed bytes have the recorded digest. All of it is checked
before anything is touched, and again, from the open file, right before the CSV files are
cut back to their size at the checkpoint (a killed run may have written rows past it); the
XDMF series is cut to its step count, and :func:`fem.run_steps` continues from the saved
controller state; the records and fields are then bitwise those of the uninterrupted run
(wall times aside). A manifest of an older format (no digests) is refused: its records
cannot be verified.

Signals: :class:`Checkpointer` turns the first SIGTERM/SIGINT into "write a checkpoint at
the next committed step and stop" (exit code 128 + signal number: 143, 130); a second one
interrupts at once (the last checkpoint is still intact). A checkpoint that cannot be
written (a full disk, a rank's I/O error) is reported and skipped: the previous one stands
and the run goes on.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import signal
import stat
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["CHECKPOINT_DIR", "MANIFEST", "Checkpointer", "load_manifest", "validate_manifest",
           "has_manifest", "load_state", "case_differences",
           "truncate_outputs", "write_block", "read_blocks", "atomic_savez",
           "save_material", "load_material"]

CHECKPOINT_DIR = "checkpoint"
MANIFEST = "manifest.json"
FORMAT = 2  # 2: digests of the manifest, of the CSV records and the case it ran
#: the checkpoint folder's own files (anything else in it is not fe2dem's)
CHECKPOINT_FILE = re.compile(
    r"^(manifest\.json|fe_s\d+\.npz|material_s\d+\.npz|rev_s\d+_g\d+-\d+\.npz"
    r"|\..+\.tmp)$")


# --- atomic files ---------------------------------------------------------------------

def _fsync_dir(directory) -> None:
    try:
        fd = os.open(os.fspath(directory), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic(path, write) -> None:
    """Call ``write(file object)`` on a temporary file next to ``path``, fsync, rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        from rev.files import new_file_mode
        os.fchmod(fd, new_file_mode())  # the user's umask, not mkstemp's 0o600
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    _fsync_dir(path.parent)


def atomic_savez(path, arrays: dict) -> None:
    """``np.savez`` to ``path`` atomically (temporary name, fsync, rename)."""
    _atomic(path, lambda fh: np.savez(fh, **arrays))


def _atomic_text(path, text: str) -> None:
    _atomic(path, lambda fh: fh.write(text.encode()))


# --- REV blocks -----------------------------------------------------------------------

def write_block(directory, tag: int, lo: int, hi: int, state: dict) -> dict | None:
    """Write the states of Gauss points [lo, hi) (keys ``rev<g>/...``); its description."""
    if hi <= lo:
        return None
    name = f"rev_s{tag:06d}_g{lo}-{hi}.npz"
    atomic_savez(Path(directory) / name, state)
    return {"file": name, "lo": int(lo), "hi": int(hi)}


def read_blocks(directory, blocks: list, gauss_ids) -> dict:
    """The ``rev<g>/...`` entries of the Gauss points ``gauss_ids`` from the block files."""
    wanted = {int(g) for g in gauss_ids}
    out: dict = {}
    for block in blocks:
        mine = {g for g in wanted if block["lo"] <= g < block["hi"]}
        if not mine:
            continue
        prefixes = tuple(f"rev{g}/" for g in sorted(mine))
        with np.load(Path(directory) / block["file"], allow_pickle=False) as data:
            for key in data.files:
                if key.startswith(prefixes):
                    out[key] = data[key]
        wanted -= mine
    if wanted:
        raise ValueError(f"checkpoint: no REV state for Gauss point(s) {sorted(wanted)[:10]}")
    return out


# --- materials ------------------------------------------------------------------------

def save_material(material, directory, tag: int) -> dict:
    """Write the committed state of ``material``; a JSON-able description of the files.

    A material with ``save_checkpoint(directory, tag)`` (the REV farms: every rank writes
    its own block) does it itself; any other one is saved from ``state_dict()``.
    """
    own = getattr(material, "save_checkpoint", None)
    if own is not None:
        return own(directory, tag)
    name = f"material_s{tag:06d}.npz"
    atomic_savez(Path(directory) / name, material.state_dict())
    return {"kind": "state_dict", "file": name}


def _check_state(path: Path, state: dict, expected: dict) -> None:
    """``state`` (read from ``path``) has the arrays of ``expected`` (the state_dict() of
    the freshly built material): the same names, shapes and dtypes; ValueError naming the
    first difference."""
    lacks = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if lacks or extra:
        raise ValueError(f"checkpoint file {path} does not hold this material's state: "
                         f"it lacks {', '.join(lacks) or 'nothing'} and holds "
                         f"{', '.join(extra) or 'nothing'} besides")
    for key, want in expected.items():
        want, got = np.asarray(want), state[key]
        if got.shape != want.shape or got.dtype != want.dtype:
            raise ValueError(f"checkpoint file {path}: '{key}' is {got.dtype} {got.shape}, "
                             f"this material's is {want.dtype} {want.shape}")
        if np.issubdtype(got.dtype, np.floating) and np.all(np.isfinite(want)) \
                and not np.all(np.isfinite(got)):
            raise ValueError(f"checkpoint file {path}: '{key}' holds non-finite values")


def load_material(material, directory, description: dict) -> None:
    """Restore ``material`` from the files of ``description`` (:func:`save_material`).
    ValueError naming the file if it does not hold this material's state (other arrays,
    shapes or dtypes: a damaged or foreign file); nothing of the material changes then."""
    own = getattr(material, "load_checkpoint", None)
    if description.get("kind") == "state_dict":
        path = Path(directory) / description["file"]
        try:
            with np.load(path, allow_pickle=False) as data:
                state = {k: data[k] for k in data.files}
        except (OSError, ValueError, EOFError, KeyError) as exc:  # not an .npz of arrays
            raise ValueError(f"checkpoint file {path} cannot be read ({exc})") from None
        _check_state(path, state, material.state_dict())
        try:
            material.load_state_dict(state)
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise ValueError(f"checkpoint file {path} does not hold this material's state "
                             f"({type(exc).__name__}: {exc})") from None
        return
    if own is None:
        raise ValueError(f"checkpoint: the material cannot read a {description.get('kind')!r} "
                         f"checkpoint")
    own(directory, description)


def _files_of(description: dict) -> list[str]:
    if "file" in description:
        return [description["file"]]
    return [b["file"] for b in description.get("blocks", [])]


# --- the manifest ---------------------------------------------------------------------

def _json_default(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(f"cannot write {type(value).__name__} to a checkpoint")


def checkpoint_dir(out) -> Path:
    return Path(out) / CHECKPOINT_DIR


MAX_MANIFEST_BYTES = 1 << 30  # every step record of a long run, far below this


def _inside(root: Path, name, what: str) -> Path:
    """``root / name`` resolved (symbolic links followed), refused unless it lies inside
    ``root``: a manifest never makes a resume touch a file outside its run."""
    if not isinstance(name, str) or not name or "\0" in name:
        raise ValueError(f"{what} {name!r} is not a file name")
    if os.path.isabs(name) or ".." in Path(name).parts:
        raise ValueError(f"{what} {name!r} is not a path inside the run folder")
    root = Path(root).resolve()
    path = (root / name).resolve()
    if path == root or root not in path.parents:
        raise ValueError(f"{what} {name!r} resolves to {path}, outside {root}")
    return path


def _kind(mode: int) -> str:
    """What a file of mode ``mode`` is, in words."""
    for test, words in ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISDIR, "a folder"),
                        (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                        (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                        (stat.S_ISREG, "a regular file")):
        if test(mode):
            return words
    return "not a regular file"


def open_regular(path, what: str, flags: int = os.O_RDONLY) -> int:
    """A descriptor of the regular file ``path``: never follows a symbolic link (the last
    component), never blocks on a FIFO or a device (checked with ``lstat`` before it is
    opened, and with ``fstat`` after). ValueError naming ``what`` otherwise."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise ValueError(f"{what} is missing") from None
    except OSError as exc:
        raise ValueError(f"{what}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{what} is {_kind(st.st_mode)}, not a regular file")
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ValueError(f"{what}: {exc.strerror or exc}") from None
    now = os.fstat(fd)
    if not stat.S_ISREG(now.st_mode) or (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
        os.close(fd)
        raise ValueError(f"{what} changed while it was opened")
    return fd


def _digest_prefix(fd: int, size: int, hasher=None, start: int = 0):
    """(hasher, newlines) of bytes [start, size) of ``fd`` fed to ``hasher`` (a new SHA-256
    by default); ValueError if the file ends before ``size``."""
    hasher = hasher if hasher is not None else hashlib.sha256()
    rows, pos = 0, start
    while pos < size:
        chunk = os.pread(fd, min(1 << 20, size - pos), pos)
        if not chunk:
            raise ValueError(f"ends at byte {pos}, before byte {size}")
        hasher.update(chunk)
        rows += chunk.count(b"\n")
        pos += len(chunk)
    return hasher, rows


def manifest_digest(manifest: dict) -> str:
    """SHA-256 of a manifest's content (all but its ``digest``), as canonical JSON: any
    edit of the file, even a consistent one, changes it."""
    body = {k: v for k, v in manifest.items() if k != "digest"}
    text = json.dumps(body, sort_keys=True, default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()


def _canonical(case) -> object:
    """A case as the manifest holds it (JSON types: lists, not tuples)."""
    return json.loads(json.dumps(case, default=_json_default))


def case_differences(old, new) -> list[str]:
    """The keys (``table.key``, or ``table`` / ``key`` at the top) in which case ``new``
    differs from case ``old`` (both resolved cases, compared as JSON)."""
    old, new = _canonical(old), _canonical(new)
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return [] if old == new else ["(the whole case)"]
    keys = []
    for table in sorted(set(old) | set(new)):
        a, b = old.get(table), new.get(table)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            keys += [f"{table}.{k}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        else:
            keys.append(table)
    return keys


def _int(manifest: dict, key: str, lo: int, hi: int) -> int:
    value = manifest.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"'{key}' = {value!r}: valid is an integer in [{lo}, {hi}]")
    return value


def _finite(manifest: dict, key: str, positive: bool) -> float:
    value = manifest.get(key)
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) \
        and math.isfinite(value) and (value > 0 if positive else value >= 0)
    if not ok:
        raise ValueError(f"'{key}' = {value!r}: valid is a finite number "
                         f"{'> 0' if positive else '>= 0'}")
    return float(value)


def _check_npz(path: Path, keys=()) -> None:
    """A complete .npz: a zip whose every member passes its CRC, holding ``keys``."""
    import zipfile
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
            names = set(z.namelist())
    except (OSError, zipfile.BadZipFile, EOFError, ValueError) as exc:
        raise ValueError(f"{path.name} is not a complete .npz file ({exc})") from None
    if bad is not None:
        raise ValueError(f"{path.name}: member {bad} is corrupt (CRC)")
    missing = [k for k in keys if f"{k}.npy" not in names]
    if missing:
        raise ValueError(f"{path.name} lacks the array(s) {missing}")


def _reason_names():
    from fem.strategies import StepReason  # the solver's reasons and the controller's
    return StepReason


def validate_manifest(out, manifest, outputs=None) -> dict:
    """Check a parsed manifest of run ``out`` against its schema; ValueError (without the
    ``--resume`` prefix) naming the first bad entry. ``outputs``: the output names the
    caller expects (the manifest must list exactly those)."""
    out = Path(out)
    if not isinstance(manifest, dict):
        raise ValueError(f"the manifest is a {type(manifest).__name__}, not a JSON object")
    fmt = manifest.get("format")
    if isinstance(fmt, int) and not isinstance(fmt, bool) and 1 <= fmt < FORMAT:
        raise ValueError(f"checkpoint format {fmt} was written by an older fe2dem, whose "
                         f"checkpoints carry no digests of their records: this one cannot "
                         f"verify them and does not continue it (start the case again: "
                         f"fe2dem run {out / 'case.toml'} --out NEW_DIR)")
    required = ("format", "step", "time", "increment", "reason", "n_points", "fe",
                "material", "outputs", "xdmf_steps", "records", "case", "digest")
    missing = [k for k in required if k not in manifest]
    if missing:
        raise ValueError(f"the manifest lacks {missing}")
    if fmt != FORMAT or isinstance(fmt, bool):
        raise ValueError(f"checkpoint format {fmt!r}, expected {FORMAT}")
    step = _int(manifest, "step", 0, 10**9)
    t = _finite(manifest, "time", positive=False)
    _finite(manifest, "increment", positive=True)
    n_points = _int(manifest, "n_points", 1, 10**12)
    _int(manifest, "xdmf_steps", 0, step + 1)
    Reason = _reason_names()
    reason = manifest["reason"]
    if not isinstance(reason, str) or reason not in Reason.__members__ \
            or not Reason[reason].committed:
        raise ValueError(f"'reason' = {reason!r} is not the reason of a committed step "
                         f"(valid: {[r.name for r in Reason if r.committed]})")
    records = manifest["records"]
    if not isinstance(records, list) or len(records) != step + 1:
        raise ValueError(f"'records' must list the {step + 1} step records of step 0.."
                         f"{step}, got {len(records) if isinstance(records, list) else records!r}")
    for i, rec in enumerate(records):
        if not isinstance(rec, dict) or rec.get("step") != i or \
                rec.get("reason") not in (("INITIAL",) if i == 0 else Reason.__members__):
            raise ValueError(f"'records'[{i}] is not the record of step {i}")
    if records[-1].get("time", t) != t:
        raise ValueError(f"'time' = {t!r} differs from the last record's "
                         f"{records[-1].get('time')!r}")
    ckdir = checkpoint_dir(out)
    _inside(out, CHECKPOINT_DIR, "the checkpoint folder")
    fe = _inside(ckdir, manifest["fe"], "'fe'")
    if fe.parent != ckdir.resolve():
        raise ValueError(f"'fe' {manifest['fe']!r} is not a file of {ckdir}")
    material = manifest["material"]
    if not isinstance(material, dict):
        raise ValueError(f"'material' = {material!r} is not a JSON object")
    files = [(fe, ("u",))]
    if material.get("kind") == "state_dict":
        path = _inside(ckdir, material.get("file"), "'material.file'")
        if path == fe:
            raise ValueError(f"'material.file' {material.get('file')!r} is the FE file "
                             f"('fe'), not the material's")
        files.append((path, ()))
    elif material.get("kind") == "rev_blocks":
        blocks = material.get("blocks")
        if material.get("n_points") != n_points or not isinstance(blocks, list):
            raise ValueError("'material' rev_blocks: 'n_points' and 'blocks' do not describe "
                             f"{n_points} Gauss points")
        covered = 0
        for b in sorted((b for b in blocks if isinstance(b, dict)),
                        key=lambda b: b.get("lo") if isinstance(b.get("lo"), int) else -1):
            lo, hi = b.get("lo"), b.get("hi")
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in (lo, hi)) \
                    or lo != covered or hi <= lo:
                raise ValueError(f"'material' block {b!r} does not continue the Gauss "
                                 f"points at {covered}")
            covered = hi
            files.append((_inside(ckdir, b.get("file"), "'material' block file"), ()))
        if covered != n_points or len(blocks) != len(files) - 1:
            raise ValueError(f"'material' blocks cover Gauss points 0..{covered - 1}, the "
                             f"checkpoint has {n_points}")
    else:
        raise ValueError(f"'material' kind {material.get('kind')!r} is not 'state_dict' or "
                         f"'rev_blocks'")
    for path, keys in files:
        os.close(open_regular(path, f"checkpoint file {path.name}"))  # a FIFO: named
        _check_npz(path, keys)
    if not isinstance(manifest["case"], dict):
        raise ValueError(f"'case' = {manifest['case']!r} is not the case the run ran")
    entries = manifest["outputs"]
    if not isinstance(entries, dict):
        raise ValueError(f"'outputs' = {entries!r} is not a JSON object")
    if outputs is not None and set(entries) != set(outputs):
        raise ValueError(f"'outputs' lists {sorted(entries)}, the run writes {sorted(outputs)}")
    for name, entry in entries.items():
        path = _inside(out, name, "'outputs' entry")
        if ckdir.resolve() in path.parents or path.name in ("case.toml", MANIFEST):
            raise ValueError(f"'outputs' entry {name!r} is not an output file")
        if not isinstance(entry, dict) or set(entry) != {"size", "rows", "sha256"}:
            raise ValueError(f"'outputs' entry {name!r} = {entry!r}: valid is "
                             f"{{\"size\": bytes, \"rows\": lines, \"sha256\": digest}}")
        for key in ("size", "rows"):
            v = entry[key]
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 1 << 62:
                raise ValueError(f"'outputs' {key} of {name!r} = {v!r}: valid is an "
                                 f"integer >= 0")
        if not isinstance(entry["sha256"], str) or not re.fullmatch(r"[0-9a-f]{64}",
                                                                    entry["sha256"]):
            raise ValueError(f"'outputs' sha256 of {name!r} = {entry['sha256']!r} is not a "
                             f"SHA-256 digest")
    if manifest["digest"] != manifest_digest(manifest):
        raise ValueError("its digest does not match its content: the manifest was changed "
                         "after fe2dem wrote it (nothing was modified; the run cannot be "
                         "continued from it)")
    for name in entries:  # only once the manifest itself is known to be intact
        verify_output(out, name, entries[name], step)
    return manifest


def _check_output(fd: int, name: str, entry: dict, step: int) -> None:
    """The checkpointed bytes of open output ``fd`` are those the manifest describes."""
    size = entry["size"]
    if os.fstat(fd).st_size < size:
        raise ValueError(f"{name} is shorter than at the checkpoint (step {step}): "
                         f"{os.fstat(fd).st_size} bytes, the checkpoint recorded {size}; "
                         f"cannot continue")
    try:
        hasher, rows = _digest_prefix(fd, size)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{name}: cannot read its first {size} bytes ({exc})") from None
    if hasher.hexdigest() != entry["sha256"] or rows != entry["rows"]:
        raise ValueError(f"{name}: its first {size} bytes ({rows} lines; the checkpoint "
                         f"recorded {entry['rows']}) are not the records of the checkpoint "
                         f"(step {step}), by their SHA-256 digest: the file was changed "
                         f"after it was written; nothing was modified, the run cannot be "
                         f"continued")


class RecordError(ValueError):
    """A run's record file is not what its checkpoint recorded (the manifest is intact)."""


def verify_output(out, name: str, entry: dict, step: int) -> None:
    """Check the output file ``name`` of run ``out`` against its manifest ``entry``
    (a regular file, not a symbolic link, whose checkpointed bytes have the recorded
    length, line count and digest); reads only. :class:`RecordError` otherwise."""
    _inside(out, name, "'outputs' entry")  # a link out of the run: named as such
    try:
        fd = open_regular(Path(out) / name, name)  # never through a symbolic link
    except ValueError as exc:
        raise RecordError(f"{exc} (a run's record files are its own; nothing was "
                          f"modified)") from None
    try:
        _check_output(fd, name, entry, step)
    except ValueError as exc:
        raise RecordError(str(exc)) from None
    finally:
        os.close(fd)


def has_manifest(out) -> bool:
    """Whether run ``out`` has a checkpoint manifest: False only where none exists (no
    checkpoint folder, or no manifest in it); ValueError where something else stands in
    its place (a FIFO, a folder, a symbolic link, a device: never opened, never taken for
    "no checkpoint")."""
    out = Path(out)
    ckdir = checkpoint_dir(out)
    if os.path.islink(ckdir):
        _inside(out, CHECKPOINT_DIR, f"--resume {out}: the checkpoint folder")
        raise ValueError(f"--resume {out}: the checkpoint folder {ckdir} is a symbolic link; "
                         f"a run's checkpoint is its own folder")
    path = ckdir / MANIFEST
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        if os.path.lexists(ckdir) and not ckdir.is_dir():
            raise ValueError(f"--resume {out}: {ckdir} is "
                             f"{_kind(os.lstat(ckdir).st_mode)}, not the checkpoint "
                             f"folder") from None
        return False
    except NotADirectoryError:
        raise ValueError(f"--resume {out}: {ckdir} is {_kind(os.lstat(ckdir).st_mode)}, "
                         f"not the checkpoint folder") from None
    except OSError as exc:
        raise ValueError(f"--resume {out}: cannot read {path} ({exc.strerror or exc})") \
            from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"--resume {out}: the checkpoint manifest {path} is "
                         f"{_kind(st.st_mode)}, not a regular file; nothing was changed "
                         f"(restore it, or start the case again)")
    return True


def load_manifest(out, outputs=None) -> dict:
    """The last checkpoint of run directory ``out``, validated (:func:`validate_manifest`);
    ValueError (nothing touched) if none or invalid."""
    path = checkpoint_dir(out) / MANIFEST
    if not has_manifest(out):
        raise ValueError(f"--resume {out}: no checkpoint ({path} does not exist)")
    try:
        fd = open_regular(path, f"the checkpoint manifest {path}")
    except ValueError as exc:
        raise ValueError(f"--resume {out}: {exc}") from None
    try:
        size = os.fstat(fd).st_size
        if size > MAX_MANIFEST_BYTES:
            raise ValueError(f"{size} bytes")
        with os.fdopen(os.dup(fd), "rb") as fh:
            data = fh.read(MAX_MANIFEST_BYTES + 1)
        manifest = json.loads(data.decode("utf-8"))
    except (OSError, ValueError, RecursionError) as exc:  # JSON, UTF-8 and size errors
        raise ValueError(f"--resume {out}: unreadable checkpoint manifest {path}: {exc}") from None
    finally:
        os.close(fd)
    try:
        return validate_manifest(out, manifest, outputs)
    except RecordError as exc:
        raise ValueError(f"--resume {out}: {exc}") from None
    except ValueError as exc:
        raise ValueError(f"--resume {out}: invalid checkpoint manifest {path}: {exc}") from None


def load_state(out, manifest: dict) -> dict:
    """The controller state (:func:`fem.stepping.controller_state`) of a manifest."""
    path = checkpoint_dir(out) / manifest["fe"]
    try:
        with np.load(path, allow_pickle=False) as data:
            u = np.array(data["u"])
            # the committed displacement of the step before (the extrapolating predictor)
            u_previous = np.array(data["u_previous"]) if "u_previous" in data.files else None
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise ValueError(f"--resume {out}: unreadable checkpoint file {path}: {exc}") from None
    for name, value in (("u", u), ("u_previous", u_previous)):
        if value is not None and (value.ndim != 1 or value.dtype != np.float64 or
                                  not np.all(np.isfinite(value)) or value.shape != u.shape):
            raise ValueError(f"--resume {out}: {path}: {name!r} is not a finite float64 "
                             f"vector of {u.size} values")
    return {"step": manifest["step"], "time": manifest["time"],
            "increment": manifest["increment"], "reason": manifest["reason"], "u": u,
            "records": manifest["records"], "u_previous": u_previous}


def truncate_outputs(out, manifest: dict) -> None:
    """Cut every recorded output file back to its size at the checkpoint. Every file is
    opened (never through a symbolic link) and checked against its digest again first
    (the REVs were built since :func:`load_manifest`): nothing is cut unless all agree."""
    fds = []
    try:
        for name, entry in manifest["outputs"].items():
            _inside(out, name, "'outputs' entry")
            try:
                fds.append((open_regular(Path(out) / name, name, os.O_RDWR), entry))
                _check_output(fds[-1][0], name, entry, manifest["step"])
            except ValueError as exc:
                raise ValueError(f"--resume {out}: {exc}") from None
        for fd, entry in fds:
            if os.fstat(fd).st_size != entry["size"]:
                os.ftruncate(fd, entry["size"])
    finally:
        for fd, _ in fds:
            os.close(fd)


# --- the observer ---------------------------------------------------------------------

class Checkpointer:
    """Step observer: checkpoints at step 0, every ``every`` committed steps, every
    ``seconds`` of wall time, and on SIGTERM/SIGINT.

    ``outputs``: names (relative to ``out``) of the append-only files whose sizes the
    manifest records; ``xdmf``: True when an XDMF series is written (one entry per step).
    ``initial``: write a checkpoint of step 0 (the prepared state, right after its
    records) so that a run killed at any moment after preparation can be resumed;
    ``start_step``/``increment`` describe step 0's controller (the step options'
    initial increment). ``every = 0`` and ``seconds = 0`` write checkpoints on signals
    only. ``on_written(step)`` is called after every checkpoint written (the driver
    discards a run moved aside by ``--force`` after the first one). ``case``: the
    resolved case the run runs, recorded in the manifest (a resume of an edited
    ``case.toml`` is refused). Each output's digest is updated with the bytes appended
    since the last checkpoint (each file is read once over the run).
    """

    def __init__(self, out, material, every: int, outputs=(), xdmf: bool = False,
                 n_points: int = 0, signals: bool = True, stream=None, *,
                 seconds: float = 0.0, initial: bool = False, increment: float | None = None,
                 on_written=None, case: dict | None = None):
        self.out = Path(out)
        self.dir = checkpoint_dir(out)
        self.material = material
        self.every = int(every)
        self.seconds = float(seconds)
        self.initial = bool(initial) and increment is not None
        self.increment = increment
        self.on_written = on_written
        self.outputs = list(outputs)
        self.xdmf = xdmf
        self.n_points = n_points
        self.case = _canonical(case) if case is not None else None
        self._digests = {}  # output name: (size, lines, SHA-256 of those bytes)
        self._stream = stream
        self.signal = None  # the signal number received, if any
        self.last_step = None  # step of the last checkpoint written (or found on resume)
        self._last_time = time.monotonic()
        self._old_handlers = {}
        self.dir.mkdir(parents=True, exist_ok=True)
        if signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                try:
                    self._old_handlers[sig] = signal.signal(sig, self._on_signal)
                except ValueError:  # not the main thread
                    pass

    @property
    def stream(self):
        return self._stream if self._stream is not None else sys.stderr

    def _on_signal(self, signum, frame):
        if self.signal is not None:  # second signal: stop now, the last checkpoint stands
            self.restore_signals()
            raise KeyboardInterrupt
        self.signal = signum
        print(f"fe2dem: {signal.Signals(signum).name} received: writing a checkpoint at the "
              f"next committed step, then stopping (send it again to stop at once)",
              file=self.stream, flush=True)

    def restore_signals(self) -> None:
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)
        self._old_handlers = {}

    @property
    def exit_code(self) -> int:
        return 128 + int(self.signal) if self.signal is not None else 0

    def on_step(self, record: dict, state) -> None:
        """Step 0 (the prepared state, evaluated once): its checkpoint, if asked for."""
        if record["step"] == 0 and self.initial:
            from fem.stepping import controller_state
            from fem.newton import Reason
            self._try_write(controller_state(0, record["time"], self.increment,
                                             Reason.CONVERGED_ATOL, state.u, [record]))

    def _try_write(self, controller: dict) -> bool:
        try:
            self.write(controller)
            return True
        except (OSError, RuntimeError) as exc:  # a full disk, a rank that cannot write
            print(f"fe2dem: warning: checkpoint at step {controller['step']} failed "
                  f"({exc}); the previous one (step {self.last_step}) stands and the run "
                  f"goes on", file=self.stream, flush=True)
            return False

    def on_commit(self, controller: dict):
        due = (self.every > 0 and controller["step"] % self.every == 0) or \
            (self.seconds > 0 and time.monotonic() - self._last_time >= self.seconds)
        written = False
        if due or self.signal is not None:
            written = self._try_write(controller)
        if self.signal is not None:
            where = (f"checkpoint at step {controller['step']}" if written else
                     f"checkpoint failed, last one at step {self.last_step}")
            return f"{signal.Signals(self.signal).name} ({where})"
        return None

    def _remove_step_files(self, step: int) -> None:
        """Delete the files of a checkpoint of ``step`` whose manifest was not written
        (the last manifest written names none of them: its step is an earlier one)."""
        if step == self.last_step:
            return
        tag = re.compile(rf"^(fe|material|rev)_s{step:06d}(_g\d+-\d+)?\.npz$")
        try:
            names = os.listdir(self.dir)
        except OSError:
            return
        for name in names:
            if tag.match(name):
                try:
                    os.unlink(self.dir / name)
                except OSError:
                    pass

    def _output_entry(self, name: str) -> dict:
        """{size, rows, sha256} of output ``name`` now (the bytes written so far)."""
        path = self.out / name
        if not os.path.lexists(path):
            return {"size": 0, "rows": 0, "sha256": hashlib.sha256().hexdigest()}
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        try:
            size = os.fstat(fd).st_size
            done, rows, hasher = self._digests.get(name, (0, 0, None))
            if hasher is None or done > size:
                done, rows, hasher = 0, 0, hashlib.sha256()
            hasher, more = _digest_prefix(fd, size, hasher.copy(), start=done)
        finally:
            os.close(fd)
        self._digests[name] = (size, rows + more, hasher)
        return {"size": size, "rows": rows + more, "sha256": hasher.hexdigest()}

    def write(self, controller: dict) -> None:
        step = int(controller["step"])
        for key in ("time", "increment"):  # refused before any file is written
            value = controller[key]
            if not math.isfinite(value):
                raise ValueError(f"checkpoint: non-finite controller state {key} = {value!r}")
        try:
            material = save_material(self.material, self.dir, step)
            fe = f"fe_s{step:06d}.npz"
            arrays = {"u": np.asarray(controller["u"], dtype=np.float64)}
            if controller.get("u_previous") is not None:
                arrays["u_previous"] = np.asarray(controller["u_previous"], dtype=np.float64)
            atomic_savez(self.dir / fe, arrays)
            outputs = {name: self._output_entry(name) for name in self.outputs}
            manifest = {"format": FORMAT, "step": step, "time": controller["time"],
                        "increment": controller["increment"], "reason": controller["reason"],
                        "n_points": self.n_points, "fe": fe, "material": material,
                        "outputs": outputs, "xdmf_steps": step + 1 if self.xdmf else 0,
                        "records": controller["records"], "case": self.case}
            manifest = _canonical(manifest)  # the digest is of what a reader will parse
            manifest["digest"] = manifest_digest(manifest)
            _atomic_text(self.dir / MANIFEST, json.dumps(manifest) + "\n")
        except BaseException:
            self._remove_step_files(step)  # no orphans of a checkpoint never written
            raise
        keep = {MANIFEST, fe, *_files_of(material)}
        for p in self.dir.iterdir():  # older checkpoints and temporaries of killed writes
            if p.name not in keep:
                try:
                    p.unlink()
                except OSError:
                    pass
        self.last_step = step
        self._last_time = time.monotonic()
        if self.on_written is not None:
            self.on_written(step)

"""The checkpoint's manifest, and its verification before a resume touches anything.

Layout (``DIR`` is the run's output directory, files of committed step ``s``)::

    DIR/checkpoint/manifest.json           written last; names every file below
    DIR/checkpoint/fe_s<s>.npz             u: the committed FE displacement
    DIR/checkpoint/rev_s<s>_g<lo>-<hi>.npz REV states of Gauss points lo..hi-1 (one file
                                           per rank block; keys "rev<g>/<array>")
    DIR/checkpoint/material_s<s>.npz       state_dict() of a material without blocks

The manifest (written by :class:`coupling.checkpoint.Checkpointer`) holds the step
controller state (step, time, increment, last reason, every step record so far), the
resolved case the run ran, for each CSV file its byte size, row count and SHA-256 digest
of those bytes at that step, the number of XDMF steps, the Gauss-point ranges of the REV
files, and a SHA-256 digest of all of it (``digest``).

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
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import stat
from pathlib import Path

import numpy as np

from coupling.files import file_kind, inside, open_regular

__all__ = ["CHECKPOINT_DIR", "MANIFEST", "FORMAT", "CHECKPOINT_FILE", "checkpoint_dir",
           "digest_prefix", "manifest_digest", "canonical", "case_differences",
           "validate_manifest", "RecordError", "verify_output", "has_manifest",
           "load_manifest", "truncate_outputs"]

CHECKPOINT_DIR = "checkpoint"
MANIFEST = "manifest.json"
FORMAT = 2  # 2: digests of the manifest, of the CSV records and the case it ran
#: the checkpoint folder's own files (anything else in it is not fe2dem's)
CHECKPOINT_FILE = re.compile(
    r"^(manifest\.json|fe_s\d+\.npz|material_s\d+\.npz|rev_s\d+_g\d+-\d+\.npz"
    r"|\..+\.tmp)$")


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


def digest_prefix(fd: int, size: int, hasher=None, start: int = 0):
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


def canonical(case) -> object:
    """A case as the manifest holds it (JSON types: lists, not tuples)."""
    return json.loads(json.dumps(case, default=_json_default))


def case_differences(old, new) -> list[str]:
    """The keys (``table.key``, or ``table`` / ``key`` at the top) in which case ``new``
    differs from case ``old`` (both resolved cases, compared as JSON)."""
    old, new = canonical(old), canonical(new)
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
    inside(out, CHECKPOINT_DIR, "the checkpoint folder")
    fe = inside(ckdir, manifest["fe"], "'fe'")
    if fe.parent != ckdir.resolve():
        raise ValueError(f"'fe' {manifest['fe']!r} is not a file of {ckdir}")
    material = manifest["material"]
    if not isinstance(material, dict):
        raise ValueError(f"'material' = {material!r} is not a JSON object")
    files = [(fe, ("u",))]
    if material.get("kind") == "state_dict":
        path = inside(ckdir, material.get("file"), "'material.file'")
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
            files.append((inside(ckdir, b.get("file"), "'material' block file"), ()))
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
        path = inside(out, name, "'outputs' entry")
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
        hasher, rows = digest_prefix(fd, size)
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
    inside(out, name, "'outputs' entry")  # a link out of the run: named as such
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
        inside(out, CHECKPOINT_DIR, f"--resume {out}: the checkpoint folder")
        raise ValueError(f"--resume {out}: the checkpoint folder {ckdir} is a symbolic link; "
                         f"a run's checkpoint is its own folder")
    path = ckdir / MANIFEST
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        if os.path.lexists(ckdir) and not ckdir.is_dir():
            raise ValueError(f"--resume {out}: {ckdir} is "
                             f"{file_kind(os.lstat(ckdir).st_mode)}, not the checkpoint "
                             f"folder") from None
        return False
    except NotADirectoryError:
        raise ValueError(f"--resume {out}: {ckdir} is {file_kind(os.lstat(ckdir).st_mode)}, "
                         f"not the checkpoint folder") from None
    except OSError as exc:
        raise ValueError(f"--resume {out}: cannot read {path} ({exc.strerror or exc})") \
            from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"--resume {out}: the checkpoint manifest {path} is "
                         f"{file_kind(st.st_mode)}, not a regular file; nothing was changed "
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


def truncate_outputs(out, manifest: dict) -> None:
    """Cut every recorded output file back to its size at the checkpoint. Every file is
    opened (never through a symbolic link) and checked against its digest again first
    (the REVs were built since :func:`load_manifest`): nothing is cut unless all agree."""
    fds = []
    try:
        for name, entry in manifest["outputs"].items():
            inside(out, name, "'outputs' entry")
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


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
reason, every step record so far), the byte size of each CSV file at that step and the
number of XDMF steps, and the Gauss-point ranges of the REV files: on resume every rank
reads the Gauss points it owns from whichever files hold them, so any number of ranks can
continue a checkpoint written by any other number.

Resume (:func:`load_manifest`, :func:`truncate_outputs`): the CSV files are cut back to
their size at the checkpoint (a killed run may have written rows past it), the XDMF series
to its step count, and :func:`fem.run_steps` continues from the saved controller state;
the records and fields are then bitwise those of the uninterrupted run (wall times aside).

Signals: :class:`Checkpointer` turns the first SIGTERM/SIGINT into "write a checkpoint at
the next committed step and stop" (exit code 128 + signal number: 143, 130); a second one
interrupts at once (the last checkpoint is still intact). A checkpoint that cannot be
written (a full disk, a rank's I/O error) is reported and skipped: the previous one stands
and the run goes on.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["CHECKPOINT_DIR", "MANIFEST", "Checkpointer", "load_manifest", "validate_manifest",
           "load_state",
           "truncate_outputs", "write_block", "read_blocks", "atomic_savez",
           "save_material", "load_material"]

CHECKPOINT_DIR = "checkpoint"
MANIFEST = "manifest.json"
FORMAT = 1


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


def load_material(material, directory, description: dict) -> None:
    own = getattr(material, "load_checkpoint", None)
    if description.get("kind") == "state_dict":
        with np.load(Path(directory) / description["file"], allow_pickle=False) as data:
            material.load_state_dict({k: data[k] for k in data.files})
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
    from fem.newton import Reason
    return Reason


def validate_manifest(out, manifest, outputs=None) -> dict:
    """Check a parsed manifest of run ``out`` against its schema; ValueError (without the
    ``--resume`` prefix) naming the first bad entry. ``outputs``: the output names the
    caller expects (the manifest must list exactly those)."""
    out = Path(out)
    if not isinstance(manifest, dict):
        raise ValueError(f"the manifest is a {type(manifest).__name__}, not a JSON object")
    required = ("format", "step", "time", "increment", "reason", "n_points", "fe",
                "material", "outputs", "xdmf_steps", "records")
    missing = [k for k in required if k not in manifest]
    if missing:
        raise ValueError(f"the manifest lacks {missing}")
    if manifest["format"] != FORMAT or isinstance(manifest["format"], bool):
        raise ValueError(f"checkpoint format {manifest['format']!r}, expected {FORMAT}")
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
        files.append((_inside(ckdir, material.get("file"), "'material.file'"), ()))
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
        if not path.is_file():
            raise ValueError(f"checkpoint file {path.name} is missing")
        _check_npz(path, keys)
    sizes = manifest["outputs"]
    if not isinstance(sizes, dict):
        raise ValueError(f"'outputs' = {sizes!r} is not a JSON object")
    if outputs is not None and set(sizes) != set(outputs):
        raise ValueError(f"'outputs' lists {sorted(sizes)}, the run writes {sorted(outputs)}")
    for name, size in sizes.items():
        path = _inside(out, name, "'outputs' entry")
        if ckdir.resolve() in path.parents or path.name in ("case.toml", MANIFEST):
            raise ValueError(f"'outputs' entry {name!r} is not an output file")
        if isinstance(size, bool) or not isinstance(size, int) or size < 0:
            raise ValueError(f"'outputs' size of {name!r} = {size!r}: valid is an integer >= 0")
        if not path.is_file() or path.stat().st_size < size:
            raise ValueError(f"{name} is shorter than at the checkpoint (step {step}); "
                             f"cannot continue")
    return manifest


def load_manifest(out, outputs=None) -> dict:
    """The last checkpoint of run directory ``out``, validated (:func:`validate_manifest`);
    ValueError (nothing touched) if none or invalid."""
    path = checkpoint_dir(out) / MANIFEST
    if not path.is_file():
        raise ValueError(f"--resume {out}: no checkpoint ({path} does not exist)")
    try:
        if path.stat().st_size > MAX_MANIFEST_BYTES:
            raise ValueError(f"{path.stat().st_size} bytes")
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError, RecursionError) as exc:  # JSON, UTF-8 and size errors
        raise ValueError(f"--resume {out}: unreadable checkpoint manifest {path}: {exc}") from None
    try:
        return validate_manifest(out, manifest, outputs)
    except ValueError as exc:
        raise ValueError(f"--resume {out}: invalid checkpoint manifest {path}: {exc}") from None


def load_state(out, manifest: dict) -> dict:
    """The controller state (:func:`fem.stepping.controller_state`) of a manifest."""
    path = checkpoint_dir(out) / manifest["fe"]
    try:
        with np.load(path, allow_pickle=False) as data:
            u = np.array(data["u"])
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise ValueError(f"--resume {out}: unreadable checkpoint file {path}: {exc}") from None
    if u.ndim != 1 or u.dtype != np.float64 or not np.all(np.isfinite(u)):
        raise ValueError(f"--resume {out}: {path}: 'u' is not a finite float64 vector")
    return {"step": manifest["step"], "time": manifest["time"],
            "increment": manifest["increment"], "reason": manifest["reason"], "u": u,
            "records": manifest["records"]}


def truncate_outputs(out, manifest: dict) -> None:
    """Cut every recorded output file back to its size at the checkpoint (names checked
    again: only files inside ``out``)."""
    for name, size in manifest["outputs"].items():
        path = _inside(out, name, "'outputs' entry")
        if path.stat().st_size != size:
            os.truncate(path, size)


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
    discards a run moved aside by ``--force`` after the first one).
    """

    def __init__(self, out, material, every: int, outputs=(), xdmf: bool = False,
                 n_points: int = 0, signals: bool = True, stream=None, *,
                 seconds: float = 0.0, initial: bool = False, increment: float | None = None,
                 on_written=None):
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

    def write(self, controller: dict) -> None:
        step = int(controller["step"])
        material = save_material(self.material, self.dir, step)
        fe = f"fe_s{step:06d}.npz"
        atomic_savez(self.dir / fe, {"u": np.asarray(controller["u"], dtype=np.float64)})
        outputs = {}
        for name in self.outputs:
            p = self.out / name
            outputs[name] = p.stat().st_size if p.exists() else 0
        manifest = {"format": FORMAT, "step": step, "time": controller["time"],
                    "increment": controller["increment"], "reason": controller["reason"],
                    "n_points": self.n_points, "fe": fe, "material": material,
                    "outputs": outputs, "xdmf_steps": step + 1 if self.xdmf else 0,
                    "records": controller["records"]}
        for value in (manifest["time"], manifest["increment"]):
            if not math.isfinite(value):
                raise ValueError(f"checkpoint: non-finite controller state {value!r}")
        _atomic_text(self.dir / MANIFEST, json.dumps(manifest, default=_json_default) + "\n")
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

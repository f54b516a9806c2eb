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
from pathlib import Path

import numpy as np

__all__ = ["CHECKPOINT_DIR", "MANIFEST", "Checkpointer", "load_manifest", "load_state",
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


def load_manifest(out) -> dict:
    """The last checkpoint of run directory ``out``; ValueError (nothing touched) if none."""
    path = checkpoint_dir(out) / MANIFEST
    if not path.is_file():
        raise ValueError(f"--resume {out}: no checkpoint ({path} does not exist)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"--resume {out}: unreadable checkpoint manifest {path}: {exc}") from None
    if manifest.get("format") != FORMAT:
        raise ValueError(f"--resume {out}: checkpoint format {manifest.get('format')!r}, "
                         f"expected {FORMAT}")
    names = [manifest["fe"]] + _files_of(manifest["material"])
    missing = [n for n in names if not (checkpoint_dir(out) / n).is_file()]
    if missing:
        raise ValueError(f"--resume {out}: checkpoint files missing: {missing}")
    for name, size in manifest["outputs"].items():
        p = Path(out) / name
        if not p.is_file() or p.stat().st_size < size:
            raise ValueError(f"--resume {out}: {name} is shorter than at the checkpoint "
                             f"(step {manifest['step']}); cannot continue")
    return manifest


def load_state(out, manifest: dict) -> dict:
    """The controller state (:func:`fem.stepping.controller_state`) of a manifest."""
    with np.load(checkpoint_dir(out) / manifest["fe"], allow_pickle=False) as data:
        u = np.array(data["u"])
    return {"step": manifest["step"], "time": manifest["time"],
            "increment": manifest["increment"], "reason": manifest["reason"], "u": u,
            "records": manifest["records"]}


def truncate_outputs(out, manifest: dict) -> None:
    """Cut every recorded output file back to its size at the checkpoint."""
    for name, size in manifest["outputs"].items():
        os.truncate(Path(out) / name, size)


# --- the observer ---------------------------------------------------------------------

class Checkpointer:
    """Step observer: a checkpoint every ``every`` committed steps and on SIGTERM/SIGINT.

    ``outputs``: names (relative to ``out``) of the append-only files whose sizes the
    manifest records; ``xdmf``: True when an XDMF series is written (one entry per step).
    ``every = 0`` writes checkpoints on signals only.
    """

    def __init__(self, out, material, every: int, outputs=(), xdmf: bool = False,
                 n_points: int = 0, signals: bool = True, stream=None):
        self.out = Path(out)
        self.dir = checkpoint_dir(out)
        self.material = material
        self.every = int(every)
        self.outputs = list(outputs)
        self.xdmf = xdmf
        self.n_points = n_points
        self._stream = stream
        self.signal = None  # the signal number received, if any
        self.last_step = None  # step of the last checkpoint written (or found on resume)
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

    def on_commit(self, controller: dict):
        due = self.every > 0 and controller["step"] % self.every == 0
        written = False
        if due or self.signal is not None:
            try:
                self.write(controller)
                written = True
            except (OSError, RuntimeError) as exc:  # a full disk, a rank that cannot write
                print(f"fe2dem: warning: checkpoint at step {controller['step']} failed "
                      f"({exc}); the previous one (step {self.last_step}) stands and the run "
                      f"goes on", file=self.stream, flush=True)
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

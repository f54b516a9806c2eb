"""Checkpoint and restart of a run: nothing is lost to a killed job.

The checkpoint's layout, its manifest and the verification of both before a resume are
:mod:`coupling.manifest`; this module writes checkpoints (:class:`Checkpointer`) and
saves and loads the states they hold.

Protocol (:meth:`Checkpointer.write`): every rank writes its own REV block (under MPI
through the farm's ``checkpoint`` command, so worker ranks take part), then rank 0 writes
the FE file and finally the manifest; every file goes to a temporary name, is fsync'ed and
renamed (``os.replace``), so a kill at any moment leaves the previous manifest and every
file it names intact. Files of older checkpoints are deleted only after the new manifest
is in place. On resume every rank reads the Gauss points it owns from whichever files
hold them, so any number of ranks can continue a checkpoint written by any other number.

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
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from coupling.manifest import (FORMAT, MANIFEST, canonical, checkpoint_dir, digest_prefix,
                               manifest_digest)

__all__ = ["Checkpointer", "load_state", "write_block", "read_blocks", "atomic_savez",
           "atomic_text", "save_material", "load_material"]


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


def atomic_text(path, text: str) -> None:
    """``text`` (UTF-8) to ``path`` atomically (temporary name, fsync, rename)."""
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


# --- the FE state of a resume ---------------------------------------------------------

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
        self.case = canonical(case) if case is not None else None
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
            hasher, more = digest_prefix(fd, size, hasher.copy(), start=done)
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
            manifest = canonical(manifest)  # the digest is of what a reader will parse
            manifest["digest"] = manifest_digest(manifest)
            atomic_text(self.dir / MANIFEST, json.dumps(manifest) + "\n")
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

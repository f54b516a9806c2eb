"""Numba's on-disk cache, keyed by the source of every kernel module.

``@njit(cache=True)`` invalidates a cached function only when *its own* file changes: a
kernel that inlines or calls a function of another file (``engine._step_loop`` calling
``forces.step_forces``) keeps running the old callee after that file is edited (seen: a
mutation of the bond force in forces.py had no effect until the cache was removed). So
unless the user has chosen ``NUMBA_CACHE_DIR``, the cache lives in a directory named by a
hash of ``rev``'s sources (``rev/contact/`` included, :data:`NO_KERNELS` not) and the
numba/numpy versions: any edit (a ``git pull`` included) compiles afresh, and switching
back to a known version finds its cache again.

A REV run compiles (or loads) its kernels first, on a REV of :data:`WARM_UP_SPHERES`
spheres (:func:`warm_up`), under :class:`CompileWatch`, which says so when numba really
compiles: one phase, said and timed, before anything is prepared.
"""
from __future__ import annotations

import hashlib
import os
import threading
import time


#: the files of ``rev`` that no kernel is compiled from or calls into: left out of the hash,
#: so that editing them (the command line, this file) compiles nothing
NO_KERNELS = ("cli.py", "jit_cache.py")


def source_hash() -> str:
    import numba
    import numpy as np
    here = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256(f"numba {numba.__version__} numpy {np.__version__}".encode())
    names = [name for name in os.listdir(here) if name.endswith(".py")
             and name not in NO_KERNELS]
    names += [os.path.join("contact", name) for name in os.listdir(os.path.join(here, "contact"))
              if name.endswith(".py")]  # the contact laws' package
    for name in sorted(names):
        h.update(name.encode())
        with open(os.path.join(here, name), "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()[:16]


def use_source_keyed_cache() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return  # the user's choice
    from numba.core import config
    default = os.path.join(os.path.expanduser("~"), ".cache", "fe2dem")
    base = os.environ.get("FE2DEM_CACHE") or default
    if os.path.lexists(base) and not (os.path.isdir(base) and os.access(base, os.W_OK)):
        base = default  # FE2DEM_CACHE unusable (rev.prepare says so): kernels go here
    config.CACHE_DIR = os.path.join(base, "numba", source_hash())


def cache_dir() -> str:
    """The folder numba caches the compiled kernels in (this version's, see above)."""
    from numba.core import config
    return os.environ.get("NUMBA_CACHE_DIR") or config.CACHE_DIR


#: how often and how long numba compiles the DEM kernels
ONCE = "once per checkout and version: about a minute or two, more on a busy machine"
#: what a run prints once numba has compiled for :data:`ANNOUNCE_AFTER` seconds
COMPILING = f"compiling the DEM kernels (numba), {ONCE}"
ANNOUNCE_AFTER = 2.0  # [s] of compiling before it is announced (shorter compiles are not)
TICK = 1.0  # [s] between two updates of the terminal's elapsed time
WARM_UP_SPHERES = 20  # spheres of the REV :func:`warm_up` prepares and loads
WARM_UP_STEPS = 200_000  # DEM steps its preparation may take at most (~0.5 s at 20 spheres)
CLEAR = "\r\033[K"  # carriage return, erase to the end of the line


def _is_tty(stream) -> bool:
    try:
        return bool(stream is not None and stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class CompileWatch:
    """Says on ``stream`` when numba compiles, while the ``with`` block runs.

    Numba signals ``numba:compile`` (its event API) exactly when a kernel is neither in
    memory nor loadable from its on-disk cache, just before compiling it: a fresh checkout
    or version, an edited or touched source, another numba, another checkout path, a cache
    left half-filled by an interrupted first run. Loading a cached kernel signals nothing.
    Once compiling has lasted :data:`ANNOUNCE_AFTER` seconds (a shorter compile stays
    silent) it is said: on a terminal as a live line with the seconds elapsed (cut to
    the terminal's width), off a terminal as one line, :data:`COMPILING`; when the block ends, one line with the
    time it took (from the first compile to the end of the block). ``stream`` None: nothing
    is said. The elapsed time is drawn by a thread (the compiler yields the GIL between
    Python bytecodes and in llvmlite's ctypes calls).
    """

    def __init__(self, stream, *, after: float | None = None, tick: float | None = None,
                 clock=time.perf_counter, columns: int | None = None):
        self.stream, self.clock, self.columns = stream, clock, columns
        self.after = float(ANNOUNCE_AFTER if after is None else after)
        self.tick = float(TICK if tick is None else tick)
        self.tty = _is_tty(stream)
        self.compiled = 0  # kernels compiled (top-level compiles) in the block
        self.started = None  # clock at the first compile
        self.announced = False
        self._depth = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        self._listener = None

    def on_compile_start(self) -> None:
        """Numba's ``numba:compile`` start event: counts a top-level compile (not one
        nested in it, a kernel it calls) and times the first."""
        if self._depth == 0:
            self.compiled += 1
            if self.started is None:
                self.started = self.clock()
        self._depth += 1

    def on_compile_end(self) -> None:
        """Numba's ``numba:compile`` end event."""
        self._depth -= 1

    def update(self) -> None:
        """Announce once :attr:`after` seconds of compiling have passed; on a terminal,
        redraw the elapsed time."""
        with self._lock:
            if self.stream is None or self.started is None:
                return
            elapsed = self.clock() - self.started
            if elapsed < self.after:
                return
            if self.tty:  # cut to the terminal's width: a wrapped line cannot be erased
                live = f"compiling the DEM kernels (numba) ... {elapsed:.0f} s ({ONCE})"
                self.stream.write(CLEAR + live[:max(self._width() - 1, 10)])
                self.stream.flush()
            elif not self.announced:
                print(f"{COMPILING} ...", file=self.stream, flush=True)
            self.announced = True

    def _width(self) -> int:
        """The terminal's columns (``COLUMNS`` first, 80 if unknown)."""
        if self.columns:
            return self.columns
        try:
            return int(os.environ["COLUMNS"])
        except (KeyError, ValueError):
            pass
        try:
            return os.get_terminal_size(self.stream.fileno()).columns
        except (AttributeError, ValueError, OSError):
            return 80

    def _ticker(self) -> None:
        while not self._stop.wait(self.tick):
            self.update()

    def __enter__(self):
        from numba.core import event

        watch = self

        class Listener(event.Listener):
            def on_start(self, ev):
                watch.on_compile_start()

            def on_end(self, ev):
                watch.on_compile_end()

        self._listener = Listener()
        event.register("numba:compile", self._listener)
        if self.stream is not None:
            self._thread = threading.Thread(target=self._ticker, name="fe2dem-compile-watch",
                                            daemon=True)
            self._thread.start()
        return self

    def __exit__(self, kind, exc, tb):
        from numba.core import event
        event.unregister("numba:compile", self._listener)
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.update()  # a compile longer than `after` that ended between two ticks
        if not self.announced:
            return False
        took = self.clock() - self.started
        if kind is None:
            n = self.compiled
            line = (f"compiled the DEM kernels in {took:.0f} s ({n} kernel{'s' * (n != 1)}, "
                    f"cached in {cache_dir()}: later runs of this version load them)")
        else:
            line = f"compiling the DEM kernels: stopped after {took:.0f} s"
        with self._lock:
            print((CLEAR if self.tty else "") + line, file=self.stream, flush=True)
        return False


def warm_up(particles, contact, bonds, dynamics=None, *, sigma0: float, rev_params=None,
            columns=(0, 1, 5)) -> None:
    """Compile (or load) the kernels of a REV run on a REV of :data:`WARM_UP_SPHERES`
    spheres with the scene's parameters (rev.params objects), prepared at ``sigma0`` [Pa]
    (cached on disk like any packing): with ``rev_params`` (a :class:`rev.point.RevParams`)
    one REV call with the tangent ``columns`` as an FE² run makes it, else a few DEM steps
    (``rev biaxial``). Nothing it makes is kept; a scene too small to prepare at 20
    spheres, or anything else that fails here, leaves the kernels to compile where the
    run meets them (and the run to report the failure); an interrupt goes through. Run
    it inside :class:`CompileWatch`, so that a compile is said and timed before anything
    else."""
    from dataclasses import replace

    import numpy as np

    from .loading import deform
    from .prepare import prepare
    strain = np.diag([0.0, -1e-4, 0.0])  # a small axial shortening
    try:
        a = prepare(replace(particles, n_particles=WARM_UP_SPHERES), contact, bonds,
                    dynamics, sigma0=sigma0, seed=0, max_steps=WARM_UP_STEPS)
        if rev_params is None:
            deform(a, strain, 300, relax_max_steps=200)  # past engine.POLL_EVERY steps
        else:
            from .point import respond
            # the case's kernels, at a bounded cost whatever its numerical settings (the
            # values here change no kernel, only how many DEM steps it runs)
            quick = replace(rev_params, inertial_number=1e-2, min_load_steps=300,  # > POLL_EVERY
                            max_load_steps=2000, capped_load="relax", relax_max_steps=200)
            respond(a, strain, quick, columns=columns)
    except Exception:  # noqa: BLE001 - the run meets it again and reports it
        pass

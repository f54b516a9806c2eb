"""Where the REVs live: one process (:class:`SerialFarm`) or MPI ranks (:class:`MpiFarm`).

Both have the same interface, used by :class:`coupling.material.RevPoints`:
``evaluate(strain (ngp,3), tangent=True) -> (stress, tangent, status, diagnostics)``,
``form_tangent(strain) -> (tangent, status, diagnostics)`` (the tangents of the last
evaluation, formed now where ``tangent=False`` skipped them), ``commit()``,
``initial_stress()``, ``initial_tangent()``, ``state_dict()``, ``load_state_dict()``, ``close()``, and for
checkpoints ``save_checkpoint(directory, tag)`` / ``load_checkpoint(directory, description)``
(:mod:`coupling.checkpoint`): each rank writes its own block of REVs to its own file, keyed
by the Gauss-point range, and on restart reads the Gauss points it owns from whichever
files hold them (so the number of ranks may change between the two).

MPI: every rank owns a fixed contiguous block of Gauss points [lo, hi), resident for the
whole run (each packing of the pool is prepared on one rank and broadcast to the ranks
whose Gauss points use it; seeds from the realisation number).
Rank 0 runs the FE solver and is the only caller of the interface; the other ranks sit
in :meth:`MpiFarm.serve`. Per evaluation only the strains and the tangent flag go out
(one message to each worker) and stress/tangent/status/diagnostics come back (one
message from each); a tangent formed afterwards is one more round (the strains,
checked); concatenated in rank order = Gauss-point order, so results are bitwise those
of a serial run. An exception on any rank travels back in its answer and is raised on
rank 0 with its Gauss-point id; rank 0 then stops every rank, so nothing hangs.

A rank that does not answer (stopped, hung): rank 0 waits for the workers' answers
:data:`RANK_TIMEOUT` seconds (``FE2DEM_RANK_TIMEOUT``, default 600) past the end of its
own share of the same command (the blocks are of equal size, so a slow REV call or a
kernel compilation slows rank 0's share alike; a worker more than that behind it is
stopped or hung), then raises :class:`RankTimeout` naming the ranks; the run ends
(MPI_Abort) and can be resumed from its last checkpoint.

``mpi4py`` is imported only when the process was started by an MPI launcher (PMI / PMIx
/ Open MPI environment variables) with more than one rank; otherwise runs are serial.
"""
from __future__ import annotations

import os
import time

import numpy as np

from .rev_points import DIAGNOSTICS, RevError, RevParams, cells_class, shared_pool

_LAUNCHER_SIZE_VARS = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS")
TAG_COMMAND, TAG_ANSWER = 0x7E50, 0x7E51  # rank 0 -> workers, workers -> rank 0
RANK_TIMEOUT = 600.0  # [s] default of FE2DEM_RANK_TIMEOUT
POLL = 0.0005  # [s] between two looks for the workers' answers


def rank_timeout() -> float:
    """``FE2DEM_RANK_TIMEOUT`` [s] (default :data:`RANK_TIMEOUT`); ValueError naming the
    variable and its range if it is not a number of seconds > 0."""
    text = os.environ.get("FE2DEM_RANK_TIMEOUT")
    if text is None:
        return RANK_TIMEOUT
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and value < 1e9):
        raise ValueError(f"FE2DEM_RANK_TIMEOUT = {text!r} is out of range: valid is a number "
                         f"of seconds in (0, 1e9) (default {RANK_TIMEOUT:g})")
    return value


class RankTimeout(RuntimeError):
    """Worker ranks that did not answer a command in time (stopped or hung)."""

    fe2dem_plain = True  # its message is the whole report (coupling.cli._describe)


def world():
    """MPI.COMM_WORLD if launched with more than one rank, else None (no mpi4py import)."""
    size = 1
    for var in _LAUNCHER_SIZE_VARS:
        if var in os.environ:
            try:
                size = max(size, int(os.environ[var]))
            except ValueError:
                pass
    if size <= 1:
        return None
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    return comm if comm.Get_size() > 1 else None


def block(n_points: int, rank: int, size: int) -> tuple[int, int]:
    """Contiguous block [lo, hi) of Gauss points owned by ``rank`` of ``size``."""
    return rank * n_points // size, (rank + 1) * n_points // size


class SerialFarm:
    """All REVs in this process."""

    def __init__(self, params: RevParams, n_points: int, sigma0: float):
        self.n_points = n_points
        self.cells = cells_class()(params, np.arange(n_points), sigma0)
        self.timings = {"evaluate": 0.0, "communication": 0.0}

    def evaluate(self, strain, tangent: bool = True):
        t0 = time.perf_counter()
        out = self.cells.evaluate(np.asarray(strain, dtype=np.float64), tangent=bool(tangent))
        self.timings["evaluate"] += time.perf_counter() - t0
        return out

    def form_tangent(self, strain):
        t0 = time.perf_counter()
        out = self.cells.form_tangent(np.asarray(strain, dtype=np.float64))
        self.timings["evaluate"] += time.perf_counter() - t0
        return out

    @property
    def tangents_formed(self) -> int:
        """REV tangents formed so far (every block): a cost counter."""
        return int(self.cells.tangents_formed)

    def commit(self):
        self.cells.commit()

    def initial_stress(self):
        return self.cells.stress0.copy()

    def initial_tangent(self):
        return self.cells.initial_tangent()

    def state_dict(self):
        return self.cells.state_dict()

    def load_state_dict(self, state):
        self.cells.load_state_dict(state)

    def save_checkpoint(self, directory, tag: int) -> dict:
        from .checkpoint import write_block
        block = write_block(directory, tag, 0, self.n_points, self.cells.state_dict())
        return {"kind": "rev_blocks", "n_points": self.n_points,
                "blocks": [block] if block else []}

    def load_checkpoint(self, directory, description: dict) -> None:
        from .checkpoint import read_blocks
        _check_description(description, self.n_points)
        self.cells.load_state_dict(read_blocks(directory, description["blocks"],
                                               self.cells.gauss_ids))

    def close(self):
        pass


def _check_description(description: dict, n_points: int) -> None:
    if description.get("kind") != "rev_blocks" or description.get("n_points") != n_points:
        raise ValueError(f"checkpoint: REV blocks of {description.get('n_points')} Gauss "
                         f"points, this run has {n_points}")


class MpiFarm:
    """REV blocks resident on the ranks of ``comm``; construct it on every rank."""

    def __init__(self, comm, params: RevParams, n_points: int, sigma0: float):
        self.comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()
        self.n_points = n_points
        self.lo, self.hi = block(n_points, self.rank, self.size)
        # each packing prepared once, on one rank, and broadcast (was: by every rank
        # that needs it, so 2 ranks took as long as one to prepare)
        pool, error = shared_pool(comm, params, sigma0, (self.lo, self.hi))
        self.cells = None
        if error is None:
            try:
                self.cells = cells_class()(params, np.arange(self.lo, self.hi), sigma0, pool)
            except Exception as exc:  # anything else that fails building this block
                error = f"rank {self.rank}: preparing Gauss points {self.lo}..{self.hi - 1}: {exc}"
        errors = list(dict.fromkeys(e for e in comm.allgather(error) if e))  # once each
        if errors:
            raise RuntimeError("; ".join(errors))
        self.timings = {"evaluate": 0.0, "communication": 0.0}
        self._closed = False
        self.timeout = rank_timeout()
        self.lost = []  # ranks that did not answer: they cannot be released

    # ---- the work each rank does on its own block
    def _local(self, command, payload):
        try:
            if command == "evaluate":  # payload: (strain (ngp, 3), tangent flag)
                strain, tangent = payload
                return "ok", self.cells.evaluate(strain[self.lo:self.hi], tangent=tangent)
            if command == "form_tangent":  # payload: the strain of that evaluation
                return "ok", self.cells.form_tangent(payload[self.lo:self.hi])
            if command == "tangents_formed":
                return "ok", int(self.cells.tangents_formed)
            if command == "commit":
                self.cells.commit()
                return "ok", None
            if command == "initial_stress":
                return "ok", self.cells.stress0
            if command == "initial_tangent":
                return "ok", self.cells.initial_tangent()
            if command == "state_dict":
                return "ok", self.cells.state_dict()
            if command == "load_state_dict":
                self.cells.load_state_dict(payload)
                return "ok", None
            if command == "checkpoint":  # payload: (directory, tag); write my own block
                from .checkpoint import write_block
                directory, tag = payload
                return "ok", write_block(directory, tag, self.lo, self.hi,
                                         self.cells.state_dict())
            if command == "restore":  # payload: (directory, blocks); read what I own
                from .checkpoint import read_blocks
                directory, blocks = payload
                self.cells.load_state_dict(read_blocks(directory, blocks,
                                                       self.cells.gauss_ids))
                return "ok", None
            return "error", f"unknown farm command {command!r}"
        except RevError as exc:
            return "error", str(exc)
        except Exception as exc:
            return "error", f"rank {self.rank}: {type(exc).__name__}: {exc}"

    def _call(self, command, payload=None):
        """Rank 0: send a command to every worker, do its own share, collect every
        worker's answer (in rank order)."""
        t0 = time.perf_counter()
        sent = [self.comm.isend((command, payload), dest=r, tag=TAG_COMMAND)
                for r in range(1, self.size)]
        t1 = time.perf_counter()
        mine = self._local(command, payload)
        t2 = time.perf_counter()
        results = [mine] + self._answers(command, t2 + self.timeout)
        for request in sent:
            request.wait()  # every worker has answered, so it has received its command
        t3 = time.perf_counter()
        self.timings["evaluate"] += t2 - t1
        self.timings["communication"] += (t1 - t0) + (t3 - t2)
        errors = [r[1] for r in results if r[0] == "error"]
        if errors:
            raise RuntimeError("; ".join(errors))
        return [r[1] for r in results]

    def _answers(self, command, deadline: float) -> list:
        """Every worker's answer to ``command``, in rank order; :class:`RankTimeout` for
        the ranks that have none by ``deadline`` (perf_counter seconds)."""
        answers = {}
        waiting = list(range(1, self.size))
        while waiting:
            for r in list(waiting):
                if self.comm.Iprobe(source=r, tag=TAG_ANSWER):
                    answers[r] = self.comm.recv(source=r, tag=TAG_ANSWER)
                    waiting.remove(r)
            if waiting:
                now = time.perf_counter()
                if now > deadline:
                    self.lost = waiting
                    names = ", ".join(str(r) for r in waiting)
                    raise RankTimeout(
                        f"MPI rank(s) {names} did not answer the {command!r} command "
                        f"within {self.timeout:g} s after rank 0 had done its own share "
                        f"(FE2DEM_RANK_TIMEOUT = {self.timeout:g} s): stopped or hung; the "
                        f"run ends here, its last checkpoint stands (fe2dem run --resume)")
                time.sleep(POLL)
        return [answers[r] for r in range(1, self.size)]

    def serve(self) -> None:
        """Ranks > 0: execute rank 0's commands until it says stop."""
        while True:
            command, payload = self.comm.recv(source=0, tag=TAG_COMMAND)
            if command == "stop":
                return
            self.comm.send(self._local(command, payload), dest=0, tag=TAG_ANSWER)

    # ---- the interface (rank 0)
    def evaluate(self, strain, tangent: bool = True):
        parts = self._call("evaluate", (np.ascontiguousarray(strain, dtype=np.float64),
                                        bool(tangent)))
        stress = np.concatenate([p[0] for p in parts])
        tangent = np.concatenate([p[1] for p in parts])
        status = np.concatenate([p[2] for p in parts])
        diag = {k: np.concatenate([p[3][k] for p in parts]) for k in DIAGNOSTICS}
        return stress, tangent, status, diag

    def form_tangent(self, strain):
        parts = self._call("form_tangent", np.ascontiguousarray(strain, dtype=np.float64))
        tangent = np.concatenate([p[0] for p in parts])
        status = np.concatenate([p[1] for p in parts])
        diag = {k: np.concatenate([p[2][k] for p in parts]) for k in DIAGNOSTICS}
        return tangent, status, diag

    @property
    def tangents_formed(self) -> int:
        """REV tangents formed so far on every rank: a cost counter."""
        return int(sum(self._call("tangents_formed")))

    def commit(self):
        self._call("commit")

    def initial_stress(self):
        return np.concatenate(self._call("initial_stress"))

    def initial_tangent(self):
        return np.concatenate(self._call("initial_tangent"))

    def state_dict(self):
        out = {}
        for part in self._call("state_dict"):
            out.update(part)
        return out

    def load_state_dict(self, state):
        self._call("load_state_dict", state)

    def save_checkpoint(self, directory, tag: int) -> dict:
        blocks = [b for b in self._call("checkpoint", (os.fspath(directory), int(tag))) if b]
        return {"kind": "rev_blocks", "n_points": self.n_points, "blocks": blocks}

    def load_checkpoint(self, directory, description: dict) -> None:
        _check_description(description, self.n_points)
        try:
            self._call("restore", (os.fspath(directory), description["blocks"]))
        except RuntimeError as exc:  # a rank's block is not this run's: the files' fault
            raise ValueError(str(exc)) from None

    def close(self):
        """Release the workers (rank 0); False if a worker did not answer (a stopped
        rank cannot be released: the caller ends the run with MPI_Abort)."""
        if not self._closed and self.rank == 0:
            for r in range(1, self.size):
                if r not in self.lost:
                    self.comm.send(("stop", None), dest=r, tag=TAG_COMMAND)
        self._closed = True
        return not self.lost

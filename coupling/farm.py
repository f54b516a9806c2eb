"""Where the REVs live: one process (:class:`SerialFarm`) or MPI ranks (:class:`MpiFarm`).

A farm holds the blocks of :class:`coupling.rev_points.RevCells` and carries a command to
every block: ``call(command, *args, per_point=None)`` runs ``command`` (one of
:data:`coupling.rev_points.BLOCK_COMMANDS`, or ``save_block`` / ``load_blocks``, which
write and read a block's checkpoint file) on each block and returns the blocks' answers in
rank order = Gauss-point order; ``per_point`` (ngp, ...) is dealt out, each block getting
its rows as the first argument. What the answers mean, and the interface the FE side sees,
is :class:`coupling.material.RevPoints`'; a farm knows no command but the two that touch
files. ``close()`` releases the worker ranks.

Checkpoints (:mod:`coupling.checkpoint`): each block writes its own REVs to its own file,
keyed by the Gauss-point range, and on restart reads the Gauss points it owns from
whichever files hold them (so the number of ranks may change between the two).

MPI: every rank owns a fixed contiguous block of Gauss points [lo, hi), resident for the
whole run. Each packing of the pool is prepared on one rank (the packings some rank needs
dealt to the ranks in turn, all ranks preparing at once) and sent to the ranks whose Gauss
points use it (seeds from the realisation number: the same bits on any rank).
Rank 0 runs the FE solver and is the only caller of ``call``; the other ranks sit in
:meth:`MpiFarm.serve`. Per command one message goes to each worker (the command, its
arguments and the worker's rows of ``per_point``: for an evaluation its strains and the
tangent flag) and one answer comes back from each; concatenated in rank order, the results
are bitwise those of a serial run. An exception on any rank travels back in its answer and
is raised on rank 0 with its Gauss-point id; rank 0 then stops every rank, so nothing
hangs.

A rank that does not answer (stopped, hung): rank 0 waits for the workers' answers
:data:`RANK_TIMEOUT` seconds (``FE2DEM_RANK_TIMEOUT``, default 600) past the end of its
own share of the same work (the blocks are of equal size, so a slow REV call or a kernel
compilation slows rank 0's share alike; a worker more than that behind it is stopped or
hung), then raises :class:`RankTimeout` naming the ranks; the run ends (MPI_Abort) and can
be resumed from its last checkpoint. The preparation is bounded alike: every rank waits for
the other ranks' packings, and rank 0 for every rank's word that its block is built, at
most that long past its own share (the shares differ by one packing at most).

``mpi4py`` is imported only when the process was started by an MPI launcher (PMI / PMIx
/ Open MPI environment variables) with more than one rank; otherwise runs are serial.
"""
from __future__ import annotations

import os
import pickle
import time

import numpy as np

from .checkpoint import read_blocks, write_block
from .rev_points import BLOCK_COMMANDS, RevCells, RevError, RevParams, prepare_realization, \
    realization_of

__all__ = ["LAUNCHER_SIZE_VARS", "MpiFarm", "RANK_TIMEOUT", "RankTimeout", "SerialFarm",
           "block", "rank_timeout", "world"]

LAUNCHER_SIZE_VARS = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS")
#: message tags: rank 0 -> workers, workers -> rank 0, packings, "my block is built"
TAG_COMMAND, TAG_ANSWER, TAG_POOL, TAG_READY = 0x7E50, 0x7E51, 0x7E52, 0x7E53
RANK_TIMEOUT = 600.0  # [s] default of FE2DEM_RANK_TIMEOUT
POLL = 0.0005  # [s] between two looks for the other ranks' messages
#: what a RankTimeout says of the run: during its steps, and before its first one
RUN_ENDS = "the run ends here, its last checkpoint stands (fe2dem run --resume)"
PREPARATION_ENDS = ("the run ends here, before its first step (a resumed run's checkpoint "
                    "stands as it was)")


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
    """Ranks that did not answer in time (stopped or hung)."""

    fe2dem_plain = True  # its message is the whole report (coupling.cli)


def world():
    """MPI.COMM_WORLD if launched with more than one rank, else None (no mpi4py import)."""
    size = 1
    for var in LAUNCHER_SIZE_VARS:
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


class _Farm:
    """What both farms do with the block this process holds (``self.cells``, Gauss points
    [``self.lo``, ``self.hi``))."""

    def _local(self, command: str, args: tuple, rows):
        """``command`` on this process's block; ``rows``: its rows of ``per_point``."""
        if command == "save_block":  # args: (directory, tag)
            directory, tag = args
            return write_block(directory, tag, self.lo, self.hi, self.cells.state_dict())
        if command == "load_blocks":  # args: (directory, the checkpoint's block files)
            directory, blocks = args
            return self.cells.load_state_dict(read_blocks(directory, blocks,
                                                          self.cells.gauss_ids))
        if command not in BLOCK_COMMANDS:
            raise ValueError(f"unknown farm command {command!r}")
        answer = getattr(self.cells, command)
        if not callable(answer):  # a counter
            return answer
        return answer(*args) if rows is None else answer(rows, *args)


class SerialFarm(_Farm):
    """All REVs in this process: one block."""

    rank, size = 0, 1

    def __init__(self, params: RevParams, n_points: int, sigma0: float, cells=RevCells):
        """``cells``: the block's class (or factory), called as
        ``cells(params, gauss_ids, sigma0)``."""
        self.n_points = n_points
        self.lo, self.hi = 0, n_points
        self.cells = cells(params, np.arange(n_points), sigma0)
        self.timings = {"evaluate": 0.0, "communication": 0.0}

    def call(self, command: str, *args, per_point=None, error=RuntimeError) -> list:
        """[the block's answer]; its exceptions propagate as they are (``error`` is
        :meth:`MpiFarm.call`'s)."""
        t0 = time.perf_counter()
        try:
            return [self._local(command, args, per_point)]
        finally:
            self.timings["evaluate"] += time.perf_counter() - t0

    def close(self) -> bool:
        return True


class MpiFarm(_Farm):
    """REV blocks resident on the ranks of ``comm``; construct it on every rank."""

    def __init__(self, comm, params: RevParams, n_points: int, sigma0: float, cells=RevCells):
        """``cells``: the blocks' class (or factory), called as
        ``cells(params, gauss_ids, sigma0, pool)``. Raises RuntimeError on every rank if
        any rank failed to prepare its block (every rank's errors, once each), or
        :class:`RankTimeout` if a rank did not take part within the rank timeout."""
        self.comm = comm
        self.rank = comm.Get_rank()
        self.size = comm.Get_size()
        self.n_points = n_points
        self.lo, self.hi = block(n_points, self.rank, self.size)
        self.timeout = rank_timeout()
        self.timings = {"evaluate": 0.0, "communication": 0.0}
        self.lost = []  # ranks that did not answer: they cannot be released
        self._closed = False
        self.cells = None
        pool, error, sent = self._shared_pool(params, sigma0)
        if error is None:
            try:
                self.cells = cells(params, np.arange(self.lo, self.hi), sigma0, pool)
            except Exception as exc:  # anything else that fails building this block
                error = f"rank {self.rank}: preparing Gauss points {self.lo}..{self.hi - 1}: {exc}"
        errors = self._agree(error)
        for request in sent:  # every rank has its packings: it said so in _agree
            request.wait()
        if errors:
            raise RuntimeError("; ".join(errors))

    # ---- preparation
    def _shared_pool(self, params: RevParams, sigma0: float):
        """(this rank's packings by realisation, the first preparation error of any rank
        or one of this rank's own or None, the pending sends). The realisations some rank
        needs, in ascending order, are dealt to the ranks in turn; every rank prepares its
        share (the ranks at once), then sends every other rank one message: the packings of
        its share that rank needs, or its error (it stops at its first: the run stops)."""
        rank, size = self.rank, self.size
        needs = [{realization_of(g, params) for g in range(*block(self.n_points, r, size))}
                 for r in range(size)]
        needed = sorted(set().union(*needs))
        owner = {k: i % size for i, k in enumerate(needed)}
        made, failed = {}, None  # failed: (position in needed, message)
        for k in needed:
            if owner[k] != rank:
                continue
            try:
                made[k] = pickle.dumps(prepare_realization(params, k, sigma0),
                                       protocol=pickle.HIGHEST_PROTOCOL)
            except Exception as exc:  # travels to every rank below
                failed = (needed.index(k), f"rank {rank}: preparing packing {k}: {exc}")
                break
        others = [r for r in range(size) if r != rank]
        sent = [self.comm.isend(("error", failed) if failed else
                                ("ok", {k: b for k, b in made.items() if k in needs[r]}),
                                dest=r, tag=TAG_POOL) for r in others]
        got = self._receive(others, TAG_POOL, time.perf_counter() + self.timeout,
                            "while the REV packings were shared out", PREPARATION_ENDS)
        failures = [m[1] for m in got.values() if m[0] == "error"] + ([failed] if failed else [])
        if failures:  # the first packing that failed, in the order of the pool
            return {}, min(failures)[1], sent
        mine, own_error = {}, None
        for k in sorted(needs[rank]):
            data = made[k] if owner[k] == rank else got[owner[k]][1][k]
            try:
                mine[k] = pickle.loads(data)
            except Exception as exc:  # mine alone
                own_error = own_error or f"rank {rank}: receiving packing {k}: {exc}"
        return mine, own_error, sent

    def _agree(self, error: str | None) -> list:
        """Every rank's preparation error, once each in rank order (empty: all built), on
        every rank: the workers tell rank 0, rank 0 tells them all."""
        if self.rank != 0:
            self.comm.send(error, dest=0, tag=TAG_READY)
            return self.comm.recv(source=0, tag=TAG_READY)
        got = self._receive(range(1, self.size), TAG_READY,
                            time.perf_counter() + self.timeout, "while the REV blocks were built",
                            PREPARATION_ENDS)
        errors = list(dict.fromkeys(e for e in [error, *got.values()] if e))
        for r in range(1, self.size):
            self.comm.send(errors, dest=r, tag=TAG_READY)
        return errors

    def _receive(self, sources, tag: int, deadline: float, what: str,
                 ends: str = RUN_ENDS) -> dict:
        """{rank: its message} of every rank of ``sources``; :class:`RankTimeout` for the
        ranks that have sent none by ``deadline`` (perf_counter seconds): they did not
        answer ``what``, and ``ends`` says what becomes of the run."""
        got = {}
        waiting = list(sources)
        while waiting:
            for r in list(waiting):
                if self.comm.Iprobe(source=r, tag=tag):
                    got[r] = self.comm.recv(source=r, tag=tag)
                    waiting.remove(r)
            if waiting:
                if time.perf_counter() > deadline:
                    self.lost = waiting
                    names = ", ".join(str(r) for r in waiting)
                    raise RankTimeout(
                        f"MPI rank(s) {names} did not answer {what} within {self.timeout:g} "
                        f"s after rank {self.rank} had done its own share "
                        f"(FE2DEM_RANK_TIMEOUT = {self.timeout:g} s): stopped or hung; {ends}")
                time.sleep(POLL)
        return got

    # ---- commands
    def _safe_local(self, command, args, rows):
        """:meth:`_local` with its exception as an answer: ("ok", value) or ("error", text)."""
        try:
            return "ok", self._local(command, args, rows)
        except RevError as exc:
            return "error", str(exc)
        except Exception as exc:
            return "error", f"rank {self.rank}: {type(exc).__name__}: {exc}"

    def call(self, command: str, *args, per_point=None, error=RuntimeError) -> list:
        """Rank 0: send ``command`` to every worker, do its own share, collect every
        worker's answer (in rank order); the ranks' errors are raised as one ``error``."""
        t0 = time.perf_counter()
        sent = []
        for r in range(1, self.size):
            lo, hi = block(self.n_points, r, self.size)
            rows = None if per_point is None else per_point[lo:hi]
            sent.append(self.comm.isend((command, args, rows), dest=r, tag=TAG_COMMAND))
        t1 = time.perf_counter()
        mine = self._safe_local(command, args,
                                None if per_point is None else per_point[self.lo:self.hi])
        t2 = time.perf_counter()
        got = self._receive(range(1, self.size), TAG_ANSWER, t2 + self.timeout,
                            f"the {command!r} command")
        for request in sent:
            request.wait()  # every worker has answered, so it has received its command
        t3 = time.perf_counter()
        self.timings["evaluate"] += t2 - t1
        self.timings["communication"] += (t1 - t0) + (t3 - t2)
        results = [mine] + [got[r] for r in range(1, self.size)]
        errors = [r[1] for r in results if r[0] == "error"]
        if errors:
            raise error("; ".join(errors))
        return [r[1] for r in results]

    def serve(self) -> None:
        """Ranks > 0: execute rank 0's commands until it says stop."""
        while True:
            command, args, rows = self.comm.recv(source=0, tag=TAG_COMMAND)
            if command == "stop":
                return
            self.comm.send(self._safe_local(command, args, rows), dest=0, tag=TAG_ANSWER)

    def close(self) -> bool:
        """Release the workers (rank 0); False if a worker did not answer (a stopped
        rank cannot be released: the caller ends the run with MPI_Abort)."""
        if not self._closed and self.rank == 0:
            for r in range(1, self.size):
                if r not in self.lost:
                    self.comm.send(("stop", (), None), dest=r, tag=TAG_COMMAND)
        self._closed = True
        return not self.lost

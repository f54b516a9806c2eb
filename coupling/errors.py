"""How an error of ``fe2dem`` is reported: one line ``fe2dem: error: ...`` on stderr and an
exit code (2: bad input, 1: a runtime failure, 130: an interrupt).

Used by the top-level handler of :mod:`coupling.cli` and by the MPI ranks of ``fe2dem
run`` (:mod:`coupling.driver`, :mod:`coupling.launch`), so that a serial run and rank 0
under MPI report alike.
"""
from __future__ import annotations

import sys

__all__ = ["interrupted", "describe", "error_line", "report_error"]


def error_line(message: str) -> None:
    """Print ``fe2dem: error: MESSAGE`` on stderr, on one line."""
    text = " ".join(str(message).split("\n")).strip()
    print(f"fe2dem: error: {text}", file=sys.stderr, flush=True)


def interrupted(exc: BaseException | None) -> bool:
    """Whether ``exc`` is a KeyboardInterrupt (a second SIGTERM/SIGINT) or was caused by
    one (its ``__cause__`` / ``__context__`` chain holds one)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def describe(exc: BaseException) -> tuple[str, int]:
    """(one-line message, exit code) of an exception that reached the top: 2 for bad
    input (ValueError, a file that cannot be read or written), 1 for a runtime failure,
    130 for an interrupt (also one that reached a compiled kernel's caller as another
    error: numba's 'returned a result with an exception set' SystemError)."""
    if interrupted(exc):
        return "interrupted", 130
    if isinstance(exc, ValueError):
        return str(exc), 2
    if getattr(exc, "fe2dem_plain", False):  # a runtime failure that says all itself
        return str(exc), 1
    if isinstance(exc, MemoryError):
        return ("out of memory (the case is larger than this machine can hold: reduce "
                "the mesh or the spheres per REV)"), 1
    if isinstance(exc, OSError):
        where = f": {exc.filename}" if exc.filename else ""
        return f"{exc.strerror or exc}{where}", 1 if exc.errno not in (2, 13, 20, 21) else 2
    return f"{type(exc).__name__}: {exc} (a failure inside fe2dem; run with --debug for " \
           f"the traceback)", 1


def report_error(exc: BaseException, debug: bool = False) -> int:
    """The one report of an exception that reached the top (the serial run's and rank 0's
    under MPI): one line ``fe2dem: error: ...`` on stderr, the traceback with ``debug``;
    returns the exit code of :func:`describe`."""
    message, code = describe(exc)
    error_line(message)
    if debug:
        import traceback
        traceback.print_exception(exc)
    return code

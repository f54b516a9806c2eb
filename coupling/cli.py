"""The ``fe2dem`` command line.

Sub-commands are registered by the module that owns them, so that this file stays a
dispatcher: ``fe2dem rev ...`` lives in :mod:`rev.cli`, ``fe2dem run ...`` in
:mod:`coupling.driver`, ``fe2dem compare ...`` in :mod:`coupling.compare`, ``fe2dem
warmup`` in :mod:`coupling.warmup`. Heavy imports (numba kernels, scikit-fem) happen
only inside the chosen sub-command.
"""
from __future__ import annotations

import os

# Parallelism is by MPI ranks, one REV block each: BLAS threads would only oversubscribe
# the cores (measured: a 600-DOF condensed tangent takes 80 ms with OpenBLAS threads on a
# busy 2-core machine, 13 ms with one). Set before numpy is imported; a user's explicit
# setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402

from coupling.errors import describe, error_line, report_error  # noqa: E402

# a value argparse would take for an option because it starts with '-' ("-1e-6"; argparse
# itself recognises only "-1" and "-0.5" as negative numbers)
_NEGATIVE = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|nan)$", re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """argparse with the CLI's one-line errors: ``fe2dem: error: ...`` and exit code 2
    (the usage is in ``--help``). A negative number given as a separate word to an option
    gets the hint to write ``--flag=-1e-6``. Every parser of the CLI has ``--debug`` (a
    sub-command's too, so it works before or after the sub-command's name; its default
    does not overwrite the top-level's), ``debug_help`` its help line."""

    def __init__(self, *args, debug_help="show the Python traceback of an error", **kwargs):
        super().__init__(*args, **kwargs)
        self.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                          help=debug_help)

    def error(self, message):
        argv = getattr(self, "_argv", None) or sys.argv[1:]
        m = re.match(r"argument (\S+?)(/\S+)?: expected one argument", message)
        if m:
            flags = m.group(1).split("/")
            for i, word in enumerate(argv[:-1]):
                if word in flags and _NEGATIVE.match(argv[i + 1]):
                    message += (f" (a negative value must be written {word}={argv[i + 1]})")
                    break
        said = re.match(r"argument \S+: (--\S+ = .*)$", message)
        if said:  # the type= function named the flag already
            message = said.group(1)
        sub = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        see = f"see fe2dem {sub} --help" if sub else "see fe2dem --help"
        error_line(f"{message} ({see})")
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="fe2dem",
        description="FE² multiscale solver for bonded granular materials (FEM × periodic DEM).",
        debug_help="show the Python traceback of an error (after its one-line message)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True

    from rev import cli as rev_cli

    rev_cli.add_parser(sub)
    from coupling import driver

    driver.add_parser(sub)
    from coupling import compare

    compare.add_parser(sub)
    from coupling import warmup

    warmup.add_parser(sub)
    return parser


#: the rank of this process, as MPI launchers announce it (MPICH's Hydra, Open MPI, PMIx)
_RANK_VARS = ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK")


def worker_rank() -> bool:
    """Whether this process is a rank other than 0 of an MPI launch: every rank
    validates the same input alike, and rank 0 alone reports a refusal (a worker's own
    failures are :func:`coupling.launch.worker_failed`'s)."""
    for var in _RANK_VARS:
        try:
            if int(os.environ.get(var, "")) > 0:
                return True
        except ValueError:
            continue
    return False


def _one_process(command: str) -> None:
    """Refuse an MPI launch of a command that runs in one process (``rev biaxial``,
    ``compare``): its N ranks would each do the whole work into the same folder. Every
    rank refuses alike; rank 0 alone reports it (:func:`main`)."""
    from coupling.launch import launched_ranks
    n, var = launched_ranks()
    if n > 1:
        raise ValueError(f"fe2dem {command} runs in one process, launched here as {n} ranks "
                         f"({var} = {n}): each would do the whole work into the same folder; "
                         f"run it without mpiexec (only fe2dem run of kind = 'rev' uses MPI "
                         f"ranks)")


def main(argv: list[str] | None = None) -> int:
    """``fe2dem``: parse, dispatch, and turn any exception into one line
    ``fe2dem: error: ...`` on stderr (exit 2: bad input; 1: runtime failure); ``--debug``
    adds the traceback."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    Parser._argv = argv
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error, already reported in one line
        return exc.code if isinstance(exc.code, int) else 2
    finally:
        Parser._argv = None
    debug = getattr(args, "debug", False)
    try:
        if args.command != "run":
            _one_process(" ".join(filter(None, (args.command,
                                                getattr(args, "rev_command", None)))))
        return int(args.func(args) or 0)
    except SystemExit:
        raise
    except BaseException as exc:  # noqa: BLE001 - the one top-level handler
        if worker_rank():  # rank 0 reports the same refusal, once
            return describe(exc)[1]
        return report_error(exc, debug)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The ``fe2dem`` command line.

Sub-commands are registered by the module that owns them, so that this file stays a
dispatcher: ``fe2dem rev ...`` lives in :mod:`rev.cli`, ``fe2dem run ...`` in
:mod:`coupling.driver`. Heavy imports (numba kernels, scikit-fem) happen only inside
the chosen sub-command.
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
import sys  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fe2dem",
        description="FE² multiscale solver for bonded granular materials (FEM × periodic DEM).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    from rev import cli as rev_cli

    rev_cli.add_parser(sub)
    from coupling import driver

    driver.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # invalid parameters: a clear message, no traceback
        print(f"fe2dem: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

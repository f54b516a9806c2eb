"""``fe2dem warmup [CASE]``: compile a case's kernels into numba's cache ahead of a run.

A material kind with kernels to compile says how (:attr:`MaterialKind.compile`; for
``kind = "rev"`` :func:`coupling.progress.warm_up_kernels`, on a 20-sphere REV); ``fe2dem
run`` does the same by itself before it prepares anything.
"""
from __future__ import annotations

import time

__all__ = ["add_parser", "warmup_command"]


def add_parser(sub) -> None:
    """Register ``warmup`` on an argparse sub-parsers object (called by :mod:`coupling.cli`)."""
    p = sub.add_parser("warmup", help="compile the DEM kernels ahead of a run",
                       description="Compile the DEM kernels (numba) of a REV case into "
                                   "numba's cache, once per checkout and version (about a "
                                   "minute or two), so that the first fe2dem run does not; "
                                   "fe2dem run does it by itself otherwise. Loads them when "
                                   "they are cached already.")
    p.add_argument("case", nargs="?", metavar="CASE.toml",
                   help="a case with [material] kind = 'rev' (default: the main job's, "
                        "cases/biaxial_rev.toml)")
    p.set_defaults(func=warmup_command)


def warmup_command(args) -> int:
    import sys

    from rev.jit_cache import cache_dir

    from .case import default_case, load_case
    from .material_kinds import MATERIAL_KINDS, material_kind
    case = default_case() if args.case is None else load_case(args.case)
    kind = material_kind(case["material"]["kind"])
    if kind.compile is None:
        compiled = [name for name, k in MATERIAL_KINDS.items() if k.compile is not None]
        raise ValueError(f"{args.case}: material.kind = {case['material']['kind']!r} has no "
                         f"DEM kernels to compile (only kind = {', '.join(map(repr, compiled))})")
    t0 = time.perf_counter()
    watch = kind.compile(case, sys.stdout)
    if watch is None or not watch.announced:  # nothing (or under a second) to compile
        print(f"the DEM kernels are compiled already (numba cache {cache_dir()}); loaded "
              f"in {time.perf_counter() - t0:.1f} s")
    return 0

"""Fault injection for tests: a block of REVs whose one Gauss point misbehaves.

Nothing in fe2dem imports this module; a test hands the double to the farm it builds::

    SerialFarm(params, n, sigma0, cells=faulty(3, "raise"))
    rev_factory(params, ctx, cells=faulty(5, "status"))  # what the driver calls for kind = "rev"

``"raise"`` makes that Gauss point's REV raise inside its call (as a bug in an REV would);
``"status"`` makes it report ``NOT_BALANCED`` (a failed relaxation). A run under
``mpiexec`` gets it the same way, from a script every rank runs before
:func:`coupling.cli.main` (tests/coupling/test_fe2.py).
"""
from __future__ import annotations

import dataclasses
import functools

from rev.status import RevStatus

from .rev_points import RevCells

__all__ = ["FAULTS", "FaultyCells", "faulty"]

FAULTS = ("raise", "status")


class FaultyCells(RevCells):
    """:class:`RevCells` whose Gauss point ``fault[0]`` fails as ``fault[1]`` says."""

    def __init__(self, *args, fault: tuple[int, str], **kwargs):
        gauss_id, kind = fault
        if kind not in FAULTS:
            raise ValueError(f"fault {kind!r}: valid is one of {FAULTS}")
        super().__init__(*args, **kwargs)
        self.fault = (int(gauss_id), kind)

    def trial_of(self, point, strain, tangent=True):
        gauss_id, kind = self.fault
        if point.gauss_id == gauss_id and kind == "raise":
            raise RuntimeError("injected fault (coupling.faults)")
        stage = super().trial_of(point, strain, tangent)
        if point.gauss_id == gauss_id:
            stage.response = dataclasses.replace(stage.response,
                                                 status=int(RevStatus.NOT_BALANCED))
        return stage


def faulty(gauss_id: int, kind: str = "status"):
    """The ``cells`` factory of a farm whose Gauss point ``gauss_id`` fails as ``kind``."""
    return functools.partial(FaultyCells, fault=(gauss_id, kind))

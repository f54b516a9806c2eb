"""Fault injection for tests (never used by a production run).

``FE2DEM_INJECT_FAULT = "<gauss id>:raise"`` makes that Gauss point's REV raise inside
its call (as a bug in an REV would); ``"<gauss id>:status"`` makes it report
``NOT_BALANCED`` (a failed relaxation). The variable is read once, when a farm builds its blocks
(:func:`coupling.rev_points.cells_class`), so a subprocess (``mpiexec fe2dem run``) can be
given a fault through its environment.
"""
from __future__ import annotations

import os

from rev.status import RevStatus

from .rev_points import RevCells


def parse(spec: str) -> tuple[int, str]:
    gid, _, kind = spec.partition(":")
    kind = kind or "status"
    if kind not in ("raise", "status"):
        raise ValueError(f"FE2DEM_INJECT_FAULT = {spec!r}: valid is '<gauss id>:raise' or "
                         f"'<gauss id>:status'")
    return int(gid), kind


class FaultyCells(RevCells):
    """:class:`RevCells` whose one Gauss point misbehaves as ``FE2DEM_INJECT_FAULT`` says."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.fault = parse(os.environ["FE2DEM_INJECT_FAULT"])

    def _point(self, i, strain, tangent=True):
        gid, kind = self.fault
        if self.gauss_ids[i] == gid and kind == "raise":
            raise RuntimeError("injected fault (FE2DEM_INJECT_FAULT)")
        out = super()._point(i, strain, tangent)
        if self.gauss_ids[i] == gid:
            out = out[:3] + (int(RevStatus.NOT_BALANCED),) + out[4:]
        return out

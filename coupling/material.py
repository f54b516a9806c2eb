"""``[material] kind = "rev"``: the MaterialPoints protocol over a farm of REVs.

:class:`RevPoints` is the one interface the FE side sees (:mod:`fem.material`); it says
what each command means for all Gauss points together and joins the blocks' answers in
Gauss-point order. Where the REVs live is the farm's (:mod:`coupling.farm`), what one
block of REVs does is :class:`coupling.rev_points.RevCells`'.
"""
from __future__ import annotations

import os
import sys

import numpy as np

from rev.status import RevStatus, describe

from .farm import MpiFarm, SerialFarm, world
from .rev_points import DIAGNOSTICS, RevCells, RevParams

__all__ = ["RevPoints", "RevParams", "make_farm", "rev_factory", "DIAGNOSTICS"]


def _joined(parts: list) -> tuple:
    """The blocks' answers (tuples of arrays and {name: array} diagnostics), each field
    concatenated in block order = Gauss-point order."""
    out = []
    for field in zip(*parts):
        if isinstance(field[0], dict):
            out.append({k: np.concatenate([f[k] for f in field]) for k in field[0]})
        else:
            out.append(np.concatenate(field))
    return tuple(out)


class RevPoints:
    """MaterialPoints (see :mod:`fem.material`) backed by a farm of REVs.

    ``evaluate`` restores every REV's committed state and returns stress, tangent,
    status and the diagnostics of :data:`rev.point.DIAGNOSTICS`; a failed REV
    reports a nonzero status (Newton makes it a material failure and the step is cut).
    """

    #: a committed call that reached more than this many times ``inertial_number`` (at the
    #: pressure it reached) was loaded in the dynamic regime: a lost pressure, or a capped
    #: load (``capped_load = "relax"``); it was relaxed before use, and is counted
    DYNAMIC_FACTOR = 10.0

    def __init__(self, farm, n_points: int, inertial_number: float = RevParams.inertial_number):
        self.farm = farm
        self.n_points = n_points
        self.inertial_number = float(inertial_number)
        self.suggested_step_factor = 1.0
        self.last_diagnostics = None
        self._last_strain = None  # of the last evaluate (form_tangent's)

    def evaluate(self, strain, tangent: bool = True):
        """``tangent=False``: residual only — no REV forms its tangent (the returned one is
        NaN); :meth:`form_tangent` forms them afterwards if they are needed."""
        strain = np.ascontiguousarray(strain, dtype=np.float64)
        if strain.shape != (self.n_points, 3):
            raise ValueError(f"strain has shape {strain.shape}, expected ({self.n_points}, 3)")
        stress, tangent, status, diag = _joined(
            self.farm.call("evaluate", bool(tangent), per_point=strain))
        self.last_diagnostics = diag
        self._last_strain = strain.copy()
        _report_failures(status)
        return stress, tangent, status, diag

    def form_tangent(self):
        """(tangent (ngp,3,3), status (ngp,), diagnostics) of the last :meth:`evaluate`,
        the tangents it skipped formed now (see :mod:`fem.material`)."""
        if self._last_strain is None:
            raise RuntimeError("form_tangent() before evaluate()")
        tangent, status, diag = _joined(self.farm.call("form_tangent",
                                                       per_point=self._last_strain))
        self.last_diagnostics = diag
        _report_failures(status)
        return tangent, status, diag

    @property
    def rev_calls(self) -> int:
        """REV calls made so far (all Gauss points, all ranks; trial strains the elastic
        shortcut or the committed response answered are not calls): a cost counter."""
        return int(sum(self.farm.call("rev_calls")))

    @property
    def tangents_formed(self) -> int:
        """REV tangents formed so far (all Gauss points, all ranks): a cost counter."""
        return int(sum(self.farm.call("tangents_formed")))

    def flagged_points(self, diagnostics) -> int:
        """Gauss points whose response was loaded in the dynamic regime: their REV call
        reached an inertial number above ``DYNAMIC_FACTOR × inertial_number`` (steps.csv's
        ``dynamic_points``; fields.h5 holds each point's ``inertial_number``)."""
        reached = np.asarray(diagnostics.get("inertial_number", ()), dtype=float)
        return int(np.count_nonzero(reached > self.DYNAMIC_FACTOR * self.inertial_number))

    @staticmethod
    def describe_status(code: int) -> str:
        """The REV reason of a Gauss-point status (fem records it with the point)."""
        try:
            return RevStatus(int(code)).name
        except ValueError:
            return f"UNKNOWN_{int(code)}"

    def commit(self):
        self.farm.call("commit")

    def initial_stress(self):
        return np.concatenate(self.farm.call("initial_stress"))

    def initial_tangent(self):
        """K0 of the viscous strategy: the prepared REVs' condensed tangents (ngp, 3, 3)."""
        return np.concatenate(self.farm.call("initial_tangent"))

    def state_dict(self):
        out = {}
        for part in self.farm.call("state_dict"):
            out.update(part)
        return out

    def load_state_dict(self, state):
        self.farm.call("load_state_dict", state)

    def save_checkpoint(self, directory, tag: int) -> dict:
        """Every block writes its own REVs (see :mod:`coupling.checkpoint`)."""
        blocks = [b for b in self.farm.call("save_block", os.fspath(directory), int(tag)) if b]
        return {"kind": "rev_blocks", "n_points": self.n_points, "blocks": blocks}

    def load_checkpoint(self, directory, description: dict) -> None:
        """ValueError if the files are not this run's (a rank's block included)."""
        if description.get("kind") != "rev_blocks" or \
                description.get("n_points") != self.n_points:
            raise ValueError(f"checkpoint: REV blocks of {description.get('n_points')} Gauss "
                             f"points, this run has {self.n_points}")
        self.farm.call("load_blocks", os.fspath(directory), description["blocks"],
                       error=ValueError)

    def close(self):
        """Release the farm's workers; False if one could not be (it did not answer)."""
        return self.farm.close()


def _report_failures(status) -> None:
    failed = np.flatnonzero(status)
    if failed.size:  # divergence is data; say where, Newton decides what to do
        shown = ", ".join(f"{g} ({describe(status[g])})" for g in failed[:10])
        more = f" and {failed.size - 10} more" if failed.size > 10 else ""
        print(f"fe2dem: REV failure at Gauss point(s) {shown}{more}", file=sys.stderr,
              flush=True)


def make_farm(params: RevParams, n_points: int, sigma0: float, comm=None, cells=RevCells):
    """A SerialFarm, or an MpiFarm when ``comm`` (or the launcher's world) has > 1 rank;
    ``cells``: the class (or factory) of its blocks (a test's fault double)."""
    comm = comm if comm is not None else world()
    if comm is None or comm.Get_size() == 1:
        return SerialFarm(params, n_points, sigma0, cells=cells)
    return MpiFarm(comm, params, n_points, sigma0, cells=cells)


def rev_factory(params: dict, ctx, cells=RevCells):
    """Material factory of the driver registry (``coupling.material_kinds.MATERIAL_KINDS["rev"]``);
    ``cells``: as :func:`make_farm`'s."""
    rev_params = RevParams.from_dict(params)
    sigma0 = -float(ctx.initial_sigma_zz)
    if not sigma0 > 0:
        raise ValueError("kind = 'rev' needs a confining pressure > 0 (the REVs are "
                         "prepared under it)")
    farm = make_farm(rev_params, ctx.n_points, sigma0, cells=cells)
    return RevPoints(farm, ctx.n_points, rev_params.inertial_number)

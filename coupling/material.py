"""``[material] kind = "rev"``: the MaterialPoints protocol over a farm of REVs."""
from __future__ import annotations

import sys

import numpy as np

from rev.status import RevStatus, describe

from .farm import MpiFarm, SerialFarm, world
from .rev_points import DIAGNOSTICS, RevParams


class RevPoints:
    """MaterialPoints (see :mod:`fem.material`) backed by a farm of REVs.

    ``evaluate`` restores every REV's committed state and returns stress, tangent,
    status and the diagnostics of :data:`rev.point.DIAGNOSTICS`; a failed REV
    reports a nonzero status (Newton makes it a material failure and the step is cut).
    """

    def __init__(self, farm, n_points: int):
        self.farm = farm
        self.n_points = n_points
        self.suggested_step_factor = 1.0
        self.last_diagnostics = None
        self._last_strain = None  # of the last evaluate (form_tangent's)

    def evaluate(self, strain, tangent: bool = True):
        """``tangent=False``: residual only — no REV forms its tangent (the returned one is
        NaN); :meth:`form_tangent` forms them afterwards if they are needed."""
        strain = np.asarray(strain, dtype=np.float64)
        if strain.shape != (self.n_points, 3):
            raise ValueError(f"strain has shape {strain.shape}, expected ({self.n_points}, 3)")
        stress, tangent, status, diag = self.farm.evaluate(strain, tangent=tangent)
        self.last_diagnostics = diag
        self._last_strain = strain.copy()
        _report_failures(status)
        return stress, tangent, status, diag

    def form_tangent(self):
        """(tangent (ngp,3,3), status (ngp,), diagnostics) of the last :meth:`evaluate`,
        the tangents it skipped formed now (see :mod:`fem.material`)."""
        if getattr(self, "_last_strain", None) is None:
            raise RuntimeError("form_tangent() before evaluate()")
        tangent, status, diag = self.farm.form_tangent(self._last_strain)
        self.last_diagnostics = diag
        _report_failures(status)
        return tangent, status, diag

    @property
    def tangents_formed(self) -> int:
        """REV tangents formed so far (all Gauss points, all ranks): a cost counter."""
        return self.farm.tangents_formed

    @staticmethod
    def describe_status(code: int) -> str:
        """The REV reason of a Gauss-point status (fem records it with the point)."""
        return RevStatus(int(code)).name if int(code) in RevStatus._value2member_map_ \
            else f"UNKNOWN_{int(code)}"

    def commit(self):
        self.farm.commit()

    def initial_stress(self):
        return self.farm.initial_stress()

    def initial_tangent(self):
        """K0 of the viscous strategy: the prepared REVs' condensed tangents (ngp, 3, 3)."""
        return self.farm.initial_tangent()

    def state_dict(self):
        return self.farm.state_dict()

    def load_state_dict(self, state):
        self.farm.load_state_dict(state)

    def save_checkpoint(self, directory, tag: int) -> dict:
        """Every rank writes its own REVs (see :mod:`coupling.checkpoint`)."""
        return self.farm.save_checkpoint(directory, tag)

    def load_checkpoint(self, directory, description: dict) -> None:
        self.farm.load_checkpoint(directory, description)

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


def make_farm(params: RevParams, n_points: int, sigma0: float, comm=None):
    """A SerialFarm, or an MpiFarm when ``comm`` (or the launcher's world) has > 1 rank."""
    comm = comm if comm is not None else world()
    if comm is None or comm.Get_size() == 1:
        return SerialFarm(params, n_points, sigma0)
    return MpiFarm(comm, params, n_points, sigma0)


def rev_factory(params: dict, ctx):
    """Material factory of the driver registry (``coupling.material_kinds.MATERIAL_KINDS["rev"]``)."""
    rev_params = RevParams.from_dict(params)
    sigma0 = -float(ctx.initial_sigma_zz)
    if not sigma0 > 0:
        raise ValueError("kind = 'rev' needs a confining pressure > 0 (the REVs are "
                         "prepared under it)")
    farm = make_farm(rev_params, ctx.n_points, sigma0)
    return RevPoints(farm, ctx.n_points)


__all__ = ["RevPoints", "RevParams", "make_farm", "rev_factory", "DIAGNOSTICS"]

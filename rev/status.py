"""The one status vocabulary of an REV, from the engine to ``steps.csv``.

Every code is an :class:`RevStatus` (an ``int``, 0 = success): the engine's run outcomes,
the refusals of :func:`rev.deform` and the outcomes of an REV call
(:func:`rev.respond`, load-step cap, vanished network, tangent). A Gauss point's status in
the FE problem *is* its REV's code, so a failed Newton attempt can name the reason and the
Gauss point (``fem`` treats any nonzero status as a material failure).
"""
from __future__ import annotations

from enum import IntEnum

__all__ = ["RevStatus", "describe"]


class RevStatus(IntEnum):
    OK = 0
    NOT_BALANCED = 1            # the relaxation (or a servo) hit its step cap
    NON_FINITE = 2              # NaN/Inf in forces, positions or the response
    CELL_TOO_SMALL = 3          # cell narrower than twice the neighbour cutoff
    UNSTABLE_TIME_STEP = 4      # dt above the stability limit of the state (not run)
    LOAD_STEP_CAP = 5           # the increment needs more DEM steps than max_load_steps
    NO_CONTACT_NETWORK = 6      # no contact and no intact bond left: zero stiffness
    TANGENT_FAILED = 7          # the tangent operator could not be formed


_TEXT = {
    RevStatus.OK: "ok",
    RevStatus.NOT_BALANCED: "not balanced within the step cap",
    RevStatus.NON_FINITE: "NaN/Inf in forces or positions",
    RevStatus.CELL_TOO_SMALL: "cell narrower than twice the neighbour cutoff",
    RevStatus.UNSTABLE_TIME_STEP: "time step above the stability limit",
    RevStatus.LOAD_STEP_CAP: "the increment needs more DEM steps than max_load_steps",
    RevStatus.NO_CONTACT_NETWORK: "no contact and no intact bond left (zero stiffness)",
    RevStatus.TANGENT_FAILED: "the tangent operator could not be formed",
}


def describe(code: int) -> str:
    """``"NAME (what it means)"`` for a status code; unknown codes are named as such."""
    try:
        s = RevStatus(int(code))
    except ValueError:
        return f"UNKNOWN_{int(code)}"
    return f"{s.name} ({_TEXT[s]})"

"""capped_load: what an REV call does when the inertial number would need more DEM steps
than max_load_steps (issue 35, item 2)."""
import numpy as np
import pytest

from rev import point
from rev.point import RevParams, load_steps, respond
from rev.status import RevStatus

SIGMA0 = 20e6


@pytest.fixture(scope="module")
def committed():
    return point.prepare_realization(RevParams(particles=40, seed=5), 0, SIGMA0)


def test_relax_loads_in_the_capped_steps_and_relaxes_the_rest(committed):
    """An increment needing ~300 steps with max_load_steps = 50: "refuse" does not run it
    (LOAD_STEP_CAP, 0 DEM steps); "relax" loads it in exactly 50 steps, balances it at
    fixed cell, reports the inertial number it reached (above the bound, by about the
    ratio of needed to capped steps) and lands on the same state as a slow uncapped call
    within the REV's own scatter."""
    strain = committed.strain() + np.diag([-1e-3, 3e-4, 0.0])
    common = dict(particles=40, seed=5, min_load_steps=5)
    slow = RevParams(**common)
    needed = load_steps(committed, slow, strain - committed.strain(), SIGMA0)
    assert needed > 200
    refuse = respond(committed, strain, RevParams(**common, max_load_steps=50),
                     pressure=SIGMA0, columns=())
    assert refuse.status == RevStatus.LOAD_STEP_CAP and refuse.diagnostics["dem_steps"] == 0
    relax_params = RevParams(**common, max_load_steps=50, capped_load="relax")
    fast = respond(committed, strain, relax_params, pressure=SIGMA0, columns=())
    assert fast.status == RevStatus.OK
    # the loading phase took the cap; the rest is relaxation (a balanced state)
    assert fast.diagnostics["dem_steps"] > 50
    assert fast.diagnostics["unbalanced"] < relax_params.relax_tol
    ratio = fast.diagnostics["inertial_number"] / relax_params.inertial_number
    assert 0.5 * needed / 50 < ratio < 2.0 * needed / 50
    reference = respond(committed, strain, slow, pressure=SIGMA0, columns=())
    assert reference.status == RevStatus.OK
    assert reference.diagnostics["inertial_number"] < 2 * slow.inertial_number
    # the same relaxed state as the quasi-static call, to 1 % of the stress
    scale = np.linalg.norm(reference.stress)
    assert np.linalg.norm(fast.stress - reference.stress) < 0.01 * scale
    assert not np.array_equal(fast.stress, reference.stress)  # it was loaded differently


def test_capped_load_is_checked_and_refuse_is_the_default():
    assert RevParams().capped_load == "refuse"
    with pytest.raises(ValueError, match="capped_load = 'skip' is out of range: valid is "
                                         r"one of \('refuse', 'relax'\)"):
        RevParams(capped_load="skip")

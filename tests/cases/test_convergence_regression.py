"""Convergence regression: the tiny FE² cases of cases/regression/, χ* = 1 and χ* = 3.

Pinned figures (measured on the reference machine, see the tolerances next to each):
Newton iterations of the first, pre-peak steps, step cuts, the peak reaction and how far
each run gets. They fail when a change alters the convergence behaviour — which is the
point: update them deliberately, with the reason, in the same commit.
The ordering asserted at the end is what the tiny case reliably shows (and what the
full study in cases/fe2_study.py measures at scale): the brittle bond (χ* = 1) needs more
cuts and stops earlier than the progressive one (χ* = 3).
"""
import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

CASES = Path(__file__).resolve().parents[2] / "cases" / "regression"

# pinned: pre-peak iterations of steps 1-3, failed (cut) attempts, peak reaction [N/m],
#         reached strain, completed
PINNED = {
    1: dict(first_iterations=[3, 3, 4], cuts=(3, 8), peak=-9.738e6, reached=(0.0090, 0.0120),
            completed=False),
    3: dict(first_iterations=[3, 3, 4], cuts=(0, 2), peak=-1.2227e7, reached=(0.012, 0.012),
            completed=True),
}
# measured (rtol 5e-4, atol 100 N/m): χ* = 1 stops at 1.15 % after 17 steps, 109 Newton
# iterations and 5 cut attempts; χ* = 3 completes 1.2 % in 7 steps, 43 iterations, no cut
PEAK_RTOL = 0.03      # the peak reaction within 3 %
ITERATION_SLACK = 1   # each pre-peak step within ±1 iteration


def read_steps(out, name="steps.csv"):
    with open(out / name) as fh:
        return list(csv.DictReader(fh))


def failed_attempts(chi, runs):
    """Attempts that were cut (attempts.csv: committed = False), the last step included."""
    return sum(a["committed"] == "False" for a in runs[chi][3])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("regression")
    procs = {}
    for chi in PINNED:
        out = root / f"chi{chi}"
        procs[chi] = (out, subprocess.Popen(
            [sys.executable, "-m", "coupling.cli", "run", str(CASES / f"tiny_chi{chi}.toml"),
             "--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}))
    results = {}
    for chi, (out, proc) in procs.items():
        log, _ = proc.communicate(timeout=600)
        results[chi] = (proc.returncode, read_steps(out), log, read_steps(out, "attempts.csv"))
    return results


@pytest.mark.parametrize("chi", sorted(PINNED))
def test_pinned_convergence_figures(runs, chi):
    code, steps, log, _ = runs[chi]
    pin = PINNED[chi]
    assert code == (0 if pin["completed"] else 1), log
    iterations = [int(s["iterations"]) for s in steps[1:]]
    for got, want in zip(iterations[:3], pin["first_iterations"]):
        assert abs(got - want) <= ITERATION_SLACK, (iterations, log)
    cuts = failed_attempts(chi, runs)
    assert pin["cuts"][0] <= cuts <= pin["cuts"][1], (cuts, log)
    peak = min(float(s["top_reaction"]) for s in steps)
    assert peak == pytest.approx(pin["peak"], rel=PEAK_RTOL)
    reached = -float(steps[-1]["axial_strain"])
    lo, hi = pin["reached"]
    assert lo - 1e-12 <= reached <= hi + 1e-12, (reached, log)


def test_progressive_damage_needs_fewer_cuts_steps_and_iterations(runs):
    brittle, ductile = runs[1][1], runs[3][1]
    assert failed_attempts(1, runs) > failed_attempts(3, runs)
    assert runs[3][0] == 0 and runs[1][0] == 1  # χ* = 3 completes, χ* = 1 stops cleanly
    assert len(brittle) > len(ductile)  # more (smaller) steps for less strain
    assert sum(int(s["iterations"]) for s in brittle[1:]) > \
        sum(int(s["iterations"]) for s in ductile[1:])
    assert min(float(s["top_reaction"]) for s in ductile) < \
        min(float(s["top_reaction"]) for s in brittle)  # a higher peak (compression < 0)

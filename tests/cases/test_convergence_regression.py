"""Convergence regression: the tiny FE² cases of cases/regression/ through the peak with
the measured-floor strategy: χ* = 3 at σ3 = 20 MPa (peak_chi3.toml, to 3.2 %, three times
its peak strain; also under mpiexec -n 2, bitwise the serial run), and the pair that the
ordering test compares at one confinement, σ3 = 5 MPa, where the bonds carry the peak:
χ* = 1 (peak_chi1_low.toml, to 2.6 %) and χ* = 3 (peak_chi3_low.toml, to 3.2 %), each
to three times its peak strain.

Pinned figures (measured on the reference machine, see the tolerances next to each):
Newton iterations of the first, pre-peak steps, step cuts, the peak reaction and its
strain, how far each run gets, the reasons, the number of accepted steps, the largest
accepted residual, the band of the measured floors, and the softened branch. They fail
when a change alters the convergence behaviour — which is the point: update them
deliberately, with the reason, in the same commit.
The ordering asserted at the end is the paper's claim on the tiny pair (and what the
full study in cases/fe2_study.py and the χ* series measure at scale): to the same strain
through the peak, the brittle bond (χ* = 1) needs more steps and more Newton iterations
than the progressive one (χ* = 3), and peaks lower.
The χ* = 1 case at 20 MPa (peak_chi1.toml) is kept as a case but no longer run here: its
40-sphere REVs lose their bonds early and harden by friction to their largest reaction
near 2 %, so it does not go through a bonded peak (cases/README.md).
"""
import csv
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CASES = Path(__file__).resolve().parents[2] / "cases" / "regression"

# pinned: pre-peak iterations of steps 1-3 (as in strict mode: nothing is accepted before
#         the peak) and failed (cut) attempts of the floor runs (their reach: PEAK_PINNED)
# History: until 2026-12-16 these were strict-mode runs to 1.2 % (tiny_chi*.toml, kept as
# cases); after the REV fix of the last loading step's affine increment (rev.deform kept
# 1 − 1/n of every tangential increment before) both complete there in strict mode too:
# χ* = 1 in 19 steps, 123 iterations, 3 cut attempts, peak −9.55e6 N/m at 0.99 %; χ* = 3 in
# 9 steps, 56 iterations, 2 cut attempts, peak −1.246e7 N/m. The suite now pins the runs
# through the peak instead (the strict mode's refusal is tested in tests/fem).
# With the refined sliding tangent (RevParams.sliding_band = 0.1, coulomb_coupling =
# true; bench/tangent_fd.md) the first steps take 2 iterations instead of 3, 3, 4.
PINNED = {
    "peak_chi3": dict(first_iterations=[2, 2, 2], cuts=(0, 6)),
    "peak_chi1_low": dict(first_iterations=[3, 2, 2], cuts=(0, 6)),
    "peak_chi3_low": dict(first_iterations=[3, 2, 2], cuts=(0, 6)),
}
# through the peak (floor strategy, stagnation after 3 iterations without progress),
# measured: χ* = 1: 13 steps, 6 ACCEPTED_AT_FLOOR (relative residuals 5.4e-4 … 4.8e-3),
# 122 iterations, no cut, reaction still rising at 2.4 % — its largest reaction is its
# last and moved by 7 % (−1.008e7 → −1.075e7 N/m) with the round-off-level change of the
# faster tangent, hence the wider tolerance; χ* = 3: 13 steps, 4 accepted (9.4e-4 …
# 1.03e-2), 109 iterations, peak −1.246e7 N/m at 1.25 %, −1.10e7 at 2.4 %
# Re-pinned after the protocol-4 preparation (issue 12: dimensionless compaction and servo
# rates, so every packing changed): χ* = 1: 13 steps, 6 accepted (5.2e-4 … 1.2e-2), 113
# iterations, no cut, peak −1.063e7 N/m at 2.25 % (−1.038e7 at 2.4 %); χ* = 3: 13 steps,
# 2 accepted (1.5e-3, 5.5e-3), 108 iterations, no cut, peak −1.444e7 N/m at 1.05 % (it
# was −1.246e7 on the protocol-3 packings: +16 %, a 40-sphere packing's variability),
# −1.198e7 at 2.4 % (−17 %).
# Then the refined sliding tangent (same REV responses, a better Newton operator): χ* = 1:
# 13 steps, 4 accepted (3.4e-3 … 6.9e-3), 83 iterations (−27 %), peak −1.086e7 N/m at
# 2.05 %; χ* = 3: 13 steps, 2 accepted (1.4e-3, 1.4e-3), 72 iterations (−33 %), peak
# −1.444e7 N/m at 1.05 % (unchanged), −1.189e7 at 2.4 %
# χ* = 3 then carried to 3.2 % (3.05 × its peak strain, issue 14): 17 steps, 3 accepted
# (max 1.8e-3), 99 iterations, 137 material evaluations, no cut, the same peak, −1.198e7
# N/m at 3.2 % (−17 %). χ* = 1 stays at 2.4 %: its 40-sphere REVs, their bonds broken
# early, harden by friction to a peak at about 2 % (−1.086e7 N/m at 2.05 %, −1.08e7 at
# 2.4 %), so three times its peak strain is beyond 6 %, more than the suite can afford.
# On a second machine (AMD EPYC, 2026-12-17; the first was another CPU) the same case gave
# other bits from step 1 (peak −1.448e7 N/m, +0.3 %) and past the peak another avalanche
# sequence: 14 converged + 3 accepted (max 6.2e-3), 104 iterations, the last step at 0.778
# of the peak against 0.83 before. Hence the pin on the mean of the steps past twice the
# peak strain (0.817 there: 0.84, 0.834, 0.808, 0.824, 0.778), band 0.74-0.90.
PEAK_PINNED = {
    "peak_chi3": dict(accepted=(1, 8), peak=-1.444e7, peak_rtol=0.03, target=0.032,
                      peak_strain=0.0105, softened_ratio=(0.74, 0.90)),
    # χ* = 1 at σ3 = 5 MPa (2026-12-17, AMD EPYC): 21 steps, 5 accepted (max 1.7e-2), 135
    # iterations, 1 cut, peak −8.33e6 N/m at 0.85 %, −27 % at 1.25 %, then friction
    # hardens it back to 0.83 of the peak at 2.6 % (mean past 1.7 %: 0.765)
    "peak_chi1_low": dict(accepted=(2, 12), peak=-8.33e6, peak_rtol=0.08, target=0.026,
                          peak_strain=0.0085, softened_ratio=(0.65, 0.88)),
    # χ* = 3 at σ3 = 5 MPa (2026-12-17, AMD EPYC): 17 steps, 2 accepted (6.9e-3, 1.5e-2),
    # 102 iterations, no cut, peak −1.134e7 N/m at 1.05 %, −35 % at 1.85 %, then friction
    # hardens it back to 0.83 of the peak at 3.2 % (mean past 2.1 %: 0.745)
    "peak_chi3_low": dict(accepted=(1, 8), peak=-1.134e7, peak_rtol=0.08, target=0.032,
                          peak_strain=0.0105, softened_ratio=(0.65, 0.84)),
}
# the ordering at σ3 = 5 MPa, each run to its first step at or past the brittle case's
# target 2.6 % (measured 2026-12-17): χ* = 1 21 steps, 135 iterations, 5 accepted, 1 cut;
# χ* = 3 (to 2.65 %) 14 steps, 86 iterations, 2 accepted, no cut; peaks −8.33e6 and
# −1.134e7 N/m (ratio 1.36)
ORDER_STRAIN = 0.026
ORDER_ITERATIONS = 1.25   # χ* = 1 needs at least this many times χ* = 3's (measured 1.57)
ORDER_PEAK = 1.2          # χ* = 3 peaks at least this much higher (measured 1.36)
ACCEPT_CAP = 2e-2     # the cases' (default) accept_cap
FLOOR_BAND = (1e-5, 0.5)  # measured floors ÷ the reference norm of their step (seen: up to 0.15)
ITERATION_SLACK = 1   # each pre-peak step within ±1 iteration
MPI_TARGET = 0.019    # the mpiexec -n 2 run of peak_chi3 (a prefix of the serial path)


def read_steps(out, name="steps.csv"):
    with open(out / name) as fh:
        return list(csv.DictReader(fh))


def _mpiexec():
    exe = shutil.which("mpiexec", path=os.path.dirname(sys.executable))
    if exe is None:
        pytest.fail(f"mpiexec not found beside {sys.executable} (the mpich wheel provides it)")
    return exe


def _launch(root, jobs):
    """jobs: {name: (case name, ranks[, target axial strain])}; all run at once."""
    procs = {}
    for name, (case, ranks, *target) in jobs.items():
        out = root / name
        path = CASES / f"{case}.toml"
        if target:  # the same case carried to a shorter target (a prefix of its path)
            text = re.sub(r"axial_strain = \[-[0-9.]+\]", f"axial_strain = [{-target[0]!r}]",
                          path.read_text())
            assert text != path.read_text()
            path = root / f"{name}.toml"
            path.write_text(text)
        cmd = [sys.executable, "-m", "coupling.cli", "run", str(path),
               "--out", str(out), "--quiet"]
        if ranks > 1:
            cmd = [_mpiexec(), "-n", str(ranks)] + cmd
        procs[name] = (out, subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}))
    results = {}
    for name, (out, proc) in procs.items():
        log, _ = proc.communicate(timeout=900)
        results[name] = (proc.returncode, read_steps(out), log, read_steps(out, "attempts.csv"),
                         out)
    return results


@pytest.fixture(scope="module")
def all_runs(tmp_path_factory):
    # the MPI run stops at 1.9 %, after the two floor-accepted steps (1.65 and 1.85 %):
    # its steps up to 1.85 % are a prefix of the serial path (suite time)
    jobs = {"peak_chi3": ("peak_chi3", 1), "peak_chi1_low": ("peak_chi1_low", 1),
            "peak_chi3_low": ("peak_chi3_low", 1),
            "peak_chi3_mpi2": ("peak_chi3", 2, MPI_TARGET),
            "peak_chi3_certified": ("peak_chi3_certified", 1)}
    return _launch(tmp_path_factory.mktemp("regression"), jobs)


def failed_attempts(attempts):
    """Attempts that were cut (attempts.csv: committed = False), the last step included."""
    return sum(a["committed"] == "False" for a in attempts)


def until(steps, strain):
    """The steps after step 0 up to the first that reaches an axial strain (inclusive)."""
    out = []
    for s in steps[1:]:
        out.append(s)
        if -float(s["axial_strain"]) >= strain - 1e-12:
            return out
    raise AssertionError(f"the run ends at {-float(steps[-1]['axial_strain'])}, before {strain}")


@pytest.mark.parametrize("case", sorted(PINNED))
def test_pinned_convergence_figures(all_runs, case):
    code, steps, log, attempts, _ = all_runs[case]
    pin = PINNED[case]
    assert code == 0, log
    iterations = [int(s["iterations"]) for s in steps[1:]]
    for got, want in zip(iterations[:3], pin["first_iterations"]):
        assert abs(got - want) <= ITERATION_SLACK, (iterations, log)
    cuts = failed_attempts(attempts)
    assert pin["cuts"][0] <= cuts <= pin["cuts"][1], (cuts, log)


def test_the_progressive_bond_converges_better_through_the_peak(all_runs):
    """The paper's claim on the tiny pair at σ3 = 5 MPa: to the same strain, past the peak,
    χ* = 1 needs more steps and more Newton iterations than χ* = 3 and peaks lower; both
    soften after their peak."""
    brittle, ductile = all_runs["peak_chi1_low"], all_runs["peak_chi3_low"]
    assert brittle[0] == 0 and ductile[0] == 0, (brittle[2], ductile[2])
    b, d = until(brittle[1], ORDER_STRAIN), until(ductile[1], ORDER_STRAIN)
    assert len(b) > len(d), (len(b), len(d))
    it_b = sum(int(s["iterations"]) for s in b)
    it_d = sum(int(s["iterations"]) for s in d)
    assert it_b >= ORDER_ITERATIONS * it_d, (it_b, it_d)
    peak_b = max(-float(s["top_reaction"]) for s in b)
    peak_d = max(-float(s["top_reaction"]) for s in d)
    assert peak_d >= ORDER_PEAK * peak_b, (peak_b, peak_d)
    for run, peak in ((b, peak_b), (d, peak_d)):  # softened after the peak (measured −27 %, −35 %)
        reactions = [-float(s["top_reaction"]) for s in run]
        after = reactions[reactions.index(peak) + 1:]
        assert after and min(after) < 0.85 * peak, reactions


def test_the_floor_path_is_bitwise_the_same_on_two_ranks(all_runs):
    """Stalled steps accepted at a probed floor give the same bits serially and under
    mpiexec -n 2 (the probes and the re-evaluation are evaluations like any other). The
    MPI run goes to 1.9 %: every step before its last (clipped to the target) is a step
    of the serial run, bit for bit."""
    code, _, log, _, out1 = all_runs["peak_chi3"]
    code2, _, log2, _, out2 = all_runs["peak_chi3_mpi2"]
    assert code == 0 and code2 == 0, log2

    def rows(path, last):
        with open(path) as fh:
            return [{k: v for k, v in r.items() if k not in ("wall_time", "t_material",
                                                              "t_assembly_solve")}
                    for r in csv.DictReader(fh) if int(r["step"]) <= last]
    mpi_steps = rows(out2 / "steps.csv", 10 ** 9)
    assert -float(mpi_steps[-1]["axial_strain"]) == pytest.approx(MPI_TARGET, rel=1e-9)
    shared = int(mpi_steps[-1]["step"]) - 1  # the last MPI step is clipped to its target
    for name in ("steps.csv", "newton.csv", "attempts.csv"):
        assert rows(out2 / name, shared) == rows(out1 / name, shared), name
    accepted = [r for r in rows(out2 / "steps.csv", shared) if r["reason"] == "ACCEPTED_AT_FLOOR"]
    assert len(accepted) >= 1, "the shared prefix holds no floor-accepted step"


@pytest.mark.parametrize("case", sorted(PEAK_PINNED))
def test_through_the_peak_with_honest_books(all_runs, case):
    code, steps, log, attempts, _ = all_runs[case]
    pin = PEAK_PINNED[case]
    assert code == 0, log
    assert -float(steps[-1]["axial_strain"]) == pytest.approx(pin["target"], rel=1e-9)
    reasons = {s["reason"] for s in steps[1:]}
    assert reasons <= {"CONVERGED_RTOL", "CONVERGED_ATOL", "ACCEPTED_AT_FLOOR"}, reasons
    accepted = [s for s in steps[1:] if s["reason"] == "ACCEPTED_AT_FLOOR"]
    lo, hi = pin["accepted"]
    assert lo <= len(accepted) <= hi, (len(accepted), log)
    for s in accepted:  # the books: residual, floor and method of every accepted step
        rel = float(s["relative_residual"])
        floor = float(s["floor"])
        assert s["floor_method"].startswith("ecnoise-k")
        assert float(s["residual_norm"]) <= floor
        assert rel <= ACCEPT_CAP
        reference = float(s["residual_norm"]) / rel
        assert FLOOR_BAND[0] <= floor / reference <= FLOOR_BAND[1], (floor / reference, s)
        assert int(s["floor_evaluations"]) >= 6  # the probes were paid for
    for s in steps[1:]:
        if s["reason"].startswith("CONVERGED"):
            assert float(s["relative_residual"]) <= 5e-4 or float(s["residual_norm"]) <= 100.0
    peak = min(float(s["top_reaction"]) for s in steps)
    assert peak == pytest.approx(pin["peak"], rel=pin["peak_rtol"])
    # reached three times the peak strain, on the softened branch
    at = next(-float(s["axial_strain"]) for s in steps if float(s["top_reaction"]) == peak)
    assert at == pytest.approx(pin["peak_strain"], abs=2.5e-3)
    # the case's target is three times the pinned peak strain; a peak one step later
    # (another CPU's avalanche sequence) is within the tolerance above, not a failure
    assert -float(steps[-1]["axial_strain"]) >= 3 * pin["peak_strain"] - 1e-12
    # the softened branch: its mean past twice the peak strain, not its last step —
    # the reaction of these 40-sphere REVs scatters by ±4 % from step to step there,
    # and that scatter differs between CPUs (round-off of the compiled kernels)
    tail = [float(s["top_reaction"]) / peak for s in steps
            if -float(s["axial_strain"]) >= 2 * at - 1e-12]
    lo, hi = pin["softened_ratio"]
    assert len(tail) >= 3 and lo <= sum(tail) / len(tail) <= hi, tail
    assert max(tail) < 0.95  # every step there is below the peak
    # the run reports what it accepted
    assert f"{len(accepted)} of {len(steps) - 1} steps accepted" in log



# peak_chi3 with the default case's solver ("certified", extrapolating predictor, 50 kPa,
# 60 iterations, rate test; measured 2026-12-23: 19 steps all converged, 81 iterations,
# 127 material evaluations, 1 cut attempt; the floor run of the same case: 17 steps, 3
# accepted, 137 evaluations)
CERTIFIED_PIN = dict(max_evaluations=200, stress_tol=5e4, peak=-1.444e7, peak_rtol=0.05)


def test_the_certified_solver_converges_every_step_through_the_peak(all_runs):
    """The acceptance of issue 30 on the tiny case: through its peak to 3.2 % with every
    committed step either converged at 50 kPa (the stress-equivalent residual) or carrying
    its certificate, and for fewer REV evaluations than the floor strategy's run."""
    code, steps, log, attempts, _ = all_runs["peak_chi3_certified"]
    assert code == 0, log
    assert -float(steps[-1]["axial_strain"]) == pytest.approx(0.032, rel=1e-9)
    for s in steps[1:]:
        if s["reason"] == "CONVERGED_STRESS":
            assert float(s["stress_residual"]) <= CERTIFIED_PIN["stress_tol"]
            assert s["certificate"] == "none"
        else:  # the only other way to commit: a certificate, with its figures
            assert s["reason"] == "ACCEPTED_CERTIFIED", s
            assert s["certificate"] == "located-jump" and int(s["cuts"]) >= 1
            assert float(s["stress_residual"]) <= 2.0 * float(s["jump_stress"])
            assert float(s["repeat_stress"]) == float(s["stress_residual"])
    converged = sum(s["reason"] == "CONVERGED_STRESS" for s in steps[1:])
    assert converged >= 0.9 * (len(steps) - 1), [s["reason"] for s in steps]
    evaluations = sum(int(s["material_evaluations"]) for s in steps[1:])
    assert evaluations <= CERTIFIED_PIN["max_evaluations"], evaluations
    peak = min(float(s["top_reaction"]) for s in steps)
    assert peak == pytest.approx(CERTIFIED_PIN["peak"], rel=CERTIFIED_PIN["peak_rtol"])
    # softened past it: the mean past twice the peak strain (measured 0.85; the last
    # step alone scatters by ±4 % on these 40-sphere REVs)
    at = next(-float(s["axial_strain"]) for s in steps if float(s["top_reaction"]) == peak)
    tail = [float(s["top_reaction"]) / peak for s in steps
            if -float(s["axial_strain"]) >= 2 * at - 1e-12]
    assert len(tail) >= 3 and sum(tail) / len(tail) < 0.92, tail

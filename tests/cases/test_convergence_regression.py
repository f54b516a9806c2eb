"""Convergence regression on the default case's solver: the tiny χ* pair of
cases/regression/ — cert_chi1_low.toml and cert_chi3_low.toml (Q1 1×2, 8 REVs of 40
spheres, two packings, rough platens, σ3 = 5 MPa, where the bonds of both χ* carry the
peak, pool seed 5, δ0 = 2.5 µm, to 2.1 %; strategy "certified" with every setting of
cases/biaxial_rev.toml written out: cases/regression/cert_pair_base.toml) — run serially,
and cert_chi3_low again under mpiexec -n 2 to 1.3 % (a prefix of the serial path).

Every tolerance comes from the spread of the same pair over packing pools, measured by

    python -m cases.chi_stats --base cases/regression/cert_pair_base.toml --chi 1 3 \\
        --pools 5 6 7 --delta0 1=2.5e-6 --delta0 3=2.5e-6 --out cases/chi_stats_results/cert_pair

(committed: cases/chi_stats_results/cert_pair/runs.csv, read here). A run on another CPU
rounds differently and follows another avalanche sequence, like another pool, so a run's
figures are held to the prediction interval of one more pool, mean ± t(q, n − 1) · s ·
√(1 + 1/n) over the n measured pools (costs and the peak on a log scale), not to this
machine's bits. The intervals hold together at 95 %: each of the FAMILY figures asserted
(five per run, two runs, and the peak ratio) at q = 1 − 0.05 / (2 · FAMILY) (Bonferroni);
at 95 % each, a run that follows another avalanche sequence fails one of the eleven
about 40 % of the time (seen: χ* = 1's peak at 0.85 % against [0.55, 0.81] % on an
AVX-512 machine while numpy's pow still set the REVs' masses, rev.state.cube). Asserted:

- the books: every committed step converged at 50 kPa (CONVERGED_STRESS) or certified
  with its figures; each run reaches its target;
- the peak [N/m], its strain, and the cost of converging past it (REV evaluations per
  0.1 % of post-peak strain, the REVs' load passes, Newton iterations per post-peak
  step) inside the pools' prediction intervals;
- the ordering, paired by pool: χ* = 3 peaks higher than χ* = 1 — the prediction interval
  of the paired peak ratio over the pools (1.32–1.41 measured) lies above 1, and this
  run's ratio inside it. The cost ordering is not asserted: over the five pools χ* = 3
  takes ×0.70 [0.42, 1.15] the REV evaluations per 0.1 % past the peak of χ* = 1 (paired
  t, p = 0.12), its paired ratio 0.43–1.06 (pool 8 reverses it), so a single run on
  another CPU could reverse it too (cases/README.md, "χ* with statistics");
- serial and mpiexec -n 2 records the same bits (timing columns aside).

The floor-strategy cases (peak_chi3, peak_chi1_low, peak_chi3_low, peak_chi1) and
peak_chi3_certified stay in cases/regression/, unchanged, as cases to reproduce; the suite
no longer runs them (cases/README.md, "χ* with statistics").
"""
import csv
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from cases import chi_stats

ROOT = Path(__file__).resolve().parents[2]
CASES = ROOT / "cases" / "regression"
SPREAD = ROOT / "cases" / "chi_stats_results" / "cert_pair" / "runs.csv"
PAIR = {"chi1": 1.0, "chi3": 3.0}
SEED = 5
TARGET = 0.021
MPI_TARGET = 0.013   # the mpiexec -n 2 run of cert_chi3_low (past its peak at 1.05 %)
STRESS_TOL = 5e4     # Pa, the cases' [newton] stress_tol
#: the run figures held to the pools' prediction interval (log scale for all: positive)
PREDICTED = ("peak", "peak_strain", "calls_per_0p1pc", "load_passes",
             "iterations_per_step")
FAMILY = len(PREDICTED) * len(PAIR) + 1  # every figure held to an interval, the ratio too
QUANTILE = 1 - 0.05 / (2 * FAMILY)  # two-sided, 95 % for the family (Bonferroni)


def spread():
    """{χ*: {seed: row of runs.csv}} of the committed spread study."""
    with open(SPREAD, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for r in rows:
        out.setdefault(float(r["chi_star"]), {})[int(r["seed"])] = {
            k: (float(v) if k not in ("name", "status") else v) for k, v in r.items()}
    return out


def prediction_interval(values):
    """Prediction interval of one more value at QUANTILE, on a log scale."""
    x = np.log(np.asarray(values, dtype=float))
    n = len(x)
    half = stats.t.ppf(QUANTILE, n - 1) * x.std(ddof=1) * math.sqrt(1 + 1 / n)
    return math.exp(x.mean() - half), math.exp(x.mean() + half)


def _mpiexec():
    exe = shutil.which("mpiexec", path=os.path.dirname(sys.executable))
    if exe is None:
        pytest.fail(f"mpiexec not found beside {sys.executable} (the mpich wheel provides it)")
    return exe


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("regression")
    jobs = {"chi1": ("cert_chi1_low", 1, None), "chi3": ("cert_chi3_low", 1, None),
            "chi3_mpi2": ("cert_chi3_low", 2, MPI_TARGET)}
    procs = {}
    for name, (case, ranks, target) in jobs.items():
        path = CASES / f"{case}.toml"
        if target:  # the same case carried to a shorter target (a prefix of its path)
            text = re.sub(r"axial_strain = \[-[0-9.]+\]", f"axial_strain = [{-target!r}]",
                          path.read_text())
            assert text != path.read_text()
            path = root / f"{name}.toml"
            path.write_text(text)
        cmd = [sys.executable, "-m", "coupling.cli", "run", str(path), "--out",
               str(root / name), "--quiet"]
        if ranks > 1:
            cmd = [_mpiexec(), "-n", str(ranks)] + cmd
        procs[name] = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    out = {}
    for name, proc in procs.items():
        log, _ = proc.communicate(timeout=900)
        out[name] = (proc.returncode, log, root / name)
    return out


def test_the_cases_are_the_spread_studys_design():
    """The committed cases are cert_pair_base.toml with χ*, δ0 and the pool replaced, so
    the spread measured on the pools is the spread of these runs."""
    import tomllib
    base = chi_stats.base_case(path=CASES / "cert_pair_base.toml")
    for name, chi in PAIR.items():
        case = tomllib.loads((CASES / f"cert_{name}_low.toml").read_text())
        want = chi_stats.run_case(base, chi, 2.5e-6, SEED)
        assert chi_stats.comparable(case) == chi_stats.comparable(want), name
    pools = spread()
    for chi in PAIR.values():
        assert len(pools[chi]) >= 3 and SEED in pools[chi], sorted(pools[chi])
        assert {r["status"] for r in pools[chi].values()} == {"completed"}


@pytest.mark.parametrize("name", sorted(PAIR))
def test_every_step_converged_or_certified(runs, name):
    code, log, out = runs[name]
    assert code == 0, log
    steps = chi_stats.read_rows(out / "steps.csv")
    assert -float(steps[-1]["axial_strain"]) == pytest.approx(TARGET, rel=1e-9)
    for s in steps[1:]:
        if s["reason"] == "CONVERGED_STRESS":
            assert float(s["stress_residual"]) <= STRESS_TOL
            assert s["certificate"] == "none"
        else:  # the only other way to commit: a certificate, with its figures
            assert s["reason"] == "ACCEPTED_CERTIFIED", s
            assert s["certificate"] == "located-jump" and int(s["cuts"]) >= 1
            assert float(s["stress_residual"]) <= 2.0 * float(s["jump_stress"])
            assert float(s["repeat_stress"]) == float(s["stress_residual"])


@pytest.mark.parametrize("name", sorted(PAIR))
def test_peak_and_cost_within_the_pools_spread(runs, name):
    code, log, out = runs[name]
    assert code == 0, log
    m = chi_stats.run_measures(out)
    pools = spread()[PAIR[name]]
    for key in PREDICTED:
        lo, hi = prediction_interval([r[key] for r in pools.values()])
        assert lo <= m[key] <= hi, (key, m[key], (lo, hi))
    # softened after the peak (every pool: by more than 15 % at some step)
    reactions = [-float(s["top_reaction"]) for s in chi_stats.read_rows(out / "steps.csv")]
    k = reactions.index(max(reactions))
    assert min(reactions[k + 1:]) < 0.85 * reactions[k]


def test_the_progressive_bond_peaks_higher(runs):
    """The strength ordering of the pair, paired by pool seed (the same packings)."""
    assert runs["chi1"][0] == 0 and runs["chi3"][0] == 0
    brittle = chi_stats.run_measures(runs["chi1"][2])
    ductile = chi_stats.run_measures(runs["chi3"][2])
    pools = spread()
    seeds = sorted(set(pools[1.0]) & set(pools[3.0]))
    ratios = [pools[3.0][s]["peak"] / pools[1.0][s]["peak"] for s in seeds]
    lo, hi = prediction_interval(ratios)
    assert lo > 1.0, (ratios, lo)  # the pools resolve the ordering
    assert lo <= ductile["peak"] / brittle["peak"] <= hi, (ductile["peak"], brittle["peak"])


def test_serial_and_two_ranks_give_the_same_bits(runs):
    """The certified path (cuts, the rate test, the extrapolating predictor) under
    mpiexec -n 2: every step before its last (clipped to the target) is a step of the
    serial run, bit for bit."""
    code, log, serial = runs["chi3"]
    code2, log2, mpi = runs["chi3_mpi2"]
    assert code == 0 and code2 == 0, log2

    def rows(path, last):
        with open(path) as fh:
            return [{k: v for k, v in r.items() if k not in ("wall_time", "t_material",
                                                              "t_assembly_solve")}
                    for r in csv.DictReader(fh) if int(r["step"]) <= last]
    mpi_steps = rows(mpi / "steps.csv", 10 ** 9)
    assert -float(mpi_steps[-1]["axial_strain"]) == pytest.approx(MPI_TARGET, rel=1e-9)
    shared = int(mpi_steps[-1]["step"]) - 1
    reactions = [-float(r["top_reaction"]) for r in mpi_steps[:shared + 1]]
    assert reactions.index(max(reactions)) < shared  # the shared prefix passes the peak
    for name in ("steps.csv", "newton.csv", "attempts.csv"):
        assert rows(mpi / name, shared) == rows(serial / name, shared), name

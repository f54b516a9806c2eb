"""cases/rev_size.py: the path measures on synthetic curves of known jumps, the tiny study
end to end (the lateral condition held, the same bits as an REV call, resume, refusal of
another configuration), argument checks."""
import csv
import json
import os

import numpy as np
import pytest

from cases import rev_size as rz

INC = 1e-4


def synthetic(drops=(), noise=0.0, seed=0):
    """q(ε1): linear to 100 MPa at 0.5 %, a softening parabola to a peak of 110 MPa at
    0.8 %, then linear softening; `drops`: (ε1, size / peak) subtracted from there on."""
    e = np.arange(0, 201) * INC
    q = np.where(e <= 0.005, 2e10 * e,
                 np.where(e <= 0.008, 1e8 + 1e7 * (1 - ((e - 0.008) / 0.003) ** 2),
                          1.1e8 - 1e9 * (e - 0.008)))
    q = q + np.random.default_rng(seed).normal(0.0, noise * 1.1e8, e.size)
    for at, size in drops:
        q = q - np.where(e >= at - 1e-12, size * 1.1e8, 0.0)
    return e, q


def test_a_smooth_curve_has_no_jumps_and_its_linear_range():
    e, q = synthetic()
    m = rz.analyse(e, q, INC)
    assert m["peak_Pa"] == pytest.approx(1.1e8) and m["peak_strain"] == pytest.approx(0.008)
    # the secant stays at 2e10 to 0.5 %, then falls below 90 % of it before the peak
    assert 0.005 < m["linear_strain"] < 0.008
    assert m["jump_rate"] == 0 and m["max_drop"] < 1e-3
    assert m["roughness"] < 1e-3 and m["softened"] == 1.0


def test_the_peak_is_the_bonded_one_when_friction_hardens_later():
    e, q = synthetic()
    q2 = np.where(e > 0.016, q + 5e10 * (e - 0.016), q)   # re-hardens past 1.6 % ...
    assert q2[-1] > q2.max() * 0.999                      # ... to its largest q at the end
    m = rz.analyse(e, q2, INC)
    assert m["peak_strain"] == pytest.approx(0.008) and m["softened"] == 1.0
    rising = rz.analyse(e[:60], q[:60], INC)              # ends before its peak
    assert rising["softened"] == 0.0 and rising["peak_strain"] == pytest.approx(e[59])


def test_the_implied_floor_is_calibrated_on_the_committed_fe2_runs():
    """calibrate(): the median over the matched FE² runs (cases/chi_series_results) of the
    median accepted residual past the peak ÷ the REV median jump; unmatched rows get the
    same ratio and the report marks them modelled."""
    from pathlib import Path
    from cases import chi_series
    cases = Path(rz.__file__).resolve().parent
    fe2 = {(r["particles"], r["series"], r["chi_star"]): r["median_accepted"]
           for r in chi_series.rows_of(cases)}
    base = dict.fromkeys(rz.MEASURES, 0.01)
    rows = [dict(base, name=f"r{i}", particles=n, series="chi", chi_star=c, delta0=2.5e-6,
                 seed=0, jump_median=j, softened=1.0)
            for i, (n, c, j) in enumerate([(100, 1.0, 0.04), (100, 3.0, 0.03), (1000, 1.0, 0.02)])]
    cal = rz.calibrate(rows, cases)
    want = [fe2[(100, "chi", 1.0)] / 0.04, fe2[(100, "chi", 3.0)] / 0.03]
    assert [p[-1] for p in cal["points"]] == pytest.approx(want)
    assert cal["ratio"] == pytest.approx(float(np.median(want)))
    assert rows[2]["implied_floor"] == pytest.approx(cal["ratio"] * 0.02)
    text = rz.report(rows, cal)
    assert text.count("(modelled)") == 1 and "| 1000 | chi | 1 |" in text


def test_injected_drops_are_counted_and_sized():
    drops = [(0.0062, 0.01), (0.0091, 0.02), (0.0120, 0.03)]
    e, q = synthetic(drops, noise=1e-5)
    m = rz.analyse(e, q, INC)
    # window 0.4 % … 1.6 % (0.5 and 2 × the peak strain 0.8 %): all three, 1.2 % of strain
    assert m["jump_rate"] == pytest.approx(3 / 12.1, rel=1e-9)  # 0.4 … 1.6 % + one increment
    assert m["jump_median"] == pytest.approx(0.02, rel=0.1)
    assert m["max_drop"] == pytest.approx(0.03, rel=0.1)
    # a drop outside the window is not counted; noise alone makes no jump
    e2, q2 = synthetic([(0.019, 0.05)], noise=1e-5)
    assert rz.analyse(e2, q2, INC)["jump_rate"] == 0
    rough = rz.analyse(e, q, INC)["roughness"]
    smooth = rz.analyse(*synthetic(noise=1e-5), INC)["roughness"]
    assert rough > 10 * smooth


@pytest.mark.parametrize("chi", [2.0, 3.0, 5.0, 10.0])
def test_equal_strength_keeps_the_peak_bond_force_of_chi2(chi):
    """The largest force of the damage law on a proportional opening path, sampled densely
    (rev.damage), is the same at the scaled δ0 as at χ* = 2 with 2.5 µm."""
    from rev.damage import damage_from_chi

    def peak_force(chi_star, delta0):
        x = np.linspace(1.0, chi_star, 20001)          # χ = δ/δ0 from the onset to rupture
        damage = np.array([damage_from_chi(c, chi_star) for c in x])
        return max(delta0, np.max((1.0 - damage) * x * delta0))  # F/k; kδ0 at the onset
    assert peak_force(chi, rz.equal_strength_delta0(chi)) == pytest.approx(
        peak_force(2.0, rz.DELTA0), rel=1e-6)
    with pytest.raises(ValueError, match="valid is >= 2"):
        rz.equal_strength_delta0(1.5)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("rev_size") / "tiny")
    return out, rz.study(["--out", out, "--tiny"], log=lambda msg: None)


def _path(out, name):
    with open(os.path.join(out, "paths", name + ".csv"), newline="") as fh:
        return list(csv.DictReader(fh))


def test_tiny_study_walks_the_path_it_promises(tiny):
    out, result = tiny
    assert not result["failed"]
    names = {r["name"] for r in result["rows"]}
    assert names == {"n40_chi_chi1_s5", "n40_chi_chi3_s5"}
    for f in ("summary.csv", "rev_size.md", "rev_size.png"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f
    for name in names:
        rows = _path(out, name)
        assert len(rows) == 41  # ε = 0 and 40 increments of 2e-4 to 0.8 %
        exx = [float(r["exx"]) for r in rows]
        assert exx[-1] == pytest.approx(-0.008)
        misses = 0
        for r in rows[1:]:  # the lateral condition of a biaxial Gauss point, every call
            assert float(r["q"]) == float(r["syy"]) - float(r["sxx"])
            assert float(r["lateral_error"]) == float(r["syy"]) + rz.SIGMA3
            if abs(float(r["lateral_error"])) > rz.LATERAL_TOL * rz.SIGMA3:
                # only where the solve used every call (a jump across the root), and then
                # still within 0.1 % of σ3 (measured: one increment of χ* = 1, 5.2 kPa)
                assert int(float(r["calls"])) == rz.LATERAL_ITERATIONS, r
                assert abs(float(r["lateral_error"])) < 1e-3 * rz.SIGMA3, r
                misses += 1
        assert misses <= 2
        summary = next(x for x in result["rows"] if x["name"] == name)
        assert summary["lateral_misses"] == misses
    by = {r["name"]: r for r in result["rows"]}
    # the brittle bond peaks lower than χ* = 3 on the same packing
    assert by["n40_chi_chi1_s5"]["peak_Pa"] < by["n40_chi_chi3_s5"]["peak_Pa"]


def test_the_first_increment_is_the_bits_of_an_rev_call(tiny):
    """The path's stress is evaluate_rev's (the production call, tangent included) at the
    same strain from the same committed state."""
    from coupling.rev_points import RevParams, evaluate_rev
    from rev.point import prepare_realization
    out, _ = tiny
    row = _path(out, "n40_chi_chi3_s5")[1]
    params = RevParams(particles=40, chi_star=3.0, seed=5)
    prepared = prepare_realization(params, 0, rz.SIGMA3)
    # the path commits the ε = 0 call first; the same call here
    committed = evaluate_rev(prepared, np.zeros(3), params)[0]
    _, stress, _, status, _ = evaluate_rev(
        committed, np.array([float(row["exx"]), float(row["eyy"]), 0.0]), params)
    assert status == 0
    assert stress[0] == float(row["sxx"]) and stress[1] == float(row["syy"])


def test_a_rerun_keeps_the_paths_and_another_configuration_is_refused(tiny):
    out, result = tiny
    stamp = os.path.getmtime(os.path.join(out, "paths", "n40_chi_chi1_s5.csv"))
    again = rz.study(["--out", out, "--tiny"], log=lambda msg: None)
    assert os.path.getmtime(os.path.join(out, "paths", "n40_chi_chi1_s5.csv")) == stamp
    assert [r["peak_Pa"] for r in again["rows"]] == [r["peak_Pa"] for r in result["rows"]]
    with open(os.path.join(out, "paths", "n40_chi_chi1_s5.json")) as fh:
        assert json.load(fh)["config"]["increment"] == 2e-4
    with pytest.raises(SystemExit, match="another configuration"):
        rz.study(["--out", out, "--particles", "40", "--chi", "1", "--equal", "--seeds", "5",
                  "--increment", "1e-4", "--end", "0.002"], log=lambda msg: None)


@pytest.mark.parametrize("argv, message", [
    (["--chi", "0.5"], "χ\\* must be ≥ 1"),
    (["--equal", "1.5"], "must be ≥ 2"),
    (["--increment", "0"], "--increment"),
    (["--end", "1e-5"], "--end"),
    (["--particles", "4"], "--particles"),
])
def test_bad_arguments_name_the_parameter(tmp_path, argv, message):
    with pytest.raises(SystemExit, match=message):
        rz.study(["--out", str(tmp_path)] + argv, log=lambda msg: None)

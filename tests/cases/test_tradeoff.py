"""cases/tradeoff.py at a tiny size: the reference, two settings, errors and costs."""
import csv

import numpy as np
import pytest

from cases import tradeoff


def test_tiny_tradeoff_measures_error_and_cost_against_the_reference(tmp_path):
    out = tmp_path / "trade"
    assert tradeoff.main(["--out", str(out), "--tiny", "--variants", "baseline",
                          "tangent_affine", "--jobs", "2"]) == 0
    with open(out / "tradeoff.csv") as fh:
        rows = {r["run"]: r for r in csv.DictReader(fh)}
    assert set(rows) == {"reference", "baseline", "tangent_affine"}
    assert float(rows["reference"]["peak_error"]) == 0.0
    assert float(rows["reference"]["curve_error"]) == 0.0
    # a different REV size is a different material: the baseline is measurably off
    assert float(rows["baseline"]["curve_error"]) > 0.0
    # the affine tangent changes the iterations, not the converged answer (to tolerance)
    assert abs(float(rows["tangent_affine"]["peak_error"]) -
               float(rows["baseline"]["peak_error"])) < 0.02
    for r in rows.values():
        assert float(r["wall_time"]) > 0 and float(r["dem_steps"]) > 0
    assert (out / "pareto.png").stat().st_size > 1000
    assert "| reference |" in (out / "tradeoff.md").read_text()
    # --force resumes with the same settings, and refuses runs made with others
    table = (out / "tradeoff.csv").read_bytes()
    args = ["--out", str(out), "--tiny", "--variants", "baseline", "tangent_affine", "--force"]
    assert tradeoff.main(args + ["--axial-strain", "0.002"]) == 2
    assert (out / "tradeoff.csv").read_bytes() == table   # nothing overwritten
    assert tradeoff.main(args) == 0                        # all finished: no run, same table
    assert [r["run"] for r in csv.DictReader(open(out / "tradeoff.csv"))] == list(rows)


def _curve(peak=100.0, at=0.01, soft=-4000.0, residual=60.0, top=0.03, n=61):
    """Linear to the peak, linear softening at `soft` [per unit strain] to a plateau."""
    e = np.linspace(0.0, top, n)
    q = np.where(e <= at, peak * e / at, np.maximum(peak + soft * (e - at), residual))
    return e, q


def test_post_peak_measures_a_known_softening_against_the_reference():
    e, q = _curve()
    ref = tradeoff.post_peak(e, q, e, q)
    # slope −4000 over the first 0.5 % past the peak (100 → 80), in units of 100/0.01
    assert ref["softening_slope"] == pytest.approx(-4000.0 / 1e4, rel=1e-9)
    assert ref["residual"] == pytest.approx(0.60, rel=1e-9)  # the plateau over the last 0.5 %
    assert ref["post_curve_error"] == 0.0
    # 1.5 times as steep (to its plateau at 1.5 %), a residual 10 % of the peak higher
    e2, q2 = _curve(soft=-6000.0, residual=70.0)
    other = tradeoff.post_peak(e2, q2, e, q)
    assert other["softening_slope"] == pytest.approx(1.5 * ref["softening_slope"], rel=1e-9)
    assert other["residual"] - ref["residual"] == pytest.approx(0.10, rel=1e-9)
    assert other["post_curve_error"] > 0.02
    # a curve that never softens has no post-peak measures
    e3 = np.linspace(0, 0.03, 31)
    hard = tradeoff.post_peak(e3, 1e4 * e3, e, q)
    assert all(np.isnan(v) for v in hard.values())

"""cases/tradeoff.py at a tiny size: the reference, two settings, errors and costs."""
import csv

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

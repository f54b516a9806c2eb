"""cases/chi_series.py on the committed records of the χ* series: its numbers are those of
the records (recomputed here independently) and of cases/README.md, and it draws both
headline figures."""
import csv
import statistics
from pathlib import Path

import pytest

from cases import chi_series

CASES = Path(__file__).resolve().parents[2] / "cases"


def _post_peak_accepted(folder):
    with open(CASES / folder / "steps.csv") as fh:
        steps = list(csv.DictReader(fh))
    reactions = [-float(s["top_reaction"]) for s in steps]
    peak = reactions.index(max(reactions))
    return [float(s["relative_residual"]) for s in steps[peak + 1:]
            if s["reason"] == "ACCEPTED_AT_FLOOR"], steps, peak


def test_the_figures_and_numbers_of_the_committed_series(tmp_path):
    assert chi_series.main(["--out", str(tmp_path)]) == 0
    for f in ("floor_vs_strain.png", "by_chi.png"):
        assert (tmp_path / f).stat().st_size > 10_000, f
    with open(tmp_path / "chi_series.csv") as fh:
        rows = {(int(r["particles"]), r["label"]): r for r in csv.DictReader(fh)}
    assert len(rows) == len(chi_series.RUNS)
    for (n, label), r in rows.items():
        accepted, steps, peak = _post_peak_accepted(r["folder"])
        assert float(r["median_accepted"]) == statistics.median(accepted)
        assert int(r["post_steps"]) == len(steps) - 1 - peak
        assert float(r["reach_over_peak"]) == pytest.approx(
            float(steps[-1]["axial_strain"]) / float(steps[peak]["axial_strain"]))
    # the figures cases/README.md quotes: the median accepted residual falls with χ*
    quoted = {(100, "χ* = 1"): 0.0088, (100, "χ* = 1.5"): 0.0064, (100, "χ* = 2"): 0.0060,
              (100, "χ* = 3"): 0.0049, (100, "χ* = 5"): 0.0033, (300, "χ* = 1"): 0.0074,
              (300, "χ* = 3"): 0.0046}
    for key, value in quoted.items():
        assert float(rows[key]["median_accepted"]) == pytest.approx(value, abs=5e-5), key
    series = [float(rows[(100, f"χ* = {c}")]["median_accepted"]) for c in ("1", "1.5", "2", "3", "5")]
    assert series == sorted(series, reverse=True)


def test_a_missing_results_folder_is_named(tmp_path):
    with pytest.raises(SystemExit, match="has no steps.csv"):
        chi_series.main(["--out", str(tmp_path / "o"), "--results", str(tmp_path)])

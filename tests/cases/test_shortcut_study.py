"""cases/shortcut_study --tiny: the two runs side by side and what the comparison reports.

Oracles: "measure" calls an REV for every trial strain except the committed one, so its
count is at most material evaluations × Gauss points; the shortcut run's is smaller; the
fractions lie in [0, 1] and the shortcut is used only on the unloading branch; the curve
difference is the one recomputed here from the two steps.csv.
"""
import csv
import json

import numpy as np

from cases import shortcut_study


def test_tiny_study_reports_calls_saved_and_the_curve_it_recomputes(tmp_path):
    out = tmp_path / "study"
    assert shortcut_study.main(["--tiny", "--out", str(out)]) == 0
    r = json.loads((out / "shortcut.json").read_text())
    full, short = r["costs_full"], r["costs_shortcut"]
    n_points = 8  # 1 × 2 Q1 elements, 2 × 2 Gauss points each (one packing cloned)
    assert 0 < full["rev_calls"] <= full["material_evaluations"] * n_points
    assert short["rev_calls"] < full["rev_calls"]
    assert np.isclose(r["rev_calls_saved_fraction"], 1 - short["rev_calls"] / full["rev_calls"])
    rows = list(csv.DictReader(open(out / "per_step.csv")))
    quiet = np.array([float(x["quiet_fraction"]) for x in rows])
    used = np.array([float(x["shortcut_fraction"]) for x in rows])
    assert np.all((quiet >= 0) & (quiet <= 1)) and np.all((used >= 0) & (used <= 1))
    assert used.max() > 0 and used[:13].max() == 0  # only on the unloading branch

    def curve(mode):
        steps = list(csv.DictReader(open(out / "runs" / mode / "steps.csv")))
        return (np.array([float(x["time"]) for x in steps]),
                np.array([-float(x["top_reaction"]) for x in steps]))
    ta, fa = curve("measure")
    tb, fb = curve("unloading")
    expected = np.max(np.abs(np.interp(ta, tb, fb) - fa)) / fa.max()
    assert np.isclose(r["curve"]["max_abs_difference_over_peak"], expected, rtol=1e-9)
    assert expected < 1e-3
    assert "REV calls" in (out / "shortcut.md").read_text()
    # --measured: the same quiet fractions, summarised on each side of the peak
    assert shortcut_study.main(["--measured", str(out / "runs" / "measure"),
                                "--out", str(tmp_path / "m")]) == 0
    m = json.loads((tmp_path / "m" / "measured.json").read_text())
    by_step = {int(x["step"]): float(x["quiet_fraction"]) for x in rows}
    past = [q for k, q in by_step.items() if k > m["peak_step"]]
    assert np.isclose(m["past_peak"]["quiet_fraction_mean"], np.mean(past))
    assert shortcut_study.main(["--measured", str(tmp_path / "nothing"),
                                "--out", str(tmp_path / "m2")]) == 2

"""bench.cost_per_work against a hand-made run folder (the figures worked out by hand)."""
import csv
import json

import pytest

from bench.cost_per_work import cost, main

STEPS = [  # step, axial strain, top reaction, iterations, reason, evaluations, wall [s]
    (0, 0.0, -1.0, 0, "INITIAL", 1, 0.5),
    (1, -0.001, -5.0, 2, "CONVERGED_STRESS", 3, 3.0),
    (2, -0.002, -8.0, 4, "CONVERGED_STRESS", 5, 5.0),   # the peak
    (3, -0.003, -7.0, 10, "CONVERGED_STRESS", 20, 22.0),
    (4, -0.004, -6.0, 8, "CONVERGED_STRESS", 9, 10.0),
]
ATTEMPTS = [  # step, attempt, iterations, committed
    (1, 1, 2, True), (2, 1, 4, True), (3, 1, 9, False), (3, 2, 10, True), (4, 1, 8, True)]


def write_run(folder, rev_calls=None):
    folder.mkdir()
    with open(folder / "steps.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "axial_strain", "top_reaction", "iterations", "reason",
                    "material_evaluations", "wall_time"])
        w.writerows(STEPS)
    with open(folder / "attempts.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "attempt", "iterations", "committed"])
        w.writerows(ATTEMPTS)
    summary = {"strategy": "certified", "n_gauss_points": 4}
    if rev_calls is not None:
        summary["rev_calls"] = rev_calls
    (folder / "summary.json").write_text(json.dumps(summary))
    return folder


def test_the_costs_of_a_run(tmp_path):
    r = cost("a", write_run(tmp_path / "run", rev_calls=120))
    # past the peak: steps 3 and 4, 0.2 % of strain, 29 evaluations, 27 iterations
    assert r["post_evaluations_per_0.1%"] == pytest.approx(29 / 2)
    assert r["post_iterations_per_0.1%"] == pytest.approx((9 + 10 + 8) / 2)
    # committed steps 1-4: 40 s over 37 evaluations, 4 Gauss points
    assert r["seconds_per_evaluation"] == pytest.approx(40 / 37)
    assert r["seconds_per_gauss_point_call"] == pytest.approx(40 / 37 / 4)
    assert (r["rev_calls"], r["strategy"], r["gauss_points"]) == (120, "certified", 4)


def test_the_command_writes_rows_and_refuses_a_bad_argument(tmp_path, capsys):
    run = write_run(tmp_path / "run")
    out = tmp_path / "cost.csv"
    assert main([f"x={run}", "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out)))
    assert rows[0]["label"] == "x" and rows[0]["rev_calls"] == ""
    assert "| x | certified |" in capsys.readouterr().out
    assert main([str(run)]) == 2
    assert "is not LABEL=DIR" in capsys.readouterr().err

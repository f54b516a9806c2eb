"""cases.past_peak: the run summary against a hand-made run folder."""
import csv
import math

import pytest

from cases.past_peak import main, measures

STEPS = [  # step, axial strain, top reaction, iterations, reason, evaluations, stress
    (0, 0.0, -1.0, 0, "INITIAL", 1, 10.0),
    (1, -0.001, -5.0, 2, "CONVERGED_STRESS", 3, 100.0),
    (2, -0.002, -8.0, 4, "CONVERGED_STRESS", 5, 200.0),   # the peak
    (3, -0.003, -7.0, 10, "CONVERGED_STRESS", 20, 300.0),
    (4, -0.004, -6.0, 60, "ACCEPTED_CERTIFIED", 70, 9000.0),
]


def write_run(folder):
    folder.mkdir()
    with open(folder / "steps.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "axial_strain", "top_reaction", "iterations", "reason",
                    "material_evaluations", "stress_residual"])
        w.writerows(STEPS)
    with open(folder / "attempts.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "attempt", "committed"])
        w.writerows([(1, 1, True), (2, 1, True), (3, 1, False), (3, 2, True), (4, 1, True)])
    return folder


def test_the_figures_of_a_run(tmp_path):
    m = measures(write_run(tmp_path / "run"))
    assert (m["steps"], m["converged"], m["accepted"], m["certified"]) == (4, 3, 1, 1)
    assert (m["iterations"], m["cut_attempts"], m["evaluations"]) == (76, 1, 98)
    assert (m["peak"], m["peak_strain"], m["end_ratio"]) == (8.0, 0.002, 0.75)
    assert m["post_steps"] == 2 and m["post_converged_fraction"] == 0.5
    assert m["post_iterations_per_step"] == 35.0
    assert m["post_evaluations_per_0.1%"] == pytest.approx(90 / 2)  # 90 over 0.2 %
    assert m["max_stress_residual"] == 9000.0 and m["max_converged_stress_residual"] == 300.0


def test_the_command_prints_and_writes_the_table(tmp_path, capsys):
    run = write_run(tmp_path / "run")
    assert main([str(run), "--csv", str(tmp_path / "t.csv")]) == 0
    assert "| run | steps |" in capsys.readouterr().out
    row = next(csv.DictReader(open(tmp_path / "t.csv")))
    assert row["certified"] == "1" and math.isclose(float(row["end_ratio"]), 0.75)
    assert main([str(tmp_path / "missing")]) == 2
    assert "past_peak: error" in capsys.readouterr().err

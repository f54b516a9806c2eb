"""cases/fe2_study.py end to end at a tiny size: runs, analysis, figures, resume."""
import csv

from cases import fe2_study as study


def test_tiny_study_runs_analyses_and_resumes(tmp_path, capsys):
    out = tmp_path / "study"
    args = ["--out", str(out), "--tiny", "--tangents", "condensed", "--axial-strain", "0.003",
            "--jobs", "2"]
    assert study.main(args) == 0
    with open(out / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["chi_star"] for r in rows) == ["1.0", "3.0"]
    for r in rows:
        assert r["completed"] == "True"  # 0.3 % is before the tiny specimen's peak
        assert float(r["max_axial_strain"]) == 0.003
        assert int(r["newton_iterations"]) >= int(r["committed_steps"]) >= 2
        assert float(r["peak_stress_Pa"]) > 20e6  # above the confinement
    report = (out / "report.md").read_text()
    for figure in ("iterations.png", "residuals.png", "curves.png"):
        assert f"]({figure})" in report and (out / figure).stat().st_size > 1000
    # a non-empty directory is refused without --force; with it nothing runs again
    assert study.main(args) == 2
    capsys.readouterr()
    assert study.main(args + ["--force"]) == 0
    assert "running" not in capsys.readouterr().out

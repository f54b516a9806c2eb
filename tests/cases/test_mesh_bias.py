"""cases/mesh_bias.py: its mesh names, the diagonal angle, the slope of the band angle
against it, and its tables from a real run folder (the band study's tiny analytic run)."""
import csv
import math

import pytest

from cases import mesh_bias


def test_mesh_names_give_the_mesh_keys():
    assert mesh_bias.parse_mesh("8x16") == {"element": "Q1", "layout": "structured",
                                            "nx": 8, "ny": 16}
    assert mesh_bias.parse_mesh("t4x6")["element"] == "T3"
    assert mesh_bias.parse_mesh("j6x12") == {"element": "T3", "layout": "jittered",
                                             "nx": 6, "ny": 12}
    for bad in ("8*16", "q8x16", "0x4", "8x", "x8"):
        with pytest.raises(ValueError, match="--meshes"):
            mesh_bias.parse_mesh(bad)


def test_diagonal_angles_of_the_study_meshes():
    angle = lambda spec: mesh_bias.diagonal_angle(mesh_bias.parse_mesh(spec), 0.05, 0.1)  # noqa: E731
    assert angle("8x16") == pytest.approx(45.0)
    assert angle("8x24") == pytest.approx(math.degrees(math.atan(2 / 3)))  # 33.7°
    assert angle("8x12") == pytest.approx(math.degrees(math.atan(4 / 3)))  # 53.1°
    assert angle("12x16") == pytest.approx(math.degrees(math.atan(1.5)))   # 56.3°
    assert angle("4x12") == pytest.approx(angle("8x24"))
    assert math.isnan(angle("j6x12"))


def _rows(angles, jittered=None):
    rows = [{"target_pct": 1.5, "layout": "structured", "diagonal_deg": d, "angle_deg": a}
            for d, a in angles]
    if jittered is not None:
        rows.append({"target_pct": 1.5, "layout": "jittered", "diagonal_deg": math.nan,
                     "angle_deg": jittered})
    return rows


def test_slope_is_one_when_the_mesh_decides_and_zero_when_it_does_not():
    diag = [33.7, 45.0, 53.1, 56.3]
    [follow] = mesh_bias.slopes(_rows([(d, d + 2.0) for d in diag]))
    assert follow["slope"] == pytest.approx(1.0) and follow["slope_se"] == pytest.approx(0.0, abs=1e-9)
    [flat] = mesh_bias.slopes(_rows([(d, 57.0 + e) for d, e in zip(diag, (1, -1, 1, -1))],
                                    jittered=55.0))
    assert abs(flat["slope"]) < 0.15 and flat["slope_se"] > 0
    assert flat["angle_mean"] == pytest.approx(57.0) and flat["jittered_angles"] == [55.0]
    # fewer than three runs or one diagonal: no slope
    [few] = mesh_bias.slopes(_rows([(33.7, 40.0), (45.0, 45.0)]))
    assert math.isnan(few["slope"])


def test_tables_of_a_run(tmp_path):
    from cases.band.analysis import compare
    from cases.band.tiny import run_tiny, tiny_case
    folder = run_tiny(tmp_path / "runs" / "6x12")
    case = tiny_case()
    runs = [dict(name="6x12", spec="6x12", seed=0, case=case, folder=folder, state="finished"),
            dict(name="6x24", spec="6x24", seed=0, case=case, folder=tmp_path / "none",
                 state="new")]
    result = mesh_bias.analyse(runs, [1.7, 9.0], tmp_path)
    with open(tmp_path / "bias.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["target_pct"] for r in rows] == ["1.7", "9"]
    [c] = compare([folder], [1.7, 9.0])
    at = c["at"][0]
    assert at["reached"]
    assert float(rows[0]["strain_pct"]) == pytest.approx(at["strain_pct"])
    assert float(rows[0]["diagonal_deg"]) == pytest.approx(math.degrees(math.atan2(0.1 / 12, 0.05 / 6)))
    if at.get("angle_deg") is not None:
        assert float(rows[0]["angle_deg"]) == pytest.approx(at["angle_deg"], rel=1e-3)
    assert rows[1]["verdict"] == "not reached"
    steps = list(csv.DictReader(open(folder / "steps.csv")))
    assert int(rows[0]["evaluations"]) == sum(int(r["material_evaluations"]) for r in steps[1:])
    text = (tmp_path / "bias.md").read_text()
    assert "Not measured: 6x24 (no fields.h5 yet)" in text
    assert (tmp_path / "angle_vs_diagonal.png").stat().st_size > 1000
    assert result["fits"][0]["n_structured"] <= 1


def test_the_measurement_alone_does_not_follow_the_diagonals():
    """Synthetic bands of known angle on the study's structured meshes: the measured angle
    is within 4° of the true one and does not lean to the element diagonal (slope of the
    measured angle against the diagonal ≈ 0) — a measurement that snapped a band onto
    the mesh's staircase would give a slope near 1."""
    meshes = ["8x24", "8x16", "8x12", "12x16"]
    control = mesh_bias.measurement_control(meshes, angles=(45.0, 55.0))
    assert len(control) == 8
    for c in control:
        assert c["measured_of"] == "5/5"
        assert abs(c["measured_deg"] - c["true_deg"]) < 4.0
    for f in mesh_bias.control_slopes(control):
        assert f["n_structured"] == 4 and abs(f["slope"]) < 0.1


def test_a_band_of_collinear_centres_is_measured():
    """On the 4×6 mesh a synthetic 50° band selects four collinear element centres, whose
    covariance has a smallest eigenvalue of −3e-20 (round-off): its moment width is 0, not
    a math domain error (it was one)."""
    [c] = mesh_bias.measurement_control(["4x6"], angles=(50.0,))
    assert c["measured_of"] == "1/5" and abs(c["measured_deg"] - 53.1) < 0.1

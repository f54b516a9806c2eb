"""The band measurement of cases/band_study.py on fields whose answer is known.

Synthetic runs: a straight band of given angle (from the σ3 = x direction) and width is
written as a displacement field (simple shear plus a dilation inside the band, rigid
translation outside) into a fake run folder, and the measured angle must be within 3°
(a convention measured from the σ1 = y axis reads 90° − θ and fails at 30° and 60°; a
sign slip reads −θ and fails the signed angle), the width within 20 %, the volumetric
strain inside the band the dilation put there and outside zero; a uniform field (with
noise) and a round spot must be reported as "no band". φ and ψ from a made-up REV curve
with known peak ratio and dilatancy rate. Then the --tiny path end to end: a 6×12
softening run with a weak zone, through its peak, analysed.
"""
import csv
import json
import math

import h5py
import numpy as np
import pytest

from cases import band_study as bs
from cases.band import measure as bm
from cases.band import tiny as bt

WIDTH, HEIGHT = 0.05, 0.1


def grid(nx, ny):
    """Points (n, 3) and counter-clockwise Q1 cells (nel, 4) of the specimen."""
    x, y = np.meshgrid(np.linspace(0, WIDTH, nx + 1), np.linspace(0, HEIGHT, ny + 1),
                       indexing="xy")
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = lambda i, j: j * (nx + 1) + i
    cells = np.array([[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)]
                      for j in range(ny) for i in range(nx)])
    return pts, cells


def band_displacement(pts, theta_deg, width, gamma=0.02, dilation=0.004, centre=None):
    """A band through ``centre`` at ``theta_deg`` from x: shear γ and normal dilation
    inside |s| < width/2, rigid outside."""
    c = np.array(centre if centre is not None else (WIDTH / 2, HEIGHT / 2))
    th = math.radians(theta_deg)
    t, n = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
    s = np.clip((pts[:, :2] - c) @ n, -width / 2, width / 2)
    return gamma * s[:, None] * t + dilation * s[:, None] * n


def uniform(pts, exx, eyy):
    return np.stack([exx * pts[:, 0], eyy * pts[:, 1]], axis=1)


def fake_run(folder, pts, cells, step_displacements, reactions, axial):
    """A run folder as fe2dem run writes it (the parts band_study reads)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "case.toml").write_text(
        'name = "synthetic"\n[mesh]\nelement = "Q1"\nnx = 1\nny = 1\n'
        '[material]\nkind = "rev"\n[loading]\nconfining_pressure = 2.0e7\n')
    lines = ["step,time,load,axial_strain,top_reaction,iterations,cuts,reason"]
    for k, (r, a) in enumerate(zip(reactions, axial)):
        lines.append(f"{k},{-a},{a},{a},{r},3,0,CONVERGED_RTOL")
    (folder / "steps.csv").write_text("\n".join(lines) + "\n")
    with h5py.File(folder / "fields.h5", "w") as f:
        f["mesh/points"], f["mesh/cells"] = pts, cells
        for k, u in enumerate(step_displacements):
            f[f"step{k}/displacement"] = np.column_stack([u, np.zeros(len(u))])
            f[f"step{k}/mean_damage"] = np.full(len(cells), 0.1 * k)
            f[f"step{k}/broken_fraction"] = np.full(len(cells), 0.05 * k)
    return folder


def measured(nx, ny, theta, width_elements, **kw):
    pts, cells = grid(nx, ny)
    width = width_elements * WIDTH / nx
    u = band_displacement(pts, theta, width, **kw)
    centres, areas = bm.element_geometry(pts, cells)
    eps = bm.element_strains(pts, cells, u)
    return bm.measure_band(centres, areas, bm.deviatoric_invariant(eps), bm.volumetric(eps)), width


def test_element_strain_is_exact_for_an_affine_field_on_a_distorted_mesh():
    pts, cells = grid(4, 8)
    rng = np.random.default_rng(0)
    pts[:, :2] += rng.uniform(-1e-3, 1e-3, (len(pts), 2))
    grad = np.array([[-0.01, 0.004], [0.002, -0.03]])  # ∂u_i/∂x_j
    u = pts[:, :2] @ grad.T
    eps = bm.element_strains(pts, cells, u)
    assert np.allclose(eps, [-0.01, -0.03, 0.006], atol=1e-12)
    # the invariant: pure shear γ gives γ/√3, a uniaxial ε (εzz = 0) gives 2|ε|/3
    assert np.allclose(bm.deviatoric_invariant(np.array([[0, 0, 0.03]])), 0.03 / math.sqrt(3))
    assert np.allclose(bm.deviatoric_invariant(np.array([[0.03, 0, 0]])), 0.02)


@pytest.mark.parametrize("theta", [30.0, 60.0, -60.0, 50.0])
def test_a_known_band_is_measured(theta):
    m, width = measured(24, 48, theta, 4.0)
    assert m["band"], m["verdict"]
    assert abs(m["angle_signed_deg"] - theta) < 3.0, m["angle_signed_deg"]
    assert abs(m["angle_deg"] - abs(theta)) < 3.0
    assert abs(m["width_m"] / width - 1) < 0.2, (m["width_m"], width)
    assert abs(m["width_elements"] - 4.0) < 0.8
    assert abs(m["volumetric_inside"] / 0.004 - 1) < 0.25, m["volumetric_inside"]
    assert abs(m["volumetric_outside"]) < 0.1 * 0.004, m["volumetric_outside"]
    assert m["localisation_index"] > 0.7 and m["concentration"] > 2


def test_a_band_on_the_8x16_mesh_of_biaxial_band():
    m, width = measured(8, 16, 56.0, 2.0, centre=(0.026, 0.048))
    assert m["band"], m["verdict"]
    assert abs(m["angle_deg"] - 56.0) < 4.0, m["angle_deg"]
    assert abs(m["width_m"] / width - 1) < 0.35, (m["width_m"], width)


def test_a_uniform_field_and_a_spot_are_no_band():
    pts, cells = grid(8, 16)
    centres, areas = bm.element_geometry(pts, cells)
    rng = np.random.default_rng(1)
    eps = bm.element_strains(pts, cells, uniform(pts, 0.004, -0.01))
    w = bm.deviatoric_invariant(eps) * (1 + 0.05 * rng.standard_normal(len(cells)))
    m = bm.measure_band(centres, areas, w, bm.volumetric(eps))
    assert not m["band"] and m["verdict"].startswith("no band"), m["verdict"]
    assert "angle_deg" not in m  # not fitted
    assert m["concentration"] < 1.5
    spot = np.exp(-np.sum((centres - [0.025, 0.05]) ** 2, axis=1) / (2 * 0.008 ** 2))
    m = bm.measure_band(centres, areas, spot)
    assert not m["band"] and "elongation" in m["verdict"], m["verdict"]
    assert "crossed" not in m  # a round spot is no X either
    m = bm.measure_band(centres, areas, np.zeros(len(cells)))
    assert not m["band"] and "no deformation" in m["verdict"]


def test_friction_and_dilatancy_from_a_rev_curve(tmp_path):
    from rev.loading import CURVE_COLUMNS
    eps1 = np.linspace(0, 0.03, 61)
    s3 = 20e6
    q = np.where(eps1 < 0.01, 40e6 * eps1 / 0.01, 40e6 - 500e6 * (eps1 - 0.01))
    ev = np.where(eps1 < 0.01, -0.2 * eps1, -0.002 + 0.5 * (eps1 - 0.01))  # dilation > 0
    eps_zz = ev + eps1  # eps_xx = −ε1, eps_yy = 0
    rows = [",".join(CURVE_COLUMNS)]
    for k in range(eps1.size):
        v = dict.fromkeys(CURVE_COLUMNS, 0.0)
        v.update(step=k, eps_xx=-eps1[k], eps_zz=eps_zz[k], sig_xx=-(s3 + q[k]), sig_zz=-s3,
                 sig_yy=-s3)
        rows.append(",".join(repr(float(v[c])) for c in CURVE_COLUMNS))
    path = tmp_path / "curve.csv"
    path.write_text("\n".join(rows) + "\n")
    a = bm.rev_curve_angles(path, window=0.005)
    assert a["phi_deg"] == pytest.approx(30.0, abs=0.01)      # sin φ = 40 / 80
    assert a["dilatancy_rate"] == pytest.approx(0.5, rel=1e-6)
    assert a["psi_deg"] == pytest.approx(math.degrees(math.asin(0.2)), abs=0.01)
    assert a["mohr_coulomb_deg"] == pytest.approx(60.0, abs=0.01)
    assert a["arthur_deg"] == pytest.approx(45 + (30 + a["psi_deg"]) / 4)
    with pytest.raises(bm.BandError):
        bm.rev_curve_angles(tmp_path / "missing.csv")


def test_analyse_a_synthetic_run_folder(tmp_path):
    pts, cells = grid(16, 32)
    band = band_displacement(pts, 58.0, 3 * WIDTH / 16)
    peak = uniform(pts, 0.002, -0.01)
    us = [0 * peak, 0.5 * peak, peak, peak + 0.5 * band, peak + band]
    reactions = [-1.0e6, -2.0e6, -3.0e6, -2.5e6, -2.0e6]
    run = fake_run(tmp_path / "run", pts, cells, us, reactions, [0, -0.005, -0.01, -0.011, -0.012])
    out = tmp_path / "fig"
    assert bs.main([str(run), "--out", str(out)]) == 0
    r = json.loads((out / "band.json").read_text())
    assert {k: v["step"] for k, v in r["steps"].items()} == {"peak": 2, "mid": 3, "end": 4}
    for which in ("mid", "end"):
        assert r["band"][which]["band"] and abs(r["band"][which]["angle_deg"] - 58) < 3
    assert abs(r["band"]["end"]["width_elements"] / 3 - 1) < 0.2
    assert r["diagnostics"]["missing"] == []
    for f in ("reaction.png", "maps_deviatoric.png", "maps_mean_damage.png",
              "maps_broken_fraction.png", "band_mid.png", "band_end.png", "band.md"):
        assert (out / f).is_file(), f
    # the run's own curve: σ1 = 3e6/0.05 = 60 MPa at the peak, σ3 = 20 MPa: φ = 30°
    assert r["angles"]["run"]["phi_deg"] == pytest.approx(30.0, abs=1e-6)
    assert "| θ from σ3 (x) [°] |" in (out / "band.md").read_text()


def test_an_x_of_two_conjugate_bands_is_measured_branch_by_branch():
    """Two bands through the centre at ±55° (an X, as the 8×16 run forms): not one straight
    band, but each branch's angle within 4°."""
    pts, cells = grid(16, 32)
    u = band_displacement(pts, 55.0, 0.006) + band_displacement(pts, -55.0, 0.006)
    centres, areas = bm.element_geometry(pts, cells)
    eps = bm.element_strains(pts, cells, u)
    m = bm.measure_band(centres, areas, bm.deviatoric_invariant(eps), bm.volumetric(eps))
    assert not m["band"] and m["verdict"].startswith("crossed bands")
    rising, falling = m["crossed"]
    assert abs(rising["angle_signed_deg"] - 55.0) < 4 and abs(falling["angle_signed_deg"] + 55.0) < 4
    assert 0.3 < rising["share"] < 0.7
    assert m["volumetric_inside"] > 3 * max(m["volumetric_outside"], 1e-12)  # the X dilates
    # one straight band is not split (the spot: test_a_uniform_field_and_a_spot_are_no_band)
    one = measured(16, 32, 55.0, 2)[0]
    assert one["band"] and "crossed" not in one


def test_compare_two_meshes_at_common_strains(tmp_path):
    """--compare: the same band on a mesh twice as fine is measured at each common strain
    with its width in mm and in elements; a strain past a run's reach is said to be."""
    runs = []
    for nx, ny, name in ((8, 16, "coarse"), (16, 32, "fine")):
        pts, cells = grid(nx, ny)
        band = band_displacement(pts, 58.0, 0.0125)   # 2 coarse = 4 fine elements
        peak = uniform(pts, 0.002, -0.01)
        us = [0 * peak, peak, peak + 0.5 * band, peak + band]
        axial = [0, -0.01, -0.015, -0.02] if name == "fine" else [0, -0.01, -0.015]
        runs.append(fake_run(tmp_path / name, pts, cells, us[:len(axial)],
                             [-1e6, -3e6, -2.4e6, -2.1e6][:len(axial)], axial))
    out = tmp_path / "cmp"
    assert bs.main(["--compare", str(runs[0]), str(runs[1]), "--at", "1.5", "2",
                    "--out", str(out)]) == 0
    rows = json.loads((out / "compare.json").read_text())
    coarse, fine = rows
    assert coarse["element_size_m"] == pytest.approx(WIDTH / 8)
    assert fine["element_size_m"] == pytest.approx(WIDTH / 16)
    for r in rows:
        at = r["at"][0]
        assert at["reached"] and at["strain_pct"] == pytest.approx(1.5)
        assert at["reaction_over_peak"] == pytest.approx(0.8)
        assert at["band"] and abs(at["angle_deg"] - 58) < 4
        assert abs(at["width_m"] / 0.0125 - 1) < 0.35  # the same band in metres
    assert fine["at"][0]["width_elements"] == pytest.approx(
        2 * coarse["at"][0]["width_elements"], rel=0.35)
    assert not coarse["at"][1]["reached"] and fine["at"][1]["reached"]
    # softening over the 0.5 % after the peak: 3e6 → 2.4e6, in units of the peak secant
    assert coarse["softening_slope"] == pytest.approx((-0.6e6 / 0.005) / (3e6 / 0.01))
    assert "not reached (the run ends at 1.50 %)" in (out / "compare.md").read_text()
    with pytest.raises(SystemExit):  # --compare takes no RUN_DIR and no --tiny
        bs.main(["--compare", str(runs[0]), "--tiny", "--out", str(out)])
    with pytest.raises(SystemExit):
        bs.main(["--compare", str(runs[0]), "--at", "-1", "--out", str(out)])
    for flag in (["--sigma3", "1e6"], ["--rev-curve", "c.csv"], ["--psi-window", "0.01"],
                 ["--deform-scale", "5"]):  # flags --compare would not use: an error
        with pytest.raises(SystemExit):
            bs.main(["--compare", str(runs[0]), *flag, "--out", str(out)])


def test_errors_are_one_line(tmp_path, capsys):
    assert bs.main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("band_study: error:") and "\n" not in err


def test_tiny_run_end_to_end(tmp_path):
    out = tmp_path / "tiny"
    assert bs.main(["--tiny", "--out", str(out)]) == 0
    r = json.loads((out / "band.json").read_text())
    steps = {k: v["step"] for k, v in r["steps"].items()}
    assert 0 < steps["peak"] < steps["end"]  # the run passed its peak
    end = r["band"]["end"]
    # softening concentrates at the weak zone (left edge, mid-height): a localised
    # increment, reported with its verdict whatever it is
    assert end["concentration"] > 2 and end["verdict"]
    assert r["diagnostics"]["missing"] == ["mean_damage", "broken_fraction"]
    assert "damage" in r["diagnostics"]["drawn"]
    assert math.isfinite(r["angles"]["run"]["phi_deg"])


def test_the_band_case_itself_shrunk_runs_through_its_peak(tmp_path):
    """``--tiny-rev``: cases/biaxial_band.toml read from the file and shrunk (2×4 mesh,
    32 REVs of 40 spheres, to 1.6 %), run and analysed. Its options are in effect (the
    random pool, capped_load, the certified solver), it passes its peak with every step
    converged at stress_tol or certified below accept_stress_cap, and band_study reads
    the REV diagnostics of a real FE² run."""
    import tomllib
    out = tmp_path / "tiny_rev"
    assert bs.main(["--tiny-rev", "--out", str(out)]) == 0
    run = out / "run"
    case = tomllib.loads((run / "case.toml").read_text())
    band = tomllib.loads(bt.BAND_CASE.read_text())
    for table in ("loading", "steps", "newton"):   # the band case's, but for the strain
        for key, value in band[table].items():
            if key != "axial_strain":
                assert case[table][key] == value, (table, key)
    assert case["steps"]["strategy"] == "certified"
    for key in ("assignment", "capped_load", "max_load_steps"):
        assert case["material"][key] == band["material"][key], key
    summary = json.loads((run / "summary.json").read_text())
    assert summary["completed"] and summary["final_axial_strain"] == pytest.approx(-0.016)
    assert 0 < summary["tangent_formations"] <= summary["material_evaluations"]
    rows = list(csv.DictReader(open(run / "steps.csv")))[1:]
    reaction = np.array([-float(r["top_reaction"]) for r in rows])
    k = int(np.argmax(reaction))
    assert 0 < k < len(rows) - 2 and reaction[-1] < 0.9 * reaction[k]  # softened after it
    tol, cap = band["newton"]["stress_tol"], band["steps"]["accept_stress_cap"]
    for r in rows:                                  # honest books
        stress = float(r["stress_residual"])
        if r["reason"] == "ACCEPTED_CERTIFIED":
            assert tol < stress <= cap, r
        else:
            assert r["reason"] == "CONVERGED_STRESS" and stress <= tol, r
    r = json.loads((out / "band.json").read_text())
    steps = r["steps"]
    assert steps["peak"]["step"] == k + 1 and steps["peak"]["step"] < steps["end"]["step"]
    assert steps["end"]["axial_strain_pct"] == pytest.approx(1.6)
    assert r["diagnostics"]["missing"] == [] and "mean_damage" in r["diagnostics"]["drawn"]
    assert r["band"]["end"]["verdict"]              # band or not, it says which and why
    assert 45 < r["angles"]["run"]["mohr_coulomb_deg"] < 90

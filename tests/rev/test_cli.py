"""`fe2dem rev biaxial` end to end on a tiny REV."""
import csv
import json
import os

import pytest

from coupling.cli import main

REQUIRED = ["eps_xx", "eps_yy", "eps_zz", "sig_xx", "sig_yy", "sig_zz", "unbalanced",
            "inertial_number", "coordination", "bonds_intact", "bonds_damaged",
            "bonds_broken", "mean_damage"]


def test_biaxial_cli_writes_curve_and_figure(tmp_path):
    out = tmp_path / "run"
    code = main(["rev", "biaxial", "--particles", "60", "--axial-strain", "0.004",
                 "--records", "4", "--chi-star", "2", "--seed", "2", "--out", str(out)])
    assert code == 0
    with open(out / "curve.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 5
    assert set(REQUIRED) <= set(rows[0])
    assert float(rows[-1]["eps_xx"]) == pytest.approx(-0.004, rel=1e-9)
    assert float(rows[-1]["eps_yy"]) == 0.0
    assert int(rows[0]["bonds_intact"]) > 0
    assert os.path.getsize(out / "curve.png") > 1000
    # run.json: the rows' servo error (what the curve is made of) and the worst step's
    meta = json.loads((out / "run.json").read_text())
    rows_err = max(abs(float(r["sig_zz"]) + 20e6) / 20e6 for r in rows)
    assert meta["row_servo_error_max"] == pytest.approx(rows_err, rel=1e-12)
    assert meta["servo_error_max"] >= meta["row_servo_error_max"] - 1e-15


def test_biaxial_cli_refuses_bad_input_and_keeps_existing_output(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "curve.csv").write_text("earlier result\n")
    assert main(["rev", "biaxial", "--particles", "60", "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(["rev", "biaxial", "--chi-star", "0.5", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--chi-star = 0.5" in err and "[1," in err
    assert main(["rev", "biaxial", "--a-min=-1e-4", "--out", str(tmp_path / "y")]) == 2
    assert "--a-min = -1e-4" in capsys.readouterr().err
    assert (out / "curve.csv").read_text() == "earlier result\n"
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("args, words", [
    (["--axial-strain=-0.004"], ["--axial-strain", "positive", "negative in compression"]),
    (["--records", "1000000000"], ["--records", "100000"]),
    (["--kn-coh", "nan"], ["--kn-coh = nan"]),
    (["--delta0", "-1e-6"], ["--delta0=-1e-6"]),
    (["--particles", "2"], ["--particles = 2", "[8,"]),
    (["--contact-law", "hooke"], ["--contact-law", "hooke", "hertz_mindlin"]),
    (["--poisson-ratio", "0.7"], ["--poisson-ratio = 0.7", "(-1, 0.5]"]),
    (["--young-modulus", "0"], ["--young-modulus = 0", "(0,"]),
])
def test_biaxial_cli_refusals_name_the_flag_and_leave_no_folder(args, words, tmp_path, capsys):
    out = tmp_path / "new" / "run"
    assert main(["rev", "biaxial", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fe2dem: error: ") and len(err.splitlines()) == 1
    for word in words:
        assert word in err, (word, err)
    assert not (tmp_path / "new").exists()


def test_a_packing_that_cannot_be_prepared_names_particles_and_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["rev", "biaxial", "--particles", "10", "--records", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("fe2dem: error: --particles 10: the REV cannot be prepared"), err
    assert not out.exists()


def test_the_contact_law_flags_reach_the_scene():
    """--contact-law and the Hertz–Mindlin flags give the scene's ContactParams (what
    run_biaxial prepares the REV with and writes to run.json); the default is the linear
    law of ContactParams()."""
    from coupling.cli import build_parser
    from rev.cli import scene_from_args
    from rev.params import ContactParams
    parse = build_parser().parse_args
    _, contact, _ = scene_from_args(parse(["rev", "biaxial", "--out", "x"]))
    assert contact == ContactParams()
    _, contact, bonds = scene_from_args(parse([
        "rev", "biaxial", "--out", "x", "--contact-law", "hertz_mindlin",
        "--young-modulus", "3e10", "--poisson-ratio=-0.2", "--dt-overlap", "0.1",
        "--friction", "0.3"]))
    assert contact == ContactParams(law="hertz_mindlin", young_modulus=3e10,
                                    poisson_ratio=-0.2, dt_overlap=0.1, friction=0.3)
    assert bonds.kn == ContactParams().kn        # the bonds keep --kn (--kn-coh)

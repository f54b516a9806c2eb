"""cases/rev_study.py: the tiny study end to end (through a function call), resume,
refusal of a non-empty DIR, failure isolation, argument checks, the fluctuation measure."""
import csv
import math
import os

import numpy as np
import pytest

from cases import rev_study as rs

QUIET = lambda msg: None  # noqa: E731


def _summary(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("study") / "tiny")
    result = rs.study(["--out", out, "--tiny", "--jobs", "1"], log=QUIET)
    return out, result


def test_tiny_study_outputs(tiny):
    out, result = tiny
    names = {"d0um_chi1_s0", "d2.5um_chi1_s0", "d2.5um_chi3_s0"}
    assert set(result["ran"]) == names and not result["skipped"] and not result["failed"]
    for f in ("summary.csv", "delta0.png", "chistar.png", "report.md", "study.json"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f
    rows = _summary(os.path.join(out, "summary.csv"))
    assert [r["name"] for r in rows].count("d2.5um_chi1_s0") == 1
    assert {r["name"] for r in rows} == names and len(rows) == 3
    for r in rows:
        for k in rs.SUMMARY_COLUMNS[2:]:
            assert math.isfinite(float(r[k])), (r["name"], k, r[k])
        assert os.path.exists(os.path.join(out, "runs", r["name"], "curve.csv"))
        curve = rs.read_curve(os.path.join(out, "runs", r["name"], "curve.csv"))
        assert len(curve["eps_xx"]) == 51
        assert -curve["eps_xx"][-1] == pytest.approx(0.01, rel=1e-9)
        assert np.allclose(curve["eps_yy"], 0.0, atol=1e-12)
    by = {r["name"]: r for r in rows}
    assert by["d2.5um_chi1_s0"]["series"] == "delta0+chistar"
    free, brittle, ductile = by["d0um_chi1_s0"], by["d2.5um_chi1_s0"], by["d2.5um_chi3_s0"]
    # no cohesion: no bonds, nothing broken
    assert int(free["n_bonds"]) == 0
    assert float(free["broken_fraction"]) == 0.0 == float(free["damaged_fraction"])
    # cohesion: bonds, some broken, and (robustly, ~3.5x on seeds 0-5 at this size) a
    # higher peak than the frictional packing of the same seed
    for r in (brittle, ductile):
        assert int(r["n_bonds"]) > 50
        assert float(r["broken_fraction"]) > 0.0
        assert float(r["peak_deviator_Pa"]) > 2.0 * float(free["peak_deviator_Pa"])
    # brittle bonds are never partly damaged; chi* = 3 leaves damaged ones and a higher
    # peak (>= 1.2x on seeds 0-5 at this size)
    assert float(brittle["damaged_fraction"]) == 0.0 < float(ductile["damaged_fraction"])
    assert float(ductile["peak_deviator_Pa"]) > 1.1 * float(brittle["peak_deviator_Pa"])
    report = open(os.path.join(out, "report.md")).read()
    assert "RMS(r) [MPa]" in report and "| 2.5 | 1 |" in report and "| 3 | 1 |" in report


def test_resume_skips_finished_runs_and_nonempty_dir_refused(tiny):
    out, _ = tiny
    before = open(os.path.join(out, "summary.csv")).read()
    mtimes = {n: os.path.getmtime(os.path.join(out, "runs", n, "curve.csv"))
              for n in os.listdir(os.path.join(out, "runs"))}
    with pytest.raises(ValueError, match="not empty.*--force"):
        rs.study(["--out", out, "--tiny", "--jobs", "1"], log=QUIET)
    again = rs.study(["--out", out, "--tiny", "--jobs", "2", "--force"], log=QUIET)
    assert again["ran"] == [] and len(again["skipped"]) == 3 and not again["failed"]
    assert open(os.path.join(out, "summary.csv")).read() == before
    for n, t in mtimes.items():
        assert os.path.getmtime(os.path.join(out, "runs", n, "curve.csv")) == t
    # a finished run made with another configuration is not silently mixed in
    with pytest.raises(ValueError, match="another configuration"):
        rs.study(["--out", out, "--tiny", "--axial-strain", "0.02", "--force"], log=QUIET)


def test_failed_run_keeps_the_others(tiny, tmp_path, monkeypatch):
    import shutil
    out = str(tmp_path / "copy")
    shutil.copytree(tiny[0], out)
    shutil.rmtree(os.path.join(out, "runs", "d2.5um_chi3_s0"))
    real = rs.execute

    def broken(spec, where):
        raise RuntimeError("injected failure")

    monkeypatch.setattr(rs, "execute", broken)
    result = rs.study(["--out", out, "--tiny", "--jobs", "1", "--force"], log=QUIET)
    assert result["failed"] == [("d2.5um_chi3_s0", "RuntimeError: injected failure")]
    assert sorted(r["name"] for r in _summary(os.path.join(out, "summary.csv"))) == [
        "d0um_chi1_s0", "d2.5um_chi1_s0"]
    assert "FAILED" in open(os.path.join(out, "report.md")).read()
    assert rs.main(["--out", out, "--tiny", "--jobs", "1", "--force"]) == 1
    monkeypatch.setattr(rs, "execute", real)
    result = rs.study(["--out", out, "--tiny", "--jobs", "1", "--force"], log=QUIET)
    assert result["ran"] == ["d2.5um_chi3_s0"] and len(result["skipped"]) == 2
    assert len(_summary(os.path.join(out, "summary.csv"))) == 3


@pytest.mark.parametrize("extra, match", [
    (["--jobs", "0"], "--jobs"),
    (["--chi-star", "0.5", "2"], "--chi-star"),
    (["--delta0", "-1"], "--delta0"),
    (["--delta0", "1", "1"], "--delta0"),
    (["--seeds", "0", "0"], "--seeds"),
    (["--axial-strain", "0.7"], "--axial-strain"),
    (["--particles", "1"], "--particles"),
    (["--records", "3"], "--records"),
])
def test_bad_arguments_rejected_before_writing(tmp_path, extra, match):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match=match):
        rs.study(["--out", str(out), "--tiny"] + extra, log=QUIET)
    assert not out.exists()
    assert rs.main(["--out", str(out), "--tiny"] + extra) == 2


def test_fluctuation_measure_oracle():
    n = 201
    eps1 = np.linspace(0.0, 0.05, n)
    q = 1e8 * (1.0 - ((eps1 - 0.02) / 0.02) ** 2) + 2e8     # smooth, peak 3e8 at 2 %
    table = dict(eps_xx=-eps1, sig_xx=-q - 2e7, sig_zz=np.full(n, -2e7),
                 bonds_broken=np.zeros(n), bonds_damaged=np.zeros(n))
    m = rs.metrics(table, 0)
    assert m["peak_deviator_Pa"] == pytest.approx(3e8)
    assert m["strain_at_peak"] == pytest.approx(0.02)
    assert m["fluctuation"] < 1e-6
    # max_drop is the raw fall between records: here the steepest smooth step, at the end
    assert m["max_drop"] == pytest.approx(2e8 * 0.029875 / 0.02 ** 2 * 0.00025 / 3e8, rel=1e-6)
    assert m["fluct_window_records"] == 21                  # 0.5 % / 0.025 % + 1
    noise = 3e6 * (-1.0) ** np.arange(n)                     # ±1 % of the peak
    table["sig_xx"] = -(q + noise) - 2e7
    m = rs.metrics(table, 0)
    assert m["fluctuation"] == pytest.approx(0.01, rel=0.1)
    assert m["fluctuation_Pa"] == pytest.approx(3e6, rel=0.1)
    assert m["max_drop"] == pytest.approx(0.02 + 0.0124, rel=0.05)

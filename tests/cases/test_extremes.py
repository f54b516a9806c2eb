"""Stability at the extremes (cases/extremes.py --tiny): every scene completes or stops
with a clear reason, and nothing committed is NaN."""
import csv

import pytest

from cases import extremes


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("extremes")
    assert extremes.main(["--out", str(out), "--tiny", "--jobs", "2", "--force"]) == 0
    with open(out / "extremes.csv") as fh:
        return {r["scene"]: r for r in csv.DictReader(fh)}


def test_every_scene_ends_cleanly_and_finite(rows):
    assert set(rows) == {"brittle", "chi100", "delta_tiny", "delta_huge", "frictionless",
                         "low_confining", "huge_step"}
    for name, r in rows.items():
        assert r["all_finite"] == "True", name
        if r["completed"] == "True":
            assert int(r["exit_code"]) == 0 and abs(float(r["reached_axial_strain"]) - 0.01) < 1e-12
        else:  # a clean stop: exit 1 and a PETSc-style reason
            assert int(r["exit_code"]) == 1 and r["reason"].startswith("DIVERGED"), (name, r)


def test_the_extremes_do_what_they_say(rows):
    assert float(rows["delta_tiny"]["broken_fraction_end"]) == 1.0  # all bonds gone
    assert float(rows["delta_huge"]["broken_fraction_end"]) == 0.0  # none ever breaks
    assert float(rows["brittle"]["broken_fraction_end"]) > 0.0
    # strength: no cohesion left is weaker than unbreakable bonds
    assert float(rows["delta_tiny"]["peak_stress_Pa"]) < float(rows["delta_huge"]["peak_stress_Pa"])

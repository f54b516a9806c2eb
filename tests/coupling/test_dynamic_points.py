"""steps.csv's dynamic_points: the Gauss points whose committed REV call was loaded in the
dynamic regime (issue 35, item 2), and a resume of a folder written before the column."""
import csv
from pathlib import Path

import numpy as np
import pytest

from coupling.driver import load_case, run_case
from coupling.material import RevPoints

from rev_cases import tiny_case


def test_rev_points_flag_calls_above_ten_times_the_inertial_bound():
    points = RevPoints(farm=None, n_points=5, inertial_number=1e-3)
    reached = np.array([1e-3, 9.9e-3, 1.01e-2, 1.3, np.nan])
    assert points.flagged_points({"inertial_number": reached}) == 2
    assert RevPoints(None, 5, inertial_number=1e-4).flagged_points(
        {"inertial_number": reached}) == 3  # 1e-3 is not above 1e-3


def _steps(folder):
    return list(csv.DictReader(open(folder / "steps.csv")))


def test_capped_calls_are_counted_and_quasi_static_ones_are_not(tmp_path):
    """The tiny REV case as it is: no call leaves the quasi-static regime (0 on every
    step). With max_load_steps = 20, far below the ~400 steps an increment of 1e-3 needs
    at 20 MPa, and capped_load = "relax": every call is loaded 10-30x too fast and
    relaxed, and every one of the 8 Gauss points is counted on every step (with
    "refuse" the same case's first step is refused: LOAD_STEP_CAP)."""
    base = tiny_case(tangent="condensed", strain=-0.002)
    case = tmp_path / "quasi.toml"
    case.write_text(base)
    run_case(load_case(case), tmp_path / "quasi")
    rows = _steps(tmp_path / "quasi")
    assert [int(r["dynamic_points"]) for r in rows] == [0] * len(rows)
    capped = base.replace('tangent = "condensed"', 'tangent = "condensed"\n'
                          'capped_load = "relax"\nmax_load_steps = 20')
    case = tmp_path / "capped.toml"
    case.write_text(capped)
    run_case(load_case(case), tmp_path / "capped")
    rows = _steps(tmp_path / "capped")
    assert rows[0]["dynamic_points"] == "0"  # step 0 is the prepared state: no call
    assert len(rows) > 1 and all(int(r["dynamic_points"]) == 8 for r in rows[1:]), rows


def test_a_folder_written_before_the_column_resumes_with_its_own_columns(tmp_path,
                                                                        monkeypatch):
    """A run folder of an fe2dem that did not record dynamic_points (steps.csv without
    the column), killed after its step-6 checkpoint, resumes: the rows appended keep the
    file's columns, and the finished file equals the uninterrupted run's but for that
    column and the wall times."""
    import fem.records
    from coupling.cli import main
    softening = Path(__file__).resolve().parents[2] / "cases" / "biaxial_softening.toml"
    assert main(["run", str(softening), "--out", str(tmp_path / "ref"), "--quiet"]) == 0
    older = tuple(c for c in fem.records.STEP_COLUMNS if c != "dynamic_points")
    with monkeypatch.context() as m:
        m.setattr(fem.records, "STEP_COLUMNS", older)
        assert main(["run", str(softening), "--out", str(tmp_path / "run"),
                     "--checkpoint-every", "3", "--quiet"]) == 0
    out = tmp_path / "run"
    (out / "summary.json").unlink()  # killed after its last checkpoint (step 6)
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    header = next(csv.reader(open(out / "steps.csv")))
    assert tuple(header) == older
    ref = _steps(tmp_path / "ref")
    got = _steps(out)
    assert len(got) == len(ref) > 7
    drop = ("wall_time", "dynamic_points")
    assert [{k: v for k, v in r.items() if k not in drop} for r in got] == \
        [{k: v for k, v in r.items() if k not in drop} for r in ref]


def test_a_checkpoint_of_a_case_without_a_later_key_resumes_under_its_default(tmp_path):
    """A checkpoint's case written before material.capped_load existed lacks the key;
    case.toml, resolved again on a resume, has its default ("refuse", the earlier
    behaviour): the same case. A case.toml that sets another value is still refused."""
    import copy
    import tomllib

    from coupling.case import resolve_case
    from coupling.resume import check_resumed_case
    case = resolve_case(tomllib.loads(tiny_case()))
    ran = copy.deepcopy(case)
    del ran["material"]["capped_load"]
    manifest = {"case": ran, "step": 4}
    check_resumed_case(tmp_path, manifest, case)   # no error
    relaxed = copy.deepcopy(case)
    relaxed["material"]["capped_load"] = "relax"
    with pytest.raises(ValueError, match="material.capped_load"):
        check_resumed_case(tmp_path, manifest, relaxed)

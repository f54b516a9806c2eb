"""The [regularization] table of a case (coupling.case) and its run (coupling.driver)."""
import csv
import json
import subprocess
import sys
import tomllib

import pytest

from coupling import driver
from coupling.case import dump_toml, load_case, resolve_case


def raw_case(element="Q2", platens="smooth", regularization=None, kind="softening"):
    raw = {"name": "sg", "mesh": {"element": element, "width": 0.05, "height": 0.1, "nx": 1,
                                  "ny": 2},
           "material": {"kind": kind, "young_modulus": 1e9, "poisson_ratio": 0.25,
                        "kappa0": 1e-3, "kappa_f": 3e-3},
           "loading": {"confining_pressure": 1e6, "platens": platens,
                       "axial_strain": [-4e-3]},
           "steps": {"initial_increment": 1e-3, "min_increment": 1e-6,
                     "max_increment": 1e-3},
           "newton": {"rtol": 1e-10}, "output": {"xdmf": True, "figures": False}}
    if kind == "elastic":
        raw["material"] = {"kind": "elastic", "young_modulus": 1e9, "poisson_ratio": 0.25}
    if regularization is not None:
        raw["regularization"] = regularization
    return raw


SG = {"kind": "second_gradient", "modulus": 50.0}


@pytest.mark.parametrize("table, message", [
    ({"kind": "second_gradient"}, "missing key 'regularization.modulus'"),
    ({"modulus": 1.0}, "missing key 'regularization.kind'"),
    ({**SG, "kind": "gradient"}, r"'regularization.kind' = 'gradient' is not one of "
                                 r"\['second_gradient'\]"),
    ({**SG, "modulus": 0.0}, r"'regularization.modulus' = 0.0 is out of range: valid is "
                             r"\(0, 1e\+15\] N"),
    ({**SG, "modulus": -3.0}, r"'regularization.modulus' = -3.0 is out of range"),
    ({**SG, "modulus": float("inf")}, r"'regularization.modulus' = inf is out of range"),
    ({**SG, "modulus": float("nan")}, r"'regularization.modulus' = nan is not a number"),
    ({**SG, "modulus": True}, r"'regularization.modulus' must be a number"),
    ({**SG, "modulus": "1"}, r"'regularization.modulus' must be a number"),
    ({**SG, "penalty": 0.0}, r"'regularization.penalty' = 0.0 is out of range: valid is "
                             r"\(0, 1e\+13\] Pa"),
    ({**SG, "lenght": 1.0}, r"unknown key 'regularization.lenght'"),
    ("second_gradient", r"'regularization' must be a table"),
])
def test_a_bad_regularization_table_is_one_error_naming_the_key(table, message):
    with pytest.raises(ValueError, match=message):
        resolve_case(raw_case(regularization=table))


def test_the_regularization_needs_a_quadratic_element_and_a_penalty_for_revs():
    with pytest.raises(ValueError, match=r"'mesh.element' = 'Q1', valid is 'Q2' or 'T6'"):
        resolve_case(raw_case(element="Q1", regularization=SG))
    raw = raw_case(regularization=SG)
    raw["material"] = {"kind": "rev", "particles": 40}
    with pytest.raises(ValueError, match=r"missing key 'regularization.penalty' \[Pa\]"):
        resolve_case(raw)
    raw["regularization"] = {**SG, "penalty": 2e9}
    assert resolve_case(raw)["regularization"] == {**SG, "penalty": 2e9}


def test_absent_is_off_and_the_penalty_is_written_out():
    assert "regularization" not in resolve_case(raw_case())
    case = resolve_case(raw_case(element="T6", regularization=SG))
    assert case["regularization"] == {"kind": "second_gradient", "modulus": 50.0,
                                      "penalty": pytest.approx(1.2e9)}  # λ + 2μ
    assert resolve_case(tomllib.loads(dump_toml(case))) == case


def _reactions(folder):
    with open(folder / "steps.csv") as f:
        return [float(r["top_reaction"]) for r in csv.DictReader(f)]


def test_fe2dem_runs_a_regularized_case(tmp_path):
    """Smooth platens keep the specimen homogeneous (through the peak of the softening law):
    the regularised run (more DOFs: v and λ) has the classical reactions to round-off; on
    rough platens the field is not homogeneous and the second gradient stiffens it."""
    path = tmp_path / "sg.toml"
    path.write_text(dump_toml(resolve_case(raw_case(regularization=SG))))
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "coupling.cli", "run", str(path), "--out",
                           str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["n_gauss_points"] == 18
    assert summary["n_dofs"] == 2 * 3 * 5 + 4 * 2 * 3 + 4 * 2  # u (Q2), v (Q1), λ (P0)
    from coupling.sizes import case_size
    assert case_size(load_case(out / "case.toml"))["n_dofs"] == summary["n_dofs"]
    assert load_case(out / "case.toml")["regularization"]["modulus"] == 50.0
    assert (out / "fields.xdmf").exists()
    driver.run_case(resolve_case(raw_case()), tmp_path / "classical")
    classical = _reactions(tmp_path / "classical")
    regular = _reactions(out)
    assert min(classical) < 0 and len(regular) == len(classical)
    for a, b in zip(regular, classical):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-6)
    rough = {}
    for name, reg in (("rough", SG), ("rough_classical", None)):
        driver.run_case(resolve_case(raw_case(platens="rough", regularization=reg,
                                              kind="elastic")), tmp_path / name)
        rough[name] = _reactions(tmp_path / name)[-1]
    assert rough["rough"] < rough["rough_classical"] < 0  # stiffer in compression


def _rows(folder):
    with open(folder / "steps.csv") as f:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(f)]


def test_a_regularized_run_resumes_bit_for_bit(tmp_path, monkeypatch):
    """Rough platens (v and λ nonzero): a run stopped after step 3 and resumed from its
    step-2 checkpoint (the extended displacement (u, v̂, λ̂) and the classical material's
    state) writes the uninterrupted run's step records."""
    import fem

    case = resolve_case(raw_case(platens="rough", regularization=SG))
    ref, out = tmp_path / "ref", tmp_path / "run"
    driver.run_case(case, ref)

    class StopAt:
        def on_commit(self, ctrl):
            return "stop" if ctrl["step"] == 3 else None

    real = fem.run_steps
    monkeypatch.setattr(fem, "run_steps", lambda p, m, prog, st, nw, obs, **kw:
                        real(p, m, prog, st, nw, list(obs) + [StopAt()], **kw))
    assert driver.run_case(case, out, checkpoint_every=2).interrupted
    monkeypatch.setattr(fem, "run_steps", real)
    assert driver.run_case(case, out, resume=True).completed
    assert _rows(out) == _rows(ref) and len(_rows(ref)) == 5


def _band_case_tiny(regularization=None):
    """cases/biaxial_band.toml (its REVs, σ3 and certified solver) shrunk to one T6 cell
    (6 REVs of 40 spheres, one packing: every Gauss point the same REV), smooth platens,
    to −1.6 %: past the peak of these REVs (about −1 %)."""
    import tomllib
    from pathlib import Path
    raw = tomllib.loads((Path(__file__).parents[2] / "cases" / "biaxial_band.toml")
                        .read_text(encoding="utf-8"))
    raw["name"] = "sg_rev"
    raw["mesh"].update(element="T6", nx=1, ny=1)
    raw["material"].update(particles=40, realizations=1, seed=5, assignment="cyclic")
    raw["loading"].update(axial_strain=[-0.016], platens="smooth")
    raw["output"] = {"xdmf": False, "figures": False}
    if regularization is not None:
        raw["regularization"] = regularization
    return resolve_case(raw)


def test_a_regularized_rev_run_goes_through_its_peak_as_the_classical_one(tmp_path):
    """The second gradient on REVs, through the peak: with smooth platens and one packing
    the field stays homogeneous (v = ∇u, λ = 0), so the regularised run must give the
    classical reactions to within the solver's tolerance (50 kPa on a ~260 MPa axial
    stress: 2e-4) at every load both runs visit — a mis-wired pseudo point, a DOF of the
    REV farm off by one or a second-gradient stiffness leaking into a homogeneous field
    breaks it."""
    reg = {"kind": "second_gradient", "modulus": 2.0e5, "penalty": 3.0e10}
    runs = {}
    for name, table in (("classical", None), ("regularized", reg)):
        result = driver.run_case(_band_case_tiny(table), tmp_path / name)
        assert result.completed
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["n_gauss_points"] == 6 and summary["accepted_steps"] == 0
        # (−axial strain [-], −top reaction [N/m]) per step, both > 0 in compression
        runs[name] = [(round(-float(r["load"]), 9), -float(r["top_reaction"]))
                      for r in _rows(tmp_path / name)]
    classical, regular = runs["classical"], runs["regularized"]
    q = dict(classical)
    peak = max(q, key=q.get)
    assert min(v for e, v in classical if e > peak) < 0.8 * q[peak]  # it is past its peak
    # an REV's answer depends on its strain path: compare while the two runs took the same
    # increments (their step controllers may part once their iteration counts differ)
    same = 0
    while same < min(len(classical), len(regular)) and \
            classical[same][0] == regular[same][0]:
        same += 1
    assert same >= 6 and classical[same - 1][0] > peak
    for (e, a), (_, b) in zip(classical[:same], regular[:same]):
        assert b == pytest.approx(a, rel=1e-3)


def test_the_patch_test_holds_on_a_jittered_t6_mesh_with_the_second_gradient(tmp_path):
    """Smooth platens, linear elasticity: the homogeneous answer (reaction (−σ3 + E/(1 − ν²)
    ε) × width) on the jittered triangle mesh with the second gradient switched on: the
    mixed problem assembles and solves on irregular triangles and adds no double stress
    to a homogeneous field. It cannot see a wrong v numbering (a constant v fits any; a
    mutation that gives each element another's v DOFs passes): the strip's closed-form
    width (cases/mesh_study.py, its tests) is the oracle for that."""
    raw = raw_case(element="T6", kind="elastic", regularization={**SG, "modulus": 5e3})
    raw["mesh"].update(nx=3, ny=4, layout="jittered", mesh_seed=7)
    driver.run_case(resolve_case(raw), tmp_path / "run")
    rows = _rows(tmp_path / "run")
    s3, E, nu, W = 1e6, 1e9, 0.25, 0.05
    assert len(rows) == 5
    for r in rows[1:]:
        eps = float(r["axial_strain"])
        assert float(r["top_reaction"]) == pytest.approx((-s3 + E / (1 - nu**2) * eps) * W,
                                                         rel=1e-9)

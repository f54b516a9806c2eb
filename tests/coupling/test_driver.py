"""The case driver and ``fe2dem run``: validation, outputs, the default case, material kinds."""
import csv
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupling import driver
from coupling.case import default_case, default_case_text, load_case, resolve_case
from coupling.material_kinds import MATERIAL_KINDS

CASES = Path(__file__).resolve().parents[2] / "cases"


def elastic_raw():
    return tomllib.loads((CASES / "biaxial_elastic.toml").read_text())


@pytest.mark.parametrize("edit, message", [
    (lambda c: c["mesh"].update(nxx=3), "mesh.nxx"),
    (lambda c: c.update(meshes={}), "meshes"),
    (lambda c: c["material"].update(young_modulos=1.0), "material.young_modulos"),
    (lambda c: c["material"].update(kind="granite"), "material.kind"),
    (lambda c: c["mesh"].update(nx=2.5), "mesh.nx"),
    (lambda c: c["loading"].pop("confining_pressure"), "loading.confining_pressure"),
    (lambda c: c["loading"].update(axial_strain=[]), "loading.axial_strain"),
    (lambda c: c["newton"].update(rtol="small") if "newton" in c else c.update(newton={"rtol": "small"}), "newton.rtol"),
    (lambda c: c["steps"].update(cut_factor=2.0), "cut_factor"),
    (lambda c: c["mesh"].update(width=-1.0), "width"),
    (lambda c: c["material"].update(poisson_ratio=0.7), "poisson_ratio"),
])
def test_malformed_case_is_refused_naming_the_key(edit, message, tmp_path):
    raw = elastic_raw()
    edit(raw)
    with pytest.raises(ValueError, match=message):
        driver.build(resolve_case(raw))
    assert not any(tmp_path.iterdir())


def test_cli_reports_a_malformed_file_and_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((CASES / "biaxial_elastic.toml").read_text().replace("nx = 4", "nxx = 4"))
    assert driver.main(["run", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "mesh.nxx" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_elastic_case_runs_and_writes_everything(tmp_path):
    out = tmp_path / "run"
    assert driver.main(["run", str(CASES / "biaxial_elastic.toml"), "--out", str(out), "--quiet"]) == 0
    for name in ("case.toml", "steps.csv", "newton.csv", "attempts.csv", "fields.xdmf",
                 "fields.h5", "reaction.png", "iterations.png", "summary.json"):
        assert (out / name).is_file(), name
    case = load_case(CASES / "biaxial_elastic.toml")
    assert load_case(out / "case.toml") == case  # the resolved case round-trips
    with open(out / "steps.csv") as f:
        rows = list(csv.DictReader(f))
    m, s3 = case["material"], case["loading"]["confining_pressure"]
    E, nu, W = m["young_modulus"], m["poisson_ratio"], case["mesh"]["width"]
    for row in rows:
        eps = float(row["axial_strain"])
        assert float(row["top_reaction"]) == pytest.approx((-s3 + E / (1 - nu**2) * eps) * W, rel=1e-12)
    assert float(rows[-1]["axial_strain"]) == pytest.approx(case["loading"]["axial_strain"][-1])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["n_gauss_points"] == 4 * 8 * 4


def test_existing_output_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    args = ["run", str(CASES / "biaxial_elastic.toml"), "--out", str(out), "--quiet"]
    assert driver.main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert not (out / "steps.csv").exists()
    assert driver.main(args + ["--force"]) == 0
    assert (out / "steps.csv").exists() and (out / "keep.txt").read_text() == "precious"


def test_softening_example_softens(tmp_path):
    out = tmp_path / "softening"
    assert driver.main(["run", str(CASES / "biaxial_softening.toml"), "--out", str(out),
                        "--quiet"]) == 0
    with open(out / "steps.csv") as f:
        reaction = np.array([float(r["top_reaction"]) for r in csv.DictReader(f)])
    peak = reaction.argmin()  # compression negative
    assert 0 < peak < len(reaction) - 1 and reaction[-1] > reaction[peak] * 0.95


def test_default_case_is_the_rev_biaxial_file():
    assert default_case_text() == (CASES / "biaxial_rev.toml").read_text(encoding="utf-8")
    case = default_case()
    assert case == load_case(CASES / "biaxial_rev.toml")
    assert case["material"]["kind"] == "rev"
    assert case["loading"]["platens"] == "rough"


def test_the_installed_package_finds_the_default_case_from_any_directory(tmp_path):
    # the package data of the (editable) install, not this checkout's working directory
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    probe = "from coupling.case import default_case; print(default_case()['name'])"
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env,
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == "biaxial_rev"


def test_fe2dem_run_without_a_case_runs_the_default(tmp_path, monkeypatch):
    ran = {}

    class Done:
        completed, interrupted, message = True, "", "completed"

    def fake_run_case(case, out, **kwargs):
        ran.update(case=case, out=out)
        return Done()

    monkeypatch.setattr(driver, "run_case", fake_run_case)
    assert driver.main(["run", "--out", str(tmp_path / "d"), "--quiet"]) == 0
    assert ran["case"] == default_case() and ran["out"] == tmp_path / "d"


def test_builtin_material_kinds_are_fixed():
    assert set(MATERIAL_KINDS) == {"elastic", "softening", "rev"}
    with pytest.raises(TypeError):
        MATERIAL_KINDS["test_kind"] = MATERIAL_KINDS["elastic"]


def test_an_extra_material_kind_gets_the_gauss_points(tmp_path):
    seen = {}

    def factory(params, ctx):
        seen.update(n=ctx.n_points, ids=ctx.gauss_point_ids, xy=ctx.coordinates, s0=ctx.initial_stress)
        return MATERIAL_KINDS["elastic"](params, ctx)

    raw = elastic_raw()
    raw["material"]["kind"] = "test_kind"
    with pytest.raises(ValueError, match="material.kind"):
        resolve_case(raw)  # not a built-in kind, and none passed
    with pytest.raises(ValueError, match="'elastic' is a built-in kind"):
        resolve_case(elastic_raw(), extra_materials={"elastic": factory})
    extra = {"test_kind": factory}
    result = driver.run_case(resolve_case(raw, extra), tmp_path / "r", extra_materials=extra)
    assert result.completed
    assert "test_kind" not in MATERIAL_KINDS
    assert seen["n"] == 4 * 8 * 4 and np.array_equal(seen["ids"], np.arange(seen["n"]))
    assert seen["xy"].shape == (seen["n"], 2) and 0 < seen["xy"][:, 0].min() < seen["xy"][:, 0].max() < 0.05
    np.testing.assert_array_equal(seen["s0"], [-20e6, -20e6, 0.0])


def test_fe2dem_cli_dispatches_run(tmp_path):
    cli = pytest.importorskip("coupling.cli")
    try:
        parser = cli.build_parser()
    except ImportError as exc:  # rev's sub-command not importable yet
        pytest.skip(f"fe2dem CLI needs rev.cli: {exc}")
    args = parser.parse_args(["run", str(CASES / "biaxial_elastic.toml"), "--out", str(tmp_path / "c")])
    assert args.func is driver.run_command
    assert cli.main(["run", str(CASES / "biaxial_elastic.toml"), "--out", str(tmp_path / "c"), "--quiet"]) == 0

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

from coupling import cli, driver, launch
from coupling.case import default_case, default_case_text, dump_toml, load_case, resolve_case
from coupling.material_kinds import MATERIAL_KINDS
from coupling.progress import Progress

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
    (lambda c: c.setdefault("newton", {}).update(tangent_every=-1),
     r"'newton.tangent_every' = -1 is out of range: valid is \[0, 10000\]"),
    (lambda c: c.setdefault("newton", {}).update(tangent_every=2.5),
     "'newton.tangent_every' must be an integer"),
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
    assert cli.main(["run", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "mesh.nxx" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_elastic_case_runs_and_writes_everything(tmp_path):
    out = tmp_path / "run"
    assert cli.main(["run", str(CASES / "biaxial_elastic.toml"), "--out", str(out), "--quiet"]) == 0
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
    assert cli.main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert not (out / "steps.csv").exists()
    # not a run folder fe2dem made: --force is refused too (issue 36, item 2)
    assert cli.main(args + ["--force"]) == 2
    assert "not a run folder fe2dem made" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    # a run folder of fe2dem's with a user's file in it: --force keeps that file
    (out / "keep.txt").unlink()
    assert cli.main(args) == 0
    (out / "keep.txt").write_text("precious")
    assert cli.main(args + ["--force"]) == 0
    assert (out / "steps.csv").exists() and (out / "keep.txt").read_text() == "precious"


def test_softening_example_softens(tmp_path):
    out = tmp_path / "softening"
    assert cli.main(["run", str(CASES / "biaxial_softening.toml"), "--out", str(out),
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
        steps = [{"step": 0, "reason": "CONVERGED_ATOL"}]

    def fake_run_case(case, out, **kwargs):
        ran.update(case=case, out=out)
        return Done()

    monkeypatch.setattr(driver, "run_case", fake_run_case)
    assert cli.main(["run", "--out", str(tmp_path / "d"), "--quiet"]) == 0
    assert ran["case"] == default_case() and ran["out"] == tmp_path / "d"


def test_builtin_material_kinds_are_fixed():
    assert set(MATERIAL_KINDS) == {"elastic", "softening", "staircase", "rev"}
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


# --- the output folder: --force, refusals, finished runs ---------------------------------

def snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def softening_case(**output):
    raw = tomllib.loads((CASES / "biaxial_softening.toml").read_text())
    raw["output"] = {"xdmf": True, "figures": False, **output}
    return resolve_case(raw)


def test_force_keeps_the_previous_run_aside_until_the_first_checkpoint(tmp_path, monkeypatch):
    case = softening_case()
    out = tmp_path / "run"
    driver.run_case(case, out, checkpoint_every=2)
    (out / "keep.txt").write_text("not a run file")
    old_manifest = (out / "checkpoint" / "manifest.json").read_bytes()
    seen = []
    real = driver.discard

    def discard(aside, stream=None):
        if aside is not None and aside.exists():  # what the new run sets aside, when
            seen.append((aside.name, (aside / "checkpoint" / "manifest.json").read_bytes(),
                         json.loads((out / "checkpoint" / "manifest.json").read_text())["step"]))
        real(aside, stream)

    monkeypatch.setattr(driver, "discard", discard)
    driver.run_case(case, out, force=True, checkpoint_every=2)
    # the old run survived until the new one's step-0 checkpoint, then went
    assert seen == [(".previous-1", old_manifest, 0)]
    assert not list(out.glob(".previous-*"))
    assert (out / "keep.txt").read_text() == "not a run file"


def test_force_puts_the_previous_run_back_when_the_new_one_fails_early(tmp_path, monkeypatch):
    case = softening_case()
    out = tmp_path / "run"
    driver.run_case(case, out, checkpoint_every=2)
    (out / "keep.txt").write_text("not a run file")
    before = snapshot(out)
    import fem

    def boom(*args, **kwargs):
        raise RuntimeError("the new run failed before its first checkpoint")

    monkeypatch.setattr(fem, "run_steps", boom)
    with pytest.raises(RuntimeError, match="before its first checkpoint"):
        driver.run_case(case, out, force=True, checkpoint_every=2)
    assert snapshot(out) == before


def test_force_that_cannot_move_the_previous_run_changes_nothing(tmp_path, monkeypatch):
    case = softening_case()
    out = tmp_path / "run"
    driver.run_case(case, out, checkpoint_every=2)
    before = snapshot(out)
    real, calls = os.rename, {"n": 0}

    def rename(src, dst):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(30, "Read-only file system")
        real(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    with pytest.raises(ValueError, match="cannot move the previous run .*nothing was changed"):
        driver.run_case(case, out, force=True, checkpoint_every=2)
    monkeypatch.setattr(os, "rename", real)
    assert snapshot(out) == before


def test_a_case_refused_while_building_leaves_no_folder(tmp_path, capsys):
    raw = elastic_raw()
    raw["material"]["young_modulos"] = 1.0  # caught by the material factory, in build()
    bad = tmp_path / "bad.toml"
    bad.write_text(dump_toml(raw))
    assert cli.main(["run", str(bad), "--out", str(tmp_path / "a" / "b" / "out")]) == 2
    assert "material.young_modulos" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()


def test_rev_runs_announce_the_preparation_and_a_failed_one_leaves_no_folder(
        tmp_path, monkeypatch, capsys):
    import io
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from rev_cases import tiny_case
    case = resolve_case(tomllib.loads(tiny_case()))

    def no_packing(case, extra_materials=None):  # as a packing that cannot balance
        raise ValueError("[material] the REVs cannot be prepared (test)")

    monkeypatch.setattr(driver, "build", no_packing)
    stream = io.StringIO()
    with pytest.raises(ValueError, match="cannot be prepared"):
        driver.run_case(case, tmp_path / "new" / "out", progress=stream)
    from rev.jit_cache import COMPILING
    lines = [l for l in stream.getvalue().splitlines() if l != COMPILING]  # a fresh cache
    assert len(lines) == 1 and lines[0].startswith("preparing 8 REVs (3 packing(s) of 40 spheres")
    assert not (tmp_path / "new").exists()


def test_resuming_a_finished_run_says_so_and_changes_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["run", str(CASES / "biaxial_elastic.toml"), "--out", str(out),
                        "--quiet"]) == 0
    capsys.readouterr()
    before = snapshot(out)
    assert cli.main(["run", "--resume", str(out)]) == 0
    assert "has finished" in capsys.readouterr().out
    assert snapshot(out) == before


def test_the_written_case_holds_every_parameter_and_reruns_the_same(tmp_path):
    from rev.point import RevParams
    rev = load_case(CASES / "biaxial_rev.toml")
    assert set(rev["material"]) == {"kind"} | set(RevParams().to_dict())  # REV defaults too
    assert RevParams.from_dict({k: v for k, v in rev["material"].items() if k != "kind"})
    text = dump_toml(rev)
    assert resolve_case(tomllib.loads(text)) == rev and "relax_max_steps = 20000" in text
    first, again = tmp_path / "first", tmp_path / "again"
    assert cli.main(["run", str(CASES / "biaxial_softening.toml"), "--out", str(first),
                        "--quiet"]) == 0
    assert "residual_stiffness = 0.001" in (first / "case.toml").read_text()
    assert cli.main(["run", str(first / "case.toml"), "--out", str(again), "--quiet"]) == 0
    assert (again / "case.toml").read_text() == (first / "case.toml").read_text()
    drop = lambda p: [{k: v for k, v in r.items() if k != "wall_time"}
                      for r in csv.DictReader(open(p))]
    assert drop(again / "steps.csv") == drop(first / "steps.csv")


def test_progress_lines_give_target_percentage_and_eta(tmp_path, capsys):
    assert cli.main(["run", str(CASES / "biaxial_softening.toml"), "--out",
                        str(tmp_path / "run")]) == 0
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("step")]
    assert len(lines) >= 3
    assert all("target -0.01" in l and "%" in l and "ETA" in l for l in lines)
    assert lines[-1].split("target -0.01")[1].split("%")[0].strip() == "100.0"


def test_an_mpi_launcher_that_does_not_match_mpi4py_is_explained(monkeypatch):
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "2")  # Open MPI's mpiexec, MPICH's mpi4py
    monkeypatch.delenv("FE2DEM_MPI_CHECK", raising=False)
    try:
        from mpi4py import _mpiabi
        library = _mpiabi._get_mpiabi()
    except Exception:
        pytest.skip("mpi4py cannot say which MPI it uses")
    if library != "mpich":
        pytest.skip(f"mpi4py uses {library}")
    with pytest.raises(ValueError, match=r"openmpi mpiexec .* mpi4py uses mpich.*bin/mpiexec"):
        launch.mpi_world()
    # a launcher whose ranks all come up as singletons: N copies of one run, refused
    monkeypatch.setenv("FE2DEM_MPI_CHECK", "0")
    import coupling.farm
    monkeypatch.setattr(coupling.farm, "world", lambda: None)
    with pytest.raises(ValueError, match=r"launched as 2 ranks .* MPI sees one process.*mpich"):
        launch.mpi_world()


def test_every_shipped_case_round_trips_through_its_resolved_toml():
    """What a run writes as case.toml (every default resolved, inf included) must be a
    case the validation accepts again (a study re-reads it)."""
    for path in sorted(CASES.glob("*.toml")) + sorted((CASES / "regression").glob("*.toml")):
        case = load_case(path)
        assert resolve_case(tomllib.loads(dump_toml(case))) == case, path


def test_progress_shows_cut_attempts_as_they_happen_and_follows_newton_on_a_tty(tmp_path, capsys):
    """A log gets one plain line per refused attempt (the strict staircase is cut at its
    first jump, then stops); a terminal also gets the live Newton iteration and residual."""
    import io
    text = (CASES / "biaxial_staircase.toml").read_text().replace('strategy = "floor"',
                                                                  'strategy = "strict"')
    case = tmp_path / "strict.toml"
    case.write_text(text)
    assert cli.main(["run", str(case), "--out", str(tmp_path / "run")]) == 1
    out = capsys.readouterr().out
    refused = [l for l in out.splitlines() if " refused: " in l]
    attempts = list(csv.DictReader(open(tmp_path / "run" / "attempts.csv")))
    assert len(refused) == sum(a["committed"] == "False" for a in attempts) > 0
    assert all("cutting" in l and "iterations at increment" in l for l in refused)
    assert " in the step" not in out  # not a terminal: no live lines in the log
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    steps = list(csv.DictReader(open(tmp_path / "run" / "steps.csv")))[1:]
    assert summary["verdict"] == {"run": "stopped", "steps": len(steps),
                                  "converged": len(steps), "certified": 0, "accepted": 0}
    assert summary["last_step_reason"] == attempts[-1]["reason"] != steps[-1]["reason"]
    assert "reason" not in summary  # the refused step's reason, named as such

    class Tty(io.StringIO):
        def isatty(self):
            return True
    tty = Tty()
    progress = Progress(tty)
    progress.on_iteration({"step": 3, "attempt": 2, "load": -1e-3, "iteration": 4,
                           "relative_residual": 1.5e-3, "stress_residual": 2.5e4})
    progress.on_attempt({"step": 3, "attempt": 2, "committed": False, "reason": "DIVERGED_MAX_IT",
                         "iterations": 15, "increment": 5e-5})
    progress.close()
    shown = tty.getvalue()
    assert "step 3 attempt 2 it 4: residual 2.5e+04 Pa" in shown  # the live line
    assert "attempt 2 refused: DIVERGED_MAX_IT after 15 iterations at increment 5e-05" in shown

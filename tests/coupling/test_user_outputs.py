"""What a user reads in a run folder, checked against the run's own records: the figure
captions and marks (iterations.png, reaction.png, residuals.png, compare's), summary.json's
verdict, and the stress in fields.xdmf read back as a tensor (meshio)."""
import csv
import json
import os
import shutil
import stat
import tomllib
from pathlib import Path

import meshio
import numpy as np
import pytest
from matplotlib.figure import Figure

from coupling import cli, driver
from coupling.figures import COMMITTED_WORDS, iterations_figure
from coupling.run_records import read_run

CASES = Path(__file__).resolve().parents[2] / "cases"


@pytest.fixture(scope="module")
def floor_run(tmp_path_factory):
    """The staircase specimen under the floor strategy (steps accepted at a measured
    floor between converged ones), with fields and figures: (folder, {figure: Figure})."""
    root = tmp_path_factory.mktemp("floor")
    text = (CASES / "biaxial_staircase.toml").read_text()
    text = text.replace("xdmf = false", "xdmf = true").replace("figures = false",
                                                                "figures = true")
    case = root / "stair.toml"
    case.write_text(text)
    saved = {}
    real = Figure.savefig

    def spy(self, fname, *args, **kwargs):
        saved[Path(fname).name] = self
        return real(self, fname, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Figure, "savefig", spy)
        assert cli.main(["run", str(case), "--out", str(root / "run"), "--quiet"]) == 0
    return root / "run", saved


def rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_iterations_caption_names_how_each_step_was_committed(floor_run, tmp_path):
    folder, saved = floor_run
    steps = rows(folder / "steps.csv")[1:]
    floor = [r for r in steps if r["reason"] == "ACCEPTED_AT_FLOOR"]
    converged = [r for r in steps if r["reason"].startswith("CONVERGED")]
    assert floor and converged and len(floor) + len(converged) == len(steps)
    ax = saved["iterations.png"].axes[0]
    title = ax.get_title()
    assert f"{len(converged)} of {len(steps)} steps converged" in title
    worst = max(float(r["relative_residual"]) for r in floor)
    stress = max(float(r["stress_residual"]) for r in floor)
    assert f"{len(floor)} accepted at a measured residual floor, not converged:\nlargest " \
           f"relative residual {worst:.2e}, {stress:.3g} Pa" in title
    assert "below rtol" not in title and "certified" not in title
    # orange bars: exactly the steps accepted without converging
    committed = ax.containers[0]
    orange = [int(round(b.get_x() + b.get_width() / 2)) for b in committed
              if b.get_facecolor()[:3] == (1.0, 0.4980392156862745, 0.054901960784313725)]
    assert orange == [int(r["step"]) for r in floor]
    assert all(float(t).is_integer() for t in ax.get_xticks())  # integer step ticks
    # a step certified instead: counted and named apart, from the records alone
    other = tmp_path / "certified"
    shutil.copytree(folder, other)
    text = (other / "steps.csv").read_text().replace("ACCEPTED_AT_FLOOR", "ACCEPTED_CERTIFIED", 1)
    (other / "steps.csv").write_text(text)
    title = iterations_figure([read_run(other)]).axes[0].get_title()
    assert f"\n1 {COMMITTED_WORDS['ACCEPTED_CERTIFIED']}, not converged" in title
    assert f"\n{len(floor) - 1} accepted at a measured residual floor" in title


def test_reaction_marks_the_peak_and_residuals_draw_tolerance_cap_and_steps(floor_run):
    folder, saved = floor_run
    assert {"reaction.png", "iterations.png", "residuals.png"} <= set(saved)
    steps = rows(folder / "steps.csv")
    reaction = np.array([-1e-6 * float(r["top_reaction"]) for r in steps])
    k = int(np.argmax(reaction))
    assert k < len(steps) - 1 and reaction[k + 1:].max() < reaction[k]  # a peak, passed
    ax = saved["reaction.png"].axes[0]
    stars = [line for line in ax.lines if line.get_marker() == "*"]
    assert len(stars) == 1
    assert stars[0].get_xdata()[0] == -100 * float(steps[k]["axial_strain"])
    assert stars[0].get_ydata()[0] == reaction[k]
    assert f"peak {reaction[k]:.4g} MN/m at {-100 * float(steps[k]['axial_strain']):.3g} %" \
        in ax.get_legend_handles_labels()[1]
    assert saved["reaction.png"].legends[0].get_texts()[0].get_fontsize() >= 8
    case = tomllib.loads((folder / "case.toml").read_text())
    ax = saved["residuals.png"].axes[0]
    labels = ax.get_legend_handles_labels()[1]
    assert f"rtol = {case['newton']['rtol']:.3g}" in labels
    assert f"accept_cap = {case['steps']['accept_cap']:.3g}" in labels
    levels = sorted(float(seg[0][1]) for c in ax.collections if c.get_label().startswith(
        ("rtol", "accept_cap")) for seg in c.get_segments())
    assert levels == sorted([case["newton"]["rtol"], case["steps"]["accept_cap"]])
    newton = rows(folder / "newton.csv")
    starts = [i for i, r in enumerate(newton) if i == 0 or r["step"] != newton[i - 1]["step"]]
    boundaries = [c for c in ax.collections if c.get_label() == "step boundaries"][0]
    assert [seg[0][0] for seg in boundaries.get_segments()] == starts
    assert len(starts) == len(steps) - 1
    rings = [line for line in ax.lines if line.get_marker() == "o"][0]
    accepted = [r for r in steps[1:] if r["reason"].startswith("ACCEPTED")]
    assert list(rings.get_ydata()) == [float(r["relative_residual"]) for r in accepted]


def test_compare_draws_integer_steps_and_accepted_apart(floor_run, tmp_path):
    """compare's iterations figure (two runs): each run's committed bars hatched exactly
    at its steps accepted without converging, named so in the legend."""
    folder, _ = floor_run
    twin = tmp_path / "twin"
    shutil.copytree(folder, twin)
    fig = iterations_figure([read_run(folder), read_run(twin)])
    ax = fig.axes[0]
    accepted = {int(r["step"]) for r in rows(folder / "steps.csv")[1:]
                if r["reason"].startswith("ACCEPTED")}
    for bars in ax.containers[:2]:  # one per run
        assert {i + 1 for i, b in enumerate(bars) if b.get_hatch()} == accepted
    assert all(float(t).is_integer() for t in ax.get_xticks())
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any(t.startswith("accepted, not converged") for t in texts)


def test_summary_gives_the_verdict_and_the_last_steps_reason(floor_run):
    folder, _ = floor_run
    summary = json.loads((folder / "summary.json").read_text())
    steps = rows(folder / "steps.csv")[1:]
    reasons = [r["reason"] for r in steps]
    assert list(summary)[:2] == ["name", "run_id"] and list(summary)[2] == "verdict"
    assert summary["verdict"] == {
        "run": "completed", "steps": len(steps),
        "converged": sum(r.startswith("CONVERGED") for r in reasons),
        "certified": reasons.count("ACCEPTED_CERTIFIED"),
        "accepted": sum(r.startswith("ACCEPTED") and r != "ACCEPTED_CERTIFIED"
                        for r in reasons)}
    assert summary["last_step_reason"] == reasons[-1] and "reason" not in summary


def test_the_stress_in_fields_xdmf_is_a_symmetric_tensor_that_balances_the_records(
        floor_run):
    """Read back with meshio: ``stress`` is a Tensor6 (xx, xy, xz, yy, yz, zz); at every
    converged step its area mean gives σxx = −σ3 (the lateral pressure) and σyy = the top
    reaction ÷ width (equilibrium: ∫σ dΩ = Σ x ⊗ f over the boundary), zz is the
    ``sigma_zz`` field, and the out-of-plane shears are 0."""
    folder, _ = floor_run
    case = tomllib.loads((folder / "case.toml").read_text())
    width, s3 = case["mesh"]["width"], case["loading"]["confining_pressure"]
    assert 'Name="stress" AttributeType="Tensor6"' in (folder / "fields.xdmf").read_text()
    steps = rows(folder / "steps.csv")
    with meshio.xdmf.TimeSeriesReader(folder / "fields.xdmf") as reader:
        points, cells = reader.read_points_cells()
        quads = cells[0].data
        x, y = points[quads, 0], points[quads, 1]
        area = 0.5 * np.abs(np.sum(x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y, axis=1))
        assert reader.num_steps == len(steps)
        checked = 0
        for k, record in enumerate(steps):
            t, _, cell_data = reader.read_data(k)
            assert t == float(record["time"])
            stress = cell_data["stress"][0]
            assert stress.shape == (len(quads), 6)
            tensor = stress[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
            assert np.array_equal(tensor, np.swapaxes(tensor, 1, 2))
            assert np.all(tensor[:, 0, 2] == 0) and np.all(tensor[:, 1, 2] == 0)
            np.testing.assert_array_equal(tensor[:, 2, 2], cell_data["sigma_zz"][0])
            if not record["reason"].startswith(("CONVERGED", "INITIAL")):
                continue
            mean = np.einsum("e,eij->ij", area, tensor) / area.sum()
            np.testing.assert_allclose(mean[0, 0], -s3, rtol=1e-9)
            np.testing.assert_allclose(mean[1, 1], float(record["top_reaction"]) / width,
                                       rtol=1e-9)
            checked += 1
    assert checked >= 10


# --- item 5 and 8: resume, help texts, early errors, file modes -------------------------

ELASTIC = (CASES / "biaxial_elastic.toml").read_text() + "\n[output]\nxdmf = true\nfigures = false\n"


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    try:
        yield 0o640  # the mode open() gives a new file under it
    finally:
        os.umask(old)


def modes(folder: Path) -> dict:
    return {str(p.relative_to(folder)): stat.S_IMODE(p.stat().st_mode)
            for p in folder.rglob("*") if p.is_file()}


def test_run_files_follow_the_umask_and_a_resume_says_where_it_resumes(tmp_path, capsys,
                                                                     umask_027):
    """Every file of a run (case.toml, summary.json and the checkpoints included, which
    are written under a temporary name) gets the mode open() gives under the user's
    umask; a resume names the step and folder it continues from."""
    case = tmp_path / "el.toml"
    case.write_text(ELASTIC)
    out = tmp_path / "run"
    assert cli.main(["run", str(case), "--out", str(out), "--checkpoint-every", "1",
                        "--quiet"]) == 0
    found = modes(out)
    assert {"case.toml", "summary.json", "steps.csv", "fields.h5"} <= set(found)
    assert any(name.startswith("checkpoint/") for name in found)
    assert set(found.values()) == {umask_027}, found
    (out / "summary.json").unlink()  # as if killed after its last checkpoint
    capsys.readouterr()
    assert cli.main(["run", "--resume", str(out)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    step = json.loads((out / "checkpoint" / "manifest.json").read_text())["step"]
    assert first.startswith(f"resuming from step {step} of {out}")


def test_rev_biaxial_outputs_follow_the_umask_and_curve_png_names_the_rev(
        tmp_path, monkeypatch, umask_027):
    """``fe2dem rev biaxial``'s three outputs (the DEM replaced by a stub: the files and
    the figure's title are what is checked), and its help: one default per option, none
    for the required --out."""
    from types import SimpleNamespace

    import sys

    import rev.loading  # noqa: F401 - the module, patched through sys.modules
    import rev.prepare  # noqa: F401 - the module (rev.prepare is also its function)
    from coupling.cli import build_parser
    from rev.loading import CURVE_COLUMNS

    n = 3
    table = {c: np.linspace(0.0, -0.01, n) if c.startswith("eps") else np.full(n, -2e7)
             for c in CURVE_COLUMNS}
    table["sig_zz"] = np.array([-2e7, -3e7, -2.5e7])
    table["step"], table["held_steps"] = np.arange(n), np.zeros(n, int)
    table["wall_time"] = 1.0
    monkeypatch.setattr(sys.modules["rev.prepare"], "prepare",
                        lambda *a, **k: SimpleNamespace(time_step=1e-9, step=0))
    monkeypatch.setattr(sys.modules["rev.loading"], "biaxial", lambda *a, **k: table)
    titles = []
    real = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: (
        titles.append(self._suptitle.get_text()), real(self, *a, **k))[1])
    out = tmp_path / "rev"
    assert cli.main(["rev", "biaxial", "--particles", "30", "--chi-star", "3", "--seed", "7",
                     "--out", str(out)]) == 0
    assert modes(out) == {name: umask_027 for name in ("curve.csv", "curve.png", "run.json")}
    assert titles == ["REV biaxial, σ3 = 20 MPa, 30 spheres, χ* = 3, δ0 = 2.5e-06 m, seed 7"]
    parser = build_parser()
    text = parser._subparsers._group_actions[0].choices["rev"]._subparsers._group_actions[
        0].choices["biaxial"].format_help()
    assert "(default: None)" not in text and "default: False" not in text
    flat = " ".join(text.split())
    assert "--out OUT output directory --force" in flat  # required: no default shown
    assert flat.count("default: 0.005") == 0 and flat.count("default 0.005") == 1
    compare = parser._subparsers._group_actions[0].choices["compare"].format_help()
    assert "strain [%]" in compare and "%%" not in compare


def test_a_typo_in_material_is_an_error_before_any_rev_is_announced(tmp_path, capsys):
    text = (CASES / "regression" / "tiny_chi3.toml").read_text()
    case = tmp_path / "typo.toml"
    case.write_text(text.replace("particles = 40", "particls = 40"))
    assert cli.main(["run", str(case), "--out", str(tmp_path / "run")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and not (tmp_path / "run").exists()
    assert captured.err.startswith("fe2dem: error: [material] unknown key "
                                   "'material.particls'") and captured.err.count("\n") == 1


def test_a_rev_run_compiles_its_kernels_first_and_says_so(tmp_path, monkeypatch, capsys):
    """fe2dem run warms the kernels up before it builds the REVs, with the case's REV
    parameters, and a numba compile there is said through a pipe in one line when it
    starts and one with its time when it ends, after "preparing 8 REVs" and before the
    REVs are made (a real numba compile of a fresh kernel stands in for the DEM kernels'
    minute; the REV material stubbed: nothing is prepared)."""
    import numba

    import rev.jit_cache as jit
    from coupling import progress

    seen = []

    def warm_up(particles, contact, bonds, dynamics=None, *, sigma0, rev_params=None):
        seen.append((particles.n_particles, sigma0, rev_params.chi_star, bonds.chi_star))
        assert numba.njit(lambda x: x + 1.0)(1.0) == 2.0  # compiled here, not cached

    def stop(*_):
        assert seen, "the REVs were made before the kernels"
        raise RuntimeError("stubbed REVs")

    monkeypatch.setattr(jit, "warm_up", warm_up)
    monkeypatch.setattr(jit, "ANNOUNCE_AFTER", 0.0)
    monkeypatch.setattr(progress, "_WARMED", set())  # not warmed up in this process yet
    monkeypatch.setattr(driver, "material_factory", lambda kind, extra=None: stop)
    case = tmp_path / "tiny.toml"
    case.write_text((CASES / "regression" / "tiny_chi3.toml").read_text())
    assert cli.main(["run", str(case), "--out", str(tmp_path / "run")]) == 1
    captured = capsys.readouterr()
    out = captured.out.splitlines()
    assert seen == [(40, 20e6, 3.0, 3.0)] and "stubbed REVs" in captured.err
    assert out[0].startswith("preparing 8 REVs") and len(out) == 3
    assert out[1] == f"{jit.COMPILING} ..."
    assert out[2].startswith("compiled the DEM kernels in ") and "(1 kernel, cached in " in out[2]


@pytest.mark.parametrize("argv", [
    ["run", "{missing}", "--out", "{out}"],
    ["rev", "biaxial", "--a-min", "4e-4", "--a-max", "3e-4", "--out", "{out}"],
])
def test_debug_after_any_sub_command_adds_the_traceback_to_the_one_line_error(
        tmp_path, capsys, argv):
    from coupling.cli import main
    argv = [a.format(missing=tmp_path / "no.toml", out=tmp_path / "o") for a in argv]
    for place in ("after", "before"):
        args = argv + ["--debug"] if place == "after" else ["--debug"] + argv
        plain = _exit_code(main, argv)
        plain_err = capsys.readouterr().err
        debug = _exit_code(main, args)
        debug_err = capsys.readouterr().err
        assert plain != 0 and debug == plain, (plain, debug)
        assert plain_err.count("\n") == 1 and "Traceback" not in plain_err
        # the same one line, then the traceback
        assert "Traceback" in debug_err and plain_err.strip() in debug_err, debug_err


def _exit_code(main, argv):
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code

"""The figures of ``fe2dem run`` and ``fe2dem compare``: what a reader sees without the
code (titles naming the case and its key parameters, strain in %, refused attempts drawn),
checked on the matplotlib Figure objects that are saved."""
import csv
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from coupling import cli
from coupling.case import dump_toml, resolve_case
from coupling.figures import iteration_counts
from coupling.run_records import read_run
from fem.records import CsvRecorder

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rev_cases import tiny_case  # noqa: E402

CASES = Path(__file__).resolve().parents[2] / "cases"


@pytest.fixture
def saved(monkeypatch):
    """{file name: Figure} of every figure saved while the test runs."""
    figures = {}
    real = Figure.savefig

    def spy(self, fname, *args, **kwargs):
        figures[Path(fname).name] = self
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    return figures


def steps_of(folder):
    with open(folder / "steps.csv") as fh:
        return list(csv.DictReader(fh))


def title(fig):
    return fig.axes[0].get_title()


def test_the_figures_of_fe2dem_run_name_the_case_and_plot_strain_in_percent(tmp_path, saved):
    out = tmp_path / "soft_run"
    assert cli.main(["run", str(CASES / "biaxial_softening.toml"), "--out", str(out),
                        "--quiet"]) == 0
    assert set(saved) == {"reaction.png", "iterations.png", "residuals.png"}
    assert (out / "reaction.png").is_file() and (out / "iterations.png").is_file()
    for fig in saved.values():
        t = title(fig)
        assert "biaxial_softening (soft_run)" in t  # the case's name and the run folder
        assert "material softening" in t and "strategy strict" in t and "σ3 = 20 MPa" in t
    ax = saved["reaction.png"].axes[0]
    assert "[%]" in ax.get_xlabel() and "strain" in ax.get_xlabel()
    rows = steps_of(out)
    x, y = ax.lines[0].get_data()
    np.testing.assert_allclose(x, [-100 * float(r["axial_strain"]) for r in rows])
    np.testing.assert_allclose(y, [-1e-6 * float(r["top_reaction"]) for r in rows])
    assert "MN/m" in ax.get_ylabel()
    assert x[-1] == pytest.approx(1.0)  # the case goes to 1 % (0.01), shown as 1, not 0.01


def synthetic_run(folder: Path, case: dict) -> Path:
    """A run folder with known books: step 1 converges at once (2 iterations); step 2
    after two refused attempts (7 + 5 iterations) in 3; step 3 accepted at its floor in 4;
    step 4 is refused once (9 iterations) and never committed (the run stopped)."""
    folder.mkdir()
    (folder / "case.toml").write_text(dump_toml(case))
    rec = CsvRecorder(folder / "newton.csv", folder / "steps.csv", folder / "attempts.csv")
    books = {1: [(2, True)], 2: [(7, False), (5, False), (3, True)], 3: [(4, True)],
             4: [(9, False)]}
    step_row = lambda s, it, cuts, reason, res: {
        "step": s, "time": 1e-3 * s, "load": -1e-3 * s, "axial_strain": -1e-3 * s,
        "top_reaction": -1e6 * (1 + s), "iterations": it, "cuts": cuts, "reason": reason,
        "relative_residual": res}
    rec.on_step(step_row(0, 0, 0, "INITIAL", 1e-12), None)
    for s, attempts in books.items():
        for a, (iterations, committed) in enumerate(attempts, 1):
            for i in range(iterations + 1):
                rec.on_iteration({"step": s, "attempt": a, "iteration": i,
                                  "relative_residual": 10.0 ** -(i + 1)})
            reason = "ACCEPTED_AT_FLOOR" if s == 3 else "CONVERGED_RTOL" if committed \
                else "DIVERGED_MAX_IT"
            rec.on_attempt({"step": s, "attempt": a, "iterations": iterations,
                            "reason": reason, "committed": committed,
                            "relative_residual": 1e-3 if s == 3 else 1e-9})
            if committed:
                rec.on_step(step_row(s, iterations, a - 1, reason, 1e-3 if s == 3 else 1e-9),
                            None)
    rec.close()
    return folder


def rev_case():
    return resolve_case(tomllib.loads(tiny_case()))


def test_iterations_figure_draws_the_refused_attempts_apart_from_the_committed(tmp_path,
                                                                                saved):
    folder = synthetic_run(tmp_path / "books", rev_case())
    run = read_run(folder)
    counts = iteration_counts(run)
    np.testing.assert_array_equal(counts["committed_iterations"], [2, 3, 4, 0])
    np.testing.assert_array_equal(counts["refused_iterations"], [0, 12, 0, 9])
    np.testing.assert_array_equal(counts["refused_attempts"], [0, 2, 0, 1])
    from coupling.figures import write_figures
    write_figures(folder)
    fig = saved["iterations.png"]
    ax = fig.axes[0]
    committed, refused = ax.containers
    assert [b.get_height() for b in committed] == [2, 3, 4, 0]
    assert [(b.get_x() + b.get_width() / 2, b.get_y(), b.get_height()) for b in refused] == \
        [(2, 3, 12), (4, 0, 9)]  # stacked on the committed attempt, only on cut steps
    assert refused[0].get_hatch() and not committed[0].get_hatch()  # drawn distinctly
    assert committed[2].get_facecolor() != committed[0].get_facecolor()  # accepted step
    assert sorted(t.get_text() for t in ax.texts) == ["×1", "×2"]
    assert not any(line.get_marker() == "x" for line in ax.lines)  # no × sitting at 0
    labels = ax.get_legend_handles_labels()[1]
    assert "refused (cut) attempts" in labels
    t = title(fig)
    assert "tiny_rev (books)" in t and "material rev" in t and "χ* = 2" in t
    assert "40 spheres/REV" in t and "strategy strict" in t
    assert "3 refused attempts (21 iterations)" in t and "2 of 3 steps converged" in t
    assert "1 accepted at a measured residual floor, not converged:\nlargest relative " \
           "residual 1.00e-03" in t and "step 4 attempted, never committed" in t
    assert "[%]" in saved["reaction.png"].axes[0].get_xlabel()
    with open(folder / "steps.csv", "a") as fh:  # a row cut short by a kill
        fh.write("4,0.004,-0.004,-0.0")
    assert len(read_run(folder).steps) == 4


# --- fe2dem compare ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    for name in ("biaxial_elastic", "biaxial_softening"):
        assert cli.main(["run", str(CASES / f"{name}.toml"), "--out", str(root / name),
                            "--quiet"]) == 0
    return root


def test_compare_overlays_the_runs_with_their_names_in_the_legend(two_runs, tmp_path, saved,
                                                                    capsys):
    a, b = two_runs / "biaxial_elastic", two_runs / "biaxial_softening"
    out = tmp_path / "figs"
    assert cli.main(["compare", str(a), str(b), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["iterations.png", "reaction.png",
                                                     "residuals.png"]
    assert "figures:" in capsys.readouterr().out
    for name, fig in saved.items():
        labels = fig.axes[0].get_legend_handles_labels()[1]
        assert any(l.startswith("biaxial_elastic: material elastic") for l in labels), name
        assert any(l.startswith("biaxial_softening: material softening") for l in labels), name
    reaction = saved["reaction.png"].axes[0]
    assert "[%]" in reaction.get_xlabel()
    curves = [line for line in reaction.lines if line.get_linestyle() == "-"]  # no markers
    for line, folder in zip(curves, (a, b), strict=True):
        np.testing.assert_allclose(line.get_xdata(),
                                   [-100 * float(r["axial_strain"]) for r in steps_of(folder)])
    residuals = saved["residuals.png"].axes[0]
    assert residuals.get_yscale() == "log" and "relative residual" in residuals.get_ylabel()
    with open(b / "newton.csv") as fh:
        rows = list(csv.DictReader(fh))
    np.testing.assert_allclose(residuals.lines[1].get_ydata(),
                               [float(r["relative_residual"]) for r in rows])
    iterations = saved["iterations.png"].axes[0]
    heights = [bar.get_height() for bar in iterations.containers[1]]
    assert heights == [float(r["iterations"]) for r in steps_of(b)[1:]]


def test_compare_refuses_a_folder_that_is_not_a_run_and_leaves_nothing(two_runs, tmp_path,
                                                                       capsys):
    a = two_runs / "biaxial_elastic"
    (tmp_path / "empty").mkdir()
    before = sorted(p.name for p in tmp_path.iterdir())
    for args, message in [
        ([str(a), str(tmp_path / "empty")], "is not a run folder (no steps.csv)"),
        ([str(a), str(tmp_path / "nowhere")], "is not a run folder"),
        ([str(a), str(two_runs)], "is not a run folder (no steps.csv)"),
    ]:
        assert cli.main(["compare", *args, "--out", str(tmp_path / "new" / "figs")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("fe2dem: error: ") and err.count("\n") == 1 and message in err
    assert cli.main(["compare", str(a), "--out", str(a)]) == 2
    assert "is the run folder" in capsys.readouterr().err
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "keep.txt").write_text("x")
    assert cli.main(["compare", str(a), "--out", str(tmp_path / "busy")]) == 2
    assert "--force" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before + ["busy"])
    assert [p.name for p in (tmp_path / "busy").iterdir()] == ["keep.txt"]
    assert cli.main(["compare", str(a), "--out", str(tmp_path / "busy"), "--force",
                     "--quiet"]) == 0
    assert (tmp_path / "busy" / "keep.txt").read_text() == "x"
    assert (tmp_path / "busy" / "residuals.png").is_file()

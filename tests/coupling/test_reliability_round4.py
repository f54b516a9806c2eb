"""Issue 36, round 4: ``compare`` of a long run (item 8) and a full disk during the fields
write (item 9).

Oracles: the record files read by ``csv.DictReader`` and ``float()`` of each cell (what
``coupling.figures`` did before it read by column); the union of a column's bars computed
step by step; the records of an uninterrupted run."""
import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coupling import figures, run_records

CASES = Path(__file__).resolve().parents[2] / "cases"
SOFTENING = CASES / "biaxial_softening.toml"


# --- item 8: compare of a long run ---------------------------------------------------------

def dict_rows(path: Path, which: str) -> list[dict]:
    """The oracle: the rows as csv.DictReader gives them, each cell float() where it is a
    number, kept to the columns the figures read."""
    numbers, words = run_records.COLUMNS[which]

    def number(text):
        try:
            return float(text)
        except (TypeError, ValueError):
            return text
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: (v if k in words else number(v)) for k, v in r.items() if k in (*numbers,
                                                                               *words)}
            for r in rows]


def same_rows(got, want):
    assert len(got) == len(want)
    for a, b in zip(got, want):
        assert a.keys() == b.keys()
        for k in a:  # NaN equals NaN here, and a float is bit for bit the same
            assert type(a[k]) is type(b[k]), (k, a[k], b[k])
            if isinstance(a[k], float):
                assert np.array_equal(a[k], b[k], equal_nan=True), (k, a[k], b[k])
            else:
                assert a[k] == b[k], (k, a[k], b[k])


HEADER = ("step,attempt,iteration,load,residual_norm,relative_residual,stress_residual,"
          "increment_norm,failure,committed,tangent_formed")


def newton_text(n: int, rng) -> list[str]:
    lines = []
    for i in range(n):
        x = rng.standard_normal(4)
        lines.append(f"{i // 3 + 1},{i % 2 + 1},{i % 3},{x[0]!r},{abs(x[1])!r},"
                     f"{10.0 ** (-3 * (i % 5))!r},{x[2] * 1e6!r},nan,,{i % 2 == 0},False")
    return lines


@pytest.mark.parametrize("damage", ["clean", "no newline at the end", "a row cut short",
                                    "a short row inside", "a word in a number column",
                                    "a quoted failure with a comma and a newline",
                                    "CRLF line ends", "blank lines", "a longer row",
                                    "only a header", "inf and -0.0"])
def test_records_read_by_column_are_the_rows_dictreader_reads(damage, tmp_path,
                                                              monkeypatch):
    """Every kind of file read_run meets gives the rows of csv.DictReader + float(); a
    clean file goes through np.loadtxt, never row by row (the 200 000-row compare of
    item 8 spent 14 s in DictReader alone)."""
    lines = newton_text(40, np.random.default_rng(1))
    if damage == "no newline at the end":
        text = "\n".join([HEADER, *lines])
    elif damage == "a row cut short":
        text = "\n".join([HEADER, *lines, lines[0][:17]])
    elif damage == "a short row inside":
        lines[11] = lines[11][:9]
        text = "\n".join([HEADER, *lines]) + "\n"
    elif damage == "a word in a number column":
        cells = lines[5].split(",")
        cells[5] = "x"  # relative_residual, a column the figures read
        lines[5] = ",".join(cells)
        text = "\n".join([HEADER, *lines]) + "\n"
    elif damage == "a quoted failure with a comma and a newline":
        cells = lines[7].split(",")
        cells[8] = '"gauss point 3: DEM, not\nrelaxed"'
        lines[7] = ",".join(cells)
        text = "\n".join([HEADER, *lines]) + "\n"
    elif damage == "CRLF line ends":
        text = "\r\n".join([HEADER, *lines]) + "\r\n"
    elif damage == "blank lines":
        text = "\n".join([HEADER, "", *lines[:5], "", "", *lines[5:]]) + "\n"
    elif damage == "a longer row":
        lines[3] += ",1,2"
        text = "\n".join([HEADER, *lines]) + "\n"
    elif damage == "only a header":
        text = HEADER + "\n"
    elif damage == "inf and -0.0":
        lines[2] = lines[2].replace("nan", "-inf").replace(",0,", ",-0.0,", 1)
        text = "\n".join([HEADER, *lines]) + "\n"
    else:
        text = "\n".join([HEADER, *lines]) + "\n"
    path = tmp_path / "newton.csv"
    path.write_bytes(text.encode())
    by_rows = []  # how many rows each call of the row-by-row reader read
    real = run_records._by_rows

    def counted(reader, *args):
        got = real(reader, *args)
        by_rows.append(len(got))
        return got
    monkeypatch.setattr(run_records, "_by_rows", counted)
    got = run_records.read_records(path, "newton")
    want = dict_rows(path, "newton")
    same_rows(list(got), want)
    same_rows([got[i] for i in range(len(got))], want)
    same_rows(list(got[1:][::2]), want[1:][::2])
    np.testing.assert_array_equal(got.numbers("relative_residual"), [
        v if isinstance(v, float) else np.nan for v in (r["relative_residual"] for r in want)])
    if damage in ("clean", "no newline at the end", "a row cut short", "blank lines",
                  "a longer row", "inf and -0.0"):
        assert by_rows in ([0], [1]), by_rows  # np.loadtxt; row by row the last line only
    else:
        assert by_rows == [len(want)], by_rows


def long_run(folder: Path, n: int, rng) -> Path:
    """A run folder of ``n`` steps: every 40th committed without converging, every 7th
    with refused attempts, 1-6 Newton iterations (steps.csv, attempts.csv; no newton.csv)."""
    folder.mkdir()
    (folder / "case.toml").write_text('name = "long"\n[steps]\nstrategy = "floor"\n')
    it = rng.integers(1, 7, n + 1)
    cuts = np.where(np.arange(n + 1) % 7 == 3, rng.integers(1, 3, n + 1), 0)
    cuts[0] = it[0] = 0
    with open(folder / "steps.csv", "w") as fh:
        fh.write("step,time,axial_strain,top_reaction,iterations,cuts,reason,"
                 "relative_residual,stress_residual,wall_time\n")
        for s in range(n + 1):
            reason = "INITIAL" if s == 0 else (
                "ACCEPTED_AT_FLOOR" if s % 40 == 0 else "CONVERGED_RTOL")
            fh.write(f"{s},{s * 1e-3!r},{-1e-5 * s!r},{-1e6 * (1 + float(np.sin(s / 90)))!r},"
                     f"{it[s]},{cuts[s]},{reason},1e-10,1.5,0.01\n")
    with open(folder / "attempts.csv", "w") as fh:
        fh.write("step,attempt,iterations,reason,committed,failure\n")
        for s in range(1, n + 1):
            for a in range(1, cuts[s] + 1):
                fh.write(f"{s},{a},{a + 2},DIVERGED_MAX_IT,False,\n")
            fh.write(f"{s},{cuts[s] + 1},{it[s]},CONVERGED_RTOL,True,\n")
    return folder


def covered(xs, ys, per_column, n_columns):
    """Per column: the union of the drawn segments, as sorted (low, high) pairs."""
    out = [[] for _ in range(n_columns)]
    for x, lo, hi in zip(xs[0::3], ys[0::3], ys[1::3]):
        out[int((x - 0.5) // per_column)].append((lo, hi))
    return [merge(c) for c in out]


def union_by_column(step, low, high, per_column, n_columns):
    """The oracle, step by step: per column, the union of its steps' bars low..high."""
    out = [[] for _ in range(n_columns)]
    for s, lo, hi in zip(step, low, high):
        out[(int(s) - 1) // per_column].append((float(lo), float(hi)))
    return [merge(c) for c in out]


def merge(intervals):
    merged = []
    for lo, hi in sorted(intervals):
        if merged and lo <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], hi))
        else:
            merged.append((lo, hi))
    return merged


def test_uprights_cover_exactly_the_union_of_the_bars_of_each_column():
    rng = np.random.default_rng(3)
    step = np.arange(1, 5001)
    low = rng.integers(0, 5, step.size).astype(float)
    high = low + rng.integers(0, 6, step.size)
    for per in (1, 3, 7):
        xs, ys = figures._uprights(step, low, high, per)
        columns = -(-step.size // per)
        assert covered(xs, ys, per, columns) == union_by_column(step, low, high, per,
                                                                columns)
        assert np.isnan(xs[2::3]).all() and np.isnan(ys[2::3]).all()


def test_compare_of_a_long_run_draws_each_kind_once_and_what_the_bars_would(tmp_path,
                                                                           capsys):
    """Was: 125 s for 200 000 steps, a bar patch and a ×n label per step. Now a dense run
    is one Line2D path per kind whose columns cover exactly the union of their steps'
    bars; the records the figures draw are the file's; the caption still counts every
    refused attempt."""
    from coupling import cli
    rng = np.random.default_rng(0)
    n = 2500  # two steps a column
    run = long_run(tmp_path / "long", n, rng)
    assert cli.main(["compare", str(run), "--out", str(tmp_path / "figs"), "--quiet"]) == 0
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == sorted(
        figures.COMPARE_FIGURES)
    r = run_records.read_run(run)
    fig = figures.iterations_figure([r])
    ax = fig.axes[0]
    assert not ax.patches and not ax.texts and not ax.collections
    assert len(ax.lines) == 3  # committed, accepted, refused
    c = figures.iteration_counts(r)
    per = -(-n // figures.DENSE_COLUMNS)
    columns = -(-n // per)
    assert all(line.get_xdata().size <= 3 * 2 * columns for line in ax.lines)
    kinds = {"tab:blue": (np.ones(n, bool), 0 * c["committed_iterations"],
                          c["committed_iterations"]),
             "tab:orange": (c["accepted"], 0 * c["committed_iterations"],
                            c["committed_iterations"]),
             "tab:red": (c["refused_attempts"] > 0, c["committed_iterations"],
                         c["committed_iterations"] + c["refused_iterations"])}
    for line in ax.lines:
        which, lo, hi = kinds[line.get_color()]
        assert covered(line.get_xdata(), line.get_ydata(), per, columns) == \
            union_by_column(c["step"][which], lo[which], hi[which], per, columns)
    steps = dict_rows(run / "steps.csv", "steps")
    attempts = dict_rows(run / "attempts.csv", "attempts")
    refused = [a for a in attempts if a["committed"] != "True"]
    assert f"{len(refused)} refused attempts ({sum(a['iterations'] for a in refused):.0f} " \
           f"iterations)" in ax.get_title()
    assert f"{sum(s['reason'] == 'ACCEPTED_AT_FLOOR' for s in steps)} accepted at a " \
           f"measured residual floor" in ax.get_title()
    reaction = figures.reaction_figure([r]).axes[0].lines[0]
    np.testing.assert_array_equal(reaction.get_ydata(),
                                  [-1e-6 * s["top_reaction"] for s in steps])


# --- item 9: a full disk or a file-size limit during the fields write -----------------------

TIMING = {"wall_time", "t_material", "t_assembly_solve"}

#: runs fe2dem with the room check of fem.output switched off: the write itself meets the
#: limit (what a device filled by another process between the check and the write gives)
UNCHECKED = ("import sys, fem.output as o; o._room_error = lambda *a: None; "
             "from coupling.cli import main; sys.exit(main(sys.argv[1:]))")


def limited_run(out: Path, kib: int, checked: bool = True):
    """``fe2dem run`` of the softening case into ``out`` under ``ulimit -f kib``."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (kib * 1024, kib * 1024))
    args = ["run", str(SOFTENING), "--out", str(out), "--checkpoint-every", "3", "--quiet"]
    cmd = [sys.executable, "-m", "coupling.cli", *args] if checked else \
        [sys.executable, "-c", UNCHECKED, *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=limit)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    from coupling import cli
    out = tmp_path_factory.mktemp("round4") / "ref"
    assert cli.main(["run", str(SOFTENING), "--out", str(out), "--quiet"]) == 0
    return out


def records(folder: Path) -> dict:
    import h5py
    out = {}
    for name in ("steps.csv", "newton.csv", "attempts.csv"):
        with open(folder / name, newline="") as fh:
            out[name] = [{k: v for k, v in r.items() if k not in TIMING}
                         for r in csv.DictReader(fh)]
    with h5py.File(folder / "fields.h5", "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()].tobytes())
                     if isinstance(o, h5py.Dataset) else None)
    out["fields.xdmf"] = (folder / "fields.xdmf").read_text()
    return out


def readable_steps(h5_path: Path) -> list[int]:
    """The steps of fields.h5 whose every dataset can be read (raises if the file cannot be
    opened at all)."""
    import h5py
    steps = []
    with h5py.File(h5_path, "r") as f:
        for name in f:
            if name.startswith("step"):
                try:
                    [f[name][d][()] for d in f[name]]
                    str(f[name].attrs["xdmf"])
                except (OSError, RuntimeError, KeyError):
                    continue
                steps.append(int(name[4:]))
    return sorted(steps)


def one_line(proc, *words):
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert proc.returncode == 1, proc.stderr  # a runtime failure, not a crash (139)
    assert len(lines) == 1 and lines[0].startswith("fe2dem: error: "), proc.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


def test_a_file_size_limit_stops_the_run_before_the_fields_file_is_touched(
        tmp_path, uninterrupted, capsys):
    """Was: h5py 'Exception ignored' tracebacks, 'File write failed (slist already
    enabled?)', SIGSEGV. Under ulimit -f 56 KiB the step that would not fit is refused
    before it is written: one line naming fields.h5 and the limit, every step before it
    readable; a resume without the limit ends with the records of an uninterrupted run."""
    from coupling import cli
    out = tmp_path / "X"
    line = one_line(limited_run(out, 56), f"{out / 'fields.h5'}",
                    "file-size limit (ulimit -f)", "fe2dem run --resume")
    k = int(line.split("the fields of step ")[1].split()[0])
    assert 3 < k < 7  # past the checkpoint of step 3, before the end
    assert readable_steps(out / "fields.h5") == list(range(k))
    assert cli.main(["run", "--resume", str(out), "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().err  # nothing to rebuild
    assert records(out) == records(uninterrupted)


def test_a_write_that_fails_inside_hdf5_is_one_line_and_the_resume_rebuilds_the_file(
        tmp_path, uninterrupted, capsys):
    """The room check off: HDF5's own write meets ulimit -f 40 KiB. One error line (exit
    1, no traceback, no SIGSEGV); the steps written before stay readable, the failed one
    does not; a resume rebuilds fields.h5 from the readable steps before its checkpoint
    (warning: the failed step named) and ends with the records of an uninterrupted run."""
    from coupling import cli
    out = tmp_path / "Y"
    line = one_line(limited_run(out, 40, checked=False), f"{out / 'fields.h5'}",
                    "file-size limit (ulimit -f)")
    k = int(line.split("the fields of step ")[1].split()[0])
    assert k > 3
    assert readable_steps(out / "fields.h5") == list(range(k))
    assert cli.main(["run", "--resume", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"rebuilt without step{k}" in err, err
    assert records(out) == records(uninterrupted)
    assert not list(out.glob("fields.h5.*"))  # no rebuild file left behind

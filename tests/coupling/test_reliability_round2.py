"""Issue 36, round 2: one error line per run under MPI (item 18), a bounded increment
(item 17), no hang on a FIFO (item 5), bad input reported as bad input (item 20), names
and materials refused up front (item 16).

Subprocess tests on the small analytic cases; the oracle of a refusal is one
``fe2dem: error:`` line (exit 2) and, where a folder is involved, the sandbox byte for
byte unchanged."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rev_cases import mpiexec
from test_reliability_data_loss import fe2dem, one_error, snapshot

CASES = Path(__file__).resolve().parents[2] / "cases"
ELASTIC = CASES / "biaxial_elastic.toml"
SOFTENING = CASES / "biaxial_softening.toml"


def cli(args, timeout=60, **kwargs):
    return subprocess.run([sys.executable, "-m", "coupling.cli", *args], capture_output=True,
                          text=True, timeout=timeout, **kwargs)


# --- item 18: under MPI, one line per run and nothing after MPI_Abort ----------------------

# A case MPI accepts (kind 'rev') without preparing any REV: the elastic case relabelled,
# the REV build replaced by a probe. PROBE: "folder" (the real run_case: rank 0's folder
# check), "rank 0 fails" (rank 0 fails while the workers serve, and its MPI_Abort
# returns, as MPICH's may before the launcher has ended the process), "worker fails"
# (rank 1 alone fails building its REVs while rank 0 waits on it).
MPI_PROBE = """\
import os, sys
from coupling import driver
MODE = os.environ["PROBE"]
case = driver.load_case(sys.argv[2])
case["material"].update(kind="rev", realizations=1, particles=8)
driver.load_case = lambda path, extra=None: case
real_check = driver.check_memory  # the FE's estimate: no REV is prepared
driver.check_memory = lambda case, share=1.0: real_check(dict(case, material={}), share)
from coupling import launch
launch.WORKER_GRACE = 1.0
class Farm:
    def serve(self):
        from mpi4py import MPI
        MPI.COMM_WORLD.bcast(None, root=0)  # waits on rank 0, as the REV farm does
class Material:
    farm = Farm()
real_build = driver.build
def build(case, extra=None):
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    if MODE == "runs" and comm.Get_rank() == 0:  # the elastic case, served by rank 1
        elastic = dict(case, material={k: v for k, v in case["material"].items()
                                       if k not in ("realizations", "particles")})
        elastic["material"]["kind"] = "elastic"
        problem, material, *rest = real_build(elastic)
        material.close = lambda: comm.bcast(("stop", None), root=0)
        if os.environ.get("FAIL_AFTER_BUILD"):
            def state_dict():
                raise ValueError("injected after the REVs were built")
            material.state_dict = state_dict  # the step-0 checkpoint fails
        return (problem, material, *rest)
    if MODE == "folder":
        raise AssertionError("a REV was built for a refused folder")
    if MODE == "worker fails" and MPI.COMM_WORLD.Get_rank() == 1:
        raise RuntimeError("injected on rank 1 only")
    return None, Material(), None, None, None
driver.build = build
def run_case(*args, **kwargs):
    from mpi4py import MPI
    if MODE == "worker fails":
        MPI.COMM_WORLD.recv(source=1)  # rank 0 waits on the worker, as on the REV farm
    raise ValueError("refused on rank 0 while running")
if MODE not in ("folder", "runs"):
    driver.run_case = run_case
class ReturningAbort:  # an MPI_Abort that returns before the launcher ends the process
    def __init__(self, comm):
        self.comm = comm
    def __getattr__(self, name):
        return getattr(self.comm, name)
    def Abort(self, code):
        print(f"probe: MPI_Abort({code}) returned", file=sys.stderr, flush=True)
if MODE == "rank 0 fails":
    world = driver.mpi_world
    driver.mpi_world = lambda: ReturningAbort(world())
from coupling.cli import main
sys.exit(main(sys.argv[1:]))
"""


def mpirun(args, probe=None, tmp_path=None, timeout=60):
    if probe is None:
        cmd = [sys.executable, "-m", "coupling.cli", *args]
        env = None
    else:
        script = tmp_path / "probe.py"
        script.write_text(MPI_PROBE)
        cmd = [sys.executable, str(script), *args]
        env = {**os.environ, "PROBE": probe}
    return subprocess.run([mpiexec(), "-n", "2", *cmd], capture_output=True, text=True,
                          timeout=timeout, env=env)


def fe2dem_lines(err: str) -> list[str]:
    return [l for l in err.splitlines() if l.startswith("fe2dem:")]


@pytest.mark.mpi
def test_a_refusal_under_mpiexec_is_one_line_not_one_per_rank(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(ELASTIC.read_text().replace("width = 0.05", "width = -1.0"))
    assert bad.read_text() != ELASTIC.read_text()
    for case, words in ((bad, "mesh.width"), (ELASTIC, "without mpiexec")):
        proc = mpirun(["run", str(case), "--out", str(tmp_path / "out"), "--quiet"])
        one_error(proc.returncode, proc.stderr, words)
    assert sorted(os.listdir(tmp_path)) == ["bad.toml"]


@pytest.mark.mpi
def test_rank_0s_folder_refusal_under_mpiexec_is_one_line_before_any_rev_and_no_abort(
        tmp_path):
    """Rank 0 checks the folder before the workers build their REVs and tells them: one
    line, exit 2, no MPI_Abort, nothing built, nothing changed."""
    out = tmp_path / "full"
    out.mkdir()
    (out / "mine.txt").write_text("mine\n")
    before = snapshot(tmp_path)
    proc = mpirun(["run", str(ELASTIC), "--out", str(out), "--quiet"], "folder", tmp_path)
    assert "MPI_Abort" not in proc.stderr, proc.stderr
    one_error(proc.returncode, proc.stderr, "not empty")
    before["probe.py"] = snapshot(tmp_path)["probe.py"]
    assert snapshot(tmp_path) == before


@pytest.mark.mpi
def test_a_run_under_mpiexec_still_runs_after_rank_0s_verdict(tmp_path):
    """The control of the refusals: rank 0 checks the folder, tells the worker, runs the
    case while the worker serves, and releases it at the end; exit 0, nothing on stderr."""
    out = tmp_path / "out"
    proc = mpirun(["run", str(ELASTIC), "--out", str(out), "--quiet"], "runs", tmp_path)
    assert proc.returncode == 0 and not fe2dem_lines(proc.stderr), proc.stderr
    assert "completed: 4 steps" in proc.stdout
    assert (out / "steps.csv").read_text().count("\n") == 6  # header, steps 0-4


@pytest.mark.mpi
def test_a_failure_after_the_workers_were_released_is_one_line_and_no_abort(tmp_path,
                                                                           monkeypatch):
    """Rank 0 fails after the farm was built (a checkpoint, a damaged material state on
    --resume): the farm releases the workers, so the run ends with rank 0's one line and
    its exit code, without MPI_Abort (whose own line would follow)."""
    monkeypatch.setenv("FAIL_AFTER_BUILD", "1")
    proc = mpirun(["run", str(ELASTIC), "--out", str(tmp_path / "out"), "--quiet"], "runs",
                  tmp_path)
    assert "MPI_Abort" not in proc.stderr, proc.stderr
    one_error(proc.returncode, proc.stderr, "injected after the REVs were built")


@pytest.mark.mpi
def test_nothing_runs_past_mpi_abort(tmp_path):
    """Rank 0 fails while the workers serve: its line, MPI_Abort, and nothing after it
    (was: a second line 'UnboundLocalError: ... result')."""
    proc = mpirun(["run", str(ELASTIC), "--out", str(tmp_path / "out"), "--quiet"],
                  "rank 0 fails", tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "probe: MPI_Abort(2) returned" in proc.stderr, proc.stderr
    assert fe2dem_lines(proc.stderr) == ["fe2dem: error: refused on rank 0 while running"], \
        proc.stderr


@pytest.mark.mpi
def test_a_worker_that_fails_alone_reports_it_and_ends_the_run(tmp_path):
    """A worker's failure rank 0 does not share (it waits on the worker) is reported by
    the worker, naming its rank, after the grace: no hang, one line."""
    proc = mpirun(["run", str(ELASTIC), "--out", str(tmp_path / "out"), "--quiet"],
                  "worker fails", tmp_path)
    assert proc.returncode == 1, proc.stderr
    lines = fe2dem_lines(proc.stderr)
    assert len(lines) == 1 and "rank 1: RuntimeError: injected on rank 1 only" in lines[0], \
        proc.stderr


# --- item 17: the increment is bounded by the program's largest span -----------------------

def many_targets(tmp_path, n: int, grow="100.0", figures=False) -> Path:
    """The elastic case with n alternating targets (-1 %, -0.5 %), growing ×100 per easy
    step, no max_increment: the nominal increment passed 1e308 after ~155 steps."""
    text = ELASTIC.read_text().replace(
        "axial_strain = [-0.01, -0.005]",
        "axial_strain = [" + ", ".join(["-0.01", "-0.005"] * (n // 2)) + "]")
    assert text != ELASTIC.read_text()
    text += f"grow_factor = {grow}\n"
    if not figures:
        text += "\n[output]\nxdmf = false\nfigures = false\n"
    path = tmp_path / "many.toml"
    path.write_text(text)
    return path


def test_a_valid_case_of_many_targets_runs_to_its_end_with_a_finite_increment(tmp_path):
    """Was: 'fe2dem: error: checkpoint: non-finite controller state inf' (exit 2) at the
    checkpoint of step 160, fe_s000160.npz / material_s000160.npz left behind."""
    import json
    case, out = many_targets(tmp_path, 160), tmp_path / "out"
    proc = cli(["run", str(case), "--out", str(out), "--quiet"])
    assert proc.returncode == 0, proc.stderr
    assert "completed: 161 steps" in proc.stdout
    m = json.loads((out / "checkpoint" / "manifest.json").read_text())
    assert m["step"] == 160 and m["increment"] == 0.01  # the first span, 0 -> -1 %
    assert sorted(os.listdir(out / "checkpoint")) == [
        "fe_s000160.npz", "manifest.json", "material_s000160.npz"]


def test_the_span_bound_changes_no_step_and_keeps_every_increment_finite():
    """Every attempt is clipped at its target already once the increment passes the span:
    the steps are the program's knots, one per target, and the controller's increment
    (what a checkpoint records) stays at the largest span."""
    from fem import (ElasticParams, LinearElastic, LoadProgram, NewtonOptions, StepOptions,
                     biaxial_mesh, biaxial_problem, run_steps)
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 2, 4), "Q1", 20e6, "smooth")
    material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points,
                             initial_stress=[-20e6, -20e6, 0.0])
    program = LoadProgram([-0.01, -0.005] * 100)

    class Controller:
        increments = []

        def on_commit(self, controller):
            self.increments.append(controller["increment"])

    seen = Controller()
    result = run_steps(problem, material, program, StepOptions(2.5e-3, 1e-6, grow_factor=100.0),
                       NewtonOptions(), [seen])
    assert result.completed
    assert max(seen.increments) == 0.01 and all(v > 0 for v in seen.increments)
    times, loads = program.knots
    steps = result.steps[1:]
    assert [r["load"] for r in steps[:2]] == [-0.0025, -0.01]  # x100: clipped at -1 %
    assert [r["load"] for r in steps[2:]] == list(loads[2:])  # one step per target, exactly
    assert [r["time"] for r in steps[1:]] == pytest.approx(list(times[1:]), rel=1e-12)


def test_a_refused_checkpoint_leaves_no_file_behind(tmp_path, monkeypatch):
    """A non-finite controller state is refused before any file is written; a write that
    fails before its manifest removes the files it wrote; the previous checkpoint stands."""
    import numpy as np

    from coupling import checkpoint as ckpt
    from fem import ElasticParams, LinearElastic

    material = LinearElastic(ElasticParams(1e9, 0.25), 4)
    writer = ckpt.Checkpointer(tmp_path, material, 1, signals=False)

    def controller(step, increment=1e-3):
        return {"step": step, "time": 0.1 * step, "increment": increment,
                "reason": "CONVERGED_ATOL", "u": np.zeros(6), "records": []}

    writer.write(controller(3))
    before = snapshot(tmp_path)
    with pytest.raises(ValueError, match="non-finite controller state increment = inf"):
        writer.write(controller(4, increment=float("inf")))
    assert snapshot(tmp_path) == before

    def full_disk(path, text):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(ckpt, "atomic_text", full_disk)
    with pytest.raises(OSError):
        writer.write(controller(5))
    assert snapshot(tmp_path) == before


# --- item 5: a FIFO in place of any file fe2dem reads is an error, never a hang ----------

@pytest.fixture(scope="module")
def killed_softening(tmp_path_factory):
    """A softening run checkpointed at step 6, its summary removed (a killed run)."""
    root = tmp_path_factory.mktemp("round2-killed")
    proc = cli(["run", str(SOFTENING), "--out", str(root / "run"), "--checkpoint-every", "3",
                "--quiet"])
    assert proc.returncode == 0, proc.stderr
    (root / "run" / "summary.json").unlink()
    return root / "run"


def fifo_copy(run: Path, tmp_path: Path, name: str) -> Path:
    import shutil
    out = tmp_path / "run"
    shutil.copytree(run, out, symlinks=True)
    (out / name).unlink(missing_ok=True)
    os.mkfifo(out / name)
    return out


@pytest.mark.parametrize("name", ["steps.csv", "newton.csv", "attempts.csv", "case.toml"])
def test_compare_refuses_a_fifo_in_a_run_folder_naming_it(name, killed_softening, tmp_path):
    """Was: compare blocked forever opening the FIFO (newton.csv, attempts.csv,
    case.toml)."""
    out = fifo_copy(killed_softening, tmp_path, name)
    before = snapshot(tmp_path)
    proc = cli(["compare", str(out), "--out", str(tmp_path / "figs"), "--quiet"], timeout=30)
    one_error(proc.returncode, proc.stderr, f"{out / name} is a FIFO, not a regular file")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("kind", ["folder", "dangling link"])
def test_compare_refuses_a_record_that_is_a_folder_or_a_dangling_link(kind, killed_softening,
                                                                       tmp_path, capsys):
    import shutil
    out = tmp_path / "run"
    shutil.copytree(killed_softening, out, symlinks=True)
    (out / "newton.csv").unlink()
    if kind == "folder":
        (out / "newton.csv").mkdir()
    else:
        (out / "newton.csv").symlink_to("nowhere.csv")
    code, err = fe2dem(["compare", str(out), "--out", str(tmp_path / "figs"), "--quiet"],
                       capsys)
    one_error(code, err, str(out / "newton.csv"),
              "a folder, not a regular file" if kind == "folder" else "broken link")
    assert not (tmp_path / "figs").exists()


def test_compare_reads_a_folder_without_attempts_or_newton_and_a_linked_record(
        killed_softening, tmp_path, capsys):
    """Absent records of an early fe2dem are still no error; a link to a regular file is
    read (compare writes nothing into the run folder)."""
    import shutil
    out = tmp_path / "run"
    shutil.copytree(killed_softening, out, symlinks=True)
    (out / "attempts.csv").unlink()
    os.rename(out / "newton.csv", tmp_path / "newton.csv")
    (out / "newton.csv").symlink_to(tmp_path / "newton.csv")
    from coupling.run_records import read_run
    run = read_run(out)
    assert run.attempts == [] and len(run.newton) > 0 and run.case["name"] == "biaxial_softening"


@pytest.mark.parametrize("name", ["summary.json", "case.toml", "steps.csv", "newton.csv",
                                  "attempts.csv", "fields.h5", "fields.xdmf",
                                  "checkpoint/manifest.json", "checkpoint/fe_s000006.npz",
                                  "checkpoint/material_s000006.npz"])
def test_resume_refuses_a_fifo_in_place_of_any_file_it_reads(name, killed_softening, tmp_path):
    out = fifo_copy(killed_softening, tmp_path, name)
    before = snapshot(tmp_path)
    proc = cli(["run", "--resume", str(out), "--quiet"], timeout=30)
    one_error(proc.returncode, proc.stderr, Path(name).name, "FIFO", "not")
    assert snapshot(tmp_path) == before


# --- item 20: bad input is reported as bad input (exit 2), naming what to change ----------

def edited_case(tmp_path, old: str, new: str, name="case.toml") -> Path:
    text = ELASTIC.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize("old, new, words", [
    ("nx = 4", "nx = 4\n\n[deep]\nx = " + "[" * 100_000 + "]" * 100_000,
     ["nested too deeply", "remove the nesting"]),
    ("width = 0.05", "width = " + "9" * 400,
     ["'mesh.width' = an integer of 400 digits is out of range", "[1e-09, 1000] m"]),
    ("young_modulus = 1.0e9", "young_modulus = " + "9" * 400,
     ["'material.young_modulus' = an integer of 400 digits", "Pa"]),
    ("axial_strain = [-0.01, -0.005]", "axial_strain = [-0.01, -" + "9" * 400 + "]",
     ["'loading.axial_strain'[1] = an integer of 400 digits", "[-1, 1]"]),
    ("width = 0.05", "width = " + "9" * 5000, ["not valid TOML", "4300 digits"]),
], ids=["nested 100000 deep", "400-digit width", "400-digit young_modulus",
        "400-digit target", "5000-digit width"])
def test_an_absurd_case_file_is_one_error_line_exit_2(old, new, words, tmp_path, capsys):
    """Was: RecursionError / OverflowError, 'a failure inside fe2dem', exit 1."""
    case = edited_case(tmp_path, old, new)
    before = snapshot(tmp_path)
    code, err = fe2dem(["run", str(case), "--out", str(tmp_path / "out"), "--quiet"], capsys)
    one_error(code, err, str(case), *words)
    assert snapshot(tmp_path) == before


def test_the_overflow_guard_keeps_an_infinite_max_increment_and_large_integers():
    import tomllib

    from coupling.case import resolve_case
    raw = tomllib.loads(ELASTIC.read_text())
    raw["steps"]["max_increment"] = float("inf")
    raw["mesh"]["nx"] = 10**400  # an integer key: its range names it
    with pytest.raises(ValueError, match=r"'mesh.nx' = 9*1?0* is out of range"):
        resolve_case(raw)
    raw["mesh"]["nx"] = 4
    assert resolve_case(raw)["steps"]["max_increment"] == float("inf")


def damage_material(out: Path, how: str):
    import json

    import numpy as np

    from coupling.manifest import manifest_digest
    d = out / "checkpoint"
    m = json.loads((d / "manifest.json").read_text())
    path = d / m["material"]["file"]
    with np.load(path) as z:
        state = {k: z[k] for k in z.files}
    if how == "material.file is the FE file":
        m["material"]["file"] = m["fe"]
        m["digest"] = manifest_digest(m)  # a forger who recomputes the digest
        (d / "manifest.json").write_text(json.dumps(m))
        return
    if how == "the FE file's arrays":
        state = {"u": np.zeros(3)}
    elif how == "float32 arrays":
        state = {k: v.astype(np.float32) for k, v in state.items()}
    elif how == "kappa cut short":
        state["kappa"] = state["kappa"][:5]
    elif how == "kappa nan":
        state["kappa"] = np.full_like(state["kappa"], np.nan)
    elif how == "object arrays":
        state = {k: v.astype(object) for k, v in state.items()}
    with open(path, "wb") as fh:
        np.savez(fh, **state)


@pytest.mark.parametrize("how, words", [
    ("material.file is the FE file", ["'material.file'", "is the FE file"]),
    ("the FE file's arrays", ["lacks initial_stress, kappa", "holds u"]),
    ("float32 arrays", ["is float32", "this material's is float64"]),
    ("kappa cut short", ["'kappa' is float64 (5,)"]),
    ("kappa nan", ["'kappa' holds non-finite values"]),
    ("object arrays", ["cannot be read"]),
])
def test_resume_refuses_a_material_checkpoint_that_is_not_the_materials(
        how, words, killed_softening, tmp_path, capsys):
    """Was: KeyError ('a failure inside fe2dem', exit 1), or for float32 arrays a resume
    under silently rounded state."""
    import shutil
    out = tmp_path / "run"
    shutil.copytree(killed_softening, out, symlinks=True)
    damage_material(out, how)
    before = snapshot(tmp_path)
    code, err = fe2dem(["run", "--resume", str(out), "--quiet"], capsys)
    one_error(code, err, f"--resume {out}", "checkpoint", *words)
    assert snapshot(tmp_path) == before


# --- item 16: names and materials refused up front; case.toml valid for any name ---------

@pytest.mark.parametrize("char, words", [
    ("\x7f", "U+007F DELETE"), ("\u200b", "U+200B ZERO WIDTH SPACE"),
    ("\u2028", "U+2028 LINE SEPARATOR"), ("\u2029", "U+2029 PARAGRAPH SEPARATOR"),
    ("\u200e", "U+200E LEFT-TO-RIGHT MARK"), ("\x85", "U+0085"),
    ("\ufeff", "U+FEFF ZERO WIDTH NO-BREAK SPACE"),
], ids=["DEL", "ZWSP", "LS", "PS", "LRM", "NEL", "BOM"])
def test_a_name_with_an_invisible_or_control_character_is_refused_naming_it(
        char, words, tmp_path, capsys, monkeypatch):
    """Was: accepted (U+2028 split the 'output in' line), a runs/ folder made."""
    case = edited_case(tmp_path, 'name = "biaxial_elastic"', 'name = "a\\u%04X b"' % ord(char))
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    code, err = fe2dem(["run", str(case), "--quiet"], capsys)
    line = one_error(code, err, words, "position 1", "visible characters")
    assert char not in line  # the line itself is never split
    assert snapshot(tmp_path) == before  # no runs/


@pytest.mark.parametrize("name", ["\N{GRINNING FACE}" * 3,
                                  "\N{MAN}\u200d\N{WOMAN}\u200d\N{GIRL}",  # one emoji
                                  "caf\u00e9 \u4e2d\u6587", 'a "quoted" name'],
                         ids=["emoji", "zwj family", "accents, CJK", "quotes"])
def test_case_toml_is_valid_toml_for_any_accepted_name_and_reruns(name, tmp_path, capsys):
    """Was: an emoji written as a pair of surrogate escapes, which no TOML reader (nor a
    --resume) accepts."""
    import tomllib

    from coupling.case import dump_toml, load_case
    case = load_case(ELASTIC)
    case["name"] = name
    assert tomllib.loads(dump_toml(case)) == tomllib.loads(dump_toml(load_case(ELASTIC))) \
        | {"name": name}
    toml_name = name.replace('"', '\\"')
    path = edited_case(tmp_path, 'name = "biaxial_elastic"', f'name = "{toml_name}"')
    out = tmp_path / "out"
    assert fe2dem(["run", str(path), "--out", str(out), "--quiet"], capsys)[0] == 0
    assert load_case(out / "case.toml") == case  # what a --resume reads back
    code, err = fe2dem(["run", str(out / "case.toml"), "--out", str(tmp_path / "again"),
                        "--quiet"], capsys)
    assert code == 0, err


def test_toml_strings_escape_what_toml_forbids():
    import tomllib

    from coupling.case import _toml_string
    for text in ["tab\there", "nl\nx", "\x00\x01\x1f\x7f", "\u2028", '"\\']:
        assert tomllib.loads("v = " + _toml_string(text))["v"] == text, repr(text)
    with pytest.raises(ValueError, match="lone surrogate U\\+D800"):
        _toml_string("a\ud800")


@pytest.mark.parametrize("value", ["5e-324", "1e-3", "0.5"])
def test_a_young_modulus_below_one_pascal_is_refused(value, tmp_path, capsys):
    """Was: 5e-324 Pa accepted, then 'stopped: Newton DIVERGED_LINEAR_SOLVE'."""
    case = edited_case(tmp_path, "young_modulus = 1.0e9", f"young_modulus = {value}")
    code, err = fe2dem(["run", str(case), "--out", str(tmp_path / "out"), "--quiet"], capsys)
    one_error(code, err, "'material.young_modulus'", "valid is [1, 1e+13] Pa")
    assert not (tmp_path / "out").exists()
    ok = edited_case(tmp_path, "young_modulus = 1.0e9", "young_modulus = 1.0", "one.toml")
    assert fe2dem(["run", str(ok), "--out", str(tmp_path / "one"), "--quiet"], capsys)[0] == 0


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_compare_refuses_non_finite_step_records_naming_the_row(value, killed_softening,
                                                                tmp_path, capsys):
    """Was: plotted silently (matplotlib leaves the point out)."""
    import csv
    import shutil
    out = tmp_path / "run"
    shutil.copytree(killed_softening, out, symlinks=True)
    with open(out / "steps.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    rows[3]["top_reaction"] = value
    with open(out / "steps.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    code, err = fe2dem(["compare", str(out), "--out", str(tmp_path / "figs"), "--quiet"],
                       capsys)
    one_error(code, err, f"{out / 'steps.csv'}, record 4 (step 3): top_reaction = {value}",
              "damaged")
    assert not (tmp_path / "figs").exists()

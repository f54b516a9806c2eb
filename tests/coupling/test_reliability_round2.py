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
case["material"]["kind"] = "rev"
driver.load_case = lambda path, extra=None: case
driver.check_memory = lambda case, share=1.0: {}
driver.WORKER_GRACE = 1.0
class Farm:
    def serve(self):
        from mpi4py import MPI
        MPI.COMM_WORLD.bcast(None, root=0)  # waits on rank 0, as the REV farm does
class Material:
    farm = Farm()
def build(case, extra=None):
    from mpi4py import MPI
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
if MODE != "folder":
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

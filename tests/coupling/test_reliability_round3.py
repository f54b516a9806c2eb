"""Issue 36, round 3: one process per run folder (item 14).

Oracles: a refusal is one ``fe2dem: error:`` line (exit 2) with the sandbox byte for byte
unchanged; the run that holds the folder goes on to the records of an undisturbed run."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from test_reliability_data_loss import fe2dem, one_error, read_csv, snapshot

CASES = Path(__file__).resolve().parents[2] / "cases"
ELASTIC = CASES / "biaxial_elastic.toml"
SOFTENING = CASES / "biaxial_softening.toml"


def start(args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "coupling.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **kwargs)


def wait_rows(path: Path, rows: int, proc, timeout=60.0):
    """Wait until ``path`` holds ``rows`` lines (the header included)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and path.read_bytes().count(b"\n") >= rows:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{path} never reached {rows} lines")


# --- item 14: one process per run folder ---------------------------------------------------

def test_a_second_process_on_a_running_folder_is_refused_and_changes_nothing(tmp_path, capsys):
    """A run stopped (SIGSTOP) after its second committed step holds its folder: a
    --resume of it, and a --force run into it (also named through a/../), are each one
    error line naming the holding process, and the folder is byte for byte unchanged;
    continued, the run ends with the records of an undisturbed run."""
    out = tmp_path / "o"
    a = start(["run", str(SOFTENING), "--out", str(out), "--quiet", "--checkpoint-every", "1"])
    try:
        wait_rows(out / "steps.csv", 4, a)
        a.send_signal(signal.SIGSTOP)
        before = snapshot(tmp_path)
        for argv in (["run", "--resume", str(out)],
                     ["run", str(SOFTENING), "--out", str(out), "--force", "--quiet"],
                     ["run", str(SOFTENING), "--out", str(tmp_path / "x" / ".." / "o"),
                      "--force", "--quiet"]):
            code, err = fe2dem(argv, capsys)
            one_error(code, err, "another fe2dem run is writing into this folder",
                      f"(process {a.pid})", "nothing was changed")
            assert snapshot(tmp_path) == before
    finally:
        a.send_signal(signal.SIGCONT)
        stdout, stderr = a.communicate(timeout=120)
    assert a.returncode == 0, stderr
    ref = tmp_path / "ref"
    code, err = fe2dem(["run", str(SOFTENING), "--out", str(ref), "--quiet"], capsys)
    assert code == 0, err
    for name in ("steps.csv", "attempts.csv", "newton.csv"):
        assert read_csv(out / name) == read_csv(ref / name)
    # released at the end: the folder takes a --force run again
    code, err = fe2dem(["run", str(ELASTIC), "--out", str(out), "--force", "--quiet"], capsys)
    assert code == 0, err


def test_the_lock_is_held_by_the_run_and_released_however_it_ends(tmp_path, capsys):
    """In process: a folder locked by this process is refused to no other call of it
    (run_case is re-entrant for its caller's lock), released when run_case returns; a
    refused run (bad case) releases it too."""
    from coupling import runfolder
    out = tmp_path / "o"
    out.mkdir()
    assert runfolder.lock_run_folder(out) is True
    assert runfolder.lock_run_folder(out) is False  # this process holds it already
    runfolder.unlock_run_folder(out)
    code, err = fe2dem(["run", str(ELASTIC), "--out", str(out), "--quiet"], capsys)
    assert code == 0, err
    assert os.path.realpath(out) not in runfolder._FOLDER_LOCKS
    code, err = fe2dem(["run", str(ELASTIC), "--out", str(out), "--quiet"], capsys)
    one_error(code, err, "exists and is not empty")  # refused: no --force
    assert os.path.realpath(out) not in runfolder._FOLDER_LOCKS
    # another process can take it now
    probe = subprocess.run([sys.executable, "-c", (
        "import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDONLY); "
        "fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)"), str(out)], capture_output=True)
    assert probe.returncode == 0, probe.stderr


# --- items 6, 19: signals during a long REV call; bounded work ------------------------------

SLOW_REV_CASE = """\
name = "slow_rev"
[mesh]
element = "Q1"
width = 0.05
height = 0.1
nx = 1
ny = 1
[material]
kind = "rev"
particles = 30
realizations = 1
seed = 1
chi_star = 2.0
inertial_number = {inertial}
max_load_steps = 10000000
[loading]
confining_pressure = 20.0e6
platens = "rough"
axial_strain = [-0.004]
[steps]
initial_increment = 0.0002
min_increment = 1.0e-5
max_increment = 0.0002
[newton]
rtol = 1.0e-4
atol = 1.0
max_iterations = 12
"""


def test_a_second_signal_inside_a_long_rev_call_is_interrupted_130_checkpoint_intact(tmp_path):
    """Step 1's REV call takes millions of DEM steps (a tiny inertial number): the first
    SIGTERM is acknowledged from inside the kernel, the second stops the run within
    seconds: 'interrupted', exit 130, no traceback, the step-0 checkpoint byte for byte
    as it was (was: still running 60 s after the signals; or a SystemError, exit 1)."""
    case = tmp_path / "slow.toml"
    case.write_text(SLOW_REV_CASE.format(inertial=1e-7))
    out = tmp_path / "o"
    log = tmp_path / "stderr"
    with open(log, "w") as err:
        run = subprocess.Popen([sys.executable, "-m", "coupling.cli", "run", str(case),
                                "--out", str(out), "--quiet", "--checkpoint-every", "1"],
                               stdout=subprocess.DEVNULL, stderr=err)
    try:
        wait_rows(out / "steps.csv", 2, run, timeout=300)  # step 0 and its checkpoint
        manifest = out / "checkpoint" / "manifest.json"
        while not manifest.exists():
            time.sleep(0.05)
        time.sleep(1.0)  # inside step 1's first REV call
        checkpoint = snapshot(out / "checkpoint")
        run.send_signal(signal.SIGTERM)
        end = time.monotonic() + 60
        while "SIGTERM received" not in log.read_text():
            assert time.monotonic() < end and run.poll() is None, log.read_text()
            time.sleep(0.05)
        t0 = time.monotonic()
        run.send_signal(signal.SIGTERM)
        run.wait(timeout=60)
        assert time.monotonic() - t0 < 10
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    stderr = log.read_text()
    assert stderr.splitlines()[0].startswith("fe2dem: SIGTERM received"), stderr
    stderr = "\n".join(stderr.splitlines()[1:])
    assert run.returncode == 130, stderr
    lines = [l for l in stderr.splitlines() if l.strip()]
    assert lines[0] == "fe2dem: error: interrupted", stderr
    assert "Traceback" not in stderr and "SystemError" not in stderr
    assert snapshot(out / "checkpoint") == checkpoint
    assert (out / "steps.csv").read_bytes().count(b"\n") == 2  # header and step 0


def test_an_interrupt_raised_inside_a_kernel_call_is_an_interrupt():
    """A KeyboardInterrupt that reached the caller as numba's SystemError ('returned a
    result with an exception set') is 'interrupted', 130, not an internal failure."""
    from coupling.errors import describe
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("CPUDispatcher(<function _multifrontal>) returned a result "
                              "with an exception set") from exc
    except SystemError as exc:
        assert describe(exc) == ("interrupted", 130)
    assert describe(SystemError("other"))[1] == 1


def test_the_dem_loop_leaves_on_an_interrupt_within_its_poll_interval():
    """In process: a 10^8-step call is left within a second of a SIGALRM whose handler
    raises KeyboardInterrupt (the kernel visits the interpreter every POLL_EVERY steps)."""
    from rev import CellControl, run
    from rev.engine import POLL_EVERY
    from rev.params import BondParams, ParticleParams
    from rev import prepare
    a = prepare(ParticleParams(n_particles=30), bonds=BondParams(chi_star=2.0), sigma0=20e6,
                seed=1)

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.5)
        t0 = time.monotonic()
        try:
            run(a.copy(), CellControl.isotropic(20e6), 100_000_000)
            raise AssertionError("the call was not interrupted")
        except KeyboardInterrupt:
            pass
        assert time.monotonic() - t0 < 1.5
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert POLL_EVERY <= 1024


def test_work_that_cannot_reach_its_target_is_refused(tmp_path, capsys):
    """Loops bounded by stated budgets (issue 36, item 6): one error line naming the key
    and its range, nothing written."""
    slow = SLOW_REV_CASE.format(inertial=1e-3)
    elastic = ELASTIC.read_text()
    cases = {
        "min_load_steps": (slow.replace("max_load_steps = 10000000",
                                        "min_load_steps = 1000000000\nmax_load_steps = "
                                        "1000000000"),
                           "'material.min_load_steps' = 1000000000 is out of range: valid "
                           "is [1, 10000000]"),
        "relax_tol": (slow.replace("max_load_steps = 10000000",
                                   "relax_tol = 1e-300\nrelax_max_steps = 1000000000000"),
                      "'material.relax_tol' = 1e-300 is out of range: valid is [1e-10, 1]"),
        "relax_max_steps": (slow.replace("max_load_steps = 10000000",
                                         "relax_max_steps = 1000000000000"),
                            "'material.relax_max_steps' = 1000000000000 is out of range: "
                            "valid is [1, 10000000]"),
    }
    tiny = elastic.replace("initial_increment = 2.5e-3", "initial_increment = 1e-12").replace(
        "min_increment = 1.0e-6", "min_increment = 1e-12\nmax_increment = 1e-12")
    assert "max_increment = 1e-12" in tiny
    cases["increment"] = (tiny, "max_increment = 1e-12: the load program's path of")
    for name, (text, words) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.toml"
        path.write_text(text)
        code, err = fe2dem(["run", str(path), "--out", str(tmp_path / "o")], capsys)
        one_error(code, err, words)
        assert not (tmp_path / "o").exists()


# --- item 7: a stopped MPI rank ----------------------------------------------------------

def _rank_of(marker: str, rank: int, timeout=60.0) -> int:
    """The pid of MPI rank ``rank`` of the launch whose environment holds ``marker``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            if marker.encode() in env and f"PMI_RANK={rank}".encode() in env:
                return int(pid)
        time.sleep(0.1)
    raise AssertionError(f"no rank {rank} found")


def test_a_stopped_worker_rank_is_one_error_line_and_ends_the_run(tmp_path):
    """SIGSTOP to rank 1 after its third committed step: rank 0 stops waiting once
    FE2DEM_RANK_TIMEOUT (2 s here) past its own share, says which rank did not answer,
    and the launch ends (MPI_Abort: the stopped rank included) instead of hanging."""
    from rev_cases import mpiexec
    case = tmp_path / "long.toml"
    case.write_text(SLOW_REV_CASE.format(inertial=1e-3).replace("ny = 1", "ny = 2")
                    .replace("axial_strain = [-0.004]", "axial_strain = [-0.03]"))
    out = tmp_path / "o"
    marker = f"FE2DEM_TEST_MARK={os.getpid()}-{time.monotonic_ns()}"
    env = dict(os.environ, FE2DEM_RANK_TIMEOUT="2", **dict([marker.split("=", 1)]))
    run = subprocess.Popen([mpiexec(), "-n", "2", sys.executable, "-m", "coupling.cli", "run",
                            str(case), "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env=env)
    worker = None
    try:
        worker = _rank_of(marker, 1)
        wait_rows(out / "steps.csv", 4, run, timeout=300)
        os.kill(worker, signal.SIGSTOP)
        t0 = time.monotonic()
        stdout, stderr = run.communicate(timeout=120)
        waited = time.monotonic() - t0
    finally:
        if run.poll() is None:
            run.kill()
        if worker is not None:
            try:
                os.kill(worker, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert run.returncode != 0 and waited < 60, (waited, stderr)
    lines = [l for l in stderr.splitlines() if l.startswith("fe2dem:")]
    assert len(lines) == 1, stderr
    assert lines[0].startswith("fe2dem: error: MPI rank(s) 1 did not answer"), stderr
    assert "a failure inside fe2dem" not in lines[0]
    assert "FE2DEM_RANK_TIMEOUT = 2 s" in lines[0]


def test_a_bad_rank_timeout_is_refused_naming_the_variable(monkeypatch):
    from coupling.farm import rank_timeout
    for bad in ("0", "-1", "nan", "inf", "soon"):
        monkeypatch.setenv("FE2DEM_RANK_TIMEOUT", bad)
        try:
            rank_timeout()
            raise AssertionError(bad)
        except ValueError as exc:
            assert str(exc).startswith(f"FE2DEM_RANK_TIMEOUT = {bad!r} is out of range")
    monkeypatch.setenv("FE2DEM_RANK_TIMEOUT", "1.5")
    assert rank_timeout() == 1.5
    monkeypatch.delenv("FE2DEM_RANK_TIMEOUT")
    assert rank_timeout() == 600.0


# --- item 16 (rest): one-process commands under mpiexec ----------------------------------

def test_rev_biaxial_and_compare_under_mpiexec_are_one_refusal_and_write_nothing(tmp_path):
    """``mpiexec -n 2 fe2dem rev biaxial`` ran the whole test twice into one folder."""
    from rev_cases import mpiexec
    for argv, words in ((["rev", "biaxial", "--particles", "40", "--out", "rb"],
                         "fe2dem rev biaxial runs in one process"),
                        (["compare", str(tmp_path), "--out", "cmp"],
                         "fe2dem compare runs in one process")):
        proc = subprocess.run([mpiexec(), "-n", "2", sys.executable, "-m", "coupling.cli",
                               *argv], capture_output=True, text=True, timeout=120,
                              cwd=tmp_path)
        one_error(proc.returncode, proc.stderr, words, "2 ranks")
        assert sorted(os.listdir(tmp_path)) == []

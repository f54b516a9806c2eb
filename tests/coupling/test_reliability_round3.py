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
    from coupling import driver
    out = tmp_path / "o"
    out.mkdir()
    assert driver.lock_run_folder(out) is True
    assert driver.lock_run_folder(out) is False  # this process holds it already
    driver.unlock_run_folder(out)
    code, err = fe2dem(["run", str(ELASTIC), "--out", str(out), "--quiet"], capsys)
    assert code == 0, err
    assert os.path.realpath(out) not in driver._FOLDER_LOCKS
    code, err = fe2dem(["run", str(ELASTIC), "--out", str(out), "--quiet"], capsys)
    one_error(code, err, "exists and is not empty")  # refused: no --force
    assert os.path.realpath(out) not in driver._FOLDER_LOCKS
    # another process can take it now
    probe = subprocess.run([sys.executable, "-c", (
        "import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDONLY); "
        "fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)"), str(out)], capture_output=True)
    assert probe.returncode == 0, probe.stderr

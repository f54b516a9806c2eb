"""What ``fe2dem run`` prints while it runs (:mod:`coupling.progress`): on a terminal every
committed step's line stays on screen under a live line that is erased at the end; off a
terminal one line per step and a line during a long step; the ETA from the material
evaluations per unit load, called a guess while it is one."""
import csv
import fcntl
import io
import os
import pty
import struct
import sys
import termios
import threading
from pathlib import Path

import pytest

from coupling import cli
from coupling.progress import CLEAR, Progress

CASES = Path(__file__).resolve().parents[2] / "cases"


def screen(raw: str, columns: int) -> list[str]:
    """The lines a terminal of ``columns`` columns shows (scrollback included) after
    ``raw``: printable characters overwrite at the cursor and wrap at the right margin
    (deferred, as xterm does), CR returns to column 0, LF starts the next line, ESC [ K
    erases from the cursor to the end of the line; any other escape is an error."""
    rows, row, col, pending = [[]], 0, 0, False
    i = 0
    while i < len(raw):
        ch = raw[i]
        if ch == "\x1b":
            assert raw[i:i + 3] == "\x1b[K", f"unexpected escape {raw[i:i + 8]!r}"
            del rows[row][col:]
            pending = False
            i += 3
            continue
        if ch == "\r":
            col, pending = 0, False
        elif ch == "\n":
            row, col, pending = row + 1, 0, False  # the pty maps LF to CR LF
            if row == len(rows):
                rows.append([])
        else:
            if pending:
                row, col, pending = row + 1, 0, False
                if row == len(rows):
                    rows.append([])
            line = rows[row]
            line.extend(" " * (col + 1 - len(line)))
            line[col] = ch
            if col == columns - 1:
                pending = True
            else:
                col += 1
        i += 1
    return ["".join(r).rstrip() for r in rows]


def test_screen_emulator_erases_and_wraps():
    assert screen("abc\r\x1b[Kxy\n12345678", 5) == ["xy", "12345", "678"]
    assert screen("abcde\r\x1b[Kz", 5) == ["z"]  # a full row: the cursor stays on it


def test_every_committed_step_stays_on_a_terminal_under_an_erased_live_line(tmp_path,
                                                                           monkeypatch):
    """``fe2dem run`` on a pseudo-terminal: at the end the screen holds each committed
    step's line, in order, once, whole (read back as the terminal lays it out), and no
    live line; while it ran, the live line followed Newton with a bar over the load."""
    case = tmp_path / "soft.toml"
    case.write_text((CASES / "biaxial_softening.toml").read_text()
                    + "\n[output]\nxdmf = false\nfigures = false\n")
    columns = 120
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, columns, 0, 0))
    chunks = []

    def read():
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the slave side is closed
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    tty = os.fdopen(slave, "w", buffering=1, encoding="utf-8")
    monkeypatch.setattr(sys, "stdout", tty)
    monkeypatch.delenv("COLUMNS", raising=False)
    try:
        code = cli.main(["run", str(case), "--out", str(tmp_path / "run")])
    finally:
        monkeypatch.setattr(sys, "stdout", sys.__stdout__)
        tty.close()
        reader.join(10)
        os.close(master)
    assert code == 0
    raw = b"".join(chunks).decode("utf-8")
    shown = screen(raw, columns)
    text = "".join(shown)  # a permanent line wider than the terminal is wrapped
    steps = list(csv.DictReader(open(tmp_path / "run" / "steps.csv")))[1:]
    assert len(steps) >= 5
    positions = []
    for r in steps:
        line = (f"step {int(r['step']):4d}  axial strain {float(r['axial_strain']):+.4e}  "
                f"reaction {float(r['top_reaction']):+.4e} N/m  it {int(r['iterations']):2d}  "
                f"cuts {r['cuts']}  {r['reason']}  residual "
                f"{float(r['stress_residual']):.3g} Pa")
        assert text.count(line) == 1, line
        positions.append(text.index(line))
    assert positions == sorted(positions)
    assert [l for l in shown if l][-1].startswith("completed: ")
    assert " in the step" not in text  # the live line is gone
    assert CLEAR in raw and " in the step" in raw and "[####" in raw  # it was drawn
    live = [seg for seg in raw.split(CLEAR) if " in the step" in seg]
    assert all(len(seg.split("\n")[0]) < columns for seg in live)  # never wrapped


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


class Program:
    """A load program 0 → -0.01 over time 0 → 1 (the part :class:`Progress` reads)."""
    duration = 1.0
    targets = (-0.01,)

    def load(self, t):
        return -0.01 * t

    def next_knot(self, t):
        return 1.0


def record(step, t, evaluations, reaction, reason="CONVERGED_RTOL"):
    return {"step": step, "time": t, "axial_strain": -0.01 * t, "top_reaction": reaction,
            "iterations": 3, "cuts": 0, "reason": reason, "stress_residual": 12.5,
            "relative_residual": 1e-9, "material_evaluations": evaluations}


def test_off_a_terminal_one_line_per_step_and_one_during_a_long_step():
    clock, log = Clock(), io.StringIO()
    p = Progress(log, Program(), clock=clock, heartbeat=30.0)
    p.on_step(record(0, 0.0, 1, 1e6))
    row = {"step": 1, "attempt": 1, "load": -1e-3, "relative_residual": 1e-3,
           "stress_residual": 2.5e4}
    for it, now in enumerate((10.0, 25.0, 31.0, 50.0, 62.0, 70.0)):  # a 70 s step
        clock.now = now
        p.on_iteration({**row, "iteration": it})
    clock.now = 75.0
    p.on_step(record(1, 0.1, 6, 2e6))
    lines = log.getvalue().splitlines()
    assert [l.split("Newton it")[1].split()[0] for l in lines[:-1]] == ["2", "4"]  # 31, 62 s
    assert "1m02s in the step" in lines[1] and "2.5e+04 Pa" in lines[1]
    assert lines[-1].startswith("step    1  axial strain") and "\r" not in log.getvalue()


def test_the_eta_follows_the_evaluations_per_unit_load_past_the_peak():
    """2 s per material evaluation (the first step 20 s: warming up, left out of the pace);
    1 evaluation per 0.1 of load up to the peak, 4 after:
    once 3 steps past the peak are measured the ETA is 4 × 2 s per 0.1 of the load left,
    not called a guess; before, it is one and says why."""
    clock, log = Clock(), io.StringIO()
    p = Progress(log, Program(), clock=clock)
    p.on_step(record(0, 0.0, 1, 1e6))
    assert p.eta()[1] == "no step yet"
    t, reaction = 0.0, 1e6
    for step in range(1, 4):  # rising: pre-peak pace
        t, reaction = t + 0.1, reaction + 1e6
        clock.now += 20.0 if step == 1 else 2.0
        p.on_step(record(step, t, 1, reaction))
    seconds, why = p.eta()
    assert why == "pre-peak pace" and seconds == pytest.approx(0.7 / 0.1 * 2.0)
    for step in range(4, 7):  # past the peak: 4 evaluations per step
        t, reaction = t + 0.1, reaction - 1e5
        clock.now += 8.0
        p.on_step(record(step, t, 4, reaction))
        seconds, why = p.eta()
        if step < 6:
            assert why == f"{step - 3} step(s) past the peak measured"
    per_evaluation = 2.0  # wall time per evaluation of every step (but the first)
    assert why is None and seconds == pytest.approx(0.4 / 0.1 * 4 * per_evaluation)
    lines = log.getvalue().splitlines()
    assert "ETA ~" in lines[0] and "(guess: 1 step(s) measured)" in lines[0]
    assert "ETA ~" not in lines[-1] and "ETA " in lines[-1] and "target -0.01" in lines[-1]


def test_a_message_between_two_updates_gets_its_own_line_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True
    out, err = Tty(), Tty()
    p = Progress(out, Program(), clock=Clock(), columns=80)
    p.on_step(record(0, 0.0, 1, 1e6))
    p.on_iteration({"step": 1, "attempt": 1, "iteration": 2, "load": -1e-3,
                    "relative_residual": 1e-3, "stress_residual": 2.5e4})
    print("fe2dem: SIGINT received", file=p.side_stream(err))
    assert err.getvalue() == CLEAR + "fe2dem: SIGINT received\n"  # the live line erased
    print("warning", file=p.side_stream(err))
    assert err.getvalue().endswith("received\nwarning\n")  # once only
    p.on_iteration({"step": 1, "attempt": 1, "iteration": 3, "load": -1e-3,
                    "relative_residual": 1e-3, "stress_residual": 2.5e4})
    live = out.getvalue().split(CLEAR)[-1]
    assert live.startswith("[") and "step 1 attempt 1 it 3: residual 2.5e+04 Pa" in live
    assert len(live) == 79  # cut to the terminal's width: a wrapped line cannot be erased
    p.close()
    assert out.getvalue().endswith(live + CLEAR)  # erased at the end


def test_the_default_heartbeat_off_a_terminal_is_at_most_every_ten_seconds():
    """Through a pipe a post-peak step of 20-45 s shows it is alive: a line at the first
    Newton iterate 10 s or more after the last line, none in a short step."""
    clock, log = Clock(), io.StringIO()
    p = Progress(log, Program(), clock=clock)
    p.on_step(record(0, 0.0, 1, 1e6))
    row = {"step": 1, "attempt": 1, "load": -1e-3, "relative_residual": 1e-3,
           "stress_residual": 2.5e4}
    for it, now in enumerate((4.0, 8.0, 11.0, 15.0, 20.0, 22.0, 30.0)):  # a 30 s step
        clock.now = now
        p.on_iteration({**row, "iteration": it})
    clock.now = 32.0
    p.on_step(record(1, 0.1, 8, 2e6))
    for it, now in enumerate((33.0, 35.0, 38.0)):  # a 7 s step: nothing during it
        clock.now = now
        p.on_iteration({**row, "step": 2, "iteration": it})
    clock.now = 39.0
    p.on_step(record(2, 0.2, 4, 3e6))
    lines = log.getvalue().splitlines()
    assert [l.split("Newton it")[1].split()[0] for l in lines if "Newton it" in l] == \
        ["2", "5"]  # at 11 s and 22 s
    assert [l.split()[1] for l in lines if l.startswith("step ")] == ["1", "2"]
    assert len(lines) == 4


def _compile_watch(stream, clock, columns=None):
    from rev.jit_cache import CompileWatch
    return CompileWatch(stream, after=2.0, tick=3600.0, clock=clock,  # no tick in the test
                        columns=columns)


def test_a_compile_is_said_with_its_seconds_on_a_terminal_and_its_time_at_the_end():
    """A compile of 4 s (numba's compile events stood in for, the clock given): on a
    terminal the live line counts the seconds once 2 s have passed, cut to the terminal's
    width, and the end line replaces it; off a terminal one line when it is said and one
    at the end; a compile shorter than 2 s is not said; a block left by an interrupt says
    it stopped."""
    from rev.jit_cache import COMPILING, ONCE

    class Tty(io.StringIO):
        def isatty(self):
            return True
    clock, tty = Clock(), Tty()
    with _compile_watch(tty, clock, columns=60) as watch:
        watch.on_compile_start()  # a kernel, and one it calls
        watch.on_compile_start()
        for clock.now in (1.0, 3.0, 4.0):
            watch.update()
        watch.on_compile_end()
        watch.on_compile_end()
    raw = tty.getvalue()
    shown = raw.split(CLEAR)[1:]
    assert shown[:2] == [f"compiling the DEM kernels (numba) ... {t} s ({ONCE})"[:59]
                         for t in (3, 4)]  # cut to 59 columns: never wrapped, erasable
    assert shown[-1].startswith("compiled the DEM kernels in 4 s (1 kernel, cached in ")
    assert [l for l in screen(raw, 60) if l] == screen(shown[-1].rstrip("\n"), 60)
    clock, log = Clock(), io.StringIO()
    with _compile_watch(log, clock) as watch:
        watch.on_compile_start()
        for clock.now in (1.0, 3.0, 4.0, 65.0):
            watch.update()
        watch.on_compile_end()
        watch.on_compile_start()  # a second kernel
        watch.on_compile_end()
    assert log.getvalue().splitlines() == [
        f"{COMPILING} ...", log.getvalue().splitlines()[1]]
    assert log.getvalue().splitlines()[1].startswith("compiled the DEM kernels in 65 s "
                                                     "(2 kernels, cached in ")
    clock, log = Clock(), io.StringIO()
    with _compile_watch(log, clock) as watch:  # 1.5 s: not said
        watch.on_compile_start()
        clock.now = 1.5
        watch.on_compile_end()
    assert log.getvalue() == "" and watch.compiled == 1 and not watch.announced
    clock, tty = Clock(), Tty()
    with pytest.raises(KeyboardInterrupt):
        with _compile_watch(tty, clock) as watch:
            watch.on_compile_start()
            clock.now = 12.0
            raise KeyboardInterrupt
    assert screen(tty.getvalue(), 400)[0] == "compiling the DEM kernels: stopped after 12 s"


def test_numba_compiling_is_said_and_a_kernel_loaded_from_its_cache_is_not(tmp_path):
    """The detection is numba's own: a kernel compiled (an empty cache) is said, with the
    time it took; the same kernel in a second process, loaded from the cache, says
    nothing and counts no compile."""
    import subprocess
    import textwrap
    script = tmp_path / "kernel.py"
    script.write_text(textwrap.dedent("""
        import sys
        from numba import njit
        from rev.jit_cache import CompileWatch
        @njit(cache=True)
        def twice(x):
            return 2.0 * x
        with CompileWatch(sys.stdout, after=0.0, tick=0.01) as watch:
            assert twice(1.5) == 3.0
        print("compiled", watch.compiled)
    """))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    runs = [subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                           env=env, cwd=CASES.parent, timeout=120) for _ in range(2)]
    assert [r.returncode for r in runs] == [0, 0], runs[0].stderr + runs[1].stderr
    from rev.jit_cache import COMPILING
    first = runs[0].stdout.splitlines()
    assert first[0] == f"{COMPILING} ..." and first[2] == "compiled 1"
    assert first[1].startswith("compiled the DEM kernels in ") and \
        f"(1 kernel, cached in {tmp_path / 'cache'}" in first[1]
    assert runs[1].stdout.splitlines() == ["compiled 0"]


SEND_SIGINT = """
import os, signal, sys
from coupling import cli, progress
live = progress.Progress.on_iteration
def on_iteration(self, row):
    live(self, row)  # the live line is drawn, then Ctrl-C comes, in the middle of step 3
    if row["step"] == 3 and not os.environ.get("SENT"):
        os.environ["SENT"] = "1"
        os.kill(os.getpid(), signal.SIGINT)
progress.Progress.on_iteration = on_iteration
sys.exit(cli.main(sys.argv[1:]))
"""


def test_ctrl_c_on_a_terminal_is_said_on_its_own_line_exits_130_and_resume_continues(
        tmp_path):
    """``fe2dem run`` on a pseudo-terminal gets SIGINT while the live line is drawn: the
    message starts a line of its own (the live line erased first), the run checkpoints
    and exits 130, and ``--resume`` completes it: the records of a run never interrupted,
    timing columns aside."""
    import subprocess
    case = tmp_path / "soft.toml"
    case.write_text((CASES / "biaxial_softening.toml").read_text()
                    + "\n[output]\nxdmf = false\nfigures = false\n")
    script = tmp_path / "send_sigint.py"
    script.write_text(SEND_SIGINT)
    columns = 120
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, columns, 0, 0))
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    proc = subprocess.Popen([sys.executable, str(script), "run", str(case), "--out",
                             str(tmp_path / "run")], stdin=slave, stdout=slave, stderr=slave,
                            env=env, cwd=CASES.parent)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child has closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    code = proc.wait(timeout=120)
    os.close(master)
    raw = b"".join(chunks).decode("utf-8")
    assert code == 130, raw
    said = [l for l in screen(raw, columns) if "SIGINT received" in l]
    assert len(said) == 1 and said[0].startswith("fe2dem: SIGINT received: writing a "
                                                 "checkpoint"), raw
    before = raw[:raw.index("fe2dem: SIGINT")]
    assert before.endswith(CLEAR) and " in the step" in before.split("\n")[-1]  # it erased
    shown = screen(raw, columns)
    assert any(l.startswith("fe2dem: continue with: fe2dem run --resume ") for l in shown)
    assert not any(" in the step" in l for l in shown)
    assert cli.main(["run", "--resume", str(tmp_path / "run"), "--quiet"]) == 0
    assert cli.main(["run", str(case), "--out", str(tmp_path / "fresh"), "--quiet"]) == 0

    def rows(folder, name):
        with open(folder / name) as fh:
            return [{k: v for k, v in r.items()
                     if k not in ("wall_time", "t_material", "t_assembly_solve")}
                    for r in csv.DictReader(fh)]
    for name in ("steps.csv", "newton.csv", "attempts.csv"):
        assert rows(tmp_path / "run", name) == rows(tmp_path / "fresh", name), name
    interrupted = rows(tmp_path / "run", "steps.csv")
    assert len(interrupted) == 8  # step 0 and 7 steps: it went on past step 3

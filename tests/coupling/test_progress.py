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

from coupling import driver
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
        code = driver.main(["run", str(case), "--out", str(tmp_path / "run")])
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

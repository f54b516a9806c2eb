"""What ``fe2dem run`` prints while it runs: :class:`Progress`, a step observer.

Every committed step gets one permanent line (step, axial strain, reaction [N/m], Newton
iterations, cuts, the step's reason, its residual as a stress [Pa] and relative, the
residual floor [N/m, the unit of the force residual ‖R‖] with its relative value when the
step was accepted at one, the target of the current leg, the share of the load program
done and an ETA); a refused (cut) attempt gets one permanent line as it happens. Nothing
printed is ever overwritten:

- on a terminal, one live line below the permanent ones follows every Newton iteration:
  a bar over the load program, the step, attempt and iteration, the residual, the time
  spent in the step and the ETA; it is erased (never scrolled away) before each permanent
  line and redrawn after it, cut to the terminal's width, and erased when the run ends;
- elsewhere (a pipe, a log): the permanent lines only, and during a long step one line
  every :data:`HEARTBEAT` seconds at most (at the first Newton iteration past it): step,
  attempt, iteration, residual, time in the step.

The ETA is the remaining load (program time) × the material evaluations per unit load
(REV calls) × this process's wall time per material evaluation (over its steps but the
first, which pays for warming up: kernels compiled on first use). Evaluations per unit
load are measured over the steps since the peak of |reaction| once a peak has been passed
(post-peak steps cost more than pre-peak ones), else over every step of this process. It
is printed ``ETA ~3m10s (guess: ...)`` while it is one: fewer than :data:`MEASURED` steps
in that window, or no peak passed yet (``pre-peak pace``: the steps past a peak, if one
comes, cost more).

:meth:`Progress.side_stream` wraps another stream (stderr) for messages that arrive between
two updates (a signal's, a warning): on a terminal the live line is erased first, so the
message gets its own line.

Before a REV run prepares its REVs, :func:`warm_up_kernels` compiles (or, cached, loads)
the DEM kernels on a REV of 20 spheres under :class:`rev.jit_cache.CompileWatch`: a
compile (the first run of a checkout or version, about a minute or two) is said as it
happens, with the seconds elapsed on a terminal, and timed, instead of ~35 s of silence in
"preparing N REVs" and ~2 min more inside step 1. ``fe2dem warmup [CASE]`` does it ahead.
"""
from __future__ import annotations

import math
import os
import shutil
import time

__all__ = ["Progress", "duration", "warm_up_kernels", "HEARTBEAT", "MEASURED"]

HEARTBEAT = 10.0  # [s] at most between two lines during a long step, off a terminal
MEASURED = 3  # steps in the ETA's window before it is no longer called a guess
BAR = 16  # characters of the live line's progress bar
CLEAR = "\r\033[K"  # carriage return, erase to the end of the line


def duration(seconds: float) -> str:
    """``1h02m``, ``3m05s``, ``42s``; ``?`` when not finite."""
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s" if m else f"{s}s"


def _is_tty(stream) -> bool:
    try:
        return bool(stream is not None and stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class _SideStream:
    """A stream (stderr) whose writes first erase :class:`Progress`'s live line on a
    terminal, so that a message printed between two updates starts a line of its own."""

    def __init__(self, progress: Progress, stream):
        self._progress, self._stream = progress, stream

    def write(self, text: str) -> int:
        if text and self._progress._live:
            self._progress._live = False
            self._stream.write(CLEAR)
        return self._stream.write(text)

    def flush(self) -> None:
        self._stream.flush()

    def isatty(self) -> bool:
        return _is_tty(self._stream)


class Progress:
    """Step observer printing the progress of a run to ``stream`` (None: nothing); see the
    module docstring. ``program``: the :class:`fem.LoadProgram` (for the target, the share
    done and the ETA). ``clock``: seconds (wall time); ``heartbeat``: seconds between two
    lines during a step off a terminal; ``columns``: the terminal's width (default: asked
    of the terminal)."""

    def __init__(self, stream, program=None, *, clock=time.perf_counter,
                 heartbeat: float = HEARTBEAT, columns: int | None = None):
        self.stream = stream
        self.program = program
        self.tty = _is_tty(stream)
        self.clock = clock
        self.heartbeat = float(heartbeat)
        self.columns = columns
        self._live = False  # the live line is on screen (terminal only)
        self._steps = []  # (time, evaluations, |reaction|) of each step this process ran
        self._t0 = None  # clock at this process's first state (step 0 or the resumed one)
        self._time0 = None  # its program time
        self._evaluations = 0  # material evaluations of the steps since then
        self._step_start = clock()  # clock when the current step began
        self._last_line = clock()  # clock of the last line printed (off a terminal)
        self._last = None  # the last committed record
        self._t_last = None  # clock at its commit

    # --- printing ---------------------------------------------------------------------

    def _permanent(self, line: str) -> None:
        if self.tty:
            self.stream.write(CLEAR if self._live else "")
            self._live = False
        print(line, file=self.stream, flush=True)
        self._last_line = self.clock()

    def _show_live(self, text: str) -> None:
        width = self.columns or _columns(self.stream)
        text = text[:max(width - 1, 10)]  # a wrapped line could not be erased
        self.stream.write(CLEAR + text)
        self.stream.flush()
        self._live = True

    def side_stream(self, stream):
        """``stream`` wrapped so that what is written to it starts on a line of its own."""
        return _SideStream(self, stream) if self.tty and stream is not None else stream

    # --- where the run stands ---------------------------------------------------------

    def _share(self, t: float) -> float:
        end = self.program.duration if self.program is not None else 0.0
        return min(1.0, max(0.0, t / end)) if end else 1.0

    def eta(self) -> tuple[float, str | None]:
        """(seconds left, why it is a guess or None) from the steps committed so far."""
        if self.program is None or self._last is None or not self._steps:
            return float("nan"), "no step yet"
        left = self.program.duration - float(self._last["time"])
        if left <= 0:
            return 0.0, None
        # wall time per evaluation: this process's steps but its first (which pays for
        # warming up: numba compiling the kernels it meets first, caches filling)
        pace = self._steps[1:] if len(self._steps) > 1 else self._steps
        spent, done = sum(s[3] for s in pace), sum(s[1] for s in pace)
        if done <= 0 or spent <= 0:
            return float("nan"), "no step yet"
        per_evaluation = spent / done
        reactions = [s[2] for s in self._steps]
        peak = max(range(len(reactions)), key=reactions.__getitem__)
        past_peak = reactions[-1] < reactions[peak]
        window = self._steps[peak:] if past_peak else self._steps
        start = window[0] if past_peak else (self._time0, 0, 0.0)
        measured = self._steps[peak + 1:] if past_peak else self._steps
        load = float(window[-1][0]) - float(start[0])
        evaluations = sum(s[1] for s in measured)
        if load <= 0 or evaluations <= 0:
            return float("nan"), "no step yet"
        why = None
        if len(measured) < MEASURED:
            why = f"{len(measured)} step(s) {'past the peak ' if past_peak else ''}measured"
        elif not past_peak:
            why = "pre-peak pace"
        return left * evaluations / load * per_evaluation, why

    def _eta_text(self) -> str:
        seconds, why = self.eta()
        if why is None:
            return f"ETA {duration(seconds)}"
        return f"ETA ~{duration(seconds)} (guess: {why})"

    def _where(self, record) -> str:
        if self.program is None:
            return ""
        t, end = float(record["time"]), self.program.duration
        target = self.program.load(self.program.next_knot(t)) if t < end else \
            self.program.targets[-1]
        return f"  target {target:+.4g}  {100.0 * self._share(t):5.1f}%  {self._eta_text()}"

    def _bar(self) -> str:
        share = self._share(float(self._last["time"])) if self._last is not None else 0.0
        full = int(round(BAR * share))
        return f"[{'#' * full}{'.' * (BAR - full)}] {100.0 * share:5.1f}%"

    # --- observer ---------------------------------------------------------------------

    def on_step(self, record, state=None):
        now = self.clock()
        if self._t0 is None:  # step 0, or a resumed run's first step: the clock starts
            self._t0, self._time0 = now, float(record["time"])
            self._last, self._t_last, self._step_start = record, now, now
            if record["step"] == 0 or self.stream is None:
                return
            self._permanent(self.step_line(record) + self._where(record))
            return
        if self.stream is None:
            return
        wall = now - self._t_last
        self._last, self._t_last = record, now
        evaluations = int(record.get("material_evaluations") or 0)
        self._evaluations += evaluations
        self._steps.append((float(record["time"]), evaluations,
                            abs(float(record["top_reaction"])), wall))
        self._permanent(self.step_line(record) + self._where(record))
        self._step_start = now
        if self.tty and self._share(float(record["time"])) < 1.0:
            self._show_live(f"{self._bar()} step {record['step'] + 1:d} starting  "
                            f"{self._eta_text()}")

    def step_line(self, record) -> str:
        """The permanent line of a committed step (without target, share and ETA)."""
        line = (f"step {record['step']:4d}  axial strain {record['axial_strain']:+.4e}  "
                f"reaction {record['top_reaction']:+.4e} N/m  it {record['iterations']:2d}  "
                f"cuts {record['cuts']}  {record['reason']}  residual "
                f"{_num(record.get('stress_residual'))} Pa "
                f"(relative {_num(record.get('relative_residual'), '.2e')})")
        floor = record.get("floor")
        if isinstance(floor, (int, float)) and floor and math.isfinite(floor):
            line += f"  floor {floor:.3g} N/m"
            norm, rel = record.get("residual_norm"), record.get("relative_residual")
            if isinstance(norm, float) and isinstance(rel, float) and norm > 0 \
                    and math.isfinite(rel):
                line += f" (relative {floor * rel / norm:.2e})"
        if record.get("jump_stress"):
            line += f"  jump {record['jump_stress']:.3g} Pa"
        return line

    def on_iteration(self, row):
        """Terminal: the live line follows Newton. Elsewhere: a line during a long step."""
        if self.stream is None:
            return
        now = self.clock()
        residual = (f"residual {_num(row.get('stress_residual'))} Pa (relative "
                    f"{_num(row.get('relative_residual'), '.2e')})")
        in_step = f"{duration(now - self._step_start)} in the step"
        if self.tty:
            self._show_live(f"{self._bar()} step {row['step']:d} attempt {row['attempt']} "
                            f"it {row['iteration']}: {residual}, {in_step}  "
                            f"{self._eta_text()}  load {row['load']:+.4e}")
        elif now - self._last_line >= self.heartbeat:
            self._permanent(f"  ... step {row['step']:d}  attempt {row['attempt']}  Newton "
                            f"it {row['iteration']:2d}  {residual}  {in_step}  load "
                            f"{row['load']:+.4e}")

    def on_attempt(self, record):
        """A refused (cut) attempt gets a permanent line as it happens."""
        if self.stream is None or record["committed"]:
            return
        why = f" ({record['failure']})" if record.get("failure") else ""
        self._permanent(f"step {record['step']:4d}  attempt {record['attempt']} refused: "
                        f"{record['reason']}{why} after {record['iterations']} iterations "
                        f"at increment {record['increment']:.3g}; cutting")

    def close(self):
        """Erase the live line: what stays on screen is the permanent lines."""
        if self._live:
            self.stream.write(CLEAR)
            self.stream.flush()
            self._live = False


def _columns(stream) -> int:
    """The width of the terminal ``stream`` writes to (``COLUMNS`` first, 100 if unknown)."""
    try:
        return int(os.environ["COLUMNS"])
    except (KeyError, ValueError):
        pass
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, ValueError, OSError):
        return shutil.get_terminal_size((100, 24)).columns


def _num(value, spec: str = ".3g") -> str:
    try:
        return format(float(value), spec)
    except (TypeError, ValueError):
        return "nan"


#: the REV settings this process has warmed the kernels up for (their kernels are in memory)
_WARMED: set = set()


def warm_up_kernels(case: dict, stream):
    """The DEM kernels of the REV case ``case`` (resolved, ``material.kind = "rev"``)
    compiled or loaded, a compile said on ``stream`` (None: silently); returns the
    :class:`rev.jit_cache.CompileWatch` (``compiled``: the kernels numba compiled), or
    None when this process did it already for the same REV settings (the pool's size and
    seeds aside)."""
    from rev.jit_cache import CompileWatch, warm_up
    from rev.point import RevParams
    params = RevParams.from_dict({k: v for k, v in case["material"].items() if k != "kind"})
    sigma0 = case["loading"]["confining_pressure"]
    key = (sigma0,) + tuple(sorted((k, v) for k, v in params.to_dict().items()
                                   if k not in ("particles", "realizations", "seed",
                                                "assignment")))
    if key in _WARMED:
        return None
    with CompileWatch(stream) as watch:
        warm_up(*params.scene(), sigma0=sigma0, rev_params=params)
    _WARMED.add(key)
    return watch

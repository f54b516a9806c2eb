"""The χ* study's design and its runs (``python -m cases.chi_stats``, cases/chi_stats.py):
the χ* values, pools and calibrated δ0, each run's case and folder, whether a folder is
new, finished or to resume, and the launching of the unfinished runs (``fe2dem run``,
``--resume``, ``mpiexec``)."""
from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

#: the cases/ folder
HERE = Path(__file__).resolve().parents[1]
BASE_CASE = HERE / "chi_stats_base.toml"
DEFAULT_OUT = HERE / "chi_stats_results"

#: the design: χ* values, pools (``[material] seed``)
STUDY_CHI = (1.0, 2.0, 3.0, 5.0, 10.0)
STUDY_POOLS = (0, 4, 8)  # spaced by the base case's realizations (4): no shared packing
#: δ0 [m] per χ* for equal FE² strength: χ* = 1 at the default δ0 = 2.5 µm is the
#: reference (its peak, the mean over pools 0-2, is the target). The others are
#: calibrated on FE² runs of this specimen (cases/README.md, "χ* with statistics"):
#: a first δ0 interpolated linearly in δ0 between committed FE² peaks (pool 0), then the
#: study's own runs' mean peak checked against the target (within 3 %), δ0 corrected
#: once if it is off. χ* without an entry have no calibrated δ0 yet: the tool refuses
#: to run them unless one is given (``--delta0 CHI=VALUE``).
#: The calibration runs (pool 0, the study's case cut to 1.1-1.4 %,
#: ``chi_stats_results/calibration/``; pool 0 of χ* = 1 peaks at 9.66 MN/m):
#: χ* = 2: 2.33 µm -> 9.78 MN/m (+1.2 %), from its 10.41 at 2.5 µm;
#: χ* = 3: 1.63 µm -> 9.04 (-6.4 %), corrected to 1.78 µm (cases/README.md);
#: χ* = 5: 1.23 µm -> 10.01 (+3.6 %), 1.18 µm -> 9.70 (+0.5 %);
#: χ* = 10: 1.0 µm -> 14.18, 0.7 µm -> 10.30, 0.65 µm -> 9.83 (+1.7 %).
DELTA0 = {1.0: 2.5e-6, 2.0: 2.33e-6, 3.0: 1.78e-6, 5.0: 1.18e-6, 10.0: 0.65e-6}
#: the equal-strength tolerance of the design
STRENGTH_RTOL = 0.03

TINY_CHI = (1.0, 3.0)
TINY_POOLS = (0, 2)  # two packings per pool: no shared packing
TINY_DELTA0 = {1.0: 2.5e-6, 3.0: 2.5e-6}


class StudyError(Exception):
    """A problem the user can fix (printed as one ``<tool>: error:`` line by the tool that
    caught it: cases.chi_stats, cases.chi_rev)."""


def delta0_arg(text: str) -> tuple[float, float]:
    """``--delta0 CHI=VALUE`` as (χ*, δ0 [m]) (an argparse type)."""
    try:
        chi, value = text.split("=")
        return float(chi), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--delta0 {text!r}: expected CHI=VALUE, e.g. 5=1.2e-6")


def resolve_delta0(known: dict, overrides, chis) -> dict:
    """δ0 [m] per χ*: ``known`` with the ``--delta0`` pairs of ``overrides`` put in (each
    in (0, 1e-3) m); StudyError if a χ* of ``chis`` has none."""
    delta0 = dict(known)
    for chi, value in overrides:
        if not 0 < value < 1e-3:
            raise StudyError(f"--delta0 {chi:g}={value!r}: δ0 must be in (0, 1e-3) m")
        delta0[chi] = value
    missing = [c for c in chis if c not in delta0]
    if missing:
        raise StudyError(f"χ* = {', '.join(f'{c:g}' for c in missing)}: no calibrated "
                         f"δ0 (give one with --delta0 CHI=VALUE)")
    return delta0


# --- the design -----------------------------------------------------------------------

def shared_packings(pools, realizations: int) -> list[tuple[int, int, list[int]]]:
    """The pairs of pools that share packings: pool ``s`` is the packings of seeds
    ``s … s + realizations − 1`` (``rev.point``: realisation k uses seed + k), so two pools
    closer than ``realizations`` share some, placed at other Gauss points. Returns
    ``(a, b, shared seeds)`` for each such pair, ``a < b``."""
    k = max(int(realizations), 1)
    out = []
    ordered = sorted(set(int(s) for s in pools))
    for i, a in enumerate(ordered):
        for b in ordered[i + 1:]:
            common = sorted(set(range(a, a + k)) & set(range(b, b + k)))
            if common:
                out.append((a, b, common))
    return out


def independence_note(pools, realizations: int) -> str:
    """One sentence naming the pools that share packings (their runs are not independent
    samples, which the t-intervals over pools assume), or '' if none do."""
    pairs = shared_packings(pools, realizations)
    if not pairs:
        return ""
    shown = "; ".join(f"{a} and {b} share {', '.join(map(str, c))}" for a, b, c in pairs[:4])
    more = f" (and {len(pairs) - 4} more pairs)" if len(pairs) > 4 else ""
    return (f"pools that share packings (realizations = {realizations}: pool s holds seeds "
            f"s…s+{realizations - 1}): {shown}{more}; their runs are not independent "
            f"samples, so the intervals over pools are too narrow by an unknown factor. "
            f"Pools spaced by {realizations} (e.g. "
            f"{' '.join(str(realizations * i) for i in range(5))}) share none.")


def run_name(chi: float, delta0: float, seed: int) -> str:
    return f"chi{chi:g}_d{delta0 * 1e6:g}um_s{seed}"


def base_case(tiny: bool = False, path: Path = BASE_CASE) -> dict:
    case = tomllib.loads(Path(path).read_text())
    if tiny:  # the smallest specimen with free DOFs and a bonded peak, a short run
        case["mesh"].update(nx=1, ny=2)
        case["material"].update(particles=40, realizations=2)
        case["loading"].update(confining_pressure=5.0e6, axial_strain=[-0.012])
    return case


def run_case(base: dict, chi: float, delta0: float, seed: int) -> dict:
    """The case of one run: ``base`` with χ*, δ0 (normal = tangential) and the pool."""
    case = copy.deepcopy(base)
    case["name"] = "chi_stats_" + run_name(chi, delta0, seed)
    case["material"].update(chi_star=float(chi), delta_n0=float(delta0),
                            delta_t0=float(delta0), seed=int(seed))
    return case


def comparable(case: dict) -> dict:
    """The case with its defaults filled in (an older record lacks keys added since with
    a default that keeps its results), name and [output] aside."""
    from coupling.case import resolve_case
    return {k: v for k, v in resolve_case(copy.deepcopy(case)).items()
            if k not in ("name", "output")}


def folder_state(folder: Path, case: dict) -> str:
    """``new`` (nothing there), ``finished`` (completed or stopped by itself: never run
    again) or ``resume`` (killed or interrupted: continue from its checkpoint). A
    finished folder of another case is an error."""
    if not folder.exists() or not any(folder.iterdir()):
        return "new"
    summary = folder / "summary.json"
    if summary.is_file():
        try:
            verdict = json.loads(summary.read_text()).get("verdict", {}).get("run")
        except (OSError, ValueError):
            verdict = None
        if verdict in ("completed", "stopped"):
            recorded = comparable(tomllib.loads((folder / "case.toml").read_text()))
            case = comparable(case)
            if recorded != case:
                diff = sorted(f"[{s}] {k}" for s in set(recorded) | set(case)
                              if s not in ("name", "output")
                              for k in set(recorded.get(s, {})) | set(case.get(s, {}))
                              if isinstance(recorded.get(s), dict)
                              and recorded.get(s, {}).get(k) != case.get(s, {}).get(k))
                raise StudyError(f"{folder} is a finished run of another case (differs in "
                                 f"{', '.join(diff) or 'its sections'}); move it away or "
                                 f"choose another --out")
            return "finished"
    return "resume"


def command(folder: Path, case_path: Path, state: str, ranks: int) -> list[str]:
    cli = [sys.executable, "-m", "coupling.cli", "run"]
    cmd = cli + (["--resume", str(folder)] if state == "resume"
                 else [str(case_path), "--out", str(folder)]) + ["--quiet"]
    if ranks > 1:
        exe = shutil.which("mpiexec", path=os.path.dirname(sys.executable)) or "mpiexec"
        cmd = [exe, "-n", str(ranks)] + cmd
    return cmd


def plan(out: Path, design: list[tuple[float, float, int]], base: dict) -> list[dict]:
    """Every run of the design with its folder, case and state (:func:`folder_state`)."""
    runs = []
    for chi, delta0, seed in design:
        name = run_name(chi, delta0, seed)
        case = run_case(base, chi, delta0, seed)
        folder = out / "runs" / name
        runs.append(dict(name=name, chi=chi, delta0=delta0, seed=seed, case=case,
                         folder=folder, state=folder_state(folder, case)))
    return runs


def code_version() -> str:
    """The commit of the fe2dem code these runs import, and whether its fem/, rev/ or
    coupling/ differ from it (a run of uncommitted code is not reproducible)."""
    import coupling
    root = Path(coupling.__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--",
                                "fem", "rev", "coupling"], capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return f"{root} (not a git checkout)"
    return f"{root} at {head}" + (" with uncommitted changes in fem/rev/coupling"
                                  if dirty else "")


def execute(runs: list[dict], jobs: int, ranks: int, log=print,
            tool: str = "chi_stats") -> list[dict]:
    """Runs every unfinished run, ``jobs`` at a time; returns their outcomes. Each run's
    output goes to ``OUT/logs/<name>.log``, after a line naming the code it runs; ``tool``
    names the study in the log lines."""
    from coupling.case import dump_toml
    version = code_version() if any(r["state"] != "finished" for r in runs) else ""
    todo = [r for r in runs if r["state"] != "finished"]
    for r in runs:
        if r["state"] == "finished":
            log(f"{tool}: {r['name']}: finished, not run again")
            shutil.rmtree(r["folder"] / "checkpoint", ignore_errors=True)
    outcomes, active = [], []
    with tempfile.TemporaryDirectory(prefix=f"{tool}_") as tmp:
        while todo or active:
            while todo and len(active) < jobs:
                r = todo.pop(0)
                case_path = Path(tmp) / f"{r['name']}.toml"
                case_path.write_text(dump_toml(r["case"]))
                r["folder"].parent.mkdir(parents=True, exist_ok=True)
                logs = r["folder"].parent.parent / "logs"
                logs.mkdir(parents=True, exist_ok=True)
                cmd = command(r["folder"], case_path, r["state"], ranks)
                log(f"{tool}: {r['name']}: "
                    f"{'resumed' if r['state'] == 'resume' else 'started'}")
                fh = open(logs / f"{r['name']}.log", "a")
                fh.write(f"{tool}: {time.strftime('%Y-%m-%d %H:%M:%S')} "
                         f"{' '.join(cmd[-4:])}; code: {version}\n")
                fh.flush()
                proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT,
                                        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
                active.append((r, proc, fh, time.monotonic()))
            for item in list(active):
                r, proc, fh, t0 = item
                if proc.poll() is None:
                    continue
                fh.close()
                active.remove(item)
                ok = folder_state(r["folder"], r["case"]) == "finished"
                if ok:
                    shutil.rmtree(r["folder"] / "checkpoint", ignore_errors=True)
                log(f"{tool}: {r['name']}: exit {proc.returncode} after "
                    f"{time.monotonic() - t0:.0f} s" + ("" if ok else " (not finished)"))
                outcomes.append(dict(name=r["name"], returncode=proc.returncode, finished=ok))
            time.sleep(0.5)
    return outcomes

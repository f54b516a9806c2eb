"""Mutation check of fem/'s acceptance rules: does a test of tests/fem/ catch each loosening?

``python -m bench.mutation_fem [--rev REV] [--only NAME ...] [--maxfail N] [--list]``

Each mutation (:data:`MUTATIONS`) is a textual edit of one acceptance rule in a copy of the
code — a detached ``git worktree`` of ``REV`` (default HEAD) in a temporary folder, never
the live files — after which ``pytest tests/fem/`` runs in that copy (its own
``PYTHONPATH``). A mutation is *caught* when some test fails; the table printed (and
returned) names the failing tests (the first ``--maxfail``). The unmutated copy runs
first and must pass. A mutation whose text is not found exactly once in the copy is
reported as ``site not found`` (the code moved on: update its edit here), never applied
blindly.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name -> (file, text to replace, replacement, what it loosens)
MUTATIONS = {
    "rtol x3": (
        "fem/newton.py", "        if r_k <= o.rtol * ref:\n",
        "        if r_k <= 3 * o.rtol * ref:\n",
        "Newton converges at 3 rtol"),
    "no re-check of the committed state": (
        "fem/strategies.py",
        "    ok = state.finite and np.all(state.status == 0) and relative <= steps.accept_cap and \\\n"
        "        (floor is None or state.residual_norm <= floor.value)\n",
        "    ok = state.finite and np.all(state.status == 0)\n",
        "floor/carry: the re-evaluated state is committed without its cap and floor check"),
    "accept_cap x10": (
        "fem/strategies.py",
        "    if not relative <= steps.accept_cap:\n"
        "        return None, None, None, 0, 0  # above the cap",
        "    if not relative <= 10 * steps.accept_cap:\n"
        "        return None, None, None, 0, 0  # above the cap",
        "floor/carry: the best iterate's cap 10x looser (before the re-check)"),
    "cap x10 after re-evaluation": (
        "fem/strategies.py",
        "np.all(state.status == 0) and relative <= steps.accept_cap and",
        "np.all(state.status == 0) and relative <= 10 * steps.accept_cap and",
        "floor/carry: the re-evaluated state's cap 10x looser"),
    "accept_max_increment x10": (
        "fem/strategies.py",
        "_at_most(attempt.dt, self.steps.accept_max_increment)",
        "_at_most(attempt.dt, 10 * self.steps.accept_max_increment)",
        "floor/carry accept at increments 10x larger"),
    "certificate x10": (
        "fem/strategies.py",
        "again.stress_residual <= steps.certify_factor * jump",
        "again.stress_residual <= 10 * steps.certify_factor * jump",
        "certified: a residual 10x the located jump accepted"),
    "certificate stress cap x10": (
        "fem/strategies.py",
        "best.stress_residual <= steps.accept_stress_cap",
        "best.stress_residual <= 10 * steps.accept_stress_cap",
        "certified: accept_stress_cap 10x looser"),
    "ECnoise agreement x10": (
        "fem/floor.py", "CONSISTENT = 4.0", "CONSISTENT = 40.0",
        "floor: three noise estimates 'agree' within a factor 40"),
    "no repeatability check": (
        "fem/strategies.py",
        "    if not drift <= REPEAT_TOL * max(best.residual_norm, 1e-300):\n",
        "    if False:\n",
        "certified: a response that changes with the call count accepted"),
    "no rate test in the certificate": (
        "fem/strategies.py",
        "    if newton.rate_window and not stopped_converging(",
        "    if False and not stopped_converging(",
        "certified: an attempt still converging when its budget ran out certified"),
    "no rate stop in Newton": (
        "fem/newton.py",
        "        if o.rate_window and stopped_converging(merits, o.rate_window, o.rate_stop):\n",
        "        if False:\n",
        "Newton never stops with DIVERGED_RATE"),
    "no divergence stop": (
        "fem/newton.py",
        "        if o.divergence_factor and r_k > o.divergence_factor * merits[0]:\n",
        "        if False:\n",
        "Newton never stops with DIVERGED_DTOL"),
}


def _pytest(tree: Path, tests, maxfail: int, timeout: float) -> tuple[str, list[str], float]:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rf", "-p",
                               "no:cacheprovider", f"--maxfail={maxfail}", *tests],
                              cwd=tree, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", [], time.perf_counter() - t0
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", proc.stdout, re.M)
    outcome = "pass" if proc.returncode == 0 else ("caught" if failed else
                                                    f"error (exit {proc.returncode})")
    return outcome, failed, time.perf_counter() - t0


def run(rev: str = "HEAD", only=None, maxfail: int = 3, tests=("tests/fem",),
        timeout: float = 1800.0) -> list[dict]:
    """The mutation table: one row per mutation (``name``, ``outcome`` "caught" / "NOT
    caught" / "site not found", ``tests``, ``seconds``), after a baseline row."""
    names = list(MUTATIONS) if not only else list(only)
    tmp = Path(tempfile.mkdtemp(prefix="mutation_fem."))
    tree = tmp / "tree"
    subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(tree), rev],
                   cwd=ROOT, check=True)
    rows = []
    try:
        outcome, failed, seconds = _pytest(tree, tests, maxfail, timeout)
        rows.append({"name": "(unmutated)", "outcome": outcome, "tests": failed,
                     "seconds": seconds})
        print(f"{'(unmutated)':38s} {outcome:16s} {seconds:6.0f} s {' '.join(failed)}",
              flush=True)
        if outcome != "pass":
            raise SystemExit("the unmutated copy does not pass tests/fem: no verdict")
        for name in names:
            path, old, new, _ = MUTATIONS[name]
            file = tree / path
            original = file.read_text()
            if original.count(old) != 1:
                rows.append({"name": name, "outcome": "site not found", "tests": [],
                             "seconds": 0.0})
            else:
                file.write_text(original.replace(old, new))
                try:
                    outcome, failed, seconds = _pytest(tree, tests, maxfail, timeout)
                finally:
                    file.write_text(original)
                rows.append({"name": name, "tests": failed, "seconds": seconds,
                             "outcome": "NOT caught" if outcome == "pass" else outcome})
            r = rows[-1]
            print(f"{name:38s} {r['outcome']:16s} {r['seconds']:6.0f} s "
                  f"{' '.join(r['tests'])}", flush=True)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT)
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rev", default="HEAD", help="the commit whose copy is mutated")
    p.add_argument("--only", nargs="+", choices=list(MUTATIONS), metavar="NAME",
                   help="these mutations only (default: all)")
    p.add_argument("--maxfail", type=int, default=3, help="failing tests named per mutation")
    p.add_argument("--tests", nargs="+", default=["tests/fem"],
                   help="the tests run against each copy (default: tests/fem; a subset is "
                        "quicker, but only tests/fem as a whole says 'NOT caught')")
    p.add_argument("--list", action="store_true", help="list the mutations and exit")
    args = p.parse_args(argv)
    import signal

    def stop(*_):  # a SIGTERM ends pytest and removes the worktree (KeyboardInterrupt)
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, stop)
    if args.list:
        for name, (path, _, _, what) in MUTATIONS.items():
            print(f"{name:38s} {path:20s} {what}")
        return 0
    rows = run(args.rev, args.only, args.maxfail, args.tests)
    return 0 if all(r["outcome"] == "caught" for r in rows[1:]) else 1


if __name__ == "__main__":
    sys.exit(main())

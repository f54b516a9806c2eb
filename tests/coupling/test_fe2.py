"""FE² end to end: tiny specimens of REVs, serial and under mpiexec."""
import csv
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from coupling import driver, rev_points
from coupling.case import load_case
from rev.status import RevStatus
from rev_cases import fields, mpiexec, tiny_case


def read_csv(path, drop=()):
    with open(path) as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


def run_tiny(tmp_path, name, **kw):
    case_file = tmp_path / f"{name}.toml"
    case_file.write_text(tiny_case(**kw))
    out = tmp_path / name
    result = driver.run_case(load_case(case_file), out)
    return result, out


@pytest.mark.parametrize("tangent", ["condensed", "affine", "perturbation"])
def test_tiny_fe2_biaxial_converges_with_each_tangent(tmp_path, tangent):
    result, out = run_tiny(tmp_path, tangent, tangent=tangent)
    assert result.completed, result.message
    steps = read_csv(out / "steps.csv")
    assert float(steps[-1]["axial_strain"]) == pytest.approx(-0.002, rel=1e-9)
    iterations = [int(s["iterations"]) for s in steps[1:]]
    assert all(1 <= it <= 12 for it in iterations)
    newton = read_csv(out / "newton.csv")
    assert len(newton) == sum(it + 1 for it in iterations)  # one row per iterate
    # compression: the top platen pushes down, more than the confinement alone
    assert float(steps[-1]["top_reaction"]) < float(steps[0]["top_reaction"]) < 0
    with h5py.File(out / "fields.h5") as f:
        last = f[f"step{len(steps) - 1}"]
        assert {"mean_damage", "broken_fraction", "coordination", "sigma_zz"} <= set(last)
        np.testing.assert_allclose(last["sigma_zz"][()], -20e6, rtol=0.5)


def test_an_rev_failure_cuts_the_step_and_the_run_still_completes(tmp_path, monkeypatch, capsys):
    real = rev_points.respond
    calls = {"n": 0}

    def flaky(committed, strain, params, **kw):
        r = real(committed, strain, params, **kw)
        calls["n"] += 1
        if calls["n"] == 12:  # one Gauss point fails once, inside the first step
            r.status = RevStatus.NOT_BALANCED
        return r

    monkeypatch.setattr(rev_points, "respond", flaky)
    result, out = run_tiny(tmp_path, "flaky")
    assert result.completed, result.message
    attempts = read_csv(out / "attempts.csv")
    assert attempts[0]["reason"] == "DIVERGED_MATERIAL_FAILURE"
    assert attempts[0]["committed"] == "False"
    assert float(attempts[1]["increment"]) == pytest.approx(0.5 * float(attempts[0]["increment"]))
    assert "REV failure at Gauss point(s)" in capsys.readouterr().err
    steps = read_csv(out / "steps.csv")
    assert int(steps[1]["cuts"]) == 1


def with_fault(monkeypatch, gauss_id, kind):
    """The driver's REV material built with the fault double (:mod:`coupling.faults`)."""
    from functools import partial

    from coupling import material
    from coupling.faults import faulty
    monkeypatch.setattr(material, "rev_factory",
                        partial(material.rev_factory, cells=faulty(gauss_id, kind)))


def test_a_persistent_rev_failure_stops_cleanly_at_the_minimum_increment(tmp_path, monkeypatch):
    with_fault(monkeypatch, 5, "status")
    result, out = run_tiny(tmp_path, "broken")
    assert not result.completed
    assert result.reason.name == "DIVERGED_MATERIAL_FAILURE"
    assert "minimum increment" in result.message
    # the record names the REV's own reason and the Gauss point
    assert "gauss point 5: NOT_BALANCED" in result.message
    assert len(read_csv(out / "steps.csv")) == 1  # only the initial state: nothing committed


def mpirun(n, args, env=None, timeout=300, script=None):
    """``mpiexec -n N python -m coupling.cli ARGS``; ``script``: a file every rank runs
    instead (it calls coupling.cli.main with ARGS itself)."""
    start = [str(script)] if script else ["-m", "coupling.cli"]
    cmd = [mpiexec(), "-n", str(n), sys.executable] + start + args
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


#: fe2dem on every rank, its REV blocks the fault double: Gauss point argv[1] fails as
#: argv[2] (the rest of argv is fe2dem's)
FAULT_SCRIPT = """
import functools, sys
from coupling import material
from coupling.cli import main
from coupling.faults import faulty
material.rev_factory = functools.partial(material.rev_factory,
                                         cells=faulty(int(sys.argv[1]), sys.argv[2]))
sys.exit(main(sys.argv[3:]))
"""


#: the columns of the records that hold wall times (the only non-deterministic ones)
TIMING = {"wall_time", "t_material", "t_assembly_solve"}


def run_on(n, case, out):
    """``fe2dem run CASE --out OUT --quiet``: a plain process for n = 1, else n ranks."""
    args = ["run", str(case), "--out", str(out), "--quiet"]
    proc = subprocess.run([sys.executable, "-m", "coupling.cli"] + args, capture_output=True,
                          text=True, timeout=300) if n == 1 else mpirun(n, args)
    assert proc.returncode == 0, proc.stderr
    return out


def assert_same_records(out, ref, what):
    """The records of run ``out`` are those of ``ref`` bit for bit, timing aside."""
    for name in ("steps.csv", "newton.csv", "attempts.csv"):
        assert read_csv(out / name, TIMING) == read_csv(ref / name, TIMING), (name, what)
    theirs, ours = fields(ref / "fields.h5"), fields(out / "fields.h5")
    assert set(ours) == set(theirs)
    for key, value in theirs.items():
        if not key.endswith("_seconds"):  # wall times, the only non-deterministic fields
            np.testing.assert_array_equal(ours[key], value, err_msg=f"{key} ({what})")


@pytest.mark.mpi
def test_serial_and_mpi_runs_are_bitwise_identical(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(tiny_case(strain=-0.003))
    outs = {n: run_on(n, case, tmp_path / f"n{n}") for n in (1, 2, 3)}
    for n in (2, 3):
        assert_same_records(outs[n], outs[1], f"-n {n}")


@pytest.mark.mpi
def test_modified_newton_serial_and_mpi_runs_are_bitwise_identical(tmp_path):
    """tangent_every = 0: the residual-only evaluations and the tangents formed later
    travel through the MPI farm as they run serially."""
    case = tmp_path / "case.toml"
    case.write_text(tiny_case(tangent="condensed", strain=-0.003) + "tangent_every = 0\n")
    outs = {n: run_on(n, case, tmp_path / f"n{n}") for n in (1, 2)}
    assert_same_records(outs[2], outs[1], "-n 2")
    newton = read_csv(outs[1] / "newton.csv")
    assert {r["tangent_formed"] for r in newton} == {"True", "False"}
    assert all(r["tangent_formed"] == ("True" if r["iteration"] == "0" else "False")
               for r in newton)
    assert load_case(outs[1] / "case.toml")["newton"]["tangent_every"] == 0


@pytest.mark.mpi
def test_iterative_tangent_serial_and_mpi_runs_are_bitwise_identical(tmp_path):
    """tangent_solver = "iterative" keeps no state between calls: a 2-rank run gives the
    serial run's bits (and the tangents it forms differ from the direct solver's, so the
    setting is live)."""
    text = tiny_case(tangent="condensed", strain=-0.003)
    assert 'tangent = "condensed"' in text
    cases = {"iterative": text.replace('tangent = "condensed"', 'tangent = "condensed"\n'
                                       'tangent_solver = "iterative"'),
             "direct": text}
    outs = {}
    for key, n in (("iterative", 1), ("iterative", 2), ("direct", 1)):
        case = tmp_path / f"{key}.toml"
        case.write_text(cases[key])
        outs[key, n] = run_on(n, case, tmp_path / f"{key}{n}")
    assert load_case(outs["iterative", 1] / "case.toml")["material"]["tangent_solver"] \
        == "iterative"
    assert_same_records(outs["iterative", 2], outs["iterative", 1], "iterative, -n 2")
    direct = read_csv(outs["direct", 1] / "newton.csv", TIMING)
    assert direct != read_csv(outs["iterative", 1] / "newton.csv", TIMING)


@pytest.mark.mpi
def test_an_error_on_a_worker_rank_ends_the_run_with_its_gauss_point(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(tiny_case())
    script = tmp_path / "faulty.py"
    script.write_text(FAULT_SCRIPT)
    proc = mpirun(2, ["7", "raise", "run", str(case), "--out", str(tmp_path / "out"), "--quiet"],
                  timeout=120, script=script)
    assert proc.returncode != 0
    assert "Gauss point 7" in proc.stderr and "injected fault" in proc.stderr


#: fe2dem on every rank; rank 1 stops itself (SIGSTOP) when it starts preparing a packing,
#: its pid written to argv[1] first (the rest of argv is fe2dem's)
STOP_SCRIPT = """
import os, signal, sys
from coupling import farm
from coupling.cli import main
real = farm.prepare_realization
def stopping(params, k, sigma0):
    if farm.world().Get_rank() == 1:
        with open(sys.argv[1] + ".part", "w") as fh:
            fh.write(str(os.getpid()))
        os.replace(sys.argv[1] + ".part", sys.argv[1])
        os.kill(os.getpid(), signal.SIGSTOP)
    return real(params, k, sigma0)
farm.prepare_realization = stopping
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.mpi
def test_a_worker_stopped_in_the_rev_preparation_is_one_error_line_not_a_hang(tmp_path):
    """A rank stopped while the REV pool is prepared (rank 1 owns one of the 3 packings):
    rank 0 waits FE2DEM_RANK_TIMEOUT (2 s) past its own share for that packing, then says
    which rank did not answer, and the launch ends (MPI_Abort) instead of hanging in the
    preparation; nothing of the run is left."""
    import signal
    import time
    script = tmp_path / "stop.py"
    script.write_text(STOP_SCRIPT)
    case = tmp_path / "case.toml"
    case.write_text(tiny_case())
    pid_file, out = tmp_path / "rank1.pid", tmp_path / "out"
    t0 = time.monotonic()
    try:
        proc = mpirun(2, [str(pid_file), "run", str(case), "--out", str(out), "--quiet"],
                      env={"FE2DEM_RANK_TIMEOUT": "2"}, timeout=120, script=script)
    finally:
        if pid_file.exists():  # the stopped rank, should the launch not have ended it
            try:
                os.kill(int(pid_file.read_text()), signal.SIGKILL)
            except ProcessLookupError:
                pass
    waited = time.monotonic() - t0
    assert pid_file.exists(), proc.stderr  # rank 1 did stop in the preparation
    assert proc.returncode != 0 and waited < 60, (waited, proc.stderr)
    lines = [line for line in proc.stderr.splitlines() if line.startswith("fe2dem:")]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("fe2dem: error: MPI rank(s) 1 did not answer while the REV "
                               "packings were shared out"), proc.stderr
    assert "FE2DEM_RANK_TIMEOUT = 2 s" in lines[0] and "before its first step" in lines[0]
    assert not out.exists() or not any(out.iterdir()), sorted(out.iterdir())


@pytest.mark.mpi
def test_an_analytic_case_under_mpiexec_is_refused(tmp_path):
    case = os.path.join(os.path.dirname(__file__), "..", "..", "cases", "biaxial_elastic.toml")
    proc = mpirun(2, ["run", case, "--out", str(tmp_path / "out"), "--quiet"], timeout=120)
    assert proc.returncode == 2
    assert "without mpiexec" in proc.stderr
    assert not (tmp_path / "out").exists()



POOL_SCRIPT = """
import hashlib, json, sys, time
import numpy as np
from coupling import farm
from coupling.rev_points import RevParams
made = []
real = farm.prepare_realization
spans = []
def counting(params, k, sigma0):
    made.append(k)
    t0 = time.time()
    time.sleep(1.0)  # a preparation that takes a while: the ranks must work at once
    if k == int(sys.argv[2]):
        raise RuntimeError("injected preparation failure")
    out = real(params, k, sigma0)
    spans.append((t0, time.time()))
    return out
farm.prepare_realization = counting
params = RevParams(particles=int(sys.argv[1]), realizations=3, seed=5, chi_star=2.0)
comm = farm.world()
try:
    f = farm.MpiFarm(comm, params, 8, 20e6)
    state = f.cells.state_dict()
    digest = {k: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()
              for k, v in state.items()}
    row = {"rank": comm.Get_rank(), "made": made, "digest": digest, "spans": spans}
except RuntimeError as exc:
    row = {"rank": comm.Get_rank(), "made": made, "error": str(exc)}
with open(f"{sys.argv[3]}/rank{comm.Get_rank()}.json", "w") as fh:  # one file per rank
    json.dump(row, fh)
"""


def run_pool_script(tmp_path, fail: int) -> dict:
    """POOL_SCRIPT on 2 ranks (40 spheres; ``fail``: the packing whose preparation raises,
    −1 none), with the suite's packing cache: each rank's JSON row by rank."""
    import json
    script = tmp_path / "pool.py"
    script.write_text(POOL_SCRIPT)
    proc = subprocess.run([mpiexec(), "-n", "2", sys.executable, str(script), "40", str(fail),
                           str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return {r: json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)}


@pytest.mark.mpi
def test_each_packing_is_prepared_once_across_ranks_and_arrives_bitwise(tmp_path):
    """The MPI farm deals the pool's packings to the ranks (3 packings, 2 ranks: 0 and 2
    on rank 0, 1 on rank 1), prepares each once and broadcasts it: every rank's REVs are
    bit for bit those of a serial block, and nothing is prepared twice."""
    import hashlib

    ranks = run_pool_script(tmp_path, -1)
    assert sorted(ranks[0]["made"]) == [0, 2] and ranks[1]["made"] == [1]
    # rank 1 prepared its packing while rank 0 prepared its first one (not one after the
    # other, as when each preparation was broadcast as soon as it was made)
    (a0, a1), (b0, b1) = ranks[0]["spans"][0], ranks[1]["spans"][0]
    assert b0 < a1 and a0 < b1, (ranks[0]["spans"], ranks[1]["spans"])
    serial = rev_points.RevCells(rev_points.RevParams(particles=40, realizations=3, seed=5,
                                                      chi_star=2.0), np.arange(8), 20e6)
    want = {k: hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()
            for k, v in serial.state_dict().items()}
    got = {**ranks[0]["digest"], **ranks[1]["digest"]}
    assert set(ranks[0]["digest"]).isdisjoint(ranks[1]["digest"])
    assert got == want


@pytest.mark.mpi
def test_a_packing_that_fails_on_one_rank_fails_on_every_rank_without_hanging(tmp_path):
    for r in run_pool_script(tmp_path, 1).values():
        # rank 1's error reached both ranks, and rank 0 did not wait for it
        assert "rank 1: preparing packing 1: injected preparation failure" in r["error"], r


@pytest.mark.mpi
def test_the_elastic_shortcut_serial_and_mpi_runs_are_bitwise_identical(tmp_path):
    """shortcut = "unloading" keeps per-point state in each rank's block: a 2-rank run of
    a load–unload case that uses it gives the serial records, fields and REV call count."""
    import json
    case = tmp_path / "case.toml"
    case.write_text(tiny_case(tangent="condensed", strain="-0.003, -0.0015",
                              increment="2.5e-4").replace(
        'tangent = "condensed"\n',
        'tangent = "condensed"\nshortcut = "unloading"\nshortcut_tolerance = 3e5\n'))
    outs = {n: run_on(n, case, tmp_path / f"n{n}") for n in (1, 2)}
    assert_same_records(outs[2], outs[1], "-n 2")
    assert np.any(fields(outs[1] / "fields.h5")["step16/shortcut"] > 0)
    calls = [json.loads((outs[n] / "summary.json").read_text())["rev_calls"] for n in (1, 2)]
    assert calls[0] == calls[1] > 0

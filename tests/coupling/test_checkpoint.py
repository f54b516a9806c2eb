"""Checkpoint/restart: a killed run, resumed, ends bitwise where the uninterrupted one does."""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest

from coupling import checkpoint as ckpt
from coupling import cli, driver
from coupling.case import resolve_case
from coupling.manifest import load_manifest
from fem import run_steps
from rev_cases import fields, mpiexec, restart_case

CASES = Path(__file__).resolve().parents[2] / "cases"
TIMING = {"wall_time", "t_material", "t_assembly_solve"}  # wall times: not deterministic


def read_csv(path):
    with open(path) as fh:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(fh)]


def assert_same_run(ref: Path, other: Path):
    for name in ("steps.csv", "newton.csv", "attempts.csv"):
        assert read_csv(other / name) == read_csv(ref / name), name
    a, b = fields(ref / "fields.h5"), fields(other / "fields.h5")
    assert set(a) == set(b)
    for key, value in a.items():
        if not key.endswith("_seconds"):
            np.testing.assert_array_equal(b[key], value, err_msg=key)
    assert (other / "fields.xdmf").read_text() == (ref / "fields.xdmf").read_text()
    summary = json.loads((other / "summary.json").read_text())
    assert summary["completed"] and not summary["interrupted"]


def command(args, ranks=1):
    base = [sys.executable, "-m", "coupling.cli", "run"] + args + ["--quiet"]
    return base if ranks == 1 else [mpiexec(), "-n", str(ranks)] + base


def run(args, ranks=1, timeout=300):
    proc = subprocess.run(command(args, ranks), capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr
    return proc


def manifest_step(out: Path) -> int:
    try:
        return json.loads((out / "checkpoint" / "manifest.json").read_text())["step"]
    except (OSError, ValueError, KeyError):
        return -1


def start_and_kill(case: Path, out: Path, ranks: int, sig=signal.SIGKILL, when=None):
    """Start a run, wait until ``when(out)`` (default: a checkpoint of step >= 2), signal it."""
    when = when or (lambda o: manifest_step(o) >= 2)
    proc = subprocess.Popen(command([str(case), "--out", str(out), "--checkpoint-every", "1"],
                                    ranks), start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not when(out):
        assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read()}"
        assert time.monotonic() < deadline, "no checkpoint within 120 s"
        time.sleep(0.01)
    if sig == signal.SIGKILL:
        os.killpg(proc.pid, signal.SIGKILL)  # the launcher and every rank, no cleanup at all
    else:
        os.kill(proc.pid, sig)
    stdout, stderr = proc.communicate(timeout=120)
    return proc.returncode, stderr


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted serial run of the restart case."""
    root = tmp_path_factory.mktemp("restart")
    case = root / "case.toml"
    case.write_text(restart_case())
    run([str(case), "--out", str(root / "ref")])
    return case, root / "ref"


def test_sigkill_then_resume_is_bitwise_the_uninterrupted_run(reference, tmp_path):
    case, ref = reference
    out = tmp_path / "killed"
    code, _ = start_and_kill(case, out, ranks=1)
    assert code == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    saved = tmp_path / "killed_copy"
    shutil.copytree(out, saved)  # for a restart on another number of ranks below
    run(["--resume", str(out)])
    assert_same_run(ref, out)
    # the serial checkpoint continues on 3 ranks: REVs reassigned by Gauss-point id
    run(["--resume", str(saved)], ranks=3)
    assert_same_run(ref, saved)


@pytest.mark.mpi
def test_sigkill_under_mpiexec_then_resume_is_bitwise_the_uninterrupted_run(reference, tmp_path):
    case, ref = reference
    out = tmp_path / "killed"
    code, _ = start_and_kill(case, out, ranks=2)
    assert code != 0
    assert not (out / "summary.json").exists()
    manifest = json.loads((out / "checkpoint" / "manifest.json").read_text())
    blocks = manifest["material"]["blocks"]
    assert [(b["lo"], b["hi"]) for b in blocks] == [(0, 4), (4, 8)]  # one file per rank
    run(["--resume", str(out)], ranks=2)
    assert_same_run(ref, out)


KILLED_IN_STEP_0 = """\
import os, signal, sys
import fem.stepping
def killed(*args, **kwargs):  # the first evaluation of the prepared REVs: step 0
    os.kill(os.getpid(), signal.SIGKILL)
fem.stepping.evaluate_state = killed
from coupling.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_run_killed_in_its_step_0_evaluation_resumes_from_its_case_bitwise(reference,
                                                                              tmp_path):
    """SIGKILL after preparation, before the step-0 checkpoint could exist: --resume
    starts it again from DIR/case.toml (no --force needed) and says so."""
    case, ref = reference
    out = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-c", KILLED_IN_STEP_0, "run", str(case), "--out",
                           str(out), "--quiet", "--checkpoint-every", "1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert (out / "case.toml").is_file() and manifest_step(out) == -1
    assert read_csv(out / "steps.csv") == []  # the header only: step 0 never recorded
    resumed = run(["--resume", str(out)])
    assert "no checkpoint yet" in resumed.stdout and "starting it again" in resumed.stdout
    assert_same_run(ref, out)
    assert not list(out.glob(".previous-*"))
    assert (out / "case.toml").read_text() == (ref / "case.toml").read_text()


def test_sigterm_checkpoints_at_the_next_committed_step_and_exits_143(reference, tmp_path):
    case, ref = reference
    out = tmp_path / "term"

    def two_steps(o):
        try:
            return len(read_csv(o / "steps.csv")) >= 3
        except OSError:
            return False

    code, stderr = start_and_kill(case, out, ranks=1, sig=signal.SIGTERM, when=two_steps)
    assert code == 128 + signal.SIGTERM, stderr
    assert "SIGTERM received" in stderr and "--resume" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["completed"] and summary["interrupted"].startswith("SIGTERM")
    steps = read_csv(out / "steps.csv")
    assert manifest_step(out) == len(steps) - 1 == summary["last_checkpoint_step"] >= 2
    run(["--resume", str(out)])
    assert_same_run(ref, out)


# --- in-process: the protocol itself, on analytic materials (fast) ----------------------

def softening_case():
    raw = tomllib.loads((CASES / "biaxial_softening.toml").read_text())
    raw["output"] = {"xdmf": True, "figures": False}
    return resolve_case(raw)


def test_run_steps_continues_from_a_controller_state_bitwise():
    case = softening_case()
    problem, material, program, steps, newton = driver.build(case)
    full = run_steps(problem, material, program, steps, newton)

    class StopAt:
        def on_commit(self, ctrl):
            if ctrl["step"] == 3:
                self.ctrl, self.state = ctrl, material.state_dict()
                return "test stop"

    stop = StopAt()
    problem, material, *_ = driver.build(case)
    part = run_steps(problem, material, program, steps, newton, [stop])
    assert part.interrupted == "test stop" and len(part.steps) == 4
    problem, material, *_ = driver.build(case)
    material.load_state_dict(stop.state)
    rest = run_steps(problem, material, program, steps, newton, start=stop.ctrl)
    assert rest.completed
    drop = lambda rows: [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]
    assert drop(rest.steps) == drop(full.steps)
    assert rest.u.tobytes() == full.u.tobytes()


def test_a_kill_while_writing_a_checkpoint_leaves_the_previous_one(tmp_path, monkeypatch):
    case = softening_case()
    out = tmp_path / "run"
    real = ckpt.atomic_text
    calls = {"n": 0}

    def killed_in_the_third_manifest(path, text):
        calls["n"] += path.name == "manifest.json"
        if calls["n"] == 4 and path.name == "manifest.json":  # steps 0, 1, 2, then 3: its state files written, its manifest half
            (path.parent / f".{path.name}.half.tmp").write_text(text[: len(text) // 2])
            raise KeyboardInterrupt("killed while writing the manifest")
        real(path, text)

    monkeypatch.setattr(ckpt, "atomic_text", killed_in_the_third_manifest)
    with pytest.raises(KeyboardInterrupt):
        driver.run_case(case, out, checkpoint_every=1)
    manifest = load_manifest(out)  # intact, and every file it names exists
    assert manifest["step"] == 2
    # the unfinished checkpoint's state files were removed with it (no orphans)
    assert not (out / "checkpoint" / "fe_s000003.npz").exists()
    assert (out / "checkpoint" / "fe_s000002.npz").exists()
    monkeypatch.setattr(ckpt, "atomic_text", real)
    driver.run_case(case, out, resume=True, checkpoint_every=1)
    ref = tmp_path / "ref"
    driver.run_case(case, ref)
    assert_same_run(ref, out)
    last = load_manifest(out)["step"]
    assert sorted(p.name for p in (out / "checkpoint").iterdir()) == sorted(
        ["manifest.json", f"fe_s{last:06d}.npz", f"material_s{last:06d}.npz"])


def test_a_full_disk_skips_a_checkpoint_and_the_run_goes_on(tmp_path, monkeypatch, capsys):
    case = softening_case()
    out = tmp_path / "run"
    real = ckpt.atomic_savez
    calls = {"n": 0}

    def disk_full_after_step_2(path, arrays):
        calls["n"] += 1
        if calls["n"] > 6:  # two files per checkpoint: steps 0, 1 and 2 written
            raise OSError(28, "No space left on device")
        real(path, arrays)

    monkeypatch.setattr(ckpt, "atomic_savez", disk_full_after_step_2)
    result = driver.run_case(case, out, checkpoint_every=1)
    assert result.completed
    err = capsys.readouterr().err
    assert "checkpoint at step 3 failed" in err and "No space left" in err
    assert load_manifest(out)["step"] == 2  # the last good one, intact
    monkeypatch.setattr(ckpt, "atomic_savez", real)
    driver.run_case(case, out, resume=True)
    ref = tmp_path / "ref"
    driver.run_case(case, ref)
    assert_same_run(ref, out)


def run_stopped_at(monkeypatch, step, case, out, **kwargs):
    """``driver.run_case(case, out, **kwargs)`` stopped by an observer right after the
    commit of ``step`` (as a signal would stop it); returns its result."""
    import fem

    class StopAt:
        def on_commit(self, ctrl):
            return "stop" if ctrl["step"] == step else None

    real = fem.run_steps
    monkeypatch.setattr(fem, "run_steps", lambda p, m, prog, st, nw, obs, **kw:
                        real(p, m, prog, st, nw, list(obs) + [StopAt()], **kw))
    try:
        return driver.run_case(case, out, **kwargs)
    finally:
        monkeypatch.setattr(fem, "run_steps", real)


def test_resume_drops_rows_written_after_the_checkpoint(tmp_path, monkeypatch):
    case = softening_case()
    ref, out = tmp_path / "ref", tmp_path / "run"
    driver.run_case(case, ref)

    # checkpoints every 3 steps; the run goes on to step 4 (rows and fields past step 3)
    result = run_stopped_at(monkeypatch, 4, case, out, checkpoint_every=3)
    assert result.interrupted and len(read_csv(out / "steps.csv")) == 5
    with h5py.File(out / "fields.h5") as f:
        assert "step4" in f
    assert load_manifest(out)["step"] == 3
    driver.run_case(case, out, resume=True)
    assert_same_run(ref, out)


def test_an_unreadable_hdf5_file_is_moved_aside_and_the_run_continues(tmp_path, capsys):
    case = softening_case()
    out = tmp_path / "run"
    driver.run_case(case, out, checkpoint_every=2)
    step = load_manifest(out)["step"]
    (out / "fields.h5").write_bytes(b"not an HDF5 file")
    result = driver.run_case(case, out, resume=True)
    assert result.completed
    assert "unreadable" in capsys.readouterr().err
    assert (out / "fields.h5.corrupt").read_bytes() == b"not an HDF5 file"
    with h5py.File(out / "fields.h5") as f:
        assert "mesh" in f and "step0" not in f


def test_resume_errors_leave_the_directory_untouched(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "case.toml").write_text((CASES / "biaxial_elastic.toml").read_text())
    (out / "steps.csv").write_text("precious\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(ValueError, match="no checkpoint"):  # the API never restarts
        driver.run_case(driver.load_case(out / "case.toml"), out, resume=True)
    (out / "case.toml").write_text((CASES / "biaxial_elastic.toml").read_text()
                                   .replace("nx = 4", "nxx = 4"))
    assert cli.main(["run", "--resume", str(out)]) == 2
    assert "mesh.nxx" in capsys.readouterr().err
    (out / "case.toml").write_bytes(before["case.toml"])
    assert cli.main(["run", str(CASES / "biaxial_elastic.toml"), "--resume", str(out)]) == 2
    assert "do not give a CASE" in capsys.readouterr().err
    assert cli.main(["run", "--resume", str(tmp_path / "nowhere")]) == 2
    assert "no such run folder" in capsys.readouterr().err
    (tmp_path / "nocase").mkdir()
    assert cli.main(["run", "--resume", str(tmp_path / "nocase")]) == 2
    assert "case.toml" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_fresh_run_with_force_discards_an_old_checkpoint(tmp_path):
    case = softening_case()
    out = tmp_path / "run"
    driver.run_case(case, out, checkpoint_every=2)
    assert (out / "checkpoint" / "manifest.json").exists()
    driver.run_case(case, out, force=True)
    assert not (out / "checkpoint").exists()


def test_a_run_stopped_right_after_preparation_resumes_from_step_0_bitwise(tmp_path, monkeypatch):
    case = softening_case()
    ref, out = tmp_path / "ref", tmp_path / "run"
    driver.run_case(case, ref)

    run_stopped_at(monkeypatch, 1, case, out, checkpoint_every=5)  # nothing due but step 0
    manifest = load_manifest(out)
    assert manifest["step"] == 0 and len(read_csv(out / "steps.csv")) == 2
    driver.run_case(case, out, resume=True, checkpoint_every=5)
    assert_same_run(ref, out)


def test_checkpoint_seconds_is_a_wall_time_interval(tmp_path, monkeypatch):
    case = softening_case()
    clock = {"t": 0.0}

    def monotonic():  # every call is 1 s later
        clock["t"] += 1.0
        return clock["t"]

    monkeypatch.setattr(ckpt.time, "monotonic", monotonic)
    written = []
    real = ckpt.Checkpointer.write
    monkeypatch.setattr(ckpt.Checkpointer, "write",
                        lambda self, c: (written.append(c["step"]), real(self, c)))
    driver.run_case(case, tmp_path / "often", checkpoint_every=0, checkpoint_seconds=0.5)
    steps = len(read_csv(tmp_path / "often" / "steps.csv")) - 1
    assert written == list(range(steps + 1))  # step 0, then every committed step
    written.clear()
    driver.run_case(case, tmp_path / "rarely", checkpoint_every=0, checkpoint_seconds=3600)
    assert written == [0]
    written.clear()
    driver.run_case(case, tmp_path / "never", checkpoint_every=0, checkpoint_seconds=0)
    assert written == [] and not (tmp_path / "never" / "checkpoint").exists()


KILL_AFTER_MANIFEST = """\
import os, signal, sys, json
from coupling import checkpoint
write = checkpoint.atomic_text
def write_then_die(path, text):  # SIGKILL right after the checkpoint of step K is complete
    write(path, text)
    if str(path).endswith("manifest.json") and json.loads(text)["step"] == int(os.environ["K"]):
        os.kill(os.getpid(), signal.SIGKILL)
checkpoint.atomic_text = write_then_die
from coupling.cli import main
sys.exit(main(sys.argv[1:]))
"""


def kill_after_checkpoint(case: Path, out: Path, k: int) -> Path:
    """Run ``case`` into ``out`` with a checkpoint every step, SIGKILLed right after the
    manifest of step ``k`` is written (KILL_AFTER_MANIFEST)."""
    proc = subprocess.run([sys.executable, "-c", KILL_AFTER_MANIFEST, "run", str(case), "--out",
                           str(out), "--quiet", "--checkpoint-every", "1"],
                          capture_output=True, text=True, timeout=300, env={**os.environ, "K": str(k)})
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert manifest_step(out) == k and not (out / "summary.json").exists()
    return out


def test_sigkill_on_the_floor_path_then_resume_is_bitwise(tmp_path):
    """The analytic staircase case (cases/biaxial_staircase.toml) through its jumps with
    strategy = "floor": killed right after the checkpoint of the step that follows its
    first ACCEPTED_AT_FLOOR step, resumed, it ends bitwise where the uninterrupted run
    does (the floor's probes and the accepted best iterate are restored from the step
    boundary like any other step)."""
    text = (CASES / "biaxial_staircase.toml").read_text().replace("xdmf = false", "xdmf = true")
    case = tmp_path / "case.toml"
    case.write_text(text)
    run([str(case), "--out", str(tmp_path / "ref")])
    steps = read_csv(tmp_path / "ref" / "steps.csv")
    accepted = [int(s["step"]) for s in steps if s["reason"] == "ACCEPTED_AT_FLOOR"]
    assert len(accepted) >= 2, steps
    k = accepted[0] + 1
    out = kill_after_checkpoint(case, tmp_path / "killed", k)
    run(["--resume", str(out)])
    assert_same_run(tmp_path / "ref", out)
    assert [s["reason"] for s in read_csv(out / "steps.csv")].count("ACCEPTED_AT_FLOOR") == len(accepted)


def test_resume_with_a_changed_case_continues_a_finished_run_further(tmp_path, capsys):
    """``--resume DIR --with CASE``: a run that completed to −0.4 % is continued from its
    last checkpoint to −0.8 % with another rtol. The steps up to the checkpoint are kept
    bit for bit, those after it are recomputed under the new case, the old case
    is kept beside the new one and summary.json says what changed where; a change of the
    specimen or the material is refused with the directory untouched."""
    from coupling.case import dump_toml
    raw = tomllib.loads((CASES / "biaxial_softening.toml").read_text())
    raw["output"] = {"xdmf": True, "figures": False}
    raw["loading"]["axial_strain"] = [-0.004]
    first, further = tmp_path / "first.toml", tmp_path / "further.toml"
    first.write_text(dump_toml(resolve_case(raw)))
    out = tmp_path / "run"
    assert cli.main(["run", str(first), "--out", str(out), "--quiet",
                        "--checkpoint-every", "3"]) == 0
    before = read_csv(out / "steps.csv")
    k = load_manifest(out)["step"]
    assert 0 < k < len(before) - 1                  # steps after it are recomputed
    assert cli.main(["run", "--resume", str(out), "--quiet"]) == 0  # finished: nothing
    assert read_csv(out / "steps.csv") == before
    assert "nothing to do" in capsys.readouterr().out

    bad = dict(raw, mesh=dict(raw["mesh"], nx=2))
    further.write_text(dump_toml(resolve_case(bad)))
    files = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert cli.main(["run", "--resume", str(out), "--with", str(further)]) == 2
    assert "mesh.nx" in capsys.readouterr().err
    bad = dict(raw, material=dict(raw["material"], young_modulus=2.0e9))
    further.write_text(dump_toml(resolve_case(bad)))
    assert cli.main(["run", "--resume", str(out), "--with", str(further)]) == 2
    assert "material.young_modulus" in capsys.readouterr().err
    assert cli.main(["run", str(first), "--with", str(further)]) == 2  # no --resume
    assert "--resume" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == files

    raw["loading"]["axial_strain"] = [-0.008]
    raw["newton"]["rtol"] = 1.0e-10
    further.write_text(dump_toml(resolve_case(raw)))
    assert cli.main(["run", "--resume", str(out), "--with", str(further), "--quiet"]) == 0
    after = read_csv(out / "steps.csv")
    assert after[:k + 1] == before[:k + 1]           # up to the checkpoint, bit for bit
    assert len(after) > len(before) and float(after[-1]["axial_strain"]) == pytest.approx(-0.008)
    assert all(float(r["relative_residual"]) <= 1e-10 or float(r["residual_norm"]) <=
               float(raw["newton"].get("atol", 0.0)) or r["reason"] != "CONVERGED_RTOL"
               for r in after[k + 1:])
    assert (out / f"case.to-step-{k}.toml").read_bytes() == files["case.toml"]
    assert driver.load_case(out / "case.toml") == resolve_case(raw)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["resumed_from_step"] == k
    assert summary["resumed_with"] == {"step": k, "previous_case": f"case.to-step-{k}.toml",
                                       "changed": ["loading.axial_strain", "newton.rtol"]}


CERTIFIED = {'strategy = "floor"': 'strategy = "certified"\npredictor = "extrapolate"',
             "max_increment = 1.0e-4": "max_increment = 4.0e-4",
             "initial_increment = 1.0e-4": "initial_increment = 2.0e-4",
             "rtol = 1.0e-9": "rtol = 0.0\natol = 0.0\nstress_tol = 1.0e3",
             "max_iterations = 15": "max_iterations = 60\nrate_window = 8",
             "stagnation_iterations = 3": "", "axial_strain = [-0.002]": "axial_strain = [-0.003]",
             "xdmf = false": "xdmf = true"}


def test_sigkill_on_the_certified_extrapolated_path_then_resume_is_bitwise(tmp_path):
    """The staircase case with strategy = "certified" and the extrapolating predictor:
    killed right after the checkpoint that follows its first ACCEPTED_CERTIFIED step, it
    resumes bitwise (the predictor's previous displacement travels in the checkpoint)."""
    text = (CASES / "biaxial_staircase.toml").read_text()
    for old, new in CERTIFIED.items():
        assert old in text
        text = text.replace(old, new)
    case = tmp_path / "case.toml"
    case.write_text(text)
    run([str(case), "--out", str(tmp_path / "ref")])
    steps = read_csv(tmp_path / "ref" / "steps.csv")
    accepted = [int(s["step"]) for s in steps if s["reason"] == "ACCEPTED_CERTIFIED"]
    assert accepted, [s["reason"] for s in steps]
    k = accepted[0] + 1
    out = kill_after_checkpoint(case, tmp_path / "killed", k)
    with np.load(out / "checkpoint" / f"fe_s{k:06d}.npz") as data:
        assert "u_previous" in data.files
    run(["--resume", str(out)])
    assert_same_run(tmp_path / "ref", out)


def test_resume_with_may_switch_the_elastic_shortcut_and_not_the_packing():
    from coupling.resume import resume_changes
    old = {"material": {"kind": "rev", "particles": 40, "shortcut": "none"}}
    new = {"material": {"kind": "rev", "particles": 40, "shortcut": "unloading",
                        "shortcut_tolerance": 5e4, "shortcut_max_skip": 2,
                        "shortcut_reach": 1.5}}
    assert resume_changes(old, new, "--with") == [
        "material.shortcut", "material.shortcut_max_skip", "material.shortcut_reach",
        "material.shortcut_tolerance"]
    with pytest.raises(ValueError, match="material.particles"):
        resume_changes(old, {"material": {**new["material"], "particles": 50}}, "--with")

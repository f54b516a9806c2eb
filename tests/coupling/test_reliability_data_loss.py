"""Issue 36, data loss: ``--force`` never deletes a user's file, a run folder is one fe2dem
made, a refused call leaves no folder, and ``--resume`` verifies every record against its
checkpoint (digests of the manifest and of the checkpointed CSV bytes, the case it ran)
before it touches anything.

The oracle of every refusal is the sandbox itself: byte for byte (links and FIFOs
included) what it was before the call."""
import csv
import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from coupling import driver, runfolder
from coupling.cli import main
from coupling.manifest import load_manifest, manifest_digest, truncate_outputs
from coupling.resume import previous_case_name

CASES = Path(__file__).resolve().parents[2] / "cases"
ELASTIC = CASES / "biaxial_elastic.toml"
SOFTENING = CASES / "biaxial_softening.toml"
TIMING = {"wall_time", "t_material", "t_assembly_solve"}


def snapshot(root: Path) -> dict:
    """Every entry under ``root`` (never opening a FIFO or following a link)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = os.lstat(p)
            rel = str(p.relative_to(root))
            if stat.S_ISLNK(st.st_mode):
                out[rel] = ("link", os.readlink(p))
            elif stat.S_ISDIR(st.st_mode):
                out[rel] = ("dir",)
            elif stat.S_ISREG(st.st_mode):
                out[rel] = ("file", p.read_bytes())
            else:
                out[rel] = ("special", stat.S_IFMT(st.st_mode))
    return out


def one_error(code, err: str, *words):
    lines = [l for l in err.splitlines() if l.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("fe2dem: error: "), err
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


def fe2dem(argv, capsys):
    capsys.readouterr()
    code = main(argv)
    return code, capsys.readouterr().err


def read_csv(path):
    with open(path) as fh:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(fh)]


# --- items 1, 2: --force and the run folder ----------------------------------------------

def test_force_into_a_folder_of_look_alike_user_files_deletes_nothing(tmp_path):
    """The issue's reproducer, as a subprocess: a user's checkpoint/mine.bin survives."""
    d = tmp_path / "d"
    (d / "checkpoint").mkdir(parents=True)
    (d / "checkpoint" / "mine.bin").write_text("mine\n")
    before = snapshot(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "coupling.cli", "run", str(ELASTIC), "--out",
                           str(d), "--force", "--quiet"], capture_output=True, text=True,
                          timeout=120)
    one_error(proc.returncode, proc.stderr, "not a run folder fe2dem made", "--force")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("files", [
    {"case.toml": "# my commented case\n" + ELASTIC.read_text()},  # --out . over my case
    {"steps.csv": "step,mine\n0,1\n"},
    {"notes.txt": "mine\n", "newton.csv": "mine\n"},
], ids=["case.toml", "steps.csv", "notes+newton.csv"])
def test_force_never_replaces_a_users_file_of_a_run_files_name(files, tmp_path, capsys,
                                                               monkeypatch):
    user = tmp_path / "user"
    user.mkdir()
    for name, text in files.items():
        (user / name).write_text(text)
    before = snapshot(tmp_path)
    monkeypatch.chdir(user)
    code, err = fe2dem(["run", str(ELASTIC), "--out", ".", "--force", "--quiet"], capsys)
    one_error(code, err, "--out .", "not a run folder fe2dem made")
    # --out a link to the user's folder: the folder it points to is judged
    (tmp_path / "link").symlink_to(user)
    before["link"] = ("link", str(user))
    code, err = fe2dem(["run", str(ELASTIC), "--out", str(tmp_path / "link"), "--force",
                        "--quiet"], capsys)
    one_error(code, err, "not a run folder fe2dem made")
    assert snapshot(tmp_path) == before


def test_force_replaces_a_run_folder_of_fe2dem_and_keeps_a_users_file_in_it(tmp_path, capsys):
    out = tmp_path / "run"
    assert fe2dem(["run", str(ELASTIC), "--out", str(out), "--quiet"], capsys)[0] == 0
    marker = json.loads((out / runfolder.MARKER).read_text())
    assert json.loads((out / "summary.json").read_text())["run_id"] == marker["run_id"]
    (out / "keep.txt").write_text("mine")
    assert fe2dem(["run", str(ELASTIC), "--out", str(out), "--force", "--quiet"],
                  capsys)[0] == 0
    assert (out / "keep.txt").read_text() == "mine"
    assert json.loads((out / runfolder.MARKER).read_text()) == marker
    # but a user's file inside its checkpoint/ is not the run's: refused, kept
    (out / "checkpoint" / "mine.bin").write_text("mine")
    before = snapshot(tmp_path)
    code, err = fe2dem(["run", str(ELASTIC), "--out", str(out), "--force", "--quiet"], capsys)
    one_error(code, err, "checkpoint/", "mine.bin")
    assert snapshot(tmp_path) == before


def test_a_filesystem_root_or_a_home_directory_is_never_a_run_folder(tmp_path, capsys,
                                                                     monkeypatch):
    root_before = sorted(os.listdir("/"))
    code, err = fe2dem(["run", str(ELASTIC), "--out", "/", "--force", "--quiet"], capsys)
    one_error(code, err, "--out /", "filesystem root")
    assert sorted(os.listdir("/")) == root_before
    # a home directory, even one that carries a run marker
    home = tmp_path / "home"
    home.mkdir()
    (home / runfolder.MARKER).write_text(json.dumps({"fe2dem": "run folder", "run_id": "x"}))
    (home / ".bashrc").write_text("mine\n")
    monkeypatch.setenv("HOME", str(home))
    before = snapshot(tmp_path)
    code, err = fe2dem(["run", str(ELASTIC), "--out", str(home), "--force", "--quiet"], capsys)
    one_error(code, err, "home directory")
    assert snapshot(tmp_path) == before


# --- item 4: a refused call leaves no folder -----------------------------------------------

def test_dot_dot_through_a_new_folder_creates_no_stray_folder(tmp_path, capsys):
    s = tmp_path / "S"
    s.mkdir()
    assert fe2dem(["run", str(ELASTIC), "--out", f"{s}/nonexistent/../out", "--quiet"],
                  capsys)[0] == 0
    assert sorted(os.listdir(s)) == ["out"] and (s / "out" / "steps.csv").is_file()
    # S/out now holds a run: 'S/other/../out' is that folder, not a new one
    before = snapshot(tmp_path)
    code, err = fe2dem(["run", str(ELASTIC), "--out", f"{s}/other/../out", "--quiet"], capsys)
    one_error(code, err, "not empty", "--force")
    assert snapshot(tmp_path) == before


def test_a_refused_long_name_leaves_no_runs_folder(tmp_path, capsys, monkeypatch):
    text = ELASTIC.read_text().replace('name = "biaxial_elastic"',
                                       'name = "' + "\N{GRINNING FACE}" * 100 + '"')
    assert text != ELASTIC.read_text()  # 400 bytes: more than a file name may hold
    (tmp_path / "case.toml").write_text(text, encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    code, err = fe2dem(["run", "case.toml", "--quiet"], capsys)
    one_error(code, err, "400 bytes")
    assert snapshot(tmp_path) == before  # no runs/


def test_a_failure_to_create_the_folder_removes_the_parents_it_made(tmp_path):
    created = runfolder.make_out(tmp_path / "a" / "b")
    assert [p.name for p in created] == ["a", "b"]
    (tmp_path / "a" / "b").rmdir()
    runfolder.remove_created(created)  # "b" is gone already: "a" still goes
    assert not (tmp_path / "a").exists()


# --- items 3, 13, 15: --resume verifies before it touches anything ------------------------

@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A softening run checkpointed at step 6 with step 7's rows written past it (its
    summary removed: a killed run), and the uninterrupted run's records."""
    root = tmp_path_factory.mktemp("data-loss")
    ref, run = root / "ref", root / "run"
    assert main(["run", str(SOFTENING), "--out", str(ref), "--quiet"]) == 0
    assert main(["run", str(SOFTENING), "--out", str(run), "--checkpoint-every", "3",
                 "--quiet"]) == 0
    (run / "summary.json").unlink()
    m = json.loads((run / "checkpoint" / "manifest.json").read_text())
    assert m["step"] == 6 and (run / "steps.csv").stat().st_size > m["outputs"]["steps.csv"]["size"]
    return root


def copy_run(killed, tmp_path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(killed / "run", out, symlinks=True)
    return out


def edit_manifest(out: Path, edit, redigest=False):
    path = out / "checkpoint" / "manifest.json"
    m = json.loads(path.read_text())
    edit(m)
    if redigest:  # a forger who recomputes the manifest's own digest
        m["digest"] = manifest_digest(m)
    path.write_text(json.dumps(m))


def flip_checkpointed_byte(out: Path):
    p = out / "steps.csv"
    data = bytearray(p.read_bytes())
    data[len(data) // 3] ^= 0x01  # inside the rows the checkpoint holds
    p.write_bytes(bytes(data))


def zero_steps(out: Path):
    p = out / "steps.csv"
    p.write_bytes(bytes(p.stat().st_size))


def steps_link_to_newton(out: Path):
    (out / "steps.csv").unlink()
    (out / "steps.csv").symlink_to("newton.csv")


def steps_link_to_a_copy(out: Path):
    """A link to identical bytes: only the no-link rule refuses it."""
    os.rename(out / "steps.csv", out / "copy.csv")
    (out / "steps.csv").symlink_to("copy.csv")


def shift_times(m):
    m["time"] += 1e-4
    for r in m["records"]:
        r["time"] += 1e-4


def set_line(path: Path, key: str, value: str):
    """Give ``key`` in the TOML file ``path`` the value ``value`` (first occurrence)."""
    lines = path.read_text().splitlines()
    i = next(i for i, l in enumerate(lines) if l.split("=")[0].strip() == key)
    lines[i] = f"{key} = {value}"
    path.write_text("\n".join(lines) + "\n")


TAMPERING = {
    "outputs steps.csv 0": (lambda o: edit_manifest(o, lambda m: m["outputs"]["steps.csv"]
                                                    .update(size=0)), ["digest", "manifest"]),
    "outputs steps.csv 10, digest forged": (
        lambda o: edit_manifest(o, lambda m: m["outputs"]["steps.csv"].update(size=10),
                                redigest=True), ["steps.csv", "SHA-256"]),
    "steps.csv zeroed": (zero_steps, ["steps.csv", "SHA-256"]),
    "steps.csv a link to newton.csv": (steps_link_to_newton, ["steps.csv", "symbolic link"]),
    "steps.csv a link to an identical copy": (steps_link_to_a_copy,
                                              ["steps.csv", "symbolic link"]),
    "steps.csv a bit flipped": (flip_checkpointed_byte, ["steps.csv", "SHA-256"]),
    "times shifted consistently": (lambda o: edit_manifest(o, shift_times),
                                   ["digest does not match"]),
    "an older fe2dem's manifest": (lambda o: edit_manifest(o, lambda m: m.update(format=1)),
                                   ["older fe2dem"]),
    "case.toml young_modulus x5": (lambda o: set_line(o / "case.toml", "young_modulus", "5e9"),
                                   ["material.young_modulus"]),
    "case.toml confining_pressure 1 Pa": (
        lambda o: set_line(o / "case.toml", "confining_pressure", "1.0"),
        ["loading.confining_pressure"]),
}


@pytest.mark.parametrize("label", list(TAMPERING))
def test_resume_refuses_records_that_are_not_the_checkpoints_and_changes_nothing(
        label, killed, tmp_path, capsys):
    out = copy_run(killed, tmp_path)
    tamper, words = TAMPERING[label]
    before_tamper = snapshot(out)
    tamper(out)
    assert snapshot(out) != before_tamper  # the probe did change something
    before = snapshot(tmp_path)
    code, err = fe2dem(["run", "--resume", str(out), "--quiet"], capsys)
    one_error(code, err, f"--resume {out}", *words)
    assert snapshot(tmp_path) == before, label


def test_the_untampered_copy_resumes_to_the_uninterrupted_records(killed, tmp_path, capsys):
    """The control of the probes above: their run folder is resumable as it stands."""
    out = copy_run(killed, tmp_path)
    assert fe2dem(["run", "--resume", str(out), "--quiet"], capsys)[0] == 0
    for name in runfolder.RUN_CSV_FILES:
        assert read_csv(out / name) == read_csv(killed / "ref" / name), name
    m = json.loads((out / "checkpoint" / "manifest.json").read_text())
    assert m["case"] == json.loads(json.dumps(driver.load_case(out / "case.toml")))


@pytest.mark.parametrize("kind", ["fifo", "folder", "link to /dev/zero"])
def test_a_manifest_that_is_not_a_regular_file_is_an_error_not_a_restart(kind, killed,
                                                                         tmp_path):
    out = copy_run(killed, tmp_path)
    manifest = out / "checkpoint" / "manifest.json"
    manifest.unlink()
    {"fifo": os.mkfifo, "folder": os.mkdir,
     "link to /dev/zero": lambda p: os.symlink("/dev/zero", p)}[kind](manifest)
    before = snapshot(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "coupling.cli", "run", "--resume", str(out),
                           "--quiet"], capture_output=True, text=True, timeout=60)
    one_error(proc.returncode, proc.stderr, "manifest", "not a regular file")
    assert snapshot(tmp_path) == before  # the checkpoint files are all still there


def test_a_checkpoint_records_the_digest_of_each_csv_prefix(killed):
    m = json.loads((killed / "run" / "checkpoint" / "manifest.json").read_text())
    assert m["digest"] == manifest_digest(m)
    for name, entry in m["outputs"].items():
        data = (killed / "run" / name).read_bytes()[:entry["size"]]
        assert entry["sha256"] == hashlib.sha256(data).hexdigest()
        assert entry["rows"] == data.count(b"\n")


def test_truncation_checks_again_right_before_it_cuts(killed, tmp_path):
    """A record changed after load_manifest (while the REVs were built) is still caught."""
    out = copy_run(killed, tmp_path)
    manifest = load_manifest(out, runfolder.RUN_CSV_FILES)
    flip_checkpointed_byte(out)
    before = snapshot(out)
    with pytest.raises(ValueError, match="steps.csv.*SHA-256"):
        truncate_outputs(out, manifest)
    assert snapshot(out) == before


def test_a_resume_refuses_csv_files_of_other_columns(killed, tmp_path, monkeypatch):
    import fem.records
    out = copy_run(killed, tmp_path)
    before = snapshot(out)
    monkeypatch.setattr(fem.records, "STEP_COLUMNS", fem.records.STEP_COLUMNS + ("new",))
    with pytest.raises(ValueError, match="steps.csv was written with other columns.*new"):
        driver.run_case(driver.load_case(out / "case.toml"), out, resume=True)
    assert snapshot(out) == before


# --- item 12: the case a checkpoint ran ---------------------------------------------------

def test_a_with_stopped_before_its_first_checkpoint_continues_under_its_case(killed, tmp_path,
                                                                           capsys):
    """case.toml differs from the checkpoint's case, but case.to-step-6.toml (what a
    --with set aside) is the checkpoint's: the interrupted --with goes on."""
    out = copy_run(killed, tmp_path)
    shutil.copy(out / "case.toml", out / previous_case_name(6))
    (out / "case.toml").write_text((out / "case.toml").read_text().replace(
        "max_iterations = 15", "max_iterations = 31"))
    assert fe2dem(["run", "--resume", str(out), "--quiet"], capsys)[0] == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_with"]["changed"] == ["newton.max_iterations"]
    # ... but not a case.to-step-K.toml that is not the checkpoint's case
    out2 = copy_run(killed, tmp_path / "b")
    (out2 / "case.toml").write_text((out2 / "case.toml").read_text().replace(
        "max_iterations = 15", "max_iterations = 31"))
    shutil.copy(out2 / "case.toml", out2 / previous_case_name(6))
    before = snapshot(out2)
    code, err = fe2dem(["run", "--resume", str(out2), "--quiet"], capsys)
    one_error(code, err, "newton.max_iterations", "differs from the case its checkpoint")
    assert snapshot(out2) == before


# --- older run folders -------------------------------------------------------------------

def test_compare_still_reads_a_run_folder_of_an_older_fe2dem(tmp_path, capsys):
    old = CASES / "chi_series_results" / "chi3_floor"  # the floor-strategy default run
    assert not (old / runfolder.MARKER).exists()
    figures = tmp_path / "figs"
    code, err = fe2dem(["compare", str(old), "--out", f"{tmp_path}/new/../figs", "--quiet"],
                       capsys)
    assert code == 0, err
    assert (figures / "reaction.png").is_file() and sorted(os.listdir(tmp_path)) == ["figs"]

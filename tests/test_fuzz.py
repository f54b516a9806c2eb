"""Fuzz the command line: malformed cases, flags and run folders get one clean line.

A seeded generator (:func:`generate`) builds probes of the classes in :data:`CLASSES`:
case values of the wrong type, non-finite or absurd (every schema key and the material
parameters), broken case structure, names that are paths, case files that are not
files or not TOML, sizes that cannot fit in memory, unusable output folders, bad flags of
``fe2dem run`` and ``fe2dem rev biaxial``, and run folders whose checkpoint (manifest,
state files, outputs) is corrupt or points outside the run. Every probe runs in its own
sandbox (a run folder, a pre-existing file beside it, the case) through
``coupling.cli.main`` in-process, and must end with exit code 2, exactly one stderr line
``fe2dem: error: ...`` naming what was wrong in the user's spelling, no traceback, and
the sandbox byte-for-byte as it was: nothing written, truncated or created, inside the
run folder or outside it. Three probes go through a subprocess to show that no
traceback reaches a real stderr. No REV is prepared: refusals come first.
"""
import json
import math
import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from coupling import sizes as sizes_module
from coupling.case import SCHEMA, TYPES
from coupling.cli import main
from rev import cli as rev_cli

ROOT = Path(__file__).resolve().parents[1]
ELASTIC = (ROOT / "cases" / "biaxial_elastic.toml").read_text()
SEED = 1717
MEMORY = 4 << 30  # the machine every probe sees: 4 GiB available (same on any host)

CLASSES = ("case-value", "case-structure", "case-name", "case-file", "size", "out-folder",
           "run-flag", "rev-flag", "manifest", "checkpoint-file", "run-file")


# --- a TOML writer for hostile values (inline tables, nan, inf, huge ints) ------------

def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_text(raw: dict) -> str:
    lines = [f"{k} = {toml_value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for k, table in raw.items():
        if isinstance(table, dict):
            lines += [f"[{k}]"] + [f"{kk} = {toml_value(v)}" for kk, v in table.items()]
    return "\n".join(lines) + "\n"


def elastic_raw() -> dict:
    import tomllib
    return tomllib.loads(ELASTIC)


# values that are wrong for every key of a type (so that no probe is a valid case)
BAD_FLOAT = [True, False, "x", "", math.nan, -math.inf, 1e308, -1e308, [1.0], {"a": 1}]
BAD_INT = [True, 2.5, "8", 2**63 - 1, -(2**63), -1, [3]]
BAD_BOOL = [1, "true", 0.0, []]
BAD_STR = [1, 2.5, True, [], "../x", ""]
BAD_LIST = [[], [-1e9], [True], ["a"], [math.nan], [math.inf], -0.01, [0.0, 0.0], "x"]
BAD_NAMES = ["../escaped", "/tmp/fe2dem-absolute", "a/b", "..", ".", "", " x", "a\\b",
             "x" * 200, 5, "tab\there"]


def bad_values(key):
    want = TYPES.get(key, float)
    if key == "element":
        return [1, "Q9", "", "../q1"]
    if key in ("platens", "strategy"):
        return [1, "", "rough ", "../x"]
    return {float: BAD_FLOAT, int: BAD_INT, bool: BAD_BOOL, str: BAD_STR,
            list: BAD_LIST}[want]


# --- the generator --------------------------------------------------------------------

def generate(seed: int = SEED) -> list[dict]:
    """Probes: {cls, label, argv, case (text or bytes, or None), corrupt(sandbox) or
    None, words: what the message must contain}. ``argv`` may hold ``{S}`` (the
    sandbox) and ``{case}``."""
    rng = random.Random(seed)
    probes = []

    def add(cls, label, argv, words=(), case=None, corrupt=None, base="elastic"):
        probes.append(dict(cls=cls, label=label, argv=argv, words=list(words), case=case,
                           corrupt=corrupt, base=base))

    run = ["run", "{case}", "--out", "{S}/out", "--quiet"]
    force = ["run", "{case}", "--out", "{S}/run", "--force", "--quiet"]  # onto a real run
    # case values: a random bad value in every schema key (and the elastic material)
    keys = [(s, k) for s, table in SCHEMA.items() for k in table if k != "max_increment"]
    keys += [("material", "young_modulus"), ("material", "poisson_ratio"),
             ("material", "kind")]
    for section, key in keys:
        raw = elastic_raw()
        value = rng.choice(bad_values(key) if section != "material" or key != "kind"
                           else BAD_STR)
        raw.setdefault(section, {})[key] = value
        add("case-value", f"{section}.{key}={value!r}"[:60], rng.choice([run, force]),
            [key], toml_text(raw))
    # structure
    for label, edit, word in [
            ("unknown top key", lambda r: r.update(meshes={}), "meshes"),
            ("unknown section key", lambda r: r["mesh"].update(nxx=3), "mesh.nxx"),
            ("section not a table", lambda r: r.update(mesh=5), "mesh"),
            ("material missing", lambda r: r.pop("material"), "material"),
            ("material kind missing", lambda r: r["material"].pop("kind"), "material.kind"),
            ("required key missing", lambda r: r["loading"].pop("confining_pressure"),
             "loading.confining_pressure"),
            ("unknown material key", lambda r: r["material"].update(young_modulos=1.0),
             "material.young_modulos"),
            ("material as a list", lambda r: r.update(material=[1, 2]), "material")]:
        raw = elastic_raw()
        edit(raw)
        add("case-structure", label, rng.choice([run, force]), [word], toml_text(raw))
    # names that are paths: no --out, so the default runs/<name> would be used
    for name in BAD_NAMES:
        raw = elastic_raw()
        raw["name"] = name
        add("case-name", f"name={name!r}"[:40], ["run", "{case}", "--quiet"], ["'name'"],
            toml_text(raw))
    # case files that are not (readable) TOML files
    cut = rng.randrange(0, len(ELASTIC) - 12)
    for label, argv, case, words in [
            ("missing file", ["run", "{S}/nothing.toml"], None, ["nothing.toml"]),
            ("a directory", ["run", "{S}/run"], None, ["is a directory"]),
            ("/dev/zero", ["run", "/dev/zero"], None, ["/dev/zero", "regular file"]),
            ("/dev/null", ["run", "/dev/null", "--out", "{S}/out"], None, ["/dev/null"]),
            ("binary garbage", run, bytes(rng.randrange(256) for _ in range(300)),
             ["case.toml"]),
            ("latin-1 text", run, ELASTIC.encode("utf-8").replace(b"Linear", b"Lin\xe9ar"),
             ["case.toml", "UTF-8"]),
            (f"truncated at {cut}", run, ELASTIC[:cut], ["case.toml"]),
            ("TOML syntax", run, ELASTIC.replace("nx = 4", "nx == 4"), ["case.toml", "TOML"]),
            ("duplicate key", run, ELASTIC.replace("nx = 4", "nx = 4\nnx = 5"), ["case.toml"]),
            ("empty", run, "", ["missing"])]:
        add("case-file", label, argv, words, case)
    # sizes that cannot fit: refused from the estimate, before any allocation
    for label, edit, words in [
            ("nx 1e7", lambda r: r["mesh"].update(nx=10_000_000), ["mesh.nx"]),
            ("nx int64", lambda r: r["mesh"].update(nx=2**63 - 1), ["mesh.nx"]),
            ("mesh 1e5 x 1e5", lambda r: r["mesh"].update(nx=100_000, ny=100_000),
             ["GiB", "mesh.nx"]),
            ("width 1e308", lambda r: r["mesh"].update(width=1e308), ["mesh.width"]),
            ("sigma3 1e308", lambda r: r["loading"].update(confining_pressure=1e308),
             ["loading.confining_pressure"]),
            ("20000 targets", lambda r: r["loading"].update(axial_strain=[-0.01] * 20_000),
             ["loading.axial_strain"])]:
        raw = elastic_raw()
        edit(raw)
        add("size", label, run, words, toml_text(raw))
    raw = elastic_raw()
    raw["mesh"].update(nx=1, ny=2)
    raw["material"] = {"kind": "rev", "particles": 10_000_000}
    add("size", "1e7 spheres per REV", run, ["GiB", "material.particles"], toml_text(raw))
    # output folders
    for label, argv, words in [
            ("--out ''", ["run", "{case}", "--out", ""], ["--out"]),
            ("--out under a file", ["run", "{case}", "--out", "{S}/keep.txt/sub"],
             ["--out", "is a file"]),
            ("--out is a file", ["run", "{case}", "--out", "{S}/keep.txt"], ["--out"]),
            ("--out unwritable", ["run", "{case}", "--out", "/proc/fe2dem-fuzz/out"],
             ["--out", "cannot create"]),
            ("--out not empty", ["run", "{case}", "--out", "{S}/run"], ["--out", "--force"]),
            ("--out NUL", ["run", "{case}", "--out", "{S}/a\0b"], ["--out"])]:
        add("out-folder", label, argv, words, ELASTIC)
    # flags of fe2dem run
    for label, extra, words in [
            ("--checkpoint-every -1", ["--checkpoint-every", "-1"], ["--checkpoint-every"]),
            ("--checkpoint-every two", ["--checkpoint-every", "two"], ["--checkpoint-every"]),
            ("--checkpoint-every 1e99", ["--checkpoint-every", "1e99"], ["--checkpoint-every"]),
            ("--checkpoint-seconds nan", ["--checkpoint-seconds", "nan"], ["--checkpoint-seconds"]),
            ("--checkpoint-seconds=-5", ["--checkpoint-seconds=-5"], ["--checkpoint-seconds"]),
            ("--checkpoint-seconds inf", ["--checkpoint-seconds", "inf"], ["--checkpoint-seconds"]),
            ("unknown flag", ["--frobnicate"], ["--frobnicate"]),
            ("--resume with CASE", ["--resume", "{S}/run"], ["do not give a CASE"]),
            ("--out without value", ["--out"], ["--out"])]:
        add("run-flag", label, ["run", "{case}", "--out", "{S}/out"] + extra, words, ELASTIC)
    add("run-flag", "--resume ''", ["run", "--resume", ""], ["--resume"])
    add("run-flag", "--resume --force", ["run", "--resume", "{S}/run", "--force"], ["--force"])
    add("run-flag", "--resume nowhere", ["run", "--resume", "{S}/nowhere"], ["--resume"])
    # flags of fe2dem rev biaxial (each refused before a sphere is placed)
    rev = ["rev", "biaxial", "--out", "{S}/rev"]
    for label, extra, words in [
            ("--particles 2", ["--particles", "2"], ["--particles"]),
            ("--particles 1e7", ["--particles", "10000000"], ["--particles", "GiB"]),
            ("--particles x", ["--particles", "x"], ["--particles"]),
            ("--records 1e9", ["--records", "1000000000"], ["--records"]),
            ("--records 0", ["--records", "0"], ["--records"]),
            ("--axial-strain -0.01", ["--axial-strain=-0.01"], ["--axial-strain", "positive"]),
            ("--axial-strain 0.7", ["--axial-strain", "0.7"], ["--axial-strain"]),
            ("--kn-coh nan", ["--kn-coh", "nan"], ["--kn-coh"]),
            ("--delta0 -1e-6", ["--delta0", "-1e-6"], ["--delta0=-1e-6"]),
            ("--delta0=-1e-6", ["--delta0=-1e-6"], ["--delta0 = -1e-6", "[0, 1)"]),
            ("--sigma3 inf", ["--sigma3", "inf"], ["--sigma3"]),
            ("--a-max < --a-min", ["--a-min", "4e-4", "--a-max", "3e-4"], ["--a-max", "--a-min"]),
            ("--chi-star 0.5", ["--chi-star", "0.5"], ["--chi-star"]),
            ("--seed -1", ["--seed=-1"], ["--seed"]),
            ("--friction -0.1", ["--friction=-0.1"], ["--friction"]),
            ("--inertial 0", ["--inertial", "0"], ["--inertial"]),
            ("--density abc", ["--density", "abc"], ["--density"]),
            ("--out ''", ["--out", ""], ["--out"]),
            ("--out not empty", ["--out", "{S}/run"], ["--out", "--force"]),
            ("--out under a file", ["--out", "{S}/keep.txt/rev"], ["--out"])]:
        add("rev-flag", label, rev + extra, words)
    # corrupt manifests: --resume must refuse before truncating, deleting or appending
    resume = ["run", "--resume", "{S}/run", "--quiet"]

    def manifest_edit(edit):
        def corrupt(sandbox):
            path = sandbox / "run" / "checkpoint" / "manifest.json"
            m = json.loads(path.read_text())
            new = edit(m)
            path.write_text(new if isinstance(new, str) else json.dumps(m if new is None else new))
        return corrupt

    edits = [
        ("a list", lambda m: []), ("a string", lambda m: '"manifest"'),
        ("not JSON", lambda m: "{format: 1"), ("empty", lambda m: ""),
        ("deep nesting", lambda m: "[" * 100_000),
        ("no fe", lambda m: m.pop("fe") and None), ("no outputs", lambda m: m.pop("outputs") and None),
        ("no records", lambda m: m.pop("records") and None),
        ("unknown reason", lambda m: m.update(reason="BOGUS")),
        ("a diverged reason", lambda m: m.update(reason="DIVERGED_NAN")),
        ("increment NaN", lambda m: m.update(increment=math.nan)),
        ("increment 0", lambda m: m.update(increment=0)),
        ("increment -1", lambda m: m.update(increment=-1.0)),
        ("increment 1e-300", lambda m: m.update(increment=1e-300)),
        ("time -1", lambda m: m.update(time=-1)),
        ("time past the end", lambda m: (m.update(time=1e9), m["records"][-1].update(time=1e9))
         and None),
        ("step -1", lambda m: m.update(step=-1)), ("step '4'", lambda m: m.update(step="4")),
        ("step true", lambda m: m.update(step=True)), ("step 1e12", lambda m: m.update(step=10**12)),
        ("format 99", lambda m: m.update(format=99)),
        ("outputs ../victim.txt", lambda m: m["outputs"].update({"../victim.txt": 0})),
        ("outputs case.toml", lambda m: m["outputs"].update({"case.toml": 0})),
        ("outputs absolute", lambda m: m["outputs"].update({"/etc/hostname": 0})),
        ("outputs size -1", lambda m: m["outputs"].update({"steps.csv": -1})),
        ("outputs size huge", lambda m: m["outputs"].update({"steps.csv": 10**15})),
        ("outputs a list", lambda m: m.update(outputs=["steps.csv"])),
        ("fe outside", lambda m: m.update(fe="../../victim.txt")),
        ("fe absolute", lambda m: m.update(fe="/etc/hostname")),
        ("material file outside", lambda m: m["material"].update(file="../../victim.txt")),
        ("material kind pickle", lambda m: m["material"].update(kind="pickle")),
        ("n_points 3", lambda m: m.update(n_points=3)),
        ("xdmf_steps 99", lambda m: m.update(xdmf_steps=99)),
        ("records short", lambda m: m.update(records=m["records"][:2])),
        ("record not a dict", lambda m: m["records"].__setitem__(1, 7)),
    ]
    for label, edit in rng.sample(edits, len(edits)):
        add("manifest", label, resume, ["--resume", "manifest"], corrupt=manifest_edit(edit))

    # the checkpoint's files and the run's own files
    def fe_file(sandbox):
        return next((sandbox / "run" / "checkpoint").glob("fe_s*.npz"))

    def truncate_fe(sandbox):
        p = fe_file(sandbox)
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])

    def garbage_fe(sandbox):
        fe_file(sandbox).write_bytes(b"PK\x03\x04" + bytes(200))

    def flip_fe(sandbox):  # a bit flipped inside the data: the CRC catches it
        p = fe_file(sandbox)
        data = bytearray(p.read_bytes())
        data[len(data) // 2] ^= 0xFF
        p.write_bytes(bytes(data))

    def drop_material(sandbox):
        next((sandbox / "run" / "checkpoint").glob("material_s*.npz")).unlink()

    def checkpoint_link(sandbox):
        ck = sandbox / "run" / "checkpoint"
        shutil.move(ck, sandbox / "elsewhere")
        ck.symlink_to(sandbox / "elsewhere")

    for label, corrupt, words in [
            ("fe .npz truncated", truncate_fe, ["fe_s"]), ("fe .npz garbage", garbage_fe, ["fe_s"]),
            ("fe .npz bit flip", flip_fe, ["fe_s"]), ("material .npz missing", drop_material,
                                                    ["material_s"]),
            ("checkpoint is a link outside", checkpoint_link, ["outside"])]:
        add("checkpoint-file", label, resume, words, corrupt=corrupt)

    def steps_link(sandbox):
        p = sandbox / "run" / "steps.csv"
        shutil.copy(p, sandbox / "victim_steps.csv")
        p.unlink()
        p.symlink_to(sandbox / "victim_steps.csv")

    def fields_link(sandbox):
        p = sandbox / "run" / "fields.h5"
        shutil.move(p, sandbox / "victim.h5")
        p.symlink_to(sandbox / "victim.h5")

    def short_steps(sandbox):
        p = sandbox / "run" / "steps.csv"
        p.write_bytes(p.read_bytes()[:20])

    def case_edit(text):
        def corrupt(sandbox):
            (sandbox / "run" / "case.toml").write_text(text)
        return corrupt

    for label, corrupt, words in [
            ("steps.csv a link outside", steps_link, ["steps.csv", "outside"]),
            ("fields.h5 a link outside", fields_link, ["fields.h5", "outside"]),
            ("steps.csv shorter", short_steps, ["steps.csv", "shorter"]),
            ("case.toml not TOML", case_edit("[mesh\n"), ["case.toml"]),
            ("case.toml another mesh", case_edit(ELASTIC.replace("nx = 4", "nx = 3")),
             ["mesh.nx", "differs from the case its checkpoint"]),
            ("case.toml bad value", case_edit(ELASTIC.replace("nx = 4", "nx = true")),
             ["mesh.nx"])]:
        add("run-file", label, resume, words, corrupt=corrupt)
    return probes


PROBES = generate()


# --- the sandbox ----------------------------------------------------------------------

def snapshot(root: Path) -> dict:
    """Every entry under ``root``: file bytes, link targets, folders."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                out[rel] = ("link", os.readlink(p))
            elif p.is_dir():
                out[rel] = ("dir",)
            else:
                out[rel] = ("file", p.read_bytes())
    return out


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    """A run of the elastic case with a checkpoint at every step, then 'killed' (its
    summary removed): a resumable run folder."""
    root = tmp_path_factory.mktemp("fuzz-base")
    (root / "case.toml").write_text(ELASTIC)
    assert main(["run", str(root / "case.toml"), "--out", str(root / "run"),
                 "--checkpoint-every", "1", "--quiet"]) == 0
    (root / "run" / "summary.json").unlink()
    for name in ("reaction.png", "iterations.png", "residuals.png"):
        (root / "run" / name).unlink()
    return root / "run"


def sandbox_for(tmp_path: Path, base_run: Path, probe: dict) -> Path:
    sandbox = tmp_path / "sandbox"
    sandbox.mkdir()
    if probe["corrupt"] is not None or any("{S}/run" in a for a in probe["argv"]):
        shutil.copytree(base_run, sandbox / "run", symlinks=True)  # a previous run
    (sandbox / "keep.txt").write_text("a file that was here before\n")
    (sandbox / "victim.txt").write_text("must never change\n")
    if probe["case"] is not None:
        data = probe["case"]
        (sandbox / "case.toml").write_bytes(data if isinstance(data, bytes) else data.encode())
    if probe["corrupt"] is not None:
        probe["corrupt"](sandbox)
    return sandbox


def assert_one_clean_line(code, err: str, words, label):
    lines = [l for l in err.splitlines() if l.strip()]
    errors = [l for l in lines if l.startswith("fe2dem: error: ")]
    assert code == 2, (label, code, err)
    assert len(errors) == 1 and lines[-1] == errors[0], (label, err)
    assert "Traceback" not in err, (label, err)
    for word in words:
        assert word in errors[0], (label, word, errors[0])


@pytest.mark.parametrize("probe", PROBES, ids=[f"{p['cls']}:{p['label']}" for p in PROBES])
def test_a_malformed_input_gets_one_clean_line_and_changes_nothing(
        probe, base_run, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sizes_module, "available_memory", lambda: MEMORY)
    monkeypatch.setattr(rev_cli, "_available_memory", lambda: MEMORY)
    sandbox = sandbox_for(tmp_path, base_run, probe)
    monkeypatch.chdir(sandbox)  # the default runs/<name> would land here
    argv = [a.replace("{S}", str(sandbox)).replace("{case}", str(sandbox / "case.toml"))
            for a in probe["argv"]]
    before = snapshot(tmp_path)
    capsys.readouterr()
    code = main(argv)
    err = capsys.readouterr().err
    assert_one_clean_line(code, err, probe["words"], probe["label"])
    assert snapshot(tmp_path) == before, probe["label"]


def test_the_generator_covers_every_class_with_a_few_dozen_probes():
    assert [p["label"] for p in generate()] == [p["label"] for p in PROBES]
    assert {p["cls"] for p in PROBES} == set(CLASSES)
    assert len(PROBES) >= 100


@pytest.mark.parametrize("argv, corrupt", [
    (["run", "{S}/nothing.toml"], None),
    (["run", "--resume", "{S}/run"], "manifest"),
    (["rev", "biaxial", "--records", "1000000000", "--out", "{S}/rev"], None),
], ids=["missing case", "manifest a list", "records 1e9"])
def test_no_traceback_reaches_a_real_stderr(argv, corrupt, base_run, tmp_path):
    sandbox = tmp_path / "sandbox"
    shutil.copytree(base_run, sandbox / "run")
    if corrupt:
        (sandbox / "run" / "checkpoint" / "manifest.json").write_text("[]")
    before = snapshot(sandbox)
    argv = [a.replace("{S}", str(sandbox)) for a in argv]
    proc = subprocess.run([sys.executable, "-m", "coupling.cli", *argv], capture_output=True,
                          text=True, timeout=120, cwd=sandbox)
    assert_one_clean_line(proc.returncode, proc.stderr, [], argv)
    assert snapshot(sandbox) == before

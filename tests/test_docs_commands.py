"""Every command the docs print works when pasted into a fresh clone after the README's
set-up (run from the repository root with the environment active).

The commands are the code blocks' lines and the inline code spans (table cells included)
of README.md, cases/README.md and bench/*.md that start with ``fe2dem``, ``python``,
``python3``, ``mpiexec``, ``pip`` or ``.venv/bin/...`` (after ``VAR=value`` prefixes).
For each: a ``fe2dem`` sub-command exists and accepts every flag given (its argparse
parser, built by :func:`coupling.cli.build_parser`); ``python -m X`` names an importable
module (this repository's: the file exists); ``python path/x.py`` names a script that
exists; a repository script's flags are those of its own argparse parser (captured from
its ``main`` without running it); ``mpiexec -n N`` is followed by such a command; the
scripts, modules and files named (``*.toml``, ``*.py``, ``*.csv`` inputs) are files of a
fresh clone (``git ls-files``). Words in capitals (``DIR``, ``CASE.toml``, ``K``) are
placeholders; a ``<...>`` template must fit at least one file.

The README says once, right after the set-up, to ``source .venv/bin/activate``; after it
the docs use bare commands (``.venv/bin/...`` only in the set-up itself). No doc names a
machine-specific absolute path (``/work/...``, ``/tmp/...``, ``/home/...``).
"""
import argparse
import glob
import importlib
import importlib.util
import os
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "cases/README.md"] + sorted(
    os.path.relpath(p, ROOT) for p in glob.glob(str(ROOT / "bench" / "*.md")))
PROGRAMS = {"fe2dem", "python", "python3", "mpiexec", "pip", "cd"}
ENVIRONMENT = {"fe2dem", "python", "pip", "mpiexec", "pytest"}  # what .venv/bin/ holds
REPO_PACKAGES = {"cases", "rev", "coupling", "fem", "bench", "tests"}
OUTPUT_FLAGS = {"--out", "--csv"}  # their values are written, need not exist
FILE = re.compile(r"\.(toml|py|csv|json|h5|npz)$")
PLACEHOLDER = re.compile(r"(^|[^A-Za-z])[A-Z][A-Z0-9_]*([^A-Za-z]|$)")
MACHINE_PATH = re.compile(r"(?<![\w.~$-])/(work|tmp|home|root|Users|mnt|scratch|opt|private)"
                          r"(/|\b)")
ACTIVATE = "source .venv/bin/activate"
SETUP = re.compile(r"^python3 -m venv \.venv")
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)


def _tracked() -> set[str] | None:
    """The files a fresh clone has (``git ls-files``); None outside a git checkout."""
    import subprocess
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                             check=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return set(out.decode().split("\0")) - {""}


TRACKED = _tracked()


def in_clone(path: Path) -> bool:
    """``path`` (absolute, under ROOT) is a file of a fresh clone."""
    if not path.is_file():
        return False
    return TRACKED is None or path.relative_to(ROOT).as_posix() in TRACKED


# --- reading the docs -----------------------------------------------------------------

def _words(text: str) -> list[str]:
    try:
        return shlex.split(text, comments=True)
    except ValueError:
        return text.split()


def _is_command(text: str) -> bool:
    words = _words(text)
    while words and re.match(r"^[A-Z_][A-Z0-9_]*=", words[0]):
        words = words[1:]
    return bool(words) and (words[0] in PROGRAMS or words[0].startswith(".venv/bin/"))


def commands(doc: str, text: str | None = None) -> list[tuple[str, int, str, bool]]:
    """(doc, line, command, in a set-up block) of every command printed in ``doc``."""
    text = (ROOT / doc).read_text(encoding="utf-8") if text is None else text
    found = []
    for m in FENCE.finditer(text):
        line0 = text[:m.start()].count("\n") + 2
        setup = bool(SETUP.match(m.group(1)))
        body = m.group(1).replace("\\\n", " ")
        for i, raw in enumerate(body.splitlines()):
            for part in raw.split("&&"):
                part = part.strip()
                if part and _is_command(part):
                    found.append((doc, line0 + i, part, setup))
    rest = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    for m in re.finditer(r"`([^`]+)`", rest):
        span = " ".join(m.group(1).split())
        if len(_words(span)) >= 2 and _is_command(span):
            found.append((doc, rest[:m.start()].count("\n") + 1, span, False))
    return found


# --- the parsers a command is checked against -------------------------------------------

class _Captured(BaseException):  # BaseException: a script's `except Exception` lets it by
    def __init__(self, parser):
        self.parser = parser


def _capture(self, args=None, namespace=None):
    raise _Captured(self)


_PARSERS: dict = {}


def script_parser(module_name: str | None, path: Path):
    """The argparse parser a repository script's ``main`` builds, without running it
    (``parse_args`` raises it out); None for a script without argparse."""
    key = module_name or str(path)
    if key in _PARSERS:
        return _PARSERS[key]
    if "argparse" not in path.read_text(encoding="utf-8"):
        _PARSERS[key] = None
        return None
    if module_name is not None:
        module = importlib.import_module(module_name)
    else:
        spec = importlib.util.spec_from_file_location(f"_doc_{path.stem}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    real = argparse.ArgumentParser.parse_args
    argparse.ArgumentParser.parse_args = _capture
    try:
        module.main([])
    except _Captured as got:
        parser = got.parser
    else:
        raise AssertionError(f"{key}: main() parsed no arguments")
    finally:
        argparse.ArgumentParser.parse_args = real
    _PARSERS[key] = parser
    return parser


def fe2dem_parser():
    if "fe2dem" not in _PARSERS:
        from coupling.cli import build_parser
        _PARSERS["fe2dem"] = build_parser()
    return _PARSERS["fe2dem"]


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return None


# --- checking one command ---------------------------------------------------------------

def _placeholder(word: str) -> bool:
    return bool(PLACEHOLDER.search(word)) or "<" in word


def _check_flags(parser, words, where) -> list[str]:
    problems = []
    for w in words:
        if w.startswith("-") and not re.match(r"^-\d", w):
            flag = w.split("=", 1)[0]
            if parser is None:
                problems.append(f"{where}: {flag} given, but it reads no flags")
            elif flag not in parser._option_string_actions:
                problems.append(f"{where} has no flag {flag}")
    return problems


def _check_files(words) -> list[str]:
    problems = []
    for prev, w in zip([None, *words], words):
        if prev in OUTPUT_FLAGS or w.startswith("-") or _placeholder(w):
            continue
        if FILE.search(w) and not in_clone(ROOT / w):
            problems.append(f"the file {w} does not exist")
    return problems


def _check_template(command: str) -> list[str]:
    words = _words(command)
    if words[0] not in ("python", "python3") or len(words) < 2:
        return []
    target = words[2] if words[1] == "-m" and len(words) > 2 else words[1]
    if words[1] == "-m":
        target = target.replace(".", "/") + ".py"
    pattern = re.sub(r"<[^>]*>", "*", target)
    if not glob.glob(str(ROOT / pattern)):
        return [f"nothing in the repository fits the template {target} ({pattern})"]
    return []


def check(command: str, setup: bool = False) -> list[str]:
    """What is wrong with ``command`` pasted in the repository root with the environment
    active ([] when nothing)."""
    if "<" in command:  # a template (python -m cases.<study>): something must fit it
        return _check_template(command)
    words = [w.strip("[]") for w in _words(command)]
    words = [w for w in words if w and w not in ("...", "…")]
    while words and re.match(r"^[A-Z_][A-Z0-9_]*=", words[0]):
        words = words[1:]
    prog, args = words[0], words[1:]
    problems = []
    if prog.startswith(".venv/bin/"):
        prog = prog[len(".venv/bin/"):]
        if not setup:
            problems.append(f"names .venv/bin/{prog}: after the set-up the docs use the "
                            f"active environment ({ACTIVATE}) and bare commands")
        if prog not in ENVIRONMENT:
            problems.append(f".venv/bin/{prog} is not made by the set-up")
    if prog == "cd":
        return problems + [f"cd {' '.join(args)}: commands run from the repository root"]
    if prog == "pip":
        return problems
    if prog == "mpiexec":
        if args[:1] not in (["-n"], ["-np"]) or len(args) < 2:
            return problems + ["mpiexec without -n N"]
        rest = args[2:]
        return problems + (check(shlex.join(rest), setup) if rest else [])
    if prog == "fe2dem":
        parser, path = fe2dem_parser(), ["fe2dem"]
        while True:
            choices = _subparsers(parser)
            if choices is None:
                break
            if not args or args[0] not in choices:
                sub = args[0] if args else "(none)"
                return problems + [f"{' '.join(path)} has no sub-command {sub} "
                                   f"(valid: {', '.join(choices)})"]
            path.append(args[0])
            parser, args = choices[args[0]], args[1:]
        return problems + _check_flags(parser, args, " ".join(path)) + _check_files(args)
    if prog in ("python", "python3"):
        if not args:
            return problems
        if args[0] == "-m":
            module, rest = args[1], args[2:]
            top = module.split(".")[0]
            if top in REPO_PACKAGES:
                base = ROOT / Path(*module.split("."))
                path = base.with_suffix(".py") if base.with_suffix(".py").is_file() \
                    else base / "__main__.py"
                if not in_clone(path):
                    return problems + [f"python -m {module}: no module {module} "
                                       f"({base}.py does not exist)"]
                if prog == "python3":
                    return problems
                return problems + _check_flags(script_parser(module, path), rest,
                                               f"python -m {module}") + _check_files(rest)
            if importlib.util.find_spec(module) is None:
                problems.append(f"python -m {module}: no module {module}")
            return problems
        script, rest = args[0], args[1:]
        path = ROOT / script
        if not in_clone(path):
            return problems + [f"python {script}: the script does not exist"]
        package = path.parent / "__init__.py"
        module = ".".join(Path(script).with_suffix("").parts) if package.is_file() else None
        return problems + _check_flags(script_parser(module, path), rest,
                                       f"python {script}") + _check_files(rest)
    return problems + [f"{prog}: not a command the set-up provides"]


def doc_problems(doc: str, text: str | None = None) -> list[str]:
    """Every problem of ``doc``: its commands, its absolute paths, and (README) the
    activation step after the set-up."""
    text = (ROOT / doc).read_text(encoding="utf-8") if text is None else text
    problems = [f"{d}:{line}: `{cmd}`: {p}" for d, line, cmd, setup in commands(doc, text)
                for p in check(cmd, setup)]
    for n, line in enumerate(text.splitlines(), 1):
        m = MACHINE_PATH.search(line)
        if m:
            problems.append(f"{doc}:{n}: a machine-specific absolute path "
                            f"({line[m.start():].split()[0]})")
    if doc == "README.md":
        setups = [m for m in FENCE.finditer(text) if SETUP.match(m.group(1))]
        table = text.find("## What you can run")
        after = text[setups[-1].end():table] if setups and table > 0 else ""
        if ACTIVATE not in after:
            problems.append(f"README.md: the set-up is not followed by `{ACTIVATE}` "
                            f"before 'What you can run' (its commands are bare)")
    return problems


# --- the tests --------------------------------------------------------------------------

def test_the_docs_print_commands():
    found = [c for doc in DOCS for c in commands(doc)]
    assert len(found) > 50
    printed = {cmd for _, _, cmd, _ in found}
    for expected in ("fe2dem run --resume DIR", "python -m bench.fe2_cost",
                     "python cases/tradeoff.py --out DIR --jobs 2"):
        assert expected in printed
    assert any(c.startswith("fe2dem compare") for c in printed)
    assert {d for d, *_ in found} >= {"README.md", "cases/README.md", "bench/tangent.md"}


@pytest.mark.parametrize("doc", DOCS)
def test_every_command_in_the_docs_works_in_a_fresh_clone(doc):
    problems = doc_problems(doc)
    assert not problems, "\n".join(problems)


def test_the_check_catches_broken_commands():
    """The check can fail: a flag that does not exist, a missing script or module or
    case file, a sub-command that does not exist, a path of one machine, a command that
    needs the environment named by hand, and a README without the activation step."""
    broken = {
        "fe2dem run CASE.toml --out DIR --checkpoint-evry 3": "has no flag --checkpoint-evry",
        "fe2dem rev biaxial --particles 100 --chi 2": "has no flag --chi",
        "fe2dem compare DIR1 DIR2 --outdir FIG_DIR": "has no flag --outdir",
        "fe2dem plot DIR": "has no sub-command plot",
        "fe2dem run cases/no_such_case.toml --out DIR": "no_such_case.toml does not exist",
        "python cases/no_such_study.py --out DIR": "the script does not exist",
        "python -m cases.no_such_study --out DIR": "no module cases.no_such_study",
        "python -m no_such_module_anywhere": "no module no_such_module_anywhere",
        "python cases/tradeoff.py --out DIR --jobz 2": "has no flag --jobz",
        "python -m bench.dem_throughput --n 1000 --bonde": "has no flag --bonde",
        "python bench/plot_throughput.py --csv x.csv": "reads no flags",
        "mpiexec -n 2 fe2dem run CASE.toml --ot DIR": "has no flag --ot",
        ".venv/bin/python -m bench.fem_assembly": "names .venv/bin/python",
        "python -m studies.<study>": "nothing in the repository fits",
        "cd bench": "run from the repository root",
    }
    for command, message in broken.items():
        problems = check(command)
        assert any(message in p for p in problems), (command, problems)
    for command in ("fe2dem run CASE.toml --out DIR --checkpoint-every 3",
                    "mpiexec -n K fe2dem run CASE.toml --out DIR",
                    "python cases/tradeoff.py --out DIR --jobs 2",
                    "OMP_NUM_THREADS=1 python -m bench.dem_throughput --n 1000 --bonded"):
        assert check(command) == [], command
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert doc_problems("README.md", readme) == []
    assert any("absolute path (/work/venv/bin/python)" in p for p in doc_problems(
        "README.md", readme + "\n```\n/work/venv/bin/python cases/tradeoff.py\n```\n"))
    assert any("python cases/tradeof.py: the script does not exist" in p
               for p in doc_problems(
                   "README.md", readme.replace("python cases/tradeoff.py --out DIR",
                                               "python cases/tradeof.py --out DIR")))
    assert any("source .venv/bin/activate" in p for p in doc_problems(
        "README.md", readme.replace(ACTIVATE, "activate the environment")))

"""The README's two commands are what CI and users run: keep them in sync with .ci/run."""
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def readme_commands():
    text = open(os.path.join(ROOT, "README.md")).read()
    return re.findall(r"```\n(python3 -m venv[^\n]*)\n```", text)


def test_readme_opens_with_two_self_contained_commands():
    commands = readme_commands()
    assert len(commands) >= 2
    main, tests = commands[0], commands[1]
    for cmd in (main, tests):
        assert "pip install" in cmd and cmd.startswith("python3 -m venv .venv")
    assert "pytest" in tests and "fe2dem" in main


def test_ci_runs_the_readme_test_command_as_written():
    tests = readme_commands()[1]
    ci = open(os.path.join(ROOT, ".ci", "run")).read().splitlines()
    assert tests in ci

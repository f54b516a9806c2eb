"""``fe2dem run CASE.toml --out DIR``: run a scene described in TOML.

A case has the sections below; every key is checked up front, and an unknown or mistyped
key is an error naming it (a typo never falls back to a default)::

    name = "biaxial_softening"
    [mesh]      element ("Q1"|"Q2"|"T3"|"T6"), width [m], height [m], nx, ny
    [material]  kind (a key of MATERIALS) and that kind's parameters (SI units)
    [loading]   confining_pressure σ3 [Pa], platens ("smooth"|"rough"),
                axial_strain = [targets...] (negative in compression), visited from 0
    [steps]     initial_increment, min_increment, max_increment, cut_factor, grow_factor,
                easy_iterations, max_steps   (increments in axial strain)
    [newton]    atol [N/m], rtol, stol, max_iterations, line_search
    [output]    xdmf (bool), figures (bool)

``DIR`` receives ``case.toml`` (the resolved case, runnable again), ``steps.csv``,
``newton.csv``, ``attempts.csv``, ``fields.xdmf`` + ``fields.h5``, ``summary.json``, the
figures ``reaction.png`` and ``iterations.png``, and ``checkpoint/`` (see
:mod:`coupling.checkpoint`).

Checkpoint/restart: ``--checkpoint-every K`` (default 10; 0 = only on a signal) writes a
checkpoint every K committed steps; SIGTERM/SIGINT write one at the next committed step
and stop (exit code 143/130). ``fe2dem run --resume DIR`` continues the run in ``DIR``
from its last checkpoint (the case is ``DIR/case.toml``), serially or on any number of
MPI ranks, and its records and fields are bitwise those of an uninterrupted run (wall
times aside). Every input is validated before ``DIR`` is touched.

Materials are built by factories keyed by ``kind`` (:data:`MATERIALS`); another module
adds one with :func:`register_material` (the FE² issue adds ``kind = "rev"``). A factory is
called as ``factory(params: dict, context: MaterialContext)`` and must reject unknown
parameters with a ValueError naming them.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import shutil
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["MATERIALS", "MaterialContext", "register_material", "resolve_case", "load_case",
           "run_case", "add_parser", "main", "DEFAULT_CASE", "dump_toml"]

REQUIRED = object()

SCHEMA: dict[str, dict] = {
    "mesh": {"element": "Q1", "width": REQUIRED, "height": REQUIRED, "nx": REQUIRED,
             "ny": REQUIRED},
    "loading": {"confining_pressure": REQUIRED, "platens": "smooth", "axial_strain": REQUIRED},
    "steps": {"initial_increment": REQUIRED, "min_increment": REQUIRED,
              "max_increment": math.inf, "cut_factor": 0.5, "grow_factor": 1.5,
              "easy_iterations": 4, "max_steps": 100_000},
    "newton": {"atol": 1e-10, "rtol": 1e-8, "stol": 0.0, "max_iterations": 20,
               "line_search": False},
    "output": {"xdmf": True, "figures": True},
}
TYPES = {"element": str, "platens": str, "axial_strain": list, "line_search": bool,
         "xdmf": bool, "figures": bool, "nx": int, "ny": int, "easy_iterations": int,
         "max_steps": int, "max_iterations": int}

def _default_case() -> str:
    """The embedded default case: ``cases/biaxial_rev.toml`` (a copy ships in the package
    so that ``fe2dem run`` works from any directory; a test keeps the two identical)."""
    return DEFAULT_CASE


DEFAULT_CASE = """\
# The default FE² case (`fe2dem run` with no argument): a plane-strain biaxial specimen
# whose every Gauss point is a bonded 3D periodic REV. Small enough for a laptop
# (a few minutes on 2 cores); scale it up with the mesh, `particles` and mpiexec.
# With χ* = 1 or 2 these 100-sphere REVs make Newton stall at the specimen's peak
# (about −0.79 %): the run then stops cleanly at the minimum increment.
name = "biaxial_rev"

[mesh]
element = "Q1"          # 2×2 Gauss points per element: 32 REVs
width = 0.05            # m
height = 0.1            # m (aspect ratio 2)
nx = 2
ny = 4

[material]
kind = "rev"
particles = 100         # spheres per REV
realizations = 4        # distinct packings, assigned by Gauss-point id
seed = 0
chi_star = 3.0          # progressive damage (1 = brittle; 1 and 2 stop at the peak here)
delta_n0 = 2.5e-6       # m
delta_t0 = 2.5e-6       # m
tangent = "condensed"

[loading]
confining_pressure = 20.0e6   # Pa
platens = "rough"
axial_strain = [-0.01]  # through the peak (about -0.98 %)

[steps]
initial_increment = 1.0e-3
min_increment = 1.0e-5
max_increment = 2.0e-3

[newton]
rtol = 5.0e-4       # above the REV noise floor near the peak (bench/roughness.md)
atol = 100.0        # N/m
max_iterations = 15
"""


# --- materials ------------------------------------------------------------------------

@dataclass(frozen=True)
class MaterialContext:
    """What a material factory gets besides its own parameters."""

    n_points: int  # ngp = elements × quadrature points
    gauss_point_ids: np.ndarray  # (ngp,) int, g = e·nqp + q (seed REVs from these)
    coordinates: np.ndarray  # (ngp, 2) [m]
    initial_stress: np.ndarray  # (3,) [Pa] Voigt, −σ3·I in plane
    initial_sigma_zz: float  # [Pa]
    case: dict  # the whole resolved case


MaterialFactory = Callable[[dict, MaterialContext], object]


def _dataclass_params(cls, params: dict, kind: str):
    names = {f.name for f in dataclasses.fields(cls)}
    for key in params:
        if key not in names:
            raise ValueError(f"unknown key 'material.{key}' for kind = {kind!r} "
                             f"(valid: {sorted(names)})")
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.name not in params]
    if required:
        raise ValueError(f"missing key 'material.{required[0]}' for kind = {kind!r}")
    return cls(**params)


def _elastic(params: dict, ctx: MaterialContext):
    from fem import ElasticParams, LinearElastic

    return LinearElastic(_dataclass_params(ElasticParams, params, "elastic"), ctx.n_points,
                         ctx.initial_stress, ctx.initial_sigma_zz)


def _softening(params: dict, ctx: MaterialContext):
    from fem import DamageParams, DeviatoricDamage

    return DeviatoricDamage(_dataclass_params(DamageParams, params, "softening"), ctx.n_points,
                           ctx.initial_stress, ctx.initial_sigma_zz)


def _rev(params: dict, ctx: MaterialContext):
    from coupling.material import rev_factory

    return rev_factory(params, ctx)


MATERIALS: dict[str, MaterialFactory] = {"elastic": _elastic, "softening": _softening,
                                         "rev": _rev}


def register_material(kind: str, factory: MaterialFactory, *, replace: bool = False) -> None:
    """Make ``[material] kind = "<kind>"`` build its points with ``factory(params, context)``."""
    if kind in MATERIALS and not replace:
        raise ValueError(f"material kind {kind!r} is already registered")
    MATERIALS[kind] = factory


# --- case files -----------------------------------------------------------------------

def _check_type(section: str, key: str, value):
    want = TYPES.get(key, float)
    where = f"'{section}.{key}'"
    if want is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} must be a number, got {value!r}")
        return float(value)
    if want is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return value
    if want is list:
        if not isinstance(value, list) or not value or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ValueError(f"{where} must be a non-empty list of numbers, got {value!r}")
        return [float(v) for v in value]
    if not isinstance(value, want):
        raise ValueError(f"{where} must be a {want.__name__}, got {value!r}")
    return value


def resolve_case(raw: dict) -> dict:
    """Validate a parsed case and fill in defaults; ValueError names any bad key."""
    if not isinstance(raw, dict):
        raise ValueError("a case must be a TOML table")
    known = set(SCHEMA) | {"name", "material"}
    for key in raw:
        if key not in known:
            raise ValueError(f"unknown key '{key}' (valid: {sorted(known)})")
    case: dict = {"name": raw.get("name", "case")}
    if not isinstance(case["name"], str):
        raise ValueError(f"'name' must be a string, got {case['name']!r}")
    for section, defaults in SCHEMA.items():
        given = raw.get(section, {})
        if not isinstance(given, dict):
            raise ValueError(f"'{section}' must be a table")
        for key in given:
            if key not in defaults:
                raise ValueError(f"unknown key '{section}.{key}' (valid: {sorted(defaults)})")
        resolved = {}
        for key, default in defaults.items():
            if key in given:
                resolved[key] = _check_type(section, key, given[key])
            elif default is REQUIRED:
                raise ValueError(f"missing key '{section}.{key}'")
            else:
                resolved[key] = default
        case[section] = resolved
    material = raw.get("material")
    if not isinstance(material, dict):
        raise ValueError("missing table 'material'")
    if "kind" not in material:
        raise ValueError("missing key 'material.kind'")
    if material["kind"] not in MATERIALS:
        raise ValueError(f"'material.kind' = {material['kind']!r} is not one of {sorted(MATERIALS)}")
    case["material"] = dict(material)
    _build_options(case)  # range checks of every dataclass now, not mid-run
    return case


def load_case(path) -> dict:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return resolve_case(raw)


def _build_options(case: dict):
    from fem import LoadProgram, NewtonOptions, StepOptions

    built = {}
    for section, cls, kwargs in (
            ("steps", StepOptions, case["steps"]),
            ("newton", NewtonOptions, case["newton"]),
            ("loading", LoadProgram, {"targets": tuple(case["loading"]["axial_strain"])})):
        try:
            built[section] = cls(**kwargs)
        except ValueError as exc:
            raise ValueError(f"[{section}] {exc}") from None
    from fem.mesh import ELEMENTS
    from fem.problem import PLATENS
    if case["mesh"]["element"] not in ELEMENTS:
        raise ValueError(f"'mesh.element' = {case['mesh']['element']!r} is not one of {sorted(ELEMENTS)}")
    if case["loading"]["platens"] not in PLATENS:
        raise ValueError(f"'loading.platens' = {case['loading']['platens']!r} is not one of {PLATENS}")
    return built


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ValueError(f"cannot write {value!r} to TOML")


def dump_toml(case: dict) -> str:
    """TOML text of a resolved case (scalars first, then one table per section)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in case.items() if not isinstance(v, dict)]
    for key, table in case.items():
        if isinstance(table, dict):
            lines += ["", f"[{key}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


# --- running --------------------------------------------------------------------------

ATTEMPT_COLUMNS = ("step", "attempt", "load", "increment", "iterations", "reason",
                   "material_step_factor", "committed")


class _Csv:
    """One CSV file, a row per call, flushed at once; ``append`` continues an existing
    file (after :func:`coupling.checkpoint.truncate_outputs`) instead of starting one."""

    def __init__(self, path, columns, append: bool = False):
        from fem.records import _fmt
        self._fmt = _fmt
        self._file = open(path, "a" if append else "w", newline="")
        self._writer = csv.DictWriter(self._file, columns, extrasaction="ignore")
        if not append:
            self._writer.writeheader()
            self._file.flush()

    def write(self, row: dict):
        self._writer.writerow({k: self._fmt(v) for k, v in row.items()})
        self._file.flush()

    def close(self):
        self._file.close()


class _Recorders:
    """``newton.csv`` (on_iteration), ``steps.csv`` (on_step), ``attempts.csv`` (on_attempt)."""

    FILES = ("newton.csv", "steps.csv", "attempts.csv")

    def __init__(self, out: Path, append: bool = False):
        from fem.records import NEWTON_COLUMNS, STEP_COLUMNS
        self._newton = _Csv(out / "newton.csv", NEWTON_COLUMNS, append)
        self._steps = _Csv(out / "steps.csv", STEP_COLUMNS, append)
        self._attempts = _Csv(out / "attempts.csv", ATTEMPT_COLUMNS, append)

    def on_iteration(self, row):
        self._newton.write(row)

    def on_step(self, record, state):
        self._steps.write(record)

    def on_attempt(self, record):
        self._attempts.write(record)

    def close(self):
        for f in (self._newton, self._steps, self._attempts):
            f.close()


class _Progress:
    def __init__(self, stream):
        self.stream = stream

    def on_step(self, record, state):
        if self.stream is not None and record["step"] > 0:
            print(f"step {record['step']:4d}  axial strain {record['axial_strain']:+.4e}  "
                  f"reaction {record['top_reaction']:+.4e} N/m  it {record['iterations']:2d}  "
                  f"cuts {record['cuts']}  {record['reason']}", file=self.stream, flush=True)


def _prepare_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(f"--out {out} exists and is not empty (use --force to overwrite)")
    out.mkdir(parents=True, exist_ok=True)


def _figures(out: Path, records: list) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    strain = np.array([r["axial_strain"] for r in records])
    reaction = np.array([r["top_reaction"] for r in records])
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(-strain, -reaction, "o-", ms=3)
    ax.set_xlabel("−axial strain [-]")
    ax.set_ylabel("−top reaction [N/m]")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "reaction.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    steps = [r["step"] for r in records[1:]]
    ax.bar(steps, [r["iterations"] for r in records[1:]], label="Newton iterations")
    ax.plot(steps, [r["cuts"] for r in records[1:]], "rx", label="cuts")
    ax.set_xlabel("step")
    ax.set_ylabel("count")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "iterations.png", dpi=120)
    plt.close(fig)


def build(case: dict):
    """(problem, material, program, step options, newton options) of a resolved case."""
    from fem import biaxial_mesh, biaxial_problem, gauss_point_coordinates

    m = case["mesh"]
    try:
        mesh = biaxial_mesh(m["width"], m["height"], m["nx"], m["ny"], m["element"])
    except ValueError as exc:
        raise ValueError(f"[mesh] {exc}") from None
    load = case["loading"]
    try:
        problem = biaxial_problem(mesh, m["element"], load["confining_pressure"], load["platens"])
    except ValueError as exc:
        raise ValueError(f"[loading] {exc}") from None
    if problem.dirichlet_dofs.size == 0:
        raise ValueError("[mesh] the mesh has no Dirichlet boundary (no prescribed DOF)")
    s3 = load["confining_pressure"]
    ctx = MaterialContext(problem.n_points, np.arange(problem.n_points),
                          gauss_point_coordinates(problem.assembler.basis),
                          np.array([-s3, -s3, 0.0]), -s3, case)
    params = {k: v for k, v in case["material"].items() if k != "kind"}
    try:
        material = MATERIALS[case["material"]["kind"]](params, ctx)
    except ValueError as exc:
        raise ValueError(f"[material] {exc}") from None
    except TypeError as exc:
        raise ValueError(f"[material] {exc}") from None
    opts = _build_options(case)
    return problem, material, opts["loading"], opts["steps"], opts["newton"]


def run_case(case: dict, out, force: bool = False, progress=None, *,
             checkpoint_every: int = 0, resume: bool = False, signals: bool = False):
    """Run a resolved case into directory ``out``; returns the :class:`fem.RunResult`.

    ``checkpoint_every`` K > 0: a checkpoint every K committed steps; ``signals``: SIGTERM
    and SIGINT write a checkpoint at the next committed step and stop the run
    (``result.interrupted``, ``result.signal``). ``resume``: continue the run in ``out``
    from its last checkpoint (``case`` must be the run's ``case.toml``).
    """
    from fem import run_steps
    from fem.output import XdmfSeries

    from . import checkpoint as ckpt

    out = Path(out)
    if not (isinstance(checkpoint_every, int) and not isinstance(checkpoint_every, bool)
            and checkpoint_every >= 0):
        raise ValueError(f"checkpoint_every = {checkpoint_every!r} is out of range: valid is "
                         f"an integer >= 0")
    manifest = ckpt.load_manifest(out) if resume else None  # validated, nothing touched
    problem, material, program, steps, newton = build(case)
    closers = []
    start = None
    checkpointer = None
    try:
        if manifest is not None:
            if manifest["n_points"] != problem.n_points:
                raise ValueError(f"--resume {out}: the checkpoint has {manifest['n_points']} "
                                 f"Gauss points, the case {problem.n_points}")
            ckpt.load_material(material, ckpt.checkpoint_dir(out), manifest["material"])
            start = ckpt.load_state(out, manifest)
            ckpt.truncate_outputs(out, manifest)
        else:
            _prepare_out(out, force)
            stale = ckpt.checkpoint_dir(out)
            if stale.is_dir():  # a previous run's checkpoint must not be resumed into this one
                shutil.rmtree(stale)
            (out / "case.toml").write_text(dump_toml(case))
        t0 = time.perf_counter()
        recorder = _Recorders(out, append=manifest is not None)
        closers.append(recorder)
        observers = [recorder, _Progress(progress)]
        if case["output"]["xdmf"]:
            series = XdmfSeries(out / "fields.xdmf", problem,
                                resume_steps=manifest["xdmf_steps"] if manifest else None)
            closers.append(series)
            observers.append(series)
        if checkpoint_every > 0 or signals:
            checkpointer = ckpt.Checkpointer(out, material, checkpoint_every,
                                             outputs=_Recorders.FILES,
                                             xdmf=case["output"]["xdmf"],
                                             n_points=problem.n_points, signals=signals)
            if manifest is not None:
                checkpointer.last_step = manifest["step"]
            observers.append(checkpointer)
        result = run_steps(problem, material, program, steps, newton, observers, start=start)
    finally:
        if checkpointer is not None:
            checkpointer.restore_signals()
        for c in closers:
            c.close()
        close = getattr(material, "close", None)
        if close is not None:  # an MPI farm releases its worker ranks here
            close()
    result.signal = checkpointer.signal if checkpointer is not None else None
    if case["output"]["figures"]:
        _figures(out, result.steps)
    summary = {"name": case["name"], "completed": result.completed, "reason": result.reason.name,
               "message": result.message, "n_steps": len(result.steps) - 1,
               "n_gauss_points": problem.n_points, "n_dofs": int(problem.assembler.n_dofs),
               "final_axial_strain": result.steps[-1]["axial_strain"],
               "final_top_reaction": result.steps[-1]["top_reaction"],
               "interrupted": result.interrupted,
               "resumed_from_step": manifest["step"] if manifest else None,
               "last_checkpoint_step": checkpointer.last_step if checkpointer else None,
               "wall_time": time.perf_counter() - t0}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return result


# --- command line ---------------------------------------------------------------------

def _cli_run(args) -> int:
    from . import checkpoint as ckpt

    if args.resume is not None:
        out = Path(args.resume)
        if args.case is not None:
            raise ValueError(f"--resume {out} continues the case of {out / 'case.toml'}; "
                             f"do not give a CASE ({args.case})")
        if args.out is not None and Path(args.out).resolve() != out.resolve():
            raise ValueError(f"--resume {out} writes into {out}; --out {args.out} differs")
        if not (out / "case.toml").is_file():
            raise ValueError(f"--resume {out}: {out / 'case.toml'} does not exist")
        case = load_case(out / "case.toml")
        ckpt.load_manifest(out)  # every rank checks it before any REV is built
    elif args.case is None:
        case = resolve_case(tomllib.loads(_default_case()))
        out = Path(args.out) if args.out else Path("runs") / case["name"]
    else:
        case = load_case(args.case)
        out = Path(args.out) if args.out else Path("runs") / case["name"]
    from coupling.farm import world
    comm = world()
    if comm is not None and case["material"]["kind"] != "rev":
        # only REVs are farmed: N ranks would run N copies into the same directory
        raise ValueError(f"material.kind = {case['material']['kind']!r} runs in one process; "
                         f"launch it without mpiexec (only kind = 'rev' uses MPI ranks)")
    if comm is not None and comm.Get_rank() != 0:
        # a worker rank: hold a block of REVs and serve rank 0 until it says stop; signals
        # are rank 0's business (it checkpoints, with the workers' help, then stops them)
        import signal
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)
        _, material, *_ = build(case)
        material.farm.serve()
        return 0
    try:
        result = run_case(case, out, force=args.force,
                          progress=None if args.quiet else sys.stdout,
                          checkpoint_every=args.checkpoint_every,
                          resume=args.resume is not None, signals=True)
    except BaseException as exc:
        if comm is None:
            raise
        # never leave worker ranks waiting: report, then end every rank
        print(f"fe2dem: error: {exc}", file=sys.stderr, flush=True)
        comm.Abort(2)
    print(f"{result.message}; output in {out}")
    if result.interrupted:
        print(f"fe2dem: continue with: fe2dem run --resume {out}", file=sys.stderr)
        return 128 + int(result.signal) if result.signal else 1
    return 0 if result.completed else 1


def _count(text: str) -> int:
    import argparse
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is out of range: valid is an integer >= 0")
    return value


def add_parser(sub) -> None:
    """Register ``run`` on an argparse sub-parsers object (called by :mod:`coupling.cli`)."""
    p = sub.add_parser("run", help="run a case (TOML) of the FE solver",
                       description="Run a scene described in TOML; without CASE, the "
                                   "built-in FE² biaxial (cases/biaxial_rev.toml).")
    p.add_argument("case", nargs="?", help="case file (TOML); default: the built-in FE² "
                   "biaxial of REVs (cases/biaxial_rev.toml)")
    p.add_argument("--out", help="output directory (default: runs/<name>)")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no per-step progress lines")
    p.add_argument("--checkpoint-every", type=_count, default=10, metavar="K",
                   help="write a checkpoint every K committed steps (default 10; 0: only "
                        "on SIGTERM/SIGINT, which always write one and stop)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last "
                   "checkpoint (serially or on any number of MPI ranks)")
    p.set_defaults(func=_cli_run)


def main(argv=None) -> int:
    """Stand-alone entry (same as ``fe2dem run``), usable without the rest of the CLI."""
    import argparse

    parser = argparse.ArgumentParser(prog="fe2dem")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"fe2dem: error: {exc}", file=sys.stderr)
        return 2

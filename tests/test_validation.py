"""Validated inputs and guarded numerics.

Inputs: every class of bad scene or CLI input is refused up front with a message naming
the key, the value and the valid range, and leaves an existing output directory untouched.
Numerics: REV guards (NaN/Inf, unstable time step, vanished contact network) give a
status, not a crash; a singular tangent or a NaN residual is a cut/stop with its reason,
and nothing non-finite is ever committed.
"""
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parent / "coupling"))
from rev_cases import tiny_case  # noqa: E402

from coupling import cli, driver, rev_points  # noqa: E402
from rev.point import load_and_relax  # noqa: E402
from rev.status import RevStatus  # noqa: E402
from coupling.case import dump_toml, resolve_case  # noqa: E402
from fem import (ElasticParams, LinearElastic, LoadProgram, NewtonOptions, StepOptions,  # noqa: E402
                 biaxial_mesh, biaxial_problem, run_steps)
from fem.newton import linear_solve  # noqa: E402
from fem.problem import Problem  # noqa: E402

CASES = Path(__file__).resolve().parents[1] / "cases"


# --- inputs ---------------------------------------------------------------------------

def rev_raw():
    return tomllib.loads(tiny_case())


def elastic_raw():
    return tomllib.loads((CASES / "biaxial_elastic.toml").read_text())


def existing_output(tmp_path):
    """An earlier run's folder (marked as fe2dem's, so --force may replace it)."""
    from coupling.runfolder import write_marker
    out = tmp_path / "out"
    (out / "checkpoint").mkdir(parents=True)
    write_marker(out)
    (out / "steps.csv").write_text("step,time\n0,0.0\n")
    (out / "checkpoint" / "manifest.json").write_text('{"step": 7}\n')
    return out


def snapshot(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


BAD_INPUTS = [
    # (raw case, edit, words the message must contain)
    ("rev", lambda c: c["material"].update(radius_min=-1e-4), ["radius_min", "-0.0001", "> 0 m"]),
    ("rev", lambda c: c["material"].update(kn=-1e7), ["kn", "-10000000.0", "> 0 N/m"]),
    ("rev", lambda c: c["material"].update(kt_coh=-1.0), ["kt_coh", "-1.0", ">= 0 N/m"]),
    ("rev", lambda c: c["material"].update(radius_min=4e-4, radius_max=3e-4),
     ["radius_max", "0.0003", ">= radius_min = 0.0004"]),
    ("rev", lambda c: c["material"].update(chi_star=0.5), ["chi_star", "0.5", ">= 1"]),
    ("rev", lambda c: c["material"].update(alpha=0.5), ["alpha", "0.5", ">= 1"]),
    ("rev", lambda c: c["material"].update(dt_fraction=0.9), ["dt_fraction", "0.9", "(0, 0.5]"]),
    ("rev", lambda c: c["material"].update(particles=4), ["material.particles", "4", "[8, "]),
    ("rev", lambda c: c["material"].update(chi_starr=2.0), ["material.chi_starr", "valid"]),
    ("rev", lambda c: c["material"].update(density=math.nan), ["density", "nan", "finite"]),
    ("rev", lambda c: c["loading"].update(confining_pressure=-1.0),
     ["loading.confining_pressure", "-1.0", "[0, 1e+12] Pa"]),
    ("elastic", lambda c: c["loading"].update(axial_strain=[0.0, 0.0]), ["goes nowhere", "0.0"]),
    ("elastic", lambda c: c["steps"].update(min_increment=0.0), ["steps.min_increment", "0.0", "[1e-12, 1]"]),
    ("elastic", lambda c: c["steps"].update(cut_factr=0.5), ["steps.cut_factr", "valid"]),
    ("elastic", lambda c: c["mesh"].update(nx=0), ["mesh.nx", "0", "[1, 100000]"]),
    ("elastic", lambda c: c["mesh"].update(ny="8"), ["mesh.ny", "'8'", "integer"]),
    ("elastic", lambda c: c["mesh"].update(element="Q9"), ["mesh.element", "Q9", "one of"]),
    ("elastic", lambda c: c["material"].update(poisson_ratio=0.5), ["poisson_ratio", "0.5"]),
    ("elastic", lambda c: c.update(outputs={}), ["'outputs'", "valid"]),
]


@pytest.mark.parametrize("base, edit, words", BAD_INPUTS,
                         ids=[f"{b}-{'-'.join(w[:1])}-{i}" for i, (b, _, w) in enumerate(BAD_INPUTS)])
def test_a_bad_case_is_refused_naming_key_value_range_and_touches_nothing(
        base, edit, words, tmp_path, capsys):
    raw = rev_raw() if base == "rev" else elastic_raw()
    edit(raw)
    case = tmp_path / "bad.toml"
    case.write_text(dump_toml(raw))
    out = existing_output(tmp_path)
    before = snapshot(out)
    assert cli.main(["run", str(case), "--out", str(out), "--force", "--quiet"]) == 2
    err = capsys.readouterr().err
    for word in words:
        assert word in err, (word, err)
    assert snapshot(out) == before


@pytest.mark.parametrize("args, words", [
    (["--checkpoint-every", "-1"], ["--checkpoint-every", "'-1'", "integer >= 0"]),
    (["--checkpoint-every", "two"], ["--checkpoint-every", "'two'", "integer >= 0"]),
])
def test_bad_cli_numbers_are_refused_and_touch_nothing(args, words, tmp_path, capsys):
    out = existing_output(tmp_path)
    before = snapshot(out)
    assert cli.main(["run", str(CASES / "biaxial_elastic.toml"), "--out", str(out),
                        "--force"] + args) == 2
    err = capsys.readouterr().err
    for word in words:
        assert word in err, (word, err)
    assert snapshot(out) == before


def test_a_resume_of_a_directory_with_a_bad_case_touches_nothing(tmp_path, capsys):
    out = existing_output(tmp_path)
    raw = elastic_raw()
    raw["newton"] = {"rtol": -1.0}
    (out / "case.toml").write_text(dump_toml(raw))
    before = snapshot(out)
    assert cli.main(["run", "--resume", str(out)]) == 2
    assert "'newton.rtol' = -1.0" in capsys.readouterr().err
    assert snapshot(out) == before


def test_run_case_checks_checkpoint_every(tmp_path):
    with pytest.raises(ValueError, match=r"checkpoint_every = -2 .*integer >= 0"):
        driver.run_case(resolve_case(elastic_raw()), tmp_path / "o", checkpoint_every=-2)
    assert not (tmp_path / "o").exists()


def test_a_problem_without_a_dirichlet_boundary_is_refused():
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 1, 2), "Q1", 0.0, "smooth")
    free = Problem(problem.assembler, [], [], problem.external_force, problem.reaction_dofs)
    material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points)
    with pytest.raises(ValueError, match="no Dirichlet boundary"):
        run_steps(free, material, LoadProgram([-0.01]), StepOptions(1e-3, 1e-6))


def test_a_program_going_nowhere_is_refused():
    with pytest.raises(ValueError, match="goes nowhere"):
        LoadProgram([0.01, 0.01], start=0.01)
    LoadProgram([0.0, 0.01])  # a program that comes back is fine


# --- REV guards -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def rev_state():
    params = rev_points.RevParams(particles=40, seed=5, chi_star=2.0)
    return params, rev_points.prepare_realization(params, 0, 20e6)


def test_nan_in_rev_positions_is_a_status_not_a_crash(rev_state):
    params, committed = rev_state
    bad = committed.copy()
    bad.pos[3, 1] = np.nan
    from rev import deform
    assert deform(bad.copy(), np.zeros((3, 3)), 10)["status"] == RevStatus.NON_FINITE
    _, stress, tangent, status, _ = rev_points.evaluate_rev(bad, np.zeros(3), params)
    assert status == RevStatus.NON_FINITE


def test_nan_appearing_during_the_rev_run_is_a_status(rev_state):
    params, committed = rev_state
    bad = committed.copy()
    bad.vel[0, 0] = np.inf  # finite positions at first: the engine's guard catches it
    bad_is_finite = bad.is_finite()
    _, _, _, status, _ = rev_points.evaluate_rev(bad, np.array([-1e-4, 0, 0]), params)
    assert not bad_is_finite and status == RevStatus.NON_FINITE
    bad = committed.copy()
    bad.is_finite = lambda: True  # skip the precheck: the kernel's guard must catch it
    bad.vel[0, 0] = np.inf
    from rev import deform
    assert deform(bad, np.zeros((3, 3)), 10)["status"] == RevStatus.NON_FINITE


def test_a_time_step_above_the_stability_limit(rev_state):
    params, committed = rev_state
    from rev import Assembly, deform
    limit = committed.max_stable_time_step()  # the prepared network's stiffest mode
    assert committed.time_step <= limit
    args = (committed.particles, committed.contact, committed.bonds, committed.dynamics,
            committed.servo, committed.radius, committed.pos, committed.h)
    ceiling = Assembly(*args).max_stable_time_step()  # no network yet: the static ceiling
    assert limit < ceiling
    with pytest.raises(ValueError, match=r"time_step = .* is out of range: valid is in \(0, "):
        Assembly(*args, time_step=1.01 * ceiling)
    fast = committed.copy()
    fast.time_step = 2.0 * limit  # e.g. a state file edited by hand
    out = deform(fast.copy(), np.zeros((3, 3)), 10)
    assert out["status"] == RevStatus.UNSTABLE_TIME_STEP and out["load_steps"] == 0
    _, _, _, status, _ = rev_points.evaluate_rev(fast, np.zeros(3), params)
    assert status == RevStatus.UNSTABLE_TIME_STEP


def test_an_rev_whose_contact_network_vanished_fails(rev_state):
    params, committed = rev_state
    from rev import deform
    torn = committed.copy()
    strain = np.diag([0.3, 0.3, 0.3])  # fast, 30 % in every direction: no contact, no bond
    out = deform(torn, strain, 200, relax_tol=1e-2, relax_max_steps=100, check_every=20)
    assert out["n_contacts"] == 0 and out["bonds_broken"] == out["n_bonds"] > 0
    # an REV call on the torn state (no further strain): its own reason, not "not balanced"
    out = load_and_relax(torn.copy(), strain, params, 1.0)
    assert out["status"] == RevStatus.NO_CONTACT_NETWORK


# --- FE guards ------------------------------------------------------------------------

class Broken(LinearElastic):
    """Every point broken: zero stiffness (``status`` as given), or NaN stress."""

    def __init__(self, *args, status=0, nan=False, **kw):
        super().__init__(*args, **kw)
        self.status, self.nan = status, nan

    def evaluate(self, strain):
        stress, tangent, status, diag = super().evaluate(strain)
        if self.nan:
            return np.full_like(stress, np.nan) if np.any(strain) else stress, tangent, status, diag
        return np.broadcast_to(self.initial_stress(), stress.shape).copy(), 0 * tangent, \
            np.full_like(status, self.status), diag


def broken_run(**kw):
    problem = biaxial_problem(biaxial_mesh(0.05, 0.1, 2, 4), "Q1", 20e6, "smooth")
    material = Broken(ElasticParams(1e9, 0.25), problem.n_points,
                      initial_stress=[-20e6, -20e6, 0.0], **kw)
    return run_steps(problem, material, LoadProgram([-0.01]), StepOptions(1e-3, 2.5e-4),
                     NewtonOptions())


def assert_nothing_committed(result):
    assert not result.completed and "minimum increment" in result.message
    assert len(result.steps) == 1 and np.all(np.isfinite(result.u))
    assert all(math.isfinite(v) for r in result.steps for v in r.values() if isinstance(v, float))


def test_a_singular_tangent_is_a_linear_solve_failure_then_a_clean_stop():
    result = broken_run(status=0)  # zero stiffness everywhere, reported as fine
    assert result.reason.name == "DIVERGED_LINEAR_SOLVE"
    assert "DIVERGED_LINEAR_SOLVE" in result.message
    assert_nothing_committed(result)


def test_all_points_broken_is_a_material_failure_then_a_clean_stop():
    result = broken_run(status=1)
    assert result.reason.name == "DIVERGED_MATERIAL_FAILURE"
    assert_nothing_committed(result)


def test_a_nan_residual_never_reaches_a_committed_state():
    result = broken_run(nan=True)
    assert result.reason.name == "DIVERGED_NAN"
    assert_nothing_committed(result)


def test_a_numerically_singular_matrix_is_detected_by_the_solve_residual():
    rng = np.random.default_rng(0)
    b = rng.standard_normal((8, 7))
    singular = sp.csr_matrix(b @ b.T)  # rank 7: LU pivots are rounding noise, not zero
    assert linear_solve(singular, rng.standard_normal(8), np.zeros(8), np.array([], int)) is None
    regular = sp.csr_matrix(b @ b.T + np.eye(8))
    x = linear_solve(regular, np.ones(8), np.zeros(8), np.array([], int))
    np.testing.assert_allclose(regular @ x, np.ones(8), rtol=1e-10)

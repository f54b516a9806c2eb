"""The second-gradient regularisation (fem.second_gradient): patch tests, the exact
tangent, the closed-form band width of a softening layer and its mesh independence."""
import numpy as np
import pytest

from cases.mesh_study import StripCase, closed_form_slope, run_strip
from fem import biaxial_mesh, biaxial_problem
from fem.linear_softening import LinearSofteningDamage
from fem.materials import DamageParams, DeviatoricDamage, ElasticParams, LinearElastic
from fem.newton import NewtonOptions, evaluate_state
from fem.second_gradient import (SecondGradientPoints, band_width_closed_form, regularize)
from fem.shear_strip import shear_strip_problem
from fem.stepping import LoadProgram, StepOptions, run_steps

S3 = 1e6


def _biaxial(element, law):
    mesh = biaxial_mesh(0.05, 0.1, 2, 3, element)
    problem = biaxial_problem(mesh, element, S3, "smooth")
    s0 = [-S3, -S3, 0.0]
    if law == "elastic":
        return problem, LinearElastic(ElasticParams(1e9, 0.25), problem.n_points, s0)
    return problem, DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3), problem.n_points, s0)


def _run(problem, material):
    steps = []
    obs = type("Obs", (), {"on_step": lambda self, r, s: steps.append((r, s.u.copy()))})()
    result = run_steps(problem, material, LoadProgram((-6e-3,)),
                       StepOptions(1e-3, 1e-6, 1e-3), NewtonOptions(rtol=1e-10), [obs])
    assert result.completed, result.message
    return steps


@pytest.mark.parametrize("element", ["Q2", "T6"])
@pytest.mark.parametrize("law", ["elastic", "softening"])
def test_a_homogeneous_field_is_unaffected_by_the_second_gradient(element, law):
    """Smooth platens: the classical solution is homogeneous (through the softening law's
    peak), so v = ∇u, ∇v = 0 and λ = 0 solve the regularised problem for any D: the same
    displacements and reactions as the classical run, to round-off, at every step."""
    problem, material = _biaxial(element, law)
    classical = _run(problem, material)
    peak = max(abs(r["top_reaction"]) for r, _ in classical)
    assert law == "elastic" or abs(classical[-1][0]["top_reaction"]) < 0.9 * peak
    for D in (1e-2, 1e4):
        p0, m0 = _biaxial(element, law)
        sg_problem, sg_material = regularize(p0, m0, D)
        regular = _run(sg_problem, sg_material)
        assert len(regular) == len(classical)
        n_u = problem.assembler.n_dofs
        scale = max(np.abs(u).max() for _, u in classical)
        for (r0, u0), (r1, u1) in zip(classical, regular):
            assert np.abs(u1[:n_u] - u0).max() <= 1e-10 * scale
            assert r1["top_reaction"] == pytest.approx(r0["top_reaction"], rel=1e-10, abs=1e-6)
            assert np.abs(sg_problem.assembler.multipliers(u1)).max() <= 1e-6 * S3
            grad = sg_problem.assembler.relaxed_gradient(u1)  # v = the homogeneous ∇u
            assert np.ptp(grad, axis=1).max() <= 1e-10 * max(np.abs(grad).max(), 1e-300)


def test_the_tangent_is_the_derivative_of_the_mixed_residual():
    """At a random, non-homogeneous state of a softening strip (points loading past their
    peak), K(U) δU equals the central difference of the internal force of the mixed
    problem (classical + second-gradient + constraint rows)."""
    problem = shear_strip_problem(0.0125, 0.1, 1, 6)
    params = DamageParams(1e9, 0.25, 1e-3, 5e-2)
    material = LinearSofteningDamage(params, problem.n_points)
    sg, points = regularize(problem, material, 200.0)
    rng = np.random.default_rng(3)
    U = rng.normal(0.0, 1.5e-5, sg.assembler.n_dofs)
    dU = rng.normal(0.0, 1.0, U.size)
    state = evaluate_state(sg, points, U)
    loading = state.diagnostics["damage"][: problem.n_points] > 0
    assert 0 < loading.sum() < problem.n_points  # both branches of the law are present
    K = sg.assembler.stiffness(state.tangent)
    eps = 1e-7 * np.linalg.norm(U) / np.linalg.norm(dU)
    f_plus = evaluate_state(sg, points, U + eps * dU).internal_force
    f_minus = evaluate_state(sg, points, U - eps * dU).internal_force
    fd = (f_plus - f_minus) / (2 * eps)
    assert np.linalg.norm(K @ dU - fd) <= 1e-6 * np.linalg.norm(fd)


def test_regularize_refuses_linear_elements_and_bad_moduli():
    mesh = biaxial_mesh(1.0, 1.0, 1, 1, "Q1")
    problem = biaxial_problem(mesh, "Q1", 0.0)
    material = LinearElastic(ElasticParams(1e9, 0.25), problem.n_points)
    with pytest.raises(ValueError, match="quadratic displacement element"):
        regularize(problem, material, 1.0)
    problem, material = _biaxial("Q2", "elastic")
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match=r"modulus = .* outside the valid range \(0, inf\) N"):
            regularize(problem, material, bad)


def test_the_wrapper_forwards_residual_only_evaluations_only_where_the_law_has_them():
    problem, material = _biaxial("Q2", "softening")
    _, points = regularize(problem, material, 1.0)
    assert not hasattr(points, "form_tangent")

    class Later(DeviatoricDamage):
        def evaluate(self, strain, tangent=True):
            stress, tan, status, diag = super().evaluate(strain)
            self._last = tan
            return stress, (tan if tangent else np.full_like(tan, np.nan)), status, diag

        def form_tangent(self):
            return self._last, np.zeros(self.n_points, dtype=np.int64), {}

    later = Later(DamageParams(1e9, 0.25, 1e-3, 3e-3), problem.n_points, [-S3, -S3, 0.0])
    sg, points = regularize(problem, later, 1.0)
    assert callable(points.form_tangent) and isinstance(points, SecondGradientPoints)
    U = np.random.default_rng(0).normal(0, 1e-5, sg.assembler.n_dofs)
    strain = sg.assembler.strain(U)
    s, t, st, d = points.evaluate(strain, tangent=False)
    assert np.all(np.isnan(t[: problem.n_points])) and np.all(np.isfinite(t[problem.n_points:]))
    t2, st2, _ = points.form_tangent()
    s_full, t_full, _, _ = points.evaluate(strain)
    assert np.array_equal(t2, t_full) and np.array_equal(s, s_full)
    assert d["damage"].shape == (points.n_points,)


@pytest.fixture(scope="module")
def strips():
    case = StripCase()
    return case, {(ny, reg): run_strip(case, ny, reg) for ny in (20, 40, 80)
                  for reg in (True, False)}


def test_the_band_width_of_a_softening_layer_is_the_closed_form(strips):
    """Linear softening H = r μ, second-gradient modulus D: the loading zone is
    w = 2 sqrt(D/H) (π − arctan sqrt(H/μ)) (30.0 mm here, 12 elements on the 40-row mesh),
    and the post-peak slope follows from w."""
    case, runs = strips
    w = band_width_closed_form(case.modulus, case.softening_modulus, case.shear_modulus)
    r = runs[(40, True)]
    assert r["reached_measure"] and r["band_width_m"] == pytest.approx(w, rel=0.03)
    assert r["post_peak_slope"] == pytest.approx(closed_form_slope(case, w), rel=0.15)
    assert r["angle_deg"] == pytest.approx(0.0, abs=1e-6)  # a layer


def test_the_band_width_is_the_materials_not_the_meshs(strips):
    """Three meshes a factor 2 apart: with D the width in metres and the post-peak slope
    agree within 20 % (and tend to the closed form); without D the width is a mesh
    length (within 1–3 elements on each mesh, halving with h) and the slope steepens."""
    case, runs = strips
    w = band_width_closed_form(case.modulus, case.softening_modulus, case.shear_modulus)
    reg = [runs[(ny, True)] for ny in (20, 40, 80)]
    widths = np.array([r["band_width_m"] for r in reg])
    slopes = np.array([r["post_peak_slope"] for r in reg])
    assert all(r["reached_measure"] for r in reg)
    assert widths.max() <= 1.2 * widths.min()
    assert np.abs(slopes).max() <= 1.2 * np.abs(slopes).min()
    assert abs(widths[-1] - w) <= abs(widths[0] - w) + 1e-4 * w  # the fine mesh no worse
    raw = [runs[(ny, False)] for ny in (20, 40, 80)]
    raw_w = np.array([r["band_width_m"] for r in raw])
    assert all(r["reached_measure"] for r in raw)
    assert np.all(raw_w <= 3.0 * np.array([r["h"] for r in raw]))
    assert raw_w[0] >= 1.5 * raw_w[1] and raw_w[0] >= 2.5 * raw_w[2]
    raw_s = [r["post_peak_slope"] for r in raw]
    assert raw_s[0] > raw_s[1] > raw_s[2] and raw_s[0] < 3 * slopes.min()


@pytest.mark.parametrize("steps, newton", [
    ({"strategy": "viscous", "viscosity": 1e-3}, {}),
    ({"predictor": "extrapolate", "grow_after": 2}, {}),
    ({}, {"tangent_every": 0, "anderson": 3, "secant": "increment", "max_iterations": 40}),
])
def test_the_step_strategies_run_unchanged_on_the_regularized_problem(steps, newton):
    """Rough platens, softening past the peak: run_steps' viscous strategy, extrapolating
    predictor and modified Newton with Anderson and secant corrections complete on the
    mixed problem, and at every committed state the auxiliary rows (double-stress balance,
    constraint) are balanced to round-off, the viscous force included."""
    mesh = biaxial_mesh(0.05, 0.1, 2, 4, "Q2")
    problem = biaxial_problem(mesh, "Q2", S3, "rough")
    material = DeviatoricDamage(DamageParams(1e9, 0.25, 1e-3, 3e-3), problem.n_points,
                                [-S3, -S3, 0.0])
    sg, points = regularize(problem, material, 50.0)
    n_u = problem.assembler.n_dofs
    aux = []

    class Obs:
        def on_step(self, record, state):
            f = state.internal_force
            aux.append(np.linalg.norm(f[n_u:]) / np.linalg.norm(f[:n_u]) if record["step"]
                       else 0.0)

    result = run_steps(sg, points, LoadProgram((-6e-3,)),
                       StepOptions(5e-4, 1e-6, 1e-3, **steps),
                       NewtonOptions(rtol=1e-9, max_iterations=newton.pop("max_iterations", 15),
                                     **newton), [Obs()])
    assert result.completed, result.message
    reactions = [r["top_reaction"] for r in result.steps]
    assert reactions[-1] > 0.9 * min(reactions)  # past the peak (compression: negative)
    assert max(aux) <= 1e-9


def test_the_study_writes_widths_csv_with_its_columns(tmp_path):
    import csv

    from cases.mesh_study import analytic_study
    rows = analytic_study(tmp_path, meshes=(10,), cases=(StripCase(),), stream=None)
    with open(tmp_path / "widths.csv") as f:
        table = list(csv.DictReader(f))
    assert list(table[0])[:6] == ["mesh", "h", "regularized", "band_width_m", "angle_deg",
                                  "post_peak_slope"]
    assert [r["regularized"] for r in table] == ["True", "False"] and len(rows) == 2
    assert float(table[0]["band_width_m"]) == pytest.approx(rows[0]["band_width_m"], rel=1e-5)
    assert float(table[0]["band_width_m"]) > 2 * float(table[1]["band_width_m"])  # h = 10 mm

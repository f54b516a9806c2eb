"""REV material points: conventions, trial/commit state, farm, failures (serial)."""
import numpy as np
import pytest

import rev
from rev import point
from rev.status import RevStatus
from coupling import rev_points
from coupling.farm import SerialFarm, block
from coupling.faults import faulty
from coupling.material import RevPoints
from coupling.rev_points import RevCells, RevParams
from rev.point import load_steps
from coupling.voigt import strain_to_tensor, tangent6_to_plane, tensor_to_stress

PARAMS = RevParams(particles=40, realizations=2, seed=5, chi_star=2.0, tangent="perturbation")
SIGMA0 = 20e6


def rev_material(n: int, params=PARAMS, **farm) -> RevPoints:
    """The material of n Gauss points in one process (``farm``: SerialFarm's keywords)."""
    return RevPoints(SerialFarm(params, n, SIGMA0, **farm), n)


def tensor_to_strain(eps) -> np.ndarray:
    """(..., 3, 3) strain tensor → (..., 3) plane-strain Voigt (εxx, εyy, 2εxy): the
    inverse of strain_to_tensor, for the round trip."""
    eps = np.asarray(eps, dtype=np.float64)
    return np.stack([eps[..., 0, 0], eps[..., 1, 1], eps[..., 0, 1] + eps[..., 1, 0]], axis=-1)


def stress_to_tensor(stress, sigma_zz=0.0) -> np.ndarray:
    """(..., 3) Voigt stress and σzz → (..., 3, 3) tensor (σxz = σyz = 0): the inverse of
    tensor_to_stress, for the round trip."""
    s = np.asarray(stress, dtype=np.float64)
    out = np.zeros(s.shape[:-1] + (3, 3))
    out[..., 0, 0] = s[..., 0]
    out[..., 1, 1] = s[..., 1]
    out[..., 0, 1] = out[..., 1, 0] = s[..., 2]
    out[..., 2, 2] = sigma_zz
    return out


def test_voigt_round_trips():
    rng = np.random.default_rng(0)
    e = rng.normal(size=(7, 3))
    t = strain_to_tensor(e)
    assert np.all(t[:, 2, :] == 0) and np.all(t[:, :, 2] == 0)
    np.testing.assert_array_equal(t, np.swapaxes(t, 1, 2))
    np.testing.assert_allclose(2 * t[:, 0, 1], e[:, 2])  # engineering shear
    np.testing.assert_array_equal(tensor_to_strain(t), e)
    s = rng.normal(size=(7, 3))
    voigt, szz = tensor_to_stress(stress_to_tensor(s, 3.0))
    np.testing.assert_array_equal(voigt, s)
    assert np.all(szz == 3.0)


def test_plane_tangent_of_isotropic_elasticity_matches_fem():
    from fem import plane_strain_stiffness
    young, nu = 3e9, 0.2
    lam = young * nu / ((1 + nu) * (1 - 2 * nu))
    mu = young / (2 * (1 + nu))
    c6 = np.zeros((6, 6))
    c6[:3, :3] = lam
    c6[np.arange(3), np.arange(3)] += 2 * mu
    c6[np.arange(3, 6), np.arange(3, 6)] = mu  # engineering shear strains
    np.testing.assert_allclose(tangent6_to_plane(c6), plane_strain_stiffness(young, nu),
                               rtol=1e-12)


def test_blocks_cover_every_gauss_point_once():
    for n in (1, 5, 8, 13):
        for size in (1, 2, 3, 4):
            ids = np.concatenate([np.arange(*block(n, r, size)) for r in range(size)])
            np.testing.assert_array_equal(ids, np.arange(n))


@pytest.fixture(scope="module")
def farm():
    return rev_material(4)


def test_initial_stress_is_the_prepared_isotropic_state(farm):
    s0 = farm.initial_stress()
    np.testing.assert_allclose(s0[:, :2], -SIGMA0, rtol=0.015)
    # the isotropic servo holds the normal stresses only: a 40-sphere packing keeps a
    # residual shear (measured up to 8.8 % of σ0 on the protocol-4 packings, 5 % before)
    assert np.all(np.abs(s0[:, 2]) < 0.10 * SIGMA0)
    # realisations by Gauss-point id: 0 and 2 share a packing, 0 and 1 do not
    np.testing.assert_array_equal(s0[0], s0[2])
    assert not np.array_equal(s0[0], s0[1])


def test_evaluate_twice_is_bitwise_equal_and_leaves_no_trial_state(farm):
    strain = np.array([[-2e-4, 5e-5, 1e-5]] * 4)
    other = np.array([[-5e-4, 1e-4, 0.0]] * 4)
    first = farm.evaluate(strain)
    farm.evaluate(other)
    again = farm.evaluate(strain)
    for a, b in zip(first[:3], again[:3]):
        np.testing.assert_array_equal(a, b)
    assert np.all(first[2] == 0)


def test_uniform_strain_gives_the_standalone_rev_response_everywhere():
    params = RevParams(particles=40, realizations=1, seed=5, chi_star=2.0, tangent="affine")
    cells = RevCells(params, np.arange(3), SIGMA0)
    e = np.array([-3e-4, 1e-4, 2e-5])
    stress, _, status, diag = _with_affine(lambda: cells.evaluate(np.tile(e, (3, 1))))
    assert np.all(status == 0)
    # the oracle: the same REV, deformed by rev alone with the same DEM step rule
    a = rev.prepare(*params.scene()[:3], params.scene()[3], sigma0=SIGMA0, seed=5)
    p0 = -np.trace(rev.stress(a)) / 3
    n = load_steps(a, params, strain_to_tensor(e), p0)
    out = rev.deform(a, strain_to_tensor(e), n, relax_tol=params.relax_tol,
                     relax_max_steps=params.relax_max_steps, check_every=params.check_every)
    expected, szz = tensor_to_stress(out["stress"])
    for g in range(3):
        np.testing.assert_array_equal(stress[g], expected)
    np.testing.assert_array_equal(diag["sigma_zz"], szz)
    assert np.all(diag["dem_steps"] == out["load_steps"] + out["relax_steps"])


def _with_affine(fn):
    """Run fn with the affine tangent."""
    return fn()


def test_commit_then_restore_equals_a_fresh_run(tmp_path):
    e1 = np.array([[-3e-4, 0.0, 0.0]] * 2)
    e2 = np.array([[-6e-4, 1e-4, 0.0]] * 2)
    a = rev_material(2)
    a.evaluate(e1)
    a.commit()
    state = a.state_dict()
    continued = a.evaluate(e2)
    b = rev_material(2)  # a fresh farm, loaded from the committed state
    b.load_state_dict(state)
    restored = b.evaluate(e2)
    c = rev_material(2)  # a fresh run through the same path
    c.evaluate(e1)
    c.commit()
    fresh = c.evaluate(e2)
    for x, y, z in zip(continued[:3], restored[:3], fresh[:3]):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)


def test_perturbation_tangent_is_a_finite_difference_of_evaluate(farm):
    strain = np.array([[-2e-4, 5e-5, 1e-5]] * 4)
    stress, tangent, status, _ = farm.evaluate(strain)
    h = PARAMS.perturbation
    probe = strain.copy()
    probe[:, 1] += h
    s1, _, _, _ = farm.evaluate(probe)
    np.testing.assert_allclose(tangent[:, :, 1], (s1 - stress) / h, rtol=1e-12, atol=1.0)
    # and it is a stiffness: positive diagonal of the order of the affine estimate
    assert np.all(np.diagonal(tangent, axis1=1, axis2=2)[:, :2] > 0)


def test_rev_params_reject_bad_values():
    with pytest.raises(ValueError, match="tangent"):
        RevParams(tangent="secant")
    with pytest.raises(ValueError, match="chi_star"):
        RevParams(chi_star=0.5)
    with pytest.raises(ValueError, match="radius_max"):
        RevParams(radius_min=3e-4, radius_max=2e-4)
    with pytest.raises(ValueError, match="particles"):
        RevParams(particles=2)
    with pytest.raises(ValueError, match="material.partciles"):
        RevParams.from_dict({"partciles": 10})
    with pytest.raises(ValueError, match=r"assignment = 'shuffled' .*'cyclic', 'random'"):
        RevParams(assignment="shuffled")


def test_random_assignment_is_uncorrelated_seeded_and_independent_of_the_blocks():
    from coupling.rev_points import realization_of
    cyclic = RevParams(realizations=16, seed=3)
    rand = RevParams(realizations=16, seed=3, assignment="random")
    ids = np.arange(512)  # the band specimen: 8 x 16 Q1, 32 Gauss points per row
    k = np.array([realization_of(g, rand) for g in ids])
    np.testing.assert_array_equal([realization_of(g, cyclic) for g in ids], ids % 16)
    # every packing used, none dominating (expected 32 each, sd 5.5: a band of about ±5 sd)
    counts = np.bincount(k, minlength=16)
    assert counts.min() >= 8 and counts.max() <= 60, counts
    # no row repeats the row before it (cyclic: every row is the same sequence)
    rows = k.reshape(16, 32)
    assert not any(np.array_equal(rows[i], rows[i + 1]) for i in range(15))
    # neighbours along a row are not a fixed shift of each other (cyclic: k[g+1] = k[g]+1)
    assert np.mean((k[1:] - k[:-1]) % 16 == 1) < 0.2
    # the draw is the point's own: the same whatever else is asked, and the seed matters
    np.testing.assert_array_equal([realization_of(g, rand) for g in ids[::-1]], k[::-1])
    other = np.array([realization_of(g, RevParams(realizations=16, seed=4,
                                                   assignment="random")) for g in ids])
    assert np.mean(other == k) < 0.2
    assert realization_of(7, RevParams(realizations=1, assignment="random")) == 0


def test_each_rev_block_holds_the_packing_its_points_are_assigned():
    from coupling.rev_points import realization_of
    from rev.point import prepare_realization
    params = RevParams(particles=40, realizations=2, seed=5, assignment="random")
    ids = np.arange(6)
    want = [realization_of(g, params) for g in ids]
    assert want != [g % 2 for g in ids]  # the draw differs from the cyclic one here
    pool = {k: prepare_realization(params, k, SIGMA0) for k in set(want)}
    for lo, hi in ((0, 6), (0, 2), (2, 6)):  # one block, or two ranks' blocks
        cells = RevCells(params, ids[lo:hi], SIGMA0)
        for p, g in zip(cells.points, ids[lo:hi]):
            assert p.gauss_id == g and p.realization == want[g]
            np.testing.assert_array_equal(p.committed.assembly.positions(),
                                          pool[want[g]].positions())


def test_a_failing_rev_reports_its_status_not_an_exception(capsys):
    strain = np.zeros((4, 3))
    points = rev_material(4, cells=faulty(2, "status"))
    _, _, status, _ = points.evaluate(strain)
    np.testing.assert_array_equal(status, [0, 0, RevStatus.NOT_BALANCED, 0])
    assert "Gauss point(s) 2 (NOT_BALANCED (not balanced" in capsys.readouterr().err


def test_an_exception_inside_an_rev_names_its_gauss_point():
    points = rev_material(4, cells=faulty(3, "raise"))
    with pytest.raises(rev_points.RevError, match="Gauss point 3"):
        points.evaluate(np.zeros((4, 3)))


def test_no_environment_variable_wires_the_fault_double_into_a_run(monkeypatch):
    """The fault double reaches a farm only as its ``cells`` argument: the variable that
    once chose it changes nothing, and no production module imports it (at the top or
    inside a function)."""
    import ast
    from pathlib import Path
    monkeypatch.setenv("FE2DEM_INJECT_FAULT", "0:raise")
    points = rev_material(1)
    assert type(points.farm.cells) is RevCells
    assert np.all(points.evaluate(np.zeros((1, 3)))[2] == 0)
    root = Path(rev_points.__file__).resolve().parents[1]
    sources = [p for package in ("coupling", "fem", "rev", "cases")
               for p in (root / package).rglob("*.py") if p.name != "faults.py"]
    assert len(sources) > 20
    for path in sources:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [f"{node.module}.{a.name}" for a in node.names] \
                if isinstance(node, ast.ImportFrom) else []
            assert not any("faults" in n.split(".") for n in names), (path, names)


def test_committed_strain_returns_the_committed_response_without_running():
    f = rev_material(2)
    e = np.array([[-4e-4, 1e-4, 0.0]] * 2)
    first = f.evaluate(e)
    f.commit()
    again = f.evaluate(e)  # Newton's predictor evaluates the committed state again
    for a, b in zip(first[:3], again[:3]):
        np.testing.assert_array_equal(a, b)
    assert np.all(again[3]["dem_steps"] == 0) and np.all(first[3]["dem_steps"] > 0)
    moved = f.evaluate(e + 1e-6)  # any other strain runs the REVs from the committed state
    assert np.all(moved[3]["dem_steps"] > 0)


def test_a_tangent_that_cannot_be_formed_is_a_failed_gauss_point(monkeypatch):
    from rev import tangent
    params = RevParams(particles=40, realizations=1, seed=5, tangent="condensed")
    cells = RevCells(params, np.arange(2), SIGMA0)

    def singular(*_, **__):
        raise tangent.NoContactNetwork("no contact network (test)")

    # both entries of the condensed tangent (the refined branch's checked one included)
    monkeypatch.setattr(tangent, "_condensed", singular)
    _, _, status, _ = cells.evaluate(np.array([[-1e-4, 0.0, 0.0]] * 2))
    np.testing.assert_array_equal(status, [RevStatus.TANGENT_FAILED] * 2)


def test_a_failed_perturbation_probe_fails_the_gauss_point(monkeypatch):
    cells = RevCells(PARAMS, np.arange(1), SIGMA0)
    real = point.load_and_relax
    calls = {"n": 0}

    def flaky(trial, strain3, params, pressure):
        out = real(trial, strain3, params, pressure)
        calls["n"] += 1
        if calls["n"] == 3:  # the second probe does not balance
            out = dict(out, status=RevStatus.NOT_BALANCED)
        return out

    monkeypatch.setattr(point, "load_and_relax", flaky)
    _, _, status, _ = cells.evaluate(np.array([[-1e-4, 0.0, 0.0]]))
    assert status[0] == RevStatus.NOT_BALANCED  # the probe's own reason


def test_the_rate_pressure_floor_bounds_the_dem_steps_of_an_unconfined_rev():
    """load_steps at a lost confinement (the committed pressure at the 1 Pa floor): by
    default ~√(σ3 / 1 Pa) times the steps at σ3 — the LOAD_STEP_CAP of a band REV —, with
    rate_pressure_floor = 1 % of σ3 only √100 = 10 times (the inertial rate ∝ √p); at σ3
    itself and by default nothing changes."""
    base = RevParams(particles=40, seed=5)
    floored = RevParams(particles=40, seed=5, rate_pressure_floor=0.01 * SIGMA0)
    a = point.prepare_realization(base, 0, SIGMA0)
    inc = np.diag([-1e-3, 3e-4, 0.0])
    at_sigma = load_steps(a, base, inc, SIGMA0)
    assert load_steps(a, floored, inc, SIGMA0) == at_sigma  # confined: the same steps
    lost = load_steps(a, base, inc, 1.0)
    assert lost / at_sigma == pytest.approx(np.sqrt(SIGMA0), rel=0.01)
    assert lost > base.max_load_steps  # refused as it stands
    assert load_steps(a, floored, inc, 1.0) == pytest.approx(10 * at_sigma, rel=0.01)
    assert load_steps(a, floored, inc, 1.0) < base.max_load_steps
    with pytest.raises(ValueError, match="rate_pressure_floor"):
        RevParams(rate_pressure_floor=0.0)


def test_an_increment_needing_too_many_dem_steps_is_refused_not_run():
    params = RevParams(particles=40, realizations=1, seed=5, tangent="perturbation",
                       min_load_steps=5, max_load_steps=50)
    cells = RevCells(params, np.arange(1), SIGMA0)
    _, _, status, diag = cells.evaluate(np.array([[-1e-3, 0.0, 0.0]]))  # ~300 steps
    assert status[0] == RevStatus.LOAD_STEP_CAP and diag["dem_steps"][0] == 0
    with pytest.raises(ValueError, match="max_load_steps"):
        RevParams(min_load_steps=100, max_load_steps=10)


def test_prepared_rev_cache_key_depends_on_the_code(monkeypatch):
    import importlib
    prep = importlib.import_module("rev.prepare")
    args = (*PARAMS.scene()[:3], PARAMS.scene()[3], rev.ServoParams(), SIGMA0, 0)
    monkeypatch.setattr(prep, "_code_fingerprint", lambda: "old kernels")
    old = prep.cache_key(*args)
    monkeypatch.setattr(prep, "_code_fingerprint", lambda: "new kernels")
    assert prep.cache_key(*args) != old


def test_initial_tangent_is_the_condensed_tangent_of_each_prepared_packing():
    from rev.point import prepare_realization
    from rev.tangent import condensed_tangent
    params = RevParams(particles=40, realizations=2, seed=5, tangent="affine")
    cells = RevCells(params, np.arange(3), SIGMA0)
    K0 = cells.initial_tangent()
    for g in range(3):
        expected = tangent6_to_plane(condensed_tangent(prepare_realization(params, g % 2,
                                                                           SIGMA0)))
        np.testing.assert_array_equal(K0[g], expected)
    assert np.all(np.linalg.eigvalsh(0.5 * (K0 + np.swapaxes(K0, 1, 2))) > 0)
    cells.evaluate(np.array([[-3e-4, 0.0, 0.0]] * 3))
    cells.commit()  # the committed state moves on; K0 does not
    np.testing.assert_array_equal(cells.initial_tangent(), K0)
    assert RevPoints.describe_status(int(rev.RevStatus.LOAD_STEP_CAP)) == "LOAD_STEP_CAP"


@pytest.mark.parametrize("tangent", ["condensed", "perturbation"])
def test_a_residual_only_evaluation_forms_the_same_tangent_later(tangent):
    """evaluate(tangent=False) then form_tangent() = evaluate(): the same bits; the NaN
    tangent in between cannot be committed, nor a tangent formed for another strain."""
    params = RevParams(particles=40, realizations=2, seed=5, chi_star=2.0, tangent=tangent)
    eager, lazy = RevCells(params, np.arange(2), SIGMA0), RevCells(params, np.arange(2), SIGMA0)
    e = np.array([[-4e-4, 1e-4, 0.0], [-3e-4, 0.0, 1e-4]])
    s1, c1, st1, d1 = eager.evaluate(e)
    s2, c2, st2, d2 = lazy.evaluate(e, tangent=False)
    np.testing.assert_array_equal(s2, s1)
    np.testing.assert_array_equal(st2, st1)
    assert np.all(np.isnan(c2)) and np.all(d2["tangent_seconds"] == 0)
    assert lazy.tangents_formed == 0
    with pytest.raises(RuntimeError, match="tangent was not formed"):
        lazy.commit()
    with pytest.raises(RuntimeError, match="not the strain"):
        lazy.form_tangent(e + 1e-6)
    c3, st3, d3 = lazy.form_tangent(e)
    np.testing.assert_array_equal(c3, c1)
    np.testing.assert_array_equal(st3, st1)
    np.testing.assert_array_equal(d3["dem_steps"], d1["dem_steps"])  # perturbation probes
    assert lazy.tangents_formed == eager.tangents_formed == 2
    np.testing.assert_array_equal(lazy.form_tangent(e)[0], c1)  # formed once, kept
    assert lazy.tangents_formed == 2
    eager.commit()
    lazy.commit()
    # the predictor of the next step: the committed response, tangent included
    for a, b in zip(lazy.evaluate(e)[:3], eager.evaluate(e)[:3]):
        np.testing.assert_array_equal(a, b)


def test_respond_without_columns_does_no_tangent_work(monkeypatch):
    from rev import tangent
    params = RevParams(particles=40, realizations=1, seed=5, tangent="condensed")
    prepared = point.prepare_realization(params, 0, SIGMA0)
    monkeypatch.setattr(tangent, "_condensed", lambda *_, **__: 1 / 0)  # any condensation
    r = rev.respond(prepared, strain_to_tensor(np.array([-1e-4, 0.0, 0.0])), params,
                    columns=())
    assert r.status == RevStatus.OK and np.all(np.isnan(r.tangent))
    assert r.diagnostics["tangent_seconds"] == 0.0

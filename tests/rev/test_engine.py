"""REV-level behaviour: preparation, servo, biaxial control, linearity, snapshots."""
import numpy as np
import pytest

import rev
from rev import (BondParams, CellControl, ContactParams, DynamicsParams, ParticleParams,
                 ServoParams, deform, measure, prepare, run)


def test_isotropic_compression_reaches_sigma0_within_one_percent(frictional_rev):
    m = measure(frictional_rev)
    np.testing.assert_allclose(np.diag(m["stress"]), -20e6, rtol=0.01)
    assert m["unbalanced"] < 5e-3
    assert m["coordination"] > 4.0  # a jammed network, not a gas


def test_preparation_is_deterministic_by_seed_and_cached():
    kw = dict(particles=ParticleParams(n_particles=40), bonds=BondParams(enabled=False),
              sigma0=5e6)
    a = prepare(seed=3, cache=False, **kw)
    b = prepare(seed=3, cache=False, **kw)
    c = prepare(seed=4, cache=False, **kw)
    assert a.bitwise_equal(b)
    assert not np.array_equal(a.pos, c.pos)
    d = prepare(seed=3, **kw)  # first call writes the cache, second reads it
    e = prepare(seed=3, **kw)
    assert d.bitwise_equal(a) and e.bitwise_equal(a)


def test_bonds_created_at_contacts_with_zero_force(bonded_rev):
    a = bonded_rev
    m = measure(a)
    assert a.n_bonds == m["n_contacts"] > 0
    assert np.all(a.bond_chi == 1.0) and np.all(a.bond_damage == 0.0)
    # creation adds no force: same stress as the unbonded state of the same packing
    unbonded = a.copy()
    unbonded.bond_mode[:] = 0  # mark all broken: bonds then carry nothing
    np.testing.assert_allclose(m["stress"], measure(unbonded)["stress"], rtol=1e-12, atol=1.0)


def test_scene_without_bonds_has_no_bond_arrays(frictional_rev):
    assert frictional_rev.n_bonds == 0
    zero = prepare(ParticleParams(n_particles=40), bonds=BondParams(delta_n0=0.0), sigma0=5e6,
                   seed=1)
    assert zero.n_bonds == 0


def test_biaxial_keeps_eps_yy_zero_and_sigma_zz_at_sigma3(frictional_rev):
    a = frictional_rev.copy()
    table = rev.biaxial(a, sigma3=20e6, axial_strain=0.01, n_records=10, inertial=5e-4)
    assert np.all(table["eps_yy"] == 0.0)
    np.testing.assert_allclose(table["eps_xx"][-1], -0.01, rtol=1e-9)
    np.testing.assert_allclose(table["sig_zz"], -20e6, rtol=0.01)
    strain = a.strain() - frictional_rev.strain()
    assert strain[0, 1] == strain[0, 2] == strain[1, 2] == 0.0  # no shear of the cell
    q = table["sig_zz"] - table["sig_xx"]
    assert q[-1] > 0.2 * 20e6  # a frictional packing carries a deviator


@pytest.mark.parametrize("fixture", ["frictional_rev", "bonded_rev"])
def test_small_strain_increment_is_linear(fixture, request):
    """Halving a small strain increment halves the stress change (to a few %)."""
    base = request.getfixturevalue(fixture)
    s0 = measure(base)["stress"]
    eps = np.zeros((3, 3))
    eps[0, 0] = -2e-5
    eps[0, 1] = eps[1, 0] = 1e-5
    changes = []
    for scale in (1.0, 0.5):
        a = base.copy()
        out = deform(a, scale * eps, 200, relax_tol=1e-4, relax_max_steps=20000)
        assert out["status"] == 0
        changes.append(out["stress"] - s0)
    full, half = changes
    assert np.abs(full).max() > 1e4  # the increment is felt
    np.testing.assert_allclose(half, 0.5 * full, atol=0.05 * np.abs(full).max())


def test_bonded_rev_under_small_strain_is_elastic_without_damage(bonded_rev):
    a = bonded_rev.copy()
    eps = np.diag([-5e-5, 2e-5, 0.0])
    out = deform(a, eps, 300, relax_tol=1e-4)
    assert out["status"] == 0
    assert np.all(a.bond_damage == 0.0) and out["bonds_broken"] == 0
    # unloading back to zero strain returns the initial stress (elastic, reversible)
    back = deform(a, np.zeros((3, 3)), 300, relax_tol=1e-4)
    s0 = measure(bonded_rev)["stress"]
    assert np.abs(back["stress"] - s0).max() < 0.05 * np.abs(out["stress"] - s0).max()


def test_deform_reaches_the_target_strain_exactly(bonded_rev):
    a = bonded_rev.copy()
    eps = np.array([[-1e-4, 3e-5, 0.0], [3e-5, 2e-5, 0.0], [0.0, 0.0, 0.0]])
    out = deform(a, eps, 100)
    np.testing.assert_allclose(a.strain(), eps, atol=1e-15)
    assert out["load_steps"] == 100 and out["relax_steps"] >= 1


def test_snapshot_restore_rerun_is_bitwise_identical(bonded_rev):
    a = bonded_rev.copy()
    control = CellControl.biaxial(-50.0, 20e6)
    run(a, control, 300)
    snap = a.copy()
    run(a, control, 700)
    first = a.copy()
    a.restore(snap)
    run(a, control, 700)
    assert a.bitwise_equal(first)
    assert not a.bitwise_equal(snap)


def test_save_load_round_trip_continues_bitwise(tmp_path, bonded_rev):
    a = bonded_rev.copy()
    control = CellControl.biaxial(-50.0, 20e6)
    run(a, control, 200)
    a.save(tmp_path / "rev.npz")
    b = rev.Assembly.load(tmp_path / "rev.npz")
    assert b.bitwise_equal(a)
    run(a, control, 300)
    run(b, control, 300)
    assert a.bitwise_equal(b)


def test_relaxation_stops_when_balanced(frictional_rev):
    a = frictional_rev.copy()
    a.vel[:] = np.random.default_rng(0).normal(scale=1e-3, size=a.vel.shape)  # disturb
    result = run(a, CellControl.fixed(), 50000, stop="balanced", tol=1e-3, check_every=50)
    assert result.ok and result.steps % 50 == 0 and 0 < result.steps < 50000
    assert measure(a)["unbalanced"] < 2e-3


@pytest.mark.parametrize("make,name", [
    (lambda: ParticleParams(radius_min=-1e-6), "radius_min"),
    (lambda: ParticleParams(radius_min=3e-4, radius_max=2e-4), "radius_max"),
    (lambda: ParticleParams(n_particles=1), "n_particles"),
    (lambda: ParticleParams(density=0.0), "density"),
    (lambda: ContactParams(kn=-1.0), "kn"),
    (lambda: ContactParams(friction=-0.1), "friction"),
    (lambda: ContactParams(kt=float("nan")), "kt"),
    (lambda: DynamicsParams(dt_fraction=0.9), "dt_fraction"),
    (lambda: DynamicsParams(local_damping=1.0), "local_damping"),
    (lambda: ServoParams(gain=0.0), "gain"),
    (lambda: BondParams(alpha=0.5), "alpha"),
    (lambda: BondParams(chi_star=0.9), "chi_star"),
    (lambda: BondParams(delta_n0=-1e-6), "delta_n0"),
])
def test_invalid_parameters_raise_naming_the_parameter(make, name):
    with pytest.raises(ValueError, match=name):
        make()


def test_invalid_loading_arguments_raise(frictional_rev):
    a = frictional_rev.copy()
    with pytest.raises(ValueError, match="axial_strain"):
        rev.biaxial(a, axial_strain=-0.1)
    with pytest.raises(ValueError, match="sigma3"):
        rev.biaxial(a, sigma3=0.0)
    with pytest.raises(ValueError, match="n_steps"):
        deform(a, np.zeros((3, 3)), 0)
    with pytest.raises(ValueError, match="stop"):
        run(a, CellControl.fixed(), 10, stop="never")
    with pytest.raises(ValueError, match="seed"):
        prepare(seed=-1)


def test_spatial_sort_changes_numbering_not_physics(bonded_rev):
    a = bonded_rev.copy()
    run(a, CellControl.biaxial(-100.0, 20e6), 500)  # some tangential history and damage
    before = measure(a)
    b = a.copy()
    b.sort_spatially()
    after = measure(b)
    np.testing.assert_allclose(after["stress"], before["stress"], rtol=1e-10, atol=1e-3)
    for key in ("n_contacts", "n_sliding", "bonds_intact", "bonds_damaged", "bonds_broken"):
        assert after[key] == before[key]
    assert sorted(b.radius.tolist()) == sorted(a.radius.tolist())
    # and the dynamics continue identically up to summation order
    run(a, CellControl.biaxial(-100.0, 20e6), 300)
    run(b, CellControl.biaxial(-100.0, 20e6), 300)
    np.testing.assert_allclose(measure(b)["stress"], measure(a)["stress"], rtol=1e-6,
                               atol=1e-6 * 20e6)


def test_law_pack_of_an_assembly(bonded_rev, frictional_rev):
    from rev.contact import law_params
    law = law_params(bonded_rev)
    b, c = bonded_rev.bonds, bonded_rev.contact
    assert law == (c.kn, c.kt, c.friction, b.kn, b.kt, b.delta_n0, b.delta_t0, b.alpha,
                   b.chi_star, bonded_rev.time_step)
    assert all(type(v) is float for v in law)
    # no bonds: neutral cohesive constants (no bond is evaluated anyway)
    assert law_params(frictional_rev)[3:9] == (0.0, 0.0, 1.0, 1.0, 1.0, 1.0)


def test_run_records_sliding_contacts_and_the_bonds_whose_chi_grew(bonded_rev, tmp_path):
    a = bonded_rev.copy()
    control = CellControl.biaxial(-2000.0, 20e6)  # fast enough to damage within the call
    run(a, control, 100)
    before = a.copy()
    run(a, control, 600)
    assert a.sliding.dtype == np.int8 and a.sliding.shape == a.pair_i.shape
    assert set(np.unique(a.sliding)) <= {0, 1} and a.sliding.any()
    # a capped contact carries a tangential force: |Ft| = μ·Fn > 0
    assert np.all(np.linalg.norm(a.tang[a.sliding == 1], axis=1) > 0.0)
    # χ never decreases: "grew during the call" is exactly "larger than at its start"
    grew = a.bond_chi > before.bond_chi
    assert grew.any()
    np.testing.assert_array_equal(a.bond_chi_grew, grew.astype(np.int8))
    # the records travel with snapshots and files; a file without them loads as zeros
    assert a.copy().bitwise_equal(a)
    a.save(tmp_path / "rev.npz")
    assert rev.Assembly.load(tmp_path / "rev.npz").bitwise_equal(a)
    old = {k: v for k, v in a.state_dict().items() if k not in ("sliding", "bond_chi_grew")}
    b = rev.Assembly.from_state_dict(old)
    assert b.sliding.shape == a.pair_i.shape and not b.sliding.any()
    assert b.bond_chi_grew.shape == a.bond_i.shape and not b.bond_chi_grew.any()
    run(a, control, 50)
    run(b, control, 50)
    assert a.bitwise_equal(b)  # the records do not change the future


def test_biaxial_holds_sigma3_through_bond_avalanches():
    """A brittle (χ* = 1) 60-sphere REV to 2 %: its bonds break in avalanches, each of
    which drops σzz by up to 24 % of σ3 at a record when the loading runs on (measured
    when written). Pausing the axial loading while |σzz + σ3| > 0.5 % σ3 keeps every
    record within 1 %; the rows report the worst servo error over all steps (the
    transient of an avalanche, larger than at any record) and the steps paused."""
    from rev.point import RevParams, prepare_realization
    a0 = prepare_realization(RevParams(particles=60, chi_star=1.0), 0, 20e6)
    held = rev.biaxial(a0.copy(), sigma3=20e6, axial_strain=0.02, n_records=10)
    free = rev.biaxial(a0.copy(), sigma3=20e6, axial_strain=0.02, n_records=10, hold_tol=0.0)
    for table in (held, free):
        assert table["bonds_broken"][-1] > 0.3 * a0.n_bonds
        np.testing.assert_allclose(table["eps_xx"], -np.linspace(0, 0.02, 11), rtol=1e-9, atol=1e-12)
        dev = np.abs(table["sig_zz"] + 20e6) / 20e6
        assert np.all(table["servo_error_max"][1:] >= dev[1:] - 1e-12)
    assert np.abs(held["sig_zz"] + 20e6).max() < 0.01 * 20e6
    assert held["held_steps"].sum() > 0 and free["held_steps"].sum() == 0
    assert np.abs(free["sig_zz"] + 20e6).max() > 0.05 * 20e6


def test_bond_strengths_share_one_prepared_packing(tmp_path, monkeypatch):
    """χ*, α, δn0 and δt0 act only once the REV is loaded (bonds are created last, at
    zero force): a χ* or δ0 series prepares each packing once (issue 13), and the shared
    entry is bitwise what an uncached preparation of either scene gives."""
    monkeypatch.setenv("FE2DEM_CACHE", str(tmp_path))
    pp = ParticleParams(n_particles=30)
    scenes = [BondParams(chi_star=2.0), BondParams(chi_star=3.0, alpha=2.0, delta_n0=5e-6)]
    cached = [prepare(pp, bonds=b, sigma0=20e6, seed=4) for b in scenes]
    assert len(list(tmp_path.glob("rev-*.npz"))) == 1
    fresh = prepare(pp, bonds=scenes[1], sigma0=20e6, seed=4, cache=False)
    assert cached[1].bitwise_equal(fresh) and cached[0].bitwise_equal(fresh)
    assert cached[0].bonds == scenes[0] and cached[1].bonds == scenes[1]
    # a bond stiffness changes the time step, hence the packing: its own entry
    prepare(pp, bonds=BondParams(kn=2e7, chi_star=2.0), sigma0=20e6, seed=4)
    assert len(list(tmp_path.glob("rev-*.npz"))) == 2


def test_an_rev_that_loses_its_pressure_reports_a_finite_inertial_number(frictional_rev):
    """Expanded by 5 % the frictionless-of-bonds packing has no contact left: its mean
    pressure is 0 and the inertial number, a field of every FE² output, is the one at the
    1 Pa floor the loading rate uses (it was inf, which the extremes study caught)."""
    from rev.diagnostics import inertial_number
    a = frictional_rev.copy()
    out = deform(a, 0.05 * np.eye(3), 100)
    assert out["mean_pressure"] <= 1.0
    assert np.isfinite(out["inertial_number"]) and out["inertial_number"] > 0
    rate = np.sqrt(3) * 0.05 / (100 * a.time_step)
    assert out["inertial_number"] == pytest.approx(inertial_number(a, rate, 1.0), rel=1e-9)

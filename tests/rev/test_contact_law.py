"""Two-sphere oracles for the contact law of rev.forces (analytic forces, Coulomb,
objectivity, Love–Weber stress)."""
import numpy as np
import pytest

from kinematic import Pair

KN = KT = 1e7


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_normal_force_is_kn_times_overlap_and_repulsive():
    overlap = 3e-6
    direction = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    p = Pair(r0=1e-3, r1=0.8e-3, x1=tuple((1.8e-3 - overlap) * direction))
    force, torque, _, counts = p.forces()
    np.testing.assert_allclose(force[0], -KN * overlap * direction, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(force[1], KN * overlap * direction, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(torque, 0.0, atol=1e-18)
    assert counts[0] == 1


def test_no_force_and_history_reset_without_overlap():
    p = Pair(x1=(2.0e-3 + 1e-7, 0, 0))
    p.tang[0] = (0.0, 1.0, 0.0)
    force, _, _, counts = p.forces()
    assert np.all(force == 0.0) and counts[0] == 0
    assert np.all(p.tang == 0.0)


def test_tangential_increment_is_kt_v_dt_and_torques_balance():
    p = Pair(x1=(2e-3 - 2e-6, 0, 0))
    v = 0.01
    dt = 1e-8
    p.vel[1] = (0.0, v, 0.0)  # j slides along +y relative to i
    force, torque, _, _ = p.forces(dt=dt)
    # friction on i pulls it along +y, on j along −y
    np.testing.assert_allclose(p.tang[0], (0.0, KT * v * dt, 0.0), rtol=1e-12)
    np.testing.assert_allclose(force[0, 1], KT * v * dt, rtol=1e-12)
    # torque about z: lever (r − overlap/2)·n × Ft, same sign on both spheres
    lever = 1e-3 - 1e-6
    np.testing.assert_allclose(torque[0], (0, 0, lever * KT * v * dt), rtol=1e-12)
    np.testing.assert_allclose(torque[1], torque[0], rtol=1e-12)


def test_spin_contributes_to_sliding_velocity():
    # spinning i about z with ω moves its contact point (at +x) along +y: relative
    # velocity of j w.r.t. i is −ω r along y
    p = Pair(x1=(2e-3 - 2e-6, 0, 0))
    w, dt = 3.0, 1e-8
    p.spin[0] = (0, 0, w)
    p.forces(dt=dt)
    lever = 1e-3 - 1e-6
    np.testing.assert_allclose(p.tang[0], (0.0, -KT * w * lever * dt, 0.0), rtol=1e-12)


def test_coulomb_cap_and_sliding_count():
    overlap = 2e-6
    p = Pair(x1=(2e-3 - overlap, 0, 0), mu=0.3)
    p.vel[1] = (0.0, 0.0, 0.05)
    capped = False
    for step in range(1500):
        _, _, _, counts = p.forces(dt=1e-8)
        ft = np.linalg.norm(p.tang[0])
        assert ft <= 0.3 * KN * overlap * (1 + 1e-12)
        capped |= counts[1] == 1
    assert capped
    np.testing.assert_allclose(np.linalg.norm(p.tang[0]), 0.3 * KN * overlap, rtol=1e-12)
    np.testing.assert_allclose(p.tang[0] / np.linalg.norm(p.tang[0]), (0, 0, 1), atol=1e-12)
    # unloading: reversing the slip first unloads the spring elastically (no sliding)
    p.vel[1] = (0.0, 0.0, -0.05)
    _, _, _, counts = p.forces(dt=1e-8)
    assert counts[1] == 0
    np.testing.assert_allclose(np.linalg.norm(p.tang[0]), 0.3 * KN * overlap - KT * 0.05e-8,
                               rtol=1e-9)


@pytest.mark.parametrize("axis", [(0, 0, 1), (0, 1, 0), (1, 1, 1), (1, 0, 0)])
def test_rigid_rotation_changes_no_force(axis):
    """Rotate a loaded pair rigidly by 90° (positions, velocities Ω×x and spins Ω); the
    contact force must rotate with it and keep its magnitude."""
    overlap = 2e-6
    p = Pair(x0=(-1e-3 + overlap / 2, 0, 0), x1=(1e-3 - overlap / 2, 0, 0), mu=10.0)
    p.vel[1] = (0.0, 0.02, 0.01)
    for _ in range(50):
        p.forces(dt=1e-8)
    p.vel[:] = 0.0
    f0, _, s0, _ = p.forces(dt=1e-8, update=False)
    x_start = p.x.copy()
    t_start = p.tang[0].copy()
    omega = 2.0 * np.asarray(axis, float) / np.linalg.norm(axis)  # rad/s
    n_steps = 4000
    total = np.pi / 2
    dt = total / (np.linalg.norm(omega) * n_steps)
    for k in range(n_steps):
        rot = rotation(omega, np.linalg.norm(omega) * dt * k)
        p.x = x_start @ rot.T
        p.vel = np.cross(omega, p.x)
        p.spin[:] = omega
        p.forces(dt=dt)
    rot = rotation(omega, total)
    p.x = x_start @ rot.T
    p.vel[:] = 0.0
    p.spin[:] = 0.0
    f1, _, s1, _ = p.forces(dt=dt, update=False)
    # (|t| is kept by the carry's rescaling whatever the rotation does: the magnitude is
    # tested with force by test_slip_during_rigid_rotation_accumulates_exactly)
    np.testing.assert_allclose(p.tang[0], rot @ t_start, atol=2e-3 * np.linalg.norm(t_start))
    np.testing.assert_allclose(f1[0], rot @ f0[0], atol=2e-3 * np.linalg.norm(f0[0]))
    # the stress rotates as a tensor
    np.testing.assert_allclose(s1, rot @ s0 @ rot.T, atol=2e-3 * np.abs(s0).max())


@pytest.mark.parametrize("axis", [(0, 0, 1), (0, 1, 0), (1, 1, 1)])
def test_slip_during_rigid_rotation_accumulates_exactly(axis):
    """Rotate a touching pair rigidly by 90° while j slips along a body-fixed tangent u
    by s = 1e-7 m in total, from an empty history: the spring must hold Kt·s along
    rot·u. The rigid motion (Ω×x up to 4e-3 m/s, 3e-3 m of travel) must add nothing:
    a leak of 1e-4 of it would add 3e-7 m, three times the slip itself."""
    overlap = 2e-6
    x_start = np.array([(-1e-3 + overlap / 2, 0, 0), (1e-3 - overlap / 2, 0, 0)])
    p = Pair(x0=tuple(x_start[0]), x1=tuple(x_start[1]), mu=10.0)
    omega = 2.0 * np.asarray(axis, float) / np.linalg.norm(axis)  # rad/s
    n_steps, total, slip = 4000, np.pi / 2, 1e-7
    dt = total / (np.linalg.norm(omega) * n_steps)
    u = np.cross((1.0, 0, 0), (0.3, 1.0, 0.5))
    u /= np.linalg.norm(u)
    speed = slip / (n_steps * dt)
    for k in range(n_steps):
        rot = rotation(omega, np.linalg.norm(omega) * dt * k)
        body = x_start.copy()
        body[1] += u * speed * dt * k
        p.x = body @ rot.T
        p.vel = np.cross(omega, p.x)
        p.vel[1] += rot @ u * speed
        p.spin[:] = omega
        p.forces(dt=dt)
    rot = rotation(omega, total)
    np.testing.assert_allclose(np.linalg.norm(p.tang[0]), KT * slip, rtol=1e-3)
    np.testing.assert_allclose(p.tang[0], KT * slip * (rot @ u), atol=2e-3 * KT * slip)


def test_love_weber_stress_of_a_hand_made_configuration():
    """Two overlapping pairs along x and y in a cell of volume V: σ = (1/V) Σ F_i ⊗ d."""
    from rev import Assembly, BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams
    from rev.diagnostics import stress
    box = 0.01
    r = np.full(4, 1e-3)
    ov_x, ov_y = 4e-6, 1e-6
    x = np.array([[0.002, 0.002, 0.005], [0.004 - ov_x, 0.002, 0.005],
                  [0.007, 0.005, 0.005], [0.007, 0.007 - ov_y, 0.005]])
    a = Assembly(ParticleParams(n_particles=4, radius_min=1e-3, radius_max=1e-3),
                 ContactParams(kn=KN, kt=KT, friction=0.5), BondParams(enabled=False),
                 DynamicsParams(), ServoParams(), r, x / box, box * np.eye(3))
    s = stress(a)
    expected = np.zeros((3, 3))
    expected[0, 0] = -KN * ov_x * (2e-3 - ov_x) / box ** 3
    expected[1, 1] = -KN * ov_y * (2e-3 - ov_y) / box ** 3
    np.testing.assert_allclose(s, expected, rtol=1e-9, atol=1e-6)


def test_bond_force_elastic_in_opening_and_compression():
    bond = dict(kn=2e7, kt=1e7, delta_n0=5e-6, delta_t0=5e-6, alpha=4.0, chi_star=2.0)
    p = Pair(x1=(2.0e-3, 0, 0), bond=bond)  # touching exactly: no granular force
    for opening in (1e-6, -1e-6):
        p.x[1] = (2.0e-3 + opening, 0, 0)
        force, _, _, _ = p.forces(update=False)
        granular = KN * max(-opening, 0.0)
        # opening > 0 pulls i towards j (+x); compression pushes it away
        np.testing.assert_allclose(force[0, 0], 2e7 * opening - granular, rtol=1e-9)
    assert p.bond_damage[0] == 0.0 and p.bond_mode[0] == -1


def test_bond_acts_without_contact_and_breaks_in_opening():
    bond = dict(kn=1e7, kt=1e7, delta_n0=2e-6, delta_t0=2e-6, alpha=4.0, chi_star=1.0)
    p = Pair(x1=(2.0e-3, 0, 0), bond=bond)
    p.x[1] = (2.0e-3 + 1.9e-6, 0, 0)
    force, _, _, counts = p.forces()
    assert counts[0] == 0  # no contact, yet a force
    np.testing.assert_allclose(force[0, 0], 1e7 * 1.9e-6, rtol=1e-9)
    p.x[1] = (2.0e-3 + 2.1e-6, 0, 0)
    force, _, _, counts = p.forces()
    assert p.bond_mode[0] == 0 and p.bond_damage[0] == 1.0 and counts[2] == 1
    assert np.all(force == 0.0)
    p.x[1] = (2.0e-3, 0, 0)  # back to the reference distance: broken for good
    force, _, _, _ = p.forces()
    assert np.all(force == 0.0) and p.bond_mode[0] == 0


def test_rigid_rotation_of_a_bonded_pair_changes_no_force_and_no_damage():
    bond = dict(kn=1e7, kt=1e7, delta_n0=5e-6, delta_t0=5e-6, alpha=2.0, chi_star=3.0)
    p = Pair(x0=(-1e-3, 0, 0), x1=(1e-3, 0, 0), bond=bond)
    p.vel[1] = (0.0, 0.05, 0.0)  # shear the bond past its initial surface: some damage
    for _ in range(1500):
        p.forces(dt=1e-7)
    p.vel[1] = (0.0, -0.05, 0.0)  # unload a little: strictly inside the current surface
    for _ in range(100):
        p.forces(dt=1e-7)
    p.vel[:] = 0.0
    damage0 = p.bond_damage[0]
    assert 0.0 < damage0 < 1.0
    disp0 = p.bond_disp[0].copy()
    f0, _, _, _ = p.forces(update=False)
    x_start = p.x.copy()
    omega = np.array([0.3, -1.0, 2.0])
    n_steps = 3000
    dt = (np.pi / 3) / (np.linalg.norm(omega) * n_steps)
    for k in range(n_steps):
        rot = rotation(omega, np.linalg.norm(omega) * dt * k)
        p.x = x_start @ rot.T
        p.vel = np.cross(omega, p.x)
        p.spin[:] = omega
        p.forces(dt=dt)
    rot = rotation(omega, np.pi / 3)
    p.x = x_start @ rot.T
    p.vel[:] = 0.0
    p.spin[:] = 0.0
    f1, _, _, _ = p.forces(update=False)
    assert p.bond_damage[0] == damage0
    np.testing.assert_allclose(np.linalg.norm(p.bond_disp[0]), np.linalg.norm(disp0), rtol=1e-10)
    np.testing.assert_allclose(f1[0], rot @ f0[0], atol=2e-3 * np.linalg.norm(f0[0]))


def test_sliding_flag_is_written_at_each_evaluation_where_the_cap_applies():
    overlap = 2e-6
    p = Pair(x1=(2e-3 - overlap, 0, 0), mu=0.3)
    p.vel[1] = (0.0, 0.0, 0.05)
    seen = set()
    for _ in range(1500):
        _, _, _, counts = p.forces(dt=1e-8)
        assert p.sliding[0] == counts[1]  # the kernel's record is its own count
        seen.add(int(p.sliding[0]))
    assert seen == {0, 1}  # sticking first, then sliding
    p.vel[1] = (0.0, 0.0, -0.05)  # elastic unloading: no longer capped
    p.forces(dt=1e-8)
    assert p.sliding[0] == 0
    p.vel[1] = (0.0, 0.0, 0.05)
    for _ in range(10):
        p.forces(dt=1e-8)
    assert p.sliding[0] == 1
    p.x[1] = (2e-3 + 1e-7, 0, 0)  # separation clears history and flag
    p.forces(dt=1e-8)
    assert p.sliding[0] == 0 and np.all(p.tang == 0.0)


def test_chi_grew_marks_exactly_the_calls_where_chi_grows():
    bond = dict(kn=1e7, kt=1e7, delta_n0=5e-6, delta_t0=5e-6, alpha=2.0, chi_star=3.0)
    p = Pair(x0=(-1e-3, 0, 0), x1=(1e-3, 0, 0), bond=bond)
    p.vel[1] = (0.0, 0.05, 0.0)
    grew = 0
    for _ in range(1500):
        chi = p.bond_chi[0]
        p.forces(dt=1e-7)
        assert p.bond_chi_grew[0] == (p.bond_chi[0] > chi)
        grew += int(p.bond_chi_grew[0])
    assert grew > 0 and 0.0 < p.bond_damage[0] < 1.0
    p.vel[1] = (0.0, -0.05, 0.0)  # unloading inside the current surface
    p.forces(dt=1e-7)
    assert p.bond_chi_grew[0] == 0


def test_the_law_functions_alone():
    from rev.contact import (bond_force, normal_force, stiffness, tangential_force,
                             at_coulomb_limit)
    from rev.contact.linear import LinearParams
    law = LinearParams(kn=2e7, kt=1e7, mu=0.5, kn_coh=4e7, kt_coh=3e7, delta_n0=1e-6,
                       delta_t0=1e-6, alpha=4.0, chi_star=2.0, dt=1e-8)
    fn = normal_force(law, 1e-6, 1e-3, 2e-3)
    assert fn == 2e7 * 1e-6
    assert stiffness(law, 1e-6, 1e-3, 2e-3) == (2e7, 1e7)
    # a slip of 1 m/s along y for one step: Kt·v·dt = 0.1 N > μ·Fn = 10 N? no: stick
    t0, t1, t2, capped = tangential_force(law, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                                          0.0, 0.0, fn, law.kt)
    assert not capped and (t0, t1, t2) == (0.0, 1e7 * 1e-8 * 1.0, 0.0)
    # a stored force beyond μ·Fn = 10 N: capped to the limit
    t0, t1, t2, capped = tangential_force(law, 0.0, 0.0, 30.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                          0.0, 0.0, fn, law.kt)
    assert capped and np.isclose(t2, 10.0, rtol=1e-15) and t0 == t1 == 0.0
    assert at_coulomb_limit(law, fn, t0, t1, t2)
    k, f, u0, u1, u2 = bond_force(law, 0.25, 2e-7, 1e-7, 0.0, -1e-7)
    assert (k, f) == (0.75 * 4e7, 0.75 * 4e7 * 2e-7)
    assert (u0, u1, u2) == (0.75 * 3e7 * 1e-7, 0.0, 0.75 * 3e7 * -1e-7)


def test_blocked_contact_pass_equals_the_pairs_evaluated_one_by_one(frictional_rev):
    """The time-step kernel evaluates the touching contacts by blocks of BLOCK lanes
    (gather, vectorised law, scatter). On a 150-sphere REV (several blocks, the last one
    partial) with varied histories, spins and an affine field, each pair's new history,
    sliding flag, force and torques are bitwise those of the same pair evaluated alone,
    summed in list order: no lane reads another pair's data, none is lost or doubled."""
    from rev.forces import Contacts, Particles, compute_forces, kernel_packs, output_buffers
    from rev.pair_kernels import BLOCK
    a = frictional_rev.copy()
    rng = np.random.default_rng(5)
    n = a.n_particles
    law, particles, contacts, bonds = kernel_packs(a)
    vel = 1e-3 * rng.standard_normal((n, 3))
    spin = 10.0 * rng.standard_normal((n, 3))
    m = a.pair_i.shape[0]
    # |t| of a few N against mu Fn ~ 3 N at 20 MPa: some stick, some slide, some are zero
    tang = 3.0 * rng.standard_normal((m, 3)) * (rng.random((m, 1)) < 0.7)
    vgrad = 1e-2 * rng.standard_normal((3, 3))
    p = Particles(a.pos, vel, spin, a.radius, a.mass, a.inertia)

    def evaluate(index):
        c = Contacts(a.pair_i[index], a.pair_j[index], tang[index].copy(),
                     np.zeros(len(index), np.int8), a.ref_pos, a.ref_h)
        out = output_buffers(n)
        compute_forces(law, p, a.h, vgrad, c, bonds, out, True)
        return c, out

    whole, out = evaluate(np.arange(m))
    touching = int(out.counts[0])
    assert touching > 2 * BLOCK and touching % BLOCK != 0
    force = np.zeros((n, 3))
    torque = np.zeros((n, 3))
    for c in range(m):
        one, o = evaluate(np.array([c]))
        assert np.array_equal(one.tang[0], whole.tang[c]) and one.sliding[0] == whole.sliding[c]
        i, j = a.pair_i[c], a.pair_j[c]
        force[i] += o.force[i]
        force[j] += o.force[j]
        torque[i] += o.torque[i]
        torque[j] += o.torque[j]
    assert 0 < whole.sliding.sum() < touching  # both branches of the Coulomb cap ran
    assert np.array_equal(force, out.force) and np.array_equal(torque, out.torque)


def test_blocked_bond_pass_equals_the_bonds_evaluated_one_by_one(bonded_rev):
    """As the contact test above, for the bond pass: its branch-free block computes the
    geometry, δt and the force where the damage rule surely keeps χ, the scatter runs the
    rule where χ may grow. With varied δt (some bonds inside, some damaging, some
    breaking), some damaged and some broken bonds, each bond's δt, χ, D, mode and χ-grew
    flag, and the summed forces and torques, are bitwise those of the same bond alone."""
    from rev.forces import (Bonds, Contacts, Particles, compute_forces, kernel_packs,
                            output_buffers)
    from rev.pair_kernels import BLOCK
    a = bonded_rev.copy()
    rng = np.random.default_rng(7)
    n = a.n_particles
    law, particles, contacts, bonds = kernel_packs(a)
    nb = a.bond_i.shape[0]
    vel = 1e-3 * rng.standard_normal((n, 3))
    spin = 10.0 * rng.standard_normal((n, 3))
    vgrad = 1e-2 * rng.standard_normal((3, 3))
    p = Particles(a.pos, vel, spin, a.radius, a.mass, a.inertia)
    # δt from well inside the surface to well past it (δt0 sets the scale)
    disp = law.delta_t0 * rng.uniform(0.0, 1.5, (nb, 1)) * rng.standard_normal((nb, 3)) / 1.7
    chi = np.where(rng.random(nb) < 0.3, rng.uniform(1.0, law.chi_star, nb), 1.0)
    mode = np.where(rng.random(nb) < 0.1, 0, -1).astype(np.int8)
    none = np.zeros(0, np.int32)

    def evaluate(index):
        b = Bonds(a.bond_i[index], a.bond_j[index], a.bond_ref[index], disp[index].copy(),
                  chi[index].copy(), np.zeros(len(index)), mode[index].copy(),
                  np.zeros(len(index), np.int8))
        c = Contacts(none, none, np.zeros((0, 3)), np.zeros(0, np.int8), a.ref_pos, a.ref_h)
        out = output_buffers(n)
        compute_forces(law, p, a.h, vgrad, c, b, out, True)
        return b, out

    whole, out = evaluate(np.arange(nb))
    alive = int((mode < 0).sum())
    assert alive > 2 * BLOCK and alive % BLOCK != 0
    force = np.zeros((n, 3))
    torque = np.zeros((n, 3))
    broken = np.zeros(2, int)
    for b in range(nb):
        one, o = evaluate(np.array([b]))
        for name in ("disp", "chi", "damage", "mode", "chi_grew"):
            assert np.array_equal(getattr(one, name)[0], getattr(whole, name)[b]), name
        i, j = a.bond_i[b], a.bond_j[b]
        force[i] += o.force[i]
        force[j] += o.force[j]
        torque[i] += o.torque[i]
        torque[j] += o.torque[j]
        broken += o.counts[2:4]
    # every path ran: χ kept, χ grown (bond holds), newly broken
    grown = int(((whole.chi_grew == 1) & (whole.mode < 0)).sum())
    newly = int((whole.mode >= 0).sum() - (mode >= 0).sum())
    kept = int(((whole.chi_grew == 0) & (whole.mode < 0)).sum())
    assert grown > 0 and newly > 0 and kept > 0, (grown, newly, kept)
    assert np.array_equal(broken, out.counts[2:4])
    assert np.array_equal(force, out.force) and np.array_equal(torque, out.torque)

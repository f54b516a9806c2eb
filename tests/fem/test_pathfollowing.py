"""Path following by dissipation (strategy "dissipation", fem/pathfollowing.py).

Oracle: a bar of 10 rows of Q1 elements in uniaxial plane-strain compression (ν = 0, free
sides, smooth platens) whose one weak row damages: σ = (1 − D) E ε with
1 − D = max(exp(−((κ − κ0)/κ_f)²), 0.01) past κ0. With ν = 0 every row is homogeneous (σxx = 0, u_x =
0) and the rows carry the same stress S, so the equilibrium path is, parametrised by the
weak row's strain e: S = σ_w(e), top shortening δ = l e + (L − l) S/E (the other rows
elastic). Softening steeper than E/9 makes δ fall while S falls: a snap-back, which load
control cannot follow. Every committed state must lie on that curve: from a record's load
λ = −δ/L and reaction S, e = (δ − (L − l) S/E)/l must satisfy σ_w(e) = S.
"""
import numpy as np
import pytest

from fem import (LoadProgram, NewtonOptions, StepOptions, StepReason, biaxial_mesh,
                 biaxial_problem, run_steps)
from fem.mesh import make_basis, gauss_point_coordinates
from fem.pathfollowing import (dissipation, dissipation_gradient, initial_stiffness,
                                reaction_scale)

E, K0_WEAK, K0_STRONG, KF, FLOOR = 1.0e9, 1.0e-3, 5.0e-3, 4.0e-4, 1e-2
WIDTH, HEIGHT, ROWS = 0.01, 0.1, 10
INC = 5e-5  # the load increment (and the scale of the dissipation per step)


class BarDamage:
    """Isotropic damage with a Gaussian softening; exact consistent tangent."""

    def __init__(self, kappa0):
        self.kappa0 = np.asarray(kappa0, dtype=np.float64)
        self.committed = self.kappa0.copy()
        self.trial = self.committed
        self.C = E * np.diag([1.0, 1.0, 0.5])
        self.suggested_step_factor = 1.0

    def intact(self, kappa):
        x = np.maximum(kappa - self.kappa0, 0.0) / KF
        s = np.exp(-x ** 2)
        floored = s < FLOOR
        return np.where(floored, FLOOR, s), np.where(floored, 0.0, -2.0 * x / KF * s)

    def evaluate(self, strain):
        kappa = np.sqrt(strain[:, 0] ** 2 + strain[:, 1] ** 2 + 0.5 * strain[:, 2] ** 2)
        kh = np.maximum(self.committed, kappa)
        s, ds = self.intact(kh)
        elastic = strain @ self.C
        loading = (kappa >= self.committed) & (kappa > self.kappa0)
        dkappa = np.stack([strain[:, 0], strain[:, 1], 0.5 * strain[:, 2]], axis=1) \
            / np.where(kappa > 0, kappa, 1.0)[:, None]
        tangent = s[:, None, None] * self.C + np.where(loading, ds, 0.0)[:, None, None] * \
            np.einsum("ga,gb->gab", elastic, dkappa)
        self.trial = kh
        return (s[:, None] * elastic, tangent, np.zeros(len(kh), dtype=np.int64),
                {"damage": 1.0 - s})

    def commit(self):
        self.committed = self.trial

    def initial_stress(self):
        return np.zeros((len(self.kappa0), 3))

    def initial_tangent(self):
        return np.broadcast_to(self.C, (len(self.kappa0), 3, 3)).copy()

    def stress_of(self, e):
        """σ_w(e) of the weak row [Pa] (compression positive)."""
        x = np.maximum(e - K0_WEAK, 0.0) / KF
        return E * e * np.maximum(np.exp(-x ** 2), FLOOR)


def bar():
    mesh = biaxial_mesh(WIDTH, HEIGHT, 1, ROWS, "Q1")
    problem = biaxial_problem(mesh, "Q1", confining_pressure=0.0, platens="smooth")
    y = gauss_point_coordinates(make_basis(mesh, "Q1"))[:, 1]
    weak = (y > 0.4 * HEIGHT) & (y < 0.5 * HEIGHT)  # the fifth row
    assert weak.sum() == 4
    material = BarDamage(np.where(weak, K0_WEAK, K0_STRONG))
    return problem, material


def run(strategy, target=-1.5e-3, **steps):
    problem, material = bar()
    options = dict(initial_increment=INC, min_increment=1e-7, max_increment=INC,
                   strategy=strategy, max_steps=400, **steps)
    result = run_steps(problem, material, LoadProgram([target]), StepOptions(**options),
                       NewtonOptions(atol=1e-6, rtol=1e-10, max_iterations=30))
    return result


def on_curve(record):
    """|σ_w(e) − S| / S of a record, e from its λ and reaction (module docstring)."""
    delta, S = -record["load"] * HEIGHT, -record["top_reaction"] / WIDTH
    e = (delta - (1 - 1 / ROWS) * HEIGHT * S / E) / (HEIGHT / ROWS)
    return abs(BarDamage([K0_WEAK]).stress_of(e) - S) / max(S, 1.0)


@pytest.mark.parametrize("strategy", ["dissipation", "dissipation_plastic"])
def test_the_path_follows_the_snap_back_of_the_closed_form(strategy):
    result = run(strategy)
    assert result.completed, result.message
    recs = result.steps[1:]
    assert all(StepReason[r["reason"]].converged for r in recs)
    assert max(on_curve(r) for r in recs) < 1e-6
    loads = np.array([r["load"] for r in result.steps])
    back = np.flatnonzero(np.diff(loads) > 0)  # λ goes back (compression is negative)
    assert back.size >= 5, "no snap-back was followed"
    # along it the reaction falls: the states are on the snap-back branch, not elastic
    S = np.array([-r["top_reaction"] / WIDTH for r in result.steps])
    assert np.all(np.diff(S)[back] < 0)
    assert S.max() > 0.9 * E * K0_WEAK and S[1:].min() < 0.05 * S.max()  # to the floor
    assert loads[-1] == pytest.approx(-1.5e-3, rel=1e-12)  # the target, under load control
    assert max(r["cuts"] for r in recs) <= 1


def test_each_dissipation_step_dissipates_what_it_was_asked(monkeypatch):
    """Every committed dissipation-controlled step dissipated (from its records: λ and the
    reaction) the τ its bordered solve was asked for, to the constraint's tolerance; no
    step gives energy back."""
    import fem.pathfollowing as pf
    asked = {}
    solve = pf.solve_dissipation

    def spy(nl, u_n, lam_n, path0, P_n, tau, *args):
        result = solve(nl, u_n, lam_n, path0, P_n, tau, *args)
        asked[(lam_n, result.load)] = tau
        return result
    monkeypatch.setattr(pf, "solve_dissipation", spy)
    result = run("dissipation")
    problem, _ = bar()
    h = reaction_scale(problem)
    path = [(r["load"], h * r["top_reaction"]) for r in result.steps]
    d = np.array([dissipation(*path[0], *a, *b) for a, b in zip(path[:-1], path[1:])])
    assert np.all(d >= -1e-9 * np.abs(d).max())
    kept = [(i, asked[(a[0], b[0])]) for i, (a, b) in enumerate(zip(path[:-1], path[1:]))
            if (a[0], b[0]) in asked]
    assert len(kept) >= 10
    for i, tau in kept:
        assert d[i] == pytest.approx(tau, rel=2e-6)


def test_load_control_stops_at_the_limit_point():
    """Strict load control on the same bar cannot pass the peak of λ (the snap-back's
    limit point, from the closed form): it stops there at the minimum increment."""
    e = np.linspace(K0_WEAK, K0_WEAK + 3 * KF, 200001)
    S = BarDamage([K0_WEAK]).stress_of(e)
    lam_peak = -np.max((HEIGHT / ROWS * e + (1 - 1 / ROWS) * HEIGHT * S / E) / HEIGHT)
    result = run("strict")
    assert not result.completed and "minimum increment" in result.message
    assert result.steps[-1]["load"] == pytest.approx(lam_peak, rel=1e-3)
    assert max(on_curve(r) for r in result.steps[1:]) < 1e-6


def test_before_anything_dissipates_it_is_strict_bit_for_bit():
    """An elastic run never switches: its records are strict's."""
    a = run("dissipation", target=-5e-4)
    b = run("strict", target=-5e-4)
    assert a.completed and b.completed
    skip = {"wall_time"}
    assert [{k: v for k, v in r.items() if k not in skip} for r in a.steps] == \
        [{k: v for k, v in r.items() if k not in skip} for r in b.steps]


def test_refused_where_it_cannot_apply():
    problem, material = bar()
    with pytest.raises(ValueError, match="one target"):
        run_steps(problem, material, LoadProgram([-1e-4, 0.0]),
                  StepOptions(1e-5, 1e-7, strategy="dissipation"))


def test_a_restart_inside_the_snap_back_continues_bit_for_bit():
    """The mode and the dissipation per step are read from the records: a run stopped on
    the snap-back branch and restarted from its controller state is the uninterrupted run."""
    full = run("dissipation")
    loads = [r["load"] for r in full.steps]
    inside = next(i for i in range(2, len(loads)) if loads[i] > loads[i - 1]) + 2

    class StopAt:
        def on_commit(self, ctrl):
            if ctrl["step"] == inside:
                self.ctrl = ctrl
                return "test stop"

    stop = StopAt()
    problem, material = bar()
    steps = StepOptions(INC, 1e-7, INC, strategy="dissipation", max_steps=400)
    newton = NewtonOptions(atol=1e-6, rtol=1e-10, max_iterations=30)
    part = run_steps(problem, material, LoadProgram([-1.5e-3]), steps, newton, [stop])
    assert part.interrupted == "test stop"
    rest = run_steps(problem, material, LoadProgram([-1.5e-3]), steps, newton,
                     start=stop.ctrl)  # the material holds the committed state
    assert rest.completed
    skip = {"wall_time"}
    assert [{k: v for k, v in r.items() if k not in skip} for r in rest.steps] == \
        [{k: v for k, v in r.items() if k not in skip} for r in full.steps]
    assert rest.u.tobytes() == full.u.tobytes()


def test_the_plastic_form_is_blind_to_unloading_at_the_initial_stiffness():
    """S0 of the elastic bar is E·W·H (P = H · reaction, reaction = E λ W); the plastic
    ΔD vanishes along any line of slope S0 (the secant form does not, away from the
    origin), and both gradients are the derivatives of their ΔD."""
    problem, material = bar()
    S0 = initial_stiffness(problem, material.initial_tangent())
    assert S0 == pytest.approx(E * WIDTH * HEIGHT, rel=1e-10)
    lam0, P0, lam_n, P_n = 0.0, 0.0, -1.2e-3, -0.9e-3 * S0  # a damaged, committed state
    for dlam in (3e-4, -2e-4):  # unloading and reloading at the initial stiffness
        lam, P = lam_n + dlam, P_n + S0 * dlam
        assert abs(dissipation(lam0, P0, lam_n, P_n, lam, P, S0)) < 1e-12 * abs(P_n * lam_n)
        assert abs(dissipation(lam0, P0, lam_n, P_n, lam, P)) > 1e-3 * abs(P_n * lam_n)
    lam, P = -1.3e-3, -0.8e-3 * S0
    for form in (None, S0):
        g_lam, g_P = dissipation_gradient(lam0, P0, lam_n, P_n, lam, P, form)
        f = lambda a, b: dissipation(lam0, P0, lam_n, P_n, a, b, form)  # noqa: E731
        assert g_lam == pytest.approx((f(lam + 1e-9, P) - f(lam - 1e-9, P)) / 2e-9, rel=1e-6)
        assert g_P == pytest.approx((f(lam, P + 1e-3) - f(lam, P - 1e-3)) / 2e-3, rel=1e-6)

"""The damage rule (paper eqs. 2–5) of rev.damage, each against an independent oracle."""
import math

import numpy as np
import pytest
from numba import njit
from scipy.optimize import brentq

from rev.damage import damage_update, criterion, breakage_mode
from rev.params import BondParams

DN0 = 2.5e-6   # paper Table 1 [m]
DT0 = 2.5e-6
ALPHA = 4.0


def g_eq2(dn, dt, dn0=DN0, dt0=DT0, alpha=ALPHA, chi=1.0):
    """Eq. 4 (eq. 2 at χ = 1) written out here, independently of rev.damage."""
    return dn / (chi * dn0) + (abs(dt) / (chi * dt0)) ** alpha - 1.0


def t_surface(d_n, d_t, dn0=DN0, dt0=DT0, alpha=ALPHA):
    """t1 > 0 with t1·(d_n, d_t) on the initial surface (eq. 2), by brentq."""
    f = lambda t: g_eq2(t * d_n, t * d_t, dn0, dt0, alpha)
    hi = 1e-12
    while f(hi) <= 0.0:
        hi *= 2.0
    return brentq(f, 0.0, hi, xtol=1e-30, rtol=1e-15, maxiter=500)


def chi_root(dn, dt, dn0, dt0, alpha):
    """Root χ of eq. 4 by brentq on u = 1/χ (the oracle of the Newton solve)."""
    a, b = dn / dn0, abs(dt) / dt0

    def f(u):
        with np.errstate(over="ignore"):
            return float(a * u + np.power(b * u, alpha) - 1.0)

    hi = 1.0
    while f(hi) <= 0.0:
        hi *= 2.0
    return 1.0 / brentq(f, 0.0, hi, xtol=1e-300, rtol=1e-15, maxiter=1000)


def run_path(points, chi_star, chi0=1.0, dn0=DN0, dt0=DT0, alpha=ALPHA):
    """Apply damage_update along a sequence of (δn, δt) points; return χ and D arrays."""
    chi = chi0
    chis, ds = [], []
    for dn, dt in points:
        chi, d = damage_update(dn, dt, chi, dn0, dt0, alpha, chi_star)
        chis.append(chi)
        ds.append(d)
    return np.array(chis), np.array(ds)


def segment(p, q, n, endpoint=False):
    s = np.linspace(0.0, 1.0, n, endpoint=endpoint)
    p, q = np.asarray(p, float), np.asarray(q, float)
    return [tuple(p + si * (q - p)) for si in s]


# --------------------------------------------------------------------------- figure 3

def test_figure3_path_four_cases_of_eq5():
    chi_star = 2.0
    d1 = np.array([0.6, 0.8])                  # (δn, δt) direction of O–A–B, a ray
    t1 = t_surface(*d1)
    A = t1 * d1                                 # on the initial surface
    B = 1.5 * A                                 # χ_B = 1.5 by homothety
    C = np.array([-0.4 * DN0, 0.3 * DT0])      # inside, in compression
    d2 = np.array([0.2, 1.0])                   # a more shear-like ray for D–E
    t2 = t_surface(*d2)
    Dp = 1.5 * t2 * d2                          # on the χ = 1.5 surface, another point
    E = 2.0 * t2 * d2                           # on the χ* surface: breakage
    F = 2.3 * t2 * d2                           # past E

    # O–A: intact, exactly
    oa = segment((0.0, 0.0), A, 400)
    chi, d = run_path(oa, chi_star)
    assert np.all(chi == 1.0) and np.all(d == 0.0)
    state = chi[-1]

    # A–B: damage grows; χ is the homothety ratio |δ|/|δ_A| (independent oracle)
    s_ab = np.linspace(1.0, 1.5, 501)[1:]
    chis, ds = [], []
    for s in s_ab:
        state, dd = damage_update(*(s * A), state, DN0, DT0, ALPHA, chi_star)
        chis.append(state)
        ds.append(dd)
        assert abs(g_eq2(*(s * A), chi=state)) <= 1e-10
    chis, ds = np.array(chis), np.array(ds)
    np.testing.assert_allclose(chis, s_ab, rtol=1e-12)
    assert np.all(np.diff(ds) > 0.0)
    np.testing.assert_array_equal(ds, (chis - 1.0) / (chi_star - 1.0))
    chi_B = state
    assert chi_B == pytest.approx(1.5, rel=1e-12)

    # B–C–D: unloading into compression, reloading onto another point of the χ_B
    # surface: elastic, χ unchanged bit for bit, D constant
    path = segment(B, C, 300) + segment(C, Dp, 300)[1:]
    chi, d = run_path(path, chi_star, chi0=chi_B)
    assert np.all(chi == chi_B)
    assert np.all(d == (chi_B - 1.0) / (chi_star - 1.0))
    assert all(g_eq2(dn, dt, chi=chi_B) <= 1e-12 for dn, dt in path)

    # D–E: damage again once the path leaves the surface; χ = s·... on the ray d2
    s_de = np.linspace(1.5, 2.0, 401)[1:-1]
    chi, d = run_path([tuple(s * t2 * d2) for s in s_de], chi_star, chi0=chi_B)
    np.testing.assert_allclose(chi, s_de, rtol=1e-12)
    assert np.all(np.diff(d) > 0.0) and d[0] > (chi_B - 1.0) / (chi_star - 1.0)
    assert np.all(d < 1.0)

    # past E: broken, and it stays broken back to the origin and beyond
    past = segment(E * 1.0001, F, 50) + segment(F, (0.0, 0.0), 200, endpoint=True)
    past += [(-DN0, 0.0), (0.0, 0.0)]
    chi, d = run_path(past, chi_star, chi0=chi[-1])
    assert np.all(d == 1.0) and np.all(chi == chi_star)


# --------------------------------------------------------------------------- eq. 3

def test_brittle_limit_is_eq3_on_a_grid():
    dn = np.linspace(-2.0, 2.0, 81) * DN0
    dt = np.linspace(0.0, 2.0, 41) * DT0
    for x in dn:
        for y in dt:
            g = x / DN0 + (y / DT0) ** ALPHA - 1.0      # eq. 2 directly
            chi, d = damage_update(x, y, 1.0, DN0, DT0, ALPHA, 1.0)
            assert d == (1.0 if g > 0.0 else 0.0), (x, y, g)
            if g > 0.0:
                assert chi > 1.0
                # broken for good, even unloaded
                assert damage_update(0.0, 0.0, chi, DN0, DT0, ALPHA, 1.0) == (chi, 1.0)
            else:
                assert chi == 1.0


def test_brittle_switch_exactly_at_zero():
    # points exactly on the surface (G = 0 in floating point) are intact; the next
    # double outwards breaks
    exact = [(1.0, 0.0), (0.9375, 0.5), (0.0, 1.0), (-15.0, 2.0)]   # a + b^4 = 1 exactly
    for a, b in exact:
        assert a + b ** 4 - 1.0 == 0.0
        assert damage_update(a, b, 1.0, 1.0, 1.0, 4.0, 1.0) == (1.0, 0.0)
        assert criterion(a, b, 1.0, 1.0, 1.0, 4.0) == 0.0
        # walk outwards double by double (along δt if δn = 0) to the first point where
        # eq. 2 evaluates > 0: that point breaks, the one before does not
        a_out, b_out = a, b
        for _ in range(64):
            prev = (a_out, b_out)
            if a == 0.0:
                b_out = np.nextafter(b_out, np.inf)
            else:
                a_out = np.nextafter(a_out, np.inf)
            if a_out + b_out ** 4 - 1.0 > 0.0:
                break
        assert a_out + b_out ** 4 - 1.0 > 0.0
        assert damage_update(prev[0], prev[1], 1.0, 1.0, 1.0, 4.0, 1.0) == (1.0, 0.0)
        assert damage_update(a_out, b_out, 1.0, 1.0, 1.0, 4.0, 1.0)[1] == 1.0


# --------------------------------------------------------------------------- irreversibility

@pytest.mark.parametrize("chi_star,alpha", [(1.0, 4.0), (1.3, 2.0), (3.0, 4.0), (50.0, 1.0),
                                            (5.0, 7.5)])
def test_random_paths_never_heal(chi_star, alpha):
    rng = np.random.default_rng(1234)
    for _ in range(20):
        steps = rng.normal(scale=0.05, size=(300, 2)) + np.array([0.004, 0.004])
        path = np.cumsum(steps, axis=0)
        path[:, 0] *= DN0
        path[:, 1] *= DT0
        chi, d = run_path(path, chi_star, alpha=alpha)
        assert np.all(np.diff(chi) >= 0.0)
        assert np.all(np.diff(d) >= 0.0)
        assert np.all((d >= 0.0) & (d <= 1.0))
        for (x, y), c, dd in zip(path, chi, d):
            if dd < 1.0:       # never outside the current surface
                assert g_eq2(x, y, alpha=alpha, chi=c) <= 1e-12
                if chi_star > 1.0:
                    assert dd == (c - 1.0) / (chi_star - 1.0)
        if d[-1] == 1.0:
            first = np.argmax(d == 1.0)
            assert np.all(d[first:] == 1.0)


def test_holding_a_damaging_displacement_never_lowers_chi():
    # re-applying (or nudging by an ulp) the displacement that just set χ leaves
    # G_D(χ) at ±1e-16, where 1/(1/χ) rounding alone could lower χ
    rng = np.random.default_rng(0)
    for _ in range(3000):
        a, b = rng.uniform(-2.0, 1.5), rng.uniform(0.0, 2.0)
        alpha = float(rng.choice([1.0, 2.0, 4.0, 7.3]))
        chi, d = damage_update(a, b, 1.0, 1.0, 1.0, alpha, 50.0)
        if not 0.0 < d < 1.0:
            continue
        for s in (1.0, np.nextafter(1.0, 2.0), 1.0 + 1e-15, 1.0, np.nextafter(1.0, 0.0)):
            chi2, d2 = damage_update(a * s, b * s, chi, 1.0, 1.0, alpha, 50.0)
            assert chi2 >= chi and d2 >= d
            assert chi2 == pytest.approx(chi, rel=1e-14)
            chi, d = chi2, d2


# --------------------------------------------------------------------------- shear in compression

def test_shear_in_compression_open_surface():
    chi_star = 3.0

    def threshold(dn, chi):             # closed form of the χ surface at δn
        return chi * DT0 * (1.0 - dn / (chi * DN0)) ** (1.0 / ALPHA)

    thresholds = []
    for dn in np.array([0.0, -0.5, -2.0, -10.0]) * DN0:
        t_on, t_star = threshold(dn, 1.0), threshold(dn, chi_star)
        thresholds.append(t_star)
        # intact up to the initial surface
        assert damage_update(dn, 0.999 * t_on, 1.0, DN0, DT0, ALPHA, chi_star) == (1.0, 0.0)
        # damage grows with |δt|, χ on the closed form
        chi, dmg, prev = 1.0, 0.0, 0.0
        for dt in np.linspace(1.001 * t_on, 0.999 * t_star, 60):
            chi, dmg = damage_update(dn, dt, chi, DN0, DT0, ALPHA, chi_star)
            assert 0.0 < dmg < 1.0 and dmg > prev
            prev = dmg
            assert dt == pytest.approx(threshold(dn, chi), rel=1e-12)
        # breaks with enough |δt|
        chi, dmg = damage_update(dn, 1.001 * t_star, chi, DN0, DT0, ALPHA, chi_star)
        assert dmg == 1.0 and chi == chi_star
        assert breakage_mode(dn, 1.001 * t_star, chi_star, DN0, DT0, ALPHA) == 1
    assert np.all(np.diff(thresholds) > 0.0)      # more compression, more shear needed


def test_pure_compression_never_damages():
    for dn in [-1e-3, -1.0, -1e6]:
        assert damage_update(dn * DN0, 0.0, 1.0, DN0, DT0, ALPHA, 2.0) == (1.0, 0.0)


# --------------------------------------------------------------------------- pure opening

def test_pure_opening_chi_exact():
    chi_star = 10.0
    chi = 1.0
    for dn in np.linspace(0.0, 9.9, 397) * DN0:
        chi, d = damage_update(dn, 0.0, chi, DN0, DT0, ALPHA, chi_star)
        if dn / DN0 > 1.0:
            assert chi == dn / DN0
            assert d == (dn / DN0 - 1.0) / (chi_star - 1.0)
        else:
            assert chi == 1.0 and d == 0.0
    assert breakage_mode(10.5 * DN0, 0.0, chi_star, DN0, DT0, ALPHA) == 0
    assert damage_update(10.5 * DN0, 0.0, chi, DN0, DT0, ALPHA, chi_star) == (chi_star, 1.0)


# --------------------------------------------------------------------------- peak force

@pytest.mark.parametrize("chi_star", [1.0, 1.5, 2.0, 3.0, 5.0, 10.0])
def test_peak_force_on_proportional_path(chi_star):
    # Along δ(t) = t·e the surface point scales with χ (G_D(tδ, χ) depends on t/χ), so
    # while damaging t = χ·t1 and F = (1 − D)·K·t = K·t1·χ(χ* − χ)/(χ* − 1): the peak is
    # at χ = 1 if χ* <= 2, at χ = χ*/2 with χ*²/(4(χ* − 1)) times K·t1 if χ* > 2.
    K = 1e7
    e = np.array([0.3, 1.0]) / math.hypot(0.3, 1.0)
    t1 = t_surface(*e)
    ts = np.linspace(0.0, 1.2 * chi_star * t1, 30001)
    chi, fmax, broke = 1.0, 0.0, False
    for t in ts:
        chi, d = damage_update(t * e[0], t * e[1], chi, DN0, DT0, ALPHA, chi_star)
        fmax = max(fmax, (1.0 - d) * K * t)
        broke = broke or d == 1.0
    assert broke
    f1 = K * t1
    expected = f1 if chi_star <= 2.0 else f1 * chi_star ** 2 / (4.0 * (chi_star - 1.0))
    assert fmax == pytest.approx(expected, rel=1e-3)


# --------------------------------------------------------------------------- root solve

def test_root_matches_brentq_oracle():
    rng = np.random.default_rng(7)
    for _ in range(300):
        alpha = float(rng.choice([1.0, 1.5, 2.0, 4.0, 10.0, 60.0]))
        a = rng.uniform(-20.0, 5.0)
        b = rng.uniform(0.0, 5.0)
        chi, d = damage_update(a, b, 1.0, 1.0, 1.0, alpha, 1e300)
        if g_eq2(a, b, 1.0, 1.0, alpha) > 0.0:
            chi_ref = chi_root(a, b, 1.0, 1.0, alpha)
            assert chi == pytest.approx(chi_ref, rel=1e-12)
            assert abs(criterion(a, b, chi, 1.0, 1.0, alpha)) <= 1e-10
        else:
            assert chi == 1.0 and d == 0.0


def test_callable_from_njit_kernel():
    @njit
    def many(n):
        chi = 1.0
        total = 0.0
        for k in range(n):
            chi, d = damage_update(1e-9 * k, 3e-9 * k, chi, DN0, DT0, ALPHA, 4.0)
            total += d + breakage_mode(1e-9 * k, 2e-9 * k, chi, DN0, DT0, ALPHA)
            total += criterion(1e-9 * k, 0.0, chi, DN0, DT0, ALPHA)
        return chi, total

    chi, total = many(1000)
    assert math.isfinite(total) and chi > 1.0


# --------------------------------------------------------------------------- breakage mode

def test_breakage_mode_compares_the_two_terms():
    rng = np.random.default_rng(3)
    for _ in range(200):
        dn, dt = rng.uniform(-1.0, 3.0) * DN0, rng.uniform(0.0, 3.0) * DT0
        chi = rng.uniform(1.0, 3.0)
        expected = 0 if dn / (chi * DN0) >= (dt / (chi * DT0)) ** ALPHA else 1
        assert breakage_mode(dn, dt, chi, DN0, DT0, ALPHA) == expected


# --------------------------------------------------------------------------- parameters

@pytest.mark.parametrize("name,value", [("alpha", 0.5), ("chi_star", 0.9),
                                        ("delta_n0", -1e-6), ("delta_t0", -1e-6)])
def test_bond_params_validation(name, value):
    with pytest.raises(ValueError, match=name):
        BondParams(**{name: value})


# --------------------------------------------------------------------------- edge cases

def test_huge_chi_star():
    chi_star = 1e6
    chi = 1.0
    for s in np.geomspace(0.5, 9e5, 200):
        chi, d = damage_update(0.0, s * DT0, chi, DN0, DT0, ALPHA, chi_star)
        assert math.isfinite(chi) and math.isfinite(d)
        if s > 1.0:
            assert chi == pytest.approx(s, rel=1e-14)
            assert d == pytest.approx((s - 1.0) / (chi_star - 1.0), rel=1e-12)
    chi, d = damage_update(3e5 * DN0, 1e6 * DT0, chi, DN0, DT0, ALPHA, chi_star)
    assert (chi, d) == (chi_star, 1.0)


@pytest.mark.parametrize("delta0", [1e-15, 1.0, 1e6])
def test_tiny_and_huge_intercepts_scale_out(delta0):
    # only ratios δ/δ0 enter: the same dimensionless path gives the same χ and D
    chi_star = 3.0
    rng = np.random.default_rng(11)
    path = np.cumsum(rng.normal(scale=0.1, size=(200, 2)) + 0.01, axis=0)
    ref = run_path(path, chi_star, dn0=1.0, dt0=1.0)
    got = run_path(path * delta0, chi_star, dn0=delta0, dt0=delta0)
    np.testing.assert_allclose(got[0], ref[0], rtol=1e-12)
    np.testing.assert_allclose(got[1], ref[1], rtol=1e-12, atol=1e-15)
    # a micron displacement with a femtometre intercept: no overflow or NaN
    chi, d = damage_update(1e-6, 1e-6, 1.0, 1e-15, 1e-15, ALPHA, 1e12)
    assert math.isfinite(chi) and 0.0 < d < 1.0
    assert abs(criterion(1e-6, 1e-6, chi, 1e-15, 1e-15, ALPHA)) <= 1e-10


def test_overflowing_pow_far_from_root():
    # (b·u)**α overflows at χ_old = 1 (1e9**40); the root ~1e9 is still found
    chi, d = damage_update(1e-7, 1e-6, 1.0, 1e-15, 1e-15, 40.0, 1e12)
    assert math.isfinite(chi) and math.isfinite(d)
    assert chi == pytest.approx(chi_root(1e-7, 1e-6, 1e-15, 1e-15, 40.0), rel=1e-12)


def test_alpha_one_linear_criterion():
    chi_star = 4.0
    for a, b in [(0.7, 0.8), (-1.0, 3.0), (2.0, 0.5), (0.0, 1.7)]:
        chi, d = damage_update(a * DN0, b * DT0, 1.0, DN0, DT0, 1.0, chi_star)
        assert chi == pytest.approx(a + b, rel=1e-14)
        assert d == pytest.approx((a + b - 1.0) / (chi_star - 1.0), rel=1e-13)
    assert damage_update(0.3 * DN0, 0.6 * DT0, 1.0, DN0, DT0, 1.0, chi_star) == (1.0, 0.0)


def test_large_alpha():
    for alpha in [20.0, 200.0]:
        chi, d = damage_update(0.5 * DN0, 1.3 * DT0, 1.0, DN0, DT0, alpha, 1e3)
        assert chi == pytest.approx(chi_root(0.5, 1.3, 1.0, 1.0, alpha), rel=1e-12)
        assert abs(criterion(0.5 * DN0, 1.3 * DT0, chi, DN0, DT0, alpha)) <= 1e-10


def test_nan_is_not_hidden():
    chi, d = damage_update(math.nan, 0.0, 1.0, DN0, DT0, ALPHA, 2.0)
    assert math.isnan(chi) and math.isnan(d)

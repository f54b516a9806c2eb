"""The iterative condensed tangent (rev.krylov, ``condensed_tangent(solver="iterative")``,
``RevParams.tangent_solver``) against the direct multifrontal one, itself held to the
replaced SuperLU implementation in test_tangent_fast.py.

The oracles: dense ``numpy.linalg.solve`` for the Krylov solver on small block systems;
the block D-ILU is the exact LU on a tree-shaped particle graph numbered leaves first (no
fill to drop), so there it solves in one application; its diagonal blocks against the
incomplete elimination formed densely; Eisenstat's form of the preconditioned operator
against the product it replaces; on REV states the direct tangent, to a distance that
follows the tolerance; the fallback to the direct path gives its bits.
"""
import numpy as np
import pytest

import rev
import rev.tangent as tangent
from rev import krylov
from rev import lanes
from rev.point import RevParams, form_tangent, respond
from rev.blocks import particle_graph as _particle_graph
from rev.tangent import TangentOptions, condensed_tangent

PLANE = (0, 1, 5)


def condensed(a, *, damaging=None, sliding=None, coulomb_coupling=False, **options):
    """rev.tangent.condensed_tangent with its TangentOptions as keywords; the Coulomb
    coupling off unless asked (the symmetric sliding branch these oracles hold)."""
    return condensed_tangent(a, TangentOptions(coulomb_coupling=coulomb_coupling, **options),
                             damaging=damaging, sliding=sliding)


def block_system(n, pairs, seed, asym=0.1):
    """A random block system on the particle graph ``pairs`` (a < b): a diagonally
    dominant SPD part plus a non-symmetric perturbation, in rev.tangent's blocks."""
    rng = np.random.default_rng(seed)
    pair_a = np.array([p[0] for p in pairs], np.int64)
    pair_b = np.array([p[1] for p in pairs], np.int64)
    k_ab = rng.standard_normal((len(pairs), 6, 6))
    k_ba = k_ab.transpose(0, 2, 1) + asym * rng.standard_normal((len(pairs), 6, 6))
    diag = np.zeros((n, 6, 6))
    for p in range(n):
        g = rng.standard_normal((6, 6))
        diag[p] = g @ g.T + 6 * (1 + np.sum(pair_a == p) + np.sum(pair_b == p)) * np.eye(6)
    return diag, k_ab, k_ba, pair_a, pair_b


def dense(diag, k_ab, k_ba, pair_a, pair_b):
    n = diag.shape[0]
    K = np.zeros((6 * n, 6 * n))
    for p in range(n):
        K[6 * p:6 * p + 6, 6 * p:6 * p + 6] = diag[p]
    for q, (a, b) in enumerate(zip(pair_a, pair_b)):
        K[6 * a:6 * a + 6, 6 * b:6 * b + 6] = k_ab[q]
        K[6 * b:6 * b + 6, 6 * a:6 * a + 6] = k_ba[q]
    return K


def test_matvec_and_gmres_against_dense_solve():
    n = 12
    rng = np.random.default_rng(3)
    pairs = sorted({tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(30)})
    sysm = block_system(n, pairs, seed=1)
    K = dense(*sysm)
    B = rng.standard_normal((3, n, 6))
    R = krylov.matvec(B, *sysm)
    assert np.allclose(R.reshape(3, -1), (K @ B.reshape(3, -1).T).T, rtol=1e-12, atol=1e-12)
    graph = _particle_graph(sysm[3], sysm[4], n)
    X, its, ok = krylov.gmres(*sysm, *graph, B, 1e-10, 200)
    assert ok and 1 <= its < 6 * n
    exact = np.linalg.solve(K, B.reshape(3, -1).T).T
    assert np.abs(X.reshape(3, -1) - exact).max() <= 1e-8 * np.abs(exact).max()
    loose, its_loose, ok = krylov.gmres(*sysm, *graph, B, 1e-2, 200)
    assert ok and its_loose < its
    err = np.linalg.norm((K @ loose.reshape(3, -1).T).T - B.reshape(3, -1), axis=1)
    assert np.all(err <= 1e-2 * np.linalg.norm(B.reshape(3, -1), axis=1))
    assert np.abs(loose.reshape(3, -1) - exact).max() > 1e-8 * np.abs(exact).max()


def test_columns_not_a_multiple_of_three_and_a_zero_column():
    n = 10
    pairs = [(i, i + 1) for i in range(n - 1)] + [(0, 5), (2, 8), (3, 9)]
    sysm = block_system(n, pairs, seed=4)
    K = dense(*sysm)
    graph = _particle_graph(sysm[3], sysm[4], n)
    B = np.random.default_rng(5).standard_normal((2, n, 6))
    B[1] = 0.0
    X, _, ok = krylov.gmres(*sysm, *graph, B, 1e-10, 200)
    assert ok and X.shape == (2, n, 6)
    assert np.all(X[1] == 0.0)
    exact = np.linalg.solve(K, B[0].ravel())
    assert np.abs(X[0].ravel() - exact).max() <= 1e-8 * np.abs(exact).max()


def _precondition(F, Dinv, graph, V):
    """M⁻¹V = (D̃ + U)⁻¹(I + L̂)⁻¹V."""
    Y = np.zeros_like(V)
    Z = np.zeros_like(V)
    krylov._forward(F, graph[0], graph[1], V, Y)
    krylov._backward(F, Dinv, graph[0], graph[1], Y, Z)
    return Z


def test_dilu_is_exact_on_a_tree():
    """No fill on a tree whose every particle has at most one higher-numbered neighbour
    (its parent): eliminated in the particles' order, the D-ILU is the LU and one
    application solves."""
    n = 9
    pairs = [(0, 4), (1, 4), (2, 5), (3, 5), (4, 6), (5, 6), (6, 8), (7, 8)]
    sysm = block_system(n, pairs, seed=7, asym=0.3)
    K = dense(*sysm)
    graph = _particle_graph(sysm[3], sysm[4], n)
    F, _, Dinv, _ = krylov.dilu(sysm[0], sysm[1], sysm[2], *graph)
    V = np.random.default_rng(8).standard_normal((3, n, 6))
    Z = _precondition(F, Dinv, graph, V)
    exact = np.linalg.solve(K, V.reshape(3, -1).T).T
    assert np.abs(Z.reshape(3, -1) - exact).max() <= 1e-10 * np.abs(exact).max()
    # a cycle makes it inexact: the same test could fail
    cyc = pairs + [(4, 5), (5, 8)]
    sysc = block_system(n, cyc, seed=7, asym=0.3)
    gc = _particle_graph(sysc[3], sysc[4], n)
    Fc, _, Dc, _ = krylov.dilu(sysc[0], sysc[1], sysc[2], *gc)
    Zc = _precondition(Fc, Dc, gc, V)
    exact_c = np.linalg.solve(dense(*sysc), V.reshape(3, -1).T).T
    assert np.abs(Zc.reshape(3, -1) - exact_c).max() > 1e-6 * np.abs(exact_c).max()


def test_dilu_diagonal_blocks_are_the_incomplete_elimination():
    """D̃_i = K_ii − Σ_{k<i, k~i} K_ik D̃_k⁻¹ K_ki, formed densely on a graph with cycles,
    and the lower factor's blocks L̂_ik = K_ik D̃_k⁻¹."""
    n = 12
    rng = np.random.default_rng(5)
    pairs = sorted({(int(min(a, b)), int(max(a, b)))
                    for a, b in rng.integers(0, n, (30, 2)) if a != b})
    sysm = block_system(n, pairs, seed=6, asym=0.3)
    K = dense(*sysm)
    blk = lambda i, j: K[6 * i:6 * i + 6, 6 * j:6 * j + 6]
    graph = _particle_graph(sysm[3], sysm[4], n)
    F, Dt, Dinv, Er = krylov.dilu(sysm[0], sysm[1], sysm[2], *graph)
    ref = []
    for i in range(n):
        W = blk(i, i).copy()
        for k in range(i):
            if np.any(blk(i, k)):
                W -= blk(i, k) @ np.linalg.inv(ref[k]) @ blk(k, i)
        ref.append(W)
    ref = np.array(ref)
    assert np.abs(Dt - ref).max() <= 1e-12 * np.abs(ref).max()
    assert np.abs(Er - (sysm[0] - 2 * ref)).max() <= 1e-12 * np.abs(ref).max()
    ptr, nbr = graph[0], graph[1]
    for i in range(n):
        for e in range(ptr[i], ptr[i + 1]):
            j = nbr[e]
            want = blk(i, j) @ np.linalg.inv(ref[j]) if j < i else blk(i, j)
            assert np.abs(F[e] - want).max() <= 1e-10 * np.abs(want).max()


def _lattice(n, lower, seed):
    """Blocks on a chain with second neighbours (cycles), lower blocks of size ``lower``."""
    rng = np.random.default_rng(seed)
    pa = np.concatenate([np.arange(n - 1), np.arange(n - 2)])
    pb = np.concatenate([np.arange(1, n), np.arange(2, n)])
    o = np.lexsort((pb, pa))
    pa, pb = pa[o].astype(np.int64), pb[o].astype(np.int64)
    diag = np.array([np.eye(6) + 0.1 * rng.standard_normal((6, 6)) for _ in range(n)])
    return (diag, 0.2 * rng.standard_normal((pa.size, 6, 6)),
            lower * rng.standard_normal((pa.size, 6, 6)), pa, pb)


def test_a_cycle_short_of_the_true_tolerance_is_followed_by_another():
    """Where the preconditioner amplifies the right-hand side (here ~5×), the split
    residual's target can be met while the true residual is not: the first cycle alone
    leaves it above tol, gmres goes on and meets it."""
    n, tol = 40, 1e-4
    sysm = _lattice(n, 0.2, seed=2)
    graph = _particle_graph(sysm[3], sysm[4], n)
    B = np.random.default_rng(12).standard_normal((3, n, 6))
    F, Dt, Dinv, Er = krylov.dilu(sysm[0], sysm[1], sysm[2], *graph)
    Rh = np.zeros_like(B)
    krylov._forward(F, graph[0], graph[1], B, Rh)
    bn = np.linalg.norm(B.reshape(3, -1), axis=1)
    target = krylov.SPLIT_MARGIN * tol * np.linalg.norm(Rh.reshape(3, -1), axis=1)
    X1 = np.zeros_like(B)
    krylov._cycle(F, Dt, Dinv, Er, graph[0], graph[1], Rh.reshape(3, -1).copy(), target,
                  np.ones(3, bool), X1, 200)
    first = np.linalg.norm((B - krylov.matvec(X1, *sysm)).reshape(3, -1), axis=1) / bn
    assert first.max() > tol                  # the case this test is about
    X, its, ok = krylov.gmres(*sysm, *graph, B, tol, 200)
    true = np.linalg.norm((B - krylov.matvec(X, *sysm)).reshape(3, -1), axis=1) / bn
    assert ok and true.max() <= tol


def test_block_gmres_takes_no_more_iterations_than_any_column_alone():
    """The block Krylov space after k iterations holds each column's own Krylov space, so
    each column's minimal residual is no larger than single-column GMRES gives it: the
    block meets every column's target in at most the iterations of the slowest column
    solved alone (the same split-residual targets), and on a system with cycles in
    fewer. Each answer against the dense solve."""
    n, tol = 60, 1e-8
    sysm = _lattice(n, 0.2, seed=2)         # well conditioned: every column converges alone
    K = dense(*sysm)
    graph = _particle_graph(sysm[3], sysm[4], n)
    B = np.random.default_rng(13).standard_normal((3, n, 6))
    X, its, ok = krylov.gmres(*sysm, *graph, B, tol, 200)
    alone = []
    for c in range(3):
        Xc, its_c, ok_c = krylov.gmres(*sysm, *graph, B[c:c + 1], tol, 200)
        assert ok_c
        alone.append(its_c)
        exact = np.linalg.solve(K, B[c].ravel())
        assert np.abs(Xc[0].ravel() - exact).max() <= 1e-6 * np.abs(exact).max()
        assert np.abs(X[c].ravel() - exact).max() <= 1e-6 * np.abs(exact).max()
    assert ok and its < max(alone)


def test_gram_schmidt_kernels_are_modified_gram_schmidt():
    """The fused step (lanes.subtract_dot3: subtract one basis vector, then the
    products with the next, in one pass) swept over a basis gives modified Gram–Schmidt's
    coefficients and result — each product taken with the vector already reduced by the
    basis vectors before it — against a sequential reference. The basis is orthonormal
    only to 1e-4, so classical Gram–Schmidt (every product with the original vector)
    differs from modified by far more than the tolerance; dot and dot3 are dot products
    summed in four interleaved partial sums, bit for bit the same order written out in
    Python (the order is the code's, not the compiler's)."""
    rng = np.random.default_rng(21)
    n, nb = 1003, 17                       # not a multiple of any vector width
    Q = np.linalg.qr(rng.standard_normal((n, nb)))[0].T
    Q = np.ascontiguousarray(Q + 1e-4 * rng.standard_normal(Q.shape) / np.sqrt(n))
    W0 = rng.standard_normal((3, n))
    W = W0.copy()
    h = np.empty((nb, 3))
    h[0] = lanes.dot3(W[0], W[1], W[2], Q[0])
    for r in range(1, nb):
        h[r] = lanes.subtract_dot3(W[0], W[1], W[2], *h[r - 1], Q[r - 1], Q[r])
    W -= np.outer(h[-1], Q[-1])
    ref_W = W0.copy()
    ref_h = np.empty((nb, 3))
    for r in range(nb):                    # modified Gram–Schmidt, one vector at a time
        ref_h[r] = ref_W @ Q[r]
        ref_W -= np.outer(ref_h[r], Q[r])
    classical = W0 - (W0 @ Q.T) @ Q
    tol = 1e-12 * np.abs(W0).max() * np.sqrt(n)
    assert np.abs(h - ref_h).max() <= tol
    assert np.abs(W - ref_W).max() <= tol
    assert np.abs(classical - ref_W).max() > 1e3 * tol     # the oracle tells them apart
    assert abs(lanes.dot(W0[0], W0[1]) - W0[0] @ W0[1]) <= 1e-13 * n

    def four_lanes(w, v):  # element t into partial sum t mod 4, then (s0 + s1) + (s2 + s3)
        s = [0.0, 0.0, 0.0, 0.0]
        m = len(v) - len(v) % 4
        for t in range(m):
            s[t % 4] += float(w[t]) * float(v[t])
        for t in range(m, len(v)):
            s[0] += float(w[t]) * float(v[t])
        return (s[0] + s[1]) + (s[2] + s[3])
    for k in (1003, 8, 3):
        a, b = W0[0][:k], W0[1][:k]
        assert lanes.dot(a, b) == four_lanes(a, b)
        assert lanes.dot3(W0[0][:k], W0[1][:k], W0[2][:k], Q[0][:k]) == tuple(
            four_lanes(W0[i][:k], Q[0][:k]) for i in range(3))


def test_dependent_right_hand_sides_are_solved():
    """Two equal columns: the second lies in the span of the first when a cycle starts;
    it sits that cycle out and is solved in the next (not reported as a failure)."""
    n = 20
    sysm = _lattice(n, 0.2, seed=6)
    K = dense(*sysm)
    graph = _particle_graph(sysm[3], sysm[4], n)
    rng = np.random.default_rng(14)
    B = rng.standard_normal((3, n, 6))
    B[1] = B[0]
    X, its, ok = krylov.gmres(*sysm, *graph, B, 1e-10, 200)
    assert ok
    exact = np.linalg.solve(K, B.reshape(3, -1).T).T
    assert np.abs(X.reshape(3, -1) - exact).max() <= 1e-8 * np.abs(exact).max()


def test_an_overflowing_preconditioner_is_reported_not_looped_on():
    """Tiny diagonal blocks and large lower ones: (I + L̂)⁻¹ overflows the right-hand
    side; gmres says 'not converged' (the caller takes the direct path) instead of
    starting cycles with no Krylov space."""
    n = 200
    rng = np.random.default_rng(0)
    pa = np.arange(n - 1, dtype=np.int64)
    pb = pa + 1
    diag = np.array([1e-3 * np.eye(6) for _ in range(n)])
    k_ab = np.zeros((n - 1, 6, 6))
    k_ba = rng.standard_normal((n - 1, 6, 6))
    graph = _particle_graph(pa, pb, n)
    X, its, ok = krylov.gmres(diag, k_ab, k_ba, pa, pb, *graph,
                              rng.standard_normal((3, n, 6)), 1e-4, 200)
    assert not ok and its < 200


def test_eisenstat_form_is_the_split_preconditioned_product():
    """Â·V without a product by K_uu equals (I + L̂)⁻¹ K_uu (D̃ + U)⁻¹ V formed the long
    way, on a non-symmetric system with cycles (where D-ILU is inexact)."""
    n = 12
    rng = np.random.default_rng(3)
    pairs = sorted({(int(min(a, b)), int(max(a, b)))
                    for a, b in rng.integers(0, n, (30, 2)) if a != b})
    sysm = block_system(n, pairs, seed=4, asym=0.3)
    graph = _particle_graph(sysm[3], sysm[4], n)
    F, Dt, Dinv, Er = krylov.dilu(sysm[0], sysm[1], sysm[2], *graph)
    V = rng.standard_normal((3, n, 6))
    T = np.zeros_like(V)
    krylov._backward(F, Dinv, graph[0], graph[1], V, T)
    KT = krylov.matvec(T, *sysm)
    long_way = np.zeros_like(V)
    krylov._forward(F, graph[0], graph[1], KT, long_way)
    out = np.zeros_like(V)
    krylov._eisenstat(F, Dt, Dinv, Er, graph[0], graph[1], V, np.zeros_like(V),
                      np.zeros_like(V), out)
    assert np.abs(out - long_way).max() <= 1e-11 * np.abs(long_way).max()
    # and the factors are D-ILU's: K = (I + L̂)D̃ + (D − 2D̃) + (D̃ + U) holds by
    # construction only if D̃ is what dilu says; a wrong Dt breaks the identity
    out_bad = np.zeros_like(V)
    krylov._eisenstat(F, 1.01 * Dt, Dinv, Er, graph[0], graph[1], V, np.zeros_like(V),
                      np.zeros_like(V), out_bad)
    assert np.abs(out_bad - long_way).max() > 1e-4 * np.abs(long_way).max()


def test_singular_preconditioner_is_reported():
    n = 4
    pairs = [(0, 1), (1, 2), (2, 3)]
    sysm = list(block_system(n, pairs, seed=2))
    sysm[0][0] = 0.0        # the first diagonal block zero: D-ILU has no pivot there
    graph = _particle_graph(sysm[3], sysm[4], n)
    X, its, ok = krylov.gmres(*sysm, *graph, np.ones((3, n, 6)), 1e-6, 50)
    assert not ok and its == 0


def distance(C, ref, cols=PLANE):
    blk = np.ix_(cols, cols)
    return np.abs(C[blk] - ref[blk]).max() / np.abs(ref[blk]).max()


def shear(gamma):
    E = np.zeros((3, 3))
    E[0, 1] = E[1, 0] = 0.5 * gamma
    return E


@pytest.fixture(scope="module")
def damaging_state(bonded_rev):
    """(committed, response) of a γ = 1 % shear that damages bonds and slides contacts."""
    r = respond(bonded_rev, shear(1e-2), RevParams(particles=150, chi_star=2.0))
    assert r.status == rev.RevStatus.OK
    assert (r.trial.bond_chi > bonded_rev.bond_chi).sum() >= 5
    return bonded_rev, r


@pytest.mark.parametrize("kw", [dict(include_sliding=False, include_damage=False), dict()],
                         ids=["secant", "consistent"])
def test_iterative_tangent_follows_the_tolerance(bonded_rev, frictional_rev, kw):
    for a in (bonded_rev, frictional_rev):
        ref = condensed(a, **kw)
        errs = []
        for tol in (1e-2, 1e-4, 1e-8):
            C = condensed(a, solver="iterative", tol=tol, columns=PLANE, **kw)
            others = [c for c in range(6) if c not in PLANE]
            assert np.all(C[:, others] == 0.0)
            err = np.abs(C[:, PLANE] - ref[:, PLANE]).max() / np.abs(ref[:, PLANE]).max()
            errs.append(err)
            assert err <= max(tol, 1e-10), (tol, err)
        assert errs[2] < errs[0]


def test_iterative_tangent_on_a_damaging_state(damaging_state):
    committed, r = damaging_state
    damaging = r.trial.bond_chi > committed.bond_chi
    kw = dict(damaging=damaging, cone_band=0.1, coulomb_coupling=True)
    ref = condensed(r.trial, **kw)
    C = condensed(r.trial, solver="iterative", tol=1e-4, columns=None, **kw)
    assert np.abs(C - ref).max() <= 1e-4 * np.abs(ref).max()      # all six columns
    assert np.abs(ref - ref.T).max() > 1e-6 * np.abs(ref).max()   # non-symmetric K


def test_no_convergence_falls_back_to_the_direct_bits(damaging_state, monkeypatch):
    committed, r = damaging_state
    ref = condensed(r.trial)
    monkeypatch.setattr(tangent, "ITERATIVE_MAX_IT", 1)
    C = condensed(r.trial, solver="iterative", tol=1e-8, columns=PLANE)
    assert np.array_equal(C, ref)


def test_unknown_solver_is_refused(bonded_rev):
    with pytest.raises(ValueError, match="solver"):
        condensed(bonded_rev, solver="cholesky")


def test_rev_call_with_the_iterative_solver(damaging_state):
    """Same response (the solver touches only the tangent), the plane tangent within the
    tolerance, the same bits on a repeat."""
    committed, r = damaging_state
    p = RevParams(particles=150, chi_star=2.0, tangent_solver="iterative")
    r2 = respond(committed, shear(1e-2), p, columns=PLANE)
    assert r2.status == rev.RevStatus.OK
    assert np.array_equal(r2.stress, r.stress)
    assert np.array_equal(r2.trial.pos, r.trial.pos)
    assert distance(r2.tangent, r.tangent) <= 1e-4
    again = form_tangent(committed, r2.trial, shear(1e-2), r2.stress, p,
                         pressure=pressure_of_committed(committed), columns=PLANE)[0]
    assert np.array_equal(again, r2.tangent)


def pressure_of_committed(a):
    from rev.point import pressure_of
    return pressure_of(a)


@pytest.mark.parametrize("key, value, valid", [
    ("tangent_solver", "cholesky", "one of"), ("tangent_tol", 0.0, r"\[1e-12, 0.1\]"),
    ("tangent_tol", 0.5, r"\[1e-12, 0.1\]"), ("tangent_tol", float("nan"), "1e-12")])
def test_bad_solver_settings_are_refused_by_name(key, value, valid):
    with pytest.raises(ValueError, match=f"{key}.*{valid}"):
        RevParams(**{key: value})


def test_the_refined_branch_check_compares_the_asked_block_for_both_solvers(bonded_rev):
    """Both solvers: the principal block of the asked columns (the only part the
    iterative one fills), the whole 6×6 where all six are asked — compared with the same
    part of the affine tangent (issue 35: the direct solver checked the whole 6×6 and took
    another branch than the iterative one where the two tests disagree)."""
    from rev.point import VOIGT_ALL, _norm
    c6 = np.arange(36.0).reshape(6, 6)
    # the block depends on the asked columns only (no solver argument to depend on)
    assert _norm(c6, PLANE) == np.linalg.norm(c6[np.ix_(PLANE, PLANE)])
    assert _norm(c6, VOIGT_ALL) == np.linalg.norm(c6)
    assert _norm(c6, (5, 4, 3, 2, 1, 0)) == np.linalg.norm(c6)
    assert _norm(c6, PLANE) < _norm(c6, VOIGT_ALL)


@pytest.mark.parametrize("solver", ["direct", "iterative"])
@pytest.mark.parametrize("norm_columns", [None, PLANE])
def test_tangent_and_affine_norm_from_one_pass_are_the_two_calls(damaging_state, solver,
                                                                 norm_columns):
    """The refined branch's check takes C and the affine norm from one geometry pass: the
    same bits as condensed_tangent and affine_norm called apart, on a damaging, sliding
    state with the refined branch's settings."""
    from rev.tangent import affine_norm, condensed_tangent_and_affine_norm
    committed, r = damaging_state
    a = r.trial
    damaging = a.bond_chi > committed.bond_chi
    kw = dict(damaging=damaging, sliding=a.sliding.astype(bool), cone_band=0.1,
              coulomb_coupling=True, solver=solver, columns=PLANE)
    masks = {"damaging": kw.pop("damaging"), "sliding": kw.pop("sliding")}
    options = TangentOptions(**kw)
    c6, anorm = condensed_tangent_and_affine_norm(a, options, norm_columns=norm_columns,
                                                  **masks)
    assert np.array_equal(c6, condensed_tangent(a, options, **masks))
    assert anorm == affine_norm(a, columns=norm_columns)


def test_tangent_and_affine_norm_refuses_unknown_keywords(bonded_rev):
    from rev.tangent import condensed_tangent_and_affine_norm
    with pytest.raises(TypeError, match="unexpected keyword"):
        condensed_tangent_and_affine_norm(bonded_rev, colums=PLANE)
    with pytest.raises(TypeError, match="unexpected keyword"):
        TangentOptions(colums=PLANE)
    with pytest.raises(TypeError, match="TangentOptions or None"):
        condensed_tangent_and_affine_norm(bonded_rev, {"columns": PLANE})


def test_no_affine_network_to_check_against_fails_the_tangent(damaging_state, monkeypatch):
    """A finite refined C with nothing to bound it (no contact, no bond with a secant
    stiffness: affine_norm would raise) fails the tangent, as the separate calls did;
    a non-finite one still falls back to the standard branch without the check."""
    import rev.point as point
    committed, r = damaging_state
    params = RevParams(particles=150, chi_star=2.0)
    assert params.sliding_band > 0                       # the refined branch is on
    out = {}
    monkeypatch.setattr(tangent, "condensed_tangent_and_affine_norm",
                        lambda *a, **k: (out["c6"], None))
    out["c6"] = np.eye(6)
    _, _, status = point._tangent(committed, r.trial, None, r.stress, params, 1e6, PLANE)
    assert status == rev.RevStatus.TANGENT_FAILED
    out["c6"] = np.full((6, 6), np.nan)
    c6, _, status = point._tangent(committed, r.trial, None, r.stress, params, 1e6, PLANE)
    assert status == rev.RevStatus.OK and np.all(np.isfinite(c6))

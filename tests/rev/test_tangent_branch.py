"""Issue 35: the refined sliding branch's check picks the same branch for the direct and
the iterative solver, and the branch it picks follows the REV's response.

The check (rev.point._tangent) bounds the refined condensed tangent by the affine one and
takes the standard branch where it is stiffer. The direct solver compared the whole 6×6,
the iterative one the plane block it fills, so on states where the two tests disagree the
two solvers returned different branches (bench.rev_call's ``tan err`` 0.35 at 1000
spheres, 0.18–0.90 on the states below). The states are calls of bench.rev_call's path
(bench/tangent_oracle.py rebuilds them; bench/log/tangent_fd_2026-12-24.md). Oracles:
the condensed tangent of each branch from K = Σ Bᵀ k B assembled densely in numpy from
the interaction list (its own B) and numpy.linalg.solve, the check applied to it (with
the affine tangent from the same dense assembly), and forward finite differences of the
REV call.
"""
from dataclasses import replace

import numpy as np
import pytest

from bench.tangent_oracle import BRANCHES, PLANE, dense_system, fd_columns, masks, state_at
from rev import tangent as T
from rev.point import form_tangent

PLANE_ROWS = (0, 1, 5)

#: (particles, pool seed, inertial number, call): the full-6×6 test fails where the
#: plane-block one passes (direct took the standard branch, iterative the refined one,
#: 84 % apart), and the reverse (direct refined, iterative standard, 90 % apart)
STATES = [(100, 4, 1e-3, 15), (300, 4, 2e-3, 9)]


@pytest.fixture(scope="module", params=STATES, ids=lambda s: f"N{s[0]}-seed{s[1]}-call{s[3]}")
def state(request):
    return state_at(*request.param)


def dense_plane(trial, options, m):
    """(C6 by dense solve, affine plane-block norm) from the dense assembly."""
    K, live, vol = dense_system(trial, options, **m)
    N = live.shape[0]
    u = np.flatnonzero(live.ravel())
    e = np.arange(6 * N, 6 * N + 6)
    Kuu = K[np.ix_(u, u)]
    Kuu[np.diag_indices_from(Kuu)] += 1e-12 * np.abs(np.diagonal(Kuu))
    X = np.linalg.solve(Kuu, K[np.ix_(u, e)])
    return (K[np.ix_(e, e)] - K[np.ix_(e, u)] @ X) / vol


def rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_both_solvers_take_the_branch_the_plane_block_check_picks(state):
    committed, r, strain, p, params = state
    trial = r.trial
    m = masks(committed, trial)
    K_aff, _, vol = dense_system(trial, None, **m)
    n = 6 * trial.n_particles
    affine_plane = np.linalg.norm(K_aff[n:, n:][PLANE]) / vol
    refined = dense_plane(trial, T.TangentOptions(**BRANCHES["refined"]), m)
    standard = dense_plane(trial, T.TangentOptions(**BRANCHES["standard"]), m)
    expected = refined if np.linalg.norm(refined[PLANE]) <= affine_plane else standard
    other = standard if expected is refined else refined
    assert rel(other[PLANE], expected[PLANE]) > 0.1          # the branches differ here
    tangents = {}
    for solver in ("direct", "iterative"):
        c6 = form_tangent(committed, trial, strain, r.stress,
                          replace(params, tangent_solver=solver), pressure=p,
                          columns=PLANE_ROWS)[0]
        tangents[solver] = c6[PLANE]
        assert rel(c6[PLANE], expected[PLANE]) <= 1e-3, solver
    assert rel(tangents["iterative"], tangents["direct"]) <= 1e-3


def test_the_direct_plane_tangent_follows_the_rev_response():
    """On the state where the whole-6×6 test let the refined branch through, the direct
    tangent (the default solver, the plane columns FE² asks for) against forward finite
    differences of the REV call: 0.31–0.42 (h = 2e-6 … 1e-5) with the standard branch
    the check now picks, 1.5–1.6 with the refined one it kept."""
    committed, r, strain, p, params = state_at(*STATES[1])
    assert params.tangent_solver == "iterative"
    direct = replace(params, tangent_solver="direct")
    c6 = form_tangent(committed, r.trial, strain, r.stress, direct, pressure=p,
                      columns=PLANE_ROWS)[0]
    fd = fd_columns(committed, strain, r.stress, direct, p, 5e-6)
    assert np.linalg.norm(c6[PLANE] - fd) / np.linalg.norm(fd) <= 0.6

"""The cell-list Verlet search against the O(N²) oracle, and the rebuild criterion."""
import numpy as np
import pytest

from rev.neighbors import brute_force_pairs, cell_list_pairs, cell_widths, needs_rebuild


def random_scene(seed, n, shear):
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.8, 1.2, n)
    length = (n * 4.0 / 3.0 * np.pi / 0.55) ** (1 / 3) * 1.0
    h = length * np.array([[1.0, shear, -0.4 * shear], [0.0, 1.0, 0.7 * shear], [0.0, 0.0, 1.0]])
    pos = rng.random((n, 3))
    return pos, radius, h


def as_set(pi, pj):
    return set(zip(pi.tolist(), pj.tolist()))


@pytest.mark.parametrize("seed,n,shear", [(0, 400, 0.0), (1, 1500, 0.6), (2, 1500, -0.9),
                                          (3, 60, 0.3)])
def test_cell_list_equals_brute_force_on_sheared_cells(seed, n, shear):
    pos, radius, h = random_scene(seed, n, shear)
    skin = 0.3
    assert cell_widths(h).min() >= 2 * (2 * radius.max() + skin)
    fast_i, fast_j = cell_list_pairs(pos, radius, h, skin)
    slow_i, slow_j = brute_force_pairs(pos, radius, h, skin)
    assert len(fast_i) > n  # dense enough to matter
    assert as_set(fast_i, fast_j) == as_set(slow_i, slow_j)
    # sorted by (i, j), as the history transfer requires
    keys = fast_i.astype(np.int64) * n + fast_j
    assert np.all(np.diff(keys) > 0)
    assert np.array_equal(fast_i, slow_i) and np.array_equal(fast_j, slow_j)


def test_list_stays_complete_until_rebuild_is_requested():
    """Move particles and shear the cell in small random increments: as long as
    needs_rebuild is False, every touching pair is in the list built at the start."""
    pos0, radius, h0 = random_scene(7, 800, 0.2)
    skin = 0.25
    rng = np.random.default_rng(8)
    for trial in range(5):
        pi, pj = cell_list_pairs(pos0, radius, h0, skin)
        listed = as_set(pi, pj)
        pos, h = pos0.copy(), h0.copy()
        steps = 0
        while True:
            pos = np.mod(pos + rng.normal(scale=2e-4, size=pos.shape), 1.0)
            h = h @ (np.eye(3) + rng.normal(scale=2e-4, size=(3, 3)))
            if needs_rebuild(pos, pos0, h, h0, radius, skin):
                break
            steps += 1
            ti, tj = brute_force_pairs(pos, radius, h, 0.0)
            assert as_set(ti, tj) <= listed
        assert steps > 5  # the criterion is not trivially always true
        pos0, h0 = pos, h

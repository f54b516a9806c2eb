"""cases.path_stiffness: the tangent's and the secant's stiffness along a step."""
import numpy as np
import pytest

from cases.path_stiffness import stiffnesses, summary


def test_path_stiffnesses_of_a_known_step():
    c = np.tile(np.diag([2.0, 3.0, 5.0]), (2, 1, 1))
    e0, e1 = np.zeros((2, 3)), np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    s0 = np.zeros((2, 3))
    s1 = np.array([[-4.0, 1.0, 0.0], [0.0, 6.0, 0.0]])  # point 0 softened, point 1 tangent
    steps = [({"step": 0, "axial_strain": 0.0, "top_reaction": 0.0}, e0, s0, c),
             ({"step": 1, "axial_strain": -1e-3, "top_reaction": -1.0}, e1, s1, None)]
    rows = stiffnesses(steps)
    assert [r["k_tangent"] for r in rows] == [2.0, 3.0]
    assert [r["k_secant"] for r in rows] == [-4.0, 3.0]
    (s,) = summary(rows)
    assert s["blind_share"] == 0.5 and s["median_k_secant"] == pytest.approx(-0.5)

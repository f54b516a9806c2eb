import numpy as np
import pytest

from fem import biaxial_mesh


def distort(mesh, amplitude=0.2, seed=0):
    """Move interior vertices randomly by ``amplitude`` × the local spacing (corners kept)."""
    rng = np.random.default_rng(seed)
    p = mesh.p.copy()
    x0, x1 = p[0].min(), p[0].max()
    y0, y1 = p[1].min(), p[1].max()
    interior = (p[0] > x0 + 1e-12) & (p[0] < x1 - 1e-12) & (p[1] > y0 + 1e-12) & (p[1] < y1 - 1e-12)
    h = min((x1 - x0) / np.sqrt(mesh.t.shape[1]), (y1 - y0) / np.sqrt(mesh.t.shape[1]))
    p[:, interior] += amplitude * h * rng.uniform(-1, 1, size=(2, interior.sum()))
    return type(mesh)(p, mesh.t).with_boundaries(
        {"bottom": lambda x: np.abs(x[1] - y0) < 1e-12, "top": lambda x: np.abs(x[1] - y1) < 1e-12,
         "left": lambda x: np.abs(x[0] - x0) < 1e-12, "right": lambda x: np.abs(x[0] - x1) < 1e-12})


@pytest.fixture
def distorted_mesh():
    def make(element, nx=4, ny=5, width=1.0, height=1.3):
        return distort(biaxial_mesh(width, height, nx, ny, element))
    return make



@pytest.fixture
def staircase():
    from staircase_cases import make_staircase
    return make_staircase

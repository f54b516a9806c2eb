"""The jittered triangle layout (fem.mesh): a valid mesh, reproducible from its seed, with no
common diagonal direction, that passes the elastic patch test of the biaxial specimen."""
import numpy as np
import pytest

from fem import ElasticParams, LinearElastic, LoadProgram, StepOptions, biaxial_problem, run_steps
from fem.mesh import JITTER, biaxial_mesh, edge_angle_spread

W, H, S3, E, NU = 0.05, 0.1, 20e6, 1.0e9, 0.25


def _areas(mesh):
    """|area| of every triangle (scikit-fem sorts each element's nodes, so the sign of the
    orientation is its, not the generator's)."""
    p, t = mesh.p, mesh.t
    a, b, c = p[:, t[0]], p[:, t[1]], p[:, t[2]]
    return 0.5 * np.abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


@pytest.mark.parametrize("nx,ny,seed", [(8, 16, 0), (5, 7, 3), (12, 16, 11)])
def test_jittered_mesh_is_valid_and_covers_the_rectangle(nx, ny, seed):
    mesh = biaxial_mesh(W, H, nx, ny, "T3", "jittered", seed)
    assert mesh.p.shape == (2, (nx + 1) * (ny + 1))
    assert mesh.t.shape == (3, 2 * nx * ny)
    area = _areas(mesh)
    assert area.min() > 0.05 * W * H / (2 * nx * ny)  # no flat triangle
    assert area.sum() == pytest.approx(W * H, rel=1e-12)  # no gap, no overlap
    x, y = mesh.p
    assert x.min() == 0.0 and x.max() == W and y.min() == 0.0 and y.max() == H
    # the boundary nodes stay on their sides, nx + 1 on top and bottom, ny + 1 on each side
    for name, count, coord, value in (("bottom", nx + 1, y, 0.0), ("top", nx + 1, y, H),
                                      ("left", ny + 1, x, 0.0), ("right", ny + 1, x, W)):
        nodes = np.unique(mesh.facets[:, mesh.boundaries[name]])
        assert nodes.size == count
        assert np.all(coord[nodes] == value)
    # the interior nodes moved, by at most JITTER of a cell
    ix = np.round(x / (W / nx))
    interior = (x > 0) & (x < W) & (y > 0) & (y < H)
    moved = np.abs(x / (W / nx) - ix)[interior]
    assert moved.max() <= JITTER + 1e-12 and moved.max() > 0.5 * JITTER


def test_jittered_mesh_is_reproducible_from_its_seed():
    a = biaxial_mesh(W, H, 6, 9, "T6", "jittered", 4)
    b = biaxial_mesh(W, H, 6, 9, "T6", "jittered", 4)
    c = biaxial_mesh(W, H, 6, 9, "T6", "jittered", 5)
    assert np.array_equal(a.p, b.p) and np.array_equal(a.t, b.t)
    assert not np.array_equal(a.p, c.p)


def test_jittered_mesh_has_no_common_diagonal():
    structured = edge_angle_spread(biaxial_mesh(W, H, 8, 16, "T3"))
    jittered = edge_angle_spread(biaxial_mesh(W, H, 8, 16, "T3", "jittered", 0))
    assert structured["diagonal_share"] == 1.0  # every cell split along the same diagonal
    assert structured["largest_bin_share"] > 0.3
    assert 0.35 < jittered["diagonal_share"] < 0.65  # both diagonal directions, evenly
    assert jittered["largest_bin_share"] < 0.5 * structured["largest_bin_share"]


@pytest.mark.parametrize("element", ["T3", "T6"])
def test_jittered_mesh_passes_the_elastic_patch_test(element):
    """Smooth platens: the homogeneous elastic answer on any mesh, so the jittered one must
    give the analytic reaction and uniform lateral strain (a wrong node, an inverted or a
    missing triangle breaks it)."""
    problem = biaxial_problem(biaxial_mesh(W, H, 5, 8, element, "jittered", 2), element, S3,
                              "smooth")
    material = LinearElastic(ElasticParams(E, NU), problem.n_points,
                             initial_stress=[-S3, -S3, 0.0])
    result = run_steps(problem, material, LoadProgram([-0.004]), StepOptions(2e-3, 1e-6))
    assert result.completed
    eps = result.steps[-1]["axial_strain"]
    assert result.steps[-1]["top_reaction"] == pytest.approx((-S3 + E / (1 - NU**2) * eps) * W,
                                                             rel=1e-10)
    right = problem.assembler.basis.get_dofs("right").all("u^1")
    np.testing.assert_allclose(result.u[right] / W, -NU / (1 - NU) * eps, rtol=1e-9)


def test_bad_layouts_are_refused_by_name():
    with pytest.raises(ValueError, match="layout = 'hex' is not one of"):
        biaxial_mesh(W, H, 2, 4, "T3", "hex")
    with pytest.raises(ValueError, match="needs a triangle element"):
        biaxial_mesh(W, H, 2, 4, "Q1", "jittered")
    with pytest.raises(ValueError, match="mesh_seed"):
        biaxial_mesh(W, H, 2, 4, "T3", "jittered", -1)


def test_case_keys_of_the_layout_are_checked():
    from coupling.case import build_options, resolve_case
    raw = {"name": "layout", "mesh": {"element": "Q1", "width": W, "height": H, "nx": 2,
                                      "ny": 4},
           "material": {"kind": "elastic"},
           "loading": {"confining_pressure": S3, "axial_strain": [-0.001]},
           "steps": {"initial_increment": 1e-3, "min_increment": 1e-5, "max_increment": 1e-3}}
    case = resolve_case(raw)
    assert case["mesh"]["layout"] == "structured" and case["mesh"]["mesh_seed"] == 0
    for mesh, message in (({"layout": "foo"}, "'mesh.layout' = 'foo' is not one of"),
                          ({"layout": "jittered"}, "'mesh.layout' = 'jittered' needs a triangle"),
                          ({"element": "T3", "layout": "jittered", "mesh_seed": 1.5},
                           "mesh_seed")):
        bad = {**raw, "mesh": {**raw["mesh"], **mesh}}
        with pytest.raises(ValueError, match=message):
            build_options(resolve_case(bad))

"""The equilibrium of YADE's committed states by fe2dem's measure (bench/yade_femxdem).

For each step K saved by run_yade2d.py (``result/gauss/state_K.npz``: the Gauss-point
stresses, Gauss-point and nodal coordinates, the displacement of YADE's committed state)
this forms the nodal out-of-balance force ``R = ∫Bᵀσ dΩ − f_ext`` with fe2dem's assembly
(:class:`fem.assembly.Assembler`) on YADE's mesh (Q2 elements, 2×2 Gauss points, the
nodes where YADE's updated-Lagrangian domain has them at the end of the step; also on the
undeformed mesh), YADE's boundary conditions (smooth platens, bottom centre pinned, σ3
on the sides as a pressure) and reports what fe2dem reports for its own states
(fem.state.evaluate_state): ``residual_norm`` ‖R_f‖ [N/m], ``relative_residual`` ‖R_f‖ ÷
the reference norm, ``stress_residual`` [Pa] (:meth:`fem.problem.Problem.stress_residual`),
the top reaction Σ R over the top platen's vertical DOFs [N/m], and the stress residual
relative to the mean axial stress |reaction| / width.

    .venv/bin/python -m bench.yade_femxdem.residual RUNDIR [--csv FILE]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import skfem
from skfem.quadrature import get_quadrature

from fem.assembly import Assembler
from fem.problem import Problem, pressure_force

WIDTH, HEIGHT = 0.05, 0.1


def _nearest(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """For each row of ``a`` (n, 2) the index of the nearest row of ``b`` and the largest
    such distance [m] (a check that the two point sets are the same)."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    idx = np.argmin(d, axis=1)
    if np.unique(idx).size != idx.size:
        raise RuntimeError("point sets do not match one to one")
    return idx, float(d[np.arange(len(a)), idx].max())


class YadeMesh:
    """YADE's ``Rectangle(order=2, integrationOrder=2)`` in scikit-fem with fe2dem's
    Assembler: finley's Rec8, 8-node serendipity elements (``ElementQuadS2``, 37 nodes on
    2×4), their geometry the serendipity map of the 8 nodes (a 9-node mesh whose centres
    are that map's value: it reproduces the map exactly; YADE's Gauss points on the
    deformed mesh are where it puts them, to 1e-16 m), 2×2 Gauss points; YADE's nodes
    matched to the DOFs by their undeformed coordinates."""

    def __init__(self, nx: int, ny: int, node_x0: np.ndarray):
        tol = 1e-9
        m1 = skfem.MeshQuad.init_tensor(np.linspace(0, WIDTH, nx + 1), np.linspace(0, HEIGHT, ny + 1))
        self.mesh1 = m1
        self.boundaries = m1.with_boundaries({
            "bottom": lambda x: np.abs(x[1]) < tol, "top": lambda x: np.abs(x[1] - HEIGHT) < tol,
            "left": lambda x: np.abs(x[0]) < tol, "right": lambda x: np.abs(x[0] - WIDTH) < tol}).boundaries
        self.mesh2 = skfem.MeshQuad2.from_mesh(m1)
        self.quadrature = get_quadrature(skfem.ElementQuadS2.refdom, 3)  # 2x2 Gauss
        self.n_nodes = m1.p.shape[1] + m1.facets.shape[1]  # vertices, then mid-sides
        self.yade_node, err = _nearest(self.mesh2.doflocs.T[:self.n_nodes], node_x0)
        if err > 1e-9 or len(node_x0) != self.n_nodes:
            raise RuntimeError(f"YADE's nodes are not those of a {nx}x{ny} Rec8 mesh ({err:g} m)")

    def problem(self, node_x: np.ndarray, sigma3: float, deformed: bool = True) -> Problem:
        """fe2dem's Problem on YADE's mesh (nodes at ``node_x`` if ``deformed``) with
        YADE's boundary conditions; the prescribed values do not enter a residual."""
        m1, nv = self.mesh1, self.mesh1.p.shape[1]
        x = self.mesh2.doflocs.copy()
        if deformed:
            x[:, :self.n_nodes] = node_x[self.yade_node].T
            mids = nv + m1.t2f  # (4, nel) mid-side nodes of each element
            x[:, self.n_nodes:] = -0.25 * x[:, m1.t].sum(axis=1) + 0.5 * x[:, mids].sum(axis=1)
        mesh = skfem.MeshQuad2(x, m1.t, _boundaries=self.boundaries)
        basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementQuadS2()),
                            quadrature=self.quadrature)
        bottom, top = basis.get_dofs("bottom"), basis.get_dofs("top")
        p0 = m1.p
        centre = np.argmin((p0[0] - 0.5 * WIDTH) ** 2 + p0[1] ** 2)
        if abs(p0[0, centre] - 0.5 * WIDTH) > 1e-12:
            raise RuntimeError("the bottom centre is not a vertex: use an even nx")
        fixed = np.concatenate([bottom.all("u^2"), [basis.nodal_dofs[0, centre]]])
        top_y = top.all("u^2")
        dofs = np.concatenate([fixed, top_y])
        f_ext = pressure_force(basis, mesh, ("left", "right"), sigma3)
        return Problem(Assembler(basis), dofs, np.zeros(dofs.size), f_ext, top_y)


def measure(problem: Problem, gauss_x: np.ndarray, stress: np.ndarray) -> dict:
    """fe2dem's residual figures of YADE's Gauss-point ``stress`` (ngp, 2, 2) [Pa] at
    ``gauss_x`` (ngp, 2) on ``problem`` (as fem.state.evaluate_state forms them)."""
    from fem.mesh import gauss_point_coordinates

    order, err = _nearest(gauss_point_coordinates(problem.assembler.basis), gauss_x)
    s = stress[order]
    voigt = np.stack([s[:, 0, 0], s[:, 1, 1], 0.5 * (s[:, 0, 1] + s[:, 1, 0])], axis=1)
    f_int = problem.assembler.internal_force(voigt)
    r = f_int - problem.external_force
    r_norm = float(np.linalg.norm(r[problem.free_dofs]))
    ref = float(np.sqrt(np.sum(problem.external_force[problem.free_dofs] ** 2)
                        + np.sum(r[problem.dirichlet_dofs] ** 2)))
    reaction = problem.reaction(f_int)
    s_res = problem.stress_residual(r)
    return {"residual_norm": r_norm, "relative_residual": r_norm / ref,
            "stress_residual": s_res, "top_reaction": reaction,
            "stress_residual_over_axial": s_res / (abs(reaction) / WIDTH),
            "gauss_match_m": err}


def run(folder: Path) -> list[dict]:
    res = Path(folder) / "result"
    info = json.loads((res / "run.json").read_text())
    surf = np.loadtxt(res / "biaxial_surf.dat", comments="#", ndmin=2)
    steps = sorted(int(p.stem.split("_")[1]) for p in (res / "gauss").glob("state_*.npz"))
    first = np.load(res / "gauss" / "state_0.npz")
    mesh = YadeMesh(info["nx"], info["ny"], first["node_x"])
    rows = []
    for k in steps:
        d = np.load(res / "gauss" / f"state_{k}.npz")
        row = {"step": k, "axial_strain": k * info["vel"] / HEIGHT,
               "yade_force_top": float(surf[k, 1]), "step_wall": float(surf[k, 3])}
        row.update(measure(mesh.problem(d["node_x"], info["confining"]), d["gauss_x"], d["stress"]))
        row.update({"undeformed_" + key: value for key, value in _undeformed(mesh, d, info).items()})
        rows.append(row)
    return rows


def _undeformed(mesh: YadeMesh, d, info) -> dict:
    """The same stresses on the undeformed mesh (small-strain, as fe2dem's own problem):
    Gauss points matched through the deformed mesh's order."""
    from fem.mesh import gauss_point_coordinates

    deformed = mesh.problem(d["node_x"], info["confining"], True)
    order, _ = _nearest(gauss_point_coordinates(deformed.assembler.basis), d["gauss_x"])
    flat = mesh.problem(d["node_x"], info["confining"], False)
    x0 = gauss_point_coordinates(flat.assembler.basis)
    gauss_x0 = np.empty_like(x0)
    gauss_x0[order] = x0  # YADE's Gauss point order[g] sits at x0[g] undeformed
    return measure(flat, gauss_x0, d["stress"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder")
    ap.add_argument("--csv")
    args = ap.parse_args(argv)
    rows = run(Path(args.folder))
    keys = list(rows[0])
    lines = [",".join(keys)] + [",".join(f"{r[k]:.6g}" for k in keys) for r in rows]
    if args.csv:
        Path(args.csv).write_text("\n".join(lines) + "\n")
    print(f"{'step':>4} {'strain':>8} {'R_top':>10} {'YADE top':>10} {'|R_f|':>9} {'rel':>9} "
          f"{'stress':>9} {'/axial':>9} {'flat':>9}")
    for r in rows:
        print(f"{r['step']:4d} {r['axial_strain']:8.4f} {r['top_reaction']:10.1f} "
              f"{r['yade_force_top']:10.1f} {r['residual_norm']:9.3g} {r['relative_residual']:9.3g} "
              f"{r['stress_residual']:9.3g} {r['stress_residual_over_axial']:9.3g} "
              f"{r['undeformed_stress_residual']:9.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

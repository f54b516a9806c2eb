"""XDMF (v3) + HDF5 time series of the macro fields, readable by ParaView and meshio.

Point data: ``displacement`` (n_vertices, 3) [m] (z = 0; vertex DOFs only for quadratic
elements). Cell data, averaged over each element's Gauss points (volume-weighted):
``stress`` [Pa], the symmetric 3D stress tensor as XDMF ``Tensor6`` (nel, 6), components
in XDMF's order (σxx, σxy, σxz, σyy, σyz, σzz) (:data:`TENSOR6_ORDER`: a reader of XDMF
gets a symmetric tensor, not a vector with a meaningless magnitude; not checked here in
ParaView itself), σxz = σyz = 0 (plane strain) and
σzz the material's ``sigma_zz`` diagnostic (NaN for a material that reports none); and
every material diagnostic, each a scalar named as the material names it (an REV's:
``sigma_zz`` [Pa], ``mean_damage`` [-], ``broken_fraction`` [-], ``coordination`` [-],
``unbalanced`` [-], ``inertial_number`` [-], ``dem_steps`` [count], ``rev_seconds`` and
``tangent_seconds`` [s], ``n_sliding`` [count]: :data:`rev.point.DIAGNOSTICS`). The XML is
rewritten and the HDF5 file flushed after every step, so whatever was written before a stop
stays readable. (Written here rather than with ``meshio.xdmf.TimeSeriesWriter``, which puts
the .h5 file in the current directory and writes the XML only on exit.)

Restart: ``XdmfSeries(path, problem, resume_steps=n)`` reopens an existing series, drops
every step ≥ n (written after the checkpoint by a run that was killed) and appends from
step n; each step group keeps its XML fragment as the attribute ``xdmf`` for this. HDF5 is
not crash-safe: if a kill during an HDF5 write left ``fields.h5`` unreadable, it is moved
aside to ``fields.h5.corrupt`` and a new file continues from step n (a warning says so;
the CSV records and the checkpointed state are not affected).
"""
from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

__all__ = ["XdmfSeries", "TENSOR6_ORDER", "stress_tensor6"]

#: the components of ``stress`` in fields.h5, in XDMF's ``Tensor6`` order
TENSOR6_ORDER = ("xx", "xy", "xz", "yy", "yz", "zz")

_TOPOLOGY = {3: "Triangle", 4: "Quadrilateral"}


def _data_item(h5_name: str, path: str, array: np.ndarray) -> str:
    kind = "Int" if np.issubdtype(array.dtype, np.integer) else "Float"
    dims = " ".join(str(s) for s in array.shape)
    return (f'<DataItem DataType="{kind}" Dimensions="{dims}" Format="HDF" '
            f'Precision="{array.dtype.itemsize}">{h5_name}:{path}</DataItem>')


def _attribute_type(array: np.ndarray, name: str = "") -> str:
    if array.ndim == 1:
        return "Scalar"
    if name == "stress":
        return "Tensor6"
    return "Vector" if array.shape[1] == 3 else "Matrix"


def stress_tensor6(voigt: np.ndarray, sigma_zz=None) -> np.ndarray:
    """(n, 6) in :data:`TENSOR6_ORDER` of in-plane Voigt stresses (n, 3) (σxx, σyy, σxy)
    and σzz (n,) (NaN where None); σxz = σyz = 0."""
    voigt = np.asarray(voigt, dtype=float)
    out = np.zeros((voigt.shape[0], 6))
    out[:, 0], out[:, 1], out[:, 3] = voigt[:, 0], voigt[:, 2], voigt[:, 1]
    out[:, 5] = np.nan if sigma_zz is None else np.asarray(sigma_zz, dtype=float)
    return out


class XdmfSeries:
    """Time series writer; ``write(time, u, stress, diagnostics)`` per step, then ``close()``.

    Also a step observer: ``on_step(record, state)`` writes ``state`` at ``record["time"]``.
    """

    def __init__(self, path, problem, resume_steps: int | None = None):
        self.path = Path(path)
        self.h5_path = self.path.with_suffix(".h5")
        self.problem = problem
        basis = problem.assembler.basis
        mesh = basis.mesh
        self._vertex_dofs = basis.nodal_dofs[:2]  # (2, n_vertices)
        points = np.zeros((mesh.p.shape[1], 3))
        points[:, :2] = mesh.p.T
        cells = np.ascontiguousarray(mesh.t.T.astype(np.int64))
        self._steps_xml: list[str] = []
        self.n_written = 0
        self._h5 = None
        if resume_steps is not None:
            self._reopen(int(resume_steps), points, cells)
        if self._h5 is None:
            self._h5 = h5py.File(self.h5_path, "w")
            self._h5["/mesh/points"] = points
            self._h5["/mesh/cells"] = cells
            self.n_written = int(resume_steps or 0)
        h5_name = os.path.basename(self.h5_path)
        self._h5_name = h5_name
        self._mesh_xml = (
            f'<Grid Name="mesh" GridType="Uniform">'
            f'<Geometry GeometryType="XYZ">{_data_item(h5_name, "/mesh/points", points)}</Geometry>'
            f'<Topology TopologyType="{_TOPOLOGY[cells.shape[1]]}" '
            f'NumberOfElements="{cells.shape[0]}">{_data_item(h5_name, "/mesh/cells", cells)}'
            f'</Topology></Grid>'
        )
        self._flush()

    def _reopen(self, n: int, points, cells) -> None:
        import sys
        try:
            h5 = h5py.File(self.h5_path, "a")
        except OSError as exc:
            if self.h5_path.exists():
                os.replace(self.h5_path, self.h5_path.with_name(self.h5_path.name + ".corrupt"))
            print(f"fe2dem: warning: {self.h5_path} is unreadable ({exc}); moved to "
                  f"{self.h5_path.name}.corrupt, fields continue from step {n} in a new file",
                  file=sys.stderr, flush=True)
            return
        try:
            if not (np.array_equal(h5["/mesh/points"][()], points)
                    and np.array_equal(h5["/mesh/cells"][()], cells)):
                raise ValueError(f"{self.h5_path}: the mesh differs from the run's")
            xml = []
            for k in range(n):
                group = h5.get(f"step{k}")
                if group is None or "xdmf" not in group.attrs:
                    raise ValueError(f"{self.h5_path}: step {k} missing, cannot resume")
                xml.append(str(group.attrs["xdmf"]))
            for name in list(h5.keys()):
                if name.startswith("step") and name[4:].isdigit() and int(name[4:]) >= n:
                    del h5[name]
        except BaseException:
            h5.close()
            raise
        self._h5, self._steps_xml, self.n_written = h5, xml, n

    def write(self, time: float, u: np.ndarray, stress: np.ndarray, diagnostics: dict) -> None:
        k = self.n_written
        asm = self.problem.assembler
        disp = np.zeros((self._vertex_dofs.shape[1], 3))
        disp[:, :2] = np.asarray(u)[self._vertex_dofs].T
        zz = diagnostics.get("sigma_zz")
        tensor = stress_tensor6(asm.element_average(stress),
                                None if zz is None else asm.element_average(zz))
        fields = [("displacement", "Node", disp), ("stress", "Cell", tensor)]
        for name, values in sorted(diagnostics.items()):
            fields.append((name, "Cell", asm.element_average(values)))
        parts = ['<Grid><xi:include xpointer="xpointer(//Grid[@Name=&quot;mesh&quot;]/*'
                 '[self::Topology or self::Geometry])"/>', f'<Time Value="{float(time)!r}"/>']
        for name, center, data in fields:
            path = f"/step{k}/{name}"
            self._h5[path] = data
            kind = _attribute_type(data, name)
            parts.append(f'<Attribute Name="{name}" AttributeType="{kind}" '
                         f'Center="{center}">{_data_item(self._h5_name, path, data)}</Attribute>')
        parts.append("</Grid>")
        self._h5[f"/step{k}"].attrs["xdmf"] = "".join(parts)
        self._steps_xml.append("".join(parts))
        self.n_written += 1
        self._flush()

    def on_step(self, record: dict, state) -> None:
        self.write(record["time"], state.u, state.stress, state.diagnostics)

    def _flush(self) -> None:
        self._h5.flush()
        xml = ('<?xml version="1.0"?>\n<Xdmf Version="3.0" '
               'xmlns:xi="http://www.w3.org/2001/XInclude"><Domain>' + self._mesh_xml +
               '<Grid Name="TimeSeries" GridType="Collection" CollectionType="Temporal">' +
               "".join(self._steps_xml) + "</Grid></Domain></Xdmf>\n")
        tmp = self.path.with_suffix(".xdmf.tmp")
        tmp.write_text(xml)
        os.replace(tmp, self.path)

    def close(self) -> None:
        if self._h5 is not None and self._h5.id.valid:
            self._h5.close()

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()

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

A full disk or a file-size limit (``ulimit -f``): before each step the room it needs (its
arrays twice over and :data:`STEP_MARGIN`, on the device and under the limit) is checked,
and a step that would not fit stops the run with one OSError naming the file before it is
touched. Should a write fail anyway, the file is abandoned (closed without HDF5's reports
of the writes it could not finish: no "Exception ignored" traceback) and the same OSError
is raised; the steps written before stay readable (HDF5 writes a new step past the end of
the file; what a failed write leaves is that step's group, unreadable).

Restart: ``XdmfSeries(path, problem, resume_steps=n)`` continues an existing series from
step n; each step group keeps its XML fragment as the attribute ``xdmf`` for this. The old
file is read first, never written: when it holds exactly steps 0..n-1 readable and
further steps that are readable (written after the checkpoint by a run that was killed),
those are dropped in place and the series appends; anything else — a step before n that
cannot be read (a failed write, a kill inside HDF5), another object — and the steps
before n that can be read are copied into a new file that replaces it by a rename (a
warning names the steps lost). HDF5 is not crash-safe: if ``fields.h5`` cannot be opened
at all, it is moved aside to ``fields.h5.corrupt`` and a new file continues from step n (a
warning says so; the CSV records and the checkpointed state are not affected).
"""
from __future__ import annotations

import contextlib
import errno
import gc
import os
import re
import sys
from pathlib import Path

import h5py
import numpy as np

__all__ = ["XdmfSeries", "TENSOR6_ORDER", "stress_tensor6"]

#: the components of ``stress`` in fields.h5, in XDMF's ``Tensor6`` order
TENSOR6_ORDER = ("xx", "xy", "xz", "yy", "yz", "zz")

_TOPOLOGY = {3: "Triangle", 4: "Quadrilateral"}

#: room [bytes] a step's write needs besides twice its arrays: HDF5's object headers, the
#: growth of the root group's B-tree and heap (a few KiB at these sizes), and the XML
STEP_MARGIN = 16 * 1024


def _room_error(paths_needs) -> OSError | None:
    """OSError (EFBIG, ENOSPC) if one of ``(path, bytes)`` cannot grow by its bytes under
    the file-size limit, or all of them together exceed the free space of their device;
    None where they fit."""
    import resource

    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    for path, need in paths_needs:
        size = path.stat().st_size if path.exists() else 0
        if soft != resource.RLIM_INFINITY and size + need > soft:
            return OSError(errno.EFBIG, f"{soft} bytes a file; {path.name} holds {size}, "
                                        f"its next write needs about {need} more")
    total = sum(need for _, need in paths_needs)
    st = os.statvfs(paths_needs[0][0].parent)
    free = st.f_bavail * st.f_frsize
    if free < total:
        return OSError(errno.ENOSPC, f"{free} bytes free, the next write needs about "
                                     f"{total}")
    return None


def _hdf5_errno(exc: BaseException) -> int | None:
    """The errno in an h5py error's message (HDF5 reports a failed write() as
    '... errno = 28, error message = ...'), or the OSError's own."""
    found = re.search(r"errno = (\d+)", str(exc))
    if found:
        return int(found.group(1))
    return exc.errno if isinstance(exc, OSError) and exc.errno else None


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


_NO_TEARDOWN = []


def _no_teardown() -> None:
    """After HDF5 failed to close a file (a write failed inside its flush: its metadata
    cache is left in a state where no flush succeeds, "slist already enabled"), the
    library's own teardown at the interpreter's exit retries and crashes (SIGSEGV). An
    exit handler, run before it, ends the process with os._exit(1) — the exit code of the
    error fe2dem reports for the failed write — once stdout and stderr are flushed. Only a
    process whose HDF5 is in that state gets it."""
    if _NO_TEARDOWN:
        return
    import atexit

    def leave():
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(1)
    _NO_TEARDOWN.append(leave)
    atexit.register(leave)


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
            self._check_room(self.h5_path, points.nbytes + cells.nbytes)
            with self._writing():
                self._h5 = h5py.File(self.h5_path, "w")
                self._h5["/mesh/points"] = points
                self._h5["/mesh/cells"] = cells
                self._h5.flush()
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
        self._write_xml()

    # --- a full disk, a file-size limit ----------------------------------------------------

    def _failure(self, why: str, code: int | None) -> OSError:
        """The one error of a write of the fields that cannot be done (``why``): it names
        the file and what to do."""
        if code == errno.EFBIG:
            what = "the file-size limit (ulimit -f) is reached"
            then = "raise the limit"
        elif code == errno.ENOSPC:
            what = "the device is full"
            then = "free space"
        else:
            what, then = "the write failed", "fix the cause"
        folder = self.path.parent
        return OSError(code or errno.EIO,
                       f"cannot write the fields of step {self.n_written} into {self.h5_path}: "
                       f"{what} ({why}); the run stopped, its records and checkpoint are "
                       f"kept: {then}, then fe2dem run --resume {folder} continues")

    def _check_room(self, path: Path, array_bytes: int, xml_bytes: int = 0) -> None:
        """OSError (:meth:`_failure`) before anything is written if the next write does
        not fit: ``array_bytes`` twice over and :data:`STEP_MARGIN` into ``path``, and
        the XML file rewritten (``xml_bytes``) beside it."""
        needs = [(path, 2 * array_bytes + STEP_MARGIN)]
        if xml_bytes:
            needs.append((self.path.with_suffix(".xdmf.tmp"), xml_bytes))
        exc = _room_error(needs)
        if exc is not None:
            raise self._failure(exc.strerror, exc.errno)

    @contextlib.contextmanager
    def _writing(self):
        """Run an HDF5 write. Its failure — an error raised, or one that h5py could only
        report from an object's deallocation (a traceback printed through
        ``sys.excepthook``, then "Exception ignored in ...__dealloc__") — abandons the
        file (:meth:`_abandon`), whatever HDF5 reports of the writes it could not finish
        kept quiet, and raises one OSError (:meth:`_failure`)."""
        reported = []
        previous, previous_print = sys.unraisablehook, sys.excepthook

        def hook(unraisable):
            if "h5py" in str(unraisable.object) or "h5py" in repr(unraisable.object):
                reported.append(unraisable.exc_value)
            else:
                previous(unraisable)

        def printed(kind, value, tb):  # Cython prints a __dealloc__'s error through this
            import traceback
            if any("h5py" in frame.filename for frame in traceback.extract_tb(tb)):
                reported.append(value)
            else:
                previous_print(kind, value, tb)
        sys.unraisablehook, sys.excepthook = hook, printed
        try:
            try:
                yield
            except (OSError, RuntimeError, KeyError) as exc:  # h5py's kinds of HDF5 errors
                reported.insert(0, exc)
            if reported:
                why = str(reported[0]).splitlines()[0].strip()
                code = _hdf5_errno(reported[0])
                self._abandon()  # its objects closed first, then the errors (and the
                reported.clear()  # frames that hold them) go, while this hook keeps quiet
                gc.collect()
                raise self._failure(why, code) from None
        finally:
            sys.unraisablehook, sys.excepthook = previous, previous_print

    def _abandon(self) -> None:
        """Close the HDF5 file after a failed write; nothing more reaches the file (the
        steps written before stay readable). HDF5 would retry the writes it could not do
        at the close, fail again and keep the file open, then crash at the interpreter's
        exit (SIGSEGV) retrying once more: its descriptor is pointed at /dev/null first,
        where those writes succeed and go nowhere, and the close completes."""
        h5, self._h5 = self._h5, None
        if h5 is None or not h5.id.valid:
            return
        with contextlib.suppress(OSError, RuntimeError, ValueError, TypeError):
            fd = h5.id.get_vfd_handle()
            null = os.open(os.devnull, os.O_WRONLY | os.O_CLOEXEC)
            try:
                os.dup2(null, fd, inheritable=False)
            finally:
                os.close(null)
        try:
            h5.close()
        except (OSError, RuntimeError):  # HDF5 is left unable to close it: see _no_teardown
            _no_teardown()


    def _reopen(self, n: int, points, cells) -> None:
        """Continue the series from step ``n`` (the module's docstring: the old file is
        read, never written; dropped in place, or rebuilt by a copy and a rename)."""
        old = None
        try:
            old = h5py.File(self.h5_path, "r")
            old_points, old_cells = old["/mesh/points"][()], old["/mesh/cells"][()]
        except (OSError, KeyError, RuntimeError) as exc:
            if old is not None:
                with contextlib.suppress(OSError, RuntimeError):
                    old.close()
            if self.h5_path.exists():
                os.replace(self.h5_path, self.h5_path.with_name(self.h5_path.name + ".corrupt"))
            print(f"fe2dem: warning: {self.h5_path} is unreadable ({exc}); moved to "
                  f"{self.h5_path.name}.corrupt, fields continue from step {n} in a new file",
                  file=sys.stderr, flush=True)
            return
        with old:
            if not (np.array_equal(old_points, points) and np.array_equal(old_cells, cells)):
                raise ValueError(f"{self.h5_path}: the mesh differs from the run's")
            fragments = [self._readable_step(old, f"step{k}") for k in range(n)]
            later, other = [], []  # readable steps past n; anything else
            for name in self._names(old):
                k = int(name[4:]) if name.startswith("step") and name[4:].isdigit() else None
                if name == "mesh" or (k is not None and k < n):
                    continue
                readable = k is not None and self._readable_step(old, name) is not None
                (later if readable else other).append(name)
        lost = [k for k, x in enumerate(fragments) if x is None]
        if lost or other:  # the steps past n are not copied either
            self._rebuild([k for k, x in enumerate(fragments) if x is not None], points, cells)
            later = []
            print(f"fe2dem: warning: {self.h5_path}: the fields of step(s) "
                  f"{', '.join(map(str, lost))} could not be read (a write that failed, or "
                  f"a kill inside it) and are left out of the series; the records of every "
                  f"step are in steps.csv" if lost else
                  f"fe2dem: warning: {self.h5_path}: rebuilt without "
                  f"{', '.join(other)} (left by a write that failed)",
                  file=sys.stderr, flush=True)
        with self._writing():
            self._h5 = h5py.File(self.h5_path, "a")
            for name in later:  # readable steps past the checkpoint: dropped in place
                del self._h5[name]
            self._h5.flush()
        self._steps_xml, self.n_written = [x for x in fragments if x is not None], n

    @staticmethod
    def _names(h5) -> list[str]:
        try:
            return list(h5.keys())
        except (OSError, RuntimeError, KeyError):
            return ["<the root group's links>"]

    @staticmethod
    def _readable_step(h5, name: str) -> str | None:
        """The XML fragment of step group ``name`` if it and every dataset in it can be
        read, else None."""
        try:
            group = h5[name]
            fragment = str(group.attrs["xdmf"])
            for key in group:
                group[key][()]
            return fragment
        except (OSError, RuntimeError, KeyError, ValueError, TypeError):
            return None

    def _rebuild(self, kept: list[int], points, cells) -> None:
        """A new ``fields.h5`` of the mesh and the steps ``kept`` copied from the old
        one, which it replaces by a rename (the old one untouched until then)."""
        tmp = self.h5_path.with_name(self.h5_path.name + ".rebuild")
        size = self.h5_path.stat().st_size
        self._check_room(tmp, size // 2)
        try:
            with self._writing():
                self._h5 = h5py.File(tmp, "w")
                self._h5["/mesh/points"] = points
                self._h5["/mesh/cells"] = cells
                with h5py.File(self.h5_path, "r") as old:
                    for k in kept:
                        old.copy(old[f"step{k}"], self._h5, name=f"step{k}")
                self._h5.close()
            self._h5 = None
            os.replace(tmp, self.h5_path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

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
            kind = _attribute_type(data, name)
            parts.append(f'<Attribute Name="{name}" AttributeType="{kind}" '
                         f'Center="{center}">{_data_item(self._h5_name, path, data)}</Attribute>')
        parts.append("</Grid>")
        fragment = "".join(parts)
        if self._h5 is None:
            raise self._failure("an earlier write of this file failed", errno.EIO)
        self._check_room(self.h5_path, sum(np.asarray(d).nbytes for _, _, d in fields),
                         len(self._xml(self._steps_xml + [fragment])))
        with self._writing():
            for name, _, data in fields:
                self._h5[f"/step{k}/{name}"] = data
            self._h5[f"/step{k}"].attrs["xdmf"] = fragment
            self._h5.flush()
        self._steps_xml.append(fragment)
        self.n_written += 1
        self._write_xml()

    def on_step(self, record: dict, state) -> None:
        self.write(record["time"], state.u, state.stress, state.diagnostics)

    def _xml(self, steps: list[str]) -> str:
        return ('<?xml version="1.0"?>\n<Xdmf Version="3.0" '
                'xmlns:xi="http://www.w3.org/2001/XInclude"><Domain>' + self._mesh_xml +
                '<Grid Name="TimeSeries" GridType="Collection" CollectionType="Temporal">' +
                "".join(steps) + "</Grid></Domain></Xdmf>\n")

    def _write_xml(self) -> None:
        """Rewrite the XML (a complete file replaced by a rename; a write that fails
        leaves the previous one and is the one OSError of :meth:`_failure`)."""
        tmp = self.path.with_suffix(".xdmf.tmp")
        try:
            tmp.write_text(self._xml(self._steps_xml))
            os.replace(tmp, self.path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise self._failure(f"{self.path}: {exc.strerror or exc}", exc.errno) from exc

    def close(self) -> None:
        if self._h5 is not None and self._h5.id.valid:
            with self._writing():
                self._h5.close()
        self._h5 = None

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()

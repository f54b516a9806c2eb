"""A run folder's records, read by column: what the figures and the comparison draw.

A run folder (what ``fe2dem run`` writes) holds ``case.toml``, ``steps.csv``,
``attempts.csv`` and ``newton.csv``; :func:`read_run` reads them into a :class:`Run`,
only the columns the figures draw (:data:`COLUMNS`, by column: :class:`Records`, parsed by
``np.loadtxt`` where the file allows it). A file of the folder is opened only when it is a
regular file (a FIFO or a device is named, never opened). :func:`case_parameters`: the
key parameters of a case in one line (the figures' titles, :mod:`coupling.figures`).
"""
from __future__ import annotations

import csv
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Records", "read_records", "COLUMNS", "Run", "read_run", "STEP_COLUMNS",
           "case_parameters"]


def _open_record(path: Path, missing_ok: bool = True):
    """A text file object of the record file ``path`` (a regular file, or a link to one),
    None if it is absent and ``missing_ok``. Never blocks: a FIFO, a device or a folder in
    its place is a ValueError naming it (checked before it is opened, which is
    non-blocking, and again on the open file)."""
    import os
    import stat

    from coupling.files import file_kind as kind_of
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if missing_ok and not os.path.lexists(path):
            return None
        raise ValueError(f"{path} is missing (or a broken link)") from None
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
    why = f"{path} is {kind_of(st.st_mode)}, not a regular file (a run folder's files are " \
          f"regular files: put the run's own back, or leave that folder out)"
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(why)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ValueError(f"{path}: {exc.strerror or exc}") from None
    now = os.fstat(fd)
    if not stat.S_ISREG(now.st_mode):
        os.close(fd)
        raise ValueError(why)
    return open(fd, newline="", encoding="utf-8")


def _number(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return text


#: the columns the figures read from each record file: (numbers, words); no other column
#: is parsed (:func:`read_records`)
COLUMNS = {
    "steps": (("step", "axial_strain", "top_reaction", "iterations", "cuts",
               "relative_residual", "stress_residual"), ("reason",)),
    "attempts": (("step", "attempt", "iterations"), ("committed",)),
    "newton": (("step", "attempt", "relative_residual"), ()),
}


class Records:
    """The rows of one record file, held by column (the columns of :data:`COLUMNS` that
    the file has). ``numbers(name)``: a float array, NaN where a cell is not a number
    (``is_number(name)`` says where); ``words(name)``: each cell's text. As a sequence,
    the rows as dicts ``{column: float, or the cell's text where it is not a number (None
    where a short row lacks it)}``, as ``csv.DictReader`` and a float() of each cell would
    give them; a slice, or ``where(mask)``, is Records again."""

    def __init__(self, order=(), columns=None, n: int = 0):
        self.order = tuple(order)  # the columns held, in the file's order
        # name -> (float array or None for a column of words, object array of the cells
        # or None where every cell is a number)
        self._columns = columns or {}
        self._n = int(n)

    def __len__(self) -> int:
        return self._n

    def __bool__(self) -> bool:
        return self._n > 0

    def _take(self, index) -> "Records":
        columns = {k: (None if v is None else v[index], None if c is None else c[index])
                   for k, (v, c) in self._columns.items()}
        n = len(range(self._n)[index]) if isinstance(index, slice) else int(np.sum(index))
        return Records(self.order, columns, n)

    def where(self, mask) -> "Records":
        """The rows where ``mask`` (bool, one per row) is True."""
        return self._take(np.asarray(mask, bool).reshape(self._n))

    def __getitem__(self, key):
        if isinstance(key, slice):
            return self._take(key)
        i = range(self._n)[key]  # IndexError past the end; negative counts from the end
        return {k: float(v[i]) if c is None else c[i]
                for k, (v, c) in ((k, self._columns[k]) for k in self.order)}

    def __iter__(self):
        lists = [(v if c is None else c).tolist()
                 for v, c in (self._columns[k] for k in self.order)]
        for row in zip(*lists):
            yield dict(zip(self.order, row))

    def __eq__(self, other):
        if isinstance(other, (Records, list, tuple)):
            return len(self) == len(other) and list(self) == list(other)
        return NotImplemented

    __hash__ = None

    def __repr__(self) -> str:
        return f"Records({self._n} rows of {', '.join(self.order) or 'no column'})"

    def numbers(self, name) -> np.ndarray:
        """Column ``name`` as floats, NaN where a cell is not a number (everywhere if the
        file has no such column)."""
        if name not in self._columns:
            return np.full(self._n, np.nan)
        values, cells = self._columns[name]
        if values is None:
            values = np.array([v if isinstance(v, float) else np.nan
                               for v in map(_number, cells)], float)
        return values

    def is_number(self, name) -> np.ndarray:
        """Where column ``name`` holds a number (nowhere if the file has no such column)."""
        if name not in self._columns:
            return np.zeros(self._n, bool)
        values, cells = self._columns[name]
        if values is not None and cells is None:
            return np.ones(self._n, bool)
        return np.array([isinstance(_number(v), float) for v in cells], bool)

    def words(self, name) -> np.ndarray:
        """Column ``name`` as text, ``str()`` of each cell's value (``"None"`` for each
        row if the file has no such column)."""
        if name not in self._columns:
            return np.full(self._n, "None", object)
        values, cells = self._columns[name]
        if values is not None and cells is None:
            cells = values.tolist()
        return np.array([str(v) for v in cells], object)


def _columns_of(header, numbers, words):
    where = {name: i for i, name in enumerate(header)}  # a repeated name: the last one
    numbers = [k for k in numbers if k in where]
    words = [k for k in words if k in where]
    return where, numbers, words, sorted(numbers + words, key=where.get)


def _by_rows(reader, header, numbers, words) -> Records:
    """What :func:`_parse_records` reads from ``csv.reader`` rows (the general path)."""
    where, numbers, words, order = _columns_of(header, numbers, words)
    cells = {k: [] for k in order}
    for row in reader:
        if not row:  # a blank line, skipped as csv.DictReader does
            continue
        width = len(row)
        for k in order:
            i = where[k]
            cells[k].append(row[i] if i < width else None)
    n = len(cells[order[0]]) if order else 0
    columns = {}
    for k in order:
        if k in words:
            columns[k] = (None, np.array(cells[k], object))
            continue
        read = [_number(c) for c in cells[k]]
        numeric = all(isinstance(v, float) for v in read)
        values = np.array([v if isinstance(v, float) else np.nan for v in read], float)
        columns[k] = (values, None if numeric else np.array(read, object))
    return Records(order, columns, n)


def _by_loadtxt(body: bytes, header, numbers, words) -> Records:
    """The same by ``np.loadtxt`` (C), of complete lines without quotes or carriage
    returns; ValueError where a cell of ``numbers`` is not a number, a row is short (the
    last column of the header is read as well, so that a short row is refused) or the
    text is not UTF-8."""
    import io
    import warnings

    where, numbers, words, order = _columns_of(header, numbers, words)
    number_cols = [where[k] for k in numbers]
    word_cols = [where[k] for k in words]
    last = len(header) - 1
    if last not in number_cols and last not in word_cols:
        word_cols.append(last)
    read = dict(delimiter=",", comments=None, ndmin=2, encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
        text = np.loadtxt(io.BytesIO(body), dtype=str, usecols=word_cols, **read)
        values = np.loadtxt(io.BytesIO(body), dtype=float, usecols=number_cols, **read) \
            if number_cols else None
    columns = {k: (np.ascontiguousarray(values[:, j]), None) for j, k in enumerate(numbers)}
    columns.update({k: (None, text[:, j].astype(object)) for j, k in enumerate(words)})
    return Records(order, columns, text.shape[0])


def _joined(a: Records, b: Records) -> Records:
    """The rows of ``a``, then those of ``b`` (the same columns)."""
    if not len(b):
        return a
    columns = {}
    for k in a.order:
        (va, ca), (vb, cb) = a._columns[k], b._columns[k]
        values = None if va is None else np.concatenate([va, vb])
        if ca is None and cb is None:
            columns[k] = (values, None)
        else:
            cells = [va.astype(object) if ca is None else ca,
                     vb.astype(object) if cb is None else cb]
            columns[k] = (values, np.concatenate(cells))
    return Records(a.order, columns, len(a) + len(b))


def _parse_records(fh, numbers, words) -> Records:
    """The columns ``numbers`` (floats) and ``words`` (text) of the CSV file ``fh`` (a
    text file object of :func:`_open_record`) that its header names; no other column is
    converted. Its complete lines, when they hold no quote and no carriage return, go to
    ``np.loadtxt`` (C) as bytes, a last line without a newline (a row cut short by a kill)
    on its own; a body that loadtxt refuses (a cell that is not a number, a short row,
    quoted text) is read row by row by ``csv.reader``, as ``csv.DictReader`` reads it."""
    import io

    raw = fh.buffer
    header = next(csv.reader([raw.readline().decode("utf-8")]), None)
    if not header:
        return Records()
    data = raw.read()
    cut = data.rfind(b"\n") + 1
    if data[:cut].strip() and b'"' not in data and b"\r" not in data:
        try:
            whole = _by_loadtxt(data[:cut], header, numbers, words)
        except ValueError:  # a damaged row somewhere: the general path reads it
            pass
        else:
            tail = data[cut:].decode("utf-8")
            return _joined(whole, _by_rows(csv.reader([tail] if tail else []), header,
                                           numbers, words))
    return _by_rows(csv.reader(io.StringIO(data.decode("utf-8"), newline="")), header,
                    numbers, words)


def read_records(path: Path, which: str, missing_ok: bool = False) -> Records:
    """The :data:`COLUMNS` of ``which`` ("steps", "attempts", "newton") from the CSV
    file ``path`` (a regular file: :func:`_open_record`; empty Records if it is absent and
    ``missing_ok``)."""
    fh = _open_record(path, missing_ok)
    if fh is None:
        return Records()
    with fh:
        return _parse_records(fh, *COLUMNS[which])


@dataclass
class Run:
    """One run folder's records, the columns the figures draw (:data:`COLUMNS`, as
    :class:`Records`). ``steps``: ``steps.csv`` (row 0: the initial state);
    ``attempts``/``newton``: ``attempts.csv``/``newton.csv`` (empty when absent, and
    without the rows whose step, attempt or iterations are not numbers); ``case``: the
    parsed ``case.toml`` ({} when absent or unreadable)."""

    folder: Path
    steps: Records
    attempts: Records = field(default_factory=Records)
    newton: Records = field(default_factory=Records)
    case: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        """The case's name, and the folder's in parentheses when it differs."""
        name = self.case.get("name") if isinstance(self.case.get("name"), str) else None
        folder = self.folder.resolve().name or str(self.folder)
        if not name:
            return folder
        return name if name == folder else f"{name} ({folder})"

    @property
    def parameters(self) -> str:
        return case_parameters(self.case)

    @property
    def label(self) -> str:
        p = self.parameters
        return f"{self.name}: {p}" if p else self.name


#: the columns of a step record that every row must hold as a number (and ``reason``)
STEP_COLUMNS = ("step", "axial_strain", "top_reaction", "iterations", "cuts")


def read_run(folder) -> Run:
    """The records of run folder ``folder``; ValueError if it is not one (no
    ``steps.csv``, or one that cannot be read as a run's), or if one of its files is not
    a regular file (:func:`_open_record`: a FIFO is named, never opened)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder} is not a run folder (no such folder)")
    path = folder / "steps.csv"
    if not path.exists() and not path.is_symlink():
        raise ValueError(f"{folder} is not a run folder (no steps.csv)")
    try:
        steps = read_records(path, "steps")
    except ValueError as exc:  # a FIFO, a folder, a device: named, never opened
        raise ValueError(f"{folder} is not a run folder: {exc}") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{folder} is not a run folder ({path} cannot be read: {exc})") from None
    has = all(k in steps.order for k in (*STEP_COLUMNS, "reason"))
    complete = np.logical_and.reduce([steps.is_number(k) for k in STEP_COLUMNS]) \
        if has else np.zeros(len(steps), bool)
    if len(steps) and not complete[-1]:
        steps, complete = steps[:-1], complete[:-1]  # a row cut short by a kill
    if not len(steps) or not has or not complete.all():
        raise ValueError(f"{folder} is not a run folder ({path} holds no step records with "
                         f"the columns {', '.join((*STEP_COLUMNS, 'reason'))})")
    finite = np.array([np.isfinite(steps.numbers(k)) for k in STEP_COLUMNS])
    if not finite.all():  # a committed state is always finite
        i = int(np.flatnonzero(~finite.all(axis=0))[0])
        k = STEP_COLUMNS[int(np.flatnonzero(~finite[:, i])[0])]
        row = steps[i]
        raise ValueError(f"{path}, record {i + 1} (step {row['step']:g}): {k} = {row[k]} "
                         f"is not a committed step's value (a run records finite states "
                         f"only): the file is damaged; leave that run out")
    tables = {}
    for name, key in (("attempts", ("step", "attempt", "iterations")),
                      ("newton", ("step", "attempt"))):  # absent in an early fe2dem's run
        try:
            table = read_records(folder / f"{name}.csv", name, missing_ok=True)
        except (OSError, UnicodeDecodeError, csv.Error):
            table = Records()
        usable = np.logical_and.reduce([np.isfinite(table.numbers(k)) for k in key])
        tables[name] = table if usable.all() else table.where(usable)
    case = {}
    fh = _open_record(folder / "case.toml")  # a FIFO is an error, never a hang
    if fh is not None:
        try:
            with fh:
                case = tomllib.loads(fh.read(1 << 20))
        except (OSError, ValueError, RecursionError):  # UTF-8, TOML, nesting
            case = {}
    return Run(folder, steps, tables["attempts"], tables["newton"], case)


def _g(value, unit: str = "", scale: float = 1.0) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    return f"{value / scale:.4g}{unit}"


def case_parameters(case: dict) -> str:
    """The key parameters of a (resolved or raw) case in one line: material kind and its
    own (:attr:`MaterialKind.summary`: χ*, spheres per REV and realizations for ``rev``),
    σ3, mesh, strategy; keys missing from ``case`` are left out."""
    parts = []
    material = case.get("material") if isinstance(case.get("material"), dict) else {}
    kind = material.get("kind")
    if kind is not None:
        parts.append(f"material {kind}")
    from coupling.material_kinds import MATERIAL_KINDS
    if kind in MATERIAL_KINDS:  # the kind's own key parameters (χ*, spheres for "rev")
        parts += MATERIAL_KINDS[kind].summary(material)
    loading = case.get("loading") if isinstance(case.get("loading"), dict) else {}
    if "confining_pressure" in loading:
        parts.append(f"σ3 = {_g(loading['confining_pressure'], ' MPa', 1e6)}")
    mesh = case.get("mesh") if isinstance(case.get("mesh"), dict) else {}
    if all(k in mesh for k in ("nx", "ny")):
        parts.append(f"{mesh['nx']}×{mesh['ny']} {mesh.get('element', '')}".rstrip())
    steps = case.get("steps") if isinstance(case.get("steps"), dict) else {}
    parts.append(f"strategy {steps.get('strategy', 'strict')}" if case else "")
    return ", ".join(p for p in parts if p)

"""What a resume (``fe2dem run --resume DIR``, ``--with CASE``) checks before it touches
anything.

``--resume DIR`` continues the run in ``DIR`` from its last checkpoint (the case is
``DIR/case.toml``); a run that already finished is reported as such and left alone
(:func:`finished_run`); a run stopped before its first checkpoint starts again from
``DIR/case.toml`` and says so (:func:`lost_steps`). Refused before anything is touched: a
manifest that is not a regular file or whose digest does not match, record files (CSV)
that are links or whose checkpointed bytes differ from their digests
(:mod:`coupling.manifest`), run files that are not what fe2dem wrote there, CSV headers of
other columns, a ``case.toml`` that differs from the case the checkpoint ran (the keys
named; a ``--with`` stopped before its first checkpoint is recognised by its
``case.to-step-K.toml``: :func:`case_toml_changes`), a ``--with`` that changes more than
:data:`RESUME_TABLES` and the kind's :func:`resume_material_keys` (:func:`resume_changes`), and a
checkpoint of an older fe2dem (no digests).
"""
from __future__ import annotations

import json
import os
import stat
from pathlib import Path

from coupling.case import load_case, resolve_case
from coupling.files import file_kind, inside
from coupling.manifest import (CHECKPOINT_DIR, MANIFEST, canonical, case_differences,
                               checkpoint_dir, load_manifest)
from coupling.runfolder import RUN_CSV_FILES, check_run_folder, own_files, read_regular, real_out

__all__ = ["RESUME_TABLES", "resume_material_keys", "previous_case_name", "resume_changes",
           "check_before_writing", "check_resumed_case", "case_toml_changes", "finished_run",
           "lost_steps"]

#: what ``--resume DIR --with CASE`` may change: how the run is solved and how far it
#: goes, not the specimen or its material. Whole tables, and these keys of [material] (the
#: REV's loading rate, relaxation and tangent: numerical settings of the REV call)
RESUME_TABLES = ("steps", "newton", "output")


def _allowed(material_keys) -> str:
    keys = f" and material.{{{', '.join(material_keys)}}}" if material_keys else ""
    return (f"--with may change only [{'], ['.join(RESUME_TABLES)}], loading.axial_strain"
            f"{keys}")


def resume_material_keys(case: dict) -> tuple:
    """The [material] keys of ``case``'s kind that a resume may change (the numerical
    settings of its points' call: :attr:`coupling.material_kinds.MaterialKind.resume_keys`;
    none for a kind fe2dem does not know)."""
    from coupling.material_kinds import MATERIAL_KINDS
    kind = MATERIAL_KINDS.get((case.get("material") or {}).get("kind"))
    return kind.resume_keys if kind is not None else ()


def previous_case_name(step: int) -> str:
    """The file, in a run folder, of the case a ``--resume --with`` replaced at ``step``."""
    return f"case.to-step-{step}.toml"


def resume_changes(old: dict, new: dict, where: str) -> list[str]:
    """The keys (``table.key``) in which ``new`` differs from the run's case ``old``;
    raises ValueError naming the first change ``--resume --with`` does not allow: the
    specimen, the material (but :func:`resume_material_keys`), the loading but its
    target ``axial_strain``, the name."""
    material_keys = resume_material_keys(old)
    allowed_text = _allowed(material_keys)
    changed = []
    for table in sorted(set(old) | set(new)):
        a, b = old.get(table), new.get(table)
        if a == b:
            continue
        if not (isinstance(a, dict) and isinstance(b, dict)):
            raise ValueError(f"{where} '{table}' differs from the run's; {allowed_text}")
        for key in sorted(set(a) | set(b)):
            if a.get(key) == b.get(key):
                continue
            allowed = (table in RESUME_TABLES
                       or (table == "loading" and key == "axial_strain")
                       or (table == "material" and key in material_keys))
            if not allowed:
                raise ValueError(f"{where} '{table}.{key}' = {b.get(key)!r} differs from the "
                                 f"run's {a.get(key)!r}: a resumed run keeps its specimen, "
                                 f"material and loading; {allowed_text}")
            changed.append(f"{table}.{key}")
    return changed


def case_toml_changes(out: Path, manifest: dict, case: dict) -> list[str] | None:
    """None where ``DIR/case.toml`` (``case``) is the case the checkpoint ran; the keys
    it changes where it is the case of a ``--resume --with`` stopped before its first
    checkpoint (the case it replaced, ``DIR/case.to-step-K.toml``, is the checkpoint's,
    and it changes only what ``--with`` may); ValueError naming the keys otherwise (an
    edited ``case.toml``)."""
    if not case_differences(manifest["case"], case):
        return None
    previous = out / previous_case_name(manifest["step"])
    try:
        if stat.S_ISREG(os.lstat(previous).st_mode) and \
                not case_differences(manifest["case"], load_case(previous)):
            return resume_changes(canonical(manifest["case"]), canonical(case),
                                  f"--resume {out}:")
    except (OSError, ValueError):
        pass
    check_resumed_case(out, manifest, case)  # raises, naming the keys
    return None


def check_before_writing(case: dict, out, force: bool = False, resume: bool = False,
                         resumed_with: list[str] | None = None) -> dict | None:
    """What :func:`coupling.driver.run_case` refuses before it touches ``out``: the folder
    (:func:`coupling.runfolder.check_run_folder`), or for ``resume`` the checkpoint's
    manifest, its case and the run's own files; touches nothing. The manifest of a resume
    (None otherwise)."""
    out = real_out(out)
    if not resume:
        check_run_folder(out, force)
        return None
    manifest = load_manifest(out, RUN_CSV_FILES)  # validated, nothing touched
    check_resumed_case(out, manifest, case, resumed_with)
    _check_run_files(out)
    _check_csv_headers(out)
    return manifest


def _check_run_files(out: Path) -> None:
    """Before a resume writes into ``out``: each of the run's own files is what fe2dem
    wrote there (a regular file; ``checkpoint`` a folder), inside the run, never a
    symbolic link (a resume would write through it) nor a FIFO (it would block)."""
    for name in own_files(out):
        path = out / name
        inside(out, name, f"--resume {out}:")  # a link out of the run, named so
        st = os.lstat(path)
        ok = stat.S_ISDIR(st.st_mode) if name == CHECKPOINT_DIR else stat.S_ISREG(st.st_mode)
        if not ok:
            raise ValueError(f"--resume {out}: {path} is {file_kind(st.st_mode)}, not the "
                             f"{'folder' if name == CHECKPOINT_DIR else 'regular file'} "
                             f"fe2dem wrote there; nothing was changed")


def _check_csv_headers(out: Path) -> None:
    """Before a resume appends rows: each CSV file's header names the columns this
    version records (rows of other columns under it would misalign every later row)."""
    import csv
    import io

    from fem.records import ADDED_COLUMNS, ATTEMPT_COLUMNS, NEWTON_COLUMNS, STEP_COLUMNS
    for name, columns in zip(RUN_CSV_FILES, (NEWTON_COLUMNS, STEP_COLUMNS, ATTEMPT_COLUMNS)):
        try:
            head = read_regular(out / name, 1 << 16).split(b"\n", 1)[0].decode("utf-8")
            header = next(csv.reader(io.StringIO(head)), [])
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise ValueError(f"--resume {out}: cannot read the header of {name} ({exc})") \
                from None
        older = tuple(c for c in columns if c in header or c not in ADDED_COLUMNS.get(name, ()))
        if tuple(header) not in (tuple(columns), older):  # an earlier version's file: older
            lacks = [c for c in columns if c not in header]
            how = f"it lacks {', '.join(lacks[:5])}" if lacks else "other or more columns"
            raise ValueError(f"--resume {out}: {name} was written with other columns than "
                             f"this fe2dem records ({how}): rows appended to it would not "
                             f"line up; start the case again in a new folder; nothing was "
                             f"changed")


def _with_new_defaults(ran: dict) -> dict:
    """The case a checkpoint ran, with the defaults of keys this fe2dem has and its
    version had not (a key is added with the default that keeps the earlier behaviour, e.g.
    ``material.capped_load = "refuse"``): resolved again, as ``case.toml`` is on a resume.
    As it was where it no longer resolves (then every difference is reported)."""
    try:
        return resolve_case(json.loads(json.dumps(ran)))
    except (ValueError, TypeError, KeyError):
        return ran


def check_resumed_case(out: Path, manifest: dict, case: dict, resumed_with=None) -> None:
    """The case a resume continues under against the case its checkpoint ran (the
    manifest's ``case``): the same, or (``resumed_with``: a ``--resume --with``) changed
    only where ``--with`` may change it. ValueError naming the keys otherwise."""
    ran = canonical(_with_new_defaults(manifest["case"]))
    if resumed_with:
        resume_changes(ran, canonical(case), f"--resume {out} --with:")
        return
    changed = case_differences(ran, case)
    if changed:
        raise ValueError(f"--resume {out}: {out / 'case.toml'} differs from the case its "
                         f"checkpoint (step {manifest['step']}) ran, in "
                         f"{', '.join(changed[:8])}{', ...' if len(changed) > 8 else ''}: "
                         f"a run's case.toml is not edited (the case it ran is in "
                         f"{checkpoint_dir(out) / MANIFEST}, 'case'); to "
                         f"continue under other solver settings, restore it and give "
                         f"--resume {out} --with CASE; nothing was changed")


def finished_run(out: Path) -> dict | None:
    """The summary of a run in ``out`` that ended by itself (completed, or stopped by its
    step controller): resuming it would change nothing. None if it was interrupted, killed
    (no summary) or the summary is unreadable."""
    path = out / "summary.json"
    try:
        summary = json.loads(read_regular(path).decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(summary, dict) or summary.get("interrupted") \
            or "completed" not in summary:
        return None
    return summary


def lost_steps(out: Path) -> str:
    """', its N committed steps recomputed' when ``out/steps.csv`` holds steps past 0."""
    try:
        n = read_regular(out / "steps.csv", 1 << 30).count(b"\n") - 2  # header, step 0
    except OSError:
        return ""
    return f"; its {n} committed step(s) are recomputed" if n > 0 else ""

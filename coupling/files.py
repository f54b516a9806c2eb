"""How fe2dem opens the files of a run folder it did not just write: never through a
symbolic link, never blocking on a FIFO or a device, never outside the run.

Used by the checkpoint's verification (:mod:`coupling.manifest`), the run folder's rules
(:mod:`coupling.runfolder`) and a resume's checks (:mod:`coupling.resume`).
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["file_kind", "open_regular", "inside"]


def file_kind(mode: int) -> str:
    """What a file of mode ``mode`` is, in words."""
    for test, words in ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISDIR, "a folder"),
                        (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                        (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                        (stat.S_ISREG, "a regular file")):
        if test(mode):
            return words
    return "not a regular file"


def open_regular(path, what: str, flags: int = os.O_RDONLY) -> int:
    """A descriptor of the regular file ``path``: never follows a symbolic link (the last
    component), never blocks on a FIFO or a device (checked with ``lstat`` before it is
    opened, and with ``fstat`` after). ValueError naming ``what`` otherwise."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise ValueError(f"{what} is missing") from None
    except OSError as exc:
        raise ValueError(f"{what}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{what} is {file_kind(st.st_mode)}, not a regular file")
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ValueError(f"{what}: {exc.strerror or exc}") from None
    now = os.fstat(fd)
    if not stat.S_ISREG(now.st_mode) or (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
        os.close(fd)
        raise ValueError(f"{what} changed while it was opened")
    return fd


def inside(root: Path, name, what: str) -> Path:
    """``root / name`` resolved (symbolic links followed), refused unless it lies inside
    ``root``: a manifest never makes a resume touch a file outside its run."""
    if not isinstance(name, str) or not name or "\0" in name:
        raise ValueError(f"{what} {name!r} is not a file name")
    if os.path.isabs(name) or ".." in Path(name).parts:
        raise ValueError(f"{what} {name!r} is not a path inside the run folder")
    root = Path(root).resolve()
    path = (root / name).resolve()
    if path == root or root not in path.parents:
        raise ValueError(f"{what} {name!r} resolves to {path}, outside {root}")
    return path

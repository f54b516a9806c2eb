"""The mode of a file written under a temporary name and renamed into place.

``tempfile.mkstemp`` creates its file with mode 0o600 whatever the user's umask, so a
file written that way and renamed (``case.toml``, ``summary.json``, the checkpoints,
``rev biaxial``'s outputs) would be private where every other output is not;
:func:`new_file_mode` is the mode ``open()`` would have given it, for ``os.fchmod``.
"""
from __future__ import annotations

import os

__all__ = ["new_file_mode"]


def _umask() -> int:
    try:  # Linux: read without changing it (changing it is process-wide)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def new_file_mode() -> int:
    """0o666 less the process's umask: the mode of a file ``open(path, "w")`` creates."""
    return 0o666 & ~_umask()

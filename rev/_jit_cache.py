"""Numba's on-disk cache, keyed by the source of every kernel module.

``@njit(cache=True)`` invalidates a cached function only when *its own* file changes: a
kernel that inlines or calls a function of another file (``engine._step_loop`` calling
``forces.step_forces``) keeps running the old callee after that file is edited (seen: a
mutation of the bond force in forces.py had no effect until the cache was removed). So
unless the user has chosen ``NUMBA_CACHE_DIR``, the cache lives in a directory named by a
hash of all of ``rev``'s sources (``rev/contact/`` included) and the numba/numpy versions:
any edit (a ``git pull`` included) compiles afresh, and switching back to a known version
finds its cache again.
"""
from __future__ import annotations

import hashlib
import os


def source_hash() -> str:
    import numba
    import numpy as np
    here = os.path.dirname(os.path.abspath(__file__))
    h = hashlib.sha256(f"numba {numba.__version__} numpy {np.__version__}".encode())
    names = [name for name in os.listdir(here) if name.endswith(".py")]
    names += [os.path.join("contact", name) for name in os.listdir(os.path.join(here, "contact"))
              if name.endswith(".py")]  # the contact laws' package
    for name in sorted(names):
        h.update(name.encode())
        with open(os.path.join(here, name), "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()[:16]


def use_source_keyed_cache() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return  # the user's choice
    from numba.core import config
    default = os.path.join(os.path.expanduser("~"), ".cache", "fe2dem")
    base = os.environ.get("FE2DEM_CACHE") or default
    if os.path.lexists(base) and not (os.path.isdir(base) and os.access(base, os.W_OK)):
        base = default  # FE2DEM_CACHE unusable (rev.prepare says so): kernels go here
    config.CACHE_DIR = os.path.join(base, "numba", source_hash())


def cache_dir() -> str:
    """The folder numba caches the compiled kernels in (this version's, see above)."""
    from numba.core import config
    return os.environ.get("NUMBA_CACHE_DIR") or config.CACHE_DIR


def kernels_cached() -> bool:
    """Whether compiled kernels of this version are cached (a numba index file, ``.nbi``,
    under :func:`cache_dir`): False on the first REV run of a checkout or version, which
    compiles them first (about a minute; ``fe2dem run`` and ``rev biaxial`` say so)."""
    for _, _, files in os.walk(cache_dir()):
        if any(name.endswith(".nbi") for name in files):
            return True
    return False


#: what a run prints before a REV is prepared when :func:`kernels_cached` is False
COMPILING = ("compiling the DEM kernels (numba), once per checkout and version: about a "
             "minute or two before the first REV is prepared ...")

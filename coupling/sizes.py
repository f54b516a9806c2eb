"""The size of a case from its numbers alone: Gauss points, DOFs, and a memory estimate
checked against the memory available before anything is allocated."""
from __future__ import annotations

import os
from pathlib import Path

from fem.mesh import ELEMENTS
from coupling.material_kinds import MATERIAL_KINDS, MaterialKind

__all__ = ["case_size", "available_memory", "check_memory", "FE_BYTES_PER_GAUSS_POINT",
           "FE_BYTES_PER_DOF"]

# measured (bench-like probes on Q1, 40-200 spheres): the FE side takes ~3.2 kB per
# Gauss point at 2 DOFs per 4 points (sparse LU included); a material kind says what
# its points hold (coupling.material_kinds.MaterialKind.memory)
FE_BYTES_PER_GAUSS_POINT = 1000
FE_BYTES_PER_DOF = 5000
_NODES_PER_CELL_SIDE = {"Q1": 1, "Q2": 2, "T3": 1, "T6": 2}
_ELEMENTS_PER_CELL = {"Q1": 1, "Q2": 1, "T3": 2, "T6": 2}


def _kind(material: dict, extra_materials):
    """The MaterialKind of a [material] table; None for a table without a kind or a bare
    factory of the caller's (whose memory fe2dem cannot tell: the FE's estimate alone)."""
    found = {**(extra_materials or {}), **MATERIAL_KINDS}.get(material.get("kind"))
    return found if isinstance(found, MaterialKind) else None


def case_size(case: dict, extra_materials=None) -> dict:
    """Counts and a memory estimate [bytes] of a resolved case, from its numbers alone
    (nothing is allocated): ``n_gauss_points``, ``n_dofs``, ``fe_bytes``, ``rev_bytes``
    (the material's points), ``bytes``."""
    m = case["mesh"]
    element = m["element"]
    n_gauss = m["nx"] * m["ny"] * _ELEMENTS_PER_CELL[element] * \
        ELEMENTS[element].n_quadrature_points
    k = _NODES_PER_CELL_SIDE[element]
    n_dofs = 2 * (k * m["nx"] + 1) * (k * m["ny"] + 1)
    if case.get("regularization"):  # + v (4 per linear node) and λ (4 per element)
        n_dofs += 4 * (m["nx"] + 1) * (m["ny"] + 1) + 4 * m["nx"] * m["ny"] * \
            _ELEMENTS_PER_CELL[element]
    fe = FE_BYTES_PER_GAUSS_POINT * n_gauss + FE_BYTES_PER_DOF * n_dofs
    material = case["material"]
    kind = _kind(material, extra_materials)
    rev = int(kind.memory(material, n_gauss)) if kind is not None else 0
    return {"n_gauss_points": n_gauss, "n_dofs": n_dofs, "fe_bytes": fe, "rev_bytes": rev,
            "bytes": fe + rev}


def available_memory() -> int | None:
    """Bytes this process may still allocate: MemAvailable, capped by a cgroup limit."""
    limits = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                limits.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    try:
        cap = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
        if cap != "max":
            limits.append(int(cap) - used)
    except (OSError, ValueError):
        pass
    if not limits:
        try:
            limits.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError, AttributeError):
            return None
    return max(min(limits), 0)


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB"


def check_memory(case: dict, share: float = 1.0, extra_materials=None) -> dict:
    """Refuse a case whose estimate (:func:`case_size`) exceeds the available memory.

    ``share``: the fraction of the REVs held on this machine (MPI ranks on other nodes
    hold the rest). ValueError names the estimate, its parts and the keys to reduce.
    """
    size = case_size(case, extra_materials)
    need = size["fe_bytes"] + share * size["rev_bytes"]
    have = available_memory()
    if have is not None and need > have:
        m = case["mesh"]
        parts = f"FE: {size['n_gauss_points']} Gauss points, {size['n_dofs']} DOFs ~ " \
                f"{_gib(size['fe_bytes'])}"
        keys = "'mesh.nx', 'mesh.ny'"
        if size["rev_bytes"]:
            from rev.point import REV_BYTES_PER_SPHERE
            parts += (f"; REVs: {size['n_gauss_points']} x {case['material']['particles']} "
                      f"spheres x ~{REV_BYTES_PER_SPHERE} B ~ {_gib(share * size['rev_bytes'])}")
            key = _kind(case["material"], extra_materials).memory_key
            keys += f", 'material.{key}'" if key else ""
        raise ValueError(f"the case needs about {_gib(need)} of memory ({parts}; mesh "
                         f"{m['nx']} x {m['ny']} {m['element']}) but {_gib(have)} is "
                         f"available: reduce {keys}")
    return size

"""rev: a periodic 3D DEM of spheres — the REV of fe2dem, usable on its own.

Public API
----------
Parameters (frozen dataclasses, SI units): :class:`ParticleParams`, :class:`ContactParams`,
:class:`BondParams`, :class:`DynamicsParams`, :class:`ServoParams`.
State: :class:`Assembly` (``copy()``, ``save()``, ``Assembly.load()``).
Preparation: :func:`prepare`.
Loading: :class:`CellControl`, :func:`run` (any control), :func:`deform` (an FE² call:
strain increment then relaxation), :func:`biaxial` (standalone test).
Diagnostics: :func:`measure`.
The REV as a material point (the FE² call): :class:`RevParams`, :func:`respond` →
:class:`Response` (stress, tangent, :class:`RevStatus`, diagnostics); the tangent
operators in :mod:`rev.tangent`.
The damage rule of the paper (eqs. 4–5): :func:`damage_update`.
"""
from .jit_cache import use_source_keyed_cache as _use_source_keyed_cache

_use_source_keyed_cache()  # before any kernel is compiled (see rev/jit_cache.py)

from .params import BondParams, ContactParams, DynamicsParams, ParticleParams, ServoParams
from .state import Assembly
from .engine import CellControl, RunResult, run, STATUS_NAMES
from .diagnostics import measure, stress, inertial_number
from .prepare import prepare
from .loading import biaxial, deform, write_csv, CURVE_COLUMNS
from .damage import damage_update
from .status import RevStatus, describe
from .point import RevParams, Response, respond

__all__ = [
    "BondParams", "ContactParams", "DynamicsParams", "ParticleParams", "ServoParams",
    "Assembly", "CellControl", "RunResult", "run", "STATUS_NAMES", "measure", "stress",
    "inertial_number", "prepare", "biaxial", "deform", "write_csv", "CURVE_COLUMNS",
    "damage_update", "RevStatus", "describe", "RevParams", "Response", "respond",
]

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
The damage rule of the paper (eqs. 4–5): :func:`damage_update`.
"""

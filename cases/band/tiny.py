"""The band study's own runs: ``--tiny`` (an analytic softening run with a weak zone)
and ``--tiny-rev`` (``cases/biaxial_band.toml`` shrunk to the size of a test)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _weak_softening(params: dict, ctx):
    """The ``--tiny`` run's material: the softening law with one weak zone (κ0 and κ_f
    × ``weak_factor`` at the Gauss points within ``weak_radius`` of (``weak_x``,
    ``weak_y``)), as two DeviatoricDamage batches."""
    from fem import DamageParams, DeviatoricDamage
    params = dict(params)
    try:
        factor, x0, y0, radius = (float(params.pop(k)) for k in
                                  ("weak_factor", "weak_x", "weak_y", "weak_radius"))
    except KeyError as exc:
        raise ValueError(f"missing key 'material.{exc.args[0]}'") from None
    mask = np.hypot(ctx.coordinates[:, 0] - x0, ctx.coordinates[:, 1] - y0) <= radius
    strong = DamageParams(**params)
    weak = DamageParams(**{**params, "kappa0": strong.kappa0 * factor,
                           "kappa_f": strong.kappa_f * factor})
    return _Zones(mask, DeviatoricDamage(strong, int((~mask).sum()), ctx.initial_stress,
                                         ctx.initial_sigma_zz),
                  DeviatoricDamage(weak, int(mask.sum()), ctx.initial_stress,
                                   ctx.initial_sigma_zz))


class _Zones:
    """Two analytic batches over complementary Gauss-point sets, as one MaterialPoints."""

    def __init__(self, weak_mask, strong, weak):
        self.n_points = int(weak_mask.size)
        self.parts = [(np.flatnonzero(~weak_mask), strong), (np.flatnonzero(weak_mask), weak)]
        self.suggested_step_factor = 1.0

    def evaluate(self, strain):
        n = self.n_points
        stress, tangent = np.zeros((n, 3)), np.zeros((n, 3, 3))
        status, diag = np.zeros(n, np.int64), {}
        for idx, m in self.parts:
            s, t, st, d = m.evaluate(np.asarray(strain)[idx])
            stress[idx], tangent[idx], status[idx] = s, t, st
            for k, v in d.items():
                diag.setdefault(k, np.zeros(n))[idx] = v
        self.suggested_step_factor = min(m.suggested_step_factor for _, m in self.parts)
        return stress, tangent, status, diag

    def commit(self):
        for _, m in self.parts:
            m.commit()

    def state_dict(self):
        return {f"{i}/{k}": v for i, (_, m) in enumerate(self.parts)
                for k, v in m.state_dict().items()}

    def load_state_dict(self, state):
        for i, (_, m) in enumerate(self.parts):
            m.load_state_dict({k.split("/", 1)[1]: v for k, v in state.items()
                               if k.startswith(f"{i}/")})

    def initial_stress(self):
        out = np.zeros((self.n_points, 3))
        for idx, m in self.parts:
            out[idx] = m.initial_stress()
        return out


TINY_MATERIALS = {"weak_softening": _weak_softening}


def tiny_case(nx: int = 6, ny: int = 12) -> dict:
    """The ``--tiny`` case: cases/biaxial_softening.toml's law, more ductile (κ_f 3e-2),
    on a 6×12 Q1 mesh with rough platens and a weak zone (κ0 × 0.8) at the middle of
    the left side, loaded past its peak."""
    from coupling.case import resolve_case
    width, height = 0.05, 0.1
    raw = {"name": "band_tiny",
           "mesh": {"element": "Q1", "width": width, "height": height, "nx": nx, "ny": ny},
           "material": {"kind": "weak_softening", "young_modulus": 1.0e9, "poisson_ratio": 0.25,
                        "kappa0": 1.0e-3, "kappa_f": 3.0e-2, "residual_stiffness": 1.0e-3,
                        "weak_factor": 0.8, "weak_x": 0.5 * width / nx,
                        "weak_y": (ny // 2 + 0.5) * height / ny, "weak_radius": 0.6 * width / nx},
           "loading": {"confining_pressure": 20.0e6, "platens": "rough",
                       "axial_strain": [-0.03]},
           "steps": {"initial_increment": 1.0e-3, "min_increment": 1.0e-5,
                     "max_increment": 2.0e-3},
           "newton": {"rtol": 1.0e-8, "max_iterations": 12}}
    return resolve_case(raw, TINY_MATERIALS)


def run_tiny(run_dir) -> Path:
    """Run the ``--tiny`` case into ``run_dir`` (a few seconds); it may stop at the
    minimum increment past its peak, which is all the analysis needs."""
    from coupling.driver import run_case
    run_case(tiny_case(), run_dir, force=True, extra_materials=TINY_MATERIALS)
    return Path(run_dir)


BAND_CASE = Path(__file__).parent.with_name("biaxial_band.toml")


def tiny_rev_case(nx: int = 2, ny: int = 4, particles: int = 40,
                  axial_strain: float = -0.016) -> dict:
    """The ``--tiny-rev`` case: ``cases/biaxial_band.toml`` itself — its REV material
    (χ* = 3, the packing pool drawn at random per Gauss point, ``capped_load``), rough
    platens, σ3, the certified solver with its tolerances and budgets — read from the
    file and shrunk to the size of a test: an ``nx``×``ny`` mesh, REVs of ``particles``
    spheres from 2 packings (seed 5, the packings of the regression cases), loaded to
    ``axial_strain``: past the peak of 40-sphere REVs at 20 MPa (about −1 %), no figures
    of the run itself."""
    import tomllib
    from coupling.case import resolve_case
    raw = tomllib.loads(BAND_CASE.read_text(encoding="utf-8"))
    raw["name"] = "biaxial_band_tiny"
    raw["mesh"].update(nx=nx, ny=ny)
    raw["material"].update(particles=particles, realizations=2, seed=5)
    raw["loading"]["axial_strain"] = [axial_strain]
    raw.setdefault("output", {}).update(xdmf=True, figures=False)
    return resolve_case(raw)


def run_tiny_rev(run_dir) -> Path:
    """Run the ``--tiny-rev`` case into ``run_dir`` (about a minute on one core)."""
    from coupling.driver import run_case
    run_case(tiny_rev_case(), run_dir, force=True)
    return Path(run_dir)

"""The localising specimen: is there a shear band, at what angle, how wide?

Reads a finished (or killed) run folder of ``fe2dem run`` (``steps.csv``, ``case.toml``,
``fields.h5``) — made for ``cases/biaxial_band.toml``, but any biaxial run works — and
writes into ``--out``:

- ``reaction.png``: −top reaction vs −axial strain [%] with the peak, mid-softening and
  end steps marked;
- ``maps_deviatoric.png`` and ``maps_<diagnostic>.png`` (``mean_damage``,
  ``broken_fraction`` for REV runs; what the run has otherwise, the missing ones named in
  ``band.md``): element-wise colour on the deformed mesh at those three steps;
- ``band_end.png``, ``band_mid.png``: the deviatoric strain increment since the peak, the
  elements taken as the band, the fitted centre line and edges, and the profile across it;
- ``band.json`` + ``band.md``: the numbers below.

Usage::

    python -m cases.band_study RUN_DIR --out FIG_DIR [--rev-curve DIR/curve.csv]
        [--sigma3 PA] [--threshold-std K] [--psi-window STRAIN] [--deform-scale S]
    python -m cases.band_study --tiny --out FIG_DIR   # makes its own tiny analytic run
    python -m cases.band_study --tiny-rev --out FIG_DIR   # cases/biaxial_band.toml, shrunk

Definitions (all small strain, tension positive, plane strain εzz = 0):

- Element strain: ε = sym ∇u at the element centre from the Q1 shape-function gradients of
  the vertex displacements in ``fields.h5`` (for a Q1 rectangle this is the mean over its
  2×2 Gauss points; triangles: the constant P1 strain; Q2 runs: the vertex values only).
- Deviatoric (shear) strain invariant ε_d = √(2/3 e:e), e = ε − (tr ε / 3) I with εzz = 0
  (the von Mises equivalent strain); volumetric strain εv = εxx + εyy (dilation > 0).
- Key steps: peak = the step of the largest −top reaction; end = the last step written to
  both ``steps.csv`` and ``fields.h5``; mid-softening = the first step after the peak
  where the reaction has fallen by half of its largest fall after the peak.
- Increment since the peak: w = ε_d(ε(step) − ε(peak)), the invariant of the strain
  increment (not the increment of the invariant).
- Band elements: w > mean(w) + K·std(w) (area-weighted, K = ``--threshold-std``, default
  1; it separates a band carrying most of the increment from the rest as long as the band
  covers less than half of the specimen). Localisation index L = the fraction of the total
  Σ A·w carried by the band elements; f = their area fraction; concentration C = L/f.
- Band line: principal axis (PCA) of the band element centres weighted by A·w. Angle θ of
  the line from the horizontal, i.e. from the σ3 (x) direction; the axial compression σ1
  acts along y. θ_signed ∈ (−90°, 90°] (> 0 rising to the right); θ = |θ_signed| ∈ [0°, 90°]
  is what Mohr–Coulomb's 45° + φ/2 predicts (a band steeper than 45°). Elongation = √(λ1/λ2)
  of the weighted covariance.
- Width: the area of the elements with w ≥ h/2 near the line (|d| ≤ the farthest band
  element + one element size), h the 90th percentile of w over the band elements, divided
  by the length of the centre line inside the specimen — the full width at half maximum
  for a smooth profile, the width for a top-hat one; in metres and in elements (÷ √ mean
  element area). Also reported: √12 × the weighted std of the band elements' distance to
  the line (the equivalent top-hat width of the band elements alone; smaller, as edge
  elements under the threshold are not counted).
- A band is reported only if there are ≥ 3 band elements, C ≥ 2 and elongation ≥ 3;
  otherwise the field is reported as diffuse ("no band") with the reason, and not fitted.
- Volumetric strain inside vs outside: area-weighted means of the element εv increments
  since the peak over the band elements and over the others.
- Angles: Mohr–Coulomb 45° + φ/2, Roscoe 45° + ψ/2, Arthur 45° + (φ + ψ)/4, all from the
  σ3 direction. From a standalone REV biaxial curve (``fe2dem rev biaxial ... --out DIR``,
  ``--rev-curve DIR/curve.csv``; there eps_xx is the axial compression, eps_yy = 0 the
  plane-strain direction and σzz = −σ3): σ1 = −sig_xx, σ3 = −sig_zz, q = σ1 − σ3,
  sin φ = q/(σ1 + σ3) at the peak of q; ε1 = −eps_xx, εv = eps_xx + eps_yy + eps_zz.
  Without it (or in addition), from the run's own global curve: σ1 = −top reaction / width,
  σ3 = the case's confining pressure (``--sigma3`` overrides), εv = the area-weighted mean
  of the element εv (the specimen's volume change), ε1 = −axial strain.
  ψ: r = dεv/dε1, the least-squares slope of εv(ε1) from the peak over ``--psi-window``
  (default 0.005) of axial strain, total strains; in plane strain with the zero strain
  the intermediate principal one, ε̇3 = −(ε̇v + ε̇1) (compression positive), and
  sin ψ = −(ε̇1 + ε̇3)/(ε̇1 − ε̇3) = r/(2 + r) (r > 0 dilation).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

THRESHOLD_STD = 1.0    # band elements: w > mean + K std
MIN_CONCENTRATION = 2.0  # C = L / f at least this for a band
MIN_ELONGATION = 3.0   # sqrt(λ1/λ2) at least this for a band
MIN_ELEMENTS = 3
PEAK_QUANTILE = 90.0   # h: this percentile of w over the band elements
PSI_WINDOW = 0.005     # axial strain after the peak over which dεv/dε1 is fitted
REV_DIAGNOSTICS = ("mean_damage", "broken_fraction")
OTHER_DIAGNOSTICS = ("damage", "kappa")  # drawn when a run has none of REV_DIAGNOSTICS


class BandError(ValueError):
    """An input that cannot be analysed (one line for the user)."""


# --------------------------------------------------------------------------- kinematics

def element_geometry(points: np.ndarray, cells: np.ndarray):
    """(centres (nel, 2), areas (nel,)) of quadrilateral or triangular cells."""
    xy = points[cells][:, :, :2]
    x, y = xy[..., 0], xy[..., 1]
    area = 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1))
    return xy.mean(axis=1), area


def element_strains(points: np.ndarray, cells: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Voigt (εxx, εyy, γxy) (nel, 3) at each element's centre from vertex displacements
    ``u`` (n, ≥2): bilinear shape functions for 4-node cells (any cyclic vertex order),
    linear for 3-node cells."""
    xy = points[cells][:, :, :2]
    uv = np.asarray(u)[cells][:, :, :2]
    nv = cells.shape[1]
    if nv == 4:
        dxi = np.array([-1.0, 1.0, 1.0, -1.0]) / 4.0   # ∂N/∂ξ at ξ = η = 0
        deta = np.array([-1.0, -1.0, 1.0, 1.0]) / 4.0
    elif nv == 3:
        dxi = np.array([-1.0, 1.0, 0.0])
        deta = np.array([-1.0, 0.0, 1.0])
    else:
        raise BandError(f"cells with {nv} vertices are not supported (quadrilaterals, triangles)")
    dref = np.stack([dxi, deta])                        # (2, nv)
    jac = np.einsum("rv,evc->erc", dref, xy)            # J[r, c] = ∂x_c/∂ξ_r
    grad_ref = np.einsum("rv,evc->erc", dref, uv)       # ∂u_c/∂ξ_r
    grad = np.linalg.solve(jac, grad_ref)               # ∂u_c/∂x_r
    exx, eyy = grad[:, 0, 0], grad[:, 1, 1]
    gxy = grad[:, 1, 0] + grad[:, 0, 1]
    return np.stack([exx, eyy, gxy], axis=1)


def deviatoric_invariant(eps: np.ndarray) -> np.ndarray:
    """√(2/3 e:e) of plane-strain Voigt strains (εzz = 0) [-]."""
    exx, eyy, gxy = eps[:, 0], eps[:, 1], eps[:, 2]
    mean = (exx + eyy) / 3.0
    return np.sqrt(2.0 / 3.0 * ((exx - mean) ** 2 + (eyy - mean) ** 2 + mean ** 2
                                + 0.5 * gxy ** 2))


def volumetric(eps: np.ndarray) -> np.ndarray:
    return eps[:, 0] + eps[:, 1]


# --------------------------------------------------------------------------- the band

def _chord(centre, direction, lo, hi) -> float:
    """Length of the line centre + s·direction inside the box [lo, hi]."""
    s_min, s_max = -np.inf, np.inf
    for k in range(2):
        if abs(direction[k]) < 1e-15:
            if not lo[k] <= centre[k] <= hi[k]:
                return 0.0
            continue
        a, b = (lo[k] - centre[k]) / direction[k], (hi[k] - centre[k]) / direction[k]
        s_min, s_max = max(s_min, min(a, b)), min(s_max, max(a, b))
    return float(max(s_max - s_min, 0.0))


def _principal_axis(pts, weight):
    """The weighted centre c, the ascending eigenvalues lam of the weighted covariance,
    the unit major axis t and its angle from x in (−90°, 90°] of points ``pts``."""
    c = np.sum(weight[:, None] * pts, axis=0) / weight.sum()
    d = pts - c
    cov = (weight[:, None, None] * np.einsum("ni,nj->nij", d, d)).sum(axis=0) / weight.sum()
    lam, vec = np.linalg.eigh(cov)  # ascending
    t = vec[:, 1]
    angle = math.degrees(math.atan2(t[1], t[0]))
    if angle > 90.0:
        angle -= 180.0
    elif angle <= -90.0:
        angle += 180.0
    return c, lam, t, angle


def _inside_outside(areas, dvol, mask) -> dict:
    """Area-weighted mean εv increment over the masked elements and over the others."""
    rest = ~mask
    return {"volumetric_inside": float(np.sum((areas * dvol)[mask]) / areas[mask].sum()),
            "volumetric_outside": float(np.sum((areas * dvol)[rest]) / areas[rest].sum())
            if rest.any() else math.nan}


def _crossed(pts, weight, c, h_elem):
    """Two conjugate branches crossing at ``c`` (an X): the band elements split by the
    diagonal quadrants about c — NE + SW (a branch rising to the right) and NW + SE
    (falling) — and each fitted by its own principal axis. Both must hold MIN_ELEMENTS
    elements, be elongated (≥ MIN_ELONGATION) and rise in opposite senses; then a list of
    the two, each with angle_signed_deg, angle_deg, elongation, its share of the band's
    Σ A·w and the moment width √12·std of its elements' distance to its line (m and
    elements; the elements where the branches cross count in both); else None."""
    d = pts - c
    rising = d[:, 0] * d[:, 1] >= 0.0
    branches = []
    for sel in (rising, ~rising):
        if sel.sum() < MIN_ELEMENTS:
            return None
        wts = weight[sel]
        _, lam, _, angle = _principal_axis(pts[sel], wts)
        if not (lam[0] > 0 and math.sqrt(lam[1] / lam[0]) >= MIN_ELONGATION):
            return None
        width = math.sqrt(12.0 * lam[0])
        branches.append(dict(angle_signed_deg=angle, angle_deg=abs(angle),
                             elongation=math.sqrt(lam[1] / lam[0]),
                             share=float(wts.sum() / weight.sum()),
                             width_moment_m=width, width_moment_elements=width / h_elem))
    if not branches[0]["angle_signed_deg"] > 0 > branches[1]["angle_signed_deg"]:
        return None
    return branches


def measure_band(centres: np.ndarray, areas: np.ndarray, w: np.ndarray,
                 dvol: np.ndarray | None = None, threshold_std: float = THRESHOLD_STD) -> dict:
    """The band of the increment field ``w`` (nel,) ≥ 0 on elements at ``centres`` with
    ``areas`` (module docstring); ``dvol``: the element εv increments. Returns a dict with
    ``band`` True/False, ``verdict``, the threshold statistics and, for a band, angle,
    width and the volumetric strains inside and outside; the element mask is ``mask``
    (a numpy array, left out of band.json)."""
    w = np.asarray(w, dtype=float)
    areas = np.asarray(areas, dtype=float)
    total_area = areas.sum()
    total = float(np.sum(areas * w))
    h_elem = math.sqrt(total_area / areas.size)
    out = {"threshold_rule": f"w > mean + {threshold_std:g} std (area-weighted)",
           "n_elements": int(w.size), "element_size_m": h_elem, "band": False}
    if not (np.all(np.isfinite(w)) and total > 0.0):
        out.update(verdict="no deformation since the reference step (nothing to measure)",
                   mask=np.zeros(w.size, bool))
        return out
    mean = total / total_area
    std = math.sqrt(float(np.sum(areas * (w - mean) ** 2)) / total_area)
    threshold = mean + threshold_std * std
    mask = w > threshold
    f = float(areas[mask].sum() / total_area)
    L = float(np.sum((areas * w)[mask]) / total)
    C = L / f if f > 0 else 0.0
    out.update(mean_increment=mean, std_increment=std, threshold=threshold,
               n_band_elements=int(mask.sum()), band_area_fraction=f,
               localisation_index=L, concentration=C, mask=mask)
    if dvol is not None:
        dvol = np.asarray(dvol, dtype=float)
        out["volumetric_mean_all"] = float(np.sum(areas * dvol) / total_area)
    if mask.sum() < MIN_ELEMENTS:
        out["verdict"] = f"no band: {int(mask.sum())} element(s) above the threshold " \
                         f"(< {MIN_ELEMENTS})"
        return out
    weight = (areas * w)[mask]
    pts = centres[mask]
    c, lam, t, angle = _principal_axis(pts, weight)
    elongation = math.sqrt(lam[1] / lam[0]) if lam[0] > 0 else math.inf
    out.update(elongation=elongation, centre_m=[float(c[0]), float(c[1])],
               angle_signed_deg=angle, angle_deg=abs(angle))
    if C < MIN_CONCENTRATION or elongation < MIN_ELONGATION:
        why = []
        if C < MIN_CONCENTRATION:
            why.append(f"concentration L/f = {C:.2f} < {MIN_CONCENTRATION:g}")
        if elongation < MIN_ELONGATION:
            why.append(f"elongation {elongation:.2f} < {MIN_ELONGATION:g}")
        out["verdict"] = "no band (diffuse" + (" or not one straight band" if C >= MIN_CONCENTRATION
                                              else "") + "): " + ", ".join(why)
        for k in ("angle_signed_deg", "angle_deg", "centre_m"):
            out.pop(k)  # not fitted
        if C >= MIN_CONCENTRATION:
            crossed = _crossed(pts, weight, c, h_elem)
            if crossed is not None:
                if dvol is not None:  # inside = the elements of both branches
                    out.update(_inside_outside(areas, dvol, mask))
                out.update(crossed=crossed, verdict="crossed bands (an X of two conjugate "
                           f"branches at {crossed[0]['angle_deg']:.1f}° and "
                           f"{crossed[1]['angle_deg']:.1f}°; not one straight band: "
                           + ", ".join(why) + ")")
        return out
    n = np.array([-t[1], t[0]])
    dist = (centres - c) @ n
    along = (centres - c) @ t
    lo, hi = centres.min(axis=0) - 0.5 * h_elem, centres.max(axis=0) + 0.5 * h_elem
    chord = _chord(c, t, lo, hi)
    h = float(np.percentile(w[mask], PEAK_QUANTILE))
    reach = float(np.max(np.abs(dist[mask]))) + h_elem
    half = (w >= 0.5 * h) & (np.abs(dist) <= reach)
    width = float(areas[half].sum() / chord) if chord > 0 else math.nan
    width_moment = math.sqrt(12.0 * lam[0])
    out.update(verdict="band", band=True, peak_level=h, chord_m=chord,
               width_m=width, width_elements=width / h_elem,
               width_moment_m=width_moment, width_moment_elements=width_moment / h_elem,
               profile_distance_m=dist, profile_along_m=along, half_mask=half,
               normal=[float(n[0]), float(n[1])], direction=[float(t[0]), float(t[1])])
    if dvol is not None:
        out.update(_inside_outside(areas, dvol, mask))
    return out


# --------------------------------------------------------------------------- angles

def _sin_psi(r: float) -> float:
    return r / (2.0 + r) if math.isfinite(r) and 2.0 + r != 0 else math.nan


def _asin_deg(s: float) -> float:
    return math.degrees(math.asin(s)) if math.isfinite(s) and -1.0 <= s <= 1.0 else math.nan


def angles(phi_deg: float, psi_deg: float) -> dict:
    """The band angles from the σ3 direction [°]: Mohr–Coulomb, Roscoe, Arthur."""
    return {"phi_deg": phi_deg, "psi_deg": psi_deg,
            "mohr_coulomb_deg": 45.0 + phi_deg / 2.0,
            "roscoe_deg": 45.0 + psi_deg / 2.0,
            "arthur_deg": 45.0 + (phi_deg + psi_deg) / 4.0}


def friction_dilatancy(eps1, sigma1, sigma3, eps_v, window: float = PSI_WINDOW) -> dict:
    """φ at the peak of q = σ1 − σ3 and ψ from the slope of εv(ε1) (dilation > 0) over
    ``window`` of ε1 after the peak (compression positive σ and ε1)."""
    eps1, sigma1, sigma3, eps_v = (np.asarray(a, dtype=float) for a in (eps1, sigma1, sigma3, eps_v))
    q = sigma1 - sigma3
    k = int(np.nanargmax(q))
    phi = _asin_deg(q[k] / (sigma1[k] + sigma3[k]))
    sel = (eps1 >= eps1[k]) & (eps1 <= eps1[k] + window) & np.isfinite(eps_v)
    sel[k] = np.isfinite(eps_v[k])
    if sel.sum() >= 2 and np.ptp(eps1[sel]) > 0:
        r = float(np.polyfit(eps1[sel], eps_v[sel], 1)[0])
    else:
        r = math.nan
    psi = _asin_deg(_sin_psi(r))
    return {"peak_q_Pa": float(q[k]), "peak_eps1": float(eps1[k]), "dilatancy_rate": r,
            "psi_points": int(sel.sum()), **angles(phi, psi)}


def rev_curve_angles(path, window: float = PSI_WINDOW) -> dict:
    """φ, ψ and the angles of a standalone REV biaxial ``curve.csv`` (rev.loading
    CURVE_COLUMNS: eps_xx axial, eps_yy = 0, σzz = −σ3)."""
    import csv
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
        col = lambda k: np.array([float(r[k]) for r in rows])
        exx, eyy, ezz = col("eps_xx"), col("eps_yy"), col("eps_zz")
        sxx, szz = col("sig_xx"), col("sig_zz")
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise BandError(f"--rev-curve {path}: not a REV biaxial curve.csv ({exc})") from None
    if len(rows) < 3:
        raise BandError(f"--rev-curve {path}: {len(rows)} rows, too few for a curve")
    out = friction_dilatancy(-exx, -sxx, -szz, exx + eyy + ezz, window)
    out["source"] = f"REV biaxial curve {path}"
    return out


# --------------------------------------------------------------------------- the run

class RunFields:
    """A run folder's records and fields (what is readable of a killed one)."""

    def __init__(self, folder):
        import h5py

        from coupling.figures import read_run
        self.folder = Path(folder)
        try:
            self.run = read_run(self.folder)
        except ValueError as exc:
            raise BandError(str(exc)) from None
        h5 = self.folder / "fields.h5"
        if not h5.is_file():
            raise BandError(f"{self.folder} has no fields.h5 (was [output] xdmf off?)")
        try:
            self._h5 = h5py.File(h5, "r")
            self.points = self._h5["mesh/points"][()][:, :2]
            self.cells = self._h5["mesh/cells"][()]
        except (OSError, KeyError) as exc:
            raise BandError(f"{h5} cannot be read ({exc})") from None
        written = set()
        for name in self._h5.keys():
            if name.startswith("step") and name[4:].isdigit() \
                    and "displacement" in self._h5[name]:
                written.add(int(name[4:]))
        self.rows = {int(r["step"]): r for r in self.run.steps if int(r["step"]) in written}
        if not self.rows:
            raise BandError(f"{self.folder}: no step is in both steps.csv and fields.h5")
        self.steps = sorted(self.rows)
        self.centres, self.areas = element_geometry(self.points, self.cells)
        self.case = self.run.case

    def close(self):
        self._h5.close()

    def displacement(self, step: int) -> np.ndarray:
        return self._h5[f"step{step}/displacement"][()][:, :2]

    def strain(self, step: int) -> np.ndarray:
        return element_strains(self.points, self.cells, self.displacement(step))

    def cell_fields(self, step: int) -> list[str]:
        return sorted(k for k in self._h5[f"step{step}"].keys() if k not in ("displacement",))

    def cell_field(self, step: int, name: str) -> np.ndarray:
        return self._h5[f"step{step}/{name}"][()]

    def strain_pct(self, step: int) -> float:
        return -100.0 * float(self.rows[step]["axial_strain"])

    def reaction(self, step: int) -> float:
        return -float(self.rows[step]["top_reaction"])


def key_steps(steps: list[int], reaction: dict) -> dict:
    """{"peak", "mid", "end"}: the step of the largest reaction (``reaction[s]`` > 0 in
    compression), the first after it with half of the largest fall after it, the last."""
    peak = max(steps, key=lambda s: reaction[s])
    end = steps[-1]
    after = [s for s in steps if s > peak]
    mid = end
    if after:
        fall = reaction[peak] - min(reaction[s] for s in after)
        if fall > 0:
            mid = next(s for s in after if reaction[peak] - reaction[s] >= 0.5 * fall)
    return {"peak": peak, "mid": mid, "end": end}


def run_angles(fields: RunFields, sigma3: float | None, window: float) -> dict:
    """φ, ψ of the run's global curve (module docstring)."""
    width = float(np.ptp(fields.points[:, 0]))
    if sigma3 is None:
        loading = fields.case.get("loading", {}) if isinstance(fields.case, dict) else {}
        sigma3 = loading.get("confining_pressure")
        if not isinstance(sigma3, (int, float)):
            raise BandError(f"{fields.folder}: no confining pressure in case.toml; pass --sigma3")
    steps = fields.steps
    eps1 = np.array([-float(fields.rows[s]["axial_strain"]) for s in steps])
    sigma1 = np.array([fields.reaction(s) / width for s in steps])
    area = fields.areas.sum()
    eps_v = np.array([float(np.sum(fields.areas * volumetric(fields.strain(s))) / area)
                      for s in steps])
    out = friction_dilatancy(eps1, sigma1, np.full(eps1.size, float(sigma3)), eps_v, window)
    out["source"] = f"the run's global curve (σ1 = −reaction/width, σ3 = {sigma3:.4g} Pa, " \
                    f"εv = mean element εv)"
    return out


# --------------------------------------------------------------------------- figures

def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _polys(fields: RunFields, step: int, scale: float) -> np.ndarray:
    xy = fields.points + scale * fields.displacement(step)
    return xy[fields.cells]


def reaction_figure(fields: RunFields, keys: dict, path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    s = fields.steps
    ax.plot([fields.strain_pct(k) for k in s], [1e-6 * fields.reaction(k) for k in s], "o-", ms=3)
    for (name, step), mk in zip(keys.items(), ("v", "s", "D")):
        ax.plot(fields.strain_pct(step), 1e-6 * fields.reaction(step), mk, ms=9, mfc="none",
                mew=1.5, label=f"{name} (step {step})")
    ax.set_xlabel("−axial strain [%]")
    ax.set_ylabel("−top reaction [MN/m]")
    ax.set_title(f"{fields.run.name} — reaction vs axial strain\n{fields.run.parameters}",
                 fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def maps_figure(fields: RunFields, keys: dict, values: dict, label: str, path: Path,
                scale: float) -> None:
    """One field at the key steps, element-wise on the deformed mesh, one colour scale."""
    from matplotlib.collections import PolyCollection
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 4.6))
    vmin = min(float(np.nanmin(v)) for v in values.values())
    vmax = max(float(np.nanmax(v)) for v in values.values())
    for ax, (name, step) in zip(np.atleast_1d(axes), keys.items()):
        pc = PolyCollection(_polys(fields, step, scale), array=np.asarray(values[name]),
                            cmap="magma", edgecolors="face", linewidths=0.2)
        pc.set_clim(vmin, vmax)
        ax.add_collection(pc)
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_title(f"{name}: step {step}, {fields.strain_pct(step):.2f} %", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(pc, ax=list(np.atleast_1d(axes)), shrink=0.8, label=label)
    fig.suptitle(f"{fields.run.name} — {label} (deformed mesh ×{scale:g})", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def band_figure(fields: RunFields, step: int, ref: int, w: np.ndarray, m: dict,
                path: Path) -> None:
    from matplotlib.collections import PolyCollection
    plt = _pyplot()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9, 4.6), gridspec_kw={"width_ratios": [1, 1.4]})
    polys = fields.points[fields.cells]
    pc = PolyCollection(polys, array=w, cmap="viridis", edgecolors="face", linewidths=0.2)
    ax.add_collection(pc)
    mask = m["mask"]
    if mask.any():
        ax.add_collection(PolyCollection(polys[mask], facecolors="none", edgecolors="w",
                                         linewidths=0.8))
    fig.colorbar(pc, ax=ax, shrink=0.8, label="ε_d of the increment since the peak")
    title = f"step {step} − step {ref}: {m['verdict']}"
    if m["band"]:
        c, t, n = np.array(m["centre_m"]), np.array(m["direction"]), np.array(m["normal"])
        s = np.linspace(-m["chord_m"] / 2, m["chord_m"] / 2, 2)
        for off, style in ((0.0, "r-"), (m["width_m"] / 2, "r--"), (-m["width_m"] / 2, "r--")):
            ax.plot(c[0] + s * t[0] + off * n[0], c[1] + s * t[1] + off * n[1], style, lw=1)
        title = (f"step {step} − step {ref}: θ = {m['angle_deg']:.1f}° from σ3 (x), "
                 f"width {1e3 * m['width_m']:.2g} mm = {m['width_elements']:.2g} el., "
                 f"L = {m['localisation_index']:.2f}")
        d = m["profile_distance_m"]
        near = np.abs(m["profile_along_m"]) <= m["chord_m"] / 2
        ax2.plot(1e3 * d[near], w[near], ".", ms=4, color="0.5", label="elements")
        ax2.plot(1e3 * d[mask], w[mask], "o", ms=4, mfc="none", color="tab:red",
                 label="band elements")
        ax2.axhline(0.5 * m["peak_level"], color="tab:blue", lw=0.8, label="half of h")
        ax2.axvspan(-0.5e3 * m["width_m"], 0.5e3 * m["width_m"], color="tab:red", alpha=0.1,
                    label="measured width")
        ax2.legend(fontsize=7)
    ax2.axhline(m.get("threshold", 0.0), color="k", lw=0.6, ls=":")
    ax2.set_xlabel("distance from the band line [mm]")
    ax2.set_ylabel("ε_d increment")
    ax2.grid(alpha=0.3)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    fig.suptitle(f"{fields.run.name}\n{title}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- analysis

def _public(m: dict) -> dict:
    return {k: v for k, v in m.items() if not isinstance(v, np.ndarray)}


def analyse(run_dir, out, *, sigma3: float | None = None, rev_curve=None,
            threshold_std: float = THRESHOLD_STD, psi_window: float = PSI_WINDOW,
            deform_scale: float = 1.0) -> dict:
    """Analyse run folder ``run_dir`` into folder ``out``; returns what band.json holds."""
    fields = RunFields(run_dir)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        reaction = {s: fields.reaction(s) for s in fields.steps}
        keys = key_steps(fields.steps, reaction)
        summary = fields.run.folder / "summary.json"
        finished = None
        if summary.is_file():
            try:
                finished = json.loads(summary.read_text()).get("message")
            except (OSError, ValueError):
                pass
        result = {"run": str(fields.run.folder), "name": fields.run.name,
                  "parameters": fields.run.parameters,
                  "run_status": finished or "no summary.json: the run was killed or is running",
                  "steps": {k: {"step": s, "axial_strain_pct": fields.strain_pct(s),
                                "reaction_N_per_m": -reaction[s]} for k, s in keys.items()},
                  "conventions": {
                      "angle": "θ from the horizontal x axis (the σ3 direction; σ1 along y); "
                               "θ = |θ_signed|, θ_signed in (−90, 90], > 0 rising to the right",
                      "deviatoric": "√(2/3 e:e), plane strain εzz = 0, of the strain increment "
                                    "since the peak, at element centres",
                      "volumetric": "εxx + εyy, dilation > 0"}}
        figures = ["reaction.png"]
        reaction_figure(fields, keys, out / "reaction.png")
        strains = {k: fields.strain(s) for k, s in keys.items()}
        maps_figure(fields, keys, {k: deviatoric_invariant(e) for k, e in strains.items()},
                    "deviatoric strain ε_d (total)", out / "maps_deviatoric.png", deform_scale)
        figures.append("maps_deviatoric.png")
        available = fields.cell_fields(keys["end"])
        wanted = [d for d in REV_DIAGNOSTICS if d in available]
        missing = [d for d in REV_DIAGNOSTICS if d not in available]
        substitutes = [] if wanted else [d for d in OTHER_DIAGNOSTICS if d in available]
        for name in wanted + substitutes:
            maps_figure(fields, keys, {k: fields.cell_field(s, name) for k, s in keys.items()},
                        name, out / f"maps_{name}.png", deform_scale)
            figures.append(f"maps_{name}.png")
        result["diagnostics"] = {"drawn": wanted + substitutes, "missing": missing,
                                 "in_fields": available}
        bands = {}
        ref = strains["peak"]
        for which in ("mid", "end"):
            step = keys[which]
            if step == keys["peak"]:
                bands[which] = {"band": False, "step": step,
                                "verdict": "not measured: no step after the peak"}
                continue
            inc = strains[which] - ref
            w = deviatoric_invariant(inc)
            m = measure_band(fields.centres, fields.areas, w, volumetric(inc), threshold_std)
            band_figure(fields, step, keys["peak"], w, m, out / f"band_{which}.png")
            figures.append(f"band_{which}.png")
            bands[which] = {"step": step, "reference_step": keys["peak"], **_public(m)}
        result["band"] = bands
        ang = {"run": run_angles(fields, sigma3, psi_window)}
        if rev_curve is not None:
            ang["rev"] = rev_curve_angles(rev_curve, psi_window)
        result["angles"] = ang
        result["figures"] = figures
    finally:
        fields.close()
    _write(out / "band.json", json.dumps(result, indent=2, default=_json_default) + "\n")
    _write(out / "band.md", report(result))
    return result


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x))


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _f(x, fmt=".3g") -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def report(r: dict) -> str:
    lines = [f"# Band study: {r['name']}", "", f"Run `{r['run']}`: {r['parameters']}.",
             f"Status: {r['run_status']}.", "",
             "| step | which | −axial strain [%] | −reaction [MN/m] |", "|---|---|---|---|"]
    for k, s in r["steps"].items():
        lines.append(f"| {s['step']} | {k} | {s['axial_strain_pct']:.3f} | "
                     f"{-1e-6 * s['reaction_N_per_m']:.4g} |")
    lines += ["", "## The band (deviatoric strain increment since the peak)", "",
              "Conventions: " + "; ".join(f"{k}: {v}" for k, v in r["conventions"].items()) + ".",
              "", "| | mid-softening | end |", "|---|---|---|"]
    rows = [("step", "step", "d"), ("verdict", "verdict", "s"),
            ("threshold rule", "threshold_rule", "s"),
            ("band elements", "n_band_elements", "d"),
            ("band area fraction f", "band_area_fraction", ".3f"),
            ("localisation index L", "localisation_index", ".3f"),
            ("concentration L/f", "concentration", ".2f"), ("elongation", "elongation", ".2f"),
            ("θ from σ3 (x) [°]", "angle_deg", ".1f"), ("θ signed [°]", "angle_signed_deg", ".1f"),
            ("width [mm]", "width_m", "mm"), ("width [elements]", "width_elements", ".2f"),
            ("√12·std width [mm]", "width_moment_m", "mm"),
            ("εv increment inside", "volumetric_inside", ".3e"),
            ("εv increment outside", "volumetric_outside", ".3e")]
    for label, key, fmt in rows:
        cells = []
        for which in ("mid", "end"):
            v = r["band"].get(which, {}).get(key)
            if v is None:
                cells.append("–")
            elif fmt == "mm":
                cells.append(_f(1e3 * v))
            elif fmt in ("s", "d"):
                cells.append(str(v))
            else:
                cells.append(_f(v, fmt))
        lines.append(f"| {label} | {' | '.join(cells)} |")
    lines += ["", "## Predicted angles (from the σ3 direction)", "",
              "| source | φ [°] | ψ [°] | dεv/dε1 | Mohr–Coulomb 45+φ/2 | Roscoe 45+ψ/2 | "
              "Arthur 45+(φ+ψ)/4 |", "|---|---|---|---|---|---|---|"]
    for a in r["angles"].values():
        lines.append(f"| {a['source']} | {_f(a['phi_deg'], '.1f')} | {_f(a['psi_deg'], '.1f')} | "
                     f"{_f(a['dilatancy_rate'])} | {_f(a['mohr_coulomb_deg'], '.1f')} | "
                     f"{_f(a['roscoe_deg'], '.1f')} | {_f(a['arthur_deg'], '.1f')} |")
    d = r["diagnostics"]
    lines += ["", "## Maps", "", f"Drawn: deviatoric strain, {', '.join(d['drawn']) or 'no diagnostic'}."]
    if d["missing"]:
        lines.append(f"Missing from fields.h5: {', '.join(d['missing'])} (the run's cell fields: "
                     f"{', '.join(d['in_fields'])}).")
    lines += [""] + [f"![{f}]({f})" for f in r["figures"]]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- --tiny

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


BAND_CASE = Path(__file__).with_name("biaxial_band.toml")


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


# --------------------------------------------------------------------------- CLI

def compare(run_dirs, at_pct, threshold_std: float = THRESHOLD_STD) -> list[dict]:
    """Mesh dependence at common strains: per run folder and per axial strain in ``at_pct``
    [%], the first step at or past it (None beyond the run's reach): its strain, reaction /
    the run's peak, and the band of the increment since the peak (:func:`measure_band`:
    verdict, angle, width in mm and in elements); plus the run's peak, the softening slope
    (least squares over the 0.5 % after the peak, in units of the peak's secant σ/ε) and the
    element size. One dict per run."""
    from cases.tradeoff import post_peak
    rows = []
    for d in run_dirs:
        fields = RunFields(d)
        try:
            reaction = {s: fields.reaction(s) for s in fields.steps}
            peak = max(fields.steps, key=lambda s: reaction[s])
            eps = np.array([fields.strain_pct(s) / 100.0 for s in fields.steps])
            q = np.array([reaction[s] for s in fields.steps])
            slope = post_peak(eps, q, eps, q)["softening_slope"]
            ref = fields.strain(peak)
            mesh = fields.case.get("mesh", {}) if isinstance(fields.case, dict) else {}
            row = {"run": str(fields.folder), "name": fields.run.name,
                   "mesh": f"{mesh.get('nx', '?')}×{mesh.get('ny', '?')}",
                   "element_size_m": math.sqrt(fields.areas.sum() / fields.areas.size),
                   "peak_N_per_m": -reaction[peak], "peak_strain_pct": fields.strain_pct(peak),
                   "reached_pct": fields.strain_pct(fields.steps[-1]),
                   "softening_slope": slope, "at": []}
            for a in at_pct:
                step = next((s for s in fields.steps if fields.strain_pct(s) >= a - 1e-9), None)
                if step is None or step <= peak:
                    row["at"].append({"target_pct": a, "step": step, "reached": False,
                                      "before_peak": step is not None})
                    continue
                inc = fields.strain(step) - ref
                m = measure_band(fields.centres, fields.areas, deviatoric_invariant(inc),
                                 volumetric(inc), threshold_std)
                row["at"].append({"target_pct": a, "step": step, "reached": True,
                                  "strain_pct": fields.strain_pct(step),
                                  "reaction_over_peak": reaction[step] / reaction[peak],
                                  **{k: v for k, v in _public(m).items() if k in (
                                      "band", "verdict", "angle_deg", "width_m",
                                      "width_elements", "localisation_index", "crossed",
                                      "volumetric_inside", "volumetric_outside")}})
            rows.append(row)
        finally:
            fields.close()
    return rows


def compare_report(rows) -> str:
    """Markdown of :func:`compare`: one line per run and common strain."""
    lines = ["| run | mesh | element [mm] | peak [MN/m] at | softening slope | strain | "
             "reaction / peak | band | θ [°] | width [mm] | width [elements] | L |",
             "|" + "---|" * 12]
    for r in rows:
        for a in r["at"]:
            head = (f"| {r['name']} | {r['mesh']} | {1e3 * r['element_size_m']:.3g} | "
                    f"{r['peak_N_per_m'] / 1e6:.2f} at {r['peak_strain_pct']:.2f} % | "
                    f"{_f(r['softening_slope'])} | ")
            if not a["reached"]:
                why = ("at or before the peak: no increment since it" if a.get("before_peak")
                       else f"not reached (the run ends at {r['reached_pct']:.2f} %)")
                lines.append(head + f"{a['target_pct']:g} %: {why} | — | — | — | — | — | — |")
                continue
            band = "yes" if a.get("band") else a.get("verdict", "no")
            if a.get("crossed"):
                b1, b2 = a["crossed"]
                lines.append(head + f"{a['strain_pct']:.3g} % | {a['reaction_over_peak']:.3f} | "
                             f"X (two conjugate branches) | {b1['angle_deg']:.1f} / "
                             f"{b2['angle_deg']:.1f} | {1e3 * b1['width_moment_m']:.3g} / "
                             f"{1e3 * b2['width_moment_m']:.3g} (moment) | "
                             f"{b1['width_moment_elements']:.2f} / "
                             f"{b2['width_moment_elements']:.2f} | "
                             f"{_f(a.get('localisation_index'), '.2f')} |")
                continue
            lines.append(head + f"{a['strain_pct']:.3g} % | {a['reaction_over_peak']:.3f} | {band} | "
                         f"{_f(a.get('angle_deg'), '.1f')} | "
                         f"{_f(1e3 * a['width_m'] if a.get('width_m') is not None else None)} | "
                         f"{_f(a.get('width_elements'), '.2f')} | "
                         f"{_f(a.get('localisation_index'), '.2f')} |")
    return "\n".join(lines) + "\n"


def parse(argv=None):
    p = argparse.ArgumentParser(prog="python -m cases.band_study", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", nargs="?", help="a run folder of fe2dem run")
    p.add_argument("--out", required=True, help="folder for the figures, band.json, band.md")
    p.add_argument("--rev-curve", default=None,
                   help="curve.csv of fe2dem rev biaxial ... --out DIR (φ, ψ of the REV)")
    p.add_argument("--sigma3", type=float, default=None,
                   help="σ3 [Pa] for φ from the run's curve (default: the case's)")
    p.add_argument("--threshold-std", type=float, default=THRESHOLD_STD,
                   help=f"band elements: increment > mean + K std (default {THRESHOLD_STD:g})")
    p.add_argument("--psi-window", type=float, default=PSI_WINDOW,
                   help=f"axial strain after the peak for dεv/dε1 (default {PSI_WINDOW:g})")
    p.add_argument("--deform-scale", type=float, default=1.0,
                   help="displacement magnification of the maps (default 1)")
    p.add_argument("--tiny", action="store_true",
                   help="make a tiny analytic run (softening, weak zone) in OUT/run and analyse it")
    p.add_argument("--tiny-rev", action="store_true",
                   help="run cases/biaxial_band.toml shrunk (2x4 mesh, 40-sphere REVs, to 1.6 %%) "
                        "in OUT/run and analyse it")
    p.add_argument("--compare", nargs="+", default=None, metavar="RUN_DIR",
                   help="mesh dependence: compare these run folders at the strains of --at "
                        "(OUT/compare.md, OUT/compare.json)")
    p.add_argument("--at", type=float, nargs="+", default=[1.5, 2.5], metavar="PCT",
                   help="common axial strains [%%] of --compare (default 1.5 2.5)")
    args = p.parse_args(argv)
    if args.compare is not None:
        if args.tiny or args.tiny_rev or args.run_dir is not None:
            p.error("--compare takes its run folders itself: no RUN_DIR, no --tiny, no --tiny-rev")
        ignored = [flag for flag, value, default in (
            ("--rev-curve", args.rev_curve, None), ("--sigma3", args.sigma3, None),
            ("--psi-window", args.psi_window, PSI_WINDOW),
            ("--deform-scale", args.deform_scale, 1.0)) if value != default]
        if ignored:
            p.error(f"--compare measures bands only and does not use {', '.join(ignored)}")
        if not all(math.isfinite(a) and a > 0 for a in args.at):
            p.error(f"--at = {args.at} is out of range: valid is > 0 (%)")
    elif int(args.tiny) + int(args.tiny_rev) + int(args.run_dir is not None) != 1:
        p.error("give RUN_DIR, --tiny or --tiny-rev (one of them)")
    for name in ("threshold_std", "psi_window", "deform_scale"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0 and (v > 0 or name != "psi_window")):
            p.error(f"--{name.replace('_', '-')} = {v} is out of range: valid is "
                    f"{'> 0' if name == 'psi_window' else '>= 0'}")
    if args.sigma3 is not None and not (math.isfinite(args.sigma3) and args.sigma3 > 0):
        p.error(f"--sigma3 = {args.sigma3} is out of range: valid is > 0 Pa")
    return args


def main(argv=None) -> int:
    args = parse(argv)
    out = Path(args.out)
    if args.compare is not None:
        try:
            rows = compare(args.compare, args.at, args.threshold_std)
        except (BandError, ValueError, OSError) as exc:
            print(f"band_study: error: {exc}", file=sys.stderr)
            return 2
        out.mkdir(parents=True, exist_ok=True)
        text = compare_report(rows)
        _write(out / "compare.md", text)
        _write(out / "compare.json", json.dumps(rows, indent=2, default=_json_default) + "\n")
        print(text, end="")
        return 0
    try:
        run_dir = (run_tiny(out / "run") if args.tiny else
                   run_tiny_rev(out / "run") if args.tiny_rev else Path(args.run_dir))
        r = analyse(run_dir, out, sigma3=args.sigma3, rev_curve=args.rev_curve,
                    threshold_std=args.threshold_std, psi_window=args.psi_window,
                    deform_scale=args.deform_scale)
    except (BandError, ValueError, OSError) as exc:
        print(f"band_study: error: {exc}", file=sys.stderr)
        return 2
    end = r["band"]["end"]
    what = (f"θ = {end['angle_deg']:.1f}° from σ3, width {1e3 * end['width_m']:.3g} mm "
            f"({end['width_elements']:.2f} elements), L = {end['localisation_index']:.2f}"
            if end.get("band") else end["verdict"])
    print(f"end step {end['step']}: {what}; see {out / 'band.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

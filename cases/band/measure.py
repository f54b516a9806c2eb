"""Measuring the band (the definitions are in cases/band_study.py's docstring, the help
of ``python -m cases.band_study``): element strains from a run's vertex displacements,
the deviatoric and volumetric invariants, the band of an increment field (threshold, the
principal-axis fit, angle, width, an X of two conjugate branches, the volumetric strain
inside and outside), the friction and dilatancy angles and their predicted band angles,
and a run folder's records and fields (:class:`RunFields`)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

THRESHOLD_STD = 1.0    # band elements: w > mean + K std
MIN_CONCENTRATION = 2.0  # C = L / f at least this for a band
MIN_ELONGATION = 3.0   # sqrt(λ1/λ2) at least this for a band
MIN_ELEMENTS = 3
PEAK_QUANTILE = 90.0   # h: this percentile of w over the band elements
PSI_WINDOW = 0.005     # axial strain after the peak over which dεv/dε1 is fitted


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
    width_moment = math.sqrt(12.0 * max(lam[0], 0.0))  # 0 for collinear centres (λ ≈ −1e-20)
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

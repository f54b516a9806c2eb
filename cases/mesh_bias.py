"""Does the mesh decide the REV band? The band case on meshes whose element diagonals lie
at different angles, side by side (issue 31, item 4).

Every run is ``cases/biaxial_band.toml`` — its REVs (χ* = 3, a pool of 16 packings drawn
at random per Gauss point: the imperfection), σ3, platens and the certified solver with
its tolerances — on another mesh of the same 0.05 × 0.1 m specimen, loaded to ``--to``.
A mesh is named ``NXxNY`` (Q1, structured: the diagonal of its hx × hy cells lies at
atan(hy/hx) from the σ3 direction x), ``tNXxNY`` (T3 on the structured grid, every cell
split along the same diagonal) or ``jNXxNY`` (T3 on the jittered layout of
:mod:`fem.mesh`: the same nodes moved at random, no common diagonal — the unstructured
control; ``mesh_seed`` 0). ``--seeds`` repeats each mesh with other packing pools and
assignments (``material.seed``), so that an angle's spread between pools is measured
beside its change between meshes.

Per run and common strain (``--at``, % of axial strain, after every run's peak) the band of
the deviatoric strain increment since the peak is measured by
:func:`cases.band.analysis.compare` (the band study's definitions: threshold, PCA line,
width at half maximum; an X of two conjugate branches is reported with both angles and
their mean). Written into ``--out``:

- ``runs/<mesh>[_s<seed>]/``: the run folders (``fe2dem run``; a killed study continues
  where it stopped: finished runs are kept, the others resume from their checkpoints);
- ``bias.csv`` (columns :data:`COLUMNS`), ``bias.md``: the table, and per strain the
  least-squares slope of the band angle against the element-diagonal angle over the
  structured runs with a band (1: the mesh decides; 0: it does not), its standard error,
  the spread between seeds, the jittered runs beside them, and the angles the material
  itself predicts (the REV's bifurcation angle, ``cases/bifurcation_results``; the run's
  own Mohr–Coulomb / Roscoe / Arthur angles, and the REV envelope's), and a control:
  synthetic bands of known angle on the same meshes, measured the same way
  (:func:`measurement_control`), for the slope the measurement alone gives;
- ``angle_vs_diagonal.png``, ``maps.png`` (the increment since the peak on every mesh,
  side by side, one row per common strain).

Usage::

    python -m cases.mesh_bias --out DIR [--meshes 4x12 4x8 4x6 6x8 j6x12] [--to 0.02]
        [--particles 100] [--seeds 0] [--platens rough] [--at 1.25 1.5 2.0] [--jobs 2]
    python -m cases.mesh_bias --out DIR --report-only [--meshes ...] [--seeds ...]
        # the tables of the runs in DIR (whatever --to each was run with)
    python -m cases.mesh_bias --tiny --out DIR   # 2x4 and j2x4, 40-sphere REVs, to 1.6 %

Cost: as the band case per Gauss point; a 4×8 Q1 run (128 REVs of 100 spheres) to 2 %
takes about 18 min on one core (``cases/band_results/4x8_certified``).
"""
from __future__ import annotations

import argparse
import csv
import math
import re
import sys
import tomllib
from pathlib import Path

import numpy as np

BAND_CASE = Path(__file__).with_name("biaxial_band.toml")
BIFURCATION = Path(__file__).with_name("bifurcation_results") / "p100_chi3" / "bifurcation.csv"
#: standalone REV biaxial curves of the band case's REV (100 spheres, packing 0, χ* = 3) at
#: σ3 = 10, 20 and 30 MPa: the envelope's φ and c, and ψ after the peak at 20 MPa
REV_CURVES = tuple(Path(__file__).with_name("band_results") / f for f in
                   ("rev_curve_10MPa.csv", "rev_curve.csv", "rev_curve_30MPa.csv"))
DEFAULT_MESHES = ("4x12", "4x8", "4x6", "6x8", "j6x12")
COLUMNS = ("run", "mesh", "layout", "element", "nx", "ny", "seed", "platens", "particles",
           "h_m", "diagonal_deg", "target_pct", "strain_pct", "reaction_over_peak", "band",
           "verdict", "angle_deg", "angle_branch_1_deg", "angle_branch_2_deg", "width_m",
           "width_elements", "localisation_index", "peak_MN_per_m", "peak_strain_pct",
           "softening_slope", "phi_deg", "psi_deg", "mohr_coulomb_deg", "roscoe_deg",
           "arthur_deg", "reached_pct", "post_peak_converged", "post_peak_steps",
           "evaluations", "wall_s")
_MESH = re.compile(r"^([tj]?)(\d+)x(\d+)$")


class StudyError(RuntimeError):
    """A study that cannot go on: its message says why."""


def parse_mesh(spec: str) -> dict:
    """``NXxNY`` / ``tNXxNY`` / ``jNXxNY`` → the ``[mesh]`` keys (module doc)."""
    m = _MESH.match(spec)
    if not m or int(m.group(2)) < 1 or int(m.group(3)) < 1:
        raise ValueError(f"--meshes {spec!r}: valid is NXxNY (Q1), tNXxNY (T3, structured) "
                         f"or jNXxNY (T3, jittered), NX and NY integers >= 1")
    prefix, nx, ny = m.group(1), int(m.group(2)), int(m.group(3))
    return {"element": "Q1" if prefix == "" else "T3",
            "layout": "jittered" if prefix == "j" else "structured", "nx": nx, "ny": ny}


def diagonal_angle(mesh: dict, width: float, height: float) -> float:
    """The element diagonal's angle [°] from x of a structured mesh; NaN for a jittered one."""
    if mesh["layout"] != "structured":
        return math.nan
    return math.degrees(math.atan2(height / mesh["ny"], width / mesh["nx"]))


def study_case(spec: str, seed: int, to: float, particles: int, platens: str,
               base_text: str | None = None, realizations: int | None = None) -> dict:
    """The resolved case of one run: the band case on mesh ``spec`` (module doc)."""
    from coupling.case import resolve_case
    raw = tomllib.loads(base_text if base_text is not None else
                        BAND_CASE.read_text(encoding="utf-8"))
    mesh = parse_mesh(spec)
    raw["name"] = run_name(spec, seed)
    raw["mesh"].update(mesh)
    raw["material"].update(particles=int(particles), seed=int(seed))
    if realizations is not None:
        raw["material"]["realizations"] = int(realizations)
    raw["loading"].update(axial_strain=[-abs(float(to))], platens=platens)
    raw.setdefault("output", {}).update(xdmf=True, figures=False)
    return resolve_case(raw)


def run_name(spec: str, seed: int) -> str:
    return spec if seed == 0 else f"{spec}_s{seed}"


def plan(meshes, seeds, to, particles, platens, out: Path, realizations=None,
         check: bool = True) -> list[dict]:
    """Every run of the study with its folder, case and state (``check`` False: no state,
    for reading runs whose ``--to`` differed)."""
    from cases.chi.design import folder_state
    runs = []
    for seed in seeds:
        for spec in meshes:
            case = study_case(spec, seed, to, particles, platens, realizations=realizations)
            folder = out / "runs" / run_name(spec, seed)
            runs.append(dict(name=run_name(spec, seed), spec=spec, seed=seed, case=case,
                             folder=folder,
                             state=folder_state(folder, case) if check else "read"))
    return runs


# --------------------------------------------------------------------------- measuring

def _run_costs(folder: Path) -> dict:
    with open(folder / "steps.csv", newline="") as fh:
        steps = [r for r in csv.DictReader(fh) if int(r["step"]) > 0]
    reaction = [-float(r["top_reaction"]) for r in steps]
    peak = int(np.argmax(reaction)) if steps else 0
    post = steps[peak + 1:]
    return {"post_peak_steps": len(post),
            "post_peak_converged": sum(r["reason"].startswith("CONVERGED") for r in post),
            "evaluations": sum(int(r["material_evaluations"]) for r in steps),
            "wall_s": sum(float(r["wall_time"]) for r in steps)}


def _predicted(folder: Path) -> dict:
    """φ, ψ of the run's own global curve and the Mohr–Coulomb, Roscoe and Arthur angles
    from them (:func:`cases.band.measure.run_angles`: φ at the peak of q, ψ over
    :data:`cases.band.measure.PSI_WINDOW` of axial strain after it)."""
    from cases.band.measure import PSI_WINDOW, RunFields, run_angles
    f = RunFields(folder)
    try:
        a = run_angles(f, None, PSI_WINDOW)
    finally:
        f.close()
    return {k: a[k] for k in ("phi_deg", "psi_deg", "mohr_coulomb_deg", "roscoe_deg",
                              "arthur_deg")}


def measure(runs: list[dict], at_pct) -> list[dict]:
    """One row (:data:`COLUMNS`) per run and common strain."""
    from cases.band.analysis import compare
    from cases.band.measure import BandError
    rows = []
    for r in runs:
        r.pop("unread", None)
        if not (r["folder"] / "fields.h5").is_file():
            r["unread"] = "no fields.h5 yet"
            continue
        case = r["case"]
        m = case["mesh"]
        try:
            [c] = compare([r["folder"]], at_pct)
            costs = {**_run_costs(r["folder"]), **_predicted(r["folder"])}
        except BandError as exc:  # a run still writing holds its fields.h5 locked
            r["unread"] = str(exc)
            continue
        for a in c["at"]:
            row = {"run": r["name"], "mesh": r["spec"], "layout": m["layout"],
                   "element": m["element"], "nx": m["nx"], "ny": m["ny"], "seed": r["seed"],
                   "platens": case["loading"]["platens"],
                   "particles": case["material"].get("particles"), "h_m": c["element_size_m"],
                   "diagonal_deg": diagonal_angle(m, m["width"], m["height"]),
                   "target_pct": a["target_pct"], "peak_MN_per_m": c["peak_N_per_m"] / 1e6,
                   "peak_strain_pct": c["peak_strain_pct"],
                   "softening_slope": c["softening_slope"], "reached_pct": c["reached_pct"],
                   **costs}
            if a["reached"]:
                row.update(strain_pct=a["strain_pct"],
                           reaction_over_peak=a["reaction_over_peak"],
                           band=bool(a.get("band")), verdict=a.get("verdict", ""),
                           localisation_index=a.get("localisation_index"))
                if a.get("crossed"):
                    b1, b2 = a["crossed"]
                    row.update(angle_branch_1_deg=b1["angle_deg"],
                               angle_branch_2_deg=b2["angle_deg"],
                               angle_deg=0.5 * (b1["angle_deg"] + b2["angle_deg"]),
                               width_m=0.5 * (b1["width_moment_m"] + b2["width_moment_m"]),
                               width_elements=0.5 * (b1["width_moment_elements"]
                                                     + b2["width_moment_elements"]))
                else:
                    row.update(angle_deg=a.get("angle_deg"), width_m=a.get("width_m"),
                               width_elements=a.get("width_elements"))
            else:
                row.update(verdict="not reached" if not a.get("before_peak")
                           else "at or before the peak")
            rows.append(row)
    return rows


def _measured(row) -> bool:
    return row.get("angle_deg") is not None and np.isfinite(float(row["angle_deg"]))


def slopes(rows: list[dict], bands_only: bool = False) -> list[dict]:
    """Per common strain: the least-squares slope of the band angle against the element
    diagonal's angle over the structured runs with an angle (``bands_only``: with one
    straight band, an X's mean left out), its standard error, and the angles of the
    jittered runs."""
    out = []
    for t in sorted({r["target_pct"] for r in rows}):
        at = [r for r in rows if r["target_pct"] == t and _measured(r)
              and (not bands_only or r.get("band") is True)]
        s = [r for r in at if r["layout"] == "structured"]
        x = np.array([r["diagonal_deg"] for r in s], float)
        y = np.array([r["angle_deg"] for r in s], float)
        fit = {"target_pct": t, "n_structured": len(s), "bands_only": bands_only,
               "diagonals": sorted(set(x.tolist())),
               "jittered_angles": [r["angle_deg"] for r in at if r["layout"] == "jittered"],
               "slope": math.nan, "slope_se": math.nan, "angle_mean": math.nan,
               "angle_std": math.nan}
        if len(s):
            fit["angle_mean"], fit["angle_std"] = float(y.mean()), float(y.std(ddof=1)) \
                if len(s) > 1 else math.nan
        if len(set(x.tolist())) >= 2 and len(s) >= 3:
            A = np.vstack([x, np.ones_like(x)]).T
            coef = np.linalg.lstsq(A, y, rcond=None)[0]
            resid = y - A @ coef
            s2 = float(resid @ resid) / (len(s) - 2)  # len(s) >= 3
            cov = s2 * np.linalg.inv(A.T @ A)
            fit["slope"], fit["slope_se"] = float(coef[0]), float(math.sqrt(cov[0, 0]))
        out.append(fit)
    return out


def material_angle(path: Path = BIFURCATION) -> dict | None:
    """The REV's own band angle (:func:`cases.bifurcation.summary` of the committed
    100-sphere χ* = 3 walk), or None where that file is missing."""
    from cases.bifurcation import summary
    if not path.is_file():
        return None
    with open(path, newline="") as fh:
        rows = [{k: float(v) if k not in ("tangent_status",) else v for k, v in r.items()}
                for r in csv.DictReader(fh)]
    s = summary(rows)
    root = Path(__file__).resolve().parents[1]
    where = Path(path).resolve()
    return {"median_deg": s["median_band_angle_deg"], "range_deg": s["band_angle_range_deg"],
            "source": str(where.relative_to(root)) if where.is_relative_to(root) else str(path)}


def envelope(paths=REV_CURVES) -> dict | None:
    """The REV's Mohr–Coulomb envelope from its peaks at several σ3 (least squares of
    σ1 = N σ3 + 2 c √N, N = (1 + sin φ)/(1 − sin φ)), ψ after the peak of the curve
    nearest 20 MPa (:func:`cases.band.measure.rev_curve_angles`), and the three angles
    from φ_envelope and that ψ; None where a curve is missing."""
    from cases.band.measure import angles, rev_curve_angles
    if not all(Path(p).is_file() for p in paths):
        return None
    s3, s1, psi = [], [], {}
    for p in paths:
        with open(p, newline="") as fh:
            szz = np.array([float(r["sig_zz"]) for r in csv.DictReader(fh)])
        a = rev_curve_angles(p)
        sigma3 = float(-np.median(szz))
        s3.append(sigma3)
        s1.append(sigma3 + a["peak_q_Pa"])
        psi[sigma3] = a["psi_deg"]
    n, intercept = np.polyfit(s3, s1, 1)
    phi = math.degrees(math.asin((n - 1.0) / (n + 1.0)))
    psi20 = psi[min(psi, key=lambda x: abs(x - 20e6))]
    return {"phi_deg": phi, "cohesion_Pa": float(intercept / (2.0 * math.sqrt(n))),
            "sigma3_Pa": s3, **{k: v for k, v in angles(phi, psi20).items()
                                 if k != "phi_deg"}}


#: the control's synthetic bands: true angles [°] from x, and offsets of the centre line
#: from the specimen's centre along x, in element sizes
CONTROL_ANGLES = (40.0, 45.0, 50.0, 55.0, 60.0)
CONTROL_OFFSETS = (-0.5, -0.25, 0.0, 0.25, 0.5)
CONTROL_WIDTH = 2.0  # the synthetic band's full width at half maximum, in element sizes


def measurement_control(meshes, width: float = 0.05, height: float = 0.1,
                        angles=CONTROL_ANGLES, offsets=CONTROL_OFFSETS,
                        fwhm_elements: float = CONTROL_WIDTH) -> list[dict]:
    """What the band measurement itself does on each mesh: a synthetic band of known angle
    (a Gaussian profile of ``fwhm_elements`` element sizes across a straight line through
    the specimen's centre, shifted by ``offsets``), averaged over each element (5×5
    samples of its bilinear or linear map), measured by :func:`cases.band.measure.measure_band`
    as a run's increment is. One dict per mesh and true angle: the mean measured angle
    over the offsets and its range. A measurement that leans to the element diagonals
    shows it here, with no REV in it."""
    from fem.mesh import biaxial_mesh
    from cases.band.measure import element_geometry, measure_band
    xi = (np.arange(5) + 0.5) / 5.0
    out = []
    for spec in meshes:
        m = parse_mesh(spec)
        mesh = biaxial_mesh(width, height, m["nx"], m["ny"], m["element"], m["layout"], 0)
        points, cells = mesh.p.T, mesh.t.T
        centres, areas = element_geometry(points, cells)
        h = math.sqrt(areas.sum() / areas.size)
        xy = points[cells]                                      # (nel, nv, 2)
        a, b = (g.ravel() for g in np.meshgrid(xi, xi, indexing="ij"))
        if cells.shape[1] == 4:  # bilinear: any cyclic vertex order (skfem's is cyclic)
            shape = np.stack([(1 - a) * (1 - b), a * (1 - b), a * b, (1 - a) * b], axis=1)
        else:  # linear, the samples inside the reference triangle
            keep = (a + b) < 1.0
            a, b = a[keep], b[keep]
            shape = np.stack([1 - a - b, a, b], axis=1)
        samples = np.einsum("sv,evc->esc", shape, xy)           # (nel, ns, 2)
        sigma = fwhm_elements * h / (2.0 * math.sqrt(2.0 * math.log(2.0)))
        for theta in angles:
            t = math.radians(theta)
            normal = np.array([-math.sin(t), math.cos(t)])
            got = []
            for off in offsets:
                c = np.array([0.5 * width + off * h, 0.5 * height])
                d = (samples - c) @ normal
                w = np.exp(-0.5 * (d / sigma) ** 2).mean(axis=1)
                band = measure_band(centres, areas, w)
                got.append(band.get("angle_deg", math.nan) if band.get("band") else math.nan)
            got = np.array(got, float)
            out.append({"mesh": spec, "layout": m["layout"],
                        "diagonal_deg": diagonal_angle(m, width, height),
                        "true_deg": theta, "measured_deg": float(np.nanmean(got))
                        if np.isfinite(got).any() else math.nan,
                        "min_deg": float(np.nanmin(got)) if np.isfinite(got).any() else math.nan,
                        "max_deg": float(np.nanmax(got)) if np.isfinite(got).any() else math.nan,
                        "measured_of": f"{int(np.isfinite(got).sum())}/{got.size}"})
    return out


def control_slopes(control: list[dict]) -> list[dict]:
    """Per true angle: the slope of the measured angle against the element diagonal over
    the structured meshes — the slope the measurement alone would report."""
    rows = [dict(target_pct=c["true_deg"], layout=c["layout"], diagonal_deg=c["diagonal_deg"],
                 angle_deg=c["measured_deg"]) for c in control]
    return slopes(rows)


# --------------------------------------------------------------------------- writing

def _fmt(v, spec=".4g") -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else format(v, spec)
    return str(v)


def write_csv(rows, path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in COLUMNS])


def report(rows, fits, material, runs, env=None, control=None) -> str:
    lines = ["# Mesh bias of the REV band (cases/mesh_bias.py)", "",
             "Band angle θ from the σ3 direction x (σ1 along y), of the deviatoric strain "
             "increment since the peak (cases/band_study.py's definitions); the element "
             "diagonal's angle atan(hy/hx) on the same axis. X: two conjugate branches, "
             "θ their mean, width their moment width. φ, ψ from the run's own global curve "
             "(φ at the peak of q, ψ over the 0.5 % of axial strain after it) and the "
             "angles they predict: Mohr–Coulomb 45 + φ/2, Roscoe 45 + ψ/2, Arthur "
             "45 + (φ + ψ)/4.", "",
             "| run | mesh | diagonal [°] | strain [%] | reaction / peak | verdict | θ [°] | "
             "width [mm] | width [elements] | peak reaction [MN/m] at [%] | softening slope | "
             "φ / ψ [°] | MC / Roscoe / Arthur [°] | post-peak converged | evaluations | "
             "wall [s] |", "|" + "---|" * 16]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['mesh']} ({r['element']}, {r['layout']}) | "
            f"{_fmt(r['diagonal_deg'], '.1f')} | {_fmt(r.get('strain_pct'), '.3g')} | "
            f"{_fmt(r.get('reaction_over_peak'), '.3f')} | {r.get('verdict', '')} | "
            f"{_fmt(r.get('angle_deg'), '.1f')} | "
            f"{_fmt(1e3 * r['width_m'] if r.get('width_m') is not None else None, '.3g')} | "
            f"{_fmt(r.get('width_elements'), '.2f')} | "
            f"{_fmt(r['peak_MN_per_m'], '.3f')} at {_fmt(r['peak_strain_pct'], '.3g')} | "
            f"{_fmt(r['softening_slope'], '.3g')} | "
            f"{_fmt(r['phi_deg'], '.1f')} / {_fmt(r['psi_deg'], '.1f')} | "
            f"{_fmt(r['mohr_coulomb_deg'], '.1f')} / {_fmt(r['roscoe_deg'], '.1f')} / "
            f"{_fmt(r['arthur_deg'], '.1f')} | "
            f"{r['post_peak_converged']}/{r['post_peak_steps']} | {r['evaluations']} | "
            f"{_fmt(r['wall_s'], '.0f')} |")
    lines += ["", "## Band angle against the element diagonal", "",
              "| strain [%] | runs counted | structured runs with an angle | diagonals [°] | "
              "slope dθ/dθ_diag ± s.e. | θ mean ± std (structured) | θ of the jittered runs |",
              "|---|---|---|---|---|---|---|"]
    for f in fits:
        lines.append(
            f"| {f['target_pct']:g} | "
            f"{'one straight band only' if f.get('bands_only') else 'bands and X (mean)'} | "
            f"{f['n_structured']} | "
            f"{', '.join(f'{d:.1f}' for d in f['diagonals'])} | "
            f"{_fmt(f['slope'], '.2f')} ± {_fmt(f['slope_se'], '.2f')} | "
            f"{_fmt(f['angle_mean'], '.1f')} ± {_fmt(f['angle_std'], '.1f')} | "
            f"{', '.join(f'{a:.1f}' for a in f['jittered_angles']) or '–'} |")
    seeds = sorted({r["seed"] for r in rows})
    if len(seeds) > 1:
        lines += ["", "## Per mesh, across pools (θ [°] per seed; X: the branches' mean, marked)",
                  "", "| strain [%] | mesh | diagonal [°] | " +
                  " | ".join(f"seed {k}" for k in seeds) + " | range |",
                  "|" + "---|" * (len(seeds) + 4)]
        within = []
        for t in sorted({r["target_pct"] for r in rows}):
            for mesh in dict.fromkeys(r["mesh"] for r in rows):
                cell, got = [], []
                for k in seeds:
                    r = next((x for x in rows if x["mesh"] == mesh and x["seed"] == k
                              and x["target_pct"] == t), None)
                    if r is None or not _measured(r):
                        cell.append("–" if r is None or r.get("strain_pct") is None
                                    else "no band")
                        continue
                    got.append(float(r["angle_deg"]))
                    cell.append(f"{r['angle_deg']:.1f}" + ("" if r.get("band") else " (X)"))
                spread = f"{max(got) - min(got):.1f}" if len(got) > 1 else "–"
                if len(got) > 1:
                    within.append(max(got) - min(got))
                diag = diagonal_angle(parse_mesh(mesh), 0.05, 0.1)
                lines.append(f"| {t:g} | {mesh} | {'–' if math.isnan(diag) else f'{diag:.1f}'} | "
                             + " | ".join(cell) + f" | {spread} |")
        if within:
            lines += ["", f"Range between pools on one mesh: median {np.median(within):.1f}°, "
                      f"largest {max(within):.1f}° ({len(within)} mesh–strain pairs with two "
                      f"angles)."]
    if control:
        meshes = list(dict.fromkeys(c["mesh"] for c in control))
        by = {(c["mesh"], c["true_deg"]): c for c in control}
        cs = {f["target_pct"]: f for f in control_slopes(control)}
        lines += ["", "## The measurement alone (synthetic bands, no REV)", "",
                  f"A straight band of known angle, a Gaussian profile {CONTROL_WIDTH:g} "
                  f"elements wide at half maximum, through the centre shifted by "
                  f"{', '.join(f'{o:g}' for o in CONTROL_OFFSETS)} element sizes along x, "
                  f"averaged over each element and measured as a run's increment is (mean "
                  f"over the shifts, range in brackets):", "",
                  "| true θ [°] | " + " | ".join(meshes) + " | slope against the diagonal |",
                  "|" + "---|" * (len(meshes) + 2)]
        for t in CONTROL_ANGLES:
            cells = []
            for mname in meshes:
                c = by.get((mname, t))
                cells.append("–" if c is None else
                             f"{_fmt(c['measured_deg'], '.1f')} [{_fmt(c['min_deg'], '.1f')}–"
                             f"{_fmt(c['max_deg'], '.1f')}]")
            f = cs.get(t, {})
            lines.append(f"| {t:g} | " + " | ".join(cells) +
                         f" | {_fmt(f.get('slope', math.nan), '.2f')} ± "
                         f"{_fmt(f.get('slope_se', math.nan), '.2f')} |")
    if material:
        lines += ["", f"The REV's own band angle (bifurcation of its condensed tangent, "
                  f"0.6–1.5× its peak strain, {material['source']}): median "
                  f"{material['median_deg']:.1f}°, range {material['range_deg'][0]:.1f}–"
                  f"{material['range_deg'][1]:.1f}°."]
    if env:
        lines += ["", f"The REV's envelope (standalone curves at σ3 = "
                  f"{', '.join(f'{x / 1e6:.0f}' for x in env['sigma3_Pa'])} MPa, "
                  f"cases/band_results/rev_curve*.csv): φ = {env['phi_deg']:.1f}°, c = "
                  f"{env['cohesion_Pa'] / 1e6:.1f} MPa; ψ after the peak at 20 MPa = "
                  f"{env['psi_deg']:.1f}°: Mohr–Coulomb {env['mohr_coulomb_deg']:.1f}°, Roscoe "
                  f"{env['roscoe_deg']:.1f}°, Arthur {env['arthur_deg']:.1f}°."]
    missing = [f"{r['name']} ({r['unread']})" for r in runs if r.get("unread")]
    if missing:
        lines += ["", f"Not measured: {'; '.join(missing)}."]
    return "\n".join(lines) + "\n"


def figures(rows, fits, runs, material, out: Path, env=None) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from cases.band.measure import RunFields, deviatoric_invariant

    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    targets = sorted({r["target_pct"] for r in rows})
    for t, mk in zip(targets, "osD^v<>"):
        s = [r for r in rows if r["target_pct"] == t and _measured(r)]
        st = [r for r in s if r["layout"] == "structured"]
        one = [r for r in st if r.get("band") is True]
        xs = [r for r in st if r.get("band") is not True]
        line, = ax.plot([r["diagonal_deg"] for r in one], [r["angle_deg"] for r in one], mk,
                        label=f"{t:g} %: band (filled), X mean (open)")
        ax.plot([r["diagonal_deg"] for r in xs], [r["angle_deg"] for r in xs], mk,
                mfc="none", color=line.get_color())
        for r in s:
            if r["layout"] == "jittered":
                ax.axhline(r["angle_deg"], ls=":", lw=0.8, color="gray")
    lim = (25, 75)
    ax.plot(lim, lim, "k--", lw=0.8, label="θ = diagonal (the mesh decides)")
    if material:
        ax.axhspan(*material["range_deg"], color="tab:green", alpha=0.12,
                   label=f"REV bifurcation {material['median_deg']:.1f}° (range)")
    if env:
        for key, name, ls in (("mohr_coulomb_deg", "Mohr–Coulomb", "-."),
                              ("roscoe_deg", "Roscoe", "--"), ("arthur_deg", "Arthur", ":")):
            ax.axhline(env[key], color="tab:blue", ls=ls, lw=0.9,
                       label=f"{name} {env[key]:.1f}° (REV envelope φ, ψ)")
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    ax.set_xlabel("element diagonal angle from σ3 [°]")
    ax.set_ylabel("band angle θ from σ3 [°]")
    ax.set_title("band angle vs element diagonal (dotted: jittered mesh)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper left", framealpha=0.85)
    fig.tight_layout()
    fig.savefig(out / "angle_vs_diagonal.png", dpi=110)
    plt.close(fig)

    done = [r for r in runs if not r.get("unread")]
    reached = [t for t in targets
               if all(any(x["run"] == r["name"] and x["target_pct"] == t and
                          x.get("strain_pct") is not None for x in rows) for r in done)]
    if not done or not reached:
        return
    fig, axes = plt.subplots(len(reached), len(done), squeeze=False,
                             figsize=(2.3 * len(done), 3.9 * len(reached)))
    for j, r in enumerate(done):
        f = RunFields(r["folder"])
        try:
            reaction = {s: f.reaction(s) for s in f.steps}
            peak = max(f.steps, key=lambda s: reaction[s])
            for i, t in enumerate(reached):
                ax = axes[i, j]
                step = next(s for s in f.steps if f.strain_pct(s) >= t - 1e-9)
                w = deviatoric_invariant(f.strain(step) - f.strain(peak))
                pc = PolyCollection(f.points[f.cells], array=w, cmap="magma",
                                    edgecolors="face", linewidths=0.2)
                ax.add_collection(pc)
                ax.autoscale()
                ax.set_aspect("equal")
                row = next(x for x in rows if x["run"] == r["name"] and x["target_pct"] == t)
                shape = "X " if row.get("angle_branch_1_deg") is not None else \
                    ("" if row.get("band") else "no band ")
                ax.set_title(f"{r['name']} at {t:g} %: {shape}θ "
                             f"{_fmt(row.get('angle_deg'), '.1f')}°\n"
                             f"diagonal {_fmt(row['diagonal_deg'], '.1f')}°", fontsize=7)
                ax.set_xticks([])
                ax.set_yticks([])
        finally:
            f.close()
    fig.suptitle("deviatoric strain increment since the peak (each panel its own scale)",
                 fontsize=9)
    fig.savefig(out / "maps.png", dpi=100)
    plt.close(fig)


def analyse(runs, at_pct, out: Path) -> dict:
    from cases.band.analysis import write_text
    rows = measure(runs, at_pct)
    fits = slopes(rows) + slopes(rows, bands_only=True)
    material = material_angle()
    env = envelope()
    control = measurement_control(list(dict.fromkeys(r["spec"] for r in runs)))
    write_csv(rows, out / "bias.csv")
    write_text(out / "bias.md", report(rows, fits, material, runs, env, control))
    figures(rows, fits, runs, material, out, env)
    return {"rows": rows, "fits": fits, "material": material, "envelope": env,
            "control": control}


# --------------------------------------------------------------------------- CLI

def parse(argv=None):
    p = argparse.ArgumentParser(prog="python -m cases.mesh_bias",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--meshes", nargs="+", default=list(DEFAULT_MESHES))
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--to", type=float, default=0.02, help="axial strain to load to [-]")
    p.add_argument("--particles", type=int, default=100)
    p.add_argument("--platens", default="rough", choices=("rough", "smooth"))
    p.add_argument("--at", nargs="+", type=float, default=[1.25, 1.5, 2.0],
                   help="common axial strains [%%] at which the bands are measured")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (one process each)")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--tiny", action="store_true",
                   help="2 small meshes, 40-sphere REVs from 2 packings, to 1.6 %%")
    args = p.parse_args(argv)
    if args.tiny:
        args.meshes, args.particles, args.to, args.at = ["2x4", "j2x4"], 40, 0.016, [1.6]
        args.seeds = [5]  # the packings of the regression cases (cached once prepared)
    for spec in args.meshes:
        try:
            parse_mesh(spec)
        except ValueError as exc:
            p.error(str(exc))
    if not 0 < args.to <= 0.2:
        p.error(f"--to {args.to}: valid is (0, 0.2]")
    if args.jobs < 1:
        p.error(f"--jobs {args.jobs}: valid is an integer >= 1")
    if any(s < 0 for s in args.seeds):
        p.error("--seeds: valid are integers >= 0")
    return args


def main(argv=None) -> int:
    args = parse(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    try:
        runs = plan(args.meshes, args.seeds, args.to, args.particles, args.platens, out,
                    realizations=2 if args.tiny else None, check=not args.report_only)
    except ValueError as exc:
        print(f"mesh_bias: {exc}", file=sys.stderr)
        return 2
    if not args.report_only:
        from cases.chi.design import execute
        outcomes = execute(runs, args.jobs, 1, tool="mesh_bias")
        failed = [o["name"] for o in outcomes if not o["finished"]]
        if failed:
            print(f"mesh_bias: run(s) {', '.join(failed)} did not finish: see "
                  f"{out / 'logs'}; the tables below are of what they wrote", file=sys.stderr)
    result = analyse(runs, args.at, out)
    for f in result["fits"]:
        print(f"mesh_bias: at {f['target_pct']:g} % "
              f"({'bands only' if f['bands_only'] else 'bands and X'}): "
              f"{f['n_structured']} structured runs, "
              f"slope {_fmt(f['slope'], '.2f')} ± {_fmt(f['slope_se'], '.2f')}; jittered "
              f"{', '.join(f'{a:.1f}' for a in f['jittered_angles']) or '–'}")
    print(f"mesh_bias: {out / 'bias.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

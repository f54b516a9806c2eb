"""The band study of run folders: one run analysed into its figures, ``band.json`` and
``band.md`` (:func:`analyse`, :func:`report`), and several runs compared at common
strains into ``compare.json`` and ``compare.md`` (:func:`compare`,
:func:`compare_report`)."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from cases.band.draw import band_figure, maps_figure, reaction_figure
from cases.band.measure import (PSI_WINDOW, THRESHOLD_STD, RunFields, deviatoric_invariant,
                                key_steps, measure_band, rev_curve_angles, run_angles,
                                volumetric)

REV_DIAGNOSTICS = ("mean_damage", "broken_fraction")
OTHER_DIAGNOSTICS = ("damage", "kappa")  # drawn when a run has none of REV_DIAGNOSTICS


# --------------------------------------------------------------------------- one run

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
    write_text(out / "band.json", json.dumps(result, indent=2, default=json_default) + "\n")
    write_text(out / "band.md", report(result))
    return result


def json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x))


def write_text(path: Path, text: str) -> None:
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


# --------------------------------------------------------------------------- runs compared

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

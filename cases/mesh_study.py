"""Mesh-bias study of the second-gradient regularisation (issue 31, items 1–2).

``--analytic``: the sheared strip of :mod:`fem.shear_strip` (1D layer on a 2D Q2 mesh,
one element across) with the linear-softening deviatoric damage law
(:class:`fem.linear_softening.LinearSofteningDamage`, softening modulus ``H = r μ``
constant), on three meshes a factor 2 apart in element size, with and without the
second gradient (:func:`fem.second_gradient.regularize`, modulus ``D``). The band is
triggered by a weak zone defined in metres, not in elements: ``κ0(y) = κ0 (1 − δ
exp(−((y − y_c)/a)²))`` at every Gauss point, the same on every mesh.

Measured per run, at the first committed step past the peak whose shear stress
``T = reaction / width`` is at most ``MEASURE_AT`` × the peak (the state the widths are
compared at):

- ``band_width_m``: the width of the loading zone of that step — the span around the
  largest shear-strain increment where the increment ``Δγ`` is positive (points outside
  unload), its ends located by linear interpolation of ``Δγ`` between Gauss rows;
- ``angle_deg``: the band's orientation from the x axis (the direction of σ3 in the
  biaxial test), from the structure tensor ``Σ w ∇φ ∇φᵀ`` of ``φ = Δγ`` (per element, the
  least-squares gradient over its Gauss points): the band is normal to its principal
  direction (0° for a layer: the strip can only give 0, the column is there for the 2D
  meshes of item 4);
- ``post_peak_slope``: the least-squares slope ``dT/dγ̄`` from the peak to that step,
  divided by the peak secant ``T_peak / γ̄_peak`` [-].

Closed forms (1D layer, :func:`fem.second_gradient.band_width_closed_form`):
``w = 2 sqrt(D/H) (π − arctan sqrt(H/μ))`` and, with a band of width ``w`` softening at
``H`` in a layer of height ``L`` that unloads elastically elsewhere,
``dT/dγ̄ = 1 / (−w/(H L) + (1 − w/L)/μ)``. Without the second gradient the loading zone
is a fraction of an element, so its width scales with ``h`` and the slope steepens.

    python -m cases.mesh_study --analytic --out DIR

writes ``DIR/widths.csv`` (columns ``mesh, h, regularized, band_width_m, angle_deg,
post_peak_slope``, then ``law``, ``modulus_N``, ``band_width_elements``, ``closed_form_m``,
``closed_form_slope``, ``measured_past_peak`` (False: the run stopped before 0.9 × its
peak and is measured at its last committed step), ``steps``, ``completed``) and prints the
table (about two minutes on one core). Two laws: the linear one above (D = 200 N, the
closed forms) and the Gaussian softening of :class:`fem.materials.DeviatoricDamage`
(:data:`GAUSSIAN`, D = 2e4 N; no closed form).
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["StripCase", "GAUSSIAN", "run_strip", "loading_zone_width", "band_angle", "post_peak_slope",
           "closed_form_slope", "analytic_study", "COLUMNS", "MEASURE_AT"]

COLUMNS = ("mesh", "h", "regularized", "band_width_m", "angle_deg", "post_peak_slope",
           "law", "modulus_N", "band_width_elements", "closed_form_m", "closed_form_slope",
           "measured_past_peak", "steps", "completed")
MEASURE_AT = 0.9  # the widths are measured at the first step with T ≤ this × T_peak


@dataclass(frozen=True)
class StripCase:
    """The strip and its law (SI). Defaults: the study's case, band ≈ 30 mm in a 100 mm
    layer, H = r μ = 8 MPa, D = 200 N."""

    height: float = 0.1  # L [m]
    width: float = 0.0125  # [m] (one element across)
    young_modulus: float = 1.0e9  # [Pa]
    poisson_ratio: float = 0.25
    kappa0: float = 1.0e-3  # peak of the deviatoric strain norm [-]
    softening_ratio: float = 0.02  # r = H / μ [-]
    weakness: float = 0.02  # δ, the relative dip of κ0 at the centre [-]
    weak_length: float = 0.005  # a [m]
    modulus: float = 200.0  # D [N] when regularised
    mean_strain: float = 0.004  # γ̄ reached [-]
    increment: float = 1.0e-4  # Δγ̄ per step (and the largest) [-]
    # "linear" (fem.linear_softening, the closed form's) or "gaussian" (the
    # DeviatoricDamage of fem.materials with κ_f = gaussian_kappa_f)
    law: str = "linear"
    gaussian_kappa_f: float = 3.0e-3  # [-]
    element: str = "Q2"  # or "T6" (two triangles per cell)

    @property
    def shear_modulus(self) -> float:
        return self.young_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def softening_modulus(self) -> float:
        return self.softening_ratio * self.shear_modulus


#: the study's second law: the Gaussian softening of fem.materials.DeviatoricDamage (the
#: case files' "softening" law, κ_f = 3e-3 as cases/biaxial_softening.toml), whose
#: steepest softening is H ≈ 0.45 μ: under displacement control the layer only goes past
#: the peak if the band is wider than about H/(G + H) ≈ 0.4 of it, hence D = 2e4 N (and
#: no state at 0.9 × the peak without D: those runs stop at the minimum increment just
#: past the peak, and are measured at their last committed step)
GAUSSIAN = StripCase(law="gaussian", gaussian_kappa_f=3.0e-3, modulus=2.0e4,
                     mean_strain=0.008, increment=1.0e-4)


def closed_form_slope(case: StripCase, width: float) -> float:
    """``dT/dγ̄`` [Pa] of a layer with a band of ``width`` [m] softening at H, the rest
    unloading at μ, ÷ the peak secant μ [-] (module docstring)."""
    L, H, G = case.height, case.softening_modulus, case.shear_modulus
    return 1.0 / (-width / (H * L) + (1.0 - width / L) / G) / G


def loading_zone_width(y: np.ndarray, increment: np.ndarray) -> float:
    """The span [m] around the largest ``increment`` (per Gauss point, at heights ``y``)
    where the row-averaged increment is positive; its ends by linear interpolation to the
    zero between the last positive and the first non-positive row (or the strip's end)."""
    y = np.asarray(y, dtype=np.float64)
    increment = np.asarray(increment, dtype=np.float64)
    rows, inverse = np.unique(np.round(y, 12), return_inverse=True)
    prof = np.bincount(inverse, weights=increment) / np.bincount(inverse)
    i = int(np.argmax(prof))
    if not prof[i] > 0:
        return 0.0
    lo = hi = i
    while lo > 0 and prof[lo - 1] > 0:
        lo -= 1
    while hi < rows.size - 1 and prof[hi + 1] > 0:
        hi += 1

    def zero(a, b):
        return rows[a] + (rows[b] - rows[a]) * prof[a] / (prof[a] - prof[b])

    y_lo = zero(lo, lo - 1) if lo > 0 else rows[0]
    y_hi = zero(hi, hi + 1) if hi < rows.size - 1 else rows[-1]
    return float(y_hi - y_lo)


def band_angle(xy: np.ndarray, phi: np.ndarray, n_elements: int) -> float:
    """The band's angle [deg] from the x axis in [0, 90]: normal to the principal
    direction of ``Σ_e A_e g_e g_eᵀ``, ``g_e`` the least-squares gradient of ``phi``
    over element e's Gauss points (``xy`` (ngp, 2) ordered e·nqp + q)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(n_elements, -1, 2)
    phi = np.asarray(phi, dtype=np.float64).reshape(n_elements, -1)
    S = np.zeros((2, 2))
    for pts, f in zip(xy, phi):
        A = np.column_stack([np.ones(len(f)), pts - pts.mean(axis=0)])
        g = np.linalg.lstsq(A, f, rcond=None)[0][1:]
        S += np.outer(g, g)
    normal = np.linalg.eigh(S)[1][:, -1]
    along = np.array([-normal[1], normal[0]])
    return float(np.degrees(np.arctan2(abs(along[1]), abs(along[0]))))


def post_peak_slope(mean_strain: np.ndarray, stress: np.ndarray, until: int) -> float:
    """Least-squares ``dT/dγ̄`` from the peak to record ``until`` (included), ÷ the peak
    secant; NaN with fewer than two records past the peak."""
    g, T = np.asarray(mean_strain, float), np.asarray(stress, float)
    peak = int(np.argmax(T))
    if until - peak < 1 or g[peak] == 0:
        return float("nan")
    slope = np.polyfit(g[peak:until + 1], T[peak:until + 1], 1)[0]
    return float(slope / (T[peak] / g[peak]))


def run_strip(case: StripCase, ny: int, regularized: bool) -> dict:
    """Run the strip on a 1 × ``ny`` mesh of ``case.element``; the records and the
    measurements (module docstring)."""
    from fem.linear_softening import LinearSofteningDamage
    from fem.materials import DamageParams, DeviatoricDamage
    from fem.mesh import gauss_point_coordinates
    from fem.newton import NewtonOptions
    from fem.second_gradient import regularize
    from fem.shear_strip import shear_strip_problem
    from fem.stepping import LoadProgram, StepOptions, run_steps

    problem = shear_strip_problem(case.width, case.height, 1, ny, case.element)
    xy = gauss_point_coordinates(problem.assembler.basis)
    dip = np.exp(-((xy[:, 1] - 0.5 * case.height) / case.weak_length) ** 2)
    kappa0 = case.kappa0 * (1.0 - case.weakness * dip)
    if case.law == "linear":
        params = DamageParams(case.young_modulus, case.poisson_ratio, case.kappa0,
                              case.kappa0 / case.softening_ratio, residual_stiffness=1e-3)
        material = LinearSofteningDamage(params, problem.n_points, kappa0=kappa0)
    elif case.law == "gaussian":
        params = DamageParams(case.young_modulus, case.poisson_ratio, case.kappa0,
                              case.gaussian_kappa_f, residual_stiffness=1e-3)
        material = DeviatoricDamage(params, problem.n_points, kappa0=kappa0)
    else:
        raise ValueError(f"law = {case.law!r} is not one of 'linear', 'gaussian'")
    n_cl = problem.n_points
    n_el = problem.assembler.n_elements
    if regularized:
        problem, material = regularize(problem, material, case.modulus)
    records = []

    class _Observer:
        def on_step(self, record, state):
            records.append((float(record["load"]), float(record["top_reaction"]) / case.width,
                            np.array(state.strain[:n_cl, 2])))

    t0 = time.perf_counter()
    result = run_steps(problem, material, LoadProgram((case.mean_strain,), name="mean shear"),
                       StepOptions(case.increment, 1e-7, case.increment),
                       NewtonOptions(rtol=1e-9, max_iterations=25), [_Observer()])
    g = np.array([r[0] for r in records])
    T = np.array([r[1] for r in records])
    peak = int(np.argmax(T))
    past = [k for k in range(peak + 1, len(T)) if T[k] <= MEASURE_AT * T[peak]]
    k = past[0] if past else len(T) - 1
    d_gamma = records[k][2] - records[k - 1][2]
    width = loading_zone_width(xy[:, 1], d_gamma)
    return {"ny": ny, "h": case.height / ny, "regularized": regularized,
            "band_width_m": width, "angle_deg": band_angle(xy, d_gamma, n_el),
            "post_peak_slope": post_peak_slope(g, T, k), "measured_step": k,
            "reached_measure": bool(past), "steps": len(T) - 1,
            "completed": bool(result.completed), "message": result.message,
            "mean_strain": g, "stress": T, "seconds": time.perf_counter() - t0}


def analytic_study(out: Path, meshes=(20, 40, 80), cases=(StripCase(), GAUSSIAN),
                   stream=sys.stdout) -> list[dict]:
    """Run the strips (per law of ``cases``: three meshes, with and without D) and write
    ``out/widths.csv``; returns its rows. The closed forms are given for the linear law
    only (NaN for the Gaussian one and without D)."""
    from fem.second_gradient import band_width_closed_form

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for case in cases:
        linear = case.law == "linear"
        w_closed = band_width_closed_form(case.modulus, case.softening_modulus,
                                          case.shear_modulus) if linear else float("nan")
        for regularized in (True, False):
            for ny in meshes:
                r = run_strip(case, ny, regularized)
                closed = linear and regularized
                row = {"mesh": f"strip_1x{ny}", "h": r["h"], "regularized": regularized,
                       "band_width_m": r["band_width_m"], "angle_deg": r["angle_deg"],
                       "post_peak_slope": r["post_peak_slope"], "law": case.law,
                       "modulus_N": case.modulus if regularized else 0.0,
                       "band_width_elements": r["band_width_m"] / r["h"],
                       "closed_form_m": w_closed if closed else float("nan"),
                       "closed_form_slope": closed_form_slope(case, w_closed)
                       if closed else float("nan"),
                       "measured_past_peak": r["reached_measure"],
                       "steps": r["steps"], "completed": r["completed"]}
                rows.append(row)
                if stream is not None:
                    print(f"{case.law:>8} {row['mesh']:>11} h = {1e3 * r['h']:.3g} mm D = "
                          f"{row['modulus_N']:g} N: width {1e3 * r['band_width_m']:.3g} mm "
                          f"({row['band_width_elements']:.3g} h), slope "
                          f"{r['post_peak_slope']:.3g}, angle {r['angle_deg']:.3g}° "
                          f"[{r['steps']} steps, {r['seconds']:.1f} s; "
                          f"{'measured' if r['reached_measure'] else 'at the last step: ' + r['message']}]",
                          file=stream, flush=True)
    with open(out / "widths.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v)
                             for k, v in row.items()})
    if stream is not None:
        for case in cases:
            if case.law == "linear":
                w = band_width_closed_form(case.modulus, case.softening_modulus,
                                           case.shear_modulus)
                print(f"closed form (linear law): w = {1e3 * w:.4g} mm, slope "
                      f"{closed_form_slope(case, w):.4g}", file=stream)
        print(f"wrote {out / 'widths.csv'}", file=stream)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cases.mesh_study", description=__doc__
                                     .split("\n\n")[0])
    parser.add_argument("--analytic", action="store_true",
                        help="the analytic-law strip study (the only one so far)")
    parser.add_argument("--out", required=True, help="folder for widths.csv")
    args = parser.parse_args(argv)
    if not args.analytic:
        parser.error("only --analytic is implemented (the REV study, issue 31 item 4, is not)")
    analytic_study(Path(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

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
import sys
from pathlib import Path

from cases.band.analysis import json_default, write_text, analyse, compare, compare_report
from cases.band.measure import PSI_WINDOW, THRESHOLD_STD, BandError
from cases.band.tiny import run_tiny, run_tiny_rev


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
        write_text(out / "compare.md", text)
        write_text(out / "compare.json", json.dumps(rows, indent=2, default=json_default) + "\n")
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

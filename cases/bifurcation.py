"""The band orientation the material itself prefers (issue 31, item 3).

Rice's criterion: a band of normal ``n`` can form when the acoustic tensor
``A(n)_ik = n_j C_ijkl n_l`` of the tangent ``C`` is singular; before that, the
orientation minimising ``det A(n)`` is the one closest to it. :func:`critical_orientation`
finds it for a plane tangent (3×3 Voigt, engineering shear, possibly non-symmetric) by a
0.1° scan of the normal's angle over [0°, 180°) refined by golden-section search around
the scan's minimum.

The study (``python -m cases.bifurcation``): a standalone REV (the ``[material] kind =
"rev"`` REV of :class:`rev.point.RevParams`, packing ``--packing``) on the paper's
biaxial path (:func:`rev.loading.biaxial`: ε̇xx prescribed, εyy = 0, σzz = −σ3), and at
every record the condensed tangent (:func:`rev.tangent.condensed_tangent`, default
options: bonds on the damage surface and contacts at the Coulomb cap get their loading
branches) of the state in hand, restricted to the plane of the test — axial x and
lateral z (σ3), rows/columns (xx, zz, xz) of the 6×6 (εyy = 0 held) — and its critical
orientation. Caveat: the records are states of a loading at a finite inertial number, not
relaxed equilibria (the FE² REV calls relax; this path does not), so the tangent is that
of a moving packing. The band angle is the band plane's angle from the σ3 (z) direction
in [0°, 90°]; the ±θ pair of a symmetric tangent are the same band angle.

    python -m cases.bifurcation --particles 50 --chi-star 3 --axial-strain 0.03 \\
        --records 30 --out DIR

writes ``DIR/bifurcation.csv`` (columns :data:`COLUMNS`) and prints a summary (the median
band angle between 0.6× and 1.5× the peak strain, the smallest ``det_ratio``).
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["acoustic_tensor", "acoustic_determinant", "critical_orientation", "plane_of_test",
           "rev_path", "COLUMNS", "PLANE_XZ"]

COLUMNS = ("record", "eps1", "q", "band_angle_deg", "normal_angle_deg", "det_min",
           "det_ratio", "tangent_status")
PLANE_XZ = (0, 2, 4)  # 3D Voigt (xx, yy, zz, yz, xz, xy): axial x, lateral z, shear xz
SCAN_STEP_DEG = 0.1
_VOIGT = ((0, 2), (2, 1))  # I(ij) of the plane: (11) 0, (22) 1, (12) = (21) 2


def _tensor(C) -> np.ndarray:
    """(2, 2, 2, 2) C_ijkl of a (3, 3) plane Voigt tangent (engineering shear: the shear
    column multiplies γ = 2 ε12 = ε12 + ε21, so C_ij12 = C_ij21 = C[I(ij), 2])."""
    C = np.asarray(C, dtype=np.float64)
    if C.shape != (3, 3):
        raise ValueError(f"the tangent has shape {C.shape}, expected (3, 3)")
    T = np.empty((2, 2, 2, 2))
    for i in range(2):
        for j in range(2):
            for k in range(2):
                for l in range(2):
                    T[i, j, k, l] = C[_VOIGT[i][j], _VOIGT[k][l]]
    return T


def acoustic_tensor(C, theta_deg) -> np.ndarray:
    """``A(n)_ik = n_j C_ijkl n_l`` for ``n = (cos θ, sin θ)``: (..., 2, 2)."""
    t = np.radians(np.asarray(theta_deg, dtype=np.float64))
    n = np.stack([np.cos(t), np.sin(t)], axis=-1)
    return np.einsum("...j,ijkl,...l->...ik", n, _tensor(C), n)


def acoustic_determinant(C, theta_deg) -> np.ndarray:
    """``det A(n(θ))`` [Pa²]."""
    return np.linalg.det(acoustic_tensor(C, theta_deg))


def critical_orientation(C) -> dict:
    """The normal angle θ (deg, in [0, 180)) minimising ``det A(n(θ))`` and that minimum:
    ``{"normal_angle_deg", "det_min", "band_angle_deg"}``; ``band_angle_deg`` is the
    angle of the band plane (normal to n) from the second axis, in [0, 90]."""
    grid = np.arange(0.0, 180.0, SCAN_STEP_DEG)
    det = acoustic_determinant(C, grid)
    i = int(np.argmin(det))
    lo, hi = grid[i] - SCAN_STEP_DEG, grid[i] + SCAN_STEP_DEG
    g = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = acoustic_determinant(C, a), acoustic_determinant(C, b)
    for _ in range(40):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = acoustic_determinant(C, a)
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = acoustic_determinant(C, b)
    theta = 0.5 * (lo + hi)
    value = float(acoustic_determinant(C, theta))
    if det[i] < value:  # the refinement never returns worse than the scan
        theta, value = float(grid[i]), float(det[i])
    theta = float(theta % 180.0)
    # the band plane t ⟂ n; its angle from the second axis e2 is arccos |t·e2| = arccos |cos θ|
    band = float(np.degrees(np.arccos(min(1.0, abs(np.cos(np.radians(theta)))))))
    return {"normal_angle_deg": theta, "det_min": value, "band_angle_deg": band}


def plane_of_test(c6) -> np.ndarray:
    """The (3, 3) tangent of the biaxial plane (x axial, z lateral) of a 6×6 REV tangent."""
    idx = np.array(PLANE_XZ)
    return np.asarray(c6, dtype=np.float64)[idx[:, None], idx[None, :]]


def rev_path(params, sigma3: float, axial_strain: float, records: int, packing: int = 0,
             inertial: float = 1e-3, stream=None) -> list[dict]:
    """The biaxial path of REV ``packing`` of ``params`` (a :class:`rev.point.RevParams`)
    with the critical orientation of its tangent at every record (module docstring)."""
    from rev.loading import biaxial
    from rev.point import prepare_realization
    from rev.tangent import NoContactNetwork, condensed_tangent

    assembly = prepare_realization(params, packing, sigma3)
    rows = []

    def tangent_row(k):
        try:
            c = plane_of_test(condensed_tangent(assembly))
            status = "ok" if np.all(np.isfinite(c)) else "not-finite"
        except (NoContactNetwork, np.linalg.LinAlgError) as exc:
            c, status = None, type(exc).__name__
        crit = critical_orientation(c) if status == "ok" else \
            {"normal_angle_deg": np.nan, "det_min": np.nan, "band_angle_deg": np.nan}
        rows.append({"record": k, **crit, "tangent_status": status})
        if stream is not None:
            print(f"record {k}: band {crit['band_angle_deg']:.1f}° from σ3, det "
                  f"{crit['det_min']:.3g} Pa² ({status})", file=stream, flush=True)

    tangent_row(0)
    table = biaxial(assembly, sigma3=sigma3, axial_strain=axial_strain, inertial=inertial,
                    n_records=records, progress=lambda done, total: tangent_row(done))
    det0 = rows[0]["det_min"]
    for row in rows:
        k = row["record"]
        row["eps1"] = float(-table["eps_xx"][k])
        row["q"] = float(table["sig_zz"][k] - table["sig_xx"][k])
        row["det_ratio"] = row["det_min"] / det0 if det0 and np.isfinite(det0) else np.nan
    return rows


def summary(rows: list[dict], window=(0.6, 1.5)) -> dict:
    """The peak record, the median band angle over records with ε1 in ``window`` × the
    peak strain, and the smallest ``det_ratio`` there."""
    q = np.array([r["q"] for r in rows])
    e = np.array([r["eps1"] for r in rows])
    k = int(np.argmax(q))
    sel = [r for r in rows if window[0] * e[k] <= r["eps1"] <= window[1] * e[k]
           and np.isfinite(r["band_angle_deg"])]
    angles = [r["band_angle_deg"] for r in sel]
    return {"peak_record": k, "peak_eps1": float(e[k]), "peak_q": float(q[k]),
            "window": window, "records_in_window": len(sel),
            "median_band_angle_deg": float(np.median(angles)) if angles else float("nan"),
            "band_angle_range_deg": (float(min(angles)), float(max(angles))) if angles
            else (float("nan"), float("nan")),
            "min_det_ratio": float(min(r["det_ratio"] for r in sel)) if sel
            else float("nan")}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cases.bifurcation",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=int, default=50)
    parser.add_argument("--chi-star", type=float, default=3.0)
    parser.add_argument("--sigma3", type=float, default=20e6, help="[Pa]")
    parser.add_argument("--axial-strain", type=float, default=0.03, help="compressive, > 0")
    parser.add_argument("--records", type=int, default=30)
    parser.add_argument("--packing", type=int, default=0, help="realisation k (seed + k)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    from rev.point import RevParams

    params = RevParams(particles=args.particles, chi_star=args.chi_star, seed=args.seed,
                       delta_n0=2.5e-6, delta_t0=2.5e-6)
    t0 = time.perf_counter()
    rows = rev_path(params, args.sigma3, args.axial_strain, args.records, args.packing,
                    stream=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "bifurcation.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k])
                             for k in COLUMNS})
    s = summary(rows)
    print(f"peak q {s['peak_q'] / 1e6:.2f} MPa at ε1 = {s['peak_eps1']:.4f}; band angle from "
          f"σ3 over {s['window'][0]}–{s['window'][1]}× the peak strain ({s['records_in_window']} "
          f"records): median {s['median_band_angle_deg']:.1f}°, range "
          f"{s['band_angle_range_deg'][0]:.1f}–{s['band_angle_range_deg'][1]:.1f}°; smallest "
          f"det/det0 {s['min_det_ratio']:.3g}; wrote {out / 'bifurcation.csv'} "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

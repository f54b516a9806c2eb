"""Does the REV's tangent see the softening? Per Gauss point and committed step, the
tangent's stiffness along the step against the secant the REV actually gave over it.

    python -m cases.path_stiffness [CASE.toml] --out DIR

Runs the case serially in process (the default case without CASE) and, at every committed
step n → n + 1 and Gauss point g, with ``Δε = ε_{n+1} − ε_n`` and ``Δσ = σ_{n+1} − σ_n``
(Voigt, engineering shear):

- the tangent's path stiffness ``k_t = Δεᵀ C_n Δε / ΔεᵀΔε`` [Pa], ``C_n`` the tangent of the
  committed state n (the one Newton starts step n + 1 with);
- the secant ``k_s = Δεᵀ Δσ / ΔεᵀΔε`` [Pa] — what the REV did over the step, jumps
  included.

Writes ``DIR/path_stiffness.csv`` (one row per step and point) and
``DIR/path_stiffness.md`` (per step: the median k_t and k_s over the points, the share of
points whose secant is negative while their tangent is positive, before and after the
peak of the top reaction) and prints the table.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np


class _Capture:
    def __init__(self):
        self.steps = []  # (record, strain, stress, tangent)

    def on_step(self, record, state):
        tangent = np.array(state.tangent) if state.tangent_formed else None
        self.steps.append((dict(record), np.array(state.strain), np.array(state.stress),
                           tangent))


def stiffnesses(steps):
    """Rows (step, point, k_t, k_s, |Δε|) from consecutive captured steps."""
    rows = []
    for (_, e0, s0, c0), (rec, e1, s1, _) in zip(steps, steps[1:]):
        if c0 is None:
            continue
        d_e, d_s = e1 - e0, s1 - s0
        norm2 = np.einsum("ga,ga->g", d_e, d_e)
        ok = norm2 > 0
        k_t = np.einsum("ga,gab,gb->g", d_e, c0, d_e)[ok] / norm2[ok]
        k_s = np.einsum("ga,ga->g", d_e, d_s)[ok] / norm2[ok]
        for g, kt, ks, n in zip(np.flatnonzero(ok), k_t, k_s, np.sqrt(norm2[ok])):
            rows.append({"step": int(rec["step"]), "axial_strain": float(rec["axial_strain"]),
                         "top_reaction": float(rec["top_reaction"]), "point": int(g),
                         "k_tangent": float(kt), "k_secant": float(ks),
                         "strain_increment": float(n)})
    return rows


def summary(rows):
    """Per step: medians of k_t and k_s and the share of points with k_s < 0 < k_t."""
    by_step = {}
    for r in rows:
        by_step.setdefault(r["step"], []).append(r)
    out = []
    for step, rs in sorted(by_step.items()):
        kt = np.array([r["k_tangent"] for r in rs])
        ks = np.array([r["k_secant"] for r in rs])
        out.append({"step": step, "axial_strain": rs[0]["axial_strain"],
                    "top_reaction": rs[0]["top_reaction"], "median_k_tangent": float(np.median(kt)),
                    "median_k_secant": float(np.median(ks)),
                    "blind_share": float(np.mean((ks < 0) & (kt > 0)))})
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cases.path_stiffness",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("case", nargs="?", type=Path, help="case file (default: the default case)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    from coupling.case import default_case, load_case
    from coupling.driver import build
    from fem import run_steps
    case = load_case(args.case) if args.case else default_case()
    problem, material, program, steps, newton = build(case)
    capture = _Capture()
    result = run_steps(problem, material, program, steps, newton, observers=[capture])
    rows = stiffnesses(capture.steps)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "path_stiffness.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    table = summary(rows)
    peak = min(r["top_reaction"] for r in table)
    lines = [f"{case.get('name', 'case')}: {result.message}", "",
             "| step | axial strain [%] | reaction [MN/m] | median k_t [GPa] | median k_s [GPa] "
             "| points with k_s < 0 < k_t |", "|---|---|---|---|---|---|"]
    for r in table:
        mark = " (peak)" if r["top_reaction"] == peak else ""
        lines.append(f"| {r['step']}{mark} | {-100 * r['axial_strain']:.3f} | "
                     f"{-r['top_reaction'] / 1e6:.2f} | {r['median_k_tangent'] / 1e9:.2f} | "
                     f"{r['median_k_secant'] / 1e9:.2f} | {100 * r['blind_share']:.0f} % |")
    text = "\n".join(lines) + "\n"
    (args.out / "path_stiffness.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

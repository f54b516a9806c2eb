"""The table of bench/rev_call.md's FE² test of the fast REV setting, from run folders.

    python bench/fast_rev300/summarise.py bench/fast_rev300/{def0,def1,tol0,fast0}

Per run (a ``fe2dem run`` folder): the peak of −(top reaction) over the steps and its
strain, −R interpolated at 1.5 / 2 / 3 % axial strain, steps (converged / accepted at the
floor), cut attempts, REV evaluations and tangents (summary.json), the median over the
steps up to / after the peak of each step's median DEM steps per element (fields.h5:
the last REV call of each accepted step), and the run's wall time.
"""
import csv
import json
import os
import sys

import numpy as np

os.environ.setdefault("HDF5_USE_FILE_LOCKING", "FALSE")
import h5py  # noqa: E402

HEADER = ("| run | peak −R [MN/m] at ε | −R at 1.5 / 2 / 3 % | steps (conv./acc.) | cuts "
          "| REV evaluations | tangents | DEM steps/GP pre / post peak (median) | wall [s] |")


def dem_steps_by_phase(folder, steps, peak):
    """Each accepted step's median DEM steps per element (fields.h5), split at ``peak``."""
    pre, post = [], []
    if not os.path.exists(os.path.join(folder, "fields.h5")):
        return pre, post
    with h5py.File(os.path.join(folder, "fields.h5"), "r") as f:
        for r in steps[1:]:
            s = int(r["step"])
            if f"step{s}" in f:
                (pre if s <= peak else post).append(np.median(f[f"step{s}/dem_steps"][:]))
    return pre, post


def row(folder) -> str:
    with open(os.path.join(folder, "steps.csv")) as fh:
        st = list(csv.DictReader(fh))
    with open(os.path.join(folder, "summary.json")) as fh:
        sm = json.load(fh)
    eps = np.array([-float(r["axial_strain"]) for r in st])
    R = np.array([-float(r["top_reaction"]) for r in st])
    k = int(np.argmax(R))
    at = [np.interp(x, eps, R) / 1e6 if x <= eps[-1] + 1e-12 else np.nan
          for x in (0.015, 0.02, 0.03)]
    pre, post = dem_steps_by_phase(folder, st, k)
    med = [np.median(v) if v else float("nan") for v in (pre, post)]
    cuts = sum(int(r["cuts"]) for r in st)
    return (f"| {os.path.basename(folder)} | {R[k] / 1e6:.3f} at {100 * eps[k]:.2f} % | "
            f"{at[0]:.2f} / {at[1]:.2f} / {at[2]:.2f} | {sm['steps']} "
            f"({sm['converged_steps']}/{sm['accepted_steps']}) | {cuts} | "
            f"{sm['material_evaluations']} | {sm['tangent_formations']} | "
            f"{med[0]:.0f} / {med[1]:.0f} | {sm['wall_time']:.0f} |")


if __name__ == "__main__":
    print(HEADER)
    print("|---|---|---|---|---|---|---|---|---|")
    for folder in sys.argv[1:]:
        print(row(folder))

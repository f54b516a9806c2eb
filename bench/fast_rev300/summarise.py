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

print("| run | peak −R [MN/m] at ε | −R at 1.5 / 2 / 3 % | steps (conv./acc.) | cuts | REV evaluations | tangents | DEM steps/GP pre / post peak (median) | wall [s] |")
print("|---|---|---|---|---|---|---|---|---|")
for d in sys.argv[1:]:
    st = list(csv.DictReader(open(d + "/steps.csv")))
    sm = json.load(open(d + "/summary.json"))
    eps = np.array([-float(r["axial_strain"]) for r in st]); R = np.array([-float(r["top_reaction"]) for r in st])
    k = int(np.argmax(R))
    at = [np.interp(x, eps, R) / 1e6 if x <= eps[-1] + 1e-12 else np.nan for x in (0.015, 0.02, 0.03)]
    pre, post = [], []
    f = h5py.File(d + "/fields.h5", "r") if os.path.exists(d + "/fields.h5") else {}
    for r in st[1:]:
        s = int(r["step"]); g = f.get(f"step{s}")
        if g is None: continue
        (pre if s <= k else post).append(np.median(g["dem_steps"][:]))
    cuts = sum(int(r["cuts"]) for r in st)
    print(f"| {os.path.basename(d)} | {R[k]/1e6:.3f} at {100*eps[k]:.2f} % | {at[0]:.2f} / {at[1]:.2f} / {at[2]:.2f} | {sm['steps']} ({sm['converged_steps']}/{sm['accepted_steps']}) | {cuts} | {sm['material_evaluations']} | {sm['tangent_formations']} | {np.median(pre) if pre else float('nan'):.0f} / {np.median(post) if post else float('nan'):.0f} | {sm['wall_time']:.0f} |")

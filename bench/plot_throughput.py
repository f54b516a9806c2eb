"""bench/dem_throughput.png from bench/dem_throughput.csv (written by ``python -m bench.dem_throughput
--csv``) and the kit's stored figures (bench.dem_throughput.REFERENCE).

    /work/venv/bin/python bench/plot_throughput.py [CSV] [PNG]
"""
import csv
import os
import sys

import matplotlib

if __package__ in (None, ""):  # run as ``python bench/<name>.py``: the root, for ``import bench``
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from bench.dem_throughput import REFERENCE  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def main(path=os.path.join(HERE, "dem_throughput.csv"), out=os.path.join(HERE, "dem_throughput.png")):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    series = {}
    for r in rows:
        bonded = r["bonded"] == "True"
        if r["code"] == "fe2dem":
            label = "fe2dem, bonded" if bonded else "fe2dem, frictional"
        else:
            label = f"{r['code']} (run here, side by side)"
        series.setdefault(label, []).append((int(r["n"]), float(r["particle_steps_per_s"]),
                                             float(r["pss_min"]), float(r["pss_max"])))
    style = {"fe2dem, frictional": dict(color="C0", marker="o", lw=2.5),
             "fe2dem, bonded": dict(color="C3", marker="s", lw=2.5),
             "lammps (run here, side by side)": dict(color="C2", marker="^", lw=1.5),
             "liggghts (run here, side by side)": dict(color="C1", marker="^", lw=1.5)}
    for label, pts in series.items():
        pts.sort()
        n = [p[0] for p in pts]
        y = [p[1] for p in pts]
        err = [[p[1] - p[2] for p in pts], [p[3] - p[1] for p in pts]]
        ax.errorbar(n, y, yerr=err, label=label, capsize=3,
                    **style.get(label, dict(color="C2", marker="^", lw=1.5)))
    colours = {"LAMMPS": "C2", "LIGGGHTS": "C1", "YADE FrictMat": "C4", "YADE CohFrictMat": "C5"}
    for (name, bonded), fig_ in REFERENCE.items():
        n = sorted(fig_)
        colour = next(c for key, c in colours.items() if name.startswith(key))
        ax.plot(n, [fig_[k] for k in n], ls="--", marker="x", color=colour,
                label=f"{name} (kit, stored){', bonded' if bonded else ''}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks([1000, 8000, 27000])
    ax.set_xticklabels(["1000", "8000", "27000"])
    ax.set_xlabel("particles N")
    ax.set_ylabel("particle-steps per CPU second (one core)")
    ax.set_title("DEM stepping throughput, kit scene (constant-volume shear)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7.5, loc="lower left")
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    print("wrote", out)


if __name__ == "__main__":
    main(*sys.argv[1:])

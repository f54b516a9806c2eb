"""Drawing the band study's figures (matplotlib, Agg): the reaction curve with the key
steps, element-wise maps on the deformed mesh, and the band with its fitted line and the
profile across it."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from cases.band.measure import RunFields


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _polys(fields: RunFields, step: int, scale: float) -> np.ndarray:
    xy = fields.points + scale * fields.displacement(step)
    return xy[fields.cells]


def reaction_figure(fields: RunFields, keys: dict, path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    s = fields.steps
    ax.plot([fields.strain_pct(k) for k in s], [1e-6 * fields.reaction(k) for k in s], "o-", ms=3)
    for (name, step), mk in zip(keys.items(), ("v", "s", "D")):
        ax.plot(fields.strain_pct(step), 1e-6 * fields.reaction(step), mk, ms=9, mfc="none",
                mew=1.5, label=f"{name} (step {step})")
    ax.set_xlabel("−axial strain [%]")
    ax.set_ylabel("−top reaction [MN/m]")
    ax.set_title(f"{fields.run.name} — reaction vs axial strain\n{fields.run.parameters}",
                 fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def maps_figure(fields: RunFields, keys: dict, values: dict, label: str, path: Path,
                scale: float) -> None:
    """One field at the key steps, element-wise on the deformed mesh, one colour scale."""
    from matplotlib.collections import PolyCollection
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 4.6))
    vmin = min(float(np.nanmin(v)) for v in values.values())
    vmax = max(float(np.nanmax(v)) for v in values.values())
    for ax, (name, step) in zip(np.atleast_1d(axes), keys.items()):
        pc = PolyCollection(_polys(fields, step, scale), array=np.asarray(values[name]),
                            cmap="magma", edgecolors="face", linewidths=0.2)
        pc.set_clim(vmin, vmax)
        ax.add_collection(pc)
        ax.autoscale()
        ax.set_aspect("equal")
        ax.set_title(f"{name}: step {step}, {fields.strain_pct(step):.2f} %", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(pc, ax=list(np.atleast_1d(axes)), shrink=0.8, label=label)
    fig.suptitle(f"{fields.run.name} — {label} (deformed mesh ×{scale:g})", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def band_figure(fields: RunFields, step: int, ref: int, w: np.ndarray, m: dict,
                path: Path) -> None:
    from matplotlib.collections import PolyCollection
    plt = _pyplot()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9, 4.6), gridspec_kw={"width_ratios": [1, 1.4]})
    polys = fields.points[fields.cells]
    pc = PolyCollection(polys, array=w, cmap="viridis", edgecolors="face", linewidths=0.2)
    ax.add_collection(pc)
    mask = m["mask"]
    if mask.any():
        ax.add_collection(PolyCollection(polys[mask], facecolors="none", edgecolors="w",
                                         linewidths=0.8))
    fig.colorbar(pc, ax=ax, shrink=0.8, label="ε_d of the increment since the peak")
    title = f"step {step} − step {ref}: {m['verdict']}"
    if m["band"]:
        c, t, n = np.array(m["centre_m"]), np.array(m["direction"]), np.array(m["normal"])
        s = np.linspace(-m["chord_m"] / 2, m["chord_m"] / 2, 2)
        for off, style in ((0.0, "r-"), (m["width_m"] / 2, "r--"), (-m["width_m"] / 2, "r--")):
            ax.plot(c[0] + s * t[0] + off * n[0], c[1] + s * t[1] + off * n[1], style, lw=1)
        title = (f"step {step} − step {ref}: θ = {m['angle_deg']:.1f}° from σ3 (x), "
                 f"width {1e3 * m['width_m']:.2g} mm = {m['width_elements']:.2g} el., "
                 f"L = {m['localisation_index']:.2f}")
        d = m["profile_distance_m"]
        near = np.abs(m["profile_along_m"]) <= m["chord_m"] / 2
        ax2.plot(1e3 * d[near], w[near], ".", ms=4, color="0.5", label="elements")
        ax2.plot(1e3 * d[mask], w[mask], "o", ms=4, mfc="none", color="tab:red",
                 label="band elements")
        ax2.axhline(0.5 * m["peak_level"], color="tab:blue", lw=0.8, label="half of h")
        ax2.axvspan(-0.5e3 * m["width_m"], 0.5e3 * m["width_m"], color="tab:red", alpha=0.1,
                    label="measured width")
        ax2.legend(fontsize=7)
    ax2.axhline(m.get("threshold", 0.0), color="k", lw=0.6, ls=":")
    ax2.set_xlabel("distance from the band line [mm]")
    ax2.set_ylabel("ε_d increment")
    ax2.grid(alpha=0.3)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    fig.suptitle(f"{fields.run.name}\n{title}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

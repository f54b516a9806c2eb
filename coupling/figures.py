"""The figures of a run: ``reaction.png`` (−top reaction vs −axial strain) and
``iterations.png`` (Newton iterations and cuts per committed step)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_figures"]


def write_figures(out, records: list) -> None:
    """Write both figures into directory ``out`` from the committed step records
    (``RunResult.steps``; record 0 is the initial state)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    strain = np.array([r["axial_strain"] for r in records])
    reaction = np.array([r["top_reaction"] for r in records])
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(-strain, -reaction, "o-", ms=3)
    ax.set_xlabel("−axial strain [-]")
    ax.set_ylabel("−top reaction [N/m]")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "reaction.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    steps = [r["step"] for r in records[1:]]
    accepted = [str(r["reason"]).startswith("ACCEPTED") for r in records[1:]]
    colors = ["tab:orange" if a else "tab:blue" for a in accepted]
    ax.bar(steps, [r["iterations"] for r in records[1:]], color=colors,
           label="Newton iterations (orange: accepted, not converged)")
    ax.plot(steps, [r["cuts"] for r in records[1:]], "rx", label="cuts")
    ax.set_xlabel("step")
    ax.set_ylabel("count")
    ax.legend(fontsize=7)
    n_acc = sum(accepted)
    if n_acc:
        worst = max(float(r["relative_residual"]) for r, a in zip(records[1:], accepted) if a)
        ax.set_title(f"{n_acc} of {len(steps)} steps accepted below rtol; "
                     f"largest relative residual {worst:.2e}", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "iterations.png", dpi=120)
    plt.close(fig)

"""Roughness of the REV response, and the tolerances it implies ("tolerances from measurement").

The REV stress is a deterministic but rough function of the strain: contacts start or stop
sliding and bonds damage one at a time, and the relaxation after each increment stops at a
check (every ``check_every`` DEM steps) once the unbalanced-force ratio is below
``relax_tol`` — a discrete event that moves with the strain. This script measures it.

For REVs (``--particles`` × ``--chi`` × ``--seeds``, the default bonded scene of
:class:`coupling.rev_points.RevParams`) at two committed states,

- ``prepared``: the prepared packing under σ3 (ε = 0);
- ``loaded``: committed after the path of a biaxial Gauss point — εxx decreased by
  ``--path-increment`` steps to ``--loaded-strain`` (default −0.6 %), εyy solved at every
  increment so that σyy = −σ3 (lateral confinement, as in the FE biaxial), γxy = 0,
  εzz = 0 (plane strain), each increment evaluated and committed with the production
  settings (relax_tol 1e-2, condensed tangent);

and for every ``relax_tol`` of ``--tols``, it computes the production response
σ(ε) = :func:`coupling.rev_points.evaluate_rev` (base, restored from the committed state)
and Δσ(±δ) = σ(ε ± δ e_k) − σ(ε) for δ log-spaced in ``[--dmin, --dmax]`` and
k ∈ {εxx, εyy, γxy}; plus the three tangents (condensed, affine, perturbation with the
default step) at ε. The perturbed stresses use ``rev.point.load_and_relax`` — the very
code ``evaluate_rev`` runs for its stress, minus the tangent (checked bitwise on the base).

Analysis (per state, relax_tol, direction, REV):

- reference slope C_lin e_k = median of the central secants (σ(+δ) − σ(−δ))/2δ over
  δ ∈ [``LIN_LO``, ``LIN_HI``] (1e-6 … 1e-5, the decade that the measurement shows to be
  linear and above the floor);
- noise floor = median over δ ≤ ``FLOOR_MAX`` (1e-8) of ‖Δσ − C_lin δ e_k‖∞ [Pa];
- δ_lin = the smallest δ of the grid from which on (up to LIN_HI) the one-sided secant
  Δσ/δ is within ``LIN_TOL`` (10 %) of C_lin e_k (‖·‖₂ relative);
- capture of method m at δ: (C_m e_k)·S / ‖S‖², S = Δσ(δ)/δ (1 = the method predicts the
  measured secant exactly along it), and err_m = ‖S − C_m e_k‖/‖S‖.
- FE map: the residual ‖R_free‖ that a per-Gauss-point stress noise of 1 Pa (independent,
  all components) produces on the mesh of ``--case`` (Monte Carlo), and the Newton
  reference norm (external force + reactions on the free DOFs, :mod:`fem.newton`) for a
  uniform state (σxx, σyy) = (−σ3, −σ3) and (−σ3, σ_axial of the loaded REVs).

Usage::

    OPENBLAS_NUM_THREADS=1 python cases/roughness.py --out bench
        [--particles 100 300] [--chi 1 2] [--seeds 0 1 2] [--tols 1e-2 1e-3 1e-4]
        [--case cases/biaxial_rev.toml] [--analyze-only]

Writes ``roughness_raw.csv`` (one row per perturbed call), ``roughness_tangents.csv``
(tangents per state), ``roughness_summary.csv`` (per REV × state × tol × direction),
``roughness_capture.csv`` (per δ), ``roughness_fe.csv`` and ``roughness.png``; prints the
markdown tables of ``bench/roughness.md``.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

DIRECTIONS = ("exx", "eyy", "gxy")
METHODS = ("condensed", "affine", "perturbation")
LIN_LO, LIN_HI = 1e-6, 1e-5
FLOOR_MAX = 1e-8
PLATEAU = (1e-8, 1e-6)
LIN_TOL = 0.10
SIGMA3 = 20e6
STATES = ("prepared", "loaded", "prepared+step", "loaded+step")

RAW_COLUMNS = ("particles", "chi_star", "seed", "state", "relax_tol", "direction", "delta",
               "sign", "dsxx", "dsyy", "dsxy", "dem_steps", "base_dem_steps")


def stress_at(committed, strain, params):
    """The production stress (3,) of ``committed`` brought to plane-strain ``strain`` and
    relaxed (``evaluate_rev`` without its tangent), and the DEM steps it took;
    ``committed`` is not touched."""
    from coupling.voigt import strain_to_tensor, tensor_to_stress
    from rev.point import load_and_relax, pressure_of
    trial = committed.copy()
    out = load_and_relax(trial, strain_to_tensor(strain), params, pressure_of(committed))
    return tensor_to_stress(out["stress"])[0], out["load_steps"] + out["relax_steps"]


def loaded_state(assembly, params, target, increment, sigma3=SIGMA3, observer=None,
                 tol=1e-3, iterations=8):
    """Commit a biaxial Gauss-point path (σyy = −σ3, εzz = 0) down to εxx = target.

    Each increment: εxx −= ``increment``, εyy predicted from the last increment's ratio
    and corrected by Newton on σyy (the trial's c_yy,yy) until |σyy + σ3| < ``tol`` σ3 or
    ``iterations`` calls; the last call's trial is committed with the strain it answered.
    ``observer(i, assembly, strain, stress, tangent, diag, calls, dem_steps)`` is called
    after each commit (``calls`` REV calls, ``dem_steps`` their DEM steps, all of them)."""
    from coupling.rev_points import evaluate_rev
    n = int(round(abs(target) / increment))
    eyy, ratio = 0.0, -0.3
    path = []
    for i in range(1, n + 1):
        exx = -increment * i
        eyy_i = eyy + ratio * (-increment)
        steps = 0
        for calls in range(1, iterations + 1):
            trial, s, c, status, diag = evaluate_rev(assembly, np.array([exx, eyy_i, 0.0]), params)
            if status != 0:
                raise RuntimeError(f"path: REV failed at εxx = {exx} (status {status})")
            steps += int(diag["dem_steps"])
            r = s[1] + sigma3
            if abs(r) < tol * sigma3 or calls == iterations:
                break  # the strain of the committed trial is the one it answered
            eyy_i -= r / c[1, 1]
        ratio = (eyy_i - eyy) / (-increment)
        eyy = eyy_i
        assembly = trial
        path.append((exx, eyy, *s, diag["mean_damage"], diag["broken_fraction"]))
        if observer is not None:
            observer(i, trial, np.array([exx, eyy, 0.0]), s, c, diag, calls, steps)
    return assembly, np.array([exx, eyy, 0.0]), path


def run_rev(particles, chi, seed, tols, deltas, loaded_strain, path_increment, step):
    from coupling.rev_points import RevParams, evaluate_rev, prepare_realization
    base_params = RevParams(particles=particles, chi_star=chi, seed=seed)
    a0 = prepare_realization(base_params, 0, SIGMA3)
    a1, e1, path = loaded_state(a0.copy(), base_params, loaded_strain, path_increment)
    # "+step": the same committed states, probed at a trial strain one load step away
    # (Δεxx = −step, Δεyy = +step/3), where a Newton iteration of the next step evaluates
    # the REV: the load phase then has ~step/(rate·dt) DEM steps, and that count (a ceil)
    # moves with δ.
    dstep = np.array([-step, step / 3.0, 0.0])
    states = {"prepared": (a0, np.zeros(3)), "loaded": (a1, e1),
              "prepared+step": (a0, dstep), "loaded+step": (a1, e1 + dstep)}
    raw, tangents = [], []
    for state, (committed, eps) in states.items():
        for tol in tols:
            params = replace(base_params, relax_tol=tol)
            s0, steps0 = stress_at(committed, eps, params)
            row = dict(particles=particles, chi_star=chi, seed=seed, state=state, relax_tol=tol,
                       eps=eps.tolist(), sigma=s0.tolist(), base_dem_steps=steps0,
                       perturbation_step=params.perturbation)
            for m in METHODS:
                t = time.perf_counter()
                _, s, c, st, d = evaluate_rev(committed, eps, replace(params, tangent=m))
                row[m] = c.tolist()
                row[f"{m}_seconds"] = d["tangent_seconds"]
                if not np.array_equal(s, s0):
                    raise AssertionError("evaluate_rev and load_and_relax disagree")
            row["mean_damage"] = d["mean_damage"]
            row["broken_fraction"] = d["broken_fraction"]
            tangents.append(row)
            for k, name in enumerate(DIRECTIONS):
                for delta in deltas:
                    for sign in (1, -1):
                        e = eps.copy()
                        e[k] += sign * delta
                        s, steps = stress_at(committed, e, params)
                        ds = s - s0
                        raw.append(dict(particles=particles, chi_star=chi, seed=seed, state=state,
                                        relax_tol=tol, direction=name, delta=delta, sign=sign,
                                        dsxx=ds[0], dsyy=ds[1], dsxy=ds[2], dem_steps=steps,
                                        base_dem_steps=steps0))
    return raw, tangents, path


# --- analysis ------------------------------------------------------------------------

def _key(r):
    return (int(r["particles"]), float(r["chi_star"]), int(r["seed"]), r["state"],
            float(r["relax_tol"]))


def analyze(raw, tangents):
    tan = {_key(t): t for t in tangents}
    groups = {}
    for r in raw:
        groups.setdefault(_key(r) + (r["direction"],), []).append(r)
    summary, capture = [], []
    for gk, rows in sorted(groups.items()):
        k = DIRECTIONS.index(gk[-1])
        t = tan[gk[:-1]]
        deltas = np.array(sorted({float(r["delta"]) for r in rows}))
        plus = {float(r["delta"]): np.array([r["dsxx"], r["dsyy"], r["dsxy"]], float)
                for r in rows if int(r["sign"]) == 1}
        minus = {float(r["delta"]): np.array([r["dsxx"], r["dsyy"], r["dsxy"]], float)
                 for r in rows if int(r["sign"]) == -1}
        steps_changed = {float(r["delta"]): int(r["dem_steps"]) != int(r["base_dem_steps"])
                         for r in rows if int(r["sign"]) == 1}
        lin = [d for d in deltas if LIN_LO * 0.999 <= d <= LIN_HI * 1.001]
        central = np.array([(plus[d] - minus[d]) / (2 * d) for d in lin])
        c_lin = np.median(central, axis=0)
        floor = np.median([np.max(np.abs(plus[d] - c_lin * d)) for d in deltas if d <= FLOOR_MAX])
        # the noise a Newton correction of 1e-8 … 1e-6 sees (it grows with δ: sensitive
        # dependence of the DEM dynamics on the strain, plus single slip/damage events)
        plateau = np.median([np.max(np.abs(plus[d] - c_lin * d)) for d in deltas
                             if PLATEAU[0] * 0.999 <= d <= PLATEAU[1] * 1.001])
        jump = np.max([np.max(np.abs(plus[d] - c_lin * d)) for d in deltas
                       if d <= PLATEAU[1] * 1.001])
        ok = [np.linalg.norm(plus[d] / d - c_lin) <= LIN_TOL * np.linalg.norm(c_lin)
              for d in deltas]
        d_lin = np.nan
        upto = [j for j in range(len(deltas)) if deltas[j] <= LIN_HI * 1.001]
        for i in upto:
            if all(ok[j] for j in upto if j >= i):
                d_lin = deltas[i]
                break
        srow = dict(particles=gk[0], chi_star=gk[1], seed=gk[2], state=gk[3], relax_tol=gk[4],
                    direction=gk[5], c_lin_xx=c_lin[0], c_lin_yy=c_lin[1], c_lin_xy=c_lin[2],
                    c_lin_kk=c_lin[k], floor_Pa=floor, floor_rel=floor / SIGMA3, plateau_Pa=plateau,
                    jump_Pa=jump, delta_lin=d_lin,
                    base_dem_steps=rows[0]["base_dem_steps"], sigma_xx=t["sigma"][0],
                    sigma_yy=t["sigma"][1])
        for m in METHODS:
            cm = np.array(t[m])[:, k]
            srow[f"{m}_vs_lin"] = float(cm @ c_lin / (c_lin @ c_lin))
            srow[f"{m}_err_lin"] = float(np.linalg.norm(cm - c_lin) / np.linalg.norm(c_lin))
        summary.append(srow)
        for d in deltas:
            s = plus[d] / d
            crow = dict(particles=gk[0], chi_star=gk[1], seed=gk[2], state=gk[3],
                        relax_tol=gk[4], direction=gk[5], delta=d, secant_norm=np.linalg.norm(s),
                        secant_kk=s[k], steps_changed=int(steps_changed[d]),
                        dev_from_lin=np.max(np.abs(plus[d] - c_lin * d)))
            for m in METHODS:
                cm = np.array(t[m])[:, k]
                crow[f"capture_{m}"] = float(cm @ s / (s @ s)) if s @ s > 0 else np.nan
                crow[f"err_{m}"] = float(np.linalg.norm(s - cm) / np.linalg.norm(s)) \
                    if s @ s > 0 else np.nan
            capture.append(crow)
    return summary, capture


def fe_map(case_path, sigma_axial, n_samples=200, seed=0):
    """(‖R_free‖ per Pa of independent per-GP stress noise, reference norms) on the case mesh."""
    import tomllib
    from fem import biaxial_mesh, biaxial_problem
    case = tomllib.loads(Path(case_path).read_text())
    m, load = case["mesh"], case["loading"]
    mesh = biaxial_mesh(m["width"], m["height"], m["nx"], m["ny"], m.get("element", "Q1"))
    problem = biaxial_problem(mesh, m.get("element", "Q1"), load["confining_pressure"],
                              load.get("platens", "smooth"))
    asm = problem.assembler
    free, dirichlet = problem.free_dofs, problem.dirichlet_dofs
    rng = np.random.default_rng(seed)
    norms = [np.linalg.norm(asm.internal_force(rng.standard_normal((asm.n_points, 3)))[free])
             for _ in range(n_samples)]
    ones = np.zeros((asm.n_points, 3))
    ones[:, 1] = 1.0  # a uniform σyy error (the same sign everywhere: the worst case)
    uniform = np.linalg.norm(asm.internal_force(ones)[free])
    s3 = load["confining_pressure"]
    refs = {}
    for label, syy in (("prepared", -s3), ("loaded", sigma_axial)):
        stress = np.tile([-s3, syy, 0.0], (asm.n_points, 1))
        r = asm.internal_force(stress) - problem.external_force
        refs[label] = float(np.sqrt(np.sum(problem.external_force[free] ** 2)
                                    + np.sum(r[dirichlet] ** 2)))
    return dict(per_pa_random=float(np.median(norms)), per_pa_uniform_syy=float(uniform),
                reference_prepared=refs["prepared"], reference_loaded=refs["loaded"],
                n_points=asm.n_points, n_free=len(free), width=m["width"], height=m["height"],
                nx=m["nx"], ny=m["ny"])


# --- I/O -------------------------------------------------------------------------------

def _write(path, rows, columns=None):
    columns = columns or list(rows[0].keys())
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(float(v)) if isinstance(v, (float, np.floating)) else
                            int(v) if isinstance(v, np.integer) else v) for k, v in r.items()})


def _read(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def _tangent_rows(tangents):
    out = []
    for t in tangents:
        r = {k: v for k, v in t.items() if k not in METHODS and k not in ("eps", "sigma")}
        r.update(eps_xx=t["eps"][0], eps_yy=t["eps"][1], sigma_xx=t["sigma"][0],
                 sigma_yy=t["sigma"][1], sigma_xy=t["sigma"][2])
        for m in METHODS:
            for i in range(3):
                for j in range(3):
                    r[f"{m}_{i}{j}"] = t[m][i][j]
        out.append(r)
    return out


def _tangents_from_rows(rows):
    out = []
    for r in rows:
        t = dict(r)
        t["sigma"] = [float(r["sigma_xx"]), float(r["sigma_yy"]), float(r["sigma_xy"])]
        for m in METHODS:
            t[m] = [[float(r[f"{m}_{i}{j}"]) for j in range(3)] for i in range(3)]
        out.append(t)
    return out


def figure(capture, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    tols = sorted({float(c["relax_tol"]) for c in capture}, reverse=True)
    states = STATES
    fig, axes = plt.subplots(len(states), len(DIRECTIONS), figsize=(13, 13), sharex=True)
    colors = {t: c for t, c in zip(tols, ("C0", "C1", "C2", "C3"))}
    sel = [c for c in capture if int(c["particles"]) == 100 and float(c["chi_star"]) == 2.0
           and int(c["seed"]) == 0]
    for i, state in enumerate(states):
        for k, dname in enumerate(DIRECTIONS):
            ax = axes[i, k]
            for tol in tols:
                rows = sorted([c for c in sel if c["state"] == state and c["direction"] == dname
                               and float(c["relax_tol"]) == tol], key=lambda c: float(c["delta"]))
                d = np.array([float(c["delta"]) for c in rows])
                s = np.array([abs(float(c["secant_kk"])) for c in rows])
                ax.loglog(d, s, "o-", ms=3, color=colors[tol], label=f"measured, relax_tol {tol:g}")
                if tol == 1e-2:
                    for m, ls in zip(METHODS, ("--", ":", "-.")):
                        cap = np.array([float(c[f"capture_{m}"]) for c in rows])
                        # |C_m e_k|_k = capture·|S| along S is not the same; draw the diagonal
                        ax.axhline(abs(float(rows[0][f"{m}_kk"])) if f"{m}_kk" in rows[0] else np.nan,
                                   color="k", ls=ls, lw=1, label=f"{m} tangent" if (i, k) == (0, 0) else None)
            ax.set_title(f"{state}: ∂σ_{dname[1:]}/∂{dname}")
            ax.grid(alpha=0.3, which="both")
            if i == len(states) - 1:
                ax.set_xlabel("δ [-]")
            if k == 0:
                ax.set_ylabel("|Δσ_k|/δ [Pa]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("REV response secant |Δσ_kk(δ)|/δ (100 spheres, χ* = 2, seed 0); "
                 "horizontal lines: tangents at relax_tol 1e-2")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _med(values):
    v = np.array([float(x) for x in values], float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def tables(summary, capture, fe):
    out = []
    tols = sorted({float(s["relax_tol"]) for s in summary}, reverse=True)
    out.append("### Noise floor and linearity threshold (median over REVs and directions; "
               "max over REVs in brackets)\n")
    out.append("| state | particles | χ* | relax_tol | base DEM steps | floor δ≤1e-8 [Pa] | floor/σ3 | "
               "noise 1e-8≤δ≤1e-6 [Pa] | noise/σ3 | max jump δ≤1e-6 [Pa] | δ_lin (10 %) |")
    out.append("|---|---|---|---|---|---|---|---|---|---|---|")
    for state in STATES:
        for n in sorted({int(s["particles"]) for s in summary}):
            for chi in sorted({float(s["chi_star"]) for s in summary}):
                for tol in tols:
                    sel = [s for s in summary if s["state"] == state and int(s["particles"]) == n
                           and float(s["chi_star"]) == chi and float(s["relax_tol"]) == tol]
                    if not sel:
                        continue
                    fl = [float(s["floor_Pa"]) for s in sel]
                    dl = [float(s["delta_lin"]) for s in sel]
                    pl = [float(s["plateau_Pa"]) for s in sel]
                    jm = [float(s["jump_Pa"]) for s in sel]
                    out.append(f"| {state} | {n} | {chi:g} | {tol:g} | "
                               f"{_med([s['base_dem_steps'] for s in sel]):.0f} | "
                               f"{np.median(fl):.3g} [{np.max(fl):.3g}] | "
                               f"{np.median(fl) / SIGMA3:.2g} [{np.max(fl) / SIGMA3:.2g}] | "
                               f"{np.median(pl):.3g} [{np.max(pl):.3g}] | "
                               f"{np.median(pl) / SIGMA3:.2g} [{np.max(pl) / SIGMA3:.2g}] | "
                               f"{np.max(jm):.3g} | "
                               f"{np.nanmedian(dl):.2g} [{np.nanmax(dl):.2g}] |")
    out.append("\n### Tangents vs the measured linear slope C_lin (1e-6 ≤ δ ≤ 1e-5): "
               "projection (C_m e_k)·C_lin/|C_lin|², median over REVs and directions\n")
    out.append("| state | relax_tol | condensed | affine | perturbation (default h) | "
               "err condensed | err affine | err perturbation |")
    out.append("|---|---|---|---|---|---|---|---|")
    for state in STATES:
        for tol in tols:
            sel = [s for s in summary if s["state"] == state and float(s["relax_tol"]) == tol]
            out.append(f"| {state} | {tol:g} | " + " | ".join(
                f"{_med([s[f'{m}_vs_lin'] for s in sel]):.3f}" for m in METHODS) + " | " +
                " | ".join(f"{_med([s[f'{m}_err_lin'] for s in sel]):.3f}" for m in METHODS) + " |")
    out.append("\n### Capture of the measured secant Δσ(δ)/δ by each tangent, (C_m e_k)·S/|S|² "
               "(median over REVs and directions; 1 = exact); relax_tol = 1e-2 and fraction of "
               "calls whose DEM step count differs from the base call\n")
    deltas = sorted({float(c["delta"]) for c in capture})
    for state in STATES:
        out.append(f"\n**{state}**\n")
        out.append("| δ | " + " | ".join(f"{m} (tol {t:g})" for t in tols for m in METHODS[:1]) +
                   " | affine (1e-2) | perturbation (1e-2) | err condensed (1e-2) | "
                   "steps changed (1e-2) |")
        out.append("|---|" + "---|" * (len(tols) + 4))
        for d in deltas[::2] + ([deltas[-1]] if len(deltas) % 2 == 0 else []):
            cells = []
            for t in tols:
                sel = [c for c in capture if c["state"] == state and float(c["relax_tol"]) == t
                       and float(c["delta"]) == d]
                cells.append(f"{_med([c['capture_condensed'] for c in sel]):.3f}")
            sel = [c for c in capture if c["state"] == state and float(c["relax_tol"]) == 1e-2
                   and float(c["delta"]) == d]
            cells += [f"{_med([c['capture_affine'] for c in sel]):.3f}",
                      f"{_med([c['capture_perturbation'] for c in sel]):.3f}",
                      f"{_med([c['err_condensed'] for c in sel]):.3f}",
                      f"{np.mean([int(c['steps_changed']) for c in sel]):.2f}"]
            out.append(f"| {d:.2g} | " + " | ".join(cells) + " |")
    out.append("\n### |Δσ − C_lin δ|∞ [Pa] vs δ (median over REVs and directions)\n")
    tols_all = tols
    out.append("| state | relax_tol | particles | " + " | ".join(f"{d:.1g}" for d in deltas) + " |")
    out.append("|---|---|---|" + "---|" * len(deltas))
    for state in STATES:
        for t in tols_all:
            for n in sorted({int(c["particles"]) for c in capture}):
                cells = []
                for d in deltas:
                    sel = [c for c in capture if c["state"] == state and float(c["relax_tol"]) == t
                           and int(c["particles"]) == n and float(c["delta"]) == d]
                    cells.append(f"{_med([c['dev_from_lin'] for c in sel]):.2g}")
                out.append(f"| {state} | {t:g} | {n} | " + " | ".join(cells) + " |")
    if fe:
        sel = [s for s in summary if s["state"] == "loaded+step" and float(s["relax_tol"]) == 1e-2]
        pl = np.array([float(s["plateau_Pa"]) for s in sel])
        rms = float(np.sqrt(np.mean(pl ** 2)))
        out.append("\n### Newton floor implied (loaded+step, relax_tol 1e-2, all REVs)\n")
        out.append(f"- noise per Gauss point (RMS over REVs × directions of the 1e-8…1e-6 noise): "
                   f"{rms:.3g} Pa; median {np.median(pl):.3g} Pa; 90th percentile "
                   f"{np.percentile(pl, 90):.3g} Pa")
        r = fe["per_pa_random"] * rms
        out.append(f"- residual floor ‖R_free‖ ≈ {fe['per_pa_random']:.3g} N/m/Pa × {rms:.3g} Pa = "
                   f"{r:.3g} N/m")
        out.append(f"- relative to the reference norm: {r / fe['reference_loaded']:.2g} (loaded, "
                   f"{fe['reference_loaded']:.3g} N/m), {r / fe['reference_prepared']:.2g} "
                   f"(prepared, {fe['reference_prepared']:.3g} N/m)")
        sel = [s for s in summary if s["state"] == "prepared+step" and float(s["relax_tol"]) == 1e-2]
        pl = np.array([float(s["plateau_Pa"]) for s in sel])
        rms_p = float(np.sqrt(np.mean(pl ** 2)))
        out.append(f"- prepared+step: RMS noise {rms_p:.3g} Pa → ‖R_free‖ ≈ "
                   f"{fe['per_pa_random'] * rms_p:.3g} N/m = "
                   f"{fe['per_pa_random'] * rms_p / fe['reference_prepared']:.2g} of its reference")
        out.append("\n### FE map of the floor (mesh of the case)\n")
        out.append("| quantity | value |")
        out.append("|---|---|")
        for k, v in fe.items():
            out.append(f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |")
    return "\n".join(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="bench")
    p.add_argument("--particles", type=int, nargs="+", default=[100, 300])
    p.add_argument("--chi", type=float, nargs="+", default=[1.0, 2.0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--tols", type=float, nargs="+", default=[1e-2, 1e-3, 1e-4])
    p.add_argument("--dmin", type=float, default=1e-9)
    p.add_argument("--dmax", type=float, default=1e-4)
    p.add_argument("--per-decade", type=int, default=5)
    p.add_argument("--loaded-strain", type=float, default=-0.006)
    p.add_argument("--path-increment", type=float, default=5e-4)
    p.add_argument("--step", type=float, default=1e-3,
                   help="trial increment of the '+step' states (the case's initial_increment)")
    p.add_argument("--case", default="cases/biaxial_rev.toml")
    p.add_argument("--analyze-only", action="store_true")
    args = p.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.analyze_only:
        n_dec = np.log10(args.dmax / args.dmin)
        deltas = np.logspace(np.log10(args.dmin), np.log10(args.dmax),
                             int(round(n_dec * args.per_decade)) + 1)
        raw, tangents, paths = [], [], []
        for n in args.particles:
            for chi in args.chi:
                for seed in args.seeds:
                    t0 = time.perf_counter()
                    r, t, path = run_rev(n, chi, seed, args.tols, deltas, args.loaded_strain,
                                         args.path_increment, args.step)
                    raw += r
                    tangents += t
                    for row in path:
                        paths.append(dict(particles=n, chi_star=chi, seed=seed, eps_xx=row[0],
                                          eps_yy=row[1], sigma_xx=row[2], sigma_yy=row[3],
                                          sigma_xy=row[4], mean_damage=row[5],
                                          broken_fraction=row[6]))
                    print(f"REV n={n} chi*={chi:g} seed={seed}: {time.perf_counter() - t0:.1f} s",
                          file=sys.stderr, flush=True)
        _write(out / "roughness_raw.csv", raw, RAW_COLUMNS)
        _write(out / "roughness_tangents.csv", _tangent_rows(tangents))
        _write(out / "roughness_path.csv", paths)
    raw = _read(out / "roughness_raw.csv")
    tangents = _tangents_from_rows(_read(out / "roughness_tangents.csv"))
    summary, capture = analyze(raw, tangents)
    tan = {_key(t): t for t in tangents}
    for c in capture:  # the diagonal entries, for the figure
        t = tan[(int(c["particles"]), float(c["chi_star"]), int(c["seed"]), c["state"],
                 float(c["relax_tol"]))]
        k = DIRECTIONS.index(c["direction"])
        for m in METHODS:
            c[f"{m}_kk"] = t[m][k][k]
    _write(out / "roughness_summary.csv", summary)
    _write(out / "roughness_capture.csv", capture)
    sigma_axial = float(np.median([t["sigma"][0] for t in tangents if t["state"] == "loaded"]))
    fe = fe_map(args.case, sigma_axial) if Path(args.case).exists() else None
    if fe:
        _write(out / "roughness_fe.csv", [fe])
    figure(capture, out / "roughness.png")
    print(tables(summary, capture, fe))


if __name__ == "__main__":
    main()

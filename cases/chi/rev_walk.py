"""One REV of the χ* REV study (``python -m cases.chi_rev``, cases/chi_rev.py): its
parameters (the FE² study's ``[material]``), its Gauss-point walk with every increment
committed and recorded, the cheap noise probes about committed states, and its folder
(``records.csv``, ``noise.csv``, ``rev.json`` written last: the marker of a finished REV;
every file written atomically)."""
from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from cases.chi.design import base_case
from cases.path_stiffness import stiffnesses
from cases.roughness import DIRECTIONS, loaded_state, stress_at

#: the committed states whose noise is probed, as multiples of the peak strain
NOISE_AT = (0.6, 1.0, 1.5)
#: the probe sizes δ (each ±, along εxx, εyy, γxy): 12 calls per state
NOISE_DELTAS = (1e-9, 1e-8)
#: |σyy + σ3| < PATH_TOL σ3 at every committed increment (as cases/roughness.py)
PATH_TOL = 1e-3

RECORD_COLUMNS = ("increment", "exx", "eyy", "sxx", "syy", "sxy", "s1", "syy_residual",
                  "k_tangent", "k_secant", "calls", "dem_steps", "dem_steps_all",
                  "mean_damage", "broken_fraction", "seconds",
                  "c00", "c01", "c02", "c10", "c11", "c12", "c20", "c21", "c22")
NOISE_COLUMNS = ("state", "increment", "strain", "direction", "delta", "sign", "dsxx",
                 "dsyy", "dsxy", "deviation", "base_dem_steps", "dem_steps")


def rev_name(particles: int, chi: float, delta0: float, seed: int) -> str:
    return f"n{particles}_chi{chi:g}_d{delta0 * 1e6:g}um_s{seed}"


def material(particles: int, chi: float, delta0: float, seed: int) -> tuple[dict, float, float]:
    """The REV's ``[material]`` (the FE² study's, cases/chi_stats_base.toml, with
    particles, χ*, δn0 = δt0 and the packing seed replaced; ``kind`` and the pool keys
    dropped), σ3 [Pa] and the FE² Newton's stress tolerance [Pa] of that case."""
    case = base_case()
    m = {k: v for k, v in case["material"].items()
         if k not in ("kind", "realizations", "assignment")}
    m.update(particles=int(particles), chi_star=float(chi), delta_n0=float(delta0),
             delta_t0=float(delta0), seed=int(seed))
    return m, float(case["loading"]["confining_pressure"]), float(case["newton"]["stress_tol"])


def config(spec: dict) -> dict:
    """What makes an REV's records (compared on resume)."""
    m, sigma3, _ = material(spec["particles"], spec["chi"], spec["delta0"], spec["seed"])
    return dict(material=m, sigma3=sigma3, increment=spec["increment"], strain=spec["strain"],
                path_tol=PATH_TOL, noise_at=list(NOISE_AT), noise_deltas=list(NOISE_DELTAS))


# --- atomic files ---------------------------------------------------------------------

def atomic_write(path: Path, text: str) -> None:
    """``text`` into ``path`` through a temporary file renamed into place."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    with os.fdopen(fd, "w", newline="") as fh:
        fh.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def csv_text(rows: list[dict], columns) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(float(v)) if isinstance(v, (float, np.floating)) else
                        int(v) if isinstance(v, np.integer) else v) for k, v in r.items()})
    return buf.getvalue()


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: float(v) if k not in ("direction",) else v for k, v in r.items()}
                for r in csv.DictReader(fh)]


def state(folder: Path, spec: dict) -> str:
    """``finished`` (rev.json there, of this configuration), ``new`` or ``error`` (its
    recorded configuration differs: a ValueError)."""
    marker = folder / "rev.json"
    if not marker.is_file():
        return "new"
    recorded = json.loads(marker.read_text()).get("config")
    if recorded != config(spec):
        raise ValueError(f"{folder} holds an REV of another configuration; move it away or "
                         f"choose another --out")
    return "finished"


# --- the walk --------------------------------------------------------------------------

def corrected_axial(sxx: float, syy: float, c, sigma3: float) -> float:
    """The axial stress, compression positive, corrected to first order for the σyy
    control's residual r = σyy + σ3 (|r| < PATH_TOL σ3): −(σxx − c_xy,yy/c_yy,yy · r)."""
    r = syy + sigma3
    return -(sxx - c[0][1] / c[1][1] * r) if c[1][1] != 0 else -sxx


def walk(spec: dict, log=None) -> dict:
    """Walk one REV (module doc of cases/chi_rev.py) and write its folder; returns the
    rev.json content."""
    from coupling.rev_points import RevParams, evaluate_rev, prepare_realization
    folder = Path(spec["folder"])
    folder.mkdir(parents=True, exist_ok=True)
    cfg = config(spec)
    params = RevParams.from_dict(cfg["material"])
    sigma3 = cfg["sigma3"]
    t0 = time.perf_counter()
    a0 = prepare_realization(params, 0, sigma3)
    t_prep = time.perf_counter() - t0
    _, s0, c0, status, d0 = evaluate_rev(a0, np.zeros(3), params)
    if status != 0:
        raise RuntimeError(f"the prepared REV fails at ε = 0 (status {status})")
    committed = [a0]  # the committed states, by increment (0: prepared)
    rows = [dict(increment=0, exx=0.0, eyy=0.0, sxx=s0[0], syy=s0[1], sxy=s0[2],
                 s1=corrected_axial(s0[0], s0[1], c0, sigma3), syy_residual=s0[1] + sigma3,
                 k_tangent=math.nan, k_secant=math.nan, calls=1, dem_steps=d0["dem_steps"],
                 dem_steps_all=d0["dem_steps"], mean_damage=d0["mean_damage"],
                 broken_fraction=d0["broken_fraction"], seconds=0.0,
                 **{f"c{i}{j}": c0[i, j] for i in range(3) for j in range(3)})]
    captured = [({"step": 0, "axial_strain": 0.0, "top_reaction": 0.0}, np.zeros((1, 3)),
                 np.array([s0]), np.array([c0]))]
    clock = [time.perf_counter()]

    def observer(i, trial, strain, s, c, diag, calls, steps):
        now = time.perf_counter()
        committed.append(trial)
        captured.append(({"step": i, "axial_strain": strain[0], "top_reaction": 0.0},
                         np.array([strain]), np.array([s]), np.array([c])))
        kt = ks = math.nan
        st = stiffnesses(captured[-2:])
        if st:
            kt, ks = st[0]["k_tangent"], st[0]["k_secant"]
        rows.append(dict(increment=i, exx=strain[0], eyy=strain[1], sxx=s[0], syy=s[1],
                         sxy=s[2], s1=corrected_axial(s[0], s[1], c, sigma3),
                         syy_residual=s[1] + sigma3, k_tangent=kt, k_secant=ks, calls=calls,
                         dem_steps=diag["dem_steps"], dem_steps_all=steps,
                         mean_damage=diag["mean_damage"],
                         broken_fraction=diag["broken_fraction"], seconds=now - clock[0],
                         **{f"c{a}{b}": c[a, b] for a in range(3) for b in range(3)}))
        clock[0] = now
        if log and i % 50 == 0:
            log(f"chi_rev: {folder.name}: increment {i}, ε = {-100 * strain[0]:.2f} %")

    t1 = time.perf_counter()
    loaded_state(a0, params, -spec["strain"], spec["increment"], sigma3, observer=observer,
                 tol=PATH_TOL)
    t_walk = time.perf_counter() - t1
    atomic_write(folder / "records.csv", csv_text(rows, RECORD_COLUMNS))
    # the noise about committed states at multiples of the peak strain
    s1 = np.array([r["s1"] for r in rows])
    k = int(np.argmax(s1))
    strains = -np.array([r["exx"] for r in rows])
    t2 = time.perf_counter()
    noise = []
    for factor in NOISE_AT:
        target = factor * strains[k]
        if target > strains[-1] + 0.5 * spec["increment"] or k == 0:
            continue  # the walk does not reach it
        i = int(np.argmin(np.abs(strains - target)))
        noise += probe(committed[i], rows[i], params, factor, i)
    atomic_write(folder / "noise.csv", csv_text(noise, NOISE_COLUMNS))
    t_noise = time.perf_counter() - t2
    meta = dict(name=folder.name, particles=spec["particles"], chi_star=spec["chi"],
                delta0=spec["delta0"], seed=spec["seed"], config=cfg,
                increments=len(rows) - 1, bonds=int(a0.bond_i.shape[0]),
                prepare_seconds=t_prep, walk_seconds=t_walk, noise_seconds=t_noise,
                calls=int(sum(r["calls"] for r in rows)),
                dem_steps=int(sum(r["dem_steps_all"] for r in rows)),
                noise_calls=len(noise) + len({n["state"] for n in noise}))
    atomic_write(folder / "rev.json", json.dumps(meta, indent=2))
    return meta


def probe(assembly, row: dict, params, factor: float, increment: int) -> list[dict]:
    """The noise about one committed state (cases/roughness.py's floor, cheaply): the
    production stress σ(ε) at its own strain and σ(ε ± δ e_k) for δ of NOISE_DELTAS and
    k = εxx, εyy, γxy, each restarted from the committed state; the deviation
    ‖Δσ − C δ e_k‖∞ [Pa] with C the state's committed (condensed) tangent in place of
    roughness.py's measured C_lin (at δ ≤ 1e-8 their difference is ≲ 0.2 δ ‖C‖ ≈ 50 Pa)."""
    eps = np.array([row["exx"], row["eyy"], 0.0])
    c = np.array([[row[f"c{i}{j}"] for j in range(3)] for i in range(3)])
    base, base_steps = stress_at(assembly, eps, params)
    out = []
    for k, name in enumerate(DIRECTIONS):
        for delta in NOISE_DELTAS:
            for sign in (1, -1):
                e = eps.copy()
                e[k] += sign * delta
                s, steps = stress_at(assembly, e, params)
                ds = s - base
                dev = float(np.max(np.abs(ds - c[:, k] * sign * delta)))
                out.append(dict(state=factor, increment=increment, strain=-eps[0],
                                direction=name, delta=delta, sign=sign, dsxx=ds[0],
                                dsyy=ds[1], dsxy=ds[2], deviation=dev,
                                base_dem_steps=base_steps, dem_steps=steps))
    return out

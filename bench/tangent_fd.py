"""The REV tangent against finite differences of the REV call itself, where FE² uses it.

    python -m bench.tangent_fd --out DIR [--particles 100] [--seeds 0 1 2]
        [--regimes sticking sliding damage2 damage3 peak] [--increment 1e-4]

Every REV runs at the production settings (:class:`rev.point.RevParams` defaults:
relax_tol 1e-2, inertial number 1e-3, min_load_steps 20, condensed tangent); only
``particles``, ``seed``, ``bonds`` and ``chi_star`` change with the regime. A regime's
committed state is reached as FE² reaches it: successive :func:`rev.point.respond` calls
along a Gauss-point strain path, each trial committed (the biaxial-like path of the
default specimen: Δεxx = −``--path-increment`` per step, εyy solved each step so that
σyy = −σ3, εzz = γ = 0). From that committed state:

1. the *base call*: ``respond`` at ε = ε_c + ``--increment`` · d, d = (−1, r, 0) the
   direction of the last path step (r = Δεyy/|Δεxx|): a Newton iterate of a small load
   step. Its tangent C (the production condensed operator, with the call's sliding and
   damaging masks) is the one checked; from the same trial state the secant (the
   condensed operator without the damage term), the elastic one (no sliding, no damage
   term) and the affine one are formed for comparison;
2. the *noise* of the map ε ↦ σ at ε: ECnoise (:func:`fem.floor.noise_level`) on the
   stresses of ``--noise-points`` + 1 calls at ε + i·s·e_k, spacing s = ``--noise-spacing``,
   per column k, as a norm over (σxx, σyy, σxy) [Pa];
3. the FD step h: the smallest of :data:`H_GRID` (≥ ``--h-min``) with
   √2·noise_k/(h·‖C e_k‖) ≤ ``--noise-target`` for every column (the FD's noise error at
   most that fraction of the tangent's scale);
4. forward differences in the loading direction: FD_k = (σ(ε + s_k h e_k) − σ(ε))/(s_k h),
   s_k = the sign of the path's increment of component k (+ for γxy); every σ a
   ``respond`` call from the same committed state. Also at 2h (the FD's own spread: the
   nonlinearity inside the increment) and backward (−s_k h: how one-sided the map is).

Errors: per column ‖C e_k − FD_k‖/‖FD_k‖ and the 3×3 in Frobenius norm, for each
operator. Writes ``DIR/tangent_fd.csv`` (one row per regime × seed × column) and
``DIR/tangent_fd_table.md`` (the tables of ``bench/tangent_fd.md``). Set
OMP_NUM_THREADS=1 and OPENBLAS_NUM_THREADS=1 (as the fe2dem CLI does).
"""
from __future__ import annotations

import argparse
import csv
import os
import time
from dataclasses import replace

import numpy as np

from fem.floor import noise_level
from rev.point import RevParams, prepare_realization, respond
from rev.tangent import TangentOptions, affine_tangent, condensed_tangent

from coupling.voigt import PLANE_ROWS, strain_to_tensor, tangent6_to_plane, tensor_to_stress

__all__ = ["REGIMES", "H_GRID", "COLUMNS", "OPERATORS", "plane_call", "biaxial_path",
           "committed_state", "noise_per_column", "choose_h", "fd_columns", "operators",
           "relative_errors", "validate", "run_case", "main"]

SIGMA3 = 20e6
COLUMNS = ("exx", "eyy", "gxy")
OPERATORS = ("condensed", "secant", "elastic", "affine")
#: experimental variants of the condensed operator (``--variants``; not in the CSV): the
#: Coulomb coupling −μ·Kn·s⊗n of the sliding contacts (``coupled``), and with it the
#: contacts within 10 % of the cone counted as sliding (``coupled_band``)
VARIANTS = ("coupled", "coupled_band")
#: FD steps tried, smallest first
H_GRID = (1e-7, 2e-7, 5e-7, 1e-6, 2e-6, 5e-6, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4)

DAMAGE_MIN = 3
#: regime → (RevParams changes, pre-strain εxx of the committed state, "damage" or "peak", base
#: increment |Δεxx| or None for ``--increment``). Damage starts at εxx ≈ −0.5 % on the
#: bonded 100-sphere REVs (χ* = 3, seed 0: 3 bonds damaging in the step to −0.5 %, 8 in the
#: one to −0.6 %; peak −0.95 %), the frictional one slides from the first step (27 contacts
#: at the Coulomb cap at −0.3 %).
REGIMES = {
    # the prepared state, a small step: contacts stick (a few of ~250 at the cap), no bond
    # damages
    "sticking": (dict(bonds=True, chi_star=3.0), 0.0, 1e-5),
    # bonds off, past the elastic range of the frictional packing: contacts slide
    "sliding": (dict(bonds=False), -0.003, None),
    # progressive damage, χ* = 2 and 3: the first path step in which DAMAGE_MIN bonds
    # damaged (the next increment goes on damaging them)
    "damage2": (dict(bonds=True, chi_star=2.0), "damage", None),
    "damage3": (dict(bonds=True, chi_star=3.0), "damage", None),
    # χ* = 3 (the default case's), one path step before its peak stress
    "peak": (dict(bonds=True, chi_star=3.0), "peak", None),
}


# ------------------------------------------------------------------ one REV call
def plane_call(committed, eps, params: RevParams, pressure: float):
    """``respond`` at the plane-strain Voigt strain ``eps`` (3,): (Response, σ (3,))."""
    r = respond(committed, strain_to_tensor(eps), params, pressure=pressure,
                columns=PLANE_ROWS)
    if int(r.status) != 0:
        raise RuntimeError(f"REV call at ε = {np.asarray(eps).tolist()} failed: {r.status!r}")
    return r, tensor_to_stress(r.stress)[0]


def _broken(a) -> int:
    return int(np.count_nonzero(a.bond_mode >= 0)) if a.n_bonds else 0


def _damaging(committed, trial) -> int:
    return int(np.count_nonzero(trial.bond_chi > committed.bond_chi)) if trial.n_bonds else 0


# --------------------------------------------------------------------- the path
def biaxial_path(prepared, params: RevParams, target, increment: float,
                 sigma3: float = SIGMA3, max_strain: float = 0.03, servo_iterations: int = 8):
    """Commit a biaxial-like Gauss-point path from ``prepared``: Δεxx = −increment per step,
    εyy solved (Newton on the REV's own C_yy,yy) for σyy = −σ3 within 1e-3·σ3, εzz = γ = 0.

    ``target``: the εxx to stop at (< 0); ``"damage"``: stop after the first step in which
    at least :data:`DAMAGE_MIN` bonds damaged (χ grew); ``"peak"``: go on until |σxx| has
    fallen 2 % below its largest value. Either ends at εxx = −max_strain at the latest. Returns the committed steps, from the
    prepared state on: a list of dicts (state, eps (3,), sigma (3,), pressure, ratio
    Δεyy/|Δεxx| of the step, damaging and broken bonds, sliding contacts of the step).
    """
    from rev.point import pressure_of
    steps = [dict(state=prepared, eps=np.zeros(3), sigma=np.array([-sigma3, -sigma3, 0.0]),
                  pressure=pressure_of(prepared), ratio=0.3, damaging=0, broken=_broken(prepared),
                  n_sliding=0)]
    if not isinstance(target, str) and target >= 0.0:
        return steps
    limit = -max_strain if isinstance(target, str) else target
    best = 0.0
    while True:
        last = steps[-1]
        exx = last["eps"][0] - increment
        eyy = last["eps"][1] + last["ratio"] * increment
        for _ in range(servo_iterations):
            eps = np.array([exx, eyy, 0.0])
            r, s = plane_call(last["state"], eps, params, last["pressure"])
            res = s[1] + sigma3
            if abs(res) < 1e-3 * sigma3:
                break
            eyy -= res / tangent6_to_plane(r.tangent)[1, 1]
        steps.append(dict(state=r.trial, eps=eps, sigma=s, pressure=r.pressure,
                          ratio=(eps[1] - last["eps"][1]) / increment,
                          damaging=_damaging(last["state"], r.trial), broken=_broken(r.trial),
                          n_sliding=int(r.diagnostics["n_sliding"])))
        best = max(best, -s[0])
        if exx <= limit + 0.5 * increment:
            return steps
        if target == "peak" and -s[0] < 0.98 * best:
            return steps
        if target == "damage" and steps[-1]["damaging"] >= DAMAGE_MIN:
            return steps


def committed_state(steps, target, path_increment=5e-4):
    """(the committed step of the regime, largest |σxx| of the path, its index) from a path
    that reaches it (:func:`biaxial_path`, possibly run further): the step at εxx = target;
    for ``"damage"`` the first step in which :data:`DAMAGE_MIN` bonds damaged; for
    ``"peak"`` the step before the one of largest |σxx|."""
    sxx = np.array([-s["sigma"][0] for s in steps])
    if target == "peak":
        k = max(int(np.argmax(sxx)) - 1, 0)
    elif target == "damage":
        hits = [i for i, s in enumerate(steps) if s["damaging"] >= DAMAGE_MIN]
        k = hits[0] if hits else len(steps) - 1
    else:
        k = min(int(round(-target / path_increment)), len(steps) - 1)
    return steps[k], float(np.max(sxx)), k


# ----------------------------------------------------------------- the measures
def _unit(k: int, sign: float) -> np.ndarray:
    e = np.zeros(3)
    e[k] = sign
    return e


def noise_per_column(committed, eps, params, pressure, signs, spacing=1e-7, points=6):
    """ECnoise of σ (3,) along ε + i·spacing·s_k e_k, i = 0..points, per column:
    (noise [Pa] (3,), order k of the difference table (3,))."""
    noise, order = np.zeros(3), np.zeros(3, int)
    for k in range(3):
        values = [plane_call(committed, eps + i * spacing * _unit(k, signs[k]), params,
                             pressure)[1] for i in range(points + 1)]
        noise[k], order[k] = noise_level(np.array(values))
    return noise, order


def choose_h(noise, scale, target=0.01, h_min=1e-6):
    """The smallest h of H_GRID (≥ h_min) with √2·noise_k/(h·scale_k) ≤ target for all k
    (the largest of the grid if none)."""
    need = float(np.max(np.sqrt(2.0) * np.asarray(noise) / (target * np.asarray(scale))))
    for h in H_GRID:
        if h >= h_min and h >= need:
            return h
    return H_GRID[-1]


def fd_columns(committed, eps, sigma, params, pressure, h, signs):
    """(FD (3,3) with columns (σ(ε + s_k h e_k) − σ(ε))/(s_k h), probe info per column)."""
    fd = np.zeros((3, 3))
    info = []
    for k in range(3):
        r, s = plane_call(committed, eps + h * _unit(k, signs[k]), params, pressure)
        fd[:, k] = (s - sigma) / (signs[k] * h)
        info.append(dict(damaging=_damaging(committed, r.trial), broken=_broken(r.trial),
                         n_sliding=int(r.diagnostics["n_sliding"])))
    return fd, info


def operators(committed, response, variants=False) -> dict:
    """The plane-strain 3×3 operators of a base call: name → C (with ``variants``, also
    those of :data:`VARIANTS`)."""
    trial = response.trial
    damaging = trial.bond_chi > committed.bond_chi if trial.n_bonds else None
    sliding = trial.sliding.astype(bool) \
        if not trial.needs_list and trial.sliding.shape == trial.pair_i.shape else None
    masks = {"damaging": damaging, "sliding": sliding}

    def plane(**options):        # the standard sliding branch unless the coupling is asked
        return tangent6_to_plane(condensed_tangent(
            trial, TangentOptions(**{"coulomb_coupling": False, **options}), **masks))
    return {
        "condensed": tangent6_to_plane(response.tangent),
        "secant": plane(include_damage=False),
        "elastic": tangent6_to_plane(condensed_tangent(trial, TangentOptions(
            include_sliding=False, include_damage=False))),
        "affine": tangent6_to_plane(affine_tangent(trial)),
        **({"coupled": plane(coulomb_coupling=True),
            "coupled_band": plane(coulomb_coupling=True, cone_band=0.1)} if variants else {}),
    }


def relative_errors(C, fd):
    """(‖C e_k − FD_k‖/‖FD_k‖ (3,), ‖C − FD‖_F/‖FD‖_F)."""
    C, fd = np.asarray(C), np.asarray(fd)
    per = np.linalg.norm(C - fd, axis=0) / np.linalg.norm(fd, axis=0)
    return per, float(np.linalg.norm(C - fd) / np.linalg.norm(fd))


def validate(committed, eps, params: RevParams, pressure: float, signs, *, h=None,
             noise_target=0.01, h_min=1e-6, noise_spacing=1e-7, noise_points=6,
             extras=True, variants=False) -> dict:
    """Tangents of the REV call at ``eps`` (plane Voigt) from ``committed`` against forward
    FD of the call, per column and in Frobenius norm (see the module doc). ``h`` None:
    chosen from the measured noise (:func:`choose_h`); given: the noise is still measured
    when ``noise_points`` > 0. ``extras``: also the FD at 2h and backward."""
    params = replace(params, tangent="condensed")
    base, sigma = plane_call(committed, eps, params, pressure)
    ops = operators(committed, base, variants)
    # probes: the same call with the cheap affine operator (the stress does not depend on
    # the tangent asked for: checked bitwise on the base strain)
    probe = replace(params, tangent="affine")
    if not np.array_equal(plane_call(committed, eps, probe, pressure)[1], sigma):
        raise AssertionError("the stress of respond depends on the tangent asked for")
    signs = np.asarray(signs, float)
    scale = np.linalg.norm(ops["condensed"], axis=0)
    if noise_points > 0:
        noise, order = noise_per_column(committed, eps, probe, pressure, signs,
                                        noise_spacing, noise_points)
    else:
        noise, order = np.full(3, np.nan), np.zeros(3, int)
    if h is None:
        h = choose_h(noise, scale, noise_target, h_min)
    fd, info = fd_columns(committed, eps, sigma, probe, pressure, h, signs)
    out = dict(h=h, eps=np.asarray(eps, float), sigma=sigma, noise=noise, noise_order=order,
               fd=fd, probes=info, operators=ops,
               n_sliding=int(base.diagnostics["n_sliding"]),
               damaging=_damaging(committed, base.trial), broken=_broken(base.trial),
               broken_committed=_broken(committed), dem_steps=int(base.diagnostics["dem_steps"]),
               errors={m: relative_errors(C, fd) for m, C in ops.items()})
    out["noise_error"] = np.sqrt(2.0) * noise / (h * np.linalg.norm(fd, axis=0))
    if extras:
        fd2, _ = fd_columns(committed, eps, sigma, probe, pressure, 2 * h, signs)
        back, _ = fd_columns(committed, eps, sigma, probe, pressure, h, -signs)
        out["fd_2h"], out["fd_back"] = fd2, back
        out["spread_2h"] = relative_errors(fd2, fd)[0]
        out["asymmetry"] = relative_errors(back, fd)[0]
        out["errors_back"] = {m: relative_errors(C, back) for m, C in ops.items()}
    return out


# ----------------------------------------------------------------------- a case
_PATHS: dict = {}   # RevParams → the longest path committed so far (regimes share them)


def _path(params: RevParams, target, path_increment: float):
    """:func:`biaxial_path` from the prepared state, or the start of a path already
    committed for the same parameters (deterministic: the same steps)."""
    key = (params, path_increment)
    have = _PATHS.get(key)
    if have is not None and (have[0] == "peak" or have[0] == target):
        return have[1]      # a peak path holds every earlier state of the same REV
    steps = biaxial_path(prepare_realization(params, 0, SIGMA3), params, target,
                         path_increment)
    _PATHS[key] = (target, steps)
    return steps


def run_case(regime: str, particles: int, seed: int, *, increment=1e-4, path_increment=5e-4,
             noise_target=0.01, h_min=1e-6, noise_spacing=1e-7, noise_points=6,
             variants=False) -> dict:
    """One regime × packing: path, committed state, :func:`validate` at a step from it."""
    changes, target, own_increment = REGIMES[regime]
    increment = own_increment or increment
    params = RevParams(particles=particles, seed=seed, **changes)
    t0 = time.perf_counter()
    steps = _path(params, target, path_increment)
    step, peak, index = committed_state(steps, target, path_increment)
    d = np.array([-1.0, step["ratio"], 0.0])
    signs = np.array([-1.0, 1.0 if step["ratio"] >= 0 else -1.0, 1.0])
    out = validate(step["state"], step["eps"] + increment * d, params, step["pressure"], signs,
                   noise_target=noise_target, h_min=h_min, noise_spacing=noise_spacing,
                   noise_points=noise_points, variants=variants)
    out.update(regime=regime, particles=particles, seed=seed, chi_star=params.chi_star,
               bonds=params.bonds, committed_eps=step["eps"], committed_sigma=step["sigma"],
               path_peak=peak, path_steps=len(steps) - 1, committed_index=index,
               sxx_over_peak=-out["sigma"][0] / peak if target == "peak" else np.nan,
               increment=increment,
               signs=signs, seconds=time.perf_counter() - t0)
    return out


CSV_COLUMNS = (
    "regime", "particles", "seed", "bonds", "chi_star", "column", "committed_exx",
    "committed_eyy", "increment", "eps_exx", "eps_eyy", "sigma_xx", "sigma_yy", "sxx_over_peak",
    "path_peak_sxx", "n_sliding", "damaging", "broken_committed", "broken_base", "dem_steps",
    "h", "sign", "noise_pa", "noise_order", "noise_error", "fd_norm",
    "probe_damaging", "probe_broken", "probe_sliding",
    "err_condensed", "err_secant", "err_elastic", "err_affine",
    "frob_condensed", "frob_secant", "frob_elastic", "frob_affine",
    "spread_2h", "asymmetry", "err_back_condensed", "err_back_secant",
    "fd_xx", "fd_yy", "fd_xy", "condensed_xx", "condensed_yy", "condensed_xy", "seconds")


def rows_of(case: dict) -> list[dict]:
    rows = []
    for k, name in enumerate(COLUMNS):
        row = dict(regime=case["regime"], particles=case["particles"], seed=case["seed"],
                   bonds=case["bonds"], chi_star=case["chi_star"], column=name,
                   committed_exx=case["committed_eps"][0], committed_eyy=case["committed_eps"][1],
                   increment=case["increment"],
                   eps_exx=case["eps"][0], eps_eyy=case["eps"][1],
                   sigma_xx=case["sigma"][0], sigma_yy=case["sigma"][1],
                   sxx_over_peak=case["sxx_over_peak"], path_peak_sxx=-case["path_peak"],
                   n_sliding=case["n_sliding"], damaging=case["damaging"],
                   broken_committed=case["broken_committed"], broken_base=case["broken"],
                   dem_steps=case["dem_steps"], h=case["h"], sign=case["signs"][k],
                   noise_pa=case["noise"][k], noise_order=case["noise_order"][k],
                   noise_error=case["noise_error"][k],
                   fd_norm=float(np.linalg.norm(case["fd"][:, k])),
                   probe_damaging=case["probes"][k]["damaging"],
                   probe_broken=case["probes"][k]["broken"],
                   probe_sliding=case["probes"][k]["n_sliding"],
                   spread_2h=case["spread_2h"][k], asymmetry=case["asymmetry"][k],
                   err_back_condensed=case["errors_back"]["condensed"][0][k],
                   err_back_secant=case["errors_back"]["secant"][0][k],
                   seconds=case["seconds"])
        for m in OPERATORS:
            row[f"err_{m}"] = case["errors"][m][0][k]
            row[f"frob_{m}"] = case["errors"][m][1]
        for i, c in enumerate(("xx", "yy", "xy")):
            row[f"fd_{c}"] = case["fd"][i, k]
            row[f"condensed_{c}"] = case["operators"]["condensed"][i, k]
        rows.append(row)
    return rows


# ---------------------------------------------------------------------- tables
def _pct(x) -> str:
    return f"{100 * x:.2g}" if abs(100 * x) < 10 else f"{100 * x:.0f}"


def _spread(values) -> str:
    v = np.asarray(values, float)
    if v.size == 1:
        return _pct(v[0])
    return f"{_pct(np.median(v))} [{_pct(v.min())}–{_pct(v.max())}]"


def tables(rows: list[dict]) -> str:
    order = list(REGIMES)
    rows = sorted(rows, key=lambda r: (int(r["particles"]), order.index(r["regime"]),
                                       int(r["seed"])))
    by_case = {}
    for r in rows:
        by_case.setdefault((r["regime"], int(r["particles"]), int(r["seed"])), []).append(r)
    out = ["### Per REV (errors in %; columns εxx / εyy / γxy)", "",
           "| regime | N | seed | ε_base (xx, yy) [%] | σxx/peak | sliding | damaging (base / probes) "
           "| h | noise [Pa] (xx/yy/xy) | noise/(h·FD) [%] | condensed per column | condensed F "
           "| secant F | elastic F | affine F | FD 2h vs h | backward vs forward |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (regime, n, seed), rs in by_case.items():
        r0 = rs[0]
        col = lambda key: " / ".join(_pct(float(r[key])) for r in rs)
        noise = " / ".join(f"{float(r['noise_pa']):.2g}" for r in rs)
        out.append(
            f"| {regime} | {n} | {seed} | {100 * float(r0['eps_exx']):.3f}, "
            f"{100 * float(r0['eps_eyy']):.3f} | {float(r0['sxx_over_peak']):.3f} "
            f"| {r0['n_sliding']} | {r0['damaging']} / "
            f"{'/'.join(str(r['probe_damaging']) for r in rs)} | {float(r0['h']):.0e} "
            f"| {noise} | {col('noise_error')} "
            f"| {col('err_condensed')} | {_pct(float(r0['frob_condensed']))} "
            f"| {_pct(float(r0['frob_secant']))} | {_pct(float(r0['frob_elastic']))} "
            f"| {_pct(float(r0['frob_affine']))} | {col('spread_2h')} | {col('asymmetry')} |")
    out += ["", "### Per regime: median [min–max] over the seeds, errors in %", "",
            "| regime | N | seeds | condensed εxx | condensed εyy | condensed γxy | condensed F "
            "| secant F | elastic F | affine F | FD noise error (max col.) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    by_regime = {}
    for (regime, n, seed), rs in by_case.items():
        by_regime.setdefault((regime, n), []).append(rs)
    for (regime, n), cases in by_regime.items():
        per_col = [_spread([c[k]["err_condensed"] for c in cases]) for k in range(3)]
        frob = [_spread([c[0][f"frob_{m}"] for c in cases]) for m in OPERATORS]
        noise = _spread([max(float(r["noise_error"]) for r in c) for c in cases])
        out.append(f"| {regime} | {n} | {len(cases)} | " + " | ".join(per_col + frob + [noise])
                   + " |")
    return "\n".join(out) + "\n"


def write_csv(path, rows) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in CSV_COLUMNS})


def read_csv(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="folder for tangent_fd.csv and the table")
    ap.add_argument("--particles", type=int, nargs="+", default=[100])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--regimes", nargs="+", default=list(REGIMES), choices=list(REGIMES))
    ap.add_argument("--increment", type=float, default=1e-4,
                    help="base call's |Δεxx| from the committed strain, along the path")
    ap.add_argument("--path-increment", type=float, default=5e-4,
                    help="|Δεxx| of a committed path step")
    ap.add_argument("--noise-target", type=float, default=0.01,
                    help="largest FD noise error √2·noise/(h·‖C e_k‖) the h choice allows")
    ap.add_argument("--h-min", type=float, default=1e-6)
    ap.add_argument("--noise-spacing", type=float, default=1e-7)
    ap.add_argument("--noise-points", type=int, default=6)
    ap.add_argument("--append", action="store_true",
                    help="add the rows to DIR/tangent_fd.csv (the tables cover all of it)")
    ap.add_argument("--tables-only", action="store_true",
                    help="only rewrite the table from DIR/tangent_fd.csv")
    ap.add_argument("--variants", action="store_true",
                    help="also measure the experimental operators (printed, not in the CSV)")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    csv_path = os.path.join(args.out, "tangent_fd.csv")
    rows = read_csv(csv_path) if (args.append or args.tables_only) and \
        os.path.exists(csv_path) else []
    if not args.tables_only:
        for n in args.particles:
            # the peak path first: the damage3 state is a step of it (the same parameters)
            for regime in sorted(args.regimes, key=lambda r: (r != "peak", list(REGIMES).index(r))):
                for seed in args.seeds:
                    case = run_case(regime, n, seed, increment=args.increment,
                                    path_increment=args.path_increment,
                                    noise_target=args.noise_target, h_min=args.h_min,
                                    noise_spacing=args.noise_spacing,
                                    noise_points=args.noise_points, variants=args.variants)
                    new = rows_of(case)
                    rows += new
                    e = case["errors"]
                    print(f"{regime:9s} N={n} seed={seed}: h={case['h']:.0e} "
                          f"noise={np.array2string(case['noise'], precision=2)} Pa "
                          f"sliding={case['n_sliding']} damaging={case['damaging']} "
                          f"condensed {np.array2string(100 * e['condensed'][0], precision=2)} % "
                          f"(F {100 * e['condensed'][1]:.2f}), secant F "
                          f"{100 * e['secant'][1]:.2f}, affine F {100 * e['affine'][1]:.1f} % "
                          f"[{case['seconds']:.0f} s]"
                          + "".join(f", {m} F {100 * e[m][1]:.1f} %" for m in VARIANTS if m in e),
                          flush=True)
                    write_csv(csv_path, rows)
    table = tables(rows)
    with open(os.path.join(args.out, "tangent_fd_table.md"), "w") as f:
        f.write(table)
    print(table)


if __name__ == "__main__":
    main()

"""FE² cost model: time per Newton iteration and parallel efficiency on P MPI ranks.

    /work/venv/bin/python bench/cost_model.py [--samples 64] [--seed 20240] [--no-plot]

Runs in a few seconds (no DEM, no FE). Inputs are the MEASURED figures in this directory
(fe2_scaling.csv: REV call cost vs N; fe2_cost.csv: serial/Python/communication parts at
32 GPs; fe2_imbalance.csv: post-peak DEM-step imbalance) and the bench.fem_assembly figures; every
assumption is a named constant below and is repeated in bench/cost_model.md.

Model of one Newton iteration on P ranks (coupling/farm.py protocol):

    T_P = S_fe(ngp) + S_other(ngp)                    rank 0 serial (others idle)
        + T_bcast(P, 24·ngp B)                        strains, binomial tree
        + max_r Σ_{g in block r} c_g                  REV calls (incl. rank 0's own block)
        + T_gather(P, 184·ngp B) + P·t_unpickle       results to rank 0 (mpi4py pickles)

    T_1 = S_fe + S_other + Σ_g c_g,     efficiency E = T_1 / (P · T_P)

Per-GP cost c_g = t_tan(N)·(1+ε) + t_dem(N)·m_g·(1+ε') + t_loop, with m_g the DEM-step
multiplier (1 outside a shear band, k inside after the peak) and ε, ε' per-call noise
(lognormal, CV σ). The max over blocks is a seeded Monte-Carlo over band position and noise,
for the static contiguous blocks of coupling.farm.block and for cost-based blocks (cut at
equal cumulative cost of the previous iteration's measured per-GP costs: same band, fresh
noise).
"""
from __future__ import annotations

import argparse
import csv
import math
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

# ---------------------------------------------------------------- assumptions (see .md)
ALPHA = 1.5e-6          # s, MPI point-to-point latency (1-2 us, InfiniBand/Slingshot class)
BETA = 10e9             # B/s, bandwidth per link
PICKLE_BW = 5e9         # B/s, pickle/unpickle of the ndarray payload (memcpy class)
T_UNPICKLE_PART = 30e-6  # s, rank 0: pickle.loads + np.concatenate of one rank's part
                        #   (measured here 22-28 us loads + 4-6 us concat, loaded machine)
BYTES_STRAIN = 3 * 8    # per GP, bcast
BYTES_RESULT = 3 * 8 + 9 * 8 + 8 + 10 * 8   # per GP, gather: stress, tangent, status, 10 diag
BYTES_PICKLE_FIXED = 810                   # per part (measured: 994 B for 2 GPs, 6514 for 32)
T_LOOP = 1.0e-3 / 32    # s per GP, RevCells Python loop (fe2_cost: farm_loop 0.9-1.0 ms / 32 GP)
OTHER_FIXED = 3.0e-3    # s, Newton/stepping Python, residual, CSV+XDMF at 32 GPs (2.2-4.1 ms)
# bench.fem_assembly figures (ms per Newton iteration, Q1): (ngp, low, high)
FE_BENCH = [(512, 2.0, 2.0), (2048, 5.0, 8.0), (8192, 19.0, 28.0), (32768, 150.0, 190.0)]
STEPS_PRE = 460         # DEM steps per REV call pre-peak (fe2_imbalance steps 2-4: 460-492)
STEPS_POST = 100        # post-peak (steps 5-11: 52-206, mean 108); independent of N (fe2_scaling)
BAND_ANGLE = 55.0       # deg from horizontal (45° + φ/2, φ ≈ 20°)
NOISE_CV = 0.06         # total per-GP CV, calibrated: 0.8 % time imbalance, 2 ranks × 16 GP, pinned
PERSIST_SHARE = 0.5     # share of that variance that is persistent per GP (realization, contact
                        #   count) and so learnable; the rest is per-call jitter (unlearnable)
N_PREV = 4              # Newton iterations of the previous step averaged by the rebalancer
REBAL_MARGIN = 0.01     # rebalance only if the estimate predicts > 1 % lower max block
WIDTH, HEIGHT = 0.05, 0.1   # m, specimen (bench.fem_assembly / cases)

VARIANTS = {
    # name: (band DEM-step factor k, band width in elements, noise CV, other ∝ ngp?)
    "base":        (1.8, 2.0, NOISE_CV, False),   # k: worst measured step (0.48 imbalance @4)
    "strong_loc":  (5.0, 4.0, NOISE_CV, False),   # outside unloads elastically, wider band
    "noisy":       (1.8, 2.0, 0.25, False),       # unpinned / shared node scatter
    "serial_lin":  (1.8, 2.0, NOISE_CV, True),    # 'other' grows linearly with ngp
}
SCENARIOS = {  # name: (nx, ny, N spheres)
    "a: 64x128, N=1000": (64, 128, 1000),
    "b: 64x128, N=300": (64, 128, 300),
    "c: 16x32, N=1000": (16, 32, 1000),
}
RANKS = [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024]
REPORT = [64, 128, 256, 512, 1024]


# ---------------------------------------------------------------- fits of the measured data
def fit_rev_costs(path=os.path.join(HERE, "fe2_scaling.csv")):
    """t_dem = a·N·steps (µs/sphere/step) and t_tan = b·N^p from fe2_scaling.csv.

    The N = 400, I = 1e-4, 'second' row is excluded (hit by contention, 2.3× its twin)."""
    rows = list(csv.DictReader(open(path)))
    rows = [r for r in rows if not (r["particles"] == "400" and r["inertial_number"] == "0.0001"
                                    and r["call"] == "second")]
    n = np.array([float(r["particles"]) for r in rows])
    steps = np.array([float(r["dem_steps"]) for r in rows])
    dem = np.array([float(r["dem_seconds"]) for r in rows])
    tan = np.array([float(r["tangent_seconds"]) for r in rows])
    return _fit_costs(n, steps, dem, tan)


def _fit_costs(n, steps, dem, tan):
    """(a, b, p) of t_dem = a·N·steps (least squares through 0 over every row) and
    t_tan = b·N^p (log-log fit of the per-N medians); times in s."""
    x = n * steps
    a = float(np.sum(x * dem) / np.sum(x * x))          # least squares through 0
    ns = np.unique(n)
    med = np.array([np.median(tan[n == v]) for v in ns])
    p, logb = np.polyfit(np.log(ns), np.log(med), 1)
    return a, float(math.exp(logb)), float(p)


def fit_call_costs(path, tangent_solver=None):
    """The same fits from a per-call table of ``python -m bench.rev_call --csv`` (columns n,
    load_steps, relax_steps, dem_ms, tangent_ms; one row per N and seed, all of one REV
    setting — one inertial number, relaxation tolerance and tangent solver, else a
    ValueError; ``tangent_solver`` keeps the rows of that solver only):
    t_dem = a·N·steps through 0 over every row, t_tan = b·N^p over the per-N medians.
    Also returns the median DEM steps per call (the model's pre-peak steps)."""
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    if tangent_solver is not None:   # the rows of one solver (a table without it: direct)
        rows = [r for r in rows if (r.get("tangent_solver") or "direct") == tangent_solver]
    if not rows:
        raise ValueError(f"--calls {path}: no rows" + (
            f" of tangent_solver {tangent_solver!r}" if tangent_solver else ""))
    settings = sorted({(r["inertial_number"], r.get("relax_tol", ""),
                        r.get("tangent_solver", ""), r.get("tangent_tol", "")) for r in rows})
    if len(settings) > 1:   # the fits are of one REV setting: mixing them means nothing
        raise ValueError(f"--calls {path}: {len(settings)} REV settings (inertial_number, "
                         f"relax_tol, tangent_solver, tangent_tol) {settings}; valid is a "
                         "table of one setting (one --inertial, one --relax-tol and one "
                         "--tangent-solver value of bench.rev_call)")
    n = np.array([float(r["n"]) for r in rows])
    steps = np.array([float(r["load_steps"]) + float(r["relax_steps"]) for r in rows])
    dem = np.array([float(r["dem_ms"]) for r in rows]) * 1e-3
    tan = np.array([float(r["tangent_ms"]) for r in rows]) * 1e-3
    if np.unique(n).size < 2:
        raise ValueError(f"--calls {path}: the tangent fit needs at least two sphere counts")
    return _fit_costs(n, steps, dem, tan), float(np.median(steps))


def fe_time(ngp):
    """Rank 0 FE assembly + solve [s]: log-log interpolation of bench.fem_assembly (mid of range),
    power-law extrapolation with the last segment's exponent beyond 32768 GPs."""
    g = np.array([r[0] for r in FE_BENCH], float)
    t = np.array([(r[1] + r[2]) / 2 for r in FE_BENCH]) * 1e-3
    if ngp <= g[-1]:
        return float(np.exp(np.interp(np.log(ngp), np.log(g), np.log(t))))
    e = math.log(t[-1] / t[-2]) / math.log(g[-1] / g[-2])
    return float(t[-1] * (ngp / g[-1]) ** e)


def fe_exponent():
    g = np.array([r[0] for r in FE_BENCH], float)
    t = np.array([(r[1] + r[2]) / 2 for r in FE_BENCH])
    return float(np.polyfit(np.log(g), np.log(t), 1)[0]), \
        float(math.log(t[-1] / t[-2]) / math.log(g[-1] / g[-2]))


def other_time(ngp, linear=False):
    """Rank 0 Python besides FE: 3 ms at 32 GPs + as much again as FE assembly+solve (base),
    or 3 ms·ngp/32 (variant serial_lin)."""
    return OTHER_FIXED * ngp / 32 if linear else OTHER_FIXED + fe_time(ngp)


def comm_time(P, ngp):
    """bcast of the strains + gather of the results, as mpi4py's pickled bcast/gather do it."""
    if P == 1:
        return 0.0
    L = math.ceil(math.log2(P))
    m_b = BYTES_STRAIN * ngp + 150
    bcast = L * (ALPHA + m_b / BETA) + 2 * m_b / PICKLE_BW            # binomial, unpipelined
    m_g = BYTES_RESULT * ngp + BYTES_PICKLE_FIXED * P
    gather = (L * ALPHA                                  # MPI_Gather of the byte counts
              + (P - 1) * ALPHA + m_g / BETA             # Gatherv: linear at the root
              + m_g / PICKLE_BW + (P - 1) * T_UNPICKLE_PART)
    return bcast + gather


# ---------------------------------------------------------------- per-GP costs
def gauss_points(nx, ny):
    """(ngp, 2) Q1 2×2 Gauss points, ordered g = 4e + q, elements column-major (x outer),
    as skfem's MeshQuad.init_tensor numbers them (checked with fem.mesh.biaxial_mesh)."""
    hx, hy = WIDTH / nx, HEIGHT / ny
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")   # x outer
    cx, cy = (ix.ravel() + 0.5) * hx, (iy.ravel() + 0.5) * hy
    o = 0.5 / math.sqrt(3)
    q = np.array([[-o, -o], [o, -o], [o, o], [-o, o]])
    x = (cx[:, None] + q[None, :, 0] * hx).ravel()
    y = (cy[:, None] + q[None, :, 1] * hy).ravel()
    return np.stack([x, y], 1), min(hx, hy)


def band_mask(xy, h, width_el, rng):
    """GPs within width_el·h/2 of a line at ±BAND_ANGLE through a random point of the middle
    half of the specimen."""
    th = math.radians(BAND_ANGLE) * rng.choice([-1, 1])
    x0 = rng.uniform(0.25, 0.75) * WIDTH
    y0 = rng.uniform(0.25, 0.75) * HEIGHT
    d = np.abs(-(xy[:, 0] - x0) * math.sin(th) + (xy[:, 1] - y0) * math.cos(th))
    return d < 0.5 * width_el * h


def lognormal(rng, cv, size):
    s = math.sqrt(math.log1p(cv * cv))
    return rng.lognormal(-0.5 * s * s, s, size)


def block_max(c, P):
    ngp = c.size
    edges = np.arange(P + 1) * ngp // P            # coupling.farm.block
    cs = np.concatenate([[0.0], np.cumsum(c)])
    return float(np.max(cs[edges[1:]] - cs[edges[:-1]]))


def _max_over(cs, edges):
    return float(np.max(cs[edges[1:]] - cs[edges[:-1]]))


def rebalanced_max(c_est, c_now, P):
    """Contiguous blocks cut where the estimated costs' cumulative sum is nearest to k·C/P
    (≥ 1 GP per block); kept only if the estimate predicts a max block > REBAL_MARGIN lower
    than the static split's, else the static blocks stay (what an implementation would do)."""
    ngp = c_now.size
    ce = np.concatenate([[0.0], np.cumsum(c_est)])
    targets = np.arange(1, P) * ce[-1] / P
    hi = np.clip(np.searchsorted(ce, targets), 1, ngp)
    lo = hi - 1
    edges = np.where(np.abs(ce[hi] - targets) < np.abs(ce[lo] - targets), hi, lo)
    edges = np.concatenate([[0], edges, [ngp]])
    # enforce strictly increasing edges (≥ 1 GP per block) from both ends
    idx = np.arange(P + 1)
    edges = np.maximum(edges, idx)
    edges = np.minimum(edges, ngp - P + idx)
    edges = np.maximum.accumulate(edges - idx) + idx       # e_j - j non-decreasing
    static = np.arange(P + 1) * ngp // P
    cs = np.concatenate([[0.0], np.cumsum(c_now)])
    if _max_over(ce, edges) < (1 - REBAL_MARGIN) * _max_over(ce, static):
        return _max_over(cs, edges)
    return _max_over(cs, static)


def simulate(nx, ny, N, phase, variant, ranks, samples, seed, fits, steps_pre=STEPS_PRE):
    a, b, p = fits
    k, width_el, cv, lin = VARIANTS[variant]
    t_tan = b * N ** p
    steps = steps_pre if phase == "pre" else STEPS_POST
    t_dem = a * N * steps
    xy, h = gauss_points(nx, ny)
    ngp = xy.shape[0]
    rng = np.random.default_rng(seed)
    imb = {P: [] for P in ranks}
    imb_rb = {P: [] for P in ranks}
    means = []
    for _ in range(samples):
        m = np.ones(ngp)
        if phase == "post":
            m[band_mask(xy, h, width_el, rng)] = k

        cv_p = cv * math.sqrt(PERSIST_SHARE)
        cv_c = cv * math.sqrt(1 - PERSIST_SHARE)
        f = lognormal(rng, cv_p, ngp)             # persistent per GP

        def draw():
            return f * (t_tan * lognormal(rng, cv_c, ngp) + t_dem * m * lognormal(rng, cv_c, ngp)) \
                + T_LOOP
        c_prev = np.mean([draw() for _ in range(N_PREV)], axis=0)
        c = draw()
        means.append(c.sum())
        for P in ranks:
            imb[P].append(block_max(c, P) / (c.sum() / P))
            imb_rb[P].append(rebalanced_max(c_prev, c, P) / (c.sum() / P))
    work = float(np.mean(means))
    s_fe, s_other = fe_time(ngp), other_time(ngp, lin)
    out = []
    T1 = s_fe + s_other + work
    for P in ranks:
        for mode, d in (("static", imb), ("rebalanced", imb_rb)):
            r = float(np.mean(d[P]))
            rev = work / P * r
            comm = comm_time(P, ngp)
            T = s_fe + s_other + comm + rev
            E = T1 / (P * T)
            loss_imb = (rev - work / P) / T
            loss_ser = (s_fe + s_other) * (P - 1) / P / T
            loss_comm = comm / T
            losses = {"imbalance": loss_imb, "serial FE/Python": loss_ser,
                      "communication": loss_comm}
            out.append(dict(scenario=None, variant=variant, phase=phase, mode=mode, ranks=P,
                            ngp=ngp, N=N, t_call=work / ngp, rev_s=rev, serial_s=s_fe + s_other,
                            comm_s=comm, T_s=T, T1_s=T1, efficiency=E, imbalance=r - 1,
                            loss_imbalance=loss_imb, loss_serial=loss_ser, loss_comm=loss_comm,
                            limiting=max(losses, key=losses.get) if P > 1 else "-"))
    return out


def crossing(rows, level=0.5):
    """First rank count (log2-interpolated) at which efficiency falls below ``level``."""
    rows = sorted(rows, key=lambda r: r["ranks"])
    for r0, r1 in zip(rows, rows[1:]):
        if r0["efficiency"] >= level > r1["efficiency"]:
            f = (r0["efficiency"] - level) / (r0["efficiency"] - r1["efficiency"])
            return 2 ** (math.log2(r0["ranks"]) + f * (math.log2(r1["ranks"]) - math.log2(r0["ranks"])))
    return None


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=48)
    ap.add_argument("--seed", type=int, default=20240)
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--out", default=None,
                    help="folder of cost_model.csv/png (default bench/, or with --calls "
                         "bench/cost_model_<its name>/)")
    ap.add_argument("--calls", default=None, metavar="CSV",
                    help="re-feed the REV costs from a table of python -m bench.rev_call "
                         "--csv (DEM and tangent per call, DEM steps per call as the pre-peak "
                         "steps) instead of fe2_scaling.csv; adds the 8x16 band specimen at "
                         "N = 100 and 300")
    ap.add_argument("--tangent-solver", default=None, choices=("direct", "iterative"),
                    help="with --calls: fit the rows of this tangent solver only (a table of "
                         "bench.rev_call --tangent-solver direct iterative holds both)")
    args = ap.parse_args(argv)
    if args.tangent_solver and not args.calls:
        ap.error("--tangent-solver needs --calls")

    scenarios = dict(SCENARIOS)
    steps_pre = STEPS_PRE
    if args.calls:
        try:
            fits, steps_pre = fit_call_costs(args.calls, args.tangent_solver)
        except (OSError, KeyError, ValueError) as exc:
            ap.error(f"{type(exc).__name__}: {exc}")
        stem = os.path.splitext(os.path.basename(args.calls))[0] + (
            f"_{args.tangent_solver}" if args.tangent_solver else "")
        out = args.out or os.path.join(HERE, f"cost_model_{stem}")
        scenarios.update({"d: 8x16, N=300": (8, 16, 300), "e: 8x16, N=100": (8, 16, 100)})
        print(f"REV costs from {args.calls}; {steps_pre:.0f} DEM steps per call pre-peak, "
              f"{STEPS_POST} post-peak (unchanged)")
    else:
        fits = fit_rev_costs()
        out = args.out or HERE
    args.out = out
    a, b, p = fits
    e_all, e_last = fe_exponent()
    print(f"fits: DEM {a * 1e6:.3f} us/sphere/step; tangent {b * 1e3:.4f} ms·N^{p:.2f} "
          f"(N=300: {b * 300 ** p * 1e3:.0f} ms, N=1000: {b * 1e3 ** p * 1e3:.0f} ms); "
          f"FE exponent {e_all:.2f} (all), {e_last:.2f} (32x64->64x128)")

    rows = []
    for si, (name, (nx, ny, N)) in enumerate(scenarios.items()):
        ngp = 4 * nx * ny
        ranks = [P for P in sorted(set(RANKS + [2 ** i for i in range(int(math.log2(ngp)) + 1)]))
                 if P <= ngp]
        for vi, variant in enumerate(VARIANTS):
            for phase in ("pre", "post"):
                if variant != "base" and phase == "pre" and variant == "strong_loc":
                    continue
                seed = args.seed + 1000 * si + 100 * vi + (phase == "post")
                for r in simulate(nx, ny, N, phase, variant, ranks, args.samples, seed, fits,
                                  steps_pre):
                    r["scenario"] = name
                    rows.append(r)

    keys = list(rows[0])
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "cost_model.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})

    def sel(s, v, ph, mode):
        return [r for r in rows if r["scenario"] == s and r["variant"] == v and r["phase"] == ph
                and r["mode"] == mode]

    print("\nbase variant; E = T1/(P·T_P); losses are shares of T_P; static = coupling.farm.block,"
          " rebal = blocks cut on the previous iteration's per-GP costs")
    print("| scenario | phase | P | GP/rank | T_P [s] | E static | E rebal | imbalance | "
          "loss: imb / serial / comm | limiting |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in SCENARIOS:
        for ph in ("pre", "post"):
            st = {r["ranks"]: r for r in sel(s, "base", ph, "static")}
            rb = {r["ranks"]: r for r in sel(s, "base", ph, "rebalanced")}
            for P in [1] + REPORT:
                r = st[P]
                print(f"| {s} | {ph} | {P} | {r['ngp'] // P} | {r['T_s']:.3f} | "
                      f"{r['efficiency']:.3f} | {rb[P]['efficiency']:.3f} | "
                      f"{100 * r['imbalance']:.1f} % | {100 * r['loss_imbalance']:.1f} / "
                      f"{100 * r['loss_serial']:.1f} / {100 * r['loss_comm']:.1f} % | "
                      f"{r['limiting']} |")
    print("\nrank count at which E drops below 50 % (static / rebalanced; '>ngp' = never):")
    print("| scenario | variant | phase | T_call [s] | E(1024) static | E(1024) rebal | "
          "P(E<0.5) static | P(E<0.5) rebal | limiting at 1024 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for s in SCENARIOS:
        for v in VARIANTS:
            for ph in ("pre", "post"):
                st, rb = sel(s, v, ph, "static"), sel(s, v, ph, "rebalanced")
                if not st:
                    continue
                c1, c2 = crossing(st), crossing(rb)
                r1024 = next(r for r in st if r["ranks"] == 1024)
                e2 = next(r for r in rb if r["ranks"] == 1024)["efficiency"]
                fmt = lambda c: f"{c:.0f}" if c else f">{st[0]['ngp']}"  # noqa: E731
                print(f"| {s} | {v} | {ph} | {r1024['t_call']:.3f} | {r1024['efficiency']:.3f} | "
                      f"{e2:.3f} | {fmt(c1)} | {fmt(c2)} | {r1024['limiting']} |")

    extra = [name for name in scenarios if name not in SCENARIOS]
    if extra:
        print("\nthe band specimen (8x16 Q1, 512 GPs), base variant, static blocks: time per "
              "Newton iteration")
        print("| scenario | phase | P | T_call [s] | T_P [s] | E static |")
        print("|---|---|---|---|---|---|")
        for s_ in extra:
            for ph in ("pre", "post"):
                for r in sel(s_, "base", ph, "static"):
                    if r["ranks"] in (1, 2, 4, 16, 64):
                        print(f"| {s_} | {ph} | {r['ranks']} | {r['t_call']:.4f} | "
                              f"{r['T_s']:.2f} | {r['efficiency']:.3f} |")

    if not args.no_plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), sharey=True)
        for ax, s in zip(axes, SCENARIOS):
            for ph, ls in (("pre", ":"), ("post", "-")):
                for mode, col in (("static", "C0"), ("rebalanced", "C2")):
                    rr = sel(s, "base", ph, mode)
                    ax.plot([r["ranks"] for r in rr], [r["efficiency"] for r in rr], ls,
                            color=col, marker="o", ms=3 if mode == "static" else 2,
                            lw=2.5 if mode == "static" else 1.0, label=f"{mode}, {ph}-peak")
            rr = sel(s, "strong_loc", "post", "static")
            ax.plot([r["ranks"] for r in rr], [r["efficiency"] for r in rr], "--", color="C3",
                    label="static, strong localisation")
            rr = sel(s, "strong_loc", "post", "rebalanced")
            ax.plot([r["ranks"] for r in rr], [r["efficiency"] for r in rr], "--", color="C2",
                    label="rebalanced, strong localisation")
            rr = sel(s, "serial_lin", "post", "static")
            ax.plot([r["ranks"] for r in rr], [r["efficiency"] for r in rr], "-.", color="C1",
                    label="static, 'other' ∝ ngp")
            ax.axhline(0.5, color="grey", lw=0.8)
            for P in REPORT:
                ax.axvline(P, color="grey", lw=0.3)
            ax.set_xscale("log", base=2)
            ax.set_title(s)
            ax.set_xlabel("MPI ranks")
            ax.set_ylim(0, 1.05)
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("predicted efficiency T1 / (P T_P)")
        axes[0].legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, "cost_model.png"), dpi=110)
        print(f"\nwrote {os.path.join(args.out, 'cost_model.csv')} and cost_model.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

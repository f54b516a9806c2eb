"""Issue 35: the iterative condensed tangent against the direct one and two oracles.

    python -m bench.tangent_oracle [--n 1000] [--seed 1] [--inertial 1e-3] [--call 6]
                                   [--fd-h 1e-6 2e-6 5e-6] [--fd-relax-tol TOL] [--no-fd]
                                   [--cond]
    python -m bench.tangent_oracle --scan --n 300 --seeds 0 1 2 3 4 --inertial 1e-3

``--scan`` walks bench.rev_call's path for each seed and prints, per call, the
``tan err`` of bench.rev_call (the iterative plane tangent's largest relative distance
from the direct one), which branch form_tangent returned for each solver, and the raw
distance of the two solvers on each branch (no check). Without it, one call in detail:

Rebuilds the state of bench.rev_call's path (plane strain, εyy = −k·1e-3, εxx = 0.3·k·1e-3,
every call committed; ``--call`` counts from 0) and prints, for the refined sliding branch
(Coulomb coupling, cone band 0.1, what RevParams asks for) and the standard one (what
rev.point.form_tangent falls back to), the plane-strain block (xx, yy, xy) of:

* the direct and iterative condensed tangents (rev.tangent.condensed_tangent),
* the dense oracle: K = Σ Bᵀ k B assembled densely in numpy straight from the interaction
  list (its own B, not rev.blocks'), the same dead DOFs dropped (deleted, not replaced by
  identity rows), the same pin, solved by numpy.linalg.solve with the same 1e-12
  regularisation and by numpy.linalg.lstsq without it (minimum-norm, a pseudo-inverse),
* the relative residuals ‖K_uu X − K_uE‖/‖K_uE‖ per column, the condition number of K_uu
  (2-norm, dense SVD; skipped above 4000 DOFs unless --cond),
* the refined branch's acceptance test as rev.point applies it for each solver (the full
  6×6 norm for "direct", the plane block for "iterative", against the same block of the
  affine tangent), and which branch form_tangent returns for each solver,

and (unless --no-fd) forward finite differences of the REV call itself: σ(ε + s·h·e_k) −
σ(ε) over s·h, every σ a rev.point.respond from the same committed state (s = +, −, + for
εxx, εyy, γxy: the path's loading direction), at each --fd-h; the relative distance of
each operator from them per column and in the Frobenius norm of the 3×3.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

from bench.rev_call import PLANE_ROWS, SIGMA3, strain_path
from rev import tangent as T
from rev.diagnostics import stress
from rev.interactions import interactions
from rev.blocks import drop_dofs, particle_graph, strain_operator
from rev.krylov import gmres, matvec
from rev.multifrontal import regularised
from rev.point import (RevParams, form_tangent, prepare_realization, pressure_from_stress,
                       respond)
from rev.status import RevStatus

PLANE = np.ix_(PLANE_ROWS, PLANE_ROWS)


def state_at(n, seed, inertial, call, solver="iterative"):
    """(committed, response, strain, pressure, params) of call ``call`` of the path."""
    params = RevParams(particles=n, chi_star=3.0, inertial_number=inertial,
                       tangent_solver=solver)
    path = strain_path(1e-3, 0.02, 0.3)
    committed = prepare_realization(replace(params, seed=seed), 0, SIGMA3)
    p = pressure_from_stress(stress(committed))
    for k, strain in enumerate(path[:call + 1]):
        r = respond(committed, strain, params, pressure=p, columns=())
        if r.status != RevStatus.OK:
            raise RuntimeError(f"call {k}: {r.status}")
        if k == call:
            return committed, r, strain, p, params
        committed, p = r.trial, r.pressure


def masks(committed, trial):
    """The damaging and sliding masks rev.point._tangent passes."""
    damaging = trial.bond_chi > committed.bond_chi if trial.n_bonds else None
    return {"damaging": damaging, "sliding": trial.sliding.astype(bool)}


BRANCHES = {"refined": dict(cone_band=0.1, coulomb_coupling=True),
            "standard": dict(coulomb_coupling=False)}


def dense_system(a, options, damaging, sliding):
    """(K (6N+6)² dense, live (N,6), volume): K = Σ Bᵀ k B over the interaction list, the
    DOFs [u_0 θ_0 … u_{N−1} θ_{N−1} E], and the live DOFs as rev.tangent._condensed picks
    them (nonzero diagonal, the best-connected particle's translation pinned)."""
    i, j, d, nrm, ri, rj, k = interactions(a, options, damaging=damaging,
                                           sliding=sliding)[:7]
    N = a.n_particles
    M = i.size
    B = np.zeros((M, 3, 18))
    eye = np.eye(3)
    B[:, :, 0:3] = -eye
    B[:, :, 6:9] = eye
    nx = np.zeros((M, 3, 3))                  # [n]×: [n]× w = n × w
    nx[:, 0, 1], nx[:, 0, 2] = -nrm[:, 2], nrm[:, 1]
    nx[:, 1, 0], nx[:, 1, 2] = nrm[:, 2], -nrm[:, 0]
    nx[:, 2, 0], nx[:, 2, 1] = -nrm[:, 1], nrm[:, 0]
    # −(r θ) × n = n × (r θ) = r [n]× θ
    B[:, :, 3:6] = ri[:, None, None] * nx
    B[:, :, 9:12] = rj[:, None, None] * nx
    B[:, :, 12:18] = strain_operator(d)
    Kl = np.einsum("mki,mkl,mlj->mij", B, k, B)
    dof = np.empty((M, 18), np.int64)
    dof[:, 0:6] = 6 * i[:, None] + np.arange(6)
    dof[:, 6:12] = 6 * j[:, None] + np.arange(6)
    dof[:, 12:18] = 6 * N + np.arange(6)
    n_dof = 6 * N + 6
    K = np.zeros((n_dof, n_dof))
    np.add.at(K, (dof[:, :, None], dof[:, None, :]), Kl)
    dg = np.diagonal(K)[:6 * N].reshape(N, 6)
    scale = np.max(np.abs(dg), axis=0)
    live = np.abs(dg) > 1e-12 * scale[None, :]
    pin = int(np.argmax(dg[:, :3].sum(axis=1)))
    live[pin, :3] = False
    return K, live, a.volume


def dense_oracle(K, live, volume, cond=False):
    """C6 by numpy.linalg.solve (regularised as rev.multifrontal's first try) and by
    lstsq (unregularised), their relative residuals, cond₂(K_uu) where asked."""
    N = live.shape[0]
    u = np.flatnonzero(live.ravel())
    e = np.arange(6 * N, 6 * N + 6)
    Kuu = K[np.ix_(u, u)]
    KuE = K[np.ix_(u, e)]
    KEu = K[np.ix_(e, u)]
    KEE = K[np.ix_(e, e)]
    reg = Kuu.copy()
    reg[np.diag_indices_from(reg)] += 1e-12 * np.abs(np.diagonal(Kuu))
    X = np.linalg.solve(reg, KuE)
    Xl = np.linalg.lstsq(Kuu, KuE, rcond=None)[0]
    out = {"solve": (KEE - KEu @ X) / volume, "lstsq": (KEE - KEu @ Xl) / volume,
           "res_solve": np.linalg.norm(Kuu @ X - KuE, axis=0) / np.linalg.norm(KuE, axis=0),
           "res_lstsq": np.linalg.norm(Kuu @ Xl - KuE, axis=0) / np.linalg.norm(KuE, axis=0),
           "n_live": u.size, "Kuu": Kuu, "KuE": KuE, "u": u}
    if cond:
        s = np.linalg.svd(Kuu, compute_uv=False)
        out["cond"] = s[0] / s[-1]
        out["smallest"] = s[-6:] / s[0]
    return out


def gmres_residual(a, options, m, tol=1e-4):
    """(iterations, converged, true relative residual per plane column) of the GMRES solve
    rev.tangent.iterative_schur runs (same blocks, dropped DOFs, regularisation)."""
    b = T._blocks(a, options, m["damaging"], m["sliding"])
    diag, k_ab, k_ba, k_ue, k_eu = (x.copy() for x in (b.diag, b.k_ab, b.k_ba, b.k_ue,
                                                        b.k_eu))
    d = np.diagonal(diag, axis1=1, axis2=2)
    live = np.abs(d) > 1e-12 * np.max(np.abs(d), axis=0)[None, :]
    live[int(np.argmax(d[:, :3].sum(axis=1))), :3] = False
    drop_dofs(live, diag, k_ab, k_ba, k_ue, k_eu, b.pair_a, b.pair_b)
    ptr, nbr, pair, first = particle_graph(b.pair_a, b.pair_b, a.n_particles)
    dreg = regularised(live, diag, 1.0)
    B = np.ascontiguousarray(k_ue[:, :, list(PLANE_ROWS)].transpose(2, 0, 1))
    X, its, ok = gmres(dreg, k_ab, k_ba, b.pair_a, b.pair_b, ptr, nbr, pair, first, B, tol,
                       T.ITERATIVE_MAX_IT)
    R = B - matvec(X, dreg, k_ab, k_ba, b.pair_a, b.pair_b)
    res = np.linalg.norm(R.reshape(3, -1), axis=1) / np.linalg.norm(B.reshape(3, -1), axis=1)
    return its, ok, res


def rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def fd_columns(committed, strain, sigma0, params, p, h):
    """Forward FD of the plane-strain block, loading direction, (3,3) rows xx yy xy."""
    cols = []
    for (r, c), s in zip(((0, 0), (1, 1), (0, 1)), (1.0, -1.0, 1.0)):
        e = strain.copy()
        if r == c:
            e[r, c] += s * h
        else:                                  # γxy = 2εxy
            e[r, c] += 0.5 * s * h
            e[c, r] += 0.5 * s * h
        rr = respond(committed, e, params, pressure=p, columns=())
        if rr.status != RevStatus.OK:
            raise RuntimeError(f"FD call: {rr.status}")
        ds = (rr.stress - sigma0) / (s * h)
        cols.append([ds[0, 0], ds[1, 1], ds[0, 1]])
    return np.array(cols).T


def scan(n, seeds, inertial):
    """One line per call of the path (see the module doc, ``--scan``)."""
    path = strain_path(1e-3, 0.02, 0.3)
    for seed in seeds:
        it = RevParams(particles=n, chi_star=3.0, inertial_number=inertial,
                       tangent_solver="iterative")
        di = replace(it, tangent_solver="direct")
        committed = prepare_realization(replace(it, seed=seed), 0, SIGMA3)
        p = pressure_from_stress(stress(committed))
        for k, strain in enumerate(path):
            r = respond(committed, strain, it, pressure=p, columns=PLANE_ROWS)
            if r.status != RevStatus.OK:
                print(n, seed, k, "status", r.status)
                break
            ref = form_tangent(committed, r.trial, strain, r.stress, di, pressure=p,
                               columns=PLANE_ROWS)[0]
            m = masks(committed, r.trial)
            raw = {(b, sv): T.condensed_tangent(r.trial, T.TangentOptions(
                solver=sv, columns=PLANE_ROWS, **kw), **m)[PLANE]
                for b, kw in BRANCHES.items() for sv in ("direct", "iterative")}
            took = {sv: min(BRANCHES, key=lambda b: rel(t[PLANE], raw[b, sv]))
                    for sv, t in (("iterative", r.tangent), ("direct", ref))}
            print(f"N={n} seed={seed} I={inertial:g} call={k:2d} "
                  f"tan_err={rel(r.tangent[PLANE], ref[PLANE]):.2e} "
                  f"branch iterative={took['iterative']} direct={took['direct']} "
                  f"raw it/di refined={rel(raw['refined', 'iterative'], raw['refined', 'direct']):.1e} "
                  f"standard={rel(raw['standard', 'iterative'], raw['standard', 'direct']):.1e} "
                  f"sliding={int(m['sliding'].sum())} "
                  f"damaging={int(m['damaging'].sum()) if m['damaging'] is not None else 0}",
                  flush=True)
            committed, p = r.trial, r.pressure


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m bench.tangent_oracle",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scan", action="store_true", help="the per-call scan of the path")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4],
                    help="pool seeds of --scan")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--inertial", type=float, default=1e-3)
    ap.add_argument("--call", type=int, default=6)
    ap.add_argument("--fd-h", type=float, nargs="+", default=[1e-6, 2e-6, 5e-6])
    ap.add_argument("--fd-relax-tol", type=float, default=None)
    ap.add_argument("--no-fd", action="store_true")
    ap.add_argument("--cond", action="store_true")
    args = ap.parse_args(argv)
    if args.scan:
        scan(args.n, args.seeds, args.inertial)
        return 0
    np.set_printoptions(precision=4, linewidth=150)
    committed, r, strain, p, params = state_at(args.n, args.seed, args.inertial, args.call)
    trial = r.trial
    m = masks(committed, trial)
    print(f"N={args.n} seed={args.seed} I={args.inertial:g} call={args.call} "
          f"strain xx,yy={strain[0, 0]:.4f},{strain[1, 1]:.4f}  sliding={int(m['sliding'].sum())} "
          f"damaging={int(m['damaging'].sum()) if m['damaging'] is not None else 0}")
    ops = {}
    for br, kw in BRANCHES.items():
        for sv in ("direct", "iterative"):
            o = T.TangentOptions(solver=sv, columns=PLANE_ROWS, **kw)
            c6, anorm_full = T.condensed_tangent_and_affine_norm(trial, o, **m,
                                                                norm_columns=None)
            _, anorm_pl = T.condensed_tangent_and_affine_norm(trial, o, **m,
                                                             norm_columns=PLANE_ROWS)
            ops[br, sv] = c6[PLANE]
            print(f"{br:>8} {sv:>9}: |C| full {np.linalg.norm(c6):.4e} vs affine "
                  f"{anorm_full:.4e} ({'pass' if np.linalg.norm(c6) <= anorm_full else 'FAIL'}); "
                  f"|C_plane| {np.linalg.norm(c6[PLANE]):.4e} vs affine plane {anorm_pl:.4e} "
                  f"({'pass' if np.linalg.norm(c6[PLANE]) <= anorm_pl else 'FAIL'})")
        K, live, vol = dense_system(trial, T.TangentOptions(**kw), **m)
        do = dense_oracle(K, live, vol, cond=args.cond or K.shape[0] <= 4000)
        ops[br, "dense"] = do["solve"][PLANE]
        ops[br, "lstsq"] = do["lstsq"][PLANE]
        print(f"{br:>8} dense: {do['n_live']} live DOFs, residual solve {do['res_solve'].max():.1e}"
              f" lstsq {do['res_lstsq'].max():.1e}, dense solve vs lstsq "
              f"{rel(do['solve'][PLANE], do['lstsq'][PLANE]):.1e}"
              + (f", cond2(K_uu) {do['cond']:.2e}, smallest σ/σmax {do['smallest']}"
                 if "cond" in do else ""))
        for sv in ("direct", "iterative"):
            print(f"{br:>8} {sv:>9} vs dense oracle: {rel(ops[br, sv], ops[br, 'dense']):.2e}")
        its, ok, res = gmres_residual(trial, T.TangentOptions(**kw), m)
        print(f"{br:>8} GMRES: {its} iterations, converged {ok}, true relative residual per "
              f"column {np.array2string(res, precision=2)}")
    for sv in ("direct", "iterative"):
        t = form_tangent(committed, trial, strain, r.stress, replace(params, tangent_solver=sv),
                         pressure=p, columns=PLANE_ROWS)[0][PLANE]
        which = min(BRANCHES, key=lambda b: rel(t, ops[b, "dense"]))
        ops["form", sv] = t
        print(f"form_tangent {sv:>9}: the {which} branch (distance {rel(t, ops[which, 'dense']):.1e})")
    print(f"tan err (bench.rev_call): {rel(ops['form', 'iterative'], ops['form', 'direct']):.3f}")
    print("refined (dense):\n", ops["refined", "dense"] / 1e9, "GPa")
    print("standard (dense):\n", ops["standard", "dense"] / 1e9, "GPa")
    if not args.no_fd:
        fp = params if args.fd_relax_tol is None else replace(params, relax_tol=args.fd_relax_tol)
        base = r if args.fd_relax_tol is None else respond(committed, strain, fp, pressure=p,
                                                             columns=())
        for h in args.fd_h:
            fd = fd_columns(committed, strain, base.stress, fp, p, h)
            line = [f"FD h={h:g}:"]
            for name in (("refined", "dense"), ("standard", "dense")):
                c = ops[name]
                col = np.linalg.norm(c - fd, axis=0) / np.linalg.norm(fd, axis=0)
                line.append(f"{name[0]} cols xx/yy/xy {col[0]:.3f}/{col[1]:.3f}/{col[2]:.3f} "
                            f"F {np.linalg.norm(c - fd) / np.linalg.norm(fd):.3f}")
            print("  ".join(line), flush=True)
            print("   FD (GPa):", (fd / 1e9).round(3).tolist())
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""cases/chi_stats.py, the study's logic on records written here (no REV is run): the
measures of a run folder, the per-χ* rows and their t-intervals, the paired comparison,
and the resumability (a finished run is never launched again, a killed one is resumed,
a finished run of another case is refused)."""
import csv
import json
import math

import numpy as np
import pytest

from cases import chi_stats
from cases.chi import design, stats
from coupling.case import dump_toml

T975_DF2 = 4.302652729911275  # Student t, 97.5 % quantile, 2 degrees of freedom (tables)

STEP_FIELDS = ("step", "axial_strain", "top_reaction", "iterations", "reason",
               "stress_residual", "material_evaluations")
ATTEMPT_FIELDS = ("step", "attempt", "increment", "iterations", "committed",
                  "stress_residual", "material_evaluations")


def write_run(folder, chi, delta0, seed, curve, status="completed", base=None):
    """A run folder as fe2dem writes it. ``curve``: per committed step (strain,
    reaction, iterations, reason, evaluations, cut attempts [(iterations, residual)])."""
    folder.mkdir(parents=True)
    case = design.run_case(base or design.base_case(), chi, delta0, seed)
    (folder / "case.toml").write_text(dump_toml(case))
    steps = [dict(step=0, axial_strain=0.0, top_reaction=-1e6, iterations=0,
                  reason="INITIAL", stress_residual=1e5, material_evaluations=1)]
    attempts, previous = [], 0.0
    for i, (eps, f, it, reason, ev, cuts) in enumerate(curve, start=1):
        total = 0  # attempts.csv counts a step's evaluations cumulatively
        for j, (cut_it, res, cut_ev) in enumerate(cuts, start=1):
            total += cut_ev
            attempts.append(dict(step=i, attempt=j, increment=2 * (eps - previous),
                                 iterations=cut_it, committed="False", stress_residual=res,
                                 material_evaluations=total))
        res = 3e4 if reason.startswith("CONVERGED") else 2e5
        total += ev
        attempts.append(dict(step=i, attempt=len(cuts) + 1, increment=eps - previous,
                             iterations=it, committed="True", stress_residual=res,
                             material_evaluations=total))
        steps.append(dict(step=i, axial_strain=-eps, top_reaction=-f, iterations=it,
                          reason=reason, stress_residual=res, material_evaluations=total))
        previous = eps
    for name, fields, rows in (("steps.csv", STEP_FIELDS, steps),
                               ("attempts.csv", ATTEMPT_FIELDS, attempts)):
        with open(folder / name, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
    (folder / "summary.json").write_text(json.dumps({"verdict": {"run": status},
                                                     "wall_time": 12.5}))
    return case


def curve_of(scale, peak=9e6):
    """A run through a peak at 0.6 %, to 1.6 %: post-peak evaluations = 10 × scale per
    step, one cut attempt (21 evaluations at twice the increment) in the post-peak steps,
    one certified step."""
    c = "CONVERGED_STRESS"
    return [(0.002, 0.5 * peak, 2, c, 3, []), (0.004, 0.9 * peak, 3, c, 4, []),
            (0.006, peak, 4, c, 5, []),
            (0.008, 0.95 * peak, 6, c, 10 * scale, [(20, 4e5, 21)]),
            (0.011, 0.9 * peak, 8, "ACCEPTED_CERTIFIED", 10 * scale, []),
            (0.016, 0.8 * peak, 5, c, 10 * scale, [])]


def test_run_measures_of_a_folder(tmp_path):
    write_run(tmp_path / "r", 3.0, 2e-6, 1, curve_of(2))
    m = stats.run_measures(tmp_path / "r")
    assert (m["chi_star"], m["delta0"], m["seed"], m["status"]) == (3.0, 2e-6, 1, "completed")
    assert m["peak"] == 9e6 and m["peak_strain"] == pytest.approx(0.006)
    assert m["post_steps"] == 3 and m["post_converged"] == 2 and m["post_certified"] == 1
    assert m["converged_fraction"] == pytest.approx(2 / 3)
    assert m["iterations_per_step"] == pytest.approx((6 + 8 + 5) / 3)
    span = (0.016 - 0.006) / 1e-3
    assert m["calls_per_0p1pc"] == pytest.approx((60 + 21) / span)
    # load passes: Σ evaluations × increment over the post-peak strain
    travel = 21 * 0.004 + 20 * 0.002 + 20 * 0.003 + 20 * 0.005
    assert m["load_passes"] == pytest.approx(travel / 0.010)
    assert m["newton_per_0p1pc"] == pytest.approx((20 + 6 + 8 + 5) / span)
    assert m["cuts_per_0p1pc"] == pytest.approx(1 / span)
    # the first 0.5 % past the peak ends at the first step reaching 1.1 %
    assert m["calls_window"] == pytest.approx((40 + 21) / ((0.011 - 0.006) / 1e-3))
    # unconverged: the cut attempt's last iterate and the certified step
    assert m["unconverged_states"] == 2
    assert m["unconverged_stress_max"] == 4e5
    assert m["unconverged_stress_median"] == pytest.approx(3e5)
    assert m["evaluations"] == 3 + 4 + 5 + 60 + 21


def make_study(root, chis=(1.0, 3.0), scales=None):
    """Three pools per χ*: χ* = 1 costs 4, 5, 6 per step, χ* = 3 half of it ± noise."""
    scales = scales or {1.0: (4, 5, 6), 3.0: (2, 3, 3)}
    for chi in chis:
        for seed, s in enumerate(scales[chi]):
            name = design.run_name(chi, 2.5e-6, seed)
            write_run(root / "runs" / name, chi, 2.5e-6, seed,
                      curve_of(s, peak=9e6 * (1 + 0.01 * seed)))


def test_summary_rows_and_t_intervals(tmp_path):
    make_study(tmp_path)
    runs = design.plan(tmp_path, [(c, 2.5e-6, s) for c in (1.0, 3.0) for s in range(3)],
                       design.base_case())
    assert {r["state"] for r in runs} == {"finished"}
    rows = [stats.run_measures(r["folder"]) for r in runs]
    summary = {s["chi_star"]: s for s in stats.summarize(rows)}
    span = 10.0
    for chi, scales in ((1.0, (4, 5, 6)), (3.0, (2, 3, 3))):
        s = summary[chi]
        x = np.array([(30 * k + 21) / span for k in scales])
        half = T975_DF2 * x.std(ddof=1) / math.sqrt(3)
        assert s["pools"] == 3 and s["calls_per_0p1pc"] == pytest.approx(x.mean())
        assert s["calls_per_0p1pc_ci_low"] == pytest.approx(x.mean() - half)
        assert s["calls_per_0p1pc_ci_high"] == pytest.approx(x.mean() + half)
        peaks = 9e6 * np.array([1.0, 1.01, 1.02])
        assert s["peak_mean"] == pytest.approx(peaks.mean())
        assert s["peak_ci"] == pytest.approx(T975_DF2 * peaks.std(ddof=1) / math.sqrt(3))
        # every pool converged 2 of 3: zero spread, the interval is the point
        assert s["converged_fraction"] == pytest.approx(2 / 3)
        assert s["converged_ci_low"] == pytest.approx(2 / 3)
        assert s["converged_ci_high"] == pytest.approx(2 / 3)
    assert summary[3.0]["peak_vs_reference"] == pytest.approx(1.0)

    tests = {(t["chi_star"], t["measure"]): t for t in stats.compare(rows)}
    t = tests[(3.0, "calls_per_0p1pc")]
    d = np.log((30 * np.array([2, 3, 3]) + 21) / (30 * np.array([4, 5, 6]) + 21))
    tstat = d.mean() / (d.std(ddof=1) / math.sqrt(3))
    assert t["pairs"] == 3 and t["ratio"] == pytest.approx(math.exp(d.mean()))
    half = T975_DF2 * d.std(ddof=1) / math.sqrt(3)
    assert t["ratio_ci_high"] == pytest.approx(math.exp(d.mean() + half))
    # two-sided p of Student t with 2 degrees of freedom: 1 − |t| / sqrt(t² + 2)
    assert t["p_paired"] == pytest.approx(1 - abs(tstat) / math.sqrt(tstat ** 2 + 2))
    assert 0 < t["p_welch"] < 1
    assert tests[(3.0, "converged_fraction")]["difference"] == pytest.approx(0.0)


def test_outputs_and_resume_skip_finished_runs(tmp_path, capsys, monkeypatch):
    make_study(tmp_path)
    launched = []
    monkeypatch.setattr(design.subprocess, "Popen",
                        lambda *a, **k: launched.append(a) or pytest.fail("launched"))
    # every run finished: nothing is launched, the outputs are written
    code = chi_stats.main(["--chi", "1", "3", "--delta0", "3=2.5e-6", "--delta0",
                           "1=2.5e-6", "--pools", "0", "1", "2", "--out", str(tmp_path)])
    assert code == 0 and not launched
    err = capsys.readouterr()
    assert err.out.count("finished, not run again") == 6
    # pools 0, 1, 2 share packings (realizations = 4): said on stderr and in summary.md
    assert "chi_stats: note: pools that share packings" in err.err
    assert "0 and 1 share 1, 2, 3" in (tmp_path / "summary.md").read_text()
    with open(tmp_path / "summary.csv") as fh:
        rows = list(csv.DictReader(fh))
    need = {"chi_star", "delta0", "pools", "peak_mean", "peak_ci", "converged_fraction",
            "converged_ci_low", "converged_ci_high", "iterations_per_step",
            "calls_per_0p1pc", "calls_per_0p1pc_ci_low", "calls_per_0p1pc_ci_high"}
    assert need <= set(rows[0]) and [r["chi_star"] for r in rows] == ["1", "3"]
    for name in ("runs.csv", "tests.csv", "summary.md", "commands.md", "by_chi.png",
                 "reaction.png"):
        assert (tmp_path / name).stat().st_size > 0, name

    # a killed run (no summary) is resumed; a missing one is started
    killed = tmp_path / "runs" / design.run_name(3.0, 2.5e-6, 2)
    (killed / "summary.json").unlink()
    runs = design.plan(tmp_path, [(3.0, 2.5e-6, 2), (3.0, 2.5e-6, 7)],
                       design.base_case())
    assert [r["state"] for r in runs] == ["resume", "new"]
    cmd = design.command(runs[0]["folder"], tmp_path / "x.toml", "resume", 2)
    assert cmd[1:3] == ["-n", "2"] and cmd[cmd.index("--resume") + 1] == str(killed)
    cmd = design.command(runs[1]["folder"], tmp_path / "x.toml", "new", 1)
    assert "--resume" not in cmd and str(tmp_path / "x.toml") in cmd
    # --no-run --partial summarises the killed run too, as partial; without it, not
    for flags, want in (([], 2), (["--partial"], 3)):
        code = chi_stats.main(["--chi", "3", "--delta0", "3=2.5e-6", "--no-run",
                               "--pools", "0", "1", "2", "--out", str(tmp_path)] + flags)
        with open(tmp_path / "runs.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert code == 1 and len(rows) == want, (flags, rows)
        assert [r["status"] for r in rows].count("partial") == want - 2
    capsys.readouterr()

    # a finished run of another case is one error line, nothing written
    other = tmp_path / "runs" / design.run_name(1.0, 2.5e-6, 0)
    text = (other / "case.toml").read_text().replace("friction = 0.5", "friction = 0.4")
    (other / "case.toml").write_text(text)
    before = (tmp_path / "summary.csv").read_bytes()
    code = chi_stats.main(["--chi", "1", "--delta0", "1=2.5e-6", "--pools", "0", "1", "2",
                           "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("chi_stats: error:")
    assert "[material] friction" in err[0]
    assert (tmp_path / "summary.csv").read_bytes() == before and not launched


@pytest.mark.parametrize("args, word", [(["--jobs", "0"], "--jobs"),
                                        (["--chi", "0.5"], "--chi"),
                                        (["--chi", "7"], "δ0"),
                                        (["--tiny"], "--out")])
def test_bad_input_is_one_line(tmp_path, capsys, args, word):
    code = chi_stats.main(args + ([] if "--tiny" in args else ["--out", str(tmp_path)]))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and word in err[0], err


def test_commands_show_paths_relative_to_their_checkout(tmp_path):
    """A study run from one worktree into another checkout's cases/ folder (or from this
    one) records its --out relative to the checkout the folder lies in; a path in no
    checkout stays as given."""
    from cases.chi import outputs
    other = tmp_path / "clone"
    (other / ".git").mkdir(parents=True)
    out = other / "cases" / "chi_stats_results"
    out.mkdir(parents=True)
    text = outputs.commands_text(out, [], ["--out", str(out), "--jobs", "2"])
    assert "    python -m cases.chi_stats --out cases/chi_stats_results --jobs 2" in text
    here = outputs.HERE / "chi_stats_results"
    assert outputs.shown_path(str(here)) == "cases/chi_stats_results"
    lone = tmp_path / "nowhere" / "out"
    assert outputs.shown_path(str(lone)) == str(lone)


def test_pools_that_share_packings_are_named():
    """Pool s holds the packings of seeds s…s+K−1: pools closer than K share some (not
    independent samples); pools spaced by K share none."""
    assert design.shared_packings([0, 1, 4], 4) == [(0, 1, [1, 2, 3]), (1, 4, [4])]
    assert design.shared_packings([0, 4, 8, 12, 16], 4) == []
    assert design.shared_packings([3, 0], 1) == []
    note = design.independence_note([0, 1, 2], 4)
    assert "0 and 1 share 1, 2, 3" in note and "0 4 8 12 16" in note
    assert design.independence_note([0, 4, 8], 4) == ""
    # the default design's pools are independent
    k = int(design.base_case()["material"]["realizations"])
    assert design.shared_packings(design.STUDY_POOLS, k) == []

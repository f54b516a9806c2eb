"""bench.rev_call: the split of an REV call's DEM steps and the rate comparison."""
import csv

import numpy as np
import pytest

from bench import rev_call as bench_call


def test_strain_path_is_the_plane_strain_compression_it_says():
    path = bench_call.strain_path(1e-3, 3e-3, 0.3)
    assert len(path) == 3
    np.testing.assert_allclose(path[-1], np.diag([0.3 * 3e-3, -3e-3, 0.0]))
    assert all(np.count_nonzero(e - np.diag(np.diag(e))) == 0 for e in path)


def test_loading_steps_scale_inversely_with_the_inertial_number(tmp_path, capsys):
    out = tmp_path / "calls.csv"
    assert bench_call.main(["--n", "40", "--seeds", "5", "--inertial", "5e-4", "1e-3",
                            "--strain", "0.002", "--csv", str(out)]) == 0
    rows = {float(r["inertial_number"]): r for r in csv.DictReader(out.open())}
    slow, fast = rows[5e-4], rows[1e-3]
    assert int(slow["calls"]) == int(fast["calls"]) == 2
    # n = ceil(|Δε| / (rate·dt)), rate ∝ I: twice the rate, half the steps (± the ceiling)
    ratio = float(slow["load_steps"]) / float(fast["load_steps"])
    assert ratio == pytest.approx(2.0, abs=0.05)
    assert float(slow["relax_steps"]) >= 0 and float(fast["relax_steps"]) >= 0
    # the reference against itself differs by nothing; the faster rate by something
    assert float(slow["max_stress_diff"]) == 0.0 and float(slow["peak_diff"]) == 0.0
    assert float(fast["max_stress_diff"]) > 0.0
    assert "reference I = 0.0005" in capsys.readouterr().out


def test_a_looser_relaxation_tolerance_relaxes_less_and_moves_the_answer(tmp_path):
    out = tmp_path / "calls.csv"
    assert bench_call.main(["--n", "40", "--seeds", "5", "--inertial", "1e-3",
                            "--relax-tol", "1e-3", "1e-2", "--strain", "0.012",
                            "--csv", str(out)]) == 0
    rows = {float(r["relax_tol"]): r for r in csv.DictReader(out.open())}
    ref, loose = rows[1e-3], rows[1e-2]
    assert int(loose["calls"]) == int(ref["calls"]) == 12
    # fewer relaxation steps; the answer moves (the reference against itself does not)
    assert float(loose["relax_steps"]) < float(ref["relax_steps"])
    assert float(ref["max_stress_diff"]) == 0.0 and float(loose["max_stress_diff"]) > 0.0
    # the split at the reference's peak: the path's mean lies between its two sides
    for r in (ref, loose):
        pre, post = float(r["relax_pre"]), float(r["relax_post"])
        assert np.isfinite(pre) and np.isfinite(post), r
        assert min(pre, post) - 1e-9 <= float(r["relax_steps"]) <= max(pre, post) + 1e-9


def test_the_iterative_tangent_solver_same_response_and_its_distance(tmp_path):
    out = tmp_path / "calls.csv"
    assert bench_call.main(["--n", "40", "--seeds", "5", "--inertial", "1e-3",
                            "--tangent-solver", "direct", "iterative", "--tangent-tol", "1e-3",
                            "--strain", "0.004", "--csv", str(out)]) == 0
    rows = {r["tangent_solver"]: r for r in csv.DictReader(out.open())}
    direct, it = rows["direct"], rows["iterative"]
    # the solver touches the tangent only: the same response, the same DEM steps
    assert float(it["max_stress_diff"]) == 0.0
    assert it["relax_steps"] == direct["relax_steps"] and it["calls"] == direct["calls"]
    # its distance from the direct tangent is measured, and inside the tolerance
    assert direct["tangent_err"] == "" and it["tangent_tol"] == "0.001"
    assert 0.0 < float(it["tangent_err"]) <= 1e-3


@pytest.mark.parametrize("argv, words", [
    (["--relax-tol", "0"], "--relax-tol = 0.0 is out of range: valid is > 0"),
    (["--tangent-tol", "1"], "--tangent-tol = 1.0 is out of range: valid is in [1e-12, 0.1]"),
    (["--strain", "0"], "--strain = 0.0 is out of range: valid is > 0"),
    (["--increment", "2e-3", "--strain", "1e-3"], "valid is >= --increment"),
    (["--increment", "1e-3", "--strain", "1.5e-3"], "a whole multiple of --increment"),
])
def test_bad_arguments_are_refused_by_name(argv, words, capsys):
    with pytest.raises(SystemExit):
        bench_call.main(argv)
    assert words in capsys.readouterr().err


def test_bench_memory_counts_every_state_array(capsys):
    from bench import memory as bench_memory
    m = bench_memory.measure(40, 2, 5)  # packing 5 of 40 spheres: the tiny cases' (cached)
    params_state = bench_memory.prepare_realization(bench_memory.RevParams(particles=40,
                                                                           chi_star=3.0),
                                                    5, bench_memory.SIGMA3)
    # an independent count: the checkpoint's state_dict holds every array once
    want = sum(v.nbytes for k, v in params_state.state_dict().items() if k != "meta_json")
    assert bench_memory.state_bytes(params_state) == want
    assert m["committed"] > 0 and m["trial"] > 0 and m["pairs"] > 0
    assert bench_memory.main(["--n", "40", "--calls", "1", "--seed", "5"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 40 |")]
    assert len(rows) == 1

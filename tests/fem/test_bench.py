from bench.fem_assembly import bench, main


def test_bench_runs_and_counts_gauss_points(capsys):
    r = bench(2, 4, "Q1", repeat=1)
    assert r["n_points"] == 2 * 4 * 4 and r["n_dofs"] == 2 * 3 * 5
    assert all(r[k] > 0 for k in ("strain", "internal_force", "tangent", "solve"))
    assert main(["--sizes", "2x2", "--repeat", "1"]) == 0
    assert "2x2" in capsys.readouterr().out

"""bench/cost_model.py --calls: the REV cost fits from a bench.rev_call table."""
import csv
import importlib.util
from pathlib import Path

import pytest

PATH = Path(__file__).resolve().parents[1] / "bench" / "cost_model.py"


def cost_model():
    spec = importlib.util.spec_from_file_location("cost_model", PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_calls(path, rows, extra=()):
    cols = ["n", "seed", "inertial_number", "calls", "load_steps", "relax_steps", "dem_ms",
            "tangent_ms", "max_stress_diff", "peak_diff", "peak_shift", *extra]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        for r in rows:
            w.writerow({**dict.fromkeys(cols, 0), **r})


def test_call_fits_recover_a_known_cost_law(tmp_path):
    cm = cost_model()
    a, b, p = 0.5e-6, 2.0e-6, 1.7           # s per sphere-step; s·N^p
    rows = []
    for n, steps in ((100, 280), (300, 300), (1000, 320)):
        for seed in (0, 1):
            rows.append(dict(n=n, seed=seed, load_steps=steps - 100, relax_steps=100,
                             dem_ms=1e3 * a * n * steps, tangent_ms=1e3 * b * n ** p))
    path = tmp_path / "calls.csv"
    write_calls(path, rows)
    (fa, fb, fp), steps = cm.fit_call_costs(path)
    assert fa == pytest.approx(a, rel=1e-9)
    assert fb == pytest.approx(b, rel=1e-6) and fp == pytest.approx(p, rel=1e-9)
    assert steps == 300
    mixed = [dict(r, inertial_number=2e-3 if r["seed"] else 1e-3) for r in rows]
    write_calls(path, mixed)                # two REV settings in one table: refused
    with pytest.raises(ValueError, match="2 REV settings"):
        cm.fit_call_costs(path)
    solvers = [dict(r, tangent_solver="iterative" if r["seed"] else "direct") for r in rows]
    write_calls(path, solvers, extra=["tangent_solver"])    # two tangent solvers: refused
    with pytest.raises(ValueError, match="2 REV settings"):
        cm.fit_call_costs(path)
    # ... but one solver's rows of it can be fitted (seed 0: direct, the known law)
    both = [dict(r, tangent_solver="direct") for r in rows] + [
        dict(r, tangent_solver="iterative", tangent_ms=0.5 * r["tangent_ms"]) for r in rows]
    write_calls(path, both, extra=["tangent_solver"])
    (fa, fb, fp), _ = cm.fit_call_costs(path, "direct")
    assert fb == pytest.approx(b, rel=1e-6) and fp == pytest.approx(p, rel=1e-9)
    (fa, fb, fp), _ = cm.fit_call_costs(path, "iterative")
    assert fb == pytest.approx(0.5 * b, rel=1e-6) and fp == pytest.approx(p, rel=1e-9)
    with pytest.raises(ValueError, match="no rows of tangent_solver"):
        write_calls(path, rows)
        cm.fit_call_costs(path, "iterative")
    write_calls(path, rows[:2])             # one sphere count: no exponent to fit
    with pytest.raises(ValueError, match="two sphere counts"):
        cm.fit_call_costs(path)


def test_the_committed_table_gives_the_figures_of_cost_model_md():
    cm = cost_model()
    (a, b, p), steps = cm.fit_call_costs(PATH.parent / "rev_call_epyc.csv")
    assert a * 1e6 == pytest.approx(0.630, abs=5e-4)
    assert p == pytest.approx(1.73, abs=5e-3) and b * 1e3 == pytest.approx(0.0030, abs=5e-5)
    assert round(steps) == 297

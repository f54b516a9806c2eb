"""cases/chi_rev.py: the --tiny study end to end (every output written), resuming it
(finished REVs skipped, another configuration refused), the jump detector against
synthetic curves with known jumps, the per-REV measures' windows, and bad input as one
error line naming the parameter."""
import json
import math

import numpy as np
import pytest

from cases import chi_rev
from cases.chi.rev_measures import MEASURES, detect_jumps, increment_noise, rev_measures

SIGMA3 = 20e6


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("chi_rev") / "out"
    logs = []
    result = chi_rev.study(["--out", str(out), "--tiny", "--jobs", "2"], log=logs.append)
    return out, result, logs


def test_tiny_writes_every_output(tiny):
    out, result, logs = tiny
    assert not result["failed"] and not result["unfinished"]
    revs = sorted(p.name for p in (out / "revs").iterdir())
    assert revs == ["n40_chi1_d2.5um_s0", "n40_chi1_d2.5um_s1",
                    "n40_chi3_d1.78um_s0", "n40_chi3_d1.78um_s1"]
    for name in revs:
        for f in ("records.csv", "noise.csv", "rev.json"):
            assert (out / "revs" / name / f).stat().st_size > 0
        meta = json.loads((out / "revs" / name / "rev.json").read_text())
        assert meta["increments"] == 72  # 1.8 % in steps of 2.5e-4
        m = meta["config"]["material"]  # the FE² study's REV, four keys replaced
        assert (m["friction"], m["kn"], m["relax_tol"], m["particles"]) == (0.5, 1e7, 1e-2, 40)
        assert m["delta_n0"] == m["delta_t0"] == {1.0: 2.5e-6, 3.0: 1.78e-6}[meta["chi_star"]]
    for f in ("revs.csv", "jumps.csv", "summary.csv", "tests.csv", "summary.md",
              "commands.md", "curves.png", "jump_sizes.png"):
        assert (out / f).stat().st_size > 0, f
    for m, _ in MEASURES:
        assert (out / f"by_chi_{m}.png").is_file()
    assert "python -m cases.chi_rev --out" in (out / "commands.md").read_text()
    assert len(result["tests"]) == len(MEASURES)  # χ* = 3 against 1, at one N
    peak = next(t for t in result["tests"] if t["measure"] == "peak_s1")
    assert peak["pairs"] == 2 and 0 <= peak["p_paired"] <= 1 and 0 <= peak["p_welch"] <= 1
    for r in result["rows"]:  # every REV passes its peak and finds jumps past it
        assert 0 < r["peak_strain"] < r["reached"] and r["peak_s1"] > 1
        assert r["past_jumps"] >= 1 and r["threshold"] > 0
        assert not math.isnan(r["floor_1p0"]) and r["floor_1p0"] < r["threshold"]
    s = result["summary"]
    assert [(x["particles"], x["chi_star"], x["revs"]) for x in s] == [(40, 1.0, 2), (40, 3.0, 2)]
    assert s[0]["peak_s1_ci_low"] < s[0]["peak_s1"] < s[0]["peak_s1_ci_high"]


def test_resume_skips_finished_revs(tiny, capsys):
    out, _, _ = tiny
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("revs/*/records.csv")}
    logs = []
    result = chi_rev.study(["--out", str(out), "--tiny"], log=logs.append)
    assert any("4 finished, 0 to walk" in line for line in logs)
    assert stamps == {p: p.stat().st_mtime_ns for p in out.glob("revs/*/records.csv")}
    assert not result["unfinished"]
    # an REV of another configuration in the folder is refused, not mixed in
    marker = out / "revs" / "n40_chi1_d2.5um_s0" / "rev.json"
    meta = json.loads(marker.read_text())
    text = marker.read_text()
    meta["config"]["increment"] = 1e-3
    marker.write_text(json.dumps(meta))
    try:
        assert chi_rev.main(["--out", str(out), "--tiny", "--no-run"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("chi_rev: error:")
        assert "another configuration" in err[0]
    finally:
        marker.write_text(text)


def smooth(e):
    """A hardening–softening curve [Pa]: peak 8 σ3 at 0.8 %."""
    return SIGMA3 * (1 + 7 * (e / 0.008) * np.exp(1 - e / 0.008))


def test_detector_finds_known_jumps():
    e = np.arange(0, 301) * 1e-4
    rng = np.random.default_rng(3)
    s = smooth(e) + rng.uniform(-2e3, 2e3, e.size)  # noise ≪ the threshold
    known = {60: 4e5, 95: 2e6, 140: 8e4, 200: 3e6}  # increment: size [Pa]
    for n, size in known.items():
        s[n:] -= size
    s[250:] -= 6e5  # an avalanche that two increments share: one jump
    s[251:] -= 9e5
    jumps = detect_jumps(e, s, threshold=5e4)
    assert [j["first"] for j in jumps] == [60, 95, 140, 200, 250]
    assert jumps[-1]["last"] == 251
    sizes = {**known, 250: 1.5e6}
    for j in jumps:
        # the size is the drop beyond the local trend: within the noise and the curve's
        # change of slope over the window
        assert j["size"] == pytest.approx(sizes[j["first"]], abs=1.5e4)
        assert j["strain"] == pytest.approx(e[j["first"]])
    # a drop below the threshold is no jump; a smooth curve has none at all
    assert [j["first"] for j in detect_jumps(e, s, threshold=1e5)] == [60, 95, 200, 250]
    assert detect_jumps(e, smooth(e), threshold=1e4) == []


def test_increment_noise_is_the_noise_of_an_increment():
    e = np.arange(0, 2001) * 1e-5
    rng = np.random.default_rng(0)
    sigma = 5e3
    s = smooth(e) + rng.normal(0, sigma, e.size)
    # Δs carries two samples' noise: its spread is √2 σ (the median trend adds little)
    assert increment_noise(e, s, peak_strain=0.008) == pytest.approx(math.sqrt(2) * sigma,
                                                                      rel=0.15)
    assert math.isnan(increment_noise(e[:5], s[:5], peak_strain=0.008))


def records_of(e, s, kt, ks):
    return [dict(exx=-x, s1=y, k_tangent=a, k_secant=b, dem_steps_all=100.0)
            for x, y, a, b in zip(e, s, kt, ks)]


def test_measures_windows_and_path_stiffness():
    e = np.arange(0, 301) * 1e-4
    rng = np.random.default_rng(1)
    s = smooth(e) + rng.normal(0, 1e3, e.size)
    sizes = {70: 1e6, 100: 2e5, 130: 4e6, 170: 1e6}
    for n, size in sizes.items():
        s[n:] -= size
    kt = np.full(e.size, 1e9)
    ks = np.where(np.arange(e.size) % 4 == 0, -1e9, 5e8)
    meta = dict(name="syn", particles=100, chi_star=1.0, delta0=2.5e-6, seed=0)
    noise = [dict(state=1.0, deviation=100.0), dict(state=1.0, deviation=300.0)]
    m, rows = rev_measures(meta, records_of(e, s, kt, ks), noise, SIGMA3, big=5e5)
    ep = m["peak_strain"]
    assert 0.0075 <= ep <= 0.0085
    near = [j for j in sizes if 0.8 * ep < e[j] <= ep]
    past = [j for j in sizes if ep < e[j] <= 2 * ep]
    assert near and past  # the oracle tests both windows
    assert m["near_jumps"] == len(near) and m["past_jumps"] == len(past)
    assert m["past_rate"] == pytest.approx(len(past) / ep)
    assert m["past_big"] == sum(sizes[j] > 5e5 for j in past)
    assert m["past_size_max"] == pytest.approx(4e6 / SIGMA3, rel=0.01)
    assert m["floor_1p0"] == pytest.approx(200.0 / SIGMA3)
    assert math.isnan(m["floor_0p6"])
    inside = [i for i in range(e.size) if ep < e[i] <= 2 * ep]
    assert m["blind_fraction"] == pytest.approx(np.mean([i % 4 == 0 for i in inside]))
    assert m["secant_over_tangent"] == 0.5
    assert m["past_covered"]
    assert {r["window"] for r in rows} <= {"near", "past"}


@pytest.mark.parametrize("argv, name", [
    (["--chi", "0.5", "1"], "--chi"),
    (["--chi", "1", "7"], "--delta0"),   # χ* = 7 has no calibrated δ0
    (["--jobs", "0"], "--jobs"),
    (["--delta0", "5"], "--delta0"),
    (["--seeds", "-1"], "--seeds"),
])
def test_bad_input_is_one_error_line(tmp_path, capsys, argv, name):
    assert chi_rev.main(["--out", str(tmp_path / "o")] + argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("chi_rev: error:") and name in err[0]
    assert not (tmp_path / "o").exists()  # nothing written before the check

"""The elastic shortcut of the REV points (``[material] shortcut``, coupling/rev_points.py).

Oracles: with "measure" the REV calls are those of "none" (the same stresses, bit for bit)
and the misfit reported is the one the test recomputes from the previous committed answer
(its stress continued by its tangent); with "unloading" a loading path makes no shortcut
(the same bits as "none"), and on an unloading path a shortcut answer is exactly the
anchor's stress continued by its tangent, made without an REV call, only inside the
verified ball and for at most ``shortcut_max_skip`` consecutive steps; a checkpoint taken
on the shortcut continues as the uninterrupted run.
"""
import math

import numpy as np
import pytest

from coupling.farm import SerialFarm
from coupling.material import RevPoints
from coupling.rev_points import DIAGNOSTICS, SHORTCUT_DIAGNOSTICS, RevParams

SIGMA0 = 20e6
N = 2  # Gauss points (two packings)
LOAD = [np.array([0.0, -1e-3 * k, 0.0]) for k in (1, 2, 3)]
UNLOAD = [np.array([0.0, -3e-3 + 5e-5 * k, 0.0]) for k in range(1, 9)]


def material(mode="none", **keys) -> RevPoints:
    params = RevParams(particles=40, realizations=2, seed=5, chi_star=2.0, shortcut=mode,
                       **keys)
    return RevPoints(SerialFarm(params, N, SIGMA0), N)


def walk(m, path):
    """Evaluate and commit each strain of ``path`` at every point: (stress, tangent, diag)
    per step."""
    out = []
    for e in path:
        s, c, status, d = m.evaluate(np.tile(e, (N, 1)))
        assert np.all(status == 0)
        m.commit()
        out.append((s, c, d))
    return out


@pytest.fixture(scope="module")
def plain():
    m = material()
    return walk(m, LOAD + UNLOAD), m.rev_calls


def test_measure_commits_the_states_of_none_a_held_strain_included():
    path = LOAD + [LOAD[-1]]  # the strain held for one step: a cached commit
    timing = [DIAGNOSTICS.index("rev_seconds"), DIAGNOSTICS.index("tangent_seconds")]
    states = []
    for mode in ("none", "measure"):
        m = material(mode)
        walk(m, path)
        states.append({k: v for k, v in m.state_dict().items() if "/shortcut/" not in k})
    assert states[0].keys() == states[1].keys()
    for key, value in states[0].items():
        if key.endswith("response/diagnostics"):  # wall times aside
            assert value[DIAGNOSTICS.index("dem_steps")] == 0.0  # the held step: no call
            value, other = np.delete(value, timing), np.delete(states[1][key], timing)
        else:
            other = states[1][key]
        np.testing.assert_array_equal(other, value, err_msg=key)


def test_measure_makes_the_calls_of_none_and_reports_their_misfit(plain):
    reference, calls = plain
    m = material("measure")
    measured = walk(m, LOAD + UNLOAD)
    assert m.rev_calls == calls == N * len(LOAD + UNLOAD)
    assert set(reference[0][2]) == set(DIAGNOSTICS)
    for (s0, c0, _), (s1, c1, d1) in zip(reference, measured):
        np.testing.assert_array_equal(s0, s1)
        np.testing.assert_array_equal(c0, c1)
        assert set(d1) == set(DIAGNOSTICS + SHORTCUT_DIAGNOSTICS)
        assert np.all(d1["shortcut"] == 0)
    assert np.all(np.isnan(measured[0][2]["shortcut_misfit"]))  # no anchor: the prepared REV
    path = LOAD + UNLOAD
    for k in range(1, len(path)):
        s_prev, c_prev, _ = reference[k - 1]
        predicted = s_prev + np.einsum("gij,j->gi", c_prev, path[k] - path[k - 1])
        expected = np.linalg.norm(reference[k][0] - predicted, axis=1)
        np.testing.assert_allclose(measured[k][2]["shortcut_misfit"], expected, rtol=1e-9)


def test_a_loading_path_is_never_answered_by_the_shortcut(plain):
    reference, _ = plain
    m = material("unloading", shortcut_tolerance=1e9)
    loaded = walk(m, LOAD)
    assert m.rev_calls == N * len(LOAD)
    for (s0, _, _), (s1, _, d1) in zip(reference, loaded):
        np.testing.assert_array_equal(s0, s1)
        assert np.all(d1["shortcut"] == 0)


def _shortcut_steps(out):
    return [k for k, (_, _, d) in enumerate(out) if np.all(d["shortcut"] == 1)]


def test_unloading_is_answered_by_the_anchor_tangent_without_a_call():
    m = material("unloading", shortcut_tolerance=1e9, shortcut_max_skip=1000)
    path = LOAD + UNLOAD
    out = walk(m, path)
    short = _shortcut_steps(out)
    assert short, "no step was answered by the shortcut on an unloading path"
    assert min(short) > len(LOAD)  # the first unloading call verifies, it is no shortcut
    assert m.rev_calls == N * len(path) - N * len(short)
    for k in short:
        # the anchor: the last step answered by an REV call
        a = max(j for j in range(k) if j not in short)
        s_a, c_a, _ = out[a]
        np.testing.assert_allclose(out[k][0], s_a + np.einsum("gij,j->gi", c_a,
                                                               path[k] - path[a]),
                                   rtol=1e-12, atol=1e-6)
        np.testing.assert_array_equal(out[k][1], c_a)
        assert np.all(out[k][2]["dem_steps"] == 0) and np.all(out[k][2]["rev_seconds"] == 0)
        # inside the ball: no farther from the anchor than reach (2) × the strain
        # increment of the step that verified it
        assert np.linalg.norm(path[k] - path[a]) <= \
            2.0 * np.linalg.norm(path[a] - path[a - 1]) * (1 + 1e-12)


def test_the_schedule_forces_a_call_after_max_skip_steps():
    m = material("unloading", shortcut_tolerance=1e9, shortcut_max_skip=1)
    out = walk(m, LOAD + UNLOAD)
    short = _shortcut_steps(out)
    assert short
    assert all(k + 1 not in short for k in short)  # never two in a row


def test_a_trial_outside_the_ball_is_an_rev_call():
    m = material("unloading", shortcut_tolerance=1e9, shortcut_max_skip=1000)
    walk(m, LOAD + UNLOAD[:1])  # verified over one unloading increment (5e-5): ρ = 1e-4
    calls = m.rev_calls
    inside = UNLOAD[0] + np.array([0.0, 9e-5, 0.0])
    s_inside, _, _, d = m.evaluate(np.tile(inside, (N, 1)))
    assert np.all(d["shortcut"] == 1) and m.rev_calls == calls
    outside = UNLOAD[0] + np.array([0.0, 1.1e-4, 0.0])
    _, _, _, d = m.evaluate(np.tile(outside, (N, 1)))
    assert np.all(d["shortcut"] == 0) and m.rev_calls == calls + N
    # once a call has answered a point in this step, no new shortcut answer until the
    # commit; a strain the shortcut answered in the step gets the same answer again
    _, _, _, d = m.evaluate(np.tile(UNLOAD[0] + np.array([0.0, 8e-5, 0.0]), (N, 1)))
    assert np.all(d["shortcut"] == 0) and m.rev_calls == calls + 2 * N
    s_again, _, _, d = m.evaluate(np.tile(inside, (N, 1)))
    assert np.all(d["shortcut"] == 1) and m.rev_calls == calls + 2 * N
    np.testing.assert_array_equal(s_again, s_inside)


def test_measure_says_quiet_by_its_rule(plain):
    m = material("measure", shortcut_tolerance=3e5)
    out = walk(m, LOAD + UNLOAD)
    seen = set()
    path = LOAD + UNLOAD
    for k in range(1, len(out)):
        (s, c, d), (s_prev, _, d_prev) = out[k], out[k - 1]
        # the backward test: this call's tangent takes its stress back to the anchor's
        backward = np.linalg.norm(s_prev - (s + np.einsum("gij,j->gi", c, path[k - 1]
                                                          - path[k])), axis=1)
        rule = ((d["shortcut_misfit"] <= 3e5) & (backward <= 3e5)
                & (d["broken_fraction"] == d_prev["broken_fraction"])
                & (d["mean_damage"] <= d_prev["mean_damage"])
                & (d["n_sliding"] == 0))
        np.testing.assert_array_equal(d["shortcut_quiet"], rule.astype(float))
        seen.update(rule.tolist())
    assert seen == {True, False}  # the rule is exercised both ways on this path


def test_a_tight_tolerance_verifies_nothing_and_changes_no_bit(plain):
    reference, calls = plain
    m = material("unloading", shortcut_tolerance=1e-3)
    out = walk(m, LOAD + UNLOAD)
    assert m.rev_calls == calls
    for (s0, _, _), (s1, _, _) in zip(reference, out):
        np.testing.assert_array_equal(s0, s1)


def test_a_checkpoint_on_the_shortcut_continues_as_the_uninterrupted_run():
    path = LOAD + UNLOAD
    keys = dict(shortcut_tolerance=1e9, shortcut_max_skip=1000)
    whole = walk(material("unloading", **keys), path)
    short = _shortcut_steps(whole)
    cut = short[0] + 1  # restart right after a step committed on the shortcut
    first = material("unloading", **keys)
    walk(first, path[:cut])
    state = first.state_dict()
    assert any(k.endswith("shortcut/anchor/tangent") for k in state)
    second = material("unloading", **keys)
    second.load_state_dict(state)
    rest = walk(second, path[cut:])
    for (s0, c0, d0), (s1, c1, d1) in zip(whole[cut:], rest):
        np.testing.assert_array_equal(s0, s1)
        np.testing.assert_array_equal(d0["shortcut"], d1["shortcut"])


def test_none_writes_no_shortcut_state_and_a_resume_may_switch_it_on():
    m = material()
    walk(m, LOAD + UNLOAD[:1])
    state = m.state_dict()
    assert not any("shortcut" in k for k in state)
    on = material("unloading", shortcut_tolerance=1e9, shortcut_max_skip=1000)
    on.load_state_dict(state)  # no anchor: the first call makes one, the second verifies
    out = walk(on, UNLOAD[1:4])
    assert not np.any(out[0][2]["shortcut"]) and not np.any(out[1][2]["shortcut"])
    assert np.all(out[2][2]["shortcut"] == 1)
    good = on.state_dict()
    radius = next(k for k in good if k.endswith("shortcut/radius"))
    flag = next(k for k in good if k.endswith("shortcut/on_shortcut"))
    for damage in ({radius: None}, {radius: np.asarray(np.inf)},
                   {flag: np.asarray(0.9)}, {flag: np.asarray(2)}):
        broken = dict(good)
        for key, value in damage.items():
            if value is None:
                del broken[key]
            else:
                broken[key] = value
        with pytest.raises(ValueError, match="elastic shortcut's state of Gauss point"):
            material("unloading").load_state_dict(broken)


@pytest.mark.parametrize("key, value, valid", [
    ("shortcut", "sometimes", "one of"),
    ("shortcut_tolerance", 0.0, r"\[0.001, 1e\+09\] Pa"),
    ("shortcut_tolerance", math.nan, r"\[0.001, 1e\+09\] Pa"),
    ("shortcut_max_skip", 0, r"\[1, 1000\] steps"),
])
def test_bad_shortcut_keys_are_refused_by_name(key, value, valid):
    with pytest.raises(ValueError, match=rf"{key} = .* out of range: valid is {valid}"):
        RevParams(**{key: value})


# --- FE²: the tiny case loaded to −0.3 % and unloaded to −0.15 % --------------------------

def _fe2(tmp_path, mode, tolerance=3e5):
    import csv
    import json
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).parent))
    from rev_cases import fields, tiny_case

    from coupling import driver
    from coupling.case import load_case
    text = tiny_case(tangent="condensed", strain="-0.003, -0.0015", increment="2.5e-4")
    text = text.replace('tangent = "condensed"\n', f'tangent = "condensed"\nshortcut = '
                        f'"{mode}"\nshortcut_tolerance = {tolerance}\n')
    case = tmp_path / f"{mode}.toml"
    case.write_text(text)
    out = tmp_path / mode
    assert driver.run_case(load_case(case), out).completed
    rows = list(csv.DictReader(open(out / "steps.csv")))
    return rows, json.loads((out / "summary.json").read_text()), fields(out / "fields.h5")


TIMING = ("wall", "wall_time", "t_material", "t_assembly_solve")


def test_fe2_measure_is_none_and_unloading_saves_calls_within_its_bound(tmp_path):
    none, s_none, _ = _fe2(tmp_path, "none")
    measure, s_measure, f_measure = _fe2(tmp_path, "measure")
    assert s_measure["rev_calls"] == s_none["rev_calls"]
    for a, b in zip(none, measure, strict=True):
        assert {k: v for k, v in a.items() if k not in TIMING} == \
            {k: v for k, v in b.items() if k not in TIMING}
    assert "step13/shortcut_misfit" in f_measure
    rows, s_short, f_short = _fe2(tmp_path, "unloading")
    # the shortcut answered some committed states, and only on the unloading branch
    used = [k for k in range(len(rows)) if np.any(f_short[f"step{k}/shortcut"] > 0)]
    assert used and min(used) > 12, used
    assert s_short["rev_calls"] < s_none["rev_calls"]
    # the reaction curve stays within 0.1 % of its peak of the full run's (measured 0.02 %)
    f0 = np.array([float(r["top_reaction"]) for r in none])
    f1 = np.array([float(r["top_reaction"]) for r in rows])
    assert f0.shape == f1.shape
    assert np.max(np.abs(f1 - f0)) <= 1e-3 * np.max(np.abs(f0)), np.abs(f1 - f0).max()

"""cases/low_pressure.py: the comparison of REV curves between loading settings, on
hand-made rows (the study itself runs from the command line)."""
import math

import pytest

from cases import low_pressure as lp


def _row(packing, rate, call, sig, pressure, capped=0, status="OK"):
    return dict(packing=packing, rate=rate, call=call, eps_xx=-1e-3 * call,
                eps_yy=3e-3 * call, sig_xx=sig, sig_yy=0.5 * sig, sig_zz=0.0,
                pressure=pressure, inertial_number=1e-3 * (1 + 100 * capped),
                dem_steps=1000 if capped else 400, capped=capped, status=status, seconds=0.1)


def test_differences_split_where_the_pressure_was_lost_and_elsewhere():
    rows = []
    for p, offset in ((0, 0.0), (1, 2e6)):
        for rate in ("fast", "capped8k", "slow", "control"):
            d = {"fast": 0.0, "capped8k": 1e5, "slow": 3e5, "control": 1e3}[rate]
            rows += [_row(p, rate, 1, -20e6 + offset, 20e6),
                     # call 2: lost pressure in every setting; "slow" differs by 4e5 there
                     _row(p, rate, 2, -1e3 + offset + (4e5 if rate == "slow" else d), 1.0,
                          capped=1),
                     _row(p, rate, 3, -30e6 + offset + d, 10e6)]
    # a failed call is left out of the comparison
    rows.append(_row(0, "fast", 4, math.nan, math.nan, status="NOT_BALANCED"))
    out = lp.compare(rows)
    by = {(r["pair"], r["packing"]): r for r in out["pairs"]}
    cap = by[(lp.PAIRS[0][0], 0)]
    assert cap["calls"] == 3 and cap["lost_calls"] == 1
    assert cap["max_lost"] == pytest.approx(1e5)      # sig_xx differs by d, sig_yy by d/2
    assert cap["max_kept"] == pytest.approx(1e5)
    slow = by[(lp.PAIRS[1][0], 1)]
    assert slow["max_lost"] == pytest.approx(4e5) and slow["max_kept"] == pytest.approx(3e5)
    assert slow["capped"] == "1/1" and slow["steps"] == "1800/1800"
    control = by[(lp.PAIRS[2][0], 0)]
    assert control["max_kept"] == pytest.approx(1e3)
    # the spread between the two packings (slow rate): sd of (x, x + 2e6) = √2 · 1e6 for
    # sig_xx and half that for sig_yy; sig_zz is 0 in both
    assert out["spread"]["max"] == pytest.approx(2e6 / math.sqrt(2))
    assert out["spread"]["median"] == pytest.approx(1e6 / math.sqrt(2))


def test_the_path_dilates_and_starts_at_the_first_increment():
    e = lp.path(2.5e-4, 1e-3)
    assert e.shape == (4, 3, 3)
    assert e[0, 0, 0] == pytest.approx(-2.5e-4) and e[-1, 1, 1] == pytest.approx(3e-3)
    assert (e[:, 2, 2] == 0).all() and (e[:, 0, 1] == 0).all()

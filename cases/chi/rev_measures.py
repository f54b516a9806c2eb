"""The measures of one walked REV of the χ* REV study (cases/chi_rev.py), from its
records alone: the peak, the stress jumps (:func:`detect_jumps`) near and past it, the
tangent's path stiffness against the secant, the noise floor at the probed states."""
from __future__ import annotations

import math

import numpy as np

#: the jump detector's defaults (options of cases/chi_rev.py)
JUMP_K = 5.0         # a jump exceeds JUMP_K × the REV's increment noise …
JUMP_MIN = 0.0       # … and JUMP_MIN σ3
QUIET = 0.5          # the increment noise: over the increments up to QUIET × peak strain
TREND_HALF = 5       # the local trend: median of the increments' changes within ±5
NEAR = (0.8, 1.0)    # the windows, in multiples of the peak strain
PAST = (1.0, 2.0)

#: per-REV measures and how chi.stats.compare treats them ("level": difference;
#: "cost": the log ratio, for positive quantities spanning decades)
MEASURES = (("peak_s1", "level"), ("peak_strain", "level"), ("increment_noise", "cost"),
            ("near_rate", "level"), ("past_rate", "level"),
            ("near_big_rate", "level"), ("past_big_rate", "level"),
            ("near_size_median", "level"), ("past_size_median", "level"),
            ("past_size_max", "level"), ("past_release", "level"),
            ("blind_fraction", "level"), ("secant_over_tangent", "level"),
            ("floor_0p6", "cost"), ("floor_1p0", "cost"), ("floor_1p5", "cost"),
            ("dem_steps_past", "cost"))
#: label and scale of each measure (tables and figures)
LABELS = {
    "peak_s1": ("peak axial stress / σ3", None),
    "peak_strain": ("strain at the peak [%]", 100.0),
    "increment_noise": ("increment noise / σ3 (≤ 0.5 × peak strain)", 1.0),
    "near_rate": ("jumps per unit strain, 0.8–1 × peak strain", 1.0),
    "past_rate": ("jumps per unit strain, 1–2 × peak strain", 1.0),
    "near_big_rate": ("jumps > FE² stress_tol per unit strain, near", 1.0),
    "past_big_rate": ("jumps > FE² stress_tol per unit strain, past", 1.0),
    "near_size_median": ("median jump size / σ3, near", 1.0),
    "past_size_median": ("median jump size / σ3, past", 1.0),
    "past_size_max": ("largest jump / σ3, past", 1.0),
    "past_release": ("Σ jump sizes / σ3 per unit strain, past", 1.0),
    "blind_fraction": ("past: share of increments k_t > 0 > k_s", 1.0),
    "secant_over_tangent": ("past: median k_s / k_t", 1.0),
    "floor_0p6": ("noise floor / σ3 at 0.6 × peak strain", 1.0),
    "floor_1p0": ("noise floor / σ3 at the peak", 1.0),
    "floor_1p5": ("noise floor / σ3 at 1.5 × peak strain", 1.0),
    "dem_steps_past": ("DEM steps per increment, past", 1.0),
}
ROW_COLUMNS = ("name", "particles", "chi_star", "delta0", "seed", "increments", "reached",
               "past_covered", "threshold") + tuple(m for m, _ in MEASURES) + (
               "near_width", "past_width", "near_jumps", "past_jumps", "near_big",
               "past_big", "walk_seconds",
               "noise_seconds", "calls")


def detect_jumps(strain, stress, threshold: float, half: int = TREND_HALF) -> list[dict]:
    """The stress jumps of a committed path (strain increasing; ``stress`` the axial
    stress, compression positive, one value per committed increment).

    With Δs_n = s_n − s_{n−1} the change over increment n and t_n the local trend, the
    median of the changes Δs_m of the increments |m − n| ≤ ``half`` other than n (robust
    to the jumps themselves while they are fewer than half of the window), the excess
    drop of increment n is x_n = t_n − Δs_n [Pa]; n is a jump increment when
    x_n > ``threshold``. Consecutive jump increments are one jump (an avalanche that two
    increments share): its size is the sum of their excess drops and its strain that of
    its first increment's end. Returns [{strain, size, first, last}] (increments by their
    index in ``strain``)."""
    e = np.asarray(strain, float)
    jumps, current = [], None
    for i, x in enumerate(excess_drops(stress, half)):
        if x > threshold:
            if current is not None and current["last"] == i:  # increment i is index i+1
                current["size"] += x
                current["last"] = i + 1
            else:
                current = dict(strain=float(e[i + 1]), size=float(x), first=i + 1, last=i + 1)
                jumps.append(current)
        else:
            current = None
    return jumps


def excess_drops(stress, half: int = TREND_HALF) -> np.ndarray:
    """x_n = t_n − Δs_n of :func:`detect_jumps`, per increment n = 1 … (one fewer than
    ``stress``)."""
    d = np.diff(np.asarray(stress, float))
    out = np.zeros(len(d))
    for i in range(len(d)):
        lo, hi = max(0, i - half), min(len(d), i + half + 1)
        others = np.concatenate([d[lo:i], d[i + 1:hi]])
        out[i] = (float(np.median(others)) if others.size else 0.0) - d[i]
    return out


def increment_noise(strain, stress, peak_strain: float, half: int = TREND_HALF) -> float:
    """The REV's noise at the scale of one increment [Pa]: the robust spread
    1.4826 · MAD of the excess drops x_n over the increments ending at ≤ QUIET × the
    peak strain (the first half of the hardening, before the avalanches: its spread is
    the roughness of the response at the walk's increment, sliding and relaxation stops);
    NaN with fewer than 5 such increments."""
    e = np.asarray(strain, float)[1:]
    x = excess_drops(stress, half)[e <= QUIET * peak_strain + 1e-12]
    if len(x) < 5:
        return math.nan
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _in(x, lo, hi):
    return lo < x <= hi


def rev_measures(meta: dict, records: list[dict], noise: list[dict], sigma3: float,
                 big: float, k: float = JUMP_K, minimum: float = JUMP_MIN,
                 half: int = TREND_HALF) -> tuple[dict, list[dict]]:
    """The measures of one REV (cases/chi_rev.py's docstring) and its jumps (rows with
    the REV's keys, window, strain, size / σ3). ``big``: the size [Pa] of a "big" jump
    (the FE² Newton's stress tolerance); the threshold is max(``k`` × the increment
    noise, ``minimum`` σ3)."""
    e = np.array([-r["exx"] for r in records])
    s1 = np.array([r["s1"] for r in records])
    kp = int(np.argmax(s1))
    ep = float(e[kp])
    floors = {}
    for f in sorted({n["state"] for n in noise}):
        floors[f] = float(np.median([n["deviation"] for n in noise if n["state"] == f]))
    quiet = increment_noise(e, s1, ep, half)
    threshold = max(k * quiet if not math.isnan(quiet) else 0.0, minimum * sigma3)
    jumps = detect_jumps(e, s1, threshold, half)
    out = dict(name=meta["name"], particles=meta["particles"], chi_star=meta["chi_star"],
               delta0=meta["delta0"], seed=meta["seed"], increments=len(records) - 1,
               reached=float(e[-1]), threshold=threshold / sigma3,
               peak_s1=float(s1[kp]) / sigma3, peak_strain=ep, increment_noise=quiet / sigma3,
               walk_seconds=meta.get("walk_seconds", math.nan),
               noise_seconds=meta.get("noise_seconds", math.nan),
               calls=meta.get("calls", 0))
    # the past window is covered when the walk reached 2 × the peak strain and the peak
    # is not its last increment (a path too short for this χ*)
    out["past_covered"] = bool(kp < len(e) - 1 and e[-1] >= PAST[1] * ep - 1e-12)
    rows = []
    for label, (lo, hi) in (("near", NEAR), ("past", PAST)):
        a, b = lo * ep, min(hi * ep, float(e[-1]))
        width = b - a
        inside = [j for j in jumps if _in(j["strain"], a, b)]
        sizes = np.array([j["size"] / sigma3 for j in inside])
        ok = width > 0 and ep > 0
        out[f"{label}_width"] = width
        out[f"{label}_jumps"] = len(inside)
        out[f"{label}_big"] = int(np.sum(sizes * sigma3 > big))
        out[f"{label}_rate"] = len(inside) / width if ok else math.nan
        out[f"{label}_big_rate"] = out[f"{label}_big"] / width if ok else math.nan
        out[f"{label}_size_median"] = float(np.median(sizes)) if sizes.size else math.nan
        if label == "past":
            out["past_size_max"] = float(sizes.max()) if sizes.size else 0.0
            out["past_release"] = float(sizes.sum()) / width if ok else math.nan
        for j in inside:
            rows.append(dict(name=meta["name"], particles=meta["particles"],
                             chi_star=meta["chi_star"], seed=meta["seed"], window=label,
                             strain=j["strain"], strain_over_peak=j["strain"] / ep,
                             size=j["size"] / sigma3, increments=j["last"] - j["first"] + 1))
    past = [r for r, x in zip(records, e) if _in(x, PAST[0] * ep, PAST[1] * ep)
            and not math.isnan(r["k_tangent"])]
    kt = np.array([r["k_tangent"] for r in past])
    ks = np.array([r["k_secant"] for r in past])
    out["blind_fraction"] = float(np.mean((kt > 0) & (ks < 0))) if past else math.nan
    ratio = ks[kt != 0] / kt[kt != 0] if past else np.array([])
    out["secant_over_tangent"] = float(np.median(ratio)) if ratio.size else math.nan
    out["dem_steps_past"] = (float(np.mean([r["dem_steps_all"] for r in past]))
                             if past else math.nan)
    for f, key in ((0.6, "floor_0p6"), (1.0, "floor_1p0"), (1.5, "floor_1p5")):
        out[key] = floors.get(f, math.nan) / sigma3
    return out, rows

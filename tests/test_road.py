"""The road (fmu_src/vehicle/road.py), each check against something the road does not compute:

- the cosine bump: its peak height and position and its extent from the formula, its slope
  against finite differences, the tracks it is on;
- the ISO 8608 random road: its PSD by scipy.signal.welch over a 4 km profile against the
  standard's G_d(n) = G_d(n0) (n / n0)^-2 (G_d(n0) from the standard's table, typed here):
  octave-band powers within 20 %, a log-log fit of the band PSDs with slope -2 +- 0.1 and
  G_d(n0) within 15 % (classes are a factor 4 apart), the variance against the integral of
  G_d over the band within 15 %; same seed -> the same road, bit for bit; another seed or the
  other track -> an uncorrelated road; flat before the start and after the end, continuous in
  height and slope through the fades; the slope against finite differences;
- bad parameters are refused with their name.
"""

import math

import numpy as np
import pytest
from scipy.signal import welch

from vehicle.road import Road

# ISO 8608:1995, Table 1: geometric mean of G_d(n0) per class, 1e-6 m^3, at n0 = 0.1 cycles/m.
ISO_TABLE = {"A": 16, "B": 64, "C": 256, "D": 1024, "E": 4096, "F": 16384, "G": 65536, "H": 262144}
N0 = 0.1
BAND = (0.011, 2.83)  # cycles/m, the band the road module states


def iso_road(road_class="C", seed=1, track=1, start=0.0, length=4020.0):
    return Road({"road.type": 2, "road.iso.class": "ABCDEFGH".index(road_class) + 1,
                 "road.iso.seed": seed, "road.iso.start": start, "road.iso.length": length,
                 "road.track": track})


def band_power(n_low, n_high, road_class):
    """Integral of the standard's G_d(n) = G_d(n0) (n0 / n)^2 from n_low to n_high, m^2."""
    g0 = ISO_TABLE[road_class] * 1e-6
    return g0 * N0 ** 2 * (1.0 / n_low - 1.0 / n_high)


# -- flat and bump ---------------------------------------------------------------------------

def test_flat_road_is_zero():
    road = Road({"road.type": 0})
    assert road.height(12.3, -4.0) == 0.0
    assert road.slope(12.3, -4.0) == (0.0, 0.0)
    x = np.linspace(-100, 100, 11)
    assert np.all(road.height(x, 0.0) == 0.0)


def test_bump_peak_height_position_and_extent():
    h, length, x0 = 0.08, 0.5, 12.0
    road = Road({"road.type": 1, "road.bump.height": h, "road.bump.length": length,
                 "road.bump.start": x0, "road.bump.tracks": 2})
    # The peak of h/2 (1 - cos(2 pi (x - x0)/L)) is h at x0 + L/2, exactly.
    assert road.height(x0 + length / 2, 0.0) == h
    assert road.slope(x0 + length / 2, 0.0)[0] == pytest.approx(0.0, abs=1e-15)
    x = np.linspace(x0 - 1.0, x0 + length + 1.0, 30001)
    z = road.height(x, 0.0)
    assert x[np.argmax(z)] == pytest.approx(x0 + length / 2, abs=1e-4)
    assert z.max() == pytest.approx(h, rel=1e-9)
    assert np.all(z[(x < x0) | (x > x0 + length)] == 0.0)
    assert np.all(z >= 0.0)
    # Slope against central differences of the height.
    xs = np.linspace(x0 + 0.01, x0 + length - 0.01, 57)
    d = 1e-6
    fd = (road.height(xs + d, 0.0) - road.height(xs - d, 0.0)) / (2 * d)
    _, zx, zy = road.height_and_slope(xs, 0.0)
    assert np.max(np.abs(zx - fd)) < 1e-7
    assert np.all(zy == 0.0)


@pytest.mark.parametrize("tracks, left, right", [(1, True, False), (2, True, True), (3, False, True)])
def test_bump_tracks(tracks, left, right):
    common = {"road.type": 1, "road.bump.height": 0.05, "road.bump.length": 1.0,
              "road.bump.start": 0.0, "road.bump.tracks": tracks}
    on_left = Road({**common, "road.track": 1}).height(0.5, 0.8)
    on_right = Road({**common, "road.track": -1}).height(0.5, -0.8)
    assert (on_left == pytest.approx(0.05)) is left and (on_left == 0.0) is (not left)
    assert (on_right == pytest.approx(0.05)) is right and (on_right == 0.0) is (not right)


# -- ISO 8608 ----------------------------------------------------------------------------------

def welch_band_check(road_class, seed, length=4000.0, dx=0.15):
    road = iso_road(road_class, seed, length=length + 20.0)
    x = np.arange(10.0, 10.0 + length, dx)  # past the 5 m fade-in, before the fade-out
    z = road.height(x, 0.0)
    f, psd = welch(z, fs=1.0 / dx, nperseg=len(z) // 2, detrend="linear")
    df = f[1] - f[0]
    ratios, centres, levels = [], [], []
    lo = BAND[0]
    while 2 * lo <= BAND[1] * 1.0001:
        hi = 2 * lo
        m = (f >= lo) & (f < hi)
        power = psd[m].sum() * df
        ratios.append(power / band_power(lo, hi, road_class))
        centres.append(math.sqrt(lo * hi))
        levels.append(power / (hi - lo))  # for n^-2 the band mean of G_d is G_d(sqrt(lo hi))
        lo = hi
    slope, intercept = np.polyfit(np.log(np.array(centres) / N0), np.log(levels), 1)
    variance_ratio = z.var() / band_power(*BAND, road_class)
    return np.array(ratios), slope, math.exp(intercept) / (ISO_TABLE[road_class] * 1e-6), variance_ratio


def test_iso_road_psd_matches_class_c():
    ratios, slope, g0_ratio, variance_ratio = welch_band_check("C", seed=1)
    assert len(ratios) == 8  # octaves 0.011 .. 2.816 cycles/m
    assert np.all((ratios > 0.8) & (ratios < 1.25)), ratios
    assert slope == pytest.approx(-2.0, abs=0.1)
    assert g0_ratio == pytest.approx(1.0, abs=0.15)
    assert variance_ratio == pytest.approx(1.0, abs=0.15)


@pytest.mark.parametrize("road_class, seed", [("A", 7), ("H", 3)])
def test_iso_road_level_follows_the_class(road_class, seed):
    ratios, slope, g0_ratio, _ = welch_band_check(road_class, seed, length=2000.0)
    assert slope == pytest.approx(-2.0, abs=0.1)
    assert g0_ratio == pytest.approx(1.0, abs=0.15)


def test_iso_road_same_seed_same_road_other_seed_or_track_not():
    x = np.arange(20.0, 2020.0, 0.25)
    a = iso_road(seed=5).height(x, 0.0)
    b = iso_road(seed=5).height(x, 0.0)
    assert np.array_equal(a, b)
    for other in (iso_road(seed=6).height(x, 0.0), iso_road(seed=5, track=-1).height(x, 0.0)):
        assert not np.array_equal(a, other)
        assert abs(np.corrcoef(a, other)[0, 1]) < 0.3
    # Scalars (the tyre's path) give the array path's numbers.
    road = iso_road(seed=5)
    for xi in (20.0, 321.7, 1999.9):
        z, zx, _ = road.height_and_slope(xi, 0.0)
        za, zxa, _ = road.height_and_slope(np.array([xi]), 0.0)
        assert z == pytest.approx(za[0], abs=1e-12) and zx == pytest.approx(zxa[0], abs=1e-12)


def test_iso_road_is_reproducible_across_versions():
    """The road of a seed is fixed: random.Random seeded by text is defined by Python itself
    (these numbers were produced with Python 3.11 and numpy 2.4; any other Python 3 gives them
    to rounding)."""
    road = iso_road(seed=1)
    assert road.height(100.0, 0.0) == pytest.approx(REFERENCE_Z100, abs=1e-12)
    assert road.height(1234.5, 0.0) == pytest.approx(REFERENCE_Z1234, abs=1e-12)


def test_iso_road_fades_in_and_out():
    start, length = 50.0, 200.0
    road = iso_road(seed=2, start=start, length=length)
    assert road.height_and_slope(start - 1e-9, 0.0) == (0.0, 0.0, 0.0)
    assert road.height_and_slope(start + length + 1e-9, 0.0) == (0.0, 0.0, 0.0)
    # Continuous height and slope at both ends (the smootherstep and the offset).
    for x in (start + 1e-6, start + length - 1e-6):
        z, zx, _ = road.height_and_slope(x, 0.0)
        assert abs(z) < 1e-9 and abs(zx) < 1e-3
    x = np.linspace(start + 0.5, start + length - 0.5, 41)
    d = 1e-6
    fd = (road.height(x + d, 0.0) - road.height(x - d, 0.0)) / (2 * d)
    assert np.max(np.abs(road.slope(x, 0.0)[0] - fd)) < 1e-6


@pytest.mark.parametrize("params, name", [
    ({"road.type": 3}, "road.type"),
    ({"road.type": 2, "road.iso.class": 9}, "road.iso.class"),
    ({"road.type": 2, "road.iso.class": 2.5}, "road.iso.class"),
    ({"road.type": 2, "road.iso.seed": -1}, "road.iso.seed"),
    ({"road.type": 2, "road.iso.length": 4.0}, "road.iso.length"),
    ({"road.type": 1, "road.bump.length": 0.0}, "road.bump.length"),
    ({"road.type": 1, "road.bump.tracks": 4}, "road.bump.tracks"),
    ({"road.track": 0}, "road.track"),
])
def test_bad_parameters_are_named(params, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        Road(params)


# Class C, seed 1, left track, start 0, length 4020 m (recorded with Python 3.11.7, numpy 2.4.6).
REFERENCE_Z100 = -0.0141077108451333
REFERENCE_Z1234 = 0.0037724571951080043

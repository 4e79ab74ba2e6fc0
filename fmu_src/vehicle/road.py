"""The road under every tyre: a height z(x, y) in world axes (Z up), with its slope.

One `Road` describes the whole road; each tyre builds its own from the same parameters and
reads the track it runs on (`road.track`: +1 left, -1 right). The road is a function of the
world position, so a rear wheel sees what the front wheel saw, delayed by wheelbase / speed,
without anyone passing it on.

Types (`road.type`):

- 0 **flat**: z = 0.
- 1 **bump**: a cosine bump of height h and length L starting at x0,
  z = h/2 (1 - cos(2 pi (x - x0) / L)) for x0 <= x <= x0 + L, else 0; on the left track,
  both tracks or the right track (`road.bump.tracks` 1, 2, 3). Negative h is a dip.
- 2 **ISO 8608 random road**, class A..H (`road.iso.class` 1..8). The displacement PSD of the
  standard, G_d(n) = G_d(n0) (n / n0)^-w with n0 = 0.1 cycles/m, waviness w = 2 and G_d(n0) the
  geometric mean of the class (A: 16e-6 m^3, each class 4x the one before: H 262144e-6 m^3;
  ISO 8608:1995, Table 1), over the standard's band 0.011 <= n <= 2.83 cycles/m (wavelengths
  0.35 m to 91 m). The profile is a sum of cosines: the band is cut into COMPONENTS bins of
  equal width in log n, each bin gets one cosine at a random frequency inside it, amplitude
  sqrt(2 * integral of G_d over the bin) (so the bin's variance is exactly the standard's) and a
  random phase. The random numbers come from `random.Random` of the standard library, seeded
  from `road.iso.seed` and the track, so a seed gives the same road on every Python and numpy
  (the left and right tracks use different seeds derived from the one: they are independent).
  The road is flat before `road.iso.start` and after start + `road.iso.length`; it fades in and
  out over FADE metres (a C2 smootherstep) and is offset so that it starts at z = 0.

The profile is uniform across a track (dz/dy = 0) and laid along world X: the track is chosen
by `road.track`, not by y, so a vehicle that drifts sideways keeps its tracks, and a vehicle
that turns away from +X sees the profile as a function of its world x.

Python 3.9 standard library and numpy only: the road runs inside an FMU.
"""

from __future__ import annotations

import math
import random

import numpy as np

FLAT, BUMP, ISO = 0, 1, 2
LEFT, RIGHT = 1, -1
BUMP_LEFT, BUMP_BOTH, BUMP_RIGHT = 1, 2, 3

ISO_N0 = 0.1  # cycles/m: the standard's reference spatial frequency
ISO_WAVINESS = 2.0  # w of the standard's fitted PSD
ISO_BAND = (0.011, 2.83)  # cycles/m: ISO 8608's band (its octave centres 0.0156 .. 2.83)
ISO_CLASS_NAMES = "ABCDEFGH"
COMPONENTS = 512  # cosines per track: 64 per octave, so every octave band holds its variance
FADE = 5.0  # m: fade-in and fade-out length of the random road

#: The road's parameters, by signal name, with the values a tyre starts with.
DEFAULTS = {
    "road.type": 0.0,
    "road.bump.height": 0.05,
    "road.bump.length": 1.0,
    "road.bump.start": 10.0,
    "road.bump.tracks": 2.0,
    "road.iso.class": 3.0,
    "road.iso.seed": 1.0,
    "road.iso.start": 10.0,
    "road.iso.length": 1000.0,
    "road.track": 1.0,
}


def iso_gd0(road_class):
    """G_d(n0) of ISO 8608 class 1..8 (A..H), m^3: 16e-6 for A, four times more each class."""
    return 16e-6 * 4.0 ** (road_class - 1)


def iso_psd(n, road_class):
    """The standard's displacement PSD G_d(n) of a class, m^3 (n in cycles/m, one-sided)."""
    return iso_gd0(road_class) * (np.asarray(n, dtype=float) / ISO_N0) ** (-ISO_WAVINESS)


def iso_band_variance(n_low, n_high, road_class):
    """Integral of G_d(n) from n_low to n_high, m^2: the variance the band holds."""
    w = ISO_WAVINESS
    g = iso_gd0(road_class) * ISO_N0 ** w
    if w == 1.0:
        return g * math.log(n_high / n_low)
    return g * (n_low ** (1.0 - w) - n_high ** (1.0 - w)) / (w - 1.0)


def iso_components(road_class, seed, track):
    """(frequency cycles/m, amplitude m, phase rad) arrays of one track's cosines.

    The bins are equal in log n; inside each the frequency is log-uniform and the phase uniform,
    both drawn from random.Random seeded by (seed, track) as a text (seeding by text is defined
    by Python itself, version 2 of random.seed: the same numbers on every Python 3).
    """
    rng = random.Random(f"ISO 8608 road, seed {int(seed)}, {'left' if track == LEFT else 'right'} track")
    lo, hi = ISO_BAND
    edges = [lo * (hi / lo) ** (i / COMPONENTS) for i in range(COMPONENTS + 1)]
    freq, amp, phase = [], [], []
    for a, b in zip(edges[:-1], edges[1:]):
        freq.append(a * (b / a) ** rng.random())
        phase.append(2.0 * math.pi * rng.random())
        amp.append(math.sqrt(2.0 * iso_band_variance(a, b, road_class)))
    return np.array(freq), np.array(amp), np.array(phase)


def smootherstep(u):
    """(s, ds/du) of the C2 step 6u^5 - 15u^4 + 10u^3, clamped to 0 below u = 0 and 1 above 1."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (u * (6.0 * u - 15.0) + 10.0), 30.0 * u ** 2 * (u - 1.0) ** 2


def _smootherstep_scalar(u):
    """smootherstep of one float."""
    u = min(max(u, 0.0), 1.0)
    return u ** 3 * (u * (6.0 * u - 15.0) + 10.0), 30.0 * u ** 2 * (u - 1.0) ** 2


def _integer(params, name, allowed):
    """The integer value of a parameter given as a float, or ValueError naming it."""
    value = float(params[name])
    if not (math.isfinite(value) and value == int(value) and int(value) in allowed):
        if isinstance(allowed, range):
            rule = f"an integer from {allowed.start} to {allowed.stop - 1}"
        else:
            rule = f"one of {sorted(allowed)}"
        raise ValueError(f"{name} = {value!r}: must be {rule}")
    return int(value)


def _finite(params, name, low, high):
    value = float(params[name])
    if not (math.isfinite(value) and low <= value <= high):
        raise ValueError(f"{name} = {value!r}: must be within [{low}, {high}]")
    return value


class Road:
    """The road of `params` (a mapping of the `road.*` names of DEFAULTS; missing ones take the
    default), as the track `road.track` sees it. Raises ValueError naming a bad parameter."""

    def __init__(self, params=None):
        p = dict(DEFAULTS)
        p.update({k: v for k, v in (params or {}).items() if k in DEFAULTS})
        self.type = _integer(p, "road.type", {FLAT, BUMP, ISO})
        self.track = _integer(p, "road.track", {LEFT, RIGHT})
        if self.type == BUMP:
            self.bump_height = _finite(p, "road.bump.height", -0.5, 0.5)
            self.bump_length = _finite(p, "road.bump.length", 0.05, 100.0)
            self.bump_start = _finite(p, "road.bump.start", -1e5, 1e5)
            tracks = _integer(p, "road.bump.tracks", {BUMP_LEFT, BUMP_BOTH, BUMP_RIGHT})
            on = {BUMP_LEFT: (LEFT,), BUMP_BOTH: (LEFT, RIGHT), BUMP_RIGHT: (RIGHT,)}[tracks]
            if self.track not in on:
                self.type = FLAT  # the bump is on the other track
        elif self.type == ISO:
            self.iso_class = _integer(p, "road.iso.class", range(1, 9))
            self.iso_seed = _integer(p, "road.iso.seed", range(0, 2 ** 31))
            self.iso_start = _finite(p, "road.iso.start", -1e5, 1e5)
            self.iso_length = float(p["road.iso.length"])
            if not (math.isfinite(self.iso_length) and 2.0 * FADE <= self.iso_length <= 1e5):
                raise ValueError(f"road.iso.length = {self.iso_length!r}: must be within "
                                 f"[{2.0 * FADE}, 1e5] m (the fade-in and fade-out take {FADE} m each)")
            f, a, ph = iso_components(self.iso_class, self.iso_seed, self.track)
            self._k = 2.0 * math.pi * f  # rad/m
            self._amp = a
            self._phase = ph
            self._amp_k = a * self._k
            self._offset = float(self._sum(np.array([self.iso_start]))[0][0])

    # -- evaluation ------------------------------------------------------------------------

    def height(self, x, y):
        """World height of the road at (x, y), m (scalars or arrays)."""
        if isinstance(x, float) or np.ndim(x) == 0:
            return self.height_and_slope(float(x), y)[0]
        return self._evaluate(x, slope=False)[0]

    def slope(self, x, y):
        """(dz/dx, dz/dy) of the road at (x, y)."""
        _, zx, zy = self.height_and_slope(x, y)
        return zx, zy

    def height_and_slope(self, x, y):
        """(z, dz/dx, dz/dy) at (x, y): one evaluation for the tyre's contact search."""
        if isinstance(x, float) or np.ndim(x) == 0:
            return self._scalar(float(x))
        z, zx = self._evaluate(x, slope=True)
        return z, zx, np.zeros_like(z)

    def _evaluate(self, x, slope):
        """(z, dz/dx or None) at an array of x."""
        x = np.asarray(x, dtype=float)
        if self.type == BUMP:
            return self._bump(x)
        if self.type == ISO:
            return self._iso(x, slope)
        return np.zeros_like(x), np.zeros_like(x)

    def _scalar(self, x):
        """height_and_slope of one point, in plain floats (what a tyre asks, twice a step): the
        same formulas as the array path, without numpy's per-call cost on one element."""
        if self.type == BUMP:
            u = (x - self.bump_start) / self.bump_length
            if not 0.0 <= u <= 1.0:
                return 0.0, 0.0, 0.0
            phase = 2.0 * math.pi * u
            h = 0.5 * self.bump_height
            return h * (1.0 - math.cos(phase)), h * (2.0 * math.pi / self.bump_length) * math.sin(phase), 0.0
        if self.type == ISO:
            start, end = self.iso_start, self.iso_start + self.iso_length
            if not start < x < end:
                return 0.0, 0.0, 0.0
            theta = self._k * x + self._phase
            s = float(np.cos(theta) @ self._amp) - self._offset
            ds = -float(np.sin(theta) @ (self._amp_k))
            w_in, dw_in = _smootherstep_scalar((x - start) / FADE)
            w_out, dw_out = _smootherstep_scalar((end - x) / FADE)
            w, dw = w_in * w_out, (dw_in * w_out - w_in * dw_out) / FADE
            return w * s, dw * s + w * ds, 0.0
        return 0.0, 0.0, 0.0

    def _bump(self, x):
        h, length = self.bump_height, self.bump_length
        u = (x - self.bump_start) / length
        inside = (u >= 0.0) & (u <= 1.0)
        phase = 2.0 * math.pi * u
        z = np.where(inside, 0.5 * h * (1.0 - np.cos(phase)), 0.0)
        zx = np.where(inside, 0.5 * h * (2.0 * math.pi / length) * np.sin(phase), 0.0)
        return z, zx

    def _sum(self, x, slope=True, chunk=4096):
        """(S, dS/dx) of the sum of cosines at the points x (in chunks: x * components floats);
        dS/dx is None without `slope`."""
        s = np.empty_like(x)
        ds = np.empty_like(x) if slope else None
        for i in range(0, len(x), chunk):
            theta = np.outer(x[i:i + chunk], self._k) + self._phase
            s[i:i + chunk] = np.cos(theta) @ self._amp
            if slope:
                ds[i:i + chunk] = -(np.sin(theta) @ self._amp_k)
        return s, ds

    def _iso(self, x, slope=True):
        start, end = self.iso_start, self.iso_start + self.iso_length
        z = np.zeros_like(x)
        zx = np.zeros_like(x)
        on = (x > start) & (x < end)
        if not np.any(on):
            return z, zx
        xs = x[on]
        s, ds = self._sum(xs, slope)
        # Envelope: rises over [start, start + FADE], falls over [end - FADE, end].
        w_in, dw_in = smootherstep((xs - start) / FADE)
        w_out, dw_out = smootherstep((end - xs) / FADE)
        w = w_in * w_out
        z[on] = w * (s - self._offset)
        if slope:
            dw = (dw_in * w_out - w_in * dw_out) / FADE
            zx[on] = dw * (s - self._offset) + w * ds
        return z, zx

"""Size distributions of a fill ([[fills]] sizes = {...}): laws of the equivalent diameter.

Every body of a fill with a size law gets its own size: its shape scaled about its centre
of mass by s = d / d_eq(shape), where d is drawn from the law and d_eq(shape) =
(6 V / pi)^(1/3) is the diameter of the sphere of the same volume as the (swept) shape.
The law is a law of the number of bodies (by count), except a grading table given by mass
(the usual grading curve: the fraction of the mass passing each sieve size), from which
the law by count is derived exactly.

* ``lognormal``: ln d normal with median `median` (m) and standard deviation `sigma`;
  optionally truncated to [min, max] (m).
* ``uniform``: d uniform in [min, max] (m).
* ``table``: a grading curve, `diameters` (m, increasing) and `passing` (fractions from 0
  at the first diameter to 1 at the last, non-decreasing), linear in log d between the
  points; `by` = "mass" (default) or "count".

Pure numpy (and scipy.special for the normal law): the parser draws with it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr, ndtri

LAWS = ("lognormal", "uniform", "table")


@dataclass(frozen=True)
class SizeLaw:
    """A law of the equivalent diameter d (m) of a fill's bodies, by count."""
    law: str                                   # one of LAWS
    median: float | None = None                # m, lognormal
    sigma: float | None = None                 # standard deviation of ln d (no unit), lognormal
    min: float | None = None                   # m, truncation (lognormal) or bound (uniform)
    max: float | None = None                   # m
    diameters: tuple[float, ...] = ()          # m, table
    passing: tuple[float, ...] = ()            # fractions passing, table
    by: str = "count"                          # table: "mass" or "count"

    # ------------------------------------------------------------------ the law by count
    def _lognormal_bounds(self) -> tuple[float, float]:
        mu, s = math.log(self.median), self.sigma
        lo = 0.0 if self.min is None else float(ndtr((math.log(self.min) - mu) / s))
        hi = 1.0 if self.max is None else float(ndtr((math.log(self.max) - mu) / s))
        return lo, hi

    def _segments(self):
        """Table: per segment i (d_i, d_i+1, count probability of the segment, kind) where
        the count density is c / d (by count) or c / d^4 (by mass)."""
        d = np.asarray(self.diameters, float)
        P = np.asarray(self.passing, float)
        dP = np.diff(P)
        dl = np.diff(np.log(d))
        c = dP / dl                                   # mass (or count) density per ln d: f(d) = c / d
        if self.by == "count":
            w = dP.copy()
        else:                                         # count density ~ f_mass(d) / d^3 = c / d^4
            w = c * (d[:-1] ** -3 - d[1:] ** -3) / 3.0
        return d, c, w / w.sum()

    def cdf(self, x) -> np.ndarray:
        """Fraction of the bodies (by count) with equivalent diameter <= x (m)."""
        x = np.asarray(x, float)
        if self.law == "uniform":
            return np.clip((x - self.min) / (self.max - self.min), 0.0, 1.0)
        if self.law == "lognormal":
            lo, hi = self._lognormal_bounds()
            with np.errstate(divide="ignore"):
                z = (np.log(np.maximum(x, 1e-300)) - math.log(self.median)) / self.sigma
            return np.clip((ndtr(z) - lo) / (hi - lo), 0.0, 1.0)
        d, c, w = self._segments()
        cum = np.concatenate([[0.0], np.cumsum(w)])
        out = np.zeros_like(x)
        for i in range(len(w)):
            a, b = d[i], d[i + 1]
            xi = np.clip(x, a, b)
            if self.by == "count":
                part = np.log(xi / a) / math.log(b / a)
            else:
                part = (a ** -3 - xi ** -3) / (a ** -3 - b ** -3)
            inside = (x > a)
            out = np.where(inside, cum[i] + w[i] * part, out)
        return np.clip(out, 0.0, 1.0)

    def ppf(self, u) -> np.ndarray:
        """The equivalent diameter (m) at count fraction u in [0, 1): the inverse of cdf."""
        u = np.asarray(u, float)
        if self.law == "uniform":
            return self.min + u * (self.max - self.min)
        if self.law == "lognormal":
            lo, hi = self._lognormal_bounds()
            z = ndtri(np.clip(lo + u * (hi - lo), 1e-300, 1.0 - 1e-16))
            return np.exp(math.log(self.median) + self.sigma * z)
        d, c, w = self._segments()
        cum = np.concatenate([[0.0], np.cumsum(w)])
        i = np.clip(np.searchsorted(cum, u, side="right") - 1, 0, len(w) - 1)
        t = np.clip((u - cum[i]) / np.where(w[i] > 0, w[i], 1.0), 0.0, 1.0)
        a, b = d[i], d[i + 1]
        if self.by == "count":
            return a * np.exp(t * np.log(b / a))
        return (a ** -3 - t * (a ** -3 - b ** -3)) ** (-1.0 / 3.0)

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n equivalent diameters (m) drawn from the law (inverse transform of rng.random)."""
        return self.ppf(rng.random(n))

    def mean_cube(self) -> float:
        """E[d^3] by count (m3), by the midpoint rule on 8192 quantiles (relative error ~1e-6
        for the laws above; used to turn a bulk mass into a count)."""
        u = (np.arange(8192) + 0.5) / 8192
        return float(np.mean(self.ppf(u) ** 3))

    def bounds(self) -> tuple[float, float]:
        """The smallest and largest diameter the law can give (m; inf when unbounded)."""
        if self.law == "uniform":
            return float(self.min), float(self.max)
        if self.law == "table":
            return float(self.diameters[0]), float(self.diameters[-1])
        return (0.0 if self.min is None else float(self.min),
                math.inf if self.max is None else float(self.max))

    def describe(self) -> str:
        if self.law == "uniform":
            return f"uniform equivalent diameter in [{self.min:g}, {self.max:g}] m"
        if self.law == "lognormal":
            cut = ""
            if self.min is not None or self.max is not None:
                cut = f", truncated to [{self.min or 0:g}, {self.max if self.max is not None else math.inf:g}] m"
            return f"log-normal equivalent diameter, median {self.median:g} m, sigma {self.sigma:g}{cut}"
        return (f"grading table by {self.by} of the equivalent diameter, {len(self.diameters)} points "
                f"from {self.diameters[0]:g} to {self.diameters[-1]:g} m")


def equivalent_diameter(volume: float) -> float:
    """The diameter (m) of the sphere of volume `volume` (m3)."""
    return (6.0 * volume / math.pi) ** (1.0 / 3.0)

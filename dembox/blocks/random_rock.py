"""A random convex rock: the hull of random points on an ellipsoid.

random_rock(size, vertices, radius, seed) -> Block      (source "random_rock")

numpy.random.default_rng(seed) draws `vertices` standard normal 3-vectors, normalised onto
the unit sphere, scaled per axis onto the ellipsoid of semi-axes size / 2 (every point of an
ellipsoid is extreme: all of them are hull vertices), then each axis is scaled again, about
the middle of the points' bounding box, so that the core's extent along x, y, z is exactly
size - 2 * radius: the swept body core (+) ball(radius) spans exactly `size`, centred on the
origin.  The same seed gives the same vertices, bit for bit (numpy's PCG64 stream).

hull_volume is the volume of the outer polytope: the core's face planes moved outward by the
radius (the polytope the block's flat faces lie in; as for a mesh, the block is it with its
edges and corners rounded off).
"""
from __future__ import annotations

import numbers

import numpy as np

from .block import Block, BlockError, check_radius, make_block


def random_rock(size, vertices, radius, seed) -> Block:
    """The hull of `vertices` random points on an ellipsoid, scaled so that core (+) ball(radius)
    spans exactly `size` (m) along x, y, z (module docstring)."""
    try:
        S = np.array(size, dtype=np.float64)
        ok = S.shape == (3,) and not isinstance(size, (str, bytes)) and \
            all(not isinstance(x, bool) for x in size)
    except (TypeError, ValueError):
        ok = False
    if not ok or not np.all(np.isfinite(S)) or not np.all(S > 0.0):
        raise BlockError("size: 3 numbers > 0 (m, the outer extents along x, y, z)", repr(size), "size")
    if isinstance(vertices, bool) or not isinstance(vertices, numbers.Integral) or int(vertices) < 4:
        raise BlockError("vertices: an integer >= 4", repr(vertices), "vertices")
    n = int(vertices)
    r = check_radius(radius, "random_rock: radius = ")
    if not r < 0.5 * float(S.min()):
        raise BlockError(f"a radius below half the smallest size ({0.5 * float(S.min()):.6g} m)", f"{r!r} m",
                         "radius")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or int(seed) < 0:
        raise BlockError("seed: an integer >= 0", repr(seed), "seed")
    rng = np.random.default_rng(int(seed))
    X = rng.standard_normal((n, 3))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    X *= 0.5 * S
    lo, hi = X.min(axis=0), X.max(axis=0)
    core = S - 2.0 * r
    X = (X - 0.5 * (lo + hi)) * (core / (hi - lo))
    from scipy.spatial import ConvexHull

    from . import polytope
    from .simplify import swept_volume

    hull = ConvexHull(X)
    if len(hull.vertices) != n:                          # pragma: no cover - measure zero
        raise BlockError("points that are all extreme", f"{n - len(hull.vertices)} of the {n} random points "
                         f"(seed {seed}) inside the hull: try another seed", "seed")
    N, d = polytope.hull_planes(X)
    outer = polytope.vertices_of(N, d + r)
    Vo = float(ConvexHull(outer).volume)
    Vs = swept_volume(X, r)
    ext = X.max(axis=0) - X.min(axis=0) + 2.0 * r
    notes = [f"random rock (seed {int(seed)}): hull of {n} random points on an ellipsoid, core extents "
             f"{', '.join(f'{x:.6g}' for x in X.max(axis=0) - X.min(axis=0))} m, radius {r:.6g} m",
             f"outer extents {', '.join(f'{x:.6g}' for x in ext)} m; swept volume {Vs:.6g} m3 (outer polytope "
             f"{Vo:.6g} m3, bounding box {float(np.prod(S)):.6g} m3)"]
    return make_block(X, None, r, "random_rock", None, None, Vo, None, n, 0.0, notes, [])

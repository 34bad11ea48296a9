"""Convex polytopes as half-spaces: the hull's face planes, the largest inscribed ball,
the vertices of an intersection of half-spaces, and the erosion by a radius that turns
an outer shape into a spheropolyhedron's core.

A convex polytope is held as ``normals`` (m, 3) outward unit normals and ``offsets``
(m,) m: the polytope is {x : normals @ x <= offsets}.  Pure numpy / scipy.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection
from scipy.spatial import QhullError

#: lengths below REL_TOL * size are zero (size: the largest extent of the points)
REL_TOL = 1e-9


class PolytopeError(ValueError):
    """A degenerate polytope (fewer than 4 non-coplanar points, an empty erosion ...)."""


def extent(points) -> float:
    """The largest extent (m) of a point set along x, y or z."""
    P = np.asarray(points, float).reshape(-1, 3)
    return float(np.max(P.max(axis=0) - P.min(axis=0))) if len(P) else 0.0


def check_points(points) -> np.ndarray:
    """The points as an (n, 3) float array; PolytopeError for NaN or infinite coordinates,
    fewer than 4 points or points that do not span a volume."""
    P = np.asarray(points, float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise PolytopeError(f"points of 3 coordinates, found an array of shape {P.shape}")
    bad = np.flatnonzero(~np.all(np.isfinite(P), axis=1))
    if len(bad):
        raise PolytopeError(f"finite coordinates: point {int(bad[0])} is {P[bad[0]].tolist()}"
                            + (f" ({len(bad)} such points)" if len(bad) > 1 else ""))
    if len(P) < 4:
        raise PolytopeError(f"at least 4 non-coplanar points, found {len(P)} point(s)")
    size = extent(P)
    if not size > 0.0:
        raise PolytopeError("at least 4 non-coplanar points, found points that all coincide")
    X = P - P.mean(axis=0)
    sv = np.linalg.svd(X, compute_uv=False)
    if sv[2] <= REL_TOL * sv[0] * 10:
        what = "collinear" if sv[1] <= REL_TOL * sv[0] * 10 else "coplanar"
        raise PolytopeError(f"at least 4 non-coplanar points, found {len(P)} {what} points")
    return P


def hull_planes(points) -> tuple[np.ndarray, np.ndarray]:
    """(normals, offsets) of the distinct face planes of the convex hull of the points
    (coplanar hull triangles merged)."""
    P = check_points(points)
    try:
        hull = ConvexHull(P)
    except QhullError as e:  # pragma: no cover - check_points rules out the usual causes
        raise PolytopeError(f"points that span a volume (qhull: {str(e).splitlines()[0]})") from None
    eq = hull.equations                     # n . x + c <= 0 inside
    normals = eq[:, :3]
    offsets = -eq[:, 3]
    return merge_planes(normals, offsets, extent(P))


def merge_planes(normals, offsets, size: float) -> tuple[np.ndarray, np.ndarray]:
    """Distinct planes: those within REL_TOL * size of one another (normals and offsets)
    count once (the first one kept)."""
    N = np.asarray(normals, float)
    d = np.asarray(offsets, float)
    N = N / np.linalg.norm(N, axis=1, keepdims=True)
    tol_n = 1e3 * REL_TOL
    tol_d = 1e3 * REL_TOL * max(size, 1e-300)
    X = np.hstack([N / tol_n, d[:, None] / tol_d])
    keep = _first_of_clusters(X)
    return N[keep], d[keep]


def _first_of_clusters(X: np.ndarray) -> np.ndarray:
    """Indices k (ascending) of the rows of X kept by the greedy rule "row k is dropped when
    it lies within 1 (max-norm) of a row j < k that is kept" (a k-d tree: no O(n^2) loop)."""
    from scipy.spatial import cKDTree

    n = X.shape[0]
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return np.flatnonzero(keep)
    pairs = cKDTree(X).query_pairs(1.0, p=np.inf, output_type="ndarray")
    if len(pairs):
        lo = np.minimum(pairs[:, 0], pairs[:, 1])
        hi = np.maximum(pairs[:, 0], pairs[:, 1])
        order = np.lexsort((lo, hi))
        lo, hi = lo[order], hi[order]
        starts = np.flatnonzero(np.r_[True, hi[1:] != hi[:-1]])
        ends = np.r_[starts[1:], len(hi)]
        for a, b in zip(starts, ends):            # ascending k: earlier decisions are final
            if keep[lo[a:b]].any():
                keep[hi[a]] = False
    return np.flatnonzero(keep)


def inscribed_ball(normals, offsets) -> tuple[np.ndarray, float]:
    """(centre, radius) of the largest ball inside {x : normals @ x <= offsets} (the
    Chebyshev centre, by linear programming); radius <= 0 for an empty polytope."""
    N = np.asarray(normals, float)
    d = np.asarray(offsets, float)
    norms = np.linalg.norm(N, axis=1)
    A = np.hstack([N, norms[:, None]])
    res = linprog(c=[0.0, 0.0, 0.0, -1.0], A_ub=A, b_ub=d, bounds=[(None, None)] * 3 + [(None, None)],
                  method="highs")
    if res.status != 0:
        return np.zeros(3), 0.0
    return np.asarray(res.x[:3], float), float(res.x[3])


def vertices_of(normals, offsets, size: float | None = None) -> np.ndarray:
    """The vertices of {x : normals @ x <= offsets} (a bounded polytope with an interior),
    each once (vertices closer than REL_TOL * size merged)."""
    N = np.asarray(normals, float)
    d = np.asarray(offsets, float)
    centre, r_in = inscribed_ball(N, d)
    if not r_in > 0.0:
        raise PolytopeError("a polytope with an interior, found an empty intersection of half-spaces")
    hs = np.hstack([N, -d[:, None]])
    try:
        V = HalfspaceIntersection(hs, centre).intersections
    except QhullError as e:
        raise PolytopeError(f"a bounded polytope (qhull: {str(e).splitlines()[0]})") from None
    V = V[np.all(np.isfinite(V), axis=1)]
    s = extent(V) if size is None else size
    tol = 1e3 * REL_TOL * s
    W = V[_first_of_clusters(V / tol)] if tol > 0 else V
    hull = ConvexHull(W)                   # drop points that are not corners
    return W[np.sort(hull.vertices)]


def erode(points, radius: float) -> np.ndarray:
    """Core vertices of the spheropolyhedron of sweeping radius `radius` whose flat faces
    lie in the face planes of the convex hull of `points`: every face plane moved inward
    by `radius` (core (+) ball(radius) is the hull with its edges and corners rounded off).

    Raises PolytopeError when the radius is not below the hull's inradius (no core)."""
    N, d = hull_planes(points)
    if radius == 0.0:
        return vertices_of(N, d)
    centre, r_in = inscribed_ball(N, d)
    if not radius < r_in * (1.0 - 1e-6):
        raise PolytopeError(f"a radius below the block's inradius ({r_in:.6g} m, the largest "
                            f"ball inside its hull), found {radius!r} m")
    return vertices_of(N, d - radius, size=extent(points))

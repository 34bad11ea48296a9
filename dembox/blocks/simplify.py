"""Simplification of a convex core: greedy removal of hull vertices, least volume first.

reduce_hull(points, max_vertices) -> Reduction   the hull of fewer vertices (no radius involved)
simplify_core(core, radius, max_vertices) -> Simplified
    the reduced core, with the swept-volume error it causes (core (+) ball(radius)), and a
    scale about the centre of mass that restores the swept volume when the error exceeds
    RESTORE_THRESHOLD; the measures go into one-line notes.

Greedy removal.  The points are the vertices of a convex polytope, held as a triangulated
surface (outward triangles).  Removing a vertex v leaves the hull of the others; only the
triangles round v change: the new ones are the facets of hull(N(v)) (N(v): the neighbours of
v on the surface) that v sees, and the volume lost is exactly
    vol(hull(N(v) + {v})) - vol(hull(N(v)))
= the volume of the cone from v over those facets (every point of N(v) stays a vertex of the
hull, so the new facets use no other point; their boundary is v's link).  Each step removes
the vertex of least lost volume (a heap), then recomputes the priorities of its neighbours
(the only ones whose neighbourhood changed).  The surface is rebuilt by qhull whenever the
count halves (no drift of the local updates).  Cost: one small hull (~6 points) per
neighbour per removal.

Swept volume and inertia are exact: Steiner's formula V + S r + M r^2 + 4/3 pi r^3 (S the
surface area, M = sum over edges of length * exterior dihedral angle / 2) for the volume,
dembox.shapes.swept_mass_properties for the inertia.  Pure numpy / scipy.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .polytope import check_points, extent

#: a simplification that changes the swept volume by more than this (relative) is followed
#: by a scale of the core about its centre of mass that restores the volume
RESTORE_THRESHOLD = 0.02


# --------------------------------------------------------------------------- measures
def _oriented_hull(P: np.ndarray) -> tuple[ConvexHull, np.ndarray]:
    """(qhull hull, its triangles (t, 3) wound outward)."""
    h = ConvexHull(P)
    T = h.simplices.astype(np.int64).copy()
    n = np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]])
    flip = np.einsum("ij,ij->i", n, h.equations[:, :3]) < 0.0
    T[flip] = T[flip][:, [0, 2, 1]]
    return h, T


def steiner(core) -> tuple[float, float, float]:
    """(V, S, M) of a convex polytope given by its points: volume, surface area and
    M = sum over edges of length * exterior dihedral angle / 2, so that the volume of
    core (+) ball(r) is V + S r + M r^2 + 4/3 pi r^3 (exact for a convex core)."""
    P = np.asarray(core, float)
    h, T = _oriented_hull(P)
    nrm = h.equations[:, :3]
    V = float(h.volume)
    S = float(h.area)
    # edges: triangle i, opposite corner j, neighbour k = neighbors[i, j]; each edge once (i < k)
    nb = h.neighbors
    M = 0.0
    for j in range(3):
        k = nb[:, j]
        i = np.arange(len(k))
        sel = i < k
        a = h.simplices[sel, (j + 1) % 3]
        b = h.simplices[sel, (j + 2) % 3]
        L = np.linalg.norm(P[a] - P[b], axis=1)
        n1, n2 = nrm[i[sel]], nrm[k[sel]]
        th = np.arctan2(np.linalg.norm(np.cross(n1, n2), axis=1), np.einsum("ij,ij->i", n1, n2))
        M += float(np.sum(L * th)) / 2.0
    return V, S, M


def swept_volume(core, radius: float) -> float:
    """Exact volume of core (+) ball(radius), m3 (Steiner's formula)."""
    V, S, M = steiner(core)
    r = float(radius)
    return V + S * r + M * r * r + 4.0 / 3.0 * math.pi * r ** 3


def swept_inertia(core, radius: float) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume, centre of mass (3,), principal moments (3,) ascending) of core (+) ball(radius),
    unit density; exact (dembox.shapes.swept_mass_properties on the hull's triangles)."""
    from dembox.shapes import swept_mass_properties

    P = np.asarray(core, float)
    _, T = _oriented_hull(P)
    offsets = np.arange(0, 3 * len(T) + 1, 3, dtype=np.int64)
    vol, c, J = swept_mass_properties(P, offsets, T.reshape(-1), float(radius))
    return float(vol), np.asarray(c), np.linalg.eigvalsh(J)


def point_polytope_distance(points, core) -> np.ndarray:
    """Euclidean distance (m) of each point to the convex polytope hull(core) (0 inside)."""
    X = np.asarray(points, float).reshape(-1, 3)
    P = np.asarray(core, float)
    if len(X) == 0:
        return np.zeros(0)
    h, T = _oriented_hull(P)
    A, B, C = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    out = np.empty(len(X))
    inside = np.all(X @ h.equations[:, :3].T + h.equations[:, 3] <= 0.0, axis=1)
    step = max(1, 200000 // max(len(T), 1))
    for s in range(0, len(X), step):
        out[s:s + step] = np.sqrt(np.min(_point_triangle_d2(X[s:s + step], A, B, C), axis=1))
    out[inside] = 0.0
    return out


def _point_triangle_d2(X, A, B, C) -> np.ndarray:
    """(p, t) squared distances of points X (p, 3) to triangles (A, B, C) (t, 3 each):
    the closest point by Voronoi regions of the triangle (Ericson, Real-Time Collision
    Detection, 5.1.5), vectorized."""
    p = X[:, None, :]
    ab, ac = (B - A)[None], (C - A)[None]
    ap = p - A[None]
    d1 = np.einsum("pti,pti->pt", np.broadcast_to(ab, ap.shape), ap)
    d2 = np.einsum("pti,pti->pt", np.broadcast_to(ac, ap.shape), ap)
    bp = p - B[None]
    d3 = np.einsum("pti,pti->pt", np.broadcast_to(ab, bp.shape), bp)
    d4 = np.einsum("pti,pti->pt", np.broadcast_to(ac, bp.shape), bp)
    cp = p - C[None]
    d5 = np.einsum("pti,pti->pt", np.broadcast_to(ab, cp.shape), cp)
    d6 = np.einsum("pti,pti->pt", np.broadcast_to(ac, cp.shape), cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        # regions, in Ericson's order (later assignments must not override earlier ones)
        u_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        u_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        u_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    # barycentric (s, t) of the closest point: Q = A + s ab + t ac
    s = v.copy()
    t = w.copy()
    reg_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    s = np.where(reg_bc, 1.0 - u_bc, s); t = np.where(reg_bc, u_bc, t)
    reg_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    s = np.where(reg_ac, 0.0, s); t = np.where(reg_ac, u_ac, t)
    reg_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    s = np.where(reg_ab, u_ab, s); t = np.where(reg_ab, 0.0, t)
    reg_c = (d6 >= 0) & (d5 <= d6)
    s = np.where(reg_c, 0.0, s); t = np.where(reg_c, 1.0, t)
    reg_b = (d3 >= 0) & (d4 <= d3)
    s = np.where(reg_b, 1.0, s); t = np.where(reg_b, 0.0, t)
    reg_a = (d1 <= 0) & (d2 <= 0)
    s = np.where(reg_a, 0.0, s); t = np.where(reg_a, 0.0, t)
    Q = A[None] + s[..., None] * ab + t[..., None] * ac
    D = p - Q
    return np.einsum("pti,pti->pt", D, D)


# --------------------------------------------------------------------------- greedy removal
def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross is slow on small arrays)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _det(D: np.ndarray) -> np.ndarray:
    """det of each (3, 3) block of D (t, 3, 3), rows a, b, c: a . (b x c)."""
    a, b, c = D[:, 0], D[:, 1], D[:, 2]
    return (a[:, 0] * (b[:, 1] * c[:, 2] - b[:, 2] * c[:, 1])
            + a[:, 1] * (b[:, 2] * c[:, 0] - b[:, 0] * c[:, 2])
            + a[:, 2] * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0]))


@dataclass(frozen=True)
class Reduction:
    vertices: np.ndarray      # (m, 3) kept points (hull vertices), in input order
    kept: np.ndarray          # (m,) their indices in the input
    removed: np.ndarray       # (k,) indices of the removed input points
    lost_volume: float        # m3, hull volume lost (sum of the removals' priorities)


class _Surface:
    """Triangulated convex surface with local vertex removal."""

    def __init__(self, P: np.ndarray, alive: np.ndarray):
        self.P = P
        self.size = extent(P[alive])
        self.eps = 1e-12 * self.size
        idx = np.flatnonzero(alive)
        h, T = _oriented_hull(P[idx])
        self.alive = np.zeros(len(P), dtype=bool)
        self.alive[idx[h.vertices]] = True           # numerically non-extreme points drop out
        T = idx[T]
        self.tris: dict[int, tuple[int, int, int]] = {}
        self.vt: dict[int, set[int]] = {int(v): set() for v in np.flatnonzero(self.alive)}
        self.next_id = 0
        for a, b, c in T.tolist():
            self._add((a, b, c))

    def _add(self, tri):
        t = self.next_id
        self.next_id += 1
        self.tris[t] = tri
        for u in tri:
            self.vt[u].add(t)

    def count(self) -> int:
        return len(self.vt)

    def removal(self, v: int):
        """(lost volume, new triangles) of removing v; (inf, None) when it cannot be done
        reliably (the local hull does not close v's link)."""
        P = self.P
        tris = self.tris
        link = {}
        for t in self.vt[v]:
            a, b, c = tris[t]
            if a == v:
                link[b] = c
            elif b == v:
                link[c] = a
            else:
                link[a] = b
        nb = list(link)
        k = len(nb)
        if k < 3:
            return math.inf, None
        pv = P[v]
        new = None
        if k > 3:
            Q = P[nb]
            try:
                h = ConvexHull(Q)
            except QhullError:
                h = None
            if h is not None and len(h.vertices) == k:
                eq = h.equations
                S = h.simplices[eq[:, :3] @ pv + eq[:, 3] > 0.0]
                if len(S) == k - 2:
                    new = [(nb[a], nb[b], nb[c]) for a, b, c in S.tolist()]
        if new is None:
            # a flat link (or 3 neighbours): the fan of the link polygon, if flat
            ring = [nb[0]]
            for _ in range(k - 1):
                ring.append(link[ring[-1]])
            if link[ring[-1]] != ring[0] or len(set(ring)) != k:
                return math.inf, None
            if k > 3:
                R = P[ring]
                nrm = _cross(R, np.roll(R, -1, axis=0)).sum(axis=0)      # Newell: 2 area n
                nrm = nrm / (np.linalg.norm(nrm) or 1.0)
                if np.max(np.abs((R - R[0]) @ nrm)) > 10.0 * self.eps:
                    return math.inf, None              # not flat, and qhull did not close the link
            new = [(ring[0], ring[i], ring[i + 1]) for i in range(1, k - 1)]
        T = np.array(new, dtype=np.int64)
        D = P[T] - pv                                   # (t, 3, 3)
        det = _det(D)
        # a new triangle wound outward sees v outside: det(a - v, b - v, c - v) < 0
        flip = det > 0.0
        if flip.any():
            new = [(a, c, b) if f else (a, b, c) for (a, b, c), f in zip(new, flip.tolist())]
        edges = set()
        for a, b, c in new:
            edges.add((a, b)); edges.add((b, c)); edges.add((c, a))
        for x, y in link.items():                       # the new patch must close v's link
            if (x, y) not in edges or (y, x) in edges:
                return math.inf, None
        if len(edges) != 3 * (k - 2):
            return math.inf, None
        return float(np.abs(det).sum()) / 6.0, new

    def remove(self, v: int, new) -> list[int]:
        """Remove v, put in the new triangles; the neighbours touched."""
        touched = set()
        for t in list(self.vt[v]):
            tri = self.tris.pop(t)
            for u in tri:
                if u != v:
                    self.vt[u].discard(t)
                    touched.add(u)
        del self.vt[v]
        self.alive[v] = False
        for tri in new:
            self._add(tri)
        return list(touched)


def reduce_hull(points, max_vertices: int) -> Reduction:
    """Greedy least-volume vertex removal from the hull of `points` down to at most
    `max_vertices` vertices (>= 4); see the module docstring."""
    P = check_points(points)
    m = int(max_vertices)
    if m < 4:
        raise ValueError("max_vertices must be >= 4")
    alive0 = np.ones(len(P), dtype=bool)
    surf = _Surface(P, alive0)
    lost = 0.0
    while surf.count() > m:
        rebuild_at = max(m, surf.count() // 2)
        heap = []
        cache = {}
        version = {}
        for v in surf.vt:
            pr, new = surf.removal(v)
            cache[v] = new
            version[v] = 0
            heap.append((pr, v, 0))
        heapq.heapify(heap)
        stuck = False
        while surf.count() > rebuild_at:
            pr, v, ver = heapq.heappop(heap)
            if v not in surf.vt or version[v] != ver:
                continue
            if math.isinf(pr):
                stuck = True
                break
            touched = surf.remove(v, cache.pop(v))
            lost += pr
            for u in touched:
                pu, nu = surf.removal(u)
                cache[u] = nu
                version[u] += 1
                heapq.heappush(heap, (pu, u, version[u]))
        count = surf.count()
        surf = _Surface(P, surf.alive)
        if stuck and surf.count() >= count:
            break                                     # nothing removable (degenerate): stop
    kept = np.flatnonzero(surf.alive)
    removed = np.flatnonzero(~surf.alive)
    return Reduction(vertices=P[kept].copy(), kept=kept, removed=removed, lost_volume=float(lost))


# --------------------------------------------------------------------------- core simplification
@dataclass(frozen=True)
class Simplified:
    vertices: np.ndarray          # (m, 3) the simplified (and possibly rescaled) core
    input_vertices: int           # core vertices before
    volume_before: float          # m3, swept volume of the unsimplified core
    volume_error_raw: float       # relative swept-volume change of the reduction alone
    volume_error: float           # relative swept-volume change of the result (after any scale)
    scale: float                  # the restoring scale factor (1.0 when none)
    moment_change: float          # max over the 3 principal moments of the relative change
    max_distance: float           # m, largest distance of a removed core vertex to the result
    notes: tuple[str, ...]


def simplify_core(core, radius: float, max_vertices: int) -> Simplified:
    """Reduce the core to at most `max_vertices` vertices (greedy, least volume first), measure
    what it costs the swept body core (+) ball(radius), and scale the result about its centre of
    mass when the swept volume changed by more than RESTORE_THRESHOLD (2 %), by the factor that
    restores it (Steiner's cubic in the scale, solved by bisection then Newton)."""
    C = check_points(core)
    r = float(radius)
    n0 = len(C)
    V0, c0, I0 = swept_inertia(C, r)
    red = reduce_hull(C, max_vertices)
    W = red.vertices
    V1 = swept_volume(W, r)
    err_raw = (V1 - V0) / V0
    dist = float(np.max(point_polytope_distance(C[red.removed], W))) if len(red.removed) else 0.0
    scale = 1.0
    notes = []
    _, c1, _ = swept_inertia(W, r)
    if abs(err_raw) > RESTORE_THRESHOLD:
        Vc, Sc, Mc = steiner(W)
        ball = 4.0 / 3.0 * math.pi * r ** 3

        def f(s):
            return Vc * s ** 3 + Sc * r * s * s + Mc * r * r * s + ball - V0

        lo, hi = 1.0, 1.0
        if f(1.0) < 0.0:
            while f(hi) < 0.0:
                hi *= 1.5
        else:
            while f(lo) > 0.0 and lo > 1e-6:
                lo /= 1.5
        for _ in range(200):                           # bisection to a bracket, then Newton
            mid = 0.5 * (lo + hi)
            if f(mid) < 0.0:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-9 * hi:
                break
        s = 0.5 * (lo + hi)
        for _ in range(5):
            df = 3 * Vc * s * s + 2 * Sc * r * s + Mc * r * r
            s -= f(s) / df
        scale = float(s)
        W = c1 + scale * (W - c1)
    V2, c2, I2 = swept_inertia(W, r)
    err = (V2 - V0) / V0
    dI = float(np.max(np.abs(I2 - I0) / I0))
    notes.append(f"simplified: {n0} -> {len(W)} core vertices; swept volume {100 * err_raw:+.2f} %; "
                 f"principal moments {100 * float(np.max(np.abs(swept_inertia(red.vertices, r)[2] - I0) / I0)):.2f} % "
                 f"(max relative change); removed vertices at most {dist:.3g} m from the simplified core")
    if scale != 1.0:
        notes.append(f"volume restored: the simplified core scaled by {scale:.6f} about its centre of mass "
                     f"(swept volume error {100 * err_raw:+.2f} % -> {100 * err:+.2g} %; principal moments "
                     f"{100 * dI:.2f} %)")
    return Simplified(vertices=W, input_vertices=n0, volume_before=V0, volume_error_raw=float(err_raw),
                      volume_error=float(err), scale=scale, moment_change=dI, max_distance=dist,
                      notes=tuple(notes))

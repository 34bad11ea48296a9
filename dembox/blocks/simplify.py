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
the vertex of least lost volume (a heap); only its neighbours' neighbourhoods changed, and
their priorities are recomputed (lazily: when they reach the top of the heap).  Cost: one
small hull (~6 points) per recomputed priority.  Large hulls (> BATCH_ABOVE vertices) are
first thinned by rounds of independent removals ranked by a vectorized proxy (_batch_reduce).
simplify_core also reduces a large outer hull before eroding it again (presimplify_count):
erosion multiplies the vertices of a triangulated hull by ~4.

Swept volume and inertia are exact: Steiner's formula V + S r + M r^2 + 4/3 pi r^3 (S the
surface area, M = sum over edges of length * exterior dihedral angle / 2) for the volume, the
decomposition of dembox.shapes.swept_mass_properties (vectorized over the hull's triangles)
for the inertia.  Pure numpy / scipy.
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
    unit density, exact: the decomposition of dembox.shapes.swept_mass_properties (core
    tetrahedra, face slabs, edge wedges, vertex sectors), vectorized over the hull's triangles
    (a Python loop per face would take seconds on a 20 000-vertex scan core)."""
    vol, c, J = swept_mass_properties_hull(core, radius)
    return vol, c, np.linalg.eigvalsh(J)


def swept_mass_properties_hull(core, radius: float) -> tuple[float, np.ndarray, np.ndarray]:
    """(volume, centroid (3,), inertia tensor about the centroid (3, 3)) of hull(core) (+)
    ball(radius), unit density: the formulas of dembox.shapes.swept_mass_properties on the
    hull's triangles (coplanar triangles meet at edges of zero angle, which add nothing)."""
    P = np.asarray(core, float)
    r = float(radius)
    h, T = _oriented_hull(P)
    if len(h.vertices) < len(P):                                # points inside: no sectors there
        P = P[np.sort(h.vertices)]
        h, T = _oriented_hull(P)
    ref = P.mean(axis=0)
    X = P - ref
    nrm = h.equations[:, :3]
    eye = np.eye(3)
    Tx = X[T]                                                   # (t, 3, 3) corners
    outer = np.einsum("tki,tkj->tij", Tx, Tx)
    s_t = Tx.sum(axis=1)
    ss = np.einsum("ti,tj->tij", s_t, s_t)
    # (1) core: tetrahedra (0, a, b, c)
    vol_t = _det(Tx) / 6.0
    m0 = vol_t.sum()
    m1 = (vol_t[:, None] * s_t).sum(axis=0) / 4.0
    m2 = np.einsum("t,tij->ij", vol_t, outer + ss) / 20.0
    # (2) slabs: triangle x [0, r] along its normal
    A = 0.5 * np.einsum("ij,ij->i", _cross(Tx[:, 1] - Tx[:, 0], Tx[:, 2] - Tx[:, 0]), nrm)
    P1 = A[:, None] * s_t / 3.0
    P2 = A[:, None, None] * (outer + ss) / 12.0
    m0 += r * A.sum()
    m1 += (r * P1 + 0.5 * r * r * A[:, None] * nrm).sum(axis=0)
    Pn = np.einsum("fi,fj->ij", P1, nrm)
    m2 += r * P2.sum(axis=0) + 0.5 * r * r * (Pn + Pn.T) + (r ** 3 / 3.0) * np.einsum("f,fi,fj->ij", A, nrm, nrm)
    # (3) edge wedges: each undirected edge i < j, fa runs it i -> j, fb j -> i
    nt = len(T)
    a = T.reshape(-1)
    b = T[:, [1, 2, 0]].reshape(-1)
    tri = np.repeat(np.arange(nt), 3)
    fwd = a < b
    lo, hi = np.where(fwd, a, b), np.where(fwd, b, a)
    key = lo * np.int64(len(P)) + hi
    o1 = np.lexsort((~fwd, key))                                 # per key: forward first
    key_s = key[o1]
    first = np.flatnonzero(np.r_[True, key_s[1:] != key_s[:-1]])
    ia, ib = o1[first], o1[first + 1]
    edges = np.stack([lo[ia], hi[ia]], axis=1)
    fa, fb = tri[ia], tri[ib]
    p = X[edges[:, 0]]
    d = X[edges[:, 1]] - p
    L = np.linalg.norm(d, axis=1)
    t = d / L[:, None]
    nA = nrm[fa] - np.einsum("ij,ij->i", nrm[fa], t)[:, None] * t
    nA /= np.linalg.norm(nA, axis=1)[:, None]
    nB = nrm[fb]
    uA = _cross(t, nA)
    theta = np.arctan2(np.maximum(np.einsum("ij,ij->i", nB, uA), 0.0), np.einsum("ij,ij->i", nB, nA))
    sth, cth = np.sin(theta), np.cos(theta)
    r2, r3, r4 = r * r, r ** 3, r ** 4
    w0 = L * theta * r2 / 2.0
    y1 = np.stack([L * L / 2.0 * theta * r2 / 2.0, L * r3 / 3.0 * sth, L * r3 / 3.0 * (1.0 - cth)], axis=1)
    y2 = np.zeros((len(edges), 3, 3))
    y2[:, 0, 0] = L ** 3 / 3.0 * theta * r2 / 2.0
    y2[:, 0, 1] = y2[:, 1, 0] = L * L / 2.0 * r3 / 3.0 * sth
    y2[:, 0, 2] = y2[:, 2, 0] = L * L / 2.0 * r3 / 3.0 * (1.0 - cth)
    y2[:, 1, 1] = L * r4 / 4.0 * (theta / 2.0 + np.sin(2.0 * theta) / 4.0)
    y2[:, 2, 2] = L * r4 / 4.0 * (theta / 2.0 - np.sin(2.0 * theta) / 4.0)
    y2[:, 1, 2] = y2[:, 2, 1] = L * r4 / 4.0 * sth * sth / 2.0
    M = np.stack([t, nA, uA], axis=2)
    My1 = np.einsum("eij,ej->ei", M, y1)
    pMy = np.einsum("ei,ej->ij", p, My1)
    m0 += w0.sum()
    m1 += (w0[:, None] * p + My1).sum(axis=0)
    m2 += np.einsum("e,ei,ej->ij", w0, p, p) + pMy + pMy.T + np.einsum("eik,ekl,ejl->ij", M, y2, M)
    # (4) vertex sectors: solid angle = 2 pi - the face angles round the vertex
    nv = len(P)
    ang = np.zeros(nv)
    for k in range(3):
        u = Tx[:, (k + 2) % 3] - Tx[:, k]
        w = Tx[:, (k + 1) % 3] - Tx[:, k]
        ang += np.bincount(T[:, k], weights=np.arctan2(np.linalg.norm(_cross(u, w), axis=1), _dot(u, w)),
                           minlength=nv)
    omega = np.maximum(2.0 * math.pi - ang, 0.0)
    c_arc = sth[:, None] * nA + (1.0 - cth)[:, None] * uA
    # per vertex: n1 = int n dOmega, and the sum over vertices of nn = int n n^T dOmega (only
    # the sum enters the tensor): sum_v (omega_v I + sum_arcs c m^T) / 3, symmetrized
    n1 = np.zeros((nv, 3))
    Cm = np.zeros((3, 3))
    for end, sign in ((0, -1.0), (1, 1.0)):
        m = sign * t
        for i in range(3):
            n1[:, i] += np.bincount(edges[:, end], weights=0.5 * theta * m[:, i], minlength=nv)
        Cm += np.einsum("ei,ej->ij", c_arc, m)
    nn = (omega.sum() * eye + Cm) / 3.0
    nn = 0.5 * (nn + nn.T)
    sv0 = omega * r3 / 3.0
    sv1 = r4 / 4.0 * n1
    Xv1 = np.einsum("vi,vj->ij", X, sv1)
    m0 += sv0.sum()
    m1 += (sv0[:, None] * X + sv1).sum(axis=0)
    m2 += np.einsum("v,vi,vj->ij", sv0, X, X) + Xv1 + Xv1.T + r ** 5 / 5.0 * nn
    vol = float(m0)
    c_rel = m1 / vol
    S = m2 - vol * np.outer(c_rel, c_rel)
    S = 0.5 * (S + S.T)
    return vol, ref + c_rel, np.trace(S) * eye - S


def point_polytope_distance(points, core) -> np.ndarray:
    """Euclidean distance (m) of each point to the convex polytope hull(core) (0 inside)."""
    X = np.asarray(points, float).reshape(-1, 3)
    P = np.asarray(core, float)
    if len(X) == 0:
        return np.zeros(0)
    h, T = _oriented_hull(P)
    A, B, C = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    # the largest plane distance is a lower bound, the nearest vertex an upper one
    lb = np.maximum(np.max(X @ h.equations[:, :3].T + h.equations[:, 3], axis=1), 0.0)
    out = lb.copy()
    todo = np.flatnonzero(lb > 0.0)
    step = max(1, 200000 // max(len(T), 1))
    for s in range(0, len(todo), step):
        k = todo[s:s + step]
        out[k] = np.sqrt(np.min(_point_triangle_d2(X[k], A, B, C), axis=1))
    return out


def max_distance_to_polytope(points, core) -> float:
    """max over the points of their distance (m) to hull(core): exact distances only for the
    points whose upper bound (nearest vertex) reaches the largest lower bound (plane distance)."""
    X = np.asarray(points, float).reshape(-1, 3)
    P = np.asarray(core, float)
    if len(X) == 0:
        return 0.0
    h = ConvexHull(P)
    lb = np.maximum(np.max(X @ h.equations[:, :3].T + h.equations[:, 3], axis=1), 0.0)
    if not lb.max() > 0.0:
        return 0.0
    # upper bound: the distance to the triangle of the most violated plane (often exact)
    T = h.simplices
    k = np.argmax(X @ h.equations[:, :3].T + h.equations[:, 3], axis=1)
    ub = np.sqrt(_pt_d2(X, P[T[k, 0]], P[T[k, 1]], P[T[k, 2]]))
    cand = np.flatnonzero(ub >= lb.max() * (1.0 - 1e-9))
    cand = np.union1d(cand, [int(np.argmax(lb))])
    return float(np.max(point_polytope_distance(X[cand], P)))


def _point_triangle_d2(X, A, B, C) -> np.ndarray:
    """(p, t) squared distances of points X (p, 3) to triangles (A, B, C) (t, 3 each)."""
    return _pt_d2(X[:, None, :], A[None], B[None], C[None])


def _dot(u, v):
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


def _pt_d2(p, A, B, C) -> np.ndarray:
    """Squared distance of points p to triangles (A, B, C), all (..., 3), broadcast: the
    closest point by the Voronoi regions of the triangle (Ericson, Real-Time Collision
    Detection, 5.1.5), vectorized."""
    ab, ac = B - A, C - A
    ap, bp, cp = p - A, p - B, p - C
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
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
    D = ap - s[..., None] * ab - t[..., None] * ac
    return _dot(D, D)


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
        self.eps = 1e-11 * self.size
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
            if h is not None and len(h.simplices) == 2 * k - 4:    # all k points are hull vertices
                eq = h.equations
                # the facets v sees, and those in a plane through v (v on a flat face: the
                # face shrinks, its new triangles lie in its plane)
                vis = eq[:, :3] @ pv + eq[:, 3] > -self.eps
                S = h.simplices[vis]
                if len(S) == k - 2:
                    n = _cross(Q[S[:, 1]] - Q[S[:, 0]], Q[S[:, 2]] - Q[S[:, 0]])
                    flip = np.einsum("ij,ij->i", n, eq[vis, :3]) < 0.0
                    new = [(nb[a], nb[c], nb[b]) if f else (nb[a], nb[b], nb[c])
                           for (a, b, c), f in zip(S.tolist(), flip.tolist())]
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
        edges = set()
        for a, b, c in new:
            edges.add((a, b)); edges.add((b, c)); edges.add((c, a))
        for x, y in link.items():                       # the new patch must close v's link
            if (x, y) not in edges or (y, x) in edges:
                return math.inf, None
        if len(edges) != 3 * (k - 2):
            return math.inf, None
        # lost volume: the cone from v over the new triangles (wound outward, v outside:
        # det(a - v, b - v, c - v) <= 0)
        lost = -float(_det(P[np.array(new, dtype=np.int64)] - pv).sum()) / 6.0
        if not lost >= -self.eps * self.size ** 2:
            return math.inf, None
        return max(lost, 0.0), new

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


#: hulls with more vertices than this are first thinned by batches of independent removals
BATCH_ABOVE = 2000


def _batch_reduce(P: np.ndarray, target: int) -> np.ndarray:
    """Indices of at most max(target, ...) points kept by rounds of independent removals, for
    large hulls (tens of thousands of vertices: one small hull per removal would take
    minutes).  Each round: qhull of the kept points; per hull vertex v a proxy of the volume
    its removal loses, the cap between its fan of triangles and the cone from its link's
    centroid c (sum over the fan of det(v - c, x - c, y - c) / 6, vectorized); the vertices
    whose proxy is below their every free neighbour's, in the lower half of all, are removed
    together (three Luby passes: an independent set, no two adjacent).  ~20 % per round; the
    fine choices are left to the exact greedy that follows.""" 
    idx = np.arange(len(P))
    while len(idx) > target:
        Q = P[idx]
        h, T = _oriented_hull(Q)
        n = len(Q)
        owner = T.reshape(-1)
        x = T[:, [1, 2, 0]].reshape(-1)
        y = T[:, [2, 0, 1]].reshape(-1)
        cnt = np.bincount(owner, minlength=n)
        c = np.zeros((n, 3))
        for k in range(3):
            c[:, k] = np.bincount(owner, weights=Q[x, k], minlength=n)
        hull_v = cnt > 0
        c[hull_v] /= cnt[hull_v, None]
        co = c[owner]
        cap = _det(np.stack([Q[owner] - co, Q[x] - co, Q[y] - co], axis=1)) / 6.0
        pr = np.bincount(owner, weights=cap, minlength=n)
        pr[~hull_v] = -np.inf                                       # inside the hull: drop first
        rank = np.empty(n, dtype=np.int64)
        rank[np.argsort(pr, kind="stable")] = np.arange(n)
        pick = ~hull_v
        blocked = pick.copy()
        for _ in range(3):                   # Luby passes: local minima of the not yet blocked
            cand = ~blocked & (rank < max(n // 2, 1))
            rc = np.where(cand, rank, n)
            nbr = np.full(n, n, dtype=np.int64)
            np.minimum.at(nbr, owner, rc[x])
            new = cand & (rank < nbr)
            if not new.any():
                break
            pick |= new
            blocked |= new
            blocked[x[new[owner]]] = True    # their neighbours wait for the next round
        order = np.flatnonzero(pick)
        order = order[np.argsort(rank[order])][: n - target]
        if len(order) == 0:
            break
        keep = np.ones(n, dtype=bool)
        keep[order] = False
        idx = idx[keep]
    return idx


def reduce_hull(points, max_vertices: int, lazy: bool = True, batch: bool = True) -> Reduction:
    """Greedy least-volume vertex removal from the hull of `points` down to at most
    `max_vertices` (>= 4) vertices; see the module docstring.

    lazy: the neighbours of a removed vertex are marked and their priority recomputed when
    they reach the top of the heap (re-queued if it grew), instead of at once: the same
    choices in practice (measured: sphere clouds, 8000 -> 40 vertices, lost volume within
    1 % of the eager variant's) for half the small hulls.

    batch: a hull of more than BATCH_ABOVE vertices is first thinned to that many by
    _batch_reduce (rounds of independent removals ranked by a vectorized proxy of the lost
    volume), then the exact greedy takes over; lost_volume stays exact (hull volumes)."""
    P = check_points(points)
    m = int(max_vertices)
    if m < 4:
        raise ValueError("max_vertices must be >= 4")
    alive = np.ones(len(P), dtype=bool)
    lost = 0.0
    if batch and len(P) > max(BATCH_ABOVE, m):
        v0 = ConvexHull(P).volume
        alive[:] = False
        alive[_batch_reduce(P, max(BATCH_ABOVE, m))] = True
        lost = v0 - ConvexHull(P[alive]).volume
    surf = _Surface(P, alive)
    while surf.count() > m:
        heap = []
        cache = {}
        version = {}
        dirty = set()
        for v in surf.vt:
            pr, new = surf.removal(v)
            cache[v] = new
            version[v] = 0
            heap.append((pr, v, 0))
        heapq.heapify(heap)
        stuck = False
        while surf.count() > m:
            pr, v, ver = heapq.heappop(heap)
            if v not in surf.vt or version[v] != ver:
                continue
            if v in dirty:
                dirty.discard(v)
                pu, nu = surf.removal(v)
                cache[v] = nu
                version[v] += 1
                heapq.heappush(heap, (pu, v, version[v]))
                continue
            if math.isinf(pr):
                stuck = True
                break
            touched = surf.remove(v, cache.pop(v))
            lost += pr
            for u in touched:
                if lazy:
                    dirty.add(u)
                else:
                    pu, nu = surf.removal(u)
                    cache[u] = nu
                    version[u] += 1
                    heapq.heappush(heap, (pu, u, version[u]))
        if not stuck:
            break
        # no reliable local removal left (near-degenerate neighbourhoods): qhull afresh, and
        # if that does not help, one removal by whole hulls
        count = surf.count()
        surf = _Surface(P, surf.alive)
        if surf.count() < count:
            continue
        idx = np.flatnonzero(surf.alive)
        vol = ConvexHull(P[idx]).volume
        best, best_v = math.inf, -1
        for j, v in enumerate(idx):
            try:
                dv = vol - ConvexHull(P[np.delete(idx, j)]).volume
            except QhullError:
                continue
            if dv < best:
                best, best_v = dv, int(v)
        if best_v < 0:
            break
        alive = surf.alive.copy()
        alive[best_v] = False
        lost += best
        surf = _Surface(P, alive)
    kept = np.flatnonzero(surf.alive)
    removed = np.flatnonzero(~surf.alive)
    return Reduction(vertices=P[kept].copy(), kept=kept, removed=removed, lost_volume=float(lost))


# --------------------------------------------------------------------------- core simplification
def presimplify_count(max_vertices: int) -> int:
    """Hull vertices kept by the first stage (before erosion) when a hull has more."""
    m = int(max_vertices)
    return max(m, min(10 * m, 1000))


@dataclass(frozen=True)
class Simplified:
    vertices: np.ndarray          # (m, 3) the simplified (and possibly rescaled) core
    input_vertices: int           # core vertices before
    volume_before: float          # m3, swept volume of the unsimplified core
    volume_error_raw: float       # relative swept-volume change of the reduction alone
    volume_error: float           # relative swept-volume change of the result (after any scale)
    scale: float                  # the restoring scale factor (1.0 when none)
    moment_change_raw: float      # max over the 3 principal moments of the relative change, before any scale
    moment_change: float          # the same, of the result
    max_distance: float           # m, largest distance of a core vertex to the simplified core
    notes: tuple[str, ...]


def simplify_core(core, radius: float, max_vertices: int, hull_points=None, lazy: bool = True,
                  reference=None) -> Simplified:
    """Reduce the core to at most `max_vertices` vertices (greedy, least volume first), measure
    what it costs the swept body core (+) ball(radius), and scale the result about its centre of
    mass when the swept volume changed by more than RESTORE_THRESHOLD (2 %), by the factor that
    restores it (Steiner's cubic in the scale: bisection, then Newton).

    hull_points: the outer points the core was eroded from (polytope.erode(hull_points, radius)).
    When given and they have more than presimplify_count(max_vertices) hull vertices, the hull
    is reduced to that many first and eroded again (erosion turns a hull vertex where k faces
    meet into up to k - 2 core vertices: a 5000-vertex scan hull gives a ~20 000-vertex core),
    then that core is reduced to max_vertices: the same accuracy to within a few tenths of a
    percent of the swept volume (docs/shapes.md), several times faster.  All errors are against
    the unsimplified core (reference: its (volume, centre, principal moments) from
    swept_inertia(core, radius), if already known)."""
    from .polytope import PolytopeError, erode

    C = check_points(core)
    r = float(radius)
    m = int(max_vertices)
    n0 = len(C)
    V0, _, I0 = swept_inertia(C, r) if reference is None else reference
    notes = []
    start = C
    if hull_points is not None:
        H = check_points(hull_points)
        nh = len(ConvexHull(H).vertices)
        K = presimplify_count(m)
        if nh > K:
            Hk = reduce_hull(H, K, lazy=lazy).vertices
            try:
                C1 = erode(Hk, r)
            except PolytopeError:
                C1 = None                         # the reduced hull is too thin for r: skip
            if C1 is not None:
                start = C1
                notes.append(f"pre-simplified the hull before erosion: {nh} -> {len(Hk)} vertices "
                             f"(core {n0} -> {len(C1)} vertices)")
    W = reduce_hull(start, m, lazy=lazy).vertices if len(start) > m else start
    V1, c1, I1 = swept_inertia(W, r)
    err_raw = (V1 - V0) / V0
    dI_raw = float(np.max(np.abs(I1 - I0) / I0))
    dist = max_distance_to_polytope(C, W)
    scale = 1.0
    if abs(err_raw) > RESTORE_THRESHOLD:
        Vc, Sc, Mc = steiner(W)
        ball = 4.0 / 3.0 * math.pi * r ** 3

        def f(x):
            return Vc * x ** 3 + Sc * r * x * x + Mc * r * r * x + ball - V0

        lo, hi = 1.0, 1.0
        while f(hi) < 0.0:
            hi *= 1.5
        while f(lo) > 0.0:
            lo /= 1.5
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if f(mid) < 0.0:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-12 * hi:
                break
        x = 0.5 * (lo + hi)
        for _ in range(3):
            x -= f(x) / (3 * Vc * x * x + 2 * Sc * r * x + Mc * r * r)
        scale = float(x)
        W = c1 + scale * (W - c1)
        V2, _, I2 = swept_inertia(W, r)
    else:
        V2, I2 = V1, I1
    err = (V2 - V0) / V0
    dI = float(np.max(np.abs(I2 - I0) / I0))
    notes.append(f"simplified: {n0} -> {len(W)} core vertices; swept volume {100 * err_raw:+.2f} %, "
                 f"principal moments {100 * dI_raw:.2f} % (largest relative change); core vertices at "
                 f"most {dist:.3g} m from the simplified core")
    if scale != 1.0:
        notes.append(f"volume restored: the simplified core scaled by {scale:.6f} about its centre of mass "
                     f"(swept volume {100 * err_raw:+.2f} % -> {100 * err:+.1e} %, principal moments "
                     f"{100 * dI_raw:.2f} % -> {100 * dI:.2f} %)")
    return Simplified(vertices=np.ascontiguousarray(W), input_vertices=n0, volume_before=float(V0),
                      volume_error_raw=float(err_raw), volume_error=float(err), scale=scale,
                      moment_change_raw=dI_raw, moment_change=dI, max_distance=dist, notes=tuple(notes))

"""Swept-shape geometry of the bodies of a run file, and vertical columns through it.

A body is a spheropolyhedron: its convex core (vertices, edges, faces, in the
body's principal frame, from `/model/features`) swept by a sphere of radius r
(`/model/bodies/radius`).  The analysis needs, at points (x, z) of a grid in
the analysis frame (y up), the interval of y that a vertical line through
(x, z) spends inside each body: its *column*.

The swept body is exactly the union of the core (for a closed core), one slab
per face (the face polygon moved along its outward normal by 0..r), one
cylinder piece per edge (points whose projection on the edge's line falls
within the edge, at distance <= r) and one ball per vertex.  The line meets
each of these in an interval computed in closed form (linear constraints for
the core and the slabs, a quadratic for cylinders and balls); the body being
convex, its column is [min of the lower ends, max of the upper ends].  No
tessellation: a flat brick of thickness 8 mm has columns of exactly 8 mm.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import dembox.engine  # noqa: F401,E402  (the kernel cache set-up, before any @njit below)
from numba import njit

from ..shapes import quat_to_matrix


def _names(v) -> list[str]:
    return str(v).split("\n") if str(v) else []


@dataclass
class BodyGeometry:
    """Cores of a set of bodies in their own frames, concatenated (CSR over bodies)."""
    names: list
    shape: list               # shape name per body ("" for supports: their own shape)
    radius: np.ndarray        # (n,) m
    density: np.ndarray       # (n,) kg/m3 (0 for supports)
    mass: np.ndarray          # (n,) kg (inf for supports)
    vert_start: np.ndarray    # (n + 1,)
    vertices: np.ndarray      # (nv, 3) m, body frame
    edge_start: np.ndarray    # (n + 1,)
    edges: np.ndarray         # (ne, 2) vertex indices local to the body
    face_start: np.ndarray    # (n + 1,)
    face_offsets: np.ndarray  # (nf + 1,) into face_vertex (global over the set)
    face_vertex: np.ndarray   # local vertex indices, counter-clockwise seen from outside
    normals: np.ndarray       # (nf, 3) outward unit normals, body frame
    closed: np.ndarray        # (n,) bool: the core is a closed polyhedron (>= 4 faces)

    @property
    def n(self) -> int:
        return int(self.radius.shape[0])

    def subset(self, idx) -> "BodyGeometry":
        """The bodies idx (an index array), in that order."""
        idx = np.asarray(idx, np.int64)
        vs, es, fs = self.vert_start, self.edge_start, self.face_start
        v_sl = [np.arange(vs[b], vs[b + 1]) for b in idx]
        e_sl = [np.arange(es[b], es[b + 1]) for b in idx]
        f_sl = [np.arange(fs[b], fs[b + 1]) for b in idx]

        def starts(sl):
            return np.concatenate([[0], np.cumsum([len(s) for s in sl])]).astype(np.int64)

        cat = (lambda parts, shape, dt: np.concatenate(parts).astype(dt) if parts and sum(map(len, parts))
               else np.zeros(shape, dt))
        fv_parts, sizes = [], []
        for s in f_sl:
            for f in s:
                a, b = self.face_offsets[f], self.face_offsets[f + 1]
                fv_parts.append(self.face_vertex[a:b])
                sizes.append(b - a)
        return BodyGeometry(
            names=[self.names[b] for b in idx], shape=[self.shape[b] for b in idx],
            radius=self.radius[idx], density=self.density[idx], mass=self.mass[idx],
            vert_start=starts(v_sl), vertices=cat([self.vertices[s] for s in v_sl], (0, 3), float),
            edge_start=starts(e_sl), edges=cat([self.edges[s] for s in e_sl], (0, 2), np.int64),
            face_start=starts(f_sl),
            face_offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            face_vertex=cat(fv_parts, (0,), np.int64),
            normals=cat([self.normals[s] for s in f_sl], (0, 3), float),
            closed=self.closed[idx])


def _from_features(feat: dict, lo: int, hi: int) -> dict:
    """Bodies lo..hi-1 of /model/features, with body-local vertex indices."""
    vs = np.asarray(feat["vert_start"], np.int64)
    es = np.asarray(feat["edge_start"], np.int64)
    fs = np.asarray(feat["face_start"], np.int64)
    fo = np.asarray(feat["face_offsets"], np.int64)
    fvx = np.asarray(feat["face_vertex"], np.int64)
    V = np.asarray(feat["vertices"], float).reshape(-1, 3)
    E = np.asarray(feat["edges"], np.int64).reshape(-1, 2)
    N = np.asarray(feat["face_normals"], float).reshape(-1, 3)
    n = hi - lo
    edges = np.zeros((es[hi] - es[lo], 2), np.int64)
    for b in range(lo, hi):
        edges[es[b] - es[lo]: es[b + 1] - es[lo]] = E[es[b]:es[b + 1]] - vs[b]
    face_vertex = np.zeros(fo[fs[hi]] - fo[fs[lo]], np.int64)
    for b in range(lo, hi):
        a, c = fo[fs[b]], fo[fs[b + 1]]
        face_vertex[a - fo[fs[lo]]: c - fo[fs[lo]]] = fvx[a:c] - vs[b]
    return {
        "vert_start": vs[lo:hi + 1] - vs[lo], "vertices": V[vs[lo]:vs[hi]].copy(),
        "edge_start": es[lo:hi + 1] - es[lo], "edges": edges,
        "face_start": fs[lo:hi + 1] - fs[lo], "face_offsets": fo[fs[lo]:fs[hi] + 1] - fo[fs[lo]],
        "face_vertex": face_vertex, "normals": N[fs[lo]:fs[hi]].copy(),
        "closed": np.diff(fs[lo:hi + 1]) >= 4, "n": n,
    }


def free_bodies(run) -> BodyGeometry:
    """The free bodies of a run file (`/model/bodies` and their features)."""
    m = run.model
    bodies = m["bodies"]
    n = int(np.asarray(bodies["mass"]).shape[0])
    f = _from_features(m["features"], 0, n)
    mats = _names(m["materials"]["name"])
    dens = dict(zip(mats, np.asarray(m["materials"]["density"], float)))
    material = _names(bodies["material"])
    return BodyGeometry(
        names=_names(bodies["name"]), shape=_names(bodies["shape"]),
        radius=np.asarray(bodies["radius"], float).copy(),
        density=np.array([dens[x] for x in material], float),
        mass=np.asarray(bodies["mass"], float).copy(),
        **{k: v for k, v in f.items() if k != "n"})


def supports(run) -> tuple[BodyGeometry, np.ndarray, np.ndarray]:
    """The supports of a run file: (geometry, position (n, 3), orientation (n, 4))."""
    m = run.model
    nfree = int(np.asarray(m["bodies"]["mass"]).shape[0])
    sup = m["supports"]
    names = _names(sup["name"])
    n = len(names)
    f = _from_features(m["features"], nfree, nfree + n)
    geo = BodyGeometry(names=names, shape=[""] * n, radius=np.asarray(sup["radius"], float).reshape(n).copy(),
                       density=np.zeros(n), mass=np.full(n, np.inf),
                       **{k: v for k, v in f.items() if k != "n"})
    return (geo, np.asarray(sup["position"], float).reshape(n, 3),
            np.asarray(sup["orientation"], float).reshape(n, 4))


def _rotate_all(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R[b] @ v[b, k] for (n, 3, 3) R and (n, m, 3) v, component by component."""
    out = np.empty(v.shape, float)
    for i in range(3):
        out[..., i] = (R[:, None, i, 0] * v[..., 0] + R[:, None, i, 1] * v[..., 1] + R[:, None, i, 2] * v[..., 2])
    return out


def posed(geo: BodyGeometry, positions: np.ndarray, quats: np.ndarray, frame) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, normals) of every body placed at (positions, quats), world -> analysis
    frame (frame.to_frame for points, frame.rotate for directions)."""
    R = quat_to_matrix(np.asarray(quats, float).reshape(-1, 4))
    R = R.reshape(-1, 3, 3)
    P = np.asarray(positions, float).reshape(-1, 3)
    nv = np.diff(geo.vert_start)
    nf = np.diff(geo.face_start)
    n = geo.n
    if n and np.all(nv == nv[0]) and np.all(nf == nf[0]):
        # all bodies alike (the usual case): no repeated rotation matrices
        world = (P[:, None, :] + _rotate_all(R, geo.vertices.reshape(n, nv[0], 3))).reshape(-1, 3)
        nworld = _rotate_all(R, geo.normals.reshape(n, nf[0], 3)).reshape(-1, 3)
        return frame.to_frame(world), frame.rotate(nworld)
    Rv = np.repeat(R, nv, axis=0)
    Pv = np.repeat(P, nv, axis=0)
    world = Pv + np.einsum("nij,nj->ni", Rv, geo.vertices)
    Rf = np.repeat(R, nf, axis=0)
    nworld = np.einsum("nij,nj->ni", Rf, geo.normals)
    return frame.to_frame(world), frame.rotate(nworld)


def swept_bounds(geo: BodyGeometry, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi): (n, 3) bounds of each posed swept body (vertices +- radius, exact)."""
    n = geo.n
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    owner = np.repeat(np.arange(n), np.diff(geo.vert_start))
    np.minimum.at(lo, owner, vertices)
    np.maximum.at(hi, owner, vertices)
    r = geo.radius[:, None]
    return lo - r, hi + r


# ----------------------------------------------------------------------------- columns
@njit(cache=True)
def _clip(alpha, beta, lo, hi):
    """The interval [lo, hi] cut by the constraint alpha t + beta >= 0."""
    if alpha > 0.0:
        v = -beta / alpha
        if v > lo:
            lo = v
    elif alpha < 0.0:
        v = -beta / alpha
        if v < hi:
            hi = v
    elif beta < 0.0:
        lo, hi = 1.0, -1.0
    return lo, hi


@njit(cache=True)
def _column(x, z, V, vs, E, es, EU, EL, FO, FV, fs, N, d, M, c, closed, r, b):
    """(bottom, top) of the column of body b through (x, z); bottom > top when the line misses."""
    big = 1e300
    bot, top = big, -big
    v0, v1 = vs[b], vs[b + 1]
    # vertex balls
    for v in range(v0, v1):
        dx = x - V[v, 0]
        dz = z - V[v, 2]
        q = r * r - dx * dx - dz * dz
        if q >= 0.0:
            s = np.sqrt(q)
            if V[v, 1] - s < bot:
                bot = V[v, 1] - s
            if V[v, 1] + s > top:
                top = V[v, 1] + s
    # edge cylinders (the part whose projection falls within the edge)
    for e in range(es[b], es[b + 1]):
        a = v0 + E[e, 0]
        L = EL[e]
        if L <= 0.0:
            continue
        ux, uy, uz = EU[e, 0], EU[e, 1], EU[e, 2]
        wx, wy, wz = x - V[a, 0], -V[a, 1], z - V[a, 2]      # p0 - a with p0 = (x, 0, z)
        wu = wx * ux + wy * uy + wz * uz
        Ax, Ay, Az = wx - wu * ux, wy - wu * uy, wz - wu * uz
        Bx, By, Bz = -uy * ux, 1.0 - uy * uy, -uy * uz
        a2 = Bx * Bx + By * By + Bz * Bz
        b1 = Ax * Bx + Ay * By + Az * Bz
        c0 = Ax * Ax + Ay * Ay + Az * Az - r * r
        if a2 <= 1e-24:                  # vertical edge: the distance does not depend on y
            if c0 > 0.0:
                continue
            lo, hi = -big, big
        else:
            disc = b1 * b1 - a2 * c0
            if disc < 0.0:
                continue
            sq = np.sqrt(disc)
            lo, hi = (-b1 - sq) / a2, (-b1 + sq) / a2
        lo, hi = _clip(uy, wu, lo, hi)           # s = wu + t uy >= 0
        lo, hi = _clip(-uy, L - wu, lo, hi)      # s <= L
        if lo <= hi:
            if lo < bot:
                bot = lo
            if hi > top:
                top = hi
    # face slabs, and the core itself when closed
    clo, chi = -big, big
    for f in range(fs[b], fs[b + 1]):
        nx, ny, nz = N[f, 0], N[f, 1], N[f, 2]
        c0 = nx * x + nz * z                     # n . p = c0 + ny t
        lo, hi = _clip(ny, c0 - d[f], -big, big)           # n . p - d >= 0
        lo, hi = _clip(-ny, d[f] + r - c0, lo, hi)         # n . p - d <= r
        for k in range(FO[f], FO[f + 1]):
            if lo > hi:
                break
            lo, hi = _clip(M[k, 1], M[k, 0] * x + M[k, 2] * z - c[k], lo, hi)
        if lo <= hi and lo > -big and hi < big:
            if lo < bot:
                bot = lo
            if hi > top:
                top = hi
        if closed[b]:
            clo, chi = _clip(-ny, d[f] - c0, clo, chi)      # n . p <= d
    if closed[b] and clo <= chi and clo > -big and chi < big:
        if clo < bot:
            bot = clo
        if chi > top:
            top = chi
    return bot, top


@njit(cache=True)
def _edge_data(V, vs, E, es, nbody):
    """Unit direction and length of every edge."""
    EU = np.zeros((E.shape[0], 3))
    EL = np.zeros(E.shape[0])
    for b in range(nbody):
        for e in range(es[b], es[b + 1]):
            a = vs[b] + E[e, 0]
            bb = vs[b] + E[e, 1]
            ux, uy, uz = V[bb, 0] - V[a, 0], V[bb, 1] - V[a, 1], V[bb, 2] - V[a, 2]
            L = np.sqrt(ux * ux + uy * uy + uz * uz)
            EL[e] = L
            if L > 0.0:
                EU[e, 0], EU[e, 1], EU[e, 2] = ux / L, uy / L, uz / L
    return EU, EL


@njit(cache=True)
def _face_data(V, vs, FO, FV, fs, N, nbody):
    """Plane offsets d_f = n . a0 and, per polygon edge, the inward in-plane normal m and
    its offset c = m . a (face_vertex local to each body)."""
    nf = N.shape[0]
    d = np.zeros(nf)
    M = np.zeros((FV.shape[0], 3))
    c = np.zeros(FV.shape[0])
    for b in range(nbody):
        v0 = vs[b]
        for f in range(fs[b], fs[b + 1]):
            a0 = v0 + FV[FO[f]]
            d[f] = N[f, 0] * V[a0, 0] + N[f, 1] * V[a0, 1] + N[f, 2] * V[a0, 2]
            m = FO[f + 1] - FO[f]
            for k in range(m):
                ia = v0 + FV[FO[f] + k]
                ib = v0 + FV[FO[f] + (k + 1) % m]
                ex, ey, ez = V[ib, 0] - V[ia, 0], V[ib, 1] - V[ia, 1], V[ib, 2] - V[ia, 2]
                mx = N[f, 1] * ez - N[f, 2] * ey
                my = N[f, 2] * ex - N[f, 0] * ez
                mz = N[f, 0] * ey - N[f, 1] * ex
                ln = np.sqrt(mx * mx + my * my + mz * mz)
                if ln > 0.0:
                    mx, my, mz = mx / ln, my / ln, mz / ln
                M[FO[f] + k, 0], M[FO[f] + k, 1], M[FO[f] + k, 2] = mx, my, mz
                c[FO[f] + k] = mx * V[ia, 0] + my * V[ia, 1] + mz * V[ia, 2]
    return d, M, c


@njit(cache=True)
def _rasterize(V, vs, E, es, FO, FV, fs, N, closed, radius, rho, lo, hi, x0, z0, h, nsx, nsz,
               top, bot, mass, top_body):
    """Columns of every body at the samples (x0 + (i + 1/2) h, z0 + (k + 1/2) h): the
    highest top, the lowest bottom, the mass per unit area (sum of rho x column length)
    and the body whose top is the highest (-1 where none)."""
    nbody = radius.shape[0]
    d, M, c = _face_data(V, vs, FO, FV, fs, N, nbody)
    EU, EL = _edge_data(V, vs, E, es, nbody)
    for b in range(nbody):
        i0 = max(0, int(np.floor((lo[b, 0] - x0) / h - 0.5)))
        i1 = min(nsx - 1, int(np.ceil((hi[b, 0] - x0) / h - 0.5)))
        k0 = max(0, int(np.floor((lo[b, 2] - z0) / h - 0.5)))
        k1 = min(nsz - 1, int(np.ceil((hi[b, 2] - z0) / h - 0.5)))
        for i in range(i0, i1 + 1):
            x = x0 + (i + 0.5) * h
            for k in range(k0, k1 + 1):
                z = z0 + (k + 0.5) * h
                bt, tp = _column(x, z, V, vs, E, es, EU, EL, FO, FV, fs, N, d, M, c, closed, radius[b], b)
                if bt <= tp:
                    if tp > top[i, k]:
                        top[i, k] = tp
                        top_body[i, k] = b
                    if bt < bot[i, k]:
                        bot[i, k] = bt
                    mass[i, k] += rho[b] * (tp - bt)


def rasterize(geo: BodyGeometry, vertices: np.ndarray, normals: np.ndarray, x0: float, z0: float, h: float,
              nsx: int, nsz: int) -> dict:
    """Columns of the posed bodies (vertices, normals in the analysis frame) on a grid of
    nsx x nsz sample points spaced h from (x0, z0) (the lower corner of the first cell):

    ``top``, ``bottom`` (m, highest and lowest point of any body's column; -inf / +inf
    where no body), ``areal_mass`` (kg/m2: sum of density x column length) and
    ``top_body`` (index of the body that holds the highest point, -1 where none)."""
    top = np.full((nsx, nsz), -np.inf)
    bot = np.full((nsx, nsz), np.inf)
    mass = np.zeros((nsx, nsz))
    top_body = np.full((nsx, nsz), -1, np.int64)
    if geo.n:
        lo, hi = swept_bounds(geo, vertices)
        _rasterize(np.ascontiguousarray(vertices, float), geo.vert_start, geo.edges, geo.edge_start,
                   geo.face_offsets, geo.face_vertex, geo.face_start, np.ascontiguousarray(normals, float),
                   geo.closed, geo.radius, geo.density, lo, hi, float(x0), float(z0), float(h),
                   int(nsx), int(nsz), top, bot, mass, top_body)
    return {"top": top, "bottom": bot, "areal_mass": mass, "top_body": top_body}


def column_at(geo: BodyGeometry, vertices: np.ndarray, normals: np.ndarray, x: float, z: float) -> tuple[float, float]:
    """(bottom, top) of all the posed bodies' columns through (x, z) (+inf, -inf if none)."""
    r = rasterize(geo, vertices, normals, x - 0.5, z - 0.5, 1.0, 1, 1)
    return float(r["bottom"][0, 0]), float(r["top"][0, 0])

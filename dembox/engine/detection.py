"""Contact detection between spheropolyhedra (broad and narrow phase).

A spheropolyhedron is its core polyhedron swept by a sphere of radius r.  Two
bodies i and j touch where the distance between features of their cores is
below r_i + r_j.  The contact points are found by elementary tests:

* every vertex of i against the closest feature of j's core (a face when the
  vertex projects inside it, else an edge interior, else a vertex):
  vertex-face, vertex-edge and vertex-vertex contacts;
* every vertex of j against the closest feature of i (vertex-vertex is only
  kept once: from the first pass, and only when the two vertices are mutually
  closest);
* every edge of i against every edge of j whose closest points lie strictly
  inside both edges and that are not parallel: edge-edge contacts (a
  face-face contact is thus a set of edge-edge and vertex-face points).

Contact identity (for the force history): the two bodies and a sub-key.  A
vertex contact is keyed by its vertex (``k`` for the k-th vertex of i,
``nv_i + k`` for the k-th vertex of j) so its history follows the vertex when
the closest feature of the other body changes (face to edge, say); an
edge-edge contact is keyed by its two edges (``nv_i + nv_j + a * ne_j + b``).
Contacts are produced sorted by (i, j, sub-key); all later steps rely on it.

The normal points from j to i; the contact point is the middle of the overlap
along the normal; the overlap is r_i + r_j - distance.
"""
import math

import numpy as np
from numba import njit

from .geometry import closest_on_segment, segment_segment_interior

KIND_NONE = 0
KIND_VERTEX_VERTEX = 1
KIND_VERTEX_EDGE = 2
KIND_EDGE_EDGE = 3
KIND_VERTEX_FACE = 4
KIND_NAMES = {1: "vertex-vertex", 2: "vertex-edge", 3: "edge-edge", 4: "vertex-face"}

FEATURE_NONE = 0
FEATURE_VERTEX = 1
FEATURE_EDGE = 2
FEATURE_FACE = 3

PARALLEL_TOL = 1.0e-10  # sin^2 of the angle below which two edges count as parallel


@njit(cache=True)
def closest_feature(px, py, pz, b, geo, world_vertices, world_normals):
    """Closest feature of body b's core to the point p.

    Returns (feature_type, feature_index, distance, cx, cy, cz, nx, ny, nz):
    c is the closest point on the core, n the unit direction from c to p.  For
    a point inside a closed core the least-penetrated face is returned with a
    negative distance (a deep overlap that still pushes outwards).
    """
    best = math.inf
    ftype = FEATURE_NONE
    feat = -1
    cx = cy = cz = 0.0
    nx = ny = nz = 0.0
    deepest = -math.inf
    deep_face = -1
    all_behind = True
    for f in range(geo.face_start[b], geo.face_start[b + 1]):
        fnx, fny, fnz = world_normals[f, 0], world_normals[f, 1], world_normals[f, 2]
        v0 = geo.face_vertex[geo.face_offsets[f]]
        d = ((px - world_vertices[v0, 0]) * fnx + (py - world_vertices[v0, 1]) * fny
             + (pz - world_vertices[v0, 2]) * fnz)
        if d < 0.0:
            if d > deepest:
                deepest = d
                deep_face = f
            continue
        all_behind = False
        if d >= best:
            continue
        start = geo.face_offsets[f]
        stop = geo.face_offsets[f + 1]
        inside = True
        for k in range(start, stop):
            a = geo.face_vertex[k]
            c = geo.face_vertex[start + (k - start + 1) % (stop - start)]
            ex = world_vertices[c, 0] - world_vertices[a, 0]
            ey = world_vertices[c, 1] - world_vertices[a, 1]
            ez = world_vertices[c, 2] - world_vertices[a, 2]
            # inward in-plane normal of this polygon edge: n x e
            mx = fny * ez - fnz * ey
            my = fnz * ex - fnx * ez
            mz = fnx * ey - fny * ex
            if ((px - world_vertices[a, 0]) * mx + (py - world_vertices[a, 1]) * my
                    + (pz - world_vertices[a, 2]) * mz) < 0.0:
                inside = False
                break
        if inside:
            best = d
            ftype = FEATURE_FACE
            feat = f
            cx, cy, cz = px - d * fnx, py - d * fny, pz - d * fnz
            nx, ny, nz = fnx, fny, fnz
    if geo.body_closed[b] and all_behind and deep_face >= 0:
        f = deep_face
        fnx, fny, fnz = world_normals[f, 0], world_normals[f, 1], world_normals[f, 2]
        return (FEATURE_FACE, f, deepest, px - deepest * fnx, py - deepest * fny,
                pz - deepest * fnz, fnx, fny, fnz)
    # a face wins ties against its own edges and vertices
    tie = 1.0e-12 * geo.core_radius[b]
    for e in range(geo.edge_start[b], geo.edge_start[b + 1]):
        a = geo.edges[e, 0]
        c = geo.edges[e, 1]
        ax, ay, az = world_vertices[a, 0], world_vertices[a, 1], world_vertices[a, 2]
        bx, by, bz = world_vertices[c, 0], world_vertices[c, 1], world_vertices[c, 2]
        t = closest_on_segment(px, py, pz, ax, ay, az, bx, by, bz)
        if t <= 0.0 or t >= 1.0:
            continue
        qx = ax + t * (bx - ax)
        qy = ay + t * (by - ay)
        qz = az + t * (bz - az)
        dist = math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
        if dist < best - tie and dist > 0.0:
            best = dist
            ftype = FEATURE_EDGE
            feat = e
            cx, cy, cz = qx, qy, qz
            nx, ny, nz = (px - qx) / dist, (py - qy) / dist, (pz - qz) / dist
    for v in range(geo.vert_start[b], geo.vert_start[b + 1]):
        qx, qy, qz = world_vertices[v, 0], world_vertices[v, 1], world_vertices[v, 2]
        dist = math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
        if dist < best - tie and dist > 0.0:
            best = dist
            ftype = FEATURE_VERTEX
            feat = v
            cx, cy, cz = qx, qy, qz
            nx, ny, nz = (px - qx) / dist, (py - qy) / dist, (pz - qz) / dist
    return ftype, feat, best, cx, cy, cz, nx, ny, nz


@njit(cache=True)
def _push(cb, n, i, j, key, kind, fi, fj, px, py, pz, nx, ny, nz, overlap):
    if n >= cb.body_i.shape[0]:
        return n + 1  # counted, not stored: the caller sees the overflow
    cb.body_i[n] = i
    cb.body_j[n] = j
    cb.key[n] = key
    cb.kind[n] = kind
    cb.feature_i[n] = fi
    cb.feature_j[n] = fj
    cb.point[n, 0] = px
    cb.point[n, 1] = py
    cb.point[n, 2] = pz
    cb.normal[n, 0] = nx
    cb.normal[n, 1] = ny
    cb.normal[n, 2] = nz
    cb.overlap[n] = overlap
    return n + 1


@njit(cache=True)
def _vertex_kind(ftype):
    if ftype == FEATURE_FACE:
        return KIND_VERTEX_FACE
    if ftype == FEATURE_EDGE:
        return KIND_VERTEX_EDGE
    return KIND_VERTEX_VERTEX


@njit(cache=True)
def _segment_reaches(b_other, ax, ay, az, bx, by, bz, pos, reach):
    px, py, pz = pos[b_other, 0], pos[b_other, 1], pos[b_other, 2]
    t = closest_on_segment(px, py, pz, ax, ay, az, bx, by, bz)
    qx = ax + t * (bx - ax) - px
    qy = ay + t * (by - ay) - py
    qz = az + t * (bz - az) - pz
    return qx * qx + qy * qy + qz * qz <= reach * reach


@njit(cache=True)
def narrow_phase_pair(i, j, geo, pos, world_vertices, world_normals, cb, n, scratch):
    """Append the contacts between bodies i < j to the buffer cb from index n.

    Returns the new count (which may exceed the capacity: overflow)."""
    ri = geo.radius[i]
    rj = geo.radius[j]
    rsum = ri + rj
    nvi = geo.vert_start[i + 1] - geo.vert_start[i]
    nvj = geo.vert_start[j + 1] - geo.vert_start[j]
    nej = geo.edge_start[j + 1] - geo.edge_start[j]
    reach_j = geo.core_radius[j] + rsum
    reach_i = geo.core_radius[i] + rsum
    # (a) vertices of i against body j
    for k in range(nvi):
        v = geo.vert_start[i] + k
        px, py, pz = world_vertices[v, 0], world_vertices[v, 1], world_vertices[v, 2]
        dx, dy, dz = px - pos[j, 0], py - pos[j, 1], pz - pos[j, 2]
        if dx * dx + dy * dy + dz * dz > reach_j * reach_j:
            continue
        ftype, feat, dist, cx, cy, cz, nx, ny, nz = closest_feature(
            px, py, pz, j, geo, world_vertices, world_normals)
        if ftype == FEATURE_NONE or dist >= rsum:
            continue
        if ftype == FEATURE_VERTEX:
            back = closest_feature(world_vertices[feat, 0], world_vertices[feat, 1],
                                   world_vertices[feat, 2], i, geo, world_vertices, world_normals)
            if back[0] != FEATURE_VERTEX or back[1] != v:
                continue
        qx = 0.5 * ((px - ri * nx) + (cx + rj * nx))
        qy = 0.5 * ((py - ri * ny) + (cy + rj * ny))
        qz = 0.5 * ((pz - ri * nz) + (cz + rj * nz))
        n = _push(cb, n, i, j, k, _vertex_kind(ftype), v, feat, qx, qy, qz, nx, ny, nz, rsum - dist)
    # (b) vertices of j against body i (vertex-vertex already done)
    for k in range(nvj):
        v = geo.vert_start[j] + k
        px, py, pz = world_vertices[v, 0], world_vertices[v, 1], world_vertices[v, 2]
        dx, dy, dz = px - pos[i, 0], py - pos[i, 1], pz - pos[i, 2]
        if dx * dx + dy * dy + dz * dz > reach_i * reach_i:
            continue
        ftype, feat, dist, cx, cy, cz, nx, ny, nz = closest_feature(
            px, py, pz, i, geo, world_vertices, world_normals)
        if ftype == FEATURE_NONE or ftype == FEATURE_VERTEX or dist >= rsum:
            continue
        # n points from i's core to the vertex of j; the contact normal is -n
        qx = 0.5 * ((cx + ri * nx) + (px - rj * nx))
        qy = 0.5 * ((cy + ri * ny) + (py - rj * ny))
        qz = 0.5 * ((cz + ri * nz) + (pz - rj * nz))
        n = _push(cb, n, i, j, nvi + k, _vertex_kind(ftype), feat, v, qx, qy, qz,
                  -nx, -ny, -nz, rsum - dist)
    # (c) edge-edge, strictly interior closest points, non-parallel edges
    n_near_i = 0
    for e in range(geo.edge_start[i], geo.edge_start[i + 1]):
        a = geo.edges[e, 0]
        c = geo.edges[e, 1]
        if _segment_reaches(j, world_vertices[a, 0], world_vertices[a, 1], world_vertices[a, 2],
                            world_vertices[c, 0], world_vertices[c, 1], world_vertices[c, 2],
                            pos, reach_j):
            scratch[n_near_i] = e
            n_near_i += 1
    if n_near_i == 0:
        return n
    n_near_j = 0
    base = scratch.shape[0] // 2
    for e in range(geo.edge_start[j], geo.edge_start[j + 1]):
        a = geo.edges[e, 0]
        c = geo.edges[e, 1]
        if _segment_reaches(i, world_vertices[a, 0], world_vertices[a, 1], world_vertices[a, 2],
                            world_vertices[c, 0], world_vertices[c, 1], world_vertices[c, 2],
                            pos, reach_i):
            scratch[base + n_near_j] = e
            n_near_j += 1
    for ia in range(n_near_i):
        ea = scratch[ia]
        pa = world_vertices[geo.edges[ea, 0]]
        qa = world_vertices[geo.edges[ea, 1]]
        for jb in range(n_near_j):
            eb = scratch[base + jb]
            pb = world_vertices[geo.edges[eb, 0]]
            qb = world_vertices[geo.edges[eb, 1]]
            ok, s, t = segment_segment_interior(pa, qa, pb, qb, PARALLEL_TOL)
            if not ok:
                continue
            ax = pa[0] + s * (qa[0] - pa[0])
            ay = pa[1] + s * (qa[1] - pa[1])
            az = pa[2] + s * (qa[2] - pa[2])
            bx = pb[0] + t * (qb[0] - pb[0])
            by = pb[1] + t * (qb[1] - pb[1])
            bz = pb[2] + t * (qb[2] - pb[2])
            dx, dy, dz = ax - bx, ay - by, az - bz
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            if dist >= rsum or dist <= 0.0:
                continue
            nx, ny, nz = dx / dist, dy / dist, dz / dist
            qx = 0.5 * ((ax - ri * nx) + (bx + rj * nx))
            qy = 0.5 * ((ay - ri * ny) + (by + rj * ny))
            qz = 0.5 * ((az - ri * nz) + (bz + rj * nz))
            la = ea - geo.edge_start[i]
            lb = eb - geo.edge_start[j]
            n = _push(cb, n, i, j, nvi + nvj + la * nej + lb, KIND_EDGE_EDGE, ea, eb,
                      qx, qy, qz, nx, ny, nz, rsum - dist)
    return n


@njit(cache=True)
def center_to_core_distance(b_point, b_core, geo, pos, world_vertices, world_normals):
    """Distance from the centre of body b_point to the core of body b_core (<= 0 inside)."""
    res = closest_feature(pos[b_point, 0], pos[b_point, 1], pos[b_point, 2], b_core, geo,
                          world_vertices, world_normals)
    if res[0] == FEATURE_NONE:
        return math.inf
    return res[2]


@njit(cache=True)
def build_pairs(geo, pos, world_vertices, world_normals, skin, pair_i, pair_j, ref_pos):
    """Verlet list of body pairs that may touch while no body moves more than skin / 2.

    Free-free pairs by bounding spheres, free-fixed pairs by the distance from
    the free body's centre to the fixed core; fixed bodies are never paired.
    Returns the number of pairs (may exceed the capacity: overflow).
    Sorted by (i, j) since i < j is produced in loop order.
    """
    nfree = geo.nfree
    nbody = geo.radius.shape[0]
    count = 0
    cap = pair_i.shape[0]
    for i in range(nfree):
        reach_i = geo.core_radius[i] + geo.radius[i]
        for j in range(i + 1, nbody):
            if j < nfree:
                reach = reach_i + geo.core_radius[j] + geo.radius[j] + skin
                dx = pos[i, 0] - pos[j, 0]
                dy = pos[i, 1] - pos[j, 1]
                dz = pos[i, 2] - pos[j, 2]
                near = dx * dx + dy * dy + dz * dz < reach * reach
            else:
                d = center_to_core_distance(i, j, geo, pos, world_vertices, world_normals)
                near = d < reach_i + geo.radius[j] + skin
            if near:
                if count < cap:
                    pair_i[count] = i
                    pair_j[count] = j
                count += 1
    for b in range(nfree):
        ref_pos[b, 0] = pos[b, 0]
        ref_pos[b, 1] = pos[b, 1]
        ref_pos[b, 2] = pos[b, 2]
    return count


@njit(cache=True)
def pairs_outdated(nfree, pos, ref_pos, skin):
    """True when some free body moved more than skin / 2 since the last build."""
    limit = 0.25 * skin * skin
    for b in range(nfree):
        dx = pos[b, 0] - ref_pos[b, 0]
        dy = pos[b, 1] - ref_pos[b, 1]
        dz = pos[b, 2] - ref_pos[b, 2]
        if dx * dx + dy * dy + dz * dz > limit:
            return True
    return False

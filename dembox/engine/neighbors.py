"""Verlet lists: which bodies, and which of their features, may touch soon.

Rebuilt only when some body has moved (translation plus the sweep of its
vertices by rotation) more than half the skin since the last build, so every
feature pair that can come within contact before the next rebuild is listed:
no contact is ever found late.

* Body pairs.  Free bodies are hashed into cubic cells of side
  2 * (largest reach) + skin (reach = core circumradius + radius); each body
  looks only at the 27 cells around it.  Fixed bodies (supports) are not put
  in cells, however large: each free body is tested against each support by
  the distance from its centre to the support's core.  Fixed bodies are never
  paired with each other.  A scene with a single free body builds no cells.
* Contact groups.  For each body pair: every vertex of either body that comes
  within r_i + r_j + skin of the other core makes a group listing the features
  of the other body within that distance; every pair of edges within that
  distance makes an edge-edge group.  Groups are sorted by (i, j, sub-key), the
  sub-key being the contact identity of detection.py, and inherit the force
  history of the previous list's group with the same identity (a merge).
"""
import math

import numpy as np
from numba import njit, prange

from .detection import (FEATURE_EDGE, FEATURE_FACE, FEATURE_VERTEX, SIDE_EDGE_EDGE,
                        SIDE_VERTEX_OF_I, SIDE_VERTEX_OF_J, closest_feature,
                        segment_segment_distance2)
from .geometry import closest_on_segment

CELL_BITS = 21
CELL_OFFSET = 1 << (CELL_BITS - 1)
CELL_MASK = (1 << CELL_BITS) - 1
PAIR_CHUNK = 16
BODY_CHUNK = 32   # body pairs per parallel task (see loop.py for why chunks)


@njit(cache=True, _nrt=False, inline='always')
def _cell_key(cx, cy, cz):
    return (((cx + CELL_OFFSET) & CELL_MASK) << (2 * CELL_BITS)) | \
        (((cy + CELL_OFFSET) & CELL_MASK) << CELL_BITS) | ((cz + CELL_OFFSET) & CELL_MASK)


@njit(cache=True, _nrt=False, inline='always')
def _lower_bound(sorted_keys, key, lo, hi):
    """The first index in lo:hi whose key is >= key (sorted_keys sorted in lo:hi)."""
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, _nrt=False, inline='always')
def _support_near(i, j, geo, pos, wv, wn, skin, rot, box_c, box_h, use_boxes):
    """Whether free body i may touch support j: the distance from i's centre to j's core
    below core_radius_i + r_i + r_j + skin.  With use_boxes, a centre farther than that
    from j's oriented core box (a lower bound of the distance to the core) is refused
    before the feature-by-feature distance."""
    reach = geo.core_radius[i] + geo.radius[i] + geo.radius[j] + skin
    if use_boxes:
        sj = geo.shape_index[j]
        dx, dy, dz = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2]
        gap2 = 0.0
        for k in range(3):
            local = rot[j, 0, k] * dx + rot[j, 1, k] * dy + rot[j, 2, k] * dz - box_c[sj, k]
            out = abs(local) - box_h[sj, k]
            if out > 0.0:
                gap2 += out * out
        if gap2 >= reach * reach:
            return False
    res = closest_feature(pos[i, 0], pos[i, 1], pos[i, 2], j, geo, wv, wn)
    if res[0] != 0:
        return res[2] < reach
    # the centre projects on no feature (inside a closed support): keep the pair
    return True


@njit(cache=True, _nrt=False, inline='always')
def _boxes_separated(i, j, geo, pos, rot, box_c, box_h, margin):
    """True when the cores of free bodies i and j are certainly more than margin apart:
    the separating-axis test of their oriented core boxes (body-frame bounding boxes of
    the cores, box_c / box_h: centre and half-extents per shape), i's grown by margin
    (which contains every point within margin of it)."""
    si = geo.shape_index[i]
    sj = geo.shape_index[j]
    ea0, ea1, ea2 = box_h[si, 0] + margin, box_h[si, 1] + margin, box_h[si, 2] + margin
    eb0, eb1, eb2 = box_h[sj, 0], box_h[sj, 1], box_h[sj, 2]
    # box centres in the world, their offset in i's frame
    dx = dy = dz = 0.0
    for k in range(3):
        ci = pos[i, k] + rot[i, k, 0] * box_c[si, 0] + rot[i, k, 1] * box_c[si, 1] + rot[i, k, 2] * box_c[si, 2]
        cj = pos[j, k] + rot[j, k, 0] * box_c[sj, 0] + rot[j, k, 1] * box_c[sj, 1] + rot[j, k, 2] * box_c[sj, 2]
        if k == 0:
            dx = cj - ci
        elif k == 1:
            dy = cj - ci
        else:
            dz = cj - ci
    t0 = rot[i, 0, 0] * dx + rot[i, 1, 0] * dy + rot[i, 2, 0] * dz
    t1 = rot[i, 0, 1] * dx + rot[i, 1, 1] * dy + rot[i, 2, 1] * dz
    t2 = rot[i, 0, 2] * dx + rot[i, 1, 2] * dy + rot[i, 2, 2] * dz
    # R = R_i^T R_j: j's axes in i's frame; A = |R| + eps (near-parallel edges)
    eps = 1.0e-9
    r00 = rot[i, 0, 0] * rot[j, 0, 0] + rot[i, 1, 0] * rot[j, 1, 0] + rot[i, 2, 0] * rot[j, 2, 0]
    r01 = rot[i, 0, 0] * rot[j, 0, 1] + rot[i, 1, 0] * rot[j, 1, 1] + rot[i, 2, 0] * rot[j, 2, 1]
    r02 = rot[i, 0, 0] * rot[j, 0, 2] + rot[i, 1, 0] * rot[j, 1, 2] + rot[i, 2, 0] * rot[j, 2, 2]
    r10 = rot[i, 0, 1] * rot[j, 0, 0] + rot[i, 1, 1] * rot[j, 1, 0] + rot[i, 2, 1] * rot[j, 2, 0]
    r11 = rot[i, 0, 1] * rot[j, 0, 1] + rot[i, 1, 1] * rot[j, 1, 1] + rot[i, 2, 1] * rot[j, 2, 1]
    r12 = rot[i, 0, 1] * rot[j, 0, 2] + rot[i, 1, 1] * rot[j, 1, 2] + rot[i, 2, 1] * rot[j, 2, 2]
    r20 = rot[i, 0, 2] * rot[j, 0, 0] + rot[i, 1, 2] * rot[j, 1, 0] + rot[i, 2, 2] * rot[j, 2, 0]
    r21 = rot[i, 0, 2] * rot[j, 0, 1] + rot[i, 1, 2] * rot[j, 1, 1] + rot[i, 2, 2] * rot[j, 2, 1]
    r22 = rot[i, 0, 2] * rot[j, 0, 2] + rot[i, 1, 2] * rot[j, 1, 2] + rot[i, 2, 2] * rot[j, 2, 2]
    a00, a01, a02 = abs(r00) + eps, abs(r01) + eps, abs(r02) + eps
    a10, a11, a12 = abs(r10) + eps, abs(r11) + eps, abs(r12) + eps
    a20, a21, a22 = abs(r20) + eps, abs(r21) + eps, abs(r22) + eps
    # i's face normals
    if abs(t0) > ea0 + eb0 * a00 + eb1 * a01 + eb2 * a02:
        return True
    if abs(t1) > ea1 + eb0 * a10 + eb1 * a11 + eb2 * a12:
        return True
    if abs(t2) > ea2 + eb0 * a20 + eb1 * a21 + eb2 * a22:
        return True
    # j's face normals
    if abs(t0 * r00 + t1 * r10 + t2 * r20) > ea0 * a00 + ea1 * a10 + ea2 * a20 + eb0:
        return True
    if abs(t0 * r01 + t1 * r11 + t2 * r21) > ea0 * a01 + ea1 * a11 + ea2 * a21 + eb1:
        return True
    if abs(t0 * r02 + t1 * r12 + t2 * r22) > ea0 * a02 + ea1 * a12 + ea2 * a22 + eb2:
        return True
    # edge x edge axes
    if abs(t2 * r10 - t1 * r20) > ea1 * a20 + ea2 * a10 + eb1 * a02 + eb2 * a01:
        return True
    if abs(t2 * r11 - t1 * r21) > ea1 * a21 + ea2 * a11 + eb0 * a02 + eb2 * a00:
        return True
    if abs(t2 * r12 - t1 * r22) > ea1 * a22 + ea2 * a12 + eb0 * a01 + eb1 * a00:
        return True
    if abs(t0 * r20 - t2 * r00) > ea0 * a20 + ea2 * a00 + eb1 * a12 + eb2 * a11:
        return True
    if abs(t0 * r21 - t2 * r01) > ea0 * a21 + ea2 * a01 + eb0 * a12 + eb2 * a10:
        return True
    if abs(t0 * r22 - t2 * r02) > ea0 * a22 + ea2 * a02 + eb0 * a11 + eb1 * a10:
        return True
    if abs(t1 * r00 - t0 * r10) > ea0 * a10 + ea1 * a00 + eb1 * a22 + eb2 * a21:
        return True
    if abs(t1 * r01 - t0 * r11) > ea0 * a11 + ea1 * a01 + eb0 * a22 + eb2 * a20:
        return True
    if abs(t1 * r02 - t0 * r12) > ea0 * a12 + ea1 * a02 + eb0 * a21 + eb1 * a20:
        return True
    return False


@njit(cache=True, _nrt=False, inline='always')
def _free_pairs_of(i, geo, pos, rot, box_c, box_h, use_boxes, reach, skin, cells, order, sorted_keys, write,
                   base, pair_i, pair_j):
    """Free partners j > i of body i within reach (27 cells around i; the three cells
    of each (x, y) column have consecutive keys: one search per column): bounding
    spheres closer than r_i + r_j + skin, then (use_boxes) oriented core boxes."""
    nfree = sorted_keys.shape[0]
    n = 0
    for dx in range(-1, 2):
        for dy in range(-1, 2):
            lo = _cell_key(cells[i, 0] + dx, cells[i, 1] + dy, cells[i, 2] - 1)
            hi = _cell_key(cells[i, 0] + dx, cells[i, 1] + dy, cells[i, 2] + 1)
            for dz in range(-1, 2):
                if hi - lo == 2:
                    if dz > -1:
                        break      # the whole column was scanned at dz = -1
                    key = lo
                    last = hi
                else:              # the column wraps around the key space
                    key = _cell_key(cells[i, 0] + dx, cells[i, 1] + dy, cells[i, 2] + dz)
                    last = key
                k = _lower_bound(sorted_keys, key, 0, sorted_keys.shape[0])
                while k < nfree and sorted_keys[k] <= last:
                    j = order[k]
                    k += 1
                    if j <= i:
                        continue
                    r = reach[i] + reach[j] + skin
                    ddx = pos[i, 0] - pos[j, 0]
                    ddy = pos[i, 1] - pos[j, 1]
                    ddz = pos[i, 2] - pos[j, 2]
                    if ddx * ddx + ddy * ddy + ddz * ddz < r * r:
                        if use_boxes and _boxes_separated(i, j, geo, pos, rot, box_c, box_h,
                                                          geo.radius[i] + geo.radius[j] + skin):
                            continue
                        if write:
                            pair_i[base + n] = i
                            pair_j[base + n] = j
                        n += 1
    if write and n > 1:
        # free partners ascending (insertion sort of a short list)
        for a in range(base + 1, base + n):
            v = pair_j[a]
            c = a - 1
            while c >= base and pair_j[c] > v:
                pair_j[c + 1] = pair_j[c]
                c -= 1
            pair_j[c + 1] = v
    return n


@njit(cache=True, _nrt=False)
def _pairs_range(geo, pos, wv, wn, rot, box_c, box_h, use_boxes, skin, active, reach, cells, order,
                 sorted_keys, start, stop, write, offsets, counts, pair_i, pair_j):
    nfree = geo.nfree
    nbody = geo.radius.shape[0]
    for i in range(start, stop):
        base = offsets[i] if write else 0
        n = 0
        if active[i] == 0:          # a free body that left the domain: paired with nothing
            if not write:
                counts[i] = 0
            continue
        if nfree > 1:
            n = _free_pairs_of(i, geo, pos, rot, box_c, box_h, use_boxes, reach, skin, cells, order,
                               sorted_keys, write, base, pair_i, pair_j)
        for j in range(nfree, nbody):
            if active[j] != 0 and _support_near(i, j, geo, pos, wv, wn, skin, rot, box_c, box_h, use_boxes):
                if write:
                    pair_i[base + n] = i
                    pair_j[base + n] = j
                n += 1
        if not write:
            counts[i] = n


@njit(cache=True, parallel=True, _nrt=False)
def _pairs_all(geo, pos, wv, wn, rot, box_c, box_h, use_boxes, skin, active, reach, cells, order, sorted_keys,
               write, offsets, counts, pair_i, pair_j):
    n = geo.nfree
    for k in prange((n + BODY_CHUNK - 1) // BODY_CHUNK):
        _pairs_range(geo, pos, wv, wn, rot, box_c, box_h, use_boxes, skin, active, reach, cells, order,
                     sorted_keys, k * BODY_CHUNK, min(n, (k + 1) * BODY_CHUNK), write, offsets, counts,
                     pair_i, pair_j)


def shape_boxes(geo):
    """Centre and half-extents (body frame) of the bounding box of each shape's core."""
    starts = geo.shape_vert_start
    lo = np.minimum.reduceat(geo.shape_vertices, starts[:-1], axis=0)
    hi = np.maximum.reduceat(geo.shape_vertices, starts[:-1], axis=0)
    return np.ascontiguousarray(0.5 * (lo + hi)), np.ascontiguousarray(0.5 * (hi - lo))


def body_pairs(geo, pos, wv, wn, skin, active, rot=None):
    """Sorted (i, j) pairs, i < j, of bodies that may touch before the next rebuild.

    active[b] = 0 takes body b out of the scene (a support removed by a stage, a free
    body that left the domain: Simulation.mark_left_domain); such free bodies are not
    put in cells.
    With rot (the bodies' rotation matrices), free pairs whose bounding spheres
    are close are also tested with their oriented core boxes, which drops most
    of the false neighbours of elongated bodies."""
    nfree = int(geo.nfree)
    reach = np.ascontiguousarray(geo.core_radius + geo.radius)
    cell = 2.0 * float(np.max(reach[:nfree], initial=0.0)) + skin
    inside = active[:nfree] != 0
    # bodies that left the domain may be far away: no cell (their cell numbers are not used)
    cells = np.floor(np.where(inside[:, None], pos[:nfree], 0.0) / cell).astype(np.int64)
    keys = ((((cells[:, 0] + CELL_OFFSET) & CELL_MASK) << (2 * CELL_BITS))
            | (((cells[:, 1] + CELL_OFFSET) & CELL_MASK) << CELL_BITS)
            | ((cells[:, 2] + CELL_OFFSET) & CELL_MASK))
    if np.all(inside):
        order = np.argsort(keys, kind="stable")
    else:
        kept = np.flatnonzero(inside)
        order = kept[np.argsort(keys[kept], kind="stable")]
    sorted_keys = np.ascontiguousarray(keys[order])
    counts = np.zeros(nfree, np.int64)
    empty = np.empty(0, np.int64)
    use_boxes = rot is not None
    if use_boxes:
        box_c, box_h = shape_boxes(geo)
    else:
        rot, box_c, box_h = np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    _pairs_all(geo, pos, wv, wn, rot, box_c, box_h, use_boxes, skin, active, reach, cells, order, sorted_keys,
               False, empty, counts, empty, empty)
    offsets = np.zeros(nfree + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    pair_i = np.empty(int(offsets[nfree]), np.int64)
    pair_j = np.empty(int(offsets[nfree]), np.int64)
    _pairs_all(geo, pos, wv, wn, rot, box_c, box_h, use_boxes, skin, active, reach, cells, order, sorted_keys,
               True, offsets, counts, pair_i, pair_j)
    return pair_i, pair_j


@njit(cache=True, _nrt=False, inline='always')
def _core_box(b, geo):
    """Body-frame bounding box of body b's core: (lo x, y, z, hi x, y, z)."""
    bv = geo.shape_vertices
    s = geo.shape_index[b]
    v0 = geo.shape_vert_start[s]
    lx, ly, lz = bv[v0, 0], bv[v0, 1], bv[v0, 2]
    hx, hy, hz = lx, ly, lz
    for v in range(v0 + 1, geo.shape_vert_start[s + 1]):
        lx = min(lx, bv[v, 0])
        ly = min(ly, bv[v, 1])
        lz = min(lz, bv[v, 2])
        hx = max(hx, bv[v, 0])
        hy = max(hy, bv[v, 1])
        hz = max(hz, bv[v, 2])
    return lx, ly, lz, hx, hy, hz


@njit(cache=True, _nrt=False, inline='always')
def _to_body(px, py, pz, b, pos, rot):
    """World point p in body b's frame: R_b^T (p - x_b)."""
    dx, dy, dz = px - pos[b, 0], py - pos[b, 1], pz - pos[b, 2]
    return (rot[b, 0, 0] * dx + rot[b, 1, 0] * dy + rot[b, 2, 0] * dz,
            rot[b, 0, 1] * dx + rot[b, 1, 1] * dy + rot[b, 2, 1] * dz,
            rot[b, 0, 2] * dx + rot[b, 1, 2] * dy + rot[b, 2, 2] * dz)


@njit(cache=True, _nrt=False, inline='always')
def _box_gap2(x, y, z, lx, ly, lz, hx, hy, hz):
    """Squared distance from a point to a box (0 inside): a lower bound of the distance
    to any convex core that the box bounds."""
    gx = max(lx - x, 0.0, x - hx)
    gy = max(ly - y, 0.0, y - hy)
    gz = max(lz - z, 0.0, z - hz)
    return gx * gx + gy * gy + gz * gz


@njit(cache=True, _nrt=False, inline='always')
def _boxes_apart(ax, ay, az, cx, cy, cz, lx, ly, lz, hx, hy, hz, reach):
    """True when the bounding box of segment [a, c] is more than reach from the box
    [l, h] on some axis: the segment is then farther than reach from anything in the box."""
    return (min(ax, cx) > hx + reach or max(ax, cx) < lx - reach
            or min(ay, cy) > hy + reach or max(ay, cy) < ly - reach
            or min(az, cz) > hz + reach or max(az, cz) < lz - reach)


@njit(cache=True, _nrt=False, inline='always')
def _vertex_groups(src, dst, k_offset, side, i, j, geo, local, slot, reach, write, g_cap, f_cap,
                   g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    """Groups of the vertices of body src against body dst; returns the new (g, f).

    Works in dst's frame, where its features are fixed (local[slot, k] holds
    src's vertex k there): a vertex farther than reach from dst's core box is
    skipped at once; for the others the faces
    (plane distance and distance outside the polygon), edges and vertices of
    dst within reach are listed, as indices into the shape tables."""
    bv = geo.shape_vertices
    sd = geo.shape_index[dst]
    lx, ly, lz, hx, hy, hz = _core_box(dst, geo)
    reach2 = reach * reach
    for k in range(geo.vert_start[src + 1] - geo.vert_start[src]):
        v = geo.vert_start[src] + k
        px, py, pz = local[slot, k, 0], local[slot, k, 1], local[slot, k, 2]
        if _box_gap2(px, py, pz, lx, ly, lz, hx, hy, hz) >= reach2:
            continue
        f0 = f
        for face in range(geo.shape_face_start[sd], geo.shape_face_start[sd + 1]):
            margin = abs(px * geo.shape_normals[face, 0] + py * geo.shape_normals[face, 1]
                         + pz * geo.shape_normals[face, 2] - geo.shape_face_offset[face])
            if margin >= reach:
                continue
            for e in range(geo.shape_face_poly[face], geo.shape_face_poly[face + 1]):
                out = geo.shape_face_edge_offset[e] - (px * geo.shape_face_edge_normal[e, 0]
                                                       + py * geo.shape_face_edge_normal[e, 1]
                                                       + pz * geo.shape_face_edge_normal[e, 2])
                margin = max(margin, out)
            if margin < reach:
                if write and f < f_cap:
                    f_type[f] = FEATURE_FACE
                    f_index[f] = face
                f += 1
        for e in range(geo.shape_edge_start[sd], geo.shape_edge_start[sd + 1]):
            a = geo.shape_edges[e, 0]
            c = geo.shape_edges[e, 1]
            t = closest_on_segment(px, py, pz, bv[a, 0], bv[a, 1], bv[a, 2], bv[c, 0], bv[c, 1], bv[c, 2])
            qx = bv[a, 0] + t * (bv[c, 0] - bv[a, 0]) - px
            qy = bv[a, 1] + t * (bv[c, 1] - bv[a, 1]) - py
            qz = bv[a, 2] + t * (bv[c, 2] - bv[a, 2]) - pz
            if qx * qx + qy * qy + qz * qz < reach2:
                if write and f < f_cap:
                    f_type[f] = FEATURE_EDGE
                    f_index[f] = e
                f += 1
        for w in range(geo.shape_vert_start[sd], geo.shape_vert_start[sd + 1]):
            qx, qy, qz = bv[w, 0] - px, bv[w, 1] - py, bv[w, 2] - pz
            if qx * qx + qy * qy + qz * qz < reach2:
                if write and f < f_cap:
                    f_type[f] = FEATURE_VERTEX
                    f_index[f] = w
                f += 1
        if f > f0:
            if write and g < g_cap:
                g_i[g] = i
                g_j[g] = j
                g_key[g] = k_offset + k
                g_side[g] = side
                g_vertex[g] = v
                g_other[g] = -1
                g_fs[g] = f0
                g_fe[g] = f
            g += 1
    return g, f


@njit(cache=True, _nrt=False, inline='always')
def _to_local(src, dst, geo, pos, rot, wv, local, slot):
    """Vertices of body src in body dst's frame, into local[slot]."""
    v0 = geo.vert_start[src]
    for v in range(v0, geo.vert_start[src + 1]):
        x, y, z = _to_body(wv[v, 0], wv[v, 1], wv[v, 2], dst, pos, rot)
        local[slot, v - v0, 0] = x
        local[slot, v - v0, 1] = y
        local[slot, v - v0, 2] = z


@njit(cache=True, _nrt=False, inline='always')
def pair_groups(i, j, geo, pos, rot, wv, skin, local, write, g_cap, f_cap, g, f,
                g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    """Count (write=False) or write the contact groups of the pair (i, j); returns the new (g, f).

    local: scratch (2, max vertices per body, 3) for the vertices of each body in
    the other's frame.  Groups are written only below index g_cap, features
    below f_cap (the counts go on: the caller sees the overflow)."""
    reach = geo.radius[i] + geo.radius[j] + skin
    vi0 = geo.vert_start[i]
    vj0 = geo.vert_start[j]
    nvi = geo.vert_start[i + 1] - vi0
    nvj = geo.vert_start[j + 1] - vj0
    nej = geo.edge_start[j + 1] - geo.edge_start[j]
    _to_local(i, j, geo, pos, rot, wv, local, 0)
    _to_local(j, i, geo, pos, rot, wv, local, 1)
    g, f = _vertex_groups(i, j, 0, SIDE_VERTEX_OF_I, i, j, geo, local, 0, reach, write, g_cap, f_cap,
                          g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
    g, f = _vertex_groups(j, i, nvi, SIDE_VERTEX_OF_J, i, j, geo, local, 1, reach, write, g_cap, f_cap,
                          g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
    # Edge-edge groups, in j's frame (where j's edges are fixed): an edge of i is
    # tried only if it comes within reach of j's core box, an edge of j only if it
    # comes within reach of i's core box (a bit mask when j has at most 64 edges)
    # and of the edge of i's bounding box.
    ilx, ily, ilz, ihx, ihy, ihz = _core_box(i, geo)
    jlx, jly, jlz, jhx, jhy, jhz = _core_box(j, geo)
    bv = geo.shape_vertices
    sj0 = geo.shape_vert_start[geo.shape_index[j]] - vj0     # body j's vertex v is shape vertex sj0 + v
    ej0 = geo.edge_start[j]
    use_mask = nej <= 64
    mask = 0
    if use_mask:
        for eb in range(ej0, geo.edge_start[j + 1]):
            u = geo.edges[eb, 0] - vj0
            w = geo.edges[eb, 1] - vj0
            if not _boxes_apart(local[1, u, 0], local[1, u, 1], local[1, u, 2],
                                local[1, w, 0], local[1, w, 1], local[1, w, 2],
                                ilx, ily, ilz, ihx, ihy, ihz, reach):
                mask |= 1 << (eb - ej0)
        if mask == 0:
            return g, f
    reach2 = reach * reach
    for ea in range(geo.edge_start[i], geo.edge_start[i + 1]):
        u = geo.edges[ea, 0] - vi0
        w = geo.edges[ea, 1] - vi0
        ax, ay, az = local[0, u, 0], local[0, u, 1], local[0, u, 2]
        cx, cy, cz = local[0, w, 0], local[0, w, 1], local[0, w, 2]
        if _boxes_apart(ax, ay, az, cx, cy, cz, jlx, jly, jlz, jhx, jhy, jhz, reach):
            continue
        for eb in range(ej0, geo.edge_start[j + 1]):
            if use_mask:
                if (mask >> (eb - ej0)) & 1 == 0:
                    continue
            else:
                u = geo.edges[eb, 0] - vj0
                w = geo.edges[eb, 1] - vj0
                if _boxes_apart(local[1, u, 0], local[1, u, 1], local[1, u, 2],
                                local[1, w, 0], local[1, w, 1], local[1, w, 2],
                                ilx, ily, ilz, ihx, ihy, ihz, reach):
                    continue
            b0 = geo.edges[eb, 0] + sj0
            b1 = geo.edges[eb, 1] + sj0
            b0x, b0y, b0z = bv[b0, 0], bv[b0, 1], bv[b0, 2]
            b1x, b1y, b1z = bv[b1, 0], bv[b1, 1], bv[b1, 2]
            if _boxes_apart(ax, ay, az, cx, cy, cz, min(b0x, b1x), min(b0y, b1y), min(b0z, b1z),
                            max(b0x, b1x), max(b0y, b1y), max(b0z, b1z), reach):
                continue
            if segment_segment_distance2(ax, ay, az, cx, cy, cz, b0x, b0y, b0z, b1x, b1y, b1z) < reach2:
                if write and g < g_cap:
                    g_i[g] = i
                    g_j[g] = j
                    g_key[g] = nvi + nvj + (ea - geo.edge_start[i]) * nej + (eb - ej0)
                    g_side[g] = SIDE_EDGE_EDGE
                    g_vertex[g] = ea
                    g_other[g] = eb
                    g_fs[g] = f
                    g_fe[g] = f
                g += 1
    return g, f


@njit(cache=True, _nrt=False)
def _groups_chunk(geo, pos, rot, wv, skin, pair_i, pair_j, k, local, g_cap_chunk, f_cap_chunk, ng, nf, overflow,
                  g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    """Groups of the pairs of chunk k, written into the chunk's own slice of the scratch
    arrays (g_cap_chunk groups, f_cap_chunk features); overflow[k] = 1 if they do not fit."""
    start = k * PAIR_CHUNK
    stop = min(pair_i.shape[0], start + PAIR_CHUNK)
    g = k * g_cap_chunk
    f = k * f_cap_chunk
    g_end = g + g_cap_chunk
    f_end = f + f_cap_chunk
    for p in range(start, stop):
        g1, f1 = pair_groups(pair_i[p], pair_j[p], geo, pos, rot, wv, skin, local, True, g_end, f_end, g, f,
                             g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
        ng[p] = g1 - g
        nf[p] = f1 - f
        g = g1
        f = f1
    overflow[k] = 1 if (g > g_end or f > f_end) else 0


@njit(cache=True, parallel=True, _nrt=False)
def _groups_to_scratch(geo, pos, rot, wv, skin, pair_i, pair_j, local, g_cap_chunk, f_cap_chunk, ng, nf,
                       overflow, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    for k in prange(overflow.shape[0]):
        _groups_chunk(geo, pos, rot, wv, skin, pair_i, pair_j, k, local[k], g_cap_chunk, f_cap_chunk, ng, nf,
                      overflow, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)


@njit(cache=True, _nrt=False)
def _place_chunk(geo, pos, rot, wv, skin, pair_i, pair_j, k, local, g_cap_chunk, f_cap_chunk, overflow,
                 g_off, f_off, sg, sf, out_g, out_f):
    """Chunk k's groups at their final offsets: copied from the scratch, or, if they
    overflowed it, computed again in place.  sg / out_g: the 8 group fields
    (i, j, key, side, vertex, other, feature start, feature stop) as rows;
    sf / out_f: the 2 feature fields."""
    start = k * PAIR_CHUNK
    stop = min(pair_i.shape[0], start + PAIR_CHUNK)
    big = 1 << 62
    if overflow[k] != 0:
        for p in range(start, stop):
            pair_groups(pair_i[p], pair_j[p], geo, pos, rot, wv, skin, local, True, big, big, g_off[p], f_off[p],
                        out_g[0], out_g[1], out_g[2], out_g[3], out_g[4], out_g[5], out_g[6], out_g[7],
                        out_f[0], out_f[1])
        return
    n_g = g_off[stop] - g_off[start]
    n_f = f_off[stop] - f_off[start]
    src_g = k * g_cap_chunk
    src_f = k * f_cap_chunk
    shift = f_off[start] - src_f
    for q in range(n_g):
        for r in range(6):
            out_g[r, g_off[start] + q] = sg[r, src_g + q]
        out_g[6, g_off[start] + q] = sg[6, src_g + q] + shift
        out_g[7, g_off[start] + q] = sg[7, src_g + q] + shift
    for q in range(n_f):
        out_f[0, f_off[start] + q] = sf[0, src_f + q]
        out_f[1, f_off[start] + q] = sf[1, src_f + q]


@njit(cache=True, parallel=True, _nrt=False)
def _place_groups(geo, pos, rot, wv, skin, pair_i, pair_j, local, g_cap_chunk, f_cap_chunk, overflow,
                  g_off, f_off, sg, sf, out_g, out_f):
    for k in prange(overflow.shape[0]):
        _place_chunk(geo, pos, rot, wv, skin, pair_i, pair_j, k, local[k], g_cap_chunk, f_cap_chunk, overflow,
                     g_off, f_off, sg, sf, out_g, out_f)


class GroupWorkspace:
    """Scratch arrays of build_groups kept between rebuilds, and the per-pair capacity
    of the scratch, adapted to the last rebuild (more only costs memory; too little
    only makes the overflowing chunks be computed twice)."""

    def __init__(self):
        self.groups_per_pair = 8
        self.features_per_pair = 16
        self.sg = np.empty((8, 0), np.int64)
        self.sf = np.empty((2, 0), np.int64)

    def scratch(self, n_chunks):
        g_cap = PAIR_CHUNK * self.groups_per_pair
        f_cap = PAIR_CHUNK * self.features_per_pair
        if self.sg.shape[1] < n_chunks * g_cap:
            self.sg = np.empty((8, int(1.25 * n_chunks * g_cap) + g_cap), np.int64)
        if self.sf.shape[1] < n_chunks * f_cap:
            self.sf = np.empty((2, int(1.25 * n_chunks * f_cap) + f_cap), np.int64)
        return g_cap, f_cap, self.sg, self.sf

    def adapt(self, n_pairs, n_groups, n_features):
        if n_pairs > 0:
            self.groups_per_pair = max(4, int(math.ceil(1.5 * n_groups / n_pairs)) + 2)
            self.features_per_pair = max(8, int(math.ceil(1.5 * n_features / n_pairs)) + 4)


def build_groups(geo, pos, rot, wv, skin, pair_i, pair_j, workspace=None):
    """All contact groups of the listed body pairs, sorted by (i, j, key).

    One pass over the pairs writes each chunk's groups into its own slice of a
    scratch; a second pass copies them to their final offsets (or computes
    again the rare chunks that did not fit).  The kernels run without
    reference counting (they allocate nothing)."""
    ws = workspace if workspace is not None else GroupWorkspace()
    npairs = pair_i.shape[0]
    n_chunks = (npairs + PAIR_CHUNK - 1) // PAIR_CHUNK
    max_nv = int(np.max(np.diff(geo.vert_start))) if geo.vert_start.shape[0] > 1 else 1
    local = np.empty((n_chunks, 2, max_nv, 3))
    ng = np.zeros(npairs, np.int64)
    nf = np.zeros(npairs, np.int64)
    overflow = np.zeros(n_chunks, np.int64)
    g_cap, f_cap, sg, sf = ws.scratch(n_chunks)
    _groups_to_scratch(geo, pos, rot, wv, skin, pair_i, pair_j, local, g_cap, f_cap, ng, nf, overflow,
                       sg[0], sg[1], sg[2], sg[3], sg[4], sg[5], sg[6], sg[7], sf[0], sf[1])
    g_off = np.zeros(npairs + 1, np.int64)
    f_off = np.zeros(npairs + 1, np.int64)
    np.cumsum(ng, out=g_off[1:])
    np.cumsum(nf, out=f_off[1:])
    G = int(g_off[npairs])
    F = int(f_off[npairs])
    out_g = np.empty((8, G), np.int64)
    out_f = np.empty((2, F), np.int64)
    _place_groups(geo, pos, rot, wv, skin, pair_i, pair_j, local, g_cap, f_cap, overflow, g_off, f_off,
                  sg, sf, out_g, out_f)
    ws.adapt(npairs, G, F)
    return (out_g[0], out_g[1], out_g[2], out_g[3], out_g[4], out_g[5], out_g[6], out_g[7],
            out_f[0], out_f[1])


@njit(cache=True)
def pair_blocks(nbody, g_i, g_j, gap_ref, kind):
    """The groups' (body_i, body_j) blocks (model.Pairs) as arrays: (start, body_i, body_j,
    gap_ref, touching, body_start, body_pairs).  The groups must be sorted by (i, j, key);
    body_pairs lists each body's blocks in increasing order, so that a body's groups read
    block after block come in increasing group order (the fixed summation order)."""
    G = g_i.shape[0]
    n = 0
    for g in range(G):
        if g == 0 or g_i[g] != g_i[g - 1] or g_j[g] != g_j[g - 1]:
            n += 1
    start = np.empty(n + 1, np.int64)
    body_i = np.empty(n, np.int64)
    body_j = np.empty(n, np.int64)
    p = -1
    for g in range(G):
        if g == 0 or g_i[g] != g_i[g - 1] or g_j[g] != g_j[g - 1]:
            p += 1
            start[p] = g
            body_i[p] = g_i[g]
            body_j[p] = g_j[g]
    start[n] = G
    block_gap = np.empty(n)
    touching = np.zeros(n, np.int64)
    counts = np.zeros(nbody + 1, np.int64)
    for p in range(n):
        low = math.inf
        for g in range(start[p], start[p + 1]):
            low = min(low, gap_ref[g])
            if kind[g] != 0:
                touching[p] += 1
        block_gap[p] = low
        counts[body_i[p] + 1] += 1
        counts[body_j[p] + 1] += 1
    for b in range(nbody):
        counts[b + 1] += counts[b]
    fill = counts[:-1].copy()
    lists = np.empty(counts[nbody], np.int64)
    for p in range(n):
        lists[fill[body_i[p]]] = p
        fill[body_i[p]] += 1
        lists[fill[body_j[p]]] = p
        fill[body_j[p]] += 1
    return start, body_i, body_j, block_gap, touching, counts, lists


@njit(cache=True, _nrt=False)
def _less(ai, aj, ak, bi, bj, bk):
    if ai != bi:
        return ai < bi
    if aj != bj:
        return aj < bj
    return ak < bk


@njit(cache=True, _nrt=False, inline='always')
def odometer_limit(travel):
    """A pair odometer reading (m) padded for the rounding of its sums: a gap bound
    above it proves the group apart (loop._apart_limit)."""
    return travel * (1.0 + 1.0e-12) + 1.0e-15


@njit(cache=True, _nrt=False, inline='always')
def _feature_rank(ftype, findex):
    """The order of a group's listed features (_vertex_groups: faces, edges, vertices,
    each by increasing shape-table index)."""
    rank = 0 if ftype == FEATURE_FACE else (1 if ftype == FEATURE_EDGE else 2)
    return rank * (1 << 40) + findex


@njit(cache=True, _nrt=False, inline='always')
def _features_within(new_feats, n_start, n_stop, old_feats, o_start, o_stop):
    """Whether every feature of a new group's list is in the old group's list (both in
    _feature_rank order): the old gap bound then holds for the new list too (the
    distance to fewer features can only be larger)."""
    q = o_start
    for f in range(n_start, n_stop):
        r = _feature_rank(new_feats.ftype[f], new_feats.findex[f])
        while q < o_stop and _feature_rank(old_feats.ftype[q], old_feats.findex[q]) < r:
            q += 1
        if q == o_stop or _feature_rank(old_feats.ftype[q], old_feats.findex[q]) != r:
            return False
        q += 1
    return True


#: new groups per chunk of the history transfer (a chunk starts at a body's first group)
TRANSFER_CHUNK = 32768


@njit(cache=True, _nrt=False)
def _transfer_chunk(k, n_chunks, chunk, nbody, old, n_old, new, old_feats, new_feats, old_block_start,
                    old_block_travel, new_hot, retired):
    """Chunk k of transfer_history: the new groups of bodies [b0, b1) (b0 the body of
    the chunk's first nominal group, its groups from the body's first on) and the old
    groups of the same bodies."""
    n_new = new.body_i.shape[0]
    c0 = 0
    b0 = 0
    if k > 0:
        b0 = new.body_i[min(k * chunk, n_new - 1)]
        c0 = _lower_bound(new.body_i, b0, 0, n_new)
    b1 = nbody
    c1 = n_new
    if k + 1 < n_chunks:
        b1 = new.body_i[min((k + 1) * chunk, n_new - 1)]
        c1 = _lower_bound(new.body_i, b1, 0, n_new)
    if b1 <= b0:
        return                          # (one body's groups span the chunk: the chunk of b0 has them)
    p = _lower_bound(old.body_i, b0, 0, n_old)
    p_end = _lower_bound(old.body_i, b1, p, n_old)
    # the old block of p
    lo, hi = 0, max(0, old_block_start.shape[0] - 2)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if old_block_start[mid] <= p:
            lo = mid
        else:
            hi = mid - 1
    block = lo
    for c in range(c0, c1):
        while p < p_end and _less(old.body_i[p], old.body_j[p], old.key[p],
                                  new.body_i[c], new.body_j[c], new.key[c]):
            retired[p] = 1
            p += 1
        new_hot[c] = 0
        new.gap_ref[c] = -math.inf
        if (p < p_end and old.body_i[p] == new.body_i[c] and old.body_j[p] == new.body_j[c]
                and old.key[p] == new.key[c]):
            retired[p] = 0
            if old.kind[p] != 0 or old.gap_ref[p] == -math.inf:
                new_hot[c] = 1
            if old.gap_ref[p] > -math.inf:
                while old_block_start[block + 1] <= p:
                    block += 1
                margin = old.gap_ref[p] - odometer_limit(old_block_travel[block])
                if margin > 0.0 and (new.side[c] == SIDE_EDGE_EDGE or _features_within(
                        new_feats, new.feat_start[c], new.feat_stop[c],
                        old_feats, old.feat_start[p], old.feat_stop[p])):
                    new.gap_ref[c] = margin
            new.kind[c] = old.kind[p]
            new.fn[c] = old.fn[p]
            new.overlap[c] = old.overlap[p]
            new.diss_normal[c] = old.diss_normal[p]
            new.diss_friction[c] = old.diss_friction[p]
            new.added_handover[c] = old.added_handover[p]
            for d in range(3):
                new.ft[c, d] = old.ft[p, d]
                new.point[c, d] = old.point[p, d]
                new.normal[c, d] = old.normal[p, d]
                new.force[c, d] = old.force[p, d]
            p += 1
        else:
            new.kind[c] = 0
            new.fn[c] = 0.0
            new.overlap[c] = 0.0
            new.diss_normal[c] = 0.0
            new.diss_friction[c] = 0.0
            new.added_handover[c] = 0.0
            for d in range(3):
                new.ft[c, d] = 0.0
                new.point[c, d] = 0.0
                new.normal[c, d] = 0.0
                new.force[c, d] = 0.0
    while p < p_end:
        retired[p] = 1
        p += 1


@njit(cache=True, parallel=True, _nrt=False)
def transfer_history(old, n_old, new, law, geo, energy, old_feats, new_feats, old_block_start,
                     old_block_travel, new_hot, retired, parallel, chunk=TRANSFER_CHUNK):
    """Copy the force history of groups kept across a rebuild (same (i, j, key)), and
    their gap bounds (loop._apart_limit) where these still hold; every history field of
    the other new groups is set to no history (new may come from np.empty but for its
    identity fields: body_i, body_j, key, side, vertex, other, feat_start, feat_stop).

    Both lists are sorted by (i, j, key).  The cumulative dissipation and added
    energy of the groups that disappear move to the global accumulators (loop.E_*;
    elastic energy a dropped group still held, if any, counts as dissipated).

    Gap bounds: an apart group kept, with gap_ref proven against its pair block's
    odometer P (old_block_start, old_block_travel: the old model.Pairs), had at the
    rebuild at least the margin gap_ref - P left; the new pair odometers restart
    from 0, so that margin (less the rounding pad of the limit) is its new gap_ref.
    It holds for an edge-edge group (the same two edges) and for a vertex group
    whose new feature list is within the old one; the other groups get -inf (not
    known: evaluated at the next step).

    new_hot[c] is set to 1 for the kept groups that were evaluated at the last step
    and not found apart (touching, or within reach: gap_ref -inf with skipping on; the
    groups that the next steps will evaluate too), 0 for the others (Simulation, "hot
    groups": where a group is kept changes the work, never the results).

    In parallel, over chunks of about `chunk` new groups that start at a body's first
    group (each merges with the old groups of the same bodies); the groups dropped are marked
    in retired (scratch, one entry per old group) and then booked one by one in order
    (the same sums, bit for bit, as a serial merge, whatever the threads).

    Returns how many of the dropped groups were touching with an overlap beyond
    r_i + r_j: deep contacts whose features left the lists (a touching contact of
    overlap below r_i + r_j always keeps its group; a support taken out of the scene
    drops its contacts too)."""
    n_new = new.body_i.shape[0]
    n_chunks = max(1, (n_new + chunk - 1) // chunk)
    if parallel:
        for k in prange(n_chunks):
            _transfer_chunk(k, n_chunks, chunk, geo.radius.shape[0], old, n_old, new, old_feats, new_feats,
                            old_block_start, old_block_travel, new_hot, retired)
    else:
        for k in range(n_chunks):
            _transfer_chunk(k, n_chunks, chunk, geo.radius.shape[0], old, n_old, new, old_feats, new_feats,
                            old_block_start, old_block_travel, new_hot, retired)
    lost = 0
    for p in range(n_old):
        if retired[p] != 0:
            lost += _retire(old, p, law, geo, energy)
    return lost


@njit(cache=True, _nrt=False)
def _retire(old, p, law, geo, energy):
    support = old.body_j[p] >= geo.nfree
    dn = old.diss_normal[p]
    dt = old.diss_friction[p]
    deep = 0
    if old.kind[p] != 0:
        if old.overlap[p] > geo.radius[old.body_i[p]] + geo.radius[old.body_j[p]]:
            deep = 1
        mi = geo.material[old.body_i[p]]
        mj = geo.material[old.body_j[p]]
        dn += 0.5 * law.en2[mi, mj] * law.kn[mi, mj] * old.overlap[p] ** 2
        kt = law.kt[mi, mj]
        if kt > 0.0:
            dt += (old.ft[p, 0] ** 2 + old.ft[p, 1] ** 2 + old.ft[p, 2] ** 2) / (2.0 * kt)
    if support:
        energy[1] += dn
        energy[3] += dt
        energy[5] += old.added_handover[p]
    else:
        energy[0] += dn
        energy[2] += dt
        energy[4] += old.added_handover[p]
    return deep

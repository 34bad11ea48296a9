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
PAIR_CHUNK = 16   # body pairs per parallel task (see loop.py for why chunks)


@njit(cache=True, _nrt=False, inline='always')
def _cell_key(cx, cy, cz):
    return (((cx + CELL_OFFSET) & CELL_MASK) << (2 * CELL_BITS)) | \
        (((cy + CELL_OFFSET) & CELL_MASK) << CELL_BITS) | ((cz + CELL_OFFSET) & CELL_MASK)


@njit(cache=True, _nrt=False, inline='always')
def _lower_bound(sorted_keys, key):
    lo = 0
    hi = sorted_keys.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, _nrt=False, inline='always')
def _support_near(i, j, geo, pos, wv, wn, skin):
    res = closest_feature(pos[i, 0], pos[i, 1], pos[i, 2], j, geo, wv, wn)
    reach = geo.core_radius[i] + geo.radius[i] + geo.radius[j] + skin
    if res[0] != 0:
        return res[2] < reach
    # the centre projects on no feature (inside a closed support): keep the pair
    return True


@njit(cache=True, parallel=True)
def body_pairs(geo, pos, wv, wn, skin, active):
    """Sorted (i, j) pairs, i < j, of bodies that may touch before the next rebuild.

    active[b] = 0 takes body b out of the scene (a support removed by a stage)."""
    nfree = geo.nfree
    nbody = geo.radius.shape[0]
    reach = geo.core_radius + geo.radius
    max_reach = 0.0
    for b in range(nfree):
        max_reach = max(max_reach, reach[b])
    cell = 2.0 * max_reach + skin
    keys = np.empty(nfree, np.int64)
    cells = np.empty((nfree, 3), np.int64)
    for b in prange(nfree):
        for k in range(3):
            cells[b, k] = int(math.floor(pos[b, k] / cell))
        keys[b] = _cell_key(cells[b, 0], cells[b, 1], cells[b, 2])
    order = np.argsort(keys, kind="mergesort")
    sorted_keys = keys[order]
    counts = np.zeros(nfree, np.int64)
    use_cells = nfree > 1
    for pass_ in range(2):
        if pass_ == 1:
            offsets = np.zeros(nfree + 1, np.int64)
            for b in range(nfree):
                offsets[b + 1] = offsets[b] + counts[b]
            pair_i = np.empty(offsets[nfree], np.int64)
            pair_j = np.empty(offsets[nfree], np.int64)
        else:
            offsets = np.zeros(1, np.int64)
            pair_i = np.empty(0, np.int64)
            pair_j = np.empty(0, np.int64)
        for i in prange(nfree):
            n = 0
            base = offsets[i] if pass_ == 1 else 0
            if use_cells:
                for dx in range(-1, 2):
                    for dy in range(-1, 2):
                        for dz in range(-1, 2):
                            key = _cell_key(cells[i, 0] + dx, cells[i, 1] + dy, cells[i, 2] + dz)
                            k = _lower_bound(sorted_keys, key)
                            while k < nfree and sorted_keys[k] == key:
                                j = order[k]
                                k += 1
                                if j <= i:
                                    continue
                                r = reach[i] + reach[j] + skin
                                ddx = pos[i, 0] - pos[j, 0]
                                ddy = pos[i, 1] - pos[j, 1]
                                ddz = pos[i, 2] - pos[j, 2]
                                if ddx * ddx + ddy * ddy + ddz * ddz < r * r:
                                    if pass_ == 1:
                                        pair_i[base + n] = i
                                        pair_j[base + n] = j
                                    n += 1
            if pass_ == 1 and n > 1:
                # free partners ascending (insertion sort of a short list)
                for a in range(base + 1, base + n):
                    v = pair_j[a]
                    c = a - 1
                    while c >= base and pair_j[c] > v:
                        pair_j[c + 1] = pair_j[c]
                        c -= 1
                    pair_j[c + 1] = v
            for j in range(nfree, nbody):
                if active[j] != 0 and _support_near(i, j, geo, pos, wv, wn, skin):
                    if pass_ == 1:
                        pair_i[base + n] = i
                        pair_j[base + n] = j
                    n += 1
            if pass_ == 0:
                counts[i] = n
    return pair_i, pair_j


@njit(cache=True, _nrt=False, inline='always')
def _core_box(b, geo):
    """Body-frame bounding box of body b's core: (lo x, y, z, hi x, y, z)."""
    bv = geo.body_vertices
    v0 = geo.vert_start[b]
    lx, ly, lz = bv[v0, 0], bv[v0, 1], bv[v0, 2]
    hx, hy, hz = lx, ly, lz
    for v in range(v0 + 1, geo.vert_start[b + 1]):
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
def _edge_in(e, dst, geo, wv, pos, rot):
    """End points of edge e (of any body) in body dst's frame."""
    a = geo.edges[e, 0]
    c = geo.edges[e, 1]
    ax, ay, az = _to_body(wv[a, 0], wv[a, 1], wv[a, 2], dst, pos, rot)
    cx, cy, cz = _to_body(wv[c, 0], wv[c, 1], wv[c, 2], dst, pos, rot)
    return ax, ay, az, cx, cy, cz


@njit(cache=True, _nrt=False, inline='always')
def _boxes_apart(ax, ay, az, cx, cy, cz, lx, ly, lz, hx, hy, hz, reach):
    """True when the bounding box of segment [a, c] is more than reach from the box
    [l, h] on some axis: the segment is then farther than reach from anything in the box."""
    return (min(ax, cx) > hx + reach or max(ax, cx) < lx - reach
            or min(ay, cy) > hy + reach or max(ay, cy) < ly - reach
            or min(az, cz) > hz + reach or max(az, cz) < lz - reach)


@njit(cache=True, _nrt=False, inline='always')
def _vertex_groups(src, dst, k_offset, side, i, j, geo, pos, rot, wv, reach, write,
                   g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    """Groups of the vertices of body src against body dst; returns the new (g, f).

    Works in dst's frame, where its features are fixed: a vertex farther than
    reach from dst's core box is skipped at once; for the others the faces
    (plane distance and distance outside the polygon), edges and vertices of
    dst within reach are listed."""
    bv = geo.body_vertices
    lx, ly, lz, hx, hy, hz = _core_box(dst, geo)
    reach2 = reach * reach
    for k in range(geo.vert_start[src + 1] - geo.vert_start[src]):
        v = geo.vert_start[src] + k
        px, py, pz = _to_body(wv[v, 0], wv[v, 1], wv[v, 2], dst, pos, rot)
        if _box_gap2(px, py, pz, lx, ly, lz, hx, hy, hz) >= reach2:
            continue
        f0 = f
        for face in range(geo.face_start[dst], geo.face_start[dst + 1]):
            margin = abs(px * geo.body_normals[face, 0] + py * geo.body_normals[face, 1]
                         + pz * geo.body_normals[face, 2] - geo.face_offset[face])
            if margin >= reach:
                continue
            for e in range(geo.face_offsets[face], geo.face_offsets[face + 1]):
                out = geo.face_edge_offset[e] - (px * geo.face_edge_normal[e, 0] + py * geo.face_edge_normal[e, 1]
                                                 + pz * geo.face_edge_normal[e, 2])
                margin = max(margin, out)
            if margin < reach:
                if write:
                    f_type[f] = FEATURE_FACE
                    f_index[f] = face
                f += 1
        for e in range(geo.edge_start[dst], geo.edge_start[dst + 1]):
            a = geo.edges[e, 0]
            c = geo.edges[e, 1]
            t = closest_on_segment(px, py, pz, bv[a, 0], bv[a, 1], bv[a, 2], bv[c, 0], bv[c, 1], bv[c, 2])
            qx = bv[a, 0] + t * (bv[c, 0] - bv[a, 0]) - px
            qy = bv[a, 1] + t * (bv[c, 1] - bv[a, 1]) - py
            qz = bv[a, 2] + t * (bv[c, 2] - bv[a, 2]) - pz
            if qx * qx + qy * qy + qz * qz < reach2:
                if write:
                    f_type[f] = FEATURE_EDGE
                    f_index[f] = e
                f += 1
        for w in range(geo.vert_start[dst], geo.vert_start[dst + 1]):
            qx, qy, qz = bv[w, 0] - px, bv[w, 1] - py, bv[w, 2] - pz
            if qx * qx + qy * qy + qz * qz < reach2:
                if write:
                    f_type[f] = FEATURE_VERTEX
                    f_index[f] = w
                f += 1
        if f > f0:
            if write:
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
def pair_groups(i, j, geo, pos, rot, wv, skin, write, g, f,
                g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    """Count (write=False) or write the contact groups of the pair (i, j); returns the new (g, f)."""
    reach = geo.radius[i] + geo.radius[j] + skin
    nvi = geo.vert_start[i + 1] - geo.vert_start[i]
    nvj = geo.vert_start[j + 1] - geo.vert_start[j]
    nej = geo.edge_start[j + 1] - geo.edge_start[j]
    g, f = _vertex_groups(i, j, 0, SIDE_VERTEX_OF_I, i, j, geo, pos, rot, wv, reach, write,
                          g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
    g, f = _vertex_groups(j, i, nvi, SIDE_VERTEX_OF_J, i, j, geo, pos, rot, wv, reach, write,
                          g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
    # Edge-edge groups, in j's frame (where j's edges are fixed): an edge of i is
    # tried only if it comes within reach of j's core box, an edge of j only if it
    # comes within reach of i's core box (a bit mask when j has at most 64 edges)
    # and of the edge of i's bounding box.
    ilx, ily, ilz, ihx, ihy, ihz = _core_box(i, geo)
    jlx, jly, jlz, jhx, jhy, jhz = _core_box(j, geo)
    bv = geo.body_vertices
    ej0 = geo.edge_start[j]
    use_mask = nej <= 64
    mask = 0
    if use_mask:
        for eb in range(ej0, geo.edge_start[j + 1]):
            bax, bay, baz, bcx, bcy, bcz = _edge_in(eb, i, geo, wv, pos, rot)
            if not _boxes_apart(bax, bay, baz, bcx, bcy, bcz, ilx, ily, ilz, ihx, ihy, ihz, reach):
                mask |= 1 << (eb - ej0)
        if mask == 0:
            return g, f
    reach2 = reach * reach
    for ea in range(geo.edge_start[i], geo.edge_start[i + 1]):
        ax, ay, az, cx, cy, cz = _edge_in(ea, j, geo, wv, pos, rot)
        if _boxes_apart(ax, ay, az, cx, cy, cz, jlx, jly, jlz, jhx, jhy, jhz, reach):
            continue
        for eb in range(ej0, geo.edge_start[j + 1]):
            if use_mask:
                if (mask >> (eb - ej0)) & 1 == 0:
                    continue
            else:
                bax, bay, baz, bcx, bcy, bcz = _edge_in(eb, i, geo, wv, pos, rot)
                if _boxes_apart(bax, bay, baz, bcx, bcy, bcz, ilx, ily, ilz, ihx, ihy, ihz, reach):
                    continue
            b0 = geo.edges[eb, 0]
            b1 = geo.edges[eb, 1]
            b0x, b0y, b0z = bv[b0, 0], bv[b0, 1], bv[b0, 2]
            b1x, b1y, b1z = bv[b1, 0], bv[b1, 1], bv[b1, 2]
            if _boxes_apart(ax, ay, az, cx, cy, cz, min(b0x, b1x), min(b0y, b1y), min(b0z, b1z),
                            max(b0x, b1x), max(b0y, b1y), max(b0z, b1z), reach):
                continue
            if segment_segment_distance2(ax, ay, az, cx, cy, cz, b0x, b0y, b0z, b1x, b1y, b1z) < reach2:
                if write:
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
def _groups_range(geo, pos, rot, wv, skin, pair_i, pair_j, start, stop, write, g_off, f_off, ng, nf,
                  g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    for p in range(start, stop):
        g0 = g_off[p] if write else 0
        f0 = f_off[p] if write else 0
        g, f = pair_groups(pair_i[p], pair_j[p], geo, pos, rot, wv, skin, write, g0, f0,
                           g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
        if not write:
            ng[p] = g
            nf[p] = f


@njit(cache=True, parallel=True, _nrt=False)
def _pair_groups_all(geo, pos, rot, wv, skin, pair_i, pair_j, write, g_off, f_off, ng, nf,
                     g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    n = pair_i.shape[0]
    for k in prange((n + PAIR_CHUNK - 1) // PAIR_CHUNK):
        _groups_range(geo, pos, rot, wv, skin, pair_i, pair_j, k * PAIR_CHUNK, min(n, (k + 1) * PAIR_CHUNK),
                      write, g_off, f_off, ng, nf,
                      g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)


def build_groups(geo, pos, rot, wv, skin, pair_i, pair_j):
    """All contact groups of the listed body pairs, sorted by (i, j, key).

    Two passes over the pairs (count, then write at the counted offsets); the
    kernels run without reference counting (they allocate nothing)."""
    npairs = pair_i.shape[0]
    ng = np.zeros(npairs, np.int64)
    nf = np.zeros(npairs, np.int64)
    dummy = np.empty(0, np.int64)
    _pair_groups_all(geo, pos, rot, wv, skin, pair_i, pair_j, False, dummy, dummy, ng, nf,
                     dummy, dummy, dummy, dummy, dummy, dummy, dummy, dummy, dummy, dummy)
    g_off = np.zeros(npairs + 1, np.int64)
    f_off = np.zeros(npairs + 1, np.int64)
    np.cumsum(ng, out=g_off[1:])
    np.cumsum(nf, out=f_off[1:])
    G = int(g_off[npairs])
    F = int(f_off[npairs])
    g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe = (np.empty(G, np.int64) for _ in range(8))
    f_type = np.empty(F, np.int64)
    f_index = np.empty(F, np.int64)
    _pair_groups_all(geo, pos, rot, wv, skin, pair_i, pair_j, True, g_off, f_off, ng, nf,
                     g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
    return g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index


@njit(cache=True)
def body_group_lists(nbody, g_i, g_j):
    """CSR of the groups touching each body, in increasing group order (fixed summation order)."""
    G = g_i.shape[0]
    counts = np.zeros(nbody + 1, np.int64)
    for g in range(G):
        counts[g_i[g] + 1] += 1
        counts[g_j[g] + 1] += 1
    for b in range(nbody):
        counts[b + 1] += counts[b]
    fill = counts[:-1].copy()
    lists = np.empty(counts[nbody], np.int64)
    for g in range(G):
        lists[fill[g_i[g]]] = g
        fill[g_i[g]] += 1
        lists[fill[g_j[g]]] = g
        fill[g_j[g]] += 1
    return counts, lists


@njit(cache=True, _nrt=False)
def _less(ai, aj, ak, bi, bj, bk):
    if ai != bi:
        return ai < bi
    if aj != bj:
        return aj < bj
    return ak < bk


@njit(cache=True, _nrt=False)
def transfer_history(old, n_old, new, law, geo, energy):
    """Copy the force history of groups kept across a rebuild (same (i, j, key)).

    Both lists are sorted by (i, j, key).  The cumulative dissipation of the
    groups that disappear moves to the global accumulators (elastic energy a
    dropped group still held, if any, counts as dissipated)."""
    p = 0
    n_new = new.body_i.shape[0]
    for c in range(n_new):
        while p < n_old and _less(old.body_i[p], old.body_j[p], old.key[p],
                                  new.body_i[c], new.body_j[c], new.key[c]):
            _retire(old, p, law, geo, energy)
            p += 1
        if (p < n_old and old.body_i[p] == new.body_i[c] and old.body_j[p] == new.body_j[c]
                and old.key[p] == new.key[c]):
            new.kind[c] = old.kind[p]
            new.fn[c] = old.fn[p]
            new.overlap[c] = old.overlap[p]
            new.diss_normal[c] = old.diss_normal[p]
            new.diss_friction[c] = old.diss_friction[p]
            for k in range(3):
                new.ft[c, k] = old.ft[p, k]
                new.point[c, k] = old.point[p, k]
                new.normal[c, k] = old.normal[p, k]
                new.force[c, k] = old.force[p, k]
            p += 1
    while p < n_old:
        _retire(old, p, law, geo, energy)
        p += 1


@njit(cache=True, _nrt=False)
def _retire(old, p, law, geo, energy):
    support = old.body_j[p] >= geo.nfree
    dn = old.diss_normal[p]
    dt = old.diss_friction[p]
    if old.kind[p] != 0:
        mi = geo.material[old.body_i[p]]
        mj = geo.material[old.body_j[p]]
        dn += 0.5 * law.en2[mi, mj] * law.kn[mi, mj] * old.overlap[p] ** 2
        kt = law.kt[mi, mj]
        if kt > 0.0:
            dt += (old.ft[p, 0] ** 2 + old.ft[p, 1] ** 2 + old.ft[p, 2] ** 2) / (2.0 * kt)
    if support:
        energy[1] += dn
        energy[3] += dt
    else:
        energy[0] += dn
        energy[2] += dt

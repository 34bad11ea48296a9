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
                        point_face_margin, point_segment_distance, segment_segment_distance)
from .geometry import closest_on_segment

CELL_BITS = 21
CELL_OFFSET = 1 << (CELL_BITS - 1)
CELL_MASK = (1 << CELL_BITS) - 1


@njit(cache=True)
def _cell_key(cx, cy, cz):
    return (((cx + CELL_OFFSET) & CELL_MASK) << (2 * CELL_BITS)) | \
        (((cy + CELL_OFFSET) & CELL_MASK) << CELL_BITS) | ((cz + CELL_OFFSET) & CELL_MASK)


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _segment_reaches(b_other, a, c, wv, pos, reach):
    px, py, pz = pos[b_other, 0], pos[b_other, 1], pos[b_other, 2]
    ax, ay, az = wv[a, 0], wv[a, 1], wv[a, 2]
    bx, by, bz = wv[c, 0], wv[c, 1], wv[c, 2]
    t = closest_on_segment(px, py, pz, ax, ay, az, bx, by, bz)
    qx = ax + t * (bx - ax) - px
    qy = ay + t * (by - ay) - py
    qz = az + t * (bz - az) - pz
    return qx * qx + qy * qy + qz * qz <= reach * reach


@njit(cache=True)
def _vertex_groups(src, dst, k_offset, side, i, j, geo, pos, wv, wn, reach, write,
                   g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    """Groups of the vertices of body src against body dst; returns the new (g, f)."""
    far = geo.core_radius[dst] + reach
    for k in range(geo.vert_start[src + 1] - geo.vert_start[src]):
        v = geo.vert_start[src] + k
        px, py, pz = wv[v, 0], wv[v, 1], wv[v, 2]
        dx, dy, dz = px - pos[dst, 0], py - pos[dst, 1], pz - pos[dst, 2]
        if dx * dx + dy * dy + dz * dz > far * far:
            continue
        f0 = f
        for face in range(geo.face_start[dst], geo.face_start[dst + 1]):
            if point_face_margin(px, py, pz, face, geo, wv, wn) < reach:
                if write:
                    f_type[f] = FEATURE_FACE
                    f_index[f] = face
                f += 1
        for e in range(geo.edge_start[dst], geo.edge_start[dst + 1]):
            if point_segment_distance(px, py, pz, geo.edges[e, 0], geo.edges[e, 1], wv) < reach:
                if write:
                    f_type[f] = FEATURE_EDGE
                    f_index[f] = e
                f += 1
        for w in range(geo.vert_start[dst], geo.vert_start[dst + 1]):
            qx, qy, qz = wv[w, 0] - px, wv[w, 1] - py, wv[w, 2] - pz
            if qx * qx + qy * qy + qz * qz < reach * reach:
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


@njit(cache=True)
def pair_groups(i, j, geo, pos, wv, wn, skin, write, g, f,
                g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index):
    """Count (write=False) or write the contact groups of the pair (i, j); returns the new (g, f)."""
    reach = geo.radius[i] + geo.radius[j] + skin
    nvi = geo.vert_start[i + 1] - geo.vert_start[i]
    nvj = geo.vert_start[j + 1] - geo.vert_start[j]
    nej = geo.edge_start[j + 1] - geo.edge_start[j]
    g, f = _vertex_groups(i, j, 0, SIDE_VERTEX_OF_I, i, j, geo, pos, wv, wn, reach, write,
                          g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
    g, f = _vertex_groups(j, i, nvi, SIDE_VERTEX_OF_J, i, j, geo, pos, wv, wn, reach, write,
                          g, f, g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe, f_type, f_index)
    far_j = geo.core_radius[j] + reach
    far_i = geo.core_radius[i] + reach
    for ea in range(geo.edge_start[i], geo.edge_start[i + 1]):
        a0 = geo.edges[ea, 0]
        a1 = geo.edges[ea, 1]
        if not _segment_reaches(j, a0, a1, wv, pos, far_j):
            continue
        for eb in range(geo.edge_start[j], geo.edge_start[j + 1]):
            b0 = geo.edges[eb, 0]
            b1 = geo.edges[eb, 1]
            if not _segment_reaches(i, b0, b1, wv, pos, far_i):
                continue
            if segment_segment_distance(wv[a0], wv[a1], wv[b0], wv[b1]) < reach:
                if write:
                    g_i[g] = i
                    g_j[g] = j
                    g_key[g] = nvi + nvj + (ea - geo.edge_start[i]) * nej + (eb - geo.edge_start[j])
                    g_side[g] = SIDE_EDGE_EDGE
                    g_vertex[g] = ea
                    g_other[g] = eb
                    g_fs[g] = f
                    g_fe[g] = f
                g += 1
    return g, f


@njit(cache=True, parallel=True)
def build_groups(geo, pos, wv, wn, skin, pair_i, pair_j):
    """All contact groups of the listed body pairs, sorted by (i, j, key)."""
    npairs = pair_i.shape[0]
    ng = np.zeros(npairs, np.int64)
    nf = np.zeros(npairs, np.int64)
    dummy_i = np.empty(0, np.int64)
    for p in prange(npairs):
        g, f = pair_groups(pair_i[p], pair_j[p], geo, pos, wv, wn, skin, False, 0, 0,
                           dummy_i, dummy_i, dummy_i, dummy_i, dummy_i, dummy_i, dummy_i, dummy_i,
                           dummy_i, dummy_i)
        ng[p] = g
        nf[p] = f
    g_off = np.zeros(npairs + 1, np.int64)
    f_off = np.zeros(npairs + 1, np.int64)
    for p in range(npairs):
        g_off[p + 1] = g_off[p] + ng[p]
        f_off[p + 1] = f_off[p] + nf[p]
    G = g_off[npairs]
    F = f_off[npairs]
    g_i = np.empty(G, np.int64)
    g_j = np.empty(G, np.int64)
    g_key = np.empty(G, np.int64)
    g_side = np.empty(G, np.int64)
    g_vertex = np.empty(G, np.int64)
    g_other = np.empty(G, np.int64)
    g_fs = np.empty(G, np.int64)
    g_fe = np.empty(G, np.int64)
    f_type = np.empty(F, np.int64)
    f_index = np.empty(F, np.int64)
    for p in prange(npairs):
        pair_groups(pair_i[p], pair_j[p], geo, pos, wv, wn, skin, True, g_off[p], f_off[p],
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


@njit(cache=True)
def _less(ai, aj, ak, bi, bj, bk):
    if ai != bi:
        return ai < bi
    if aj != bj:
        return aj < bj
    return ak < bk


@njit(cache=True)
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


@njit(cache=True)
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

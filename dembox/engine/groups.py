"""Contact groups: which features of a pair of bodies may touch before the next rebuild.

For each body pair of the broad phase (broad_phase.py): every vertex of either body
that comes within r_i + r_j + skin of the other core makes a group listing the features
of the other body within that distance (skin: the pair's, (s_i + s_j) / 2 for two free
bodies, s_i against a support, from the per-body skins of the broad phase); every pair
of edges within that distance makes an edge-edge group.  Groups are sorted by (i, j, sub-key), the sub-key being the
contact identity of detection.py; their force history is carried over from the
previous list by history.py.  pair_blocks derives the groups' pair blocks (model.Pairs).
"""
import math

import numpy as np
from numba import njit, prange

from ..model import Features
from .arrays import write_group
from .broad_phase import body_skins
from .detection import SIDE_EDGE_EDGE, SIDE_VERTEX_OF_I, SIDE_VERTEX_OF_J, segment_distance2
from .listing import box_gap2, boxes_apart, core_box, list_shape_features, to_local
from .records import GroupLists
from .surface import surface_pair_groups, surfaces_of

PAIR_CHUNK = 16
#: the group fields of the scratch and output rows (records.GroupLists order), and the
#: feature fields (model.Features order)
GROUP_ROWS = 8
FEATURE_ROWS = 2


@njit(cache=True, _nrt=False, inline='always')
def _vertex_groups(src, dst, k_offset, side, i, j, geo, local, reach, write, g_cap, f_cap, g, f, out_g, out_f):
    """Groups of the vertices of body src against body dst; returns the new (g, f).

    Works in dst's frame, where its features are fixed (local[k] holds src's vertex k
    there): a vertex farther than reach from dst's core box is
    skipped at once; for the others the faces
    (plane distance and distance outside the polygon), edges and vertices of
    dst within reach are listed, as indices into the shape tables."""
    sd = geo.shape_index[dst]
    lx, ly, lz, hx, hy, hz = core_box(dst, geo)
    reach2 = reach * reach
    for k in range(geo.vert_start[src + 1] - geo.vert_start[src]):
        v = geo.vert_start[src] + k
        px, py, pz = local[k, 0], local[k, 1], local[k, 2]
        if box_gap2(px, py, pz, lx, ly, lz, hx, hy, hz) >= reach2:
            continue
        f0 = f
        f = list_shape_features(px, py, pz, sd, geo, reach, write, f_cap, f, out_f)
        if f > f0:
            if write and g < g_cap:
                write_group(out_g, g, i, j, k_offset + k, side, v, -1, f0, f)
            g += 1
    return g, f


@njit(cache=True, _nrt=False)
def pair_groups(i, j, geo, st, skin, local, write, g_cap, f_cap, g, f, out_g, out_f):
    """Count (write=False) or write the contact groups of the pair (i, j); returns the new (g, f).

    local: scratch (2, max vertices per body, 3) for the vertices of each body in
    the other's frame.  Groups are written into the rows of out_g (GROUP_ROWS) only below
    index g_cap, features into those of out_f (FEATURE_ROWS) below f_cap (the counts go
    on: the caller sees the overflow).  Not inlined: its two callers share one compiled
    copy (the call costs little beside the work of a pair)."""
    pos, rot, wv = st.pos, st.rot, st.world_vertices
    reach = geo.radius[i] + geo.radius[j] + skin
    vi0 = geo.vert_start[i]
    vj0 = geo.vert_start[j]
    nvi = geo.vert_start[i + 1] - vi0
    nvj = geo.vert_start[j + 1] - vj0
    nej = geo.edge_start[j + 1] - geo.edge_start[j]
    to_local(i, j, geo, pos, rot, wv, local, 0)
    to_local(j, i, geo, pos, rot, wv, local, 1)
    # the vertices of i against j, then those of j against i (one inlined copy)
    for slot in range(2):
        src, dst, k_offset, side = (i, j, 0, SIDE_VERTEX_OF_I) if slot == 0 else (j, i, nvi, SIDE_VERTEX_OF_J)
        g, f = _vertex_groups(src, dst, k_offset, side, i, j, geo, local[slot], reach, write, g_cap, f_cap, g, f,
                              out_g, out_f)
    # Edge-edge groups, in j's frame (where j's edges are fixed): an edge of i is
    # tried only if it comes within reach of j's core box, an edge of j only if it
    # comes within reach of i's core box (a bit mask when j has at most 64 edges)
    # and of the edge of i's bounding box.
    ilx, ily, ilz, ihx, ihy, ihz = core_box(i, geo)
    jlx, jly, jlz, jhx, jhy, jhz = core_box(j, geo)
    bv = geo.shape_vertices
    sj0 = geo.shape_vert_start[geo.shape_index[j]] - vj0     # body j's vertex v is shape vertex sj0 + v
    ej0 = geo.edge_start[j]
    use_mask = nej <= 64
    mask = 0
    if use_mask:
        for eb in range(ej0, geo.edge_start[j + 1]):
            u = geo.edges[eb, 0] - vj0
            w = geo.edges[eb, 1] - vj0
            if not boxes_apart(local[1, u, 0], local[1, u, 1], local[1, u, 2],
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
        if boxes_apart(ax, ay, az, cx, cy, cz, jlx, jly, jlz, jhx, jhy, jhz, reach):
            continue
        for eb in range(ej0, geo.edge_start[j + 1]):
            if use_mask:
                if (mask >> (eb - ej0)) & 1 == 0:
                    continue
            else:
                u = geo.edges[eb, 0] - vj0
                w = geo.edges[eb, 1] - vj0
                if boxes_apart(local[1, u, 0], local[1, u, 1], local[1, u, 2],
                                local[1, w, 0], local[1, w, 1], local[1, w, 2],
                                ilx, ily, ilz, ihx, ihy, ihz, reach):
                    continue
            b0 = geo.edges[eb, 0] + sj0
            b1 = geo.edges[eb, 1] + sj0
            b0x, b0y, b0z = bv[b0, 0], bv[b0, 1], bv[b0, 2]
            b1x, b1y, b1z = bv[b1, 0], bv[b1, 1], bv[b1, 2]
            if boxes_apart(ax, ay, az, cx, cy, cz, min(b0x, b1x), min(b0y, b1y), min(b0z, b1z),
                            max(b0x, b1x), max(b0y, b1y), max(b0z, b1z), reach):
                continue
            if segment_distance2(ax, ay, az, cx, cy, cz, b0x, b0y, b0z, b1x, b1y, b1z) < reach2:
                if write and g < g_cap:
                    write_group(out_g, g, i, j, nvi + nvj + (ea - geo.edge_start[i]) * nej + (eb - ej0),
                                 SIDE_EDGE_EDGE, ea, eb, f, f)
                g += 1
    return g, f


@njit(cache=True, _nrt=False)
def _groups_of_pair(i, j, geo, st, skin, local, write, g_cap, f_cap, g, f, out_g, out_f, surf):
    """pair_groups, or surface.surface_pair_groups when j is a terrain surface; surf:
    surface.surfaces_of; skin: per body (the pair's: (s_i + s_j) / 2, s_i for a support)."""
    margin = skin[i] if j >= geo.nfree else 0.5 * (skin[i] + skin[j])
    if surf is None:
        return pair_groups(i, j, geo, st, margin, local, write, g_cap, f_cap, g, f, out_g, out_f)
    if geo.body_mesh[j] >= 0:
        return surface_pair_groups(i, j, geo, st, margin, local, write, g_cap, f_cap, g, f, out_g, out_f)
    return pair_groups(i, j, geo, st, margin, local, write, g_cap, f_cap, g, f, out_g, out_f)


@njit(cache=True, _nrt=False)
def _groups_chunk(geo, st, skin, pair_i, pair_j, k, local, g_cap_chunk, f_cap_chunk, counts, overflow, sg, sf,
                  surf):
    """Groups of the pairs of chunk k, written into the chunk's own slice of the scratch
    sg / sf (g_cap_chunk groups, f_cap_chunk features); counts[0, p], counts[1, p]: the
    groups and features of pair p; overflow[k] = 1 if they do not fit."""
    start = k * PAIR_CHUNK
    stop = min(pair_i.shape[0], start + PAIR_CHUNK)
    g = k * g_cap_chunk
    f = k * f_cap_chunk
    g_end = g + g_cap_chunk
    f_end = f + f_cap_chunk
    for p in range(start, stop):
        g1, f1 = _groups_of_pair(pair_i[p], pair_j[p], geo, st, skin, local, True, g_end, f_end, g, f, sg, sf, surf)
        counts[0, p] = g1 - g
        counts[1, p] = f1 - f
        g = g1
        f = f1
    overflow[k] = 1 if (g > g_end or f > f_end) else 0


@njit(cache=True, _nrt=False)
def _place_chunk(geo, st, skin, pair_i, pair_j, k, local, g_cap_chunk, f_cap_chunk, overflow, g_off, f_off, sg, sf,
                 out_g, out_f, surf):
    """Chunk k's groups at their final offsets: copied from the scratch, or, if they
    overflowed it, computed again in place.  sg / out_g: the GROUP_ROWS group fields as
    rows; sf / out_f: the FEATURE_ROWS feature fields."""
    start = k * PAIR_CHUNK
    stop = min(pair_i.shape[0], start + PAIR_CHUNK)
    if overflow[k] != 0:
        # (the caps: the output's sizes, which the counts fit; not constants, which Numba
        # would compile pair_groups again for)
        for p in range(start, stop):
            _groups_of_pair(pair_i[p], pair_j[p], geo, st, skin, local, True, out_g.shape[1], out_f.shape[1],
                            g_off[p], f_off[p], out_g, out_f, surf)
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
def _groups_to_scratch(geo, st, skin, pair_i, pair_j, local, g_cap_chunk, f_cap_chunk, counts, overflow, sg, sf,
                       surf):
    for k in prange(overflow.shape[0]):
        _groups_chunk(geo, st, skin, pair_i, pair_j, np.int64(k), local[k], g_cap_chunk, f_cap_chunk, counts, overflow,
                      sg, sf, surf)


@njit(cache=True, parallel=True, _nrt=False)
def _place_groups(geo, st, skin, pair_i, pair_j, local, g_cap_chunk, f_cap_chunk, overflow, g_off, f_off, sg, sf,
                  out_g, out_f, surf):
    for k in prange(overflow.shape[0]):
        _place_chunk(geo, st, skin, pair_i, pair_j, np.int64(k), local[k], g_cap_chunk, f_cap_chunk, overflow, g_off,
                     f_off, sg, sf, out_g, out_f, surf)


class GroupWorkspace:
    """Scratch arrays of build_groups kept between rebuilds, and the per-pair capacity
    of the scratch, adapted to the last rebuild (more only costs memory; too little
    only makes the overflowing chunks be computed twice)."""

    def __init__(self):
        self.groups_per_pair = 8
        self.features_per_pair = 16
        self.sg = np.empty((GROUP_ROWS, 0), np.int64)
        self.sf = np.empty((FEATURE_ROWS, 0), np.int64)

    def scratch(self, n_chunks):
        g_cap = PAIR_CHUNK * self.groups_per_pair
        f_cap = PAIR_CHUNK * self.features_per_pair
        if self.sg.shape[1] < n_chunks * g_cap:
            self.sg = np.empty((GROUP_ROWS, int(1.25 * n_chunks * g_cap) + g_cap), np.int64)
        if self.sf.shape[1] < n_chunks * f_cap:
            self.sf = np.empty((FEATURE_ROWS, int(1.25 * n_chunks * f_cap) + f_cap), np.int64)
        return g_cap, f_cap, self.sg, self.sf

    def adapt(self, n_pairs, n_groups, n_features):
        if n_pairs > 0:
            self.groups_per_pair = max(4, int(math.ceil(1.5 * n_groups / n_pairs)) + 2)
            self.features_per_pair = max(8, int(math.ceil(1.5 * n_features / n_pairs)) + 4)


def build_groups(geo, st, skin, pair_i, pair_j, workspace=None, parallel=True) -> GroupLists:
    """All contact groups of the listed body pairs, sorted by (i, j, key), at the
    positions of st (model.State: pos, rot, world_vertices).

    One pass over the pairs writes each chunk's groups into its own slice of a
    scratch; a second pass copies them to their final offsets (or computes
    again the rare chunks that did not fit).  The kernels run without
    reference counting (they allocate nothing); parallel: in threads (False: the serial
    kernels, the same groups).  skin: m, one number or one per body
    (broad_phase.body_skins)."""
    skin = body_skins(geo, skin)
    ws = workspace if workspace is not None else GroupWorkspace()
    npairs = pair_i.shape[0]
    n_chunks = (npairs + PAIR_CHUNK - 1) // PAIR_CHUNK
    # (a terrain surface's vertices are never put in local: the largest convex body's count)
    nv_body = np.diff(geo.vert_start)
    surf = surfaces_of(geo)
    max_nv = max(1, int(np.max(nv_body[geo.body_mesh < 0], initial=1)))
    local = np.empty((n_chunks, 2, max_nv, 3))
    counts = np.zeros((2, npairs), np.int64)
    overflow = np.zeros(n_chunks, np.int64)
    g_cap, f_cap, sg, sf = ws.scratch(n_chunks)
    # in threads, or (a serial scene: a few chunks) the chunks in turn from here, with no
    # kernel of its own to compile
    if parallel:
        _groups_to_scratch(geo, st, skin, pair_i, pair_j, local, g_cap, f_cap, counts, overflow, sg, sf, surf)
    else:
        for k in range(n_chunks):
            _groups_chunk(geo, st, skin, pair_i, pair_j, k, local[k], g_cap, f_cap, counts, overflow, sg, sf, surf)
    g_off = np.zeros(npairs + 1, np.int64)
    f_off = np.zeros(npairs + 1, np.int64)
    np.cumsum(counts[0], out=g_off[1:])
    np.cumsum(counts[1], out=f_off[1:])
    G = int(g_off[npairs])
    F = int(f_off[npairs])
    out_g = np.empty((GROUP_ROWS, G), np.int64)
    out_f = np.empty((FEATURE_ROWS, F), np.int64)
    if parallel:
        _place_groups(geo, st, skin, pair_i, pair_j, local, g_cap, f_cap, overflow, g_off, f_off, sg, sf, out_g, out_f,
                      surf)
    else:
        for k in range(n_chunks):
            _place_chunk(geo, st, skin, pair_i, pair_j, k, local[k], g_cap, f_cap, overflow, g_off, f_off, sg, sf,
                         out_g, out_f, surf)
    ws.adapt(npairs, G, F)
    return GroupLists(*out_g, features=Features(ftype=out_f[0], findex=out_f[1]))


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

"""The broad phase: which bodies may touch before the next rebuild.

Each free body b has its own skin s_b (Simulation.body_skin: the configured skin, more
for a fast body), and the lists are rebuilt only when some body has moved (translation
plus the sweep of its vertices by rotation) more than half its skin since the last
build.  A pair of free bodies is listed within (s_i + s_j) / 2 of touching, a body and
a support within s_i, so every pair that can come within contact before the next
rebuild is listed: no contact is ever found late.

Free bodies are hashed into cubic cells of side 2 * (largest reach) + (largest skin)
(reach = core circumradius + radius); each body looks only at the 27 cells around it.
Fixed bodies (supports) are not put in cells, however large: each free body is tested
against each support by the distance from its centre to the support's core.  Fixed
bodies are never paired with each other.  A scene with a single free body, or whose free
bodies cannot touch each other ([[interactions]] collide = false), builds no cells.  The
contact groups of the pairs found are groups.py's.
"""
from collections import namedtuple

import numpy as np
from numba import njit, prange

from .arrays import lower_bound
from .detection import closest_feature
from .surface import surface_near, surfaces_of

#: the bodies' world poses: pos (nb, 3), world_vertices, world_normals, rot (nb, 3, 3)
Poses = namedtuple("Poses", ["pos", "world_vertices", "world_normals", "rot"])
#: oriented core boxes per shape (body frame): use (False: not tested), centre, half (nshape, 3)
CoreBoxes = namedtuple("CoreBoxes", ["use", "centre", "half"])
#: the cell grid of the free bodies: reach (nb,) m, cells (nf, 3), order (the bodies by cell
#: key), sorted_keys
CellGrid = namedtuple("CellGrid", ["reach", "cells", "order", "sorted_keys"])
#: the pairs, counted (write False: counts per body) or written at offsets into pair_i, pair_j
PairOutput = namedtuple("PairOutput", ["write", "offsets", "counts", "pair_i", "pair_j"])
#: which bodies may touch at all ([[interactions]] collide = false: touch_tables): collide
#: (nmat, nmat) int8 by material, support (nmat, nbody) int8 whether a body of material m
#: touches support j (its own material or one of its triangles'), free_free whether any two
#: free bodies of the scene can touch
Touch = namedtuple("Touch", ["collide", "support", "free_free"])

CELL_BITS = 21
CELL_OFFSET = 1 << (CELL_BITS - 1)
CELL_MASK = (1 << CELL_BITS) - 1
BODY_CHUNK = 32   # bodies per parallel task (see loop.py for why chunks)


@njit(cache=True, _nrt=False, inline='always')
def _cell_key(cx, cy, cz):
    return (((cx + CELL_OFFSET) & CELL_MASK) << (2 * CELL_BITS)) | \
        (((cy + CELL_OFFSET) & CELL_MASK) << CELL_BITS) | ((cz + CELL_OFFSET) & CELL_MASK)


@njit(cache=True, _nrt=False, inline='always')
def _support_near(i, j, geo, poses, boxes, skin):
    """Whether free body i may touch support j: the distance from i's centre to j's core
    below core_radius_i + r_i + r_j + skin.  With use_boxes, a centre farther than that
    from j's oriented core box (a lower bound of the distance to the core) is refused
    before the feature-by-feature distance."""
    pos, wv, wn, rot = poses
    use_boxes, box_c, box_h = boxes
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


@njit(cache=True, _nrt=False)
def _support_touches(i, j, geo, poses, boxes, skin, surf):
    """_support_near, or for a terrain surface j (surf: surface.surfaces_of)
    surface.surface_near of i's centre (a surface's frame is the world's: mesh_body)."""
    if surf is None or geo.body_mesh[j] < 0:
        return _support_near(i, j, geo, poses, boxes, skin)
    pos = poses.pos
    reach = geo.core_radius[i] + geo.radius[i] + geo.radius[j] + skin
    return surface_near(pos[i, 0], pos[i, 1], pos[i, 2], j, geo, reach)


@njit(cache=True, _nrt=False, inline='always')
def _boxes_separated(i, j, geo, poses, boxes, margin):
    """True when the cores of free bodies i and j are certainly more than margin apart:
    the separating-axis test of their oriented core boxes (body-frame bounding boxes of
    the cores, box_c / box_h: centre and half-extents per shape), i's grown by margin
    (which contains every point within margin of it)."""
    pos, rot = poses.pos, poses.rot
    box_c, box_h = boxes.centre, boxes.half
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
def _free_pairs_of(i, geo, poses, boxes, grid, touch, skin, out, base):
    """Free partners j > i of body i within reach (27 cells around i; the three cells
    of each (x, y) column have consecutive keys: one search per column) whose materials
    collide (touch): bounding spheres closer than r_i + r_j + (s_i + s_j) / 2 (skin: per
    body), then (use_boxes) oriented core boxes."""
    pos = poses.pos
    use_boxes = boxes.use
    reach, cells, order, sorted_keys = grid
    write, pair_i, pair_j = out.write, out.pair_i, out.pair_j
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
                k = lower_bound(sorted_keys, key, 0, sorted_keys.shape[0])
                while k < nfree and sorted_keys[k] <= last:
                    j = order[k]
                    k += 1
                    if j <= i or touch.collide[geo.material[i], geo.material[j]] == 0:
                        continue
                    margin = 0.5 * (skin[i] + skin[j])
                    r = reach[i] + reach[j] + margin
                    ddx = pos[i, 0] - pos[j, 0]
                    ddy = pos[i, 1] - pos[j, 1]
                    ddz = pos[i, 2] - pos[j, 2]
                    if ddx * ddx + ddy * ddy + ddz * ddz < r * r:
                        if use_boxes and _boxes_separated(i, j, geo, poses, boxes,
                                                          geo.radius[i] + geo.radius[j] + margin):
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
def _pairs_range(geo, poses, boxes, grid, touch, skin, active, out, start, stop, surf):
    """Count (out.write False: into out.counts) or write (at out.offsets) the pairs of the
    free bodies start..stop-1 (only those that can touch: touch)."""
    nfree = geo.nfree
    nbody = geo.radius.shape[0]
    for i in range(start, stop):
        base = out.offsets[i] if out.write else 0
        n = 0
        if active[i] == 0:          # a free body that left the domain: paired with nothing
            if not out.write:
                out.counts[i] = 0
            continue
        if nfree > 1 and touch.free_free:
            n = _free_pairs_of(i, geo, poses, boxes, grid, touch, skin, out, base)
        for j in range(nfree, nbody):
            if (active[j] != 0 and touch.support[geo.material[i], j] != 0
                    and _support_touches(i, j, geo, poses, boxes, skin[i], surf)):
                if out.write:
                    out.pair_i[base + n] = i
                    out.pair_j[base + n] = j
                n += 1
        if not out.write:
            out.counts[i] = n


@njit(cache=True, parallel=True, _nrt=False)
def _pairs_parallel(geo, poses, boxes, grid, touch, skin, active, out, surf):
    """Count or write (out.write) the pairs of every free body, in chunks of BODY_CHUNK
    bodies, in threads."""
    n = geo.nfree
    for k in prange((n + BODY_CHUNK - 1) // BODY_CHUNK):
        start = np.int64(k) * BODY_CHUNK
        _pairs_range(geo, poses, boxes, grid, touch, skin, active, out, start, min(n, start + BODY_CHUNK), surf)


def _pairs_all(geo, poses, boxes, grid, touch, skin, active, out, parallel, surf):
    """The pairs of every free body: in threads, or (a serial scene: a few chunks) the
    chunks in turn from here, with no kernel of its own to compile."""
    if parallel:
        _pairs_parallel(geo, poses, boxes, grid, touch, skin, active, out, surf)
        return
    n = int(geo.nfree)
    for start in range(0, n, BODY_CHUNK):
        _pairs_range(geo, poses, boxes, grid, touch, skin, active, out, start, min(n, start + BODY_CHUNK), surf)


def touch_tables(geo, collide=None) -> Touch:
    """Which bodies may touch (Touch) from the law's collide table (nmat, nmat; None: every
    pair of materials).  A support touches a material when its own material or one of its
    terrain triangles' does (the scenario refuses a terrain whose materials a block would
    touch only in part: schema._check_terrain_collide)."""
    mats = np.asarray(geo.material, np.int64)
    nfree = int(geo.nfree)
    nbody = mats.shape[0]
    nmat = int(mats.max(initial=-1)) + 1
    fm = np.asarray(geo.shape_face_material, np.int64)
    nmat = max(nmat, int(fm.max(initial=-1)) + 1)
    if collide is None:
        collide = np.ones((nmat, nmat), np.int8)
    collide = np.ascontiguousarray(collide, np.int8)
    support = np.zeros((collide.shape[0], nbody), np.int8)
    for j in range(nfree, nbody):
        support[:, j] = collide[:, mats[j]]
        if geo.body_mesh[j] >= 0:
            s = int(geo.shape_index[j])
            tri = fm[geo.shape_face_start[s]:geo.shape_face_start[s + 1]]
            for m in np.unique(tri[tri >= 0]):
                support[:, j] |= collide[:, m]
    free = np.unique(mats[:nfree])
    free_free = bool(nfree > 1 and np.any(collide[np.ix_(free, free)] != 0))
    return Touch(collide, support, free_free)


def shape_boxes(geo):
    """Centre and half-extents (body frame) of the bounding box of each shape's core."""
    starts = geo.shape_vert_start
    lo = np.minimum.reduceat(geo.shape_vertices, starts[:-1], axis=0)
    hi = np.maximum.reduceat(geo.shape_vertices, starts[:-1], axis=0)
    return np.ascontiguousarray(0.5 * (lo + hi)), np.ascontiguousarray(0.5 * (hi - lo))


def body_skins(geo, skin) -> np.ndarray:
    """The skin of every body (nbody,) m: `skin` itself when it is such an array, else
    the number for all."""
    nbody = geo.radius.shape[0]
    if np.ndim(skin) == 0:
        return np.full(nbody, float(skin))
    out = np.ascontiguousarray(skin, float)
    if out.shape != (nbody,):
        raise ValueError(f"one skin per body expected ({nbody}), got shape {out.shape}")
    return out


def body_pairs(geo, pos, wv, wn, skin, active, rot=None, parallel=True, boxes=None, touch=None):
    """Sorted (i, j) pairs, i < j, of bodies that may touch before the next rebuild.

    skin: m, one number, or one per body (body_skins; a support's is not used).

    active[b] = 0 takes body b out of the scene (a support removed by a stage, a free
    body that left the domain: Simulation.mark_left_domain); such free bodies are not
    put in cells.
    With rot (the bodies' rotation matrices), free pairs whose bounding spheres
    are close are also tested with their oriented core boxes, which drops most
    of the false neighbours of elongated bodies.  parallel: in threads (False: the serial
    kernel, the same pairs).  boxes: shape_boxes(geo), when the caller keeps it (it
    scans every vertex of every shape, a terrain's too).  touch: touch_tables(geo,
    law.collide), which pairs may touch at all (None: every pair)."""
    if touch is None:
        touch = touch_tables(geo)
    nfree = int(geo.nfree)
    skin = body_skins(geo, skin)
    reach = np.ascontiguousarray(geo.core_radius + geo.radius)
    cell = 2.0 * float(np.max(reach[:nfree], initial=0.0)) + float(np.max(skin[:nfree], initial=0.0))
    if nfree > 1 and touch.free_free:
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
    else:
        # no two free bodies can touch (one body, or collide = false between them all): no
        # cells (the kernels do not look at them)
        cells, order, sorted_keys = np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    counts = np.zeros(nfree, np.int64)
    empty = np.empty(0, np.int64)
    use_boxes = rot is not None
    if use_boxes:
        box_c, box_h = shape_boxes(geo) if boxes is None else boxes
    else:
        rot, box_c, box_h = np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, 3))
    surf = surfaces_of(geo)
    poses = Poses(pos, wv, wn, rot)
    boxes = CoreBoxes(use_boxes, box_c, box_h)
    grid = CellGrid(reach, cells, order, sorted_keys)
    _pairs_all(geo, poses, boxes, grid, touch, skin, active, PairOutput(False, empty, counts, empty, empty),
               parallel, surf)
    offsets = np.zeros(nfree + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    pair_i = np.empty(int(offsets[nfree]), np.int64)
    pair_j = np.empty(int(offsets[nfree]), np.int64)
    _pairs_all(geo, poses, boxes, grid, touch, skin, active, PairOutput(True, offsets, counts, pair_i, pair_j),
               parallel, surf)
    return pair_i, pair_j

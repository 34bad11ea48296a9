"""Bodies that overlap at the start of a run (docs/physics.md, "Overlaps at the start").

Two rules, checked by `dembox run` on a fresh start (not on --resume, nor on a reused
packing, whose overlaps carry their force history):

* cores that intersect (one core entering the other, also a brick's core through a
  plate) are refused: such an overlap exceeds r_i + r_j and the contact law has no
  history for it (a new contact would start fully loaded, and where the cores cross
  the direction of the push is arbitrary);
* overlapping rounded shells (cores apart, overlap h below r_i + r_j) are accepted:
  the contact starts loaded at fn = kn h (a new contact loads from h = 0 in one
  step), its recoverable energy en2 kn h^2 / 2 is part of the initial energy and is
  given back as the bodies separate.  A warning is printed when h exceeds 1 % of
  r_i + r_j.

Whether two convex cores intersect is decided by the separating-axis test over the
face normals of both cores, the cross products of their edge directions and, for flat
cores (a rectangle), the in-plane normals of its edges: exact for convex polytopes.
The depth reported is the smallest overlap of the two cores' projections over these
axes (the penetration depth of the cores).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mesh_body import GRID_BITS

#: cores closer than this count as touching, not intersecting (m): rounding of positions
CORE_TOLERANCE = 1.0e-10
#: shallow overlaps above this fraction of r_i + r_j are reported
SHALLOW_REPORT = 0.01
#: contact points overlapping by at most this fraction of r_i + r_j touch (rounding of the
#: coordinates of shells that meet exactly, as a jointed fill's blocks do): not overlaps
TOUCH_RATIO = 1.0e-9


@dataclass
class OverlapReport:
    #: (i, j, penetration depth of the cores in m), deepest first
    intersecting: list = field(default_factory=list)
    #: contact points overlapping at the start, and the largest of them
    shallow_count: int = 0
    shallow_max: float = 0.0            # m
    shallow_max_ratio: float = 0.0      # largest h / (r_i + r_j)
    shallow_pair: tuple = (-1, -1)
    shallow_energy: float = 0.0         # J, en2 kn h^2 / 2 summed
    #: contact points that touch (overlap at most TOUCH_RATIO of r_i + r_j): not counted above
    touching_count: int = 0


def _axes(geo, wv, wn, b):
    """Unit candidate axes of body b (world): face normals, and the in-plane normals of
    the edges of a flat core; edge directions separately."""
    f0, f1 = geo.face_start[b], geo.face_start[b + 1]
    normals = wn[f0:f1]
    e0, e1 = geo.edge_start[b], geo.edge_start[b + 1]
    edges = wv[geo.edges[e0:e1, 1]] - wv[geo.edges[e0:e1, 0]]
    if edges.shape[0]:
        edges = edges / np.linalg.norm(edges, axis=1)[:, None]
    axes = [normals]
    if not geo.body_closed[b] and normals.shape[0] and edges.shape[0]:
        axes.append(np.cross(normals[0], edges))
    return np.concatenate(axes) if axes else np.zeros((0, 3)), edges


def core_penetration(geo, wv, wn, i, j) -> float:
    """Penetration depth of the convex cores of bodies i and j (> 0: they intersect;
    <= 0: minus a lower bound of their distance along the best separating axis)."""
    vi = wv[geo.vert_start[i]:geo.vert_start[i + 1]]
    vj = wv[geo.vert_start[j]:geo.vert_start[j + 1]]
    ai, ei = _axes(geo, wv, wn, i)
    aj, ej = _axes(geo, wv, wn, j)
    parts = [ai, aj]
    if ei.shape[0] and ej.shape[0]:
        cr = np.cross(ei[:, None, :], ej[None, :, :]).reshape(-1, 3)
        norm = np.linalg.norm(cr, axis=1)
        keep = norm > 1.0e-9
        parts.append(cr[keep] / norm[keep, None])
    axes = np.concatenate(parts)
    if axes.shape[0] == 0:               # two single points (spheres)
        return -float(np.linalg.norm(vi[0] - vj[0]))
    pi = vi @ axes.T
    pj = vj @ axes.T
    overlap = np.minimum(pi.max(axis=0) - pj.min(axis=0), pj.max(axis=0) - pi.min(axis=0))
    return float(np.min(overlap))


def _triangles_near(geo, wv, b, j) -> np.ndarray:
    """The triangles (local indices) of terrain surface body j whose grid cells meet the box
    of body b's core (world vertices wv; the surface's own frame is the world's)."""
    m = int(geo.body_mesh[j])
    pts = wv[geo.vert_start[b]:geo.vert_start[b + 1]]
    origin = geo.mesh_grid_origin[m]
    cell = float(geo.mesh_grid_cell[m])
    top = (1 << GRID_BITS) - 1
    clo = np.clip(np.floor((pts.min(axis=0) - origin) / cell).astype(np.int64), 0, top)
    chi = np.clip(np.floor((pts.max(axis=0) - origin) / cell).astype(np.int64), 0, top)
    cx, cy, cz = np.meshgrid(*(np.arange(a, c + 1) for a, c in zip(clo, chi)), indexing="ij")
    keys = (cx.ravel() << (2 * GRID_BITS)) | (cy.ravel() << GRID_BITS) | cz.ravel()
    base0, base1 = int(geo.mesh_cell_base[m]), int(geo.mesh_cell_base[m + 1])
    table = geo.mesh_cell_keys[base0:base1]
    if table.shape[0] == 0:
        return np.zeros(0, np.int64)
    k = np.searchsorted(table, keys)
    hit = (k < table.shape[0]) & (table[np.minimum(k, table.shape[0] - 1)] == keys)
    cells = k[hit] + base0
    if cells.shape[0] == 0:
        return np.zeros(0, np.int64)
    return np.unique(np.concatenate([geo.mesh_cell_face[geo.mesh_cell_start[c]:geo.mesh_cell_start[c + 1]]
                                     for c in cells]))


def surface_penetration(geo, wv, wn, i, j) -> float:
    """core_penetration of free body i against terrain surface body j: the deepest over the
    triangles near i (each a flat convex core: the separating-axis test as for a rectangle)."""
    tris = _triangles_near(geo, wv, i, j)
    if tris.shape[0] == 0:
        return -np.inf
    fo = geo.face_offsets[geo.face_start[j] + tris]
    corners = np.stack([geo.face_vertex[fo + k] for k in range(3)], axis=1)     # (n, 3) global vertices
    tv = wv[corners]                                                           # (n, 3, 3)
    vi = wv[geo.vert_start[i]:geo.vert_start[i + 1]]
    ai, ei = _axes(geo, wv, wn, i)
    tn = wn[geo.face_start[j] + tris]                                          # (n, 3)
    te = np.roll(tv, -1, axis=1) - tv
    te /= np.linalg.norm(te, axis=2)[:, :, None]
    axes = [np.broadcast_to(ai, (tris.shape[0],) + ai.shape), tn[:, None, :], np.cross(tn[:, None, :], te)]
    if ei.shape[0]:
        cr = np.cross(ei[None, :, None, :], te[:, None, :, :]).reshape(tris.shape[0], -1, 3)
        norm = np.linalg.norm(cr, axis=2)
        cr = np.where(norm[:, :, None] > 1.0e-9, cr / np.maximum(norm, 1e-300)[:, :, None], tn[:, None, :])
        axes.append(cr)
    ax = np.concatenate(axes, axis=1)                                          # (n, a, 3)
    pi = np.einsum("vk,nak->nav", vi, ax)
    pt = np.einsum("ntk,nak->nat", tv, ax)
    overlap = np.minimum(pi.max(axis=2) - pt.min(axis=2), pt.max(axis=2) - pi.min(axis=2))
    return float(np.max(np.min(overlap, axis=1)))


def initial_overlaps(sim) -> OverlapReport:
    """The overlaps of an initialised Simulation (its contacts at the current step)."""
    from .engine import broad_phase
    m = sim.model
    geo = m.geometry
    st = sim.state
    rep = OverlapReport()
    pair_i, pair_j = broad_phase.body_pairs(geo, st.pos, st.world_vertices, st.world_normals, 0.0,
                                            sim.active, st.rot, parallel=sim.parallel, touch=sim.touch)
    for i, j in zip(pair_i.tolist(), pair_j.tolist()):
        if geo.body_mesh[j] >= 0:
            depth = surface_penetration(geo, st.world_vertices, st.world_normals, i, j)
        else:
            depth = core_penetration(geo, st.world_vertices, st.world_normals, i, j)
        if depth > CORE_TOLERANCE:
            rep.intersecting.append((i, j, depth))
    rep.intersecting.sort(key=lambda t: -t[2])
    c = sim.contacts()
    if len(c["overlap"]):
        rsum = geo.radius[c["body_i"]] + geo.radius[c["body_j"]]
        touch = c["overlap"] <= TOUCH_RATIO * rsum
        rep.touching_count = int(np.count_nonzero(touch))
        c = {k: np.asarray(v)[~touch] for k, v in c.items()}
        rsum = rsum[~touch]
    if len(c["overlap"]):
        ratio = c["overlap"] / rsum
        k = int(np.argmax(ratio))
        mi = geo.material[c["body_i"]]
        mj = np.where(c["material"] >= 0, c["material"], geo.material[c["body_j"]])
        rep.shallow_count = int(len(ratio))
        rep.shallow_max = float(c["overlap"][k])
        rep.shallow_max_ratio = float(ratio[k])
        rep.shallow_pair = (int(c["body_i"][k]), int(c["body_j"][k]))
        rep.shallow_energy = float(np.sum(0.5 * sim.law.en2[mi, mj] * sim.law.kn[mi, mj] * c["overlap"] ** 2))
    return rep


def body_label(model, b: int) -> str:
    kind = "support" if b >= model.nfree else "body"
    name = model.body_names[b]
    return f"{kind} {b} ('{name}')" if name else f"{kind} {b}"


def intersection_message(model, rep: OverlapReport, shown: int = 5) -> str:
    geo = model.geometry
    items = []
    for i, j, depth in rep.intersecting[:shown]:
        rsum = geo.radius[i] + geo.radius[j]
        items.append(f"{body_label(model, i)} and {body_label(model, j)}: cores interpenetrate by "
                     f"{depth:.3g} m (overlap more than r_i + r_j = {rsum:.3g} m)")
    more = (f"; and {len(rep.intersecting) - shown} more pairs" if len(rep.intersecting) > shown else "")
    return ("bodies overlap at the start beyond their rounding (one core enters the other), which the "
            "contact law cannot start from: " + "; ".join(items) + more
            + "; move them apart (shells may overlap by less than r_i + r_j, docs/physics.md)")


def shallow_message(model, rep: OverlapReport) -> str:
    i, j = rep.shallow_pair
    return (f"warning: {rep.shallow_count} contact point(s) overlap at the start, the largest by "
            f"{rep.shallow_max:.3g} m ({100 * rep.shallow_max_ratio:.0f} % of r_i + r_j, "
            f"{body_label(model, i)} and {body_label(model, j)}); they start loaded (fn = kn h) and give "
            f"back up to {rep.shallow_energy:.3g} J as they open (docs/physics.md)")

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

#: cores closer than this count as touching, not intersecting (m): rounding of positions
CORE_TOLERANCE = 1.0e-10
#: shallow overlaps above this fraction of r_i + r_j are reported
SHALLOW_REPORT = 0.01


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


def _face_boxes(geo, wv, j) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(faces, lo, hi): the faces of body j and their bounding boxes (world)."""
    f0, f1 = int(geo.face_start[j]), int(geo.face_start[j + 1])
    faces = np.arange(f0, f1)
    off = geo.face_offsets
    sizes = off[f0 + 1:f1 + 1] - off[f0:f1]
    owner = np.repeat(np.arange(f1 - f0), sizes)
    pts = wv[geo.face_vertex[off[f0]:off[f1]]]
    lo = np.full((f1 - f0, 3), np.inf)
    hi = np.full((f1 - f0, 3), -np.inf)
    np.minimum.at(lo, owner, pts)
    np.maximum.at(hi, owner, pts)
    return faces, lo, hi


def surface_core_penetration(geo, wv, wn, i, j, boxes=None) -> float:
    """Penetration depth of the convex core of body i into the terrain surface j (a support
    of triangles, geometry.body_mesh[j] >= 0), which is not convex: the deepest of i's core
    into any one of its faces, each a flat convex core (separating axes: the face's normal,
    the in-plane normals of its edges, i's axes and the cross products of their edges).
    Only the faces whose bounding box meets that of i's core are tested; <= 0 (minus a lower
    bound of the distance to the nearest of them, or -inf without any) when none intersects.
    boxes: _face_boxes(geo, wv, j), computed once for many calls."""
    vi = wv[geo.vert_start[i]:geo.vert_start[i + 1]]
    faces, lo, hi = boxes if boxes is not None else _face_boxes(geo, wv, j)
    near = np.all((lo <= vi.max(axis=0) + CORE_TOLERANCE) & (hi >= vi.min(axis=0) - CORE_TOLERANCE), axis=1)
    ai, ei = _axes(geo, wv, wn, i)
    best = -np.inf
    for f in faces[near].tolist():
        pts = wv[geo.face_vertex[geo.face_offsets[f]:geo.face_offsets[f + 1]]]
        n = wn[f]
        e = np.roll(pts, -1, axis=0) - pts
        e = e / np.linalg.norm(e, axis=1)[:, None]
        parts = [ai, n[None, :], np.cross(n, e)]
        if ei.shape[0]:
            cr = np.cross(ei[:, None, :], e[None, :, :]).reshape(-1, 3)
            norm = np.linalg.norm(cr, axis=1)
            keep = norm > 1.0e-9
            parts.append(cr[keep] / norm[keep, None])
        axes = np.concatenate(parts)
        pi = vi @ axes.T
        pj = pts @ axes.T
        overlap = np.minimum(pi.max(axis=0) - pj.min(axis=0), pj.max(axis=0) - pi.min(axis=0))
        best = max(best, float(np.min(overlap)))
    return best


def initial_overlaps(sim) -> OverlapReport:
    """The overlaps of an initialised Simulation (its contacts at the current step).  A pair
    with a terrain surface (a support of triangles) is tested face by face
    (surface_core_penetration): the surface is not a convex core."""
    from .engine import broad_phase
    m = sim.model
    geo = m.geometry
    st = sim.state
    rep = OverlapReport()
    pair_i, pair_j = broad_phase.body_pairs(geo, st.pos, st.world_vertices, st.world_normals, 0.0,
                                            sim.active, st.rot, parallel=sim.parallel)
    surface = np.asarray(getattr(geo, "body_mesh", np.full(geo.radius.shape[0], -1)))
    boxes = {}
    for i, j in zip(pair_i.tolist(), pair_j.tolist()):
        if surface[j] >= 0 or surface[i] >= 0:
            body, surf = (i, j) if surface[j] >= 0 else (j, i)
            if surf not in boxes:
                boxes[surf] = _face_boxes(geo, st.world_vertices, surf)
            depth = surface_core_penetration(geo, st.world_vertices, st.world_normals, body, surf, boxes[surf])
            if depth > CORE_TOLERANCE:
                rep.intersecting.append((i, j, depth))
            continue
        depth = core_penetration(geo, st.world_vertices, st.world_normals, i, j)
        if depth > CORE_TOLERANCE:
            rep.intersecting.append((i, j, depth))
    rep.intersecting.sort(key=lambda t: -t[2])
    c = sim.contacts()
    if len(c["overlap"]):
        rsum = geo.radius[c["body_i"]] + geo.radius[c["body_j"]]
        ratio = c["overlap"] / rsum
        k = int(np.argmax(ratio))
        mi, mj = geo.material[c["body_i"]], geo.material[c["body_j"]]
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

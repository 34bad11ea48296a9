"""Scenario -> model arrays: the flat, structure-of-arrays data the kernels use.

Bodies are numbered free bodies first (in scenario order), then supports (fixed
bodies, infinite mass).  Shape features are concatenated per body: vertices,
edges (as global vertex indices) and faces (loops of global vertex indices with
their outward normals), all in the body frame; the kernels keep the world
copies up to date.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from . import shapes as shp

Geometry = namedtuple("Geometry", [
    "nfree", "mass", "inv_mass", "inertia", "inv_inertia", "radius", "core_radius", "material",
    "vert_start", "body_vertices", "edge_start", "edges", "face_start", "face_offsets",
    "face_vertex", "body_normals", "body_closed",
    "vertex_nbr_start", "vertex_nbr",
    # the same body-frame data once per distinct shape (shape tables): the hot loops read these,
    # so that a thousand bricks share one small table that stays in cache; shape_index[b] is
    # body b's row, shape_* CSR as above with shape-table indices (shape_face_poly: the polygon
    # edges of each face, indexing shape_face_edge_*)
    "shape_index", "shape_vert_start", "shape_vertices", "shape_edge_start", "shape_edges",
    "shape_face_start", "shape_face_poly", "shape_normals", "shape_face_offset",
    "shape_face_edge_normal", "shape_face_edge_offset",
    # terrain surfaces (dembox.mesh_body; docs/terrain.md): body_mesh[b] the surface index of
    # body b (-1: not a surface); per surface m its triangle grid, cells
    # mesh_cell_base[m]:mesh_cell_base[m + 1] of the sorted keys mesh_cell_keys, cell c's
    # triangles (indices local to the surface) mesh_cell_face[mesh_cell_start[c]:mesh_cell_start[c + 1]];
    # shape_face_edges: the shape edge of each polygon side (rows as shape_face_edge_*; -1 off
    # surfaces); shape_edge_face (ne, 2) the shape faces on either side, shape_edge_flags
    # (mesh_body.EDGE_*), shape_vertex_face the lowest face using each vertex, shape_vertex_flags
    # (mesh_body.VERTEX_*); edge_opposite (global edges, 2): the global vertex of each
    # adjacent triangle off the edge (the crest cone test; -1: none or not a surface);
    # shape_face_material: each surface triangle's material index (-1 off surfaces)
    "body_mesh", "mesh_grid_origin", "mesh_grid_cell", "mesh_cell_base", "mesh_cell_keys", "mesh_cell_start",
    "mesh_cell_face", "shape_face_edges", "shape_edge_face", "shape_edge_flags", "shape_vertex_face",
    "shape_vertex_flags", "edge_opposite", "shape_face_material"])
#: the contact law, material x material tables (nmat, nmat) of kn (N/m), en2, kt (N/m), mu and
#: collide (int8: 1 where the pair's bodies touch; [[interactions]] collide = false: 0, and no
#: law), and handover_loading: a take-over starts from zero force (True) or on the unloading line
Law = namedtuple("Law", ["kn", "en2", "kt", "mu", "collide", "handover_loading"])
State = namedtuple("State", [
    "pos", "quat", "vel", "angvel", "angvel_half", "angmom", "acc", "angacc", "force", "torque",
    "rot", "world_vertices", "world_normals"])
#: contact groups: one per vertex of a body near another body, one per close edge pair
#: (topology from the Verlet list, force history, this step's force, cumulative dissipation,
#: the gap bound of the skipping, the cumulative elastic energy added by take-overs, the
#: material of j's side of the last contact when j is a terrain surface, -1 otherwise).
#: fn is the normal law's force (its history), fn_applied the normal force the step
#: applied (fn with the correction of an impact's start, turn or opening within the step,
#: contact_law.normal_step), overlap_prev the overlap of the step before the last
#: (the virtual, negative one after a contact's first step)
Contacts = namedtuple("Contacts", [
    "body_i", "body_j", "key", "side", "vertex", "other", "feat_start", "feat_stop",
    "kind", "fn", "ft", "overlap", "point", "normal", "force", "diss_normal", "diss_friction", "gap_ref",
    "added_handover", "material", "fn_applied", "overlap_prev"])
#: the candidate features of the other body listed for each vertex group
Features = namedtuple("Features", ["ftype", "findex"])
#: the contact groups in blocks of one (body_i, body_j) each (the groups are sorted by
#: (i, j, key): a block is a contiguous range start[p]:start[p + 1]); derived from the
#: groups at every rebuild and restore, never stored.  gap_ref: the smallest of the block's
#: groups' gap_ref (the whole block is left out while it proves the pair apart); touching:
#: the block's touching groups after the last evaluation (the force sums skip blocks with
#: none); body_start / body_pairs: CSR of the blocks of each body, in increasing order;
#: travel: the pair's odometer since the blocks were derived (m, loop._apart_limit);
#: hot_index / hot_start: the groups held in the dense working copy while the engine
#: steps (Simulation, "hot groups"): their indices (increasing), and for each block the
#: range hot_start[p]:hot_start[p + 1] of them that belong to it (all zero: none);
#: cold_gap: the smallest gap_ref of the block's other groups while there are hot ones
#: (the listing passes over them while it proves them apart; -inf: not known, listed)
Pairs = namedtuple("Pairs", ["start", "body_i", "body_j", "gap_ref", "touching", "body_start", "body_pairs",
                             "travel", "hot_start", "hot_index", "cold_gap"])

#: state arrays written to checkpoints (all of them are needed to resume bit for bit)
STATE_FIELDS = ("pos", "quat", "vel", "angvel", "angmom", "acc", "angacc", "force", "torque")
CONTACT_FIELDS = Contacts._fields


@dataclass(frozen=True)
class StepLimit:
    """The critical time step of one contact law of the scene (critical_step)."""
    critical: float         # s, estimated stability limit of the velocity-Verlet scheme (inf: no contact)
    limiting_body: int      # index of the free body that sets it (-1: no contact can occur)
    detail: str             # human-readable account of the estimate


@dataclass(frozen=True)
class TimeStep:
    """The time step of a run, decided once by decide_time_step from the scenario and all
    its stages (build_model); everyone reads it (Model.time_step), no one changes it."""
    dt: float               # s, the step the run uses
    critical: float         # s, estimated stability limit of the velocity-Verlet scheme: for dt = "auto"
    #                         the smallest of the base law's and the stages' (the one dt follows); for a
    #                         given dt the base law's (the stages' are checked against dt: exceeded)
    auto: bool              # dt was "auto"
    safety: float           # fraction (no unit) of the critical step used by "auto" (simulation.dt_safety)
    limiting_body: int      # index of the free body that sets the critical step (-1: none)
    detail: str             # human-readable account of the estimate
    exceeded: StepLimit | None = None   # a given dt above a critical step: the first one it exceeds (the
    #                                     base law's, then the stages' in order; detail names the stage);
    #                                     None: stable (always None for "auto")

    def check(self, allow_unstable: bool) -> None:
        """Raise TimeStepError for a dt above a critical step, unless unstable steps are allowed."""
        if self.exceeded is not None and not allow_unstable:
            raise TimeStepError(self)


@dataclass
class Model:
    scenario: object
    geometry: Geometry
    law: Law
    shapes: dict            # name -> Shape (free-body shapes and the supports' own shapes)
    body_names: list
    body_shape: list        # shape name of every body (supports: their own shape)
    material_names: list
    initial: dict           # pos, quat, vel, angvel (nbody arrays)
    gravity: np.ndarray
    time_step: TimeStep     # decided once (decide_time_step); never changed
    skin: float
    bodies: tuple = ()      # BodySpec of every free body, in body order: [[bodies]], then the fills' (placed)
    fills: tuple = ()       # dembox.fills.PlacedFill of every [[fills]] entry (layout and bodies)
    terrains: tuple = ()    # dembox.terrain.TerrainSurface of every terrain support, in support order

    @property
    def nfree(self) -> int:
        return int(self.geometry.nfree)

    @property
    def nbody(self) -> int:
        return int(self.geometry.mass.shape[0])


def vertex_neighbours(nv: int, edges) -> dict:
    """CSR of the vertices joined to each vertex by an edge (global indices)."""
    counts = np.zeros(nv + 1, np.int64)
    for a, b in edges:
        counts[a + 1] += 1
        counts[b + 1] += 1
    start = np.cumsum(counts)
    fill = start[:-1].copy()
    nbr = np.zeros(start[-1], np.int64)
    for a, b in edges:
        nbr[fill[a]] = b
        fill[a] += 1
        nbr[fill[b]] = a
        fill[b] += 1
    return {"vertex_nbr_start": start.astype(np.int64), "vertex_nbr": nbr}


def face_planes(vertices, face_offsets, face_vertex, normals) -> dict:
    """Body-frame data of every face for fast point tests: plane offset n . a0, and for
    each polygon edge the unit inward in-plane normal m = n x e / |e| and its offset m . a."""
    nf = face_offsets.shape[0] - 1
    face_offset = np.zeros(nf)
    edge_normal = np.zeros((face_vertex.shape[0], 3))
    edge_offset = np.zeros(face_vertex.shape[0])
    for f in range(nf):
        start, stop = face_offsets[f], face_offsets[f + 1]
        loop = face_vertex[start:stop]
        n = normals[f]
        face_offset[f] = n @ vertices[loop[0]]
        for k in range(len(loop)):
            a = vertices[loop[k]]
            b = vertices[loop[(k + 1) % len(loop)]]
            m = np.cross(n, b - a)
            m /= np.linalg.norm(m)
            edge_normal[start + k] = m
            edge_offset[start + k] = m @ a
    return {"face_offset": face_offset, "face_edge_normal": edge_normal, "face_edge_offset": edge_offset}


def _surface_features(s) -> dict:
    """_shape_features of a terrain surface (all faces triangles), vectorized."""
    verts = np.ascontiguousarray(np.asarray(s.vertices, float).reshape(-1, 3))
    edges = np.asarray(s.edges, np.int64).reshape(-1, 2)
    tri = np.asarray(s.face_vertices, np.int64).reshape(-1, 3)
    normals = np.ascontiguousarray(np.asarray(s.face_normals, float).reshape(-1, 3))
    a = verts[tri]                                   # (nt, 3 corners, 3)
    b = np.roll(a, -1, axis=1)
    m = np.cross(normals[:, None, :], b - a)
    m /= np.linalg.norm(m, axis=2)[:, :, None]
    nb = vertex_neighbours_array(verts.shape[0], edges)
    return {"vertices": verts, "edges": edges, "face_sizes": np.full(tri.shape[0], 3, np.int64),
            "face_vertex": tri.reshape(-1), "normals": normals,
            "face_offset": np.einsum("ij,ij->i", normals, a[:, 0]),
            "face_edge_normal": np.ascontiguousarray(m.reshape(-1, 3)),
            "face_edge_offset": np.einsum("ij,ij->i", m.reshape(-1, 3), a.reshape(-1, 3)),
            "nbr_counts": np.diff(nb["vertex_nbr_start"]), "nbr": nb["vertex_nbr"]}


def vertex_neighbours_array(nv: int, edges) -> dict:
    """vertex_neighbours, vectorized (each vertex's neighbours in the order of the edges)."""
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    src = np.stack([e[:, 0], e[:, 1]], axis=1).reshape(-1)
    dst = np.stack([e[:, 1], e[:, 0]], axis=1).reshape(-1)
    order = np.argsort(src, kind="stable")
    counts = np.bincount(src, minlength=nv)
    start = np.zeros(nv + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    return {"vertex_nbr_start": start, "vertex_nbr": dst[order].astype(np.int64)}


def _shape_features(s) -> dict:
    """Body-frame features of one shape, with shape-local vertex indices."""
    if s.kind == "surface":
        return _surface_features(s)
    verts = np.ascontiguousarray(np.asarray(s.vertices, float).reshape(-1, 3))
    edges = np.asarray(s.edges, np.int64).reshape(-1, 2)
    offsets = np.asarray(s.face_offsets, np.int64)[: s.nf + 1] if s.nf else np.zeros(1, np.int64)
    loops = np.asarray(s.face_vertices, np.int64)[offsets[0]:offsets[-1]] if s.nf else np.zeros(0, np.int64)
    normals = np.ascontiguousarray(np.asarray(s.face_normals, float).reshape(-1, 3)[: s.nf])
    out = {"vertices": verts, "edges": edges, "face_sizes": np.diff(offsets), "face_vertex": loops - offsets[0],
           "normals": normals}
    out.update(face_planes(verts, offsets - offsets[0], loops - offsets[0], normals))
    nb = vertex_neighbours(s.nv, edges)
    out["nbr_counts"] = np.diff(nb["vertex_nbr_start"])
    out["nbr"] = nb["vertex_nbr"]
    return out


def assemble_features(body_shapes) -> dict:
    """The concatenated feature arrays of the Geometry (vertices, edges, faces, face planes,
    vertex neighbours; global vertex indices), from each distinct shape computed once.

    Identical, bit for bit, to running face_planes and vertex_neighbours on the whole
    concatenation (the arithmetic of a face only involves its own shape's vertices), but
    O(number of shapes) in Python work instead of O(number of bodies x faces)."""
    cache: dict = {}
    per_body = []
    for s in body_shapes:
        key = id(s)
        if key not in cache:
            cache[key] = (s, _shape_features(s))       # s kept alive so that id() stays unique
        per_body.append(cache[key][1])
    nv = np.array([f["vertices"].shape[0] for f in per_body], np.int64)
    vert_start = np.concatenate([[0], np.cumsum(nv)]).astype(np.int64)
    edge_start = np.concatenate([[0], np.cumsum([f["edges"].shape[0] for f in per_body])]).astype(np.int64)
    face_start = np.concatenate([[0], np.cumsum([f["face_sizes"].shape[0] for f in per_body])]).astype(np.int64)

    def cat(name, shape, dtype, shift=False):
        parts = [f[name] + (v0 if shift else 0) for f, v0 in zip(per_body, vert_start[:-1])]
        parts = [p for p in parts if p.size]
        if not parts:
            return np.zeros(shape, dtype)
        return np.ascontiguousarray(np.concatenate(parts).astype(dtype, copy=False))

    face_sizes = cat("face_sizes", (0,), np.int64)
    nbr_counts = cat("nbr_counts", (0,), np.int64)
    return {
        "vert_start": vert_start, "edge_start": edge_start, "face_start": face_start,
        "body_vertices": cat("vertices", (0, 3), float),
        "edges": cat("edges", (0, 2), np.int64, shift=True),
        "face_offsets": np.concatenate([[0], np.cumsum(face_sizes)]).astype(np.int64),
        "face_vertex": cat("face_vertex", (0,), np.int64, shift=True),
        "body_normals": cat("normals", (0, 3), float),
        "face_offset": cat("face_offset", (0,), float),
        "face_edge_normal": cat("face_edge_normal", (0, 3), float),
        "face_edge_offset": cat("face_edge_offset", (0,), float),
        "vertex_nbr_start": np.concatenate([[0], np.cumsum(nbr_counts)]).astype(np.int64),
        "vertex_nbr": cat("nbr", (0,), np.int64, shift=True),
    }


def assemble_shape_tables(body_shapes) -> dict:
    """Shape tables of the Geometry: the features of each distinct shape once (in order
    of first use), and each body's row in them."""
    rows: dict = {}
    distinct = []
    index = np.empty(len(body_shapes), np.int64)
    for b, s in enumerate(body_shapes):
        if id(s) not in rows:
            rows[id(s)] = len(distinct)
            distinct.append(s)
        index[b] = rows[id(s)]
    t = assemble_features(distinct)
    return {"shape_index": index, "shape_vert_start": t["vert_start"], "shape_vertices": t["body_vertices"],
            "shape_edge_start": t["edge_start"], "shape_edges": t["edges"], "shape_face_start": t["face_start"],
            "shape_face_poly": t["face_offsets"], "shape_normals": t["body_normals"],
            "shape_face_offset": t["face_offset"], "shape_face_edge_normal": t["face_edge_normal"],
            "shape_face_edge_offset": t["face_edge_offset"]}


def surface_tables(body_shapes, feats, surfaces) -> dict:
    """The terrain fields of the Geometry (see its comment): the topology and triangle grid
    of every surface body (mesh_body), neutral values (-1, 0, empty) for every other.
    surfaces: id(shape) -> (mesh_body.MeshTopology, (nt,) material index of each triangle) of
    every surface shape."""
    from .mesh_body import mesh_grid
    nb = len(body_shapes)
    body_mesh = np.full(nb, -1, np.int64)
    shape_rows = {}
    for b, s in enumerate(body_shapes):
        if s.kind == "surface":
            shape_rows.setdefault(id(s), (int(feats["shape_index"][b]), s))
    ne_shape = feats["shape_edges"].shape[0]
    nv_shape = feats["shape_vertices"].shape[0]
    face_edges = np.full(feats["shape_face_edge_offset"].shape[0], -1, np.int64)
    edge_face = np.full((ne_shape, 2), -1, np.int64)
    edge_flags = np.zeros(ne_shape, np.int64)
    vertex_face = np.full(nv_shape, -1, np.int64)
    vertex_flags = np.zeros(nv_shape, np.int64)
    edge_opposite = np.full((feats["edges"].shape[0], 2), -1, np.int64)
    face_material = np.full(feats["shape_face_offset"].shape[0], -1, np.int64)
    origins, cells, bases, keys, starts, faces = [], [], [0], [], [], []
    mesh_of_shape = {}
    entries = 0
    for row, s in shape_rows.values():
        topo, materials = surfaces[id(s)]
        grid = mesh_grid(s.vertices, s.face_vertices.reshape(-1, 3))
        v0 = int(feats["shape_vert_start"][row])
        e0 = int(feats["shape_edge_start"][row])
        f0 = int(feats["shape_face_start"][row])
        p0 = int(feats["shape_face_poly"][f0])
        nt = s.nf
        face_edges[p0:p0 + 3 * nt] = topo.tri_edges.reshape(-1) + e0
        edge_face[e0:e0 + s.ne] = np.where(topo.edge_faces >= 0, topo.edge_faces + f0, -1)
        edge_flags[e0:e0 + s.ne] = topo.edge_flags
        vertex_face[v0:v0 + s.nv] = np.where(topo.vertex_face >= 0, topo.vertex_face + f0, -1)
        vertex_flags[v0:v0 + s.nv] = topo.vertex_flags
        face_material[f0:f0 + nt] = materials
        mesh_of_shape[id(s)] = (len(origins), topo)
        origins.append(grid.origin)
        cells.append(grid.cell)
        keys.append(grid.keys)
        starts.append(grid.cell_start[:-1] + entries)
        faces.append(grid.cell_face)
        entries += grid.cell_face.shape[0]
        bases.append(bases[-1] + grid.keys.shape[0])
    for b, s in enumerate(body_shapes):
        if id(s) in mesh_of_shape:
            m, topo = mesh_of_shape[id(s)]
            body_mesh[b] = m
            gv0 = int(feats["vert_start"][b])
            ge0 = int(feats["edge_start"][b])
            edge_opposite[ge0:ge0 + s.ne] = np.where(topo.edge_opposite >= 0, topo.edge_opposite + gv0, -1)
    starts.append(np.array([entries], np.int64))
    return {"body_mesh": body_mesh,
            "mesh_grid_origin": np.array(origins, float).reshape(-1, 3),
            "mesh_grid_cell": np.array(cells, float),
            "mesh_cell_base": np.array(bases, np.int64),
            "mesh_cell_keys": np.concatenate(keys).astype(np.int64) if keys else np.zeros(0, np.int64),
            "mesh_cell_start": np.concatenate(starts).astype(np.int64),
            "mesh_cell_face": np.concatenate(faces).astype(np.int64) if faces else np.zeros(0, np.int64),
            "shape_face_edges": face_edges, "shape_edge_face": edge_face, "shape_edge_flags": edge_flags,
            "shape_vertex_face": vertex_face, "shape_vertex_flags": vertex_flags, "edge_opposite": edge_opposite,
            "shape_face_material": face_material}


def build_law(interactions, mat_index: dict, handover: str = "unloading") -> Law:
    """Material x material tables of kn, en2, kt = kt_kn * kn and mu (zeros where no pair
    is given, or the pair does not collide) and collide (1 for the pairs given a law);
    handover: [simulation] handover ("unloading" or "loading")."""
    nmat = len(mat_index)
    kn = np.zeros((nmat, nmat))
    en2 = np.ones((nmat, nmat))
    kt = np.zeros((nmat, nmat))
    mu = np.zeros((nmat, nmat))
    collide = np.zeros((nmat, nmat), np.int8)
    for it in interactions:
        a, b = mat_index[it.pair[0]], mat_index[it.pair[1]]
        for x, y in ((a, b), (b, a)):
            kn[x, y] = it.kn
            en2[x, y] = it.en2
            kt[x, y] = it.kt_kn * it.kn
            mu[x, y] = it.mu
            collide[x, y] = 1 if it.collide else 0
    return Law(kn=kn, en2=en2, kt=kt, mu=mu, collide=collide, handover_loading=handover == "loading")


def shape_from_spec(spec) -> "shp.Shape":
    if spec.type == "box":
        return shp.box_shape(spec.name, spec.size, spec.radius)
    if spec.type == "sphere":
        return shp.sphere_shape(spec.name, spec.radius)
    if spec.type == "polyhedron":
        faces = None if spec.faces is None else [list(f) for f in spec.faces]
        return shp.polyhedron_shape(spec.name, np.asarray(spec.vertices, float), faces, spec.radius)
    raise ValueError(f"unknown shape type {spec.type!r}")


def _support_shape(sup):
    """(shape, position, orientation, topology: a terrain surface's, else None) of a support."""
    if sup.type in ("mesh", "grid"):
        from .mesh_body import mesh_topology, surface_shape
        surf = sup.surface
        if surf is None:
            raise ValueError(f"support '{sup.name}': the terrain file was not loaded (parse_scenario load_files)")
        topo = mesh_topology(surf.vertices, surf.triangles)
        s = surface_shape(sup.name, surf.vertices, surf.triangles, sup.radius, topo)
        return s, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), topo
    if sup.type == "rectangle":
        s = shp.rectangle_shape(sup.name, sup.origin, sup.u, sup.v, sup.radius)
        return s, np.asarray(s.frame_offset, float), np.array([1.0, 0.0, 0.0, 0.0]), None
    if sup.type == "box":
        s = shp.box_shape(sup.name, sup.size, sup.radius)
        return s, np.asarray(sup.position, float), np.asarray(sup.orientation, float), None
    raise ValueError(f"unknown support type {sup.type!r}")


def build_model(scenario, *, allow_unstable_dt: bool | None = None) -> Model:
    """Arrays of the scene: the fills placed (dembox.fills.place_fills), the time step decided
    (decide_time_step).

    Raises ScenarioError for a fill that cannot be made (key fills[i].<key>) and
    TimeStepError for a dt above the stable limit of the base law or of a stage (unless
    unstable steps are allowed: allow_unstable_dt, default simulation.allow_unstable_dt)."""
    from .fills import place_fills

    placement = place_fills(scenario)
    materials = list(scenario.materials)
    mat_index = {m: k for k, m in enumerate(materials)}
    shape_cache = {name: shape_from_spec(spec) for name, spec in scenario.shapes.items()
                   if getattr(spec, "loaded", True)}
    derived = dict(placement.shapes)     # bodies with their own shape: jointed blocks, scaled bodies

    body_shapes, names, shape_names, mats, pos, quat, vel, angvel = [], [], [], [], [], [], [], []
    masses, inertias = [], []
    from .fills import body_shape
    for b in placement.bodies:
        shape_name, s = body_shape(b, shape_cache, placement.shapes)
        if shape_name not in shape_cache:
            derived[shape_name] = s
        rho = scenario.materials[b.material].density
        body_shapes.append(s)
        names.append(b.name)
        shape_names.append(shape_name)
        mats.append(mat_index[b.material])
        pos.append(np.asarray(b.position, float))
        q_user = np.asarray(b.orientation, float)
        q = np.array(shp.quat_multiply(q_user, np.asarray(s.frame_rotation, float)), float)
        quat.append(q / np.linalg.norm(q))
        vel.append(np.asarray(b.velocity, float))
        angvel.append(np.asarray(b.angular_velocity, float))
        masses.append(rho * s.volume)
        inertias.append(rho * np.asarray(s.inertia_unit, float))
    nfree = len(body_shapes)
    support_shapes = {}
    surfaces = {}           # id(shape) -> (topology, triangle materials) of the terrain surfaces
    for sup in scenario.supports:
        s, p, q, topo = _support_shape(sup)
        if topo is not None:
            surfaces[id(s)] = (topo, np.array([mat_index[m] for m in sup.surface.materials],
                                              np.int64)[sup.surface.material])
        support_shapes[sup.name] = s
        body_shapes.append(s)
        names.append(sup.name)
        shape_names.append(sup.name)
        mats.append(mat_index[sup.material])
        pos.append(p)
        quat.append(q / np.linalg.norm(q))
        vel.append(np.zeros(3))
        angvel.append(np.zeros(3))
        masses.append(math.inf)
        inertias.append(np.full(3, math.inf))
    nbody = len(body_shapes)

    mass = np.array(masses, float)
    inertia = np.array(inertias, float).reshape(nbody, 3)
    with np.errstate(divide="ignore"):
        inv_mass = np.where(np.isfinite(mass), 1.0 / mass, 0.0)
        inv_inertia = np.where(np.isfinite(inertia), 1.0 / inertia, 0.0)

    feats = assemble_features(body_shapes)
    for unused in ("face_offset", "face_edge_normal", "face_edge_offset"):   # the kernels read the shape tables' copies
        del feats[unused]
    feats.update(assemble_shape_tables(body_shapes))
    terrains = tuple(sup.surface for sup in scenario.supports if sup.type in ("mesh", "grid"))
    feats.update(surface_tables(body_shapes, feats, surfaces))
    core_radius = np.array([float(np.max(np.linalg.norm(np.asarray(s.vertices, float).reshape(-1, 3),
                                                         axis=1))) if s.nv else 0.0
                            for s in body_shapes])
    geometry = Geometry(
        nfree=np.int64(nfree), mass=mass, inv_mass=inv_mass, inertia=inertia, inv_inertia=inv_inertia,
        radius=np.array([s.radius for s in body_shapes], float), core_radius=core_radius,
        material=np.array(mats, np.int64),
        # (a terrain surface is open, even a closed mesh: it need not be convex)
        body_closed=np.array([s.nf >= 4 and s.kind != "surface" for s in body_shapes], np.bool_), **feats)

    law = build_law(scenario.interactions, mat_index, scenario.simulation.handover)

    shapes_all = dict(shape_cache)
    shapes_all.update(derived)
    shapes_all.update(support_shapes)
    initial = dict(pos=np.array(pos, float).reshape(nbody, 3), quat=np.array(quat, float).reshape(nbody, 4),
                   vel=np.array(vel, float).reshape(nbody, 3), angvel=np.array(angvel, float).reshape(nbody, 3))
    sim = scenario.simulation
    time_step = decide_time_step(scenario, geometry, law, body_shapes, mat_index)
    time_step.check(sim.allow_unstable_dt if allow_unstable_dt is None else allow_unstable_dt)
    reach = geometry.core_radius[:nfree] + geometry.radius[:nfree]
    # default skin: 12 % of the smallest circumradius (2.1 mm for the paper's bricks); measured
    # on the 500-brick slope bench while piling, 1 thread: 1.42 us/body-step at 1 mm, 1.11 at
    # 2 mm, 1.31 at 3 mm (more rebuilds below, more candidate features above; BENCHMARKS.md)
    skin = sim.skin if sim.skin is not None else 0.12 * float(np.min(reach))
    return Model(scenario=scenario, geometry=geometry, law=law, shapes=shapes_all, body_names=names,
                 body_shape=shape_names, material_names=materials, initial=initial,
                 gravity=np.asarray(sim.gravity, float), time_step=time_step, skin=float(skin),
                 bodies=placement.bodies, fills=placement.fills, terrains=terrains)


class TimeStepError(Exception):
    """dt above the stability limit of the scheme (of the base law or of a stage)."""

    def __init__(self, ts: TimeStep):
        self.time_step = ts                     # the decided step
        self.limit = ts.exceeded if ts.exceeded is not None else StepLimit(ts.critical, ts.limiting_body, ts.detail)
        super().__init__(
            f"simulation.dt: expected at most the critical time step {self.limit.critical:.3e} s "
            f"({self.limit.detail}), found {ts.dt:.3e} s; use dt = \"auto\" "
            f"(= {ts.safety} x critical) or pass --allow-unstable-dt to run anyway")


def _auto_dt(limit: StepLimit, safety: float, snapshot_every: float) -> float:
    """dt = "auto": the safe fraction of the critical step, lowered to a whole number of
    steps per snapshot interval."""
    dt = safety * limit.critical
    per_snapshot = math.ceil(snapshot_every / dt - 1e-9)
    return snapshot_every / per_snapshot


def decide_time_step(scenario, geometry: Geometry, law: Law, body_shapes, mat_index: dict) -> TimeStep:
    """The time step of the run, from the base contact law and every stage's.

    dt = "auto": the safe fraction (simulation.dt_safety) of the smallest critical step
    over the base law and the stages that make kn or kt stiffer, with a whole number of
    steps per snapshot interval.  A given dt: used as it is; `exceeded` records the first
    critical step it is above (the base law's, then the stages' in order), which
    TimeStep.check refuses.  Raises ValueError for "auto" when no contact can occur."""
    sim = scenario.simulation
    safety = sim.dt_safety
    auto = sim.dt is None
    base = critical_step(geometry, law, body_shapes)
    if auto and not math.isfinite(base.critical):
        raise ValueError("dt = \"auto\" needs at least one possible contact; give dt explicitly")
    # the stages whose law makes the contacts stiffer than the base law (only kn and kt
    # enter the critical step), in order
    stage_limits = []
    for st in scenario.stages:
        if not st.overridden:
            continue
        st_law = build_law(st.interactions, mat_index, sim.handover)
        if np.array_equal(st_law.kn, law.kn) and np.array_equal(st_law.kt, law.kt):
            continue
        lim = critical_step(geometry, st_law, body_shapes)
        if lim.critical < base.critical:
            stage_limits.append((st, lim))
    if auto:
        chosen, detail = base, base.detail
        for st, lim in stage_limits:
            if lim.critical < chosen.critical:           # the first of equal ones
                chosen, detail = lim, f"stage '{st.name}': {lim.detail}"
        return TimeStep(dt=_auto_dt(chosen, safety, scenario.output.snapshot_every), critical=chosen.critical,
                        auto=True, safety=safety, limiting_body=chosen.limiting_body, detail=detail)
    dt = float(sim.dt)
    exceeded = base if dt > base.critical else None
    for st, lim in stage_limits:
        if exceeded is None and dt > lim.critical:
            exceeded = StepLimit(lim.critical, lim.limiting_body, f"stage '{st.name}' ({lim.detail})")
    return TimeStep(dt=dt, critical=base.critical, auto=False, safety=safety, limiting_body=base.limiting_body,
                    detail=base.detail, exceeded=exceeded)


def critical_time_step(geometry: Geometry, law: Law, body_shapes, dt, safety) -> TimeStep:
    """The TimeStep of one contact law alone (critical_step): dt given, or None for
    "auto" (safety x the critical step, not rounded to the snapshots).  Raises ValueError
    for "auto" when no contact can occur."""
    lim = critical_step(geometry, law, body_shapes)
    auto = dt is None
    if auto:
        if not math.isfinite(lim.critical):
            raise ValueError("dt = \"auto\" needs at least one possible contact; give dt explicitly")
        dt_used = safety * lim.critical
    else:
        dt_used = float(dt)
    return TimeStep(dt=dt_used, critical=lim.critical, auto=auto, safety=safety, limiting_body=lim.limiting_body,
                    detail=lim.detail)


def critical_step(geometry: Geometry, law: Law, body_shapes) -> StepLimit:
    """Stability limit of velocity-Verlet for the stiffest contact oscillation of the scene.

    For each free body b the highest angular frequency is bounded by
        w_b^2 = n_b * k_b * (1/m_b + 1/m_p) * max(1, m_b * l_b^2 / I_min,b)
    where n_b is the number of core vertices of b (a face-to-face contact puts
    one contact point at each vertex of a face, and a body in a pile is rarely
    held by more), k_b the largest of kn and kt over the materials b may touch,
    m_p the lightest free partner (0 for supports), l_b the body's circumradius
    and I_min,b its smallest principal moment (a contact force at distance l
    drives rotation with stiffness k l^2).  The step is stable for dt < 2 / w.

    The partners of a body only matter through their *class*: a free body of
    material m (all of them share the lightest mass of that material) or a
    support of material m.  So the bound is evaluated for every free body
    against every partner class present (a free class of the body's own
    material needs a second body of it), vectorised over the bodies: O(N
    x classes) instead of O(N^2), with the same floating-point operations, the
    same result and the same choice among ties (the partner, then the body,
    with the smallest index) as the pairwise definition.
    """
    nfree = int(geometry.nfree)
    nbody = int(geometry.mass.shape[0])
    mats = np.asarray(geometry.material, np.int64)
    fmat = mats[:nfree]
    best = (math.inf, -1, "")
    if nfree:
        mb = np.asarray(geometry.mass[:nfree], float)
        ib = np.min(np.asarray(geometry.inertia[:nfree], float), axis=1)
        lb = np.asarray(geometry.core_radius[:nfree], float) + np.asarray(geometry.radius[:nfree], float)
        nb = np.array([max(1, body_shapes[b].nv) for b in range(nfree)], np.int64)
        lever = np.maximum(1.0, mb * lb * lb / ib)
        kmax = np.maximum(law.kn, law.kt)
        # partner classes: (material, inverse partner mass, first index, second index)
        classes = []
        for m in np.unique(fmat):
            idx = np.flatnonzero(fmat == m)
            second = int(idx[1]) if idx.size > 1 else -1
            classes.append((int(m), 1.0 / min(geometry.mass[b] for b in idx), int(idx[0]), second))
        # the supports' materials, with those of every terrain surface's triangles
        smats = list(mats[nfree:])
        sbody = list(range(nfree, nbody))
        for b in np.flatnonzero(np.asarray(geometry.body_mesh) >= 0):
            s = int(geometry.shape_index[b])
            fm = geometry.shape_face_material[geometry.shape_face_start[s]:geometry.shape_face_start[s + 1]]
            for m in np.unique(fm[fm >= 0]):
                smats.append(int(m))
                sbody.append(int(b))
        smats = np.array(smats, np.int64)
        for m in np.unique(smats):
            classes.append((int(m), 0.0, int(sbody[int(np.flatnonzero(smats == m)[0])]), -1))
        nc = len(classes)
        w2 = np.zeros((nfree, nc))
        kc = np.zeros((nfree, nc))
        first = np.zeros((nfree, nc), np.int64)
        usable = np.zeros((nfree, nc), bool)
        bodies = np.arange(nfree)
        for c, (m, inv, i0, i1) in enumerate(classes):
            k = kmax[fmat, m]
            kc[:, c] = k
            w2[:, c] = nb * k * (1.0 / mb + inv) * lever
            first[:, c] = np.where(bodies == i0, i1, i0)     # the first partner other than b itself
            usable[:, c] = (first[:, c] >= 0) & (k > 0.0)
        w2 = np.where(usable, w2, 0.0)
        # the largest w2 of each body; among equal values the partner of smallest index
        if nc:
            pick = np.lexsort((np.where(usable, first, nbody), -w2), axis=1)[:, 0]
            w2_max, k_used = w2[bodies, pick], kc[bodies, pick]
        else:
            w2_max, k_used = np.zeros(nfree), np.zeros(nfree)
        ok = w2_max > 0.0
        if np.any(ok):
            with np.errstate(divide="ignore"):
                crit_b = np.where(ok, 2.0 / np.sqrt(np.where(ok, w2_max, 1.0)), math.inf)
            b = int(np.argmin(crit_b))
            best = (float(crit_b[b]), b, f"body {b}: mass {mb[b]:.4g} kg, stiffness {k_used[b]:.4g} N/m, "
                                         f"{int(nb[b])} contact points, lever factor {lever[b]:.3g}")
    crit, limiting, detail = best
    if not math.isfinite(crit):
        # nothing can touch: the step only has to resolve free flight
        crit = math.inf
        limiting = -1
        detail = "no contact can occur"
    return StepLimit(critical=crit, limiting_body=limiting, detail=detail)

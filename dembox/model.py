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
    "face_vertex", "body_normals", "body_closed", "face_offset", "face_edge_normal", "face_edge_offset",
    "vertex_nbr_start", "vertex_nbr"])
Law = namedtuple("Law", ["kn", "en2", "kt", "mu"])
State = namedtuple("State", [
    "pos", "quat", "vel", "angvel", "angvel_half", "angmom", "acc", "angacc", "force", "torque",
    "rot", "world_vertices", "world_normals"])
#: contact groups: one per vertex of a body near another body, one per close edge pair
#: (topology from the Verlet list, force history, this step's force, cumulative dissipation)
Contacts = namedtuple("Contacts", [
    "body_i", "body_j", "key", "side", "vertex", "other", "feat_start", "feat_stop",
    "kind", "fn", "ft", "overlap", "point", "normal", "force", "diss_normal", "diss_friction"])
#: the candidate features of the other body listed for each vertex group
Features = namedtuple("Features", ["ftype", "findex"])

#: state arrays written to checkpoints (all of them are needed to resume bit for bit)
STATE_FIELDS = ("pos", "quat", "vel", "angvel", "angmom", "acc", "angacc", "force", "torque")
CONTACT_FIELDS = Contacts._fields


@dataclass
class TimeStep:
    dt: float               # s, the step the run uses
    critical: float         # s, estimated stability limit of the velocity-Verlet scheme
    auto: bool              # dt was "auto"
    safety: float           # fraction of the critical step used by "auto"
    limiting_body: int      # index of the free body that sets the critical step
    detail: str             # human-readable account of the estimate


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
    time_step: TimeStep
    skin: float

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


def build_law(interactions, mat_index: dict) -> Law:
    """Material x material tables of kn, en2, kt = kt_kn * kn and mu (zeros where no pair is given)."""
    nmat = len(mat_index)
    kn = np.zeros((nmat, nmat))
    en2 = np.ones((nmat, nmat))
    kt = np.zeros((nmat, nmat))
    mu = np.zeros((nmat, nmat))
    for it in interactions:
        a, b = mat_index[it.pair[0]], mat_index[it.pair[1]]
        for x, y in ((a, b), (b, a)):
            kn[x, y] = it.kn
            en2[x, y] = it.en2
            kt[x, y] = it.kt_kn * it.kn
            mu[x, y] = it.mu
    return Law(kn=kn, en2=en2, kt=kt, mu=mu)


def _shape_of(spec) -> "shp.Shape":
    if spec.type == "box":
        return shp.box_shape(spec.name, spec.size, spec.radius)
    if spec.type == "sphere":
        return shp.sphere_shape(spec.name, spec.radius)
    if spec.type == "polyhedron":
        faces = None if spec.faces is None else [list(f) for f in spec.faces]
        return shp.polyhedron_shape(spec.name, np.asarray(spec.vertices, float), faces, spec.radius)
    raise ValueError(f"unknown shape type {spec.type!r}")


def _support_shape(sup):
    if sup.type == "rectangle":
        s = shp.rectangle_shape(sup.name, sup.origin, sup.u, sup.v, sup.radius)
        return s, np.asarray(s.frame_offset, float), np.array([1.0, 0.0, 0.0, 0.0])
    if sup.type == "box":
        s = shp.box_shape(sup.name, sup.size, sup.radius)
        return s, np.asarray(sup.position, float), np.asarray(sup.orientation, float)
    raise ValueError(f"unknown support type {sup.type!r}")


def build_model(scenario, *, allow_unstable_dt: bool | None = None) -> Model:
    """Arrays of the scene.  Raises TimeStepError for a dt above the stable limit."""
    materials = list(scenario.materials)
    mat_index = {m: k for k, m in enumerate(materials)}
    shape_cache = {name: _shape_of(spec) for name, spec in scenario.shapes.items()}

    body_shapes, names, shape_names, mats, pos, quat, vel, angvel = [], [], [], [], [], [], [], []
    masses, inertias = [], []
    for b in scenario.bodies:
        s = shape_cache[b.shape]
        rho = scenario.materials[b.material].density
        body_shapes.append(s)
        names.append(b.name)
        shape_names.append(b.shape)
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
    for sup in scenario.supports:
        s, p, q = _support_shape(sup)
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

    vert_start = np.zeros(nbody + 1, np.int64)
    edge_start = np.zeros(nbody + 1, np.int64)
    face_start = np.zeros(nbody + 1, np.int64)
    verts, edges, normals, face_loops = [], [], [], []
    for b, s in enumerate(body_shapes):
        v0 = vert_start[b]
        vert_start[b + 1] = v0 + s.nv
        edge_start[b + 1] = edge_start[b] + s.ne
        face_start[b + 1] = face_start[b] + s.nf
        verts.append(np.asarray(s.vertices, float).reshape(-1, 3))
        if s.ne:
            edges.append(np.asarray(s.edges, np.int64).reshape(-1, 2) + v0)
        for f in range(s.nf):
            loop = np.asarray(s.face_vertices[s.face_offsets[f]:s.face_offsets[f + 1]], np.int64) + v0
            face_loops.append(loop)
        if s.nf:
            normals.append(np.asarray(s.face_normals, float).reshape(-1, 3))
    face_offsets = np.zeros(len(face_loops) + 1, np.int64)
    for f, loop in enumerate(face_loops):
        face_offsets[f + 1] = face_offsets[f] + len(loop)
    face_vertex = (np.concatenate(face_loops).astype(np.int64) if face_loops
                   else np.zeros(0, np.int64))
    core_radius = np.array([float(np.max(np.linalg.norm(np.asarray(s.vertices, float).reshape(-1, 3),
                                                         axis=1))) if s.nv else 0.0
                            for s in body_shapes])
    geometry = Geometry(
        nfree=np.int64(nfree), mass=mass, inv_mass=inv_mass, inertia=inertia, inv_inertia=inv_inertia,
        radius=np.array([s.radius for s in body_shapes], float), core_radius=core_radius,
        material=np.array(mats, np.int64), vert_start=vert_start,
        body_vertices=np.ascontiguousarray(np.concatenate(verts) if verts else np.zeros((0, 3))),
        edge_start=edge_start,
        edges=np.ascontiguousarray(np.concatenate(edges) if edges else np.zeros((0, 2), np.int64)),
        face_start=face_start, face_offsets=face_offsets, face_vertex=face_vertex,
        body_normals=np.ascontiguousarray(np.concatenate(normals) if normals else np.zeros((0, 3))),
        body_closed=np.array([s.nf >= 4 for s in body_shapes], np.bool_),
        **vertex_neighbours(vert_start[-1], np.concatenate(edges) if edges else np.zeros((0, 2), np.int64)),
        **face_planes(np.ascontiguousarray(np.concatenate(verts) if verts else np.zeros((0, 3))),
                      face_offsets, face_vertex,
                      np.ascontiguousarray(np.concatenate(normals) if normals else np.zeros((0, 3)))))

    law = build_law(scenario.interactions, mat_index)

    shapes_all = dict(shape_cache)
    shapes_all.update(support_shapes)
    initial = dict(pos=np.array(pos, float).reshape(nbody, 3), quat=np.array(quat, float).reshape(nbody, 4),
                   vel=np.array(vel, float).reshape(nbody, 3), angvel=np.array(angvel, float).reshape(nbody, 3))
    sim = scenario.simulation
    time_step = critical_time_step(geometry, law, body_shapes, sim.dt, sim.dt_safety)
    if time_step.auto:
        # a whole number of steps per snapshot interval, still within the safe fraction
        per_snapshot = math.ceil(scenario.output.snapshot_every / time_step.dt - 1e-9)
        time_step.dt = scenario.output.snapshot_every / per_snapshot
    allow = sim.allow_unstable_dt if allow_unstable_dt is None else allow_unstable_dt
    if not time_step.auto and time_step.dt > time_step.critical and not allow:
        raise TimeStepError(time_step)
    reach = geometry.core_radius[:nfree] + geometry.radius[:nfree]
    # default skin: 6 % of the smallest circumradius (1 mm for the paper's bricks); measured
    # on the 500-brick slope bench: 7.0 us/body-step at 1 mm against 16.3 at 4.3 mm (a larger
    # skin lists many more candidate features than it saves in rebuilds)
    skin = sim.skin if sim.skin is not None else 0.06 * float(np.min(reach))
    return Model(scenario=scenario, geometry=geometry, law=law, shapes=shapes_all, body_names=names,
                 body_shape=shape_names, material_names=materials, initial=initial,
                 gravity=np.asarray(sim.gravity, float), time_step=time_step, skin=float(skin))


class TimeStepError(Exception):
    """dt above the stability limit of the scheme."""

    def __init__(self, ts: TimeStep):
        self.time_step = ts
        super().__init__(
            f"simulation.dt: expected at most the critical time step {ts.critical:.3e} s "
            f"({ts.detail}), found {ts.dt:.3e} s; use dt = \"auto\" "
            f"(= {ts.safety} x critical) or pass --allow-unstable-dt to run anyway")


def critical_time_step(geometry: Geometry, law: Law, body_shapes, dt, safety) -> TimeStep:
    """Stability limit of velocity-Verlet for the stiffest contact oscillation of the scene.

    For each free body b the highest angular frequency is bounded by
        w_b^2 = n_b * k_b * (1/m_b + 1/m_p) * max(1, m_b * l_b^2 / I_min,b)
    where n_b is the number of core vertices of b (a face-to-face contact puts
    one contact point at each vertex of a face, and a body in a pile is rarely
    held by more), k_b the largest of kn and kt over the materials b may touch,
    m_p the lightest free partner (0 for supports), l_b the body's circumradius
    and I_min,b its smallest principal moment (a contact force at distance l
    drives rotation with stiffness k l^2).  The step is stable for dt < 2 / w.
    """
    nfree = int(geometry.nfree)
    mats = geometry.material
    free_mats = set(int(m) for m in mats[:nfree])
    best = (math.inf, -1, "")
    min_free_mass = {m: min(geometry.mass[b] for b in range(nfree) if mats[b] == m) for m in free_mats}
    for b in range(nfree):
        mb = geometry.mass[b]
        ib = float(np.min(geometry.inertia[b]))
        lb = geometry.core_radius[b] + geometry.radius[b]
        nb = max(1, body_shapes[b].nv)
        lever = max(1.0, mb * lb * lb / ib)
        w2_max, k_used = 0.0, 0.0
        for p in range(geometry.mass.shape[0]):
            mp = mats[p]
            if p == b:
                continue
            k = max(law.kn[mats[b], mp], law.kt[mats[b], mp])
            if k <= 0.0:
                continue
            inv_partner = 0.0 if p >= nfree else 1.0 / min_free_mass[int(mp)]
            w2 = nb * k * (1.0 / mb + inv_partner) * lever
            if w2 > w2_max:
                w2_max, k_used = w2, k
        if w2_max <= 0.0:
            continue
        crit = 2.0 / math.sqrt(w2_max)
        if crit < best[0]:
            best = (crit, b, f"body {b}: mass {mb:.4g} kg, stiffness {k_used:.4g} N/m, "
                             f"{nb} contact points, lever factor {lever:.3g}")
    crit, limiting, detail = best
    if not math.isfinite(crit):
        # nothing can touch: the step only has to resolve free flight
        crit = math.inf
        detail = "no contact can occur"
    auto = dt is None
    if auto:
        if not math.isfinite(crit):
            raise ValueError("dt = \"auto\" needs at least one possible contact; give dt explicitly")
        dt_used = safety * crit
    else:
        dt_used = float(dt)
    return TimeStep(dt=dt_used, critical=crit, auto=auto, safety=safety, limiting_body=limiting,
                    detail=detail)

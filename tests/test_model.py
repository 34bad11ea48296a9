"""The critical time step: the per-class evaluation equals the pairwise definition."""
from __future__ import annotations

import math

import numpy as np

from conftest import BRICK, BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario
from dembox.model import build_model, critical_time_step


def pairwise_critical_time_step(geometry, law, body_shapes):
    """The O(N^2) definition the model used before (issue 3): every free body against every
    other body.  Returns (critical, limiting body, detail)."""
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
    return best


def mixed_doc():
    """Three materials, four shapes (box, bevelled box, sphere, polyhedron), a material
    with a single free body (it cannot touch itself), supports of two materials, and a
    pair whose stiffness is zero in tangential direction."""
    doc = base_scenario(dt=1.0e-6)
    doc["materials"]["rock"] = {"density": 2600.0}
    doc["materials"]["steel"] = {"density": 7800.0}
    doc["shapes"]["bevelled"] = {"type": "box", "size": list(BRICK), "radius": 0.001, "bevel_deg": 2.0}
    doc["shapes"]["ball"] = {"type": "sphere", "radius": 0.01}
    doc["shapes"]["gem"] = {"type": "polyhedron", "radius": 0.002,
                            "vertices": [[0, 0, 0], [0.03, 0, 0], [0, 0.02, 0], [0, 0, 0.025], [0.02, 0.02, 0.02]]}
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    add_pair(doc, "brick", "rock", dict(kn=3.0e5, en2=0.3, kt_kn=0.0, mu=0.5))
    add_pair(doc, "rock", "rock", dict(kn=2.0e5, en2=0.3, kt_kn=1.2, mu=0.5))
    add_pair(doc, "rock", "forex", dict(kn=5.0e4, en2=0.3, kt_kn=0.5, mu=0.5))
    add_pair(doc, "steel", "forex", dict(kn=8.0e5, en2=0.9, kt_kn=0.5, mu=0.2))
    add_pair(doc, "steel", "brick", dict(kn=1.0e5, en2=0.9, kt_kn=0.5, mu=0.2))
    add_pair(doc, "steel", "rock", dict(kn=1.0e5, en2=0.9, kt_kn=0.5, mu=0.2))
    add_pair(doc, "steel", "steel", dict(kn=1.0e8, en2=0.9, kt_kn=0.0, mu=0.2))
    floor(doc)
    doc["supports"].append({"name": "wall", "type": "box", "material": "steel", "size": [0.1, 0.5, 0.5],
                            "position": [1.5, 0.25, 0.0], "radius": 0.002})
    bodies = []
    layout = [("brick", "brick"), ("bevelled", "brick"), ("ball", "rock"), ("gem", "rock"),
              ("brick", "rock"), ("ball", "steel"), ("gem", "brick"), ("bevelled", "rock")]
    for k, (shape, mat) in enumerate(layout * 3):
        bodies.append({"shape": shape, "material": mat, "position": [0.1 * k, 0.2, 0.0],
                       "orientation_deg": [10.0 * k, 5.0 * k, 0.0]})
    doc["bodies"] = bodies[:-2]
    return doc


def _shapes_of(model):
    return [model.shapes[name] for name in model.body_shape]


def test_per_class_critical_step_equals_the_pairwise_definition():
    for drop_steel in (False, True):
        doc = mixed_doc()
        if drop_steel:
            # steel now has one free body only: no steel/steel partner; rock keeps two
            doc["bodies"] = [b for k, b in enumerate(doc["bodies"]) if b["material"] != "steel" or k < 6]
        model = build_model(scenario(doc), allow_unstable_dt=True)
        got = critical_time_step(model.geometry, model.law, _shapes_of(model), 1.0e-6, 0.25)
        crit, body, detail = pairwise_critical_time_step(model.geometry, model.law, _shapes_of(model))
        assert got.critical == crit            # bit for bit
        assert got.limiting_body == body
        assert got.detail == detail
        assert model.time_step.critical == crit


def test_each_body_against_the_pairwise_definition():
    """Every body of the mixed scene limiting in turn: scale all masses but one up, so that
    each body in turn sets the step; the two evaluations agree on all of them."""
    model = build_model(scenario(mixed_doc()), allow_unstable_dt=True)
    geo = model.geometry
    shapes = _shapes_of(model)
    for b in range(model.nfree):
        mass = geo.mass.copy()
        inertia = geo.inertia.copy()
        mass[: model.nfree] *= 50.0
        inertia[: model.nfree] *= 50.0
        mass[b] /= 50.0
        inertia[b] /= 50.0
        g2 = geo._replace(mass=mass, inertia=inertia)
        got = critical_time_step(g2, model.law, shapes, None, 0.25)
        crit, body, detail = pairwise_critical_time_step(g2, model.law, shapes)
        assert (got.critical, got.limiting_body, got.detail) == (crit, body, detail)
        assert got.dt == 0.25 * crit


def test_no_possible_contact_gives_an_infinite_step():
    doc = base_scenario(dt=1.0e-4)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0, 1, 0]}]
    model = build_model(scenario(doc))
    assert model.time_step.critical == math.inf and model.time_step.limiting_body == -1
    assert model.time_step.detail == "no contact can occur"


def test_ten_thousand_bricks_give_the_step_of_two():
    """A 10 000-brick model (built through build_model: was minutes with the pairwise
    estimate, well under a second now) has the critical step of two of those bricks: the
    bound only depends on the classes of bodies."""
    doc = base_scenario(dt="auto")
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    floor(doc)
    brick = {"shape": "brick", "material": "brick"}
    doc["bodies"] = [dict(brick, position=[0.04 * (k % 100), 0.1 + 0.02 * (k // 100), 0.0])
                     for k in range(10_000)]
    big = build_model(scenario(doc))
    doc["bodies"] = doc["bodies"][:2]
    small = build_model(scenario(doc))
    assert big.nfree == 10_000
    assert big.time_step.critical == small.time_step.critical
    assert big.time_step.dt == small.time_step.dt
    assert big.time_step.limiting_body == 0 and big.time_step.detail == small.time_step.detail


def test_features_assembled_per_shape_equal_the_global_computation():
    """The Geometry's face planes and vertex neighbours, computed once per distinct shape,
    are bit for bit those of face_planes / vertex_neighbours run on the whole scene."""
    from dembox.model import face_planes, vertex_neighbours
    model = build_model(scenario(mixed_doc()), allow_unstable_dt=True)
    geo = model.geometry
    shapes = _shapes_of(model)
    verts, loops, normals, edges = [], [], [], []
    v0 = 0
    for s in shapes:
        verts.append(np.asarray(s.vertices, float).reshape(-1, 3))
        edges.append(np.asarray(s.edges, np.int64).reshape(-1, 2) + v0)
        for f in range(s.nf):
            loops.append(np.asarray(s.face_vertices[s.face_offsets[f]:s.face_offsets[f + 1]], np.int64) + v0)
        normals.append(np.asarray(s.face_normals, float).reshape(-1, 3)[: s.nf])
        v0 += s.nv
    V = np.concatenate(verts)
    offsets = np.concatenate([[0], np.cumsum([len(x) for x in loops])])
    fv = np.concatenate(loops)
    N = np.concatenate(normals)
    planes = face_planes(V, offsets, fv, N)
    nbrs = vertex_neighbours(V.shape[0], np.concatenate(edges))
    assert np.array_equal(geo.body_vertices, V) and np.array_equal(geo.face_offsets, offsets)
    assert np.array_equal(geo.face_vertex, fv) and np.array_equal(geo.body_normals, N)
    assert np.array_equal(geo.edges, np.concatenate(edges))
    for name, value in nbrs.items():
        assert np.array_equal(getattr(geo, name), value), name
    # the face planes, kept once per shape (the kernels read the shape tables): each body's
    # rows of its shape's table are those of the whole-scene computation
    for b in range(geo.shape_index.shape[0]):
        sh = geo.shape_index[b]
        f0, f1 = geo.face_start[b], geo.face_start[b + 1]
        s0 = geo.shape_face_start[sh]
        assert np.array_equal(geo.shape_face_offset[s0:s0 + f1 - f0], planes["face_offset"][f0:f1])
        e0, e1 = offsets[f0], offsets[f1]
        p0 = geo.shape_face_poly[s0]
        assert np.array_equal(geo.shape_face_edge_normal[p0:p0 + e1 - e0], planes["face_edge_normal"][e0:e1])
        assert np.array_equal(geo.shape_face_edge_offset[p0:p0 + e1 - e0], planes["face_edge_offset"][e0:e1])
    assert geo.vert_start[-1] == V.shape[0] and geo.face_start[-1] == len(loops)

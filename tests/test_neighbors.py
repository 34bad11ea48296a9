"""Verlet lists: the fast builders list exactly what a brute-force reference lists.

"No contact is ever found late" rests on two facts checked here:
* body_pairs gives every pair of free bodies whose centres are closer than
  reach_i + reach_j + skin, and every free body near a support;
* build_groups lists, for every vertex within r_i + r_j + skin of the other
  core, every face (plane and polygon margin), edge and vertex of the other
  body within that distance, and every edge pair within that distance.
The reference below is plain numpy over all feature pairs, written from those
definitions independently of the kernels (world frame, no pruning).
"""
from __future__ import annotations

import numpy as np
import pytest

from dembox.engine import broad_phase, loop
from dembox.engine import groups as group_lists
from dembox.engine.detection import (FEATURE_EDGE, FEATURE_FACE, FEATURE_VERTEX, SIDE_EDGE_EDGE,
                                     SIDE_VERTEX_OF_I)
from dembox.engine.simulation import Simulation
from dembox.model import build_model

from conftest import BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario


def _random_quat(rng):
    q = rng.normal(size=4)
    return (q / np.linalg.norm(q)).tolist()


def _heap(rng, n, spread, lattice=False):
    """n bricks with random orientations: random centres in a box of half-width
    spread (overlapping: for list tests only), or on a loose lattice above the
    floor (lattice=True: a heap that falls and piles up)."""
    doc = add_pair(add_pair(floor(base_scenario()), "brick", "forex", BRICK_SUPPORT), "brick", "brick", BRICK_BRICK)
    for k in range(n):
        if lattice:
            layer, rest = divmod(k, 6)
            p = np.array([(rest % 3 - 1) * 0.04, 0.03 + 0.04 * layer, (rest // 3 - 0.5) * 0.04])
            p += rng.uniform(-0.003, 0.003, 3)
        else:
            p = rng.uniform([-spread, 0.0, -spread], [spread, 2 * spread, spread])
        doc["bodies"].append({"shape": "brick", "material": "brick", "position": p.tolist(),
                              "orientation": _random_quat(rng)})
    sim = Simulation(build_model(scenario(doc)))
    loop.update_world_geometry(sim.model.geometry, sim.state, 0, sim.model.nbody)
    return sim


def _point_segment(p, a, c):
    e = c - a
    t = np.clip(np.dot(p - a, e) / np.dot(e, e), 0.0, 1.0)
    return np.linalg.norm(a + t * e - p)


def _segment_segment(p1, q1, p2, q2):
    # dense sampling is not exact; solve the 2-parameter problem on a grid of
    # candidates: interior stationary point plus the four clamped edges
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, b = d1 @ d1, d2 @ d2, d1 @ d2
    c, f = d1 @ r, d2 @ r
    cands = []
    den = a * e - b * b
    if den > 1e-300:
        s, t = (b * f - c * e) / den, (a * f - b * c) / den
        if 0 <= s <= 1 and 0 <= t <= 1:
            cands.append(np.linalg.norm(p1 + s * d1 - p2 - t * d2))
    cands += [_point_segment(p1, p2, q2), _point_segment(q1, p2, q2),
              _point_segment(p2, p1, q1), _point_segment(q2, p1, q1)]
    return min(cands)


def _outside_polygon(p, f, geo, wv, wn):
    """Largest distance of p outside the in-plane edge lines of face f (<= 0: p projects inside)."""
    loop_ = geo.face_vertex[geo.face_offsets[f]:geo.face_offsets[f + 1]]
    n = wn[f]
    worst = -np.inf
    for k in range(len(loop_)):
        a, c = wv[loop_[k]], wv[loop_[(k + 1) % len(loop_)]]
        m = np.cross(n, c - a)
        m /= np.linalg.norm(m)
        worst = max(worst, -np.dot(p - a, m))
    return worst


def _face_margin(p, f, geo, wv, wn):
    plane = abs(np.dot(p - wv[geo.face_vertex[geo.face_offsets[f]]], wn[f]))
    return max(plane, _outside_polygon(p, f, geo, wv, wn))


def _core_distance(p, b, geo, wv, wn):
    """Distance from p to body b's convex core (0 inside)."""
    signed = [np.dot(p - wv[geo.face_vertex[geo.face_offsets[f]]], wn[f])
              for f in range(geo.face_start[b], geo.face_start[b + 1])]
    if max(signed) <= 0.0:
        return 0.0
    d = min(_point_segment(p, wv[geo.edges[e, 0]], wv[geo.edges[e, 1]])
            for e in range(geo.edge_start[b], geo.edge_start[b + 1]))
    for f, sd in zip(range(geo.face_start[b], geo.face_start[b + 1]), signed):
        if _outside_polygon(p, f, geo, wv, wn) <= 0.0:      # projects inside the face
            d = min(d, abs(sd))
    return d


def _reference_groups(sim, i, j, reach):
    """{key: sorted list of (feature type, index)} for the pair (i, j), brute force:
    the vertices closer than reach to the other core, with every feature of that
    core within reach (faces by max(plane distance, distance outside the polygon)),
    and the edge pairs closer than reach."""
    geo = sim.model.geometry
    wv, wn = sim.state.world_vertices, sim.state.world_normals
    out, borderline = {}, False
    nvi = geo.vert_start[i + 1] - geo.vert_start[i]
    nvj = geo.vert_start[j + 1] - geo.vert_start[j]
    nej = geo.edge_start[j + 1] - geo.edge_start[j]
    for src, dst, k_offset in ((i, j, 0), (j, i, nvi)):
        for k, v in enumerate(range(geo.vert_start[src], geo.vert_start[src + 1])):
            p = wv[v]
            feats = []
            dists = [_core_distance(p, dst, geo, wv, wn)]
            if dists[0] >= reach:
                borderline |= dists[0] - reach < 1e-9
                continue
            for f in range(geo.face_start[dst], geo.face_start[dst + 1]):
                dists.append(d := _face_margin(p, f, geo, wv, wn))
                if d < reach:
                    feats.append((FEATURE_FACE, f))
            for e in range(geo.edge_start[dst], geo.edge_start[dst + 1]):
                dists.append(d := _point_segment(p, wv[geo.edges[e, 0]], wv[geo.edges[e, 1]]))
                if d < reach:
                    feats.append((FEATURE_EDGE, e))
            for w in range(geo.vert_start[dst], geo.vert_start[dst + 1]):
                dists.append(d := np.linalg.norm(wv[w] - p))
                if d < reach:
                    feats.append((FEATURE_VERTEX, w))
            borderline |= bool(np.any(np.abs(np.array(dists) - reach) < 1e-9))
            if feats:
                out[k_offset + k] = feats
    for ea in range(geo.edge_start[i], geo.edge_start[i + 1]):
        for eb in range(geo.edge_start[j], geo.edge_start[j + 1]):
            d = _segment_segment(wv[geo.edges[ea, 0]], wv[geo.edges[ea, 1]],
                                 wv[geo.edges[eb, 0]], wv[geo.edges[eb, 1]])
            borderline |= abs(d - reach) < 1e-9
            if d < reach:
                out[nvi + nvj + (ea - geo.edge_start[i]) * nej + (eb - geo.edge_start[j])] = []
    return out, borderline


def _built_groups(sim, pair_i, pair_j, workspace=None):
    st = sim.state
    lists = group_lists.build_groups(sim.model.geometry, st, sim.skin, pair_i, pair_j, workspace)
    g_i, g_j, g_key, g_side, g_vertex, g_other, g_fs, g_fe = lists[:8]
    f_type, f_index = lists.features
    geo = sim.model.geometry
    start = {FEATURE_FACE: (geo.face_start, geo.shape_face_start), FEATURE_EDGE: (geo.edge_start, geo.shape_edge_start),
             FEATURE_VERTEX: (geo.vert_start, geo.shape_vert_start)}
    groups = {}
    for g in range(len(g_i)):
        other = g_j[g] if g_side[g] == SIDE_VERTEX_OF_I else g_i[g]

        def global_index(t, k):       # the builder lists rows of the shape tables
            body_start, shape_start = start[t]
            return int(f_index[k] - shape_start[geo.shape_index[other]] + body_start[other])
        feats = [(int(f_type[k]), global_index(int(f_type[k]), k)) for k in range(g_fs[g], g_fe[g])]
        assert (g_side[g] == SIDE_EDGE_EDGE) == (len(feats) == 0)
        groups.setdefault((int(g_i[g]), int(g_j[g])), {})[int(g_key[g])] = feats
    order = list(zip(g_i.tolist(), g_j.tolist(), g_key.tolist()))
    assert order == sorted(order), "groups must be sorted by (i, j, key)"
    return groups


@pytest.mark.parametrize("skin", [0.0005, 0.012])
def test_groups_equal_the_brute_force_lists(skin):
    """Tight heap of 24 bricks on a floor: every listed pair's groups and candidate
    features equal the brute-force reference (the scratch of the one-pass builder
    overflows at the larger skins, so its fallback is checked too)."""
    rng = np.random.default_rng(7)
    sim = _heap(rng, 24, 0.025)
    sim.skin = skin
    geo = sim.model.geometry
    pair_i, pair_j = broad_phase.body_pairs(geo, sim.state.pos, sim.state.world_vertices,
                                          sim.state.world_normals, skin, sim.active)
    built = _built_groups(sim, pair_i, pair_j, group_lists.GroupWorkspace())
    checked = 0
    for i, j in zip(pair_i.tolist(), pair_j.tolist()):
        reach = geo.radius[i] + geo.radius[j] + skin
        ref, borderline = _reference_groups(sim, i, j, reach)
        if borderline:
            continue
        assert built.get((i, j), {}) == ref, (i, j)
        checked += 1
    assert checked > 0.9 * len(pair_i)
    assert sum(len(v) for v in built.values()) > 30      # a real heap, many groups


def _cores_distance(sim, i, j):
    """Distance between the cores of bodies i and j (brute force over vertices and edge pairs)."""
    geo = sim.model.geometry
    wv, wn = sim.state.world_vertices, sim.state.world_normals
    d = min(min(_core_distance(wv[v], j, geo, wv, wn) for v in range(geo.vert_start[i], geo.vert_start[i + 1])),
            min(_core_distance(wv[v], i, geo, wv, wn) for v in range(geo.vert_start[j], geo.vert_start[j + 1])))
    for ea in range(geo.edge_start[i], geo.edge_start[i + 1]):
        for eb in range(geo.edge_start[j], geo.edge_start[j + 1]):
            d = min(d, _segment_segment(wv[geo.edges[ea, 0]], wv[geo.edges[ea, 1]],
                                        wv[geo.edges[eb, 0]], wv[geo.edges[eb, 1]]))
    return d


def test_body_pairs_are_the_close_pairs():
    """Free pairs: among those whose bounding spheres are closer than reach_i + reach_j +
    skin, the oriented-box test drops only pairs whose cores are farther apart than
    r_i + r_j + skin (checked by brute force); supports: every brick within reach."""
    rng = np.random.default_rng(3)
    sim = _heap(rng, 150, 0.09)
    geo = sim.model.geometry
    nfree = sim.model.nfree
    skin = 0.004
    st = sim.state
    pair_i, pair_j = broad_phase.body_pairs(geo, st.pos, st.world_vertices, st.world_normals, skin, sim.active,
                                          st.rot)
    got = list(zip(pair_i.tolist(), pair_j.tolist()))
    assert got == sorted(got)
    reach = geo.core_radius + geo.radius
    pos = st.pos[:nfree]
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
    lim = reach[:nfree, None] + reach[None, :nfree] + skin
    spheres = {(a, b) for a, b in zip(*np.nonzero((d < lim) & (np.arange(nfree)[:, None] < np.arange(nfree))))}
    free_got = {(a, b) for a, b in got if b < nfree}
    assert free_got <= spheres
    dropped = spheres - free_got
    assert len(dropped) > 0.3 * len(spheres) and len(free_got) > 50      # elongated bricks: many false neighbours
    for a, b in dropped:
        assert _cores_distance(sim, a, b) > geo.radius[a] + geo.radius[b] + skin, (a, b)
    # without rotations (no box test) the list is exactly the sphere pairs
    pi0, pj0 = broad_phase.body_pairs(geo, st.pos, st.world_vertices, st.world_normals, skin, sim.active)
    assert {(a, b) for a, b in zip(pi0.tolist(), pj0.tolist()) if b < nfree} == spheres
    # the floor: every brick whose centre is within reach + r_floor + skin of the plane y = 0
    near_floor = set(np.nonzero(pos[:, 1] < reach[:nfree] + geo.radius[nfree] + skin)[0].tolist())
    assert {a for a, b in got if b == nfree} == near_floor


def test_lists_stay_complete_while_a_heap_collapses():
    """While 30 bricks fall and pile up, every vertex that touches another core (found
    by testing all features of that body) is in a touching contact group: the lists
    never miss a contact."""
    from dembox.engine.detection import closest_feature
    rng = np.random.default_rng(11)
    sim = _heap(rng, 30, 0.0, lattice=True)
    sim.initialise()
    geo = sim.model.geometry
    nfree = sim.model.nfree
    seen = 0
    for _ in range(40):           # 0.18 s: the heap lands and piles up
        sim.advance(500)
        st = sim.state
        c = sim.contacts_
        touching = {(int(c.body_i[g]), int(c.body_j[g]), int(c.vertex[g]))
                    for g in range(len(c.kind)) if c.kind[g] != 0 and c.side[g] != SIDE_EDGE_EDGE}
        for a in range(nfree):
            for b in range(sim.model.nbody):
                if a == b:
                    continue
                for v in range(geo.vert_start[a], geo.vert_start[a + 1]):
                    res = closest_feature(st.world_vertices[v, 0], st.world_vertices[v, 1],
                                          st.world_vertices[v, 2], b, geo, st.world_vertices, st.world_normals)
                    if res[0] == 0 or res[0] == FEATURE_VERTEX or res[2] >= geo.radius[a] + geo.radius[b] - 1e-12:
                        continue
                    if res[2] > geo.radius[a] + geo.radius[b] - 1e-9:
                        continue       # grazing: a rounding decides
                    i, j = (a, b) if a < b else (b, a)
                    assert (i, j, v) in touching, (a, b, v, res[2])
                    seen += 1
    assert seen > 50, seen


def test_the_skin_changes_the_cost_not_the_result():
    """The skin only decides how many candidates are listed and how often: a heap run
    with a 0.5 mm and a 4 mm skin ends in bit-identical positions and velocities."""
    runs = []
    for skin in (0.0005, 0.004):
        sim = _heap(np.random.default_rng(5), 18, 0.0, lattice=True)
        sim.skin = skin
        sim.initialise()
        sim.advance(30000)                # 0.27 s: the heap lands and piles up
        runs.append((sim.state.pos.copy(), sim.state.vel.copy(), sim.state.quat.copy(), sim.rebuilds,
                     sim.n_contacts))
    (p1, v1, q1, r1, n1), (p2, v2, q2, r2, n2) = runs
    assert r1 > r2 > 1                    # the small skin rebuilt more often
    assert n1 == n2 > 5
    assert np.array_equal(p1, p2) and np.array_equal(v1, v2) and np.array_equal(q1, q2)


def test_checkpoints_numbering_features_per_body_are_converted():
    """Checkpoints written before the shape tables number candidate features per body;
    restoring one gives the same lists as a current checkpoint."""
    sim = _heap(np.random.default_rng(5), 18, 0.0, lattice=True)
    sim.initialise()
    sim.advance(20000)
    ck = sim.checkpoint()
    geo, c = sim.model.geometry, sim.contacts_
    old = dict(ck)
    del old["feature_index_space"]
    findex = ck["feature_index"].copy()
    starts = {FEATURE_FACE: (geo.face_start, geo.shape_face_start), FEATURE_EDGE: (geo.edge_start, geo.shape_edge_start),
              FEATURE_VERTEX: (geo.vert_start, geo.shape_vert_start)}
    for g in range(len(c.body_i)):
        other = c.body_j[g] if c.side[g] == SIDE_VERTEX_OF_I else c.body_i[g]
        for k in range(c.feat_start[g], c.feat_stop[g]):
            body_start, shape_start = starts[int(ck["feature_type"][k])]
            findex[k] += body_start[other] - shape_start[geo.shape_index[other]]
    old["feature_index"] = findex
    assert len(findex) > 50 and not np.array_equal(findex, ck["feature_index"])
    sim.restore(old)
    assert np.array_equal(sim.features.findex, ck["feature_index"])

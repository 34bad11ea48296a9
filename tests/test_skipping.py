"""Apart contact groups are skipped between rebuilds (loop._apply_contact): the gap
bounds are lower bounds of the true feature distances, and skipping changes the cost,
never the result."""
from __future__ import annotations

import numpy as np

from dembox.engine.detection import (FEATURE_EDGE, FEATURE_FACE, SIDE_EDGE_EDGE, SIDE_VERTEX_OF_I,
                                     listed_features_distance_bound, segment_distance)

from test_neighbors import _heap, _point_segment, _segment_segment


def _polygon_distance(p, f, geo, wv, wn):
    """Distance from p to the convex polygon of face f (brute force: plane or boundary)."""
    loop_ = geo.face_vertex[geo.face_offsets[f]:geo.face_offsets[f + 1]]
    n = wn[f]
    a0 = wv[loop_[0]]
    d = np.dot(p - a0, n)
    q = p - d * n
    inside = all(np.dot(np.cross(wv[loop_[(k + 1) % len(loop_)]] - wv[loop_[k]], q - wv[loop_[k]]), n) >= 0.0
                 for k in range(len(loop_)))
    if inside:
        return abs(d)
    return min(_point_segment(p, wv[loop_[k]], wv[loop_[(k + 1) % len(loop_)]]) for k in range(len(loop_)))


def _settled_heap(n=30, steps=20000, skip=True):
    sim = _heap(np.random.default_rng(3), n, 0.0, lattice=True)
    sim.skip_apart = skip
    sim.initialise()
    sim.advance(steps)
    return sim


def test_gap_bounds_never_exceed_the_true_distances():
    sim = _settled_heap()                 # the heap landing: groups at every distance within the skin
    geo, st, c, f = sim.model.geometry, sim.state, sim.contacts_, sim.features
    wv, wn = st.world_vertices, st.world_normals
    ratios, exact = [], 0
    for g in range(len(c.body_i)):
        i, j = int(c.body_i[g]), int(c.body_j[g])
        if c.side[g] == SIDE_EDGE_EDGE:
            got = segment_distance(int(c.vertex[g]), int(c.other[g]), geo, wv)
            e, o = int(c.vertex[g]), int(c.other[g])
            ref = _segment_segment(wv[geo.edges[e, 0]], wv[geo.edges[e, 1]], wv[geo.edges[o, 0]], wv[geo.edges[o, 1]])
            assert abs(got - ref) <= 1e-12, (g, got, ref)       # exact: the clamped closest points
            continue
        other = j if c.side[g] == SIDE_VERTEX_OF_I else i
        p = wv[int(c.vertex[g])]
        R = st.rot[other]
        pb = R.T @ (p - st.pos[other])                     # the vertex in the other body's frame
        got = listed_features_distance_bound(pb[0], pb[1], pb[2], f.ftype, f.findex, int(c.feat_start[g]),
                                             int(c.feat_stop[g]), geo)
        true = _true_listed_distance(sim, g)
        assert got <= true + 1e-12, (g, got, true)           # a lower bound ...
        ratios.append(got / true if true > 0 else 1.0)
        exact += abs(got - true) <= 1e-12
    ratios = np.array(ratios)
    assert len(ratios) > 50
    # ... and a tight one: exact for vertices, edges and faces the vertex projects into
    assert exact > 0.8 * len(ratios) and np.median(ratios) > 0.999, (exact, len(ratios), np.median(ratios))


def _true_listed_distance(sim, g):
    """The true distance of vertex group g's vertex to its listed features (brute force)."""
    geo, st, c, f = sim.model.geometry, sim.state, sim.contacts_, sim.features
    wv, wn = st.world_vertices, st.world_normals
    other = int(c.body_j[g]) if c.side[g] == SIDE_VERTEX_OF_I else int(c.body_i[g])
    p = wv[int(c.vertex[g])]
    true = np.inf
    for k in range(c.feat_start[g], c.feat_stop[g]):
        t, idx = int(f.ftype[k]), int(f.findex[k])
        if t == FEATURE_FACE:
            face = idx - geo.shape_face_start[geo.shape_index[other]] + geo.face_start[other]
            true = min(true, _polygon_distance(p, face, geo, wv, wn))
        elif t == FEATURE_EDGE:
            e = idx - geo.shape_edge_start[geo.shape_index[other]] + geo.edge_start[other]
            true = min(true, _point_segment(p, wv[geo.edges[e, 0]], wv[geo.edges[e, 1]]))
        else:
            v = idx - geo.shape_vert_start[geo.shape_index[other]] + geo.vert_start[other]
            true = min(true, np.linalg.norm(wv[v] - p))
    return true


def _state(sim):
    st = sim.state
    out = {k: getattr(st, k).copy() for k in ("pos", "vel", "quat", "angmom", "force", "torque")}
    c = sim.contacts_
    out.update({"c_" + k: getattr(c, k).copy() for k in c._fields if k != "gap_ref"})
    out["energy_acc"] = sim.energy_acc.copy()
    return out


def test_skipping_changes_nothing_but_the_work():
    """A heap falling and piling up for 0.18 s, with and without skipping: bit-identical
    state, contacts and energy; in the pile at the end most apart groups are skipped."""
    a = _settled_heap(skip=False)
    b = _settled_heap(skip=True)
    sa, sb = _state(a), _state(b)
    for k in sa:
        assert sa[k].tobytes() == sb[k].tobytes(), k
    c = b.contacts_
    apart = c.kind == 0
    nfree = b.model.nfree
    p = b.pairs
    odometer = np.repeat(p.travel, np.diff(p.start))      # the pair odometer of each group
    skipped = c.gap_ref > odometer
    assert apart.sum() > 100
    assert skipped.sum() > 0.5 * apart.sum(), (skipped.sum(), apart.sum())
    assert not np.any(skipped & ~apart)


def test_checkpoints_without_gap_bounds_resume_the_same_run():
    a = _settled_heap(steps=6000)
    ck = a.checkpoint()
    old = {k: v for k, v in ck.items() if k != "contact_gap_ref"}     # written before the skipping
    b = _heap(np.random.default_rng(3), 30, 0.0, lattice=True)
    b.restore(old)
    assert np.all(np.isneginf(b.contacts_.gap_ref))
    older = {k: v for k, v in ck.items() if k != "travel"}        # gap bounds of another definition
    assert np.any(np.isfinite(ck["contact_gap_ref"]))
    b.restore(older)
    assert np.all(np.isneginf(b.contacts_.gap_ref)) and not np.any(b.travel)
    b.restore(old)
    a.advance(3000)
    b.advance(3000)
    sa, sb = _state(a), _state(b)
    for k in sa:
        assert sa[k].tobytes() == sb[k].tobytes(), k


def test_pair_blocks_summarise_their_groups_and_sum_forces_in_group_order():
    """After a settling heap: every pair block is a maximal run of one (i, j); its gap_ref
    is the smallest of its groups' and its touching count theirs (so a block passed over
    whole holds no group that would be evaluated or summed); and the force on every body
    is, bit for bit, the sum over its touching groups in increasing group order."""
    sim = _settled_heap()
    c, p = sim.contacts_, sim.pairs
    n = len(p.body_i)
    assert p.start[0] == 0 and p.start[-1] == len(c.body_i) and n > 10
    passed_over = 0
    nfree = sim.model.nfree
    for k in range(n):
        g = np.arange(p.start[k], p.start[k + 1])
        assert g.size > 0 and np.all(c.body_i[g] == p.body_i[k]) and np.all(c.body_j[g] == p.body_j[k])
        if k + 1 < n:
            assert (p.body_i[k], p.body_j[k]) != (p.body_i[k + 1], p.body_j[k + 1])
        assert p.gap_ref[k] == np.min(c.gap_ref[g]), k
        assert p.touching[k] == np.count_nonzero(c.kind[g]), k
        passed_over += p.gap_ref[k] > p.travel[k]
    assert passed_over > 0.2 * n, (passed_over, n)    # whole blocks are passed over in a pile
    st = sim.state
    for b in range(nfree):
        f = np.zeros(3)
        t = np.zeros(3)
        for g in np.flatnonzero(((c.body_i == b) | (c.body_j == b)) & (c.kind != 0)):
            s = 1.0 if c.body_i[g] == b else -1.0
            F = s * c.force[g]
            r = c.point[g] - st.pos[b]
            for k in range(3):          # the kernel's order of operations, component by component
                f[k] += F[k]
            t[0] += r[1] * F[2] - r[2] * F[1]
            t[1] += r[2] * F[0] - r[0] * F[2]
            t[2] += r[0] * F[1] - r[1] * F[0]
        assert f.tobytes() == st.force[b].tobytes() and t.tobytes() == st.torque[b].tobytes(), b


def _rotation(axis, angle):
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _interior(a0, a1, b0, b1):
    """Whether the closest points of the two segments' lines are interior to both."""
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a, e, b, c, f = d1 @ d1, d2 @ d2, d1 @ d2, d1 @ r, d2 @ r
    denom = a * e - b * b
    if denom <= 1e-10 * a * e:
        return False
    s = (b * f - c * e) / denom
    t = (a * f - b * c) / denom
    return 0.0 < s < 1.0 and 0.0 < t < 1.0


def _margin_violations(factor, n_configs=600, motions=4, seed=5):
    """Edge pairs near a crossing (the lines' closest points at -0.3..1.3 of each edge,
    0-4 mm apart), each moved `motions` times along screw paths (rotation about an axis
    through a point within 2 cm, plus a translation) whose path lengths, summed over the
    two edges' points, are `factor` times edge_interior_margin; returns (configurations
    with a margin, paths on which the closest points became interior at one of 24
    instants)."""
    from collections import namedtuple

    from dembox.engine.detection import edge_interior_margin
    G = namedtuple("G", ["edges"])
    geo = G(edges=np.array([[0, 1], [2, 3]], np.int64))
    rng = np.random.default_rng(seed)
    with_margin = bad = 0
    for _ in range(n_configs):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        v = rng.normal(size=3)
        v -= (v @ u) * u * rng.uniform(0.0, 1.0)      # any angle, a few near parallel
        v /= np.linalg.norm(v)
        la, lb = rng.uniform(0.008, 0.031, 2)
        n = np.cross(u, v)
        n /= np.linalg.norm(n)
        s_star, t_star = rng.uniform(-0.3, 1.3, 2)
        a0 = rng.normal(size=3) * 0.01
        b0 = a0 + s_star * la * u + rng.uniform(0, 0.004) * n - t_star * lb * v
        wv = np.array([a0, a0 + la * u, b0, b0 + lb * v])
        margin = edge_interior_margin(0, 1, geo, wv)
        if margin <= 0.0:
            continue
        with_margin += 1
        assert not _interior(*wv), "a margin while interior"
        for _ in range(motions):
            total = factor * margin
            share = rng.uniform(0, 1)
            moved = []
            for pts, delta in ((wv[:2], share * total), (wv[2:], (1 - share) * total)):
                centre = pts.mean(axis=0) + rng.normal(size=3) * 0.01
                axis = rng.normal(size=3)
                reach = max(np.linalg.norm(np.cross(p - centre, axis / np.linalg.norm(axis))) for p in pts)
                rot_part = rng.uniform(0, 1) * delta
                angle = rot_part / max(reach, 1e-12)          # path of a point <= |T| + angle * reach
                shift = rng.normal(size=3)
                shift *= (delta - rot_part) / np.linalg.norm(shift)
                moved.append((pts, centre, axis, angle, shift))
            for lam in np.linspace(0, 1, 24)[1:]:
                now = [centre + (pts - centre) @ _rotation(axis, lam * angle).T + lam * shift
                       for pts, centre, axis, angle, shift in moved]
                if _interior(now[0][0], now[0][1], now[1][0], now[1][1]):
                    bad += 1
                    break
    return with_margin, bad


def test_edge_interior_margin_holds_along_any_path_within_it():
    """edge_interior_margin (the travel before two edges' closest points can become
    interior to both) against random screw motions: none with the travel within the
    margin makes them interior, while travels 10 times the margin do (the bound is
    not vacuous: within a factor 10 of the motions that break it; 3 already does, rarely)."""
    with_margin, bad = _margin_violations(0.999)
    assert with_margin > 150 and bad == 0, (with_margin, bad)
    _, bad_far = _margin_violations(10.0)
    assert bad_far > 20, bad_far


def _sliding_block(skip):
    """27 bricks on a 3 x 3 x 3 lattice, 0.5 mm apart face to face (every neighbour within
    the skin: groups at every gap up to 2 mm), no gravity, no support, moving as one body
    at 1 m/s (8.9 um per step) with random relative velocities of 1 mm/s."""
    from conftest import BRICK, BRICK_BRICK, add_pair, base_scenario, scenario
    from dembox.engine.simulation import Simulation
    from dembox.model import build_model
    doc = add_pair(base_scenario(gravity=[0.0, 0.0, 0.0]), "brick", "brick", BRICK_BRICK)
    rng = np.random.default_rng(5)
    gap = 0.0005
    for a in range(3):
        for b in range(3):
            for k in range(3):
                p = [a * (BRICK[0] + gap), b * (BRICK[1] + gap), k * (BRICK[2] + gap)]
                v = np.array([1.0, 0.0, 0.0]) + rng.normal(scale=1e-3, size=3)
                doc["bodies"].append({"shape": "brick", "material": "brick", "position": p,
                                      "velocity": v.tolist()})
    sim = Simulation(build_model(scenario(doc)))
    sim.skip_apart = skip
    sim.initialise()
    return sim


def test_a_block_sliding_fast_keeps_its_apart_groups_skipped():
    """The pair odometers (loop._apart_limit) measure relative motion: in a block of
    bricks moving as one at 1 m/s, 60 steps on (no rebuild yet), the pairs' odometers are
    below 1 % of the bodies' (which grew by the 0.53 mm the bodies went), and more than
    95 % of the groups are proven apart (on the bodies' odometers, the sum of two, over
    1 mm by now, would have used up the 0.5 mm gaps of two thirds of the groups).
    Bit-identical with and without skipping."""
    a = _sliding_block(skip=False)
    b = _sliding_block(skip=True)
    rebuilds = b.rebuilds
    for sim in (a, b):
        sim.advance(60)
    assert b.rebuilds == rebuilds
    sa, sb = _state(a), _state(b)
    for k in sa:
        assert sa[k].tobytes() == sb[k].tobytes(), k
    c, p = b.contacts_, b.pairs
    nfree = b.model.nfree
    body = b.travel[:nfree, 0]
    assert body.min() > 0.5e-3
    assert p.travel.max() < 0.01 * body.min(), (p.travel.max(), body.min())
    assert np.all(c.kind == 0) and c.kind.size > 500
    skipped = c.gap_ref > np.repeat(p.travel, np.diff(p.start))
    assert skipped.sum() > 0.95 * c.kind.size, (skipped.sum(), c.kind.size)


def _stored_bound_violations(sim):
    """The groups whose stored gap bound, less their pair's odometer (what is left of it
    now, loop._apart_limit), exceeds what the group really has left: for a vertex group
    the true distance to its listed features less the radii; for an edge-edge group
    whose closest points are interior, the segment distance less the radii (a travel of
    that much straight along the common normal makes it touch).  Returns (checked,
    violations)."""
    from dembox.engine.detection import edge_edge_contact
    geo, st, c, p = sim.model.geometry, sim.state, sim.contacts_, sim.pairs
    left = c.gap_ref - np.repeat(p.travel, np.diff(p.start))
    checked, bad = 0, []
    for g in np.flatnonzero(np.isfinite(c.gap_ref) & (left > 0.0)):
        rsum = geo.radius[c.body_i[g]] + geo.radius[c.body_j[g]]
        if c.side[g] == SIDE_EDGE_EDGE:
            ok, dist = edge_edge_contact(int(c.vertex[g]), int(c.other[g]), geo, st.world_vertices)[:2]
            if not ok:
                continue
            true = dist - rsum
        else:
            true = _true_listed_distance(sim, g) - rsum
        checked += 1
        if left[g] > true + 1e-12:
            bad.append((int(g), float(left[g]), float(true)))
    return checked, bad


def test_stored_gap_bounds_hold_through_rebuilds():
    """A heap of 30 bricks falling and piling up (many list rebuilds, the gap bounds of
    the groups kept carried over each, history.transfer_history): every 250 steps
    from the landing on,
    what is left of each stored gap bound never exceeds the true gap (1e-12 m: the
    rounding of the distances)."""
    sim = _heap(np.random.default_rng(3), 30, 0.0, lattice=True)
    sim.initialise()
    sim.advance(8000)                     # falling apart on the lattice, before the landing
    checked = 0
    rebuilds = sim.rebuilds
    for _ in range(48):
        sim.advance(250)
        n, bad = _stored_bound_violations(sim)
        assert not bad, bad[:5]
        checked += n
    assert sim.rebuilds > rebuilds + 5
    assert checked > 2000, checked


def _until_rebuild(sims, limit=400):
    """Advance the simulations one step at a time, together, until the first one rebuilds
    its lists (they all do, at the same step: the same motion)."""
    start = sims[0].rebuilds
    for _ in range(limit):
        for sim in sims:
            sim.advance(1)
        if sims[0].rebuilds > start:
            assert all(sim.rebuilds == sims[0].rebuilds for sim in sims)
            return
    raise AssertionError("no rebuild")


def test_a_rebuild_keeps_the_gap_bounds_of_the_groups_it_keeps():
    """The 27-brick block at 1 m/s, just after its first list rebuild (the pair
    odometers back to 0): more than 95 % of the groups are still proven apart (with
    margins carried over from the old lists, not evaluated again), and each margin is a
    true lower bound; the run goes on bit-identical to one without skipping."""
    a = _sliding_block(skip=False)
    b = _sliding_block(skip=True)
    _until_rebuild([a, b])
    c, p = b.contacts_, b.pairs
    assert not np.any(p.travel)
    skipped = c.gap_ref > 1.0e-15
    assert np.all(c.kind == 0)
    assert skipped.sum() > 0.95 * c.kind.size, (skipped.sum(), c.kind.size)
    n, bad = _stored_bound_violations(b)
    assert not bad and n > 0.2 * c.kind.size, (n, bad[:5])     # (edge pairs not interior: unchecked)
    for sim in (a, b):
        sim.advance(50)
    sa, sb = _state(a), _state(b)
    for k in sa:
        assert sa[k].tobytes() == sb[k].tobytes(), k



def test_the_skin_changes_the_work_not_the_motion():
    """The same heap falling and piling up (0.18 s) with skins of 1.2, 2.1 and 3.2 mm:
    the lists are rebuilt at other times (about 370, 210 and 140 rebuilds), with other
    candidate groups, yet positions, orientations, velocities and angular momenta come
    out bit-identical: a group outside the contact has no force and no history wherever
    the lists put it, and the forces on a body are summed over its touching groups in
    the same order.  Energy terms agree to 1e-12 of the dissipated energy (the
    dissipation of groups dropped at a rebuild moves to the accumulators at other
    times, so it is summed in another order)."""
    runs = []
    for skin in (0.0021, 0.0012, 0.0032):
        sim = _heap(np.random.default_rng(3), 30, 0.0, lattice=True)
        sim.skin = skin
        sim.initialise()
        sim.advance(20000)
        runs.append(sim)
    base = runs[0]
    assert len({sim.rebuilds for sim in runs}) == 3
    assert runs[1].rebuilds > 1.4 * base.rebuilds and runs[2].rebuilds < 0.8 * base.rebuilds
    e0 = base.energies()
    assert e0["dissipated"] > 0.01
    for sim in runs[1:]:
        for name in ("pos", "quat", "vel", "angmom"):
            assert getattr(sim.state, name).tobytes() == getattr(base.state, name).tobytes(), name
        e = sim.energies()
        for k in e0:
            assert abs(e[k] - e0[k]) <= 1e-12 * e0["dissipated"], (k, e[k], e0[k])


def test_the_hot_copy_changes_the_work_not_the_results():
    """A heap of 30 bricks (on the parallel kernels) falling and piling up for 0.35 s, with
    the groups the last rebuild found evaluated stepped in their dense copy (Simulation,
    hot groups) and without it: bit-identical state, contact history, gap bounds and
    energy terms (the force sums visit every group in index order either way).  The copy
    is in use: in the pile it holds some of the groups, never most of them, and the
    contact arrays are whole again after every call (no stand-in left: the gap bounds
    agree too)."""
    runs = {}
    for use_hot in (True, False):
        sim = _heap(np.random.default_rng(3), 30, 0.0, lattice=True)
        sim.parallel = True
        sim.use_hot = use_hot
        sim.initialise()
        held = []
        for _ in range(80):
            sim.advance(500)
            c = sim.contacts_
            assert sim.hot.body_i.size == 0 and sim.pairs.hot_index.size == 0
            held.append((sim.hot_index.size, c.body_i.size, np.count_nonzero(c.kind)))
        state = _state(sim)
        state["gap_ref"] = sim.contacts_.gap_ref.copy()
        runs[use_hot] = (state, held, sim.energies())
    (sa, held, ea), (sb, held_cold, eb) = runs[True], runs[False]
    for k in sa:
        assert sa[k].tobytes() == sb[k].tobytes(), k
    assert ea == eb
    assert all(h == 0 for h, _, _ in held_cold)
    pile = held[60:]                                              # the last 0.09 s
    assert min(t for _, _, t in pile) > 20, pile                  # the heap touches
    assert all(0 < h < 0.5 * g for h, g, _ in pile), pile         # some groups, not most

"""Tests for dembox.blocks.jointed: a box region cut into convex blocks by joint sets.

Reference geometry comes from scipy (ConvexHull volumes, linear programs), never from
the module's own integrators."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from dembox.blocks import jointed as J
from dembox.blocks import polytope
from dembox.blocks.jointed import Cell, JointError, JointSet, cell_core, cut_region, validate_sets


def rot(ax: float, ay: float, az: float) -> np.ndarray:
    """Rotation matrix: about x, then y, then z (degrees)."""
    a, b, c = np.radians([ax, ay, az])
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    Ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    Rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


ORTHO = [JointSet(0.25, dip_deg=0.0, dip_direction_deg=0.0),
         JointSet(0.25, dip_deg=90.0, dip_direction_deg=90.0),
         JointSet(0.25, dip_deg=90.0, dip_direction_deg=0.0)]

OBLIQUE = [JointSet(0.7, dip_deg=35.0, dip_direction_deg=20.0, scatter=0.2, random_offset=True),
           JointSet(0.9, dip_deg=70.0, dip_direction_deg=140.0, scatter=0.2, random_offset=True),
           JointSet(1.1, dip_deg=80.0, dip_direction_deg=260.0, scatter=0.2, random_offset=True)]
O_CENTRE = np.array([10.0, -3.0, 4.0])
O_ROT = rot(10.0, 30.0, -5.0)
O_SIZE = np.array([3.1, 2.3, 2.7])
O_RADIUS = 0.03


def box_planes(centre, R, size):
    N = np.vstack([R.T, -R.T])
    D = np.concatenate([R.T @ centre + 0.5 * size, -R.T @ centre + 0.5 * size])
    return N, D


@pytest.fixture(scope="module")
def oblique():
    return cut_region(O_CENTRE, O_ROT, O_SIZE, OBLIQUE, seed=7, radius=O_RADIUS)


# --------------------------------------------------------------------------- conventions
def test_unit_normal_convention():
    # a plane dipping 30 degrees toward the east: its upward normal leans east (+x)
    n = JointSet(1.0, 30.0, 90.0).unit_normal()
    assert np.allclose(n, [0.5, math.sqrt(3) / 2, 0.0], atol=1e-15)
    # toward the north (-z)
    n = JointSet(1.0, 30.0, 0.0).unit_normal()
    assert np.allclose(n, [0.0, math.sqrt(3) / 2, -0.5], atol=1e-15)
    # the dip line (steepest descent, in the plane) points along the dip direction
    dip, dd = 40.0, 120.0
    n = JointSet(1.0, dip, dd).unit_normal()
    hor = np.array([math.sin(math.radians(dd)), 0.0, -math.cos(math.radians(dd))])  # azimuth dd
    dipline = math.cos(math.radians(dip)) * hor - math.sin(math.radians(dip)) * np.array([0, 1, 0])
    assert abs(n @ dipline) < 1e-15 and abs(np.linalg.norm(n) - 1) < 1e-15
    assert np.allclose(JointSet(1.0, normal=(0.0, 0.0, 2.0)).unit_normal(), [0, 0, 1])


# --------------------------------------------------------------------------- orthogonal
def test_cube_cut_into_64_cubes():
    m = cut_region([0.5, 0.5, 0.5], np.eye(3), [1.0, 1.0, 1.0], ORTHO, seed=0)
    assert len(m.cells) == 64 and m.dropped == 0 and m.dropped_volume == 0.0
    assert m.planes_per_set == (3, 3, 3)
    assert m.region_volume == 1.0
    seen = set()
    for c in m.cells:
        lo = np.round(c.vertices.min(axis=0) / 0.25).astype(int)
        expect = np.array([[lo[0] + i, lo[1] + j, lo[2] + k]
                           for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * 0.25
        grid = np.round(c.vertices / 0.25)
        got = c.vertices[np.lexsort(grid.T[::-1])]
        assert got.shape == (8, 3)
        assert np.max(np.abs(got - expect)) < 1e-12
        assert abs(c.volume - 1 / 64) < 1e-12
        assert np.max(np.abs(c.centroid - (lo + 0.5) * 0.25)) < 1e-12
        assert len(c.normals) == 6 and len(c.faces) == 6
        seen.add(tuple(lo))
    assert seen == {(i, j, k) for i in range(4) for j in range(4) for k in range(4)}
    # the documented order: lowest layer first, then x, then z
    keys = [tuple(np.round(c.centroid / 0.25 - 0.5).astype(int)) for c in m.cells]
    assert keys == sorted(keys, key=lambda t: (t[1], t[0], t[2]))


def test_cube_cores_touch_their_faces():
    r = 0.01
    m = cut_region([0.5, 0.5, 0.5], np.eye(3), [1.0, 1.0, 1.0], ORTHO, seed=0, radius=r)
    assert len(m.cells) == 64
    for c in m.cells:
        core = cell_core(c, r)
        assert core.shape == (8, 3)
        lo = c.vertices.min(axis=0)
        assert np.max(np.abs(core.min(axis=0) - (lo + r))) < 1e-12
        assert np.max(np.abs(core.max(axis=0) - (lo + 0.25 - r))) < 1e-12


def test_offset_and_touching_plane():
    # offset 0.1: planes at 0.6 + 0.25 k -> 0.1, 0.35, 0.6, 0.85 along y
    s = JointSet(0.25, 0.0, 0.0, offset=0.1)
    m = cut_region([0.5, 0.5, 0.5], np.eye(3), [1.0, 1.0, 1.0], [s], seed=0, min_volume=0.0)
    assert m.planes_per_set == (4,)
    ys = sorted({round(float(v), 12) for c in m.cells for v in c.vertices[:, 1]})
    assert ys == [0.0, 0.1, 0.35, 0.6, 0.85, 1.0]
    # a plane that only touches the region (its face y = 1) cuts nothing
    s = JointSet(0.5, 0.0, 0.0, offset=0.0)
    m = cut_region([0.5, 0.5, 0.5], np.eye(3), [1.0, 1.0, 1.0], [s], seed=0)
    assert m.planes_per_set == (1,) and len(m.cells) == 2


# --------------------------------------------------------------------------- oblique
def _aabb(c):
    return c.vertices.min(axis=0), c.vertices.max(axis=0)


def test_oblique_volumes_add_up(oblique):
    m = oblique
    assert all(k > 0 for k in m.planes_per_set)
    assert len(m.cells) > 50 and m.dropped > 0
    total = sum(c.volume for c in m.cells) + m.dropped_volume
    assert abs(total / m.region_volume - 1.0) < 1e-9
    assert m.region_volume == pytest.approx(float(np.prod(O_SIZE)), rel=1e-15)
    # the default threshold is DEFAULT_MIN_VOLUME_FRACTION of the median of all the cells' volumes
    assert 0.0 < m.min_volume < 0.05 * max(c.volume for c in m.cells)
    assert all(c.volume >= m.min_volume for c in m.cells)


def test_oblique_cells_convex_exact_and_inside(oblique):
    tol = J.REL_TOL * float(np.max(O_SIZE)) * (1 + 1e-6)
    BN, BD = box_planes(O_CENTRE, O_ROT, O_SIZE)
    for c in oblique.cells:
        V = c.vertices
        # inside the region
        assert np.all(V @ BN.T <= BD + tol)
        # inside its own half-spaces; every plane holds a face (>= 3 corners), none twice
        S = V @ c.normals.T - c.offsets
        assert np.all(S <= tol)
        on = np.abs(S) <= tol
        assert np.all(on.sum(axis=0) >= 3)
        for k, loop in enumerate(c.faces):
            assert np.all(on[list(loop), k])
        assert np.allclose(np.linalg.norm(c.normals, axis=1), 1.0, atol=1e-14)
        for a in range(len(c.normals)):
            for b in range(a):
                assert not (np.max(np.abs(c.normals[a] - c.normals[b])) < 1e-9
                            and abs(c.offsets[a] - c.offsets[b]) < tol)
        # convex and exact: every vertex is a corner of the hull, the volumes agree
        hull = ConvexHull(V)
        assert len(hull.vertices) == len(V)
        assert abs(hull.volume - c.volume) <= 1e-9 * c.volume
        # centroid inside, at the mass centre of the hull's tetrahedra about a vertex
        T = V[hull.simplices] - V[0]
        w = np.einsum("ij,ij->i", T[:, 0], np.cross(T[:, 1], T[:, 2]))
        ref = V[0] + (np.abs(w) @ T.sum(axis=1)) / (4 * np.abs(w).sum())
        assert np.max(np.abs(ref - c.centroid)) < 1e-9 * float(np.max(O_SIZE))
        # faces counter-clockwise seen from outside (Newell normal along the plane normal)
        for k, loop in enumerate(c.faces):
            P = V[list(loop)]
            nw = np.sum(np.cross(P, np.roll(P, -1, axis=0)), axis=0)
            assert nw @ c.normals[k] > 0


def _separated(a: Cell, b: Cell, tol: float) -> bool:
    for x, y in ((a, b), (b, a)):
        S = y.vertices @ x.normals.T - x.offsets          # y's corners against x's planes
        if np.any(np.min(S, axis=0) >= -tol):
            return True
    return False


def test_oblique_cells_do_not_overlap(oblique):
    L = float(np.max(O_SIZE))
    tol = J.REL_TOL * L * (1 + 1e-6)
    cells = oblique.cells
    boxes = [_aabb(c) for c in cells]
    pairs = 0
    for i in range(len(cells)):
        for j in range(i):
            (la, ha), (lb, hb) = boxes[i], boxes[j]
            if np.any(la > hb + tol) or np.any(lb > ha + tol):
                continue
            pairs += 1
            if _separated(cells[i], cells[j], tol):
                continue
            N = np.vstack([cells[i].normals, cells[j].normals])
            D = np.concatenate([cells[i].offsets, cells[j].offsets])
            res = linprog([0, 0, 0, -1], A_ub=np.hstack([N, np.ones((len(N), 1))]), b_ub=D,
                          bounds=[(None, None)] * 4, method="highs")
            assert res.status == 0 and res.x[3] <= 1e-9 * L, (i, j, res.x[3])
    assert pairs > len(cells)        # the test did compare neighbours


def test_oblique_cores(oblique):
    r = O_RADIUS
    touched_pairs = 0
    plane_touch: dict = {}
    for ci, c in enumerate(oblique.cells):
        core = cell_core(c, r)
        N, D = c.normals, c.offsets
        # the documented definition (cell_core may skip the linear programme)
        ref = polytope.vertices_of(N, D - r, size=polytope.extent(c.vertices))
        assert len(ref) == len(core)
        assert max(np.min(np.max(np.abs(core - v), axis=1)) for v in ref) < 1e-12
        # core (+) ball(r) inside the cell: every core vertex >= r inside each face plane
        dist = D[None, :] - core @ N.T
        assert np.all(dist >= r - 1e-12)
        # the vertex set is the whole eroded polytope: its support along every face
        # normal is the linear programme's
        for k in range(len(N)):
            res = linprog(-N[k], A_ub=N, b_ub=D - r, bounds=[(None, None)] * 3, method="highs")
            assert res.status == 0
            assert abs(-res.fun - float(np.max(core @ N[k]))) < 1e-9
        # the planes the core keeps: the core touches them (distance r)
        touch = np.abs(dist.min(axis=0) - r) <= 1e-12
        assert touch.sum() >= 4
        # every face plane of the core's hull is a cell plane moved inward by r
        hull = ConvexHull(core)
        for eq in hull.equations:
            n, d = eq[:3], -eq[3]
            k = int(np.argmax(N @ n))
            assert np.max(np.abs(N[k] - n)) < 1e-6 and abs((D[k] - r) - d) < 1e-9
        for k in np.flatnonzero(touch):
            key = (tuple(np.round(N[k] * 1e9).astype(np.int64)), round(float(D[k]) * 1e9))
            plane_touch.setdefault(key, []).append((ci, float(np.max(core @ N[k]))))
    # zero gap: two blocks on either side of a shared joint face, both touching it,
    # have cores exactly 2 r apart across it (their swept surfaces meet in the plane)
    for key, lst in plane_touch.items():
        okey = (tuple(-v for v in key[0]), -key[1])
        for ci, hi in lst:
            for cj, hj in plane_touch.get(okey, []):
                # hi = d - r on one side, hj = -d - r on the other: hi + hj = -2 r
                assert abs((hi + hj) + 2 * r) < 1e-12
                touched_pairs += 1
    assert touched_pairs > len(oblique.cells)


def test_radius_drops_thin_cells():
    m0 = cut_region(O_CENTRE, O_ROT, O_SIZE, OBLIQUE, seed=7, radius=0.0, min_volume=0.0)
    r = 0.15
    m1 = cut_region(O_CENTRE, O_ROT, O_SIZE, OBLIQUE, seed=7, radius=r, min_volume=0.0)
    assert len(m0.cells) + m0.dropped == len(m1.cells) + m1.dropped
    assert m1.dropped > m0.dropped
    for c in m1.cells:
        res = linprog([0, 0, 0, -1], A_ub=np.hstack([c.normals, np.ones((len(c.normals), 1))]),
                      b_ub=c.offsets, bounds=[(None, None)] * 4, method="highs")
        assert res.x[3] > r
    kept = {tuple(np.round(c.centroid, 9)) for c in m1.cells}
    thin = [c for c in m0.cells if tuple(np.round(c.centroid, 9)) not in kept]
    assert len(thin) == m1.dropped - m0.dropped
    for c in thin:
        res = linprog([0, 0, 0, -1], A_ub=np.hstack([c.normals, np.ones((len(c.normals), 1))]),
                      b_ub=c.offsets, bounds=[(None, None)] * 4, method="highs")
        assert res.x[3] <= r * (1 + 1e-5)
        with pytest.raises(JointError) as e:
            cell_core(c, r)
        assert e.value.key == "radius"


def test_cuts_through_vertices_and_edges():
    # a third set through the grid's vertices and edges: many corners exactly on planes
    sets = [JointSet(0.25, 90.0, 90.0), JointSet(0.25, 0.0, 0.0),
            JointSet(0.25 / math.sqrt(2), normal=(1.0, 1.0, 0.0)),
            JointSet(0.25 / math.sqrt(2), normal=(0.0, 1.0, 1.0))]
    m = cut_region([0.5, 0.5, 0.5], np.eye(3), [1.0, 1.0, 1.0], sets, seed=0, min_volume=0.0)
    assert m.dropped == 0
    assert abs(sum(c.volume for c in m.cells) - 1.0) < 1e-12
    for c in m.cells:
        hull = ConvexHull(c.vertices)
        assert len(hull.vertices) == len(c.vertices)
        assert abs(hull.volume - c.volume) < 1e-12
    # the first two sets and the (1, 1, 0) set cut each 0.25 column in 2 triangular
    # prisms; the (0, 1, 1) set cuts those again
    assert len(m.cells) > 128


def test_fallback_matches_edge_walk():
    # the half-space path (used for degenerate cuts) gives the same box cell
    planes = J._Planes()
    R = O_ROT
    keys = []
    for j in range(3):
        a = R[:, j]
        keys.append((planes.add(a, float(a @ O_CENTRE) + 0.5 * O_SIZE[j]), 1))
        keys.append((planes.add(-a, float(-a @ O_CENTRE) + 0.5 * O_SIZE[j]), 1))
    V, faces = J._cell_from_planes(keys, planes, 1e-9)
    vol, cen, area = J._volumes([(V, faces)])
    assert abs(vol[0] - np.prod(O_SIZE)) < 1e-12 * np.prod(O_SIZE)
    assert np.max(np.abs(cen[0] - O_CENTRE)) < 1e-12
    s = O_SIZE
    assert abs(area[0] - 2 * (s[0] * s[1] + s[1] * s[2] + s[0] * s[2])) < 1e-12


def test_fallback_path_in_cut(monkeypatch):
    # every cut through the half-space path: the same 64 cubes
    real = J._split

    def always_fallback(V, faces, n, d, cut_id, tol, stats):
        res = real(V, faces, n, d, cut_id, tol, stats)
        return None if res is None else "fallback"

    monkeypatch.setattr(J, "_split", always_fallback)
    m = cut_region([0.5, 0.5, 0.5], np.eye(3), [1.0, 1.0, 1.0], ORTHO, seed=0)
    assert len(m.cells) == 64 and m.dropped == 0
    for c in m.cells:
        assert len(c.vertices) == 8 and len(c.normals) == 6
        assert abs(c.volume - 1 / 64) < 1e-12


# --------------------------------------------------------------------------- determinism
def _bits(m):
    return [(c.vertices.tobytes(), c.normals.tobytes(), c.offsets.tobytes()) for c in m.cells]


def test_same_seed_bit_identical_other_seed_differs(oblique):
    again = cut_region(O_CENTRE, O_ROT, O_SIZE, OBLIQUE, seed=7, radius=O_RADIUS)
    assert _bits(again) == _bits(oblique)
    other = cut_region(O_CENTRE, O_ROT, O_SIZE, OBLIQUE, seed=8, radius=O_RADIUS)
    assert _bits(other) != _bits(oblique)
    # random_offset alone (no scatter) also follows the seed
    s = [JointSet(0.3, 0.0, 0.0, random_offset=True)]
    a = cut_region([0, 0, 0], np.eye(3), [1, 1, 1], s, seed=1)
    b = cut_region([0, 0, 0], np.eye(3), [1, 1, 1], s, seed=2)
    assert _bits(a) != _bits(b) and _bits(a) == _bits(cut_region([0, 0, 0], np.eye(3), [1, 1, 1], s, seed=1))


def test_scatter_spacings_in_range():
    s = JointSet(0.1, 0.0, 0.0, scatter=0.3)
    m = cut_region([0, 0, 0], np.eye(3), [1, 5, 1], [s], seed=3, min_volume=0.0)
    ys = np.array(sorted({round(float(v), 12) for c in m.cells for v in c.vertices[:, 1]}))
    gaps = np.diff(ys[1:-1])
    assert len(gaps) > 30
    assert np.all(gaps >= 0.1 * 0.7 - 1e-12) and np.all(gaps <= 0.1 * 1.3 + 1e-12)
    assert np.std(gaps) > 0.01


# --------------------------------------------------------------------------- validation
GOOD = [JointSet(0.25, 0.0, 0.0), JointSet(0.25, 90.0, 90.0)]


@pytest.mark.parametrize("sets, size, key", [
    ([JointSet(0.0, 10.0, 0.0)], [1, 1, 1], "joints[0].spacing"),
    ([JointSet(0.25, 10.0, 0.0), JointSet(-1.0, 50.0, 0.0)], [1, 1, 1], "joints[1].spacing"),
    ([JointSet(float("nan"), 10.0, 0.0)], [1, 1, 1], "joints[0].spacing"),
    ([JointSet(1.5, 0.0, 0.0)], [2, 1, 2], "joints[0].spacing"),            # extent 1 m along y
    ([JointSet(0.3, 95.0, 0.0)], [1, 1, 1], "joints[0].dip"),
    ([JointSet(0.3, -1.0, 0.0)], [1, 1, 1], "joints[0].dip"),
    ([JointSet(0.3, float("inf"), 0.0)], [1, 1, 1], "joints[0].dip"),
    ([JointSet(0.3)], [1, 1, 1], "joints[0].dip"),
    ([JointSet(0.3, 30.0, 360.0)], [1, 1, 1], "joints[0].dip_direction"),
    ([JointSet(0.3, 30.0, -5.0)], [1, 1, 1], "joints[0].dip_direction"),
    ([JointSet(0.3, 30.0, None)], [1, 1, 1], "joints[0].dip_direction"),
    ([JointSet(0.3, normal=(0.0, 0.0, 0.0))], [1, 1, 1], "joints[0].normal"),
    ([JointSet(0.3, normal=(0.0, float("nan"), 1.0))], [1, 1, 1], "joints[0].normal"),
    ([JointSet(0.3, 30.0, 10.0, normal=(0.0, 1.0, 0.0))], [1, 1, 1], "joints[0].normal"),
    ([JointSet(0.3, 0.0, 0.0, scatter=0.5)], [1, 1, 1], "joints[0].scatter"),
    ([JointSet(0.3, 0.0, 0.0, scatter=-0.1)], [1, 1, 1], "joints[0].scatter"),
    ([JointSet(0.3, 0.0, 0.0, offset=float("nan"))], [1, 1, 1], "joints[0].offset"),
    ([JointSet(0.3, 10.0, 0.0), JointSet(0.3, 50.0, 0.0), JointSet(0.4, 10.5, 0.2)], [1, 1, 1],
     "joints[2].dip"),
    ([JointSet(0.3, 30.0, 0.0), JointSet(0.3, normal=(0.0, -0.866, 0.5))], [1, 1, 1], "joints[1].normal"),
    (GOOD, [1, 0, 1], "region.size"),
    (GOOD, [1, float("inf"), 1], "region.size"),
    (GOOD, [1, 1], "region.size"),
])
def test_validation_keys(sets, size, key):
    with pytest.raises(JointError) as e:
        validate_sets(sets, size)
    assert e.value.key == key
    assert str(e.value).startswith(f"{key}: expected ")
    with pytest.raises(JointError) as e2:
        cut_region([0, 0, 0], np.eye(3), size, sets, seed=0)
    assert e2.value.key == key


def test_validation_messages():
    with pytest.raises(JointError) as e:
        validate_sets([JointSet(0.3, 10.0, 0.0), JointSet(0.3, 10.5, 0.0)], [1, 1, 1])
    assert "joints[0]" in str(e.value) and "joints[1]" in str(e.value)
    with pytest.raises(JointError) as e:
        validate_sets([JointSet(1.5, 0.0, 0.0)], [2, 1, 2])
    assert "1 m" in e.value.expected
    # the extent along a rotated region's normal: a 45-degree rotation widens it
    validate_sets([JointSet(1.3, 0.0, 0.0)], [1, 1, 1], rotation=rot(45.0, 0.0, 0.0))
    validate_sets(GOOD, [1, 1, 1])


@pytest.mark.parametrize("kwargs, key", [
    (dict(min_volume=-1.0), "min_volume"),
    (dict(min_volume=float("nan")), "min_volume"),
    (dict(radius=-0.1), "radius"),
    (dict(seed=-1), "seed"),
    (dict(seed=1.5), "seed"),
    (dict(centre=[0, float("nan"), 0]), "region.centre"),
    (dict(rotation=np.diag([1.0, 1.0, -1.0])), "region.rotation"),
    (dict(rotation=2 * np.eye(3)), "region.rotation"),
])
def test_cut_region_argument_keys(kwargs, key):
    args = dict(centre=[0, 0, 0], rotation=np.eye(3), size=[1, 1, 1], sets=GOOD, seed=0)
    args.update(kwargs)
    with pytest.raises(JointError) as e:
        cut_region(**args)
    assert e.value.key == key


def test_joint_error_pickles():
    import pickle
    e = JointError("a", "b", "joints[0].dip")
    f = pickle.loads(pickle.dumps(e))
    assert (f.expected, f.found, f.key, str(f)) == ("a", "b", "joints[0].dip", str(e))

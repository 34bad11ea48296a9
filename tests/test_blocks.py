"""dembox.blocks: blocks from meshes, point clouds, Rockable libraries and random rocks.

Pure numpy / scipy / trimesh (no Numba-compiled engine code).  Every file is written in
tmp_path.  Tolerances: 1e-12 relative where the result is exact up to rounding (erosion of a
box, .shp round trips through 17-digit decimals); physics bounds otherwise, justified where
they are used.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from dembox.blocks import (Block, BlockError, ShpShape, mesh_block, points_block, random_rock, read_shp,
                           rockable_block, shp_from_shape, write_shp)
from dembox.blocks import polytope, simplify
from dembox.shapes import box_shape, polyhedron_shape, sphere_shape

SIZE = (0.2, 0.1, 0.05)
R = 0.002
EXACT = 1e-12


# --------------------------------------------------------------------------- helpers
def _box_mesh(size, offset=(0.0, 0.0, 0.0)):
    """(vertices (8, 3), quad faces wound outward) of an axis-aligned box."""
    h = np.asarray(size, float) / 2.0
    s = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                  [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    quads = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 4, 7, 3]]
    return s * h + np.asarray(offset, float), quads


def _write_obj(path, V, faces, extra=""):
    with open(path, "w") as fh:
        fh.write("# a box\no box\n" + extra)
        for v in V:
            fh.write("v %r %r %r\n" % tuple(float(x) for x in v))
        for f in faces:
            fh.write("f " + " ".join(str(i + 1) for i in f) + "\n")


def _trimesh_box(size):
    import trimesh

    V, quads = _box_mesh(size)
    tris = [[q[0], q[k], q[k + 1]] for q in quads for k in (1, 2)]
    return trimesh.Trimesh(vertices=V, faces=tris, process=False)


def _same_mass(shape, ref, offset=(0.0, 0.0, 0.0)):
    size = float(np.max(np.abs(ref.vertices))) + ref.radius
    assert shape.volume == pytest.approx(ref.volume, rel=EXACT)
    assert np.allclose(shape.frame_offset, offset, rtol=0.0, atol=EXACT * size)
    assert np.allclose(np.sort(shape.inertia_unit), np.sort(ref.inertia_unit), rtol=EXACT, atol=0.0)


def _fibonacci(n, radius=1.0):
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    th = math.pi * (1.0 + 5.0 ** 0.5) * i
    return radius * np.c_[np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)]


def _sphere_cloud(n, radius, seed):
    P = np.random.default_rng(seed).standard_normal((n, 3))
    return radius * P / np.linalg.norm(P, axis=1, keepdims=True)


# --------------------------------------------------------------------------- meshes of a box
def test_box_meshes_give_box_shape(tmp_path):
    """A box mesh of outer size SIZE eroded by R is box_shape(SIZE, R): the hull's face planes
    moved inward by R are the box core's faces, so volume, centre of mass and principal moments
    agree to rounding.  Binary STL / PLY store float32: they are written in mm (exact in
    float32) and read with scale = 1e-3."""
    ref = box_shape("b", SIZE, R)
    mm = _trimesh_box(np.array(SIZE) * 1000.0)
    m = _trimesh_box(SIZE)
    (tmp_path / "bin.stl").write_bytes(mm.export(file_type="stl"))
    (tmp_path / "asc.stl").write_text(m.export(file_type="stl_ascii"))
    (tmp_path / "bin.ply").write_bytes(mm.export(file_type="ply", encoding="binary"))
    (tmp_path / "asc.ply").write_bytes(m.export(file_type="ply", encoding="ascii"))
    V, quads = _box_mesh(SIZE)
    _write_obj(tmp_path / "box.obj", V, quads)
    cases = [("bin.stl", 1e-3), ("asc.stl", 1.0), ("bin.ply", 1e-3), ("box.obj", 1.0)]
    for name, scale in cases:
        b = mesh_block(tmp_path / name, R, scale=scale)
        assert isinstance(b, Block) and b.source == "mesh" and b.faces is None
        assert b.file.endswith(name) and len(b.sha256) == 64
        assert len(b.vertices) == 8 and b.input_vertices == 8
        assert b.hull_volume == pytest.approx(0.2 * 0.1 * 0.05, rel=EXACT)
        assert b.mesh_volume == pytest.approx(0.2 * 0.1 * 0.05, rel=EXACT)     # closed mesh
        assert b.warnings == () and b.simplified_volume_error == 0.0
        _same_mass(polyhedron_shape("b", b.vertices, None, b.radius), ref)
    # ASCII PLY (trimesh writes float32 text): 1e-7
    b = mesh_block(tmp_path / "asc.ply", R)
    s = polyhedron_shape("b", b.vertices, None, b.radius)
    assert s.volume == pytest.approx(ref.volume, rel=1e-6)


def test_translated_open_box_mesh(tmp_path):
    """Only the vertices matter: an open mesh (a box without its top) gives the same block;
    the centre of mass is where the box is."""
    off = (1.5, -2.0, 0.25)
    V, quads = _box_mesh(SIZE, off)
    _write_obj(tmp_path / "open.obj", V, quads[:-1])
    b = mesh_block(tmp_path / "open.obj", R)
    assert b.mesh_volume is None and any("open" in n for n in b.notes)
    _same_mass(polyhedron_shape("b", b.vertices, None, b.radius), box_shape("b", SIZE, R), off)


def test_non_convex_mesh_warns(tmp_path):
    """A unit cube whose top is dented by a pyramid of depth h: enclosed volume 1 - h / 3
    exactly (trimesh), hull volume 1.  h = 0.9: the hull has 43 % more volume -> a warning;
    h = 0.15: 5 % -> none."""
    for depth, warned in ((0.9, True), (0.15, False)):
        V, quads = _box_mesh((1.0, 1.0, 1.0))
        V = np.vstack([V, [0.0, 0.0, 0.5 - depth]])
        faces = [q for q in quads if q != [4, 5, 6, 7]] + [[4, 5, 8], [5, 6, 8], [6, 7, 8], [7, 4, 8]]
        _write_obj(tmp_path / "dent.obj", V, faces)
        b = mesh_block(tmp_path / "dent.obj", 0.01)
        assert b.mesh_volume == pytest.approx(1.0 - depth / 3.0, rel=1e-12)
        assert b.hull_volume == pytest.approx(1.0, rel=1e-12)
        assert bool(b.warnings) == warned
        if warned:
            assert "strongly non-convex" in b.warnings[0] and "43 %" in b.warnings[0]
            assert str(tmp_path / "dent.obj") in b.warnings[0]


# --------------------------------------------------------------------------- point clouds
def test_point_cloud_formats(tmp_path):
    """The same box corners (plus interior points and colour columns) as CSV with a header,
    whitespace XYZ, comma TXT and ASCII / binary PLY: all give box_shape."""
    import trimesh

    ref = box_shape("b", SIZE, R)
    V, _ = _box_mesh(SIZE)
    inner = np.random.default_rng(0).uniform(-0.02, 0.02, (20, 3))
    P = np.vstack([inner, V])
    rgb = np.random.default_rng(1).integers(0, 256, (len(P), 3)).tolist()
    pts = P.tolist()
    with open(tmp_path / "p.csv", "w") as fh:
        fh.write("r,z,x,y\n")                              # header: columns by name
        for p, c in zip(pts, rgb):
            fh.write(f"{c[0]},{p[2]!r},{p[0]!r},{p[1]!r}\n")
    with open(tmp_path / "p.xyz", "w") as fh:
        fh.write("# scan export\n")
        for p, c in zip(pts, rgb):
            fh.write(f"{p[0]!r} {p[1]!r}\t{p[2]!r} {c[0]} {c[1]} {c[2]}\n\n")
    with open(tmp_path / "p.txt", "w") as fh:
        for p in pts:
            fh.write(f"{p[0]!r}, {p[1]!r}, {p[2]!r}\n")
    pc = trimesh.PointCloud(P * 1000.0)
    (tmp_path / "p.ply").write_bytes(pc.export(file_type="ply", encoding="binary"))
    for name, scale in (("p.csv", 1.0), ("p.xyz", 1.0), ("p.txt", 1.0), ("p.ply", 1e-3)):
        b = points_block(tmp_path / name, R, scale=scale)
        assert b.source == "points" and b.mesh_volume is None and b.input_vertices == 8
        _same_mass(polyhedron_shape("b", b.vertices, None, b.radius), ref)


def test_sphere_hull_converges(tmp_path):
    """The hull of N quasi-uniform (Fibonacci) points on a sphere of radius a, through
    points_block with a negligible radius (1e-6 a).  Each of the ~2N near-equilateral hull
    triangles, of area A = 2 pi a^2 / N and circumradius rho (rho^2 = 4A / 3 sqrt 3), cuts
    off a cap of mean height 3 rho^2 / 8a: the volume deficit is sum A 3 rho^2 / 8a
    = 4 pi^2 a^3 / (sqrt 3 N), i.e. dV/V = sqrt(3) pi / N = 5.44 / N.  The missing mass sits
    at the surface, where it carries (2/3) a^2 of inertia per unit mass against (2/5) a^2
    for the ball: dI/I = (5/3) dV/V.  Asserted: N dV/V within [0.95, 1.15] x sqrt(3) pi,
    dI/I within 5 % of (5/3) dV/V (N >= 200), and both errors decreasing with N."""
    a = 0.1
    V_ball = 4.0 / 3.0 * math.pi * a ** 3
    I_ball = 0.4 * V_ball * a * a
    prev = (1.0, 1.0)
    for n in (50, 200, 1000, 5000):
        np.savetxt(tmp_path / "s.xyz", _fibonacci(n, a))
        b = points_block(tmp_path / "s.xyz", 1e-6 * a)
        vol, com, moments = simplify.swept_inertia(b.vertices, b.radius)
        ev = 1.0 - vol / V_ball
        ei = 1.0 - moments / I_ball
        assert 0.95 * math.sqrt(3) * math.pi <= n * ev <= 1.15 * math.sqrt(3) * math.pi, (n, n * ev)
        if n >= 200:                                       # asymptotic: not yet at N = 50 (5 % off)
            assert np.all(np.abs(ei / (5.0 / 3.0 * ev) - 1.0) < 0.05), (n, ei, ev)
        assert np.linalg.norm(com) < 1e-3 * a
        assert ev < prev[0] and np.all(ei < prev[1])
        prev = (ev, ei)
        if n == 1000:                                      # the engine's own integrator agrees
            s = polyhedron_shape("s", b.vertices, None, b.radius)
            assert s.volume == pytest.approx(vol, rel=1e-10)
            assert np.allclose(np.sort(s.inertia_unit), moments, rtol=1e-10)


def test_vectorized_mass_properties_match_shapes():
    """simplify.swept_mass_properties_hull (vectorized over the hull's triangles) is
    dembox.shapes.swept_mass_properties: same decomposition, agreement to rounding."""
    rng = np.random.default_rng(5)
    P = rng.standard_normal((200, 3)) * [0.3, 0.2, 0.1] + [1.0, -0.5, 0.2]
    for r in (0.001, 0.05):
        vol, c, J = simplify.swept_mass_properties_hull(P, r)
        s = polyhedron_shape("x", P, None, r)
        assert vol == pytest.approx(s.volume, rel=EXACT)
        assert np.allclose(c, s.frame_offset, rtol=0.0, atol=EXACT)
        assert np.allclose(np.linalg.eigvalsh(J), np.sort(s.inertia_unit), rtol=1e-11)
        assert simplify.swept_volume(P, r) == pytest.approx(s.volume, rel=EXACT)    # Steiner


# --------------------------------------------------------------------------- erosion (polytope)
def test_erosion_keeps_face_planes():
    """Erosion moves every hull plane inward by r: an octahedron (4 faces per vertex) stays an
    octahedron (its eroded planes still meet at 6 points); a cube given with repeated and
    interior points gives the 8 core corners.  An irregular hull's vertices of degree k split
    into k - 2 core vertices; every core vertex lies at distance >= r inside all hull planes
    (with equality on its own planes)."""
    octa = np.vstack([np.eye(3), -np.eye(3)])
    C = polytope.erode(octa, 0.1)
    assert len(C) == 6
    assert np.allclose(np.sort(np.abs(C).max(axis=1)), 1.0 - 0.1 * math.sqrt(3.0), atol=1e-12)
    V, _ = _box_mesh(SIZE)
    P = np.vstack([V, V, np.zeros((3, 3))])
    C = polytope.erode(P, R)
    assert len(C) == 8 and np.allclose(np.abs(C), np.array(SIZE) / 2 - R, rtol=0, atol=1e-15)
    H = _sphere_cloud(300, 1.0, 2)
    N, d = polytope.hull_planes(H)
    C = polytope.erode(H, 0.05)
    gap = d[None, :] - C @ N.T
    assert gap.min() > 0.05 - 1e-9
    assert np.allclose(np.sort(gap, axis=1)[:, :3], 0.05, atol=1e-9)      # each on >= 3 planes


# --------------------------------------------------------------------------- simplification
def _brute_greedy(P, m):
    from scipy.spatial import ConvexHull

    alive = list(range(len(P)))
    while len(alive) > m:
        vol = ConvexHull(P[alive]).volume
        losses = [vol - ConvexHull(P[alive[:i] + alive[i + 1:]]).volume for i in range(len(alive))]
        alive.pop(int(np.argmin(losses)))
    return sorted(alive)


def test_greedy_removal_is_exact():
    """The local priority vol(hull(N(v) + v)) - vol(hull(N(v))) is the exact loss, so the
    eager greedy removes the same vertices as a brute-force greedy on whole hulls, and the
    summed priorities equal the volume lost; the lazy variant loses within 1 % as much."""
    from scipy.spatial import ConvexHull

    P = _sphere_cloud(60, 1.0, 3) * [1.0, 0.7, 0.5]
    eager = simplify.reduce_hull(P, 20, lazy=False)
    assert sorted(eager.kept.tolist()) == _brute_greedy(P, 20)
    lost = ConvexHull(P).volume - ConvexHull(eager.vertices).volume
    assert eager.lost_volume == pytest.approx(lost, rel=1e-9)
    lazy = simplify.reduce_hull(P, 20)
    assert len(lazy.vertices) == 20
    assert lazy.lost_volume == pytest.approx(lost, rel=0.01)


def test_simplified_sphere_cloud(tmp_path):
    """2000 points on a sphere (a = 0.1 m, r = 2 mm), core simplified to 40 vertices: the
    greedy loses ~15 % of the swept volume (a 40-vertex polytope inscribed in a ball lacks
    about sqrt(3) pi / 40 = 14 % of its volume), so the core is rescaled to restore it; the
    result has <= 40 vertices and its swept volume (measured independently by
    dembox.shapes) is within 2 % of the unsimplified one.  600 points simplified to 300: the
    loss, about 6 (1/300 - 1/600) = 1 %, is below 2 %: no rescaling."""
    np.savetxt(tmp_path / "cloud.csv", _sphere_cloud(2000, 0.1, 4), delimiter=",", header="x,y,z", comments="")
    full = points_block(tmp_path / "cloud.csv", 0.002)
    V_full = simplify.swept_volume(full.vertices, 0.002)
    b = points_block(tmp_path / "cloud.csv", 0.002, max_vertices=40)
    assert len(b.vertices) <= 40 and b.input_vertices == 2000
    s = polyhedron_shape("rock", b.vertices, None, b.radius)
    assert abs(s.volume / V_full - 1.0) < 0.02
    assert abs(b.simplified_volume_error) < 0.02
    # (the unsimplified block's core has its near-coincident vertices merged, block.clean_core:
    # that moves its volume by under 1e-6, the error is against the core before the merge)
    assert s.volume / V_full - 1.0 == pytest.approx(b.simplified_volume_error, abs=1e-5)
    text = "\n".join(b.notes)
    assert f"-> {len(b.vertices)} core vertices" in text and "simplified: " in text
    assert "volume restored" in text and "principal moments" in text and " m from the simplified core" in text
    np.savetxt(tmp_path / "small.xyz", _sphere_cloud(600, 0.1, 5))
    b300 = points_block(tmp_path / "small.xyz", 0.002, max_vertices=300)
    assert len(b300.vertices) <= 300
    assert -0.02 < b300.simplified_volume_error < -0.003
    assert not any("volume restored" in n for n in b300.notes)


# --------------------------------------------------------------------------- Rockable .shp
def test_shp_round_trip(tmp_path):
    """write_shp(shp_from_shape(...)) then read_shp / rockable_block: the same numbers (17
    significant digits round-trip doubles exactly) and the same mass properties; the layout
    is Rockable's Shape::write (keyword order, one value set per line)."""
    brick = box_shape("brick", SIZE, R)
    rock = polyhedron_shape("rock", _sphere_cloud(30, 0.1, 6) * [1.0, 0.6, 0.4] + [0.3, 0.1, -0.2], None, 0.004)
    ball = sphere_shape("ball", 0.03)
    shapes = [shp_from_shape(s) for s in (brick, rock, ball)]
    write_shp(tmp_path / "lib.shp", shapes)
    text = (tmp_path / "lib.shp").read_text()
    keys = [ln.split()[0] for ln in text.splitlines()[:17]]
    assert keys == ["<", "name", "radius", "preCompDone", "volume", "I/m", "obb.extent", "obb.center", "obb.e1",
                    "obb.e2", "obb.e3", "OBBtreeLevel", "position", "orientation", "MCnstep", "fibObbOption", "nv"]
    assert text.splitlines()[16:18] == ["nv 8", "-9.8000000000000004e-02 -4.8000000000000001e-02 "
                                                 "-2.3000000000000000e-02"]
    back = read_shp(tmp_path / "lib.shp")
    assert [s.name for s in back] == ["brick", "rock", "ball"]
    for a, b in zip(shapes, back):
        assert b.radius == a.radius and b.volume == a.volume and b.pre_comp_done == "y"
        for f in ("vertices", "edges", "inertia_per_mass", "obb_extent", "obb_center", "obb_axes", "position",
                  "orientation"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f
        assert b.faces == a.faces and b.skipped == () and b.closed
    # I/m and OBB as Rockable defines them
    assert np.allclose(shapes[0].inertia_per_mass, brick.inertia_unit / brick.volume, rtol=EXACT)
    assert np.allclose(shapes[0].obb_extent, np.array(SIZE) / 2, rtol=EXACT)
    assert np.array_equal(shapes[1].position, rock.frame_offset)
    blk = rockable_block(tmp_path / "lib.shp", "brick")
    assert blk.source == "rockable" and blk.faces is not None and len(blk.faces) == 6 and blk.warnings == ()
    _same_mass(polyhedron_shape("brick", blk.vertices, blk.faces, blk.radius), brick)
    blk = rockable_block(tmp_path / "lib.shp", "rock", scale=2.0)
    s = polyhedron_shape("rock", blk.vertices, blk.faces, blk.radius)
    assert s.volume == pytest.approx(8.0 * rock.volume, rel=EXACT)
    assert np.allclose(np.sort(s.inertia_unit), 32.0 * np.sort(rock.inertia_unit), rtol=1e-11)
    assert blk.warnings == ()
    blk = rockable_block(tmp_path / "lib.shp", "ball")
    assert blk.vertices.shape == (1, 3) and blk.faces is None and blk.radius == 0.03
    assert math.isnan(blk.hull_volume)


HAND_WRITTEN = """\
# A shape library in Rockable's own layout (keywords in any order, '#' comments,
# preCompDone y with precomputed volume and I/m, or n: Rockable integrates them)
<
name Brick
radius 0.005
preCompDone y
nv 8
-0.04 -0.02 -0.01
 0.04 -0.02 -0.01
 0.04  0.02 -0.01
-0.04  0.02 -0.01
-0.04 -0.02  0.01
 0.04 -0.02  0.01
 0.04  0.02  0.01
-0.04  0.02  0.01
ne 12
0 1
1 2
2 3
3 0
4 5
5 6
6 7
7 4
0 4
1 5
2 6
3 7
nf 6
4 0 3 2 1
4 4 5 6 7
4 0 1 5 4
4 2 3 7 6
4 1 2 6 5
4 0 4 7 3
obb.extent 0.045 0.025 0.015
obb.e1 1 0 0
obb.e2 0 1 0
obb.e3 0 0 1
obb.center 0 0 0
volume 1.3151917306e-04
I/m 2.7414944650e-04 7.3272646057e-04 8.6197908117e-04
>

<
name Ball
radius 0.02
preCompDone y
nv 1
0 0 0
ne 0
nf 0
volume 3.351032163829113e-05
I/m 0.00016 0.00016 0.00016
>

<
name Cube   # a cube given by 12 triangles; Rockable would integrate it (MCnstep clamped to 1000)
preCompDone n
MCnstep 5
color 0.5 0.5 0.5
radius 0.01
nv 8
0 0 0
1 0 0
1 1 0
0 1 0
0 0 1
1 0 1
1 1 1
0 1 1
nf 12
3 0 2 1
3 0 3 2
3 4 5 6
3 4 6 7
3 0 1 5
3 0 5 4
3 2 3 7
3 2 7 6
3 1 2 6
3 1 6 5
3 0 4 7
3 0 7 3
>
<
name Slab
radius 0.01
nv 4
1 0 0
0 1 0
-1 0 0
0 -1 0
nf 1
4 0 1 2 3
>
<
name Rice
radius 0.01
nv 3
0 -0.1 0
0 0 0
0 0.1 0
ne 2
0 1
1 2
>
"""


def test_hand_written_shp(tmp_path):
    """A library in Rockable's own layout parses: its Brick's file volume and I/m are the
    exact swept values (Rockable's vertices are the core's, radius the sweeping radius), the
    Ball is a sphere, the triangulated Cube is the unit cube rounded by 0.01 (faces=None:
    dembox merges the triangles), unknown keywords are skipped with a warning as Rockable
    does; sticks and plates are refused."""
    path = tmp_path / "shapes.shp"
    path.write_text(HAND_WRITTEN)
    lib = read_shp(path)
    assert [s.name for s in lib] == ["Brick", "Ball", "Cube", "Slab", "Rice"]
    assert [s.line for s in lib] == [3, 45, 57, 86, 97]
    cube = lib[2]
    assert cube.mc_nstep == 1000 and cube.pre_comp_done == "n" and len(cube.faces) == 12
    assert cube.skipped == ("line 61: 'color'", "line 61: '0.5'", "line 61: '0.5'", "line 61: '0.5'")
    brick = rockable_block(path, "Brick")
    assert brick.warnings == () and len(brick.faces) == 6
    assert any("0.00 % vs the exact" in n and "I/m 0.00 % off" in n for n in brick.notes)
    _same_mass(polyhedron_shape("Brick", brick.vertices, brick.faces, brick.radius),
               box_shape("b", (0.09, 0.05, 0.03), 0.005))
    ball = rockable_block(path, "Ball")
    assert ball.vertices.shape == (1, 3) and ball.radius == 0.02 and ball.warnings == ()
    blk = rockable_block(path, "Cube", scale=0.1)
    assert blk.faces is None and any("subdivision" in n for n in blk.notes)
    assert any("unknown keywords" in w for w in blk.warnings)
    _same_mass(polyhedron_shape("c", blk.vertices, None, blk.radius), box_shape("c", (0.102,) * 3, 0.001),
               (0.05, 0.05, 0.05))
    for name, what in (("Slab", "coplanar points (a plate)"), ("Rice", "a stick (3 collinear vertices)")):
        with pytest.raises(BlockError) as e:
            rockable_block(path, name)
        assert e.value.key == "file" and str(path) in str(e.value) and what in str(e.value)
    with pytest.raises(BlockError) as e:
        rockable_block(path, "brick")
    assert e.value.key == "name" and "did you mean 'Brick'" in str(e.value) and str(path) in str(e.value)
    assert "'Brick', 'Ball', 'Cube', 'Slab', 'Rice'" in e.value.expected


def test_shp_refuses_non_convex_and_broken(tmp_path):
    """Faces that are not the hull's (a dented cube; a cube missing a face) and files Rockable
    could not read right (a word for a number, an index out of range) are BlockErrors with
    the line."""
    lines = HAND_WRITTEN.splitlines()
    start = lines.index("name Cube   # a cube given by 12 triangles; Rockable would integrate it (MCnstep "
                        "clamped to 1000)") - 1
    cube = "\n".join(lines[start:lines.index(">", start) + 1])      # the Cube block, '<' on line 1
    dented = cube.replace("1 1 1\n", "0.5 0.5 0.5\n", 1)
    cases = {
        "dent.shp": (dented, "off every hull plane"),
        "open.shp": (cube.replace("nf 12", "nf 10").replace("3 0 4 7\n3 0 7 3\n", ""), "enclose"),
        "word.shp": (cube.replace("radius 0.01", "radius small"), "line 6: 'small'"),
        "index.shp": (cube.replace("3 0 7 3", "3 0 7 9"), "lists vertex 9"),
    }
    for fname, (text, needle) in cases.items():
        (tmp_path / fname).write_text(text + "\n")
        with pytest.raises(BlockError) as e:
            rockable_block(tmp_path / fname, "Cube")
        assert e.value.key == "file" and str(tmp_path / fname) in str(e.value) and needle in str(e.value), fname


# --------------------------------------------------------------------------- random rocks
def test_random_rock():
    """Outer extents exactly `size`; every random point is a vertex; bit-identical for a seed,
    different for another; the swept body lies inside its outer polytope and bounding box."""
    size = (0.3, 0.2, 0.1)
    r = 0.01
    b = random_rock(size, 60, r, 7)
    assert b.source == "random_rock" and b.file is None and b.faces is None
    assert b.vertices.shape == (60, 3) and b.input_vertices == 60
    ext = b.vertices.max(axis=0) - b.vertices.min(axis=0) + 2.0 * r
    assert np.allclose(ext, size, rtol=EXACT, atol=0.0)
    assert np.allclose(b.vertices.max(axis=0) + b.vertices.min(axis=0), 0.0, atol=EXACT)
    s = polyhedron_shape("rock", b.vertices, None, b.radius)
    assert s.nv == 60
    assert s.volume < b.hull_volume < np.prod(size)
    again = random_rock(size, 60, r, 7)
    assert again.vertices.tobytes() == b.vertices.tobytes()
    assert not np.allclose(random_rock(size, 60, r, 8).vertices, b.vertices)


@pytest.mark.parametrize("kw, key", [
    (dict(size=(0.3, 0.2)), "size"), (dict(size=(0.3, -0.2, 0.1)), "size"), (dict(size="big"), "size"),
    (dict(size=(0.3, math.nan, 0.1)), "size"),
    (dict(vertices=3), "vertices"), (dict(vertices=10.0), "vertices"), (dict(vertices=True), "vertices"),
    (dict(radius=0.05), "radius"), (dict(radius=0.0), "radius"),
    (dict(seed=-1), "seed"), (dict(seed=1.5), "seed"), (dict(seed="a"), "seed"),
])
def test_random_rock_errors(kw, key):
    args = dict(size=(0.3, 0.2, 0.1), vertices=20, radius=0.01, seed=1)
    args.update(kw)
    with pytest.raises(BlockError) as e:
        random_rock(**args)
    assert e.value.key == key


# --------------------------------------------------------------------------- bad inputs
def test_bad_mesh_and_point_inputs(tmp_path):
    V, quads = _box_mesh(SIZE)
    good = tmp_path / "box.obj"
    _write_obj(good, V, quads)
    (tmp_path / "empty.obj").write_text("# nothing\n")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 nan\n")
    (tmp_path / "word.obj").write_text("v 0 0 0\nv 1 zero 0\n")
    (tmp_path / "few.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n")
    (tmp_path / "flat.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n1 1 0\n0.5 0.5 0\n")
    (tmp_path / "nan.csv").write_text("x,y,z\n0,0,0\n1,0,0\n0,1,0\n0,0,inf\n")
    (tmp_path / "short.csv").write_text("0,0,0\n1,0\n")
    (tmp_path / "junk.stl").write_bytes(b"\x00" * 90)
    (tmp_path / "box.step").write_text("ISO-10303-21;\n")
    cases = [
        (mesh_block, tmp_path / "missing.stl", {}, "file", "no such file"),
        (mesh_block, tmp_path, {}, "file", "suffix"),
        (mesh_block, tmp_path / "box.step", {}, "file", "suffix '.step'"),
        (points_block, good, {}, "file", "suffix '.obj'"),
        (mesh_block, tmp_path / "empty.obj", {}, "file", "no vertices"),
        (mesh_block, tmp_path / "nan.obj", {}, "file", "vertex 3 (line 4)"),
        (mesh_block, tmp_path / "word.obj", {}, "file", "line 2"),
        (mesh_block, tmp_path / "junk.stl", {}, "file", "90 bytes"),
        (points_block, tmp_path / "few.xyz", {}, "file", "3 point"),
        (points_block, tmp_path / "flat.xyz", {}, "file", "coplanar"),
        (points_block, tmp_path / "nan.csv", {}, "file", "point 3 (line 5)"),
        (points_block, tmp_path / "short.csv", {}, "file", "line 2"),
        (mesh_block, good, dict(scale=0.0), "scale", "scale = 0.0"),
        (mesh_block, good, dict(scale=math.inf), "scale", "scale = inf"),
        (mesh_block, good, dict(scale="1"), "scale", "scale = '1'"),
        (mesh_block, good, dict(max_vertices=3), "max_vertices", "max_vertices = 3"),
        (mesh_block, good, dict(max_vertices=40.0), "max_vertices", "max_vertices = 40.0"),
        (mesh_block, good, dict(max_vertices=True), "max_vertices", "max_vertices = True"),
        (mesh_block, good, dict(radius=-0.001), "radius", "radius = -0.001"),
        (mesh_block, good, dict(radius=math.nan), "radius", "radius = nan"),
        (mesh_block, good, dict(radius=0.025), "radius", "inradius"),     # half the 0.05 m thickness
        (points_block, tmp_path / "flat.xyz", dict(radius=None), "radius", "radius = None"),
    ]
    for fn, path, kw, key, needle in cases:
        args = dict(radius=R)
        args.update(kw)
        with pytest.raises(BlockError) as e:
            fn(path, **args)
        msg = str(e.value)
        assert e.value.key == key, (path, kw, msg)
        assert str(path) in msg and needle in msg, (path, kw, msg)
    # the radius just below the inradius is fine
    assert len(mesh_block(good, 0.0249).vertices) == 8


def test_bad_shp_inputs(tmp_path):
    path = tmp_path / "lib.shp"
    write_shp(path, [shp_from_shape(box_shape("brick", SIZE, R))])
    for kw, key in ((dict(scale=-1.0), "scale"), (dict(name=3), "name"), (dict(name="Brick"), "name")):
        args = dict(name="brick")
        args.update(kw)
        with pytest.raises(BlockError) as e:
            rockable_block(path, **args)
        assert e.value.key == key and str(path) in str(e.value)
    with pytest.raises(BlockError) as e:
        rockable_block(tmp_path / "none.shp", "brick")
    assert e.value.key == "file" and "no such file" in str(e.value)
    with pytest.raises(ValueError):
        write_shp(tmp_path / "x.shp", [ShpShape(name="two words", radius=0.1, vertices=np.zeros((1, 3)))])
    e = BlockError("a", "b", "seed")
    import pickle

    assert pickle.loads(pickle.dumps(e)).key == "seed"

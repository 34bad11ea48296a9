"""Blocks from files in a scenario: a box given as a mesh (STL, OBJ) and as a Rockable
library is the box shape (mass properties to 1e-12, the same brick drop to 1e-12 m), and
bad files are refused with the shape's key and exit status 2, nothing written."""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from click.testing import CliRunner

from dembox import blocks, shapes
from dembox.cli import main
from dembox.engine.simulation import Simulation
from dembox.model import build_model
from dembox.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[1]
BRICK = (0.031, 0.015, 0.008)
R = 0.001


def box_triangles(size, centre=(0.0, 0.0, 0.0)):
    """The 8 corners and 12 outward triangles of a box (an independent construction)."""
    h = np.asarray(size, float) / 2
    V = np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx, sy, sz in itertools.product((-1, 1), repeat=3)])
    V += np.asarray(centre, float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    T = []
    for a, b, c, d in quads:
        T += [(a, b, c), (a, c, d)]
    return V, np.array(T)


def write_stl(path, V, T):
    lines = ["solid box"]
    for t in T:
        n = np.cross(V[t[1]] - V[t[0]], V[t[2]] - V[t[0]])
        n /= np.linalg.norm(n)
        lines.append(f"facet normal {float(n[0])!r} {float(n[1])!r} {float(n[2])!r}\n outer loop")
        lines += [f"  vertex {float(V[i][0])!r} {float(V[i][1])!r} {float(V[i][2])!r}" for i in t]
        lines.append(" endloop\nendfacet")
    lines.append("endsolid box")
    Path(path).write_text("\n".join(lines) + "\n")


def write_obj(path, V, T):
    Path(path).write_text("".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in V)
                          + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in T))


def drop_doc(shape: dict) -> dict:
    doc = __import__("tomllib").loads((ROOT / "scenarios" / "brick_drop.toml").read_text())
    doc["shapes"]["brick"] = shape
    return doc


def load(doc, tmp_path, name="s.toml"):
    p = tmp_path / name
    p.write_text(tomli_w.dumps(doc))
    return load_scenario(p)


def drop(sc, steps=3000):
    model = build_model(sc)
    sim = Simulation(model)
    sim.initialise()
    sim.advance(steps)
    return model, sim.state.pos[:1].copy(), sim.state.quat[:1].copy()


@pytest.fixture(scope="module")
def box_drop(tmp_path_factory):
    d = tmp_path_factory.mktemp("box")
    return drop(load(drop_doc({"type": "box", "size": list(BRICK), "radius": R}), d))


def check_same_brick(model, ref_model):
    g, h = model.geometry, ref_model.geometry
    assert g.mass[0] == pytest.approx(h.mass[0], rel=1e-12)
    assert np.allclose(np.sort(g.inertia[0]), np.sort(h.inertia[0]), rtol=1e-12, atol=0)
    assert g.radius[0] == pytest.approx(R, rel=1e-15)


@pytest.mark.parametrize("fmt", ["stl", "obj"])
def test_a_box_mesh_is_the_box_and_drops_the_same(tmp_path, box_drop, fmt):
    # the mesh somewhere else in its file, in mm: its frame does not matter, only its shape
    V, T = box_triangles([1000 * x for x in BRICK], centre=(120.0, -40.0, 7.0))
    f = tmp_path / f"brick.{fmt}"
    (write_stl if fmt == "stl" else write_obj)(f, V, T)
    sc = load(drop_doc({"type": "mesh", "file": f.name, "radius": R, "scale": 0.001}), tmp_path)
    model, pos, quat = drop(sc)
    ref_model, ref_pos, ref_quat = box_drop
    check_same_brick(model, ref_model)
    # the same drop (an oblique, spinning impact and its slide): the centre within 1e-12 m
    assert np.max(np.abs(pos - ref_pos)) < 1e-12


def test_a_rockable_brick_is_the_box_and_drops_the_same(tmp_path, box_drop):
    lib = tmp_path / "shapes.shp"
    blocks.write_shp(lib, [blocks.shp_from_shape(shapes.box_shape("Brick", BRICK, R)),
                           blocks.shp_from_shape(shapes.sphere_shape("Ball", 0.01))])
    sc = load(drop_doc({"type": "rockable", "file": lib.name, "name": "Brick"}), tmp_path)
    model, pos, quat = drop(sc)
    ref_model, ref_pos, ref_quat = box_drop
    check_same_brick(model, ref_model)
    assert np.max(np.abs(pos - ref_pos)) < 1e-12


def test_a_one_vertex_rockable_shape_is_a_sphere(tmp_path):
    lib = tmp_path / "shapes.shp"
    blocks.write_shp(lib, [blocks.shp_from_shape(shapes.sphere_shape("Ball", 0.01))])
    sc = load(drop_doc({"type": "rockable", "file": lib.name, "name": "Ball"}), tmp_path)
    assert sc.shapes["brick"].type == "sphere" and sc.shapes["brick"].radius == pytest.approx(0.01)


def test_a_changed_shape_file_changes_the_hash(tmp_path):
    V, T = box_triangles(BRICK)
    f = tmp_path / "b.stl"
    write_stl(f, V, T)
    doc = drop_doc({"type": "mesh", "file": "b.stl", "radius": R})
    h1 = load(doc, tmp_path).canonical_hash
    write_stl(f, V * 1.01, T)
    assert load(doc, tmp_path).canonical_hash != h1


def test_a_folder_of_scans_is_a_group_a_fill_takes(tmp_path):
    scans = tmp_path / "scans"
    scans.mkdir()
    for k, s in enumerate([(0.03, 0.02, 0.015), (0.025, 0.022, 0.018), (0.035, 0.018, 0.012)]):
        V, T = box_triangles(s)
        write_stl(scans / f"block_{k}.stl", V, T)
    doc = drop_doc({"type": "box", "size": list(BRICK), "radius": R})
    doc["shapes"]["scan"] = {"type": "mesh", "file": "scans/*.stl", "radius": R}
    doc["supports"].append({"name": "box", "type": "box", "material": "forex", "size": [0.3, 0.2, 0.2],
                            "walls": ["base", "gate", "back", "left", "right", "lid"], "wall_thickness": 0.005,
                            "radius": 0.001, "position": [0.0, 0.5, 0.0]})
    doc["interactions"].append({"pair": ["brick", "brick"], "kn": 1e5, "en2": 0.13, "kt_kn": 0.27, "mu": 0.86})
    doc["fills"] = [{"name": "rocks", "type": "random", "container": "box", "shape": "scan",
                     "material": "brick", "count": 30}]
    sc = load(doc, tmp_path)
    assert sc.shape_groups["scan"] == ("scan/block_0", "scan/block_1", "scan/block_2")
    assert sc.fills[0].shape_names == sc.shape_groups["scan"]
    # a body cannot take a group
    doc["bodies"][0]["shape"] = "scan"
    with pytest.raises(ScenarioError) as e:
        load(doc, tmp_path)
    assert e.value.key == "bodies[0].shape"


def bad_cases(tmp_path):
    V, T = box_triangles(BRICK)
    ok = tmp_path / "ok.stl"
    write_stl(ok, V, T)
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 0 0\nv 0 nan 0\nv 0 0 1\nf 1 2 3\n")
    flat = tmp_path / "flat.xyz"
    flat.write_text("0 0 0\n1 0 0\n0 1 0\n1 1 0\n")
    lib = tmp_path / "lib.shp"
    blocks.write_shp(lib, [blocks.shp_from_shape(shapes.box_shape("Brick", BRICK, R))])
    return [
        ({"type": "mesh", "file": "missing.stl", "radius": R}, "shapes.brick.file", "missing.stl"),
        ({"type": "mesh", "file": "nan.obj", "radius": R}, "shapes.brick.file", "nan.obj"),
        ({"type": "points", "file": "flat.xyz", "radius": R}, "shapes.brick.file", "coplanar"),
        ({"type": "mesh", "file": "ok.stl", "radius": 0.01}, "shapes.brick.radius", "inradius"),
        ({"type": "rockable", "file": "lib.shp", "name": "Brik"}, "shapes.brick.name", "Brick"),
        ({"type": "mesh", "file": "ok.stl", "radius": R, "max_vertices": 3}, "shapes.brick.max_vertices", "3"),
        ({"type": "random_rock", "size": [0.02, 0.02, 0.02], "vertices": 10, "radius": 0.01},
         "shapes.brick.radius", "0.01"),
    ]


def test_bad_block_files_are_refused_with_exit_status_2_and_nothing_written(tmp_path):
    for k, (shape, key, word) in enumerate(bad_cases(tmp_path)):
        doc = drop_doc(shape)
        doc["output"]["file"] = f"out{k}.h5"
        p = tmp_path / f"bad{k}.toml"
        p.write_text(tomli_w.dumps(doc))
        with pytest.raises(ScenarioError) as e:
            load_scenario(p)
        assert e.value.key == key, str(e.value)
        assert word in str(e.value), str(e.value)
        res = CliRunner().invoke(main, ["run", str(p), "-o", str(tmp_path / f"out{k}.h5")])
        assert res.exit_code == 2, res.output
        assert key in res.output
        assert not (tmp_path / f"out{k}.h5").exists()


def _closed_volume(points, polygons):
    vol = 0.0
    for poly in polygons:
        a = points[poly[0]]
        for k in range(1, len(poly) - 1):
            vol += np.dot(a, np.cross(points[poly[k]], points[poly[k + 1]])) / 6.0
    return vol


@pytest.mark.parametrize("detail, low", [("coarse", 0.97), ("fine", 0.995)])
def test_paraview_draws_a_random_rock_as_it_is(detail, low):
    """The exported surface of a block is its own rounded hull: inscribed in core + ball(r)
    (never more volume), and missing only the chamfered roundings (r = 2 mm on a 4 cm rock:
    a few per cent coarse, under 0.5 % fine)."""
    from dembox.analysis.vtk import surface_mesh
    b = blocks.random_rock((0.04, 0.03, 0.02), 30, 0.002, 4)
    s = shapes.polyhedron_shape("rock", b.vertices, None, b.radius)
    pts, polys = surface_mesh(s.vertices, s.face_normals, s.edges, s.face_offsets, s.face_vertices, s.radius, detail)
    v = _closed_volume(pts, polys)
    assert low * s.volume < v <= s.volume * (1 + 1e-12)
    # every drawn point is a core vertex pushed out by r
    d = np.min(np.linalg.norm(pts[:, None, :] - s.vertices[None], axis=2), axis=1)
    assert np.allclose(d, s.radius, rtol=1e-9, atol=0)


def test_a_run_does_not_resume_on_a_changed_shape_file(tmp_path):
    V, T = box_triangles(BRICK)
    f = tmp_path / "b.stl"
    write_stl(f, V, T)
    doc = drop_doc({"type": "mesh", "file": "b.stl", "radius": R})
    doc["simulation"]["duration"] = 0.004
    doc["output"].update({"snapshot_every": 0.001, "checkpoint_every": 0.002})
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(doc))
    out = tmp_path / "run.h5"
    res = CliRunner().invoke(main, ["run", str(p), "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    before = out.read_bytes()
    write_stl(f, V * 1.01, T)                      # another block now
    res = CliRunner().invoke(main, ["run", str(p), "-o", str(out), "--resume", "--quiet"])
    assert res.exit_code == 2, res.output
    assert out.read_bytes() == before              # the run file untouched


def test_check_reports_a_simplified_scan(tmp_path):
    """dembox check: the shape's vertex count, volume and inertia, and what the
    simplification cost; the simplified block keeps the unsimplified one's swept volume
    within 2 % (here restored exactly by the scale)."""
    rng = np.random.default_rng(0)
    P = rng.normal(size=(1500, 3))
    P /= np.linalg.norm(P, axis=1)[:, None]
    P *= [0.02, 0.015, 0.01]
    np.savetxt(tmp_path / "cloud.xyz", P)
    doc = drop_doc({"type": "points", "file": "cloud.xyz", "radius": R, "max_vertices": 30})
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(doc))
    res = CliRunner().invoke(main, ["check", str(p)])
    assert res.exit_code == 0, res.output
    line = next(ln for ln in res.output.splitlines() if ln.startswith("shape 'brick': points"))
    assert "polyhedron, 30 core vertices" in line or " core vertices" in line
    nv = int(line.split("polyhedron, ")[1].split(" core")[0])
    assert 4 <= nv <= 30
    assert "volume" in line and "principal inertia" in line
    assert "simplified:" in res.output and "swept volume" in res.output
    full = blocks.points_block(tmp_path / "cloud.xyz", R)
    simple = blocks.points_block(tmp_path / "cloud.xyz", R, max_vertices=30)
    v_full = shapes.polyhedron_shape("a", full.vertices, None, R).volume
    v_simple = shapes.polyhedron_shape("b", simple.vertices, None, R).volume
    assert abs(v_simple / v_full - 1.0) < 0.02


def test_check_warns_for_a_strongly_non_convex_mesh(tmp_path):
    # an L-shaped prism: the hull adds a third to its volume
    V = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], float) * 0.01
    top = V + [0, 0, 0.01]
    allv = np.vstack([V, top])
    tris = [(0, 2, 1), (0, 3, 2), (0, 5, 3), (3, 5, 4)]                     # bottom, facing -z
    tris += [(6 + a, 6 + c, 6 + b) for a, b, c in tris]                     # top, facing +z
    for k in range(6):                                                      # the sides
        a, b = k, (k + 1) % 6
        tris += [(a, b, 6 + b), (a, 6 + b, 6 + a)]
    write_obj(tmp_path / "l.obj", allv, np.array(tris))
    doc = drop_doc({"type": "mesh", "file": "l.obj", "radius": R})
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(doc))
    res = CliRunner().invoke(main, ["check", str(p)])
    assert res.exit_code == 0, res.output
    line = next(ln for ln in res.output.splitlines() if "strongly non-convex" in ln)
    assert line.strip().startswith("warning:") and "17 % more volume" in line


def test_export_shp_gives_the_scene_back_for_rockable(tmp_path):
    """dembox export --shp: the library holds each body's core with dembox's exact volume
    (mass / density) and the supports; the conf-file places every body where the run left it."""
    doc = drop_doc({"type": "random_rock", "size": [0.03, 0.02, 0.015], "vertices": 14, "radius": R, "seed": 2})
    doc["simulation"]["duration"] = 0.004
    doc["output"].update({"snapshot_every": 0.001, "checkpoint_every": 0.002})
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(doc))
    out = tmp_path / "run.h5"
    assert CliRunner().invoke(main, ["run", str(p), "-o", str(out), "--quiet"]).exit_code == 0
    res = CliRunner().invoke(main, ["export", str(out), "--shp", str(tmp_path / "rk" / "scene")])
    assert res.exit_code == 0, res.output
    lib = {s.name: s for s in blocks.read_shp(tmp_path / "rk" / "scene.shp")}
    from dembox.store import read_run
    with read_run(out) as run:
        mass = float(np.asarray(run.model["bodies"]["mass"])[0])
        last = run.rows("snapshots") - 1
        pos = np.asarray(run.series("snapshots", rows=slice(last, last + 1))["position"]).reshape(-1, 3)
    rock = lib["brick"]
    assert rock.pre_comp_done == "y" and len(rock.vertices) == 14
    assert rock.volume == pytest.approx(mass / 1700.0, rel=1e-12)
    assert "floor" in lib and len(lib["floor"].faces) == 1
    conf = (tmp_path / "rk" / "scene.conf").read_text().splitlines()
    assert conf[0].startswith("Rockable ") and "forceLaw Avalanche" in conf
    assert "nDriven 1" in conf and "Particles 2" in conf
    body = next(ln for ln in conf if ln.startswith("brick "))
    assert np.allclose([float(x) for x in body.split()[4:7]], pos[0], rtol=0, atol=1e-15)
    res = CliRunner().invoke(main, ["export", str(out)])
    assert res.exit_code == 2


def test_the_block_scenarios_read_as_documented():
    """The shipped examples (docs/shapes.md): the scans are a group of five simplified blocks,
    the rocks a mixture of three, the jointed source 156 blocks touching without overlap."""
    sc = load_scenario(ROOT / "scenarios" / "small_scans.toml")
    members = sc.shape_groups["scan"]
    assert len(members) == 5 and sc.fills[0].shape_names == members and sc.fills[0].count == 200
    assert all(len(sc.shapes[m].vertices) <= 24 for m in members)
    sc = load_scenario(ROOT / "scenarios" / "small_rocks.toml")
    assert sc.fills[0].shape_names == ("clast", "slab", "block") and sc.fills[0].sizes.law == "lognormal"
    sc = load_scenario(ROOT / "scenarios" / "jointed_slope.toml")
    assert sc.fills[0].type == "jointed" and sc.fills[0].count == 156
    from dembox.run import start_overlaps
    rep = start_overlaps(sc, build_model(sc))
    assert not rep.intersecting and rep.shallow_count == 0 and rep.touching_count > 0

"""Containers, fills (random and ordered) and bevelled bricks: geometry, counts,
non-overlap, bulk density, and every refusal of the new keys."""
from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import numpy as np
import pytest

from conftest import BRICK, add_pair, base_scenario, scenario
from dembox import fills, shapes
from dembox.scenario import ScenarioError

LAW = dict(kn=1.0e5, en2=0.5, kt_kn=0.4, mu=0.5)
S = math.sqrt(0.5)


def box_doc(fill: dict, size=(0.2, 0.1, 0.06), orientation_deg=(0.0, 0.0, 0.0), position=(0.0, 0.5, 0.0),
            walls=("gate", "back", "left", "right", "base", "lid")) -> dict:
    doc = base_scenario()
    doc["supports"] = [{"name": "box", "type": "box", "material": "forex", "size": list(size),
                        "walls": list(walls), "wall_thickness": 0.005, "radius": 0.001,
                        "position": list(position), "orientation_deg": list(orientation_deg)}]
    add_pair(doc, "brick", "forex", LAW)
    add_pair(doc, "brick", "brick", LAW)
    del doc["bodies"]
    f = {"container": "box", "shape": "brick", "material": "brick"}
    f.update(fill)
    doc["fills"] = [f]
    return doc


def placed(sc):
    """The free bodies of the scenario with its fills placed (as build_model places them)."""
    return fills.place_fills(sc).bodies


def layout(sc, k=0):
    return fills.place_fills(sc).fills[k].layout


def box_frame(sc, name="box"):
    c = sc.containers[name]
    return np.asarray(c.position), shapes.quat_to_matrix(c.orientation), np.asarray(c.size)


def local_vertices(sc, body, model=None):
    """Core vertices of a body in the container frame, and the body's radius."""
    shape = fills.shape_of(sc.shapes[body.shape])
    q = shapes.quat_multiply(np.asarray(body.orientation), shape.frame_rotation)
    R = shapes.quat_to_matrix(q)
    world = np.asarray(body.position) + shape.vertices @ R.T
    p0, Rc, _ = box_frame(sc)
    return (world - p0) @ Rc, shape.radius


def assert_inside(sc, bodies, open_face=None, tol=1e-9):
    """Every body's swept outline lies in the inner volume (except beyond open_face = (axis, side))."""
    _, _, L = box_frame(sc)
    for b in bodies:
        v, r = local_vertices(sc, b)
        lo = v.min(axis=0) - r
        hi = v.max(axis=0) + r
        for k in range(3):
            if open_face != (k, -1):
                assert lo[k] >= -L[k] / 2 - tol, (b.name, k, lo[k])
            if open_face != (k, +1):
                assert hi[k] <= L[k] / 2 + tol, (b.name, k, hi[k])


def no_contacts(sc) -> int:
    """Contacts the engine finds between the bodies as placed (0: nothing overlaps)."""
    from dembox.engine.simulation import Simulation
    from dembox.model import build_model

    sim = Simulation(build_model(sc))
    sim.initialise()
    return sim.n_contacts


# ----------------------------------------------------------------------------- containers
def test_container_walls_are_supports_with_inner_faces_on_the_inner_volume():
    doc = box_doc({"type": "ordered", "count": 1}, orientation_deg=(90.0, 0.0, 135.0),
                  position=(-1.141421, 1.282843, 0.0), size=(0.6, 0.4, 0.2))
    sc = scenario(doc)
    names = [s.name for s in sc.supports]
    assert names == ["box.gate", "box.back", "box.left", "box.right", "box.base", "box.lid"]
    p0, Rc, L = box_frame(sc)
    # box frame on the 45 degree slope: x up the slope, y across (world z), z out of the slope
    np.testing.assert_allclose(Rc[:, 0], [-S, S, 0.0], atol=1e-12)
    np.testing.assert_allclose(Rc[:, 1], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(Rc[:, 2], [S, S, 0.0], atol=1e-12)
    faces = {"gate": (0, -1), "back": (0, 1), "left": (1, -1), "right": (1, 1), "base": (2, -1), "lid": (2, 1)}
    t = 0.005
    for s in sc.supports:
        axis, side = faces[s.wall]
        assert s.container == "box" and s.type == "box"
        centre = (np.asarray(s.position) - p0) @ Rc
        inner_face = centre[axis] - side * s.size[axis] / 2
        assert inner_face == pytest.approx(side * L[axis] / 2, abs=1e-12)
        assert s.size[axis] == pytest.approx(t)
        for k in range(3):
            if k != axis:
                assert s.size[k] == pytest.approx(L[k] + 2 * t)
                assert centre[k] == pytest.approx(0.0, abs=1e-12)
    # the gate's lower edge (inner corner gate/base) is on the slope at y = 1
    corner = p0 + Rc @ np.array([-L[0] / 2, 0.0, -L[2] / 2])
    np.testing.assert_allclose(corner, [-1.0, 1.0, 0.0], atol=1e-6)


def test_solid_box_support_is_unchanged():
    doc = box_doc({"type": "ordered", "count": 1})
    doc["supports"].append({"name": "block", "type": "box", "material": "forex", "size": [0.1, 0.1, 0.1],
                            "position": [0.0, 0.0, 0.0], "radius": 0.002})
    sc = scenario(doc)
    block = sc.supports[-1]
    assert (block.name, block.size, block.container, block.wall) == ("block", (0.1, 0.1, 0.1), None, None)
    assert "block" not in sc.containers


# ----------------------------------------------------------------------------- ordered
def test_ordered_fill_counts_positions_and_bulk_density():
    gap = 2e-4
    doc = box_doc({"type": "ordered", "count": 50, "bottom": "base", "gap": gap}, size=(0.2, 0.1, 0.06))
    sc = scenario(doc)
    f = sc.fills[0]
    bodies = placed(sc)
    assert len(bodies) == 50 == f.count and f.first_body == 0
    assert [b.name for b in bodies[:2]] == ["fill0[0]", "fill0[1]"] and bodies[0].fill == 0
    # base -> stacking along z; rows along x (31 mm + gap) and y (15 mm + gap)
    nx = math.floor((0.2 - gap) / (BRICK[0] + gap))
    ny = math.floor((0.1 - gap) / (BRICK[1] + gap))
    layers = math.ceil(50 / (nx * ny))
    assert layout(sc) == (layers, nx, ny)
    assert_inside(sc, bodies)
    assert no_contacts(sc) == 0
    # the first layer is gap above the base, layers gap apart
    zs = sorted({round(float(((np.asarray(b.position) - box_frame(sc)[0]) @ box_frame(sc)[1])[2]), 9)
                 for b in bodies})
    pitch = BRICK[2] + gap
    np.testing.assert_allclose(zs, [-0.03 + gap + BRICK[2] / 2 + k * pitch for k in range(layers)], atol=1e-12)
    m = fills.measure_scenario_fill(sc, f)
    mass = 1700.0 * shapes.box_shape("b", BRICK, 0.001).volume
    analytic = 50 * mass / (0.2 * 0.1 * layers * pitch)
    assert m["height"] == pytest.approx(layers * pitch, rel=1e-9)
    assert m["bulk_density"] == pytest.approx(analytic, rel=1e-9)
    assert m["mass"] == pytest.approx(50 * mass)


def test_ordered_fill_from_bulk_volume_and_from_bulk_density():
    gap = 1e-4
    base = {"type": "ordered", "bottom": "gate", "gap": gap}
    sc = scenario(box_doc(dict(base, bulk_volume=0.1 * 0.06 * 0.1), size=(0.2, 0.1, 0.06)))
    f = sc.fills[0]
    n_y = math.floor((0.1 - gap) / (BRICK[1] + gap))
    n_z = math.floor((0.06 - gap) / (BRICK[2] + gap))
    layers = round(0.1 * 0.06 * 0.1 / (0.1 * 0.06 * (BRICK[0] + gap)))
    assert layout(sc) == (layers, n_y, n_z) and f.count == layers * n_y * n_z
    assert_inside(sc, placed(sc))
    mass = 1700.0 * shapes.box_shape("b", BRICK, 0.001).volume
    sc2 = scenario(box_doc(dict(base, bulk_volume=4e-4, bulk_density=1500.0), size=(0.2, 0.1, 0.06)))
    assert sc2.fills[0].count == round(1500.0 * 4e-4 / mass)


def test_ordered_fill_axes_and_flips():
    doc = box_doc({"type": "ordered", "count": 40, "axes": ["z", "x", "y"], "flips": True, "seed": 5})
    sc = scenario(doc)
    p0, Rc, _ = box_frame(sc)
    seen = set()
    for b in placed(sc):
        R = Rc.T @ shapes.quat_to_matrix(b.orientation)
        # body x along the container z, y along x, z along y (up to the flips)
        np.testing.assert_allclose(np.abs(R), [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-12)
        seen.add(tuple(np.sign(np.diag(R @ np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]])))))
    assert len(seen) == 4          # the identity and the three 180 degree turns all occur
    assert_inside(sc, placed(sc))
    again = scenario(doc)
    assert placed(again) == placed(sc)                     # deterministic for a seed
    doc["fills"][0]["seed"] = 6
    assert placed(scenario(doc)) != placed(sc)


def test_ordered_fill_jitter_shifts_sites_across_the_layers_only():
    """jitter: each site moves by at most jitter along the two cross axes, never along the
    stacking axis; the flips drawn are those of the fill without jitter; the bodies stay
    inside and apart; too much jitter is refused with the largest allowed."""
    base = {"type": "ordered", "count": 60, "bottom": "base", "gap": 2e-4, "flips": True, "seed": 3}
    plain = scenario(box_doc(dict(base)))
    jit = 5e-4
    shifted = scenario(box_doc(dict(base, jitter=jit)))
    p0, Rc, _ = box_frame(plain)
    d = np.array([Rc.T @ (np.asarray(b.position) - np.asarray(a.position))
                  for a, b in zip(placed(plain), placed(shifted))])
    assert np.all(np.abs(d[:, :2]) <= jit) and np.all(d[:, 2] == 0.0)          # base: stacking along z
    assert np.std(d[:, 0]) > 0.4 * jit / math.sqrt(3)                           # uniform: std jit / sqrt(3)
    assert [b.orientation for b in placed(plain)] == [b.orientation for b in placed(shifted)]
    assert_inside(shifted, placed(shifted))
    assert no_contacts(shifted) == 0
    assert placed(scenario(box_doc(dict(base, jitter=jit)))) == placed(shifted)   # deterministic
    e = refuse(box_doc(dict(base, jitter=5e-3)), "fills[0].jitter", "at most")
    assert "5e-03" in str(e) or "0.005" in str(e)


def test_ordered_bevelled_bricks_keep_the_lattice():
    doc = box_doc({"type": "ordered", "count": 30, "flips": True, "bottom": "base"})
    doc["shapes"]["brick"].update(bevel_deg=2.0, bevel_faces=3)
    sc = scenario(doc)
    assert_inside(sc, placed(sc))
    assert no_contacts(sc) == 0
    # each bevelled brick's outer box is the plain brick's box at the lattice site
    plain = scenario(box_doc({"type": "ordered", "count": 30, "bottom": "base"}))
    for b, p in zip(placed(sc), placed(plain)):
        v, r = local_vertices(sc, b)
        w, rp = local_vertices(plain, p)
        np.testing.assert_allclose(v.min(axis=0) - r, w.min(axis=0) - rp, atol=1e-12)
        np.testing.assert_allclose(v.max(axis=0) + r, w.max(axis=0) + rp, atol=1e-12)


def test_ordered_fill_too_large_is_refused():
    doc = box_doc({"type": "ordered", "count": 100000})
    e = refuse(doc, "fills[0].count", "at most", "layers")
    assert "100000" in e.found


# ----------------------------------------------------------------------------- random
def test_random_fill_is_inside_non_overlapping_and_seeded():
    doc = box_doc({"type": "random", "count": 60, "bottom": "base"}, size=(0.2, 0.12, 0.5),
                  walls=("gate", "back", "left", "right", "base"))
    sc = scenario(doc)
    f = sc.fills[0]
    bodies = placed(sc)
    assert len(bodies) == 60 == f.count and sc.bodies == ()       # placed when the model is built
    assert_inside(sc, bodies)
    assert no_contacts(sc) == 0
    qs = np.array([b.orientation for b in bodies])
    assert np.std(qs, axis=0).min() > 0.2                   # orientations spread out
    assert placed(scenario(doc)) == bodies
    doc["fills"][0]["seed"] = 99
    assert placed(scenario(doc)) != bodies
    assert f.seed == 1                                      # simulation.seed by default


def test_random_fill_denser_lattice_with_checks_goes_beyond_the_far_face():
    """bottom = gate, lattice pitch below the brick's diagonal: the pile rises past the back."""
    doc = box_doc({"type": "random", "count": 80, "bottom": "gate", "spacing": 0.025}, size=(0.1, 0.1, 0.06),
                  walls=("gate", "left", "right", "base", "lid"))
    sc = scenario(doc)
    assert len(placed(sc)) == 80
    assert_inside(sc, placed(sc), open_face=(0, +1))
    assert no_contacts(sc) == 0
    m = fills.measure_scenario_fill(sc, sc.fills[0])
    assert m["height"] > 0.1                                # taller than the box: a chute would hold it


def test_random_fill_count_from_bulk_volume_and_density():
    doc = box_doc({"type": "random", "bulk_volume": 1e-3, "bulk_density": 1000.0}, size=(0.2, 0.12, 0.5))
    sc = scenario(doc)
    mass = 1700.0 * shapes.box_shape("b", BRICK, 0.001).volume
    assert len(placed(sc)) == sc.fills[0].count == round(1.0 / mass)


def test_fill_report_gives_the_bulk_density():
    sc = scenario(box_doc({"type": "ordered", "count": 50, "name": "pile"}))
    lines = fills.fill_report(sc)
    assert "fill 'pile': ordered, 50 x brick" in lines[0]
    m = fills.measure_scenario_fill(sc, sc.fills[0])
    assert f"{m['bulk_density']:.6g} kg/m3" in lines[1]


def test_fills_coexist_with_bodies():
    doc = box_doc({"type": "ordered", "count": 3})
    doc["bodies"] = [{"name": "lone", "shape": "brick", "material": "brick", "position": [1.0, 1.0, 1.0]}]
    sc = scenario(doc)
    assert [b.name for b in placed(sc)] == ["lone", "fill0[0]", "fill0[1]", "fill0[2]"]
    assert [b.index for b in placed(sc)] == [0, 1, 2, 3] and sc.fills[0].first_body == 1
    assert [b.name for b in sc.bodies] == ["lone"] and sc.free_body_count == 4


# ----------------------------------------------------------------------------- bevel
def test_bevelled_brick_geometry():
    doc = box_doc({"type": "ordered", "count": 1})
    doc["shapes"]["brick"].update(bevel_deg=2.0)
    sc = scenario(doc)
    spec = sc.shapes["brick"]
    assert (spec.type, spec.bevel_deg, spec.bevel_faces, spec.size) == ("polyhedron", 2.0, 3, tuple(BRICK))
    core = np.asarray(spec.vertices)
    r = spec.radius
    # same outer size as the plain brick
    np.testing.assert_allclose(core.max(axis=0) - core.min(axis=0) + 2 * r, BRICK, atol=1e-15)
    np.testing.assert_allclose(core.max(axis=0) + r, np.asarray(BRICK) / 2, atol=1e-15)
    np.testing.assert_allclose(core.min(axis=0) - r, -np.asarray(BRICK) / 2, atol=1e-15)
    shape = shapes.polyhedron_shape("b", core, [list(f) for f in spec.faces], r)
    assert shape.nv == 8 and shape.nf == 6 and shape.ne == 12
    # face normals in the frame the vertices were given in: three tilted by 2 degrees
    R = shapes.quat_to_matrix(shape.frame_rotation)
    normals = shape.face_normals @ R.T
    tilts = sorted(math.degrees(math.acos(min(1.0, np.max(np.abs(n))))) for n in normals)
    np.testing.assert_allclose(tilts, [0, 0, 0, 2, 2, 2], atol=1e-5)
    c2, s2 = math.cos(math.radians(2)), math.sin(math.radians(2))
    # each face turned about its longer edge: +x (15 x 8) and +y (31 x 8) tilt along z, +z along y
    expected = {(1, 0): (c2, 0.0, s2), (1, 1): (0.0, c2, s2), (1, 2): (0.0, s2, c2)}
    for (sign, axis), n_exp in expected.items():
        n = [nn for nn in normals if nn[axis] > 0.9]
        assert len(n) == 1
        np.testing.assert_allclose(n[0], n_exp, atol=1e-12)
    # convex: every vertex on the inner side of every face plane
    V = shape.vertices
    for f in range(shape.nf):
        d = (V - V[shape.face(f)[0]]) @ shape.face_normals[f]
        assert np.all(d <= 1e-15)
    plain = shapes.box_shape("p", BRICK, r)
    assert plain.volume * 0.95 < shape.volume < plain.volume * 0.97       # 3.8 % less
    # fewer faces bevelled
    doc["shapes"]["brick"]["bevel_faces"] = 1
    one = scenario(doc).shapes["brick"]
    np.testing.assert_allclose(np.ptp(np.asarray(one.vertices), axis=0) + 2 * r, BRICK, atol=1e-15)


# ----------------------------------------------------------------------------- refusals
def refuse(doc, key, *fragments):
    with pytest.raises(ScenarioError) as info:
        scenario(doc)
    e = info.value
    assert e.key == key, str(e)
    for f in fragments:
        assert f in str(e), str(e)
    return e


def _f(**kw):
    def mutate(d):
        d["fills"][0].update(kw)
    return mutate


def _pop(key):
    def mutate(d):
        d["fills"][0].pop(key)
    return mutate


def _box(**kw):
    def mutate(d):
        d["supports"][0].update(kw)
    return mutate


def _shape(**kw):
    def mutate(d):
        d["shapes"]["brick"].update(kw)
    return mutate


@pytest.mark.parametrize("mutate,key,fragments", [
    (_f(type="heap"), "fills[0].type", ('"random"',)),
    (_pop("type"), "fills[0].type", ("missing",)),
    (_f(container="crate"), "fills[0].container", ("'box'",)),
    (_pop("container"), "fills[0].container", ("missing",)),
    (_f(shape="stone"), "fills[0].shape", ("'brick'",)),
    (_f(material="rock"), "fills[0].material", ("'brick'",)),
    (_f(count=0), "fills[0].count", (">= 1",)),
    (_f(count=2.0), "fills[0].count", ("a float",)),
    (_f(count=True), "fills[0].count", ("a boolean",)),
    (_f(bulk_volume=1e-3), "fills[0].bulk_volume", ("not count as well",)),
    (_f(bottom="floor"), "fills[0].bottom", ('"base"',)),
    (_f(seed=-1), "fills[0].seed", (">= 0",)),
    (_f(gap=-1e-3), "fills[0].gap", (">= 0",)),
    (_f(axes=["x", "x", "y"]), "fills[0].axes", ("distinct",)),
    (_f(axes="xyz"), "fills[0].axes", ("a string",)),
    (_f(flips=1), "fills[0].flips", ("true or false",)),
    (_f(spacing=0.03), "fills[0].spacing", ("one of",)),      # not an ordered key
    (_f(colour="red"), "fills[0].colour", ("one of",)),
    (_f(name=""), "fills[0].name", ("non-empty",)),
    (_box(walls=["gate", "roof"]), "supports[0].walls", ('"roof"',)),
    (_box(walls=[]), "supports[0].walls", ("at least one",)),
    (_box(walls=["gate", "gate"]), "supports[0].walls", ("twice",)),
    (_box(walls="gate"), "supports[0].walls", ("array",)),
    (_box(wall_thickness=0.0), "supports[0].wall_thickness", ("positive",)),
    (_box(radius=0.003), "supports[0].radius", ("half of the wall thickness",)),
    (_box(size=[0.2, -0.1, 0.06]), "supports[0].size", ("inner size",)),
    (_box(wal_thickness=0.01), "supports[0].wal_thickness", ("did you mean 'wall_thickness'",)),
    (_shape(bevel_deg=0.0), "shapes.brick.bevel_deg", ("(0, 30]",)),
    (_shape(bevel_deg=45.0), "shapes.brick.bevel_deg", ("(0, 30]",)),
    (_shape(bevel_deg="2"), "shapes.brick.bevel_deg", ("a string",)),
    (_shape(bevel_faces=2), "shapes.brick.bevel_deg", ("missing",)),
    (_shape(bevel_deg=2.0, bevel_faces=4), "shapes.brick.bevel_faces", ("1, 2 or 3",)),
    (_shape(bevel_deg=2.0, bevel_faces=2.0), "shapes.brick.bevel_faces", ("a float",)),
    (_shape(bevel_deg=2.0, bevl_faces=2), "shapes.brick.bevl_faces", ("did you mean 'bevel_faces'",)),
])
def test_bad_fill_container_and_bevel_keys_are_refused(mutate, key, fragments):
    d = box_doc({"type": "ordered", "count": 5})
    mutate(d)
    refuse(d, key, *fragments)


@pytest.mark.parametrize("fill,key,fragments", [
    ({"type": "random"}, "fills[0].count", ("missing",)),
    ({"type": "random", "bulk_volume": 1e-3}, "fills[0].bulk_density", ("settled",)),
    ({"type": "ordered", "bulk_density": 1500.0}, "fills[0].bulk_volume", ("missing",)),
    ({"type": "ordered", "bulk_volume": -1.0}, "fills[0].bulk_volume", ("positive",)),
    ({"type": "ordered", "bulk_volume": 1e-3, "bulk_density": 0}, "fills[0].bulk_density", ("positive",)),
    ({"type": "random", "count": 5, "spacing": 0.0}, "fills[0].spacing", ("positive",)),
    ({"type": "random", "count": 5, "spacing": 1.0}, "fills[0].spacing", ("fits across",)),
    ({"type": "random", "count": 5, "axes": ["x", "y", "z"]}, "fills[0].axes", ("one of",)),
    ({"type": "ordered", "count": 5, "axes": ["x", "y", "z"], "bottom": "back"}, None, ()),
])
def test_bad_fill_counts_are_refused(fill, key, fragments):
    d = box_doc(fill)
    if key is None:
        scenario(d)
        return
    refuse(d, key, *fragments)


def test_bottom_must_be_a_wall_of_the_container():
    d = box_doc({"type": "ordered", "count": 5, "bottom": "lid"}, walls=("gate", "base"))
    refuse(d, "fills[0].bottom", "a wall of container 'box'")


def test_no_bodies_and_no_fills_is_refused():
    d = box_doc({"type": "ordered", "count": 5})
    d["fills"] = []
    refuse(d, "bodies", "at least one", "[[bodies]]")


def test_wall_names_must_be_free():
    d = box_doc({"type": "ordered", "count": 5})
    d["supports"].append({"name": "box.gate", "type": "box", "material": "forex", "size": [0.1, 0.1, 0.1],
                          "position": [0.0, 0.0, 0.0], "radius": 0.002})
    refuse(d, "supports[1].name", "unique")
    d = box_doc({"type": "ordered", "count": 5})
    d["bodies"] = [{"name": "box.lid", "shape": "brick", "material": "brick", "position": [1.0, 1.0, 1.0]}]
    refuse(d, "supports[0].walls", "'box.lid'")


def test_fill_names_unique():
    d = box_doc({"type": "ordered", "count": 2, "name": "a"})
    d["fills"].append(copy.deepcopy(d["fills"][0]))
    refuse(d, "fills[1].name", "unique")


# ----------------------------------------------------------------------------- placed when the model is built
def test_the_model_holds_the_placed_bodies():
    """build_model places the fills (Model.bodies, Model.fills); reading only resolves their counts."""
    from dembox.model import build_model

    doc = box_doc({"type": "random", "count": 12, "bottom": "base"}, size=(0.2, 0.12, 0.5),
                  walls=("gate", "back", "left", "right", "base"))
    doc["bodies"] = [{"name": "lone", "shape": "brick", "material": "brick", "position": [1.0, 1.0, 1.0]}]
    sc = scenario(doc)
    assert [b.name for b in sc.bodies] == ["lone"]
    assert (sc.fills[0].count, sc.fills[0].first_body, sc.free_body_count) == (12, 1, 13)
    model = build_model(sc)
    assert model.bodies == fills.place_fills(sc).bodies and len(model.bodies) == model.nfree == 13
    assert model.body_names[:model.nfree] == [b.name for b in model.bodies]
    (pf,) = model.fills
    assert pf.spec == sc.fills[0] and pf.bodies == model.bodies[1:]
    np.testing.assert_array_equal(model.initial["pos"][1:13], [b.position for b in pf.bodies])


def test_reading_a_scenario_with_fills_never_imports_numba(tmp_path):
    """Parsing (a random fill: its placement needs compiled kernels) leaves Numba unloaded;
    building the model loads it."""
    import subprocess
    import sys

    import tomli_w

    doc = box_doc({"type": "random", "count": 20, "spacing": 0.025}, size=(0.1, 0.1, 0.06),
                  walls=("gate", "left", "right", "base", "lid"))
    path = tmp_path / "fill.toml"
    path.write_text(tomli_w.dumps(doc))
    repo = Path(__file__).resolve().parents[1]
    code = ("import sys, dembox; from dembox.scenario import load_scenario; "
            "[load_scenario(p) for p in sys.argv[1:]]; import dembox.fills; "
            "print(dembox.__file__); print('numba' in sys.modules)")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", code, str(path), str(repo / "scenarios" / "small_random.toml"),
                          str(repo / "scenarios" / "small_ordered_bevel.toml")],
                         capture_output=True, text=True, check=True, cwd=repo, env=env)
    where, loaded = out.stdout.split()
    assert Path(where).resolve().is_relative_to(repo.resolve()) and loaded == "False", out.stdout + out.stderr


def test_a_fill_without_room_is_refused_when_the_model_is_built(tmp_path):
    """A random fill whose sites all stay empty is only found out by placing it: build_model
    raises the ScenarioError with the fill's key; `dembox check` and `dembox run` report it
    (exit status 2) and no run file is made."""
    from click.testing import CliRunner

    from conftest import write_scenario
    from dembox.cli import main
    from dembox.model import build_model

    doc = box_doc({"type": "random", "count": 5, "spacing": 0.004}, size=(0.2, 0.12, 0.5))
    sc = scenario(doc)                                   # the tables are fine
    with pytest.raises(ScenarioError) as info:
        build_model(sc)
    e = info.value
    assert e.key == "fills[0].spacing" and "sites stay empty" in e.expected and e.found == "0.004 m"
    assert e.source == "<test>"
    out = tmp_path / "never.h5"
    doc["output"]["file"] = str(out)
    path = write_scenario(doc, tmp_path / "no_room.toml")
    for args in (["check", path], ["run", path, "--quiet"]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 2, r.output
        assert f"error: {e}" in r.output, r.output
        assert "Traceback" not in r.output
    assert not out.exists() and not (tmp_path / "never.h5.tmp").exists()


def test_fill_body_names_must_be_free_when_read():
    d = box_doc({"type": "ordered", "count": 3})
    d["bodies"] = [{"name": "fill0[2]", "shape": "brick", "material": "brick", "position": [1.0, 1.0, 1.0]}]
    refuse(d, "fills[0].name", "'fill0[2]' is already used")


def test_the_fills_bodies_count_in_the_used_pairs():
    """A fill of one body needs no pair with its own material; of two, it does, and the
    refusal names them (their count is known when read, before they are placed)."""
    d = box_doc({"type": "ordered", "count": 1})
    d["interactions"] = [i for i in d["interactions"] if i["pair"] != ["brick", "brick"]]
    assert scenario(d).used_pairs() == [("brick", "forex")]
    d["fills"][0]["count"] = 2
    e = refuse(d, "interactions", '["brick", "brick"]')
    assert "fills[0] body 'fill0[0]' can touch fills[0] body 'fill0[1]'" in str(e)
    assert scenario(box_doc({"type": "ordered", "count": 2})).used_pairs() == [("brick", "brick"),
                                                                             ("brick", "forex")]

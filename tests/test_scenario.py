"""Tests for dembox.scenario: parsing, typed values, every refusal, canonical hash."""

from __future__ import annotations

import copy
import importlib.util
import math
import pickle
import tomllib

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from dembox.scenario import (
    BodySpec,
    Interaction,
    Material,
    Output,
    Scenario,
    ScenarioError,
    ShapeSpec,
    Simulation,
    SupportSpec,
    load_scenario,
    parse_scenario,
)

EXAMPLE = '''\
format = 1
title = "One brick dropped on forex"
[simulation]
dt = 1.0e-5                  # s, or "auto"
duration = 0.3               # s
gravity = [0.0, -9.81, 0.0]  # m/s2; y is up
seed = 1
[output]
file = "brick_drop.h5"       # relative to the current working directory
snapshot_every = 1.0e-3      # s
checkpoint_every = 0.05      # s of simulated time
[materials.brick]
density = 1700.0             # kg/m3
[materials.forex]
density = 1400.0
[[interactions]]             # one per unordered material pair
pair = ["brick", "forex"]
kn = 1.0e5                   # N/m, loading stiffness
en2 = 0.53                   # unloading / loading stiffness, in (0, 1]
kt_kn = 0.42                 # kt / kn, >= 0
mu = 0.46                    # >= 0
[shapes.brick]
type = "box"
size = [0.031, 0.015, 0.008] # outer size, rounding included
radius = 0.001               # sweeping sphere radius, > 0
[[bodies]]
shape = "brick"
material = "brick"
position = [0.0, 0.1, 0.0]            # centre of mass, m
orientation_deg = [20.0, 0.0, 30.0]
velocity = [0.0, 0.0, 0.0]            # optional, default 0
angular_velocity = [0.0, 0.0, 0.0]    # rad/s, world frame, optional, default 0
[[supports]]                 # fixed bodies
name = "floor"
type = "rectangle"
material = "forex"
origin = [-1.0, 0.0, -1.0]
u = [2.0, 0.0, 0.0]
v = [0.0, 0.0, 2.0]
radius = 0.001
'''

BASE = tomllib.loads(EXAMPLE)
HAVE_SHAPES = importlib.util.find_spec("dembox.shapes") is not None
needs_shapes = pytest.mark.skipif(not HAVE_SHAPES, reason="dembox.shapes not present")

TETRA = [[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.02]]
TETRA_FACES = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]


def doc():
    return copy.deepcopy(BASE)


def parse(d):
    return parse_scenario(tomli_w.dumps(d), source="test.toml")


def refuse(d, key, expected=(), found=()):
    """Parse d (a dict or TOML text), expect ScenarioError on key with the given text fragments."""
    text = d if isinstance(d, str) else tomli_w.dumps(d)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, source="test.toml")
    e = info.value
    assert e.key == key, str(e)
    for frag in (expected,) if isinstance(expected, str) else expected:
        assert frag in e.expected, str(e)
    for frag in (found,) if isinstance(found, str) else found:
        assert frag in e.found, str(e)
    assert str(e) == f"{e.key}: expected {e.expected}, found {e.found}"
    return e


# ----------------------------------------------------------------- rotation helpers
from conftest import rx, ry, rz  # noqa: E402  (reference rotation matrices)


def qmat(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# ----------------------------------------------------------------- valid input
def test_example_typed_values():
    s = parse_scenario(EXAMPLE, source="brick.toml")
    assert isinstance(s, Scenario)
    assert s.format == 1 and s.title == "One brick dropped on forex"
    assert s.source == "brick.toml" and s.text == EXAMPLE
    assert s.simulation == Simulation(dt=1e-5, duration=0.3, gravity=(0.0, -9.81, 0.0), seed=1,
                                      dt_safety=0.25, allow_unstable_dt=False, skin=None)
    assert s.output == Output(file="brick_drop.h5", snapshot_every=1e-3, checkpoint_every=0.05)
    assert s.materials == {"brick": Material("brick", 1700.0), "forex": Material("forex", 1400.0)}
    assert s.interactions == (Interaction(("brick", "forex"), 1e5, 0.53, 0.42, 0.46),)
    assert s.shapes == {"brick": ShapeSpec("brick", "box", 0.001, size=(0.031, 0.015, 0.008))}
    (b,) = s.bodies
    assert isinstance(b, BodySpec)
    assert (b.index, b.shape, b.material) == (0, "brick", "brick")
    assert b.position == (0.0, 0.1, 0.0)
    assert b.velocity == (0.0, 0.0, 0.0) and b.angular_velocity == (0.0, 0.0, 0.0)
    assert len(b.orientation) == 4 and all(type(c) is float for c in b.orientation)
    assert s.supports == (SupportSpec(0, "floor", "rectangle", "forex", 0.001,
                                      origin=(-1.0, 0.0, -1.0), u=(2.0, 0.0, 0.0),
                                      v=(0.0, 0.0, 2.0)),)
    assert all(type(x) is float for x in s.simulation.gravity)
    assert type(s.simulation.seed) is int
    assert len(s.canonical_hash) == 64 and int(s.canonical_hash, 16) >= 0
    assert s.interaction("forex", "brick") is s.interactions[0]
    assert s.interaction("brick", "forex") is s.interactions[0]
    assert s.interaction("brick", "brick") is None
    assert s.used_pairs() == [("brick", "forex")]


def test_load_scenario_from_file(tmp_path):
    p = tmp_path / "brick.toml"
    p.write_text(EXAMPLE, encoding="utf-8")
    s = load_scenario(p)
    assert s.source == str(p) and s.text == EXAMPLE
    assert s.canonical_hash == parse_scenario(EXAMPLE).canonical_hash


def test_load_missing_file(tmp_path):
    p = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert info.value.key == str(p)
    assert "readable" in info.value.expected


@pytest.mark.parametrize("angles", [(20.0, 0.0, 30.0), (90.0, 0.0, 0.0), (0.0, 90.0, 0.0),
                                    (0.0, 0.0, 90.0), (-35.0, 170.0, 12.5), (10.0, 20.0, 30.0)])
def test_orientation_deg_convention(angles):
    d = doc()
    d["bodies"][0]["orientation_deg"] = list(angles)
    q = parse(d).bodies[0].orientation
    assert abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-12
    ax, ay, az = (math.radians(a) for a in angles)
    np.testing.assert_allclose(qmat(q), rz(az) @ ry(ay) @ rx(ax), atol=1e-12)


def test_orientation_deg_simple_cases():
    d = doc()
    d["bodies"][0]["orientation_deg"] = [0.0, 0.0, 90.0]  # about z: x -> y
    R = qmat(parse(d).bodies[0].orientation)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    d["bodies"][0]["orientation_deg"] = [90.0, 0.0, 0.0]  # about x: y -> z
    R = qmat(parse(d).bodies[0].orientation)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_orientation_quaternion_and_defaults():
    d = doc()
    b = d["bodies"][0]
    del b["orientation_deg"], b["velocity"], b["angular_velocity"]
    s = parse(d)
    assert s.bodies[0].orientation == (1.0, 0.0, 0.0, 0.0)
    assert s.bodies[0].velocity == (0.0, 0.0, 0.0)
    assert s.bodies[0].angular_velocity == (0.0, 0.0, 0.0)
    h = math.sqrt(0.5)
    b["orientation"] = [h, 0, 0, h]  # integers accepted as numbers
    b["name"] = "b1"
    b["velocity"] = [1, 2, 3]
    s = parse(d)
    assert s.bodies[0].orientation == (h, 0.0, 0.0, h)
    assert s.bodies[0].name == "b1"
    assert s.bodies[0].velocity == (1.0, 2.0, 3.0)
    b["orientation"] = [1.0 + 5e-7, 0.0, 0.0, 0.0]  # within tolerance: kept as written
    assert parse(d).bodies[0].orientation == (1.0 + 5e-7, 0.0, 0.0, 0.0)


def test_optional_simulation_keys_and_auto_dt():
    d = doc()
    d["simulation"].update(dt="auto", dt_safety=0.5, allow_unstable_dt=True, skin=0.002)
    d["output"]["snapshot_every"] = 1e-9  # no dt comparison when dt is "auto"
    sim = parse(d).simulation
    assert sim.dt is None and sim.dt_safety == 0.5 and sim.allow_unstable_dt is True
    assert sim.skin == 0.002
    d["simulation"]["dt_safety"] = 1.0
    assert parse(d).simulation.dt_safety == 1.0


def test_box_support_sphere_and_polyhedron_shapes():
    d = doc()
    d["shapes"]["ball"] = {"type": "sphere", "radius": 0.01}
    d["shapes"]["tet"] = {"type": "polyhedron", "vertices": TETRA, "faces": TETRA_FACES,
                          "radius": 0.001}
    d["bodies"].append({"shape": "ball", "material": "forex", "position": [0, 1, 0],
                        "orientation": [1, 0, 0, 0]})
    d["supports"].append({"name": "wall", "type": "box", "material": "forex",
                          "size": [1.0, 0.5, 0.1], "position": [0, 0.25, 1],
                          "orientation_deg": [0, 0, 10], "radius": 0.01})
    d["interactions"] += [{"pair": ["forex", "forex"], "kn": 1e5, "en2": 1.0, "kt_kn": 0,
                           "mu": 0},
                          {"pair": ["brick", "brick"], "kn": 1e5, "en2": 1, "kt_kn": 0, "mu": 0}]
    s = parse(d)
    assert s.shapes["ball"] == ShapeSpec("ball", "sphere", 0.01)
    tet = s.shapes["tet"]
    assert tet.type == "polyhedron" and tet.vertices == tuple(tuple(v) for v in TETRA)
    assert tet.faces == tuple(tuple(f) for f in TETRA_FACES) and tet.size is None
    wall = s.supports[1]
    assert (wall.type, wall.size, wall.position, wall.origin) == (
        "box", (1.0, 0.5, 0.1), (0.0, 0.25, 1.0), None)
    np.testing.assert_allclose(qmat(wall.orientation), rz(math.radians(10)), atol=1e-12)
    assert s.used_pairs() == [("brick", "forex"), ("forex", "forex")]
    assert s.interaction("forex", "forex").en2 == 1.0


def test_used_pairs():
    d = doc()
    del d["supports"], d["interactions"]
    s = parse(d)  # one free body, nothing to touch: no interaction needed
    assert s.used_pairs() == [] and s.interactions == () and s.supports == ()
    d["bodies"].append(copy.deepcopy(d["bodies"][0]))
    d["bodies"][1]["position"] = [0.0, 0.5, 0.0]
    d["interactions"] = [{"pair": ["brick", "brick"], "kn": 1e5, "en2": 0.5, "kt_kn": 0.4,
                          "mu": 0.5}]
    s = parse(d)
    assert s.used_pairs() == [("brick", "brick")]
    assert s.bodies[1].index == 1 and s.bodies[0].name != s.bodies[1].name


def test_error_is_picklable():
    e = ScenarioError("simulation.dt", "a positive number", "-1.0", source="x.toml")
    e2 = pickle.loads(pickle.dumps(e))
    assert (e2.key, e2.expected, e2.found, e2.source) == ("simulation.dt", "a positive number",
                                                          "-1.0", "x.toml")
    assert str(e2) == "simulation.dt: expected a positive number, found -1.0"


# ----------------------------------------------------------------- refusals
def test_toml_syntax_error():
    e = refuse(EXAMPLE.replace("seed = 1", "seed = = 1"), "test.toml", "valid TOML",
               ("line 7", "column"))
    assert e.source == "test.toml"


def test_unknown_key_suggests_closest():
    d = doc()
    d["simulation"]["durration"] = d["simulation"].pop("duration")
    e = refuse(d, "simulation.durration", ("one of dt, duration", "(did you mean 'duration'?)"),
               "unknown key 'durration'")
    assert "gravity" in e.expected


@pytest.mark.parametrize("where,bad,good", [
    ((), "simulaton", "simulation"),
    (("bodies", 0), "postion", "position"),
    (("interactions", 0), "kt_nk", "kt_kn"),
    (("shapes", "brick"), "raduis", "radius"),
    (("materials", "brick"), "densty", "density"),
    (("supports", 0), "orign", "origin"),
    (("output",), "snapshot_evry", "snapshot_every"),
])
def test_unknown_key_at_every_level(where, bad, good):
    d = doc()
    t = d
    for w in where:
        t = t[w]
    t[bad] = 1.0
    prefix = ".".join(str(w) for w in where).replace(".0", "[0]")
    key = f"{prefix}.{bad}" if prefix else bad
    refuse(d, key, f"(did you mean '{good}'?)", f"unknown key '{bad}'")


def test_unknown_key_without_close_match():
    d = doc()
    d["simulation"]["zzzzzz"] = 1
    e = refuse(d, "simulation.zzzzzz", "one of dt", "unknown key 'zzzzzz'")
    assert "did you mean" not in e.expected


def test_misspelt_shape_type_key():
    d = doc()
    d["shapes"]["brick"]["tpye"] = d["shapes"]["brick"].pop("type")
    refuse(d, "shapes.brick.tpye", "(did you mean 'type'?)")


@pytest.mark.parametrize("path,key", [
    (("simulation", "duration"), "simulation.duration"),
    (("simulation", "dt"), "simulation.dt"),
    (("simulation", "seed"), "simulation.seed"),
    (("output", "file"), "output.file"),
    (("interactions", 0, "mu"), "interactions[0].mu"),
    (("bodies", 0, "position"), "bodies[0].position"),
    (("bodies", 0, "shape"), "bodies[0].shape"),
    (("shapes", "brick", "radius"), "shapes.brick.radius"),
    (("shapes", "brick", "size"), "shapes.brick.size"),
    (("supports", 0, "name"), "supports[0].name"),
    (("materials", "forex", "density"), "materials.forex.density"),
    (("format",), "format"),
    (("simulation",), "simulation"),
])
def test_missing_required_key(path, key):
    d = doc()
    t = d
    for p in path[:-1]:
        t = t[p]
    del t[path[-1]]
    refuse(d, key, found="missing")


def test_missing_free_bodies():
    d = doc()
    del d["bodies"]
    refuse(d, "bodies", "[[bodies]]", "missing")
    d["bodies"] = []
    refuse(d, "bodies", "at least one", "none")


@pytest.mark.parametrize("path,value,key,found", [
    (("materials", "brick", "density"), "1700", "materials.brick.density", 'a string "1700"'),
    (("interactions", 0, "kn"), True, "interactions[0].kn", "a boolean true"),
    (("simulation", "duration"), [0.3], "simulation.duration", "an array"),
    (("bodies", 0, "position"), [0.0, 0.1], "bodies[0].position", "an array of 2 items"),
    (("bodies", 0, "velocity"), [0.0, 0.1, 0.0, 1.0], "bodies[0].velocity", "4 items"),
    (("bodies", 0, "position"), [0.0, "a", 0.0], "bodies[0].position", 'item 1 is a string "a"'),
    (("bodies", 0, "angular_velocity"), [0.0, False, 0.0], "bodies[0].angular_velocity",
     "item 1 is a boolean"),
    (("simulation", "gravity"), [0.0, float("nan"), 0.0], "simulation.gravity", "item 1 is nan"),
    (("bodies", 0, "position"), [float("inf"), 0.0, 0.0], "bodies[0].position", "item 0 is inf"),
    (("simulation", "duration"), float("nan"), "simulation.duration", "nan"),
    (("interactions", 0, "mu"), float("-inf"), "interactions[0].mu", "-inf"),
    (("simulation", "seed"), 1.5, "simulation.seed", "a float 1.5"),
    (("simulation", "seed"), -1, "simulation.seed", "-1"),
    (("simulation", "allow_unstable_dt"), 1, "simulation.allow_unstable_dt", "an integer 1"),
    (("output", "file"), 3, "output.file", "an integer 3"),
    (("title",), 7, "title", "an integer 7"),
    (("simulation", "dt"), "fast", "simulation.dt", 'a string "fast"'),
    (("simulation",), 3, "simulation", "an integer 3"),
])
def test_wrong_type(path, value, key, found):
    d = doc()
    t = d
    for p in path[:-1]:
        t = t[p]
    t[path[-1]] = value
    refuse(d, key, found=found)


def test_orientation_quaternion_length():
    d = doc()
    del d["bodies"][0]["orientation_deg"]
    d["bodies"][0]["orientation"] = [1.0, 0.0, 0.0]
    refuse(d, "bodies[0].orientation", "quaternion", "an array of 3 items")


def test_bodies_as_table_not_array():
    d = doc()
    d["bodies"] = d["bodies"][0]
    refuse(d, "bodies", "[[bodies]]", "a table")


@pytest.mark.parametrize("value", [0.0, -0.1, 1.0001, 2])
def test_en2_outside_unit_interval(value):
    d = doc()
    d["interactions"][0]["en2"] = value
    refuse(d, "interactions[0].en2", "(0, 1]", repr(value) if isinstance(value, float) else "2")


@pytest.mark.parametrize("value", [-1.0e5, 0.0])
def test_kn_not_positive(value):
    d = doc()
    d["interactions"][0]["kn"] = value
    refuse(d, "interactions[0].kn", "positive", repr(value))


@pytest.mark.parametrize("name", ["kt_kn", "mu"])
def test_negative_kt_kn_and_mu(name):
    d = doc()
    d["interactions"][0][name] = -0.1
    refuse(d, f"interactions[0].{name}", ">= 0", "-0.1")
    d["interactions"][0][name] = 0.0
    parse(d)  # zero is allowed


@pytest.mark.parametrize("path,key", [
    (("materials", "brick", "density"), "materials.brick.density"),
    (("simulation", "dt"), "simulation.dt"),
    (("simulation", "duration"), "simulation.duration"),
    (("output", "snapshot_every"), "output.snapshot_every"),
    (("output", "checkpoint_every"), "output.checkpoint_every"),
    (("shapes", "brick", "radius"), "shapes.brick.radius"),
    (("supports", 0, "radius"), "supports[0].radius"),
    (("simulation", "skin"), "simulation.skin"),
])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive(path, key, value):
    d = doc()
    t = d
    for p in path[:-1]:
        t = t[p]
    t[path[-1]] = value
    refuse(d, key, "positive", repr(value))


def test_sphere_radius_non_positive():
    d = doc()
    d["shapes"]["ball"] = {"type": "sphere", "radius": -0.01}
    refuse(d, "shapes.ball.radius", "positive", "-0.01")


@pytest.mark.parametrize("value", [0.0, 1.5])
def test_dt_safety_range(value):
    d = doc()
    d["simulation"]["dt_safety"] = value
    refuse(d, "simulation.dt_safety", "(0, 1]", repr(value))


@pytest.mark.parametrize("name", ["snapshot_every", "checkpoint_every"])
def test_output_interval_smaller_than_dt(name):
    d = doc()
    d["output"][name] = 5e-6
    refuse(d, f"output.{name}", "at least simulation.dt = 1e-05", "5e-06")


def test_non_unit_quaternion_refused():
    d = doc()
    del d["bodies"][0]["orientation_deg"]
    d["bodies"][0]["orientation"] = [1.0, 0.1, 0.0, 0.0]
    refuse(d, "bodies[0].orientation", "unit quaternion", ("[1.0, 0.1, 0.0, 0.0]", "|q| ="))
    d["bodies"][0]["orientation"] = [1.0 + 2e-6, 0.0, 0.0, 0.0]
    refuse(d, "bodies[0].orientation", "unit quaternion")


def test_orientation_and_orientation_deg_both():
    d = doc()
    d["bodies"][0]["orientation"] = [1.0, 0.0, 0.0, 0.0]
    refuse(d, "bodies[0].orientation", "not both", "both")


@pytest.mark.parametrize("value,found", [(2, "an integer 2"), (1.0, "a float 1.0"),
                                         ("1", 'a string "1"'), (True, "a boolean")])
def test_format_must_be_1(value, found):
    d = doc()
    d["format"] = value
    refuse(d, "format", "1", found)


def test_duplicate_interaction_pair_either_order():
    d = doc()
    dup = dict(d["interactions"][0], pair=["forex", "brick"])
    d["interactions"].append(dup)
    refuse(d, "interactions[1].pair", "interactions[0]", '["forex", "brick"]')
    d["interactions"][1]["pair"] = ["brick", "forex"]
    refuse(d, "interactions[1].pair", "not already given")


def test_pair_unknown_material():
    d = doc()
    d["interactions"][0]["pair"] = ["brick", "forx"]
    refuse(d, "interactions[0].pair", ("material", "did you mean 'forex'"), "'forx'")
    d["interactions"][0]["pair"] = ["brick"]
    refuse(d, "interactions[0].pair", "2 material names", "an array of 1 item")


def test_body_unknown_shape_or_material():
    d = doc()
    d["bodies"][0]["shape"] = "brik"
    refuse(d, "bodies[0].shape", ("shape", "'brick'", "did you mean 'brick'"), "'brik'")
    d = doc()
    d["bodies"][0]["material"] = "granite"
    refuse(d, "bodies[0].material", "material", "'granite'")
    d = doc()
    d["supports"][0]["material"] = "steel"
    refuse(d, "supports[0].material", "material", "'steel'")


def test_duplicate_support_names():
    d = doc()
    d["supports"].append(dict(d["supports"][0]))
    refuse(d, "supports[1].name", ("unique", "supports[0]"), "'floor'")


def test_support_name_same_as_body_name():
    d = doc()
    d["bodies"][0]["name"] = "floor"
    refuse(d, "supports[0].name", "bodies[0]", "'floor'")


def test_duplicate_body_names():
    d = doc()
    d["bodies"][0]["name"] = "a"
    d["bodies"].append(dict(d["bodies"][0], position=[0, 1, 0]))
    d["interactions"].append({"pair": ["brick", "brick"], "kn": 1, "en2": 1, "kt_kn": 0, "mu": 0})
    refuse(d, "bodies[1].name", "bodies[0]", "'a'")


@pytest.mark.parametrize("size,found", [([0.031, -0.015, 0.008], "-0.015"),
                                        ([0.031, 0.015], "an array of 2 items"),
                                        ([0.031, 0.0, 0.008], "0.0"),
                                        ("big", 'a string "big"')])
def test_box_size_not_three_positive_numbers(size, found):
    d = doc()
    d["shapes"]["brick"]["size"] = size
    refuse(d, "shapes.brick.size", "3 positive numbers", found)


@pytest.mark.parametrize("radius", [0.004, 0.005])
def test_box_radius_too_large(radius):
    d = doc()
    d["shapes"]["brick"]["radius"] = radius
    refuse(d, "shapes.brick.radius", "half of the smallest size (0.004 m)", repr(radius))


def test_support_box_checks():
    d = doc()
    d["supports"][0] = {"name": "block", "type": "box", "material": "forex",
                        "size": [1.0, 1.0, 0.1], "position": [0, -0.05, 0], "radius": 0.05}
    refuse(d, "supports[0].radius", "half of the smallest size")
    d["supports"][0]["radius"] = 0.01
    d["supports"][0]["origin"] = [0, 0, 0]
    refuse(d, "supports[0].origin", "one of", "unknown key 'origin'")
    del d["supports"][0]["origin"]
    d["supports"][0]["orientation"] = [0.0, 0.0, 0.0, 0.5]
    refuse(d, "supports[0].orientation", "unit quaternion")


def test_shape_and_support_type():
    d = doc()
    d["shapes"]["brick"]["type"] = "boxx"
    refuse(d, "shapes.brick.type", ('"box"', "did you mean 'box'"), 'a string "boxx"')
    d = doc()
    d["supports"][0]["type"] = "plane"
    refuse(d, "supports[0].type", '"rectangle"', 'a string "plane"')
    d = doc()
    d["shapes"]["ball"] = {"type": "sphere", "radius": 0.01, "size": [1, 1, 1]}
    refuse(d, "shapes.ball.size", "one of type, radius", "unknown key 'size'")


def test_rectangle_degenerate():
    d = doc()
    d["supports"][0]["v"] = [4.0, 0.0, 0.0]
    refuse(d, "supports[0].v", "not parallel to u")
    d["supports"][0]["u"] = [0.0, 0.0, 0.0]
    refuse(d, "supports[0].u", "non-zero")


def test_polyhedron_too_few_vertices():
    d = doc()
    d["shapes"]["tet"] = {"type": "polyhedron", "vertices": TETRA[:3], "radius": 0.001}
    refuse(d, "shapes.tet.vertices", "at least 4 vertices", "an array of 3 items")
    d["shapes"]["tet"]["vertices"] = TETRA[:3] + [[0.0, 1.0]]
    refuse(d, "shapes.tet.vertices[3]", "3 finite numbers", "an array of 2 items")


@pytest.mark.parametrize("faces,key,found", [
    ([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 4]], "shapes.tet.faces[3]", "index 4 out of range"),
    ([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, -1, 3]], "shapes.tet.faces[3]", "index -1 out of range"),
    ([[0, 2, 1], [0, 1, 1], [0, 3, 2], [1, 2, 3]], "shapes.tet.faces[1]", "repeated index"),
    ([[0, 2, 1], [0, 1], [0, 3, 2], [1, 2, 3]], "shapes.tet.faces[1]", "an array of 2 items"),
    ([[0, 2, 1], [0, 1.0, 3], [0, 3, 2], [1, 2, 3]], "shapes.tet.faces[1]", "not an integer"),
    ([[0, 2, 1], [0, 1, 3]], "shapes.tet.faces", "an array of 2 items"),
])
def test_polyhedron_bad_face_indices(faces, key, found):
    d = doc()
    d["shapes"]["tet"] = {"type": "polyhedron", "vertices": TETRA, "faces": faces,
                          "radius": 0.001}
    refuse(d, key, found=found)


@needs_shapes
def test_polyhedron_geometry_errors_come_from_shapes():
    d = doc()
    cube = [[x, y, z] for x in (0.0, 0.02) for y in (0.0, 0.02) for z in (0.0, 0.02)]
    # A non-planar "face": vertex 7 pushed out of the top face, faces given explicitly.
    cube_faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                  [1, 5, 7, 3]]
    bent = [list(v) for v in cube]
    bent[7] = [0.02, 0.02, 0.03]
    d["shapes"]["cube"] = {"type": "polyhedron", "vertices": bent, "faces": cube_faces,
                           "radius": 0.001}
    with pytest.raises(ScenarioError) as info:
        parse(d)
    assert info.value.key.startswith("shapes.cube")
    # The same cube without the dent is accepted, with or without faces.
    d["shapes"]["cube"]["vertices"] = cube
    parse(d)
    del d["shapes"]["cube"]["faces"]
    parse(d)


@needs_shapes
def test_polyhedron_non_convex_refused():
    d = doc()
    # a point inside the hull given with explicit faces that make a non-convex solid:
    # tetrahedron whose apex is pushed inside through the base.
    verts = [[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.02, 0.0], [0.02, 0.02, 0.0],
             [0.01, 0.01, -0.005], [0.01, 0.01, 0.02]]
    faces = [[0, 4, 1], [1, 4, 3], [3, 4, 2], [2, 4, 0],
             [0, 1, 5], [1, 3, 5], [3, 2, 5], [2, 0, 5]]
    d["shapes"]["gem"] = {"type": "polyhedron", "vertices": verts, "faces": faces,
                          "radius": 0.001}
    parse(d)  # convex bipyramid: accepted
    verts[4] = [0.01, 0.01, 0.005]  # base apex pushed inwards: non-convex
    with pytest.raises(ScenarioError) as info:
        parse(d)
    assert info.value.key.startswith("shapes.gem")


def test_missing_interaction_body_support():
    d = doc()
    del d["interactions"]
    refuse(d, "interactions",
           'an entry with pair = ["brick", "forex"] (bodies[0] can touch supports[0] \'floor\')',
           "none")


def test_missing_interaction_between_free_bodies():
    d = doc()
    del d["supports"]
    d["bodies"].append(dict(d["bodies"][0], position=[0.0, 1.0, 0.0]))
    refuse(d, "interactions",
           'pair = ["brick", "brick"] (bodies[0] can touch bodies[1])', "none")
    d["bodies"][1]["material"] = "forex"
    interactions = d.pop("interactions")
    refuse(d, "interactions",
           'pair = ["brick", "forex"] (bodies[0] can touch bodies[1])', "none")
    d["interactions"] = interactions
    d["interactions"][0]["pair"] = ["forex", "brick"]
    parse(d)  # either order satisfies the pair


# ----------------------------------------------------------------- hypothesis round trip
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec3 = st.lists(finite, min_size=3, max_size=3)
quat = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
    lambda q: sum(c * c for c in q) > 0.01)


@settings(max_examples=60, deadline=None)
@given(position=vec3, velocity=vec3, omega=vec3, gravity=vec3, q=quat)
def test_vectors_and_quaternions_round_trip(position, velocity, omega, gravity, q):
    n = math.sqrt(sum(c * c for c in q))
    q = [c / n for c in q]
    d = doc()
    b = d["bodies"][0]
    del b["orientation_deg"]
    b.update(position=position, velocity=velocity, angular_velocity=omega, orientation=q)
    d["simulation"]["gravity"] = gravity
    s = parse(d)
    assert s.bodies[0].position == tuple(position)
    assert s.bodies[0].velocity == tuple(velocity)
    assert s.bodies[0].angular_velocity == tuple(omega)
    assert s.bodies[0].orientation == tuple(q)
    assert s.simulation.gravity == tuple(gravity)


@settings(max_examples=30, deadline=None)
@given(angles=st.lists(st.floats(-720.0, 720.0), min_size=3, max_size=3))
def test_orientation_deg_gives_unit_quaternion(angles):
    d = doc()
    d["bodies"][0]["orientation_deg"] = angles
    q = parse(d).bodies[0].orientation
    assert abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-12
    ax, ay, az = (math.radians(a) for a in angles)
    np.testing.assert_allclose(qmat(q), rz(az) @ ry(ay) @ rx(ax), atol=1e-12)


# ----------------------------------------------------------------- canonical hash
def test_canonical_hash_ignores_comments_whitespace_and_order():
    h = parse_scenario(EXAMPLE).canonical_hash
    stripped = "\n".join(line.split("#")[0].rstrip() for line in EXAMPLE.splitlines())
    assert parse_scenario(stripped).canonical_hash == h
    assert parse_scenario("\n\n" + EXAMPLE.replace(" = ", "=")).canonical_hash == h
    # reorder: tables and keys in another order, dumped by tomli_w
    d = doc()
    reordered = {k: d[k] for k in reversed(list(d))}
    reordered["simulation"] = {k: d["simulation"][k] for k in reversed(list(d["simulation"]))}
    reordered["materials"] = {"forex": d["materials"]["forex"], "brick": d["materials"]["brick"]}
    assert parse(reordered).canonical_hash == h
    assert parse_scenario(EXAMPLE, source="elsewhere.toml").canonical_hash == h


@pytest.mark.parametrize("old,new", [("mu = 0.46", "mu = 0.47"), ("seed = 1", "seed = 2"),
                                     ('file = "brick_drop.h5"', 'file = "b.h5"'),
                                     ("0.0, 0.1, 0.0]", "0.0, 0.1000001, 0.0]")])
def test_canonical_hash_sensitive_to_values(old, new):
    assert old in EXAMPLE
    assert (parse_scenario(EXAMPLE.replace(old, new)).canonical_hash
            != parse_scenario(EXAMPLE).canonical_hash)

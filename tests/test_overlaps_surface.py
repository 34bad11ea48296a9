"""Overlaps at the start against a terrain surface (dembox.overlaps, docs/terrain.md): the
surface is not a convex core, so a block resting above a fold of it (inside its convex hull)
does not intersect it, and a block whose core crosses one of its triangles does."""
import math

import numpy as np
import pytest

from dembox.engine.simulation import Simulation
from dembox.model import build_model
from dembox.overlaps import initial_overlaps
from dembox.scenario import parse_scenario

from terrain_helpers import surface, with_surface

S = math.sqrt(0.5)
SCENE = """
format = 1
[simulation]
dt = 1.0e-5
duration = 0.001
gravity = [0.0, -9.81, 0.0]
seed = 1
[output]
file = "x.h5"
snapshot_every = 0.001
checkpoint_every = 0.001
[materials.brick]
density = 1700.0
[materials.forex]
density = 1400.0
[[interactions]]
pair = ["brick", "forex"]
kn = 1.0e5
en2 = 0.53
kt_kn = 0.42
mu = 0.46
[shapes.brick]
type = "box"
size = [0.031, 0.015, 0.008]
radius = 0.001
[[bodies]]
shape = "brick"
material = "brick"
position = [{x:.6f}, {y:.6f}, 0.0]
orientation_deg = [90.0, 0.0, -45.0]   # the 8 mm axis along the slope's normal (s, s, 0)
[[supports]]
name = "plates"
type = "rectangle"
material = "forex"
origin = [0.0, -0.001, -0.5]
u = [1.5, 0.0, 0.0]
v = [0.0, 0.0, 1.0]
radius = 0.001
"""
# the small device's plates (scenarios/small_device_plates.obj): the slope's and the run-out's
# cores joined at their fold; a brick on the slope lies inside their convex hull
PLATES = np.array([[-1.061367, 1.059953, -0.5], [-1.061367, 1.059953, 0.5], [-0.000414, -0.001, -0.5],
                   [-0.000414, -0.001, 0.5], [1.5, -0.001, -0.5], [1.5, -0.001, 0.5]])
TRIANGLES = [[0, 1, 3], [0, 3, 2], [2, 3, 5], [2, 5, 4]]


def _overlaps(height):
    """The brick flat on the slope at (-0.5, 0.5), its centre `height` above the slope's surface."""
    sc = parse_scenario(SCENE.format(x=-0.5 + height * S, y=0.5 + height * S), "<overlaps>")
    sc = with_surface(sc, "plates", surface("plates", PLATES, TRIANGLES, 0.001))
    sim = Simulation(build_model(sc))
    sim.initialise()
    return initial_overlaps(sim)


@pytest.mark.parametrize("height, intersecting, shallow", [
    (0.0045, False, False),    # 0.5 mm above the surface: apart
    (0.003, False, True),      # the shells overlap by 1 mm, the cores are apart
    (-0.002, True, False),     # the core crosses the slope's core by 2 mm
])
def test_a_brick_on_the_slope_of_a_folded_surface(height, intersecting, shallow):
    rep = _overlaps(height)
    assert bool(rep.intersecting) == intersecting
    assert (rep.shallow_count > 0) == shallow
    if intersecting:
        assert rep.intersecting[0][2] == pytest.approx(0.002, abs=1e-6)
    if shallow:
        assert rep.shallow_max == pytest.approx(0.001, abs=1e-6)

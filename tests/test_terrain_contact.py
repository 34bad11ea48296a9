"""Contact with triangulated terrain (issue 17, docs/terrain.md): a block meets a surface
of many triangles exactly as it meets one plane where the triangles are coplanar, and a
real crest with its true normal.  Reference values: the analytic sliding acceleration,
the weight, and the same scene on rectangles (an independent code path: the convex
rectangle support of the paper's device)."""
import math

import numpy as np
import pytest

from dembox.engine.simulation import Simulation
from dembox.model import build_model
from dembox.scenario import parse_scenario

from terrain_helpers import rectangle_as_triangles, surface, with_surface

G = 9.81
MU = 0.46
SCENE = """
format = 1
[simulation]
dt = 1.0e-5
duration = 2.0
gravity = [0.0, -9.81, 0.0]
seed = 1
[output]
file = "x.h5"
snapshot_every = 0.01
checkpoint_every = 1.0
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
size = [0.031, 0.008, 0.015]
radius = 0.001
[[bodies]]
shape = "brick"
material = "brick"
position = {position}
orientation_deg = {orientation}
[[supports]]
name = "ground"
type = "rectangle"
material = "forex"
origin = {origin}
u = {u}
v = {v}
radius = 0.001
"""


def _incline(theta_deg, x0=0.0, lift=0.005):
    """A brick lying flat on the plane through the origin descending along +x at theta,
    its centre lift above the plane's core (5 mm: its core 2 mm, the two radii, above it):
    (scenario, u, v, origin, n)."""
    th = math.radians(theta_deg)
    down = np.array([math.cos(th), -math.sin(th), 0.0])
    n = np.array([math.sin(th), math.cos(th), 0.0])
    origin = -0.5 * down - np.array([0.0, 0.0, 0.15])
    u = 1.0 * down
    v = np.array([0.0, 0.0, 0.3])
    pos = x0 * down + lift * n
    def arr(x):
        return "[" + ", ".join(repr(float(c)) for c in x) + "]"
    text = SCENE.format(position=arr(pos), orientation=arr([0.0, 0.0, -theta_deg]), origin=arr(origin), u=arr(u),
                        v=arr(v))
    return parse_scenario(text), origin, u, v, down


def _run(scenario, steps, every):
    sim = Simulation(build_model(scenario))
    sim.initialise()
    out = []
    for _ in range(steps // every):
        sim.advance(every)
        out.append((sim.time, sim.state.pos[0].copy(), sim.state.vel[0].copy()))
    return sim, out


def _random_triangles(origin, u, v, n=(16, 10), seed=3):
    P, T = rectangle_as_triangles(origin, u, v, n[0], n[1], jitter=0.3, seed=seed)
    return surface("ground", P, T, 0.001)


def test_brick_slides_down_a_plane_of_random_triangles_as_on_one_plane():
    """30 deg, mu = 0.46 < tan 30: a = g (sin - mu cos) within 1 %, and the velocity along
    the slope is that of the same slide on one rectangle within 1e-6 m/s at every sample
    (no jump at the edge crossings: its four bottom corners cross about 25 triangle edges
    over its 12 cm path)."""
    sc, origin, u, v, down = _incline(30.0, x0=-0.3)
    surf = _random_triangles(origin, u, v, n=(40, 12))         # 960 triangles, 2.5 cm along the slope
    assert surf.n_triangles == 960
    steps, every = 50000, 500                                  # 0.5 s
    _, plane = _run(sc, steps, every)
    _, tri = _run(with_surface(sc, "ground", surf), steps, every)
    t = np.array([r[0] for r in tri])
    v_tri = np.array([r[2] @ down for r in tri])
    v_plane = np.array([r[2] @ down for r in plane])
    assert np.max(np.abs(v_tri - v_plane)) < 1e-6
    late = t > 0.05                                            # past the settling of the first contact
    a = np.polyfit(t[late], v_tri[late], 1)[0]
    expected = G * (math.sin(math.radians(30)) - MU * math.cos(math.radians(30)))
    assert abs(a / expected - 1.0) < 0.01, (a, expected)
    # steady sliding: the velocity is linear in time (no step at any crossing)
    resid = v_tri[late] - np.polyval(np.polyfit(t[late], v_tri[late], 1), t[late])
    assert np.max(np.abs(resid)) < 1e-3 * v_tri[-1]
    travelled = (tri[-1][1] - tri[0][1]) @ down
    assert travelled > 0.1


def test_brick_sticks_on_a_plane_of_random_triangles_below_the_friction_angle():
    """20 deg, mu = 0.46 > tan 20: the brick stays (creep below 1 um over 1 s)."""
    sc, origin, u, v, down = _incline(20.0)
    sim, out = _run(with_surface(sc, "ground", _random_triangles(origin, u, v)), 150000, 50000)
    x = [r[1] @ down for r in out]           # t = 0.5, 1.0, 1.5 s
    assert abs(x[2] - x[0]) < 1e-6, x


def test_brick_across_a_shared_edge_weighs_its_weight_with_the_contacts_of_one_rectangle():
    """A brick at rest across the diagonal of a square of two triangles: sum of the
    normal forces = m g within 1e-6, as many contacts as on the rectangle (its four bottom
    corners)."""
    sc, origin, u, v, down = _incline(0.0, x0=0.0)
    # the shared edge (the square's diagonal) runs under the brick's centre
    P = np.array([origin, origin + u, origin + u + v, origin + v])
    P[:, 2] -= 0.0
    surf = surface("ground", np.array([[-0.3, 0.0, -0.3], [0.3, 0.0, -0.3], [0.3, 0.0, 0.3], [-0.3, 0.0, 0.3]]),
                   np.array([[0, 1, 2], [0, 2, 3]]), 0.001)
    results = []
    for scene in (sc, with_surface(sc, "ground", surf)):
        sim, _ = _run(scene, 60000, 60000)                     # 0.6 s: at rest
        c = sim.contacts()
        fn = float(np.sum(c["fn"] * c["normal"][:, 1]))
        mg = float(sim.model.geometry.mass[0]) * G
        assert abs(fn / mg - 1.0) < 1e-6, (fn, mg)
        results.append((sim.n_contacts, fn))
    assert results[0][0] == results[1][0] == 4


def test_brick_drop_on_a_two_triangle_floor_reproduces_the_rectangle():
    """scenarios/brick_drop.toml's floor as two triangles: the peak height after the first
    rebound within 0.1 % of the rectangle's."""
    from pathlib import Path

    from dembox.scenario import load_scenario
    sc = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "brick_drop.toml")
    P = np.array([[-1.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
    surf = surface("floor", P, np.array([[0, 1, 2], [0, 2, 3]]), 0.001)
    peaks = []
    for scene in (sc, with_surface(sc, "floor", surf)):
        sim = Simulation(build_model(scene))
        sim.initialise()
        y, vy = [], []
        for _ in range(32000 // 50):
            sim.advance(50)
            y.append(sim.state.pos[0, 1])
            vy.append(sim.state.vel[0, 1])
        y, vy = np.array(y), np.array(vy)
        first_up = np.argmax(vy > 0)                       # after the first impact
        later = np.arange(y.shape[0]) > first_up
        top = np.flatnonzero(later & (np.roll(vy, 1) > 0) & (vy <= 0))[0]
        peaks.append(y[top])
    assert abs(peaks[1] / peaks[0] - 1.0) < 1e-3, peaks


def _crest_surface(theta_deg=30.0, nx=6, nz=4):
    """A horizontal plane for x < 0 and a plane descending at theta for x > 0 (a convex
    crest of 180 - theta deg along z at x = 0), each a grid of triangles."""
    th = math.radians(theta_deg)
    a, ta = rectangle_as_triangles([-0.3, 0.0, -0.15], [0.3, 0.0, 0.0], [0.0, 0.0, 0.3], nx, nz)
    b, tb = rectangle_as_triangles([0.0, 0.0, -0.15], [0.3 * math.cos(th), -0.3 * math.sin(th), 0.0],
                                   [0.0, 0.0, 0.3], nx, nz)
    P = np.concatenate([a, b])
    T = np.concatenate([ta, tb + a.shape[0]])
    # merge the crest's duplicated vertices
    key, inverse = np.unique(np.round(P, 12), axis=0, return_inverse=True)
    return surface("ground", key, inverse.reshape(-1)[T], 0.001)


def test_brick_sliding_over_a_crest_meets_the_crest_normal_and_keeps_its_energy_budget():
    """A brick pushed at 1 m/s on the horizontal plane slides over a 150 deg crest onto the
    30 deg slope: while it crosses, every contact normal lies in the crest's cone (between
    the two planes' normals), some contact is on the crest itself (a vertex-edge or
    edge-edge contact), and KE + PE + elastic + dissipated stays within 1e-3 of the start."""
    th = math.radians(30.0)
    sc, origin, u, v, down = _incline(0.0, x0=-0.04)
    surf = _crest_surface()
    import dataclasses
    bodies = (dataclasses.replace(sc.bodies[0], velocity=(1.0, 0.0, 0.0)),)
    sc = dataclasses.replace(sc, bodies=bodies)
    scene = with_surface(sc, "ground", surf)
    sim = Simulation(build_model(scene))
    sim.initialise()
    e0 = sim.energies()
    n_a = np.array([0.0, 1.0, 0.0])
    n_b = np.array([math.sin(th), math.cos(th), 0.0])
    crest_contacts = 0
    worst_budget = 0.0
    for _ in range(300):                                  # 0.3 s
        sim.advance(100)
        c = sim.contacts()
        for k in range(c["kind"].shape[0]):
            n = c["normal"][k]
            # in the cone spanned by n_a and n_b: n = alpha n_a + beta n_b, alpha, beta >= 0
            m = np.linalg.lstsq(np.stack([n_a, n_b], 1), n, rcond=None)[0]
            assert m.min() > -1e-6 and np.linalg.norm(np.stack([n_a, n_b], 1) @ m - n) < 1e-6, n
            if m.min() > 1e-3 and c["kind"][k] in (2, 3):
                crest_contacts += 1
        e = sim.energies()
        worst_budget = max(worst_budget, abs(e["total"] - e0["total"]))
    assert crest_contacts > 0
    assert sim.state.pos[0, 0] > 0.05 and sim.state.pos[0, 1] < 0.0    # it went over
    scale = e0["kinetic"] + float(sim.model.geometry.mass[0]) * G * 0.05
    assert worst_budget < 1e-3 * scale, (worst_budget, scale)


def test_each_triangle_has_its_own_material():
    """A 30 deg plane of two regions, forex (mu 0.46) up the slope and a slippery material
    (mu 0.10) below: the brick slides at g (sin - mu cos) of the region under it, within
    1 %, both in one run (per-triangle materials of one surface, docs/terrain.md)."""
    import dataclasses

    from dembox.scenario.model import Interaction, Material
    sc, origin, u, v, down = _incline(30.0, x0=-0.35)
    sc = dataclasses.replace(
        sc, materials={**sc.materials, "ice": Material("ice", 900.0)},
        interactions=sc.interactions + (Interaction(("brick", "ice"), 1.0e5, 0.53, 0.42, 0.10),))
    P, T = rectangle_as_triangles(origin, u, v, 40, 12, jitter=0.3, seed=5)
    surf = surface("ground", P, T, 0.001)
    centre_along = (P[T].mean(axis=1) - origin) @ down
    surf = dataclasses.replace(surf, materials=("forex", "ice"), material=(centre_along > 0.25).astype(np.int64))
    _, out = _run(with_surface(sc, "ground", surf), 70000, 500)
    t = np.array([r[0] for r in out])
    x = np.array([(r[1] - origin) @ down for r in out])
    vel = np.array([r[2] @ down for r in out])
    for mu, where in ((MU, (t > 0.05) & (x < 0.25 - 0.02)), (0.10, x > 0.25 + 0.02)):
        assert np.count_nonzero(where) > 10
        a = np.polyfit(t[where], vel[where], 1)[0]
        expected = G * (math.sin(math.radians(30)) - mu * math.cos(math.radians(30)))
        assert abs(a / expected - 1.0) < 0.01, (mu, a, expected)


def test_a_raster_of_a_plane_and_the_mesh_of_that_plane_give_the_same_motion(tmp_path):
    """The same 30 deg plane read from an ESRI ASCII grid (2 cm cells: 3762 triangles) and
    from an OBJ of two triangles: the sliding brick's positions agree within 1e-9 m over
    0.3 s (the triangles' planes differ by the rounding of the elevations only)."""
    from dembox.terrain.raster_io import write_raster
    from dembox.terrain.surface import GridGeoref
    th = math.radians(30.0)
    g = GridGeoref(nrows=20, ncols=100, west=-1.0, north=0.2, dx=0.02, dy=0.02, nodata=-9999.0)
    e, n = g.cell_centres()
    E, _ = np.meshgrid(e, n)
    write_raster(tmp_path / "plane.asc", -math.tan(th) * E, g)
    x0, x1, z0, z1 = float(e[0]), float(e[-1]), float(-n[0]), float(-n[-1])
    y0, y1 = -math.tan(th) * x0, -math.tan(th) * x1
    (tmp_path / "plane.obj").write_text(
        f"v {x0!r} {y0!r} {z0!r}\nv {x1!r} {y1!r} {z0!r}\nv {x1!r} {y1!r} {z1!r}\nv {x0!r} {y0!r} {z1!r}\n"
        "f 1 2 3\nf 1 3 4\n")
    sc, *_ = _incline(30.0, x0=-0.3)
    text = SCENE.split("[[supports]]")[0]
    runs = []
    for support in ('type = "grid"\nfile = "plane.asc"', 'type = "mesh"\nfile = "plane.obj"'):
        body = sc.bodies[0]
        doc = (text.format(position=list(body.position), orientation="[0.0, 0.0, -30.0]")
               + f'[[supports]]\nname = "ground"\n{support}\nmaterial = "forex"\nradius = 0.001\n')
        path = tmp_path / "scene.toml"
        path.write_text(doc)
        from dembox.scenario import load_scenario
        scene = load_scenario(path)
        assert scene.supports[0].surface.n_triangles == (2 * 19 * 99 if "grid" in support else 2)
        _, out = _run(scene, 30000, 1000)
        runs.append(np.array([r[1] for r in out]))
    assert np.max(np.abs(runs[0] - runs[1])) < 1e-9
    assert np.linalg.norm(runs[0][-1] - runs[0][0]) > 0.02          # it slid


@pytest.mark.parametrize("height", [0.0045, 0.0])
def test_a_core_through_a_surface_is_measured_as_through_the_rectangle(height):
    """dembox run refuses cores that interpenetrate at the start (overlaps.py): a brick
    whose core goes 2 mm (6.5 mm) below a two-triangle floor is found with the depth the
    separating-axis test gives for the rectangle of the same floor."""
    import dataclasses

    from dembox.overlaps import initial_overlaps
    from dembox.scenario import load_scenario
    from pathlib import Path
    sc = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "brick_drop.toml")
    b = dataclasses.replace(sc.bodies[0], position=(0.1, height, 0.05), orientation=(1.0, 0.0, 0.0, 0.0))
    sc = dataclasses.replace(sc, bodies=(b,))
    P = np.array([[-1.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
    depths = []
    for scene in (sc, with_surface(sc, "floor", surface("floor", P, np.array([[0, 1, 2], [0, 2, 3]]), 0.001))):
        sim = Simulation(build_model(scene))
        sim.initialise()
        rep = initial_overlaps(sim)
        assert len(rep.intersecting) == 1
        depths.append(rep.intersecting[0][2])
    assert depths[0] == pytest.approx(0.0065 - height, abs=1e-12)
    assert depths[1] == pytest.approx(depths[0], abs=1e-12)


@pytest.mark.parametrize("lift, intersecting, shallow", [
    (0.0055, False, False),    # 0.5 mm above: apart
    (0.004, False, True),      # the shells overlap by 1 mm, the cores are apart
    (0.001, True, False),      # the core crosses the slope's core by 2 mm
])
def test_a_brick_on_the_slope_of_a_folded_surface_is_not_inside_it(lift, intersecting, shallow):
    """A 45 deg slope folded onto a horizontal run-out, one surface of 4 triangles (the
    paper's device as a mesh): a brick on the slope lies inside the surface's convex hull
    but not in the surface; overlaps.py tests it triangle by triangle."""
    from dembox.overlaps import initial_overlaps
    sc, *_ = _incline(45.0, x0=-0.5 * math.sqrt(2.0), lift=lift)
    P = np.array([[-1.0, 1.0, -0.5], [-1.0, 1.0, 0.5], [0.0, 0.0, -0.5], [0.0, 0.0, 0.5], [1.5, 0.0, -0.5],
                  [1.5, 0.0, 0.5]])
    fold = surface("ground", P, np.array([[0, 1, 3], [0, 3, 2], [2, 3, 5], [2, 5, 4]]), 0.001)
    sim = Simulation(build_model(with_surface(sc, "ground", fold)))
    sim.initialise()
    rep = initial_overlaps(sim)
    assert bool(rep.intersecting) == intersecting
    assert (rep.shallow_count > 0) == shallow
    if intersecting:
        assert rep.intersecting[0][2] == pytest.approx(0.002, abs=1e-9)
    if shallow:
        assert rep.shallow_max == pytest.approx(0.001, abs=1e-9)

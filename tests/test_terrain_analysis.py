"""Deposits on real terrain (docs/analysis.md, "Terrain"; docs/store.md, "Terrain").

Run files are written through dembox.store with terrain surfaces triangulated here from
rasters of known planes and fields (tests/terrain_analysis_helpers.py), and bricks posed by hand on
them: no step is computed.  The terrain files named as sources do not exist: the analysis
and the export read the run file only."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from conftest import scenario
from dembox.analysis.analyse import analyse_run
from dembox.analysis.netcdf import open_metrics, to_dataset
from dembox.analysis.terrain import TerrainGround, world_frame
from dembox.terrain.raster_io import read_raster
from dembox.analysis.vtk import read_pvd, read_polydata
from dembox.cli import main
from dembox.model import build_model
from dembox.store import RunStore, SeriesSpec, StoreError, read_run
from dembox.terrain import GridGeoref, TerrainSurface
from terrain_analysis_helpers import (A_LEN, B_LEN, R_BRICK, T_LEN, Slope, brick_doc, brick_vertices, flat_quat,
                             grid_terrain, slope_layer, slope_raster, to_wxyz, write_terrain_run)

THETA, ALPHA = 30.0, 25.0             # the slope: 30 degrees, descending towards azimuth 115 (ESE)
ORIGIN = (612345.0, 1480.0, 5098765.0)  # map point (E, Z, N) at the world origin
CELL = 0.005                          # m, the raster's cells
NU, NW, S_TRAVEL = 6, 5, 0.25         # bricks down / across the slope; their travel down it (m)


def _bricks_on_the_slope(tmp_path, name="run.h5", analysis=None, radius=0.0):
    """NU x NW bricks flat on the slope (one more on top of brick (2, 2)), released S_TRAVEL up
    the slope at t = 0 and at rest at t = 1 s."""
    slope = Slope(THETA, ALPHA)
    georef, terrain = slope_raster(slope, ORIGIN, 0.4, 0.3, CELL, 200, 200, radius=radius)
    centres, rot = slope_layer(slope, NU, NW, 0.3, on_top=[(2, 2)])
    if radius:
        centres = centres + radius * slope.n          # resting on the swept surface
    n = centres.shape[0]
    doc = brick_doc(n, analysis)
    model = build_model(scenario(doc), allow_unstable_dt=True)
    Q = np.tile(to_wxyz(rot * flat_quat(model)), (n, 1))
    start = centres - S_TRAVEL * slope.down
    write_terrain_run(tmp_path / name, doc, [terrain], [(0.0, start, Q), (1.0, centres, Q)])
    return slope, georef, terrain, centres, start, rot


@pytest.fixture(scope="module")
def slope_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("slope")
    slope, georef, terrain, centres, start, rot = _bricks_on_the_slope(tmp)
    a = analyse_run(tmp / "run.h5", series=False)
    return {"path": tmp / "run.h5", "a": a, "slope": slope, "georef": georef, "terrain": terrain,
            "centres": centres, "start": start, "rot": rot, "tmp": tmp}


# ----------------------------------------------------------------------------- the ground
def _barycentric(terrain, x, z):
    """Elevation of the triangle of `terrain` under (x, z), by barycentric coordinates
    (a brute-force search, independent of dembox.analysis)."""
    V, T = terrain.vertices, terrain.triangles
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    out = np.full(np.shape(x), np.nan)
    for j, (px, pz) in enumerate(zip(np.ravel(x), np.ravel(z))):
        det = (b[:, 0] - a[:, 0]) * (c[:, 2] - a[:, 2]) - (c[:, 0] - a[:, 0]) * (b[:, 2] - a[:, 2])
        l1 = ((px - a[:, 0]) * (c[:, 2] - a[:, 2]) - (c[:, 0] - a[:, 0]) * (pz - a[:, 2])) / det
        l2 = ((b[:, 0] - a[:, 0]) * (pz - a[:, 2]) - (px - a[:, 0]) * (b[:, 2] - a[:, 2])) / det
        l0 = 1.0 - l1 - l2
        hit = np.flatnonzero((l0 >= -1e-12) & (l1 >= -1e-12) & (l2 >= -1e-12))
        if hit.size:
            k = hit[0]
            out.flat[j] = l0[k] * a[k, 1] + l1[k] * b[k, 1] + l2[k] * c[k, 1]
    return out


def test_the_ground_is_the_barycentric_interpolation_of_the_triangle_under_the_point(rng):
    """A rough raster of unequal cells (dx != dy): at points spread over it, at its own sample
    points (the triangles' corners) and on a grid of samples crossing its edges, the ground is
    the barycentric interpolation of the triangle under each point, to rounding."""
    g = GridGeoref(nrows=13, ncols=17, west=500.0, north=2000.0, dx=0.5, dy=0.8, nodata=None,
                   origin=(500.0, 100.0, 2000.0))
    elev = 100.0 + rng.normal(0.0, 0.7, size=(13, 17))
    terrain = grid_terrain(g, elev, radius=0.0)
    ground = TerrainGround([terrain], world_frame())
    x, z = g.world_xz()
    px = rng.uniform(x[0], x[-1], 60)
    pz = rng.uniform(z[0], z[-1], 60)
    expected = _barycentric(terrain, px, pz)
    assert np.all(np.isfinite(expected))
    np.testing.assert_allclose(ground.at(px, pz), expected, rtol=0, atol=1e-12)
    # at the raster's sample points (corners of the triangles, on the boundary too): its values
    np.testing.assert_allclose(ground.at(x[[0, 5, 16, 16]], z[[3, 3, 12, 0]]),
                               elev[[3, 3, 12, 0], [0, 5, 16, 16]] - 100.0, rtol=0, atol=1e-12)
    # samples every 0.25 x 0.4 m: on the raster's corners and edges every other one
    top = ground.grid(x[0] - 0.125, z[0] - 0.2, 0.25, 0.4, 33, 25)
    sx = x[0] - 0.125 + (np.arange(33) + 0.5) * 0.25
    sz = z[0] - 0.2 + (np.arange(25) + 0.5) * 0.4
    X, Z = np.meshgrid(sx, sz, indexing="ij")
    exp = _barycentric(terrain, X, Z)
    assert np.all(np.isfinite(exp)) and np.all(np.isfinite(top))
    np.testing.assert_allclose(top, exp, rtol=0, atol=1e-12)
    np.testing.assert_allclose(top[::2, ::2], elev.T - 100.0, rtol=0, atol=1e-12)
    outside = ground.grid(x[-1] + 0.01, z[0], 0.1, 0.1, 3, 3)     # east of the raster: none
    assert np.all(outside == -np.inf)


def test_a_swept_terrain_lifts_the_ground_by_r_over_cos_theta():
    """Triangles swept by r: inside the plane the ground is the plane raised by r / cos(theta)
    (r along the normal), where blocks rest; also on a grid of samples of unequal spacings."""
    slope = Slope(THETA, ALPHA)
    r = 0.02
    _, terrain = slope_raster(slope, ORIGIN, 0.4, 0.3, 0.05, 16, 16, radius=r)
    ground = TerrainGround([terrain], world_frame())
    lift = r / math.cos(math.radians(THETA))
    px = np.linspace(-0.2, 0.2, 9)
    pz = np.linspace(-0.1, 0.25, 9)
    np.testing.assert_allclose(ground.at(px, pz), slope.y(px, pz) + lift, rtol=0, atol=1e-12)
    top = ground.grid(-0.2, -0.1, 0.03, 0.045, 12, 8)
    X, Z = np.meshgrid(-0.2 + (np.arange(12) + 0.5) * 0.03, -0.1 + (np.arange(8) + 0.5) * 0.045, indexing="ij")
    np.testing.assert_allclose(top, slope.y(X, Z) + lift, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- the thickness map
def _top_face_hits(centres, rot, x, z):
    """For vertical lines at (x, z) (arrays): the number of bricks whose flat top face (the
    outer face, away from the rounded edges) each line crosses, and the highest crossing."""
    down, normal, across = rot.apply(np.eye(3))
    count = np.zeros(x.shape, int)
    top = np.full(x.shape, -np.inf)
    for c in centres:
        # the line p = (x, y, z) meets the plane normal . (p - c) = T/2 at this y
        y = c[1] + (T_LEN / 2 - normal[0] * (x - c[0]) - normal[2] * (z - c[2])) / normal[1]
        p = np.stack([x - c[0], y - c[1], z - c[2]], axis=-1)
        u, w = p @ down, p @ across
        inside = (np.abs(u) < A_LEN / 2 - R_BRICK - 1e-6) & (np.abs(w) < B_LEN / 2 - R_BRICK - 1e-6)
        count += inside
        top = np.where(inside, np.maximum(top, y), top)
    return count, top


def test_thickness_on_an_inclined_plane_is_the_bricks_height_over_cos_theta(slope_run):
    """Bricks 8 mm thick lying on a 30 degree plane, measured vertically: every map cell whose
    sample lines all cross the flat top of one brick of the layer holds 8 mm / cos 30 deg; of
    the brick stacked on it, twice that; the cells away from the bricks hold 0.  The map is on
    the raster's own grid."""
    a, slope, g = slope_run["a"], slope_run["slope"], slope_run["georef"]
    t = a.deposit["terrain"]
    tmap = t["map"]
    grid = tmap.grid
    assert (grid.nrows, grid.ncols, grid.dx, grid.dz) == (g.nrows, g.ncols, g.dx, g.dy)
    assert grid.x0 == g.west - ORIGIN[0] and grid.z0 == ORIGIN[2] - g.north
    r0, r1, c0, c1 = tmap.window
    sub = tmap.sub
    h = CELL / sub
    # the sample lines of every window cell
    xs = grid.x0 + c0 * CELL + (np.arange((c1 - c0) * sub) + 0.5) * h
    zs = grid.z0 + r0 * CELL + (np.arange((r1 - r0) * sub) + 0.5) * h
    X, Z = np.meshgrid(xs, zs)
    centres, rot = slope_run["centres"], slope_run["rot"]
    layer, top_brick = centres[:-1], centres[-1:]
    n1, _ = _top_face_hits(layer, rot, X, Z)
    n2, _ = _top_face_hits(top_brick, rot, X, Z)
    # lines near the top brick's footprint (its swept plan + one sample) are neither case
    d_top = np.hypot(X - top_brick[0, 0], Z - top_brick[0, 2])
    near_top = d_top < 0.5 * math.hypot(A_LEN, B_LEN) + R_BRICK + 2 * h

    def per_cell(mask):
        return mask.reshape(r1 - r0, sub, c1 - c0, sub).all(axis=(1, 3))

    single = per_cell((n1 == 1) & ~near_top)
    double = per_cell(n2 == 1)
    ct = math.cos(math.radians(THETA))
    assert single.sum() >= 150 and double.sum() >= 2
    np.testing.assert_allclose(tmap.thickness[single], T_LEN / ct, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tmap.thickness[double], 2 * T_LEN / ct, rtol=0, atol=1e-12)
    assert t["metrics"]["map_H"] == pytest.approx(2 * T_LEN / ct, rel=1e-10)
    assert a.metrics["H"] == pytest.approx(2 * T_LEN / ct, rel=1e-10)   # the frame grid agrees
    # away from every brick: no material, thickness 0
    far = np.ones(X.shape, bool)
    for c in centres:
        far &= np.hypot(X - c[0], Z - c[2]) > 0.5 * math.hypot(A_LEN, B_LEN) + 2 * R_BRICK + 2 * h
    empty = per_cell(far)
    assert empty.sum() > 1000 and np.all(tmap.thickness[empty] == 0.0)
    # the bulk volume: the bricks' volume and the small voids under their rounded edges
    v_brick = float(build_model(scenario(brick_doc(1)), allow_unstable_dt=True).geometry.mass[0]) / 1700.0
    n = centres.shape[0]
    assert t["metrics"]["map_bulk_volume"] == pytest.approx(n * v_brick, rel=0.03)
    assert t["metrics"]["map_bulk_volume"] == pytest.approx(a.metrics["bulk_volume"], rel=0.02)


# ----------------------------------------------------------------------------- metrics along the flow
def _swept_extent(centres, rot, direction):
    """(min, max) of the projection on a horizontal direction of the bricks' swept shapes."""
    proj = np.concatenate([brick_vertices(c, rot) @ direction for c in centres])
    return proj.min() - R_BRICK, proj.max() + R_BRICK


def test_travel_angle_length_and_width_along_the_rotated_flow(slope_run):
    """The centre of mass travelled S down the 30 degree slope: phi_CM = 30 degrees; the flow
    direction is the slope's azimuth (115 degrees); L and W are the bricks' extents along and
    across it (exact: vertices +- r), L also by the closed form of NU bricks on the slope."""
    a, slope = slope_run["a"], slope_run["slope"]
    m, t = a.metrics, a.deposit["terrain"]
    tm = t["metrics"]
    assert m["phi_CM"] == pytest.approx(THETA, abs=1e-9)
    assert tm["cm_travel"] == pytest.approx(S_TRAVEL * math.cos(math.radians(THETA)), rel=1e-12)
    assert tm["cm_drop"] == pytest.approx(S_TRAVEL * math.sin(math.radians(THETA)), rel=1e-12)
    np.testing.assert_allclose(t["flow_direction_world"], slope.d, atol=1e-12)
    assert tm["flow_azimuth"] == pytest.approx(90.0 + ALPHA, abs=1e-9)
    centres, rot = slope_run["centres"], slope_run["rot"]
    lo, hi = _swept_extent(centres, rot, slope.d)
    assert m["L"] == pytest.approx(hi - lo, abs=1e-12)
    ct, st = math.cos(math.radians(THETA)), math.sin(math.radians(THETA))
    closed = (NU - 1) * A_LEN * ct + 2 * ((A_LEN / 2 - R_BRICK) * ct + (T_LEN / 2 - R_BRICK) * st + R_BRICK)
    assert m["L"] == pytest.approx(closed, abs=1e-12)
    lo, hi = _swept_extent(centres, rot, slope.e)
    assert m["W"] == pytest.approx(hi - lo, abs=1e-12)
    assert m["W"] == pytest.approx(NW * B_LEN, abs=1e-12)


def test_runout_and_fahrboeschung_from_a_given_release_point(tmp_path):
    """With [analysis] release_point: R is the horizontal distance from it to the deposit's
    farthest point (brute force over the bricks' vertices + r), phi_app the angle of the drop
    from it to the ground under that point; with [analysis] downstream = x the lengths are
    measured along x instead of the flow."""
    slope = Slope(THETA, ALPHA)
    apex = slope.point(-0.2, 0.0) + np.array([0.0, 0.05, 0.0])
    analysis = {"release_point": [float(v) for v in apex], "downstream": [1.0, 0.0, 0.0]}
    _, _, _, centres, _, rot = _bricks_on_the_slope(tmp_path, analysis=analysis)
    a = analyse_run(tmp_path / "run.h5", series=False)
    m, tm = a.metrics, a.deposit["terrain"]["metrics"]
    V = np.concatenate([brick_vertices(c, rot) for c in centres])
    dist = np.hypot(V[:, 0] - apex[0], V[:, 2] - apex[2])
    k = int(np.argmax(dist))
    R = dist[k] + R_BRICK
    far = V[k] + R_BRICK * np.array([V[k, 0] - apex[0], 0.0, V[k, 2] - apex[2]]) / dist[k]
    y_ground = float(slope.y(far[0], far[2]))
    assert m["R"] == pytest.approx(R, abs=1e-12)
    assert (tm["x_far"], tm["z_far"]) == (pytest.approx(far[0], abs=1e-12), pytest.approx(far[2], abs=1e-12))
    assert m["y_front"] == pytest.approx(y_ground, abs=1e-9)
    assert m["phi_app"] == pytest.approx(math.degrees(math.atan2(apex[1] - y_ground, R)), abs=1e-9)
    assert a.deposit["terrain"]["flow_direction_from"] == "analysis.downstream"
    lo, hi = _swept_extent(centres, rot, np.array([1.0, 0.0, 0.0]))
    assert m["L"] == pytest.approx(hi - lo, abs=1e-12)
    assert m["x_front"] == pytest.approx(hi - apex[0], abs=1e-12)
    lo, hi = _swept_extent(centres, rot, np.array([0.0, 0.0, 1.0]))
    assert m["W"] == pytest.approx(hi - lo, abs=1e-12)
    assert m["phi_CM"] == pytest.approx(THETA, abs=1e-9)     # the travel angle does not depend on it


def test_the_top_of_the_source_by_default_is_the_highest_point_at_the_release(slope_run):
    a = slope_run["a"]
    V0 = np.concatenate([brick_vertices(c, slope_run["rot"]) for c in slope_run["start"]])
    k = int(np.argmax(V0[:, 1]))
    m, tm = a.metrics, a.deposit["terrain"]["metrics"]
    assert (m["x_release"], m["y_release"], tm["z_release"]) == (
        pytest.approx(V0[k, 0], abs=1e-12), pytest.approx(V0[k, 1] + R_BRICK, abs=1e-12),
        pytest.approx(V0[k, 2], abs=1e-12))


# ----------------------------------------------------------------------------- files
def test_the_thickness_raster_reads_back_in_the_terrain_georeference(slope_run, tmp_path):
    """dembox analyse writes <stem>_thickness.tif and .asc in the raster's own grid and
    georeference (its GeoTIFF geokeys copied); read back, they hold the NetCDF map's values in
    its window and 0 elsewhere; the NetCDF map has coordinates and units."""
    import shutil
    run = tmp_path / "slope.h5"
    shutil.copy(slope_run["path"], run)
    res = CliRunner().invoke(main, ["analyse", str(run), "-q", "--no-series"])
    assert res.exit_code == 0, res.output
    g = slope_run["georef"]
    ds = open_metrics(tmp_path / "slope_metrics.nc")
    thick = ds["terrain_thickness"].values
    assert ds["terrain_thickness"].attrs["units"] == "m" and ds["easting"].attrs["units"] == "m"
    r0, r1, c0, c1 = (int(v) for v in ds.attrs["terrain_map_window"])
    e, n = g.cell_centres()
    np.testing.assert_allclose(ds["easting"].values, e[c0:c1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(ds["northing"].values, n[r0:r1], rtol=0, atol=1e-6)
    read = read_raster
    for suffix in ("tif", "asc"):
        path = tmp_path / f"slope_thickness.{suffix}"
        values, gr = read(path)
        assert (gr.nrows, gr.ncols) == (g.nrows, g.ncols)
        for k in ("west", "north", "dx", "dy"):
            assert getattr(gr, k) == pytest.approx(getattr(g, k), abs=1e-9), k
        # the local writer is exact (float64, repr); allow a float32 GeoTIFF or 7 digits of ASCII
        np.testing.assert_allclose(values[r0:r1, c0:c1], thick, rtol=1e-6, atol=1e-12)
        outside = np.ones(values.shape, bool)
        outside[r0:r1, c0:c1] = False
        assert np.all(values[outside] == 0.0)
        if suffix == "tif":
            assert tuple(gr.geotiff_tags[34735]) == g.geotiff_tags[34735]   # the CRS (EPSG 32632)


def test_a_terrain_round_trips_through_the_run_file_bit_for_bit(tmp_path, rng):
    """Every array of the stored terrain comes back with its dtype and bits (NaN no-data,
    -0.0); every dataset under /terrain has units; a resumed store keeps it; a bad terrain is
    refused before any file is made."""
    g = GridGeoref(nrows=4, ncols=5, west=1000.5, north=2000.25, dx=1.0, dy=2.0, nodata=-9999.0,
                   origin=(1000.0, 50.0, 2000.0), fmt="tif",
                   geotiff_tags={34735: (1, 1, 0, 1, 3072, 0, 1, 2056), 34737: "WGS 84 / UTM|"})
    elev = rng.normal(50.0, 1.0, (4, 5))
    elev[0, 0] = np.nan
    t = grid_terrain(g, elev, radius=0.003, materials=("rock", "scree"))
    t = TerrainSurface(**{**t.__dict__, "material": rng.integers(0, 2, t.n_triangles)})
    t.vertices[3, 1] = -0.0
    mesh = TerrainSurface(name="dam", kind="mesh", vertices=rng.normal(size=(5000, 3)),
                          triangles=rng.integers(0, 5000, (9000, 3)), material=np.zeros(9000, np.int64),
                          materials=("concrete",), radius=0.0, source="/data/dam.obj", sha256="0" * 64)
    spec = {"s": {"time": SeriesSpec((), "f8", "s", "time")}}
    store = RunStore.create(tmp_path / "r.h5", scenario_text="x", scenario_hash="h", title="t", model={},
                            model_units={}, series=spec, terrains=[t, mesh])
    store.commit({"s": {"time": np.array([0.0])}}, {"step": 0}, {"step": "1"})
    store.commit({"s": {"time": np.array([1.0])}}, None)
    store = RunStore.open_resume(tmp_path / "r.h5", scenario_hash="h")
    store.truncate_to_checkpoint()
    store.commit({"s": {"time": np.array([0.5])}}, {"step": 1}, {"step": "1"})
    with read_run(tmp_path / "r.h5") as run:
        assert run.terrain_names == ["dem", "dam"]
        back = run.terrains()
    for orig in (t, mesh):
        b = back[orig.name]
        for k in ("vertices", "triangles", "material"):
            x, y = getattr(orig, k), getattr(b, k)
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), k
        for k in ("kind", "materials", "radius", "source", "sha256", "holes"):
            assert getattr(orig, k) == getattr(b, k), k
    b = back["dem"]
    assert b.elevation.tobytes() == elev.tobytes()
    assert b.georef.__dict__ == g.__dict__ or all(getattr(b.georef, k) == getattr(g, k) for k in g.__dict__)
    assert back["dam"].georef is None and back["dam"].elevation is None
    with h5py.File(tmp_path / "r.h5") as f:
        units = []
        f["terrain"].visititems(lambda n, o: units.append((n, o.attrs.get("units")))
                                if isinstance(o, h5py.Dataset) else None)
    assert units and all(u for _, u in units)
    assert dict(units)["dem/vertices"] == "m" and dict(units)["dem/georef/west"] == "m"
    bad = TerrainSurface(**{**mesh.__dict__, "triangles": np.array([[0, 1, 5000]])})
    with pytest.raises(StoreError, match="vertex indices"):
        RunStore.create(tmp_path / "bad.h5", scenario_text="x", scenario_hash="h", title="t", model={},
                        model_units={}, series=spec, terrains=[bad])
    assert not (tmp_path / "bad.h5").exists()


def test_resume_refuses_a_terrain_that_changed(tmp_path):
    from types import SimpleNamespace

    from dembox.run import RunError, _check_terrains
    slope = Slope(10.0, 0.0)
    _, t = slope_raster(slope, ORIGIN, 0.2, 0.2, 0.05, 8, 8)
    spec = {"s": {"time": SeriesSpec((), "f8", "s", "time")}}
    RunStore.create(tmp_path / "r.h5", scenario_text="x", scenario_hash="h", title="t", model={},
                    model_units={}, series=spec, terrains=[t])
    _check_terrains(tmp_path / "r.h5", SimpleNamespace(terrains=(t,)))          # the same files
    changed = TerrainSurface(**{**t.__dict__, "sha256": "f" * 64})
    with pytest.raises(RunError, match="terrain changed"):
        _check_terrains(tmp_path / "r.h5", SimpleNamespace(terrains=(changed,)))
    with pytest.raises(RunError, match="terrain changed"):
        _check_terrains(tmp_path / "r.h5", SimpleNamespace())


def test_the_paraview_export_draws_every_triangle_of_the_terrain(slope_run, tmp_path):
    out = tmp_path / "vtk"
    res = CliRunner().invoke(main, ["export", str(slope_run["path"]), "--vtk", str(out), "-q"])
    assert res.exit_code == 0, res.output
    terrain = slope_run["terrain"]
    pd = read_polydata(out / "run_terrain_dem.vtp")
    assert len(pd["polygons"]) == terrain.n_triangles and all(len(p) == 3 for p in pd["polygons"])
    assert pd["points"].shape[0] == terrain.vertices.shape[0]
    np.testing.assert_array_equal(pd["cell_data"]["material"], terrain.material)
    entries = read_pvd(out / "run.pvd")
    times = sorted({t for t, _, _ in entries})
    assert len(times) == 2
    assert all((t, 2, "run_terrain_dem.vtp") in entries for t in times)
    ET.parse(out / "run.pvd")


def test_a_mesh_terrain_maps_on_a_regular_grid_in_world_coordinates(tmp_path):
    """A flat triangulated mesh (two triangles, y = 0.2) under one brick lying flat: the map is
    a regular grid of analysis.cell in the world x, z, the brick's 8 mm under its flat top, the
    raster written with easting = x and northing = -z."""
    from scipy.spatial.transform import Rotation
    mesh = TerrainSurface(name="plate", kind="mesh",
                          vertices=np.array([[-1.0, 0.2, -1.0], [-1.0, 0.2, 1.0], [1.0, 0.2, 1.0], [1.0, 0.2, -1.0]]),
                          triangles=np.array([[0, 1, 2], [0, 2, 3]]), material=np.zeros(2, np.int64),
                          materials=("forex",), radius=0.0, source="/data/plate.stl", sha256="1" * 64)
    doc = brick_doc(1, analysis={"cell": 0.004})
    model = build_model(scenario(doc), allow_unstable_dt=True)
    q = to_wxyz(Rotation.identity() * flat_quat(model))[None, :]
    c = np.array([[0.1, 0.2 + T_LEN / 2, -0.05]])
    write_terrain_run(tmp_path / "m.h5", doc, [mesh], [(0.0, c + [[-0.1, 0.1, 0.0]], q), (1.0, c, q)])
    res = CliRunner().invoke(main, ["analyse", str(tmp_path / "m.h5"), "-q", "--no-series", "--raster", "asc"])
    assert res.exit_code == 0, res.output
    a = analyse_run(tmp_path / "m.h5", series=False)
    t = a.deposit["terrain"]
    grid = t["map"].grid
    assert grid.dx == grid.dz == 0.004 and grid.source.startswith("a regular grid")
    assert a.metrics["L"] == pytest.approx(A_LEN, abs=1e-12) and a.metrics["W"] == pytest.approx(B_LEN, abs=1e-12)
    assert a.metrics["phi_CM"] == pytest.approx(45.0, abs=1e-9)
    # cells wholly over the flat top: 8 mm
    x, z = grid.x, grid.z
    inner = ((np.abs(z - c[0, 2])[:, None] < B_LEN / 2 - R_BRICK - 0.002)
             & (np.abs(x - c[0, 0])[None, :] < A_LEN / 2 - R_BRICK - 0.002))
    assert inner.sum() >= 12
    np.testing.assert_allclose(t["map"].thickness[inner], T_LEN, rtol=1e-12)
    values, gr = read_raster(tmp_path / "m_thickness.asc")
    assert gr.west == pytest.approx(grid.x0) and gr.north == pytest.approx(-grid.z0)
    np.testing.assert_allclose(values, t["map"].thickness, rtol=1e-6, atol=1e-12)
    assert not (tmp_path / "m_thickness.tif").exists()


def test_the_figures_of_a_terrain_run(slope_run, tmp_path):
    ds = to_dataset(slope_run["a"])
    from dembox.analysis.netcdf import write_dataset
    write_dataset(ds, tmp_path / "s_metrics.nc")
    res = CliRunner().invoke(main, ["plot", str(tmp_path / "s_metrics.nc"), "-o", str(tmp_path / "fig")])
    assert res.exit_code == 0, res.output
    for f in ("s_terrain_map.png", "s_terrain_profile.png", "s_deposit_map.png"):
        assert (tmp_path / "fig" / f).stat().st_size > 10_000


def test_the_stored_scenario_is_parsed_without_reading_terrain_files(monkeypatch):
    """Where parse_scenario takes load_files, the analysis passes load_files=False."""
    import dembox.scenario as scen
    from dembox.analysis.terrain import parse_stored_scenario
    seen = {}
    real = scen.parse_scenario

    def fake(text, source="<string>", load_files=True):
        seen["load_files"] = load_files
        return real(text, source=source)

    monkeypatch.setattr(scen, "parse_scenario", fake)
    sc = parse_stored_scenario(scenario(brick_doc(1)).text, "<test>")
    assert seen == {"load_files": False} and sc.title == "test"


def test_dembox_run_stores_the_models_terrains_and_resume_keeps_them(tmp_path):
    """run_scenario stores getattr(model, "terrains", ()) at creation; a resumed run keeps them
    bit for bit; a resume whose terrain file changed is refused before the file is touched."""
    from conftest import BRICK_SUPPORT, add_pair, base_scenario, floor
    from dembox.run import RunError, run_scenario
    doc = base_scenario(duration=0.02)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.02, 0.0]}]
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    floor(doc)
    sc = scenario(doc)
    _, t = slope_raster(Slope(5.0, 0.0), ORIGIN, 0.2, 0.2, 0.05, 8, 8)

    def model_with(terrain):
        model = build_model(sc, allow_unstable_dt=True)
        model.terrains = (terrain,)
        return model

    out = tmp_path / "r.h5"
    run_scenario(sc, out, quiet=True, stop_after_steps=50, model=model_with(t))
    run_scenario(sc, out, quiet=True, resume=True, model=model_with(t))
    with read_run(out) as run:
        assert run.status == "complete"
        back = run.terrains()["dem"]
    assert back.vertices.tobytes() == t.vertices.tobytes() and back.triangles.tobytes() == t.triangles.tobytes()
    before = out.read_bytes()
    with pytest.raises(RunError, match="terrain changed"):
        run_scenario(sc, out, quiet=True, resume=True,
                     model=model_with(TerrainSurface(**{**t.__dict__, "sha256": "e" * 64})))
    assert out.read_bytes() == before

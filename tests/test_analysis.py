"""dembox analyse: deposit metrics of hand-built deposits with known answers, the time
series, the NetCDF file, the figures and the VTK export.

The run files here are written through dembox.store with the layout dembox run uses,
from a model built by dembox.model: the bodies sit where the test puts them, no step
is computed (one end-to-end test runs the engine on four bricks)."""
from __future__ import annotations

import json
import math
import shutil
import subprocess

import numpy as np
import pytest
import tomli_w
import xarray as xr
from click.testing import CliRunner

from conftest import BRICK, BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario
from dembox.analysis.analyse import analyse_run
from dembox.analysis.deposit import angle_below_horizontal
from dembox.analysis.netcdf import CONTRACT, open_metrics, to_dataset, write_dataset
from dembox.cli import main
from dembox.model import build_model
from dembox.run import model_datasets, series_specs
from dembox.scenario import ScenarioError
from dembox.store import RunStore

LX, LY, LZ = BRICK[0], BRICK[2], BRICK[1]    # a brick lying flat, long axis along x: 31 x 8 x 15 mm
FLAT = [90.0, 0.0, 0.0]                     # body y -> world z, body z -> world -y


def brick(x, y, z, **kw):
    return {"shape": "brick", "material": "brick", "position": [x, y, z], "orientation_deg": FLAT, **kw}


def deposit_doc(bodies, analysis=None, extra_supports=()):
    doc = base_scenario(dt=1.0e-5)
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    floor(doc, size=6.0)                                # surface y = 0 (core at -r, radius r)
    doc["supports"][0]["origin"] = [-3.0, -0.001, -3.0]
    doc["supports"].extend(extra_supports)
    doc["bodies"] = bodies
    if analysis:
        doc["analysis"] = analysis
    return doc


def layer(x0, z0, nx, nz, y=LY / 2):
    """nx x nz bricks lying flat, touching, covering [x0, x0 + nx LX] x [z0, z0 + nz LZ]."""
    return [brick(x0 + (i + 0.5) * LX, y, z0 + (k + 0.5) * LZ) for i in range(nx) for k in range(nz)]


def write_run(doc, path, snapshots=None):
    """A run file holding the scenario, its model and the given snapshot rows
    [(time, positions, velocities)] (orientations as in the scenario); default: one row
    at t = 1 s with the bodies where the scenario puts them, at rest."""
    sc = scenario(doc)
    model = build_model(sc, allow_unstable_dt=True)
    n = model.nfree
    groups, units = model_datasets(model)
    specs = series_specs(model)
    store = RunStore.create(path, scenario_text=sc.text, scenario_hash=sc.canonical_hash, title=sc.title,
                            model=groups, model_units=units, series={"snapshots": specs["snapshots"]},
                            attrs={"dt": 1.0e-5, "source": "<test>"})
    pos0 = model.initial["pos"][:n]
    quat0 = model.initial["quat"][:n]
    if snapshots is None:
        snapshots = [(1.0, pos0, np.zeros((n, 3)))]
    rows = {"time": np.array([s[0] for s in snapshots]),
            "position": np.array([s[1] for s in snapshots]),
            "orientation": np.array([quat0] * len(snapshots)),
            "velocity": np.array([s[2] for s in snapshots]),
            "angular_velocity": np.zeros((len(snapshots), n, 3))}
    store.commit({"snapshots": rows}, None, status="complete")
    return sc, model


def metrics(tmp_path, doc, snapshots=None, name="run.h5", **kw):
    write_run(doc, tmp_path / name, snapshots)
    return analyse_run(tmp_path / name, **kw)


# ----------------------------------------------------------------------------- deposits
def test_single_layer_in_a_known_rectangle(tmp_path):
    """10 x 10 bricks lying flat, touching, on the runout: the deposit is the rectangle
    [0.1, 0.41] x [-0.075, 0.075], one brick (8 mm) thick."""
    doc = deposit_doc(layer(0.1, -0.075, 10, 10))
    a = metrics(tmp_path, doc)
    m = a.metrics
    brick_mass = build_model(scenario(doc), allow_unstable_dt=True).geometry.mass[0]
    assert m["n_bodies"] == 100 and m["n_deposit"] == 100 and m["n_outside"] == 0
    assert m["n_in_box"] == 0 and m["n_moving"] == 0
    assert m["R"] == pytest.approx(0.1 + 10 * LX, abs=1e-9)
    assert m["x_rear"] == pytest.approx(0.1, abs=1e-9)
    assert m["L"] == pytest.approx(10 * LX, abs=1e-9)
    assert m["W"] == pytest.approx(10 * LZ, abs=1e-9)
    assert m["H"] == pytest.approx(LY, abs=1e-9)              # one brick, from the swept shapes
    assert m["X_CM"] == pytest.approx(0.1 + 5 * LX, abs=1e-9)
    assert m["Z_CM"] == pytest.approx(0.0, abs=1e-9)
    assert m["Y_CM"] == pytest.approx(LY / 2, abs=1e-9)
    assert (m["R_extreme"], m["W_extreme"]) == (pytest.approx(m["R"]), pytest.approx(m["W"]))
    # the bulk volume: the rectangle x 8 mm less the gaps under the rounded edges (0.5 %), to
    # within the sampling of the columns (h = cell / 3, an error O(h) along the outline)
    box = 10 * LX * 10 * LZ * LY
    assert m["bulk_volume"] == pytest.approx(box, rel=0.03)
    assert m["area"] == pytest.approx(10 * LX * 10 * LZ, rel=0.03)
    assert m["mass"] == pytest.approx(100 * brick_mass)
    assert m["solid_fraction"] == pytest.approx(m["mass"] / 1700.0 / m["bulk_volume"])


def test_pile_with_a_known_centre_of_mass(tmp_path):
    """A pyramid of three layers: 5 x 5, 3 x 3 and one brick, stacked flat."""
    bodies = (layer(0.2, -2.5 * LZ, 5, 5) + layer(0.2 + LX, -1.5 * LZ, 3, 3, y=1.5 * LY)
              + layer(0.2 + 2 * LX, -0.5 * LZ, 1, 1, y=2.5 * LY))
    a = metrics(tmp_path, deposit_doc(bodies, analysis={"cell": 0.005}))
    m = a.metrics
    pos = np.array([b["position"] for b in bodies])
    assert m["n_deposit"] == 35
    assert m["X_CM"] == pytest.approx(pos[:, 0].mean(), abs=1e-9)
    assert m["X_CM"] == pytest.approx(0.2 + 2.5 * LX, abs=1e-9)             # symmetric pile
    assert m["Y_CM"] == pytest.approx((25 * 0.5 + 9 * 1.5 + 2.5) * LY / 35, abs=1e-9)
    assert m["Z_CM"] == pytest.approx(0.0, abs=1e-9)
    assert m["H"] == pytest.approx(3 * LY, abs=1e-9)
    assert m["L"] == pytest.approx(5 * LX, abs=1e-9) and m["W"] == pytest.approx(5 * LZ, abs=1e-9)
    # the thickness map: 3 layers in a cell under the top brick, 1 in a cell under the edge
    f = a.deposit["fields"]
    grid = a.deposit["grid"]
    i, k, _ = grid.cell_index(0.2 + 2.5 * LX, 0.0)
    assert f["thickness"][i, k] == pytest.approx(3 * LY, rel=1e-6)
    i, k, _ = grid.cell_index(0.2 + 0.5 * LX, 0.0)
    assert f["thickness"][i, k] == pytest.approx(LY, rel=1e-6)


def test_one_outlier_far_away_moves_neither_R_nor_W(tmp_path):
    base = layer(0.1, -0.075, 10, 10)
    far_x = brick(1.5, LY / 2, 0.0)                 # 1 m beyond the front
    far_z = brick(0.2, LY / 2, 0.6)                 # half a metre to the side
    a = metrics(tmp_path, deposit_doc(base + [far_x, far_z]))
    m = a.metrics
    assert m["R"] == pytest.approx(0.1 + 10 * LX, abs=1e-9)
    assert m["W"] == pytest.approx(10 * LZ, abs=1e-9)
    assert m["z_max"] == pytest.approx(0.075, abs=1e-9)
    assert m["X_CM"] == pytest.approx(0.1 + 5 * LX, abs=1e-9)      # the outliers are not in the deposit
    assert m["n_deposit"] == 100 and m["n_outside"] == 2 and m["n_clusters"] == 1
    # ... but they are reported, so that both are visible
    assert m["R_extreme"] == pytest.approx(1.5 + LX / 2, abs=1e-9)
    assert m["z_max_extreme"] == pytest.approx(0.6 + LZ / 2, abs=1e-9)
    assert m["W_extreme"] == pytest.approx(0.6 + LZ / 2 + 0.075, abs=1e-9)
    cls = a.deposit["classes"]["cell_class"]
    grid = a.deposit["grid"]
    i, k, _ = grid.cell_index(1.5, 0.0)
    assert cls[i, k] == 1                     # a lone brick: covered, but below the edge density
    assert m["edge_fallback"] == 0


def test_a_brick_at_the_edge_belongs_to_the_deposit(tmp_path):
    """A brick touching the front is part of the deposit (R moves by its length); 5 cm
    beyond, it is an outlier (R stays)."""
    base = layer(0.1, -0.075, 10, 10)
    near = brick(0.41 + LX / 2, LY / 2, 0.0)
    a = metrics(tmp_path, deposit_doc(base + [near]))
    assert a.metrics["R"] == pytest.approx(0.41 + LX, abs=1e-9) and a.metrics["n_deposit"] == 101
    far = brick(0.41 + 0.05 + LX / 2, LY / 2, 0.0)
    a = metrics(tmp_path, deposit_doc(base + [far]), name="b.h5")
    assert a.metrics["R"] == pytest.approx(0.41, abs=1e-9) and a.metrics["n_outside"] == 1


def test_a_sparse_fringe_below_the_edge_density_is_not_the_deposit(tmp_path):
    """Bricks 6 cm apart in front of the layer: averaged over the density window (7 cells
    of 1 cm), 6.2 g per (6 cm)^2 = 1.7 kg/m2, below the default edge density of a quarter
    layer (3.4 kg/m2): not the deposit, although each brick's own cells are covered.  With
    edge_density = 0.5 kg/m2 they are."""
    base = layer(0.1, -0.075, 10, 10)
    fringe = [brick(0.45 + 0.06 * i, LY / 2, -0.06 + 0.06 * k) for i in range(3) for k in range(3)]
    a = metrics(tmp_path, deposit_doc(base + fringe))
    assert a.settings.edge_density == pytest.approx(0.25 * 1700 * LY)
    assert a.metrics["R"] == pytest.approx(0.41, abs=1e-9)
    assert a.metrics["n_outside"] == 9 and a.metrics["n_deposit"] == 100
    assert a.metrics["R_extreme"] == pytest.approx(0.45 + 0.12 + LX / 2, abs=1e-9)
    a = metrics(tmp_path, deposit_doc(base + fringe, analysis={"edge_density": 0.5, "join_distance": 0.05}),
                name="b.h5")
    assert a.metrics["R"] == pytest.approx(0.45 + 0.12 + LX / 2, abs=1e-9)
    assert a.metrics["n_deposit"] == 109


def test_bodies_in_the_box_or_moving_are_left_out_and_counted(tmp_path):
    box = {"name": "release_box", "type": "box", "material": "forex", "size": [0.2, 0.1, 0.1],
           "walls": ["gate", "back", "left", "right"], "wall_thickness": 0.01, "radius": 0.002,
           "position": [-1.0, 0.05, 0.0]}
    bodies = layer(0.1, -0.075, 10, 10) + [brick(-1.0, LY / 2, 0.0), brick(0.3, 0.3, 0.0)]
    doc = deposit_doc(bodies, extra_supports=[box])
    n = len(bodies)
    sc = scenario(doc)
    model = build_model(sc, allow_unstable_dt=True)
    vel = np.zeros((n, 3))
    vel[-1] = [0.0, -2.0, 0.0]                     # still falling
    vel[0] = [0.03, 0.0, 0.0]                      # below moving_speed = 0.05 m/s
    a = metrics(tmp_path, doc, [(1.0, model.initial["pos"][:n], vel)])
    m = a.metrics
    assert (m["n_in_box"], m["n_moving"], m["n_deposit"]) == (1, 1, 100)
    assert m["R"] == pytest.approx(0.41, abs=1e-9) and m["R_extreme"] == pytest.approx(0.41, abs=1e-9)
    # the release point: the upstream end of the box's base, on its axis (identity orientation:
    # box x = world x, its depth z = world z)
    assert (m["x_release"], m["y_release"]) == (pytest.approx(-1.0 + 0.1), pytest.approx(0.05))
    assert a.settings.release_box.name == "release_box"


def test_travel_angle_and_fahrboeschung(tmp_path):
    """The layer released from 1 m up and 1 m back (the same layer translated by (-1, +1)):
    phi_CM = 45 degrees exactly; phi_app from a given release point, by hand."""
    bodies = layer(0.1, -0.075, 10, 10)
    doc = deposit_doc(bodies, analysis={"release_point": [-1.0, 1.2, 0.0]})
    sc = scenario(doc)
    n = len(bodies)
    pos = build_model(sc, allow_unstable_dt=True).initial["pos"][:n]
    up = pos + np.array([-1.0, 1.0, 0.0])
    a = metrics(tmp_path, doc, [(0.0, up, np.zeros((n, 3))), (1.0, pos, np.zeros((n, 3)))])
    m = a.metrics
    assert a.release_time == 0.0
    assert m["x_cm_initial"] == pytest.approx(m["X_CM"] - 1.0) and m["y_cm_initial"] == pytest.approx(
        m["Y_CM"] + 1.0)
    assert m["phi_CM"] == pytest.approx(45.0, abs=1e-9)
    R = 0.1 + 10 * LX
    assert m["y_front"] == pytest.approx(0.0, abs=1e-12)             # the runout's surface
    assert m["phi_app"] == pytest.approx(math.degrees(math.atan(1.2 / (R + 1.0))), abs=1e-9)
    assert angle_below_horizontal(0.0, 1.0, 1.0, 0.0) == pytest.approx(45.0)
    assert angle_below_horizontal(0.0, 0.0, 2.0, 0.0) == 0.0
    assert math.isnan(angle_below_horizontal(0.0, math.nan, 1.0, 0.0))


def test_a_tilted_frame_from_the_analysis_table(tmp_path):
    """The same layer on a plate tilted by 30 degrees about z, analysed in the plate's frame
    (up = the plate's normal, origin at its corner): the same L, W, H as on the level."""
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    bodies = layer(0.1, -0.075, 10, 10)
    for b in bodies:
        b["position"] = list(R @ np.array(b["position"]))
        b["orientation_deg"] = [90.0, 0.0, 30.0]
    doc = deposit_doc(bodies, analysis={"up": list(R[:, 1]), "downstream": list(R[:, 0]),
                                        "surface": ["floor"], "cell": 0.005})
    doc["supports"][0].update(origin=list(R @ np.array([-3.0, -0.001, -3.0])), u=list(R @ [6.0, 0, 0]),
                              v=[0.0, 0.0, 6.0])
    m = metrics(tmp_path, doc).metrics
    assert m["L"] == pytest.approx(10 * LX, abs=1e-9) and m["W"] == pytest.approx(10 * LZ, abs=1e-9)
    assert m["H"] == pytest.approx(LY, abs=1e-9) and m["R"] == pytest.approx(0.41, abs=1e-9)


# ----------------------------------------------------------------------------- series
def test_time_series_of_a_layer_sliding_at_constant_speed(tmp_path):
    bodies = layer(0.0, -0.075, 10, 10)
    doc = deposit_doc(bodies)
    n = len(bodies)
    pos = build_model(scenario(doc), allow_unstable_dt=True).initial["pos"][:n]
    v = np.zeros((n, 3))
    v[:, 0] = 0.5
    snaps = [(0.1 * k, pos + np.array([0.05 * k, 0.0, 0.0]), v if k < 5 else np.zeros((n, 3))) for k in range(6)]
    a = metrics(tmp_path, doc, snaps)
    s = a.series
    assert np.allclose(s["time"], 0.1 * np.arange(6))
    assert np.allclose(s["front_x"], 10 * LX + 0.05 * np.arange(6), atol=1e-9)
    assert np.allclose(s["front_velocity"], 0.5, atol=1e-9)
    assert np.allclose(s["front_material_velocity"][:5], 0.5) and s["front_material_velocity"][5] == 0.0
    assert np.allclose(s["cm_x"], 5 * LX + 0.05 * np.arange(6), atol=1e-9)
    assert np.allclose(s["cm_vx"][:5], 0.5)
    assert list(s["fraction_moving"]) == [1.0] * 5 + [0.0]
    assert s["energy"] is None                        # this file has no /energy rows


# ----------------------------------------------------------------------------- files
def test_netcdf_round_trips_with_units(tmp_path):
    a = metrics(tmp_path, deposit_doc(layer(0.1, -0.075, 10, 10), analysis={"release_point": [-1.0, 1.0, 0.0]}))
    ds = to_dataset(a)
    path = write_dataset(ds, tmp_path / "m.nc")
    back = xr.open_dataset(path)
    for name in CONTRACT:
        assert back[name].ndim == 0
        assert float(back[name]) == pytest.approx(float(ds[name]), nan_ok=True)
    assert back["L"].attrs["units"] == "m" and back["phi_app"].attrs["units"] == "degree"
    for name, v in list(back.data_vars.items()) + list(back.coords.items()):
        assert v.attrs.get("units") and v.attrs.get("long_name"), name
    assert back["thickness"].dims == ("z", "x") and back["front_x"].dims == ("time",)
    assert back.attrs["title"] == "test" and back.attrs["source"].endswith("run.h5")
    assert np.array_equal(back["thickness"].values, ds["thickness"].values, equal_nan=True)
    assert int(back["n_deposit"]) == 100
    back.close()
    if shutil.which("ncdump"):
        out = subprocess.run(["ncdump", "-h", str(path)], capture_output=True, text=True, check=True).stdout
        assert "double phi_CM" in out and 'L:units = "m"' in out and ":title = \"test\"" in out


def test_cli_analyse_plot_and_json(tmp_path):
    write_run(deposit_doc(layer(0.1, -0.075, 10, 10)), tmp_path / "run.h5")
    r = CliRunner().invoke(main, ["analyse", str(tmp_path / "run.h5"), "-q"])
    assert r.exit_code == 0, r.output
    assert "R   run-out" in r.output and "0.4100" in r.output
    nc = tmp_path / "run_metrics.nc"
    assert nc.exists()
    r = CliRunner().invoke(main, ["analyse", str(tmp_path / "run.h5"), "-o", str(tmp_path / "x.nc"), "--json",
                                  "-q"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["metrics"]["R"]["value"] == pytest.approx(0.41) and d["metrics"]["R"]["units"] == "m"
    assert d["metrics"]["phi_app"]["value"] is None                # no release box, no release point
    r = CliRunner().invoke(main, ["plot", str(nc), "-o", str(tmp_path / "figs")])
    assert r.exit_code == 0, r.output
    for fig in ("deposit_map", "profile", "front_velocity"):
        assert (tmp_path / "figs" / f"run_{fig}.png").stat().st_size > 10_000
    r = CliRunner().invoke(main, ["plot", str(nc), str(tmp_path / "x.nc"), "-o", str(tmp_path / "cmp")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "cmp" / "compare_metrics.png").exists()
    assert (tmp_path / "cmp" / "x_deposit_map.png").exists()


def test_cli_analyse_refuses_a_bad_analysis_table_without_writing(tmp_path):
    doc = deposit_doc(layer(0.1, -0.075, 2, 2))
    write_run(doc, tmp_path / "run.h5")
    bad = dict(doc, analysis={"cell": -1.0})
    (tmp_path / "bad.toml").write_text(tomli_w.dumps(bad))
    r = CliRunner().invoke(main, ["analyse", str(tmp_path / "run.h5"), "--scenario", str(tmp_path / "bad.toml")])
    assert r.exit_code == 2
    assert "analysis.cell: expected a positive number (m), found -1.0" in r.output
    assert not (tmp_path / "run_metrics.nc").exists()
    other = dict(doc, title="other")
    other["simulation"] = dict(doc["simulation"], seed=7)
    (tmp_path / "other.toml").write_text(tomli_w.dumps(other))
    r = CliRunner().invoke(main, ["analyse", str(tmp_path / "run.h5"), "--scenario", str(tmp_path / "other.toml")])
    assert r.exit_code == 2 and "only [analysis] may differ" in r.output
    r = CliRunner().invoke(main, ["analyse", str(tmp_path / "nothing.h5")])
    assert r.exit_code == 2 and "no such file" in r.output
    r = CliRunner().invoke(main, ["analyse", str(tmp_path / "run.h5"), "--time", "50"])
    assert r.exit_code == 2 and "--time: expected a time within the snapshots" in r.output
    assert not (tmp_path / "run_metrics.nc").exists()


def test_the_analysis_table_is_validated():
    doc = deposit_doc(layer(0.1, -0.075, 1, 2))
    cases = [
        ({"cel": 0.01}, "analysis.cel", "did you mean 'cell'"),
        ({"cell": 0}, "analysis.cell", "a positive number (m)"),
        ({"subsamples": 0}, "analysis.subsamples", "an integer from 1 to 16"),
        ({"subsamples": 2.0}, "analysis.subsamples", "an integer from 1 to 16"),
        ({"surface": ["flor"]}, "analysis.surface[0]", "did you mean 'floor'"),
        ({"surface": "floor"}, "analysis.surface", "an array of support names"),
        ({"release_box": "floor"}, "analysis.release_box", "the name of a container"),
        ({"release_stage": "go"}, "analysis.release_stage", "the name of a stage: 'run'"),
        ({"up": [0, 0, 0]}, "analysis.up", "not all zero"),
        ({"up": [2, 0, 0]}, "analysis.up", "not parallel"),
        ({"min_cluster_fraction": 1.0}, "analysis.min_cluster_fraction", "a number in [0, 1)"),
        ({"edge_density": -3}, "analysis.edge_density", "a positive number (kg/m2)"),
        ({"release_point": [0, 1]}, "analysis.release_point", "an array of 3 finite numbers"),
        ({"join_distance": -1}, "analysis.join_distance", "a number >= 0"),
    ]
    for table, key, fragment in cases:
        with pytest.raises(ScenarioError) as info:
            scenario(dict(doc, analysis=table))
        assert info.value.key == key, (table, str(info.value))
        assert fragment in str(info.value), (table, str(info.value))
    ok = scenario(dict(doc, analysis={"surface": ["fl*"], "cell": 0.02, "up": [0, 1, 0]}))
    assert ok.analysis.surface == ("floor",) and ok.analysis.cell == 0.02
    # the table does not change the simulation: the canonical hash (resume) and the keys of
    # saved packings ignore it
    assert ok.canonical_hash == scenario(doc).canonical_hash
    from dembox.stages import packing_key
    plain = scenario(doc)
    model = build_model(plain, allow_unstable_dt=True)
    assert packing_key(ok, model, 0) == packing_key(plain, model, 0)


# ----------------------------------------------------------------------------- VTK
def test_vtk_export_reads_back(tmp_path):
    from dembox.analysis.vtk import read_pvd, read_polydata
    bodies = layer(0.1, -0.075, 3, 2)
    doc = deposit_doc(bodies)
    n = len(bodies)
    pos = build_model(scenario(doc), allow_unstable_dt=True).initial["pos"][:n]
    write_run(doc, tmp_path / "run.h5", [(0.0, pos + [0, 0.1, 0], np.zeros((n, 3))), (0.5, pos, np.zeros((n, 3)))])
    r = CliRunner().invoke(main, ["export", str(tmp_path / "run.h5"), "--vtk", str(tmp_path / "vtk"), "-q"])
    assert r.exit_code == 0, r.output
    entries = read_pvd(tmp_path / "vtk" / "run.pvd")
    assert [(t, p) for t, p, _ in entries] == [(0.0, 0), (0.0, 1), (0.5, 0), (0.5, 1)]
    for t, part, name in entries:
        d = read_polydata(tmp_path / "vtk" / name)
        if part == 1:                                       # the floor: 6 m x 6 m, surface y = 0
            lo, hi = d["points"].min(axis=0), d["points"].max(axis=0)
            assert np.allclose(lo, [-3.001, -0.002, -3.001], atol=2e-4)
            assert np.allclose(hi, [3.001, 0.0, 3.001], atol=2e-4)
            continue
        assert d["points"].shape == (n * 24, 3) and len(d["polygons"]) == n * 26
        body = d["cell_data"]["body"]
        assert sorted(set(body.tolist())) == list(range(n))
        snap = pos + ([0, 0.1, 0] if t == 0.0 else [0, 0, 0])
        pts = d["points"].reshape(n, 24, 3)
        assert np.allclose(pts.mean(axis=1), snap, atol=1e-6)          # float32 coordinates
        ext = pts.max(axis=1) - pts.min(axis=1)
        assert np.allclose(ext, [LX, LY, LZ], atol=1e-6)                # the outer size of the bricks
    # a single snapshot, the fine surface
    r = CliRunner().invoke(main, ["export", str(tmp_path / "run.h5"), "--vtk", str(tmp_path / "v2"), "--time", "0.4",
                                  "--detail", "fine", "-q"])
    assert r.exit_code == 0, r.output
    entries = read_pvd(tmp_path / "v2" / "run.pvd")
    assert [(t, p) for t, p, _ in entries] == [(0.5, 0), (0.5, 1)]
    d = read_polydata(tmp_path / "v2" / entries[0][2])
    assert d["points"].shape[0] > n * 24


# ----------------------------------------------------------------------------- end to end
def test_analyse_a_real_run(tmp_path):
    """Four bricks dropped on the floor by the engine (soft, very dissipative contacts so that
    they come to rest quickly), then analysed: the deposit lies on the floor, its thickness is
    a brick's, the energy budget closes."""
    doc = base_scenario(duration=0.15)
    doc["output"]["snapshot_every"] = 0.01
    add_pair(doc, "brick", "forex", dict(kn=1.0e4, en2=0.05, kt_kn=0.5, mu=0.6))
    add_pair(doc, "brick", "brick", dict(kn=1.0e4, en2=0.05, kt_kn=0.5, mu=0.6))
    floor(doc)
    doc["supports"][0]["origin"] = [-1.0, -0.001, -1.0]          # surface y = 0
    doc["bodies"] = [brick(0.05 * i, LY / 2 + 0.003, 0.0) for i in range(4)]
    sc = scenario(doc)
    from dembox.run import run_scenario
    run_scenario(sc, tmp_path / "drop.h5", quiet=True)
    r = CliRunner().invoke(main, ["analyse", str(tmp_path / "drop.h5"), "-q", "--json"])
    assert r.exit_code == 0, r.output
    ds = open_metrics(tmp_path / "drop_metrics.nc")
    m = {k: float(ds[k]) for k in ("H", "W", "n_moving", "n_deposit", "Y_CM")}
    assert m["n_moving"] == 0 and m["n_deposit"] == 4
    assert int(ds["edge_fallback"]) == 1          # four bricks apart: no cell reaches the edge density
    assert m["H"] == pytest.approx(LY, abs=2e-4)
    assert m["Y_CM"] == pytest.approx(LY / 2, abs=2e-4)
    assert m["W"] == pytest.approx(LZ, abs=1e-4)
    err = ds["energy_closure_error"].values
    assert np.all(np.abs(err) < 2e-2 * np.maximum(ds["energy_scale"].values, 1e-12) + 1e-12)
    assert ds.attrs["energy_closure_source"] == "energy_reference"


def test_scan_height_is_the_mean_height_per_scanner_cell(tmp_path):
    """H_scan ([analysis] scan_resolution): a layer of flat bricks seen by a 5 mm scanner has a
    cell wholly on a brick's flat top (29 x 13 mm flat, rounding excluded): H_scan = H = 8 mm,
    exactly (the flat face sampled).  A 50 mm scanner averages a lone brick over cells wider
    than its 31 x 15 mm footprint: no cell's mean exceeds the thickness times the footprint's
    share of a cell, 8 mm x (31 x 15) / (50 x 50), well below H."""
    doc = deposit_doc(layer(0.1, -0.075, 4, 4))
    m = metrics(tmp_path, doc).metrics
    assert m["H"] == pytest.approx(LY, abs=1e-9)
    assert m["H_scan"] == pytest.approx(LY, abs=1e-9)
    one = deposit_doc([brick(0.2, LY / 2, 0.0)], analysis={"scan_resolution": 0.05, "edge_density": 1.0})
    m1 = metrics(tmp_path, one, name="one.h5").metrics
    assert m1["H"] == pytest.approx(LY, abs=1e-9)
    assert 0.0 < m1["H_scan"] <= LY * (LX * LZ) / 0.05 ** 2 * (1 + 1e-9)
    # the key is validated like the others
    bad = deposit_doc([brick(0.2, LY / 2, 0.0)], analysis={"scan_resolution": 0.0})
    with pytest.raises(ScenarioError) as e:
        scenario(bad)
    assert e.value.key == "analysis.scan_resolution"

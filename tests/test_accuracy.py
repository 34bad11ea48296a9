"""Error against run time: `dembox study dt` / `dembox study kn` and the measures (docs/accuracy.md)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from click.testing import CliRunner

from dembox.accuracy import measures as M
from dembox.cli import main
from dembox.shapes import box_shape, quat_from_euler_deg, quat_multiply

ROOT = Path(__file__).resolve().parents[1]
SPHERE = str(ROOT / "scenarios" / "accuracy" / "impact_sphere.toml")
OBLIQUE = str(ROOT / "scenarios" / "accuracy" / "brick_oblique.toml")


def _has_units(ds):
    for name in list(ds.data_vars) + list(ds.coords):
        attrs = ds[name].attrs
        assert attrs.get("units") not in (None, ""), name
        assert attrs.get("long_name"), name


# ------------------------------------------------------------------------------------------ the CLI
def test_restitution_study_on_a_sphere_converges_to_en2(tmp_path):
    out = tmp_path / "sphere.nc"
    args = ["study", "dt", SPHERE, "--dt-fraction", "0.1,0.05,0.02", "-o", str(out), "-q"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert "3 computed, 0 from the cache" in r.output
    with xr.open_dataset(out) as ds:
        _has_units(ds)
        assert ds.attrs["measure"] == "restitution" and "analytic" in ds.attrs["reference"]
        assert float(ds["restitution_reference"]) == 0.53
        assert list(ds["value"].values) == [0.1, 0.05, 0.02]          # coarse to fine
        err = ds["error"].values
        # the touch within a step, the turn and the opening corrected (docs/physics.md,
        # "Impacts within the steps"): en2 to 1e-4 at each step (measured <= 2e-5; before
        # physics version 5, 1.2e-2 at 0.1)
        assert np.all(err < 1e-4)
        assert np.allclose(ds["error"].values, np.abs(ds["restitution"].values - 0.53) / 0.53)
        assert ds["wall_time"].attrs["units"] == "s" and np.all(ds["wall_time"].values > 0)
        assert np.all(ds["stepping_time"].values <= ds["wall_time"].values)
        assert ds["dt"].attrs["units"] == "s" and ds["error"].attrs["units"] == "1"
        assert np.allclose(ds["dt_fraction"].values, [0.1, 0.05, 0.02], rtol=0.05)   # rounded to the snapshots
        assert not ds["is_reference"].values.any()
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a second time: nothing is run again
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert "0 computed, 3 from the cache" in r.output


def test_kn_study_restitution_does_not_depend_on_kn(tmp_path):
    """dt = "auto" follows kn: the same fraction of the critical step gives the same restitution error."""
    out = tmp_path / "kn.nc"
    r = CliRunner().invoke(main, ["study", "kn", SPHERE, "--kn", "1e6,1e4", "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    with xr.open_dataset(out) as ds:
        _has_units(ds)
        assert list(ds["kn"].values) == [1e4, 1e6] and ds["kn"].attrs["units"] == "N m-1"
        dt = ds["dt"].values
        assert dt[0] / dt[1] == pytest.approx(10.0, rel=0.1)          # sqrt(100)
        assert np.all(ds["error"].values < 0.05)


BAD = [
    (["study", "dt", SPHERE], "--dt / --dt-fraction"),
    (["study", "dt", SPHERE, "--dt", "1e-5", "--dt-fraction", "0.1"], "--dt / --dt-fraction"),
    (["study", "dt", SPHERE, "--dt-fraction", "0,0.5"], "--dt-fraction"),
    (["study", "dt", SPHERE, "--dt-fraction", "0.1,1.5"], "--dt-fraction"),
    (["study", "dt", SPHERE, "--dt-fraction", "0.1,0.1"], "--dt-fraction"),
    (["study", "dt", SPHERE, "--dt", "abc,1e-5"], "--dt"),
    (["study", "dt", SPHERE, "--dt", "5e-4,1e-5"], "--dt: expected values giving a stable time step"),
    (["study", "dt", SPHERE, "--dt", "2e-3,1e-5"], "--dt: expected values making a valid scenario"),
    (["study", "dt", SPHERE, "--dt-fraction", "0.1,0.05", "--reference", "0.3"], "--reference"),
    (["study", "dt", OBLIQUE, "--dt-fraction", "0.1,0.05", "--reference", "analytic"], "--reference"),
    (["study", "dt", OBLIQUE, "--dt-fraction", "0.1"], "--dt-fraction: expected at least 2 values"),
    (["study", "dt", OBLIQUE, "--dt-fraction", "0.1,0.05", "--window", "-1"], "--window"),
    (["study", "dt", SPHERE, "--dt-fraction", "0.1,0.05", "--seeds", "1,2"], "--seeds"),
    (["study", "dt", SPHERE, "--dt-fraction", "0.1,0.05", "--measure", "deposit", "--seeds", "1,2"], "--seeds"),
    (["study", "dt", SPHERE, "--dt-fraction", "0.1,0.05", "--seeds-at", "0.1"], "--seeds-at"),
    (["study", "kn", SPHERE, "--kn", "-1e5,1e5"], "--kn"),
    (["study", "kn", SPHERE, "--kn", "1e4,1e5", "--pair", "brick,granite"], "--pair"),
    (["study", "kn", SPHERE, "--kn", "1e4,1e5", "-o", "missing/out.nc"], "--output"),
    (["study", "dt", "no_such_scenario.toml", "--dt-fraction", "0.1,0.05"], "no_such_scenario.toml"),
]


@pytest.mark.parametrize("args, message", BAD, ids=[" ".join(a[3:]) or "nothing" for a, _ in BAD])
def test_bad_options_exit_2_without_output(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    if "-o" not in args:
        args = args + ["-o", "out.nc"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2, r.output
    assert r.output.startswith("error: ") and message in r.output, r.output
    assert list(tmp_path.iterdir()) == []         # no NetCDF, no figure, no runs directory


# ------------------------------------------------------------------------------------------ measures
def _flight(times, g=(0.0, -9.81, 0.0), w=(3.0, -2.0, 10.0)):
    """The exact free flight of a brick spinning at a constant angular velocity (a symmetric top would
    precess; the corners only need a smooth rigid motion): the outputs of trajectory_outputs."""
    t = np.asarray(times, float)
    x0, v0, g, w = np.array([0.0, 0.2, 0.0]), np.array([0.5, -1.0, 0.2]), np.array(g), np.array(w)
    q0 = quat_from_euler_deg(20.0, 10.0, 30.0)
    ang = np.linalg.norm(w)
    quats = []
    for ti in t:
        h = 0.5 * ang * ti
        dq = np.concatenate([[math.cos(h)], math.sin(h) * w / ang])
        quats.append(quat_multiply(dq, q0))
    shape = box_shape("brick", [0.031, 0.015, 0.008], 0.001)
    return {"time": t.tolist(), "position": (x0 + v0 * t[:, None] + 0.5 * g * t[:, None] ** 2).tolist(),
            "orientation": np.array(quats).tolist(), "velocity": (v0 + g * t[:, None]).tolist(),
            "angular_velocity": np.repeat(w[None], t.size, axis=0).tolist(),
            "corners": np.asarray(shape.vertices, float).tolist(), "first_contact": None}


def test_corners_interpolated_between_snapshots_with_the_velocities():
    fine = _flight(np.arange(0, 101) * 5e-4)
    coarse = _flight(np.arange(0, 26) * 2e-3)
    tau = np.asarray(fine["time"])[:97]
    exact, est0 = M.corners_at(fine, tau)
    assert np.all(est0 == 0.0)                                    # the reference's own instants
    got, est = M.corners_at(coarse, tau)
    err = np.linalg.norm(got - exact, axis=2)
    # cubic Hermite on positions and velocities: exact for the parabola, O(dt^4) for the spin
    assert err.max() < 1e-8
    # the estimate (the second-order correction) bounds it, and vanishes on the coarse snapshots
    assert np.all(est >= err - 1e-15) and est.max() > 1e-6
    on_grid = np.isclose((tau / 2e-3) % 1.0, 0.0) | np.isclose((tau / 2e-3) % 1.0, 1.0)
    assert np.all(est[on_grid] == 0.0)


def test_trajectory_error_is_the_rms_corner_distance():
    ref = _flight(np.arange(0, 401) * 5e-4)
    moved = _flight(np.arange(0, 101) * 2e-3)
    moved["position"] = (np.asarray(moved["position"]) + [0.0, 0.0, 1e-3]).tolist()   # 1 mm across
    e = M.trajectory_errors([moved, ref], reference=1, window=0.1)
    assert e["window_start"] == 0.0 and e["instants"] == 201 and e["corners"] == 8
    assert e["error"][1] == 0.0
    assert e["error"][0] == pytest.approx(1e-3, rel=1e-6)
    assert e["max_corner_distance"][0] == pytest.approx(1e-3, rel=1e-6)
    assert e["interpolation_error"][0] < 1e-5


def test_deposit_errors_beside_the_seed_spread():
    def out(**m):
        return {"metrics": {k: m.get(k, 1.0) for k in M.DEPOSIT_METRICS},
                "units": {k: "m" for k in M.DEPOSIT_METRICS}, "long_names": {k: k for k in M.DEPOSIT_METRICS}}
    runs = [out(R=1.2), out(R=1.0)]
    seeds = [out(R=0.9), out(R=1.1), out(R=1.0)]
    e = M.deposit_errors(runs, reference=1, seed_outputs=seeds)
    assert e["metrics"]["R"]["error"].tolist() == pytest.approx([0.2, 0.0])
    assert e["metrics"]["R"]["seed_std"] == pytest.approx(0.1)
    assert e["metrics"]["L"]["seed_std"] == 0.0
    # RMS over the 7 metrics of the relative differences: only R differs, by 20 %
    assert e["error"][0] == pytest.approx(0.2 / math.sqrt(7))
    assert e["seed_relative_spread"] == pytest.approx(0.1 / math.sqrt(7))


def test_restitution_is_read_at_the_contact_free_snapshots(tmp_path):
    """Snapshots coarser than the contact: the energies at the free-flight instants still give en2."""
    from dembox.accuracy.study import accuracy_task, plan_study
    plan = plan_study("dt", SPHERE, "0.02", mode="fraction", runs_dir=tmp_path)
    r = accuracy_task({"scenario": plan.runs[0].text, "run": plan.runs[0].path, "measure": "restitution"})
    o = r["outputs"]
    assert o["contact_snapshots"] <= 1                             # the 1.1 ms contact fits between two
    assert o["restitution"] == pytest.approx(0.53, rel=1e-3)
    assert o["kinetic_after"] / o["kinetic_before"] == pytest.approx(o["restitution"], rel=1e-12)   # no gravity
    assert r["wall_time"] > 0 and r["steps"] == round(0.006 / r["dt"])


def _two_bricks(path: Path) -> str:
    """Two bricks sliding on a floor (explicit bodies, no fill): a deposit in a few hundred steps."""
    import tomli_w
    from conftest import two_sliding_bricks_doc
    path.write_text(tomli_w.dumps(two_sliding_bricks_doc()))
    return str(path)


def test_deposit_study_dataset_and_failed_runs(tmp_path):
    """The deposit measure through the task and the dataset (in this process, no cluster); a failed run
    makes the study exit with status 3, an unmeasurable one with 2."""
    from dembox.accuracy.study import StudyError, accuracy_task, collect, payloads, plan_study
    sc = _two_bricks(tmp_path / "two.toml")
    plan = plan_study("dt", sc, "0.25,0.5", mode="fraction", runs_dir=tmp_path / "runs")
    assert plan.measure == "deposit" and plan.reference == 1 and plan.values == [0.5, 0.25]
    results = [accuracy_task({k: v for k, v in p.items() if k != "threads"}) for p in payloads(plan)]
    ds = collect(plan, results)
    _has_units(ds)
    for m in M.DEPOSIT_METRICS:
        assert m in ds and f"{m}_error" in ds and ds[f"{m}_error"].attrs["units"] == ds[m].attrs["units"]
    assert ds["R"].attrs["units"] == "m" and ds["phi_app"].attrs["units"] == "degree"
    assert ds["is_reference"].values.tolist() == [0, 1] and float(ds["error"].values[1]) == 0.0
    assert ds["R_error"].values[0] == pytest.approx(abs(ds["R"].values[0] - ds["R"].values[1]))
    failed = [dict(results[0]), {"outputs": None, "measure_error": "the run failed: boom", "run_failed": True,
                                 "run": "x.h5"}]
    with pytest.raises(StudyError) as e:
        collect(plan, failed)
    assert e.value.exit_code == 3 and "--dt-fraction 0.25" in str(e.value) and "boom" in str(e.value)
    failed[1] = {"outputs": None, "measure_error": "no deposit", "run": "x.h5"}
    with pytest.raises(StudyError) as e:
        collect(plan, failed)
    assert e.value.exit_code == 2

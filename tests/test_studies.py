"""Many runs on Dask: the study cache, retries, killed workers, `dembox calibrate` and `dembox sweep`.

One local cluster of 2 workers x 1 thread serves the tests that talk to Dask directly;
the command-line tests start their own (``--workers 2``), as a user would.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import tomli_w
import xarray as xr
from click.testing import CliRunner

from conftest import BRICK, base_scenario, two_sliding_bricks_doc
from dembox.calibration.kinematics import write_kinematics
from dembox.calibration.objective import impact_task
from dembox.calibration.study import Study, probe_task, read_cached, task_key, task_name_of
from dembox.calibration.synth import synth_impact
from dembox.cli import main

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "scenarios" / "calibration" / "support_4.toml"


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                           env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def test_study_caches_retries_and_survives_a_killed_worker(client, tmp_path):
    cache = tmp_path / "cache"
    payloads = [{"x": float(i)} for i in range(6)]
    payloads[2]["fail_once"] = str(tmp_path / "failed")       # raises once: retried
    payloads[4]["die_once"] = str(tmp_path / "died")          # kills its worker once: rescheduled
    study = Study(cache, client=client, retries=2)
    res = study.map(probe_task, payloads, label="probe")
    assert [r["value"] for r in res] == [float(i) ** 2 for i in range(6)]
    assert (tmp_path / "failed").exists() and (tmp_path / "died").exists()
    assert study.computed == 6 and study.cached == 0
    # every result is on disk under its content key; a restarted study computes nothing
    name = task_name_of(probe_task)
    assert all(read_cached(cache, task_key(name, p)) is not None for p in payloads)
    again = Study(cache, client=client)
    assert again.map(probe_task, payloads) == res
    assert again.computed == 0 and again.cached == 6
    # a study that needs no computation never starts a cluster
    lazy = Study(cache)
    with lazy:
        assert lazy.map(probe_task, payloads) == res
        assert lazy.client is None


@pytest.fixture(scope="module")
def short_impact(tmp_path_factory):
    d = tmp_path_factory.mktemp("impact")
    film = synth_impact(LAUNCH, noise=1e-4, point_error=0.0, seed=2, before=0.03, after=0.04)
    path = d / "launch.truth.toml"
    write_kinematics(film.truth, path)
    return path


def test_impact_results_do_not_depend_on_where_they_run(client, short_impact, tmp_path):
    """E2 is a pure function of its payload: the same bits on a worker as in this process."""
    from dembox.calibration.objective import case_definition
    case = case_definition("l", short_impact, "brick", 1700.0, {"material": "forex", "surface": 0.0},
                           horizon=10.0, clearance=1e-4, dt_safety=0.25)
    payloads = [{"case": case, "params": {"en2": e, "mu": 0.46, "kn": 1e5, "kt_kn": 0.42}} for e in (0.4, 0.53)]
    here = [impact_task(p) for p in payloads]
    there = Study(tmp_path / "c", client=client).map(impact_task, payloads)
    assert [h["E2"] for h in here] == [t["E2"] for t in there]
    assert here[1]["E2"] < here[0]["E2"]                      # the true en2 fits better


def _calibration_doc(tmp_path, kin: Path) -> dict:
    return {"format": 1, "title": "test", "block": {"material": "brick", "density": 1700.0},
           "target": {"material": "forex", "surface": 0.0},
           "impacts": [{"name": "launch", "kinematics": str(kin)}],
           "parameters": {"en2": [0.3, 0.8], "mu": [0.2, 0.8], "kn": 1.0e5, "kt_kn": 0.42},
           "simulation": {"dt_safety": 0.25},
           "search": {"samples": 6, "step": 0.125, "min_step": 0.03, "design": 0.03, "map_points": 3},
           "truth": {"en2": 0.53, "mu": 0.46, "kn": 1e5, "kt_kn": 0.42},
           "output": {"netcdf": str(tmp_path / "cal.nc"), "figures": str(tmp_path / "figs"),
                      "cache": str(tmp_path / "cache")}}


def _calibration_file(tmp_path, kin: Path, doc: dict | None = None, name: str = "cal.toml") -> Path:
    p = tmp_path / name
    p.write_text(tomli_w.dumps(doc or _calibration_doc(tmp_path, kin)))
    return p


def test_cli_calibrate_recovers_en2_and_mu_and_restarts_from_the_cache(short_impact, tmp_path):
    cal = _calibration_file(tmp_path, short_impact)
    r = CliRunner().invoke(main, ["calibrate", str(cal), "--workers", "2", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["optimum"]["en2"] == pytest.approx(0.53, abs=0.04)
    assert out["optimum"]["mu"] == pytest.approx(0.46, abs=0.04)
    assert out["computed"] > 20 and out["cached"] < out["computed"]
    ds = xr.open_dataset(tmp_path / "cal.nc")
    for name, v in ds.variables.items():
        assert "units" in v.attrs and "long_name" in v.attrs, name
    assert ds["corners_simulated"].dims == ("impact", "frame", "corner", "axis")
    assert (tmp_path / "figs" / "cal_rebounds.png").exists()
    assert ds["E2G_en2_mu"].shape == (3, 3)
    assert "E2G_kn_kt_kn" not in ds                            # kn and kt_kn were fixed
    assert float(ds["en2_true"]) == 0.53 and float(ds["kn"]) == 1e5
    assert (tmp_path / "figs" / "cal_maps.png").exists()
    ds.close()
    # restarted: nothing is simulated again, the same optimum comes out
    r2 = CliRunner().invoke(main, ["calibrate", str(cal), "--json"])
    out2 = json.loads(r2.output)
    assert out2["computed"] == 0 and out2["optimum"] == out["optimum"]


def test_cli_calibrate_refuses_bad_files(tmp_path, short_impact):
    doc = _calibration_doc(tmp_path, short_impact)
    doc["parameters"]["en2"] = [0.5, 1.5]
    r = CliRunner().invoke(main, ["calibrate", str(_calibration_file(tmp_path, None, doc, "bad.toml"))])
    assert r.exit_code == 2 and "parameters.en2: expected [low, high] with 0 < low < high <= 1" in r.output
    doc = _calibration_doc(tmp_path, tmp_path / "missing.toml")
    r = CliRunner().invoke(main, ["calibrate", str(_calibration_file(tmp_path, None, doc, "bad.toml"))])
    assert r.exit_code == 2 and "impacts[0].kinematics: expected an existing kinematics file" in r.output
    doc = _calibration_doc(tmp_path, short_impact)
    doc["search"]["sample"] = 3
    r = CliRunner().invoke(main, ["calibrate", str(_calibration_file(tmp_path, None, doc, "bad.toml"))])
    assert r.exit_code == 2 and "search.sample: expected one of" in r.output and "did you mean 'samples'" in r.output
    assert not (tmp_path / "cal.nc").exists()


# ------------------------------------------------------------------ sweeps
def _tiny_scenario(path: Path) -> Path:
    path.write_text(tomli_w.dumps(two_sliding_bricks_doc(checkpoint_every=0.02)))
    return path


def test_cli_sweep_grid_ensemble_restart_and_resume(tmp_path, client):
    sc = _tiny_scenario(tmp_path / "tiny.toml")
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(tomli_w.dumps({
        "format": 1, "title": "tiny", "scenario": sc.name,
        "parameters": [{"key": "interactions[forex,brick].mu", "values": [0.2, 0.46], "name": "mu"}],
        "ensemble": {"count": 2},
        "output": {"netcdf": str(tmp_path / "sweep.nc"), "runs": str(tmp_path / "runs")}}))
    r = CliRunner().invoke(main, ["sweep", str(sweep), "--workers", "2", "-q"])
    assert r.exit_code == 0, r.output
    assert "runs: 4 computed, 0 from the cache" in r.output
    ds = xr.open_dataset(tmp_path / "sweep.nc")
    assert ds["R"].dims == ("mu", "seed") and ds["R"].shape == (2, 2)
    assert ds["R"].attrs["units"] == "m" and "long_name" in ds["R"].attrs
    assert ds["R_ens_mean"].dims == ("mu",) and ds["R_ens_std"].attrs["units"] == "m"
    # explicit bodies: the seed changes nothing, friction changes the run-out
    assert np.all(ds["R_ens_std"].values == 0.0)
    assert ds["R"].values[0, 0] != ds["R"].values[1, 0]
    assert float(ds["R_spread_seed"]) == 0.0 and float(ds["R_spread_parameters"]) > 0
    R = ds["R"].values.copy()
    ds.close()
    runs = sorted((tmp_path / "runs").glob("*.h5"))
    assert len(runs) == 4
    # restarted: nothing is run again
    r = CliRunner().invoke(main, ["sweep", str(sweep), "-q"])
    assert "runs: 0 computed, 4 from the cache" in r.output
    # a run left incomplete (a killed worker) and without its result: resumed, same deposit
    from dembox.calibration.sweep import load_sweep, run_documents
    from dembox.run import run_scenario
    from dembox.scenario import parse_scenario
    from dembox.store import read_run
    cfg = load_sweep(sweep)
    combos = run_documents(cfg, tmp_path / "runs")
    idx, vals, text, path = combos[3]
    run_scenario(parse_scenario(text), path, overwrite=True, quiet=True, stop_after_steps=2500)
    with read_run(path) as run:
        assert run.status != "complete"
    for f in (tmp_path / "runs" / "cache").rglob("*.json"):
        if json.loads(f.read_text())["payload"]["run"] == path:
            f.unlink()
    # this time on an existing cluster (--scheduler)
    r = CliRunner().invoke(main, ["sweep", str(sweep), "--scheduler", client.scheduler.address, "-q"])
    assert r.exit_code == 0, r.output
    assert "runs: 1 computed, 3 from the cache" in r.output
    with read_run(path) as run:
        assert run.status == "complete"
    with xr.open_dataset(tmp_path / "sweep.nc") as ds:
        assert np.array_equal(ds["R"].values, R)


def test_cli_sweep_refuses_bad_keys_and_values(tmp_path):
    sc = _tiny_scenario(tmp_path / "tiny.toml")
    sweep = tmp_path / "sweep.toml"
    base = {"format": 1, "scenario": sc.name, "output": {"runs": str(tmp_path / "runs")}}
    for params, expect in [
        ([{"key": "interactions[brick,granite].mu", "values": [0.1]}], "parameters[0].key: expected a key path"),
        ([{"key": "interactions[brick,forex].mu", "values": [-1.0]}], "parameters[0].values: expected values "
                                                                     "making a valid scenario"),
        ([{"key": "simulation.dt_safety", "values": []}], "parameters[0].values: expected a non-empty array"),
    ]:
        sweep.write_text(tomli_w.dumps(dict(base, parameters=params)))
        r = CliRunner().invoke(main, ["sweep", str(sweep)])
        assert r.exit_code == 2 and expect in r.output, r.output
    assert not (tmp_path / "runs").exists()


def test_sweep_key_paths():
    from dembox.calibration.sweep import set_path
    doc = {"simulation": {"seed": 1}, "interactions": [{"pair": ["brick", "forex"], "mu": 0.46}],
           "fills": [{"name": "bricks", "count": 10}],
           "stages": [{"name": "fill", "interactions": [{"pair": ["brick", "brick"], "mu": 0.1}]}]}
    set_path(doc, "simulation.seed", 7)
    set_path(doc, "interactions[forex,brick].mu", 0.3)
    set_path(doc, "fills[bricks].count", 20)
    set_path(doc, "fills[0].seed", 3)
    set_path(doc, "stages[fill].interactions[brick,brick].mu", 0.2)
    assert doc["simulation"]["seed"] == 7 and doc["interactions"][0]["mu"] == 0.3
    assert doc["fills"][0] == {"name": "bricks", "count": 20, "seed": 3}
    assert doc["stages"][0]["interactions"][0]["mu"] == 0.2
    for bad in ("fills[gravel].count", "interactions[brick,granite].mu", "fills[5].count", "output.file.x",
                "fills[bricks]"):
        with pytest.raises(KeyError):
            set_path(doc, bad, 1)


def test_impact_case_starts_clear_of_its_target(short_impact):
    from dembox.calibration.impact import Target, prepare, simulate
    from dembox.calibration.kinematics import read_kinematics
    kin = read_kinematics(short_impact)
    law = {"en2": 0.53, "mu": 0.46, "kn": 1e5, "kt_kn": 0.42}
    for surface in (0.0, "touching"):
        case = prepare("l", kin, "brick", 1700.0, Target(material="forex", surface=surface))
        if surface == "touching":
            assert case.surface_height == pytest.approx(kin.block.lowest(kin.rotation, kin.position))
        else:
            assert case.surface_height == 0.0
        st = case.start
        assert case.n0 >= 1
        assert kin.block.lowest(st["rotation"], st["position"]) >= case.surface_height + 1e-4
        # tau = 10 tau_ref, cut at the last filmed frame
        assert case.horizon == pytest.approx(min(10 * case.tau_ref, kin.window[1]), abs=kin.frame_interval)
        good = simulate(case, law)
        bad = simulate(case, dict(law, en2=0.2))
        assert np.isfinite(good["E2"]) and good["E2"] < bad["E2"]
        assert good["frames"] == case.times.size and good["corners"] == 8

"""The stability map (dembox/accuracy/stability.py) and the energy guard it checks.

Cheap cells of the brick-drop map: dt = "auto" is stable, a dt above dt_crit is
refused without the flag and stopped by the guard with it (never a silent
explosion), plus the guard's memory of the lowest energy (docs/stability.md).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from dembox.accuracy import stability as S
from dembox.engine.simulation import EngineError, Simulation
from dembox.model import build_model


def test_auto_dt_is_stable_on_the_brick_drop():
    r = S.run_cell("drop", 1.0e5, None)
    assert r["outcome"] == S.STABLE, r
    assert not r["capped"] and r["simulated_time"] == pytest.approx(S.CASES["drop"].duration, rel=1e-9)
    assert r["finite"] and r["energy_rise_relative"] < 1e-3
    assert r["dt"] <= 0.25 * r["dt_crit"]
    assert r["max_rise"] < S.DROP_HEIGHT        # never above where it started plus its fall


def test_dt_above_the_critical_step_is_refused_without_the_flag():
    r = S.run_cell("drop", 1.0e5, 2.0)
    assert r["outcome"] == S.REFUSED
    assert "critical time step" in r["message"] and "--allow-unstable-dt" in r["message"]
    assert r["steps"] == 0


@pytest.mark.parametrize("kn, ratio", [(1.0e6, 5.0), (1.0e5, 4.0)])
def test_forced_unstable_dt_is_stopped_by_the_guard(kn, ratio):
    """(1e5, 4): finished 'complete' before the guard measured growth from the lowest energy."""
    r = S.run_cell("drop", kn, ratio, allow_unstable_dt=True)
    assert r["outcome"] == S.GUARD, r
    assert "unstable" in r["message"] or "skin" in r["message"]
    assert "checkpoint" in r["message"]


def test_small_map_has_no_silent_cell_and_writes_netcdf_and_png(tmp_path):
    xr = pytest.importorskip("xarray")
    ds = S.stability_map("drop", [1.0e5], [0.5, 2.0, 4.0], max_steps=20_000)
    assert ds["outcome"].values.tolist() == [[S.STABLE, S.REFUSED, S.REFUSED]]
    forced = ds["outcome_forced"].values.ravel().tolist()
    assert S.SILENT not in forced and forced[0] == S.STABLE and forced[2] == S.GUARD
    assert int(ds["auto_outcome"][0]) == S.STABLE
    assert bool(ds["capped"][0, 0]) and int(ds["steps"][0, 0]) == 20_000   # 1 s would be 40 000 steps
    assert not bool(ds["capped"][0, 2])                                      # 4 dt_crit: 5 000 steps
    nc = S.write_netcdf(ds, tmp_path / "map.nc")
    png = S.plot_map(ds, tmp_path / "map.png")
    assert png.stat().st_size > 1000
    back = xr.open_dataset(nc)
    assert back["kn"].attrs["units"] == "N/m" and back["dt"].attrs["units"] == "s"
    assert back["outcome_forced"].attrs["flag_meanings"].split()[3] == "stable"
    assert "critical time step" in str(back["refusal"].values[0, 1])
    back.close()
    text = S.format_table(ds)
    assert "auto" in text and "R/guard" in text


def test_classify():
    assert S.classify(finite=True, rise_relative=0.0, escaped=False) == S.STABLE
    assert S.classify(finite=False, rise_relative=0.0, escaped=False) == S.SILENT
    assert S.classify(finite=True, rise_relative=math.nan, escaped=False) == S.SILENT
    assert S.classify(finite=True, rise_relative=2 * S.RISE_TOLERANCE, escaped=False) == S.SILENT
    assert S.classify(finite=True, rise_relative=0.0, escaped=True) == S.SILENT


def _drop_sim():
    sc = S._parse(S.drop_doc(1.0e5, None, 0.1, 1.0e-3), "<guard test>")
    sim = Simulation(build_model(sc))
    sim.initialise()
    return sim


def test_guard_measures_growth_from_the_lowest_energy_and_keeps_it_in_checkpoints():
    """Energy given back after much was dissipated is growth too (a block at rest that starts
    to jump), not only growth above the initial energy; a resumed run remembers the lowest."""
    sim = _drop_sim()
    sim.check_energy()
    st = sim.state
    v0 = st.vel[0].copy()
    st.vel[0] = 0.0                               # the fall's kinetic energy dissipated
    st.angvel[0] = 0.0
    st.angmom[0] = 0.0
    sim.check_energy()
    low = sim.mechanical_min
    st.vel[0] = 0.5 * v0                          # 1/4 of it back: still below the initial energy
    e = sim.energies()
    e0 = sim.initial_energy
    assert e["kinetic"] + e["potential"] + e["elastic"] < e0["kinetic"] + e0["potential"] + e0["elastic"]
    ck = sim.checkpoint()
    assert ck["energy_guard_min"] == low
    with pytest.raises(EngineError, match="lowest value"):
        sim.check_energy()
    again = Simulation(sim.model)
    again.restore(ck)
    assert again.mechanical_min == low
    with pytest.raises(EngineError, match="unstable"):
        again.check_energy()
    # a checkpoint written before the guard kept the lowest value: it restarts from the reference
    old = {k: v for k, v in ck.items() if k != "energy_guard_min"}
    fresh = Simulation(sim.model)
    fresh.restore(old)
    fresh.check_energy()                           # below the initial energy: no stop


def test_pile_cells_run_from_a_settled_pile(tmp_path):
    pile = S.build_pile(tmp_path, count=6, kn_settle=1.0e5)
    assert pile.pos.shape == (6, 3) and np.allclose(np.linalg.norm(pile.quat, axis=1), 1.0)
    assert np.all(pile.pos[:, 1] < 0.03)          # on the floor of the box
    again = S.build_pile(tmp_path, count=6, kn_settle=1.0e5)      # from the cache
    assert np.array_equal(again.pos, pile.pos)
    r = S.run_cell("pile", 1.0e5, None, pile=pile, max_steps=5000)
    assert r["outcome"] == S.STABLE and r["capped"] and r["max_displacement"] < 1e-3, r
    r = S.run_cell("pile", 1.0e5, 1.5, pile=pile, max_steps=5000)
    assert r["outcome"] == S.REFUSED

"""`dembox analyse`: a run file -> deposit metrics, maps, outlines and time series.

    result = analyse_run("out.h5")                  # the final snapshot
    result = analyse_run("out.h5", time=1.2)        # the snapshot nearest t = 1.2 s
    ds = to_dataset(result)                          # xarray, see dembox.analysis.netcdf

The [analysis] table comes from the scenario stored in the run file, or from
another scenario file (`scenario=`) describing the same simulation (same
canonical hash: only [analysis] may differ).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..scenario import ScenarioError
from ..store import StoreError, read_run
from . import geometry
from .deposit import deposit_metrics, snapshot_velocities
from .frame import Settings, resolve, surface_indices
from .series import time_series
from .terrain import TerrainContext, analysis_table_sets, parse_stored_scenario


class AnalysisError(Exception):
    """A run that cannot be analysed as asked (exit status 2); the message says why."""


@dataclass
class Analysis:
    path: str
    title: str
    status: str
    dembox_version: str
    scenario_source: str
    settings: Settings
    snapshot_row: int
    snapshot_time: float
    final: bool                    # the analysed snapshot is the last one
    release_time: float            # s, NaN when the run has not reached the release
    deposit: dict                  # deposit_metrics()
    series: dict | None            # time_series()
    stage_names: list = field(default_factory=list)
    attrs: dict = field(default_factory=dict)
    terrain_names: list = field(default_factory=list)   # the terrains of the supporting surface

    @property
    def metrics(self) -> dict:
        return self.deposit["metrics"]


def _read_scenario_text(path) -> str:
    """The text of a scenario file (ScenarioError as load_scenario words it)."""
    import os
    source = os.fspath(path)
    try:
        with open(source, "rb") as fh:
            raw = fh.read()
    except OSError as e:
        raise ScenarioError(source, "a readable scenario file", e.strerror or type(e).__name__,
                            source=source) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(source, "UTF-8 text", f"invalid byte at offset {e.start}", source=source) from None


def _scenario_of(run, scenario_path):
    """(scenario, its TOML text): the run's stored scenario, or scenario_path's [analysis] on the
    same simulation.  Neither reads the terrain files a scenario names (the run file holds
    their surfaces)."""
    source = str(run.attrs.get("source", run.path))
    if scenario_path is not None:
        text = _read_scenario_text(scenario_path)
        sc = parse_stored_scenario(text, str(scenario_path))
        if sc.canonical_hash != run.scenario_hash:
            raise AnalysisError(f"{scenario_path}: expected the scenario of the run (canonical hash "
                                f"{run.scenario_hash[:12]}; only [analysis] may differ), found hash "
                                f"{sc.canonical_hash[:12]}")
        return sc, text
    if not run.scenario_text:
        raise AnalysisError(f"{run.path}: the run file holds no scenario")
    return parse_stored_scenario(run.scenario_text, source), run.scenario_text


def terrain_context(run, sc, text, settings) -> TerrainContext | None:
    """The terrains of the run that belong to the supporting surface: those named in it
    (analysis.surface, or by default every support that stays), and, when analysis.surface is
    not given, every stored terrain the scenario does not remove.  None without any."""
    names = run.terrain_names
    if not names:
        return None
    chosen = [n for n in names if n in settings.surface
              or (sc.analysis.surface is None and n not in settings.removed)]
    if not chosen:
        return None
    surf = run.terrains(chosen)
    return TerrainContext(terrains=[surf[n] for n in chosen], names=chosen,
                          explicit_direction=analysis_table_sets(text, "downstream"))


def _release_time(run, sc, settings) -> float:
    k = settings.release_stage
    if k == 0:
        return 0.0
    if "stages" not in run.series_groups or not run.rows("stages"):
        return math.nan
    st = run.series("stages")
    done = {int(i): float(e) for i, e in zip(st["index"], st["end_time"])}
    return done.get(k - 1, math.nan)


def _nearest_row(times: np.ndarray, t: float) -> int:
    return int(np.argmin(np.abs(times - t)))


def analyse_run(path, *, time: float | None = None, scenario: str | None = None, series: bool = True,
                series_every: int = 1, progress=None) -> Analysis:
    """Analyse a run file (see the module docstring).  Raises AnalysisError or ScenarioError."""
    try:
        run = read_run(path)
    except (StoreError, OSError) as exc:
        raise AnalysisError(f"{path}: {exc}") from None
    with run:
        if "snapshots" not in run.series_groups or run.rows("snapshots") == 0:
            raise AnalysisError(f"{path}: the run file holds no snapshot yet")
        sc, text = _scenario_of(run, scenario)
        geo = geometry.free_bodies(run)
        settings = resolve(sc, geo)
        sgeo, spos, squat = geometry.supports(run)
        tnames = set(run.terrain_names)
        missing = [n for n in settings.surface if n not in sgeo.names and n not in tnames
                   and not any(c in n for c in "*?[")]
        if missing:
            raise ScenarioError("analysis.surface", "names of supports of the run",
                                ", ".join(repr(n) for n in missing), source=sc.source)
        # a terrain is analysed from its triangles (dembox.analysis.terrain), not as a body
        sidx = [i for i in surface_indices(settings, sgeo.names) if sgeo.names[i] not in tnames]
        surface = (sgeo.subset(sidx), spos[sidx], squat[sidx])
        terrain = terrain_context(run, sc, text, settings)
        times = np.asarray(run.series("snapshots", names=["time"])["time"], float)
        if time is None:
            row = times.shape[0] - 1
        else:
            dt_snap = float(np.median(np.diff(times))) if times.shape[0] > 1 else 0.0
            if time < times[0] - 0.5 * dt_snap or time > times[-1] + 0.5 * dt_snap:
                raise AnalysisError(f"--time: expected a time within the snapshots "
                                    f"[{times[0]:.6g}, {times[-1]:.6g}] s, found {time:g} s")
            row = _nearest_row(times, time)
        s = run.series("snapshots", rows=slice(row, row + 1))
        release_time = _release_time(run, sc, settings)
        release_pos = release_quat = None
        if math.isfinite(release_time) and release_time <= times[row] + 1e-12:
            r0 = _nearest_row(times, release_time)
            s0 = run.series("snapshots", names=["position", "orientation"], rows=slice(r0, r0 + 1))
            release_pos, release_quat = s0["position"][0], s0["orientation"][0]
        vel, angvel = snapshot_velocities(s)
        dep = deposit_metrics(geo, s["position"][0], s["orientation"][0], vel, angvel, settings, surface,
                              release_pos, release_quat, terrain=terrain)
        ser = time_series(run, geo, settings, every=series_every, progress=progress) if series else None
        names = [st.name for st in sc.run_stages()]
        return Analysis(path=str(path), title=run.title, status=run.status, dembox_version=run.dembox_version,
                        scenario_source=sc.source, settings=settings, snapshot_row=row,
                        snapshot_time=float(times[row]), final=row == times.shape[0] - 1,
                        release_time=release_time, deposit=dep, series=ser, stage_names=names,
                        attrs=dict(run.attrs), terrain_names=list(terrain.names) if terrain else [])

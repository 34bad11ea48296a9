"""The analysis as an xarray Dataset and a NetCDF file (layout in docs/analysis.md).

Every variable has `units` and `long_name`; the deposit metrics are scalar
variables named L, R, W, H, X_CM, phi_CM, phi_app (m and degree) plus the
others of dembox.analysis.deposit.METRICS; maps are on (z, x), outlines on
(x), series on (time).  Global attributes: the scenario title, the run file,
the scenario file, the settings.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
from pathlib import Path

import numpy as np
import xarray as xr

from .. import __version__
from .deposit import INTEGER_METRICS, METRICS
from .maps import CELL_CLASSES
from .series import ENERGY, SERIES
from .terrain import TERRAIN_LONG_NAMES, TERRAIN_MAPS, TERRAIN_METRICS

#: the metrics of Fig. 9, in the order of the paper's Figs. 13 and 16
CONTRACT = ("L", "R", "W", "H", "X_CM", "phi_CM", "phi_app")

MAPS = {
    "areal_density": ("kg m-2", "areal mass density: mass of material per unit plan area"),
    "areal_density_window": ("kg m-2", "areal mass density averaged over the density window (compared with "
                                       "the edge density)"),
    "thickness": ("m", "deposit thickness above the supporting surface (mean over the cell)"),
    "top": ("m", "elevation of the highest point of material in the cell"),
    "surface": ("m", "elevation of the supporting surface (mean over the cell)"),
}
OUTLINES = {
    "outline_z_min": ("z_min", "m", "plan outline: z of the deposit's edge on the -z side, along x"),
    "outline_z_max": ("z_max", "m", "plan outline: z of the deposit's edge on the +z side, along x"),
    "profile_top": ("top_max", "m", "longitudinal outline: highest point of the deposit over z, along x"),
    "profile_top_axis": ("top_axis", "m", "longitudinal section: top of the deposit on the axis z = 0"),
    "profile_surface_axis": ("surface_axis", "m", "supporting surface on the axis z = 0"),
}


def _var(data, dims, units, long_name, **attrs):
    return xr.Variable(dims, data, attrs={"units": units, "long_name": long_name, **attrs})


def to_dataset(a) -> xr.Dataset:
    """The Dataset of an Analysis (dembox.analysis.analyse)."""
    dep = a.deposit
    grid = dep["grid"]
    data_vars = {}
    terrain = dep.get("terrain")
    long_names = dict(TERRAIN_LONG_NAMES) if terrain is not None else {}
    for name, (units, long_name) in METRICS.items():
        long_name = long_names.get(name, long_name)
        v = dep["metrics"][name]
        if name in INTEGER_METRICS:
            data_vars[name] = _var(np.int32(v), (), units, long_name)
        else:
            data_vars[name] = _var(np.float64(v), (), units, long_name)
    coords = {}
    if grid is not None:
        coords["x"] = _var(grid.x, ("x",), "m", "x of the cell centres: downstream, from the hinge",
                           axis="X")
        coords["z"] = _var(grid.z, ("z",), "m", "z of the cell centres: across the flow", axis="Z")
        f = dict(dep["fields"], areal_density_window=dep["classes"]["smoothed"])
        for name, (units, long_name) in MAPS.items():
            data_vars[name] = _var(np.asarray(f[name], float).T, ("z", "x"), units, long_name)
        data_vars["cell_class"] = _var(np.asarray(dep["classes"]["cell_class"], np.int8).T, ("z", "x"), "1",
                                       "class of the cell: the deposit, outlier clusters, material below "
                                       "the edge density, empty",
                                       flag_values=np.array(sorted(CELL_CLASSES), np.int8),
                                       flag_meanings=" ".join(CELL_CLASSES[k] for k in sorted(CELL_CLASSES)))
        o = dep["outlines"]
        for name, (key, units, long_name) in OUTLINES.items():
            data_vars[name] = _var(np.asarray(o[key], float), ("x",), units, long_name)
    if dep.get("surface_long") is not None:
        sl = dep["surface_long"]
        coords["x_long"] = _var(sl["x"], ("x_long",), "m", "x along the axis z = 0, from upstream of the "
                                "release to the deposit's end")
        data_vars["surface_long"] = _var(sl["y"], ("x_long",), "m", "supporting surface along the axis z = 0")
    terrain_attrs = {}
    if terrain is not None:
        terrain_attrs = _terrain_variables(terrain, data_vars, coords)
    ser = a.series
    if ser is not None:
        coords["time"] = _var(np.asarray(ser["time"], float), ("time",), "s", "simulated time of the snapshot",
                              axis="T")
        for name, (units, long_name) in SERIES.items():
            data_vars[name] = _var(np.asarray(ser[name], float), ("time",), units, long_name)
        if ser["energy"] is not None:
            for name, (_, long_name) in ENERGY.items():
                data_vars[name] = _var(np.asarray(ser["energy"][name], float), ("time",), "J", long_name)
    s = a.settings
    attrs = {
        "title": a.title or "",
        "source": str(a.path),
        "source_file": os.path.abspath(str(a.path)),
        "scenario_source": str(a.scenario_source),
        "run_status": a.status,
        "run_dembox_version": a.dembox_version or "",
        "Conventions": "CF-1.8",
        "institution": "",
        "history": f"{_dt.datetime.now(_dt.timezone.utc):%Y-%m-%dT%H:%M:%SZ} dembox analyse "
                   f"(dembox {__version__})",
        "references": "Richefeu, Mollon, Daudon, Villard (2012), Engineering Geology 149-150, 78-92; "
                      "docs/analysis.md",
        "snapshot_time_s": float(a.snapshot_time),
        "snapshot_is_final": int(bool(a.final)),
        "release_time_s": float(a.release_time),
        "stage_names": "\n".join(a.stage_names),
        "energy_closure_source": ser["energy_source"] if ser is not None else "none",
    }
    attrs.update(s.as_attrs())
    attrs["metrics_definitions"] = ("terrain (docs/analysis.md, Terrain): along the flow direction, from the "
                                    "top of the source" if terrain is not None else
                                    "device (Fig. 9; docs/device.md): along the frame's x, from its origin")
    attrs.update(terrain_attrs)
    return xr.Dataset(data_vars=data_vars, coords=coords, attrs=attrs)


def _terrain_variables(terrain: dict, data_vars: dict, coords: dict) -> dict:
    """The terrain scalars and maps (dims map_z, map_x) into data_vars / coords; returns the
    global attributes that describe them (the map's georeference among them)."""
    from ..store import geotiff_tags_json
    for name, (units, long_name) in TERRAIN_METRICS.items():
        data_vars[name] = _var(np.float64(terrain["metrics"][name]), (), units, long_name)
    tmap = terrain["map"]
    g = tmap.grid
    r0, r1, c0, c1 = tmap.window
    gr = g.georef
    coords["map_x"] = _var(g.x[c0:c1], ("map_x",), "m", "world x of the map cells' centres (map grid columns)")
    coords["map_z"] = _var(g.z[r0:r1], ("map_z",), "m", "world z of the map cells' centres (map grid rows, "
                           "north to south)")
    coords["easting"] = _var(g.x[c0:c1] + gr.origin[0], ("map_x",), "m", "easting of the map cells' centres",
                             standard_name="projection_x_coordinate")
    coords["northing"] = _var(-g.z[r0:r1] + gr.origin[2], ("map_z",), "m", "northing of the map cells' centres",
                              standard_name="projection_y_coordinate")
    for name, (key, units, long_name) in TERRAIN_MAPS.items():
        data_vars[name] = _var(np.asarray(getattr(tmap, key), float), ("map_z", "map_x"), units, long_name,
                               coordinates="northing easting")
    return {"terrain_names": "\n".join(terrain["names"]),
            "terrain_flow_direction_from": terrain["flow_direction_from"],
            "terrain_release_point_from": terrain["apex_from"],
            "terrain_map_grid": g.source,
            "terrain_map_nrows": int(g.nrows), "terrain_map_ncols": int(g.ncols),
            "terrain_map_window": np.array([r0, r1, c0, c1], np.int64),
            "terrain_map_west": float(gr.west), "terrain_map_north": float(gr.north),
            "terrain_map_dx": float(gr.dx), "terrain_map_dy": float(gr.dy),
            "terrain_map_origin": np.asarray(gr.origin, float),
            "terrain_map_nodata": float(gr.nodata) if gr.nodata is not None else float("nan"),
            "terrain_map_geotiff_tags": geotiff_tags_json(gr.geotiff_tags or {}),
            "terrain_map_subsamples": int(tmap.sub),
            "terrain_map_seconds": float(tmap.seconds)}


def write_dataset(ds: xr.Dataset, path) -> Path:
    """Write ds to a NetCDF-4 file atomically (a complete file or none)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    enc = {}
    for name, v in ds.data_vars.items():
        if v.ndim >= 1 and v.dtype.kind == "f":
            enc[name] = {"zlib": True, "complevel": 4}
    try:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=enc)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def open_metrics(path) -> xr.Dataset:
    """Read a file written by write_dataset (loaded into memory, the file closed)."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def _fmt(v, units) -> str:
    if isinstance(v, (int, np.integer)):
        return f"{int(v)}"
    v = float(v)
    if not math.isfinite(v):
        return "n/a"
    if units == "degree":
        return f"{v:.2f}"
    if units == "m" and abs(v) < 1e3:
        return f"{v:.4f}"
    return f"{v:.4g}"


def metrics_dict(ds: xr.Dataset) -> dict:
    """The scalar variables as {name: {"value", "units", "long_name"}} (JSON-ready)."""
    out = {}
    for name, v in ds.data_vars.items():
        if v.ndim:
            continue
        val = v.values.item()
        if isinstance(val, float) and not math.isfinite(val):
            val = None
        out[name] = {"value": val, "units": v.attrs.get("units", ""), "long_name": v.attrs.get("long_name", "")}
    return out


def _clean(v):
    """JSON-ready: NaN and infinities become null, numpy scalars plain numbers."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def metrics_json(ds: xr.Dataset, extra: dict | None = None) -> str:
    """The metrics and the main attributes as JSON (null where a value is not available)."""
    d = {"title": ds.attrs.get("title", ""), "source": ds.attrs.get("source", ""),
         "snapshot_time_s": ds.attrs.get("snapshot_time_s"), "release_time_s": ds.attrs.get("release_time_s"),
         "snapshot_is_final": bool(ds.attrs.get("snapshot_is_final", 0)), "metrics": metrics_dict(ds)}
    if extra:
        d.update(extra)
    return json.dumps(_clean(d), indent=2, allow_nan=False)


_LABELS = {"L": "L   deposit length", "R": "R   run-out", "W": "W   width", "H": "H   max thickness",
           "X_CM": "X_CM centre of mass", "phi_CM": "phi_CM travel angle", "phi_app": "phi_app fahrboeschung"}
_EXTREME = {"L": "L_extreme", "R": "R_extreme", "W": "W_extreme"}


def metrics_table(ds: xr.Dataset) -> str:
    """A readable table of the metrics (for standard output)."""
    a = ds.attrs
    g = (lambda name: ds[name].values.item())
    rel = a.get("release_time_s")
    release = (f"release at t = {rel:.4g} s (stage '{a.get('analysis_release_stage', '')}')"
               if rel is not None and math.isfinite(rel) else "release not reached")
    final = "final" if a.get("snapshot_is_final") else "not the final snapshot"
    lines = [f"{a.get('source', '')}: {a.get('title', '')!r}",
             f"  snapshot t = {a.get('snapshot_time_s', float('nan')):.4g} s ({final}); {release}; "
             f"run {a.get('run_status', '')}",
             f"  frame: {a.get('frame', '')}",
             f"  bodies: {g('n_bodies')}; left out: {g('n_in_box')} in the release box, {g('n_moving')} still "
             f"moving; deposit {g('n_deposit')}, outside the deposit {g('n_outside')} "
             f"({g('n_clusters')} clusters above {a.get('analysis_edge_density_kg_m2', float('nan')):.3g} kg/m2)",
             "",
             f"  {'metric':<24}{'value':>10}  {'unit':<7}{'extreme bodies':>15}"]
    for name in CONTRACT:
        units = ds[name].attrs["units"]
        ext = _fmt(g(_EXTREME[name]), units) if name in _EXTREME else ""
        lines.append(f"  {_LABELS[name]:<24}{_fmt(g(name), units):>10}  {units:<7}{ext:>15}")
    lines.append("")
    more = [("x_rear", "rear"), ("x_front", "front"), ("z_min", "edge -z"), ("z_max", "edge +z"),
            ("Y_CM", "Y_CM"), ("Z_CM", "Z_CM"), ("H_scan", "max height, scanned"), ("H_mean", "mean thickness"), ("area", "plan area"),
            ("bulk_volume", "bulk volume"), ("mass", "mass"), ("bulk_density", "bulk density"),
            ("solid_fraction", "solid fraction")]
    if "flow_azimuth" in ds:
        lines.insert(3, f"  terrain: {', '.join(a.get('terrain_names', '').split(chr(10)))}; flow direction "
                        f"azimuth {g('flow_azimuth'):.1f} deg ({a.get('terrain_flow_direction_from', '')}); "
                        f"lengths along / across it from the top of the source "
                        f"({a.get('terrain_release_point_from', '')})")
        more = [("x_rear", "rear (along the flow)"), ("x_front", "front (along the flow)"),
                ("z_min", "edge -e (across)"), ("z_max", "edge +e (across)"), ("cm_travel", "CM horizontal travel"),
                ("cm_drop", "CM drop"), ("source_drop", "drop to the far point")] + more[4:] + [
                ("map_H", "map: max thickness"), ("map_bulk_volume", "map: bulk volume")]
    for name, label in more:
        units = ds[name].attrs["units"]
        lines.append(f"  {label:<24}{_fmt(g(name), units):>10}  {units}")
    if "energy_closure_error" in ds:
        err = float(ds["energy_closure_error"].values[-1])
        scale = float(ds["energy_scale"].values[-1])
        rel_err = abs(err) / scale if scale > 0 else float("nan")
        lines.append(f"  {'energy closure error':<24}{err:>10.3g}  J      ({rel_err:.2e} of the {scale:.4g} J "
                     f"that flowed since the last reference)")
    return "\n".join(lines)

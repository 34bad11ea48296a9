"""Time series of a run: the mass front, the centre of mass, the bodies moving, the energy budget.

Mass front (Figs. 12c, 14c): at each snapshot every free body is rasterised as for
the deposit (same grid cell, samples, edge density, clusters: maps.classify); the
front is the largest x reached by the swept shape of a body whose centre of mass
lies over a cell of the retained clusters, so that a few bodies bouncing ahead do
not define it.  ``front_velocity`` is its time derivative (local least-squares
slope over FRONT_WINDOW snapshots);
``front_material_velocity`` the mass-weighted mean x velocity of the retained
bodies whose swept shape reaches within ``front_band`` of the front.
``front_x_extreme``: the largest x of any body.
"""
from __future__ import annotations

import math

import numpy as np

from .deposit import body_speed, snapshot_velocities
from .energy import energy_closure
from .geometry import posed, rasterize, swept_bounds
from .maps import GridError, classify, grid_around

#: name -> (units, long name) of the series on the `time` dimension
SERIES = {
    "front_x": ("m", "mass-front position along x (densest clusters, swept shapes)"),
    "front_velocity": ("m s-1", "mass-front velocity along x: d front_x / dt, slope of the least-squares line "
                                "through front_x over 5 snapshots centred on this one"),
    "front_material_velocity": ("m s-1", "mass-weighted mean x velocity of the bodies within front_band "
                                         "of the mass front"),
    "front_x_extreme": ("m", "largest x reached by any body"),
    "cm_x": ("m", "x of the centre of mass of all free bodies"),
    "cm_y": ("m", "y of the centre of mass of all free bodies"),
    "cm_z": ("m", "z of the centre of mass of all free bodies"),
    "cm_vx": ("m s-1", "x velocity of the centre of mass of all free bodies"),
    "cm_vy": ("m s-1", "y velocity of the centre of mass of all free bodies"),
    "cm_vz": ("m s-1", "z velocity of the centre of mass of all free bodies"),
    "fraction_moving": ("1", "fraction of the free bodies moving (|v| + |w| l above moving_speed)"),
    "stage": ("1", "index of the stage the snapshot belongs to"),
}
#: energy variables: name in the NetCDF file -> (source term(s), long name); all J
ENERGY = {
    "energy_kinetic": (("kinetic_translational", "kinetic_rotational"), "kinetic energy (translation + rotation)"),
    "energy_kinetic_rotational": (("kinetic_rotational",), "rotational kinetic energy"),
    "energy_potential": (("potential",), "gravitational potential energy -sum m g . r (gravity of the stage)"),
    "energy_elastic_body_body": (("elastic_normal_body_body", "elastic_tangential_body_body"),
                                 "elastic energy stored in body-body contacts"),
    "energy_elastic_body_support": (("elastic_normal_body_support", "elastic_tangential_body_support"),
                                    "elastic energy stored in body-support contacts"),
    "energy_dissipated_collision_body_body": (("dissipated_normal_body_body",),
                                              "dissipated by collisions (normal hysteresis), body-body, since t = 0"),
    "energy_dissipated_collision_body_support": (("dissipated_normal_body_support",),
                                                 "dissipated by collisions (normal hysteresis), body-support, "
                                                 "since t = 0"),
    "energy_dissipated_friction_body_body": (("dissipated_friction_body_body",),
                                             "dissipated by friction, body-body, since t = 0"),
    "energy_dissipated_friction_body_support": (("dissipated_friction_body_support",),
                                                "dissipated by friction, body-support, since t = 0"),
    "energy_added_handover": (("added_handover_body_body", "added_handover_body_support"),
                              "net elastic energy the contact model added at hand-overs (take-overs less "
                              "hand-backs: contacts starting, or dropped, at an overlap already there), "
                              "since t = 0"),
    "energy_potential_released": (("potential_released",), "potential energy released since the reference in "
                                                           "force (the start of the last stage that changed "
                                                           "gravity or the contact law, or t = 0)"),
    "energy_total": (("total",), "kinetic + potential + elastic + dissipated - added"),
    "energy_reference_total": (("reference_total",), "total energy of the reference in force (the start of "
                                                     "the last stage that changed gravity or the contact law)"),
    "energy_closure_error": (("closure_error",), "energy budget closure error: total - reference total"),
    "energy_scale": (("energy_scale",), "energy that flowed since the reference: kinetic and elastic energy "
                                        "at the reference + potential energy released since"),
}


#: snapshots in the window of the front velocity's local line fit
FRONT_WINDOW = 5


def local_slope(t: np.ndarray, x: np.ndarray, window: int = FRONT_WINDOW) -> np.ndarray:
    """dx/dt at each point: slope of the least-squares line through the `window` points
    centred on it (fewer at the ends, at least two)."""
    n = t.shape[0]
    half = window // 2
    out = np.full(n, np.nan)
    for i in range(n):
        a, b = max(0, i - half), min(n, i + half + 1)
        if b - a < 2:
            a, b = max(0, b - 2), min(n, a + 2)
        tt, xx = t[a:b], x[a:b]
        tm = tt - tt.mean()
        den = float(tm @ tm)
        out[i] = float(tm @ (xx - xx.mean())) / den if den > 0 else np.nan
    return out


def stage_of_steps(steps: np.ndarray, records_end: np.ndarray) -> np.ndarray:
    """Stage index of each step: a row at a stage's end step belongs to that stage."""
    return np.searchsorted(np.asarray(records_end, np.int64), np.asarray(steps, np.int64), side="left")


def front_at(geo, pos, quat, vel, settings) -> dict:
    """The mass front of one snapshot (see the module docstring)."""
    frame = settings.frame
    V, N = posed(geo, pos, quat, frame)
    lo, hi = swept_bounds(geo, V)
    out = {"front_x": math.nan, "front_material_velocity": math.nan, "front_x_extreme": float(hi[:, 0].max())}
    try:
        grid = grid_around(lo[:, [0, 2]].min(axis=0), hi[:, [0, 2]].max(axis=0), settings.cell,
                           settings.subsamples)
    except GridError:
        return out
    r = rasterize(geo, V, N, grid.x0, grid.z0, grid.h, grid.nx * grid.sub, grid.nz * grid.sub)
    density = r["areal_mass"].reshape(grid.nx, grid.sub, grid.nz, grid.sub).mean(axis=(1, 3))
    c = classify(grid, density, settings.edge_density, settings.join_distance, settings.min_cluster_fraction,
                 settings.density_window)
    P = frame.to_frame(pos)
    i, k, inside = grid.cell_index(P[:, 0], P[:, 2])
    dep = np.flatnonzero(inside & c["deposit"][i, k])
    if dep.size == 0:
        return out
    front = float(hi[dep, 0].max())
    out["front_x"] = front
    if vel is None:
        return out
    band = dep[hi[dep, 0] >= front - settings.front_band]
    vx = frame.rotate(np.asarray(vel, float)[band])[:, 0]
    m = geo.mass[band]
    out["front_material_velocity"] = float((m * vx).sum() / m.sum())
    return out


def time_series(run, geo, settings, every: int = 1, progress=None) -> dict:
    """Series over the snapshots (every `every`-th one, the last always included).

    Returns {"time": (s), name: array for name in SERIES, "energy": {...} or None,
    "energy_source": str}; the energy variables are given on the snapshot times when
    the /energy rows fall on them (they do for every run dembox writes)."""
    times = np.asarray(run.series("snapshots", names=["time"])["time"], float)
    n = times.shape[0]
    rows = list(range(0, n, max(1, int(every))))
    if rows and rows[-1] != n - 1:
        rows.append(n - 1)
    frame = settings.frame
    mass = geo.mass
    M = float(mass.sum())
    out = {name: np.full(len(rows), np.nan) for name in SERIES}
    out["time"] = times[rows]
    for j, row in enumerate(rows):
        s = run.series("snapshots", rows=slice(row, row + 1))
        pos, quat = s["position"][0], s["orientation"][0]
        vel, w = snapshot_velocities(s)
        f = front_at(geo, pos, quat, vel, settings)
        for k, v in f.items():
            out[k][j] = v
        P = frame.to_frame(pos)
        cm = (mass[:, None] * P).sum(axis=0) / M
        out["cm_x"][j], out["cm_y"][j], out["cm_z"][j] = cm
        if vel is not None:  # the velocity series stay NaN for a run that stored no velocities
            vcm = (mass[:, None] * frame.rotate(vel)).sum(axis=0) / M
            out["cm_vx"][j], out["cm_vy"][j], out["cm_vz"][j] = vcm
            speed = body_speed(geo, vel, w)
            out["fraction_moving"][j] = float(np.mean(speed > settings.moving_speed))
        if progress is not None:
            progress(j + 1, len(rows))
    t = out["time"]
    fx = out["front_x"]
    ok = np.isfinite(fx)
    if ok.sum() >= 2:
        out["front_velocity"][ok] = local_slope(t[ok], fx[ok], FRONT_WINDOW)
    dt = run.attrs.get("dt")
    steps = np.rint(t / float(dt)).astype(np.int64) if dt else np.arange(len(rows))
    ends = np.asarray(run.series("stages")["end_step"], np.int64) if "stages" in run.series_groups \
        and run.rows("stages") else np.zeros(0, np.int64)
    out["stage"] = stage_of_steps(steps, ends).astype(float)
    out["energy"] = None
    out["energy_source"] = "none"
    if "energy" in run.series_groups and run.rows("energy"):
        c = energy_closure(run)
        et = c["time"]
        pick = np.searchsorted(et, t)
        pick = np.clip(pick, 0, max(et.shape[0] - 1, 0))
        if et.shape[0] and np.allclose(et[pick], t, rtol=0, atol=1e-9 * max(1.0, float(np.max(np.abs(t))))):
            e = {}
            for name, (terms, _) in ENERGY.items():
                e[name] = sum(np.asarray(c[x], float)[pick] for x in terms)
            out["energy"] = e
            out["energy_source"] = c["source"]
    return out

"""Deposit metrics of one snapshot (Fig. 9 of the paper; definitions in docs/analysis.md).

Which bodies count: a body whose centre of mass is still inside the release
box, or that still moves (|v| + |w| l_b above ``moving_speed``, l_b its
circumradius), is left out and counted.  The others are rasterised on the
grid (maps.fields); the deposit's cells are those of areal mass density at
least ``edge_density`` in clusters heavy enough (maps.classify); the
**deposit's bodies** are the bodies whose centre of mass lies over a deposit
cell.  The edges (rear, front, sides) are the extreme points of the swept
shapes of the deposit's bodies; the same extremes over every body left in
(outliers included) are reported as ``*_extreme``.
"""
from __future__ import annotations

import math

import numpy as np

from .frame import in_container
from .geometry import column_at, posed, swept_bounds
from .maps import classify, fields, grid_around, outlines

#: scalar results: name -> (units, long name).  L, R, W, H, X_CM, phi_CM, phi_app are the contract.
METRICS = {
    "L": ("m", "deposit length along x, from its rear to its distal front (Fig. 9)"),
    "R": ("m", "run-out: from the hinge (x = 0) to the distal front of the deposit (Fig. 9)"),
    "W": ("m", "total width of the deposit along z (Fig. 9)"),
    "H": ("m", "maximum deposit thickness above the supporting surface (Fig. 9)"),
    "H_scan": ("m", "maximum deposit height as a scanner sees it: the largest mean thickness over the cells of "
                    "a grid of side scan_resolution (fringe projection, laser scan)"),
    "X_CM": ("m", "x of the deposit's centre of mass, from the hinge (Fig. 9)"),
    "phi_CM": ("degree", "travel angle: below horizontal, from the released mass's initial centre of mass "
                         "to the deposit's centre of mass (Fig. 9)"),
    "phi_app": ("degree", "fahrboeschung: below horizontal, from the upstream end of the release box's base "
                          "to the deposit's distal front (Fig. 9)"),
    "x_rear": ("m", "x of the deposit's rear (upstream) edge"),
    "x_front": ("m", "x of the deposit's distal front (= R)"),
    "z_min": ("m", "z of the deposit's edge on the -z side"),
    "z_max": ("m", "z of the deposit's edge on the +z side"),
    "Y_CM": ("m", "y (height) of the deposit's centre of mass"),
    "Z_CM": ("m", "z of the deposit's centre of mass"),
    "x_cm_initial": ("m", "x of the initial centre of mass of the deposit's bodies (at the release)"),
    "y_cm_initial": ("m", "y of the initial centre of mass of the deposit's bodies (at the release)"),
    "x_release": ("m", "x of the apex of phi_app (upstream end of the release box's base)"),
    "y_release": ("m", "y of the apex of phi_app"),
    "y_front": ("m", "elevation of the supporting surface under the distal front"),
    "L_extreme": ("m", "deposit length from the extreme bodies (outliers included)"),
    "R_extreme": ("m", "run-out of the farthest body (outliers included)"),
    "W_extreme": ("m", "width from the extreme bodies (outliers included)"),
    "x_rear_extreme": ("m", "x of the rearmost point of any body left in"),
    "z_min_extreme": ("m", "z of the extreme point of any body left in on the -z side"),
    "z_max_extreme": ("m", "z of the extreme point of any body left in on the +z side"),
    "H_mean": ("m", "mean thickness of the deposit: bulk volume / plan area"),
    "area": ("m2", "plan area covered by the deposit's bodies"),
    "bulk_volume": ("m3", "bulk volume of the deposit: integral of its thickness over the plan (its bodies' "
                          "columns, from the supporting surface to their top)"),
    "mass": ("kg", "mass of the deposit's bodies"),
    "bulk_density": ("kg m-3", "mass of the deposit's bodies / bulk volume"),
    "solid_fraction": ("1", "volume of the deposit's bodies / bulk volume"),
    "n_bodies": ("1", "free bodies in the run"),
    "n_in_box": ("1", "bodies left out: centre of mass still inside the release box"),
    "n_moving": ("1", "bodies left out: still moving (|v| + |w| l above moving_speed)"),
    "n_deposit": ("1", "bodies of the deposit (centre of mass over a deposit cell)"),
    "n_outside": ("1", "bodies left in but outside the deposit (outlier clusters, sparse fringe)"),
    "n_clusters": ("1", "clusters of cells above the edge density (deposit and outliers)"),
    "edge_fallback": ("1", "1 when no cell reached the edge density and every covered cell counted as dense"),
}
INTEGER_METRICS = ("n_bodies", "n_in_box", "n_moving", "n_deposit", "n_outside", "n_clusters", "edge_fallback")


def body_reach(geo) -> np.ndarray:
    """Circumradius of each body (m): the largest |vertex| + radius, body frame."""
    owner = np.repeat(np.arange(geo.n), np.diff(geo.vert_start))
    reach = np.zeros(geo.n)
    np.maximum.at(reach, owner, np.linalg.norm(geo.vertices, axis=1))
    return reach + geo.radius


def snapshot_velocities(snapshot: dict, row: int = 0):
    """(velocity, angular_velocity) of one snapshot row, each None when the run did not store it
    (output.fields)."""
    vel = snapshot["velocity"][row] if "velocity" in snapshot else None
    angvel = snapshot["angular_velocity"][row] if "angular_velocity" in snapshot else None
    return vel, angvel


def body_speed(geo, vel, angvel) -> np.ndarray | None:
    """Largest speed of a point of each body, |v| + |w| reach (m/s); None without velocities.
    A run that stored velocities but not angular velocities counts |v| alone."""
    if vel is None:
        return None
    speed = np.linalg.norm(vel, axis=1)
    if angvel is not None:
        speed = speed + np.linalg.norm(angvel, axis=1) * body_reach(geo)
    return speed


def left_out(geo, pos, vel, angvel, settings) -> tuple[np.ndarray, np.ndarray]:
    """(in_box, moving): boolean arrays over the bodies.  Without stored velocities
    (vel None) no body counts as moving."""
    if settings.release_box is not None:
        in_box = in_container(settings.release_box, pos)
    else:
        in_box = np.zeros(geo.n, bool)
    speed = body_speed(geo, vel, angvel)
    if speed is None:
        return in_box, np.zeros(geo.n, bool)
    moving = speed > settings.moving_speed
    return in_box, moving & ~in_box


def _nan_metrics() -> dict:
    return {k: (0 if k in INTEGER_METRICS else math.nan) for k in METRICS}


def angle_below_horizontal(x0, y0, x1, y1) -> float:
    """Angle (degrees) below horizontal of the line from (x0, y0) to (x1, y1), in the x-y plane."""
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)):
        return math.nan
    return math.degrees(math.atan2(y0 - y1, x1 - x0))


def deposit_metrics(geo, pos, quat, vel, angvel, settings, surface, release_pos=None, release_quat=None,
                    terrain=None) -> dict:
    """Metrics, maps and outlines of the deposit at one snapshot.

    geo: BodyGeometry of the free bodies; pos, quat, vel, angvel: their state (world);
    surface: (BodyGeometry, positions, orientations) of the supporting-surface supports;
    release_pos, release_quat: positions and orientations of the free bodies at the release
    (for phi_CM; the orientations for the top of the source on a terrain), or None;
    terrain: a dembox.analysis.terrain.TerrainContext when terrain surfaces are part of the
    supporting surface (their triangles join it; the metrics follow the terrain definitions
    and a thickness map on the terrain's grid is made: docs/analysis.md, "Terrain").
    Returns {"metrics": {name: value}, "grid": Grid or None, "fields": ..., "classes": ...,
    "outlines": ..., "bodies": {"in_box", "moving", "deposit", "outside"} (bool arrays),
    and with a terrain "terrain": dembox.analysis.terrain.terrain_deposit()'s result}."""
    frame = settings.frame
    pos = np.asarray(pos, float)
    n = geo.n
    in_box, moving = left_out(geo, pos, vel, angvel, settings)
    kept = ~in_box & ~moving
    m = _nan_metrics()
    m.update(n_bodies=n, n_in_box=int(in_box.sum()), n_moving=int(moving.sum()))
    if settings.release_point is not None:
        m["x_release"], m["y_release"] = float(settings.release_point[0]), float(settings.release_point[1])
    out = {"metrics": m, "grid": None, "fields": None, "classes": None, "outlines": None,
           "bodies": {"in_box": in_box, "moving": moving, "deposit": np.zeros(n, bool),
                      "outside": np.zeros(n, bool)}}
    idx = np.flatnonzero(kept)
    if idx.size == 0:
        return out
    sub = geo.subset(idx)
    V, N = posed(sub, pos[idx], quat[idx], frame)
    lo, hi = swept_bounds(sub, V)
    grid = grid_around(lo[:, [0, 2]].min(axis=0), hi[:, [0, 2]].max(axis=0), settings.cell, settings.subsamples)
    sgeo, spos, squat = surface
    SV, SN = posed(sgeo, spos, squat, frame) if sgeo.n else (np.zeros((0, 3)), np.zeros((0, 3)))
    tground = None
    if terrain is not None:
        # the terrains' ground, over the grid and upstream of it (dembox.analysis.terrain)
        from .terrain import TerrainGround, terrain_bounds
        tground = TerrainGround(terrain.terrains, frame, terrain_bounds(grid, settings, frame, release_pos, idx))
    f = fields(grid, sub, V, N, sgeo, SV, SN, ground=tground)
    c = classify(grid, f["areal_density"], settings.edge_density, settings.join_distance,
                 settings.min_cluster_fraction, settings.density_window)
    P = frame.to_frame(pos[idx])
    i, k, inside = grid.cell_index(P[:, 0], P[:, 2])
    in_dep = inside & c["deposit"][i, k]
    dep = np.flatnonzero(in_dep)
    bodies = out["bodies"]
    bodies["deposit"][idx[dep]] = True
    bodies["outside"][idx[~in_dep]] = True
    m.update(n_deposit=int(dep.size), n_outside=int((~in_dep).sum()), n_clusters=int(c["cluster_mass"].size),
             edge_fallback=int(c["fallback"]))
    # extremes of every body left in
    m["x_rear_extreme"] = float(lo[:, 0].min())
    m["R_extreme"] = float(hi[:, 0].max())
    m["L_extreme"] = m["R_extreme"] - m["x_rear_extreme"]
    m["z_min_extreme"], m["z_max_extreme"] = float(lo[:, 2].min()), float(hi[:, 2].max())
    m["W_extreme"] = m["z_max_extreme"] - m["z_min_extreme"]
    out.update(grid=grid, fields=f, classes=c, outlines=outlines(grid, c["deposit"], f))
    if dep.size == 0:
        return out
    mass = sub.mass[dep]
    M = float(mass.sum())
    cm = (mass[:, None] * P[dep]).sum(axis=0) / M
    front_b = dep[int(np.argmax(hi[dep, 0]))]
    m["x_front"] = m["R"] = float(hi[front_b, 0])
    m["x_rear"] = float(lo[dep, 0].min())
    m["L"] = m["R"] - m["x_rear"]
    m["z_min"], m["z_max"] = float(lo[dep, 2].min()), float(hi[dep, 2].max())
    m["W"] = m["z_max"] - m["z_min"]
    # thickness, plan area and bulk volume of the deposit's bodies alone (their own columns)
    dsub = sub.subset(dep)
    dV, dN = posed(dsub, pos[idx[dep]], quat[idx[dep]], frame)
    fd = fields(grid, dsub, dV, dN, sgeo, SV, SN, ground=tground)
    out["deposit_fields"] = fd
    m["H"] = float(fd["thickness_max"].max())
    m["H_scan"] = scan_height(dsub, dV, dN, (sgeo, SV, SN), tground, settings.scan_resolution, lo[dep], hi[dep])
    m["area"] = float(fd["covered"].sum() * grid.area)
    m["bulk_volume"] = float(fd["thickness"].sum() * grid.area)
    m["H_mean"] = m["bulk_volume"] / m["area"] if m["area"] > 0 else math.nan
    m["mass"] = M
    solid = float((mass / sub.density[dep]).sum())
    m["bulk_density"] = M / m["bulk_volume"] if m["bulk_volume"] > 0 else math.nan
    m["solid_fraction"] = solid / m["bulk_volume"] if m["bulk_volume"] > 0 else math.nan
    m["X_CM"], m["Y_CM"], m["Z_CM"] = (float(v) for v in cm)
    # the distal front: the frontmost point of the frontmost body, and the surface under it
    vf = V[sub.vert_start[front_b]:sub.vert_start[front_b + 1]]
    z_front = float(vf[int(np.argmax(vf[:, 0])), 2])
    y_front = math.nan
    if sgeo.n:
        _, top = column_at(sgeo, SV, SN, m["R"], z_front)
        if np.isfinite(top):
            y_front = top
    if tground is not None:
        g = float(tground.at(m["R"], z_front)[0])
        if math.isfinite(g) and not (math.isfinite(y_front) and y_front >= g):
            y_front = g
    if not math.isfinite(y_front):
        y_front = float(lo[front_b, 1])
    m["y_front"] = y_front
    if release_pos is not None:
        P0 = frame.to_frame(np.asarray(release_pos, float)[idx[dep]])
        cm0 = (mass[:, None] * P0).sum(axis=0) / M
        m["x_cm_initial"], m["y_cm_initial"] = float(cm0[0]), float(cm0[1])
        m["phi_CM"] = angle_below_horizontal(cm0[0], cm0[1], m["X_CM"], m["Y_CM"])
    if settings.release_point is not None:
        m["phi_app"] = angle_below_horizontal(m["x_release"], m["y_release"], m["R"], y_front)
    out["surface_long"] = _surface_long(grid, sgeo, SV, SN, (m["x_release"], m["x_cm_initial"]), tground)
    if terrain is not None:
        from .terrain import terrain_deposit
        out["terrain"] = terrain_deposit(terrain, settings, geo, pos, quat, idx, dep, sub, V, dsub, dV,
                                         (sgeo, SV, SN), tground, surface, release_pos, release_quat, m)
    return out


#: sample columns per side of a scanner cell (H_scan): 5 x 5 columns of each cell averaged
SCAN_SUBSAMPLES = 5


def scan_height(dsub, dV, dN, surface, ground, resolution: float, lo, hi) -> float:
    """The deposit's maximum height as a scanner of resolution `resolution` (m) sees it: the
    mean thickness (top of the deposit's bodies above the supporting surface, 0 where none)
    over each cell of a grid of that side, sampled by SCAN_SUBSAMPLES^2 columns, at its
    largest (m).  Never above H; tends to H as the resolution goes to zero."""
    sgeo, SV, SN = surface
    grid = grid_around(lo[:, [0, 2]].min(axis=0), hi[:, [0, 2]].max(axis=0), resolution, SCAN_SUBSAMPLES)
    f = fields(grid, dsub, dV, dN, sgeo, SV, SN, ground=ground)
    return float(np.max(f["thickness"])) if f["thickness"].size else math.nan


def _surface_long(grid, sgeo, SV, SN, upstream, ground=None) -> dict:
    """The supporting surface along the axis z = 0, from upstream of the release (the
    release point, the initial centre of mass) to the grid's downstream end, one value per
    cell length (for the longitudinal figure)."""
    cell = grid.cell
    lo = min([grid.x0] + [v for v in upstream if math.isfinite(v)])
    i0 = math.floor(lo / cell) - 1
    i1 = round((grid.x0 + grid.nx * cell) / cell)
    n = max(1, i1 - i0)
    x0 = i0 * cell
    if sgeo.n:
        from .geometry import rasterize
        top = rasterize(sgeo, SV, SN, x0, -cell / 2, cell, n, 1)["top"][:, 0]
    else:
        top = np.full(n, -np.inf)
    if ground is not None:           # a terrain's (dembox.analysis.terrain.TerrainGround)
        top = np.maximum(top, ground.grid(x0, -cell / 2, cell, cell, n, 1)[:, 0])
    return {"x": x0 + (np.arange(n) + 0.5) * cell, "y": np.where(np.isfinite(top), top, np.nan)}

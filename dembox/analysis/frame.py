"""The analysis frame and the resolved settings of `dembox analyse` (docs/analysis.md).

Frame: origin at the hinge (``[analysis] origin``), y up (``up``, default minus
the gravity of the last stage), x downstream (``downstream`` made orthogonal to
y), z = x cross y (across the flow; a right-handed x, y, z).  Everything below
is in this frame.

The settings a scenario leaves unset are resolved here from the scenario and
the run: the release box, the release point (apex of phi_app), the release
stage, the supporting surface, the edge density threshold, the join distance.
"""
from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass, field

import numpy as np

from ..scenario import ScenarioError
from ..shapes import quat_to_matrix


#: default edge density, as a fraction of the areal density of one layer of bodies lying flat
EDGE_FRACTION = 0.25


@dataclass(frozen=True)
class Frame:
    origin: np.ndarray        # (3,) world point
    axes: np.ndarray          # (3, 3) rows: x, y, z unit vectors in world coordinates

    def to_frame(self, points) -> np.ndarray:
        return _apply(self.axes, np.asarray(points, float) - self.origin)

    def rotate(self, vectors) -> np.ndarray:
        return _apply(self.axes, np.asarray(vectors, float))

    def describe(self) -> str:
        f = (lambda v: "[" + ", ".join(f"{x + 0.0:.6g}" for x in v) + "]")   # + 0.0: no "-0"
        return (f"origin {f(self.origin)} m (world); x = {f(self.axes[0])} (downstream), "
                f"y = {f(self.axes[1])} (up), z = {f(self.axes[2])} (across); world coordinates")


def _apply(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v @ A.T for (..., 3) arrays, component by component (much faster than a matmul with
    an inner dimension of 3 on large arrays)."""
    out = np.empty(v.shape, float)
    for k in range(3):
        out[..., k] = v[..., 0] * A[k, 0] + v[..., 1] * A[k, 1] + v[..., 2] * A[k, 2]
    return out


def make_frame(origin, downstream, up) -> Frame:
    """The right-handed frame with y along `up` and x along `downstream` made orthogonal to it."""
    ey = np.asarray(up, float)
    ey = ey / np.linalg.norm(ey)
    d = np.asarray(downstream, float)
    ex = d - (d @ ey) * ey
    nx = np.linalg.norm(ex)
    if nx <= 1e-9 * np.linalg.norm(d):
        raise ValueError("downstream is parallel to up")
    ex = ex / nx
    ez = np.cross(ex, ey)
    return Frame(origin=np.asarray(origin, float).copy(), axes=np.array([ex, ey, ez]))


@dataclass
class Settings:
    """[analysis] with every default resolved (docs/analysis.md)."""
    frame: Frame
    up_source: str                       # "analysis.up", "gravity of stage '...'", "world y"
    surface: list                        # names of the supports forming the supporting surface
    release_box: object | None           # ContainerSpec or None
    release_point: np.ndarray | None     # (3,) frame coordinates of phi_app's apex
    release_point_source: str
    release_stage: int                   # index in scenario.run_stages()
    release_stage_name: str
    cell: float
    subsamples: int
    edge_density: float                  # kg/m2
    edge_density_source: str
    density_window: float                # m
    join_distance: float                 # m
    min_cluster_fraction: float
    moving_speed: float                  # m/s
    front_band: float                    # m
    scan_resolution: float = 0.005       # m, cell of H_scan (the mean height per cell, as a scanner sees it)
    removed: dict = field(default_factory=dict)   # support name -> index of the stage that removes it

    def as_attrs(self) -> dict:
        """Global attributes of the NetCDF file describing the settings."""
        out = {"frame": self.frame.describe(), "frame_up_from": self.up_source,
               "analysis_cell_m": self.cell, "analysis_subsamples": self.subsamples,
               "analysis_edge_density_kg_m2": self.edge_density,
               "analysis_edge_density_from": self.edge_density_source,
               "analysis_density_window_m": self.density_window,
               "analysis_join_distance_m": self.join_distance,
               "analysis_min_cluster_fraction": self.min_cluster_fraction,
               "analysis_moving_speed_m_s": self.moving_speed, "analysis_front_band_m": self.front_band,
               "analysis_scan_resolution_m": self.scan_resolution,
               "analysis_surface": ", ".join(self.surface) or "(none)",
               "analysis_release_box": getattr(self.release_box, "name", "") or "(none)",
               "analysis_release_point_from": self.release_point_source,
               "analysis_release_stage": self.release_stage_name}
        return out


def _container_point(c, local) -> np.ndarray:
    return np.asarray(c.position, float) + quat_to_matrix(np.asarray(c.orientation, float)) @ np.asarray(local, float)


def in_container(c, points) -> np.ndarray:
    """Whether world points lie inside container c's inner volume."""
    R = quat_to_matrix(np.asarray(c.orientation, float))
    local = (np.asarray(points, float) - np.asarray(c.position, float)) @ R
    half = np.asarray(c.size, float) / 2
    return np.all(np.abs(local) <= half, axis=-1)


def release_box_base_rear(c) -> np.ndarray:
    """World point at the upstream end of container c's base, on its axis: the inner volume's
    point (+length/2, 0, -depth/2) in the box frame (back face, base face, centre across)."""
    size = np.asarray(c.size, float)
    return _container_point(c, (size[0] / 2, 0.0, -size[2] / 2))


def removal_stages(scenario) -> dict:
    """support name -> index (in run_stages()) of the stage that removes it."""
    out = {}
    for k, st in enumerate(scenario.run_stages()):
        for name in st.remove:
            out.setdefault(name, k)
    return out


def resolve(scenario, free_geometry=None) -> Settings:
    """Settings of the scenario's [analysis] table with every default resolved.

    free_geometry: the run's BodyGeometry (free bodies), for the default edge density
    and join distance (the bodies' own sizes); without it, the scenario's shapes.
    Raises ScenarioError (key analysis.*) for what cannot be resolved."""
    a = scenario.analysis
    stages = scenario.run_stages()

    def err(key, expected, found):
        return ScenarioError(f"analysis.{key}", expected, found, source=scenario.source)

    # ---- frame
    if a.up is not None:
        up, up_src = np.asarray(a.up, float), "analysis.up"
    else:
        g = np.asarray(stages[-1].gravity, float)
        if np.linalg.norm(g) > 0:
            up, up_src = -g, f"minus the gravity of stage '{stages[-1].name}'"
        else:
            up, up_src = np.array([0.0, 1.0, 0.0]), "world y (no gravity)"
    try:
        frame = make_frame(a.origin, a.downstream, up)
    except ValueError:
        raise err("downstream", f"a direction not parallel to up ({up_src})",
                  f"{list(a.downstream)}") from None
    # ---- release box, point and stage
    box = None
    if a.release_box is not None:
        box = scenario.containers[a.release_box]
    elif scenario.fills:
        box = scenario.containers.get(scenario.fills[0].container)
    elif len(scenario.containers) == 1:
        box = next(iter(scenario.containers.values()))
    if a.release_point is not None:
        point, point_src = frame.to_frame(a.release_point), "analysis.release_point"
    elif box is not None:
        point = frame.to_frame(release_box_base_rear(box))
        point_src = f"upstream end of the base of container '{box.name}'"
    else:
        point, point_src = None, "none (no release box; set analysis.release_point)"
    removed = removal_stages(scenario)
    if a.release_stage is not None:
        k = next(i for i, st in enumerate(stages) if st.name == a.release_stage)
    else:
        k = 0
        if box is not None:
            walls = [w for w, s in removed.items()
                     if any(sp.name == w and sp.container == box.name for sp in scenario.supports)]
            if walls:
                k = min(removed[w] for w in walls)
    # ---- supporting surface: every support that stays, container walls excepted
    if a.surface is not None:
        surface = list(a.surface)
    else:
        surface = [s.name for s in scenario.supports if s.container is None and s.name not in removed]
    # ---- thresholds from the bodies' sizes
    if free_geometry is not None and free_geometry.n:
        g = free_geometry
        ext_min, ext_max, rho_layer = _extents(g)
    else:
        ext_min, ext_max, rho_layer = _extents_from_scenario(scenario)
    if a.edge_density is not None:
        edge, edge_src = float(a.edge_density), "analysis.edge_density"
    else:
        edge = EDGE_FRACTION * rho_layer
        edge_src = (f"{EDGE_FRACTION:g} x the areal mass density of one layer of the bodies lying flat "
                    f"({rho_layer:.4g} kg/m2: density x smallest outer extent)")
    window = float(a.density_window) if a.density_window is not None else 2.0 * ext_max
    join = float(a.join_distance) if a.join_distance is not None else ext_max
    band = float(a.front_band) if a.front_band is not None else ext_max
    if a.cell <= 0 or not math.isfinite(a.cell):
        raise err("cell", "a positive number (m)", a.cell)
    return Settings(frame=frame, up_source=up_src, surface=surface, release_box=box, release_point=point,
                    release_point_source=point_src, release_stage=k, release_stage_name=stages[k].name,
                    cell=float(a.cell), subsamples=int(a.subsamples), edge_density=edge,
                    edge_density_source=edge_src, density_window=window, join_distance=join,
                    min_cluster_fraction=float(a.min_cluster_fraction), moving_speed=float(a.moving_speed),
                    front_band=band, scan_resolution=float(getattr(a, "scan_resolution", 0.005)),
                    removed=removed)


def _extents(g) -> tuple[float, float, float]:
    """(smallest, largest outer extent, density x smallest extent) of the most common shape
    (the body of median mass when no shape is that of half the bodies), from the cores in the
    body frames (vertices +- radius along the principal axes)."""
    names = np.array(g.shape) if g.shape else np.zeros(g.n, str)
    values, counts = np.unique(names, return_counts=True)
    b = int(np.flatnonzero(names == values[np.argmax(counts)])[0])
    if 2 * int(counts.max()) < g.n:
        # no shape of half the bodies (a mixture, a fill of sizes, a jointed mass): the body
        # of median mass stands for them
        order = np.argsort(np.asarray(g.mass, float), kind="stable")
        b = int(order[(g.n - 1) // 2])
    v = g.vertices[g.vert_start[b]:g.vert_start[b + 1]]
    ext = v.max(axis=0) - v.min(axis=0) + 2 * g.radius[b]
    return float(ext.min()), float(ext.max()), float(g.density[b] * ext.min())


def _extents_from_scenario(scenario) -> tuple[float, float, float]:
    from ..fills import input_frame_vertices, outer_box, shape_of
    # (shape, material) of every free body, in body order: the [[bodies]], then the fills' (not placed)
    bodies = [(b.shape, b.material) for b in scenario.bodies]
    bodies += [(f.shape, f.material) for f in scenario.fills for _ in range(f.count)]
    # (a jointed fill's blocks, or a shape whose file was not read, have no shape to build here)
    bodies = [(n, m) for n, m in bodies if n in scenario.shapes and getattr(scenario.shapes[n], "loaded", True)]
    if not bodies:
        return 0.01, 0.01, 1.0
    names = [shape for shape, _ in bodies]
    common = max(set(names), key=names.count)
    material = next(m for shape, m in bodies if shape == common)
    s = shape_of(scenario.shapes[common])
    lo, hi = outer_box(input_frame_vertices(s), s.radius)
    ext = hi - lo
    return float(ext.min()), float(ext.max()), float(scenario.materials[material].density * ext.min())


def surface_indices(settings: Settings, support_names) -> list:
    """Indices (in the run's supports) of the supporting-surface supports."""
    chosen = []
    for name in settings.surface:
        hits = fnmatch.filter(support_names, name) if any(ch in name for ch in "*?[") else [name]
        for h in hits:
            if h in support_names and support_names.index(h) not in chosen:
                chosen.append(support_names.index(h))
    return chosen

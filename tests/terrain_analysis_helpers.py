"""Builders for the terrain analysis tests: raster terrains triangulated by hand, bricks posed
on inclined planes, run files written through the store (no simulation)."""
from __future__ import annotations

import hashlib
import math

import numpy as np
from scipy.spatial.transform import Rotation

from conftest import BRICK, BRICK_BRICK, add_pair, base_scenario, scenario
from dembox.model import build_model
from dembox.run import model_datasets, series_specs
from dembox.store import RunStore
from dembox.terrain import GridGeoref, TerrainSurface

A_LEN, B_LEN, T_LEN = BRICK          # 31 x 15 x 8 mm (outer)
R_BRICK = 0.001                      # the bricks' rounding radius (conftest base_scenario)


def grid_terrain(georef: GridGeoref, elevation: np.ndarray, name="dem", radius=0.0, materials=("rock",)):
    """A raster terrain triangulated on its sample points (two triangles per square of four
    samples, normals up), as a raster reader would: world x = E - origin[0],
    y = Z - origin[1], z = -(N - origin[2])."""
    nr, nc = elevation.shape
    e, n = georef.cell_centres()
    x = e - georef.origin[0]
    z = -(n - georef.origin[2])
    X, Z = np.meshgrid(x, z)                       # (nr, nc): row = z index, col = x index
    Y = elevation - georef.origin[1]
    V = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)
    idx = np.arange(nr * nc).reshape(nr, nc)
    p00, p01 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    p10, p11 = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tri = np.concatenate([np.stack([p00, p10, p01], 1), np.stack([p01, p10, p11], 1)])
    ok = np.all(np.isfinite(V[tri][:, :, 1]), axis=1)
    tri = tri[ok]
    V = np.where(np.isfinite(V), V, 0.0)
    sha = hashlib.sha256(np.ascontiguousarray(elevation).tobytes()).hexdigest()
    return TerrainSurface(name=name, kind="grid", vertices=V, triangles=tri.astype(np.int64),
                          material=np.zeros(tri.shape[0], np.int64), materials=tuple(materials),
                          radius=float(radius), source=f"/data/{name}.tif", sha256=sha, georef=georef,
                          elevation=np.asarray(elevation, float), holes=int((~np.isfinite(elevation)).sum()))


class Slope:
    """The plane y = c - tan(theta) (x cos(alpha) + z sin(alpha)) (world frame): it descends
    at theta along the horizontal direction d = (cos alpha, 0, sin alpha)."""

    def __init__(self, theta_deg, alpha_deg, c=0.0):
        self.theta = math.radians(theta_deg)
        self.alpha = math.radians(alpha_deg)
        self.c = c
        ca, sa = math.cos(self.alpha), math.sin(self.alpha)
        ct, st = math.cos(self.theta), math.sin(self.theta)
        self.d = np.array([ca, 0.0, sa])                     # horizontal, downhill
        self.e = np.array([-sa, 0.0, ca])                    # horizontal, across (d x y)
        self.down = ct * self.d - st * np.array([0, 1.0, 0])  # down the slope, in the plane
        self.n = st * self.d + ct * np.array([0, 1.0, 0])     # the plane's upward normal

    def y(self, x, z):
        return self.c - math.tan(self.theta) * (np.asarray(x) * self.d[0] + np.asarray(z) * self.d[2])

    def point(self, u, w):
        """The point of the plane at distance u down the slope and w across from (0, c, 0)."""
        return np.array([0.0, self.c, 0.0]) + u * self.down + w * self.e

    def rotation(self) -> Rotation:
        """World x -> down the slope, y -> the normal, z -> down x normal."""
        return Rotation.from_matrix(np.column_stack([self.down, self.n, np.cross(self.down, self.n)]))


def slope_raster(slope: Slope, origin, west_off, north_off, cell, nrows, ncols, radius=0.0, fmt="tif"):
    """A GridGeoref around the world origin and the terrain of the plane sampled on it."""
    e0, z0, n0 = origin
    tags = {34735: (1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, 1, 3072, 0, 1, 32632)} if fmt == "tif" else {}
    g = GridGeoref(nrows=nrows, ncols=ncols, west=e0 - west_off, north=n0 + north_off, dx=cell, dy=cell,
                   nodata=-9999.0, origin=tuple(origin), fmt=fmt, geotiff_tags=tags)
    x, z = g.world_xz()
    X, Z = np.meshgrid(x, z)
    elev = slope.y(X, Z) + z0
    return g, grid_terrain(g, elev, radius=radius)


def flat_quat(model) -> np.ndarray:
    """The model's orientation of a brick lying flat with its long axis along world x (the first
    body of the scenario), as a scipy Rotation."""
    q = model.initial["quat"][0]
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def to_wxyz(rot: Rotation) -> np.ndarray:
    q = rot.as_quat()
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def brick_doc(n, analysis=None):
    """n bricks lying flat along world x (placed far apart: the snapshots give their poses)."""
    doc = base_scenario(dt=1.0e-5)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.1 * i, 0.5, 0.0],
                      "orientation_deg": [90.0, 0.0, 0.0]} for i in range(n)]
    if analysis:
        doc["analysis"] = analysis
    return doc


def brick_vertices(center, rot: Rotation) -> np.ndarray:
    """The 8 core vertices of a brick posed at center with rot (world x along its length, y its
    thickness, z its width, as Slope.rotation() turns a flat brick)."""
    h = np.array([A_LEN / 2 - R_BRICK, T_LEN / 2 - R_BRICK, B_LEN / 2 - R_BRICK])
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    return center + rot.apply(s * h)


def write_terrain_run(path, doc, terrains, snapshots):
    """A run file of the scenario doc with the terrain surfaces stored, and the snapshot rows
    [(time, positions (n, 3), quaternions (n, 4))], at rest."""
    sc = scenario(doc)
    model = build_model(sc, allow_unstable_dt=True)
    n = model.nfree
    groups, units = model_datasets(model)
    specs = series_specs(model)
    store = RunStore.create(path, scenario_text=sc.text, scenario_hash=sc.canonical_hash, title=sc.title,
                            model=groups, model_units=units, series={"snapshots": specs["snapshots"]},
                            attrs={"dt": 1.0e-5, "source": "<test>"}, terrains=terrains)
    rows = {"time": np.array([s[0] for s in snapshots], float),
            "position": np.array([s[1] for s in snapshots], float),
            "orientation": np.array([s[2] for s in snapshots], float),
            "velocity": np.zeros((len(snapshots), n, 3)),
            "angular_velocity": np.zeros((len(snapshots), n, 3))}
    store.commit({"snapshots": rows}, None, status="complete")
    return sc, model


def slope_layer(slope: Slope, nu, nw, u0, w0=None, on_top=()):
    """Centres and rotations of nu x nw bricks lying on the slope, touching, the long side down
    the slope: brick (i, k) centred at u = u0 + (i + 1/2) a, w = w0 + (k + 1/2) b on the plane
    (w0 default: centred across), raised t/2 along the normal; then one brick on top of each
    (i, k) of on_top."""
    if w0 is None:
        w0 = -nw * B_LEN / 2
    rot = slope.rotation()
    centres = [slope.point(u0 + (i + 0.5) * A_LEN, w0 + (k + 0.5) * B_LEN) + 0.5 * T_LEN * slope.n
               for i in range(nu) for k in range(nw)]
    for i, k in on_top:
        centres.append(slope.point(u0 + (i + 0.5) * A_LEN, w0 + (k + 0.5) * B_LEN) + 1.5 * T_LEN * slope.n)
    return np.array(centres), rot

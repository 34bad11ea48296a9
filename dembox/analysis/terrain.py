"""A deposit on a real terrain: the ground under it, a thickness map in the terrain's own
georeference, and the deposit metrics measured along the flow (docs/analysis.md, "Terrain").

The terrain surfaces come from the run file (``RunFile.terrains()``, docs/store.md,
"Terrain"): never from the terrain files themselves.

**The ground.**  Only triangles whose normal points up (n_y > 0 in the frame) can be
ground; where several lie over a point (an overhang), the highest counts.  For a terrain of
radius 0 the ground at a point (x, z) is the barycentric interpolation of the elevations of
the corners of the triangle under it (``barycentric_grid``: exact to rounding, on the
triangles' edges and vertices too, where barycentric coordinates down to -1e-12 count as
inside).  A terrain of radius r > 0 is, like every support, swept by r: each triangle is then
a fixed spheropolyhedron (its core the triangle: 3 vertices, 3 edges, 1 face wound towards
the side the blocks touch) and the ground is the top of the union of the swept triangles
along the vertical line, in closed form by the column kernel of
dembox.analysis.geometry: the triangle's plane raised by r / n_y inside the triangle, rounded
(balls, cylinders) over its vertices and edges; the surface the blocks rest on.

**The map.** On a map grid (the raster's own grid when a ``grid`` terrain is in the
supporting surface; otherwise a regular grid of ``[analysis] cell`` aligned on multiples of
it in the world x, z, covering the bodies with a margin), every cell is sampled by
``subsamples`` x ``subsamples`` vertical lines; at each the top of the deposit's bodies (the
exact top of their swept shapes: the core polyhedron swept by its radius,
dembox.analysis.geometry) and the ground.  Thickness = top - ground where a body covers the
line, 0 elsewhere; a cell's thickness is the mean over its lines (so that the sum times the
cell area is the deposit's bulk volume).

**The metrics along the flow** (``flow_metrics``): in the analysis frame (y up, x and z
horizontal), along the flow direction d (horizontal: ``[analysis] downstream`` when the
scenario sets it, otherwise the horizontal direction of the travel of the deposit's centre
of mass from the release) and across it (e = d x y).
"""
from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field

import numpy as np

from .geometry import BodyGeometry, posed, rasterize, swept_bounds

#: names of the stored metrics that the terrain definitions replace or add (units, long name)
TERRAIN_LONG_NAMES = {
    "L": "deposit length along the flow direction (extent of the deposit's bodies' swept shapes)",
    "R": "run-out: horizontal distance from the top of the source (x_release, y_release, z_release) to the "
         "deposit's farthest point",
    "W": "deposit width across the flow direction (extent of the deposit's bodies' swept shapes)",
    "phi_CM": "travel angle: atan(drop of the deposit's centre of mass from the release / its horizontal travel)",
    "phi_app": "fahrboeschung: atan(drop from the top of the source to the ground under the deposit's farthest "
                "point / the horizontal distance between them, R)",
    "x_rear": "rear of the deposit along the flow direction, from the top of the source",
    "x_front": "front of the deposit along the flow direction, from the top of the source",
    "z_min": "edge of the deposit across the flow direction (-e side), from the top of the source",
    "z_max": "edge of the deposit across the flow direction (+e side), from the top of the source",
    "y_front": "elevation of the ground under the deposit's farthest point",
    "L_extreme": "length along the flow direction of every body left in (outliers included)",
    "R_extreme": "horizontal distance from the top of the source to the farthest point of any body left in",
    "W_extreme": "width across the flow direction of every body left in (outliers included)",
    "x_rear_extreme": "rear along the flow direction of every body left in, from the top of the source",
    "z_min_extreme": "edge across the flow (-e side) of every body left in, from the top of the source",
    "z_max_extreme": "edge across the flow (+e side) of every body left in, from the top of the source",
    "x_release": "x (analysis frame) of the top of the source, the apex of phi_app",
    "y_release": "y (analysis frame) of the top of the source, the apex of phi_app",
}

#: scalars only a terrain analysis has: name -> (units, long name)
TERRAIN_METRICS = {
    "flow_x": ("1", "flow direction d, world x component (horizontal unit vector)"),
    "flow_y": ("1", "flow direction d, world y component"),
    "flow_z": ("1", "flow direction d, world z component"),
    "flow_azimuth": ("degree", "azimuth of the flow direction, clockwise from map north (-z) towards map east (+x)"),
    "z_release": ("m", "z (analysis frame) of the top of the source"),
    "z_cm_initial": ("m", "z of the initial centre of mass of the deposit's bodies (at the release)"),
    "x_far": ("m", "x (analysis frame) of the deposit's farthest point from the top of the source"),
    "y_far": ("m", "y (analysis frame) of the deposit's farthest point"),
    "z_far": ("m", "z (analysis frame) of the deposit's farthest point"),
    "cm_travel": ("m", "horizontal travel of the deposit's centre of mass from the release"),
    "cm_drop": ("m", "drop of the deposit's centre of mass from the release"),
    "source_drop": ("m", "drop from the top of the source to the ground under the deposit's farthest point"),
    "map_H": ("m", "largest thickness sample of the thickness map"),
    "map_area": ("m2", "plan area covered by the deposit's bodies on the thickness map"),
    "map_bulk_volume": ("m3", "bulk volume of the deposit: sum of the thickness map x cell area"),
    "release_easting": ("m", "easting of the top of the source (map coordinates)"),
    "release_northing": ("m", "northing of the top of the source"),
    "far_easting": ("m", "easting of the deposit's farthest point"),
    "far_northing": ("m", "northing of the deposit's farthest point"),
    "cm_easting": ("m", "easting of the deposit's centre of mass"),
    "cm_northing": ("m", "northing of the deposit's centre of mass"),
    "cm_initial_easting": ("m", "easting of the initial centre of mass of the deposit's bodies"),
    "cm_initial_northing": ("m", "northing of the initial centre of mass of the deposit's bodies"),
    "release_elevation": ("m", "elevation (map) of the top of the source"),
    "far_elevation": ("m", "elevation (map) of the ground under the deposit's farthest point"),
    "cm_elevation": ("m", "elevation (map) of the deposit's centre of mass"),
    "cm_initial_elevation": ("m", "elevation (map) of the initial centre of mass of the deposit's bodies"),
}

#: maps on (map_z, map_x): name -> (key in the map result, units, long name)
TERRAIN_MAPS = {
    "terrain_thickness": ("thickness", "m", "deposit thickness above the ground on the map grid (mean over the "
                                             "cell's sample lines; 0 where no body, NaN where neither ground nor "
                                             "body)"),
    "terrain_top": ("top", "m", "elevation (world y) of the highest point of the deposit's bodies in the cell"),
    "terrain_ground": ("ground", "m", "elevation (world y) of the ground: the top of the supporting surface "
                                      "(terrain triangles swept by their radius, other supports), mean over "
                                      "the cell's sample lines"),
    "terrain_covered": ("covered", "1", "fraction of the cell's sample lines that meet a deposit body"),
}

#: margin of the map window around the bodies: this fraction of their extent, at least 2 cells
WINDOW_MARGIN = 0.1


# ----------------------------------------------------------------------------- the stored scenario
def parse_stored_scenario(text: str, source: str):
    """The scenario text stored in a run file, parsed without reading the files it names
    (terrain meshes and rasters: the run file holds their surfaces).  Uses
    ``parse_scenario(text, source, load_files=False)`` where the scenario package has it,
    and plain ``parse_scenario`` before (no terrain files to read then)."""
    from ..scenario import parse_scenario
    try:
        params = inspect.signature(parse_scenario).parameters
    except (TypeError, ValueError):       # pragma: no cover - a plain function always has one
        params = {}
    if "load_files" in params:
        return parse_scenario(text, source=source, load_files=False)
    return parse_scenario(text, source=source)


def analysis_table_sets(text: str, key: str) -> bool:
    """Whether the [analysis] table of a scenario's TOML text gives `key` explicitly (the
    typed AnalysisSpec holds defaults, which do not tell)."""
    import tomllib
    if not isinstance(text, str) or key not in text:      # the usual case, without parsing again
        return False
    try:
        doc = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, TypeError):
        return False
    table = doc.get("analysis")
    return isinstance(table, dict) and key in table


# ----------------------------------------------------------------------------- triangles as bodies
def triangle_bodies(terrains, frame, bounds=None) -> tuple[BodyGeometry, np.ndarray, np.ndarray]:
    """The up-facing triangles of `terrains` (TerrainSurface, world frame) as open cores, one
    body per triangle, posed in `frame`: (geometry, vertices (3 nt, 3), normals (nt, 3)).

    bounds: (xmin, zmin, xmax, zmax) in the frame: only the triangles whose swept plan
    bounds meet it are kept (None: all)."""
    Vs, Ns, Rs = [], [], []
    for t in terrains:
        v = frame.to_frame(np.asarray(t.vertices, float))
        tri = np.asarray(t.triangles, np.int64)
        if tri.shape[0] == 0:
            continue
        a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
        n = np.cross(b - a, c - a)
        ln = np.linalg.norm(n, axis=1)
        keep = ln > 0
        ny = np.where(keep, n[:, 1] / np.where(keep, ln, 1.0), 0.0)
        keep &= ny > 1e-12
        r = float(t.radius)
        if bounds is not None:
            lo = np.minimum(np.minimum(a, b), c)
            hi = np.maximum(np.maximum(a, b), c)
            keep &= ((hi[:, 0] + r >= bounds[0]) & (lo[:, 0] - r <= bounds[2])
                     & (hi[:, 2] + r >= bounds[1]) & (lo[:, 2] - r <= bounds[3]))
        idx = np.flatnonzero(keep)
        if idx.size == 0:
            continue
        Vs.append(np.stack([a[idx], b[idx], c[idx]], axis=1).reshape(-1, 3))
        Ns.append(n[idx] / ln[idx, None])
        Rs.append(np.full(idx.size, r))
    if not Vs:
        return empty_geometry(), np.zeros((0, 3)), np.zeros((0, 3))
    V = np.ascontiguousarray(np.concatenate(Vs))
    N = np.ascontiguousarray(np.concatenate(Ns))
    radius = np.concatenate(Rs)
    nt = radius.shape[0]
    geo = BodyGeometry(
        names=[""] * nt, shape=[""] * nt, radius=radius, density=np.zeros(nt), mass=np.full(nt, np.inf),
        vert_start=np.arange(0, 3 * nt + 1, 3, dtype=np.int64),
        vertices=V, edge_start=np.arange(0, 3 * nt + 1, 3, dtype=np.int64),
        edges=np.tile(np.array([[0, 1], [1, 2], [2, 0]], np.int64), (nt, 1)),
        face_start=np.arange(nt + 1, dtype=np.int64),
        face_offsets=np.arange(0, 3 * nt + 1, 3, dtype=np.int64),
        face_vertex=np.tile(np.array([0, 1, 2], np.int64), nt),
        normals=N, closed=np.zeros(nt, bool))
    return geo, V, N


def empty_geometry() -> BodyGeometry:
    z = np.zeros(1, np.int64)
    return BodyGeometry(names=[], shape=[], radius=np.zeros(0), density=np.zeros(0), mass=np.zeros(0),
                        vert_start=z, vertices=np.zeros((0, 3)), edge_start=z.copy(),
                        edges=np.zeros((0, 2), np.int64), face_start=z.copy(), face_offsets=z.copy(),
                        face_vertex=np.zeros(0, np.int64), normals=np.zeros((0, 3)), closed=np.zeros(0, bool))


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The concatenated ranges [starts[i], starts[i] + counts[i])."""
    counts = np.asarray(counts, np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    first = np.repeat(np.asarray(starts, np.int64) - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    return first + np.arange(total, dtype=np.int64)


def subset_geometry(geo: BodyGeometry, idx, V=None, N=None):
    """The bodies idx of geo (vectorized; BodyGeometry.subset loops in Python), with their
    posed vertices and normals when V, N are given: (geometry, V, N)."""
    idx = np.asarray(idx, np.int64)
    nv = np.diff(geo.vert_start)[idx]
    ne = np.diff(geo.edge_start)[idx]
    nf = np.diff(geo.face_start)[idx]
    vsel = _ranges(geo.vert_start[idx], nv)
    esel = _ranges(geo.edge_start[idx], ne)
    fsel = _ranges(geo.face_start[idx], nf)
    fsize = np.diff(geo.face_offsets)[fsel]
    fvsel = _ranges(geo.face_offsets[fsel], fsize)

    def starts(c):
        return np.concatenate([[0], np.cumsum(c)]).astype(np.int64)

    sub = BodyGeometry(
        names=[geo.names[b] for b in idx] if geo.names else [], shape=[geo.shape[b] for b in idx] if geo.shape else [],
        radius=geo.radius[idx], density=geo.density[idx], mass=geo.mass[idx],
        vert_start=starts(nv), vertices=geo.vertices[vsel], edge_start=starts(ne), edges=geo.edges[esel],
        face_start=starts(nf), face_offsets=starts(fsize), face_vertex=geo.face_vertex[fvsel],
        normals=geo.normals[fsel], closed=geo.closed[idx])
    return (sub, None if V is None else np.ascontiguousarray(V[vsel]),
            None if N is None else np.ascontiguousarray(N[fsel]))


#: (triangle, sample) pairs tested at once by the barycentric look-up
PAIR_CHUNK = 2_000_000
#: barycentric coordinates down to -BARY_TOL count as inside (points on an edge or a vertex)
BARY_TOL = 1e-12


def up_triangles(terrains, frame, bounds=None, radius_zero=None):
    """(a, b, c) (nt, 3) each: the corners of the up-facing triangles of `terrains` posed in
    `frame` (only those whose plan bounds, grown by the terrain's radius, meet bounds =
    (xmin, zmin, xmax, zmax)); radius_zero True / False keeps only the terrains of radius 0 /
    above 0 (None: all)."""
    out = []
    identity = bool(np.all(frame.axes == np.eye(3)) and np.all(frame.origin == 0.0))
    for t in terrains:
        r = float(t.radius)
        if radius_zero is not None and (r == 0.0) != radius_zero:
            continue
        v = np.asarray(t.vertices, float)
        v = v if identity else frame.to_frame(v)
        tri = np.asarray(t.triangles, np.int64).T.copy()            # (3, nt): corners a, b, c
        cols = [np.ascontiguousarray(v[:, j]) for j in range(3)]
        if bounds is not None:          # plan bounds first, on the x and z alone
            xa, xb, xc = (cols[0][tri[k]] for k in range(3))
            za, zb, zc = (cols[2][tri[k]] for k in range(3))
            sel = ((np.maximum(np.maximum(xa, xb), xc) + r >= bounds[0])
                   & (np.minimum(np.minimum(xa, xb), xc) - r <= bounds[2])
                   & (np.maximum(np.maximum(za, zb), zc) + r >= bounds[1])
                   & (np.minimum(np.minimum(za, zb), zc) - r <= bounds[3]))
            tri = tri[:, sel]
        (pax, pay, paz), (pbx, pby, pbz), (pcx, pcy, pcz) = ([cols[j][tri[k]] for j in range(3)] for k in range(3))
        a = np.stack([pax, pay, paz], axis=1)
        b = np.stack([pbx, pby, pbz], axis=1)
        c = np.stack([pcx, pcy, pcz], axis=1)
        ux, uy, uz = pbx - pax, pby - pay, pbz - paz
        vx, vy, vz = pcx - pax, pcy - pay, pcz - paz
        nx_, ny_, nz_ = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        ln = np.sqrt(nx_ * nx_ + ny_ * ny_ + nz_ * nz_)
        keep = (ln > 0) & (ny_ > 1e-12 * ln)
        out.append((a[keep], b[keep], c[keep]))
    if not out:
        z = np.zeros((0, 3))
        return z, z, z
    if len(out) == 1:
        return out[0]
    return tuple(np.concatenate([o[j] for o in out]) for j in range(3))


def barycentric_grid(a, b, c, x0, z0, hx, hz, nx, nz) -> np.ndarray:
    """(nx, nz): the highest of the triangles (a, b, c) under each sample point
    (x0 + (i + 1/2) hx, z0 + (k + 1/2) hz), by the barycentric interpolation of their corners'
    elevations (y); -inf where no triangle lies under a point.

    Vectorized: every triangle is tested against the block of samples within its plan bounds;
    the triangles with blocks of the same shape are handled together (broadcasting, at most
    PAIR_CHUNK pairs at a time), so a regular triangulation takes a few passes."""
    out = np.full(nx * nz, -np.inf)
    if a.shape[0] == 0 or nx == 0 or nz == 0:
        return out.reshape(nx, nz)
    ax, ay, az = (np.ascontiguousarray(a[:, j]) for j in range(3))
    ux, uy, uz = (np.ascontiguousarray(b[:, j] - a[:, j]) for j in range(3))
    vx, vy, vz = (np.ascontiguousarray(c[:, j] - a[:, j]) for j in range(3))
    xmin = ax + np.minimum(np.minimum(ux, vx), 0.0)
    xmax = ax + np.maximum(np.maximum(ux, vx), 0.0)
    zmin = az + np.minimum(np.minimum(uz, vz), 0.0)
    zmax = az + np.maximum(np.maximum(uz, vz), 0.0)
    eps = 1e-9
    i0 = np.maximum(np.ceil((xmin - x0) / hx - 0.5 - eps), 0).astype(np.int64)
    i1 = np.minimum(np.floor((xmax - x0) / hx - 0.5 + eps), nx - 1).astype(np.int64)
    k0 = np.maximum(np.ceil((zmin - z0) / hz - 0.5 - eps), 0).astype(np.int64)
    k1 = np.minimum(np.floor((zmax - z0) / hz - 0.5 + eps), nz - 1).astype(np.int64)
    ni = i1 - i0 + 1
    nk = k1 - k0 + 1
    live = np.flatnonzero((ni > 0) & (nk > 0))
    if live.size == 0:
        return out.reshape(nx, nz)
    # barycentric coordinates and elevation are affine over a triangle's block of samples:
    # their values at its first sample and their steps along i and k, per triangle
    det = ux * vz - vx * uz
    wx = (x0 + (i0 + 0.5) * hx) - ax
    wz = (z0 + (k0 + 0.5) * hz) - az
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (wx * vz - vx * wz) / det
        l2 = (ux * wz - wx * uz) / det
        l1i, l1k = hx * vz / det, -hz * vx / det
        l2i, l2k = -hx * uz / det, hz * ux / det
    y0 = ay + l1 * uy + l2 * vy
    yi, yk = l1i * uy + l2i * vy, l1k * uy + l2k * vy
    key = ni[live] * (int(nk[live].max()) + 1) + nk[live]
    order = np.argsort(key, kind="stable")
    keys, first = np.unique(key[order], return_index=True)
    ends = list(first[1:]) + [order.size]
    for g in range(keys.size):
        tids_all = live[order[first[g]:ends[g]]]
        gi, gk = int(ni[tids_all[0]]), int(nk[tids_all[0]])
        step = max(1, PAIR_CHUNK // (gi * gk))
        di = np.arange(gi, dtype=float)[None, :, None]
        dk = np.arange(gk, dtype=float)[None, None, :]
        for s0 in range(0, tids_all.size, step):
            t = tids_all[s0:s0 + step]
            col = (lambda v: v[t][:, None, None])
            L1 = (col(l1) + di * col(l1i)) + dk * col(l1k)          # (m, gi, gk)
            L2 = (col(l2) + di * col(l2i)) + dk * col(l2k)
            inside = (L1 >= -BARY_TOL) & (L2 >= -BARY_TOL) & (L1 + L2 <= 1.0 + BARY_TOL)
            y = (col(y0) + di * col(yi)) + dk * col(yk)
            flat = (col(i0) * nz + col(k0) + np.arange(gi)[None, :, None] * nz) + np.arange(gk)[None, None, :]
            np.maximum.at(out, flat[inside], y[inside])
    return out.reshape(nx, nz)


class TerrainGround:
    """The ground of terrain surfaces in a frame (see the module docstring): terrains of radius
    0 by the barycentric interpolation of the triangle under a point (exact to rounding, on
    edges and vertices too), swept ones by the column kernel (triangles swept by r)."""

    def __init__(self, terrains, frame, bounds=None):
        self.flat = up_triangles(terrains, frame, bounds, radius_zero=True)
        a, b, c = self.flat
        self._bb = (np.minimum(np.minimum(a[:, 0], b[:, 0]), c[:, 0]), np.maximum(np.maximum(a[:, 0], b[:, 0]), c[:, 0]),
                    np.minimum(np.minimum(a[:, 2], b[:, 2]), c[:, 2]), np.maximum(np.maximum(a[:, 2], b[:, 2]), c[:, 2]))
        swept = [t for t in terrains if float(t.radius) > 0.0]
        self.swept = triangle_bodies(swept, frame, bounds) if swept else None
        if self.swept is not None:
            self._swept_bb = swept_bounds(self.swept[0], self.swept[1])
        self._last = (None, None)           # the last grid asked for (the deposit's maps ask twice)

    def _near(self, xlo, xhi, zlo, zhi):
        """The flat triangles and the swept bodies whose plan bounds meet [xlo, xhi] x [zlo, zhi]."""
        x0, x1, z0, z1 = self._bb
        keep = (x1 >= xlo) & (x0 <= xhi) & (z1 >= zlo) & (z0 <= zhi)
        flat = tuple(v[keep] for v in self.flat)
        swept = None
        if self.swept is not None:
            lo, hi = self._swept_bb
            sel = np.flatnonzero((hi[:, 0] >= xlo) & (lo[:, 0] <= xhi) & (hi[:, 2] >= zlo) & (lo[:, 2] <= zhi))
            if sel.size:
                swept = subset_geometry(self.swept[0], sel, self.swept[1], self.swept[2])
        return flat, swept

    @property
    def n_triangles(self) -> int:
        return int(self.flat[0].shape[0]) + (self.swept[0].n if self.swept is not None else 0)

    def grid(self, x0, z0, hx, hz, nx, nz) -> np.ndarray:
        """(nx, nz) ground at the samples (x0 + (i + 1/2) hx, z0 + (k + 1/2) hz); -inf where none
        (read-only: the array is kept for the next call on the same samples)."""
        key = (float(x0), float(z0), float(hx), float(hz), int(nx), int(nz))
        if self._last[0] == key:
            return self._last[1]
        pad = 1e-9 * max(1.0, abs(x0), abs(z0))
        flat, swept = self._near(x0 + 0.5 * hx - pad, x0 + (nx - 0.5) * hx + pad,
                                 z0 + 0.5 * hz - pad, z0 + (nz - 0.5) * hz + pad)
        out = barycentric_grid(*flat, x0, z0, hx, hz, nx, nz)
        if swept is not None:
            top, _ = sample_tops(*swept, x0, z0, hx, hz, nx, nz)
            out = np.maximum(out, top.T)
        out.flags.writeable = False
        if nx * nz > 1:
            self._last = (key, out)
        return out

    def at(self, x, z) -> np.ndarray:
        """The ground at points (x, z) (arrays); NaN where none."""
        x = np.atleast_1d(np.asarray(x, float))
        z = np.atleast_1d(np.asarray(z, float))
        out = np.empty(x.shape)
        for j in range(x.size):
            g = self.grid(x.flat[j] - 0.5, z.flat[j] - 0.5, 1.0, 1.0, 1, 1)[0, 0]
            out.flat[j] = g if np.isfinite(g) else np.nan
        return out


# ----------------------------------------------------------------------------- the map grid
@dataclass(frozen=True)
class MapGrid:
    """Cells in the world x, z (y up): column c spans x0 + [c, c + 1] dx, row r spans
    z0 + [r, r + 1] dz (row 0 the northernmost: z increases southwards, as a raster's rows)."""
    x0: float
    z0: float
    dx: float
    dz: float
    ncols: int
    nrows: int
    georef: object            # the GridGeoref the map is written in
    source: str               # where the grid comes from (for the attributes)

    @property
    def x(self) -> np.ndarray:
        return self.x0 + (np.arange(self.ncols) + 0.5) * self.dx

    @property
    def z(self) -> np.ndarray:
        return self.z0 + (np.arange(self.nrows) + 0.5) * self.dz

    def window(self, lo, hi, margin_cells: int = 0) -> tuple[int, int, int, int]:
        """(r0, r1, c0, c1): the rows and columns of the cells meeting world x in
        [lo[0], hi[0]], z in [lo[1], hi[1]], with margin_cells more around, clipped."""
        c0 = max(0, math.floor((lo[0] - self.x0) / self.dx) - margin_cells)
        c1 = min(self.ncols, math.ceil((hi[0] - self.x0) / self.dx) + margin_cells)
        r0 = max(0, math.floor((lo[1] - self.z0) / self.dz) - margin_cells)
        r1 = min(self.nrows, math.ceil((hi[1] - self.z0) / self.dz) + margin_cells)
        return r0, max(r0, r1), c0, max(c0, c1)


def raster_grid(georef) -> MapGrid:
    """The grid of a raster terrain, in world coordinates."""
    return MapGrid(x0=float(georef.west - georef.origin[0]), z0=float(georef.origin[2] - georef.north),
                   dx=float(georef.dx), dz=float(georef.dy), ncols=int(georef.ncols), nrows=int(georef.nrows),
                   georef=georef, source="the grid of the raster terrain")


def regular_grid(lo, hi, cell: float, max_cells: int) -> MapGrid:
    """A grid of square cells aligned on multiples of `cell` covering world x in [lo[0], hi[0]]
    and z in [lo[1], hi[1]], written with a GridGeoref of origin (0, 0, 0) (easting = x,
    northing = -z, elevation = y): the world frame's own map coordinates."""
    from ..terrain.surface import GridGeoref
    from .maps import GridError
    i0, i1 = math.floor(lo[0] / cell), math.ceil(hi[0] / cell)
    k0, k1 = math.floor(lo[1] / cell), math.ceil(hi[1] / cell)
    nx, nz = max(1, i1 - i0), max(1, k1 - k0)
    if nx * nz > max_cells:
        raise GridError(f"the terrain map would need {nx} x {nz} cells of {cell:g} m, more than {max_cells}; "
                        f"raise analysis.cell")
    x0, z0 = i0 * cell, k0 * cell
    georef = GridGeoref(nrows=int(nz), ncols=int(nx), west=float(x0), north=float(-z0), dx=float(cell),
                        dy=float(cell), nodata=-9999.0, origin=(0.0, 0.0, 0.0), fmt="tif")
    return MapGrid(x0=float(x0), z0=float(z0), dx=float(cell), dz=float(cell), ncols=int(nx), nrows=int(nz),
                   georef=georef, source=f"a regular grid of analysis.cell = {cell:g} m (world x, z)")


def sample_tops(geo: BodyGeometry, V: np.ndarray, N: np.ndarray, x0: float, z0: float, dx: float, dz: float,
                ncols: int, nrows: int) -> tuple[np.ndarray, np.ndarray]:
    """(top, bottom) (nrows, ncols) of the posed bodies' columns at the points
    (x0 + (c + 1/2) dx, z0 + (r + 1/2) dz) (-inf / +inf where no body): one call of the
    column kernel when dx == dz, one per row otherwise."""
    if geo.n == 0 or ncols == 0 or nrows == 0:
        return np.full((nrows, ncols), -np.inf), np.full((nrows, ncols), np.inf)
    if dx == dz:
        r = rasterize(geo, V, N, x0, z0, dx, ncols, nrows)
        return r["top"].T.copy(), r["bottom"].T.copy()
    top = np.full((nrows, ncols), -np.inf)
    bot = np.full((nrows, ncols), np.inf)
    lo, hi = swept_bounds(geo, V)
    band = 16                                  # rows sharing one selection of the bodies
    for r0 in range(0, nrows, band):
        r1 = min(nrows, r0 + band)
        za, zb = z0 + (r0 + 0.5) * dz, z0 + (r1 - 0.5) * dz
        sel = np.flatnonzero((lo[:, 2] <= zb) & (hi[:, 2] >= za))
        if sel.size == 0:
            continue
        g, gv, gn = subset_geometry(geo, sel, V, N)
        for row in range(r0, r1):
            z = z0 + (row + 0.5) * dz
            # the column kernel with a spacing dx along x and one line at z (its cell z -+ dx/2)
            r = rasterize(g, gv, gn, x0, z - 0.5 * dx, dx, ncols, 1)
            top[row] = r["top"][:, 0]
            bot[row] = r["bottom"][:, 0]
    return top, bot


# ----------------------------------------------------------------------------- the thickness map
@dataclass
class TerrainMap:
    grid: MapGrid
    window: tuple              # (r0, r1, c0, c1) of the computed cells in the grid
    sub: int
    thickness: np.ndarray      # (r1 - r0, c1 - c0) m
    top: np.ndarray
    ground: np.ndarray
    covered: np.ndarray
    H: float
    area: float
    bulk_volume: float
    seconds: float = 0.0
    samples: dict = field(default_factory=dict)

    def full_thickness(self, elevation=None) -> np.ndarray:
        """The thickness on the whole grid (nrows, ncols): the window's values, 0 outside it,
        NaN where a raster terrain's elevation is no-data (and no body lies there)."""
        g = self.grid
        out = np.zeros((g.nrows, g.ncols))
        if elevation is not None and np.shape(elevation) == (g.nrows, g.ncols):
            out[~np.isfinite(np.asarray(elevation, float))] = np.nan
        r0, r1, c0, c1 = self.window
        out[r0:r1, c0:c1] = self.thickness
        return out


def world_frame():
    """The world frame as an analysis frame (y up, x and z as they are)."""
    from .frame import make_frame
    return make_frame((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))


def map_window(grid: MapGrid, lo, hi) -> tuple[int, int, int, int]:
    """The cells of grid meeting world x in [lo[0], hi[0]], z in [lo[1], hi[1]], with a margin
    of WINDOW_MARGIN of that extent (at least 2 cells) around: (r0, r1, c0, c1)."""
    ext = np.asarray(hi, float) - np.asarray(lo, float)
    margin = max(2, int(math.ceil(WINDOW_MARGIN * max(ext[0] / grid.dx, ext[1] / grid.dz))))
    return grid.window(lo, hi, margin)


def thickness_map(grid: MapGrid, bodies: BodyGeometry, pos, quat, surface: BodyGeometry, SV, SN, sub: int,
                  window, ground_model: "TerrainGround | None" = None, keep_samples: bool = False) -> TerrainMap:
    """The thickness map of the posed `bodies` (world positions, quaternions) above the
    supporting surface (the other supports: a BodyGeometry posed in the world frame; and the
    terrains' ground, a TerrainGround in the world frame) on the cells window = (r0, r1, c0, c1)
    of `grid`; see the module docstring."""
    import time as _time
    t0 = _time.perf_counter()
    world = world_frame()
    r0, r1, c0, c1 = window
    nr, nc = r1 - r0, c1 - c0
    hx, hz = grid.dx / sub, grid.dz / sub
    x0, z0 = grid.x0 + c0 * grid.dx, grid.z0 + r0 * grid.dz
    V, N = posed(bodies, pos, quat, world) if bodies.n else (np.zeros((0, 3)), np.zeros((0, 3)))
    top, bot = sample_tops(bodies, V, N, x0, z0, hx, hz, nc * sub, nr * sub)
    ground, _ = sample_tops(surface, SV, SN, x0, z0, hx, hz, nc * sub, nr * sub)
    if ground_model is not None:
        ground = np.maximum(ground, ground_model.grid(x0, z0, hx, hz, nc * sub, nr * sub).T)
    has = np.isfinite(top)
    has_ground = np.isfinite(ground)
    base = np.where(has_ground, ground, bot)
    thick = np.where(has, np.clip(top - np.where(has, base, 0.0), 0.0, None), 0.0)

    def cells(a, how):
        b = a.reshape(nr, sub, nc, sub)
        if how == "mean":
            return b.mean(axis=(1, 3))
        if how == "max":
            return b.max(axis=(1, 3))
        with np.errstate(invalid="ignore"):
            s = np.nansum(b, axis=(1, 3))
            n = np.sum(np.isfinite(b), axis=(1, 3))
            return np.where(n > 0, s / np.maximum(n, 1), np.nan)

    cell_thick = cells(thick, "mean")
    covered = cells(has.astype(float), "mean")
    any_ground = cells(has_ground.astype(float), "max") > 0
    cell_thick = np.where((covered > 0) | any_ground, cell_thick, np.nan)
    cell_top = cells(np.where(has, top, -np.inf), "max")
    cell_top = np.where(np.isfinite(cell_top), cell_top, np.nan)
    cell_ground = cells(np.where(has_ground, ground, np.nan), "nanmean")
    area = float(covered.sum() * grid.dx * grid.dz)
    volume = float(np.nansum(cell_thick) * grid.dx * grid.dz)
    samples = {}
    if keep_samples:
        samples = {"x": x0 + (np.arange(nc * sub) + 0.5) * hx, "z": z0 + (np.arange(nr * sub) + 0.5) * hz,
                   "top": np.where(has, top, np.nan), "ground": np.where(has_ground, ground, np.nan),
                   "thickness": thick}
    return TerrainMap(grid=grid, window=(r0, r1, c0, c1), sub=int(sub), thickness=cell_thick, top=cell_top,
                      ground=cell_ground, covered=covered, H=float(thick.max()) if thick.size else 0.0,
                      area=area, bulk_volume=volume, seconds=_time.perf_counter() - t0, samples=samples)


# ----------------------------------------------------------------------------- metrics along the flow
def _horizontal(v) -> np.ndarray:
    v = np.asarray(v, float)
    return np.array([v[0], 0.0, v[2]])


def flow_direction(cm, cm0, explicit: bool) -> tuple[np.ndarray, str]:
    """(d, where it came from): the horizontal unit flow direction in the analysis frame."""
    if explicit:
        return np.array([1.0, 0.0, 0.0]), "analysis.downstream"
    if cm0 is None or not np.all(np.isfinite(cm0)) or not np.all(np.isfinite(cm)):
        return np.array([1.0, 0.0, 0.0]), "frame x (no release: analysis.downstream or its default)"
    d = _horizontal(np.asarray(cm, float) - np.asarray(cm0, float))
    n = float(np.linalg.norm(d))
    scale = max(1.0, float(np.abs(cm).max()), float(np.abs(cm0).max()))
    if n <= 1e-12 * scale:
        return np.array([1.0, 0.0, 0.0]), "frame x (the centre of mass did not travel horizontally)"
    return d / n, "horizontal travel of the deposit's centre of mass from the release"


def _extents(V, r, d, e, apex) -> dict:
    """Extremes along d and e (from the apex) and the farthest point horizontally from the
    apex of the swept shapes (vertices V, radius r per vertex)."""
    s = V[:, 0] * d[0] + V[:, 2] * d[2]
    c = V[:, 0] * e[0] + V[:, 2] * e[2]
    sa = apex[0] * d[0] + apex[2] * d[2]
    ca = apex[0] * e[0] + apex[2] * e[2]
    hx, hz = V[:, 0] - apex[0], V[:, 2] - apex[2]
    dist = np.hypot(hx, hz)
    k = int(np.argmax(dist + r))
    far = V[k].copy()
    if dist[k] > 0:
        far[0] += r[k] * hx[k] / dist[k]
        far[2] += r[k] * hz[k] / dist[k]
    return {"rear": float((s - r).min() - sa), "front": float((s + r).max() - sa),
            "z_min": float((c - r).min() - ca), "z_max": float((c + r).max() - ca),
            "R": float(dist[k] + r[k]), "far": far, "far_vertex": k}


def flow_metrics(V_dep, r_dep, owner_dep, V_all, r_all, cm, cm0, apex, explicit_direction: bool,
                 ground) -> dict:
    """The metrics of docs/analysis.md, "Terrain", in the analysis frame.

    V_dep (n, 3), r_dep (n,), owner_dep (n,): the deposit's bodies' core vertices, the radius
    and body of each; V_all, r_all: the same for every body left in; cm, cm0: the deposit's
    centre of mass now and at the release (None: not reached); apex: the top of the source
    (3,), or None; ground(x, z) -> elevation of the supporting surface (NaN where none)."""
    d, src = flow_direction(cm, cm0, explicit_direction)
    e = np.array([-d[2], 0.0, d[0]])
    out = {"flow_direction_frame": d, "flow_direction_from": src}
    m = {}
    if cm0 is not None and np.all(np.isfinite(cm0)):
        travel = float(np.hypot(cm[0] - cm0[0], cm[2] - cm0[2]))
        drop = float(cm0[1] - cm[1])
        m.update(cm_travel=travel, cm_drop=drop, phi_CM=math.degrees(math.atan2(drop, travel)),
                 z_cm_initial=float(cm0[2]))
    if apex is None:
        a = np.full(3, np.nan)
        m.update(L=math.nan, W=math.nan)
    else:
        a = np.asarray(apex, float)
    if V_dep.shape[0]:
        ref = a if np.all(np.isfinite(a)) else np.zeros(3)
        x = _extents(V_dep, r_dep, d, e, ref)
        m.update(L=x["front"] - x["rear"], W=x["z_max"] - x["z_min"])
        if np.all(np.isfinite(a)):
            far = x["far"]
            y_far = float(ground(far[0], far[2]))
            if not math.isfinite(y_far):       # no ground there: the lowest point of that body
                b = owner_dep[x["far_vertex"]]
                sel = owner_dep == b
                y_far = float((V_dep[sel, 1] - r_dep[sel]).min())
            m.update(x_rear=x["rear"], x_front=x["front"], z_min=x["z_min"], z_max=x["z_max"], R=x["R"],
                     x_far=float(far[0]), y_far=float(far[1]), z_far=float(far[2]), y_front=y_far,
                     source_drop=float(a[1] - y_far),
                     phi_app=math.degrees(math.atan2(a[1] - y_far, x["R"])),
                     x_release=float(a[0]), y_release=float(a[1]), z_release=float(a[2]))
    if V_all.shape[0]:
        ref = a if np.all(np.isfinite(a)) else np.zeros(3)
        x = _extents(V_all, r_all, d, e, ref)
        m.update(L_extreme=x["front"] - x["rear"], W_extreme=x["z_max"] - x["z_min"])
        if np.all(np.isfinite(a)):
            m.update(x_rear_extreme=x["rear"], z_min_extreme=x["z_min"], z_max_extreme=x["z_max"],
                     R_extreme=x["R"])
    out["metrics"] = m
    return out


def source_apex(geo: BodyGeometry, V0: np.ndarray) -> np.ndarray:
    """The top of the source: the highest point of the bodies' swept shapes at the release
    (V0: their posed core vertices, frame), i.e. the highest vertex raised by its body's
    radius."""
    owner = np.repeat(np.arange(geo.n), np.diff(geo.vert_start))
    r = geo.radius[owner]
    k = int(np.argmax(V0[:, 1] + r))
    return V0[k] + np.array([0.0, r[k], 0.0])


def world_to_map(points_world, georef) -> tuple[np.ndarray, np.ndarray]:
    """(easting, northing) of world points."""
    p = np.atleast_2d(np.asarray(points_world, float))
    return p[:, 0] + georef.origin[0], -p[:, 2] + georef.origin[2]


# ----------------------------------------------------------------------------- the driver
@dataclass
class TerrainContext:
    """What the deposit analysis needs of the terrains of a run (analyse.terrain_context)."""
    terrains: list                    # TerrainSurface of the supporting surface, in support order
    explicit_direction: bool          # [analysis] downstream given: the flow direction is frame x
    names: list = field(default_factory=list)

    @property
    def raster(self):
        """The first grid terrain with a georeference (its grid is the map's), or None."""
        for t in self.terrains:
            if t.kind == "grid" and t.georef is not None:
                return t
        return None


def terrain_bounds(grid, settings, frame, release_pos, idx) -> tuple:
    """The plan bounds (frame xmin, zmin, xmax, zmax) the deposit analysis needs the ground
    over: its grid, and upstream to the release (the surface along the axis z = 0 from the
    release point and the initial centre of mass, for the longitudinal figure)."""
    up = [grid.x0]
    if settings.release_point is not None:
        up.append(float(settings.release_point[0]))
    if release_pos is not None:
        up.append(float(frame.to_frame(np.asarray(release_pos, float)[idx])[:, 0].min()))
    return (min(up) - 2 * grid.cell, min(grid.z0, -grid.cell), grid.x0 + grid.nx * grid.cell,
            max(grid.z0 + grid.nz * grid.cell, grid.cell))


def _owners(geo: BodyGeometry) -> np.ndarray:
    return np.repeat(np.arange(geo.n), np.diff(geo.vert_start))


def _to_world(frame, p) -> np.ndarray:
    return frame.origin + np.asarray(p, float) @ frame.axes


def terrain_deposit(ctx: TerrainContext, settings, geo, pos, quat, idx, dep, sub, V, dsub, dV, frame_surface,
                    frame_ground: TerrainGround, surface, release_pos, release_quat, m: dict) -> dict:
    """The terrain part of deposit_metrics: replaces the metrics of TERRAIN_LONG_NAMES in m by
    their terrain definitions and returns {"metrics": the TERRAIN_METRICS, "map": TerrainMap,
    "flow_direction_world", "flow_direction_from", "names", "elevation" (of the raster whose
    grid the map is on, or None), "grid_source"}.

    idx: the bodies left in (sub: their geometry, V: posed in the frame); dep: the deposit's
    among them (dsub, dV); frame_surface: the other supports of the supporting surface, posed
    in the frame, and frame_ground the terrains' ground in the frame; surface: (geometry,
    positions, orientations) of the other supports."""
    from .geometry import column_at
    from .maps import MAX_CELLS
    frame = settings.frame
    pos = np.asarray(pos, float)
    for k in TERRAIN_LONG_NAMES:
        m[k] = math.nan
    mass = dsub.mass
    M = float(mass.sum())
    cm = np.array([m["X_CM"], m["Y_CM"], m["Z_CM"]])
    bodies_dep = idx[dep]
    cm0 = V0 = None
    if release_pos is not None:
        P0 = frame.to_frame(np.asarray(release_pos, float)[bodies_dep])
        cm0 = (mass[:, None] * P0).sum(axis=0) / M
        m["x_cm_initial"], m["y_cm_initial"] = float(cm0[0]), float(cm0[1])
        if release_quat is not None:
            V0, _ = posed(dsub, np.asarray(release_pos, float)[bodies_dep],
                          np.asarray(release_quat, float)[bodies_dep], frame)
    if settings.release_point is not None:
        apex, apex_from = np.asarray(settings.release_point, float), settings.release_point_source
    elif V0 is not None:
        apex, apex_from = source_apex(dsub, V0), "the highest point of the deposit's bodies at the release"
    else:
        apex, apex_from = None, "none (the release is not reached)"
    sgeo, SV, SN = frame_surface

    def ground(x, z):
        _, top = column_at(sgeo, SV, SN, float(x), float(z)) if sgeo.n else (0.0, -np.inf)
        g = frame_ground.at(x, z)[0]
        top = max(top, g) if np.isfinite(g) else top
        return top if np.isfinite(top) else math.nan

    od = _owners(dsub)
    sub_r = sub.radius[_owners(sub)]
    fm = flow_metrics(dV, dsub.radius[od], od, V, sub_r, cm, cm0, apex, ctx.explicit_direction, ground)
    tm = {k: math.nan for k in TERRAIN_METRICS}
    for k, v in fm["metrics"].items():
        if k in TERRAIN_LONG_NAMES:
            m[k] = v
        elif k in TERRAIN_METRICS:
            tm[k] = v
    d_world = fm["flow_direction_frame"] @ frame.axes
    tm["flow_x"], tm["flow_y"], tm["flow_z"] = (float(x) for x in d_world)
    tm["flow_azimuth"] = math.degrees(math.atan2(d_world[0], -d_world[2])) % 360.0
    # ---- the map, in the world frame
    world = world_frame()
    Vw, _ = posed(sub, pos[idx], np.asarray(quat, float)[idx], world)
    lo, hi = swept_bounds(sub, Vw)
    lo, hi = lo[:, [0, 2]].min(axis=0), hi[:, [0, 2]].max(axis=0)
    if release_pos is not None and release_quat is not None:
        V0w, _ = posed(geo, np.asarray(release_pos, float), np.asarray(release_quat, float), world)
        lo0, hi0 = swept_bounds(geo, V0w)
        lo = np.minimum(lo, lo0[:, [0, 2]].min(axis=0))
        hi = np.maximum(hi, hi0[:, [0, 2]].max(axis=0))
    raster = ctx.raster
    if raster is not None:
        grid = raster_grid(raster.georef)
        window = map_window(grid, lo, hi)
        elevation = raster.elevation
    else:
        ext = hi - lo
        pad = max(2 * settings.cell, WINDOW_MARGIN * float(ext.max()))
        grid = regular_grid(lo - pad, hi + pad, settings.cell, MAX_CELLS)
        window = (0, grid.nrows, 0, grid.ncols)
        elevation = None
    r0, r1, c0, c1 = window
    wb = (grid.x0 + c0 * grid.dx, grid.z0 + r0 * grid.dz, grid.x0 + c1 * grid.dx, grid.z0 + r1 * grid.dz)
    sg, sp, sq = surface
    SVw, SNw = posed(sg, sp, sq, world) if sg.n else (np.zeros((0, 3)), np.zeros((0, 3)))
    tmap = thickness_map(grid, dsub, pos[bodies_dep], np.asarray(quat, float)[bodies_dep], sg, SVw, SNw,
                         settings.subsamples, window, ground_model=TerrainGround(ctx.terrains, world, wb))
    tm["map_H"], tm["map_area"], tm["map_bulk_volume"] = tmap.H, tmap.area, tmap.bulk_volume
    gref = grid.georef
    # the points of the figures in map coordinates; the far point at the ground under it
    pts = {"release": apex, "far": (None if not math.isfinite(tm["x_far"])
                                    else np.array([tm["x_far"], m["y_front"], tm["z_far"]])),
           "cm": cm, "cm_initial": cm0}
    for key, p in pts.items():
        if p is not None and np.all(np.isfinite(p)):
            pw = _to_world(frame, p)
            e, n = world_to_map(pw, gref)
            tm[f"{key}_easting"], tm[f"{key}_northing"] = float(e[0]), float(n[0])
            tm[f"{key}_elevation"] = float(pw[1] + gref.origin[1])
    return {"metrics": tm, "map": tmap, "flow_direction_world": d_world,
            "flow_direction_from": fm["flow_direction_from"], "apex_from": apex_from,
            "names": list(ctx.names), "elevation": elevation, "grid_source": grid.source}


# ----------------------------------------------------------------------------- rasters
def write_thickness_rasters(tmap: TerrainMap, base, formats=("tif", "asc"), elevation=None,
                            nodata: float = -9999.0) -> list:
    """Write the thickness map on its whole grid in the grid's georeference, one file per
    format: <base>.tif (GeoTIFF) and/or <base>.asc (ESRI ASCII grid); each written to a
    temporary name in the same directory and moved into place.  Returns the paths."""
    import os
    from pathlib import Path
    from ..terrain.raster_io import write_raster as write
    values = tmap.full_thickness(elevation)
    base = Path(base)
    written = []
    for fmt in formats:
        path = base.with_name(base.name + "." + fmt)
        tmp = base.with_name(base.name + ".tmp." + fmt)
        try:
            write(tmp, values, tmap.grid.georef, nodata=nodata)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        written.append(path)
    return written

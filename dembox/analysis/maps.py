"""Maps on an x-z grid: areal mass density, thickness, the deposit's cells and outlines.

Grid: square cells of side `cell` whose edges lie on multiples of `cell` from the
frame's origin (so that the maps of different runs and snapshots line up), each
sampled by `subsamples` x `subsamples` vertical columns at the centres of its
sub-squares (dembox.analysis.geometry.rasterize).

Per cell (docs/analysis.md):

* areal mass density (kg/m2) = mean over the samples of sum(density x column length);
* thickness (m) = mean over the samples of (highest point of material - supporting
  surface), the surface being the top of the chosen supports' columns (without a
  surface under a sample: the lowest point of material there); so that
  sum(thickness) x cell area is the deposit's bulk volume;
* top (m) = the highest point of material; surface (m) = mean surface elevation.

The deposit: cells holding material where the areal mass density, averaged over
a square window of side `density_window` centred on the cell, is at least
`edge_density` ("dense" cells), grouped into clusters (8-connected after closing
gaps of up to `join_distance`); the clusters holding at least
`min_cluster_fraction` of the mass of all dense cells (and always the heaviest
one) form the deposit, the others are outliers.  When no cell is dense (a few
scattered bodies, no avalanche), every cell holding material counts as dense.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .geometry import rasterize

#: flags of the cells (the NetCDF variable `cell_class`)
EMPTY, SPARSE, DEPOSIT, OUTLIER = 0, 1, 2, 3
CELL_CLASSES = {EMPTY: "empty", SPARSE: "below_edge_density", DEPOSIT: "deposit", OUTLIER: "outlier_cluster"}
MAX_CELLS = 1_000_000


class GridError(ValueError):
    """A grid that would be too large (the message says which setting to change)."""


@dataclass(frozen=True)
class Grid:
    x0: float           # m, lower edge of the first cell along x
    z0: float           # m, lower edge of the first cell along z
    cell: float         # m
    nx: int
    nz: int
    sub: int            # samples per cell side

    @property
    def h(self) -> float:
        return self.cell / self.sub

    @property
    def x(self) -> np.ndarray:
        return self.x0 + (np.arange(self.nx) + 0.5) * self.cell

    @property
    def z(self) -> np.ndarray:
        return self.z0 + (np.arange(self.nz) + 0.5) * self.cell

    @property
    def area(self) -> float:
        return self.cell * self.cell

    def cell_index(self, x, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(i, k, inside) of the cells holding the points (x, z)."""
        i = np.floor((np.asarray(x, float) - self.x0) / self.cell).astype(np.int64)
        k = np.floor((np.asarray(z, float) - self.z0) / self.cell).astype(np.int64)
        inside = (i >= 0) & (i < self.nx) & (k >= 0) & (k < self.nz)
        return np.clip(i, 0, self.nx - 1), np.clip(k, 0, self.nz - 1), inside


def grid_around(lo, hi, cell: float, sub: int, margin: int = 1) -> Grid:
    """The grid of cells aligned on multiples of `cell` covering x in [lo[0], hi[0]] and
    z in [lo[1], hi[1]], with `margin` empty cells around."""
    i0 = math.floor(lo[0] / cell) - margin
    i1 = math.ceil(hi[0] / cell) + margin
    k0 = math.floor(lo[1] / cell) - margin
    k1 = math.ceil(hi[1] / cell) + margin
    nx, nz = max(1, i1 - i0), max(1, k1 - k0)
    if nx * nz > MAX_CELLS:
        raise GridError(f"the bodies spread over {hi[0] - lo[0]:.3g} m x {hi[1] - lo[1]:.3g} m: "
                        f"{nx} x {nz} cells of {cell:g} m is more than {MAX_CELLS}; raise analysis.cell")
    return Grid(x0=i0 * cell, z0=k0 * cell, cell=float(cell), nx=int(nx), nz=int(nz), sub=int(sub))


def _cells(grid: Grid, a: np.ndarray, how: str) -> np.ndarray:
    b = a.reshape(grid.nx, grid.sub, grid.nz, grid.sub)
    if how == "mean":
        return b.mean(axis=(1, 3))
    if how == "max":
        return b.max(axis=(1, 3))
    if how == "nanmean":
        with np.errstate(invalid="ignore"):
            s = np.nansum(b, axis=(1, 3))
            n = np.sum(np.isfinite(b), axis=(1, 3))
            return np.where(n > 0, s / np.maximum(n, 1), np.nan)
    raise ValueError(how)


def fields(grid: Grid, bodies, vertices, normals, surface=None, surface_vertices=None,
           surface_normals=None, ground=None) -> dict:
    """Sample and cell fields of the posed bodies on `grid` (see the module docstring).

    ground: the ground of terrain surfaces (dembox.analysis.terrain.TerrainGround), part of
    the supporting surface with the supports `surface`: the higher of the two counts.

    Returns cell arrays (nx, nz): ``areal_density`` (kg/m2), ``thickness`` (m, mean),
    ``thickness_max`` (m, largest sample), ``top`` (m, NaN where no material),
    ``surface`` (m, NaN where no surface), ``covered`` (fraction of samples with material);
    and the sample arrays under ``samples``."""
    h = grid.h
    nsx, nsz = grid.nx * grid.sub, grid.nz * grid.sub
    b = rasterize(bodies, vertices, normals, grid.x0, grid.z0, h, nsx, nsz)
    if surface is not None and surface.n:
        s = rasterize(surface, surface_vertices, surface_normals, grid.x0, grid.z0, h, nsx, nsz)["top"]
    else:
        s = np.full((nsx, nsz), -np.inf)
    if ground is not None:
        s = np.maximum(s, ground.grid(grid.x0, grid.z0, h, h, nsx, nsz))
    top = b["top"]
    has = np.isfinite(top)
    base = np.where(np.isfinite(s), s, b["bottom"])
    thick = np.where(has, np.clip(top - np.where(has, base, 0.0), 0.0, None), 0.0)
    surf = np.where(np.isfinite(s), s, np.nan)
    top_nan = np.where(has, top, np.nan)
    with np.errstate(invalid="ignore"):
        cell_top = _cells(grid, np.where(has, top, -np.inf), "max")
    return {
        "areal_density": _cells(grid, b["areal_mass"], "mean"),
        "thickness": _cells(grid, thick, "mean"),
        "thickness_max": _cells(grid, thick, "max"),
        "top": np.where(np.isfinite(cell_top), cell_top, np.nan),
        "surface": _cells(grid, surf, "nanmean"),
        "covered": _cells(grid, has.astype(float), "mean"),
        "samples": {"top": top_nan, "surface": surf, "thickness": thick, "areal_mass": b["areal_mass"],
                    "top_body": b["top_body"]},
    }


def _disk(radius_cells: float) -> np.ndarray:
    r = int(math.ceil(radius_cells))
    i, k = np.mgrid[-r:r + 1, -r:r + 1]
    return (i * i + k * k) <= radius_cells * radius_cells + 1e-9


def window_cells(window: float, cell: float) -> int:
    """round(window / cell) cells, made odd by adding one when even (at least 1)."""
    n = max(1, int(round(window / cell)))
    return n if n % 2 else n + 1


def classify(grid: Grid, density: np.ndarray, edge_density: float, join_distance: float,
             min_cluster_fraction: float, window: float = 0.0) -> dict:
    """The deposit's cells (see the module docstring).

    Returns ``cell_class`` (nx, nz) int8 (EMPTY, SPARSE, DEPOSIT, OUTLIER), ``smoothed``
    (kg/m2, the areal density averaged over the window), ``labels`` (cluster number of each
    dense cell, 0 elsewhere), ``cluster_mass`` (kg, per cluster 1..n), ``kept`` (the
    deposit's cluster numbers) and ``deposit`` (bool mask)."""
    w = window_cells(window, grid.cell) if window > 0 else 1
    smoothed = ndimage.uniform_filter(density, size=w, mode="constant", cval=0.0) if w > 1 else density
    dense = (smoothed >= edge_density) & (density > 0)
    fallback = not dense.any()
    if fallback:                 # a few scattered bodies: every covered cell (docs/analysis.md)
        dense = density > 0
    radius = 0.5 * join_distance / grid.cell
    joined = ndimage.binary_dilation(dense, structure=_disk(radius)) if radius >= 0.5 else dense
    lab, n = ndimage.label(joined, structure=np.ones((3, 3), bool))
    labels = np.where(dense, lab, 0)
    masses = np.asarray(ndimage.sum(density * grid.area, labels, index=np.arange(1, n + 1)), float) \
        if n else np.zeros(0)
    kept = []
    if n and masses.sum() > 0:
        kept = [int(c) + 1 for c in np.flatnonzero(masses >= min_cluster_fraction * masses.sum())]
        heaviest = int(np.argmax(masses)) + 1
        if heaviest not in kept:
            kept.append(heaviest)
    deposit = np.isin(labels, kept) & dense
    cls = np.full(density.shape, EMPTY, np.int8)
    cls[density > 0] = SPARSE
    cls[dense] = OUTLIER
    cls[deposit] = DEPOSIT
    return {"cell_class": cls, "smoothed": smoothed, "labels": labels, "cluster_mass": masses,
            "kept": sorted(kept), "deposit": deposit, "fallback": fallback}


def outlines(grid: Grid, deposit: np.ndarray, f: dict, z_axis: float = 0.0) -> dict:
    """Plan and longitudinal outlines along x (arrays over the grid's x):

    ``z_min``, ``z_max`` (m): the lateral extent of the deposit's cells (outer faces);
    ``top_max`` (m): the highest point of the deposit over z (elevation view);
    ``top_axis`` (m): the deposit's top along the cells at z = z_axis;
    ``surface_axis`` (m): the supporting surface along z = z_axis."""
    nx = grid.nx
    z_min = np.full(nx, np.nan)
    z_max = np.full(nx, np.nan)
    for i in range(nx):
        ks = np.flatnonzero(deposit[i])
        if ks.size:
            z_min[i] = grid.z0 + ks[0] * grid.cell
            z_max[i] = grid.z0 + (ks[-1] + 1) * grid.cell
    top = np.where(deposit, f["top"], np.nan)
    best = np.max(np.where(deposit & np.isfinite(top), top, -np.inf), axis=1) if nx else np.zeros(0)
    top_max = np.where(np.isfinite(best), best, np.nan)
    _, k_axis, inside = grid.cell_index(0.0, z_axis)
    if inside:
        top_axis = top[:, int(k_axis)]
        surface_axis = f["surface"][:, int(k_axis)]
    else:
        top_axis = np.full(nx, np.nan)
        surface_axis = np.full(nx, np.nan)
    return {"z_min": z_min, "z_max": z_max, "top_max": top_max, "top_axis": top_axis,
            "surface_axis": surface_axis}

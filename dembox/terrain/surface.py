"""The record every terrain reader returns and every user of a terrain reads.

A terrain support ([[supports]] type = "mesh" or "grid", docs/terrain.md) is a fixed
triangulated surface.  The readers (dembox.terrain.mesh_io, dembox.terrain.raster_io)
turn a file into a TerrainSurface in the world frame of the scenario (y up, metres);
the model makes one fixed body of it (dembox.model), the run file stores it
(dembox.store), the analysis maps deposits onto it (dembox.analysis.terrain).

No numba here: parsing a scenario never compiles anything.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class GridGeoref:
    """Where a raster lies on the map, to write results back in its own georeference.

    Map coordinates: easting E (m), northing N (m), elevation Z (m).  World frame:
    x = E - origin[0], y = Z - origin[1], z = -(N - origin[2]).

    The raster's values are samples at the centres of its cells: sample (row, col)
    lies at E = west + (col + 0.5) * dx, N = north - (row + 0.5) * dy (row 0 is the
    northernmost row, as stored in both ESRI ASCII grids and GeoTIFF)."""
    nrows: int
    ncols: int
    west: float               # m, easting of the west edge of column 0
    north: float              # m, northing of the north edge of row 0
    dx: float                 # m, cell size along the easting (> 0)
    dy: float                 # m, cell size along the northing (> 0)
    nodata: float | None      # the file's no-data value (None: none declared)
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)   # map point (E, Z, N) at the world origin
    fmt: str = "asc"          # "asc" | "tif": the format of the file read
    geotiff_tags: dict = field(default_factory=dict)   # GeoTIFF geokey tags to copy on writing
    #                                                    (tag code -> value), empty for .asc
    prj: str | None = None    # the .prj (WKT) beside an .asc input, written beside an .asc output

    def cell_centres(self):
        """(E (ncols,), N (nrows,)): the map coordinates of the sample points."""
        e = self.west + (np.arange(self.ncols) + 0.5) * self.dx
        n = self.north - (np.arange(self.nrows) + 0.5) * self.dy
        return e, n

    def world_xz(self):
        """(x (ncols,), z (nrows,)): the world coordinates of the sample points."""
        e, n = self.cell_centres()
        return e - self.origin[0], -(n - self.origin[2])


@dataclass(frozen=True, eq=False)
class TerrainSurface:
    """A triangulated ground surface in the world frame.

    vertices:  (nv, 3) float64, m, world frame (scale and placement applied)
    triangles: (nt, 3) int64, vertex indices; wound counter-clockwise seen from the
               side the blocks touch, so (b - a) x (c - a) points to it (for a raster:
               up, +y); every triangle of non-zero area
    material:  (nt,) int64, index into `materials` of each triangle's material
    materials: the material names (materials[0] is the support's `material` key)
    elevation: for a raster, (nrows, ncols) float64 sample elevations (m, map frame,
               NaN for no-data); None for a mesh
    """
    name: str
    kind: str                     # "mesh" | "grid"
    vertices: np.ndarray
    triangles: np.ndarray
    material: np.ndarray
    materials: tuple[str, ...]
    radius: float                 # m, the sweeping radius of every triangle
    source: str                   # the file read (path as resolved)
    sha256: str                   # of the bytes of the file(s) read (and the material raster)
    georef: GridGeoref | None = None
    elevation: np.ndarray | None = None
    holes: int = 0                # no-data cells of a raster (no support there)

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def normals(self) -> np.ndarray:
        """(nt, 3) unit normals, pointing to the side the blocks touch."""
        v = self.vertices
        t = self.triangles
        n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        return n / np.linalg.norm(n, axis=1)[:, None]

    def areas(self) -> np.ndarray:
        """(nt,) m2."""
        v = self.vertices
        t = self.triangles
        return 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)

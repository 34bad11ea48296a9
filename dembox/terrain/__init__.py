"""Real ground: triangulated surfaces from meshes and elevation rasters (docs/scenario.md,
"Terrain supports").

load_terrain(kind, path, ...) -> TerrainSurface: the one entry point; it picks the reader
module of the format family by `kind` ("mesh" | "grid") and the file's suffix (BACKENDS):
dembox.terrain.mesh_io (OBJ, STL, PLY), dembox.terrain.raster_io (ESRI ASCII grid, GeoTIFF).

read_raster(path) -> (values, georef) and write_raster(path, values, georef, nodata=-9999.0)
read and write results on a raster's grid (.asc or .tif by suffix).

Nothing here imports numba or dembox.scenario; trimesh, tifffile and scipy are imported when
a file of theirs is read.
"""
from __future__ import annotations

import importlib
import os
from pathlib import Path

from .errors import TerrainError
from .raster_io import read_raster, write_raster
from .surface import GridGeoref, TerrainSurface

#: kind -> (module, reader function, suffixes it reads)
BACKENDS = {
    "mesh": ("dembox.terrain.mesh_io", "read_mesh", (".obj", ".stl", ".ply")),
    "grid": ("dembox.terrain.raster_io", "read_grid", (".asc", ".tif", ".tiff")),
}
#: what each reader accepts besides the path (dembox.scenario passes these)
OPTIONS = {
    "mesh": ("name", "material", "radius", "materials", "scale", "orientation", "position"),
    "grid": ("name", "material", "radius", "materials", "origin", "material_file"),
}


def supported_suffixes(kind: str) -> tuple[str, ...]:
    return BACKENDS[kind][2]


def load_terrain(kind: str, path, **options) -> TerrainSurface:
    """The TerrainSurface of a terrain file, in the world frame.

    kind "mesh": options name, material, radius, materials ({group: material}), scale,
    orientation (unit quaternion [w, x, y, z]), position (dembox.terrain.mesh_io.read_mesh).
    kind "grid": options name, material, radius, materials ({code: material}), origin (map
    point (E, Z, N) at the world origin), material_file (dembox.terrain.raster_io.read_grid).
    A TerrainError on any problem, with the support key it is about (e.key)."""
    if kind not in BACKENDS:
        raise ValueError(f"unknown terrain kind {kind!r} (one of {', '.join(BACKENDS)})")
    p = os.fspath(path)
    suffix = Path(p).suffix.lower()
    module, func, suffixes = BACKENDS[kind]
    if suffix not in suffixes:
        other = [k for k, b in BACKENDS.items() if suffix in b[2]]
        hint = f'; a {suffix} file is read by type = "{other[0]}"' if other else ""
        fmt = "a mesh file" if kind == "mesh" else "a raster file"
        raise TerrainError(f"{fmt} ending in " + ", ".join(suffixes) + hint,
                           f"{p} (suffix '{Path(p).suffix}')", "file")
    unknown = set(options) - set(OPTIONS[kind])
    if unknown:
        raise TypeError(f"load_terrain({kind!r}): unknown options {sorted(unknown)}")
    reader = getattr(importlib.import_module(module), func)
    return reader(p, **options)


__all__ = ["BACKENDS", "GridGeoref", "TerrainError", "TerrainSurface", "load_terrain", "read_raster",
           "supported_suffixes", "write_raster"]

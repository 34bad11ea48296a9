"""Real ground: triangulated surfaces from meshes and elevation rasters (docs/scenario.md,
"Terrain supports").

read_raster(path) -> (values, georef) and write_raster(path, values, georef, nodata=-9999.0)
read and write results on a raster's grid (ESRI ASCII grid or GeoTIFF, by suffix).
"""
from .errors import TerrainError
from .raster_io import read_raster, write_raster
from .surface import GridGeoref, TerrainSurface

__all__ = ["GridGeoref", "TerrainError", "TerrainSurface", "read_raster", "write_raster"]

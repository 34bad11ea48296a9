"""Real ground: triangulated surfaces from meshes and elevation rasters (docs/terrain.md)."""
from .surface import GridGeoref, TerrainSurface

__all__ = ["GridGeoref", "TerrainSurface"]

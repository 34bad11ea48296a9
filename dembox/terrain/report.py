"""The lines `dembox check` prints for the terrain supports of a scenario."""
from __future__ import annotations

import numpy as np


def _g(x: float) -> str:
    return f"{x:.6g}"


def surface_report(spec, surface) -> list[str]:
    """Lines about one loaded terrain support (spec: its SupportSpec)."""
    v = surface.vertices
    area = surface.areas()
    total = float(area.sum())
    lo, hi = v.min(axis=0), v.max(axis=0)
    lines = [f"terrain supports[{spec.index}] '{spec.name}': {spec.type} {spec.file} -> {surface.n_triangles} "
             f"triangles, {v.shape[0]} vertices, area {total:.6g} m2, r = {surface.radius:g} m",
             "  bounding box (world): " + ", ".join(f"{a} [{_g(lo[k])}, {_g(hi[k])}]"
                                                   for k, a in enumerate("xyz")) + " m"]
    share = np.bincount(surface.material, weights=area, minlength=len(surface.materials))
    parts = [f"{m} {100.0 * share[k] / total:.1f} %" for k, m in enumerate(surface.materials)]
    lines.append("  materials (share of the area): " + ", ".join(parts))
    g = surface.georef
    if g is not None:
        o = g.origin
        cell = _g(g.dx) if g.dx == g.dy else f"{_g(g.dx)} x {_g(g.dy)}"
        lines.append(f"  grid: {g.nrows} x {g.ncols} cells (nrows x ncols), cell {cell} m, north-west corner "
                     f"E {_map(g.west)}, N {_map(g.north)} ({g.fmt}); world origin at E {_map(o[0])}, "
                     f"Z {_map(o[1])}, N {_map(o[2])}")
        if surface.holes:
            lines.append("  warning: " + hole_summary(surface.elevation))
        else:
            lines.append("  no-data cells: none")
    return lines


def hole_summary(elevation: np.ndarray) -> str:
    """'N no-data cells (holes: no support there), rows a-b, cols c-d'."""
    bad = ~np.isfinite(elevation)
    n = int(np.count_nonzero(bad))
    rows = np.flatnonzero(bad.any(axis=1))
    cols = np.flatnonzero(bad.any(axis=0))
    return (f"{n} no-data cell{'s' if n != 1 else ''} (holes: no support there) within rows "
            f"{rows[0]}-{rows[-1]}, cols {cols[0]}-{cols[-1]}")


def terrain_report(scenario) -> list[str]:
    """Lines for every terrain support of `scenario` whose surface is loaded; for those of a
    scenario parsed with load_files=False, one line saying the file was not read."""
    out: list[str] = []
    for s in scenario.supports:
        if not getattr(s, "is_terrain", False):
            continue
        if s.surface is None:
            out.append(f"terrain supports[{s.index}] '{s.name}': {s.type} {s.file} (not read)")
        else:
            out += surface_report(s, s.surface)
    return out


def _map(x: float) -> str:
    """A map coordinate in m, to the millimetre (easting and northing have 6 or 7 digits)."""
    return f"{x:.3f}".rstrip("0").rstrip(".")

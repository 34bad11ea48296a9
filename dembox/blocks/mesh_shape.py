"""Blocks from scanned or modelled geometry: meshes (OBJ, STL, PLY) and point clouds (CSV,
XYZ / TXT, PLY).

mesh_block(path, radius, scale=1.0, max_vertices=None) -> Block     (source "mesh")
points_block(path, radius, scale=1.0, max_vertices=None) -> Block   (source "points")

Only the vertices make the block: the core is polytope.erode(hull of the vertices, radius),
the convex hull's face planes moved inward by the radius, so that core (+) ball(radius) has
the hull's flat faces, in place, and its size, with edges and corners rounded off (a box
mesh of outer size a x b x c gives exactly dembox.shapes.box_shape(size=(a, b, c), radius)).
Open meshes are fine.  A closed (watertight, consistently wound) mesh also gives its enclosed
volume: when its hull has more than 10 % more volume, the block carries a warning (a strongly
non-convex rock: dembox uses its hull).  max_vertices: simplification of the core
(dembox.blocks.simplify), with the swept-volume error in the notes.

Formats.  OBJ, STL (ASCII or binary) and PLY (ASCII or binary) through the terrain's reader of
these formats (dembox.terrain.mesh_io.read_raw_mesh: trimesh.exchange for STL and PLY); the
faces serve the enclosed volume only.  Point clouds: .csv (comma or whitespace separated, an optional
header line; with a header naming x, y and z those columns, else the first three), .xyz and
.txt (whitespace or comma separated, the first three columns; extra ones such as colours or
normals are ignored; '#' comment lines skipped), .ply (its vertices; faces, if any, ignored).

Errors (BlockError naming the file and the place): a missing or unreadable file, an unknown
suffix, a file that cannot be parsed (line), no vertices, a NaN / inf coordinate (vertex
index and line), fewer than 4 non-coplanar points; key "scale", "radius" (not > 0, or not
below the hull's inradius), "max_vertices" (not an integer >= 4).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .block import (NONCONVEX_WARNING, Block, BlockError, bad_vertex, check_max_vertices, check_radius,
                    check_scale, core_from_points, make_block, read_file)

MESH_SUFFIXES = (".obj", ".stl", ".ply")
POINT_SUFFIXES = (".csv", ".xyz", ".txt", ".ply")


# --------------------------------------------------------------------------- entries
def mesh_block(path, radius, scale=1.0, max_vertices=None) -> Block:
    """The block of a mesh file (OBJ, STL, PLY): see the module docstring."""
    r = check_radius(radius, f"{path}: radius = ")
    s = check_scale(scale, f"{path}: scale = ")
    m = check_max_vertices(max_vertices, f"{path}: max_vertices = ")
    suffix = Path(str(path)).suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise BlockError("a mesh file ending in " + ", ".join(MESH_SUFFIXES),
                         f"{path} (suffix '{Path(str(path)).suffix}')")
    p, data, sha = read_file(path)
    V, tris, where = _read_mesh(data, p)
    del data
    if len(V) == 0:
        raise BlockError("a mesh with vertices", f"{p}: no vertices")
    bad_vertex(V, p, where)
    V = V * s
    notes = [f"{p}: mesh of {len(V)} vertices, {len(tris)} triangles" + (f", scaled by {s:g}" if s != 1.0 else "")]
    mesh_volume = _closed_volume(V, tris)
    C, Vh, nh, err, more = core_from_points(V, r, m, p)
    warnings = []
    if mesh_volume is None:
        notes.append("open (or not consistently wound) mesh: only its vertices are used")
    else:
        notes.append(f"closed mesh: enclosed volume {mesh_volume:.6g} m3")
        excess = (Vh - mesh_volume) / mesh_volume
        if excess > NONCONVEX_WARNING:
            warnings.append(f"{p}: strongly non-convex: its hull has {100 * excess:.0f} % more volume than the "
                            f"mesh; dembox uses the hull")
    return make_block(C, None, r, "mesh", p, sha, Vh, mesh_volume, nh, err, notes + more, warnings)


def points_block(path, radius, scale=1.0, max_vertices=None) -> Block:
    """The block of a point cloud (.csv, .xyz, .txt, .ply): see the module docstring."""
    r = check_radius(radius, f"{path}: radius = ")
    s = check_scale(scale, f"{path}: scale = ")
    m = check_max_vertices(max_vertices, f"{path}: max_vertices = ")
    suffix = Path(str(path)).suffix.lower()
    if suffix not in POINT_SUFFIXES:
        raise BlockError("a point-cloud file ending in " + ", ".join(POINT_SUFFIXES),
                         f"{path} (suffix '{Path(str(path)).suffix}')")
    p, data, sha = read_file(path)
    if suffix == ".ply":
        V, _, where = _read_mesh(data, p)
    else:
        V, where = _read_table(data, p)
    del data
    if len(V) == 0:
        raise BlockError("a point cloud with points", f"{p}: no points")
    bad_vertex(V, p, where)
    V = V * s
    notes = [f"{p}: {len(V)} points" + (f", scaled by {s:g}" if s != 1.0 else "")]
    C, Vh, nh, err, more = core_from_points(V, r, m, p)
    return make_block(C, None, r, "points", p, sha, Vh, None, nh, err, notes + more, [])


# --------------------------------------------------------------------------- enclosed volume
def _closed_volume(V: np.ndarray, tris: np.ndarray) -> float | None:
    """Enclosed volume of a watertight, consistently wound triangle mesh, else None."""
    if len(tris) < 4:
        return None
    import trimesh

    try:
        tm = trimesh.Trimesh(vertices=V, faces=tris, process=True)   # merges repeated vertices
    except Exception:                                              # pragma: no cover - bad input
        return None
    if not (tm.is_watertight and tm.is_winding_consistent):
        return None
    vol = abs(float(tm.volume))
    return vol if vol > 0.0 else None


def _read_mesh(data: bytes, p: str):
    """(vertices, triangles, where of a vertex) of a mesh file's bytes: the terrain's reader
    of these formats (dembox.terrain.mesh_io.read_raw_mesh), its errors as BlockErrors."""
    from ..terrain.errors import TerrainError
    from ..terrain.mesh_io import read_raw_mesh

    try:
        raw = read_raw_mesh(data, p)
    except TerrainError as e:
        raise BlockError(e.expected, e.found, "file") from None
    return np.asarray(raw.vertices, np.float64), np.asarray(raw.triangles, np.int64), raw.vertex_where


# --------------------------------------------------------------------------- CSV / XYZ / TXT
_NUM = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)"

def _read_table(data: bytes, p: str):
    """(points (n, 3), where) of a text table: x y z in the first three columns (or those a
    header names x, y, z)."""
    text = data.decode("utf-8", errors="replace").replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    rows = []                                   # (line number, text) of the data lines
    for ln, raw in enumerate(lines, start=1):
        s = raw.strip()
        if s and not s.startswith(("#", "//")):
            rows.append((ln, s))
    if not rows:
        return np.zeros((0, 3)), lambda i: f"point {i}"
    split = re.compile(r"[,;\s]+")
    cols = (0, 1, 2)
    first = [t for t in split.split(rows[0][1]) if t]
    if not all(re.fullmatch(_NUM, t, re.I) for t in first[:3]) or len(first) < 3:
        names = [t.strip().strip('"\'').lower() for t in first]
        if all(re.fullmatch(_NUM, t, re.I) for t in first) and len(first) < 3:
            raise BlockError("rows of at least 3 numbers (x y z)", f"{p} line {rows[0][0]}: '{rows[0][1]}'")
        if {"x", "y", "z"} <= set(names):
            cols = (names.index("x"), names.index("y"), names.index("z"))
        rows = rows[1:]                          # a header line
    lnum = [ln for ln, _ in rows]
    where = (lambda i: f"point {i} (line {lnum[i]})")
    if not rows:
        return np.zeros((0, 3)), where
    body = "\n".join(s for _, s in rows)
    need = max(cols) + 1
    try:
        flat = np.array(split.split(body.strip()), dtype=object)
        ntok = np.array([len([t for t in split.split(s) if t]) for _, s in rows])
        if (ntok < need).any():
            k = int(np.flatnonzero(ntok < need)[0])
            raise BlockError(f"rows of at least {need} columns (x y z)", f"{p} line {rows[k][0]}: '{rows[k][1]}'")
        starts = np.concatenate(([0], np.cumsum(ntok)[:-1]))
        pick = flat[starts[:, None] + np.asarray(cols)[None, :]]
        P = pick.astype(np.float64)
    except (ValueError, TypeError):
        for k, (ln, s) in enumerate(rows):
            tok = [t for t in split.split(s) if t]
            try:
                [float(tok[c]) for c in cols]
            except (ValueError, IndexError):
                raise BlockError("numbers x y z in every row", f"{p} line {ln}: '{s}'") from None
        raise                                     # pragma: no cover
    return P.reshape(-1, 3), where

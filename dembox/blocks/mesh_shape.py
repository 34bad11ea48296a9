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

Formats.  STL (ASCII or binary) and PLY (ASCII or binary) through trimesh.exchange (no
processing); OBJ by the reader below ('v x y z' lines, the first three numbers; 'f' lines for
the enclosed volume only).  Point clouds: .csv (comma or whitespace separated, an optional
header line; with a header naming x, y and z those columns, else the first three), .xyz and
.txt (whitespace or comma separated, the first three columns; extra ones such as colours or
normals are ignored; '#' comment lines skipped), .ply (its vertices; faces, if any, ignored).

Errors (BlockError naming the file and the place): a missing or unreadable file, an unknown
suffix, a file that cannot be parsed (line), no vertices, a NaN / inf coordinate (vertex
index and line), fewer than 4 non-coplanar points; key "scale", "radius" (not > 0, or not
below the hull's inradius), "max_vertices" (not an integer >= 4).
"""
from __future__ import annotations

import io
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
    reader = {".obj": _read_obj, ".stl": _read_stl, ".ply": _read_ply_mesh}[suffix]
    V, tris, where = reader(data, p)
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
        V, _, where = _read_ply_mesh(data, p)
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


def _fan(faces) -> np.ndarray:
    """Triangles of polygon loops (fan from the first corner)."""
    if faces is None:
        return np.zeros((0, 3), np.int64)
    if isinstance(faces, np.ndarray) and faces.dtype != object and faces.ndim == 2:
        F = faces.astype(np.int64)
        if F.shape[1] < 3:
            return np.zeros((0, 3), np.int64)
        return np.concatenate([F[:, [0, k, k + 1]] for k in range(1, F.shape[1] - 1)]) if len(F) else \
            np.zeros((0, 3), np.int64)
    out = []
    for f in faces:
        f = np.asarray(f, dtype=np.int64).ravel()
        out.extend((f[0], f[k], f[k + 1]) for k in range(1, len(f) - 1))
    return np.asarray(out, dtype=np.int64).reshape(-1, 3)


# --------------------------------------------------------------------------- OBJ
_NUM = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)"


def _read_obj(data: bytes, p: str):
    text = data.decode("utf-8", errors="replace").replace("\r\n", "\n").replace("\r", "\n")
    verts: list[tuple[float, float, float]] = []
    vline: list[int] = []
    polys: list[list[int]] = []
    for ln, raw in enumerate(text.split("\n"), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 1)
        head, rest = parts[0], (parts[1] if len(parts) > 1 else "")
        if head == "v":
            tok = rest.split()
            try:
                xyz = tuple(float(t) for t in tok[:3])
            except ValueError:
                xyz = ()
            if len(xyz) != 3 or not all(re.fullmatch(_NUM, t, re.I) for t in tok[:3]):
                raise BlockError("'v x y z' vertex lines (numbers)", f"{p} line {ln}: '{raw.strip()}'")
            verts.append(xyz)
            vline.append(ln)
        elif head == "f":
            idx = []
            for t in rest.split():
                try:
                    i = int(t.split("/")[0])
                except ValueError:
                    raise BlockError("'f i j k ...' face lines (integer vertex indices)",
                                     f"{p} line {ln}: '{raw.strip()}'") from None
                idx.append(i - 1 if i > 0 else len(verts) + i)
            if len(idx) >= 3:
                polys.append(idx)
    V = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    tris = _fan(polys)
    if len(tris) and (tris.min() < 0 or tris.max() >= len(V)):
        tris = np.zeros((0, 3), np.int64)          # bad indices: no enclosed volume (vertices still used)
    return V, tris, lambda i: f"vertex {i} (line {vline[i]})"


# --------------------------------------------------------------------------- STL
def _read_stl(data: bytes, p: str):
    from trimesh.exchange import stl

    binary = False
    if len(data) >= 84:
        n = int.from_bytes(data[80:84], "little")
        binary = 84 + 50 * n == len(data)
    if not binary and data.lstrip()[:5].lower() != b"solid":
        raise BlockError("a readable STL file (ASCII, starting with 'solid', or binary: 84 + 50 x n bytes for "
                         "the n facets its header counts)", f"{p}: {len(data)} bytes")
    try:
        d = stl.load_stl(io.BytesIO(data))
    except Exception as e:
        raise BlockError("a readable STL file (ASCII or binary)", f"{p}: {type(e).__name__}: {e}") from None
    V = np.asarray(d.get("vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    F = np.asarray(d.get("faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    if binary:
        return V, F, lambda i: f"facet {i // 3} vertex {i % 3}"
    text = data.decode("utf-8", errors="replace")
    starts = [m.start() for m in re.finditer(r"^\s*vertex\b", text, re.M)]

    def where(i: int) -> str:
        ln = text.count("\n", 0, starts[i]) + 1 if i < len(starts) else 0
        return f"facet {i // 3} vertex {i % 3} (line {ln})"
    return V, F, where


# --------------------------------------------------------------------------- PLY
def _read_ply_mesh(data: bytes, p: str):
    from trimesh.exchange import ply

    try:
        d = ply.load_ply(io.BytesIO(data))
    except Exception as e:
        raise BlockError("a readable PLY file (ASCII or binary)", f"{p}: {type(e).__name__}: {e}") from None
    V = np.asarray(d.get("vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    tris = _fan(d.get("faces"))
    if len(tris) and (tris.min() < 0 or tris.max() >= len(V)):
        tris = np.zeros((0, 3), np.int64)
    end = data.find(b"end_header")
    if end >= 0 and b"format ascii" in data[:end]:
        header_lines = data[:end].count(b"\n") + 1
        # elements before 'vertex' in the header shift its lines
        before = 0
        for m in re.finditer(rb"^element\s+(\S+)\s+(\d+)", data[:end], re.M):
            if m.group(1) == b"vertex":
                break
            before += int(m.group(2))
        return V, tris, lambda i: f"vertex {i} (line {header_lines + before + i + 1})"
    return V, tris, lambda i: f"vertex {i}"


# --------------------------------------------------------------------------- CSV / XYZ / TXT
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

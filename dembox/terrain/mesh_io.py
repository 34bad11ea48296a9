"""Triangulated surfaces: Wavefront OBJ, STL (ASCII and binary), PLY (ASCII and binary).

read_mesh(path, ...) -> TerrainSurface (a [[supports]] type = "mesh")

Readers.  STL and PLY are parsed by trimesh's exchange functions (trimesh.exchange.stl /
.ply, no processing: nothing merged, reordered or repaired by trimesh); OBJ by the reader
below (vectorized, like trimesh's own), because the material mapping needs each face's
groups and the error messages need lines.  Polygons (OBJ, PLY) are cut into a fan from
their first vertex, in file order.  The faces keep the file's order (a polygon's triangles
in a row).

Vertices.  Vertices at exactly the same position are merged (STL repeats every vertex of
every facet; OBJ and PLY exports split vertices along texture seams), the first occurrence
giving the order; vertices no face uses are dropped.

Groups.  An OBJ face belongs to the last `usemtl` name, the names of the last `g` line and
the last `o` name before it; `materials = { name = material }` gives a face the material of
its usemtl name if mapped, else of its first mapped `g` name, else of its `o` name, else the
support's `material`.  STL and PLY files have no groups: every face takes `material`.

Placement: scale (file units -> m), then the rotation (a unit quaternion, body -> world),
then position.

Checks, in order (each one a TerrainError naming the file and the place in it): a readable
file of the format; no NaN / inf coordinate (vertex, line); OBJ indices in range (face,
line); no degenerate triangle (zero area, or less than 1e-12 of the mean area: face);
manifold (no edge shared by 3 faces or more: edge, faces); consistent winding (two faces
that share an edge run it in opposite directions: face).

Orientation.  The blocks touch the side (b - a) x (c - a) points to.  Each connected piece
of the mesh (faces joined through shared edges) is turned over as a whole when it is wound
the wrong way: a closed piece (no boundary edge) must be wound outward (signed volume > 0),
an open piece must face up (its area-weighted mean normal has y >= 0).

No numba; no Python loop per face or vertex except to find the place of an error.
"""
from __future__ import annotations

import hashlib
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import TerrainError, is_float as _is_float, read_bytes
from .surface import TerrainSurface

SUFFIXES = (".obj", ".stl", ".ply")
#: a triangle whose area is below this fraction of the mean area is degenerate
DEGENERATE_RELATIVE_AREA = 1e-12


@dataclass
class RawMesh:
    """What a format reader hands to read_mesh (file frame, before any check)."""
    vertices: np.ndarray                  # (nv, 3) float64, as in the file
    triangles: np.ndarray                 # (nt, 3) int64, indices into vertices
    face: np.ndarray                      # (nt,) int64, index of the file's face each comes from
    chunk: np.ndarray                     # (nt,) int64, index into chunk_names
    chunk_names: list = field(default_factory=lambda: [()])   # per chunk: names in mapping precedence
    vertex_where: Callable[[int], str] = lambda i: f"vertex {i}"
    face_where: Callable[[int], str] = lambda f: f"face {f}"
    no_face: str = "no face"              # how the format says it has none (a surface needs one)


# --------------------------------------------------------------------------- entry
def read_mesh(path, *, name: str, material: str, radius: float, materials=None, scale: float = 1.0,
              orientation=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 0.0)) -> TerrainSurface:
    """The surface of a mesh file, placed in the world (see the module docstring).

    materials:   {group name: material name} (OBJ groups; None or {} for none)
    scale:       file units -> m (> 0)
    orientation: unit quaternion [w, x, y, z], mesh frame -> world
    position:    m, added last
    """
    p = os.fspath(path)
    suffix = Path(p).suffix.lower()
    if suffix not in SUFFIXES:
        raise TerrainError("a mesh file ending in " + ", ".join(SUFFIXES), f"{p} (suffix '{Path(p).suffix}')")
    data = read_bytes(p)
    sha = hashlib.sha256(data).hexdigest()
    raw = read_raw_mesh(data, p)
    del data
    return _surface(raw, p, sha, name=name, material=material, radius=radius, materials=materials or {},
                    scale=scale, orientation=orientation, position=position)


def read_raw_mesh(data: bytes, p: str) -> RawMesh:
    """The vertices and triangles of the bytes of mesh file `p` (OBJ, STL or PLY by its
    suffix), as in the file, with where each came from; TerrainError for a file that cannot
    be parsed.  The one reader of these formats: dembox.blocks reads its meshes with it too."""
    readers = {".obj": _read_obj, ".stl": _read_stl, ".ply": _read_ply}
    return readers[Path(p).suffix.lower()](data, p)


def _surface(raw: RawMesh, p: str, sha: str, *, name, material, radius, materials, scale, orientation,
             position) -> TerrainSurface:
    v = np.asarray(raw.vertices, dtype=np.float64)
    t = np.asarray(raw.triangles, dtype=np.int64)
    if t.shape[0] == 0:
        raise TerrainError("a mesh with at least one face", f"{p}: {raw.no_face} ({v.shape[0]} vertices)")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise TerrainError("finite vertex coordinates", f"{p} {raw.vertex_where(i)}: "
                           f"[{', '.join(repr(float(c)) for c in v[i])}]")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise TerrainError("a positive scale", repr(scale), "scale")

    # merge vertices at the same position, drop the unused ones (order of first occurrence)
    v, t, first_raw = _merge(v, t)

    # placement
    from dembox.shapes import quat_to_matrix

    R = quat_to_matrix(np.asarray(orientation, dtype=np.float64))
    w = (v * float(scale)) @ R.T + np.asarray(position, dtype=np.float64)

    def vwhere(i: int) -> str:
        return raw.vertex_where(int(first_raw[i]))

    def fwhere(k: int) -> str:
        f = int(raw.face[k])
        s = raw.face_where(f)
        return s if f == k else f"{s}, triangle {k}"

    # degenerate triangles
    cr = np.cross(w[t[:, 1]] - w[t[:, 0]], w[t[:, 2]] - w[t[:, 0]])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    mean = float(area.mean())
    small = ~(area > DEGENERATE_RELATIVE_AREA * mean) | (area == 0.0)
    if small.any():
        k = int(np.flatnonzero(small)[0])
        raise TerrainError(f"triangles of non-zero area (at least {DEGENERATE_RELATIVE_AREA:g} of the mean)",
                           f"{p} {fwhere(k)}: a degenerate triangle, area {area[k]:.3g} m2 (mean {mean:.3g} m2)")

    t = _orient(w, t, cr, p, fwhere, vwhere)

    # materials
    names = [material]
    for m in materials.values():
        if m not in names:
            names.append(m)
    chunk_mat = np.zeros(len(raw.chunk_names), dtype=np.int64)
    if materials:
        used_chunks = set(int(c) for c in np.unique(raw.chunk))
        seen_names: list[str] = []
        for c in sorted(used_chunks):
            for nm in raw.chunk_names[c]:
                if nm not in seen_names:
                    seen_names.append(nm)
        for k in materials:
            if k not in seen_names:
                import difflib

                close = difflib.get_close_matches(k, seen_names, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                listed = ", ".join(f"'{n}'" for n in seen_names) or "none (STL and PLY files have no groups)"
                raise TerrainError(f"the name of a group of faces in the mesh: {listed}{hint}",
                                   f"'{k}': no face of {p} in it", f"materials.{_quote(k)}")
        for c in used_chunks:
            for nm in raw.chunk_names[c]:
                if nm in materials:
                    chunk_mat[c] = names.index(materials[nm])
                    break
    mat = chunk_mat[np.asarray(raw.chunk, dtype=np.int64)]
    return TerrainSurface(name=name, kind="mesh", vertices=w, triangles=t, material=mat,
                          materials=tuple(names), radius=float(radius), source=p, sha256=sha)


def _quote(k: str) -> str:
    import json

    return k if re.match(r"^[A-Za-z0-9_-]+$", k) else json.dumps(k)


def _merge(v: np.ndarray, t: np.ndarray):
    """(vertices, triangles, first raw index of each vertex): exact duplicates merged, unused
    vertices dropped, in the order of their first occurrence."""
    nv = v.shape[0]
    if t.size and (t.min() < 0 or t.max() >= nv):
        raise ValueError("triangle indices out of range")           # readers check this first
    vv = v + 0.0                                                     # -0.0 -> 0.0
    order = np.lexsort((vv[:, 2], vv[:, 1], vv[:, 0]))
    s = vv[order]
    new = np.ones(nv, dtype=bool)
    if nv > 1:
        new[1:] = np.any(s[1:] != s[:-1], axis=1)
    group = np.cumsum(new) - 1                                       # group of each sorted vertex
    ng = int(group[-1]) + 1 if nv else 0
    rep = np.full(ng, nv, dtype=np.int64)
    np.minimum.at(rep, group, order)                                 # first raw index of each group
    group_of = np.empty(nv, dtype=np.int64)
    group_of[order] = group
    tg = group_of[t]
    used = np.zeros(ng, dtype=bool)
    used[tg.ravel()] = True
    keep = np.flatnonzero(used)
    keep = keep[np.argsort(rep[keep], kind="stable")]                # order of first occurrence
    new_index = np.full(ng, -1, dtype=np.int64)
    new_index[keep] = np.arange(keep.size, dtype=np.int64)
    first_raw = rep[keep]
    return v[first_raw].copy(), new_index[tg], first_raw


def _orient(w, t, cr, p, fwhere, vwhere):
    """Check manifoldness and winding, turn over the pieces wound the wrong way."""
    nt = t.shape[0]
    nv = w.shape[0]
    a = t.ravel()
    b = t[:, [1, 2, 0]].ravel()
    face = np.repeat(np.arange(nt, dtype=np.int64), 3)
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    key = lo * np.int64(nv) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.ones(ks.size, dtype=bool)
    start[1:] = ks[1:] != ks[:-1]
    run = np.cumsum(start) - 1
    counts = np.bincount(run)
    cnt = counts[run]                                    # per sorted directed edge: faces on its edge
    if (counts >= 3).any():
        # the non-manifold edge met first in face order
        fs = face[order]
        bad_runs = np.flatnonzero(counts >= 3)
        first_face = np.full(counts.size, nt, dtype=np.int64)
        np.minimum.at(first_face, run, fs)
        r = int(bad_runs[np.argmin(first_face[bad_runs])])
        members = np.sort(fs[run == r])
        u, vtx = int(lo[order][run == r][0]), int(hi[order][run == r][0])
        shown = ", ".join(fwhere(int(f)) for f in members[:4]) + (" ..." if members.size > 4 else "")
        raise TerrainError("a manifold surface (every edge shared by at most 2 faces)",
                           f"{p}: the edge between {vwhere(u)} and {vwhere(vtx)} is shared by "
                           f"{members.size} faces: {shown}")
    # winding: the two faces of a shared edge run it in opposite directions
    sgn = np.where(a < b, 1, -1)[order]
    pair = cnt == 2
    if pair.any():
        firsts = np.flatnonzero(start & pair)            # first of each pair in sorted order
        same = sgn[firsts] == sgn[firsts + 1]
        fa = face[order][firsts]
        fb = face[order][firsts + 1]
        if same.any():
            f1 = np.minimum(fa[same], fb[same])
            f2 = np.maximum(fa[same], fb[same])
            j = int(np.argmin(f2 * np.int64(nt) + f1))
            e = firsts[np.flatnonzero(same)[j]]
            u, vtx = int(lo[order][e]), int(hi[order][e])
            raise TerrainError("consistently wound faces (two faces sharing an edge run it in opposite "
                               "directions)",
                               f"{p} {fwhere(int(f2[j]))}: wound against its neighbour {fwhere(int(f1[j]))} "
                               f"(both run the edge between {vwhere(u)} and {vwhere(vtx)} the same way)")
    else:
        fa = fb = np.zeros(0, dtype=np.int64)
    # pieces: faces joined through shared edges
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(fa.size, dtype=np.int8), (fa, fb)), shape=(nt, nt))
    ncomp, comp = connected_components(g, directed=False)
    boundary = np.zeros(ncomp, dtype=bool)
    bfaces = face[order][cnt == 1]
    boundary[comp[bfaces]] = True
    w0 = w - w.mean(axis=0)                              # signed volumes about the centroid
    va, vb, vc = w0[t[:, 0]], w0[t[:, 1]], w0[t[:, 2]]
    vol = np.bincount(comp, weights=np.einsum("ij,ij->i", va, np.cross(vb, vc)) / 6.0, minlength=ncomp)
    up = np.bincount(comp, weights=cr[:, 1], minlength=ncomp)
    flip = np.where(boundary, up < 0.0, vol < 0.0)
    if flip.any():
        t = t.copy()
        fl = flip[comp]
        t[fl] = t[fl][:, [0, 2, 1]]
    return t


# --------------------------------------------------------------------------- OBJ
_DIRECTIVE = re.compile(r"^[ \t]*(g|o|usemtl)(?:[ \t]+([^\n]*?))?[ \t]*$", re.M)
_V = re.compile(r"^[ \t]*v[ \t]+([^\n]*)$", re.M)
_F = re.compile(r"^[ \t]*f[ \t]+([^\n]*)$", re.M)
_SLASH = re.compile(r"/[^\s]*")


def _line_finder(text: str, pattern: re.Pattern) -> Callable[[int], int]:
    """k -> line number (1-based) of the k-th match of `pattern` (slow: error messages only)."""
    def find(k: int) -> int:
        for i, m in enumerate(pattern.finditer(text)):
            if i == k:
                return text.count("\n", 0, m.start()) + 1
        return 0
    return find


def _read_obj(data: bytes, p: str) -> RawMesh:
    text = data.decode("utf-8", errors="replace").replace("\r\n", "\n").replace("\r", "\n")
    text = re.sub(r"#[^\n]*", "", text)                 # comments (keeps the lines)
    vline = _line_finder(text, _V)
    fline = _line_finder(text, _F)

    # chunks of constant (usemtl, g, o) between directive lines
    bounds = [0]
    states = []
    usemtl, groups, obj = None, (), None
    state0 = (usemtl, groups, obj)
    for m in _DIRECTIVE.finditer(text):
        bounds.append(m.start())
        states.append(None)
        what, arg = m.group(1), (m.group(2) or "").strip()
        if what == "usemtl":
            usemtl = arg or None
        elif what == "g":
            groups = tuple(arg.split())
        else:
            obj = arg or None
        states[-1] = (usemtl, groups, obj)
    bounds.append(len(text))
    states = [state0] + states
    chunk_names = []
    for u, gs, o in states:
        names = ([u] if u else []) + [g for g in gs] + ([o] if o else [])
        chunk_names.append(tuple(dict.fromkeys(names)))

    vlines: list[str] = []
    flines: list[str] = []
    fcount: list[int] = []
    for c in range(len(states)):
        piece = text[bounds[c]:bounds[c + 1]]
        vlines += _V.findall(piece)
        fl = _F.findall(piece)
        flines += fl
        fcount.append(len(fl))

    # vertices: 'v x y z [w | r g b]', the first three numbers
    nv = len(vlines)
    joined = "\n".join(vlines)
    lens = _tokens_per_line(joined, nv)
    if (lens < 3).any():
        k = int(np.flatnonzero(lens < 3)[0])
        raise TerrainError("'v x y z' vertex lines", f"{p} line {vline(k)}: 'v {vlines[k].strip()}'")
    flat = _numbers(joined, np.float64, int(lens.sum()))
    if flat is None:
        k = next(i for i, ln in enumerate(vlines) if not all(_is_float(x) for x in ln.split()))
        raise TerrainError("numbers in 'v x y z' vertex lines", f"{p} line {vline(k)}: 'v {vlines[k].strip()}'")
    if (lens == 3).all():
        verts = flat.reshape(nv, 3)
    else:
        first = np.concatenate(([0], np.cumsum(lens)[:-1]))
        verts = flat[first[:, None] + np.arange(3)]
    del joined, flat, vlines

    # faces: 'f i j k ...', each index possibly i/t/n
    nf = len(flines)
    if nf == 0:                                         # vertices only (a block needs no more)
        return RawMesh(vertices=verts, triangles=np.zeros((0, 3), np.int64), face=np.zeros(0, np.int64),
                       chunk=np.zeros(0, np.int64), vertex_where=lambda i: f"vertex {i} (line {vline(i)})",
                       no_face="no 'f' line")
    joined = _SLASH.sub("", "\n".join(flines))
    lens = _tokens_per_line(joined, nf)
    if (lens < 3).any():
        k = int(np.flatnonzero(lens < 3)[0])
        raise TerrainError("faces of at least 3 vertices", f"{p} line {fline(k)}: 'f {flines[k].strip()}'")
    idx = _numbers(joined, np.int64, int(lens.sum()))
    if idx is None:
        k = next(i for i, ln in enumerate(joined.split("\n")) if not all(_is_int(x) for x in ln.split()))
        raise TerrainError("integer vertex indices in 'f' lines",
                           f"{p} line {fline(k)}: 'f {flines[k].strip()}'")
    del joined
    face_of = np.repeat(np.arange(nf, dtype=np.int64), lens)
    rel = idx < 0
    if rel.any():                                       # -1: the last vertex defined before the line
        before = _vertices_before_faces(text, nf)
        idx = np.where(rel, before[face_of] + idx, idx - 1)
    else:
        idx = idx - 1
    bad = (idx < 0) | (idx >= nv)
    if bad.any():
        k = int(face_of[np.flatnonzero(bad)[0]])
        raise TerrainError(f"vertex indices from 1 to {nv} (or -1 to -{nv})",
                           f"{p} face {k} (line {fline(k)}): 'f {flines[k].strip()}'")
    # fans
    ntri = lens - 2
    start = np.concatenate(([0], np.cumsum(lens)[:-1]))
    tri_face = np.repeat(np.arange(nf, dtype=np.int64), ntri)
    tstart = np.concatenate(([0], np.cumsum(ntri)[:-1]))
    kk = np.arange(tri_face.size, dtype=np.int64) - tstart[tri_face]
    first = start[tri_face]
    tri = np.stack([idx[first], idx[first + kk + 1], idx[first + kk + 2]], axis=1)
    chunk = np.repeat(np.repeat(np.arange(len(states), dtype=np.int64), fcount), ntri)

    return RawMesh(vertices=verts, triangles=tri, face=tri_face, chunk=chunk, chunk_names=chunk_names,
                   vertex_where=lambda i: f"vertex {i} (line {vline(i)})",
                   face_where=lambda f: f"face {f} (line {fline(f)})")


def _tokens_per_line(joined: str, nlines: int) -> np.ndarray:
    """(nlines,) number of whitespace-separated tokens on each line of `joined`."""
    if nlines == 0:
        return np.zeros(0, dtype=np.int64)
    b = np.frombuffer(joined.encode("utf-8", errors="replace"), dtype=np.uint8)
    ws = (b == 32) | ((b >= 9) & (b <= 13))
    start = ~ws
    start[1:] &= ws[:-1]
    line = np.searchsorted(np.flatnonzero(b == 10), np.flatnonzero(start), side="right")
    return np.bincount(line, minlength=nlines).astype(np.int64)


def _numbers(joined: str, dtype, count: int):
    """The whitespace-separated numbers of `joined` (C parser), or None if some token is not
    one (then the caller finds which, slowly)."""
    import warnings

    if count == 0:
        return np.zeros(0, dtype=dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            out = np.fromstring(joined, dtype=dtype, sep=" ")
        except (DeprecationWarning, ValueError):
            return None
    return out if out.size == count else None


def _vertices_before_faces(text: str, nf: int) -> np.ndarray:
    """Per face line, the number of 'v' lines before it (for relative indices; a scan)."""
    out = np.zeros(nf, dtype=np.int64)
    nv = k = 0
    for ln in text.split("\n"):
        s = ln.lstrip(" \t")
        if s.startswith(("v ", "v\t")):
            nv += 1
        elif s.startswith(("f ", "f\t")):
            out[k] = nv
            k += 1
    return out


def _is_int(s: str) -> bool:
    try:
        int(s)
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------- STL
def _read_stl(data: bytes, p: str) -> RawMesh:
    import io

    from trimesh.exchange import stl

    if not data.lstrip()[:5].lower() == b"solid":         # binary: 80 bytes, count, 50 per facet
        n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
        if n < 0 or len(data) != 84 + 50 * n:
            raise TerrainError("a readable STL file (ASCII, starting with 'solid', or binary: 84 + 50 x n "
                               "bytes for the n facets its header counts)",
                               f"{p}: {len(data)} bytes" + (f", header count {n}" if n >= 0 else ""))
    try:
        d = stl.load_stl(io.BytesIO(data))
    except Exception as e:
        raise TerrainError("a readable STL file (ASCII or binary)", f"{p}: {type(e).__name__}: {e}") from None
    verts = np.asarray(d.get("vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(d.get("faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    nt = faces.shape[0]
    ascii_stl = _stl_is_ascii(data, nt)
    if ascii_stl:
        text = data.decode("utf-8", errors="replace")
        vpat = re.compile(r"^\s*vertex\b", re.M)
        fpat = re.compile(r"^\s*facet\b", re.M)
        vline = _line_finder(text, vpat)
        fline = _line_finder(text, fpat)

        def vwhere(i: int) -> str:
            return f"facet {i // 3} vertex {i % 3} (line {vline(i)})"

        def fwhere(f: int) -> str:
            return f"facet {f} (line {fline(f)})"
    else:
        def vwhere(i: int) -> str:
            return f"facet {i // 3} vertex {i % 3}"

        def fwhere(f: int) -> str:
            return f"facet {f}"
    return RawMesh(vertices=verts, triangles=faces, face=np.arange(nt, dtype=np.int64),
                   chunk=np.zeros(nt, dtype=np.int64), vertex_where=vwhere, face_where=fwhere)


def _stl_is_ascii(data: bytes, nt: int) -> bool:
    if len(data) >= 84:
        n = int.from_bytes(data[80:84], "little")
        if 84 + 50 * n == len(data):
            return False
    return data.lstrip()[:5].lower() == b"solid"


# --------------------------------------------------------------------------- PLY
def _read_ply(data: bytes, p: str) -> RawMesh:
    import io

    from trimesh.exchange import ply

    try:
        d = ply.load_ply(io.BytesIO(data))
    except Exception as e:
        raise TerrainError("a readable PLY file (ASCII or binary; binary faces all of the same size)",
                           f"{p}: {type(e).__name__}: {e}") from None
    verts = np.asarray(d.get("vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    raw = (d.get("metadata") or {}).get("_ply_raw") or {}
    polys = _ply_faces(raw)
    if polys is None:
        faces = np.asarray(d.get("faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
        face = np.arange(faces.shape[0], dtype=np.int64)
    else:
        faces, face = polys
    nv = verts.shape[0]
    if faces.size and (faces.min() < 0 or faces.max() >= nv):
        k = int(face[np.flatnonzero((faces < 0).any(axis=1) | (faces >= nv).any(axis=1))[0]])
        raise TerrainError(f"vertex indices from 0 to {nv - 1}", f"{p} face {k}")
    header_end = data.find(b"end_header")
    ascii_ply = b"format ascii" in data[:max(header_end, 0)]
    if ascii_ply and header_end >= 0:
        header_lines = data[:header_end].count(b"\n") + 1
        offsets, off = {}, header_lines
        for nm, el in raw.items():
            offsets[nm] = off
            off += int(el.get("length", 0))

        def vwhere(i: int) -> str:
            return f"vertex {i} (line {offsets.get('vertex', header_lines) + i + 1})"

        def fwhere(f: int) -> str:
            return f"face {f} (line {offsets.get('face', header_lines) + f + 1})"
    else:
        def vwhere(i: int) -> str:
            return f"vertex {i}"

        def fwhere(f: int) -> str:
            return f"face {f}"
    return RawMesh(vertices=verts, triangles=faces, face=face, chunk=np.zeros(faces.shape[0], dtype=np.int64),
                   vertex_where=vwhere, face_where=fwhere)


def _ply_faces(raw: dict):
    """(triangles, face of each) from the file's face lists, in file order, polygons fanned;
    None when the raw element is not there in a known layout."""
    try:
        el = raw["face"]
        key = next(k for k in el["properties"] if k in ("vertex_indices", "vertex_index"))
        data = el["data"]
        if isinstance(data, dict):
            lists = data[key]
        else:
            lists = data[key]
            if lists.dtype.names:                       # binary: (count, indices)
                lists = lists[lists.dtype.names[-1]]
        lists = np.asarray(lists)
    except (KeyError, StopIteration, TypeError, ValueError, IndexError):
        return None
    if lists.dtype != object and lists.ndim == 2:
        n, k = lists.shape
        flat = lists.astype(np.int64).ravel()
        lens = np.full(n, k, dtype=np.int64)
    else:
        seq = [np.asarray(x, dtype=np.int64).ravel() for x in lists]
        lens = np.fromiter(map(len, seq), dtype=np.int64, count=len(seq))
        flat = np.concatenate(seq) if seq else np.zeros(0, np.int64)
        n = len(seq)
    if n == 0:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    if (lens < 3).any():
        return None
    ntri = lens - 2
    start = np.concatenate(([0], np.cumsum(lens)[:-1]))
    tri_face = np.repeat(np.arange(n, dtype=np.int64), ntri)
    tstart = np.concatenate(([0], np.cumsum(ntri)[:-1]))
    kk = np.arange(tri_face.size, dtype=np.int64) - tstart[tri_face]
    first = start[tri_face]
    tri = np.stack([flat[first], flat[first + kk + 1], flat[first + kk + 2]], axis=1)
    return tri, tri_face

"""The bodies' surfaces per snapshot for ParaView: VTK XML PolyData (.vtp) and a .pvd series.

Surface of a spheropolyhedron: for a set of directions d (by default the face
normals of the core; with detail "fine" also the bisectors of adjacent face
normals and 42 directions spread over the sphere), the points u + r d of the
swept surface, u the core vertices farthest along d (where the surface's normal
is d); their convex hull, coplanar facets merged into polygons.  Flat faces come
out exact (their normal is in the set), the rounded edges and corners as flat
chamfers, inscribed in the true surface.

Files: <dir>/<stem>_<k>.vtp (k = snapshot number, 5 digits; cell data `body`
(index of the free body), `stage`, and where the run stored them (output.fields)
`speed` (m/s, of its centre of mass), `contact_force` (N, magnitude of the summed
contact force) and `coordination` (bodies and supports touched)),
<dir>/<stem>_supports_<s>.vtp (the supports present during stage s) and
<dir>/<stem>_terrain_<name>.vtp (each terrain surface stored in the run file: its triangles,
cell data `material`) and <dir>/<stem>.pvd listing them with their times (part 0: bodies,
part 1: supports, parts 2, 3, ...: the terrains).
Arrays are base64 "binary" with a UInt64 size header, world coordinates, metres.
"""
from __future__ import annotations

import base64
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from ..shapes import quat_to_matrix
from .geometry import BodyGeometry

_DTYPES = {np.dtype("float32"): "Float32", np.dtype("float64"): "Float64", np.dtype("int32"): "Int32",
           np.dtype("int64"): "Int64", np.dtype("uint8"): "UInt8"}
_NUMPY = {v: k for k, v in _DTYPES.items()}


def _icosphere() -> np.ndarray:
    """42 unit directions: the icosahedron's 12 vertices and its 30 edge midpoints."""
    p = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p], [0, -1, -p],
                  [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float)
    v /= np.linalg.norm(v, axis=1)[:, None]
    d = np.linalg.norm(v[:, None] - v[None], axis=2)
    edge = np.min(d[d > 1e-9])
    mids = [v[i] + v[j] for i in range(12) for j in range(i + 1, 12) if abs(d[i, j] - edge) < 1e-6]
    mids = np.array(mids)
    mids /= np.linalg.norm(mids, axis=1)[:, None]
    return np.vstack([v, mids])


def surface_mesh(vertices: np.ndarray, normals: np.ndarray, edges: np.ndarray, face_offsets, face_vertex,
                 radius: float, detail: str = "coarse") -> tuple[np.ndarray, list]:
    """(points (m, 3), polygons: list of index arrays, counter-clockwise seen from outside) of
    one swept core, in its own frame; coplanar facets merged into one polygon.

    detail "coarse": the directions are the core's face normals (flat faces exact, each
    rounded edge or corner a flat chamfer; a box gives 24 points, 26 polygons); "fine": also
    the bisectors of the faces along each edge and 42 directions over the sphere.  A core
    without faces (a sphere) or an open one (a plate) always takes the 42 directions."""
    V = np.asarray(vertices, float).reshape(-1, 3)
    normals = np.asarray(normals, float).reshape(-1, 3)
    nf = len(face_offsets) - 1
    dirs = [normals]
    if detail == "fine" or nf < 4:
        dirs.append(_icosphere())
    if detail == "fine":
        faces_of_vertex = [set() for _ in range(V.shape[0])]
        for f in range(nf):
            for k in face_vertex[face_offsets[f]:face_offsets[f + 1]]:
                faces_of_vertex[int(k)].add(f)
        bis = []
        for a, b in np.asarray(edges, np.int64).reshape(-1, 2):
            common = sorted(faces_of_vertex[a] & faces_of_vertex[b])
            if len(common) == 2:
                s = normals[common[0]] + normals[common[1]]
                if np.linalg.norm(s) > 1e-9:
                    bis.append(s / np.linalg.norm(s))
        if bis:
            dirs.append(np.array(bis))
    D = np.vstack(dirs)
    proj = D @ V.T                                       # (nd, nv)
    top = proj.max(axis=1, keepdims=True)
    span = max(float(np.ptp(V, axis=0).max()) if V.shape[0] > 1 else 0.0, radius)
    tol = 1e-9 * span
    hit = proj >= top - tol
    pts = np.array([V[j] + radius * D[i] for i, j in zip(*np.nonzero(hit))])
    _, first = np.unique(np.round(pts / tol), axis=0, return_index=True)
    pts = pts[np.sort(first)]
    hull = ConvexHull(pts)
    # merge the facets of each plane into one convex polygon, ordered counter-clockwise
    polys = []
    planes = np.round(hull.equations / np.array([1e-7, 1e-7, 1e-7, 1e-7 * span]))
    _, group = np.unique(planes, axis=0, return_inverse=True)
    for g in np.unique(group):
        idx = np.unique(hull.simplices[group.ravel() == g])
        n = hull.equations[np.flatnonzero(group.ravel() == g)[0], :3]
        c = pts[idx].mean(axis=0)
        u = pts[idx[0]] - c
        u /= np.linalg.norm(u)
        w = np.cross(n, u)
        ang = np.arctan2((pts[idx] - c) @ w, (pts[idx] - c) @ u)
        polys.append(idx[np.argsort(ang)])
    used = np.unique(np.concatenate(polys))
    remap = np.full(pts.shape[0], -1, np.int64)
    remap[used] = np.arange(used.size)
    return pts[used], [remap[p] for p in polys]


def meshes(geo: BodyGeometry, detail: str = "coarse") -> list:
    """One (points, polygons) per body, computed once per distinct core (shared objects)."""
    cache = {}
    out = []
    for b in range(geo.n):
        v = geo.vertices[geo.vert_start[b]:geo.vert_start[b + 1]]
        e = geo.edges[geo.edge_start[b]:geo.edge_start[b + 1]]
        f0, f1 = geo.face_start[b], geo.face_start[b + 1]
        fo = geo.face_offsets[f0:f1 + 1] - geo.face_offsets[f0]
        fv = geo.face_vertex[geo.face_offsets[f0]:geo.face_offsets[f1]]
        n = geo.normals[f0:f1]
        key = (v.tobytes(), e.tobytes(), fo.tobytes(), fv.tobytes(), float(geo.radius[b]))
        if key not in cache:
            cache[key] = surface_mesh(v, n, e, fo, fv, float(geo.radius[b]), detail)
        out.append(cache[key])
    return out


def _array(name, a: np.ndarray, ncomp: int = 1) -> str:
    a = np.ascontiguousarray(a)
    raw = a.tobytes()
    payload = base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode("ascii")
    comp = f' NumberOfComponents="{ncomp}"' if ncomp > 1 else ""
    return (f'        <DataArray type="{_DTYPES[a.dtype]}" Name="{name}"{comp} format="binary">'
            f"{payload}</DataArray>\n")


def write_polydata(path, points: np.ndarray, connectivity: np.ndarray, offsets: np.ndarray,
                   cell_data: dict) -> None:
    """A VTK XML PolyData file of polygons (VTK's connectivity and offsets arrays), with
    per-polygon arrays."""
    npts, ncell = points.shape[0], offsets.shape[0]
    parts = ['<?xml version="1.0"?>\n',
             '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n',
             "  <PolyData>\n",
             f'    <Piece NumberOfPoints="{npts}" NumberOfVerts="0" NumberOfLines="0" NumberOfStrips="0" '
             f'NumberOfPolys="{ncell}">\n',
             "      <Points>\n", _array("Points", points.astype("<f4").reshape(-1), 3), "      </Points>\n",
             "      <Polys>\n",
             _array("connectivity", connectivity.astype("<i4").reshape(-1)),
             _array("offsets", offsets.astype("<i4")),
             "      </Polys>\n", "      <CellData>\n"]
    for name, v in cell_data.items():
        parts.append(_array(name, np.asarray(v)))
    parts += ["      </CellData>\n", "    </Piece>\n", "  </PolyData>\n", "</VTKFile>\n"]
    tmp = Path(str(path) + ".tmp")
    tmp.write_text("".join(parts))
    tmp.replace(path)


def read_polydata(path) -> dict:
    """Read back a file written by write_polydata: points, polygons, cell data."""
    root = ET.parse(path).getroot()
    piece = root.find("PolyData/Piece")
    out = {"cell_data": {}}

    def decode(el):
        raw = base64.b64decode(el.text.strip())
        n = int(np.frombuffer(raw[:8], "<u8")[0])
        a = np.frombuffer(raw[8:8 + n], _NUMPY[el.get("type")].newbyteorder("<"))
        k = int(el.get("NumberOfComponents", "1"))
        return a.reshape(-1, k) if k > 1 else a

    out["points"] = decode(piece.find("Points/DataArray"))
    conn = {el.get("Name"): decode(el) for el in piece.findall("Polys/DataArray")}
    offsets = conn["offsets"].astype(np.int64)
    starts = np.concatenate([[0], offsets[:-1]])
    out["polygons"] = [conn["connectivity"][a:b].astype(np.int64) for a, b in zip(starts, offsets)]
    if offsets.shape[0] != int(piece.get("NumberOfPolys")):
        raise ValueError(f"{path}: NumberOfPolys does not match")
    for el in piece.findall("CellData/DataArray"):
        out["cell_data"][el.get("Name")] = decode(el)
    if out["points"].shape[0] != int(piece.get("NumberOfPoints")):
        raise ValueError(f"{path}: NumberOfPoints does not match")
    return out


def posed_mesh(mesh_list, positions, quats) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All bodies' meshes placed: (points, connectivity, offsets, body index of each polygon)."""
    R = quat_to_matrix(np.asarray(quats, float).reshape(-1, 4)).reshape(-1, 3, 3)
    n = len(mesh_list)
    if n and all(m is mesh_list[0] for m in mesh_list):
        # all bodies alike: one mesh, repeated
        p, polys = mesh_list[0]
        from .geometry import _rotate_all
        pts = np.asarray(positions, float)[:, None, :] + _rotate_all(R, np.broadcast_to(p, (n,) + p.shape))
        one = np.concatenate(polys)
        conn = (one[None, :] + p.shape[0] * np.arange(n)[:, None]).reshape(-1)
        sizes = np.tile([len(q) for q in polys], n)
        owner = np.repeat(np.arange(n, dtype=np.int32), len(polys))
        return pts.reshape(-1, 3), conn, np.cumsum(sizes), owner
    pts, conn, sizes, owner = [], [], [], []
    base = 0
    for b, (p, polys) in enumerate(mesh_list):
        pts.append(positions[b] + p @ R[b].T)
        conn.extend(q + base for q in polys)
        sizes.extend(len(q) for q in polys)
        owner.append(np.full(len(polys), b, np.int32))
        base += p.shape[0]
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int32)
    return np.vstack(pts), np.concatenate(conn), np.cumsum(sizes), np.concatenate(owner)


def terrain_polydata(terrain) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """(points, connectivity, offsets, cell data) of a TerrainSurface: its triangles as
    they are (world coordinates, m; the sweeping radius not drawn), cell data `material` (the
    index into the terrain's materials, /terrain/<name>/materials in the run file)."""
    tri = np.asarray(terrain.triangles, np.int64)
    nt = tri.shape[0]
    return (np.asarray(terrain.vertices, float), tri.reshape(-1), 3 * np.arange(1, nt + 1, dtype=np.int64),
            {"material": np.asarray(terrain.material, np.int32)})


def export_vtk(run, outdir, stem: str, rows, stage_of_row, support_sets, progress=None,
               detail: str = "coarse", terrain_until=None) -> list:
    """Write the .vtp files of the snapshots `rows` and the .pvd series; returns the paths.

    stage_of_row: stage index of each of those rows; support_sets: {stage: indices of the
    supports present during it}; terrain_until: {terrain name: index of the stage that
    removes it (the number of stages if none)} of the terrains stored in the run file
    (default: all of them, present throughout), each written once as
    <stem>_terrain_<name>.vtp and listed in the .pvd as part 2, 3, ... at every snapshot
    before its removal."""
    from .geometry import free_bodies, supports
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    geo = free_bodies(run)
    body_meshes = meshes(geo, detail)
    sgeo, spos, squat = supports(run)
    # only the supports drawn (a terrain support is drawn from its triangles, not as a body)
    needed = sorted({int(i) for idx in support_sets.values() for i in idx})
    sup_meshes = dict(zip(needed, meshes(sgeo.subset(needed), detail))) if needed else {}
    written = []
    sup_files = {}
    for stage, idx in sorted(support_sets.items()):
        idx = list(idx)
        p, conn, off, own = posed_mesh([sup_meshes[i] for i in idx], spos[idx], squat[idx])
        path = outdir / f"{stem}_supports_{stage}.vtp"
        write_polydata(path, p, conn, off, {"support": np.asarray(idx, np.int32)[own] if len(idx) else own})
        sup_files[stage] = path.name
        written.append(path)
    terrain_files = []
    tnames = list(getattr(run, "terrain_names", []) or [])
    if terrain_until is None:
        terrain_until = {n: np.iinfo(np.int64).max for n in tnames}
    if tnames:
        surfaces = run.terrains()
        for name in tnames:
            p, conn, off, data = terrain_polydata(surfaces[name])
            path = outdir / f"{stem}_terrain_{_safe(name)}.vtp"
            write_polydata(path, p, conn, off, data)
            written.append(path)
            terrain_files.append((path.name, int(terrain_until.get(name, np.iinfo(np.int64).max))))
    times = run.series("snapshots", names=["time"])["time"]
    entries = []
    for j, row in enumerate(rows):
        s = run.series("snapshots", rows=slice(row, row + 1))
        p, conn, off, own = posed_mesh(body_meshes, s["position"][0], s["orientation"][0])
        data = {"body": own}
        if "velocity" in s:
            data["speed"] = np.linalg.norm(s["velocity"][0], axis=1).astype(np.float32)[own]
        if "contact_force" in s:
            data["contact_force"] = np.linalg.norm(s["contact_force"][0], axis=1).astype(np.float32)[own]
        if "coordination" in s:
            data["coordination"] = np.asarray(s["coordination"][0], np.int32)[own]
        data["stage"] = np.full(own.shape[0], int(stage_of_row[j]), np.int32)
        path = outdir / f"{stem}_{row:05d}.vtp"
        write_polydata(path, p, conn, off, data)
        written.append(path)
        entries.append((float(times[row]), path.name, sup_files.get(int(stage_of_row[j])),
                        [(k, f) for k, (f, until) in enumerate(terrain_files) if int(stage_of_row[j]) < until]))
        if progress is not None:
            progress(j + 1, len(rows))
    lines = ['<?xml version="1.0"?>\n', '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n',
             "  <Collection>\n"]
    for t, body_file, sup_file, terrain_parts in entries:
        lines.append(f'    <DataSet timestep="{t!r}" group="" part="0" file="{body_file}"/>\n')
        if sup_file:
            lines.append(f'    <DataSet timestep="{t!r}" group="" part="1" file="{sup_file}"/>\n')
        for k, tfile in terrain_parts:
            lines.append(f'    <DataSet timestep="{t!r}" group="" part="{2 + k}" file="{tfile}"/>\n')
    lines += ["  </Collection>\n", "</VTKFile>\n"]
    pvd = outdir / f"{stem}.pvd"
    pvd.write_text("".join(lines))
    written.append(pvd)
    return written


def _safe(name: str) -> str:
    """A support name as a file name part (letters, digits, '.', '-', '_'; others as '_')."""
    return "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in name)


def read_pvd(path) -> list:
    """[(time, part, file)] of a .pvd written by export_vtk."""
    root = ET.parse(path).getroot()
    return [(float(d.get("timestep")), int(d.get("part")), d.get("file")) for d in root.iter("DataSet")]

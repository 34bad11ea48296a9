"""What every block reader returns (Block), the one error they raise (BlockError), and the
common path from outer points to a spheropolyhedron core (convex hull, erosion by the
radius, optional simplification) with its notes.

Pure numpy / scipy; no Numba, no scenario code.
"""
from __future__ import annotations

import hashlib
import math
import numbers
import os
import re
from dataclasses import dataclass

import numpy as np

from . import polytope
from ..errors import PartError

#: a closed mesh whose convex hull has more than this much more volume (relative) is
#: reported as strongly non-convex
NONCONVEX_WARNING = 0.10


class BlockError(PartError):
    """A block source (file or generator parameters) that cannot be used.

    key:      the shape-table key at fault, relative to [shapes.<name>]: "file", "radius",
              "max_vertices", "name", "scale", "size", "vertices", "seed"
    expected: what a valid input looks like
    found:    what was given instead, naming the file and the place in it (line, vertex)
    """


@dataclass(frozen=True, eq=False)
class Block:
    """A convex spheropolyhedron read or generated: core vertices and sweeping radius.

    The swept body is hull(vertices) (+) ball(radius); dembox.shapes.polyhedron_shape(name,
    vertices, faces, radius) turns it into a Shape (a single vertex: a sphere).
    """

    vertices: np.ndarray              # (n, 3) core vertices, m, in the file's frame (after scale)
    faces: tuple | None               # face loops when the source gives the hull's faces, else None
    radius: float                     # m, sweeping radius
    source: str                       # "mesh" | "points" | "rockable" | "random_rock"
    file: str | None                  # resolved path, or None
    sha256: str | None                # of the file's bytes
    hull_volume: float                # m3, hull of the input points (random_rock: outer polytope; rockable: nan)
    mesh_volume: float | None         # m3, enclosed volume of a closed mesh, else None
    input_vertices: int               # hull vertices before simplification
    simplified_volume_error: float    # relative swept-volume change by simplification (0 when none)
    notes: tuple[str, ...]            # one-line facts for `dembox check`
    warnings: tuple[str, ...]         # one-line warnings


# --------------------------------------------------------------------------- argument checks
def check_radius(radius, where: str = "") -> float:
    """A finite radius > 0 (m), else BlockError(key="radius"); `where` prefixes the found text
    (e.g. "rock.stl: radius = ")."""
    if isinstance(radius, bool) or not isinstance(radius, numbers.Real):
        raise BlockError("a radius in m (a number > 0)", f"{where}{radius!r}", "radius")
    r = float(radius)
    if not (math.isfinite(r) and r > 0.0):
        raise BlockError("a radius in m (a finite number > 0)", f"{where}{radius!r}", "radius")
    return r


def check_scale(scale, where: str = "") -> float:
    """A finite scale > 0 (file units -> m), else BlockError(key="scale")."""
    if isinstance(scale, bool) or not isinstance(scale, numbers.Real):
        raise BlockError("a scale (file units -> m): a number > 0", f"{where}{scale!r}", "scale")
    s = float(scale)
    if not (math.isfinite(s) and s > 0.0):
        raise BlockError("a scale (file units -> m): a finite number > 0", f"{where}{scale!r}", "scale")
    return s


def check_max_vertices(max_vertices, where: str = "") -> int | None:
    """None, or an integer >= 4, else BlockError(key="max_vertices")."""
    if max_vertices is None:
        return None
    if isinstance(max_vertices, bool) or not isinstance(max_vertices, numbers.Integral):
        raise BlockError("max_vertices: an integer >= 4", f"{where}{max_vertices!r}", "max_vertices")
    m = int(max_vertices)
    if m < 4:
        raise BlockError("max_vertices: an integer >= 4", f"{where}{m}", "max_vertices")
    return m


def read_file(path, key: str = "file") -> tuple[str, bytes, str]:
    """(resolved path, bytes, sha256) of a file, or a BlockError saying why it cannot be read."""
    try:
        p = os.fspath(path)
    except TypeError:
        raise BlockError("a file path", repr(path), key) from None
    try:
        with open(p, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise BlockError("an existing, readable file", f"{p}: no such file", key) from None
    except IsADirectoryError:
        raise BlockError("an existing, readable file", f"{p}: a directory", key) from None
    except OSError as e:
        raise BlockError("an existing, readable file", f"{p}: {e.strerror or type(e).__name__}", key) from None
    return os.path.abspath(p), data, hashlib.sha256(data).hexdigest()


def polytope_error(e: Exception, p: str, key: str = "file") -> BlockError:
    """A PolytopeError ("<expected>, found <found>") as a BlockError naming the file."""
    msg = str(e)
    if ", found " in msg:
        exp, found = msg.split(", found ", 1)
        return BlockError(exp, f"{p}: {found}", key)
    return BlockError("points that span a volume", f"{p}: {msg}", key)


def bad_vertex(P: np.ndarray, p: str, where) -> None:
    """BlockError for the first vertex with a NaN / inf coordinate (where(i): its place)."""
    bad = np.flatnonzero(~np.all(np.isfinite(P), axis=1))
    if len(bad):
        i = int(bad[0])
        more = f" ({len(bad)} such vertices)" if len(bad) > 1 else ""
        raise BlockError("finite vertex coordinates",
                         f"{p} {where(i)}: [{', '.join(repr(float(c)) for c in P[i])}]{more}")


def _pct(x: float) -> str:
    return f"{100.0 * x:+.2f} %"


# --------------------------------------------------------------------------- outer points -> core
def core_from_points(P: np.ndarray, radius: float, max_vertices: int | None, p: str):
    """(core vertices, hull volume, hull vertex count, simplified_volume_error, notes) of the
    spheropolyhedron whose flat faces lie in the face planes of hull(P) (polytope.erode);
    BlockError for too few points or a radius not below the hull's inradius."""
    from scipy.spatial import ConvexHull

    from .simplify import simplify_core, swept_inertia

    try:
        P = polytope.check_points(P)
    except polytope.PolytopeError as e:
        raise polytope_error(e, p) from None
    hull = ConvexHull(P)
    H = P[np.sort(hull.vertices)]
    Vh = float(hull.volume)
    N, _ = polytope.hull_planes(H)
    notes = [f"convex hull of {len(P)} points: {len(H)} vertices, {len(N)} face planes, volume {Vh:.6g} m3"]
    try:
        C = polytope.erode(H, radius)
    except polytope.PolytopeError as e:
        msg = str(e)
        m = re.search(r"inradius \(([^ ]+) m", msg)
        if m is None:                         # the hull is fine (above): the erosion is empty
            raise BlockError("a radius below the block's inradius", f"{p}: radius = {radius!r} m ({msg})",
                             "radius") from None
        raise BlockError(f"a radius below the block's inradius ({m.group(1)} m)",
                         f"{p}: radius = {radius!r} m (the largest ball inside its hull has radius "
                         f"{m.group(1)} m)", "radius") from None
    ref = swept_inertia(C, radius)
    Vs = ref[0]
    notes.append(f"eroded by the radius {radius:.6g} m (face planes moved inward): core of {len(C)} vertices; "
                 f"swept volume {Vs:.6g} m3 ({_pct((Vs - Vh) / Vh)} vs the hull: edges and corners rounded)")
    if len(C) > len(H):
        notes.append(f"erosion split hull vertices where more than 3 faces meet: {len(H)} hull -> {len(C)} "
                     f"core vertices")
    err = 0.0
    if max_vertices is not None and len(C) > max_vertices:
        s = simplify_core(C, radius, max_vertices, hull_points=H, reference=ref)
        C = s.vertices
        err = s.volume_error
        notes.extend(s.notes)
    C = clean_core(C, radius, notes, p)
    return C, Vh, len(H), float(err), notes


#: merge tolerances tried, as fractions of the radius, for a core whose hull has faces too
#: small to be faces (erosion splits each vertex of a triangulated scan into a cluster of
#: core vertices a fraction of r apart): 0 = as it is
CORE_MERGE_FRACTIONS = (0.0, 1e-3, 1e-2, 1e-1)


def clean_core(C: np.ndarray, radius: float, notes: list, p: str) -> np.ndarray:
    """The core, with the vertices of each cluster closer than f * radius merged (the first
    one kept; f from CORE_MERGE_FRACTIONS, the smallest that makes a valid polyhedron: the
    block then moves inward by at most f * radius); BlockError if none does."""
    from ..shapes import ShapeError, polyhedron_shape

    last = None
    for f in CORE_MERGE_FRACTIONS:
        W = C if f == 0.0 else C[polytope._first_of_clusters(C / (f * radius))]
        if f > 0.0:
            from scipy.spatial import ConvexHull
            W = W[np.sort(ConvexHull(W).vertices)]
        try:
            polyhedron_shape("core", W, None, radius)
        except ShapeError as e:
            last = e
            continue
        if f > 0.0:
            notes.append(f"merged core vertices closer than {f:g} x the radius ({f * radius:.3g} m; faces too "
                         f"small to be faces): {len(C)} -> {len(W)} core vertices")
        return W
    raise BlockError("a block whose core makes a valid polyhedron",
                     f"{p}: {last} (even with core vertices closer than {CORE_MERGE_FRACTIONS[-1]:g} x the "
                     f"radius merged); set max_vertices", "file")


def make_block(vertices, faces, radius, source, file, sha256, hull_volume, mesh_volume, input_vertices,
               simplified_volume_error, notes, warnings) -> Block:
    V = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64).reshape(-1, 3))
    V.setflags(write=False)
    return Block(vertices=V, faces=None if faces is None else tuple(tuple(int(i) for i in f) for f in faces),
                 radius=float(radius), source=source, file=file, sha256=sha256, hull_volume=float(hull_volume),
                 mesh_volume=None if mesh_volume is None else float(mesh_volume),
                 input_vertices=int(input_vertices), simplified_volume_error=float(simplified_volume_error),
                 notes=tuple(notes), warnings=tuple(warnings))

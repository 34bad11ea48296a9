"""Rockable shape libraries (.shp): read, write, and one shape as a dembox block.

read_shp(path) -> list[ShpShape]
write_shp(path, shapes) -> None
shp_from_shape(shape: dembox.shapes.Shape) -> ShpShape
rockable_block(path, name, scale=1.0) -> Block          (source "rockable")

The format, as Rockable reads it (src/Core/Rockable.cpp loadShapes, src/Core/Shape.cpp
Shape::read / Shape::write, toofus kwParser.hpp):

* whitespace-separated tokens; outside a shape every token but '<' is skipped;
* '<' opens a shape, whose keywords follow in any order until the token '>':
  name <token>, radius <r>, preCompDone <y|n> (one character), volume <V>,
  I/m <3 numbers>, obb.extent <3>, obb.center <3>, obb.e1 / obb.e2 / obb.e3 <3 each>,
  OBBtreeLevel <int>, position <3>, orientation <s x y z> (a quaternion, scalar first),
  isSurface (no value), MCnstep <int, clamped to [1000, 1e7]>, fibObbOption <int>,
  nv <n> then n lines 'x y z', ne <n> then n lines 'i j', nf <n> then, per face,
  '<count> i j k ...' (0-based vertex indices); nv / ne / nf append when repeated;
* inside a shape, a token starting with '/', '#' or '!' comments out the rest of its line;
  an unknown keyword is skipped (Rockable prints a warning; read_shp records it in
  ShpShape.skipped), token by token;
* write: the keywords in the order above, doubles with 17 significant digits (Rockable's
  bestPrecision, e.g. 2.5718023908131621e-01), then nv / ne / nf, then '>'.

Meaning (Shape.hpp, Shape::inside, Shape::massProperties): the vertices are the core's
(Minkowski skeleton's) vertices and radius the sweeping ("Minskowski") radius: the body is
the union of the balls at the vertices, the cylinders round the edges, the slabs of the
faces and the polyhedron inside the faces.  With preCompDone 'n' Rockable computes volume,
centre of mass, I/m (the principal moments of inertia divided by the mass) and the body
frame by Monte Carlo (MCnstep Sobol points), moves the vertices to that frame (vertex :=
conj(orientation) * (vertex - position)) and fits the OBB; with 'y' it trusts the file, so
the vertices must already be in the principal frame, centred on the centre of mass.
position and orientation keep the original frame: original = position + orientation *
body (dembox's frame_offset and frame_rotation).  The OBB (fibObbOption 2, the default:
the AABB of the vertices) has half-extents enlarged by the radius.

rockable_block: a 1-vertex shape is a sphere (the Block has one vertex and no faces: map it
to a sphere shape of that radius).  2 or 3 vertices (sticks, triangle plates), flat or
face-less vertex sets (clusters of spheres and sticks), isSurface shapes, and faces that are
not the convex hull's (a non-convex polyhedron, or faces missing or repeated: the volume the
faces enclose differs from the hull's) are BlockErrors: dembox blocks are convex.  Faces that
subdivide the hull's (triangulated quads) give faces=None (dembox takes the hull).
"""
from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field

import numpy as np

from .block import Block, BlockError, check_scale, make_block, read_file

_FLOAT = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_UINT = re.compile(r"\+?\d+")
_INT = re.compile(r"[+-]?\d+")
_TOKEN = re.compile(r"\S+")

#: a face vertex further than this (relative to the shape size) from a face plane of the
#: hull, or an enclosed volume that differs from the hull's by more (relative): not convex
FACE_REL_TOL = 1e-6
#: file volume / I/m differing from the exact ones by more than this (relative): a warning
MASS_WARNING = 0.01


@dataclass(eq=False)
class ShpShape:
    """One shape of a Rockable library, as the file holds it (Rockable's defaults otherwise)."""

    name: str
    radius: float
    vertices: np.ndarray                                     # (nv, 3)
    edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))   # (ne, 2)
    faces: tuple = ()                                        # loops of vertex indices
    volume: float = 0.0
    inertia_per_mass: np.ndarray = field(default_factory=lambda: np.zeros(3))        # I/m, m2
    obb_extent: np.ndarray = field(default_factory=lambda: np.zeros(3))              # half extents
    obb_center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    obb_axes: np.ndarray = field(default_factory=lambda: np.eye(3))                  # rows e1, e2, e3
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))  # s x y z
    pre_comp_done: str = "n"
    obb_tree_level: int = 0
    mc_nstep: int = 10000
    is_surface: bool = False
    fib_obb_option: int = 2
    line: int = 0                                            # line of its '<' in the file (0: not read)
    skipped: tuple = ()                                      # "line L: 'token'" Rockable would skip
    closed: bool = True                                      # False: the file ended before its '>'


# --------------------------------------------------------------------------- reading
class _Stream:
    def __init__(self, text: str, p: str):
        self.text = text
        self.p = p
        self.pos = 0
        self.line = 1

    def _advance(self, to: int) -> None:
        self.line += self.text.count("\n", self.pos, to)
        self.pos = to

    def token(self):
        """(token, line) or (None, line) at the end."""
        m = _TOKEN.search(self.text, self.pos)
        if m is None:
            self._advance(len(self.text))
            return None, self.line
        self._advance(m.start())
        self.pos = m.end()
        return m.group(0), self.line

    def char(self):
        """One non-blank character (C++ `is >> char`)."""
        m = _TOKEN.search(self.text, self.pos)
        if m is None:
            self._advance(len(self.text))
            return None, self.line
        self._advance(m.start())
        self.pos = m.start() + 1
        return self.text[m.start()], self.line

    def skip_line(self) -> None:
        k = self.text.find("\n", self.pos)
        self.pos = len(self.text) if k < 0 else k          # the newline is counted by the next token

    def value(self, pattern, what: str, kw: str, conv):
        tok, ln = self.token()
        if tok is None:
            raise BlockError(f"{what} after '{kw}'", f"{self.p} line {ln}: the end of the file")
        if not pattern.fullmatch(tok):
            raise BlockError(f"{what} after '{kw}'", f"{self.p} line {ln}: '{tok}'")
        x = conv(tok)
        if isinstance(x, float) and not math.isfinite(x):
            raise BlockError(f"{what} after '{kw}'", f"{self.p} line {ln}: '{tok}'")
        return x

    def number(self, kw):
        return self.value(_FLOAT, "a number", kw, float)

    def count(self, kw):
        return self.value(_UINT, "a count (an integer >= 0)", kw, int)

    def vec(self, kw, n=3):
        return np.array([self.number(kw) for _ in range(n)], dtype=np.float64)


def read_shp(path) -> list[ShpShape]:
    """Every shape of a Rockable shape library, in file order (see the module docstring).
    BlockError (key "file") for a file that Rockable could not read right: a keyword's value
    that is not a number, a missing value at the end, vertex indices out of range."""
    p, data, _ = read_file(path)
    return _parse(data.decode("utf-8", errors="replace"), p)


def _parse(text: str, p: str) -> list[ShpShape]:
    st = _Stream(text, p)
    shapes = []
    while True:
        tok, ln = st.token()
        if tok is None:
            break
        if tok == "<":
            shapes.append(_read_shape(st, ln))
    return shapes


def _read_shape(st: _Stream, line0: int) -> ShpShape:
    p = st.p
    s = ShpShape(name="", radius=0.0, vertices=np.zeros((0, 3)), line=line0)
    verts: list[np.ndarray] = []
    edges: list[tuple[int, int]] = []
    faces: list[tuple[int, ...]] = []
    face_line: list[int] = []
    edge_line: list[int] = []
    skipped: list[str] = []
    closed = False
    while True:
        tok, ln = st.token()
        if tok is None:
            break
        if tok[0] in "/#!":
            st.skip_line()
            continue
        if tok == ">":
            closed = True
            break
        if tok == "name":
            t, l2 = st.token()
            if t is None:
                raise BlockError("a name after 'name'", f"{p} line {l2}: the end of the file")
            s.name = t
        elif tok == "radius":
            s.radius = st.number(tok)
        elif tok == "preCompDone":
            c, l2 = st.char()
            if c is None:
                raise BlockError("y or n after 'preCompDone'", f"{p} line {l2}: the end of the file")
            s.pre_comp_done = c
        elif tok == "volume":
            s.volume = st.number(tok)
        elif tok == "I/m":
            s.inertia_per_mass = st.vec(tok)
        elif tok == "obb.extent":
            s.obb_extent = st.vec(tok)
        elif tok == "obb.center":
            s.obb_center = st.vec(tok)
        elif tok in ("obb.e1", "obb.e2", "obb.e3"):
            axes = s.obb_axes.copy()
            axes[int(tok[-1]) - 1] = st.vec(tok)
            s.obb_axes = axes
        elif tok == "OBBtreeLevel":
            s.obb_tree_level = st.value(_INT, "an integer", tok, int)
        elif tok == "position":
            s.position = st.vec(tok)
        elif tok == "orientation":
            s.orientation = st.vec(tok, 4)
        elif tok == "isSurface":
            s.is_surface = True
        elif tok == "MCnstep":
            s.mc_nstep = min(max(st.count(tok), 1000), 10_000_000)
        elif tok == "fibObbOption":
            s.fib_obb_option = st.value(_INT, "an integer", tok, int)
        elif tok == "nv":
            for _ in range(st.count(tok)):
                verts.append(st.vec("nv (a vertex: x y z)"))
        elif tok == "ne":
            for _ in range(st.count(tok)):
                a = st.count("ne (an edge: i j)")
                edge_line.append(st.line)
                edges.append((a, st.count("ne (an edge: i j)")))
        elif tok == "nf":
            for _ in range(st.count(tok)):
                k = st.count("nf (a face: count i j k ...)")
                face_line.append(st.line)
                faces.append(tuple(st.count("nf (a face: count i j k ...)") for _ in range(k)))
        else:
            skipped.append(f"line {ln}: '{tok}'")
    nv = len(verts)
    s.vertices = np.array(verts, dtype=np.float64).reshape(-1, 3)
    s.edges = np.array(edges, dtype=np.int64).reshape(-1, 2)
    s.faces = tuple(faces)
    s.skipped = tuple(skipped)
    s.closed = closed
    label = f"shape '{s.name}' (line {line0})"
    for k, e in enumerate(edges):
        if max(e) >= nv:
            raise BlockError(f"edge vertex indices from 0 to {nv - 1}",
                             f"{p} line {edge_line[k]}: edge {k} of {label} is {e[0]} {e[1]}")
    for k, f in enumerate(faces):
        if f and max(f) >= nv:
            raise BlockError(f"face vertex indices from 0 to {nv - 1}",
                             f"{p} line {face_line[k]}: face {k} of {label} lists vertex {max(f)}")
    return s


# --------------------------------------------------------------------------- writing
def _f(x) -> str:
    return f"{float(x):.16e}"


def _v(a) -> str:
    return " ".join(_f(x) for x in np.asarray(a, float).ravel())


def write_shp(path, shapes) -> None:
    """Write shapes as a Rockable library, in Shape::write's layout (module docstring).
    ValueError for a shape Rockable could not read back (a name with blanks, NaN ...)."""
    out = []
    for s in shapes:
        name = str(s.name)
        if not name or re.search(r"\s", name) or name in ("<", ">"):
            raise ValueError(f"a Rockable shape name is one token without blanks, got {name!r}")
        V = np.asarray(s.vertices, float).reshape(-1, 3)
        if not np.all(np.isfinite(V)) or not math.isfinite(float(s.radius)):
            raise ValueError(f"shape {name!r}: vertices and radius must be finite")
        if str(s.pre_comp_done) not in ("y", "n"):
            raise ValueError(f"shape {name!r}: preCompDone must be 'y' or 'n', got {s.pre_comp_done!r}")
        E = np.asarray(s.edges, np.int64).reshape(-1, 2)
        for f in s.faces:
            if len(f) and (min(f) < 0 or max(f) >= len(V)):
                raise ValueError(f"shape {name!r}: face {tuple(f)} has an index out of range")
        if len(E) and (E.min() < 0 or E.max() >= len(V)):
            raise ValueError(f"shape {name!r}: an edge index is out of range")
        ax = np.asarray(s.obb_axes, float).reshape(3, 3)
        lines = ["<", f"name {name}", f"radius {_f(s.radius)}", f"preCompDone {s.pre_comp_done}",
                 f"volume {_f(s.volume)}", f"I/m {_v(s.inertia_per_mass)}", f"obb.extent {_v(s.obb_extent)}",
                 f"obb.center {_v(s.obb_center)}", f"obb.e1 {_v(ax[0])}", f"obb.e2 {_v(ax[1])}",
                 f"obb.e3 {_v(ax[2])}", f"OBBtreeLevel {int(s.obb_tree_level)}", f"position {_v(s.position)}",
                 f"orientation {_v(s.orientation)}"]
        if s.is_surface:
            lines.append("isSurface")
        lines += [f"MCnstep {int(s.mc_nstep)}", f"fibObbOption {int(s.fib_obb_option)}", f"nv {len(V)}"]
        lines += [_v(v) for v in V]
        lines.append(f"ne {len(E)}")
        lines += [f"{int(a)} {int(b)}" for a, b in E]
        lines.append(f"nf {len(s.faces)}")
        lines += [" ".join([str(len(f))] + [str(int(i)) for i in f]) for f in s.faces]
        lines.append(">")
        out.append("\n".join(lines) + "\n")
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("".join(out))


def shp_from_shape(shape) -> ShpShape:
    """A dembox Shape (box, polyhedron or sphere; body frame) as a Rockable shape with its
    mass properties precomputed (preCompDone y): the body-frame vertices, edges and faces,
    the exact swept volume, I/m = principal moments / mass, the OBB of fibObbOption 2 (the
    AABB of the vertices enlarged by the radius), position = frame_offset and orientation
    = frame_rotation (original = position + orientation * body, as Rockable keeps them)."""
    if shape.kind == "rectangle" or not shape.volume > 0.0:
        raise ValueError(f"shape {shape.name!r}: a Rockable shape needs a volume (a box, polyhedron or "
                         f"sphere), got a {shape.kind}")
    V = np.array(shape.vertices, dtype=np.float64)
    r = float(shape.radius)
    lo, hi = V.min(axis=0), V.max(axis=0)
    return ShpShape(
        name=str(shape.name), radius=r, vertices=V, edges=np.array(shape.edges, dtype=np.int64),
        faces=tuple(tuple(int(i) for i in shape.face(f)) for f in range(shape.nf)),
        volume=float(shape.volume), inertia_per_mass=np.array(shape.inertia_unit, float) / float(shape.volume),
        obb_extent=0.5 * (hi - lo) + r, obb_center=0.5 * (hi + lo), obb_axes=np.eye(3),
        position=np.array(shape.frame_offset, float), orientation=np.array(shape.frame_rotation, float),
        pre_comp_done="y")


# --------------------------------------------------------------------------- one shape as a block
def rockable_block(path, name, scale=1.0) -> Block:
    """The shape `name` of a Rockable library as a Block (vertices and radius times `scale`).
    A 1-vertex shape is a sphere: a Block with one vertex and no faces.  See the module
    docstring for what is refused."""
    from scipy.spatial import ConvexHull

    from dembox.shapes import ShapeError, polyhedron_shape

    sc = check_scale(scale, f"{path}: scale = ")
    shapes = read_shp(path)
    p, _, sha = read_file(path)
    names = [s.name for s in shapes]
    if not isinstance(name, str) or name not in names:
        listed = ", ".join(f"'{n}'" for n in dict.fromkeys(names)) or "none (no '<' ... '>' shape in it)"
        close = difflib.get_close_matches(str(name), names, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise BlockError(f"the name of a shape of {p}: {listed}{hint}", f"{name!r}: no such shape in {p}", "name")
    k = len(names) - 1 - names[::-1].index(name)          # Rockable's shapeId map: the last one wins
    s = shapes[k]
    label = f"{p} line {s.line}: shape '{name}'"
    warnings = []
    if names.count(name) > 1:
        warnings.append(f"{p}: {names.count(name)} shapes are named '{name}'; the last one (line {s.line}) is "
                        f"used, as Rockable does")
    if s.skipped:
        warnings.append(f"{label}: unknown keywords skipped (as Rockable does): " + ", ".join(s.skipped[:5])
                        + (" ..." if len(s.skipped) > 5 else ""))
    if not s.closed:
        warnings.append(f"{label}: the file ends before the shape's '>'")
    V = s.vertices * sc
    r = float(s.radius) * sc
    nv = len(V)
    convex = "a sphere (1 vertex) or a convex polyhedron (4 or more vertices, not coplanar, with faces)"
    if not r > 0.0:
        raise BlockError("a shape with a radius > 0", f"{label} has radius {s.radius!r}")
    if s.is_surface:
        raise BlockError(convex, f"{label} is a surface (isSurface)")
    if nv == 0:
        raise BlockError(convex, f"{label} has no vertices")
    notes = [f"{p}: Rockable shape '{name}' (line {s.line}): {nv} vertices, {len(s.edges)} edges, "
             f"{len(s.faces)} faces, radius {r:.6g} m" + (f", scaled by {sc:g}" if sc != 1.0 else "")]
    if nv == 1:
        notes.append("a sphere (one vertex)")
        vol = 4.0 / 3.0 * math.pi * r ** 3
        _mass_notes(s, sc, vol, np.full(3, 0.4 * r * r), V[0], np.zeros(3), notes, warnings, label)
        return make_block(V, None, r, "rockable", p, sha, math.nan, None, 1, 0.0, notes, warnings)
    if nv in (2, 3):
        sv = np.linalg.svd(V - V.mean(axis=0), compute_uv=False)
        if nv == 2:
            what = "a stick (2 vertices)"
        elif sv[1] <= 1e-9 * sv[0]:
            what = "a stick (3 collinear vertices)"
        else:
            what = "a triangular plate (3 vertices)"
        raise BlockError(convex, f"{label} is {what}")
    if not s.faces:
        raise BlockError(convex, f"{label} has {nv} vertices and no faces (a cluster of spheres and sticks)")
    from . import polytope

    try:
        polytope.check_points(V)
    except polytope.PolytopeError as e:
        raise BlockError(convex, f"{label}: {str(e).split(', found ', 1)[-1]} (a plate)") from None
    size = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    N, d = polytope.hull_planes(V)
    hull = ConvexHull(V)
    Vh = float(hull.volume)
    tol = FACE_REL_TOL * size
    h_in = d - N @ V.mean(axis=0)                          # plane heights over an interior point (> 0)
    enclosed = 0.0
    used = np.zeros(len(N), dtype=int)
    for j, f in enumerate(s.faces):
        if len(f) < 3 or len(set(f)) != len(f):
            raise BlockError("faces of at least 3 distinct vertices", f"{label}: face {j} is {list(f)}")
        F = V[list(f)]
        dev = np.max(np.abs(F @ N.T - d[None, :]), axis=0)
        kpl = int(np.argmin(dev))
        if dev[kpl] > tol:
            raise BlockError("faces in the face planes of the convex hull of the vertices (a convex polyhedron)",
                             f"{label}: face {j} {list(f)} lies {dev[kpl]:.3g} m off every hull plane "
                             f"(not convex)")
        used[kpl] += 1
        area = 0.5 * abs(float(np.cross(F, np.roll(F, -1, axis=0)).sum(axis=0) @ N[kpl]))
        enclosed += h_in[kpl] * area / 3.0
    # the faces must cover the hull's boundary once: then the volume they enclose (pyramids
    # from an interior point, each face measured in its plane: height * area / 3) is the hull's
    if abs(enclosed - Vh) > FACE_REL_TOL * Vh:
        raise BlockError("faces that bound the convex hull of the vertices once (a convex polyhedron)",
                         f"{label}: its faces enclose {enclosed:.6g} m3, the hull of its vertices {Vh:.6g} m3 "
                         f"(not convex, or faces missing or repeated)")
    faces = [list(f) for f in s.faces]
    block_faces = None
    if np.all(used == 1):
        try:
            shp = polyhedron_shape(name, V, faces, r)
            block_faces = faces
        except ShapeError as e:
            notes.append(f"face loops not usable as given ({e}): dembox uses the hull's faces")
            shp = polyhedron_shape(name, V, None, r)
    else:
        shp = polyhedron_shape(name, V, None, r)
        notes.append(f"{len(faces)} faces on {int(np.count_nonzero(used))} hull planes (a subdivision): dembox "
                     f"uses the hull's {shp.nf} faces")
    if block_faces is not None:
        want = {tuple(sorted(map(int, e))) for e in _face_edges(faces)}
        have = {tuple(sorted(map(int, e))) for e in s.edges}
        if want != have:
            notes.append(f"its edge list ({len(have)} edges) is not its faces' ({len(want)}): Rockable tests "
                         f"contacts on the listed edges only, dembox on all the faces' edges")
    _mass_notes(s, sc, shp.volume, np.sort(shp.inertia_unit) / shp.volume, shp.frame_offset,
                shp.frame_rotation, notes, warnings, label)
    return make_block(V, block_faces, r, "rockable", p, sha, math.nan, None, nv, 0.0, notes, warnings)


def _face_edges(faces):
    for f in faces:
        for k in range(len(f)):
            yield f[k], f[(k + 1) % len(f)]


def _mass_notes(s: ShpShape, sc: float, volume: float, inertia_per_mass: np.ndarray, com, q, notes, warnings,
                label) -> None:
    """Compare the file's precomputed mass properties (preCompDone y) with the exact ones."""
    if s.pre_comp_done != "y":
        notes.append(f"preCompDone {s.pre_comp_done}: Rockable would compute the mass properties by Monte Carlo "
                     f"({s.mc_nstep} points); dembox computes them exactly")
        return
    fv = float(s.volume) * sc ** 3
    fi = np.sort(np.asarray(s.inertia_per_mass, float)) * sc ** 2
    dv = (fv - volume) / volume
    di = float(np.max(np.abs(fi - inertia_per_mass) / inertia_per_mass))
    notes.append(f"file volume {fv:.6g} m3 ({100 * dv:+.2f} % vs the exact {volume:.6g} m3), I/m "
                 f"{100 * di:.2f} % off the exact (largest relative difference)")
    if abs(dv) > MASS_WARNING or di > MASS_WARNING:
        warnings.append(f"{label}: the file's volume / I/m differ from the exact ones by {100 * dv:+.2f} % / "
                        f"{100 * di:.2f} %: Rockable (preCompDone y) would use the file's, dembox uses the exact")
    size = float(np.max(np.abs(s.vertices))) * sc + 1e-300
    off = float(np.linalg.norm(com))
    rot = 2.0 * math.degrees(math.acos(min(1.0, abs(float(np.asarray(q, float)[0])))))
    if off > 1e-6 * size or (len(s.vertices) > 1 and rot > 1e-3 and not _symmetric(inertia_per_mass)):
        warnings.append(f"{label}: preCompDone y, but its vertices are not in the principal frame (centre of "
                        f"mass {off:.3g} m from the origin, principal axes turned {rot:.3g} deg): Rockable would "
                        f"turn the block about the wrong point or axes")


def _symmetric(moments) -> bool:
    m = np.sort(np.asarray(moments, float))
    return bool(m[2] - m[0] <= 1e-9 * m[2])

"""Spheropolyhedral block shapes for dembox.

A spheropolyhedron is a convex polyhedral *core* swept by a sphere of radius
``r`` (the Minkowski sum ``core (+) ball(r)``).  This module builds the shape
descriptions used by the engine (vertices, edges, faces, normals, adjacency)
and computes their exact mass properties.

Conventions (see docs/specs/interfaces.md, section ``dembox/shapes.py``):

* quaternions are Hamilton quaternions ``[w, x, y, z]``; ``quat_to_matrix(q)``
  gives ``R`` with ``world = R @ body``;
* every ``Shape`` is expressed in its body frame: origin at the centre of mass,
  axes along the principal axes of inertia (except "rectangle" supports, which
  keep world axes with the origin at the rectangle centre);
* faces are listed counter-clockwise seen from outside, so the right-hand rule
  gives the outward normal;
* ``edges[k] = (i, j)`` with ``i < j``; ``edge_faces[k] = (fa, fb)`` where face
  ``fa`` traverses the edge as ``i -> j`` in its loop and face ``fb`` as
  ``j -> i`` (``-1`` where there is no such face).

Mass properties are exact (up to rounding): the swept body is split into the
core, one prism (slab) per face, one cylindrical sector (wedge) per edge and one
spherical sector per vertex; each piece is integrated in closed form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ShapeError",
    "Shape",
    "box_shape",
    "sphere_shape",
    "polyhedron_shape",
    "rectangle_shape",
    "scaled_shape",
    "swept_mass_properties",
    "vertex_solid_angles",
    "quat_normalize",
    "quat_multiply",
    "quat_conjugate",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_from_euler_deg",
    "quat_rotate",
]

#: relative geometric tolerance: lengths below ``REL_TOL * size`` are zero
REL_TOL = 1e-9
#: tolerance (relative to the shape size) used to merge coplanar hull triangles
MERGE_REL_TOL = 1e-10
#: off-diagonal inertia below ``DIAG_REL_TOL * trace`` counts as diagonal
DIAG_REL_TOL = 1e-12


# --------------------------------------------------------------------------- #
# errors
# --------------------------------------------------------------------------- #
class ShapeError(ValueError):
    """Bad shape geometry.

    ``.where`` is a short key-path fragment such as ``'faces[2]'`` or
    ``'vertices'`` that a caller can append to its own key path; ``str(e)`` is
    the plain message (without ``where``).
    """

    def __init__(self, message: str, where: str = ""):
        super().__init__(message)
        self.message = message
        self.where = where


# --------------------------------------------------------------------------- #
# quaternions
# --------------------------------------------------------------------------- #
def quat_normalize(q) -> np.ndarray:
    """Return ``q / |q|`` (works on ``(..., 4)`` arrays). Raises ValueError for a zero or non-finite q."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"a quaternion needs 4 components, got shape {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(n == 0.0):
        raise ValueError("cannot normalize a zero or non-finite quaternion")
    return q / n


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``); broadcasts over ``(..., 4)``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q) -> np.ndarray:
    """Conjugate ``[w, -x, -y, -z]`` (the inverse rotation for a unit quaternion)."""
    q = np.array(q, dtype=np.float64)
    q[..., 1:] *= -1.0
    return q


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix ``R`` (``world = R @ body``) of quaternion ``q = [w,x,y,z]``.

    ``q`` need not be exactly unit length (it is normalized implicitly).
    Works on ``(..., 4)`` arrays, returning ``(..., 3, 3)``.
    """
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    n2 = w * w + x * x + y * y + z * z
    s = 2.0 / n2
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1.0 - s * (y * y + z * z)
    R[..., 0, 1] = s * (x * y - w * z)
    R[..., 0, 2] = s * (x * z + w * y)
    R[..., 1, 0] = s * (x * y + w * z)
    R[..., 1, 1] = 1.0 - s * (x * x + z * z)
    R[..., 1, 2] = s * (y * z - w * x)
    R[..., 2, 0] = s * (x * z - w * y)
    R[..., 2, 1] = s * (y * z + w * x)
    R[..., 2, 2] = 1.0 - s * (x * x + y * y)
    return R


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternion ``[w,x,y,z]`` (with ``w >= 0``) of a proper rotation matrix ``R`` (3x3)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"matrix_to_quat expects a 3x3 matrix, got shape {R.shape}")
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    # Shepperd's method: pick the largest of 4w^2, 4x^2, 4y^2, 4z^2
    cand = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(cand))
    if k == 0:
        s = math.sqrt(max(1.0 + tr, 0.0)) * 2.0
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif k == 1:
        s = math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0)) * 2.0
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif k == 2:
        s = math.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 0.0)) * 2.0
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = math.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 0.0)) * 2.0
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    if q[0] < 0.0:
        q = -q
    return q


def quat_from_euler_deg(ax: float, ay: float, az: float) -> np.ndarray:
    """Quaternion of ``Rz(az) @ Ry(ay) @ Rx(ax)`` (angles in degrees): rotate about world x, then y, then z."""

    def axis_quat(angle_deg, axis):
        h = 0.5 * math.radians(float(angle_deg))
        q = np.zeros(4)
        q[0] = math.cos(h)
        q[1 + axis] = math.sin(h)
        return q

    q = quat_multiply(axis_quat(az, 2), quat_multiply(axis_quat(ay, 1), axis_quat(ax, 0)))
    q = quat_normalize(q)
    return q


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vector(s) ``v`` (``(..., 3)``) by quaternion ``q``: ``R(q) @ v``."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), np.asarray(v, dtype=np.float64))


# --------------------------------------------------------------------------- #
# Shape
# --------------------------------------------------------------------------- #
@dataclass(frozen=True, eq=False)
class Shape:
    """Immutable description of one spheropolyhedral shape (arrays are read-only)."""

    name: str
    kind: str  # "box" | "polyhedron" | "sphere" | "rectangle"
    radius: float
    vertices: np.ndarray  # (nv,3) float64, body frame
    edges: np.ndarray  # (ne,2) int64, edges[k,0] < edges[k,1]
    face_offsets: np.ndarray  # (nf+1,) int64
    face_vertices: np.ndarray  # (sum,) int64, CCW seen from outside
    face_normals: np.ndarray  # (nf,3) outward unit normals
    edge_faces: np.ndarray  # (ne,2) int64: face traversing i->j, face traversing j->i (-1 = none)
    volume: float
    inertia_unit: np.ndarray  # (3,) principal moments per unit density, m^5
    frame_rotation: np.ndarray  # (4,) body axes -> input axes
    frame_offset: np.ndarray  # (3,) centre of mass in input coordinates

    @property
    def nv(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def ne(self) -> int:
        return int(self.edges.shape[0])

    @property
    def nf(self) -> int:
        return int(self.face_offsets.shape[0] - 1)

    @property
    def circumradius(self) -> float:
        """Radius of the smallest origin-centred ball containing the swept body bound: max |vertex| + radius."""
        if self.vertices.shape[0] == 0:
            return float(self.radius)
        return float(np.max(np.linalg.norm(self.vertices, axis=1)) + self.radius)

    def face(self, f: int) -> np.ndarray:
        """Vertex indices of face ``f`` (CCW seen from outside)."""
        return self.face_vertices[self.face_offsets[f] : self.face_offsets[f + 1]]


def _frozen(a, dtype) -> np.ndarray:
    a = np.ascontiguousarray(np.array(a, dtype=dtype))
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------- #
# small geometric helpers
# --------------------------------------------------------------------------- #
def _check_radius(radius) -> float:
    try:
        r = float(radius)
    except (TypeError, ValueError):
        raise ShapeError(f"radius must be a number, got {radius!r}", "radius") from None
    if not math.isfinite(r) or r <= 0.0:
        raise ShapeError(f"radius must be a finite number > 0 m, got {r!r}", "radius")
    return r


def _as_points(points, where: str, min_count: int = 1) -> np.ndarray:
    try:
        P = np.array(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ShapeError("vertices must be a list of [x, y, z] numbers", where) from None
    if P.ndim != 2 or P.shape[1] != 3:
        raise ShapeError(f"vertices must have shape (n, 3), got {P.shape}", where)
    if P.shape[0] < min_count:
        raise ShapeError(f"need at least {min_count} vertices, got {P.shape[0]}", where)
    bad = np.nonzero(~np.all(np.isfinite(P), axis=1))[0]
    if bad.size:
        raise ShapeError("vertex coordinates must be finite", f"{where}[{int(bad[0])}]")
    return P


def _as_vec3(v, where: str) -> np.ndarray:
    try:
        a = np.array(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ShapeError(f"expected 3 numbers, got {v!r}", where) from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ShapeError(f"expected 3 finite numbers, got {v!r}", where)
    return a


def _size(P: np.ndarray) -> float:
    """Characteristic size of a point set: its bounding-box diagonal."""
    if P.shape[0] == 0:
        return 0.0
    return float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))


def _newell(P: np.ndarray) -> np.ndarray:
    """Newell vector of a closed polygon: 2 * area * unit normal (right-hand rule on the loop)."""
    Q = np.roll(P, -1, axis=0)
    return np.cross(P, Q).sum(axis=0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _split_faces(face_offsets, face_vertices) -> list[np.ndarray]:
    fo = np.asarray(face_offsets, dtype=np.int64).reshape(-1)
    fv = np.asarray(face_vertices, dtype=np.int64).reshape(-1)
    if fo.size == 0:
        return []
    return [fv[fo[f] : fo[f + 1]] for f in range(fo.size - 1)]


def _pack_faces(faces) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.zeros(len(faces) + 1, dtype=np.int64)
    for k, f in enumerate(faces):
        offsets[k + 1] = offsets[k] + len(f)
    fv = np.concatenate([np.asarray(f, dtype=np.int64) for f in faces]) if faces else np.zeros(0, np.int64)
    return offsets, fv.astype(np.int64)


def _topology(faces: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Edges (i<j, sorted) and edge_faces (face with i->j, face with j->i) of oriented face loops."""
    fwd: dict[tuple[int, int], int] = {}
    bwd: dict[tuple[int, int], int] = {}
    for f, loop in enumerate(faces):
        n = len(loop)
        for k in range(n):
            a, b = int(loop[k]), int(loop[(k + 1) % n])
            if a < b:
                fwd.setdefault((a, b), f)
            else:
                bwd.setdefault((b, a), f)
    keys = sorted(set(fwd) | set(bwd))
    edges = np.array(keys, dtype=np.int64).reshape(-1, 2)
    edge_faces = np.array([[fwd.get(e, -1), bwd.get(e, -1)] for e in keys], dtype=np.int64).reshape(-1, 2)
    return edges, edge_faces


# --------------------------------------------------------------------------- #
# exact mass properties of the swept body
# --------------------------------------------------------------------------- #
def _outer_sum(A: np.ndarray) -> np.ndarray:
    """sum_k a_k a_k^T for rows a_k of (..., m, 3) -> (..., 3, 3)."""
    return np.einsum("...ki,...kj->...ij", A, A)


def _edge_frames(X, normals, edges, edge_faces):
    """Per edge: start point, unit direction t, length L, frame (nA, uA) and opening angle theta.

    The wedge of an edge i->j (face A traverses i->j, face B traverses j->i) is the
    set p + s t + rho (cos(phi) nA + sin(phi) uA), 0<=s<=L, 0<=rho<=r, 0<=phi<=theta,
    where uA = t x nA is face A's outward in-plane direction across the edge.
    """
    p = X[edges[:, 0]]
    d = X[edges[:, 1]] - p
    L = np.linalg.norm(d, axis=1)
    t = d / L[:, None]
    nA = normals[edge_faces[:, 0]]
    nB = normals[edge_faces[:, 1]]
    nA = nA - np.einsum("ij,ij->i", nA, t)[:, None] * t
    nA /= np.linalg.norm(nA, axis=1)[:, None]
    uA = np.cross(t, nA)
    sin_part = np.maximum(np.einsum("ij,ij->i", nB, uA), 0.0)
    cos_part = np.einsum("ij,ij->i", nB, nA)
    theta = np.arctan2(sin_part, cos_part)
    return p, t, L, nA, uA, theta


def _face_angles(X, faces) -> np.ndarray:
    """Sum over faces of the interior polygon angle at each vertex, (nv,)."""
    total = np.zeros(X.shape[0])
    for loop in faces:
        P = X[loop]
        a = np.roll(P, 1, axis=0) - P
        b = np.roll(P, -1, axis=0) - P
        ang = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
        np.add.at(total, loop, ang)
    return total


def vertex_solid_angles(vertices, face_offsets, face_vertices) -> np.ndarray:
    """Solid angle (sr) of the outward normal cone at each vertex of a closed convex polyhedron.

    By polarity it equals the angular defect ``2 pi - sum of the face angles at the vertex``;
    the values sum to ``4 pi`` for a closed convex surface (they are the vertex-sector
    weights of the rounding: sector volume = solid angle * r^3 / 3).
    """
    X = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = _split_faces(face_offsets, face_vertices)
    if not faces:
        return np.full(X.shape[0], 4.0 * math.pi) if X.shape[0] == 1 else np.zeros(X.shape[0])
    return np.maximum(2.0 * math.pi - _face_angles(X, faces), 0.0)


def swept_mass_properties(vertices, face_offsets, face_vertices, radius):
    """Exact volume, centroid and inertia tensor (about the centroid) of ``core (+) ball(radius)``.

    Unit density.  ``vertices`` (nv,3), faces as ``face_offsets``/``face_vertices`` with loops
    counter-clockwise seen from outside, closed convex surface (a flat polygon given as two
    opposite faces is allowed).  Without faces the core must be a single point (a ball).

    Decomposition (every piece integrated in closed form):
      core      tetrahedra from a reference point to each face's fan triangles;
      slabs     prism face x [0, r] along the outward normal, per face;
      wedges    cylindrical sector (radius r, length = edge length, opening angle =
                angle between the two face normals), per edge;
      sectors   ball(r) intersected with the normal cone of each vertex, using
                int x dV = r^4/4 int_Omega n dOmega and int x x^T dV = r^5/5 int_Omega n n^T dOmega,
                with int_Omega n = 1/2 sum_arcs theta_k m_k and
                int_Omega n n^T = (Omega I + sum_arcs c_k m_k^T) / 3, where for the arc of edge
                (v,w): m_k = unit(v - w) (inward normal of the arc's great-circle plane),
                theta_k its length and c_k = int_arc n dphi.

    Returns ``(volume, centroid (3,), inertia (3,3))``.
    """
    V = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    r = float(radius)
    if not math.isfinite(r) or r < 0.0:
        raise ShapeError(f"radius must be finite and >= 0, got {radius!r}", "radius")
    faces = _split_faces(face_offsets, face_vertices)
    eye = np.eye(3)
    if not faces:
        if V.shape[0] != 1:
            raise ShapeError("a shape without faces must have exactly one vertex (a sphere)", "faces")
        vol = 4.0 / 3.0 * math.pi * r**3
        return vol, V[0].copy(), 0.4 * vol * r * r * eye

    ref = V.mean(axis=0)
    X = V - ref
    m0 = 0.0
    m1 = np.zeros(3)
    m2 = np.zeros((3, 3))

    # fan triangles of all faces
    tri = []
    tri_face = []
    for f, loop in enumerate(faces):
        for k in range(1, len(loop) - 1):
            tri.append((loop[0], loop[k], loop[k + 1]))
            tri_face.append(f)
    tri = np.asarray(tri, dtype=np.int64)
    tri_face = np.asarray(tri_face, dtype=np.int64)
    T = X[tri]  # (nt, 3, 3)
    normals = np.array([_unit(_newell(X[loop])) for loop in faces])

    # (1) core: tetrahedra (0, a, b, c)
    vol_t = np.einsum("ij,ij->i", T[:, 0], np.cross(T[:, 1], T[:, 2])) / 6.0
    s_t = T.sum(axis=1)
    m0 += vol_t.sum()
    m1 += (vol_t[:, None] * s_t).sum(axis=0) / 4.0
    m2 += np.einsum("t,tij->ij", vol_t, _outer_sum(T) + np.einsum("ti,tj->tij", s_t, s_t)) / 20.0

    # (2) face slabs: prism F x [0, r] along n
    area_t = 0.5 * np.einsum("ij,ij->i", np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), normals[tri_face])
    A_f = np.zeros(len(faces))
    P1_f = np.zeros((len(faces), 3))  # int p dA
    P2_f = np.zeros((len(faces), 3, 3))  # int p p^T dA
    np.add.at(A_f, tri_face, area_t)
    np.add.at(P1_f, tri_face, area_t[:, None] * s_t / 3.0)
    np.add.at(P2_f, tri_face, area_t[:, None, None] * (_outer_sum(T) + np.einsum("ti,tj->tij", s_t, s_t)) / 12.0)
    n = normals
    m0 += r * A_f.sum()
    m1 += (r * P1_f + 0.5 * r * r * A_f[:, None] * n).sum(axis=0)
    Pn = np.einsum("fi,fj->fij", P1_f, n)
    m2 += (
        r * P2_f + 0.5 * r * r * (Pn + np.transpose(Pn, (0, 2, 1))) + (r**3 / 3.0) * A_f[:, None, None] * np.einsum("fi,fj->fij", n, n)
    ).sum(axis=0)

    # (3) edge wedges
    edges, edge_faces = _topology(faces)
    if np.any(edge_faces < 0):
        raise ShapeError("the faces do not form a closed surface", "faces")
    p, t, L, nA, uA, theta = _edge_frames(X, normals, edges, edge_faces)
    sth, cth = np.sin(theta), np.cos(theta)
    r2, r3, r4 = r * r, r**3, r**4
    # local coordinates y = (s, c, d) with x = p + M y, M = [t, nA, uA]
    w0 = L * theta * r2 / 2.0
    y1 = np.stack([L * L / 2.0 * theta * r2 / 2.0, L * r3 / 3.0 * sth, L * r3 / 3.0 * (1.0 - cth)], axis=1)
    y2 = np.zeros((edges.shape[0], 3, 3))
    y2[:, 0, 0] = L**3 / 3.0 * theta * r2 / 2.0
    y2[:, 0, 1] = y2[:, 1, 0] = L * L / 2.0 * r3 / 3.0 * sth
    y2[:, 0, 2] = y2[:, 2, 0] = L * L / 2.0 * r3 / 3.0 * (1.0 - cth)
    y2[:, 1, 1] = L * r4 / 4.0 * (theta / 2.0 + np.sin(2.0 * theta) / 4.0)
    y2[:, 2, 2] = L * r4 / 4.0 * (theta / 2.0 - np.sin(2.0 * theta) / 4.0)
    y2[:, 1, 2] = y2[:, 2, 1] = L * r4 / 4.0 * sth * sth / 2.0
    M = np.stack([t, nA, uA], axis=2)  # columns
    My1 = np.einsum("eij,ej->ei", M, y1)
    pMy = np.einsum("ei,ej->eij", p, My1)
    m0 += w0.sum()
    m1 += (w0[:, None] * p + My1).sum(axis=0)
    m2 += (
        w0[:, None, None] * np.einsum("ei,ej->eij", p, p)
        + pMy
        + np.transpose(pMy, (0, 2, 1))
        + np.einsum("eik,ekl,ejl->eij", M, y2, M)
    ).sum(axis=0)

    # (4) vertex sectors
    omega = np.maximum(2.0 * math.pi - _face_angles(X, faces), 0.0)
    c_arc = sth[:, None] * nA + (1.0 - cth)[:, None] * uA  # int_arc n dphi
    n1 = np.zeros((X.shape[0], 3))  # int_Omega n dOmega
    Cm = np.zeros((X.shape[0], 3, 3))  # sum c_k m_k^T
    for end, sign in ((0, -1.0), (1, 1.0)):
        # at vertex edges[:,0] the unit vector towards v from the other end is -t; at edges[:,1] it is +t
        m = sign * t
        np.add.at(n1, edges[:, end], 0.5 * theta[:, None] * m)
        np.add.at(Cm, edges[:, end], np.einsum("ei,ej->eij", c_arc, m))
    nn = (omega[:, None, None] * eye + Cm) / 3.0
    nn = 0.5 * (nn + np.transpose(nn, (0, 2, 1)))
    sv0 = omega * r3 / 3.0
    sv1 = r4 / 4.0 * n1
    sv2 = r**5 / 5.0 * nn
    Xv1 = np.einsum("vi,vj->vij", X, sv1)
    m0 += sv0.sum()
    m1 += (sv0[:, None] * X + sv1).sum(axis=0)
    m2 += (sv0[:, None, None] * np.einsum("vi,vj->vij", X, X) + Xv1 + np.transpose(Xv1, (0, 2, 1)) + sv2).sum(axis=0)

    vol = float(m0)
    if vol <= 0.0:
        raise ShapeError("the shape has no volume (zero radius and flat core?)", "vertices")
    c_rel = m1 / vol
    S = m2 - vol * np.outer(c_rel, c_rel)
    S = 0.5 * (S + S.T)
    inertia = np.trace(S) * eye - S
    return vol, ref + c_rel, inertia


# --------------------------------------------------------------------------- #
# face validation / convex hull
# --------------------------------------------------------------------------- #
def _validate_faces(V: np.ndarray, faces_in, tol: float) -> list[np.ndarray]:
    """Check user faces (see module docs) and return them oriented outward (CCW from outside)."""
    nv = V.shape[0]
    size = _size(V)
    if isinstance(faces_in, (str, bytes)) or not hasattr(faces_in, "__len__"):
        raise ShapeError("faces must be a list of lists of vertex indices", "faces")
    if len(faces_in) < 2:
        raise ShapeError(f"a closed polyhedron needs at least 2 faces, got {len(faces_in)}", "faces")
    faces: list[np.ndarray] = []
    normals = []
    centres = []
    for k, f in enumerate(faces_in):
        where = f"faces[{k}]"
        try:
            raw = np.array(f)
        except (TypeError, ValueError):
            raise ShapeError("a face must be a list of vertex indices", where) from None
        if raw.ndim != 1 or raw.size == 0 or not (np.issubdtype(raw.dtype, np.integer) or np.issubdtype(raw.dtype, np.floating)):
            raise ShapeError("a face must be a list of vertex indices", where)
        if np.issubdtype(raw.dtype, np.floating) and not np.all(raw == np.round(raw)):
            raise ShapeError("vertex indices must be integers", where)
        idx = raw.astype(np.int64)
        if len(set(idx.tolist())) < 3:
            raise ShapeError(f"a face needs at least 3 distinct vertices, got {idx.tolist()}", where)
        if len(set(idx.tolist())) != idx.size:
            raise ShapeError(f"a face lists a vertex twice: {idx.tolist()}", where)
        if np.any(idx < 0) or np.any(idx >= nv):
            bad = int(idx[(idx < 0) | (idx >= nv)][0])
            raise ShapeError(f"vertex index {bad} out of range (there are {nv} vertices)", where)
        P = V[idx]
        elen = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
        if np.any(elen <= tol):
            j = int(np.argmin(elen))
            raise ShapeError(
                f"degenerate face: vertices {int(idx[j])} and {int(idx[(j + 1) % idx.size])} coincide",
                where,
            )
        N = _newell(P)
        area = 0.5 * float(np.linalg.norm(N))
        if area <= tol * size:
            raise ShapeError(f"degenerate face: zero area ({area:.3g} m2); are its vertices collinear?", where)
        n = N / (2.0 * area)
        c = P.mean(axis=0)
        dev = np.abs((P - c) @ n)
        if dev.max() > tol:
            j = int(np.argmax(dev))
            raise ShapeError(
                f"face is not planar: vertex {int(idx[j])} lies {dev.max():.3g} m off the face plane "
                f"(tolerance {tol:.3g} m)",
                where,
            )
        # convex, simple loop: every turn to the left and total turning 2 pi
        a = P - np.roll(P, 1, axis=0)
        b = np.roll(P, -1, axis=0) - P
        turn_sin = (np.cross(a, b) @ n) / np.linalg.norm(a, axis=1)  # distance-like
        if turn_sin.min() < -tol:
            j = int(np.argmin(turn_sin))
            raise ShapeError(f"face is not a convex polygon (reflex corner at vertex {int(idx[j])})", where)
        turning = np.arctan2(np.cross(a, b) @ n, np.einsum("ij,ij->i", a, b)).sum()
        if abs(turning - 2.0 * math.pi) > 1e-6:
            raise ShapeError("face loop is not a simple polygon (it winds more than once)", where)
        faces.append(idx)
        normals.append(n)
        centres.append(c)

    used = np.unique(np.concatenate(faces))
    if used.size != nv:
        missing = sorted(set(range(nv)) - set(used.tolist()))
        raise ShapeError(f"vertex {missing[0]} is not used by any face", f"vertices[{missing[0]}]")

    # orientation: outward = the vertex mean (interior for a convex solid) lies behind the plane
    mean = V.mean(axis=0)
    state = np.zeros(len(faces), dtype=np.int8)  # 0 unknown, 1 fixed
    for k in range(len(faces)):
        d = float(normals[k] @ (mean - centres[k]))
        if d > tol:
            faces[k] = faces[k][::-1].copy()
            normals[k] = -normals[k]
            state[k] = 1
        elif d < -tol:
            state[k] = 1
    if not np.all(state):
        # flat (or nearly flat) shape: orient by consistency across shared edges
        edge_to_faces: dict[tuple[int, int], list[int]] = {}
        for k, loop in enumerate(faces):
            for j in range(loop.size):
                a_, b_ = int(loop[j]), int(loop[(j + 1) % loop.size])
                edge_to_faces.setdefault((min(a_, b_), max(a_, b_)), []).append(k)

        def directed(k):
            loop = faces[k]
            return {(int(loop[j]), int(loop[(j + 1) % loop.size])) for j in range(loop.size)}

        if not np.any(state):
            state[0] = 1
        stack = [k for k in range(len(faces)) if state[k]]
        while stack:
            k = stack.pop()
            dk = directed(k)
            for a_, b_ in dk:
                for g in edge_to_faces[(min(a_, b_), max(a_, b_))]:
                    if state[g]:
                        continue
                    if (a_, b_) in directed(g):
                        faces[g] = faces[g][::-1].copy()
                        normals[g] = -normals[g]
                    state[g] = 1
                    stack.append(g)
            if not stack and not np.all(state):
                k0 = int(np.nonzero(state == 0)[0][0])
                state[k0] = 1
                stack.append(k0)

    # convexity of the whole set: every vertex on or behind every face plane
    for k in range(len(faces)):
        d = (V - centres[k]) @ normals[k]
        j = int(np.argmax(d))
        if d[j] > tol:
            raise ShapeError(
                f"shape is not convex: vertex {j} lies {d[j]:.3g} m in front of the plane of this face",
                f"faces[{k}]",
            )

    # closed, consistently oriented surface: every edge in exactly two faces, once each way
    seen: dict[tuple[int, int], int] = {}
    for k, loop in enumerate(faces):
        for j in range(loop.size):
            e = (int(loop[j]), int(loop[(j + 1) % loop.size]))
            if e in seen:
                raise ShapeError(
                    f"edge ({e[0]}, {e[1]}) is shared by more than two faces or by faces with "
                    f"inconsistent orientation (also in faces[{seen[e]}])",
                    f"faces[{k}]",
                )
            seen[e] = k
    for e, k in seen.items():
        if (e[1], e[0]) not in seen:
            raise ShapeError(
                f"edge ({min(e)}, {max(e)}) belongs to only one face: the faces do not close the surface",
                f"faces[{k}]",
            )
    n_edges = len(seen) // 2
    if nv - n_edges + len(faces) != 2:
        raise ShapeError(
            f"faces do not form one closed convex surface (V - E + F = {nv - n_edges + len(faces)}, expected 2)",
            "faces",
        )
    return faces


def _hull2d(x: np.ndarray, y: np.ndarray, idx: np.ndarray, tol: float) -> list[int]:
    """Strict convex hull of 2-D points, CCW, as indices from ``idx``.

    A point closer than ``tol`` to the chord joining its hull neighbours is dropped.
    """
    order = np.lexsort((y, x))
    pts = [(float(x[i]), float(y[i]), int(idx[i])) for i in order]

    def cross(o, a, b):
        # (a - o) x (b - o) minus tol * |b - o|: <= 0 when a is not clearly left of the chord o->b
        bx, by = b[0] - o[0], b[1] - o[1]
        return (a[0] - o[0]) * by - (a[1] - o[1]) * bx - tol * math.hypot(bx, by)

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0.0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0.0:
            upper.pop()
        upper.append(p)
    loop = lower[:-1] + upper[:-1]
    return [p[2] for p in loop]


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = _unit(np.cross(n, a))
    e2 = np.cross(n, e1)
    return e1, e2


def _hull_faces(P: np.ndarray, tol: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """Convex hull of points with coplanar triangles merged: (kept point indices, faces on kept indices)."""
    from scipy.spatial import ConvexHull

    size = _size(P)
    c = P.mean(axis=0)
    X = P - c
    _, _, Vt = np.linalg.svd(X, full_matrices=False)
    if Vt.shape[0] < 3 or np.max(np.abs(X @ Vt[-1])) <= tol:
        # flat point set: a two-sided convex polygon
        line = Vt[0]
        off_line = np.linalg.norm(X - np.outer(X @ line, line), axis=1)
        if Vt.shape[0] < 2 or off_line.max() <= tol:
            raise ShapeError("the vertices are collinear (or coincide): no polyhedron", "vertices")
        n = Vt[2]
        n = n if n[int(np.argmax(np.abs(n)))] > 0 else -n
        e1, e2 = _plane_basis(n)
        loop = _hull2d(X @ e1, X @ e2, np.arange(P.shape[0]), tol)
        loops = [loop, loop[::-1]]
    else:
        try:
            hull = ConvexHull(P)
        except Exception as exc:  # scipy.spatial.QhullError
            raise ShapeError(f"convex hull failed: {exc}", "vertices") from None
        simp = hull.simplices
        eq = hull.equations  # outward unit normal, offset: n.x + d <= 0 inside
        merge_tol = max(tol * MERGE_REL_TOL / REL_TOL, 0.0)
        group = -np.ones(simp.shape[0], dtype=np.int64)
        groups = []
        for s in range(simp.shape[0]):
            if group[s] >= 0:
                continue
            g = len(groups)
            group[s] = g
            members = [s]
            stack = [s]
            ns, ds = eq[s, :3], eq[s, 3]
            while stack:
                cur = stack.pop()
                for nb in hull.neighbors[cur]:
                    if nb < 0 or group[nb] >= 0:
                        continue
                    if eq[nb, :3] @ ns <= 0.0:
                        continue
                    if np.max(np.abs(P[simp[nb]] @ ns + ds)) <= merge_tol:
                        group[nb] = g
                        members.append(int(nb))
                        stack.append(int(nb))
            groups.append((members, ns))
        loops = []
        cands = []
        for members, ns in groups:
            cand = np.unique(simp[members].reshape(-1))
            e1, e2 = _plane_basis(ns)
            Y = P[cand] - P[cand].mean(axis=0)
            loops.append(_hull2d(Y @ e1, Y @ e2, cand, tol))
            cands.append(cand)
        # a point is a polytope vertex only if it is a strict corner of every face it touches
        nonextreme = set()
        for cand, loop in zip(cands, loops):
            nonextreme.update(set(cand.tolist()) - set(loop))
        loops = [[v for v in loop if v not in nonextreme] for loop in loops]
    kept = np.array(sorted({v for loop in loops for v in loop}), dtype=np.int64)
    remap = -np.ones(P.shape[0], dtype=np.int64)
    remap[kept] = np.arange(kept.size)
    faces = [remap[np.asarray(loop, dtype=np.int64)] for loop in loops]
    return kept, faces


# --------------------------------------------------------------------------- #
# principal frame and Shape assembly
# --------------------------------------------------------------------------- #
def _principal_frame(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, moments): columns of R are the body axes in input coordinates (det R = +1)."""
    tr = float(np.trace(J))
    off = np.abs(J - np.diag(np.diag(J)))
    if off.max() < DIAG_REL_TOL * abs(tr):
        return np.eye(3), np.diag(J).copy()
    w, Q = np.linalg.eigh(J)
    Q = Q.copy()
    for k in range(2):
        j = int(np.argmax(np.abs(Q[:, k])))
        if Q[j, k] < 0:
            Q[:, k] = -Q[:, k]
    Q[:, 2] = np.cross(Q[:, 0], Q[:, 1])
    Q /= np.linalg.norm(Q, axis=0)
    return Q, w


def _assemble(name, kind, radius, body_vertices, faces, volume, inertia, frame_rotation, frame_offset) -> Shape:
    offsets, fv = _pack_faces(faces)
    edges, edge_faces = _topology(faces)
    if faces:
        normals = np.array([_unit(_newell(body_vertices[f])) for f in faces])
    else:
        normals = np.zeros((0, 3))
    return Shape(
        name=str(name),
        kind=kind,
        radius=float(radius),
        vertices=_frozen(body_vertices, np.float64).reshape(-1, 3),
        edges=_frozen(edges, np.int64).reshape(-1, 2),
        face_offsets=_frozen(offsets, np.int64),
        face_vertices=_frozen(fv, np.int64),
        face_normals=_frozen(normals, np.float64).reshape(-1, 3),
        edge_faces=_frozen(edge_faces, np.int64).reshape(-1, 2),
        volume=float(volume),
        inertia_unit=_frozen(inertia, np.float64),
        frame_rotation=_frozen(frame_rotation, np.float64),
        frame_offset=_frozen(frame_offset, np.float64),
    )


_IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])

# box vertex k has signs (x, y, z) below; faces CCW seen from outside
_BOX_SIGNS = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)
_BOX_FACES = [[0, 4, 7, 3], [1, 2, 6, 5], [0, 1, 5, 4], [3, 7, 6, 2], [0, 3, 2, 1], [4, 5, 6, 7]]  # -x +x -y +y -z +z


def box_shape(name: str, size, radius: float) -> Shape:
    """Rounded box of OUTER size ``size`` (3,) along body x, y, z; core half-extents ``size/2 - radius``.

    8 vertices (``signs * half``, index bits as in ``_BOX_SIGNS``), 12 edges, 6 quad faces in the
    order -x, +x, -y, +y, -z, +z.
    """
    r = _check_radius(radius)
    s = _as_vec3(size, "size")
    for k in range(3):
        if not s[k] > 0.0:
            raise ShapeError(f"size[{k}] must be > 0 m, got {s[k]!r}", "size")
    half = s / 2.0 - r
    for k in range(3):
        if not half[k] > 0.0:
            raise ShapeError(
                f"box too small for its radius: size[{k}] = {s[k]:.6g} m must exceed 2 * radius = {2 * r:.6g} m",
                "size",
            )
    V = _BOX_SIGNS * half
    faces = [np.array(f, dtype=np.int64) for f in _BOX_FACES]
    offsets, fv = _pack_faces(faces)
    vol, _, J = swept_mass_properties(V, offsets, fv, r)
    return _assemble(name, "box", r, V, faces, vol, np.diag(J).copy(), _IDENTITY_Q, np.zeros(3))


def sphere_shape(name: str, radius: float) -> Shape:
    """Ball of radius ``radius``: one vertex at the origin, no edges, no faces."""
    r = _check_radius(radius)
    vol = 4.0 / 3.0 * math.pi * r**3
    moment = 0.4 * vol * r * r
    return _assemble(name, "sphere", r, np.zeros((1, 3)), [], vol, np.full(3, moment), _IDENTITY_Q, np.zeros(3))


def polyhedron_shape(name: str, vertices, faces=None, radius: float | None = None) -> Shape:
    """Convex rounded polyhedron.

    ``faces=None``: the convex hull of ``vertices`` with coplanar hull triangles merged into convex
    polygons; points that are not hull corners are dropped.  With ``faces``: each loop is validated
    (>= 3 distinct in-range indices, non-zero area, planar, convex polygon) and the set must be convex
    and closed; loops are re-oriented outward where needed.  The result is moved to the centre of
    mass and rotated to the principal axes (input axes kept when the inertia is already diagonal);
    ``input_point = frame_offset + R(frame_rotation) @ body_point``.
    """
    if radius is None:
        raise ShapeError("radius is required", "radius")
    r = _check_radius(radius)
    P = _as_points(vertices, "vertices", min_count=3)
    size = _size(P)
    if not size > 0.0:
        raise ShapeError("all vertices coincide", "vertices")
    tol = REL_TOL * size
    if faces is None:
        kept, loops = _hull_faces(P, tol)
        V = P[kept]
    else:
        V = P
        loops = faces
    oriented = _validate_faces(V, loops, tol)
    offsets, fv = _pack_faces(oriented)
    vol, c, J = swept_mass_properties(V, offsets, fv, r)
    R, moments = _principal_frame(J)
    body = (V - c) @ R
    q = matrix_to_quat(R) if not np.array_equal(R, np.eye(3)) else _IDENTITY_Q
    return _assemble(name, "polyhedron", r, body, oriented, vol, moments, q, c)


def rectangle_shape(name: str, origin, u, v, radius: float) -> Shape:
    """Thin rounded plate ``origin + s u + t v`` (0 <= s, t <= 1), used for fixed supports.

    Vertices are relative to the rectangle centre, in world axes: centre -/+ u/2 -/+ v/2 in the order
    (0,0), (1,0), (1,1), (0,1) of (s,t); 4 edges; face 0 has normal +n, face 1 has -n
    (n = u x v / |u x v|).  frame_offset = centre (world), identity rotation, volume 0, inertia zeros.
    """
    r = _check_radius(radius)
    o = _as_vec3(origin, "origin")
    uu = _as_vec3(u, "u")
    vv = _as_vec3(v, "v")
    lu, lv = float(np.linalg.norm(uu)), float(np.linalg.norm(vv))
    if lu == 0.0:
        raise ShapeError("u must be a non-zero vector", "u")
    if lv == 0.0:
        raise ShapeError("v must be a non-zero vector", "v")
    cr = float(np.linalg.norm(np.cross(uu, vv)))
    if cr <= REL_TOL * lu * lv:
        raise ShapeError("v must not be parallel to u", "v")
    centre = o + 0.5 * (uu + vv)
    V = np.array([-uu - vv, uu - vv, uu + vv, -uu + vv]) * 0.5
    faces = [np.array([0, 1, 2, 3], dtype=np.int64), np.array([3, 2, 1, 0], dtype=np.int64)]
    return _assemble(name, "rectangle", r, V, faces, 0.0, np.zeros(3), _IDENTITY_Q, centre)


def scaled_shape(shape: Shape, factor: float, name: str | None = None) -> Shape:
    """The shape scaled by ``factor`` (> 0) about the origin of its input frame: core vertices,
    radius and centre of mass times ``factor``, volume times ``factor**3``, inertia per unit
    density times ``factor**5`` (exact: every piece of the swept body scales alike); same
    topology, normals and principal axes."""
    f = float(factor)
    if not (math.isfinite(f) and f > 0.0):
        raise ShapeError(f"a positive finite scale factor, found {factor!r}", "scale")
    if shape.kind in ("rectangle", "surface"):
        raise ShapeError(f"a free-body shape to scale, found a {shape.kind}", "")
    return Shape(
        name=str(shape.name if name is None else name), kind=shape.kind, radius=shape.radius * f,
        vertices=_frozen(np.asarray(shape.vertices) * f, np.float64).reshape(-1, 3),
        edges=shape.edges, face_offsets=shape.face_offsets, face_vertices=shape.face_vertices,
        face_normals=shape.face_normals, edge_faces=shape.edge_faces,
        volume=shape.volume * f ** 3,
        inertia_unit=_frozen(np.asarray(shape.inertia_unit) * f ** 5, np.float64),
        frame_rotation=shape.frame_rotation,
        frame_offset=_frozen(np.asarray(shape.frame_offset) * f, np.float64),
    )

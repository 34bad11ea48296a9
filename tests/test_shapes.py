"""Tests for dembox.shapes: geometry, topology and exact mass properties of spheropolyhedra.

Reference values are computed here independently of the module (closed forms, scipy's
ConvexHull, a quasi-Monte-Carlo integration), never by calling the module's integrators.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull
from scipy.stats import qmc

from dembox.shapes import (
    Shape,
    ShapeError,
    box_shape,
    matrix_to_quat,
    polyhedron_shape,
    quat_from_euler_deg,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    rectangle_shape,
    sphere_shape,
    swept_mass_properties,
    vertex_solid_angles,
)

PI = math.pi
CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
# faces of CUBE (vertex index = 4*(x>0) + 2*(y>0) + (z>0)), CCW from outside
CUBE_FACES = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
TETRA = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 1.1, 0.0], [0.3, 0.4, 0.9]])


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_to_matrix(q / np.linalg.norm(q))


# --------------------------------------------------------------------------- #
# independent references
# --------------------------------------------------------------------------- #
def rounded_box_reference(outer, r):
    """Volume and principal moments of a rounded box, summed piece by piece in closed form.

    core box + 3 pairs of face slabs + 12 quarter cylinders + 8 sphere octants, each with its
    own offset from the centre (parallel-axis terms written out explicitly).
    """
    a, b, c = (float(s) - 2.0 * r for s in outer)  # full core dimensions
    dims = (a, b, c)
    vol = 0.0
    I = np.zeros(3)

    def add_box(m, lx, ly, lz, cx, cy, cz):
        nonlocal vol
        vol += m
        I[0] += m * (ly**2 + lz**2) / 12.0 + m * (cy**2 + cz**2)
        I[1] += m * (lx**2 + lz**2) / 12.0 + m * (cx**2 + cz**2)
        I[2] += m * (lx**2 + ly**2) / 12.0 + m * (cx**2 + cy**2)

    add_box(a * b * c, a, b, c, 0, 0, 0)
    for s in (-1, 1):  # face slabs, thickness r
        add_box(r * b * c, r, b, c, s * (a + r) / 2, 0, 0)
        add_box(a * r * c, a, r, c, 0, s * (b + r) / 2, 0)
        add_box(a * b * r, a, b, r, 0, 0, s * (c + r) / 2)

    # quarter cylinder of radius r, length L, axis along axis k at transverse offsets (p, q) > 0
    # (pointing outwards): m = pi r^2 L / 4, first moment per transverse axis m*4r/(3pi),
    # int rho^2 = m r^2 / 2 (so int y'^2 = int z'^2 = m r^2 / 4), int s^2 = m L^2 / 12.
    for k in range(3):
        L = dims[k]
        i, j = [ax for ax in range(3) if ax != k]
        p, q = dims[i] / 2.0, dims[j] / 2.0
        m = PI * r * r * L / 4.0
        lever = m * 4.0 * r / (3.0 * PI)
        for _ in range(4):  # the four signs give the same moments
            vol += m
            I[k] += m * (p * p + q * q) + 2.0 * (p + q) * lever + m * r * r / 2.0
            I[i] += m * L * L / 12.0 + m * q * q + 2.0 * q * lever + m * r * r / 4.0
            I[j] += m * L * L / 12.0 + m * p * p + 2.0 * p * lever + m * r * r / 4.0

    # sphere octant at corner (hx, hy, hz): m = pi r^3 / 6, int x' = pi r^4 / 16,
    # int x'^2 = (4 pi r^5 / 15) / 8 (an eighth of the ball's)
    h = [a / 2.0, b / 2.0, c / 2.0]
    m = PI * r**3 / 6.0
    first = PI * r**4 / 16.0
    second = 4.0 * PI * r**5 / 15.0 / 8.0
    for _ in range(8):
        vol += m
        for k in range(3):
            i, j = [ax for ax in range(3) if ax != k]
            I[k] += m * (h[i] ** 2 + h[j] ** 2) + 2.0 * (h[i] + h[j]) * first + 2.0 * second
    return vol, I


def hull_steiner_volume(points, r):
    """Steiner formula V0 + A r + M r^2 + 4/3 pi r^3 from scipy's triangulated hull.

    M = sum over hull edges of length * exterior dihedral angle / 2; coplanar triangle pairs
    contribute zero, so the triangulation does not matter.
    """
    hull = ConvexHull(points)
    normals = hull.equations[:, :3]
    M = 0.0
    for s, simplex in enumerate(hull.simplices):
        for k, nb in enumerate(hull.neighbors[s]):
            if nb < s:
                continue
            edge = [v for i, v in enumerate(simplex) if i != k]  # neighbour k is opposite vertex k
            L = np.linalg.norm(points[edge[0]] - points[edge[1]])
            ang = math.acos(max(-1.0, min(1.0, float(normals[s] @ normals[nb]))))
            M += L * ang / 2.0
    return hull.volume + hull.area * r + M * r * r + 4.0 / 3.0 * PI * r**3, hull


def rounded_polygon_moments_2d(P, rho):
    """Area, first and second moments (about the origin) of the 2-D parallel body P (+) disk(rho).

    P: (n, 2) convex polygon, counter-clockwise.  Pieces: the polygon (triangle fan), one
    rectangle of width rho on each edge, one circular sector at each vertex (its opening angle
    is the exterior angle there, measured between the adjacent edge normals).
    """
    n = len(P)
    a, s1, s2 = 0.0, np.zeros(2), np.zeros((2, 2))
    for k in range(1, n - 1):  # polygon
        T = np.array([P[0], P[k], P[k + 1]])
        e1, e2 = T[1] - T[0], T[2] - T[0]
        A = 0.5 * (e1[0] * e2[1] - e1[1] * e2[0])
        s = T.sum(axis=0)
        a += A
        s1 += A * s / 3.0
        s2 += A / 12.0 * (T.T @ T + np.outer(s, s))
    normal_angle = []
    for k in range(n):  # edge rectangles p + s t + u m, 0 <= s <= L, 0 <= u <= rho
        p, q = P[k], P[(k + 1) % n]
        L = float(np.linalg.norm(q - p))
        t = (q - p) / L
        m = np.array([t[1], -t[0]])  # outward for a CCW polygon
        normal_angle.append(math.atan2(m[1], m[0]))
        B = np.column_stack([t, m])
        y1 = np.array([L * L * rho / 2.0, L * rho * rho / 2.0])
        y2 = np.array([[L**3 * rho / 3.0, L * L * rho * rho / 4.0], [L * L * rho * rho / 4.0, L * rho**3 / 3.0]])
        w = L * rho
        a += w
        s1 += w * p + B @ y1
        s2 += w * np.outer(p, p) + np.outer(p, B @ y1) + np.outer(B @ y1, p) + B @ y2 @ B.T
    for k in range(n):  # vertex sectors between the normals of edge k-1 and edge k
        p = P[k]
        f0 = normal_angle[k - 1]
        f1 = f0 + (normal_angle[k] - f0) % (2 * PI)
        w = (f1 - f0) * rho**2 / 2.0
        c1 = rho**3 / 3.0 * np.array([math.sin(f1) - math.sin(f0), math.cos(f0) - math.cos(f1)])
        cc = (f1 - f0) / 2.0 + (math.sin(2 * f1) - math.sin(2 * f0)) / 4.0
        ss = (f1 - f0) / 2.0 - (math.sin(2 * f1) - math.sin(2 * f0)) / 4.0
        cs = (math.sin(f1) ** 2 - math.sin(f0) ** 2) / 2.0
        c2 = rho**4 / 4.0 * np.array([[cc, cs], [cs, ss]])
        a += w
        s1 += w * p + c1
        s2 += w * np.outer(p, p) + np.outer(p, c1) + np.outer(c1, p) + c2
    return a, s1, s2


def rounded_prism_reference(P2, H, r, n_gauss=48):
    """Volume, centroid, inertia of (polygon P2 x [-H/2, H/2]) (+) ball(r) by slicing along z.

    For |z| <= H/2 the slice is P2 (+) disk(r); on the caps z = +-(H/2 + r sin(phi)) it is
    P2 (+) disk(r cos(phi)).  Each slice is integrated exactly in 2-D and the z-integral by
    Gauss-Legendre (exact for the polynomial middle part; the cap integrand is a trigonometric
    polynomial in phi, so 48 nodes reach rounding error).
    """
    m0, m1, m2 = 0.0, np.zeros(3), np.zeros((3, 3))

    def add(weight, z, rho):
        nonlocal m0
        a, s1, s2 = rounded_polygon_moments_2d(P2, rho)
        m0 += weight * a
        m1[:2] += weight * s1
        m1[2] += weight * z * a
        m2[:2, :2] += weight * s2
        m2[:2, 2] += weight * z * s1
        m2[2, :2] += weight * z * s1
        m2[2, 2] += weight * z * z * a

    x, w = np.polynomial.legendre.leggauss(3)
    for xi, wi in zip(x, w):
        add(wi * H / 2.0, xi * H / 2.0, r)
    x, w = np.polynomial.legendre.leggauss(n_gauss)
    for xi, wi in zip(x, w):
        phi = (xi + 1.0) * PI / 4.0
        for sign in (-1.0, 1.0):
            add(wi * PI / 4.0 * r * math.cos(phi), sign * (H / 2.0 + r * math.sin(phi)), r * math.cos(phi))
    c = m1 / m0
    S = m2 - m0 * np.outer(c, c)
    return m0, c, np.trace(S) * np.eye(3) - S


def _dist_to_shape(X, s: Shape):
    """Distance from points X to the core polyhedron of shape s (0 inside)."""
    V = s.vertices
    inside = np.ones(len(X), dtype=bool)
    best = np.full(len(X), np.inf)
    for f in range(s.nf):
        loop = s.face(f)
        n = s.face_normals[f]
        d = (X - V[loop[0]]) @ n
        inside &= d <= 0.0
        proj = X - d[:, None] * n
        over_face = np.ones(len(X), dtype=bool)
        for k in range(len(loop)):
            a, b = V[loop[k]], V[loop[(k + 1) % len(loop)]]
            over_face &= (np.cross(b - a, proj - a) @ n) >= 0.0
        best = np.where(over_face & (d > 0.0), np.minimum(best, d), best)
    for i, j in s.edges:
        a, ab = V[i], V[j] - V[i]
        t = np.clip(((X - a) @ ab) / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(X - a - t[:, None] * ab, axis=1))
    return np.where(inside, 0.0, best)


def qmc_mass_properties(s: Shape, m=18, seed=7):
    """Scrambled-Sobol estimate (2**m points) of volume, centroid, inertia of the swept body."""
    lo = s.vertices.min(axis=0) - s.radius
    hi = s.vertices.max(axis=0) + s.radius
    X = qmc.Sobol(3, scramble=True, seed=seed).random_base2(m) * (hi - lo) + lo
    box = float(np.prod(hi - lo))
    hit = _dist_to_shape(X, s) <= s.radius
    Y = X[hit]
    vol = box * hit.mean()
    c = Y.mean(axis=0)
    D = Y - c
    S = box / len(X) * (D.T @ D)
    return vol, c, np.trace(S) * np.eye(3) - S


# --------------------------------------------------------------------------- #
# quaternions
# --------------------------------------------------------------------------- #
from conftest import rx, ry, rz  # noqa: E402  (reference rotation matrices)


def test_quaternion_conventions():
    # 90 deg about z: body x -> world y (world = R @ body)
    q = np.array([math.cos(PI / 4), 0, 0, math.sin(PI / 4)])
    assert np.allclose(quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # Euler order: Rz(az) @ Ry(ay) @ Rx(ax)
    ax, ay, az = 10.0, -35.0, 120.0
    R = rz(math.radians(az)) @ ry(math.radians(ay)) @ rx(math.radians(ax))
    assert np.allclose(quat_to_matrix(quat_from_euler_deg(ax, ay, az)), R, atol=1e-14)
    # world x first, then world y: y --Rx(90)--> z --Ry(90)--> x
    assert np.allclose(quat_to_matrix(quat_from_euler_deg(90, 90, 0)) @ [0, 1, 0], [1, 0, 0], atol=1e-14)
    assert np.allclose(quat_normalize([2.0, 0, 0, 0]), [1, 0, 0, 0])
    with pytest.raises(ValueError):
        quat_normalize([0, 0, 0, 0])


@settings(max_examples=40, derandomize=True, deadline=None)
@given(st.integers(0, 2**31))
def test_quaternion_algebra(seed):
    rng = np.random.default_rng(seed)
    a = quat_normalize(rng.normal(size=4))
    b = quat_normalize(rng.normal(size=4))
    Ra, Rb = quat_to_matrix(a), quat_to_matrix(b)
    assert np.allclose(Ra @ Ra.T, np.eye(3), atol=1e-13)
    assert np.isclose(np.linalg.det(Ra), 1.0, atol=1e-13)
    assert np.allclose(quat_to_matrix(quat_multiply(a, b)), Ra @ Rb, atol=1e-13)
    back = matrix_to_quat(Ra)
    assert back[0] >= 0.0
    assert np.allclose(back, a if a[0] >= 0 else -a, atol=1e-12)


# --------------------------------------------------------------------------- #
# box and sphere
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("r", [0.001, 0.003])
def test_rounded_box_matches_closed_form(r):
    outer = (0.031, 0.015, 0.008)
    s = box_shape("brick", outer, r)
    vol, I = rounded_box_reference(outer, r)
    # the module's decomposition is exact: only rounding error remains (~1e-15); 1e-6 is
    # far inside the 0.1 % the issue requires and far above float noise
    assert s.volume == pytest.approx(vol, rel=1e-9)
    assert np.allclose(s.inertia_unit, I, rtol=1e-9, atol=0)
    assert s.kind == "box" and s.nv == 8 and s.ne == 12 and s.nf == 6
    assert np.all(np.diff(s.face_offsets) == 4)
    assert np.allclose(np.abs(s.vertices), np.array(outer) / 2 - r)
    assert np.array_equal(s.frame_rotation, [1, 0, 0, 0]) and np.array_equal(s.frame_offset, [0, 0, 0])
    assert s.circumradius == pytest.approx(np.linalg.norm(np.array(outer) / 2 - r) + r)
    # also the simple total-volume formula
    a, b, c = (x - 2 * r for x in outer)
    v2 = a * b * c + 2 * r * (a * b + b * c + c * a) + PI * r * r * (a + b + c) + 4 / 3 * PI * r**3
    assert s.volume == pytest.approx(v2, rel=1e-12)


def test_box_topology_and_normals():
    s = box_shape("b", (3.0, 2.0, 1.0), 0.1)
    check_topology(s)
    axes = np.vstack([np.eye(3), -np.eye(3)])
    for n in s.face_normals:
        assert np.min(np.linalg.norm(axes - n, axis=1)) < 1e-15


def test_sphere():
    r = 0.0125
    s = sphere_shape("ball", r)
    vol = 4.0 / 3.0 * PI * r**3
    assert s.volume == pytest.approx(vol, rel=1e-14)
    assert np.allclose(s.inertia_unit, 0.4 * vol * r * r, rtol=1e-14)
    assert s.vertices.shape == (1, 3) and np.all(s.vertices == 0)
    assert s.edges.shape == (0, 2) and s.edges.dtype == np.int64
    assert s.edge_faces.shape == (0, 2)
    assert s.face_offsets.tolist() == [0] and s.face_vertices.shape == (0,)
    assert s.face_normals.shape == (0, 3)
    assert s.nf == 0 and s.ne == 0 and s.nv == 1 and s.circumradius == r
    v, c, J = swept_mass_properties(np.zeros((1, 3)), [0], [], r)
    assert v == pytest.approx(vol) and np.allclose(J, 0.4 * vol * r * r * np.eye(3))


# --------------------------------------------------------------------------- #
# topology checks shared by several tests
# --------------------------------------------------------------------------- #
def check_topology(s: Shape):
    assert s.vertices.dtype == np.float64 and s.vertices.shape == (s.nv, 3)
    for arr in (s.edges, s.face_offsets, s.face_vertices, s.edge_faces):
        assert arr.dtype == np.int64
    assert not s.vertices.flags.writeable
    assert np.all(s.edges[:, 0] < s.edges[:, 1])
    assert len({tuple(e) for e in s.edges.tolist()}) == s.ne
    # Euler characteristic of a closed convex surface
    assert s.nv - s.ne + s.nf == 2
    # edge_faces[k] = (face traversing i->j, face traversing j->i)
    for k, (i, j) in enumerate(s.edges):
        fa, fb = s.edge_faces[k]
        la, lb = s.face(fa).tolist(), s.face(fb).tolist()
        assert any(la[m] == i and la[(m + 1) % len(la)] == j for m in range(len(la)))
        assert any(lb[m] == j and lb[(m + 1) % len(lb)] == i for m in range(len(lb)))
    # outward normals, right-hand rule, all vertices behind every face plane
    size = np.ptp(s.vertices, axis=0).max()
    for f in range(s.nf):
        P = s.vertices[s.face(f)]
        n = s.face_normals[f]
        assert np.isclose(np.linalg.norm(n), 1.0)
        newell = np.cross(P, np.roll(P, -1, axis=0)).sum(axis=0)
        assert newell @ n > 0
        assert np.max((s.vertices - P[0]) @ n) < 1e-9 * size


# --------------------------------------------------------------------------- #
# polyhedra
# --------------------------------------------------------------------------- #
def test_box_as_points_same_as_box_shape():
    outer, r = np.array([0.031, 0.015, 0.008]), 0.001
    ref = box_shape("b", outer, r)
    pts = CUBE * (outer / 2 - r)
    s = polyhedron_shape("p", pts, radius=r)
    assert s.kind == "polyhedron"
    assert s.nf == 6 and s.ne == 12 and s.nv == 8
    assert np.all(np.diff(s.face_offsets) == 4)  # quads, no diagonal edges
    assert np.array_equal(s.frame_rotation, [1.0, 0.0, 0.0, 0.0])
    assert np.allclose(s.frame_offset, 0.0, atol=1e-15)
    assert s.volume == pytest.approx(ref.volume, rel=1e-12)
    assert np.allclose(s.inertia_unit, ref.inertia_unit, rtol=1e-12)  # same order: x, y, z kept
    assert np.allclose(s.vertices, pts, atol=1e-15)
    check_topology(s)


def test_hull_drops_interior_and_non_corner_points():
    extra = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 1], [0.3, -1, 0.2], [1, 1, 0], [0.5, 0.5, 1], [0.2, 0.1, -0.3]])
    pts = np.vstack([extra, CUBE]) * [2.0, 1.0, 0.5]  # interior, face, edge points + corners
    s = polyhedron_shape("c", pts, radius=0.05)
    assert s.nv == 8 and s.ne == 12 and s.nf == 6
    assert np.allclose(np.abs(s.vertices), [2.0, 1.0, 0.5])
    ref = box_shape("b", (4.1, 2.1, 1.1), 0.05)
    assert s.volume == pytest.approx(ref.volume, rel=1e-12)
    assert np.allclose(s.inertia_unit, ref.inertia_unit, rtol=1e-12)


def test_faces_given_are_oriented_outward():
    faces = [f if k % 2 else f[::-1] for k, f in enumerate(CUBE_FACES)]  # half of them inward
    s = polyhedron_shape("c", CUBE, faces=faces, radius=0.2)
    check_topology(s)
    ref = box_shape("b", (2.4, 2.4, 2.4), 0.2)
    assert s.volume == pytest.approx(ref.volume, rel=1e-12)
    assert np.allclose(s.inertia_unit, ref.inertia_unit, rtol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotated_translated_box_invariance(seed):
    rng = np.random.default_rng(seed)
    half, r = np.array([0.02, 0.011, 0.005]), 0.002
    ref = box_shape("b", 2 * (half + r), r)
    R0, t0 = random_rotation(rng), rng.normal(size=3)
    pts = CUBE * half @ R0.T + t0
    s = polyhedron_shape("p", pts, radius=r)
    assert s.nf == 6 and s.ne == 12
    assert s.volume == pytest.approx(ref.volume, rel=1e-12)
    # distinct moments: principal frame recovered, sorted ascending
    assert np.allclose(s.inertia_unit, np.sort(ref.inertia_unit), rtol=1e-9)
    assert np.allclose(s.frame_offset, t0, atol=1e-14)  # the centroid of a box is its centre
    R = quat_to_matrix(s.frame_rotation)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(s.frame_offset + s.vertices @ R.T, pts, atol=1e-14)  # input = offset + R body
    check_topology(s)


def test_tetrahedron_rotation_invariance_and_frames():
    r = 0.1
    base = polyhedron_shape("t", TETRA, radius=r)
    rng = np.random.default_rng(11)
    for _ in range(3):
        R0, t0 = random_rotation(rng), rng.normal(size=3) * 5
        pts = TETRA @ R0.T + t0
        s = polyhedron_shape("t", pts, radius=r)
        assert s.volume == pytest.approx(base.volume, rel=1e-12)
        assert np.allclose(s.inertia_unit, base.inertia_unit, rtol=1e-10)
        assert np.allclose(s.frame_offset, R0 @ base.frame_offset + t0, atol=1e-12)
        R = quat_to_matrix(s.frame_rotation)
        assert np.allclose(s.frame_offset + s.vertices @ R.T, pts, atol=1e-12)
        # centroid = frame_offset, i.e. in body coordinates the centroid is 0 and the inertia diagonal
        v, c, J = swept_mass_properties(s.vertices, s.face_offsets, s.face_vertices, r)
        assert np.allclose(c, 0.0, atol=1e-14)
        assert np.allclose(J, np.diag(s.inertia_unit), rtol=0, atol=1e-12 * np.trace(J))
        check_topology(s)
    assert np.all(np.diff(base.inertia_unit) >= 0)


def test_tetrahedron_against_quasi_monte_carlo():
    """Independent numerical integration (2**18 scrambled Sobol points).

    A large radius (r = 0.4 on a unit tetrahedron) makes the wedges and the non-orthogonal
    vertex sectors carry ~80 % of the mass, so a wrong piece would be visible.  The QMC error
    observed with different scrambles at this size is below ~1e-3 relative; we allow 4e-3.
    """
    r = 0.4
    s = polyhedron_shape("t", TETRA, radius=r)
    vol, c, I = qmc_mass_properties(s)
    scale = float(np.max(s.inertia_unit))
    assert vol == pytest.approx(s.volume, rel=4e-3)
    assert np.linalg.norm(c) < 4e-3 * s.circumradius
    assert np.allclose(np.diag(I), s.inertia_unit, rtol=4e-3)
    assert np.max(np.abs(I - np.diag(np.diag(I)))) < 4e-3 * scale


@pytest.mark.parametrize("r", [0.05, 0.6])
def test_rounded_triangular_prism_against_slicing(r):
    """Full inertia tensor of an oblique rounded prism vs an independent slice-by-slice integral.

    The triangle has non-right angles, so the three long edges carry wedges of opening angle
    != pi/2 and the vertices carry non-orthant sectors; the shape is randomly rotated and moved.
    The reference is exact up to rounding, hence the 1e-10 tolerance.
    """
    P2 = np.array([[0.0, 0.0], [1.3, 0.1], [0.35, 0.8]])
    H = 0.9
    vol, c, J = rounded_prism_reference(P2, H, r)
    a, b = np.column_stack([P2, np.full(3, -H / 2)]), np.column_stack([P2, np.full(3, H / 2)])
    pts0 = np.vstack([a, b])
    rng = np.random.default_rng(42)
    R0, t0 = random_rotation(rng), rng.normal(size=3)
    s = polyhedron_shape("prism", pts0 @ R0.T + t0, radius=r)
    assert s.nf == 5 and s.ne == 9 and s.nv == 6
    assert s.volume == pytest.approx(vol, rel=1e-12)
    assert np.allclose(s.frame_offset, R0 @ c + t0, rtol=0, atol=1e-12)
    Rf = quat_to_matrix(s.frame_rotation)
    J_module = Rf @ np.diag(s.inertia_unit) @ Rf.T  # back in the input frame
    assert np.allclose(J_module, R0 @ J @ R0.T, rtol=0, atol=1e-10 * np.trace(J))
    assert np.allclose(s.inertia_unit, np.linalg.eigvalsh(J), rtol=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_random_hull_steiner_formula(seed):
    rng = np.random.default_rng(100 + seed)
    pts = rng.normal(size=(20, 3)) * [1.0, 0.7, 0.4]
    for r in (0.05, 0.5):
        s = polyhedron_shape("h", pts, radius=r)
        ref, hull = hull_steiner_volume(pts, r)
        assert s.volume == pytest.approx(ref, rel=1e-12)
        assert s.nv == len(hull.vertices)
        omega = vertex_solid_angles(s.vertices, s.face_offsets, s.face_vertices)
        assert omega.sum() == pytest.approx(4 * PI, rel=1e-12)
        assert np.all(omega > 0)
        check_topology(s)
    # volume strictly between the core and the Steiner bound without the ball
    assert hull.volume < s.volume


@pytest.mark.parametrize("scale", [[1, 1, 1], [40, 1, 1], [40, 40, 1]])
def test_extreme_aspect_ratios(scale):
    """Needles and plates (40:1) go through hull, mass properties and principal axes."""
    half = np.array(scale, float) * 0.01
    r = 0.002
    ref = box_shape("b", 2 * (half + r), r)
    vol, I = rounded_box_reference(2 * (half + r), r)
    assert ref.volume == pytest.approx(vol, rel=1e-12)
    R0 = quat_to_matrix(quat_from_euler_deg(10, 20, 30))
    s = polyhedron_shape("p", CUBE * half @ R0.T, radius=r)
    assert s.nf == 6 and s.ne == 12
    assert s.volume == pytest.approx(vol, rel=1e-12)
    assert np.allclose(np.sort(s.inertia_unit), np.sort(I), rtol=1e-9)
    if scale == [40, 1, 1]:  # smallest moment about the long axis (body x), which is input R0 x
        R = quat_to_matrix(s.frame_rotation)
        assert abs(R[:, 0] @ R0[:, 0]) == pytest.approx(1.0, abs=1e-12)


def test_flat_polygon_core():
    """A polyhedron with no core volume: a two-sided square, from points or faces."""
    r = 0.1
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 0], [0.5, 0, 0]], float)
    s = polyhedron_shape("f", sq, radius=r)
    assert s.nv == 4 and s.nf == 2 and s.ne == 4
    # slab 2r * area, 4 half cylinders along the perimeter, 4 lunes = one ball
    vol = 2 * r * 1.0 + PI * r * r / 2 * 4 + 4 / 3 * PI * r**3
    assert s.volume == pytest.approx(vol, rel=1e-12)
    check_topology(s)
    s2 = polyhedron_shape("f", sq[:4], faces=[[0, 1, 2, 3], [0, 1, 2, 3]], radius=r)
    assert s2.volume == pytest.approx(vol, rel=1e-12)
    assert np.allclose(s2.face_normals.sum(axis=0), 0.0)
    omega = vertex_solid_angles(s.vertices, s.face_offsets, s.face_vertices)
    assert np.allclose(omega, PI)  # lune of dihedral angle pi/2 at each corner


def test_solid_angles_independent():
    s = box_shape("b", (1.0, 2.0, 3.0), 0.1)
    assert np.allclose(vertex_solid_angles(s.vertices, s.face_offsets, s.face_vertices), PI / 2)
    # tetrahedron: spherical triangle of the three face normals at each vertex (Van Oosterom-Strackee)
    t = polyhedron_shape("t", TETRA, radius=0.1)
    omega = vertex_solid_angles(t.vertices, t.face_offsets, t.face_vertices)
    P = t.vertices
    normals = []
    for k in range(4):
        a, b, c = [P[i] for i in range(4) if i != k]
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)
        normals.append(n if n @ (P[k] - a) < 0 else -n)
    for v in range(4):
        n1, n2, n3 = [normals[k] for k in range(4) if k != v]  # faces that contain v
        ref = 2 * math.atan2(abs(n1 @ np.cross(n2, n3)), 1 + n1 @ n2 + n2 @ n3 + n3 @ n1)
        assert omega[v] == pytest.approx(ref, rel=1e-12)
    assert omega.sum() == pytest.approx(4 * PI, rel=1e-13)


def test_tiny_core_tends_to_ball():
    """All vertex sectors together form one ball: with a vanishing core the body is a ball."""
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(15, 3)) * 1e-7
    s = polyhedron_shape("h", pts, radius=1.0)
    vol = 4 / 3 * PI
    assert s.volume == pytest.approx(vol, rel=1e-5)
    assert np.allclose(s.inertia_unit, 0.4 * vol, rtol=1e-5)


def test_rectangle_shape():
    o, u, v = np.array([1.0, 2.0, 3.0]), np.array([4.0, 0.0, 0.0]), np.array([0.0, 0.0, 2.0])
    s = rectangle_shape("floor", o, u, v, 0.01)
    assert s.kind == "rectangle" and s.nv == 4 and s.ne == 4 and s.nf == 2
    assert np.allclose(s.frame_offset, o + (u + v) / 2)
    assert np.array_equal(s.frame_rotation, [1, 0, 0, 0])
    n = np.cross(u, v) / np.linalg.norm(np.cross(u, v))
    assert np.allclose(s.face_normals[0], n) and np.allclose(s.face_normals[1], -n)
    corners = s.frame_offset + s.vertices
    for c in (o, o + u, o + v, o + u + v):
        assert np.min(np.linalg.norm(corners - c, axis=1)) < 1e-14
    assert s.volume == 0.0 and np.all(s.inertia_unit == 0)
    check_topology(s)
    for bad_u, bad_v, where in (([0, 0, 0], v, "u"), (u, [0, 0, 0], "v"), (u, 2 * u, "v")):
        with pytest.raises(ShapeError) as e:
            rectangle_shape("floor", o, bad_u, bad_v, 0.01)
        assert e.value.where == where


# --------------------------------------------------------------------------- #
# refusals
# --------------------------------------------------------------------------- #
def test_refuse_box_too_small_for_radius():
    with pytest.raises(ShapeError) as e:
        box_shape("b", (0.01, 0.01, 0.002), 0.001)
    assert e.value.where == "size" and "radius" in str(e.value)
    with pytest.raises(ShapeError) as e:
        box_shape("b", (0.01, 0.01, 0.01), 0.0)
    assert e.value.where == "radius"
    with pytest.raises(ShapeError) as e:
        box_shape("b", (0.01, -0.01, 0.01), 0.001)
    assert e.value.where == "size"
    with pytest.raises(ShapeError) as e:
        sphere_shape("s", -1.0)
    assert e.value.where == "radius"


def test_refuse_degenerate_face():
    pts = np.vstack([CUBE, [[0.0, -1.0, -1.0]]])  # 8 = midpoint of edge 0-4
    faces = [list(f) for f in CUBE_FACES] + [[0, 8, 4]]
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", pts, faces=faces, radius=0.1)
    assert e.value.where == "faces[6]" and "area" in str(e.value)
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", CUBE, faces=CUBE_FACES[:5] + [[1, 5, 5]], radius=0.1)
    assert e.value.where == "faces[5]"
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", CUBE, faces=CUBE_FACES[:5] + [[1, 5, 9]], radius=0.1)
    assert e.value.where == "faces[5]" and "range" in str(e.value)


def test_refuse_non_planar_face():
    pts = CUBE.copy()
    pts[7] += [0.0, 0.0, 1e-4]
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", pts, faces=CUBE_FACES, radius=0.1)
    assert e.value.where.startswith("faces[")
    assert "planar" in str(e.value) and " m " in str(e.value)
    # the reported deviation is the real one (the top-face vertex is 1e-4 / 4 off the mean plane)
    dev = float(str(e.value).split(" lies ")[1].split(" m")[0])
    assert 1e-5 < dev < 1e-4


def test_refuse_non_convex():
    # cube whose top face is replaced by a pyramid pointing inwards
    pts = np.vstack([CUBE, [[0.0, 0.0, 0.5]]])
    top = [1, 5, 7, 3]
    faces = [f for f in CUBE_FACES if sorted(f) != sorted(top)]
    faces += [[top[k], top[(k + 1) % 4], 8] for k in range(4)]
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", pts, faces=faces, radius=0.1)
    assert e.value.where.startswith("faces[") and "convex" in str(e.value)


def test_refuse_unclosed():
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", CUBE, faces=CUBE_FACES[:5], radius=0.1)
    assert e.value.where.startswith("faces[") and "close" in str(e.value)


def test_refuse_bad_vertex_sets():
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]], radius=0.1)
    assert e.value.where == "vertices"
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", [[0, 0], [1, 1], [2, 2]], radius=0.1)
    assert e.value.where == "vertices"
    with pytest.raises(ShapeError) as e:
        polyhedron_shape("x", CUBE)
    assert e.value.where == "radius"
    with pytest.raises(ShapeError) as e:  # unused vertex with explicit faces
        polyhedron_shape("x", np.vstack([CUBE, [[0, 0, 0]]]), faces=CUBE_FACES, radius=0.1)
    assert e.value.where == "vertices[8]"

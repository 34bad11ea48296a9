"""Geometry kernels: quaternions, rotations, closest points between features.

All functions work on scalars or small tuples so that the hot loops never
allocate.  Quaternions are Hamilton quaternions stored as [w, x, y, z].
"""
import math

from numba import njit


@njit(cache=True, inline='always')
def quat_multiply(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a * b (paper, Eq. 12)."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + bw * ax + ay * bz - az * by,
            aw * by + bw * ay + az * bx - ax * bz,
            aw * bz + bw * az + ax * by - ay * bx)


@njit(cache=True)
def quat_to_matrix_into(q, out):
    """Rotation matrix (world = R @ body) of the unit quaternion q, written into out (3x3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True, inline='always')
def cross(ax, ay, az, bx, by, bz):
    return (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


@njit(cache=True, inline='always')
def closest_on_segment(px, py, pz, ax, ay, az, bx, by, bz):
    """Parameter t in [0, 1] of the point of segment [a, b] closest to p."""
    ex, ey, ez = bx - ax, by - ay, bz - az
    ee = ex * ex + ey * ey + ez * ez
    if ee <= 0.0:
        return 0.0
    t = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / ee
    if t < 0.0:
        return 0.0
    if t > 1.0:
        return 1.0
    return t


@njit(cache=True)
def segment_segment_interior(p1, q1, p2, q2, parallel_tol):
    """Closest points of segments [p1, q1] and [p2, q2] when both lie strictly inside.

    Returns (ok, s, t): ok is False when the segments are (nearly) parallel or
    when a closest point is an end point (that case is a vertex contact).
    """
    d1x, d1y, d1z = q1[0] - p1[0], q1[1] - p1[1], q1[2] - p1[2]
    d2x, d2y, d2z = q2[0] - p2[0], q2[1] - p2[1], q2[2] - p2[2]
    rx, ry, rz = p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    b = d1x * d2x + d1y * d2y + d1z * d2z
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz
    denom = a * e - b * b
    if denom <= parallel_tol * a * e:
        return False, 0.0, 0.0
    s = (b * f - c * e) / denom
    t = (a * f - b * c) / denom
    if s <= 0.0 or s >= 1.0 or t <= 0.0 or t >= 1.0:
        return False, s, t
    return True, s, t

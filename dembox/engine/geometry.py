"""Geometry kernels: quaternions, rotations, closest points between features.

All functions work on scalars or small tuples so that the hot loops never
allocate.  Quaternions are Hamilton quaternions stored as [w, x, y, z].
"""
import math

from numba import njit


@njit(cache=True, inline="always", _nrt=False)
def quat_multiply(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a * b (paper, Eq. 12)."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + bw * ax + ay * bz - az * by,
            aw * by + bw * ay + az * bx - ax * bz,
            aw * bz + bw * az + ax * by - ay * bx)


@njit(cache=True, _nrt=False)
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


@njit(cache=True, inline="always", _nrt=False)
def cross(ax, ay, az, bx, by, bz):
    return (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)


@njit(cache=True, inline="always", _nrt=False)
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

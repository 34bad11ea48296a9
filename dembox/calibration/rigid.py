"""Free flight of a rigid block: parabolic centre of mass, torque-free rotation.

Conventions (those of the scenario format and the engine): R maps block
coordinates to world coordinates (x_world = r + R x_block), quaternions are
[w, x, y, z] (Hamilton), angular velocities are in the world frame, y is up.
The block frame has its origin at the centre of mass; J is the inertia tensor
in the block frame (any constant factor: only J^-1 (J w) x w matters).

Torque-free rotation is integrated exactly enough for identification: RK4 on
(quaternion, body angular velocity) with steps of at most ``h_max`` (0.2 ms by
default: the local error (w h)^5 / 120 stays below 1e-12 for w < 100 rad/s).
"""
from __future__ import annotations

import math

import numpy as np

from .. import engine  # noqa: F401  (sets the Numba cache directory before numba is imported)
import dembox.engine  # noqa: F401,E402  (the kernel cache set-up, before any @njit below)
from numba import njit  # noqa: E402

from ..engine.geometry import quat_to_matrix_into  # noqa: E402
from ..shapes import quat_to_matrix  # noqa: E402,F401  (re-exported for the calibration modules)

H_MAX = 2.0e-4


# --------------------------------------------------------------------------- rotations
def skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotvec_to_matrix(phi) -> np.ndarray:
    """exp([phi]x): rotation by |phi| about phi / |phi| (Rodrigues)."""
    phi = np.asarray(phi, float)
    a = float(np.linalg.norm(phi))
    K = skew(phi)
    if a < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(a) / a * K + (1.0 - math.cos(a)) / (a * a) * K @ K


def matrix_to_rotvec(R) -> np.ndarray:
    """log(R) as a rotation vector (angle in [0, pi])."""
    R = np.asarray(R, float)
    c = max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0)))
    a = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if a < 1e-6:
        return 0.5 * w
    if math.pi - a < 1e-4:
        # near pi: from the symmetric part, sign fixed by w
        B = 0.5 * (R + np.eye(3))
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-300))
        if axis @ w < 0:
            axis = -axis
        return a * axis / np.linalg.norm(axis)
    return a / (2.0 * math.sin(a)) * w


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternion [w, x, y, z] with w >= 0 of a rotation matrix."""
    R = np.asarray(R, float)
    t = np.trace(R)
    if t > 0:
        s = 0.5 / math.sqrt(t + 1.0)
        q = np.array([0.25 / s, (R[2, 1] - R[1, 2]) * s, (R[0, 2] - R[2, 0]) * s, (R[1, 0] - R[0, 1]) * s])
    else:
        k = int(np.argmax(np.diag(R)))
        i, j, m = k, (k + 1) % 3, (k + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], 1e-300))
        q = np.zeros(4)
        q[0] = (R[m, j] - R[j, m]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + m] = (R[m, i] + R[i, m]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def matrix_to_euler_deg(R) -> np.ndarray:
    """[ax, ay, az] (degrees) with R = Rz(az) Ry(ay) Rx(ax): the scenario's orientation_deg."""
    R = np.asarray(R, float)
    ay = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    ax = math.atan2(R[2, 1], R[2, 2])
    az = math.atan2(R[1, 0], R[0, 0])
    return np.degrees([ax, ay, az])


# --------------------------------------------------------------------------- torque-free rotation
@njit(cache=True)
def _deriv(q, wb, J, Jinv):
    # dq/dt = q * (0, wb) / 2 ; dwb/dt = J^-1 ((J wb) x wb)
    w0, w1, w2 = wb[0], wb[1], wb[2]
    dq = np.empty(4)
    dq[0] = 0.5 * (-q[1] * w0 - q[2] * w1 - q[3] * w2)
    dq[1] = 0.5 * (q[0] * w0 + q[2] * w2 - q[3] * w1)
    dq[2] = 0.5 * (q[0] * w1 - q[1] * w2 + q[3] * w0)
    dq[3] = 0.5 * (q[0] * w2 + q[1] * w1 - q[2] * w0)
    L0 = J[0, 0] * w0 + J[0, 1] * w1 + J[0, 2] * w2
    L1 = J[1, 0] * w0 + J[1, 1] * w1 + J[1, 2] * w2
    L2 = J[2, 0] * w0 + J[2, 1] * w1 + J[2, 2] * w2
    c0 = L1 * w2 - L2 * w1
    c1 = L2 * w0 - L0 * w2
    c2 = L0 * w1 - L1 * w0
    dw = np.empty(3)
    dw[0] = Jinv[0, 0] * c0 + Jinv[0, 1] * c1 + Jinv[0, 2] * c2
    dw[1] = Jinv[1, 0] * c0 + Jinv[1, 1] * c1 + Jinv[1, 2] * c2
    dw[2] = Jinv[2, 0] * c0 + Jinv[2, 1] * c1 + Jinv[2, 2] * c2
    return dq, dw


@njit(cache=True)
def _rk4(q, wb, h, J, Jinv):
    k1q, k1w = _deriv(q, wb, J, Jinv)
    k2q, k2w = _deriv(q + 0.5 * h * k1q, wb + 0.5 * h * k1w, J, Jinv)
    k3q, k3w = _deriv(q + 0.5 * h * k2q, wb + 0.5 * h * k2w, J, Jinv)
    k4q, k4w = _deriv(q + h * k3q, wb + h * k3w, J, Jinv)
    qn = q + h / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q)
    wn = wb + h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
    qn /= math.sqrt(qn[0] ** 2 + qn[1] ** 2 + qn[2] ** 2 + qn[3] ** 2)
    return qn, wn


@njit(cache=True)
def _advance(q, wb, span, h_max, J, Jinv):
    """(q, wb) after a time span (either sign), in equal RK4 steps of at most h_max."""
    if span == 0.0:
        return q, wb
    n = max(1, int(math.ceil(abs(span) / h_max - 1e-12)))
    h = span / n
    for _ in range(n):
        q, wb = _rk4(q, wb, h, J, Jinv)
    return q, wb


@njit(cache=True)
def _propagate_sorted(q0, wb0, J, Jinv, taus, h_max, out_q, out_wb):
    """taus: same sign, |tau| non-decreasing; out_q[k], out_wb[k] at taus[k]."""
    q = q0.copy()
    wb = wb0.copy()
    t = 0.0
    for k in range(taus.shape[0]):
        target = taus[k]
        q, wb = _advance(q, wb, target - t, h_max, J, Jinv)
        t = target
        out_q[k, :] = q
        out_wb[k, :] = wb


def rotations(R0, omega0, J, taus, h_max: float = H_MAX):
    """Torque-free rotation from (R0, world angular velocity omega0) at t = 0 to each time of
    ``taus`` (any order, any sign): returns (R (n, 3, 3), world angular velocities (n, 3))."""
    taus = np.asarray(taus, float)
    n = taus.shape[0]
    J = np.ascontiguousarray(J, dtype=float)
    Jinv = np.linalg.inv(J)
    R0 = np.asarray(R0, float)
    q0 = matrix_to_quat(R0)
    wb0 = R0.T @ np.asarray(omega0, float)
    Rs = np.zeros((n, 3, 3))
    ws = np.zeros((n, 3))
    for sign in (-1.0, 1.0):
        idx = np.flatnonzero(taus < 0) if sign < 0 else np.flatnonzero(taus >= 0)
        if idx.size == 0:
            continue
        order = idx[np.argsort(np.abs(taus[idx]), kind="stable")]
        oq = np.zeros((order.size, 4))
        ow = np.zeros((order.size, 3))
        _propagate_sorted(q0, wb0, J, Jinv, np.ascontiguousarray(taus[order]), h_max, oq, ow)
        for k, i in enumerate(order):
            Rk = np.empty((3, 3))
            quat_to_matrix_into(oq[k], Rk)
            Rs[i] = Rk
            ws[i] = Rk @ ow[k]
    return Rs, ws


@njit(cache=True)
def _branch_points(q0, wb0, J, Jinv, r0, v0, g, taus, order, body_pts, pidx, h_max, out):
    """World positions of body points pidx[k] at taus[k] (one branch: order sorts |tau|)."""
    q = q0.copy()
    wb = wb0.copy()
    t = 0.0
    R = np.empty((3, 3))
    for kk in range(order.shape[0]):
        k = order[kk]
        target = taus[k]
        q, wb = _advance(q, wb, target - t, h_max, J, Jinv)
        t = target
        quat_to_matrix_into(q, R)
        b = body_pts[pidx[k]]
        for a in range(3):
            out[k, a] = (r0[a] + v0[a] * target + 0.5 * g[a] * target * target
                         + R[a, 0] * b[0] + R[a, 1] * b[1] + R[a, 2] * b[2])


def points_at(R0, r0, v_before, w_before, v_after, w_after, J, g, taus, body_pts, pidx,
              h_max: float = H_MAX, R0_after=None, r0_after=None) -> np.ndarray:
    """World positions (n, 3) of body points ``body_pts[pidx[k]]`` at times ``taus[k]``
    (relative to the impact) of the two-branch free flight of Appendix B (Eqs. 14-17, with
    a torque-free rotation instead of angles linear in time): t <= 0 with the velocities
    before the impact, t > 0 with those after.  The branch after the impact starts from
    (R0_after, r0_after) at t = 0 when given (default: the same pose as before)."""
    taus = np.ascontiguousarray(taus, dtype=float)
    pidx = np.ascontiguousarray(pidx, dtype=np.int64)
    body_pts = np.ascontiguousarray(body_pts, dtype=float)
    J = np.ascontiguousarray(J, dtype=float)
    Jinv = np.ascontiguousarray(np.linalg.inv(J))
    R0b = np.asarray(R0, float)
    R0a = R0b if R0_after is None else np.asarray(R0_after, float)
    r0b = np.asarray(r0, float)
    r0a = r0b if r0_after is None else np.asarray(r0_after, float)
    out = np.zeros((taus.shape[0], 3))
    g = np.asarray(g, float)
    for before in (True, False):
        R0 = R0b if before else R0a
        r0 = r0b if before else r0a
        q0 = matrix_to_quat(R0)
        mask = taus <= 0 if before else taus > 0
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            continue
        order = idx[np.argsort(np.abs(taus[idx]), kind="stable")].astype(np.int64)
        v = np.asarray(v_before if before else v_after, float)
        w = np.asarray(w_before if before else w_after, float)
        wb0 = R0.T @ w
        _branch_points(q0, wb0, J, Jinv, r0, v, g, taus, order, body_pts, pidx, h_max, out)
    return out


def state_at(tau: float, R0, r0, v, w, J, g):
    """Position, rotation, velocity and world angular velocity at tau of the branch (v, w)."""
    g = np.asarray(g, float)
    r = np.asarray(r0, float) + np.asarray(v, float) * tau + 0.5 * g * tau * tau
    vel = np.asarray(v, float) + g * tau
    Rs, ws = rotations(R0, w, J, [tau])
    return r, Rs[0], vel, ws[0]

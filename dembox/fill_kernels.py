"""Compiled kernels of the random fills (dembox/fills.py): the orientation test of a lattice site.

Kept apart from dembox.fills so that reading a scenario, and placing an ordered fill,
never load Numba: dembox.fills imports this module only when it places a random fill.
"""
from __future__ import annotations

import numpy as np
import dembox.engine  # noqa: F401,E402  (the kernel cache set-up, before any @njit below)
from numba import njit


@njit(cache=True)
def _rotation(q, R):
    """R of the (normalised) quaternion q = [w, x, y, z]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    s = 2.0 / (w * w + x * x + y * y + z * z)
    R[0, 0] = 1.0 - s * (y * y + z * z)
    R[0, 1] = s * (x * y - w * z)
    R[0, 2] = s * (x * z + w * y)
    R[1, 0] = s * (x * y + w * z)
    R[1, 1] = 1.0 - s * (x * x + z * z)
    R[1, 2] = s * (y * z - w * x)
    R[2, 0] = s * (x * z - w * y)
    R[2, 1] = s * (y * z + w * x)
    R[2, 2] = 1.0 - s * (x * x + y * y)


@njit(cache=True)
def try_site(site, layer, i, j, cands, grid, centres, rots, half, hg, halves, room, a, b, h, reach, R):
    """Index of the first candidate orientation (quaternions cands[k]) whose box (half
    extents half) clears the walls (room: distances to the a-, a+, b-, b+ walls and to the
    bottom) and the boxes of the bodies already placed at the lattice sites around
    (grid[layer, i, j] = body index m or -1), the boxes widened by half the gap: hg for
    this body, halves[m] for body m; -1 when none does.  R receives the rotation."""
    C = np.empty((3, 3))
    AC = np.empty((3, 3))
    T = np.empty(3)
    nl, na, nb = grid.shape
    for k in range(cands.shape[0]):
        _rotation(cands[k], R)
        ea = abs(R[a, 0]) * half[0] + abs(R[a, 1]) * half[1] + abs(R[a, 2]) * half[2]
        eb = abs(R[b, 0]) * half[0] + abs(R[b, 1]) * half[1] + abs(R[b, 2]) * half[2]
        eh = abs(R[h, 0]) * half[0] + abs(R[h, 1]) * half[1] + abs(R[h, 2]) * half[2]
        if ea > room[0] or ea > room[1] or eb > room[2] or eb > room[3] or eh > room[4]:
            continue
        ok = True
        for dl in range(-reach, 1):
            L_ = layer + dl
            if L_ < 0 or L_ >= nl:
                continue
            for di in range(-reach, reach + 1):
                I_ = i + di
                if I_ < 0 or I_ >= na:
                    continue
                for dj in range(-reach, reach + 1):
                    J_ = j + dj
                    if J_ < 0 or J_ >= nb:
                        continue
                    m = grid[L_, I_, J_]
                    if m < 0:
                        continue
                    if _boxes_intersect(site, R, hg, centres[m], rots[m], halves[m], C, AC, T):
                        ok = False
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            return k
    return -1


@njit(cache=True)
def _boxes_intersect(cA, A, hA, cB, B, hB, C, AC, T):
    """Separating-axis test of two boxes of half extents hA and hB (axes as columns);
    C, AC, T: scratch arrays."""
    d2 = (cB[0] - cA[0]) ** 2 + (cB[1] - cA[1]) ** 2 + (cB[2] - cA[2]) ** 2
    # |cB - cA| > |hA| + |hB| proves them apart, and (|hA| + |hB|)^2 <= 2 (|hA|^2 + |hB|^2)
    if d2 > 2.0 * (hA[0] * hA[0] + hA[1] * hA[1] + hA[2] * hA[2] + hB[0] * hB[0] + hB[1] * hB[1]
                   + hB[2] * hB[2]):
        return False
    for i in range(3):
        T[i] = A[0, i] * (cB[0] - cA[0]) + A[1, i] * (cB[1] - cA[1]) + A[2, i] * (cB[2] - cA[2])
        for j in range(3):
            C[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]
            AC[i, j] = abs(C[i, j]) + 1e-12
    for i in range(3):
        if abs(T[i]) > hA[i] + hB[0] * AC[i, 0] + hB[1] * AC[i, 1] + hB[2] * AC[i, 2]:
            return False
    for j in range(3):
        t = T[0] * C[0, j] + T[1] * C[1, j] + T[2] * C[2, j]
        if abs(t) > hA[0] * AC[0, j] + hA[1] * AC[1, j] + hA[2] * AC[2, j] + hB[j]:
            return False
    for i in range(3):
        i1 = (i + 1) % 3
        i2 = (i + 2) % 3
        for j in range(3):
            j1 = (j + 1) % 3
            j2 = (j + 2) % 3
            ra = hA[i1] * AC[i2, j] + hA[i2] * AC[i1, j]
            rb = hB[j1] * AC[i, j2] + hB[j2] * AC[i, j1]
            if abs(T[i2] * C[i1, j] - T[i1] * C[i2, j]) > ra + rb:
                return False
    return True

"""The time step bound checked (issue 19, item 4): the highest frequency of a scene's contact
network against the critical step that `dt = "auto"` assumes.

At a given state, every touching contact point is a pair of springs between two bodies:
normal stiffness kn (the loading branch, the stiffer one) along the normal and kt along
two tangent directions.  With body velocities u = (v, w) (6 per free body; supports fixed),
the relative displacement rate of the contact point along a unit direction d is
B u, B = [d, r_i x d] for body i and -[d, r_j x d] for body j (r from the centre of mass to
the contact point).  The network's stiffness K = sum k B^T B and the mass matrix
M = diag(m I3, R I* R^T) give the frequencies w^2 of the eigenproblem K x = w^2 M x;
velocity Verlet is stable for dt < 2 / w_max (the harmonic limit of the highest mode).

`network_limit(sim)` assembles K and M (dense, symmetric: a few thousand degrees of
freedom at most), solves for w_max and returns the stable step beside the model's
critical step (dembox.model.critical_step), so the margin of `dt = "auto"` (0.25 of the
critical step by default) is a measured number.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NetworkLimit:
    contacts: int             # touching contact points
    dof: int                  # degrees of freedom of the free bodies in contact
    omega_max: float          # rad/s, highest frequency of the contact network
    stable_step: float        # s, 2 / omega_max
    critical_step: float      # s, the model's estimate (Model.time_step.critical)
    dt: float                 # s, the step the run uses

    @property
    def estimate_ratio(self) -> float:
        """critical_step / stable_step: at most 1 when the estimate is conservative."""
        return self.critical_step / self.stable_step

    @property
    def margin(self) -> float:
        """stable_step / dt: how far below the network's own limit the run steps."""
        return self.stable_step / self.dt


def _tangents(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def network_limit(sim) -> NetworkLimit:
    """The highest frequency of the touching contacts of an initialised Simulation, and the
    stable step it allows, against the model's critical step."""
    from ..shapes import quat_to_matrix

    model = sim.model
    geo = model.geometry
    law = sim.law
    nfree = model.nfree
    c = sim.contacts()
    bi = np.asarray(c["body_i"], np.int64)
    bj = np.asarray(c["body_j"], np.int64)
    used = np.unique(np.concatenate([bi[bi < nfree], bj[bj < nfree]]))
    slot = -np.ones(geo.mass.shape[0], np.int64)
    slot[used] = np.arange(used.size)
    ndof = 6 * used.size
    K = np.zeros((ndof, ndof))
    pos = sim.state.pos
    for k in range(bi.size):
        i, j = int(bi[k]), int(bj[k])
        mi = geo.material[i]
        mj = geo.material[j] if c["material"][k] < 0 else int(c["material"][k])
        n = np.asarray(c["normal"][k], float)
        p = np.asarray(c["point"][k], float)
        t1, t2 = _tangents(n)
        for d, stiff in ((n, law.kn[mi, mj]), (t1, law.kt[mi, mj]), (t2, law.kt[mi, mj])):
            if not stiff > 0.0:
                continue
            idx, val = [], []
            for b, sign in ((i, 1.0), (j, -1.0)):
                if slot[b] < 0:
                    continue
                s = 6 * slot[b]
                idx += list(range(s, s + 6))
                val += list(sign * d) + list(sign * np.cross(p - pos[b], d))
            if idx:
                v = np.asarray(val)
                K[np.ix_(idx, idx)] += stiff * np.outer(v, v)
    # M^-1/2 (block diagonal): 1/sqrt(m) and R diag(I*^-1/2) R^T
    Minv_half = np.zeros((ndof, ndof))
    R = quat_to_matrix(sim.state.quat[used]).reshape(-1, 3, 3)
    for a, b in enumerate(used):
        s = 6 * a
        Minv_half[s:s + 3, s:s + 3] = np.eye(3) / math.sqrt(geo.mass[b])
        Minv_half[s + 3:s + 6, s + 3:s + 6] = R[a] @ np.diag(1.0 / np.sqrt(geo.inertia[b])) @ R[a].T
    A = Minv_half @ K @ Minv_half
    w2 = float(np.max(np.linalg.eigvalsh(0.5 * (A + A.T)))) if ndof else 0.0
    omega = math.sqrt(max(w2, 0.0))
    ts = model.time_step
    return NetworkLimit(contacts=int(bi.size), dof=int(ndof), omega_max=omega,
                        stable_step=2.0 / omega if omega > 0 else math.inf, critical_step=float(ts.critical),
                        dt=float(ts.dt))

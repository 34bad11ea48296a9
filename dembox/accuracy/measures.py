"""The answers the accuracy studies compare, read from run files, and their errors.

Three measures (docs/accuracy.md):

* ``restitution``: the energetic restitution of the first impact of a single body,
  (E_after - P_low) / (E_before - P_low), E = kinetic + potential energy of the scene at
  the last contact-free snapshot before the impact and the first contact-free snapshot
  after it, P_low the lowest potential energy of the snapshots in between.  In free
  flight E does not change, so E_before and E_after are exactly the energies at the
  contact's start and end whatever the snapshot interval; for a normal impact of the
  bilinear law the ratio is exactly en2 in the limit dt -> 0 (no gravity: P = 0; with
  gravity the identity holds with P_low the potential at the deepest point, which the
  snapshots give only approximately).
* ``trajectory``: the core vertices of body 0 (the 8 corners of a brick) at common
  instants, compared with the reference run: RMS distance over the corners and the
  instants of a window after the impact (an E2-type distance, m).
* ``deposit``: the deposit metrics of docs/analysis.md (L, R, W, H, X_CM, phi_CM,
  phi_app) at the end of the run.

The ``*_outputs`` functions run inside the study's tasks (they return JSON-ready
dicts); the ``*_errors`` functions compare the outputs of all runs.
"""
from __future__ import annotations

import math

import numpy as np

MEASURES = ("restitution", "trajectory", "deposit")

#: deposit metrics compared (docs/analysis.md; the contract of dembox analyse)
DEPOSIT_METRICS = ("R", "L", "W", "H", "X_CM", "phi_CM", "phi_app")


class MeasureError(ValueError):
    """A run whose answer cannot be measured as asked; the message says why."""


# --------------------------------------------------------------------------- helpers
def _contact_flags(run) -> tuple[np.ndarray, np.ndarray]:
    """(touching, dissipated) per snapshot: contact points at that snapshot; energy dissipated so far (J)."""
    c = run.series("contacts")
    touching = (np.asarray(c["body_body"]) + np.asarray(c["body_support"])) > 0
    e = run.series("energy")
    diss = sum(np.asarray(e[k], float) for k in e if k.startswith("dissipated_"))
    return touching, diss


def _first_contact(touching: np.ndarray, dissipated: np.ndarray) -> int | None:
    """Index of the first snapshot at or after the first contact (a contact that began and ended
    between two snapshots leaves dissipated energy behind); None without any contact."""
    scale = max(1e-300, float(np.max(np.abs(dissipated))) if dissipated.size else 0.0)
    started = touching | (np.abs(dissipated - dissipated[0]) > 1e-12 * scale)
    if not started.any():
        return None
    return int(np.argmax(started))


# --------------------------------------------------------------------------- restitution
def restitution_outputs(run) -> dict:
    """The energetic restitution of the run's first impact (see the module docstring)."""
    e = run.series("energy")
    t = np.asarray(e["time"], float)
    kin = np.asarray(e["kinetic_translational"], float) + np.asarray(e["kinetic_rotational"], float)
    pot = np.asarray(e["potential"], float)
    mech = kin + pot
    touching, diss = _contact_flags(run)
    first = _first_contact(touching, diss)
    if first is None:
        raise MeasureError("no impact: the body never touched anything during the run")
    if first == 0:
        raise MeasureError("the body touches something at the first snapshot: no contact-free instant "
                           "before the impact")
    after = np.flatnonzero(~touching[first:])
    if after.size == 0:
        raise MeasureError("the body is still in contact at the end of the run: lengthen simulation.duration")
    last = first + int(after[0])
    p_low = float(np.min(pot[first - 1:last + 1]))
    e_in = float(mech[first - 1] - p_low)
    e_out = float(mech[last] - p_low)
    if not e_in > 0.0:
        raise MeasureError("no energy before the impact (the body was at rest)")
    return {"restitution": e_out / e_in, "energy_before": e_in, "energy_after": e_out, "potential_low": p_low,
            "impact_time": float(t[first - 1]), "rebound_time": float(t[last]),
            "contact_snapshots": int(last - first), "kinetic_before": float(kin[first - 1]),
            "kinetic_after": float(kin[last])}


def restitution_errors(outputs: list, reference: float | int) -> dict:
    """Errors of each run's restitution against `reference`: a number (the analytic value) or the
    index of the reference run."""
    e = np.array([o["restitution"] for o in outputs], float)
    ref = float(reference) if isinstance(reference, float) else float(e[reference])
    err = np.abs(e - ref)
    return {"restitution": e, "reference_value": ref, "absolute_error": err,
            "error": err / abs(ref) if ref != 0.0 else err}


# --------------------------------------------------------------------------- trajectory
def trajectory_outputs(run, body: int = 0) -> dict:
    """Snapshots of body `body` (times, position, orientation, velocity, angular velocity) and its core
    vertices in the body frame, with the index of the first snapshot in or after the first contact."""
    from ..analysis.geometry import free_bodies
    s = run.series("snapshots")
    missing = [k for k in ("velocity", "angular_velocity") if k not in s]
    if missing:
        raise MeasureError("the trajectory measure needs the snapshot velocities (output.fields lacks "
                           + ", ".join(f'"{k}"' for k in missing) + ")")
    geo = free_bodies(run)
    verts = geo.vertices[geo.vert_start[body]:geo.vert_start[body + 1]]
    touching, diss = _contact_flags(run)
    first = _first_contact(touching, diss)
    return {"time": np.asarray(s["time"], float).tolist(),
            "position": np.asarray(s["position"][:, body], float).tolist(),
            "orientation": np.asarray(s["orientation"][:, body], float).tolist(),
            "velocity": np.asarray(s["velocity"][:, body], float).tolist(),
            "angular_velocity": np.asarray(s["angular_velocity"][:, body], float).tolist(),
            "corners": np.asarray(verts, float).tolist(),
            "first_contact": None if first is None else int(first)}


def _quat_matrices(q: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions [w, x, y, z] -> (n, 3, 3) rotation matrices (body -> world)."""
    w, x, y, z = (q[:, i] for i in range(4))
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _rotation_vectors(phi: np.ndarray) -> np.ndarray:
    """(n, 3) rotation vectors -> (n, 3, 3) matrices (Rodrigues)."""
    ang = np.linalg.norm(phi, axis=1)
    out = np.repeat(np.eye(3)[None], phi.shape[0], axis=0)
    big = ang > 1e-300
    if np.any(big):
        k = phi[big] / ang[big, None]
        K = np.zeros((k.shape[0], 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
        s, c = np.sin(ang[big])[:, None, None], np.cos(ang[big])[:, None, None]
        out[big] = np.eye(3)[None] + s * K + (1 - c) * (K @ K)
    return out


def _predict(out: dict, k: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """World corners at instants tau from snapshots k, to first order in (tau - t_k): the centre moves
    with v_k, the body turns at the constant angular velocity w_k.  (m, corners, 3)."""
    t = np.asarray(out["time"], float)[k]
    d = tau - t
    x = np.asarray(out["position"], float)[k]
    v = np.asarray(out["velocity"], float)[k]
    w = np.asarray(out["angular_velocity"], float)[k]
    R = _quat_matrices(np.asarray(out["orientation"], float)[k])
    R = _rotation_vectors(w * d[:, None]) @ R
    p = np.asarray(out["corners"], float)
    return (x + v * d[:, None])[:, None, :] + np.einsum("mij,cj->mci", R, p)


def _corner_states(out: dict, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World corners and their velocities at snapshots k: c = x + R p, dc/dt = v + w x (R p).  (m, c, 3)."""
    x = np.asarray(out["position"], float)[k]
    v = np.asarray(out["velocity"], float)[k]
    w = np.asarray(out["angular_velocity"], float)[k]
    R = _quat_matrices(np.asarray(out["orientation"], float)[k])
    rp = np.einsum("mij,cj->mci", R, np.asarray(out["corners"], float))
    return x[:, None, :] + rp, v[:, None, :] + np.cross(w[:, None, :], rp)


def corners_at(out: dict, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The body's corners at the instants tau (within the run's snapshots): (corners (m, c, 3), estimate
    of the interpolation error (m, c)).

    An instant within 1e-9 of the smallest snapshot spacing of a snapshot takes that snapshot as it is.
    Otherwise each corner is interpolated between the snapshots before and after by the cubic Hermite
    polynomial of its positions and velocities (v + w x R p, from the stored velocities and angular
    velocities): exact for a constant acceleration, O(spacing^4) in smooth motion.  The estimate of its
    error is the distance to the linear blend of the two first-order rigid predictions (``_predict``),
    i.e. the size of the second-order correction the velocities supply: an upper bound in smooth motion,
    the order of magnitude across a contact."""
    t = np.asarray(out["time"], float)
    tau = np.asarray(tau, float)
    spacing = float(np.min(np.diff(t))) if t.size > 1 else 1.0
    tol = 1e-9 * spacing
    if tau.size and (tau[0] < t[0] - tol or tau[-1] > t[-1] + tol):
        raise MeasureError(f"instants {tau[0]:.6g} to {tau[-1]:.6g} s are outside the run's snapshots "
                           f"({t[0]:.6g} to {t[-1]:.6g} s)")
    hi = np.clip(np.searchsorted(t, tau, side="left"), 1 if t.size > 1 else 0, t.size - 1)
    lo = np.clip(hi - 1, 0, t.size - 1)
    near = np.where(np.abs(t[hi] - tau) <= np.abs(t[lo] - tau), hi, lo)
    exact = np.abs(t[near] - tau) <= tol
    span = np.where(t[hi] > t[lo], t[hi] - t[lo], 1.0)
    s = np.clip((tau - t[lo]) / span, 0.0, 1.0)
    c0, v0 = _corner_states(out, lo)
    c1, v1 = _corner_states(out, hi)
    s2, s3 = s * s, s * s * s
    h00, h10, h01, h11 = (2 * s3 - 3 * s2 + 1), (s3 - 2 * s2 + s), (-2 * s3 + 3 * s2), (s3 - s2)
    d = span[:, None, None]
    herm = (h00[:, None, None] * c0 + (h10[:, None, None] * d) * v0 + h01[:, None, None] * c1
            + (h11[:, None, None] * d) * v1)
    blend = (1.0 - s)[:, None, None] * _predict(out, lo, tau) + s[:, None, None] * _predict(out, hi, tau)
    est = np.linalg.norm(herm - blend, axis=2)
    if np.any(exact):
        herm[exact] = _corner_states(out, near[exact])[0]
        est[exact] = 0.0
    return herm, est


def trajectory_window(ref: dict, window: float) -> tuple[np.ndarray, float]:
    """The reference's snapshot instants from its impact (the last contact-free snapshot before its
    first contact; t = its first snapshot without any contact) over `window` seconds."""
    t = np.asarray(ref["time"], float)
    first = ref.get("first_contact")
    start = t[0] if not first else t[first - 1]
    spacing = float(np.min(np.diff(t))) if t.size > 1 else 1.0
    sel = (t >= start - 1e-9 * spacing) & (t <= start + window + 1e-9 * spacing)
    return t[sel], float(start)


def trajectory_errors(outputs: list, reference: int, window: float) -> dict:
    """RMS and largest corner distance of every run to the reference run over the window (m)."""
    ref = outputs[reference]
    tau, start = trajectory_window(ref, window)
    if tau.size < 2:
        raise MeasureError(f"the reference run has fewer than 2 snapshots in the window of {window:g} s "
                           "after its impact")
    c_ref, _ = corners_at(ref, tau)
    end = min(float(o["time"][-1]) for o in outputs)
    if end < tau[-1] - 1e-12:
        tau = tau[tau <= end + 1e-12]
        c_ref = c_ref[: tau.size]
    rms, mx, interp = [], [], []
    for o in outputs:
        c, est = corners_at(o, tau)
        d = np.linalg.norm(c - c_ref, axis=2)
        rms.append(float(np.sqrt(np.mean(d * d))))
        mx.append(float(np.max(d)))
        interp.append(float(np.sqrt(np.mean(est * est))))
    return {"error": np.array(rms), "max_corner_distance": np.array(mx), "interpolation_error": np.array(interp),
            "window_start": start, "window_end": float(tau[-1]), "instants": int(tau.size),
            "corners": int(np.asarray(ref["corners"]).shape[0])}


# --------------------------------------------------------------------------- deposit
def deposit_outputs(path) -> dict:
    """The deposit metrics of the run's last snapshot (dembox analyse, deposit only)."""
    from ..analysis.analyse import analyse_run
    from ..analysis.netcdf import metrics_dict, to_dataset
    a = analyse_run(path, series=False)
    m = metrics_dict(to_dataset(a))
    return {"metrics": {k: v["value"] for k, v in m.items()},
            "units": {k: v["units"] for k, v in m.items()},
            "long_names": {k: v["long_name"] for k, v in m.items()}}


def _value(o: dict, name: str) -> float:
    v = o["metrics"].get(name)
    return math.nan if v is None else float(v)


def deposit_errors(outputs: list, reference: int, seed_outputs: list | None = None) -> dict:
    """Per metric: values, |value - reference value| and, with a seed ensemble, its spread (standard
    deviation over the seeds); the RMS over the metrics of the relative differences."""
    out = {"metrics": {}, "error": None}
    rel = []
    rel_spread = []
    for name in DEPOSIT_METRICS:
        vals = np.array([_value(o, name) for o in outputs])
        ref = vals[reference]
        d = np.abs(vals - ref)
        entry = {"values": vals, "reference": float(ref), "error": d,
                 "units": outputs[reference]["units"].get(name, "1"),
                 "long_name": outputs[reference]["long_names"].get(name, name)}
        scale = abs(ref) if abs(ref) > 0 else math.nan
        rel.append(d / scale)
        if seed_outputs:
            sv = np.array([_value(o, name) for o in seed_outputs])
            entry["seed_values"] = sv
            entry["seed_mean"] = float(np.nanmean(sv))
            entry["seed_std"] = float(np.nanstd(sv, ddof=1)) if np.sum(np.isfinite(sv)) > 1 else math.nan
            rel_spread.append(entry["seed_std"] / scale)
        out["metrics"][name] = entry
    rel = np.array(rel)
    with np.errstate(invalid="ignore"):
        out["error"] = np.sqrt(np.nanmean(rel * rel, axis=0))
    out["relative_errors"] = rel
    if seed_outputs:
        rs = np.array(rel_spread)
        out["seed_relative_spread"] = float(np.sqrt(np.nanmean(rs * rs)))
    return out

"""`dembox identify`: the block's kinematics at impact from two orthogonal films (Appendix B).

1. **Synchronisation (Section 3.2, Fig. 5).** On each camera, the centre of the block is
   estimated as the mean of that camera's tracked points; its vertical coordinate is
   fitted, before and after the impact, by free-flight parabolas y = a + b t + g_y t^2 / 2
   (g known: the two parabolas then differ by a line and cross exactly once). Their
   intersection is that camera's impact time; frames within ``margin`` frames of it are
   left out of these fits, and the split is iterated until it stops moving.
2. **First guess.** With both cameras' times counted from their impact, each frame's
   pose (centre of mass and rotation) is fitted to the points seen on it (camera 2
   interpolated to camera 1's times), from many starting rotations on the frames nearest
   the impact and then frame after frame; lines and parabolas through these poses give
   the velocities, finite rotations the angular velocities.
3. **E1 (Eq. 18).** Least squares (scipy.optimize.least_squares) of the distances between
   the measured image coordinates and those of the model, over every frame of both
   cameras, with respect to the 18 parameters (position and rotation at t = 0, velocity
   and angular velocity before and after), the two cameras' impact times and the tracked
   points' block-frame coordinates. The model of Eqs. 14-17 with one change: the rotation
   is the torque-free motion of the block (Euler's equations with its inertia tensor)
   from the rotation at t = 0 and the angular velocity before / after, instead of angles
   growing linearly in time, which is exact in free flight whatever the spin. The points'
   coordinates carry a weak prior (``point_prior`` m, 2 mm by default) towards their
   nominal values, which keeps directions the films cannot see from drifting.

Standard errors: from the Jacobian at the optimum, with the residual variance of the fit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .block import Block
from .errors import InputError
from .kinematics import Kinematics
from .rigid import matrix_to_quat, matrix_to_rotvec, points_at, rotvec_to_matrix
from .tracks import CAMERA_AXES, Tracks

MARGIN_FRAMES = 2
MIN_FRAMES = 5
STARTS = 96


@dataclass
class Parabolas:
    camera: int
    impact_time: float             # s, camera clock
    before: tuple                  # (a, b): y = a + b (t - t_imp) + g_y (t - t_imp)^2 / 2, before
    after: tuple                   # the same after
    times: np.ndarray              # frame times (camera clock)
    centre: np.ndarray             # (n, 2) mean of the camera's points per frame
    horizontal_before: tuple       # (a, b): h = a + b (t - t_imp)
    horizontal_after: tuple


@dataclass
class Identification:
    kinematics: Kinematics
    parabolas: dict                # camera -> Parabolas
    residuals: np.ndarray          # (n, 2) model - measured, m, per tracks row
    model: np.ndarray              # (n, 2) model coordinates per tracks row
    taus: np.ndarray               # (n,) time from the impact of each tracks row
    summary: dict


# --------------------------------------------------------------------------- synchronisation
def _frame_means(tracks: Tracks, cam: int):
    pts = tracks.points_of(cam)
    idx = tracks.select(cam)
    t_all = tracks.time[idx]
    times = np.unique(t_all)
    sums = np.zeros((times.size, 2))
    counts = np.zeros(times.size, np.int64)
    pos = np.searchsorted(times, t_all)
    np.add.at(sums, pos, tracks.coords[idx])
    np.add.at(counts, pos, 1)
    full = counts == len(pts)
    return times[full], sums[full] / len(pts)


def _fit_line(t, y, curvature):
    """a, b of y = a + b t + curvature t^2 (least squares), with the rms residual."""
    A = np.column_stack([np.ones_like(t), t])
    rhs = y - curvature * t * t
    coef, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    return float(coef[0]), float(coef[1])


def synchronise(tracks: Tracks, cam: int, gy: float, margin: int = MARGIN_FRAMES) -> Parabolas:
    times, centre = _frame_means(tracks, cam)
    src = tracks.source
    if times.size < 2 * MIN_FRAMES + 2 * margin + 1:
        raise InputError(f"{src}: camera {cam}", f"at least {2 * MIN_FRAMES + 2 * margin + 1} frames showing all "
                         "of that camera's points", f"{times.size}", source=src)
    dt_frame = float(np.median(np.diff(times)))
    y = centre[:, 1]
    t_imp = float(times[int(np.argmin(y))])
    for _ in range(20):
        pre = times < t_imp - margin * dt_frame
        post = times > t_imp + margin * dt_frame
        if pre.sum() < MIN_FRAMES or post.sum() < MIN_FRAMES:
            raise InputError(f"{src}: camera {cam}",
                             f"at least {MIN_FRAMES} frames before and after the impact (the lowest point of "
                             f"the block's centre, near t = {t_imp:.4g} s)",
                             f"{int(pre.sum())} before and {int(post.sum())} after", source=src)
        a1, b1 = _fit_line(times[pre] - t_imp, y[pre], 0.5 * gy)
        a2, b2 = _fit_line(times[post] - t_imp, y[post], 0.5 * gy)
        if not b2 - b1 > 0:
            raise InputError(f"{src}: camera {cam}", "a rebound: the vertical velocity of the block's centre "
                             "larger after the impact than before", f"{b1:.3g} m/s before, {b2:.3g} m/s after",
                             source=src)
        new = t_imp + (a1 - a2) / (b2 - b1)
        if abs(new - t_imp) < 1e-9:
            t_imp = new
            break
        t_imp = new
    pre = times < t_imp - margin * dt_frame
    post = times > t_imp + margin * dt_frame
    a1, b1 = _fit_line(times[pre] - t_imp, y[pre], 0.5 * gy)
    a2, b2 = _fit_line(times[post] - t_imp, y[post], 0.5 * gy)
    h1 = _fit_line(times[pre] - t_imp, centre[pre, 0], 0.0)
    h2 = _fit_line(times[post] - t_imp, centre[post, 0], 0.0)
    return Parabolas(camera=cam, impact_time=float(t_imp), before=(a1, b1), after=(a2, b2), times=times,
                     centre=centre, horizontal_before=h1, horizontal_after=h2)


# --------------------------------------------------------------------------- per-frame poses
def _frame_observations(tracks: Tracks, taus: np.ndarray, frame_dt: float):
    """For each camera-1 frame time: list of (world axis, point, value) observations, camera 2
    interpolated linearly between its two bracketing frames of the same side of the impact."""
    out = []
    i1 = tracks.select(1)
    t1 = np.unique(taus[i1])
    cam2 = {}
    for p in tracks.points_of(2):
        idx = tracks.select(2, p)
        order = np.argsort(taus[idx])
        cam2[p] = (taus[idx][order], tracks.coords[idx][order])
    for tau in t1:
        obs = []
        rows = i1[taus[i1] == tau]
        for r in rows:
            p = int(tracks.point[r])
            obs.append((2, p, tracks.coords[r, 0]))
            obs.append((1, p, tracks.coords[r, 1]))
        for p, (tt, cc) in cam2.items():
            k = int(np.searchsorted(tt, tau))
            if k == 0 or k >= tt.size:
                continue
            ta, tb = tt[k - 1], tt[k]
            if tb - ta > 1.5 * frame_dt or (ta <= 0.0 < tb) or (ta < 0.0 <= tb):
                continue
            w = (tau - ta) / (tb - ta)
            c = (1 - w) * cc[k - 1] + w * cc[k]
            obs.append((0, p, c[0]))
            obs.append((1, p, c[1]))
        out.append((float(tau), obs))
    return out


def _pose_fit(obs, body, r_guess, R_guess):
    axes = np.array([o[0] for o in obs])
    pts = np.array([body[o[1]] for o in obs])
    vals = np.array([o[2] for o in obs])

    def res(x):
        R = rotvec_to_matrix(x[3:]) @ R_guess
        X = x[:3] + pts @ R.T
        return X[np.arange(len(obs)), axes] - vals

    sol = least_squares(res, np.concatenate([r_guess, np.zeros(3)]), method="lm")
    R = rotvec_to_matrix(sol.x[3:]) @ R_guess
    return sol.x[:3], R, float(np.sqrt(np.mean(sol.fun ** 2)))


def _track_poses(frames, body, r_of_tau, start_index, R_start_set):
    """Fit the frame at start_index from every rotation of R_start_set, keep the best, then
    follow the frames away from it (warm starts), in the order given."""
    tau0, obs0 = frames[start_index]
    best = None
    for R in R_start_set:
        r, Rf, rms = _pose_fit(obs0, body, r_of_tau(tau0), R)
        if best is None or rms < best[2]:
            best = (r, Rf, rms)
    poses = {start_index: best}
    for direction in (-1, 1):
        prev = best
        k = start_index + direction
        while 0 <= k < len(frames):
            tau, obs = frames[k]
            if len(obs) >= 6:
                r, R, rms = _pose_fit(obs, body, prev[0], prev[1])
                prev = (r, R, rms)
                poses[k] = prev
            k += direction
    return poses


def _angular_velocity(taus, Rs, use: int = 15):
    """Mean world angular velocity of the first `use` consecutive rotations (finite rotations)."""
    ws = []
    for k in range(min(use, len(Rs) - 1)):
        d = taus[k + 1] - taus[k]
        if d == 0:
            continue
        ws.append(matrix_to_rotvec(Rs[k + 1] @ Rs[k].T) / d)
    return np.mean(ws, axis=0) if ws else np.zeros(3)


# --------------------------------------------------------------------------- E1
#: the net rotation of the points' displacements is held to this (rad) by a penalty
GAUGE_RAD = 1.0e-5


def point_prior_gauge(nominal) -> float:
    """Scale turning a gauge angle (rad) into the units of the prior residuals."""
    return float(np.sqrt(np.mean(np.sum(nominal ** 2, axis=1)))) / GAUGE_RAD * 1e-3


NP = 25      # parameters before the points' coordinates


class _Model:
    """Residuals of E1 (Eq. 18) for the parameter vector
    x = [r0, phi, v-, w-, v+, w+, t_c1, t_c2, jump (dx, dz, dphi), points (3 P)]."""

    def __init__(self, tracks: Tracks, block: Block, gravity, names, nominal, R_ref, prior_weight, h_max):
        self.tracks = tracks
        self.J = block.inertia_unit / np.max(np.abs(block.inertia_unit))
        self.g = np.asarray(gravity, float)
        self.names = names
        self.nominal = nominal
        self.R_ref = R_ref
        self.prior_weight = prior_weight
        self.h_max = h_max
        self.cam = tracks.camera
        n = tracks.n
        self.haxis = np.where(self.cam == 1, CAMERA_AXES[1][0], CAMERA_AXES[2][0])
        self.rows = np.arange(n)
        self.gauge_scale = float(np.sum(nominal ** 2)) or 1.0
        self.gauge_weight = prior_weight * point_prior_gauge(nominal)
        self.mask = np.ones(n, bool)

    def unpack(self, x):
        P = len(self.names)
        return dict(r0=x[0:3], phi=x[3:6], vb=x[6:9], wb=x[9:12], va=x[12:15], wa=x[15:18],
                    t1=x[18], t2=x[19], dr=np.array([x[20], 0.0, x[21]]), dphi=x[22:25],
                    pts=x[NP:NP + 3 * P].reshape(P, 3))

    def poses(self, x):
        """(R0, r0) of the flight before and after the impact at t = 0."""
        u = self.unpack(x)
        R0 = rotvec_to_matrix(u["phi"]) @ self.R_ref
        return R0, u["r0"], rotvec_to_matrix(u["dphi"]) @ R0, u["r0"] + u["dr"]

    def taus(self, x):
        return self.tracks.time - np.where(self.cam == 1, x[18], x[19])

    def coords(self, x):
        u = self.unpack(x)
        R0, r0, R0a, r0a = self.poses(x)
        taus = self.taus(x)
        X = points_at(R0, r0, u["vb"], u["wb"], u["va"], u["wa"], self.J, self.g, taus, u["pts"],
                      self.tracks.point, self.h_max, R0_after=R0a, r0_after=r0a)
        return np.column_stack([X[self.rows, self.haxis], X[:, 1]]), taus

    def residuals(self, x):
        m, _ = self.coords(x)
        r = (m - self.tracks.coords)[self.mask].ravel()
        u = self.unpack(x)
        d = u["pts"] - self.nominal
        prior = d.ravel() * self.prior_weight
        # gauge: the points' displacements from their nominal places carry no net rotation
        # (the block frame is the nominal shape's; a rotation of all points would otherwise
        # trade against the rotation of the block, which free flight only weakly fixes)
        gauge = np.sum(np.cross(self.nominal, d), axis=0) / self.gauge_scale * self.gauge_weight
        return np.concatenate([r, prior, gauge])


def identify(tracks: Tracks, block: Block, *, gravity=(0.0, -9.81, 0.0), point_prior: float = 2.0e-3,
             margin: int = MARGIN_FRAMES, h_max: float = 2.0e-4, fix_points: bool = False,
             continuous: bool = False) -> Identification:
    src = tracks.source
    missing = [n for n in tracks.names if n not in block.points]
    if missing:
        listed = ", ".join(block.points) or "none"
        raise InputError(f"{src}: point {missing[0]!r}", f"a point listed in the block file's [points] ({listed})",
                         "a point the block file does not define", source=src)
    for cam in (1, 2):
        if not np.any(tracks.camera == cam):
            raise InputError(f"{src}: camera {cam}", "rows of both cameras (1 and 2)", "no row", source=src)
    g = np.asarray(gravity, float)
    gy = float(g[1])
    par = {cam: synchronise(tracks, cam, gy, margin) for cam in (1, 2)}
    frame_dt = float(np.median(np.concatenate([np.diff(par[c].times) for c in (1, 2)])))
    names = tracks.names
    nominal = np.array([block.points[n] for n in names])

    # first guess: poses frame by frame
    t_c = np.where(tracks.camera == 1, par[1].impact_time, par[2].impact_time)
    taus = tracks.time - t_c
    p1, p2 = par[1], par[2]

    def r_of_tau(tau):
        side = "before" if tau <= 0 else "after"
        z = getattr(p1, "horizontal_" + side)
        x = getattr(p2, "horizontal_" + side)
        a, b = getattr(p1, side)
        return np.array([x[0] + x[1] * tau, a + b * tau + 0.5 * gy * tau * tau, z[0] + z[1] * tau])

    frames = _frame_observations(tracks, taus, frame_dt)
    ftaus = np.array([f[0] for f in frames])
    starts = Rotation.random(STARTS, random_state=12345).as_matrix()
    guess = {}
    for side in ("before", "after"):
        sel = np.flatnonzero(ftaus < -margin * frame_dt if side == "before" else ftaus > margin * frame_dt)
        if sel.size < MIN_FRAMES:
            raise InputError(f"{src}", f"at least {MIN_FRAMES} frames of camera 1 {side} the impact",
                             f"{sel.size}", source=src)
        sub = [frames[i] for i in sel]
        start = len(sub) - 1 if side == "before" else 0
        poses = _track_poses(sub, nominal, r_of_tau, start, starts)
        ks = sorted(poses)
        tt = np.array([sub[k][0] for k in ks])
        rr = np.array([poses[k][0] for k in ks])
        RR = [poses[k][1] for k in ks]
        if side == "before":
            tt, rr, RR = tt[::-1], rr[::-1], RR[::-1]          # nearest the impact first
        vel = np.array([_fit_line(tt, rr[:, a], 0.5 * g[a])[1] for a in range(3)])
        pos0 = np.array([_fit_line(tt, rr[:, a], 0.5 * g[a])[0] for a in range(3)])
        w = _angular_velocity(tt, RR)
        R0 = rotvec_to_matrix(w * (0.0 - tt[0])) @ RR[0]
        guess[side] = dict(r0=pos0, v=vel, w=w, R0=R0, rms=float(np.median([poses[k][2] for k in ks])))
    R_ref = guess["before"]["R0"]
    x0 = np.concatenate([0.5 * (guess["before"]["r0"] + guess["after"]["r0"]), np.zeros(3),
                         guess["before"]["v"], guess["before"]["w"], guess["after"]["v"], guess["after"]["w"],
                         [par[1].impact_time, par[2].impact_time], np.zeros(5), nominal.ravel()])

    # E1: the points fixed first (their prior then weighted with that fit's residual), then all
    sigma_guess = max(guess["before"]["rms"], guess["after"]["rms"], 1e-6)
    model = _Model(tracks, block, g, names, nominal, R_ref, sigma_guess / point_prior, h_max)
    fixed = np.zeros(x0.size, bool)
    fixed[NP:] = True
    fixed[20:25] = True                    # no jump in the first fits

    def solve(x_start, free, window=None):
        model.mask = np.ones(tracks.n, bool) if window is None else np.abs(model.taus(x_start)) <= window
        xf = x_start.copy()

        def f(z):
            xf[free] = z
            return model.residuals(xf)

        sol = least_squares(f, x_start[free], method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                            max_nfev=2000)
        xf[free] = sol.x
        return xf, sol

    x = x0
    for window in (20 * frame_dt, None):
        x, _ = solve(x, ~fixed, window)
        # recentre the rotation parameters on the current estimate
        model.R_ref = rotvec_to_matrix(x[3:6]) @ model.R_ref
        x[3:6] = 0.0
    m, _ = model.coords(x)
    rms_fixed = float(np.sqrt(np.mean((m - tracks.coords) ** 2)))
    free = np.ones(x.size, bool)
    if fix_points:
        free[NP:] = False
    if continuous:
        free[20:25] = False
    model.prior_weight = max(rms_fixed, 1e-7) / point_prior
    model.gauge_weight = model.prior_weight * point_prior_gauge(nominal)
    model.mask = np.ones(tracks.n, bool)
    for _ in range(2):
        x, sol = solve(x, free)
        model.R_ref = rotvec_to_matrix(x[3:6]) @ model.R_ref
        x[3:6] = 0.0
    x, sol = solve(x, free)

    m, taus = model.coords(x)
    res = m - tracks.coords
    n_obs = res.size
    n_par = int(free.sum())
    dof = max(n_obs - n_par, 1)
    s2 = float(np.sum(res ** 2) / dof)
    Jm = sol.jac
    try:
        cov = np.linalg.pinv(Jm.T @ Jm) * s2
        std_free = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        std_free = np.full(n_par, math.nan)
    std = np.full(x.size, math.nan)
    std[free] = std_free
    u = model.unpack(x)
    R0, r0, R0a, r0a = model.poses(x)
    per = {}
    for cam in (1, 2):
        for p, name in enumerate(names):
            sel = (tracks.camera == cam) & (tracks.point == p)
            if np.any(sel):
                d = res[sel]
                per[f"camera{cam}_{name}"] = {"rows": int(sel.sum()), "rms": float(np.sqrt(np.mean(d ** 2))),
                                              "max": float(np.max(np.abs(d)))}
    e1 = float(np.sum(res ** 2))
    summary = {
        "E1": e1, "rms": float(np.sqrt(np.mean(res ** 2))), "max": float(np.max(np.abs(res))),
        "observations": int(n_obs), "parameters": n_par, "frames_camera1": int(par[1].times.size),
        "frames_camera2": int(par[2].times.size), "points": list(names),
        "points_moved": {n: float(np.linalg.norm(u["pts"][k] - nominal[k])) for k, n in enumerate(names)},
        "rms_points_fixed": rms_fixed, "converged": bool(sol.success), "message": str(sol.message),
        "per_camera_point": per,
    }
    fit = {"E1_m2": e1, "rms_m": summary["rms"], "max_m": summary["max"], "observations": int(n_obs),
           "parameters": n_par, "point_prior_m": float(point_prior),
           "per_camera_point": {k: {"rows": v["rows"], "rms_m": v["rms"], "max_m": v["max"]} for k, v in per.items()}}
    unc = {"position_m": std[0:3].tolist(), "rotation_rad": std[3:6].tolist(),
           "velocity_before_m_s": std[6:9].tolist(), "angular_velocity_before_rad_s": std[9:12].tolist(),
           "velocity_after_m_s": std[12:15].tolist(), "angular_velocity_after_rad_s": std[15:18].tolist(),
           "impact_time_camera1_s": float(std[18]), "impact_time_camera2_s": float(std[19])}
    if not continuous:
        unc["position_jump_m"] = [float(std[20]), 0.0, float(std[21])]
        unc["rotation_jump_rad"] = std[22:25].tolist()
    cameras = {}
    for cam, t in ((1, x[18]), (2, x[19])):
        pb = par[cam]
        cameras[cam] = {"impact_time": float(t), "parabola_impact_time": pb.impact_time,
                        "frames": int(pb.times.size),
                        "parabola_before": [float(pb.before[0]), float(pb.before[1]), 0.5 * gy],
                        "parabola_after": [float(pb.after[0]), float(pb.after[1]), 0.5 * gy]}
    pts = {n: u["pts"][k].copy() for k, n in enumerate(names)}
    kin_block = Block(**{**block.__dict__, "points": pts})
    after = {} if continuous else {"position_after": r0a.copy(), "orientation_after": matrix_to_quat(R0a)}
    fit["model"] = "continuous (Appendix B)" if continuous else "pose jump at the impact (vertical position continuous)"
    kin = Kinematics(block=kin_block, position=r0.copy(), orientation=matrix_to_quat(R0), **after,
                     velocity_before=u["vb"].copy(), angular_velocity_before=u["wb"].copy(),
                     velocity_after=u["va"].copy(), angular_velocity_after=u["wa"].copy(), gravity=g,
                     window=(float(taus.min()), float(taus.max())), frame_interval=frame_dt,
                     title=f"identified from {src}", source=src, cameras=cameras, fit=fit, uncertainty=unc)
    return Identification(kinematics=kin, parabolas=par, residuals=res, model=m, taus=taus, summary=summary)

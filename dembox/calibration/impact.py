"""One impact simulated from its identified pre-impact state, compared with its identified
rebound: E2 (Eq. 5).

The block starts ``n0`` frames before the impact (the first frame at which, on its
identified pre-impact free flight, its lowest point is at least ``clearance`` above the
target), in the pose and with the velocities of that flight there. It is simulated by
the engine (dembox.engine.simulation, the same code as `dembox run`) with the candidate
contact law, and compared at every frame time t_j = j * frame_interval, 0 < t_j <= tau,
with the identified post-impact kinematics:

    E2 = sum_j sum_i | x_i^sim(t_j) - x_i^id(t_j) |       (i over the block's corners)

The corners are the core vertices (the centres of the corner spheres: 8 for a brick).
tau = ``horizon`` * tau_ref, tau_ref = block length / impact speed (paper: 10), cut
at the last tracked frame. The target is a horizontal plane at y = ``surface`` (the
paper's frame: the origin O is the point of impact, on the support), or
``"touching"``: the height of the block's lowest point at t = 0, or explicit supports
in scenario syntax (impact frame).
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import tomli_w

from .kinematics import Kinematics
from .rigid import matrix_to_quat, points_at, quat_to_matrix, state_at

PARAMETERS = ("en2", "mu", "kn", "kt_kn")
PLANE_HALF = 1.0          # m, half side of the default target plane
PLANE_RADIUS = 1.0e-3     # m, rounding of the default target plane


@dataclass
class Target:
    material: str = "support"
    density: float = 1000.0
    surface: float | str = 0.0               # m, or "touching"
    supports: list = field(default_factory=list)   # explicit supports (scenario tables), impact frame


@dataclass
class ImpactCase:
    """An identified impact prepared for simulation (compute once, simulate many times)."""
    name: str
    kinematics: Kinematics
    block_material: str
    block_density: float
    target: Target
    times: np.ndarray          # (N,) s, comparison times after the impact
    identified: np.ndarray     # (N, nc, 3) identified corner positions, m
    n0: int                    # frames simulated before the impact
    start: dict                # state at -n0 * frame_interval
    supports: list             # the target as scenario support tables
    surface_height: float
    tau_ref: float
    horizon: float             # s, last comparison time
    dt_safety: float = 0.25

    @property
    def frame_interval(self) -> float:
        return self.kinematics.frame_interval


def prepare(name: str, kin: Kinematics, block_material: str, block_density: float, target: Target, *,
            horizon: float = 10.0, clearance: float = 1.0e-4, dt_safety: float = 0.25) -> ImpactCase:
    block = kin.block
    dt = kin.frame_interval
    R0 = kin.rotation
    J = block.inertia_unit
    g = kin.gravity
    if target.surface == "touching":
        ys = block.lowest(R0, kin.position)
    else:
        ys = float(target.surface)
    tau_ref = block.length / max(kin.impact_speed, 1e-9)
    t_end = min(horizon * tau_ref, kin.window[1])
    n = int(math.floor(t_end / dt + 1e-9))
    if n < 1:
        raise ValueError(f"{name}: no frame after the impact within the horizon")
    times = dt * np.arange(1, n + 1)
    nc = block.corners.shape[0]
    pidx = np.tile(np.arange(nc), n)
    X = points_at(R0, kin.position, kin.velocity_before, kin.angular_velocity_before, kin.velocity_after,
                  kin.angular_velocity_after, J, g, np.repeat(times, nc), block.corners, pidx,
                  R0_after=kin.rotation_after, r0_after=kin.start_after)
    identified = X.reshape(n, nc, 3)
    # start: the first frame before the impact where the block clears the target
    n0 = 1
    while True:
        r, R, v, w = state_at(-n0 * dt, R0, kin.position, kin.velocity_before, kin.angular_velocity_before, J, g)
        if block.lowest(R, r) >= ys + clearance or -n0 * dt <= kin.window[0] - 1e-12:
            break
        n0 += 1
    if target.supports:
        supports = copy.deepcopy(target.supports)
    else:
        c = kin.position
        supports = [{"name": "target", "type": "rectangle", "material": target.material,
                     "origin": [float(c[0] - PLANE_HALF), float(ys - PLANE_RADIUS), float(c[2] - PLANE_HALF)],
                     "u": [2.0 * PLANE_HALF, 0.0, 0.0], "v": [0.0, 0.0, 2.0 * PLANE_HALF],
                     "radius": PLANE_RADIUS}]
    start = {"position": r, "rotation": R, "velocity": v, "angular_velocity": w}
    return ImpactCase(name=name, kinematics=kin, block_material=block_material, block_density=block_density,
                      target=target, times=times, identified=identified, n0=n0, start=start, supports=supports,
                      surface_height=ys, tau_ref=tau_ref, horizon=float(times[-1]), dt_safety=dt_safety)


def scenario_doc(case: ImpactCase, params: dict) -> dict:
    """The scenario (as a TOML document) of the impact with contact law `params`."""
    kin = case.kinematics
    dt = case.frame_interval
    f = (lambda v: [float(x) for x in v])
    mats = {case.block_material: {"density": float(case.block_density)}}
    if case.target.material not in mats:
        mats[case.target.material] = {"density": float(case.target.density)}
    law = {k: float(params[k]) for k in PARAMETERS}
    st = case.start
    return {
        "format": 1,
        "title": f"impact {case.name}",
        "simulation": {"dt": "auto", "dt_safety": float(case.dt_safety),
                       "duration": float((case.n0 + case.times.size) * dt), "gravity": f(kin.gravity), "seed": 1},
        "output": {"file": "impact.h5", "snapshot_every": float(dt), "checkpoint_every": float(dt)},
        "materials": mats,
        "interactions": [{"pair": [case.block_material, case.target.material], **law}],
        "shapes": {"block": copy.deepcopy(kin.block.shape_table)},
        "bodies": [{"name": "block", "shape": "block", "material": case.block_material,
                    "position": f(st["position"]), "orientation": f(matrix_to_quat(st["rotation"])),
                    "velocity": f(st["velocity"]), "angular_velocity": f(st["angular_velocity"])}],
        "supports": copy.deepcopy(case.supports),
    }


def simulate(case: ImpactCase, params: dict, *, keep: bool = False) -> dict:
    """Simulate the impact with contact law `params`; E2 and what came with it."""
    import time as _time
    from ..engine.simulation import EngineError, Simulation
    from ..model import build_model
    from ..scenario import parse_scenario
    t0 = _time.perf_counter()
    doc = scenario_doc(case, params)
    sc = parse_scenario(tomli_w.dumps(doc), source=f"<impact {case.name}>")
    model = build_model(sc, allow_unstable_dt=True)
    sim = Simulation(model)
    sim.initialise()
    steps = int(round(case.frame_interval / sim.dt))
    verts = np.asarray(model.shapes["block"].vertices, float).reshape(-1, 3)   # principal frame
    n = case.times.size
    X = np.full((n, verts.shape[0], 3), np.nan)
    contact_frames = 0
    failed = ""
    try:
        sim.advance(case.n0 * steps)
        for j in range(n):
            sim.advance(steps)
            R = quat_to_matrix(sim.state.quat[0])
            X[j] = sim.state.pos[0] + verts @ R.T
            contact_frames += sim.n_contacts > 0
    except EngineError as exc:
        failed = str(exc)
    d = np.linalg.norm(X - case.identified, axis=2)
    e2 = float(np.sum(d)) if not failed else math.inf
    out = {"E2": e2, "mean_distance": e2 / d.size if not failed else math.inf,
           "final_distance": float(np.mean(d[-1])) if not failed else math.inf,
           "frames": int(n), "corners": int(verts.shape[0]), "dt": float(sim.dt), "steps": int(sim.step),
           "contact_frames": int(contact_frames), "failed": failed, "wall": _time.perf_counter() - t0}
    if keep:
        out["simulated"] = X
        out["distances"] = d
    return out

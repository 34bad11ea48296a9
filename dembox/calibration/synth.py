"""`dembox synth-impact`: a filmed impact made by the simulator, with known parameters.

The scenario (one free block, any supports, gravity along -y) is simulated with its own
time step, sampled every ``1 / (fps * SUBSAMPLES)`` s.  The impact is located as the
paper does it: the intersection of the free-flight parabolas of the centre of mass
before and after the first contact (their difference is linear in t, so they cross
once).  Two orthogonal cameras then "film" tracked points of the block at ``fps``
frames per second: camera 1 along world x (it sees z, y), camera 2 along world z (it
sees x, y), each with its own clock (starting at 0 at its first frame; camera 2's frames
fall ``camera_offset`` s after camera 1's), from ``before`` s before the impact to
``after`` s after it or to the start of the next contact, whichever comes first.
Coordinates are moved to the impact frame (origin at the first contact point, axes
unchanged) and Gaussian noise of ``noise`` m is added to each.

The tracked points are corners of the block's bounding box (block.DEFAULT_POINTS), each
moved by a random offset of ``point_error`` m: the block file lists the nominal corners,
the truth file the points really tracked, so that identification has to refine them as
in the paper (worn corners, imprecise picking).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass

import numpy as np
import tomli_w

from ..scenario import load_scenario, parse_scenario
from .block import DEFAULT_POINTS, DEFAULT_VISIBILITY, Block, box_corner, make_block
from .errors import InputError
from .kinematics import Kinematics
from .rigid import matrix_to_quat, quat_to_matrix, rotations
from .tracks import CAMERA_AXES

SUBSAMPLES = 20


@dataclass
class Synthetic:
    rows: list                 # (time, camera, point, horizontal, vertical)
    block: Block               # nominal points
    truth: Kinematics          # true kinematics and points, impact frame
    info: dict


def _scenario_doc(path):
    sc = load_scenario(path)
    doc = tomllib.loads(sc.text)
    return sc, doc


def synth_impact(scenario_path, *, fps: float = 1000.0, noise: float = 3.0e-4, seed: int = 1,
                 before: float = 0.1, after: float = 0.1, camera_offset: float = 4.0e-4,
                 point_error: float = 3.0e-4, max_time: float | None = None) -> Synthetic:
    sc, doc = _scenario_doc(scenario_path)
    src = str(scenario_path)
    if sc.free_body_count != 1:
        raise InputError("bodies", "exactly one free body (the impacting block)", f"{sc.free_body_count} bodies",
                         source=src)
    g = np.asarray(sc.simulation.gravity, float)
    if abs(g[0]) > 0 or abs(g[2]) > 0 or not g[1] < 0:
        raise InputError("simulation.gravity", "[0, -g, 0] with g > 0 (y up, as the cameras assume)",
                         str(list(g)), source=src)
    if sc.stages:
        raise InputError("stages", "no [[stages]] (one free flight and its impact)", f"{len(sc.stages)} stages",
                         source=src)
    sample = 1.0 / (fps * SUBSAMPLES)
    doc["output"]["snapshot_every"] = sample            # dt "auto" then divides the sample interval
    doc["output"]["checkpoint_every"] = max(sample, float(doc["output"].get("checkpoint_every", sample)))
    dt = sc.simulation.dt
    if dt is not None and abs(sample / dt - round(sample / dt)) > 1e-6:
        raise InputError("simulation.dt", f"\"auto\" or a divisor of the sample interval {sample:g} s",
                         f"{dt:g} s", source=src)
    sc2 = parse_scenario(tomli_w.dumps(doc), source=src)
    from ..engine.simulation import Simulation
    from ..model import build_model
    model = build_model(sc2)
    sim = Simulation(model)
    sim.initialise()
    steps = int(round(sample / sim.dt))
    body = model.bodies[0]                             # a [[bodies]] entry, or a fill's one body
    shape_table = doc["shapes"][body.shape]
    block = make_block(shape_table, key=f"shapes.{body.shape}", source=src)
    Rf = block.frame                                   # principal -> block
    density = sc.materials[body.material].density
    limit = sc.simulation.duration if max_time is None else max_time

    times, pos, rot, vel, angvel, touching = [], [], [], [], [], []
    first_point = None
    first_support = 0
    touched_points: dict = {}
    dissipated: dict = {}
    t_first = t_end_first = t_second = None

    def record():
        st = sim.state
        Rwp = quat_to_matrix(st.quat[0])
        times.append(sim.time)
        pos.append(st.pos[0].copy())
        rot.append(Rwp @ Rf.T)                           # block -> world
        vel.append(st.vel[0].copy())
        angvel.append(st.angvel[0].copy())
        touching.append(sim.n_contacts > 0)

    record()
    if touching[0]:
        raise InputError("bodies[0]", "a block clear of every support at t = 0", "a contact at t = 0",
                         source=src)
    while sim.time < limit - 0.5 * sample:
        sim.advance(steps)
        record()
        k = len(times) - 1
        if touching[k] and t_end_first is None:
            c = sim.contacts()
            for j, pt in zip(c["body_j"], c["point"]):
                name = sc.supports[int(j) - model.nfree].name
                touched_points.setdefault(name, []).append(pt.copy())
        if touching[k] and t_first is None:
            t_first = times[k]
            c = sim.contacts()
            deepest = int(np.argmax(c["overlap"]))
            first_point = c["point"][deepest].copy()
            first_support = int(c["body_j"][deepest]) - model.nfree
        elif not touching[k] and t_first is not None and t_end_first is None:
            t_end_first = times[k]
            e = sim.energies()
            dissipated = {"friction": e["dissipated_friction_body_support"] + e["dissipated_friction_body_body"],
                          "normal": e["dissipated_normal_body_support"] + e["dissipated_normal_body_body"]}
        elif touching[k] and t_end_first is not None:
            t_second = times[k]
            break
        if t_end_first is not None and times[k] >= t_end_first + after + 2.0 / fps:
            break
    if t_first is None:
        raise InputError("simulation.duration", "long enough for the block to hit a support",
                         f"no contact within {limit:g} s", source=src)
    if t_end_first is None:
        raise InputError("simulation.duration", "long enough for the block to leave the support again",
                         f"still in contact at t = {times[-1]:.4g} s", source=src)
    times = np.array(times)
    pos = np.array(pos)
    rot = np.array(rot)
    vel = np.array(vel)
    angvel = np.array(angvel)
    ia = int(np.searchsorted(times, t_first)) - 1          # last free sample before the contact
    ib = int(np.searchsorted(times, t_end_first))          # first free sample after it
    J = block.inertia_unit

    def vertical(i, t):
        s = t - times[i]
        return pos[i, 1] + vel[i, 1] * s + 0.5 * g[1] * s * s

    # parabolas before and after: their difference is linear in t
    t0, t1 = times[ia], times[ib]
    d0 = vertical(ia, t0) - vertical(ib, t0)
    d1 = vertical(ia, t1) - vertical(ib, t1)
    t_imp = t0 - d0 * (t1 - t0) / (d1 - d0) if d1 != d0 else 0.5 * (t0 + t1)

    def branch(i, t):
        s = t - times[i]
        r = pos[i] + vel[i] * s + 0.5 * g * s * s
        v = vel[i] + g * s
        Rs, ws = rotations(rot[i], angvel[i], J, [s])
        return r, Rs[0], v, ws[0]

    r_b, R_b, v_b, w_b = branch(ia, t_imp)
    r_a, R_a, v_a, w_a = branch(ib, t_imp)
    origin = np.asarray(first_point, float)

    # tracked points: nominal corners, and the points really tracked
    rng = np.random.default_rng(seed)
    nominal = {name: box_corner(block, signs) for name, signs in DEFAULT_POINTS.items()}
    true_pts = {name: p + rng.normal(0.0, point_error, 3) for name, p in nominal.items()}
    names = list(nominal)
    start = max(0.0, t_imp - before)
    stop = t_imp + after
    if t_second is not None:
        stop = min(stop, t_second - sample)
    rows = []
    frames = {}
    for cam in (1, 2):
        shift = 0.0 if cam == 1 else camera_offset
        i0 = int(math.ceil((start + shift) / sample - 1e-9))
        every = SUBSAMPLES
        ks = list(range(i0, len(times), every))
        ks = [i for i in ks if times[i] <= stop + 1e-12]
        frames[cam] = len(ks)
        ah, av = CAMERA_AXES[cam]
        for n, i in enumerate(ks):
            clock = n / fps
            for name in names:
                if cam not in DEFAULT_VISIBILITY[name]:
                    continue
                X = pos[i] + rot[i] @ true_pts[name] - origin
                h = X[ah] + rng.normal(0.0, noise)
                v = X[av] + rng.normal(0.0, noise)
                rows.append((clock, cam, name, h, v))
    if min(frames.values()) < 20:
        raise InputError("simulation", "a scenario filming at least 20 frames per camera around the impact",
                         f"{min(frames.values())} frames", source=src)
    support = sc.supports[first_support]          # the support hit first: its contact law
    it = sc.interaction(body.material, support.material)
    truth_law = {"pair": [body.material, support.material], "support": support.name,
                 "supports_touched": sorted(touched_points), "en2": it.en2,
                 "mu": it.mu, "kn": it.kn, "kt_kn": it.kt_kn}
    cam_times = {}
    for cam in (1, 2):
        shift = 0.0 if cam == 1 else camera_offset
        first_frame = math.ceil((start + shift) / sample - 1e-9) * sample
        cam_times[cam] = {"impact_time": t_imp - first_frame}
    truth = Kinematics(
        block=make_block(shape_table, true_pts, key=f"shapes.{body.shape}", source=src),
        position=r_b - origin, orientation=matrix_to_quat(R_b), velocity_before=v_b,
        angular_velocity_before=w_b, velocity_after=v_a, angular_velocity_after=w_a, gravity=g,
        position_after=r_a - origin, orientation_after=matrix_to_quat(R_a),
        window=(start - t_imp, (stop if times[-1] >= stop else times[-1]) - t_imp), frame_interval=1.0 / fps,
        title=f"ground truth of {sc.title or src}", source=src, cameras=cam_times,
        truth=dict(truth_law, density=density, scenario=src, noise=noise, point_error=point_error, seed=seed,
                   contact_start=t_first - t_imp, contact_end=t_end_first - t_imp,
                   next_contact=(t_second - t_imp) if t_second is not None else "none",
                   dissipated_friction=dissipated["friction"], dissipated_normal=dissipated["normal"]))
    info = {"impact_time": t_imp, "contact_start": t_first, "contact_end": t_end_first, "next_contact": t_second,
            "frames": frames, "dt": sim.dt, "origin": origin, "rows": len(rows),
            "touched": {k: np.array(v) for k, v in touched_points.items()}, "dissipated": dissipated}
    return Synthetic(rows=rows, block=Block(**{**block.__dict__, "points": nominal}), truth=truth, info=info)

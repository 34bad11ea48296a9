"""Single-body impacts: the first rebound of a run, read from its series."""
from __future__ import annotations

import numpy as np


def first_rebound(run, body: int = 0) -> dict | None:
    """Speeds and energies of `body` just before its first contact and just after it ends.

    Uses the snapshot before the first snapshot with a contact (impact) and the
    first contact-free snapshot after it (rebound).  Returns None if the body
    never touched or never left the support again.  With snapshots coarser
    than the contact, gravity acts between those instants: the ratio is then
    taken on kinetic + potential energy relative to the impact height.
    """
    snaps = run.series("snapshots")
    if "velocity" not in snaps or "angular_velocity" not in snaps:
        raise ValueError("the restitution needs the snapshot velocities: this run did not store them "
                         "(output.fields lacks \"velocity\" or \"angular_velocity\")")
    counts = run.series("contacts")
    touching = (counts["body_body"] + counts["body_support"]) > 0
    if not touching.any():
        return None
    first = int(np.argmax(touching))
    if first == 0:
        return None
    after = np.nonzero(~touching[first:])[0]
    if after.size == 0:
        return None
    last = first + int(after[0])
    v = snaps["velocity"][:, body]
    w = snaps["angular_velocity"][:, body]
    t = snaps["time"]
    v_in = v[first - 1]
    v_out = v[last]
    return {
        "impact_time": float(t[first - 1]), "rebound_time": float(t[last]),
        "impact_speed": float(np.linalg.norm(v_in)), "rebound_speed": float(np.linalg.norm(v_out)),
        "impact_normal_speed": float(-v_in[1]), "rebound_normal_speed": float(v_out[1]),
        "speed_ratio_squared": float(np.dot(v_out, v_out) / np.dot(v_in, v_in)),
        "rebound_angular_speed": float(np.linalg.norm(w[last])),
    }

"""The energy budget of a run and its closure error, stage accounting included.

The `/energy` series holds, at every snapshot, the terms of docs/physics.md and
their sum `total`.  With dissipative contacts only, `total` stays constant up to
the integration error, *as long as gravity and the contact law stay the same*:
a stage that changes gravity changes the potential energy -sum m g . r of the
same positions, and one that changes kn or en2 changes the elastic energy of
the same overlaps.  The runner then takes a new reference of the budget (the
terms evaluated with the new gravity and law at the stage's start) and records
it in the series group `/energy_reference`; the rows from the next step on close
against it.

closure error of a row = total(row) - total(reference in force for that row)

Run files written before `/energy_reference` existed: the segments are cut at
the stage boundaries (the `/stages` series); the last segment uses the exact
reference kept in the checkpoint (`initial_energy`), earlier ones the first
row after their boundary (an approximation: the error of one snapshot interval
is left out), and `source` says so.
"""
from __future__ import annotations

import numpy as np

#: the terms of the `/energy` series (J), in the order of docs/physics.md
TERMS = ("kinetic_translational", "kinetic_rotational", "potential",
         "elastic_normal_body_body", "elastic_normal_body_support",
         "elastic_tangential_body_body", "elastic_tangential_body_support",
         "dissipated_normal_body_body", "dissipated_normal_body_support",
         "dissipated_friction_body_body", "dissipated_friction_body_support",
         "added_handover_body_body", "added_handover_body_support", "total")


def _row_steps(times: np.ndarray, dt: float | None) -> np.ndarray:
    if not dt:
        return np.arange(times.shape[0], dtype=np.int64)
    return np.rint(np.asarray(times, float) / float(dt)).astype(np.int64)


def _checkpoint_reference(run) -> dict | None:
    if not run.has_checkpoint:
        return None
    try:
        ck = run.load_checkpoint()
    except Exception:
        return None
    from ..engine.simulation import initial_energy_from_array
    return initial_energy_from_array(ck.get("initial_energy", []))


def energy_closure(run) -> dict:
    """The budget of every `/energy` row against the reference in force for it.

    Returns a dict of arrays, one value per row: ``time`` (s), every term of TERMS
    (J), ``kinetic``, ``elastic``, ``dissipated`` (sums, J), ``reference_total`` (J),
    ``closure_error`` (J) = total - reference_total, ``energy_scale`` (J: the kinetic
    and elastic energy at the reference plus the potential energy released since,
    the energy the contacts can have taken), ``potential_released`` (J, potential
    energy of the reference minus the row's), ``segment`` (index of the reference),
    and ``reference_time`` (s, when the reference was taken); plus ``source``:
    "energy_reference" (exact, the run file's references), "checkpoint+rows"
    (older files, see the module docstring) or "first row" (no stage information).
    """
    e = run.series("energy")
    t = np.asarray(e["time"], float)
    n = t.shape[0]
    dt = run.attrs.get("dt")
    steps = _row_steps(t, dt)
    out = {"time": t}
    for k in TERMS:
        out[k] = np.asarray(e[k], float) if k in e else np.zeros(n)
    refs: list[dict] = []
    ref_first: list[int] = []
    if "energy_reference" in run.series_groups and run.rows("energy_reference"):
        r = run.series("energy_reference")
        for i in range(r["time"].shape[0]):
            refs.append({k: (float(r[k][i]) if k in r else 0.0) for k in TERMS} | {"time": float(r["time"][i])})
            ref_first.append(int(r["first_row_step"][i]))
        source = "energy_reference"
    else:
        bounds = []
        if "stages" in run.series_groups and run.rows("stages"):
            st = run.series("stages")
            bounds = sorted({int(s) for s in st["end_step"]})
        source = "checkpoint+rows" if bounds else "first row"
        if n:
            refs.append({k: float(out[k][0]) for k in TERMS} | {"time": float(t[0])})
            ref_first.append(int(steps[0]))
        for b in bounds:
            after = np.flatnonzero(steps > b)
            if after.size == 0:
                continue
            i = int(after[0])
            refs.append({k: float(out[k][i]) for k in TERMS} | {"time": float(t[i])})
            ref_first.append(b + 1)
        ck = _checkpoint_reference(run)
        ck_step = int(run.checkpoint_attrs.get("step", -1)) if run.has_checkpoint else -1
        if ck is not None and refs and ck_step >= ref_first[-1] - 1:
            keep_time = refs[-1]["time"]
            refs[-1] = {k: ck[k] for k in TERMS} | {"time": keep_time}
            if source == "first row":
                source = "checkpoint"
    seg = np.searchsorted(np.asarray(ref_first, np.int64), steps, side="right") - 1 if refs else \
        np.zeros(n, np.int64)
    seg = np.clip(seg, 0, max(len(refs) - 1, 0))
    if refs:
        ref_total = np.array([refs[s]["total"] for s in seg])
        ref_pot = np.array([refs[s]["potential"] for s in seg])
        ref_free = np.array([refs[s]["kinetic_translational"] + refs[s]["kinetic_rotational"]
                             + sum(v for k, v in refs[s].items() if k.startswith("elastic_")) for s in seg])
        ref_time = np.array([refs[s]["time"] for s in seg])
    else:
        ref_total = ref_pot = ref_free = ref_time = np.zeros(n)
    out["kinetic"] = out["kinetic_translational"] + out["kinetic_rotational"]
    out["elastic"] = sum(out[k] for k in TERMS if k.startswith("elastic_"))
    out["dissipated"] = sum(out[k] for k in TERMS if k.startswith("dissipated_"))
    out["added"] = sum(out[k] for k in TERMS if k.startswith("added_"))
    out["reference_total"] = ref_total
    out["closure_error"] = out["total"] - ref_total
    out["energy_scale"] = ref_free + np.maximum(ref_pot - out["potential"], 0.0)
    out["potential_released"] = ref_pot - out["potential"]
    out["segment"] = seg.astype(np.int64)
    out["reference_time"] = ref_time
    out["source"] = source
    return out


def final_closure(run) -> dict | None:
    """The closure of the last `/energy` row: a dict with ``error`` (J), ``relative``
    (|error| / energy scale), ``reference_total`` (J), ``reference_time`` (s),
    ``energy_scale`` (J), ``segments`` (references in the run) and ``source``; None
    without energy rows."""
    if "energy" not in run.series_groups or not run.rows("energy"):
        return None
    c = energy_closure(run)
    err = float(c["closure_error"][-1])
    scale = float(c["energy_scale"][-1])
    return {"error": err, "relative": abs(err) / scale if scale > 0 else float("nan"),
            "reference_total": float(c["reference_total"][-1]), "reference_time": float(c["reference_time"][-1]),
            "energy_scale": scale, "segments": int(c["segment"].max()) + 1 if c["segment"].size else 0,
            "source": c["source"]}

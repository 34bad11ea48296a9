"""E2 and E2G (Eqs. 5 and 6) as Dask tasks: one task = one impact simulated with one contact law.

A task's payload is JSON: the impact's definition (its kinematics document, block
material and density, target and settings: see ``case_definition``) and the
parameters.  Workers keep the impacts they have prepared (``prepare`` computes the
identified corners and the start state once per impact and process).
"""
from __future__ import annotations

import hashlib
import json

from .impact import PARAMETERS, Target, prepare, simulate
from .kinematics import kinematics_from_doc, read_kinematics

_CASES: dict = {}


def case_definition(name: str, kinematics_path, block_material: str, block_density: float, target: dict, *,
                    horizon: float, clearance: float, dt_safety: float) -> dict:
    kin = read_kinematics(kinematics_path)
    return {"name": name, "kinematics": kin.as_doc(), "block_material": block_material,
            "block_density": float(block_density), "target": dict(target), "horizon": float(horizon),
            "clearance": float(clearance), "dt_safety": float(dt_safety)}


def prepared(defn: dict):
    """The ImpactCase of a definition (prepared once per process)."""
    h = hashlib.sha256(json.dumps(defn, sort_keys=True).encode()).hexdigest()
    case = _CASES.get(h)
    if case is None:
        kin = kinematics_from_doc(defn["kinematics"], defn["name"])
        t = defn["target"]
        target = Target(material=t["material"], density=float(t.get("density", 1000.0)),
                        surface=t.get("surface", 0.0), supports=list(t.get("supports", [])))
        case = prepare(defn["name"], kin, defn["block_material"], defn["block_density"], target,
                       horizon=defn["horizon"], clearance=defn["clearance"], dt_safety=defn["dt_safety"])
        if len(_CASES) > 64:
            _CASES.clear()
        _CASES[h] = case
    return case


def impact_task(payload: dict) -> dict:
    """E2 of one impact for one contact law (payload: {"case": definition, "params": {...}})."""
    case = prepared(payload["case"])
    params = {k: float(payload["params"][k]) for k in PARAMETERS}
    r = simulate(case, params)
    return {k: r[k] for k in ("E2", "mean_distance", "final_distance", "frames", "corners", "dt", "steps",
                              "contact_frames", "failed", "wall")}

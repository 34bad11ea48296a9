"""Impact kinematics files (TOML): the 18 parameters of Appendix B and what goes with them.

Written by ``dembox identify`` (and, as the ground truth, by ``dembox synth-impact``),
read by ``dembox calibrate``.  Layout in docs/calibration.md.  Units SI; angular
velocities in the world frame; orientation = the quaternion [w, x, y, z] turning the
block frame into the world frame (the scenario's convention); t = 0 is the impact.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from .block import Block, block_from_doc
from .errors import InputError, check_keys, describe, number, require, vector
from .rigid import matrix_to_euler_deg, quat_to_matrix
from .tomltext import compact_toml

KINEMATICS_FORMAT = 1
KINEMATICS_TYPE = "impact kinematics"
VECTORS = ("position", "velocity_before", "angular_velocity_before", "velocity_after", "angular_velocity_after")
IMPACT_KEYS = ("gravity", "position", "orientation", "orientation_deg", "velocity_before",
               "angular_velocity_before", "velocity_after", "angular_velocity_after", "position_after",
               "orientation_after", "window", "frame_interval")


@dataclass
class Kinematics:
    block: Block
    position: np.ndarray                 # m, centre of mass at t = 0
    orientation: np.ndarray              # quaternion [w, x, y, z], block -> world, at t = 0
    velocity_before: np.ndarray          # m/s at t = 0-
    angular_velocity_before: np.ndarray  # rad/s (world) at t = 0-
    velocity_after: np.ndarray           # m/s at t = 0+
    angular_velocity_after: np.ndarray   # rad/s (world) at t = 0+
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, -9.81, 0.0]))
    # the flight after the impact extrapolated back to t = 0 (None: the same pose as before it;
    # they differ by what the block turned and slid during the contact, which lasts ~1 ms)
    position_after: np.ndarray | None = None
    orientation_after: np.ndarray | None = None
    window: tuple = (-0.1, 0.1)          # s: first and last tracked time, relative to the impact
    frame_interval: float = 1.0e-3       # s
    title: str = ""
    source: str = ""
    cameras: dict = field(default_factory=dict)      # camera -> {"impact_time": s, ...}
    fit: dict = field(default_factory=dict)          # residuals and counts
    uncertainty: dict = field(default_factory=dict)  # standard errors of the parameters
    truth: dict = field(default_factory=dict)        # synth-impact only: the contact law used

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.orientation)

    @property
    def rotation_after(self) -> np.ndarray:
        return quat_to_matrix(self.orientation if self.orientation_after is None else self.orientation_after)

    @property
    def start_after(self) -> np.ndarray:
        return self.position if self.position_after is None else self.position_after

    @property
    def impact_speed(self) -> float:
        return float(np.linalg.norm(self.velocity_before))

    def as_doc(self) -> dict:
        f = (lambda v: [float(x) for x in v])
        impact = {"gravity": f(self.gravity), "position": f(self.position), "orientation": f(self.orientation),
                  "orientation_deg": f(matrix_to_euler_deg(self.rotation))}
        for name in VECTORS[1:]:
            impact[name] = f(getattr(self, name))
        if self.position_after is not None:
            impact["position_after"] = f(self.position_after)
        if self.orientation_after is not None:
            impact["orientation_after"] = f(self.orientation_after)
        impact["window"] = [float(self.window[0]), float(self.window[1])]
        impact["frame_interval"] = float(self.frame_interval)
        doc = {"format": KINEMATICS_FORMAT, "type": KINEMATICS_TYPE, "title": self.title, "source": self.source,
               "impact": impact}
        if self.cameras:
            doc["cameras"] = {str(k): _plain(v) for k, v in self.cameras.items()}
        doc["block"] = {"shape": self.block.shape_table,
                        "points": {k: f(v) for k, v in self.block.points.items()}}
        if self.fit:
            doc["fit"] = _plain(self.fit)
        if self.uncertainty:
            doc["uncertainty"] = _plain(self.uncertainty)
        if self.truth:
            doc["truth"] = _plain(self.truth)
        return doc


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(float(v)) else str(float(v))
    return v


HEADER = ("# dembox impact kinematics (docs/calibration.md): t = 0 is the impact; SI units;\n"
          "# orientation = quaternion [w, x, y, z], block frame -> world; angular velocities in the world frame;\n"
          "# orientation_deg = [ax, ay, az] with R = Rz(az) Ry(ay) Rx(ax), for reading only.\n")


def write_kinematics(k: Kinematics, path) -> None:
    text = HEADER + compact_toml(tomli_w.dumps(k.as_doc()))
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)


def read_kinematics(path) -> Kinematics:
    source = str(path)
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(source, "a readable impact kinematics file (TOML, written by dembox identify)",
                         exc.strerror or str(exc), source=source) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(source, "valid TOML", str(exc), source=source) from None
    return kinematics_from_doc(doc, source)


def kinematics_from_doc(doc: dict, source: str) -> Kinematics:
    check_keys(doc, ("format", "type", "title", "source", "impact", "cameras", "block", "fit", "uncertainty",
                     "truth"), "", source)
    fmt = require(doc, "format", "", source, f"format = {KINEMATICS_FORMAT}")
    if fmt != KINEMATICS_FORMAT or isinstance(fmt, bool):
        raise InputError("format", str(KINEMATICS_FORMAT), describe(fmt), source=source)
    typ = doc.get("type", KINEMATICS_TYPE)
    if typ != KINEMATICS_TYPE:
        raise InputError("type", repr(KINEMATICS_TYPE), describe(typ), source=source)
    imp = require(doc, "impact", "", source, "an [impact] table")
    if not isinstance(imp, dict):
        raise InputError("impact", "a table", describe(imp), source=source)
    check_keys(imp, IMPACT_KEYS, "impact", source)
    vals = {}
    for name in VECTORS:
        vals[name] = np.array(vector(require(imp, name, "impact", source, "an array of 3 numbers"),
                                     f"impact.{name}", source))
    q = np.array(vector(require(imp, "orientation", "impact", source, "a quaternion [w, x, y, z]"),
                        "impact.orientation", source, n=4))
    if abs(np.linalg.norm(q) - 1.0) > 1e-6:
        raise InputError("impact.orientation", "a unit quaternion [w, x, y, z] (norm within 1e-6 of 1)",
                         f"norm {np.linalg.norm(q):.9g}", source=source)
    extra = {}
    if "position_after" in imp:
        extra["position_after"] = np.array(vector(imp["position_after"], "impact.position_after", source))
    if "orientation_after" in imp:
        qa = np.array(vector(imp["orientation_after"], "impact.orientation_after", source, n=4))
        if abs(np.linalg.norm(qa) - 1.0) > 1e-6:
            raise InputError("impact.orientation_after", "a unit quaternion [w, x, y, z] (norm within 1e-6 of 1)",
                             f"norm {np.linalg.norm(qa):.9g}", source=source)
        extra["orientation_after"] = qa / np.linalg.norm(qa)
    gravity = np.array(vector(imp.get("gravity", [0.0, -9.81, 0.0]), "impact.gravity", source))
    win = imp.get("window", [-0.1, 0.1])
    w = vector(win, "impact.window", source, n=2)
    if not (w[0] < 0.0 < w[1]):
        raise InputError("impact.window", "[first, last] tracked times (s) with first < 0 < last",
                         str(list(w)), source=source)
    fi = number(imp.get("frame_interval", 1e-3), "impact.frame_interval", source, low=0.0, low_open=True)
    bl = require(doc, "block", "", source, "a [block] table (shape and points)")
    if not isinstance(bl, dict):
        raise InputError("block", "a table", describe(bl), source=source)
    block = block_from_doc(bl, source, prefix="block")
    return Kinematics(block=block, orientation=q / np.linalg.norm(q), gravity=gravity, window=tuple(w),
                      frame_interval=fi, title=str(doc.get("title", "")), source=str(doc.get("source", "")),
                      cameras=dict(doc.get("cameras", {})), fit=dict(doc.get("fit", {})),
                      uncertainty=dict(doc.get("uncertainty", {})), truth=dict(doc.get("truth", {})), **vals, **extra)

"""The impacting block: its shape (scenario shape syntax), frame, inertia, corners and
tracked points.

The **block frame** is the frame in which the shape is written (for a box: its
axes, x along size[0]), with its origin at the centre of mass, as for a body's
``position`` and ``orientation`` in a scenario. Its inertia tensor J (per unit
density, m^5) is diagonal for a box; for a polyhedron it is the principal
tensor turned back into the block frame.

Block file (TOML), read by ``dembox identify --block`` and written by
``dembox synth-impact``::

    format = 1
    [shape]                          # scenario shape syntax (docs/scenario.md)
    type = "box"
    size = [0.031, 0.015, 0.008]     # m, outer size
    radius = 0.001                   # m
    [points]                         # nominal block-frame coordinates of the tracked points, m
    A1 = [0.0155, 0.0075, 0.004]
    A2 = [-0.0155, -0.0075, 0.004]
"""
from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from ..scenario import ScenarioError, parse_scenario
from .errors import InputError, check_keys, describe, require, vector
from .rigid import quat_to_matrix
from .tomltext import compact_toml

BLOCK_FORMAT = 1


@dataclass
class Block:
    shape_table: dict              # as written (scenario shape syntax)
    shape: object                  # dembox.shapes.Shape (principal frame)
    frame: np.ndarray              # (3, 3) principal axes -> block axes
    corners: np.ndarray            # (n, 3) core vertices in the block frame, m
    inertia_unit: np.ndarray       # (3, 3) inertia per unit density in the block frame, m^5
    volume: float                  # m^3
    radius: float                  # m, sweeping radius
    points: dict = field(default_factory=dict)   # name -> (3,) nominal block-frame coordinates, m

    @property
    def length(self) -> float:
        """Largest outer extent along the block axes (m): the brick length of tau_ref."""
        ext = self.corners.max(axis=0) - self.corners.min(axis=0) + 2.0 * self.radius
        return float(np.max(ext))

    def lowest(self, R, r) -> float:
        """Height (world y) of the lowest point of the swept shape at pose (R, r)."""
        return float(np.min(np.asarray(r)[1] + (self.corners @ np.asarray(R).T)[:, 1]) - self.radius)

    def as_doc(self) -> dict:
        return {"format": BLOCK_FORMAT, "shape": copy.deepcopy(self.shape_table),
                "points": {k: [float(x) for x in v] for k, v in self.points.items()}}


def shape_spec(table, key: str, source: str):
    """Validate a shape table (scenario syntax) by the scenario parser; errors keyed `key`."""
    if not isinstance(table, dict):
        raise InputError(key, "a table (scenario shape syntax: type, size, radius, ...)", describe(table),
                         source=source)
    doc = {"format": 1, "simulation": {"dt": 1e-5, "duration": 1e-5, "gravity": [0.0, -9.81, 0.0], "seed": 1},
           "output": {"file": "x.h5", "snapshot_every": 1e-5, "checkpoint_every": 1e-5},
           "materials": {"m": {"density": 1000.0}}, "shapes": {"block": table},
           "bodies": [{"shape": "block", "material": "m", "position": [0.0, 0.0, 0.0]}]}
    try:
        sc = parse_scenario(tomli_w.dumps(doc), source=source)
    except ScenarioError as exc:
        k = exc.key.replace("shapes.block", key, 1) if exc.key.startswith("shapes.block") else key
        raise InputError(k, exc.expected, exc.found, source=source) from None
    except (TypeError, ValueError) as exc:
        raise InputError(key, "a shape table of finite numbers", str(exc), source=source) from None
    return sc.shapes["block"]


def make_block(table: dict, points: dict | None = None, key: str = "shape", source: str = "<block>") -> Block:
    from ..model import shape_from_spec
    from ..shapes import ShapeError
    spec = shape_spec(table, key, source)
    try:
        s = shape_from_spec(spec)
    except ShapeError as exc:
        raise InputError(f"{key}.{exc.where}" if exc.where else key, "a valid convex shape", str(exc),
                         source=source) from None
    frame = quat_to_matrix(np.asarray(s.frame_rotation, float))
    corners = np.asarray(s.vertices, float).reshape(-1, 3) @ frame.T
    J = frame @ np.diag(np.asarray(s.inertia_unit, float)) @ frame.T
    return Block(shape_table=copy.deepcopy(table), shape=s, frame=frame, corners=corners, inertia_unit=J,
                 volume=float(s.volume), radius=float(s.radius),
                 points={k: np.asarray(v, float) for k, v in (points or {}).items()})


def read_block(path) -> Block:
    source = str(path)
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(source, "a readable block file (TOML)", exc.strerror or str(exc), source=source) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(source, "valid TOML", str(exc), source=source) from None
    return block_from_doc(doc, source)


def block_from_doc(doc: dict, source: str, prefix: str = "") -> Block:
    p = (prefix + ".") if prefix else ""
    check_keys(doc, ("format", "shape", "points"), prefix, source)
    if prefix == "":
        fmt = require(doc, "format", "", source, f"format = {BLOCK_FORMAT}")
        if fmt != BLOCK_FORMAT or isinstance(fmt, bool):
            raise InputError("format", f"{BLOCK_FORMAT}", describe(fmt), source=source)
    table = require(doc, "shape", prefix, source, "a [shape] table (scenario shape syntax)")
    pts = doc.get("points", {})
    if not isinstance(pts, dict):
        raise InputError(p + "points", "a table of name = [x, y, z] (m)", describe(pts), source=source)
    points = {str(k): np.array(vector(v, f"{p}points.{k}", source)) for k, v in pts.items()}
    return make_block(table, points, key=p + "shape", source=source)


def write_block(block: Block, path) -> None:
    Path(path).write_text(compact_toml(tomli_w.dumps(block.as_doc())), encoding="utf-8")


def box_corner(block: Block, signs) -> np.ndarray:
    """The outer corner (+-size/2) of a box block, or the extreme core vertex pushed out by r."""
    signs = np.asarray(signs, float)
    lo = block.corners.min(axis=0) - block.radius
    hi = block.corners.max(axis=0) + block.radius
    centre = 0.5 * (lo + hi)
    return centre + 0.5 * signs * (hi - lo)


#: the four tracked corners of the synthetic films: a tetrahedron of the box's outer corners
#: (its centroid is the box centre, no three on a line); A1, A2 on both cameras, A3 on camera 2
#: only, A4 on camera 1 only, as the paper's Fig. 4
DEFAULT_POINTS = {"A1": (1, 1, 1), "A2": (-1, -1, 1), "A3": (1, -1, -1), "A4": (-1, 1, -1)}
DEFAULT_VISIBILITY = {"A1": (1, 2), "A2": (1, 2), "A3": (2,), "A4": (1,)}

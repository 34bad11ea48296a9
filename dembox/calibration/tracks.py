"""Tracks files: filmed points of one impact, two orthogonal cameras (CSV, docs/calibration.md).

    # comments and blank lines are ignored
    time,camera,point,horizontal,vertical
    0.000,1,A1,0.01602,0.10231
    0.000,1,A2,-0.01208,0.08764
    ...

* ``time``: s, on that camera's own clock (the two cameras need not be synchronised:
  ``dembox identify`` finds each camera's impact time and makes it t = 0);
* ``camera``: ``1`` or ``2``. Camera 1 looks along the world x axis: its image holds
  (horizontal, vertical) = (z, y); camera 2 looks along the world z axis: (x, y).
  World axes as in the paper: y up, origin near the point of impact;
* ``point``: the name of a tracked point of the block (its nominal block-frame
  coordinates are in the block file);
* ``horizontal``, ``vertical``: the point's image coordinates, already scaled to metres
  and placed in the world frame.

The columns may come in any order; each (camera, point, time) at most once.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

COLUMNS = ("time", "camera", "point", "horizontal", "vertical")
#: world axes (x = 0, y = 1, z = 2) of (horizontal, vertical) on each camera
CAMERA_AXES = {1: (2, 1), 2: (0, 1)}
CAMERA_NAMES = {1: "camera 1 (looks along x: sees z, y)", 2: "camera 2 (looks along z: sees x, y)"}


@dataclass
class Tracks:
    source: str
    time: np.ndarray        # (n,) s, camera clock
    camera: np.ndarray      # (n,) 1 or 2
    point: np.ndarray       # (n,) index into names
    coords: np.ndarray      # (n, 2) m: horizontal, vertical
    names: list             # point names in order of first appearance
    lines: np.ndarray       # (n,) line number in the file (1-based)

    def select(self, camera: int, point: int | None = None) -> np.ndarray:
        m = self.camera == camera
        if point is not None:
            m &= self.point == point
        return np.flatnonzero(m)

    def points_of(self, camera: int) -> list[int]:
        return sorted(set(int(p) for p in self.point[self.camera == camera]))

    @property
    def n(self) -> int:
        return int(self.time.shape[0])


def _num(text: str, key: str, source: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(key, what, f"{text.strip()!r}" if text.strip() else "an empty cell",
                         source=source) from None
    if not math.isfinite(v):
        raise InputError(key, what, repr(text.strip()), source=source)
    return v


def parse_tracks(text: str, source: str = "<tracks>") -> Tracks:
    """Parse and validate a tracks CSV text; InputError ("<file>:<line>:<column>: ...") on any problem."""
    rows = []
    header = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cells = next(csv.reader(io.StringIO(line)))
        cells = [c.strip() for c in cells]
        if header is None:
            names = [c.lower() for c in cells]
            unknown = [c for c in names if c not in COLUMNS]
            if unknown:
                raise InputError(f"{source}:{lineno}", f"a header row naming the columns {', '.join(COLUMNS)}",
                                 f"an unknown column {unknown[0]!r}", source=source)
            missing = [c for c in COLUMNS if c not in names]
            if missing:
                raise InputError(f"{source}:{lineno}", f"a header row naming the columns {', '.join(COLUMNS)}",
                                 f"no column {missing[0]!r}", source=source)
            dup = [c for c in COLUMNS if names.count(c) > 1]
            if dup:
                raise InputError(f"{source}:{lineno}", "each column once", f"column {dup[0]!r} twice",
                                 source=source)
            header = {c: names.index(c) for c in COLUMNS}
            continue
        if len(cells) != len(header):
            raise InputError(f"{source}:{lineno}", f"{len(header)} cells ({', '.join(COLUMNS)})",
                             f"{len(cells)} cells", source=source)
        rows.append((lineno, cells))
    if header is None:
        raise InputError(source, f"a CSV file with a header row ({', '.join(COLUMNS)}) and rows",
                         "no header row", source=source)
    if not rows:
        raise InputError(source, "at least one data row after the header", "none", source=source)
    n = len(rows)
    time = np.zeros(n)
    camera = np.zeros(n, np.int64)
    point = np.zeros(n, np.int64)
    coords = np.zeros((n, 2))
    lines = np.zeros(n, np.int64)
    names: list[str] = []
    index: dict[str, int] = {}
    seen: dict[tuple, int] = {}
    for k, (lineno, cells) in enumerate(rows):
        where = f"{source}:{lineno}"
        time[k] = _num(cells[header["time"]], f"{where}:time", source, "a finite time in seconds")
        cam = cells[header["camera"]]
        if cam not in ("1", "2"):
            raise InputError(f"{where}:camera", "1 or 2", repr(cam) if cam else "an empty cell", source=source)
        camera[k] = int(cam)
        name = cells[header["point"]]
        if not name:
            raise InputError(f"{where}:point", "a point name", "an empty cell", source=source)
        if name not in index:
            index[name] = len(names)
            names.append(name)
        point[k] = index[name]
        coords[k, 0] = _num(cells[header["horizontal"]], f"{where}:horizontal", source,
                            "a finite coordinate in metres")
        coords[k, 1] = _num(cells[header["vertical"]], f"{where}:vertical", source,
                            "a finite coordinate in metres")
        lines[k] = lineno
        key = (camera[k], point[k], time[k])
        if key in seen:
            raise InputError(f"{where}:time", f"one row per camera, point and time (camera {cam}, point "
                             f"{name!r}, t = {time[k]:g} s is already on line {seen[key]})", "a second row",
                             source=source)
        seen[key] = lineno
    return Tracks(source=source, time=time, camera=camera, point=point, coords=coords, names=names, lines=lines)


def read_tracks(path) -> Tracks:
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(source, "a readable tracks file (CSV)", exc.strerror or str(exc), source=source) from None
    except UnicodeDecodeError as exc:
        raise InputError(source, "UTF-8 text", f"invalid byte at offset {exc.start}", source=source) from None
    return parse_tracks(text, source)


def format_tracks(rows, header_comment: str = "") -> str:
    """CSV text of rows (time, camera, point, horizontal, vertical)."""
    out = io.StringIO()
    for line in header_comment.splitlines():
        out.write(f"# {line}\n" if line else "#\n")
    out.write(",".join(COLUMNS) + "\n")
    for t, cam, name, h, v in rows:
        out.write(f"{t:.6f},{int(cam)},{name},{h:.6e},{v:.6e}\n")
    return out.getvalue()

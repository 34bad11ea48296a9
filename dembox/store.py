"""HDF5 run file of a dembox simulation.

One file holds everything about a run: the scenario text it was started from,
the model built from it, time series (snapshots, energy, contact counts, ...)
and ONE checkpoint with the complete state needed to resume.

Crash safety (see docs/store.md for the full argument): the live file is never
opened for writing.  Every change is made on a copy, ``<file>.tmp``, which is
closed, fsynced and then atomically renamed over the live file with
``os.replace``.  A process killed at any moment (even ``kill -9`` in the middle
of a write) therefore leaves the live file exactly as it was after the last
completed commit; at worst a stray ``.tmp`` remains, which the next writer
deletes.

The API is generic over dicts of numpy arrays so that the engine can change
what it stores without touching this module::

    store = RunStore.create(path, scenario_text=..., scenario_hash=..., title=...,
                            model={...}, model_units={...}, series={...})
    store.commit(rows, checkpoint, checkpoint_units)          # as often as wanted
    store.finish("complete")

    store = RunStore.open_resume(path, scenario_hash=...)      # later, to resume
    store.truncate_to_checkpoint()
    state = store.load_checkpoint()

    with read_run(path) as run:                                # read-only view
        run.status, run.series("energy"), run.checkpoint_attrs
        run.terrains()                                         # the terrain surfaces stored at creation
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import pathlib
import shutil
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "STATUSES",
    "RunFile",
    "RunStore",
    "SeriesSpec",
    "StoreError",
    "read_run",
]

FORMAT = "dembox-run"
FORMAT_VERSION = 1
STATUSES = ("running", "interrupted", "complete", "failed")

#: root attributes written by the store itself; ``attrs=`` may not set them
RESERVED_ROOT_ATTRS = frozenset(
    {
        "format",
        "format_version",
        "title",
        "scenario_hash",
        "status",
        "created",
        "updated",
        "dembox_version",
        "physics_version",
        "run_id",
        "commits",
    }
)
#: names at the root of the file that series groups may not use
RESERVED_GROUPS = frozenset({"scenario", "model", "checkpoint", "terrain"})

TMP_SUFFIX = ".tmp"
_CHUNK_BYTES = 64 * 1024  # target size of one chunk of a series dataset
_MAX_CHUNK_ROWS = 65536
# File creation properties: track free space persistently so that the space of
# a replaced /checkpoint (or of truncated series rows) is reused by the next
# commit instead of making the file grow by one checkpoint per commit.
_FILE_CREATE_KW = dict(fs_strategy="fsm", fs_persist=True, fs_threshold=1)
_STR = h5py.string_dtype("utf-8")


class StoreError(Exception):
    """A run file cannot be created, opened, read or updated as asked."""


@dataclass(frozen=True)
class SeriesSpec:
    """One dataset of a time series group; rows are appended along axis 0.

    ``row_shape`` is the shape of ONE row (``()`` for a scalar per row),
    ``dtype`` a numpy dtype string (``"f8"``, ``"i8"``, ``"?"``, ...),
    ``units`` the units of the values (``"1"`` when dimensionless),
    ``description`` a human readable long name.
    """

    row_shape: tuple[int, ...]
    dtype: str
    units: str
    description: str


# --------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------


def _now() -> str:
    t = _dt.datetime.now(_dt.timezone.utc)
    return t.strftime("%Y-%m-%dT%H:%M:%S.") + f"{t.microsecond // 1000:03d}Z"


def _physics_version() -> int:
    from dembox import PHYSICS_VERSION

    return int(PHYSICS_VERSION)


def _dembox_version() -> str:
    try:
        import dembox

        v = getattr(dembox, "__version__", None)
        if isinstance(v, str) and v:
            return v
    except Exception:  # pragma: no cover - the package always imports
        pass
    try:
        from importlib.metadata import version

        return version("dembox")
    except Exception:
        return "unknown"


def _tmp_path(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(path.name + TMP_SUFFIX)


def _remove_if_exists(p: pathlib.Path) -> bool:
    try:
        os.unlink(p)
        return True
    except FileNotFoundError:
        return False


def _fsync_file(p: pathlib.Path) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(d: pathlib.Path) -> None:
    """Make a rename in ``d`` durable. Silently skipped where unsupported."""
    try:
        fd = os.open(d, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _check_name(name: Any, what: str) -> str:
    if not isinstance(name, str) or not name:
        raise StoreError(f"{what}: expected a non-empty string, found {name!r}")
    if "/" in name or name in (".", "..") or name != name.strip():
        raise StoreError(f"{what}: {name!r} is not a valid name (no '/', no surrounding spaces)")
    return name


def _check_group_path(gpath: Any, what: str) -> str:
    if not isinstance(gpath, str) or not gpath:
        raise StoreError(f"{what}: expected a non-empty string, found {gpath!r}")
    for part in gpath.split("/"):
        _check_name(part, f"{what} {gpath!r}")
    return gpath


def _check_units(units: Any, what: str) -> str:
    if not isinstance(units, str) or not units.strip():
        raise StoreError(
            f"{what}: units must be a non-empty string (use \"1\" for dimensionless), found {units!r}"
        )
    return units


def _check_status(status: Any) -> str:
    if status not in STATUSES:
        raise StoreError(f"status: expected one of {', '.join(STATUSES)}, found {status!r}")
    return status


_NUMERIC_KINDS = "biufc"


def _encode_value(value: Any, what: str) -> tuple[Any, str]:
    """Turn a model/checkpoint value into (data to store, pytype tag).

    The tag lets the reader give back exactly the Python/numpy type that was
    stored: ``int`` -> int, ``float`` -> float, numpy scalar -> numpy scalar of
    the same dtype, ndarray -> ndarray of the same dtype and shape, ...
    """
    if isinstance(value, str):
        return value, "str"
    if isinstance(value, bool):
        return np.bool_(value), "bool"
    if isinstance(value, int) and not isinstance(value, np.generic):
        if not (-(2**63) <= value < 2**63):
            raise StoreError(f"{what}: integer {value} does not fit in int64 (store it as an array or string)")
        return np.int64(value), "int"
    if isinstance(value, float) and not isinstance(value, np.generic):
        return np.float64(value), "float"
    if isinstance(value, complex) and not isinstance(value, np.generic):
        return np.complex128(value), "complex"
    if isinstance(value, np.generic):
        if value.dtype.kind not in _NUMERIC_KINDS:
            raise StoreError(f"{what}: unsupported numpy scalar type {value.dtype}")
        return value, "numpy-scalar"
    if isinstance(value, np.ndarray):
        arr = value
        tag = "ndarray"
    elif isinstance(value, (list, tuple)):
        try:
            arr = np.asarray(value)
        except Exception as e:
            raise StoreError(f"{what}: cannot make an array of {type(value).__name__}: {e}") from None
        tag = "ndarray"
    else:
        raise StoreError(
            f"{what}: expected a numpy array, int, float, bool or str, found {type(value).__name__}"
        )
    if arr.dtype.kind not in _NUMERIC_KINDS:
        raise StoreError(f"{what}: unsupported array dtype {arr.dtype} (numeric or bool arrays only)")
    return arr, tag


def _decode_dataset(ds: h5py.Dataset) -> Any:
    tag = ds.attrs.get("pytype", "ndarray")
    if tag == "str":
        return ds.asstr()[()]
    if tag == "ndarray":
        return ds[...] if ds.shape == () else ds[()]
    v = ds[()]
    if tag == "int":
        return int(v)
    if tag == "float":
        return float(v)
    if tag == "bool":
        return bool(v)
    if tag == "complex":
        return complex(v)
    return v  # numpy-scalar


def _write_value(group: h5py.Group, name: str, data: Any, tag: str, units: str, long_name: str | None = None):
    if tag == "str":
        ds = group.create_dataset(name, data=data, dtype=_STR)
    else:
        ds = group.create_dataset(name, data=data)
    ds.attrs["units"] = units
    ds.attrs["pytype"] = tag
    if long_name:
        ds.attrs["long_name"] = long_name
    return ds


def _check_attr_value(key: str, value: Any, what: str) -> Any:
    """Validate a user attribute value and return what h5py should store."""
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, int, float, np.generic)) and not isinstance(value, complex):
        if isinstance(value, int) and not isinstance(value, bool) and not (-(2**63) <= value < 2**63):
            raise StoreError(f"{what} {key!r}: integer does not fit in int64")
        if isinstance(value, np.generic) and value.dtype.kind not in _NUMERIC_KINDS:
            raise StoreError(f"{what} {key!r}: unsupported type {value.dtype}")
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        if isinstance(value, (list, tuple)) and value and all(isinstance(x, str) for x in value):
            return np.array(list(value), dtype=_STR)
        try:
            arr = np.asarray(value)
        except Exception:
            arr = None
        if arr is None or arr.dtype.kind not in _NUMERIC_KINDS:
            raise StoreError(f"{what} {key!r}: expected numbers or strings, found {value!r}")
        return arr
    raise StoreError(
        f"{what} {key!r}: expected str, bool, int, float or a list/array of them, found {type(value).__name__}"
    )


def _check_attrs(attrs: Mapping[str, Any] | None, what: str = "attrs") -> dict[str, Any]:
    if attrs is None:
        return {}
    if not isinstance(attrs, Mapping):
        raise StoreError(f"{what}: expected a dict, found {type(attrs).__name__}")
    out = {}
    for k, v in attrs.items():
        if not isinstance(k, str) or not k:
            raise StoreError(f"{what}: attribute names must be non-empty strings, found {k!r}")
        if k in RESERVED_ROOT_ATTRS:
            raise StoreError(f"{what}: {k!r} is set by the store itself and cannot be given")
        out[k] = _check_attr_value(k, v, what)
    return out


def _py_attr(v: Any) -> Any:
    """h5py attribute value -> plain Python where it is a scalar."""
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray) and v.dtype.kind == "O":
        return [x.decode() if isinstance(x, bytes) else x for x in v.tolist()]
    return v


def _attrs_dict(obj: h5py.HLObject) -> dict[str, Any]:
    return {k: _py_attr(v) for k, v in obj.attrs.items()}


def _normalize_spec(spec: Any, what: str) -> SeriesSpec:
    if not isinstance(spec, SeriesSpec):
        raise StoreError(f"{what}: expected a SeriesSpec, found {type(spec).__name__}")
    try:
        shape = tuple(int(d) for d in spec.row_shape)
    except Exception:
        raise StoreError(f"{what}: row_shape must be a tuple of ints, found {spec.row_shape!r}") from None
    if any(d <= 0 for d in shape):
        raise StoreError(f"{what}: row_shape dimensions must be positive, found {shape}")
    try:
        dt = np.dtype(spec.dtype)
    except Exception:
        raise StoreError(f"{what}: {spec.dtype!r} is not a numpy dtype") from None
    if dt.kind not in _NUMERIC_KINDS:
        raise StoreError(f"{what}: dtype must be numeric or bool, found {dt}")
    _check_units(spec.units, what)
    if not isinstance(spec.description, str):
        raise StoreError(f"{what}: description must be a string")
    return SeriesSpec(shape, dt.str, spec.units, spec.description)


def _chunk_rows(spec: SeriesSpec) -> int:
    row_bytes = np.dtype(spec.dtype).itemsize * math.prod(spec.row_shape)
    return int(max(1, min(_MAX_CHUNK_ROWS, _CHUNK_BYTES // max(1, row_bytes))))


def _open_h5(path: pathlib.Path, mode: str = "r") -> h5py.File:
    if not path.exists():
        raise StoreError(f"{path}: no such file")
    if path.is_dir():
        raise StoreError(f"{path}: is a directory, not a run file")
    try:
        return h5py.File(path, mode)
    except OSError as e:
        raise StoreError(f"{path}: not a dembox run file (cannot open as HDF5: {e})") from None


def _check_format(f: h5py.File, path: pathlib.Path) -> None:
    fmt = _py_attr(f.attrs.get("format"))
    if fmt != FORMAT:
        raise StoreError(f"{path}: not a dembox run file (format attribute is {fmt!r}, expected {FORMAT!r})")
    ver = _py_attr(f.attrs.get("format_version"))
    if ver != FORMAT_VERSION:
        raise StoreError(
            f"{path}: unsupported dembox run format version {ver!r} (this dembox reads version {FORMAT_VERSION})"
        )


def _series_groups(f: h5py.File) -> list[str]:
    return [k for k, g in f.items() if isinstance(g, h5py.Group) and _py_attr(g.attrs.get("role")) == "series"]


def _series_specs_from_file(f: h5py.File) -> dict[str, dict[str, SeriesSpec]]:
    specs: dict[str, dict[str, SeriesSpec]] = {}
    for g in _series_groups(f):
        grp = f[g]
        specs[g] = {
            name: SeriesSpec(
                tuple(ds.shape[1:]),
                ds.dtype.str,
                _py_attr(ds.attrs.get("units", "1")),
                _py_attr(ds.attrs.get("long_name", "")),
            )
            for name, ds in grp.items()
        }
    return specs


def _group_rows(grp: h5py.Group, path: pathlib.Path) -> int:
    counts = {ds.shape[0] for ds in grp.values()}
    if len(counts) > 1:
        raise StoreError(f"{path}: series group {grp.name} has datasets of different lengths {sorted(counts)}")
    return counts.pop() if counts else 0


# --------------------------------------------------------------------------
# terrain surfaces (/terrain/<name>/)
# --------------------------------------------------------------------------

#: name -> units of the datasets of one /terrain/<name> group (the georef ones under georef/)
TERRAIN_UNITS = {"vertices": "m", "triangles": "1", "material": "1", "materials": "1", "radius": "m",
                 "kind": "1", "source": "1", "sha256": "1", "holes": "1", "elevation": "m"}
GEOREF_UNITS = {"nrows": "1", "ncols": "1", "west": "m", "north": "m", "dx": "m", "dy": "m", "nodata": "m",
                "origin": "m", "fmt": "1", "geotiff_tags": "1"}
_COMPRESS_ABOVE = 4096      # elements: larger terrain arrays are stored gzip-compressed (lossless)


def _json_tag_value(v: Any) -> Any:
    """A GeoTIFF tag value as JSON, tagged so that it comes back with its Python type."""
    if isinstance(v, np.ndarray):
        return {"__array__": v.tolist(), "dtype": v.dtype.str}
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return {"__bytes__": v.hex()}
    if isinstance(v, tuple):
        return {"__tuple__": [_json_tag_value(x) for x in v]}
    if isinstance(v, list):
        return [_json_tag_value(x) for x in v]
    if isinstance(v, dict):
        return {"__dict__": {str(k): _json_tag_value(x) for k, x in v.items()}}
    if v is None or isinstance(v, (str, bool, int, float)):
        return v
    raise StoreError(f"terrain georef geotiff_tags: cannot store a value of type {type(v).__name__}")


def _from_json_tag_value(v: Any) -> Any:
    if isinstance(v, list):
        return [_from_json_tag_value(x) for x in v]
    if isinstance(v, dict):
        if "__array__" in v:
            return np.array(v["__array__"], dtype=np.dtype(v["dtype"]))
        if "__bytes__" in v:
            return bytes.fromhex(v["__bytes__"])
        if "__tuple__" in v:
            return tuple(_from_json_tag_value(x) for x in v["__tuple__"])
        if "__dict__" in v:
            return {k: _from_json_tag_value(x) for k, x in v["__dict__"].items()}
    return v


def geotiff_tags_json(tags: Mapping) -> str:
    """The GeoTIFF tags of a GridGeoref as JSON (tag code -> value); geotiff_tags_from_json inverts it."""
    if not isinstance(tags, Mapping):
        raise StoreError(f"terrain georef geotiff_tags: expected a dict, found {type(tags).__name__}")
    return json.dumps({str(k): _json_tag_value(v) for k, v in tags.items()}, sort_keys=False, allow_nan=True)


def geotiff_tags_from_json(text: str) -> dict:
    raw = json.loads(text) if text else {}
    out = {}
    for k, v in raw.items():
        key: Any = int(k) if k.lstrip("-").isdigit() else k
        out[key] = _from_json_tag_value(v)
    return out


def _encode_terrains(terrains) -> list[tuple[str, list, list]]:
    """Validate the terrain surfaces (before any file is touched) and turn them into
    [(name, [(dataset, data, tag, units)], [(georef dataset, data, tag, units)])]."""
    if terrains is None:
        return []
    try:
        items = list(terrains)
    except TypeError:
        raise StoreError(f"terrains: expected a sequence of TerrainSurface, found {type(terrains).__name__}") \
            from None
    out = []
    seen = set()
    for j, t in enumerate(items):
        what = f"terrains[{j}]"
        for attr in ("name", "kind", "vertices", "triangles", "material", "materials", "radius", "source",
                     "sha256"):
            if not hasattr(t, attr):
                raise StoreError(f"{what}: expected a TerrainSurface (no {attr!r})")
        name = _check_name(t.name, f"{what} name")
        if name in seen:
            raise StoreError(f"{what}: terrain name {name!r} given twice")
        seen.add(name)
        what = f"terrain {name!r}"
        if t.kind not in ("mesh", "grid"):
            raise StoreError(f"{what}: kind: expected \"mesh\" or \"grid\", found {t.kind!r}")
        v = np.asarray(t.vertices)
        tri = np.asarray(t.triangles)
        mat = np.asarray(t.material)
        if v.ndim != 2 or v.shape[1] != 3 or v.dtype.kind != "f" or not np.all(np.isfinite(v)):
            raise StoreError(f"{what}: vertices: expected an (nv, 3) array of finite floats, found "
                             f"{v.dtype} {v.shape}")
        if tri.ndim != 2 or tri.shape[1] != 3 or tri.dtype.kind not in "iu":
            raise StoreError(f"{what}: triangles: expected an (nt, 3) integer array, found {tri.dtype} {tri.shape}")
        if tri.size and (tri.min() < 0 or tri.max() >= v.shape[0]):
            raise StoreError(f"{what}: triangles: vertex indices must lie in [0, {v.shape[0]})")
        materials = tuple(t.materials)
        if not materials or not all(isinstance(m, str) and m and "\n" not in m for m in materials):
            raise StoreError(f"{what}: materials: expected non-empty names (one line each), found {materials!r}")
        if mat.shape != (tri.shape[0],) or mat.dtype.kind not in "iu":
            raise StoreError(f"{what}: material: expected ({tri.shape[0]},) integers, found {mat.dtype} {mat.shape}")
        if mat.size and (mat.min() < 0 or mat.max() >= len(materials)):
            raise StoreError(f"{what}: material: indices must lie in [0, {len(materials)})")
        radius = float(t.radius)
        if not math.isfinite(radius) or radius < 0:
            raise StoreError(f"{what}: radius: expected a finite number >= 0 (m), found {t.radius!r}")
        for attr in ("source", "sha256"):
            if not isinstance(getattr(t, attr), str):
                raise StoreError(f"{what}: {attr}: expected a string")
        entries = [("vertices", np.ascontiguousarray(v), "ndarray"),
                   ("triangles", np.ascontiguousarray(tri), "ndarray"),
                   ("material", np.ascontiguousarray(mat), "ndarray"),
                   ("materials", "\n".join(materials), "str"),
                   ("radius", radius, "float"),
                   ("kind", t.kind, "str"), ("source", t.source, "str"), ("sha256", t.sha256, "str"),
                   ("holes", int(getattr(t, "holes", 0)), "int")]
        elevation = getattr(t, "elevation", None)
        georef = getattr(t, "georef", None)
        geo_entries = []
        if elevation is not None:
            e = np.asarray(elevation)
            if e.ndim != 2 or e.dtype.kind != "f":
                raise StoreError(f"{what}: elevation: expected an (nrows, ncols) float array, found {e.dtype} {e.shape}")
            entries.append(("elevation", np.ascontiguousarray(e), "ndarray"))
        if georef is not None:
            nrows, ncols = int(georef.nrows), int(georef.ncols)
            if elevation is not None and np.shape(elevation) != (nrows, ncols):
                raise StoreError(f"{what}: elevation: expected shape ({nrows}, {ncols}) (the georef's), "
                                 f"found {np.shape(elevation)}")
            origin = np.asarray(georef.origin, np.float64)
            if origin.shape != (3,):
                raise StoreError(f"{what}: georef origin: expected 3 numbers (E, Z, N)")
            geo_entries = [("nrows", nrows, "int"), ("ncols", ncols, "int"),
                           ("west", float(georef.west), "float"), ("north", float(georef.north), "float"),
                           ("dx", float(georef.dx), "float"), ("dy", float(georef.dy), "float"),
                           ("origin", origin, "ndarray"), ("fmt", str(georef.fmt), "str"),
                           ("geotiff_tags", geotiff_tags_json(georef.geotiff_tags), "str")]
            if georef.nodata is not None:
                geo_entries.append(("nodata", float(georef.nodata), "float"))
        out.append((name, [(n, d, tag, TERRAIN_UNITS[n]) for n, d, tag in entries],
                    [(n, d, tag, GEOREF_UNITS[n]) for n, d, tag in geo_entries]))
    return out


def _write_terrain_value(group: h5py.Group, name: str, data: Any, tag: str, units: str) -> None:
    if tag == "ndarray" and np.size(data) > _COMPRESS_ABOVE:
        ds = group.create_dataset(name, data=data, compression="gzip", compression_opts=4, shuffle=True)
        ds.attrs["units"] = units
        ds.attrs["pytype"] = tag
        return
    if tag == "int":
        data = np.int64(data)
    elif tag == "float":
        data = np.float64(data)
    _write_value(group, name, data, tag, units)


def _write_terrains(f: h5py.File, encoded) -> None:
    if not encoded:
        return
    tg = f.create_group("terrain")
    tg.attrs["role"] = "terrain"
    tg.attrs["names"] = "\n".join(name for name, _, _ in encoded)
    for k, (name, entries, geo_entries) in enumerate(encoded):
        g = tg.create_group(name)
        g.attrs["role"] = "terrain_surface"
        g.attrs["index"] = np.int64(k)
        for n, data, tag, units in entries:
            _write_terrain_value(g, n, data, tag, units)
        if geo_entries:
            gg = g.create_group("georef")
            for n, data, tag, units in geo_entries:
                _write_terrain_value(gg, n, data, tag, units)


def _terrain_names(f: h5py.File) -> list[str]:
    if "terrain" not in f:
        return []
    names = _py_attr(f["terrain"].attrs.get("names", ""))
    return [n for n in str(names).split("\n") if n] if names else sorted(f["terrain"].keys())


def _read_terrain(g: h5py.Group):
    """A TerrainSurface from a /terrain/<name> group (arrays with the stored dtypes and bits)."""
    from dembox.terrain.surface import GridGeoref, TerrainSurface

    d = {n: _decode_dataset(ds) for n, ds in g.items() if isinstance(ds, h5py.Dataset)}
    georef = None
    if "georef" in g:
        r = {n: _decode_dataset(ds) for n, ds in g["georef"].items()}
        georef = GridGeoref(nrows=int(r["nrows"]), ncols=int(r["ncols"]), west=float(r["west"]),
                            north=float(r["north"]), dx=float(r["dx"]), dy=float(r["dy"]),
                            nodata=float(r["nodata"]) if "nodata" in r else None,
                            origin=tuple(float(x) for x in np.asarray(r["origin"], float)),
                            fmt=str(r["fmt"]), geotiff_tags=geotiff_tags_from_json(str(r["geotiff_tags"])))
    mats = str(d["materials"])
    return TerrainSurface(name=g.name.rsplit("/", 1)[-1], kind=str(d["kind"]), vertices=d["vertices"],
                          triangles=d["triangles"], material=d["material"],
                          materials=tuple(mats.split("\n")) if mats else (), radius=float(d["radius"]),
                          source=str(d["source"]), sha256=str(d["sha256"]), georef=georef,
                          elevation=d.get("elevation"), holes=int(d.get("holes", 0)))


# --------------------------------------------------------------------------
# writer
# --------------------------------------------------------------------------


class RunStore:
    """Writer of one run file.  Holds no open file between calls.

    Attributes: ``path`` (pathlib.Path of the live file), ``scenario_hash``,
    ``title``, ``run_id``, ``series_specs`` (group -> name -> SeriesSpec with
    normalized dtype strings), ``rows`` (group -> rows in the file after the
    last commit), ``status``.
    """

    path: pathlib.Path

    def __init__(self, path: pathlib.Path, *, scenario_hash: str, title: str, run_id: str,
                 series_specs: dict[str, dict[str, SeriesSpec]], rows: dict[str, int], status: str):
        # use create() or open_resume()
        self.path = path
        self.scenario_hash = scenario_hash
        self.title = title
        self.run_id = run_id
        self.series_specs = series_specs
        self.rows = rows
        self.status = status

    def __repr__(self) -> str:
        return f"RunStore({str(self.path)!r}, status={self.status!r}, rows={self.rows})"

    @property
    def tmp_path(self) -> pathlib.Path:
        return _tmp_path(self.path)

    # ---------------------------------------------------------------- create
    @classmethod
    def create(
        cls,
        path,
        *,
        scenario_text: str,
        scenario_hash: str,
        title: str,
        model: dict[str, dict[str, Any]],
        model_units: dict[str, str],
        series: dict[str, dict[str, SeriesSpec]],
        attrs: dict | None = None,
        overwrite: bool = False,
        terrains=(),
    ) -> "RunStore":
        """Create a new run file (atomically: the file appears complete or not at all).

        ``terrains``: the terrain surfaces of the model (dembox.terrain.TerrainSurface, one
        per terrain support, in support order), stored under ``/terrain/<name>/`` so that
        the file needs no terrain file to be analysed (docs/store.md, "Terrain").

        Raises StoreError, without creating or touching any file, if the
        inputs are invalid, or if ``path`` exists and ``overwrite`` is false.
        """
        path = pathlib.Path(path)
        # ---- validate everything before touching the disk
        if not isinstance(scenario_text, str):
            raise StoreError(f"scenario_text: expected a string, found {type(scenario_text).__name__}")
        if not isinstance(scenario_hash, str) or not scenario_hash:
            raise StoreError("scenario_hash: expected a non-empty string")
        if not isinstance(title, str):
            raise StoreError(f"title: expected a string, found {type(title).__name__}")
        user_attrs = _check_attrs(attrs)

        if not isinstance(model, Mapping):
            raise StoreError(f"model: expected a dict of groups, found {type(model).__name__}")
        if not isinstance(model_units, Mapping):
            raise StoreError(f"model_units: expected a dict, found {type(model_units).__name__}")
        model_enc: list[tuple[str, str, Any, str, str]] = []
        seen_keys = set()
        for gpath, entries in model.items():
            _check_group_path(gpath, "model group")
            if not isinstance(entries, Mapping):
                raise StoreError(f"model[{gpath!r}]: expected a dict of datasets, found {type(entries).__name__}")
            for name, value in entries.items():
                _check_name(name, f"model[{gpath!r}] dataset")
                key = f"{gpath}/{name}"
                data, tag = _encode_value(value, f"model {key}")
                if key not in model_units:
                    raise StoreError(f"model_units: no units for model dataset {key!r} (use \"1\" if dimensionless)")
                model_enc.append((gpath, name, data, tag, _check_units(model_units[key], f"model_units[{key!r}]")))
                seen_keys.add(key)
        extra = sorted(set(model_units) - seen_keys)
        if extra:
            raise StoreError(f"model_units: units given for datasets not in the model: {', '.join(extra)}")
        # group paths must not clash with dataset paths
        dataset_paths = {f"{g}/{n}" for g, n, *_ in model_enc}
        for g in model:
            parts = g.split("/")
            for i in range(1, len(parts) + 1):
                if "/".join(parts[:i]) in dataset_paths:
                    raise StoreError(f"model: {'/'.join(parts[:i])!r} is both a dataset and a group")

        if not isinstance(series, Mapping):
            raise StoreError(f"series: expected a dict of groups, found {type(series).__name__}")
        specs: dict[str, dict[str, SeriesSpec]] = {}
        for g, datasets in series.items():
            _check_name(g, "series group")
            if g in RESERVED_GROUPS:
                raise StoreError(f"series group: {g!r} is reserved")
            if not isinstance(datasets, Mapping) or not datasets:
                raise StoreError(f"series[{g!r}]: expected a non-empty dict of SeriesSpec")
            specs[g] = {}
            for name, spec in datasets.items():
                _check_name(name, f"series[{g!r}] dataset")
                specs[g][name] = _normalize_spec(spec, f"series {g}/{name}")

        terrain_enc = _encode_terrains(terrains)

        if path.exists() or path.is_symlink():
            if not overwrite:
                raise StoreError(f"{path}: file exists (pass overwrite=True / --overwrite to replace it)")
            if path.is_dir():
                raise StoreError(f"{path}: is a directory")
        parent = path.parent if str(path.parent) else pathlib.Path(".")
        if not parent.is_dir():
            raise StoreError(f"{path}: directory {parent} does not exist")

        # ---- write everything into <path>.tmp, then move it into place
        tmp = _tmp_path(path)
        _remove_if_exists(tmp)
        now = _now()
        run_id = uuid.uuid4().hex
        try:
            with h5py.File(tmp, "w", **_FILE_CREATE_KW) as f:
                f.attrs["format"] = FORMAT
                f.attrs["format_version"] = np.int64(FORMAT_VERSION)
                f.attrs["title"] = title
                f.attrs["scenario_hash"] = scenario_hash
                f.attrs["status"] = "running"
                f.attrs["created"] = now
                f.attrs["updated"] = now
                f.attrs["dembox_version"] = _dembox_version()
                f.attrs["physics_version"] = np.int64(_physics_version())
                f.attrs["run_id"] = run_id
                f.attrs["commits"] = np.int64(0)
                for k, v in user_attrs.items():
                    f.attrs[k] = v
                ds = f.create_dataset("scenario", data=scenario_text, dtype=_STR)
                ds.attrs["units"] = "1"
                ds.attrs["long_name"] = "scenario file the run was started from (TOML, utf-8)"
                mg = f.create_group("model")
                mg.attrs["role"] = "model"
                for gpath in model:
                    mg.require_group(gpath)
                for gpath, name, data, tag, units in model_enc:
                    grp = mg.require_group(gpath)
                    _write_value(grp, name, data, tag, units)
                for g, datasets in specs.items():
                    grp = f.create_group(g)
                    grp.attrs["role"] = "series"
                    for name, spec in datasets.items():
                        ds = grp.create_dataset(
                            name,
                            shape=(0, *spec.row_shape),
                            maxshape=(None, *spec.row_shape),
                            chunks=(_chunk_rows(spec), *spec.row_shape),
                            dtype=np.dtype(spec.dtype),
                        )
                        ds.attrs["units"] = spec.units
                        ds.attrs["long_name"] = spec.description or name
                _write_terrains(f, terrain_enc)
            _fsync_file(tmp)
            if overwrite:
                os.replace(tmp, path)
            else:
                _link_no_clobber(tmp, path)
        except BaseException as e:
            _remove_if_exists(tmp)
            if isinstance(e, FileExistsError):
                raise StoreError(f"{path}: file exists (pass overwrite=True / --overwrite to replace it)") from None
            if isinstance(e, (OSError, ValueError, TypeError)) and not isinstance(e, StoreError):
                raise StoreError(f"{path}: cannot create run file: {e}") from e
            raise
        _fsync_dir(parent)
        return cls(
            path,
            scenario_hash=scenario_hash,
            title=title,
            run_id=run_id,
            series_specs=specs,
            rows={g: 0 for g in specs},
            status="running",
        )

    # ----------------------------------------------------------- open_resume
    @classmethod
    def open_resume(cls, path, *, scenario_hash: str) -> "RunStore":
        """Open an existing run file to continue it.

        Deletes a stray ``<path>.tmp`` left by a killed commit.  Raises
        StoreError if the file is missing, is not a dembox run file, was
        started from a different scenario (hash differs) or by another revision of
        the model (``physics_version``; files written before it was recorded have
        none and are resumed), or has no checkpoint.
        """
        path = pathlib.Path(path)
        _remove_if_exists(_tmp_path(path))
        with _open_h5(path) as f:
            _check_format(f, path)
            file_hash = _py_attr(f.attrs.get("scenario_hash"))
            if file_hash != scenario_hash:
                raise StoreError(
                    f"the scenario changed since the run started: {path} was started from a scenario "
                    f"with hash {file_hash}, the scenario now has hash {scenario_hash}; "
                    f"start a new run (or restore the original scenario) instead of resuming"
                )
            file_physics = f.attrs.get("physics_version")
            if file_physics is not None and int(file_physics) != _physics_version():
                raise StoreError(
                    f"{path} was computed by another revision of the model (physics version "
                    f"{int(file_physics)}, this dembox has {_physics_version()}): resuming it would mix two "
                    f"models; start it again (or resume it with the dembox that started it)"
                )
            if "checkpoint" not in f:
                raise StoreError(
                    f"{path}: no checkpoint to resume from (the run stopped before its first checkpoint); "
                    f"start it again"
                )
            specs = _series_specs_from_file(f)
            rows = {g: _group_rows(f[g], path) for g in specs}
            return cls(
                path,
                scenario_hash=file_hash,
                title=_py_attr(f.attrs.get("title", "")),
                run_id=_py_attr(f.attrs.get("run_id", "")),
                series_specs=specs,
                rows=rows,
                status=_py_attr(f.attrs.get("status", "running")),
            )

    # ------------------------------------------------------------ transaction
    @contextmanager
    def _transaction(self) -> Iterator[h5py.File]:
        """Copy the live file, yield the copy open for writing, then atomically
        replace the live file with it.  On any error the live file is untouched
        and the copy is deleted."""
        tmp = self.tmp_path
        _remove_if_exists(tmp)
        try:
            try:
                shutil.copyfile(self.path, tmp)
            except FileNotFoundError:
                raise StoreError(f"{self.path}: the run file disappeared") from None
            try:
                shutil.copymode(self.path, tmp)
            except OSError:
                pass
            with h5py.File(tmp, "a") as f:
                if _py_attr(f.attrs.get("run_id")) != self.run_id:
                    raise StoreError(f"{self.path}: the file was replaced by another run; not writing to it")
                yield f
            _fsync_file(tmp)
            os.replace(tmp, self.path)
        except BaseException as e:
            _remove_if_exists(tmp)
            if isinstance(e, OSError):
                raise StoreError(f"{self.path}: cannot update run file: {e}") from e
            raise
        _fsync_dir(self.path.parent)

    # ----------------------------------------------------------------- commit
    def _validate_rows(self, rows: Mapping[str, Mapping[str, Any]] | None) -> dict[str, dict[str, np.ndarray]]:
        out: dict[str, dict[str, np.ndarray]] = {}
        if rows is None:
            return out
        if not isinstance(rows, Mapping):
            raise StoreError(f"rows: expected a dict of series groups, found {type(rows).__name__}")
        for g, arrays in rows.items():
            if g not in self.series_specs:
                raise StoreError(f"rows: unknown series group {g!r} (known: {', '.join(self.series_specs)})")
            if not isinstance(arrays, Mapping):
                raise StoreError(f"rows[{g!r}]: expected a dict of arrays")
            if not arrays:
                continue
            specs = self.series_specs[g]
            missing = [n for n in specs if n not in arrays]
            unknown = [n for n in arrays if n not in specs]
            if unknown:
                raise StoreError(f"rows[{g!r}]: unknown dataset(s) {', '.join(map(repr, unknown))}")
            if missing:
                raise StoreError(f"rows[{g!r}]: missing dataset(s) {', '.join(map(repr, missing))}")
            counts = {}
            conv = {}
            for n, spec in specs.items():
                try:
                    a = np.asarray(arrays[n])
                except Exception as e:
                    raise StoreError(f"rows[{g!r}][{n!r}]: not an array: {e}") from None
                if a.ndim != 1 + len(spec.row_shape) or tuple(a.shape[1:]) != spec.row_shape:
                    want = "(n" + "".join(f", {d}" for d in spec.row_shape) + ")"
                    raise StoreError(
                        f"rows[{g!r}][{n!r}]: expected shape {want} with a leading axis of n rows, found {a.shape}"
                    )
                dt = np.dtype(spec.dtype)
                if a.dtype != dt:
                    if a.dtype.kind not in _NUMERIC_KINDS or not np.can_cast(a.dtype, dt, "same_kind"):
                        raise StoreError(f"rows[{g!r}][{n!r}]: cannot store {a.dtype} values as {dt}")
                    a = a.astype(dt)
                counts[n] = a.shape[0]
                conv[n] = a
            if len(set(counts.values())) > 1:
                raise StoreError(
                    f"rows[{g!r}]: all datasets of a group need the same number of rows, found "
                    + ", ".join(f"{n}={c}" for n, c in counts.items())
                )
            if next(iter(counts.values())) > 0:
                out[g] = conv
        return out

    @staticmethod
    def _validate_checkpoint(checkpoint: Mapping[str, Any], units: Mapping[str, str] | None):
        if not isinstance(checkpoint, Mapping):
            raise StoreError(f"checkpoint: expected a dict, found {type(checkpoint).__name__}")
        if not isinstance(units, Mapping):
            raise StoreError("checkpoint_units: expected a dict giving the units of every checkpoint entry")
        enc = []
        for name, value in checkpoint.items():
            _check_name(name, "checkpoint entry")
            data, tag = _encode_value(value, f"checkpoint {name}")
            if name not in units:
                raise StoreError(f"checkpoint_units: no units for {name!r} (use \"1\" if dimensionless)")
            enc.append((name, data, tag, _check_units(units[name], f"checkpoint_units[{name!r}]")))
        extra = sorted(set(units) - set(checkpoint))
        if extra:
            raise StoreError(f"checkpoint_units: units given for entries not in the checkpoint: {', '.join(extra)}")
        return enc

    def commit(
        self,
        rows: dict[str, dict[str, np.ndarray]] | None,
        checkpoint: dict[str, Any] | None,
        checkpoint_units: dict[str, str] | None = None,
        *,
        status: str = "running",
        attrs: dict | None = None,
    ) -> None:
        """Atomically append series rows, replace the checkpoint, set status/attrs.

        ``rows[group][name]`` has a leading axis of new rows (0 rows allowed);
        a group that is given must give all its datasets, with the same number
        of rows.  ``checkpoint`` replaces /checkpoint entirely and records the
        series row counts after this commit's rows; ``None`` keeps the previous
        checkpoint (rows appended then lie beyond it, see truncate_to_checkpoint).
        Everything is validated first: on StoreError the file is untouched.
        """
        new_rows = self._validate_rows(rows)
        cp = None if checkpoint is None else self._validate_checkpoint(checkpoint, checkpoint_units)
        _check_status(status)
        user_attrs = _check_attrs(attrs)

        counts: dict[str, int] = {}
        with self._transaction() as f:
            for g in self.series_specs:
                grp = f[g]
                n0 = _group_rows(grp, self.path)
                k = next(iter(new_rows[g].values())).shape[0] if g in new_rows else 0
                if k:
                    for n, a in new_rows[g].items():
                        ds = grp[n]
                        ds.resize(n0 + k, axis=0)
                        ds[n0:] = a
                counts[g] = n0 + k
            if cp is not None:
                if "checkpoint" in f:
                    del f["checkpoint"]
                cg = f.create_group("checkpoint")
                cg.attrs["role"] = "checkpoint"
                for name, data, tag, units in cp:
                    _write_value(cg, name, data, tag, units)
                    if name in ("step", "time") and tag != "str" and np.ndim(data) == 0:
                        cg.attrs[name] = data
                for g, c in counts.items():
                    cg.attrs[f"rows_{g}"] = np.int64(c)
                cg.attrs["written"] = _now()
            self._write_root(f, status, user_attrs)
        self.rows = counts
        self.status = status

    @staticmethod
    def _write_root(f: h5py.File, status: str, user_attrs: dict[str, Any]) -> None:
        for k, v in user_attrs.items():
            if k in f.attrs:
                del f.attrs[k]
            f.attrs[k] = v
        f.attrs["status"] = status
        f.attrs["updated"] = _now()
        f.attrs["commits"] = np.int64(int(f.attrs.get("commits", 0)) + 1)

    # ----------------------------------------------------- truncate / finish
    def truncate_to_checkpoint(self) -> None:
        """Drop series rows written after the checkpoint (atomic, like commit).

        Used on resume: the resumed run recomputes them from the checkpoint.
        No-op (no copy) when there is nothing to drop.
        """
        with _open_h5(self.path) as f:
            if "checkpoint" not in f:
                raise StoreError(f"{self.path}: no checkpoint")
            target = {g: int(f["checkpoint"].attrs.get(f"rows_{g}", 0)) for g in self.series_specs}
            current = {g: _group_rows(f[g], self.path) for g in self.series_specs}
        for g in target:
            if target[g] > current[g]:
                raise StoreError(
                    f"{self.path}: checkpoint records {target[g]} rows of {g!r} but the file has {current[g]}"
                )
        if target == current:
            self.rows = current
            return
        with self._transaction() as f:
            for g, n in target.items():
                for ds in f[g].values():
                    ds.resize(n, axis=0)
            f.attrs["updated"] = _now()
            f.attrs["commits"] = np.int64(int(f.attrs.get("commits", 0)) + 1)
        self.rows = target

    def finish(self, status: str = "complete", attrs: dict | None = None) -> None:
        """Atomically set the final status (and extra root attributes)."""
        _check_status(status)
        user_attrs = _check_attrs(attrs)
        with self._transaction() as f:
            self._write_root(f, status, user_attrs)
        self.status = status

    # ------------------------------------------------------------------ read
    def load_checkpoint(self) -> dict[str, Any]:
        """The checkpoint as stored: same keys, types, dtypes, shapes and bits."""
        with _open_h5(self.path) as f:
            if "checkpoint" not in f:
                raise StoreError(f"{self.path}: no checkpoint")
            return {n: _decode_dataset(ds) for n, ds in f["checkpoint"].items()}

    @property
    def checkpoint_attrs(self) -> dict[str, Any]:
        with _open_h5(self.path) as f:
            return _attrs_dict(f["checkpoint"]) if "checkpoint" in f else {}


def _link_no_clobber(src: pathlib.Path, dst: pathlib.Path) -> None:
    """Move src to dst atomically, failing with FileExistsError if dst exists."""
    try:
        os.link(src, dst)
    except FileExistsError:
        raise
    except OSError:
        # hard links unsupported here: best effort check, then replace
        if dst.exists() or dst.is_symlink():
            raise FileExistsError(str(dst)) from None
        os.replace(src, dst)
        return
    os.unlink(src)


# --------------------------------------------------------------------------
# reader
# --------------------------------------------------------------------------


class RunFile:
    """Read-only view of a run file.

    Metadata (title, scenario, status, attributes, model, checkpoint
    attributes) is loaded eagerly; series are read on demand from the file,
    which stays open (read-only) until ``close()`` or the end of a ``with``
    block.  Because the writer only ever *replaces* the file, an open RunFile
    keeps seeing one consistent version even while the run goes on.
    """

    def __init__(self, path):
        self.path = pathlib.Path(path)
        self._f: h5py.File | None = _open_h5(self.path, "r")
        try:
            f = self._f
            _check_format(f, self.path)
            self.attrs: dict[str, Any] = _attrs_dict(f)
            self.title: str = self.attrs.get("title", "")
            self.status: str = self.attrs.get("status", "")
            self.scenario_hash: str = self.attrs.get("scenario_hash", "")
            self.format_version: int = self.attrs.get("format_version")
            self.created: str = self.attrs.get("created", "")
            self.updated: str = self.attrs.get("updated", "")
            self.dembox_version: str = self.attrs.get("dembox_version", "")
            self.scenario_text: str = f["scenario"].asstr()[()] if "scenario" in f else ""
            self.model: dict[str, dict[str, Any]] = {}
            self.model_units: dict[str, str] = {}
            if "model" in f:
                def visit(name, obj):
                    if isinstance(obj, h5py.Group) and len(obj) == 0:
                        self.model.setdefault(name, {})
                    elif isinstance(obj, h5py.Dataset):
                        gpath, _, dname = name.rpartition("/")
                        self.model.setdefault(gpath, {})[dname] = _decode_dataset(obj)
                        self.model_units[name] = _py_attr(obj.attrs.get("units", ""))
                f["model"].visititems(visit)
            self.series_groups: list[str] = _series_groups(f)
            #: names of the terrain surfaces stored in /terrain, in support order ([] for none)
            self.terrain_names: list[str] = _terrain_names(f)
            #: name -> sha256 of the terrain file(s) each was read from
            self.terrain_sha256: dict[str, str] = {
                n: f["terrain"][n]["sha256"].asstr()[()] for n in self.terrain_names}
            self.has_checkpoint: bool = "checkpoint" in f
            self.checkpoint_attrs: dict[str, Any] = _attrs_dict(f["checkpoint"]) if self.has_checkpoint else {}
            self.checkpoint_units: dict[str, str] = (
                {n: _py_attr(ds.attrs.get("units", "")) for n, ds in f["checkpoint"].items()}
                if self.has_checkpoint
                else {}
            )
        except BaseException:
            self.close()
            raise

    # context manager
    def __enter__(self) -> "RunFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._f is not None:
            try:
                self._f.close()
            finally:
                self._f = None

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        return f"RunFile({str(self.path)!r}, title={self.title!r}, status={self.status!r})"

    def _file(self) -> h5py.File:
        if self._f is None:
            raise StoreError(f"{self.path}: the run file view is closed")
        return self._f

    def _group(self, group: str) -> h5py.Group:
        if group not in self.series_groups:
            raise StoreError(
                f"{self.path}: no series group {group!r} (groups: {', '.join(self.series_groups) or 'none'})"
            )
        return self._file()[group]

    def series(self, group: str, names=None, rows=None) -> dict[str, np.ndarray]:
        """Arrays of a series group: name -> array with a leading axis of rows.

        ``names`` restricts to some datasets; ``rows`` (slice, int or index
        array) selects rows without reading the whole dataset.
        """
        grp = self._group(group)
        names = list(grp.keys()) if names is None else list(names)
        out = {}
        for n in names:
            if n not in grp:
                raise StoreError(f"{self.path}: series group {group!r} has no dataset {n!r}")
            ds = grp[n]
            out[n] = ds[()] if rows is None else ds[rows]
        return out

    def rows(self, group: str) -> int:
        return _group_rows(self._group(group), self.path)

    def units(self, group: str) -> dict[str, str]:
        return {n: _py_attr(ds.attrs.get("units", "")) for n, ds in self._group(group).items()}

    def long_names(self, group: str) -> dict[str, str]:
        return {n: _py_attr(ds.attrs.get("long_name", "")) for n, ds in self._group(group).items()}

    def specs(self, group: str) -> dict[str, SeriesSpec]:
        self._group(group)
        return _series_specs_from_file(self._file())[group]

    def load_checkpoint(self) -> dict[str, Any]:
        f = self._file()
        if "checkpoint" not in f:
            raise StoreError(f"{self.path}: no checkpoint")
        return {n: _decode_dataset(ds) for n, ds in f["checkpoint"].items()}

    def terrains(self, names=None) -> dict:
        """name -> dembox.terrain.TerrainSurface of every terrain surface stored at creation, in
        support order (``{}`` for a run without terrain, or a file written before terrains
        were stored); ``names`` restricts to some.  Read now from the file: vertices,
        triangles, material, elevation with the stored dtypes and bits."""
        f = self._file()
        want = self.terrain_names if names is None else list(names)
        out = {}
        for n in want:
            if n not in self.terrain_names:
                raise StoreError(f"{self.path}: no terrain {n!r} (terrains: {', '.join(self.terrain_names) or 'none'})")
            out[n] = _read_terrain(f["terrain"][n])
        return out


def read_run(path) -> RunFile:
    """Open a run file read-only (never modifies it, never deletes a stray .tmp).

    Use as ``with read_run(p) as run: ...`` or call ``run.close()``.
    """
    return RunFile(path)

"""Parsing and validation of scenario files, format 1 (see docs/scenario.md)."""

from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import hashlib
import json
import math
import os
import re
import tomllib
from typing import Any

import tomli_w

from .errors import ScenarioError
from .model import (
    TERRAIN_TYPES,
    WALL_NAMES,
    AnalysisSpec,
    BodySpec,
    ContainerSpec,
    FillSpec,
    Interaction,
    StageSpec,
    Material,
    Output,
    Scenario,
    ShapeSpec,
    Simulation,
    SupportSpec,
    _material_witnesses,
    _pair_key,
    _used_pairs_with_witness,
)

FORMAT = 1
UNIT_QUAT_TOL = 1e-6
MISSING = "nothing (the key is missing)"

# Allowed keys per table, in documentation order (used for "one of ..." messages).
TOP_KEYS = ("format", "title", "simulation", "output", "materials", "interactions",
            "shapes", "bodies", "supports", "fills", "stages", "analysis")
ANALYSIS_KEYS = ("origin", "downstream", "up", "surface", "release_box", "release_point", "release_stage",
                 "cell", "subsamples", "edge_density", "density_window", "join_distance", "min_cluster_fraction",
                 "moving_speed", "front_band", "scan_resolution")
#: the [analysis] table does not change the simulation: left out of the canonical hash
NOT_HASHED = ("analysis",)
SIMULATION_KEYS = ("dt", "duration", "gravity", "seed", "dt_safety", "allow_unstable_dt", "skin", "handover")
#: [simulation] handover: how a contact that takes over an overlap already there starts
HANDOVER_MODES = ("unloading", "loading")
OUTPUT_KEYS = ("file", "snapshot_every", "checkpoint_every", "fields")
#: per-body snapshot fields (docs/scenario.md); position and orientation are always stored
SNAPSHOT_FIELDS = ("position", "orientation", "velocity", "angular_velocity", "contact_force",
                   "contact_torque", "coordination")
REQUIRED_SNAPSHOT_FIELDS = ("position", "orientation")
MATERIAL_KEYS = ("density",)
INTERACTION_KEYS = ("pair", "kn", "en2", "kt_kn", "mu", "collide")
LAW_KEYS = ("kn", "en2", "kt_kn", "mu")
SHAPE_TYPES = ("box", "polyhedron", "sphere", "mesh", "points", "rockable", "random_rock")
SHAPE_KEYS = {
    "box": ("type", "size", "radius", "bevel_deg", "bevel_faces"),
    "polyhedron": ("type", "vertices", "faces", "radius"),
    "sphere": ("type", "radius"),
    "mesh": ("type", "file", "radius", "scale", "max_vertices"),
    "points": ("type", "file", "radius", "scale", "max_vertices"),
    "rockable": ("type", "file", "name", "scale"),
    "random_rock": ("type", "size", "vertices", "radius", "seed"),
}
#: a block read without max_vertices whose core has more vertices than this gets a warning
LARGE_CORE = 100
#: the shape types read from a file (dembox.blocks): their sha256 enter the canonical hash
FILE_SHAPE_TYPES = ("mesh", "points", "rockable")
#: the key the hashed document gets for the sha256 of a file shape's file
SHAPE_DIGEST_KEY = "file_sha256"
BODY_KEYS = ("name", "shape", "material", "position", "orientation_deg", "orientation",
             "velocity", "angular_velocity")
SUPPORT_TYPES = ("rectangle", "box", "mesh", "grid")
SUPPORT_KEYS = {
    "rectangle": ("name", "type", "material", "origin", "u", "v", "radius"),
    "box": ("name", "type", "material", "size", "position", "orientation_deg", "orientation",
            "radius", "walls", "wall_thickness"),
    "mesh": ("name", "type", "file", "material", "radius", "materials", "scale", "position",
             "orientation_deg", "orientation"),
    "grid": ("name", "type", "file", "material", "radius", "materials", "origin", "material_file"),
}
#: the key the hashed document gets for the sha256 of a terrain support's file(s)
TERRAIN_DIGEST_KEY = "file_sha256"
STAGE_KEYS = ("name", "duration", "until", "max_duration", "rest_kinetic_energy", "rest_time",
              "gravity", "interactions", "remove", "save_state")
STAGE_INTERACTION_KEYS = ("pair",) + LAW_KEYS
FILL_TYPES = ("random", "ordered", "jointed")
_FILL_COMMON = ("name", "type", "container", "shape", "material", "count", "bulk_volume",
                "bulk_density", "bottom", "seed", "gap", "fractions", "fractions_by", "sizes")
FILL_KEYS = {"random": _FILL_COMMON + ("spacing",), "ordered": _FILL_COMMON + ("axes", "flips", "jitter"),
             "jointed": ("name", "type", "container", "region", "material", "joints", "radius", "seed",
                         "min_volume")}
SIZE_KEYS = {"lognormal": ("law", "median", "sigma", "min", "max"), "uniform": ("law", "min", "max"),
             "table": ("law", "diameters", "passing", "by")}
JOINT_KEYS = ("dip", "dip_direction", "normal", "spacing", "offset", "random_offset", "scatter")
REGION_KEYS = ("size", "position", "orientation_deg", "orientation")
#: default threshold of until = "rest": this many joules per free body
REST_KE_PER_BODY = 1.0e-6
#: default time the kinetic energy must stay below the threshold, s
REST_TIME = 0.05
MAX_BEVEL_DEG = 30.0

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


# --------------------------------------------------------------------------- helpers
class _Ctx:
    shape_groups: dict

    def __init__(self, source: str):
        self.shape_groups = {}
        self.source = source

    def err(self, key: str, expected: str, found: str) -> ScenarioError:
        return ScenarioError(key, expected, found, source=self.source)


def _name_key(name: str) -> str:
    """A table name as it would be written in a TOML dotted key."""
    return name if _BARE.match(name) else json.dumps(name)


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{_name_key(key)}" if prefix else _name_key(key)


def _show(value: Any, limit: int = 80) -> str:
    """Short TOML-like rendering of a value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        s = json.dumps(value, ensure_ascii=False)
    elif isinstance(value, list):
        s = "[" + ", ".join(_show(v, limit) for v in value) + "]"
    elif isinstance(value, dict):
        s = "{" + ", ".join(f"{_name_key(str(k))} = {_show(v, limit)}" for k, v in value.items()) + "}"
    else:
        s = str(value)
    if len(s) > limit:
        s = s[: limit - 3] + "..."
    return s


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return f"an array of {len(value)} item" + ("" if len(value) == 1 else "s")
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"  # dates and times


def _describe(value: Any) -> str:
    """Type and value, for type errors: 'a string "abc"'."""
    if isinstance(value, dict):
        return "a table"
    return f"{_kind(value)} {_show(value)}"


def _check_keys(ctx: _Ctx, table: dict, allowed: tuple[str, ...], prefix: str) -> None:
    for k in table:
        if k not in allowed:
            close = difflib.get_close_matches(k, allowed, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ctx.err(_join(prefix, k), f"one of {', '.join(allowed)}{hint}",
                          f"unknown key '{k}'")


def _require(ctx: _Ctx, table: dict, key: str, prefix: str, expected: str) -> Any:
    if key not in table:
        raise ctx.err(_join(prefix, key), expected, MISSING)
    return table[key]


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(ctx: _Ctx, v: Any, key: str, expected: str) -> float:
    """A finite real number (int or float; bool refused)."""
    if not _is_number(v):
        raise ctx.err(key, expected, _describe(v))
    f = float(v)
    if not math.isfinite(f):
        raise ctx.err(key, expected, _show(v))
    return f


def _positive(ctx: _Ctx, v: Any, key: str, what: str = "a positive number") -> float:
    f = _number(ctx, v, key, what)
    if not f > 0.0:
        raise ctx.err(key, what, _show(v))
    return f


def _non_negative(ctx: _Ctx, v: Any, key: str, what: str = "a number >= 0") -> float:
    f = _number(ctx, v, key, what)
    if f < 0.0:
        raise ctx.err(key, what, _show(v))
    return f


def _string(ctx: _Ctx, v: Any, key: str, expected: str = "a non-empty string") -> str:
    if not isinstance(v, str) or not v:
        raise ctx.err(key, expected, _describe(v))
    return v


def _vector(ctx: _Ctx, v: Any, key: str, n: int = 3, what: str | None = None) -> tuple[float, ...]:
    expected = what or f"an array of {n} finite numbers"
    if not isinstance(v, list):
        raise ctx.err(key, expected, _describe(v))
    if len(v) != n:
        raise ctx.err(key, expected, _describe(v))
    out = []
    for i, x in enumerate(v):
        if not _is_number(x):
            raise ctx.err(key, expected, f"{_show(v)} (item {i} is {_describe(x)})")
        f = float(x)
        if not math.isfinite(f):
            raise ctx.err(key, expected, f"{_show(v)} (item {i} is {_show(x)})")
        out.append(f)
    return tuple(out)


def _table(ctx: _Ctx, v: Any, key: str, expected: str = "a table") -> dict:
    if not isinstance(v, dict):
        raise ctx.err(key, expected, _describe(v))
    return v


def _array_of_tables(ctx: _Ctx, v: Any, key: str) -> list[dict]:
    expected = f"an array of tables ([[{key}]])"
    if not isinstance(v, list):
        raise ctx.err(key, expected, _describe(v))
    for i, item in enumerate(v):
        if not isinstance(item, dict):
            raise ctx.err(f"{key}[{i}]", "a table", _describe(item))
    return v


# --------------------------------------------------------------------------- orientation
def _quat_from_euler_deg_private(angles) -> tuple[float, float, float, float]:
    """R = Rz(az) Ry(ay) Rx(ax), angles in degrees -> unit quaternion [w, x, y, z]."""
    ax, ay, az = (math.radians(a) * 0.5 for a in angles)
    cx, sx = math.cos(ax), math.sin(ax)
    cy, sy = math.cos(ay), math.sin(ay)
    cz, sz = math.cos(az), math.sin(az)
    # q = qz * qy * qx (Hamilton product)
    w = cz * cy * cx + sz * sy * sx
    x = cz * cy * sx - sz * sy * cx
    y = cz * sy * cx + sz * cy * sx
    z = sz * cy * cx - cz * sy * sx
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def quat_from_euler_deg(angles) -> tuple[float, float, float, float]:
    """Use dembox.shapes.quat_from_euler_deg when present, else the private fallback."""
    try:
        from dembox.shapes import quat_from_euler_deg as shapes_q  # lazy: shapes may be absent
    except ImportError:
        return _quat_from_euler_deg_private(angles)
    a = tuple(float(x) for x in angles)
    q = shapes_q(*a)  # quat_from_euler_deg(ax, ay, az)
    return tuple(float(c) for c in q)  # type: ignore[return-value]


def _orientation(ctx: _Ctx, t: dict, prefix: str) -> tuple[float, float, float, float]:
    has_q, has_e = "orientation" in t, "orientation_deg" in t
    if has_q and has_e:
        raise ctx.err(f"{prefix}.orientation",
                      "either orientation or orientation_deg, not both", "both")
    if has_q:
        key = f"{prefix}.orientation"
        q = _vector(ctx, t["orientation"], key, 4,
                    "a unit quaternion [w, x, y, z] (4 finite numbers)")
        norm = math.sqrt(sum(c * c for c in q))
        if abs(norm - 1.0) > UNIT_QUAT_TOL:
            raise ctx.err(key, f"a unit quaternion [w, x, y, z] (| |q| - 1 | <= {UNIT_QUAT_TOL:g})",
                          f"{_show(t['orientation'])} with |q| = {norm!r}")
        return q  # type: ignore[return-value]
    if has_e:
        key = f"{prefix}.orientation_deg"
        angles = _vector(ctx, t["orientation_deg"], key, 3,
                         "an array of 3 finite angles in degrees [ax, ay, az]")
        return quat_from_euler_deg(angles)
    return (1.0, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- sections
def _parse_simulation(ctx: _Ctx, doc: dict) -> Simulation:
    t = _table(ctx, _require(ctx, doc, "simulation", "", "a [simulation] table"), "simulation")
    p = "simulation"
    _check_keys(ctx, t, SIMULATION_KEYS, p)
    staged = "stages" in doc
    dt_expected = 'a positive number of seconds or "auto"'
    dt_raw = _require(ctx, t, "dt", p, dt_expected)
    if isinstance(dt_raw, str):
        if dt_raw != "auto":
            raise ctx.err(f"{p}.dt", dt_expected, _describe(dt_raw))
        dt = None
    else:
        dt = _positive(ctx, dt_raw, f"{p}.dt", dt_expected)
    if staged:
        if "duration" in t:
            raise ctx.err(f"{p}.duration", "no duration when [[stages]] are given (each stage has "
                          "its own duration or until = \"rest\")", _show(t["duration"]))
        duration = 0.0   # the sum of the stages' longest durations, filled in later
    else:
        duration = _positive(ctx, _require(ctx, t, "duration", p, "a positive number of seconds"),
                             f"{p}.duration", "a positive number of seconds")
    gravity = _vector(ctx, _require(ctx, t, "gravity", p, "an array of 3 finite numbers (m/s2)"),
                      f"{p}.gravity", 3, "an array of 3 finite numbers (m/s2)")
    seed_raw = _require(ctx, t, "seed", p, "an integer >= 0")
    if not isinstance(seed_raw, int) or isinstance(seed_raw, bool) or seed_raw < 0:
        raise ctx.err(f"{p}.seed", "an integer >= 0", _describe(seed_raw))
    dt_safety = 0.25
    if "dt_safety" in t:
        dt_safety = _number(ctx, t["dt_safety"], f"{p}.dt_safety", "a number in (0, 1]")
        if not 0.0 < dt_safety <= 1.0:
            raise ctx.err(f"{p}.dt_safety", "a number in (0, 1]", _show(t["dt_safety"]))
    allow = False
    if "allow_unstable_dt" in t:
        allow = t["allow_unstable_dt"]
        if not isinstance(allow, bool):
            raise ctx.err(f"{p}.allow_unstable_dt", "true or false", _describe(allow))
    skin = None
    if "skin" in t:
        skin = _positive(ctx, t["skin"], f"{p}.skin", "a positive length in m")
    handover = "unloading"
    if "handover" in t:
        handover = t["handover"]
        if handover not in HANDOVER_MODES:
            raise ctx.err(f"{p}.handover", "\"unloading\" or \"loading\"", _describe(handover))
    return Simulation(dt=dt, duration=duration, gravity=gravity, seed=int(seed_raw),  # type: ignore[arg-type]
                      dt_safety=dt_safety, allow_unstable_dt=allow, skin=skin, handover=handover)


def _parse_output(ctx: _Ctx, doc: dict, dt: float | None) -> Output:
    t = _table(ctx, _require(ctx, doc, "output", "", "an [output] table"), "output")
    p = "output"
    _check_keys(ctx, t, OUTPUT_KEYS, p)
    file = _string(ctx, _require(ctx, t, "file", p, "a non-empty file name"), f"{p}.file",
                   "a non-empty file name")
    vals = {}
    for k in ("snapshot_every", "checkpoint_every"):
        what = "a positive number of seconds"
        v = _positive(ctx, _require(ctx, t, k, p, what), f"{p}.{k}", what)
        if dt is not None and v < dt:
            raise ctx.err(f"{p}.{k}", f"at least simulation.dt = {dt!r} s", _show(t[k]))
        vals[k] = v
    if "fields" in t:
        vals["fields"] = _parse_snapshot_fields(ctx, t["fields"], f"{p}.fields")
    return Output(file=file, **vals)


def _parse_snapshot_fields(ctx: _Ctx, raw: Any, key: str) -> tuple[str, ...]:
    """output.fields: the per-body snapshot fields, in SNAPSHOT_FIELDS order."""
    listed = ", ".join(f'"{n}"' for n in SNAPSHOT_FIELDS)
    expected = f"an array of field names, from {listed}"
    if not isinstance(raw, list):
        raise ctx.err(key, expected, _describe(raw))
    seen: list[str] = []
    for j, name in enumerate(raw):
        if not isinstance(name, str) or name not in SNAPSHOT_FIELDS:
            close = difflib.get_close_matches(name, SNAPSHOT_FIELDS, n=1) if isinstance(name, str) else []
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ctx.err(f"{key}[{j}]", f"one of {listed}{hint}",
                          f'"{name}"' if isinstance(name, str) else _describe(name))
        if name in seen:
            raise ctx.err(f"{key}[{j}]", "each field once", f'"{name}" twice')
        seen.append(name)
    missing = [n for n in REQUIRED_SNAPSHOT_FIELDS if n not in seen]
    if missing:
        raise ctx.err(key, "a list that includes " + " and ".join(f'"{n}"' for n in REQUIRED_SNAPSHOT_FIELDS)
                      + " (every analysis needs them)", "no " + ", ".join(f'"{n}"' for n in missing))
    return tuple(n for n in SNAPSHOT_FIELDS if n in seen)


def _parse_materials(ctx: _Ctx, doc: dict) -> dict[str, Material]:
    t = _table(ctx, _require(ctx, doc, "materials", "", "a [materials.<name>] table"),
               "materials", "a table of [materials.<name>] tables")
    if not t:
        raise ctx.err("materials", "at least one [materials.<name>] table", "none")
    out = {}
    for name, m in t.items():
        p = _join("materials", name)
        m = _table(ctx, m, p)
        _check_keys(ctx, m, MATERIAL_KEYS, p)
        what = "a positive density in kg/m3"
        rho = _positive(ctx, _require(ctx, m, "density", p, what), f"{p}.density", what)
        out[name] = Material(name=name, density=rho)
    return out


def _parse_interactions(ctx: _Ctx, doc: dict, materials: dict) -> tuple[Interaction, ...]:
    if "interactions" not in doc:
        return ()
    items = _array_of_tables(ctx, doc["interactions"], "interactions")
    out: list[Interaction] = []
    seen: dict[tuple[str, str], int] = {}
    for i, t in enumerate(items):
        p = f"interactions[{i}]"
        _check_keys(ctx, t, INTERACTION_KEYS, p)
        pk = f"{p}.pair"
        pair_expected = "an array of 2 material names"
        pair = _require(ctx, t, "pair", p, pair_expected)
        if not isinstance(pair, list) or len(pair) != 2 or not all(isinstance(x, str) for x in pair):
            raise ctx.err(pk, pair_expected, _describe(pair))
        for x in pair:
            if x not in materials:
                raise ctx.err(pk, _known("material", x, materials), f"'{x}'")
        key = _pair_key(pair[0], pair[1])
        if key in seen:
            j = seen[key]
            raise ctx.err(pk, f"a material pair not already given (interactions[{j}] has "
                              f"{_show(items[j]['pair'])})", _show(pair))
        seen[key] = i
        collide = t.get("collide", True)
        if not isinstance(collide, bool):
            raise ctx.err(f"{p}.collide", "true or false (whether the pair's bodies touch)", _describe(collide))
        if not collide:
            given = [k for k in LAW_KEYS if k in t]
            if given:
                raise ctx.err(f"{p}.{given[0]}", "no contact law for a pair that does not collide (collide = "
                              "false: its bodies pass through each other)", ", ".join(given))
            out.append(Interaction(pair=(pair[0], pair[1]), kn=0.0, en2=1.0, kt_kn=0.0, mu=0.0, collide=False))
            continue
        kn = _positive(ctx, _require(ctx, t, "kn", p, "a positive stiffness in N/m"),
                       f"{p}.kn", "a positive stiffness in N/m")
        en2_what = "a number in (0, 1] (unloading / loading stiffness)"
        en2 = _number(ctx, _require(ctx, t, "en2", p, en2_what), f"{p}.en2", en2_what)
        if not 0.0 < en2 <= 1.0:
            raise ctx.err(f"{p}.en2", en2_what, _show(t["en2"]))
        kt_kn = _non_negative(ctx, _require(ctx, t, "kt_kn", p, "a number >= 0 (kt / kn)"),
                              f"{p}.kt_kn", "a number >= 0 (kt / kn)")
        mu = _non_negative(ctx, _require(ctx, t, "mu", p, "a friction coefficient >= 0"),
                           f"{p}.mu", "a friction coefficient >= 0")
        out.append(Interaction(pair=(pair[0], pair[1]), kn=kn, en2=en2, kt_kn=kt_kn, mu=mu))
    return tuple(out)


def _check_terrain_collide(ctx: _Ctx, interactions, bodies, supports, fills) -> None:
    """A block material touches a terrain surface whole or not at all: collide must be the
    same for its pairs with every material of the surface (the narrow phase does not tell
    one triangle's material from another's before it has found the contact)."""
    index = {_pair_key(*it.pair): (k, it) for k, it in enumerate(interactions)}
    free = []
    for _, material, _who in _material_witnesses(bodies, fills):
        if material not in free:
            free.append(material)
    for sup in supports:
        if not getattr(sup, "is_terrain", False):
            continue
        mats = sup.all_materials()
        for m in free:
            entries = [index[_pair_key(m, sm)] for sm in mats if _pair_key(m, sm) in index]
            flags = {it.collide for _, it in entries}
            if len(flags) > 1:
                k, it = next((k, it) for k, it in entries if not it.collide)
                yes = next(it for _, it in entries if it.collide)
                raise ctx.err(f"interactions[{k}].collide",
                              f"the same for every material of the terrain supports[{sup.index}] '{sup.name}' "
                              f"({_show(list(yes.pair))} collides): a block touches a terrain surface whole "
                              "or not at all", "false")


def _known(what: str, name: str, table: dict) -> str:
    names = list(table)
    close = difflib.get_close_matches(name, names, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    listed = ", ".join(f"'{n}'" for n in names) if names else "none defined"
    return f"the name of a defined {what}: {listed}{hint}"


def _type_of(ctx: _Ctx, t: dict, p: str, types: tuple[str, ...],
             keys_by_type: dict[str, tuple[str, ...]]) -> str:
    if "type" not in t:  # a misspelt "type" is reported as such, not as missing
        union: list[str] = []
        for ks in keys_by_type.values():
            union += [k for k in ks if k not in union]
        _check_keys(ctx, t, tuple(union), p)
    return _type_of_key(ctx, t, p, "type", types)


def _box_size(ctx: _Ctx, t: dict, p: str) -> tuple[tuple[float, float, float], float]:
    what = "an array of 3 positive numbers (outer size in m, rounding included)"
    size = _vector(ctx, _require(ctx, t, "size", p, what), f"{p}.size", 3, what)
    if not all(s > 0 for s in size):
        raise ctx.err(f"{p}.size", what, _show(t["size"]))
    r = _positive(ctx, _require(ctx, t, "radius", p, "a positive radius in m"),
                  f"{p}.radius", "a positive radius in m")
    half = 0.5 * min(size)
    if r >= half:
        raise ctx.err(f"{p}.radius", f"less than half of the smallest size ({half!r} m)",
                      _show(t["radius"]))
    return size, r  # type: ignore[return-value]


def _parse_shapes(ctx: _Ctx, doc: dict, load_files: bool = True) -> dict[str, ShapeSpec]:
    # optional: a scene of jointed fills only needs none (a body or fill naming a shape that
    # is not defined is refused there, with the names defined)
    t = _table(ctx, doc.get("shapes", {}), "shapes", "a table of [shapes.<name>] tables")
    out = {}
    for name, s in t.items():
        p = _join("shapes", name)
        s = _table(ctx, s, p)
        typ = _type_of(ctx, s, p, SHAPE_TYPES, SHAPE_KEYS)
        _check_keys(ctx, s, SHAPE_KEYS[typ], p)
        if typ == "box":
            size, r = _box_size(ctx, s, p)
            if "bevel_deg" in s or "bevel_faces" in s:
                out[name] = _parse_bevel(ctx, name, s, p, size, r)
            else:
                out[name] = ShapeSpec(name=name, type=typ, radius=r, size=size)
        elif typ == "sphere":
            r = _positive(ctx, _require(ctx, s, "radius", p, "a positive radius in m"),
                          f"{p}.radius", "a positive radius in m")
            out[name] = ShapeSpec(name=name, type=typ, radius=r)
        elif typ == "polyhedron":
            out[name] = _parse_polyhedron(ctx, name, s, p)
        elif typ in ("mesh", "points") and isinstance(s.get("file"), str) and _is_glob(s["file"]):
            members = _glob_members(ctx, name, typ, s, p, load_files)
            if not members:                 # a stored scenario read where its files are not
                out[name] = ShapeSpec(name=name, type="polyhedron", radius=0.0, source=typ,
                                      file=s["file"], path=_resolve(ctx, s["file"]), loaded=False)
                continue
            ctx.shape_groups[name] = tuple(members)
            for member, file in members.items():
                out[member] = _parse_block(ctx, member, typ, dict(s, file=file), p, load_files)
        else:
            out[name] = _parse_block(ctx, name, typ, s, p, load_files)
    return out


def _is_glob(file: str) -> bool:
    return any(ch in file for ch in "*?[")


def _glob_members(ctx: _Ctx, name: str, typ: str, s: dict, p: str, load_files: bool = True) -> dict[str, str]:
    """{member shape name "<name>/<stem>": file as written} of a shape whose file is a glob
    (a folder of scans), sorted by file name; refused when it matches no file."""
    import glob

    pattern = s["file"]
    base = _base_dir(ctx.source)
    found = sorted(glob.glob(os.path.join(base, os.path.expanduser(pattern))))
    found = [f for f in found if os.path.isfile(f)]
    if not found and not load_files:
        return {}
    if not found:
        raise ctx.err(f"{p}.file", "a file, or a pattern matching at least one file, relative to the "
                      "scenario file", f"'{pattern}' matches no file in {base}")
    out: dict[str, str] = {}
    for f in found:
        stem = os.path.splitext(os.path.basename(f))[0]
        member = f"{name}/{stem}"
        if member in out:
            raise ctx.err(f"{p}.file", "files of distinct names (their stems name the shapes)",
                          f"two files named '{stem}'")
        out[member] = os.path.relpath(f, base)
    return out


def _parse_block(ctx: _Ctx, name: str, typ: str, s: dict, p: str, load_files: bool) -> ShapeSpec:
    """A block read from a file or generated (dembox.blocks): a polyhedron (or a sphere) with
    its core vertices; a file shape of a scenario read with load_files=False is not loaded."""
    kw: dict[str, Any] = {}
    file = path = None
    if typ in FILE_SHAPE_TYPES:
        what = {"mesh": "a mesh file (.obj, .stl, .ply)", "points": "a point file (.csv, .xyz, .txt, .ply)",
                "rockable": "a Rockable shape library (.shp)"}[typ] + ", relative to the scenario file"
        file = _string(ctx, _require(ctx, s, "file", p, what), f"{p}.file", what)
        path = _resolve(ctx, file)
        if "scale" in s:
            kw["scale"] = _positive(ctx, s["scale"], f"{p}.scale", "a positive number (file units -> m)")
    if typ in ("mesh", "points", "random_rock"):
        kw["radius"] = _positive(ctx, _require(ctx, s, "radius", p, "a positive radius in m"),
                                 f"{p}.radius", "a positive radius in m")
    if typ in ("mesh", "points") and "max_vertices" in s:
        kw["max_vertices"] = _int_at_least(ctx, s["max_vertices"], f"{p}.max_vertices", 4,
                                           "an integer >= 4 (core vertices kept)")
    if typ == "rockable":
        kw["name"] = _string(ctx, _require(ctx, s, "name", p, "the name of a shape of the library"),
                             f"{p}.name", "the name of a shape of the library")
    if typ == "random_rock":
        what = "an array of 3 positive numbers (outer extents in m, rounding included)"
        size = _vector(ctx, _require(ctx, s, "size", p, what), f"{p}.size", 3, what)
        if not all(x > 0 for x in size):
            raise ctx.err(f"{p}.size", what, _show(s["size"]))
        kw["size"] = size
        kw["vertices"] = _int_at_least(ctx, _require(ctx, s, "vertices", p, "an integer >= 4"),
                                       f"{p}.vertices", 4, "an integer >= 4 (points on the ellipsoid)")
        kw["seed"] = _int_at_least(ctx, s.get("seed", 0), f"{p}.seed", 0, "an integer >= 0")
        if kw["radius"] >= 0.5 * min(size):
            raise ctx.err(f"{p}.radius", f"less than half of the smallest size ({0.5 * min(size)!r} m)",
                          _show(s["radius"]))
    if typ in FILE_SHAPE_TYPES and not load_files:
        return ShapeSpec(name=name, type="polyhedron", radius=float(kw.get("radius", 0.0)), source=typ,
                         file=file, path=path, loaded=False)
    from dembox import blocks

    try:
        if typ == "mesh":
            b = blocks.mesh_block(path, **kw)
        elif typ == "points":
            b = blocks.points_block(path, **kw)
        elif typ == "rockable":
            b = blocks.rockable_block(path, **kw)
        else:
            b = blocks.random_rock(**kw)
    except blocks.BlockError as e:
        raise ctx.err(f"{p}.{e.key}", e.expected, e.found) from None
    verts = tuple(tuple(float(x) for x in v) for v in b.vertices)
    warnings = tuple(b.warnings)
    if len(verts) > LARGE_CORE and typ in ("mesh", "points") and "max_vertices" not in kw:
        warnings += (f"its core has {len(verts)} vertices: the contact cost grows faster than the vertex "
                     f"count (a 100-vertex rock costs about 13 bricks per body-step, BENCHMARKS.md "
                     f"\"Vertex count\"); set max_vertices (docs/shapes.md, \"Simplification\")",)
    common = dict(name=name, radius=float(b.radius), source=typ, file=file, path=path, sha256=b.sha256,
                  notes=tuple(b.notes), warnings=warnings)
    if len(verts) == 1:                       # a one-vertex Rockable shape: a sphere
        return ShapeSpec(type="sphere", **common)
    faces = None if b.faces is None else tuple(tuple(int(i) for i in f) for f in b.faces)
    _check_polyhedron_geometry(ctx, name, verts, faces, float(b.radius), p)
    return ShapeSpec(type="polyhedron", vertices=verts, faces=faces, **common)  # type: ignore[arg-type]


def _parse_bevel(ctx: _Ctx, name: str, s: dict, p: str, size, r: float) -> ShapeSpec:
    """A box with bevel_deg (and bevel_faces): a convex polyhedron of the same outer size."""
    from .geometry import BOX_FACES, bevel_is_valid, bevelled_box_core

    what = f"an angle in degrees in (0, {MAX_BEVEL_DEG:g}]"
    deg = _number(ctx, _require(ctx, s, "bevel_deg", p, what + " (bevel_faces needs it)"),
                  f"{p}.bevel_deg", what)
    if not 0.0 < deg <= MAX_BEVEL_DEG:
        raise ctx.err(f"{p}.bevel_deg", what, _show(s["bevel_deg"]))
    nf = s.get("bevel_faces", 3)
    if not isinstance(nf, int) or isinstance(nf, bool) or not 1 <= nf <= 3:
        raise ctx.err(f"{p}.bevel_faces", "an integer 1, 2 or 3 (number of tilted faces)",
                      _describe(nf))
    core = bevelled_box_core(size, r, deg, nf)
    if not bevel_is_valid(core):
        raise ctx.err(f"{p}.bevel_deg", "a bevel small enough to keep every face of the core "
                      f"(size {_show(list(size))}, radius {r!r})", _show(s["bevel_deg"]))
    verts = tuple(tuple(float(x) for x in v) for v in core)
    faces = BOX_FACES
    _check_polyhedron_geometry(ctx, name, verts, faces, r, p)
    return ShapeSpec(name=name, type="polyhedron", radius=r, size=size, vertices=verts,  # type: ignore[arg-type]
                     faces=faces, bevel_deg=deg, bevel_faces=nf)


def _parse_polyhedron(ctx: _Ctx, name: str, s: dict, p: str) -> ShapeSpec:
    vexp = "an array of at least 4 vertices, each an array of 3 finite numbers (m)"
    raw = _require(ctx, s, "vertices", p, vexp)
    if not isinstance(raw, list) or len(raw) < 4:
        raise ctx.err(f"{p}.vertices", vexp, _describe(raw))
    verts = tuple(_vector(ctx, v, f"{p}.vertices[{i}]") for i, v in enumerate(raw))
    faces = None
    if "faces" in s:
        fexp = (f"an array of faces, each an array of at least 3 distinct vertex indices "
                f"in 0..{len(verts) - 1}")
        fr = s["faces"]
        if not isinstance(fr, list) or len(fr) < 4:
            raise ctx.err(f"{p}.faces", "an array of at least 4 faces", _describe(fr))
        fl = []
        for i, f in enumerate(fr):
            fk = f"{p}.faces[{i}]"
            if not isinstance(f, list) or len(f) < 3:
                raise ctx.err(fk, fexp, _describe(f))
            for idx in f:
                if not isinstance(idx, int) or isinstance(idx, bool):
                    raise ctx.err(fk, fexp, f"{_show(f)} (item {_show(idx)} is not an integer)")
                if not 0 <= idx < len(verts):
                    raise ctx.err(fk, fexp, f"{_show(f)} (index {idx} out of range)")
            if len(set(f)) != len(f):
                raise ctx.err(fk, fexp, f"{_show(f)} (repeated index)")
            fl.append(tuple(f))
        faces = tuple(fl)
    r = _positive(ctx, _require(ctx, s, "radius", p, "a positive radius in m"),
                  f"{p}.radius", "a positive radius in m")
    _check_polyhedron_geometry(ctx, name, verts, faces, r, p)
    return ShapeSpec(name=name, type="polyhedron", radius=r, vertices=verts, faces=faces)


def _check_polyhedron_geometry(ctx, name, verts, faces, r, p) -> None:
    try:
        from dembox import shapes as _shapes  # lazy: written concurrently by another helper
    except ImportError:
        return
    import numpy as np

    try:
        _shapes.polyhedron_shape(
            name,
            np.asarray(verts, dtype=np.float64),
            None if faces is None else [list(f) for f in faces],
            r,
        )
    except _shapes.ShapeError as e:
        where = getattr(e, "where", "") or ""
        key = f"{p}.{where}" if where else p
        msg = getattr(e, "message", None) or (e.args[0] if e.args else str(e))
        raise ctx.err(key, "a convex, closed polyhedron with planar, non-degenerate faces",
                      str(msg)) from None


def _parse_bodies(ctx: _Ctx, doc: dict, shapes: dict, materials: dict) -> tuple[BodySpec, ...]:
    has_fills = bool(doc.get("fills"))
    if has_fills and "bodies" not in doc:
        return ()
    raw = _require(ctx, doc, "bodies", "", "at least one [[bodies]] entry (or a [[fills]] entry)")
    items = _array_of_tables(ctx, raw, "bodies")
    if not items and not has_fills:
        raise ctx.err("bodies", "at least one [[bodies]] entry (a free body) or a [[fills]] entry",
                      "none")
    out = []
    names: dict[str, int] = {}
    for i, t in enumerate(items):
        p = f"bodies[{i}]"
        _check_keys(ctx, t, BODY_KEYS, p)
        if "name" in t:
            name = _string(ctx, t["name"], f"{p}.name")
            if name in names:
                raise ctx.err(f"{p}.name", f"a body name not already used (bodies[{names[name]}])",
                              f"'{name}'")
            names[name] = i
        else:
            name = f"body{i}"
        shape = _string(ctx, _require(ctx, t, "shape", p, "a shape name"), f"{p}.shape",
                        "a shape name")
        if shape in ctx.shape_groups:
            members = ctx.shape_groups[shape]
            raise ctx.err(f"{p}.shape", f"one shape (a body takes one; '{shape}' is a group of "
                          f"{len(members)} files: '{members[0]}', ...; a fill takes a group)", f"'{shape}'")
        if shape not in shapes:
            raise ctx.err(f"{p}.shape", _known("shape", shape, shapes), f"'{shape}'")
        material = _string(ctx, _require(ctx, t, "material", p, "a material name"),
                           f"{p}.material", "a material name")
        if material not in materials:
            raise ctx.err(f"{p}.material", _known("material", material, materials), f"'{material}'")
        vexp = "an array of 3 finite numbers"
        position = _vector(ctx, _require(ctx, t, "position", p, vexp + " (m)"), f"{p}.position")
        q = _orientation(ctx, t, p)
        vel = _vector(ctx, t["velocity"], f"{p}.velocity") if "velocity" in t else (0.0, 0.0, 0.0)
        om = (_vector(ctx, t["angular_velocity"], f"{p}.angular_velocity")
              if "angular_velocity" in t else (0.0, 0.0, 0.0))
        out.append(BodySpec(index=i, name=name, shape=shape, material=material,
                            position=position, orientation=q, velocity=vel,  # type: ignore[arg-type]
                            angular_velocity=om))  # type: ignore[arg-type]
    # generated names must not collide with given ones
    for b in out:
        if b.name in names and names[b.name] != b.index:
            j = names[b.name]
            raise ctx.err(f"bodies[{j}].name",
                          f"a name other than '{b.name}' (the default name of bodies[{b.index}])",
                          f"'{b.name}'")
    return tuple(out)


def _parse_supports(ctx: _Ctx, doc: dict, materials: dict, bodies: tuple[BodySpec, ...] = (),
                    load_files: bool = True
                    ) -> tuple[tuple[SupportSpec, ...], dict[str, ContainerSpec]]:
    from .geometry import container_wall

    containers: dict[str, ContainerSpec] = {}
    if "supports" not in doc:
        return (), containers
    body_names = {b.name: b.index for b in bodies}
    items = _array_of_tables(ctx, doc["supports"], "supports")
    out = []
    names: dict[str, int] = {}
    for i, t in enumerate(items):
        p = f"supports[{i}]"
        typ = _type_of(ctx, t, p, SUPPORT_TYPES, SUPPORT_KEYS)
        _check_keys(ctx, t, SUPPORT_KEYS[typ], p)
        name = _string(ctx, _require(ctx, t, "name", p, "a unique non-empty name"), f"{p}.name",
                       "a unique non-empty name")
        if name in names:
            raise ctx.err(f"{p}.name", f"a unique name (supports[{names[name]}] is already '{name}')",
                          f"'{name}'")
        if name in body_names:
            raise ctx.err(f"{p}.name",
                          f"a name not used by a body (bodies[{body_names[name]}] is '{name}')",
                          f"'{name}'")
        names[name] = i
        material = _string(ctx, _require(ctx, t, "material", p, "a material name"),
                           f"{p}.material", "a material name")
        if material not in materials:
            raise ctx.err(f"{p}.material", _known("material", material, materials), f"'{material}'")
        if typ in TERRAIN_TYPES:
            out.append(_parse_terrain(ctx, t, p, i, name, typ, material, materials, load_files))
        elif typ == "rectangle":
            vexp = "an array of 3 finite numbers (m)"
            origin = _vector(ctx, _require(ctx, t, "origin", p, vexp), f"{p}.origin")
            u = _vector(ctx, _require(ctx, t, "u", p, vexp), f"{p}.u")
            v = _vector(ctx, _require(ctx, t, "v", p, vexp), f"{p}.v")
            nu = math.sqrt(sum(c * c for c in u))
            nv = math.sqrt(sum(c * c for c in v))
            if nu == 0.0:
                raise ctx.err(f"{p}.u", "a non-zero edge vector", _show(t["u"]))
            if nv == 0.0:
                raise ctx.err(f"{p}.v", "a non-zero edge vector", _show(t["v"]))
            cx = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
            if math.sqrt(sum(c * c for c in cx)) <= 1e-9 * nu * nv:
                raise ctx.err(f"{p}.v", "an edge vector not parallel to u", _show(t["v"]))
            r = _positive(ctx, _require(ctx, t, "radius", p, "a positive radius in m"),
                          f"{p}.radius", "a positive radius in m")
            out.append(SupportSpec(index=i, name=name, type=typ, material=material, radius=r,
                                   origin=origin, u=u, v=v))  # type: ignore[arg-type]
        elif "walls" in t or "wall_thickness" in t:
            c = _parse_container(ctx, t, p, i, name, material)
            containers[name] = c
            for w in c.walls:
                wname = c.wall_support(w)
                if wname in names or wname in body_names:
                    raise ctx.err(f"{p}.walls", f"walls whose support names are free ('{wname}' "
                                  "is already used)", _show(t["walls"]))
                names[wname] = i
                position, dims = container_wall(c.position, c.orientation, c.size,
                                                c.wall_thickness, w)
                out.append(SupportSpec(index=i, name=wname, type="box", material=material,
                                       radius=c.radius, size=dims, position=position,  # type: ignore[arg-type]
                                       orientation=c.orientation, container=name, wall=w))
        else:
            size, r = _box_size(ctx, t, p)
            position = _vector(ctx, _require(ctx, t, "position", p,
                                             "an array of 3 finite numbers (m)"), f"{p}.position")
            q = _orientation(ctx, t, p)
            out.append(SupportSpec(index=i, name=name, type=typ, material=material, radius=r,
                                   size=size, position=position, orientation=q))  # type: ignore[arg-type]
    return tuple(out), containers


def _base_dir(source: str) -> str:
    """The directory terrain files are relative to: the scenario file's, or the current
    directory for a scenario that is not a file ("<string>", "<test>" ...)."""
    if source.startswith("<") and source.endswith(">"):
        return os.getcwd()
    return os.path.dirname(os.path.abspath(source))


def _resolve(ctx: _Ctx, name: str) -> str:
    return os.path.abspath(os.path.join(_base_dir(ctx.source), os.path.expanduser(name)))


def _parse_terrain(ctx: _Ctx, t: dict, p: str, i: int, name: str, typ: str, material: str,
                   materials: dict, load_files: bool) -> SupportSpec:
    """A [[supports]] entry of type "mesh" or "grid"; its file is read unless load_files is
    False (then surface is None)."""
    from dembox.terrain import supported_suffixes

    suffixes = supported_suffixes(typ)
    fexp = ("a mesh file (" if typ == "mesh" else "a raster file (") + ", ".join(suffixes) + \
        "), relative to the scenario file"
    file = _string(ctx, _require(ctx, t, "file", p, fexp), f"{p}.file", fexp)
    path = _resolve(ctx, file)
    r = _positive(ctx, _require(ctx, t, "radius", p, "a positive radius in m"), f"{p}.radius",
                  "a positive radius in m (the sweeping radius of every triangle)")
    mapping: list[tuple[str, str]] = []
    if "materials" in t:
        what = ("a table of group names = material names (OBJ g / o / usemtl names)" if typ == "mesh"
                else 'a table of integer codes = material names ("1" = "scree")')
        tab = _table(ctx, t["materials"], f"{p}.materials", what)
        codes: dict[int, str] = {}
        for k, m in tab.items():
            mk = _join(f"{p}.materials", k)
            m = _string(ctx, m, mk, "a material name")
            if m not in materials:
                raise ctx.err(mk, _known("material", m, materials), f"'{m}'")
            if typ == "grid":
                try:
                    code = int(k.strip())
                except ValueError:
                    raise ctx.err(mk, 'an integer material code as the key ("1" = "scree")',
                                  f"'{k}'") from None
                if code in codes:
                    raise ctx.err(mk, f"each code once ('{codes[code]}' is code {code} too)", f"'{k}'")
                codes[code] = k
            mapping.append((k, m))
    kw: dict[str, Any] = {}
    if typ == "mesh":
        scale = 1.0
        if "scale" in t:
            scale = _positive(ctx, t["scale"], f"{p}.scale", "a positive number (file units -> m)")
        position = (0.0, 0.0, 0.0)
        if "position" in t:
            position = _vector(ctx, t["position"], f"{p}.position", 3, "an array of 3 finite numbers (m)")
        q = _orientation(ctx, t, p)
        spec = SupportSpec(index=i, name=name, type=typ, material=material, radius=r, file=file, path=path,
                           scale=scale, position=position, orientation=q,  # type: ignore[arg-type]
                           materials=tuple(mapping))
        kw = dict(scale=scale, orientation=q, position=position)
    else:
        origin = (0.0, 0.0, 0.0)
        if "origin" in t:
            origin = _vector(ctx, t["origin"], f"{p}.origin", 3,
                             "an array of 3 finite numbers: the map point [easting, elevation, northing] "
                             "(m) at the world origin")
        mfile = mpath = None
        if "material_file" in t:
            mexp = "a raster of integer material codes (" + ", ".join(suffixes) + ") on the grid of file"
            mfile = _string(ctx, t["material_file"], f"{p}.material_file", mexp)
            mpath = _resolve(ctx, mfile)
        elif mapping:
            raise ctx.err(f"{p}.material_file", "a raster of material codes (material_file) for the "
                          "materials table", MISSING)
        spec = SupportSpec(index=i, name=name, type=typ, material=material, radius=r, file=file, path=path,
                           map_origin=origin, materials=tuple(mapping),  # type: ignore[arg-type]
                           material_file=mfile, material_path=mpath)
        kw = dict(origin=origin, material_file=mpath)
    if not load_files:
        return spec
    from dembox.terrain import TerrainError, load_terrain

    try:
        surface = load_terrain(typ, path, name=name, material=material, radius=r,
                               materials=dict(mapping), **kw)
    except TerrainError as e:
        raise ctx.err(f"{p}.{e.key}", e.expected, e.found) from None
    return dataclasses.replace(spec, surface=surface)


def _hashed_document(doc: dict, supports, terrain_sha256=None, shapes=None) -> dict:
    """The document the canonical hash is taken of: with the sha256 of each terrain support's
    file(s) (its surface's, or terrain_sha256[name] when the files were not read) and of each
    file shape's file (terrain_sha256["shapes.<name>"] when the files were not read)."""
    terrain = [s for s in supports if s.type in TERRAIN_TYPES]
    given = dict(terrain_sha256 or {})
    filed = [sp for sp in (shapes or {}).values() if sp.source in FILE_SHAPE_TYPES]
    if filed:
        doc = dict(doc)
        table = {k: dict(v) if isinstance(v, dict) else v for k, v in doc["shapes"].items()}
        for sp in filed:
            digest = sp.sha256 if sp.loaded else given.get(f"shapes.{sp.name}")
            if digest is None:
                continue
            if sp.name in table:
                table[sp.name][SHAPE_DIGEST_KEY] = str(digest)
            else:                             # a member of a group (a glob): one digest per file
                group, _, member = sp.name.partition("/")
                table[group].setdefault(SHAPE_DIGEST_KEY, {})[member] = str(digest)
        doc["shapes"] = table
    if not terrain:
        return doc
    out = dict(doc)
    items = [dict(x) for x in doc["supports"]]
    for s in terrain:
        digest = s.surface.sha256 if s.surface is not None else given.get(s.name)
        if digest is not None:
            items[s.index][TERRAIN_DIGEST_KEY] = str(digest)
    out["supports"] = items
    return out


def _parse_container(ctx: _Ctx, t: dict, p: str, i: int, name: str, material: str) -> ContainerSpec:
    what = "an array of 3 positive numbers (inner size in m: length, across, depth)"
    size = _vector(ctx, _require(ctx, t, "size", p, what), f"{p}.size", 3, what)
    if not all(x > 0 for x in size):
        raise ctx.err(f"{p}.size", what, _show(t["size"]))
    wexp = ("an array of distinct wall names, at least one, from "
            + ", ".join(f'"{w}"' for w in WALL_NAMES))
    raw = _require(ctx, t, "walls", p, wexp)
    if not isinstance(raw, list) or not raw:
        raise ctx.err(f"{p}.walls", wexp, _describe(raw))
    walls = []
    for w in raw:
        if not isinstance(w, str) or w not in WALL_NAMES:
            close = difflib.get_close_matches(w, WALL_NAMES, n=1) if isinstance(w, str) else []
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ctx.err(f"{p}.walls", wexp + hint, f"{_show(raw)} ({_describe(w)} is not a wall)")
        if w in walls:
            raise ctx.err(f"{p}.walls", wexp, f"{_show(raw)} ('{w}' twice)")
        walls.append(w)
    texp = "a positive wall thickness in m (outer, rounding included)"
    thick = _positive(ctx, _require(ctx, t, "wall_thickness", p, texp), f"{p}.wall_thickness", texp)
    r = _positive(ctx, _require(ctx, t, "radius", p, "a positive radius in m"), f"{p}.radius",
                  "a positive radius in m")
    if r >= 0.5 * thick:
        raise ctx.err(f"{p}.radius", f"less than half of the wall thickness ({0.5 * thick!r} m)",
                      _show(t["radius"]))
    position = _vector(ctx, _require(ctx, t, "position", p,
                                     "an array of 3 finite numbers (m, centre of the inner volume)"),
                       f"{p}.position")
    q = _orientation(ctx, t, p)
    return ContainerSpec(index=i, name=name, material=material, size=size,  # type: ignore[arg-type]
                         wall_thickness=thick, radius=r, position=position,  # type: ignore[arg-type]
                         orientation=q, walls=tuple(walls))


# --------------------------------------------------------------------------- fills
def _int_at_least(ctx: _Ctx, v: Any, key: str, low: int, what: str) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < low:
        raise ctx.err(key, what, _describe(v))
    return int(v)


def _parse_fills(ctx: _Ctx, doc: dict, sim: Simulation, shapes: dict, materials: dict,
                 containers: dict, supports, bodies, load_files: bool = True) -> tuple[FillSpec, ...]:
    """The [[fills]] tables, checked, each with its count resolved on its lattice (a fill
    that does not fit its container is refused here); the bodies are placed when the model
    is built (dembox.fills.place_fills)."""
    if "fills" not in doc:
        return ()
    from . import fill_lattice

    items = _array_of_tables(ctx, doc["fills"], "fills")
    taken = {b.name for b in bodies} | {s.name for s in supports}
    out: list[FillSpec] = []
    first = len(bodies)
    fill_names: dict[str, int] = {}
    for i, t in enumerate(items):
        p = f"fills[{i}]"
        typ = _type_of(ctx, t, p, FILL_TYPES, FILL_KEYS)
        _check_keys(ctx, t, FILL_KEYS[typ], p)
        name = f"fill{i}"
        if "name" in t:
            name = _string(ctx, t["name"], f"{p}.name", "a unique non-empty name")
        if name in fill_names:
            raise ctx.err(f"{p}.name", f"a unique fill name (fills[{fill_names[name]}] is '{name}')",
                          f"'{name}'")
        fill_names[name] = i
        if typ == "jointed":
            spec = _parse_jointed(ctx, t, p, i, name, sim, materials, containers, first, load_files)
            _claim_names(ctx, p, name, spec.count, taken)
            out.append(spec)
            first += spec.count
            continue
        cname = _container_name(ctx, _require(ctx, t, "container", p, "the name of a container"),
                                f"{p}.container", containers)
        container = containers[cname]
        names, fractions, fractions_by = _fill_shapes(ctx, t, p, shapes)
        shape = names[0]
        sizes = _parse_sizes(ctx, t["sizes"], f"{p}.sizes") if "sizes" in t else None
        material = _string(ctx, _require(ctx, t, "material", p, "a material name"),
                           f"{p}.material", "a material name")
        if material not in materials:
            raise ctx.err(f"{p}.material", _known("material", material, materials), f"'{material}'")
        count = None
        if "count" in t:
            count = _int_at_least(ctx, t["count"], f"{p}.count", 1, "an integer >= 1")
        vol = (_positive(ctx, t["bulk_volume"], f"{p}.bulk_volume", "a positive volume in m3")
               if "bulk_volume" in t else None)
        rho = (_positive(ctx, t["bulk_density"], f"{p}.bulk_density", "a positive density in kg/m3")
               if "bulk_density" in t else None)
        combos = ('count, or bulk_volume with bulk_density' if typ == "random"
                  else 'count, or bulk_volume (optionally with bulk_density)')
        if count is not None and (vol is not None or rho is not None):
            k = "bulk_volume" if vol is not None else "bulk_density"
            raise ctx.err(f"{p}.{k}", f"{combos}; not count as well", _show(t[k]))
        if count is None:
            if vol is None:
                raise ctx.err(f"{p}.count" if rho is None else f"{p}.bulk_volume",
                              combos, MISSING)
            if rho is None and typ == "random":
                raise ctx.err(f"{p}.bulk_density", combos + " (a random fill's density is only "
                              "known once it has settled)", MISSING)
        bottom = "base"
        if "bottom" in t:
            bottom = t["bottom"]
            if not isinstance(bottom, str) or bottom not in WALL_NAMES:
                raise ctx.err(f"{p}.bottom", "one of " + ", ".join(f'"{w}"' for w in WALL_NAMES),
                              _describe(bottom))
        if bottom not in container.walls:
            raise ctx.err(f"{p}.bottom", f"a wall of container '{cname}' ("
                          + ", ".join(f'"{w}"' for w in container.walls) + ")", f'"{bottom}"')
        seed = sim.seed
        if "seed" in t:
            seed = _int_at_least(ctx, t["seed"], f"{p}.seed", 0, "an integer >= 0")
        gap = (_non_negative(ctx, t["gap"], f"{p}.gap", "a clearance >= 0 in m") if "gap" in t
               else min((fill_lattice.default_gap(shapes[n_]) for n_ in names if shapes[n_].loaded),
                        default=0.0))
        spacing = None
        if "spacing" in t:
            spacing = _positive(ctx, t["spacing"], f"{p}.spacing", "a positive lattice pitch in m")
        axes = ("x", "y", "z")
        if "axes" in t:
            aexp = 'an array of the 3 distinct axis names "x", "y", "z" (container axis of body x, y, z)'
            ax = t["axes"]
            if (not isinstance(ax, list) or len(ax) != 3 or not all(isinstance(a, str) for a in ax)
                    or sorted(ax) != ["x", "y", "z"]):
                raise ctx.err(f"{p}.axes", aexp, _describe(ax))
            axes = tuple(ax)
        flips = False
        if "flips" in t:
            flips = t["flips"]
            if not isinstance(flips, bool):
                raise ctx.err(f"{p}.flips", "true or false", _describe(flips))
        jitter = 0.0
        if "jitter" in t:
            jitter = _non_negative(ctx, t["jitter"], f"{p}.jitter", "a shift >= 0 in m")
        mixed = len(names) > 1 or sizes is not None
        if mixed and typ == "ordered" and count is None and rho is None:
            raise ctx.err(f"{p}.bulk_density", "count, or bulk_volume with bulk_density, for an ordered "
                          "fill of several shapes or sizes (its layers depend on the bodies drawn)", MISSING)
        spec = FillSpec(index=i, name=name, type=typ, container=cname, shape=shape, material=material,
                        count=count or 0, bulk_volume=vol, bulk_density=rho, bottom=bottom, seed=seed,
                        gap=gap, spacing=spacing, axes=axes, flips=flips, jitter=jitter,  # type: ignore[arg-type]
                        shapes=names, fractions=fractions, fractions_by=fractions_by, sizes=sizes)
        if all(shapes[n_].loaded for n_ in names):
            try:
                members = fill_lattice.fill_members(spec, container, [shapes[n_] for n_ in names],
                                                    materials[material].density)
            except fill_lattice.FillError as e:
                raise ctx.err(f"{p}.{e.key}", e.expected, e.found) from None
            n = len(members.kind)
        else:                     # a stored scenario read without its shape files: as given
            members, n = None, count or 0
        spec = dataclasses.replace(spec, count=n, first_body=first, members=members)
        _claim_names(ctx, p, name, n, taken)
        out.append(spec)
        first += n
    return tuple(out)


def _container_name(ctx: _Ctx, v: Any, key: str, containers: dict) -> str:
    """The name of a defined container (a [[supports]] box with walls), or the error listing them."""
    cname = _string(ctx, v, key, "the name of a container")
    if cname not in containers:
        listed = ", ".join(f"'{c}'" for c in containers) or "none defined"
        close = difflib.get_close_matches(cname, list(containers), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ctx.err(key, f"the name of a container (a [[supports]] box with walls): {listed}{hint}",
                      f"'{cname}'")
    return cname


def _claim_names(ctx: _Ctx, p: str, name: str, n: int, taken: set) -> None:
    body_names = [f"{name}[{k}]" for k in range(n)]          # as dembox.fills names them
    for b in body_names:
        if b in taken:
            raise ctx.err(f"{p}.name", f"a fill name whose body names are free ('{b}' is "
                          "already used)", f"'{name}'")
    taken.update(body_names)


def _fill_shapes(ctx: _Ctx, t: dict, p: str, shapes: dict):
    """(shape names, fractions, fractions_by) of a random or ordered fill: one shape, or a
    mixture (shape = [...], with fractions by count or by volume)."""
    raw = _require(ctx, t, "shape", p, "a shape name, or an array of shape names (a mixture)")
    groups = ctx.shape_groups
    known = {**shapes, **groups}
    listed = raw if isinstance(raw, list) else [raw]
    if isinstance(raw, list) and not raw:
        raise ctx.err(f"{p}.shape", "a shape name, or a non-empty array of shape names", "[]")
    given = []
    for k, x in enumerate(listed):
        key = f"{p}.shape[{k}]" if isinstance(raw, list) else f"{p}.shape"
        nm = _string(ctx, x, key, "a shape name")
        if nm not in known:
            raise ctx.err(key, _known("shape", nm, known), f"'{nm}'")
        if nm in given:
            raise ctx.err(key, "each shape once", f"'{nm}' twice")
        given.append(nm)
    vals = [1.0] * len(given)
    if "fractions" in t:
        what = f"an array of {len(given)} numbers >= 0 (one per shape of the fill) with a positive sum"
        fr = t["fractions"]
        if not isinstance(fr, list) or len(fr) != len(given) or not all(_is_number(x) for x in fr):
            raise ctx.err(f"{p}.fractions", what, _describe(fr))
        vals = [float(x) for x in fr]
        if any(not math.isfinite(x) or x < 0 for x in vals) or not sum(vals) > 0:
            raise ctx.err(f"{p}.fractions", what, _show(fr))
    # a group (a folder of scans) shares its fraction equally among its members
    names: list[str] = []
    shares: list[float] = []
    for nm, v in zip(given, vals):
        members = groups.get(nm) or (nm,)
        for m in members:
            if m in names:
                raise ctx.err(f"{p}.shape", "each shape once", f"'{m}' twice (through the group '{nm}')")
            names.append(m)
            shares.append(v / len(members))
    fractions: tuple[float, ...] = ()
    if len(names) > 1:
        total = sum(shares)
        fractions = tuple(x / total for x in shares)
    by = "count"
    if "fractions_by" in t:
        by = t["fractions_by"]
        if by not in ("count", "volume"):
            raise ctx.err(f"{p}.fractions_by", '"count" or "volume"', _describe(by))
    return tuple(names), fractions, by


def _parse_sizes(ctx: _Ctx, raw: Any, p: str):
    """The size law of a fill (dembox.scenario.sizes.SizeLaw)."""
    from .sizes import LAWS, SizeLaw

    t = _table(ctx, raw, p, 'a table: law = "lognormal" (median, sigma), "uniform" (min, max) or '
               '"table" (diameters, passing)')
    law = _type_of_key(ctx, t, p, "law", LAWS)
    _check_keys(ctx, t, SIZE_KEYS[law], p)
    pos = "a positive equivalent diameter in m"
    lo = _positive(ctx, t["min"], f"{p}.min", pos) if "min" in t else None
    hi = _positive(ctx, t["max"], f"{p}.max", pos) if "max" in t else None
    if lo is not None and hi is not None and not hi > lo:
        raise ctx.err(f"{p}.max", f"more than min ({lo!r} m)", _show(t["max"]))
    if law == "lognormal":
        med = _positive(ctx, _require(ctx, t, "median", p, pos), f"{p}.median", pos)
        sig = _positive(ctx, _require(ctx, t, "sigma", p, "a positive standard deviation of ln d"),
                        f"{p}.sigma", "a positive standard deviation of ln d (no unit)")
        if (lo is not None and lo >= med * math.exp(6 * sig)) or (hi is not None and hi <= med * math.exp(-6 * sig)):
            raise ctx.err(f"{p}.min" if lo is not None and lo >= med else f"{p}.max",
                          "truncation bounds that keep part of the law (within 6 sigma of the median)",
                          _show(t.get("min", t.get("max"))))
        return SizeLaw("lognormal", median=med, sigma=sig, min=lo, max=hi)
    if law == "uniform":
        if lo is None or hi is None:
            raise ctx.err(f"{p}.{'min' if lo is None else 'max'}", pos, MISSING)
        return SizeLaw("uniform", min=lo, max=hi)
    dexp = "an array of at least 2 increasing positive diameters in m"
    d = _require(ctx, t, "diameters", p, dexp)
    if (not isinstance(d, list) or len(d) < 2 or not all(_is_number(x) and x > 0 for x in d)
            or any(not b > a for a, b in zip(d, d[1:]))):
        raise ctx.err(f"{p}.diameters", dexp, _show(d))
    pexp = (f"an array of {len(d)} fractions passing, non-decreasing from 0 (at the first diameter) "
            "to 1 (at the last)")
    P = _require(ctx, t, "passing", p, pexp)
    if (not isinstance(P, list) or len(P) != len(d) or not all(_is_number(x) for x in P)
            or P[0] != 0 or P[-1] != 1 or any(b < a for a, b in zip(P, P[1:]))):
        raise ctx.err(f"{p}.passing", pexp, _show(P))
    by = t.get("by", "mass")
    if by not in ("mass", "count"):
        raise ctx.err(f"{p}.by", '"mass" (a grading curve) or "count"', _describe(by))
    return SizeLaw("table", diameters=tuple(float(x) for x in d), passing=tuple(float(x) for x in P), by=by)


def _type_of_key(ctx: _Ctx, t: dict, p: str, key: str, types: tuple[str, ...]) -> str:
    expected = "one of " + ", ".join(f'"{x}"' for x in types)
    v = _require(ctx, t, key, p, expected)
    if not isinstance(v, str) or v not in types:
        close = difflib.get_close_matches(v, types, n=1) if isinstance(v, str) else []
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ctx.err(f"{p}.{key}", expected + hint, _describe(v))
    return v


def _parse_jointed(ctx: _Ctx, t: dict, p: str, i: int, name: str, sim: Simulation, materials: dict,
                   containers: dict, first: int, load_files: bool) -> FillSpec:
    """A fill of type "jointed": a container's inner volume (or a region box) cut by joint
    sets into blocks (dembox.blocks.jointed); the cells are cut here (they give the count)."""
    from dembox.blocks import jointed as jt

    material = _string(ctx, _require(ctx, t, "material", p, "a material name"), f"{p}.material",
                       "a material name")
    if material not in materials:
        raise ctx.err(f"{p}.material", _known("material", material, materials), f"'{material}'")
    if ("container" in t) == ("region" in t):
        raise ctx.err(f"{p}.container", "either container (the name of a container) or region (a box: "
                      "size, position, orientation), not both", "both" if "container" in t else MISSING)
    cname, region = "", None
    if "container" in t:
        cname = _container_name(ctx, t["container"], f"{p}.container", containers)
        c = containers[cname]
        centre, quat, size = c.position, c.orientation, c.size
    else:
        rt = _table(ctx, t["region"], f"{p}.region", "a table: size, position, orientation_deg")
        _check_keys(ctx, rt, REGION_KEYS, f"{p}.region")
        what = "an array of 3 positive numbers (m)"
        size = _vector(ctx, _require(ctx, rt, "size", f"{p}.region", what), f"{p}.region.size", 3, what)
        if not all(x > 0 for x in size):
            raise ctx.err(f"{p}.region.size", what, _show(rt["size"]))
        centre = _vector(ctx, _require(ctx, rt, "position", f"{p}.region", "an array of 3 numbers (m)"),
                         f"{p}.region.position", 3, "an array of 3 finite numbers (m): the region's centre")
        quat = _orientation(ctx, rt, f"{p}.region")
        region = (centre, quat, size)
    r = _positive(ctx, _require(ctx, t, "radius", p, "a positive radius in m"), f"{p}.radius",
                  "a positive radius in m (the sweeping radius of every block)")
    seed = _int_at_least(ctx, t.get("seed", sim.seed), f"{p}.seed", 0, "an integer >= 0")
    min_volume = (_positive(ctx, t["min_volume"], f"{p}.min_volume", "a positive volume in m3")
                  if "min_volume" in t else None)
    raw = _require(ctx, t, "joints", p, "an array of joint-set tables (dip, dip_direction, spacing)")
    items = _array_of_tables(ctx, raw, f"{p}.joints")
    if not items:
        raise ctx.err(f"{p}.joints", "at least one joint set", "none")
    sets = []
    for k, jt_ in enumerate(items):
        q = f"{p}.joints[{k}]"
        _check_keys(ctx, jt_, JOINT_KEYS, q)
        spacing = _positive(ctx, _require(ctx, jt_, "spacing", q, "a positive spacing in m"), f"{q}.spacing",
                            "a positive spacing in m")
        dip = ddir = normal = None
        if "normal" in jt_:
            if "dip" in jt_ or "dip_direction" in jt_:
                raise ctx.err(f"{q}.normal", "normal, or dip with dip_direction, not both", _show(jt_["normal"]))
            normal = _vector(ctx, jt_["normal"], f"{q}.normal", 3, "an array of 3 numbers (world frame)")
        else:
            dip = _number(ctx, _require(ctx, jt_, "dip", q, "a dip in degrees, 0 to 90"), f"{q}.dip",
                          "a dip in degrees, 0 to 90")
            ddir = _number(ctx, _require(ctx, jt_, "dip_direction", q,
                                         "a dip direction in degrees clockwise from north, 0 to 360"),
                           f"{q}.dip_direction", "a dip direction in degrees clockwise from north, 0 to 360")
        offset = _number(ctx, jt_.get("offset", 0.0), f"{q}.offset", "a distance in m")
        rnd = jt_.get("random_offset", False)
        if not isinstance(rnd, bool):
            raise ctx.err(f"{q}.random_offset", "true or false", _describe(rnd))
        scatter = _non_negative(ctx, jt_.get("scatter", 0.0), f"{q}.scatter", "a fraction in [0, 0.5)")
        sets.append(jt.JointSet(spacing=spacing, dip_deg=dip, dip_direction_deg=ddir, normal=normal,
                                offset=offset, random_offset=rnd, scatter=scatter))
    from dembox.shapes import quat_to_matrix
    import numpy as np

    rot = quat_to_matrix(np.asarray(quat, float))
    try:
        jt.validate_sets(sets, size, rot)
        mass = jt.cut_region(np.asarray(centre, float), rot, np.asarray(size, float), sets, seed,
                             radius=r, min_volume=min_volume)
    except jt.JointError as e:
        raise ctx.err(f"{p}.{e.key}", e.expected, e.found) from None
    if not mass.cells:
        raise ctx.err(f"{p}.joints", "joint sets that leave at least one block with a core "
                      f"(radius {r!r} m)", f"none of the {mass.dropped} cells")
    return FillSpec(index=i, name=name, type="jointed", container=cname, shape="", material=material,
                    count=len(mass.cells), bulk_volume=None, bulk_density=None, bottom="base", seed=seed,
                    gap=0.0, first_body=first, joints=tuple(sets), radius=r, min_volume=min_volume,
                    region=region, members=mass)


# --------------------------------------------------------------------------- stages
def _parse_stage_interactions(ctx: _Ctx, raw: Any, p: str, materials: dict,
                              base: tuple[Interaction, ...]):
    items = _array_of_tables(ctx, raw, f"{p}.interactions")
    by_pair = {_pair_key(*it.pair): it for it in base}
    merged = dict(by_pair)
    seen: dict[tuple[str, str], int] = {}
    for i, t in enumerate(items):
        q = f"{p}.interactions[{i}]"
        _check_keys(ctx, t, STAGE_INTERACTION_KEYS, q)
        pair_expected = "an array of 2 material names"
        pair = _require(ctx, t, "pair", q, pair_expected)
        if not isinstance(pair, list) or len(pair) != 2 or not all(isinstance(x, str) for x in pair):
            raise ctx.err(f"{q}.pair", pair_expected, _describe(pair))
        for x in pair:
            if x not in materials:
                raise ctx.err(f"{q}.pair", _known("material", x, materials), f"'{x}'")
        key = _pair_key(pair[0], pair[1])
        if key not in by_pair:
            raise ctx.err(f"{q}.pair", "a material pair given in [[interactions]] (a stage overrides "
                          "base values)", _show(pair))
        if not by_pair[key].collide:
            raise ctx.err(f"{q}.pair", "a pair that collides (a stage changes the law of a colliding pair; "
                          "[[interactions]] gives this one collide = false)", _show(pair))
        if key in seen:
            raise ctx.err(f"{q}.pair", f"a material pair not already overridden in this stage "
                          f"({p}.interactions[{seen[key]}])", _show(pair))
        seen[key] = i
        if not any(k in t for k in ("kn", "en2", "kt_kn", "mu")):
            raise ctx.err(q, "at least one of kn, en2, kt_kn, mu to override", "only the pair")
        old = merged[key]
        vals = {"kn": old.kn, "en2": old.en2, "kt_kn": old.kt_kn, "mu": old.mu}
        if "kn" in t:
            vals["kn"] = _positive(ctx, t["kn"], f"{q}.kn", "a positive stiffness in N/m")
        if "en2" in t:
            en2_what = "a number in (0, 1] (unloading / loading stiffness)"
            v = _number(ctx, t["en2"], f"{q}.en2", en2_what)
            if not 0.0 < v <= 1.0:
                raise ctx.err(f"{q}.en2", en2_what, _show(t["en2"]))
            vals["en2"] = v
        if "kt_kn" in t:
            vals["kt_kn"] = _non_negative(ctx, t["kt_kn"], f"{q}.kt_kn", "a number >= 0 (kt / kn)")
        if "mu" in t:
            vals["mu"] = _non_negative(ctx, t["mu"], f"{q}.mu", "a friction coefficient >= 0")
        merged[key] = Interaction(pair=old.pair, **vals)
    full = tuple(merged[_pair_key(*it.pair)] for it in base)
    return full, tuple(sorted(seen))


def _parse_stages(ctx: _Ctx, doc: dict, sim: Simulation, materials: dict,
                  interactions: tuple[Interaction, ...], supports, nfree: int) -> tuple[StageSpec, ...]:
    if "stages" not in doc:
        return ()
    import fnmatch

    items = _array_of_tables(ctx, doc["stages"], "stages")
    if not items:
        raise ctx.err("stages", "at least one [[stages]] entry", "none")
    support_names = [s.name for s in supports]
    removed: dict[str, int] = {}
    names: dict[str, int] = {}
    out = []
    for i, t in enumerate(items):
        p = f"stages[{i}]"
        _check_keys(ctx, t, STAGE_KEYS, p)
        name = _string(ctx, _require(ctx, t, "name", p, "a unique non-empty name"), f"{p}.name",
                       "a unique non-empty name")
        if name in names:
            raise ctx.err(f"{p}.name", f"a unique stage name (stages[{names[name]}] is '{name}')",
                          f"'{name}'")
        names[name] = i
        duration = until = max_duration = rest_ke = None
        rest_time = REST_TIME
        if "duration" in t and "until" in t:
            raise ctx.err(f"{p}.until", "either duration or until, not both", _show(t["until"]))
        if "duration" in t:
            duration = _positive(ctx, t["duration"], f"{p}.duration", "a positive number of seconds")
            for k in ("max_duration", "rest_kinetic_energy", "rest_time"):
                if k in t:
                    raise ctx.err(f"{p}.{k}", 'a key of until = "rest" stages only (this stage has '
                                  'a duration)', _show(t[k]))
        elif "until" in t:
            until = t["until"]
            if until != "rest":
                raise ctx.err(f"{p}.until", '"rest" (the kinetic energy of the free bodies below '
                              'rest_kinetic_energy)', _describe(until))
            max_duration = _positive(ctx, _require(ctx, t, "max_duration", p,
                                                   'a positive number of seconds (the cap of an until = '
                                                   '"rest" stage)'),
                                     f"{p}.max_duration", "a positive number of seconds")
            rest_ke = REST_KE_PER_BODY * nfree
            if "rest_kinetic_energy" in t:
                rest_ke = _positive(ctx, t["rest_kinetic_energy"], f"{p}.rest_kinetic_energy",
                                    "a positive energy in J")
            if "rest_time" in t:
                rest_time = _non_negative(ctx, t["rest_time"], f"{p}.rest_time",
                                          "a number of seconds >= 0")
        else:
            raise ctx.err(f"{p}.duration", 'a positive number of seconds, or until = "rest"', MISSING)
        gravity = sim.gravity
        if "gravity" in t:
            gravity = _vector(ctx, t["gravity"], f"{p}.gravity", 3, "an array of 3 finite numbers (m/s2)")
        full, overridden = interactions, ()
        if "interactions" in t:
            full, overridden = _parse_stage_interactions(ctx, t["interactions"], p, materials,
                                                         interactions)
        remove: list[str] = []
        if "remove" in t:
            rexp = "an array of support names (or glob patterns such as \"box.*\")"
            raw = t["remove"]
            if not isinstance(raw, list):
                raise ctx.err(f"{p}.remove", rexp, _describe(raw))
            for j, pat in enumerate(raw):
                rk = f"{p}.remove[{j}]"
                if not isinstance(pat, str) or not pat:
                    raise ctx.err(rk, rexp, _describe(pat))
                if any(ch in pat for ch in "*?["):
                    hits = [n for n in fnmatch.filter(support_names, pat)
                            if n not in removed and n not in remove]
                    if not hits:
                        raise ctx.err(rk, "a pattern matching a support still in the scene",
                                      f'"{pat}"')
                    remove.extend(hits)
                    continue
                if pat not in support_names:
                    close = difflib.get_close_matches(pat, support_names, n=1)
                    hint = f" (did you mean '{close[0]}'?)" if close else ""
                    listed = ", ".join(f"'{n}'" for n in support_names) or "none defined"
                    raise ctx.err(rk, f"the name of a support: {listed}{hint}", f'"{pat}"')
                if pat in removed:
                    raise ctx.err(rk, f"a support still in the scene (stages[{removed[pat]}] "
                                  "removes it)", f'"{pat}"')
                if pat in remove:
                    raise ctx.err(rk, "each support once", f'"{pat}" twice')
                remove.append(pat)
            for n in remove:
                removed[n] = i
        save_state = None
        if "save_state" in t:
            save_state = _string(ctx, t["save_state"], f"{p}.save_state", "a non-empty file name")
        out.append(StageSpec(index=i, name=name, duration=duration, until=until,
                             max_duration=max_duration, rest_kinetic_energy=rest_ke,
                             rest_time=rest_time, gravity=gravity, interactions=full,  # type: ignore[arg-type]
                             overridden=overridden, remove=tuple(remove), save_state=save_state))
    return tuple(out)


# --------------------------------------------------------------------------- analysis
def _direction(ctx: _Ctx, v: Any, key: str) -> tuple[float, float, float]:
    what = "an array of 3 finite numbers, not all zero (a direction)"
    d = _vector(ctx, v, key, 3, what)
    if math.sqrt(sum(x * x for x in d)) == 0.0:
        raise ctx.err(key, what, _show(v))
    return d  # type: ignore[return-value]


def _parse_analysis(ctx: _Ctx, doc: dict, supports, containers: dict, stages) -> AnalysisSpec:
    if "analysis" not in doc:
        return AnalysisSpec()
    p = "analysis"
    t = _table(ctx, doc["analysis"], p, "an [analysis] table")
    _check_keys(ctx, t, ANALYSIS_KEYS, p)
    kw: dict[str, Any] = {}
    if "origin" in t:
        kw["origin"] = _vector(ctx, t["origin"], f"{p}.origin", 3, "an array of 3 finite numbers (m)")
    for k in ("downstream", "up"):
        if k in t:
            kw[k] = _direction(ctx, t[k], f"{p}.{k}")
    if "up" in kw:
        d = kw.get("downstream", AnalysisSpec.downstream)
        u = kw["up"]
        cross = (d[1] * u[2] - d[2] * u[1], d[2] * u[0] - d[0] * u[2], d[0] * u[1] - d[1] * u[0])
        nd = math.sqrt(sum(x * x for x in d))
        nu = math.sqrt(sum(x * x for x in u))
        if math.sqrt(sum(x * x for x in cross)) <= 1e-9 * nd * nu:
            key = f"{p}.downstream" if "downstream" in kw else f"{p}.up"
            raise ctx.err(key, "analysis.downstream and analysis.up not parallel",
                          f"downstream {_show(list(d))} and up {_show(list(u))}")
    names = [s.name for s in supports]
    if "surface" in t:
        sexp = "an array of support names (or glob patterns such as \"plate*\"); [] for none"
        raw = t["surface"]
        if not isinstance(raw, list):
            raise ctx.err(f"{p}.surface", sexp, _describe(raw))
        chosen: list[str] = []
        for j, pat in enumerate(raw):
            key = f"{p}.surface[{j}]"
            if not isinstance(pat, str) or not pat:
                raise ctx.err(key, sexp, _describe(pat))
            if any(ch in pat for ch in "*?["):
                hits = fnmatch.filter(names, pat)
                if not hits:
                    raise ctx.err(key, "a pattern matching a support", f'"{pat}"')
            elif pat not in names:
                close = difflib.get_close_matches(pat, names, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                listed = ", ".join(f"'{n}'" for n in names) or "none defined"
                raise ctx.err(key, f"the name of a support: {listed}{hint}", f'"{pat}"')
            else:
                hits = [pat]
            chosen.extend(h for h in hits if h not in chosen)
        kw["surface"] = tuple(chosen)
    if "release_box" in t:
        key = f"{p}.release_box"
        name = _string(ctx, t["release_box"], key, "the name of a container (a box support with walls)")
        if name not in containers:
            listed = ", ".join(f"'{n}'" for n in containers) or "none defined"
            raise ctx.err(key, f"the name of a container (a [[supports]] box with walls): {listed}", f'"{name}"')
        kw["release_box"] = name
    if "release_point" in t:
        kw["release_point"] = _vector(ctx, t["release_point"], f"{p}.release_point", 3,
                                      "an array of 3 finite numbers (m, world frame)")
    if "release_stage" in t:
        key = f"{p}.release_stage"
        name = _string(ctx, t["release_stage"], key, "the name of a stage")
        stage_names = [st.name for st in stages] if stages else ["run"]
        if name not in stage_names:
            listed = ", ".join(f"'{n}'" for n in stage_names)
            raise ctx.err(key, f"the name of a stage: {listed}", f'"{name}"')
        kw["release_stage"] = name
    for k, unit in (("cell", "m"), ("edge_density", "kg/m2"), ("density_window", "m"), ("moving_speed", "m/s"),
                    ("front_band", "m"), ("scan_resolution", "m")):
        if k in t:
            kw[k] = _positive(ctx, t[k], f"{p}.{k}", f"a positive number ({unit})")
    if "join_distance" in t:
        kw["join_distance"] = _non_negative(ctx, t["join_distance"], f"{p}.join_distance",
                                            "a number >= 0 (m)")
    if "subsamples" in t:
        kw["subsamples"] = _int_at_least(ctx, t["subsamples"], f"{p}.subsamples", 1,
                                         "an integer from 1 to 16 (sample columns per cell side)")
        if kw["subsamples"] > 16:
            raise ctx.err(f"{p}.subsamples", "an integer from 1 to 16 (sample columns per cell side)",
                          _show(t["subsamples"]))
    if "min_cluster_fraction" in t:
        v = _number(ctx, t["min_cluster_fraction"], f"{p}.min_cluster_fraction", "a number in [0, 1)")
        if not 0.0 <= v < 1.0:
            raise ctx.err(f"{p}.min_cluster_fraction", "a number in [0, 1)", _show(t["min_cluster_fraction"]))
        kw["min_cluster_fraction"] = v
    return AnalysisSpec(**kw)


# --------------------------------------------------------------------------- hash
def _sorted_recursively(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _sorted_recursively(v[k]) for k in sorted(v)}
    if isinstance(v, list):
        return [_sorted_recursively(x) for x in v]
    return v


def canonical_hash(doc: dict) -> str:
    """sha256 hex of tomli_w.dumps(doc) with keys sorted recursively, without the tables
    that do not change the simulation (NOT_HASHED: [analysis])."""
    doc = {k: v for k, v in doc.items() if k not in NOT_HASHED}
    return hashlib.sha256(tomli_w.dumps(_sorted_recursively(doc)).encode("utf-8")).hexdigest()


# --------------------------------------------------------------------------- entry points
def parse_scenario(text: str, source: str = "<string>", load_files: bool = True,
                   terrain_sha256=None) -> Scenario:
    """Parse and validate scenario TOML text; raise ScenarioError on any problem.

    Terrain files ([[supports]] type "mesh" / "grid") are read relative to the directory of
    `source` (the current directory when source is "<...>"), and their sha256 enter the
    canonical hash.  load_files=False reads no file (every SupportSpec.surface is None: the
    terrain of a stored run comes from the run file); terrain_sha256 = {support name: sha256}
    (TerrainSurface.sha256, as stored) then gives the canonical hash of the run, else the hash
    leaves the files out."""
    ctx = _Ctx(source)
    if not isinstance(text, str):
        raise ctx.err(source, "scenario text (str)", _kind(text))
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ctx.err(source, "valid TOML", str(e)) from None

    _check_keys(ctx, doc, TOP_KEYS, "")
    fmt = _require(ctx, doc, "format", "", f"format = {FORMAT}")
    if not isinstance(fmt, int) or isinstance(fmt, bool) or fmt != FORMAT:
        raise ctx.err("format", f"{FORMAT} (the only scenario format this version reads)",
                      _describe(fmt))
    title = ""
    if "title" in doc:
        title = doc["title"]
        if not isinstance(title, str):
            raise ctx.err("title", "a string", _describe(title))

    simulation = _parse_simulation(ctx, doc)
    output = _parse_output(ctx, doc, simulation.dt)
    materials = _parse_materials(ctx, doc)
    interactions = _parse_interactions(ctx, doc, materials)
    shapes = _parse_shapes(ctx, doc, load_files)
    bodies = _parse_bodies(ctx, doc, shapes, materials)
    supports, containers = _parse_supports(ctx, doc, materials, bodies, load_files)
    fills = _parse_fills(ctx, doc, simulation, shapes, materials, containers, supports, bodies, load_files)
    nfree = len(bodies) + sum(f.count for f in fills)
    if not nfree and load_files:       # (a stored scenario without its shape files may not know)
        raise ctx.err("fills", "at least one body ([[bodies]] or a fill)", "none")

    pairs = {it.pair if it.pair[0] <= it.pair[1] else (it.pair[1], it.pair[0])
             for it in interactions}
    for key, (a, b, reason) in _used_pairs_with_witness(bodies, supports, fills):
        if key not in pairs:
            raise ctx.err("interactions",
                          f"an entry with pair = {json.dumps([a, b])} ({reason})", "none")
    _check_terrain_collide(ctx, interactions, bodies, supports, fills)

    stages = _parse_stages(ctx, doc, simulation, materials, interactions, supports, nfree)
    if stages:
        simulation = dataclasses.replace(simulation, duration=sum(st.longest for st in stages))
    analysis = _parse_analysis(ctx, doc, supports, containers, stages)
    return Scenario(
        format=fmt, title=title, simulation=simulation, output=output, materials=materials,
        interactions=interactions, shapes=shapes, bodies=bodies, supports=supports,
        text=text, source=source,
        canonical_hash=canonical_hash(_hashed_document(doc, supports, terrain_sha256, shapes)),
        shape_groups=dict(ctx.shape_groups),
        stages=stages, fills=fills, containers=containers, analysis=analysis, files_loaded=load_files,
    )


def load_scenario(path: str | os.PathLike, load_files: bool = True) -> Scenario:
    """Read and validate a scenario file (and the terrain files it names, unless load_files
    is False: see parse_scenario)."""
    source = os.fspath(path)
    try:
        with open(source, "rb") as fh:
            raw = fh.read()
    except OSError as e:
        raise ScenarioError(source, "a readable scenario file",
                            e.strerror or type(e).__name__, source=source) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(source, "UTF-8 text", f"invalid byte at offset {e.start}",
                            source=source) from None
    return parse_scenario(text, source=source, load_files=load_files)

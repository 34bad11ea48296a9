"""Parsing and validation of scenario files, format 1 (see docs/scenario.md)."""

from __future__ import annotations

import difflib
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
    BodySpec,
    Interaction,
    Material,
    Output,
    Scenario,
    ShapeSpec,
    Simulation,
    SupportSpec,
    _pair_key,
    _used_pairs_with_witness,
)

FORMAT = 1
UNIT_QUAT_TOL = 1e-6
MISSING = "nothing (the key is missing)"

# Allowed keys per table, in documentation order (used for "one of ..." messages).
TOP_KEYS = ("format", "title", "simulation", "output", "materials", "interactions",
            "shapes", "bodies", "supports")
SIMULATION_KEYS = ("dt", "duration", "gravity", "seed", "dt_safety", "allow_unstable_dt", "skin")
OUTPUT_KEYS = ("file", "snapshot_every", "checkpoint_every")
MATERIAL_KEYS = ("density",)
INTERACTION_KEYS = ("pair", "kn", "en2", "kt_kn", "mu")
SHAPE_TYPES = ("box", "polyhedron", "sphere")
SHAPE_KEYS = {
    "box": ("type", "size", "radius"),
    "polyhedron": ("type", "vertices", "faces", "radius"),
    "sphere": ("type", "radius"),
}
BODY_KEYS = ("name", "shape", "material", "position", "orientation_deg", "orientation",
             "velocity", "angular_velocity")
SUPPORT_TYPES = ("rectangle", "box")
SUPPORT_KEYS = {
    "rectangle": ("name", "type", "material", "origin", "u", "v", "radius"),
    "box": ("name", "type", "material", "size", "position", "orientation_deg", "orientation",
            "radius"),
}

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


# --------------------------------------------------------------------------- helpers
class _Ctx:
    def __init__(self, source: str):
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
    dt_expected = 'a positive number of seconds or "auto"'
    dt_raw = _require(ctx, t, "dt", p, dt_expected)
    if isinstance(dt_raw, str):
        if dt_raw != "auto":
            raise ctx.err(f"{p}.dt", dt_expected, _describe(dt_raw))
        dt = None
    else:
        dt = _positive(ctx, dt_raw, f"{p}.dt", dt_expected)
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
    return Simulation(dt=dt, duration=duration, gravity=gravity, seed=int(seed_raw),  # type: ignore[arg-type]
                      dt_safety=dt_safety, allow_unstable_dt=allow, skin=skin)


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
    return Output(file=file, **vals)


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


def _known(what: str, name: str, table: dict) -> str:
    names = list(table)
    close = difflib.get_close_matches(name, names, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    listed = ", ".join(f"'{n}'" for n in names) if names else "none defined"
    return f"the name of a defined {what}: {listed}{hint}"


def _type_of(ctx: _Ctx, t: dict, p: str, types: tuple[str, ...],
             keys_by_type: dict[str, tuple[str, ...]]) -> str:
    expected = "one of " + ", ".join(f'"{x}"' for x in types)
    if "type" not in t:  # a misspelt "type" is reported as such, not as missing
        union: list[str] = []
        for ks in keys_by_type.values():
            union += [k for k in ks if k not in union]
        _check_keys(ctx, t, tuple(union), p)
    typ = _require(ctx, t, "type", p, expected)
    if not isinstance(typ, str) or typ not in types:
        close = difflib.get_close_matches(typ, types, n=1) if isinstance(typ, str) else []
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ctx.err(f"{p}.type", expected + hint, _describe(typ))
    return typ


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


def _parse_shapes(ctx: _Ctx, doc: dict) -> dict[str, ShapeSpec]:
    t = _table(ctx, _require(ctx, doc, "shapes", "", "a [shapes.<name>] table"),
               "shapes", "a table of [shapes.<name>] tables")
    if not t:
        raise ctx.err("shapes", "at least one [shapes.<name>] table", "none")
    out = {}
    for name, s in t.items():
        p = _join("shapes", name)
        s = _table(ctx, s, p)
        typ = _type_of(ctx, s, p, SHAPE_TYPES, SHAPE_KEYS)
        _check_keys(ctx, s, SHAPE_KEYS[typ], p)
        if typ == "box":
            size, r = _box_size(ctx, s, p)
            out[name] = ShapeSpec(name=name, type=typ, radius=r, size=size)
        elif typ == "sphere":
            r = _positive(ctx, _require(ctx, s, "radius", p, "a positive radius in m"),
                          f"{p}.radius", "a positive radius in m")
            out[name] = ShapeSpec(name=name, type=typ, radius=r)
        else:
            out[name] = _parse_polyhedron(ctx, name, s, p)
    return out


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
    raw = _require(ctx, doc, "bodies", "", "at least one [[bodies]] entry")
    items = _array_of_tables(ctx, raw, "bodies")
    if not items:
        raise ctx.err("bodies", "at least one [[bodies]] entry (a free body)", "none")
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


def _parse_supports(ctx: _Ctx, doc: dict, materials: dict,
                    bodies: tuple[BodySpec, ...] = ()) -> tuple[SupportSpec, ...]:
    if "supports" not in doc:
        return ()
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
        if typ == "rectangle":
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
        else:
            size, r = _box_size(ctx, t, p)
            position = _vector(ctx, _require(ctx, t, "position", p,
                                             "an array of 3 finite numbers (m)"), f"{p}.position")
            q = _orientation(ctx, t, p)
            out.append(SupportSpec(index=i, name=name, type=typ, material=material, radius=r,
                                   size=size, position=position, orientation=q))  # type: ignore[arg-type]
    return tuple(out)


# --------------------------------------------------------------------------- hash
def _sorted_recursively(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _sorted_recursively(v[k]) for k in sorted(v)}
    if isinstance(v, list):
        return [_sorted_recursively(x) for x in v]
    return v


def canonical_hash(doc: dict) -> str:
    """sha256 hex of tomli_w.dumps(doc) with keys sorted recursively."""
    return hashlib.sha256(tomli_w.dumps(_sorted_recursively(doc)).encode("utf-8")).hexdigest()


# --------------------------------------------------------------------------- entry points
def parse_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML text; raise ScenarioError on any problem."""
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
    shapes = _parse_shapes(ctx, doc)
    bodies = _parse_bodies(ctx, doc, shapes, materials)
    supports = _parse_supports(ctx, doc, materials, bodies)

    pairs = {it.pair if it.pair[0] <= it.pair[1] else (it.pair[1], it.pair[0])
             for it in interactions}
    for key, (a, b, reason) in _used_pairs_with_witness(bodies, supports):
        if key not in pairs:
            raise ctx.err("interactions",
                          f"an entry with pair = {json.dumps([a, b])} ({reason})", "none")

    return Scenario(
        format=fmt, title=title, simulation=simulation, output=output, materials=materials,
        interactions=interactions, shapes=shapes, bodies=bodies, supports=supports,
        text=text, source=source, canonical_hash=canonical_hash(doc),
    )


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario file."""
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
    return parse_scenario(text, source=source)

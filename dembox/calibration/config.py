"""Calibration files (TOML, format 1): impacts of one contact type and how to search (docs/calibration.md)."""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .errors import InputError, check_keys, describe, is_number, number, require

CAL_FORMAT = 1
TOP = ("format", "title", "block", "target", "impacts", "parameters", "simulation", "search", "output", "truth")
BLOCK = ("material", "density")
TARGET = ("material", "density", "surface", "supports")
IMPACT = ("name", "kinematics", "surface", "supports")
SIM = ("dt_safety", "horizon", "clearance")
SEARCH = ("samples", "seed", "step", "min_step", "max_iterations", "design", "map_points", "band")
OUTPUT = ("netcdf", "figures", "cache")
PARAMS = ("en2", "mu", "kn", "kt_kn")
DEFAULT_RANGES = {"en2": (0.05, 0.95), "mu": (0.05, 1.2), "kn": (1.0e4, 1.0e6), "kt_kn": (0.05, 1.0)}
LOG_SCALE = {"kn"}
UNITS = {"en2": "1", "mu": "1", "kn": "N m-1", "kt_kn": "1"}
LONG_NAMES = {"en2": "energetic restitution coefficient en2 (unloading / loading stiffness)",
              "mu": "Coulomb friction coefficient mu", "kn": "normal loading stiffness kn",
              "kt_kn": "tangential / normal stiffness ratio kt/kn"}


@dataclass
class Range:
    name: str
    low: float
    high: float
    fixed: float | None = None

    @property
    def log(self) -> bool:
        return self.name in LOG_SCALE

    def to_unit(self, v: float) -> float:
        if self.fixed is not None:
            return 0.5
        if self.log:
            return (math.log10(v) - math.log10(self.low)) / (math.log10(self.high) - math.log10(self.low))
        return (v - self.low) / (self.high - self.low)

    def from_unit(self, u: float) -> float:
        if self.fixed is not None:
            return self.fixed
        u = min(1.0, max(0.0, float(u)))
        if self.log:
            return float(10.0 ** (math.log10(self.low) + u * (math.log10(self.high) - math.log10(self.low))))
        return float(self.low + u * (self.high - self.low))


@dataclass
class ImpactSpec:
    name: str
    kinematics: Path
    target: dict


@dataclass
class CalibrationConfig:
    source: str
    title: str
    block_material: str
    block_density: float
    impacts: list
    ranges: dict
    dt_safety: float = 0.1
    horizon: float = 10.0
    clearance: float = 1.0e-4
    samples: int = 48
    seed: int = 1
    step: float = 0.125
    min_step: float = 1.0 / 256.0
    max_iterations: int = 60
    design: float = 0.04
    map_points: int = 11
    band: float = 0.05
    netcdf: str = "calibration.nc"
    figures: str = "calibration_figures"
    cache: str = "calibration_cache"
    truth: dict | None = None      # the known law of synthetic impacts (printed beside the result)

    @property
    def free(self) -> list:
        return [p for p in PARAMS if self.ranges[p].fixed is None]


def _int(v, key, source, low):
    if not isinstance(v, int) or isinstance(v, bool) or v < low:
        raise InputError(key, f"an integer >= {low}", describe(v), source=source)
    return int(v)


def _string(v, key, source):
    if not isinstance(v, str) or not v:
        raise InputError(key, "a non-empty string", describe(v), source=source)
    return v


def _target(t: dict, key: str, source: str, base: dict | None = None) -> dict:
    out = dict(base or {})
    if "material" in t:
        out["material"] = _string(t["material"], f"{key}.material", source)
    if "density" in t:
        out["density"] = number(t["density"], f"{key}.density", source, low=0.0, low_open=True)
    if "surface" in t:
        s = t["surface"]
        if s == "touching":
            out["surface"] = "touching"
        elif is_number(s):
            out["surface"] = float(s)
        else:
            raise InputError(f"{key}.surface", "a height in metres or \"touching\"", describe(s), source=source)
    if "supports" in t:
        sup = t["supports"]
        if not isinstance(sup, list) or not sup or not all(isinstance(x, dict) for x in sup):
            raise InputError(f"{key}.supports", "an array of support tables (scenario [[supports]] syntax)",
                             describe(sup), source=source)
        out["supports"] = sup
    return out


def parse_calibration(text: str, source: str = "<calibration>", base_dir=None) -> CalibrationConfig:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, "valid TOML", str(exc), source=source) from None
    base = Path(base_dir) if base_dir is not None else Path(".")
    check_keys(doc, TOP, "", source)
    fmt = require(doc, "format", "", source, f"format = {CAL_FORMAT}")
    if fmt != CAL_FORMAT or isinstance(fmt, bool):
        raise InputError("format", str(CAL_FORMAT), describe(fmt), source=source)
    title = doc.get("title", "")
    if not isinstance(title, str):
        raise InputError("title", "a string", describe(title), source=source)
    block = require(doc, "block", "", source, "a [block] table (material, density)")
    if not isinstance(block, dict):
        raise InputError("block", "a table", describe(block), source=source)
    check_keys(block, BLOCK, "block", source)
    bmat = _string(require(block, "material", "block", source, "the block's material name"), "block.material",
                   source)
    bden = number(require(block, "density", "block", source, "a density in kg/m3"), "block.density", source,
                  low=0.0, low_open=True)
    tgt = require(doc, "target", "", source, "a [target] table (material, surface)")
    if not isinstance(tgt, dict):
        raise InputError("target", "a table", describe(tgt), source=source)
    check_keys(tgt, TARGET, "target", source)
    require(tgt, "material", "target", source, "the target's material name")
    target = _target(tgt, "target", source, {"surface": 0.0, "density": 1000.0})
    imps = require(doc, "impacts", "", source, "an array [[impacts]] of identified impacts")
    if not isinstance(imps, list) or not imps or not all(isinstance(x, dict) for x in imps):
        raise InputError("impacts", "a non-empty array of tables [[impacts]]", describe(imps), source=source)
    impacts = []
    names = set()
    for i, t in enumerate(imps):
        key = f"impacts[{i}]"
        check_keys(t, IMPACT, key, source)
        path = _string(require(t, "kinematics", key, source, "the impact's kinematics file (dembox identify)"),
                       f"{key}.kinematics", source)
        p = Path(path)
        if not p.is_absolute():
            p = base / p
        if not p.is_file():
            raise InputError(f"{key}.kinematics", "an existing kinematics file (paths relative to the "
                             "calibration file)", f"no file {p}", source=source)
        name = _string(t.get("name", p.name.split(".")[0]), f"{key}.name", source)
        if name in names:
            raise InputError(f"{key}.name", "a name unique among the impacts", repr(name), source=source)
        names.add(name)
        impacts.append(ImpactSpec(name=name, kinematics=p, target=_target(t, key, source, target)))
    ranges = {}
    ptab = doc.get("parameters", {})
    if not isinstance(ptab, dict):
        raise InputError("parameters", "a table", describe(ptab), source=source)
    check_keys(ptab, PARAMS, "parameters", source)
    for name in PARAMS:
        lo, hi = DEFAULT_RANGES[name]
        v = ptab.get(name, [lo, hi])
        key = f"parameters.{name}"
        low_bound = {"en2": 0.0, "mu": 0.0, "kn": 0.0, "kt_kn": 0.0}[name]
        if is_number(v):
            fv = number(v, key, source, low=low_bound, low_open=name in ("en2", "kn"))
            if name == "en2" and fv > 1.0:
                raise InputError(key, "en2 in (0, 1]", describe(v), source=source)
            ranges[name] = Range(name, fv, fv, fixed=fv)
            continue
        if not (isinstance(v, list) and len(v) == 2 and all(is_number(x) for x in v)):
            raise InputError(key, "[low, high] (the search range) or a number (fixed)", describe(v), source=source)
        lo, hi = float(v[0]), float(v[1])
        if not (lo < hi) or lo < low_bound or (name in ("en2", "kn") and lo <= 0) or (name == "en2" and hi > 1):
            what = {"en2": "0 < low < high <= 1", "kn": "0 < low < high (N/m)"}.get(name, "0 <= low < high")
            raise InputError(key, f"[low, high] with {what}", str(v), source=source)
        ranges[name] = Range(name, lo, hi)
    if all(r.fixed is not None for r in ranges.values()):
        raise InputError("parameters", "at least one parameter to search ([low, high])", "all fixed", source=source)
    cfg = CalibrationConfig(source=source, title=title, block_material=bmat, block_density=bden, impacts=impacts,
                            ranges=ranges)
    sim = doc.get("simulation", {})
    if not isinstance(sim, dict):
        raise InputError("simulation", "a table", describe(sim), source=source)
    check_keys(sim, SIM, "simulation", source)
    if "dt_safety" in sim:
        cfg.dt_safety = number(sim["dt_safety"], "simulation.dt_safety", source, low=0.0, high=1.0, low_open=True)
    if "horizon" in sim:
        cfg.horizon = number(sim["horizon"], "simulation.horizon", source, low=0.0, low_open=True)
    if "clearance" in sim:
        cfg.clearance = number(sim["clearance"], "simulation.clearance", source, low=0.0)
    se = doc.get("search", {})
    if not isinstance(se, dict):
        raise InputError("search", "a table", describe(se), source=source)
    check_keys(se, SEARCH, "search", source)
    if "samples" in se:
        cfg.samples = _int(se["samples"], "search.samples", source, 1)
    if "seed" in se:
        cfg.seed = _int(se["seed"], "search.seed", source, 0)
    if "step" in se:
        cfg.step = number(se["step"], "search.step", source, low=0.0, high=0.5, low_open=True)
    if "min_step" in se:
        cfg.min_step = number(se["min_step"], "search.min_step", source, low=0.0, high=cfg.step, low_open=True)
    if "max_iterations" in se:
        cfg.max_iterations = _int(se["max_iterations"], "search.max_iterations", source, 0)
    if "design" in se:
        cfg.design = number(se["design"], "search.design", source, low=0.0, high=0.25, low_open=True)
    if "map_points" in se:
        cfg.map_points = _int(se["map_points"], "search.map_points", source, 0)
        if cfg.map_points == 1:
            raise InputError("search.map_points", "0 (no maps) or at least 2", "1", source=source)
    if "band" in se:
        cfg.band = number(se["band"], "search.band", source, low=0.0, low_open=True)
    if "truth" in doc:
        tr = doc["truth"]
        if not isinstance(tr, dict):
            raise InputError("truth", "a table of en2, mu, kn, kt_kn", describe(tr), source=source)
        check_keys(tr, PARAMS, "truth", source)
        cfg.truth = {k: number(v, f"truth.{k}", source, low=0.0) for k, v in tr.items()}
    out = doc.get("output", {})
    if not isinstance(out, dict):
        raise InputError("output", "a table", describe(out), source=source)
    check_keys(out, OUTPUT, "output", source)
    for k in OUTPUT:
        if k in out:
            setattr(cfg, k, _string(out[k], f"output.{k}", source))
    return cfg


def load_calibration(path) -> CalibrationConfig:
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(source, "a readable calibration file (TOML)", exc.strerror or str(exc),
                         source=source) from None
    except UnicodeDecodeError as exc:
        raise InputError(source, "UTF-8 text", f"invalid byte at offset {exc.start}", source=source) from None
    return parse_calibration(text, source, base_dir=Path(path).resolve().parent)

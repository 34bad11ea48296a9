"""`dembox sweep`: parameter grids and seed ensembles of a scenario, on Dask (docs/calibration.md).

    format = 1
    title = "friction on the slope x packing seeds"
    scenario = "../small_random.toml"           # relative to this file
    [[parameters]]
    key = "interactions[brick,forex].mu"         # a path into the scenario document
    values = [0.36, 0.46, 0.56]
    [ensemble]                                    # optional: a seed ensemble (mean and spread)
    key = "simulation.seed"                       # default
    values = [1, 2, 3]                            # or count = 3 (seeds 1, 2, 3)
    [output]
    netcdf = "sweep.nc"                           # relative to the current directory
    runs = "sweep_runs"                           # run files, named by their content

Every combination (the Cartesian product of the parameters and the ensemble) is one
run: the scenario with those values set, run to its end (``dembox run``) into
``<runs>/<hash>.h5`` where hash is the canonical hash of that scenario, then analysed
(``dembox analyse``, deposit only).  A complete run file is never run again, an
incomplete one (a killed worker) is resumed from its checkpoint; the metrics of an
analysed run are kept in the study cache.  Each stage's ``save_state`` is redirected to
``<runs>/<hash>.stage<k>.h5`` so that concurrent runs never share a packing file.

Key paths: dotted keys, with ``[i]`` (an index) or ``[name]`` (the element whose
``name`` is that) for arrays of tables, and ``interactions[a,b]`` for the interaction of a
material pair (either order): ``simulation.seed``, ``interactions[brick,forex].mu``,
``fills[bricks].count``, ``stages[release].interactions[brick,brick].mu``,
``supports[slope].origin``.
"""
from __future__ import annotations

import copy
import itertools
import math
import re
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from ..scenario import ScenarioError, parse_scenario
from .errors import InputError, check_keys, describe, is_number, require

SWEEP_FORMAT = 1
_TOKEN = re.compile(r"([^.\[\]]+)((?:\[[^\]]*\])*)")


@dataclass
class Dimension:
    name: str
    key: str
    values: list
    ensemble: bool = False


@dataclass
class SweepConfig:
    source: str
    title: str
    scenario_path: Path
    scenario_doc: dict
    dims: list
    netcdf: str = "sweep.nc"
    runs: str = "sweep_runs"
    cache: str | None = None
    runs_extra: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple:
        return tuple(len(d.values) for d in self.dims)


def _parse_path(key: str):
    """'a.b[x][y].c' -> [('a', []), ('b', ['x', 'y']), ('c', [])]; ValueError when malformed."""
    parts = []
    for chunk in key.split("."):
        m = _TOKEN.fullmatch(chunk)
        if not m:
            raise ValueError(chunk)
        sel = re.findall(r"\[([^\]]*)\]", m.group(2)) if m.group(2) else []
        parts.append((m.group(1), sel))
    return parts


def _select(arr: list, sel: str, where: str):
    if re.fullmatch(r"-?\d+", sel):
        i = int(sel)
        if not -len(arr) <= i < len(arr):
            raise KeyError(f"{where}: index {i} out of {len(arr)} entries")
        return arr[i]
    if "," in sel:
        a, b = (s.strip() for s in sel.split(",", 1))
        for t in arr:
            if isinstance(t, dict) and sorted(t.get("pair", [])) == sorted([a, b]):
                return t
        raise KeyError(f"{where}: no entry with pair = [{a!r}, {b!r}]")
    for t in arr:
        if isinstance(t, dict) and t.get("name") == sel:
            return t
    raise KeyError(f"{where}: no entry named {sel!r}")


def set_path(doc: dict, key: str, value) -> None:
    """Set the value at key path `key` in the TOML document `doc` (KeyError / ValueError when absent)."""
    parts = _parse_path(key)
    node = doc
    walked = ""
    for n, (name, sels) in enumerate(parts):
        last = n == len(parts) - 1
        walked = f"{walked}.{name}" if walked else name
        if not isinstance(node, dict):
            raise KeyError(f"{walked}: not a table")
        if last and not sels:
            node[name] = value
            return
        if name not in node:
            raise KeyError(f"{walked}: no such key in the scenario")
        node = node[name]
        for s in sels:
            if not isinstance(node, list):
                raise KeyError(f"{walked}: not an array of tables")
            node = _select(node, s, walked)
            walked += f"[{s}]"
        if last:
            raise KeyError(f"{walked}: a table, not a value")


def _values(v, key, source):
    if not isinstance(v, list) or not v:
        raise InputError(key, "a non-empty array of values", describe(v), source=source)
    for x in v:
        if not (is_number(x) or isinstance(x, str)):
            raise InputError(key, "numbers or strings", describe(x), source=source)
    if len(set(map(repr, v))) != len(v):
        raise InputError(key, "distinct values", "a value twice", source=source)
    kinds = {isinstance(x, str) for x in v}
    if len(kinds) > 1:
        raise InputError(key, "values of one kind (all numbers or all strings)", "a mix", source=source)
    return list(v)


def _dim_name(key: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]+", "_", key).strip("_")
    return name or "parameter"


def parse_sweep(text: str, source: str = "<sweep>", base_dir=None) -> SweepConfig:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, "valid TOML", str(exc), source=source) from None
    base = Path(base_dir) if base_dir is not None else Path(".")
    check_keys(doc, ("format", "title", "scenario", "parameters", "ensemble", "output"), "", source)
    fmt = require(doc, "format", "", source, f"format = {SWEEP_FORMAT}")
    if fmt != SWEEP_FORMAT or isinstance(fmt, bool):
        raise InputError("format", str(SWEEP_FORMAT), describe(fmt), source=source)
    spath = require(doc, "scenario", "", source, "the scenario file to sweep (relative to this file)")
    if not isinstance(spath, str) or not spath:
        raise InputError("scenario", "a file name", describe(spath), source=source)
    p = Path(spath)
    if not p.is_absolute():
        p = base / p
    try:
        stext = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError("scenario", "a readable scenario file", f"{p}: {exc.strerror or exc}", source=source) from None
    try:
        parse_scenario(stext, source=str(p))
    except ScenarioError as exc:
        raise InputError(f"scenario ({p}): {exc.key}", exc.expected, exc.found, source=source) from None
    sdoc = tomllib.loads(stext)
    dims = []
    params = doc.get("parameters", [])
    if not isinstance(params, list) or not all(isinstance(x, dict) for x in params):
        raise InputError("parameters", "an array of tables [[parameters]]", describe(params), source=source)
    for i, t in enumerate(params):
        k = f"parameters[{i}]"
        check_keys(t, ("key", "values", "name"), k, source)
        key = require(t, "key", k, source, "a key path into the scenario (docs/calibration.md)")
        if not isinstance(key, str) or not key:
            raise InputError(f"{k}.key", "a key path", describe(key), source=source)
        vals = _values(require(t, "values", k, source, "an array of values"), f"{k}.values", source)
        name = t.get("name", _dim_name(key))
        dims.append(Dimension(name=str(name), key=key, values=vals))
    if "ensemble" in doc:
        e = doc["ensemble"]
        if not isinstance(e, dict):
            raise InputError("ensemble", "a table", describe(e), source=source)
        check_keys(e, ("key", "values", "count", "first", "name"), "ensemble", source)
        key = e.get("key", "simulation.seed")
        if "values" in e and "count" in e:
            raise InputError("ensemble", "values or count, not both", "both", source=source)
        if "values" in e:
            vals = _values(e["values"], "ensemble.values", source)
        else:
            c = require(e, "count", "ensemble", source, "count (the number of seeds) or values")
            first = e.get("first", 1)
            if not isinstance(c, int) or isinstance(c, bool) or c < 1:
                raise InputError("ensemble.count", "an integer >= 1", describe(c), source=source)
            if not isinstance(first, int) or isinstance(first, bool) or first < 0:
                raise InputError("ensemble.first", "an integer >= 0", describe(first), source=source)
            vals = list(range(first, first + c))
        dims.append(Dimension(name=str(e.get("name", "seed")), key=key, values=vals, ensemble=True))
    if not dims:
        raise InputError("parameters", "at least one [[parameters]] entry or an [ensemble]", "none", source=source)
    names = [d.name for d in dims]
    if len(set(names)) != len(names):
        raise InputError("parameters", "distinct dimension names (set name = ...)", ", ".join(names), source=source)
    # every combination must make a valid scenario: check each value on its own now
    for i, d in enumerate(dims):
        where = "ensemble" if d.ensemble else f"parameters[{i}]"
        for v in d.values:
            trial = copy.deepcopy(sdoc)
            try:
                set_path(trial, d.key, v)
            except (KeyError, ValueError) as exc:
                raise InputError(f"{where}.key", "a key path into the scenario (docs/calibration.md)",
                                 f"{d.key!r}: {exc}", source=source) from None
            try:
                parse_scenario(tomli_w.dumps(trial), source=str(p))
            except ScenarioError as exc:
                raise InputError(f"{where}.values", f"values making a valid scenario ({exc.key}: expected "
                                 f"{exc.expected})", f"{v!r} ({exc.found})", source=source) from None
    out = doc.get("output", {})
    if not isinstance(out, dict):
        raise InputError("output", "a table", describe(out), source=source)
    check_keys(out, ("netcdf", "runs", "cache"), "output", source)
    cfg = SweepConfig(source=source, title=str(doc.get("title", "")), scenario_path=p, scenario_doc=sdoc, dims=dims)
    for k in ("netcdf", "runs", "cache"):
        if k in out:
            if not isinstance(out[k], str) or not out[k]:
                raise InputError(f"output.{k}", "a path", describe(out[k]), source=source)
            setattr(cfg, k, out[k])
    return cfg


def load_sweep(path) -> SweepConfig:
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(source, "a readable sweep file (TOML)", exc.strerror or str(exc), source=source) from None
    return parse_sweep(text, source, base_dir=Path(path).resolve().parent)


def run_documents(cfg: SweepConfig, runs_dir) -> list:
    """(index tuple, values, scenario text, run path) of every combination, in C order."""
    from ..scenario import canonical_hash
    out = []
    runs = Path(runs_dir)
    for idx in itertools.product(*[range(len(d.values)) for d in cfg.dims]):
        doc = copy.deepcopy(cfg.scenario_doc)
        vals = {}
        for d, i in zip(cfg.dims, idx):
            set_path(doc, d.key, d.values[i])
            vals[d.name] = d.values[i]
        # the run's name: the scenario without the file names the sweep sets
        named = copy.deepcopy(doc)
        named["output"] = {k: v for k, v in named["output"].items() if k != "file"}
        for st in named.get("stages", []):
            st.pop("save_state", None)
        h = canonical_hash(named)[:20]
        path = runs / f"{h}.h5"
        doc["output"]["file"] = str(path)
        for k, st in enumerate(doc.get("stages", [])):
            if "save_state" in st:
                st["save_state"] = str(runs / f"{h}.stage{k}.h5")
        doc["title"] = (doc.get("title", "") + " | " + ", ".join(f"{k} = {v}" for k, v in vals.items())).strip(" |")
        out.append((idx, vals, tomli_w.dumps(doc), str(path)))
    return out


def sweep_task(payload: dict) -> dict:
    """Run (or resume) one scenario of the sweep to its end and analyse its deposit."""
    from ..analysis.analyse import analyse_run
    from ..analysis.netcdf import metrics_dict, to_dataset
    from ..run import RunError, run_scenario
    from ..store import StoreError, read_run
    t0 = time.perf_counter()
    sc = parse_scenario(payload["scenario"], source=payload.get("source", "<sweep>"))
    path = Path(payload["run"])
    path.parent.mkdir(parents=True, exist_ok=True)
    status = None
    if path.exists():
        try:
            r = read_run(path)
            status = r.status
            r.close()
        except (StoreError, OSError):
            status = "unreadable"
    if status != "complete":
        try:
            if status in (None, "unreadable"):
                res = run_scenario(sc, path, overwrite=True, quiet=True)
            else:
                res = run_scenario(sc, path, resume=True, quiet=True)
        except RunError:
            res = run_scenario(sc, path, overwrite=True, quiet=True)     # nothing to resume from
        status = res.status
    a = analyse_run(path, series=False)
    ds = to_dataset(a)
    m = metrics_dict(ds)
    return {"metrics": {k: v["value"] for k, v in m.items()},
            "units": {k: v["units"] for k, v in m.items()},
            "long_names": {k: v["long_name"] for k, v in m.items()},
            "status": status, "run": str(path), "wall": time.perf_counter() - t0}


def collect(cfg: SweepConfig, combos: list, results: list):
    """The sweep's Dataset: every metric over the swept dimensions, and the ensemble statistics."""
    import xarray as xr
    shape = cfg.shape
    dims = tuple(d.name for d in cfg.dims)
    coords = {}
    for d in cfg.dims:
        vals = np.array(d.values, dtype=object if isinstance(d.values[0], str) else float)
        coords[d.name] = xr.Variable((d.name,), vals, attrs={
            "long_name": ("seed ensemble: " if d.ensemble else "swept parameter: ") + d.key,
            "units": _units_of(d.key), "scenario_key": d.key, "ensemble": int(d.ensemble)})
    first = results[0]
    names = [k for k, v in first["metrics"].items() if v is None or isinstance(v, (int, float))]
    data_vars = {}
    for name in names:
        arr = np.full(shape, np.nan)
        for (idx, _, _, _), r in zip(combos, results):
            v = r["metrics"].get(name)
            arr[idx] = np.nan if v is None else float(v)
        data_vars[name] = xr.Variable(dims, arr, attrs={"units": first["units"][name],
                                                        "long_name": first["long_names"][name]})
    runs = np.empty(shape, dtype=object)
    status = np.empty(shape, dtype=object)
    wall = np.full(shape, np.nan)
    for (idx, _, _, _), r in zip(combos, results):
        runs[idx] = r["run"]
        status[idx] = r["status"]
        wall[idx] = r["wall"]
    data_vars["run_file"] = xr.Variable(dims, runs, attrs={"long_name": "run file of the combination", "units": "1"})
    data_vars["run_status"] = xr.Variable(dims, status, attrs={"long_name": "status of the run file", "units": "1"})
    data_vars["task_wall_time"] = xr.Variable(dims, wall, attrs={
        "long_name": "wall time of the task that produced the result (run and analysis; from the first computation)",
        "units": "s"})
    ens = [d.name for d in cfg.dims if d.ensemble]
    if ens:
        import warnings
        warnings.filterwarnings("ignore", message="(Mean of empty slice|Degrees of freedom|All-NaN)",
                                category=RuntimeWarning)
        others = [d.name for d in cfg.dims if not d.ensemble]
        for name in names:
            v = data_vars[name]
            da = xr.DataArray(v.values, dims=dims)
            u, ln = v.attrs["units"], v.attrs["long_name"]
            n = int(np.prod([len(cfg.dims[dims.index(e)].values) for e in ens]))
            mean = da.mean(dim=ens, skipna=True)
            std = da.std(dim=ens, ddof=1, skipna=True) if n > 1 else mean * np.nan
            data_vars[f"{name}_ens_mean"] = xr.Variable(mean.dims, mean.values, attrs={
                "units": u, "long_name": f"{ln}: mean over the seed ensemble"})
            data_vars[f"{name}_ens_std"] = xr.Variable(std.dims, std.values, attrs={
                "units": u, "long_name": f"{ln}: standard deviation over the seed ensemble (spread)"})
            lo, hi = da.min(dim=ens, skipna=True), da.max(dim=ens, skipna=True)
            data_vars[f"{name}_ens_min"] = xr.Variable(lo.dims, lo.values, attrs={
                "units": u, "long_name": f"{ln}: smallest over the seed ensemble"})
            data_vars[f"{name}_ens_max"] = xr.Variable(hi.dims, hi.values, attrs={
                "units": u, "long_name": f"{ln}: largest over the seed ensemble"})
            if others:
                # how the spread from the layout compares with the effect of the parameters
                between = float(mean.std(ddof=1, skipna=True)) if mean.size > 1 else math.nan
                within = float(np.sqrt(np.nanmean(std.values ** 2))) if n > 1 else math.nan
                data_vars[f"{name}_spread_seed"] = xr.Variable((), within, attrs={
                    "units": u, "long_name": f"{ln}: spread over the seeds (rms of the ensemble standard "
                                             "deviations over the parameter grid)"})
                data_vars[f"{name}_spread_parameters"] = xr.Variable((), between, attrs={
                    "units": u, "long_name": f"{ln}: spread over the parameter grid of the ensemble means"})
    attrs = {"title": cfg.title, "source": cfg.source, "scenario": str(cfg.scenario_path), "Conventions": "CF-1.8",
             "references": "docs/calibration.md (dembox sweep); docs/analysis.md (the metrics)",
             "dimensions": "\n".join(f"{d.name}: {d.key} ({'ensemble' if d.ensemble else 'parameter'})"
                                     for d in cfg.dims)}
    return xr.Dataset(data_vars=data_vars, coords=coords, attrs=attrs)


def _units_of(key: str) -> str:
    last = key.split(".")[-1]
    return {"kn": "N m-1", "mu": "1", "en2": "1", "kt_kn": "1", "seed": "1", "count": "1", "density": "kg m-3",
            "dt": "s", "duration": "s", "radius": "m", "size": "m", "spacing": "m", "gravity": "m s-2",
            "dt_safety": "1", "bevel_deg": "degree"}.get(last, "1")


def table(ds) -> str:
    """A readable summary: the contract metrics per combination, and the ensemble spread."""
    from ..analysis.netcdf import CONTRACT
    dims = [d for d in ds[CONTRACT[0]].dims]
    lines = [f"{ds.attrs.get('source', '')}: {ds.attrs.get('title', '')!r}: "
             + " x ".join(f"{d} ({ds.sizes[d]})" for d in dims)]
    header = "  " + "".join(f"{d:>14}" for d in dims) + "".join(f"{m:>10}" for m in CONTRACT)
    lines.append(header)
    for idx in itertools.product(*[range(ds.sizes[d]) for d in dims]):
        sel = dict(zip(dims, idx))
        row = "  " + "".join(f"{_show(ds[d].values[i]):>14}" for d, i in zip(dims, idx))
        for m in CONTRACT:
            v = float(ds[m].isel(sel).values)
            row += f"{v:>10.4g}" if math.isfinite(v) else f"{'n/a':>10}"
        lines.append(row)
    if any(f"{m}_ens_std" in ds for m in CONTRACT):
        lines.append("")
        lines.append("  seed ensemble (mean +- standard deviation):")
        ens = [d for d in dims if int(ds[d].attrs.get("ensemble", 0))]
        rest = [d for d in dims if d not in ens]
        for idx in itertools.product(*[range(ds.sizes[d]) for d in rest]):
            sel = dict(zip(rest, idx))
            label = ", ".join(f"{d} = {_show(ds[d].values[i])}" for d, i in zip(rest, idx)) or "all"
            parts = []
            for m in CONTRACT:
                mu = float(ds[f"{m}_ens_mean"].isel(sel).values)
                sd = float(ds[f"{m}_ens_std"].isel(sel).values)
                parts.append(f"{m} {mu:.4g} +- {sd:.2g}" if math.isfinite(mu) else f"{m} n/a")
            lines.append(f"    {label}: " + "; ".join(parts))
        if rest:
            lines.append("  spread from the seeds vs from the parameters (standard deviations):")
            for m in CONTRACT:
                a = float(ds[f"{m}_spread_seed"].values)
                b = float(ds[f"{m}_spread_parameters"].values)
                lines.append(f"    {m:<8} seeds {a:.4g}, parameters {b:.4g}")
    return "\n".join(lines)


def _show(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.6g}"
    return str(v)

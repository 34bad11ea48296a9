"""The calibration's result: NetCDF (every variable with units and long_name), Fig. 7 PNG, a table."""
from __future__ import annotations

import datetime as _dt
import math
import os
from pathlib import Path

import numpy as np
import xarray as xr

from .. import __version__
from .config import LONG_NAMES, PARAMS, UNITS
from .optimise import STAGES

PARAM_LABELS = {"en2": "en2", "mu": "mu", "kn": "kn (N/m)", "kt_kn": "kt/kn"}


def _var(data, dims, units, long_name, **attrs):
    return xr.Variable(dims, data, attrs={"units": units, "long_name": long_name, **attrs})


def to_dataset(res: dict, cfg) -> xr.Dataset:
    v = {}
    coords = {"impact": xr.Variable(("impact",), np.array(res["impacts"], dtype=object),
                                    attrs={"long_name": "name of the identified impact", "units": "1"})}
    for p in PARAMS:
        s = res["summary"][p]
        u, ln = UNITS[p], LONG_NAMES[p]
        v[p] = _var(np.float64(s["optimum"]), (), u, f"{ln}: optimum (minimum of E2G)")
        if s.get("fixed"):
            v[p].attrs["comment"] = "fixed by the calibration file, not searched"
            continue
        r = cfg.ranges[p]
        v[p].attrs.update(search_low=r.low, search_high=r.high, scale="log10" if r.log else "linear",
                          weakly_constrained=int(s["weak"]))
        v[f"{p}_uncertainty_low"] = _var(np.float64(s["uncertainty_low"]), (), u,
                                         f"{ln}: optimum minus one standard error over the impacts")
        v[f"{p}_uncertainty_high"] = _var(np.float64(s["uncertainty_high"]), (), u,
                                          f"{ln}: optimum plus one standard error over the impacts")
        v[f"{p}_per_impact"] = _var(np.array(s["per_impact"], float), ("impact",), u,
                                    f"{ln}: optimum of each impact's own E2 (quadratic surface, near the global "
                                    "optimum)")
        bl = s["band_local"]
        v[f"{p}_band_local_low"] = _var(np.float64(bl[0]), (), u, f"{ln}: low end of the {cfg.band:.0%} band of "
                                        "the E2G profile (quadratic surface)")
        v[f"{p}_band_local_high"] = _var(np.float64(bl[1]), (), u, f"{ln}: high end of the {cfg.band:.0%} band "
                                         "of the E2G profile (quadratic surface)")
        if s["band_map"] is not None:
            v[f"{p}_band_map_low"] = _var(np.float64(s["band_map"]["low"]), (), u,
                                          f"{ln}: low end of the {cfg.band:.0%} band of the E2G profile (map)")
            v[f"{p}_band_map_high"] = _var(np.float64(s["band_map"]["high"]), (), u,
                                           f"{ln}: high end of the {cfg.band:.0%} band of the E2G profile (map)")
        v[f"{p}_rise_10pct"] = _var(np.float64(s["rise_10pct"]), (), "1",
                                    f"relative rise of E2G when {p} alone changes by 10 % (quadratic surface)")
        v[f"{p}_weakly_constrained"] = _var(np.int8(s["weak"]), (), "1",
                                            f"1 when {p} is weakly constrained by the impacts (docs/calibration.md)")
        if res.get("truth") and p in res["truth"]:
            v[f"{p}_true"] = _var(np.float64(res["truth"][p]), (), u, f"{ln}: the known value (synthetic impacts)")
    v["E2G"] = _var(np.float64(res["E2G"]), (), "m", "global error E2G at the optimum: sum over the impacts "
                    "of E2 (Eq. 6)")
    v["E2"] = _var(np.asarray(res["E2_per_impact"], float), ("impact",), "m",
                   "E2 of each impact at the optimum: sum over the corners and the frames after the impact of the "
                   "identified-simulated corner distances (Eq. 5)")
    frames = np.array(res["frames"], np.int32)
    v["frames"] = _var(frames, ("impact",), "1", "frames after the impact counted in E2 (up to the horizon)")
    nc = np.array(res["corners"], np.int32)
    v["mean_distance"] = _var(np.asarray(res["E2_per_impact"], float) / np.maximum(frames * nc, 1), ("impact",),
                              "m", "E2 / (corners x frames): mean identified-simulated corner distance at the "
                              "optimum")
    for (pa, pb), mp in res["maps"].items():
        ca, cb = f"{pa}_map_{pa}_{pb}", f"{pb}_map_{pa}_{pb}"
        coords[ca] = _var(mp["a"], (ca,), UNITS[pa], f"{LONG_NAMES[pa]}: map axis")
        coords[cb] = _var(mp["b"], (cb,), UNITS[pb], f"{LONG_NAMES[pb]}: map axis")
        others = [p for p in PARAMS if p not in (pa, pb)]
        v[f"E2G_{pa}_{pb}"] = _var(mp["E2G"], (cb, ca), "m", f"E2G on the plane ({pa}, {pb}) through the "
                                   "optimum (Fig. 7)",
                                   **{f"{o}_fixed": float(res["optimum"][o]) for o in others})
    tr = res.get("trajectories") or []
    if tr:
        nf = max(t["times"].size for t in tr)
        ncor = max(t["identified"].shape[1] for t in tr)
        ti = np.full((len(tr), nf), np.nan)
        xi = np.full((len(tr), nf, ncor, 3), np.nan)
        xs = np.full((len(tr), nf, ncor, 3), np.nan)
        for m, t in enumerate(tr):
            n, c = t["identified"].shape[:2]
            ti[m, :n] = t["times"]
            xi[m, :n, :c] = t["identified"]
            xs[m, :n, :c] = t["simulated"]
        coords["axis"] = xr.Variable(("axis",), np.array(["x", "y", "z"], dtype=object),
                                     attrs={"long_name": "world axis (y up)", "units": "1"})
        v["frame_time"] = _var(ti, ("impact", "frame"), "s", "time after the impact of the frames compared in E2")
        v["corners_identified"] = _var(xi, ("impact", "frame", "corner", "axis"), "m",
                                       "the block's corners on the identified flight after the impact")
        v["corners_simulated"] = _var(xs, ("impact", "frame", "corner", "axis"), "m",
                                      "the block's corners simulated from the identified state before the impact "
                                      "with the optimal contact law")
    U, E, St = res["history"].arrays()
    ranges = [cfg.ranges[p] for p in PARAMS]
    for k, p in enumerate(PARAMS):
        v[f"{p}_evaluated"] = _var(np.array([ranges[k].from_unit(u[k]) for u in U]), ("evaluation",), UNITS[p],
                                   f"{LONG_NAMES[p]}: every point evaluated")
    v["E2G_evaluated"] = _var(E.sum(axis=1), ("evaluation",), "m", "E2G at every point evaluated")
    v["E2_evaluated"] = _var(E, ("evaluation", "impact"), "m", "E2 of each impact at every point evaluated")
    v["stage_evaluated"] = _var(St.astype(np.int8), ("evaluation",), "1", "search stage of the evaluation",
                                flag_values=np.array(sorted(STAGES.values()), np.int8),
                                flag_meanings=" ".join(k for k, _ in sorted(STAGES.items(), key=lambda kv: kv[1])))
    attrs = {"title": cfg.title or "", "source": cfg.source, "Conventions": "CF-1.8",
             "history": f"{_dt.datetime.now(_dt.timezone.utc):%Y-%m-%dT%H:%M:%SZ} dembox calibrate "
                        f"(dembox {__version__})",
             "references": "Richefeu, Mollon, Daudon, Villard (2012), Engineering Geology 149-150, 78-92, "
                           "Section 3.3; docs/calibration.md",
             "block_material": cfg.block_material, "block_density_kg_m3": cfg.block_density,
             "target_material": cfg.impacts[0].target["material"],
             "impacts": "\n".join(f"{im.name}: {im.kinematics}" for im in cfg.impacts),
             "dt_safety": cfg.dt_safety, "horizon_tau_ref": cfg.horizon, "band": cfg.band,
             "simulations": int(res["simulations"]), "wall_time_s": float(res["wall"]),
             "method": "Latin hypercube, pattern search, central composite design with quadratic surfaces, "
                       "maps (dembox.calibration.optimise)"}
    return xr.Dataset(data_vars=v, coords=coords, attrs=attrs)


def write_dataset(ds: xr.Dataset, path) -> Path:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def figures(res: dict, cfg, outdir, stem: str = "calibration") -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if res["maps"]:
        n = len(res["maps"])
        fig, axes = plt.subplots(1, n, figsize=(5.6 * n, 4.6), squeeze=False)
        for ax, ((pa, pb), mp) in zip(axes[0], res["maps"].items()):
            A, B = np.meshgrid(mp["a"], mp["b"])
            Z = mp["E2G"]
            levels = np.geomspace(max(np.nanmin(Z), 1e-12), np.nanmax(Z[np.isfinite(Z)]), 16)
            cs = ax.contourf(A, B, Z, levels=levels, cmap="Greys_r",
                             norm=matplotlib.colors.LogNorm(vmin=levels[0], vmax=levels[-1]))
            ax.contour(A, B, Z, levels=levels, colors="k", linewidths=0.4)
            fig.colorbar(cs, ax=ax, label="E2G (m)", format="%.3g")
            ax.plot(res["optimum"][pa], res["optimum"][pb], "r+", ms=14, mew=2, label="optimum")
            t = res.get("truth")
            if t:
                ax.plot(t[pa], t[pb], "bx", ms=10, mew=2, label="true")
            if pa == "kn":
                ax.set_xscale("log")
            ax.set_xlabel(PARAM_LABELS[pa])
            ax.set_ylabel(PARAM_LABELS[pb])
            others = ", ".join(f"{o} = {res['optimum'][o]:.3g}" for o in PARAMS if o not in (pa, pb))
            ax.set_title(f"E2G, plane ({pa}, {pb}) at {others}", fontsize=9)
            ax.legend(loc="upper right", fontsize=8)
        fig.suptitle(cfg.title or "calibration", fontsize=10)
        fig.tight_layout()
        p = out / f"{stem}_maps.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)
    # the rebounds at the optimum (Fig. 8): centre of the corners and one corner, identified and simulated
    tr = res.get("trajectories") or []
    if tr:
        fig, axes = plt.subplots(len(tr), 3, figsize=(11, 2.4 * len(tr) + 0.6), squeeze=False, sharex="row")
        for m, (t, name) in enumerate(zip(tr, res["impacts"])):
            for a, axis in enumerate("xyz"):
                ax = axes[m, a]
                ci = t["identified"].mean(axis=1)[:, a]
                cs = t["simulated"].mean(axis=1)[:, a]
                ax.plot(t["times"], ci, "-", color="k", lw=1.2, label="identified")
                ax.plot(t["times"], cs, "--", color="C3", lw=1.2, label="simulated")
                ax.plot(t["times"], t["identified"][:, 0, a], "-", color="0.6", lw=0.8)
                ax.plot(t["times"], t["simulated"][:, 0, a], "--", color="C1", lw=0.8)
                ax.set_ylabel(f"{axis} (m)")
                if m == len(tr) - 1:
                    ax.set_xlabel("t after the impact (s)")
                if a == 0:
                    ax.set_title(f"{name}: mean corner distance {np.mean(t['distances']) * 1e3:.2f} mm",
                                 fontsize=8, loc="left")
        axes[0, 2].legend(fontsize=7, loc="best")
        fig.suptitle("rebounds at the optimum: centre of the corners (thick) and corner 0 (thin)", fontsize=9)
        fig.tight_layout()
        p = out / f"{stem}_rebounds.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    # convergence: E2G of every evaluation, by stage
    U, E, St = res["history"].arrays()
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    G = E.sum(axis=1)
    for name, code in STAGES.items():
        m = St == code
        if np.any(m):
            ax.semilogy(np.flatnonzero(m), G[m], ".", ms=3, label=name)
    ax.set_xlabel("evaluation")
    ax.set_ylabel("E2G (m)")
    ax.legend(fontsize=7)
    ax.set_title("E2G of every evaluated contact law", fontsize=9)
    fig.tight_layout()
    p = out / f"{stem}_evaluations.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    written.append(p)
    return written


def _num(p, v):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.3e}" if p == "kn" else f"{v:.3f}"


def table(res: dict, cfg) -> str:
    t = res.get("truth") or {}
    lines = [f"{cfg.title or cfg.source}: {len(res['impacts'])} impacts, E2G = {res['E2G']:.4g} m at the optimum, "
             f"{res['simulations']} simulations, {res['wall']:.1f} s",
             "",
             f"  {'parameter':<10}{'optimum':>11}  {'+- (s.e. over impacts)':<26}{f'{cfg.band:.0%} band (maps)':<25}"
             f"{'rise/10%':>9}  {'true':>10}  verdict"]
    for p in PARAMS:
        s = res["summary"][p]
        if s.get("fixed"):
            lines.append(f"  {p:<10}{_num(p, s['optimum']):>11}  fixed")
            continue
        if s["log"]:
            se = s.get("se_log10", math.nan)
            unc = f"x/ {10 ** se:.3g}" if math.isfinite(se) else "n/a (one impact)"
        else:
            se = s.get("se", math.nan)
            unc = f"+- {se:.3f}" if math.isfinite(se) else "n/a (one impact)"
        bm = s["band_map"]
        if bm:
            band = f"{'' if bm['resolved'] else '<'}[{_num(p, bm['low'])}, {_num(p, bm['high'])}]"
        else:
            band = f"[{_num(p, s['band_local'][0])}, {_num(p, s['band_local'][1])}] (local)"
        verdict = "WEAKLY CONSTRAINED" if s["weak"] else "constrained"
        true = _num(p, t.get(p)) if p in t else ""
        lines.append(f"  {p:<10}{_num(p, s['optimum']):>11}  {unc:<26}{band:<25}{s['rise_10pct']:>9.3f}  "
                     f"{true:>10}  {verdict}")
    lines.append("")
    lines.append("  per impact: " + "; ".join(
        f"{name}: E2 = {e:.4g} m" for name, e in zip(res["impacts"], res["E2_per_impact"])))
    weak = [p for p in PARAMS if not res["summary"][p].get("fixed") and res["summary"][p]["weak"]]
    for p in weak:
        s = res["summary"][p]
        r = s["rise_10pct"]
        how = (f"rises by only {100 * r:.1f} %" if r >= 1e-3 else "does not rise measurably (< 0.1 %)")
        lines.append(f"  {p} is WEAKLY CONSTRAINED by these impacts: E2G {how} for a 10 % change of {p}; "
                     f"values in [{_num(p, s['uncertainty_low'])}, {_num(p, s['uncertainty_high'])}] fit about "
                     "as well (see the maps)")
    lines.append(f"  ('<[a, b]': the {cfg.band:.0%} band is narrower than the map's grid step)")
    return "\n".join(lines)

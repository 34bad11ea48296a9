"""PNG figures of a metrics file (matplotlib, no screen needed).

One file: the deposit map with its outlines (Fig. 12a), the longitudinal
profile with the travel angles (Figs. 9, 12b), the front velocity against the
front position (Figs. 12c, 14c) and the energy budget against time; on a terrain also the
thickness map over the terrain's hillshade and contours, and a section along the flow.  Several
files: the same per case, plus figures comparing the cases (metrics as in
Figs. 13 and 16, outlines, profiles, front velocities).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .maps import DEPOSIT, OUTLIER
from .netcdf import CONTRACT


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _val(ds, name) -> float:
    return float(ds[name].values) if name in ds else math.nan


def _label(ds, fallback: str) -> str:
    t = ds.attrs.get("title", "") or fallback
    return t if len(t) <= 70 else t[:67] + "..."


def _after_release(ds):
    t = ds["time"].values
    rel = ds.attrs.get("release_time_s", 0.0)
    if rel is None or not math.isfinite(rel):
        rel = t[0]
    return t >= rel - 1e-12, rel


def deposit_map(ds, path, name: str = ""):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
    x, z = ds["x"].values, ds["z"].values
    thick = ds["thickness"].values * 1000.0
    cls = ds["cell_class"].values
    shown = np.where(cls > 0, thick, np.nan)
    cell = float(ds.attrs.get("analysis_cell_m", x[1] - x[0] if x.size > 1 else 0.01))
    xe = np.concatenate([x - cell / 2, [x[-1] + cell / 2]])
    ze = np.concatenate([z - cell / 2, [z[-1] + cell / 2]])
    pm = ax.pcolormesh(xe, ze, shown, cmap="viridis", shading="flat")
    fig.colorbar(pm, ax=ax, label="thickness (mm)")
    if (cls == DEPOSIT).any() and x.size > 1 and z.size > 1:
        ax.contour(x, z, (cls == DEPOSIT).astype(float), levels=[0.5], colors="k", linewidths=1.2)
    if (cls == OUTLIER).any() and x.size > 1 and z.size > 1:
        ax.contour(x, z, (cls == OUTLIER).astype(float), levels=[0.5], colors="tab:red", linewidths=0.8)
    R, rear, zmin, zmax = _val(ds, "R"), _val(ds, "x_rear"), _val(ds, "z_min"), _val(ds, "z_max")
    if all(map(math.isfinite, (R, rear, zmin, zmax))):
        ax.plot([rear, R, R, rear, rear], [zmin, zmin, zmax, zmax, zmin], ":", color="0.3", lw=1,
                label="deposit extent (L x W)")
        ax.plot([_val(ds, "R_extreme")] * 2, [zmin, zmax], "--", color="tab:red", lw=0.8,
                label="farthest body (R_extreme)")
    ax.plot(_val(ds, "X_CM"), _val(ds, "Z_CM"), "o", color="w", mec="k", label="centre of mass")
    ax.axvline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("x (m), from the hinge")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal")
    ax.set_title(f"{name or _label(ds, 'deposit')}\nL = {_val(ds, 'L'):.3f} m, R = {R:.3f} m, "
                 f"W = {_val(ds, 'W'):.3f} m, H = {_val(ds, 'H') * 1000:.1f} mm", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    _save(plt, fig, path)


def _save(plt, fig, path):
    """Lay out, write the PNG and free the figure."""
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def profile(ds, path, name: str = ""):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=120)
    x = ds["x"].values
    surf = ds["profile_surface_axis"].values
    top = ds["profile_top"].values
    axis_top = ds["profile_top_axis"].values
    ax.plot(x, surf, color="0.3", lw=1.5, label="supporting surface (z = 0)")
    base = np.where(np.isfinite(surf), surf, 0.0)
    ok = np.isfinite(top)
    ax.fill_between(x, base, np.where(ok, top, base), where=ok, color="tan", alpha=0.8,
                    label="deposit: highest point over z")
    ax.plot(x, axis_top, color="saddlebrown", lw=0.8, label="deposit on the axis z = 0")
    x0, y0 = _val(ds, "x_cm_initial"), _val(ds, "y_cm_initial")
    xc, yc = _val(ds, "X_CM"), _val(ds, "Y_CM")
    xr, yr = _val(ds, "x_release"), _val(ds, "y_release")
    R, yf = _val(ds, "R"), _val(ds, "y_front")
    if all(map(math.isfinite, (x0, y0, xc, yc))):
        ax.plot([x0, xc], [y0, yc], "-o", color="tab:blue", ms=3,
                label=f"phi_CM = {_val(ds, 'phi_CM'):.1f} deg")
    if all(map(math.isfinite, (xr, yr, R, yf))):
        ax.plot([xr, R], [yr, yf], "-o", color="tab:orange", ms=3,
                label=f"phi_app = {_val(ds, 'phi_app'):.1f} deg")
    if "surface_long" in ds:
        ax.plot(ds["x_long"].values, ds["surface_long"].values, color="0.6", lw=0.8, ls="--",
                label="supporting surface, upstream")
    ax.set_xlabel("x (m), from the hinge")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{name or _label(ds, 'profile')}\nlongitudinal outline; H = {_val(ds, 'H') * 1000:.1f} mm, "
                 f"X_CM = {xc:.3f} m", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    _save(plt, fig, path)


def front_velocity(ds, path, name: str = ""):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    sel, rel = _after_release(ds)
    fx = ds["front_x"].values[sel]
    ax.plot(fx, ds["front_velocity"].values[sel], ".-", color="tab:blue", lw=0.6, ms=3, alpha=0.7,
            label="d front_x / dt (local fit over 5 snapshots)")
    ax.plot(fx, ds["front_material_velocity"].values[sel], "-", color="tab:green", lw=1.2,
            label="velocity of the bodies at the front")
    ax.axvline(0.0, color="0.5", lw=0.8)
    ax.axhline(0.0, color="0.8", lw=0.6)
    ax.set_xlabel("mass-front position x (m), from the hinge")
    ax.set_ylabel("mass-front velocity (m/s)")
    ax.set_title(f"{name or _label(ds, 'front')}\nafter the release at t = {rel:.3g} s", fontsize=9)
    ax.legend(fontsize=7)
    _save(plt, fig, path)


def energy(ds, path, name: str = ""):
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), dpi=120, sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    t_all = ds["time"].values
    rel = ds.attrs.get("release_time_s", t_all[0])
    if rel is None or not math.isfinite(rel):
        rel = t_all[0]
    # the row at the release belongs to the stage before it (recorded before gravity and the
    # law changed): the budget after the release starts from it for what accumulates
    i0 = int(np.flatnonzero(t_all <= rel + 1e-12)[-1]) if (t_all <= rel + 1e-12).any() else 0
    sel = np.arange(t_all.shape[0]) > i0 if rel > t_all[0] else np.ones(t_all.shape[0], bool)
    t = np.concatenate([[t_all[i0]], t_all[sel]]) if rel > t_all[0] else t_all

    def series(var, base=True):
        v = ds[var].values
        vals = v[sel]
        if rel > t_all[0]:
            vals = np.concatenate([[v[i0]], vals])
        return vals - (v[i0] if base else 0.0)

    released = ds["energy_potential_released"].values if "energy_potential_released" in ds else None
    if released is not None:
        r = released[sel]
        r = np.concatenate([[0.0], r]) if rel > t_all[0] else r
        ax.plot(t, r, color="k", lw=1.5, label="potential energy released")
    ax.plot(t, series("energy_kinetic", base=False), color="tab:red", label="kinetic")
    el = series("energy_elastic_body_body", base=False) + series("energy_elastic_body_support", base=False)
    ax.plot(t, el, color="tab:purple", label="elastic")
    for var, style, label in (("energy_dissipated_collision_body_body", ("tab:blue", "-"), "collisions, body-body"),
                              ("energy_dissipated_collision_body_support", ("tab:blue", "--"),
                               "collisions, body-support"),
                              ("energy_dissipated_friction_body_body", ("tab:green", "-"), "friction, body-body"),
                              ("energy_dissipated_friction_body_support", ("tab:green", "--"),
                               "friction, body-support")):
        ax.plot(t, series(var), color=style[0], ls=style[1], label=f"dissipated by {label}")
    ax.set_ylabel("energy (J), since the release")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"{name or _label(ds, 'energy')}\nenergy budget after the release at t = {rel:.3g} s", fontsize=9)
    ax2.plot(t_all[sel], ds["energy_closure_error"].values[sel], color="k", lw=1)
    ax2.set_ylabel("closure error (J)")
    ax2.set_xlabel("time (s)")
    _save(plt, fig, path)


def hillshade(elevation: np.ndarray, dx: float, dy: float, azimuth: float = 315.0, altitude: float = 45.0):
    """Shading in [0, 1] of an elevation map whose rows run north to south (cell sizes dx
    along the easting, dy along the northing), lit from `azimuth` (degrees clockwise from
    north) at `altitude` above the horizon; NaN where the elevation is."""
    z = np.asarray(elevation, float)
    if z.shape[0] < 2 or z.shape[1] < 2:
        return np.full(z.shape, np.nan)
    dz_drow, dz_de = np.gradient(z, dy, dx)
    dz_dn = -dz_drow
    az, alt = math.radians(azimuth), math.radians(altitude)
    light = np.array([math.cos(alt) * math.sin(az), math.cos(alt) * math.cos(az), math.sin(alt)])
    norm = np.sqrt(dz_de ** 2 + dz_dn ** 2 + 1.0)
    return np.clip((-dz_de * light[0] - dz_dn * light[1] + light[2]) / norm, 0.0, 1.0)


def terrain_map(ds, path, name: str = ""):
    """The thickness map over the terrain's hillshade and contours (map coordinates), with
    the deposit's outline, the top of the source, the farthest point, the centres of mass and
    the flow direction."""
    plt = _plt()
    E, N = ds["easting"].values, ds["northing"].values
    a = ds.attrs
    dx, dy = float(a.get("terrain_map_dx", 1.0)), float(a.get("terrain_map_dy", 1.0))
    z0 = float(np.asarray(a.get("terrain_map_origin", [0.0, 0.0, 0.0]))[1])
    ground = ds["terrain_ground"].values + z0
    thick = ds["terrain_thickness"].values
    extent = [E[0] - dx / 2, E[-1] + dx / 2, N[-1] - dy / 2, N[0] + dy / 2]
    fig, ax = plt.subplots(figsize=(8, 7), dpi=120)
    ax.imshow(hillshade(ground, dx, dy), cmap="gray", vmin=0, vmax=1, origin="upper", extent=extent,
              interpolation="nearest")
    ok = np.isfinite(ground)
    if ok.sum() > 4 and np.nanmax(ground) > np.nanmin(ground) and E.size > 1 and N.size > 1:
        cs = ax.contour(E, N, ground, levels=10, colors="0.25", linewidths=0.5)
        ax.clabel(cs, fontsize=6, fmt="%.4g")
    H = float(np.nanmax(thick)) if np.isfinite(thick).any() else 0.0
    scale, unit = (1000.0, "mm") if H < 1.0 else (1.0, "m")
    shown = np.ma.masked_where(~(thick > 0), thick * scale)
    im = ax.imshow(shown, cmap="viridis", origin="upper", extent=extent, interpolation="nearest", alpha=0.9)
    fig.colorbar(im, ax=ax, label=f"thickness above the ground ({unit})", shrink=0.8)
    if (thick > 0).any() and E.size > 1 and N.size > 1:
        ax.contour(E, N, (thick > 0).astype(float), levels=[0.5], colors="k", linewidths=1.0)
    pt = {k: (_val(ds, f"{k}_easting"), _val(ds, f"{k}_northing")) for k in ("release", "far", "cm", "cm_initial")}
    if all(map(math.isfinite, pt["release"] + pt["far"])):
        ax.plot(*zip(pt["release"], pt["far"]), "--", color="tab:orange", lw=1,
                label=f"R = {_val(ds, 'R'):.4g} m, phi_app = {_val(ds, 'phi_app'):.1f} deg")
        ax.plot(*pt["release"], "^", color="tab:orange", mec="k", label="top of the source")
        ax.plot(*pt["far"], "X", color="tab:red", mec="k", label="farthest point")
    if all(map(math.isfinite, pt["cm_initial"] + pt["cm"])):
        ax.annotate("", xy=pt["cm"], xytext=pt["cm_initial"],
                    arrowprops=dict(arrowstyle="->", color="tab:blue", lw=1.5))
        ax.plot(*pt["cm_initial"], "o", color="w", mec="tab:blue", label="centre of mass at the release")
        ax.plot(*pt["cm"], "o", color="tab:blue", mec="k",
                label=f"centre of mass, phi_CM = {_val(ds, 'phi_CM'):.1f} deg")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("easting (m)")
    ax.set_ylabel("northing (m)")
    ax.set_aspect("equal")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.set_title(f"{name or _label(ds, 'deposit on the terrain')}\nL = {_val(ds, 'L'):.4g} m, "
                 f"W = {_val(ds, 'W'):.4g} m along / across the flow (azimuth "
                 f"{_val(ds, 'flow_azimuth'):.0f} deg), H = {_val(ds, 'map_H') * scale:.3g} {unit}", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    _save(plt, fig, path)


def terrain_profile(ds, path, name: str = ""):
    """The ground and the deposit's top along the line from the top of the source through the
    farthest point (nearest map cells), with the lines of phi_app and phi_CM."""
    plt = _plt()
    a = ds.attrs
    E, N = ds["easting"].values, ds["northing"].values
    dx, dy = float(a.get("terrain_map_dx", 1.0)), float(a.get("terrain_map_dy", 1.0))
    z0 = float(np.asarray(a.get("terrain_map_origin", [0.0, 0.0, 0.0]))[1])
    e0, n0 = _val(ds, "release_easting"), _val(ds, "release_northing")
    e1, n1 = _val(ds, "far_easting"), _val(ds, "far_northing")
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=120)
    if all(map(math.isfinite, (e0, n0, e1, n1))) and (e1 != e0 or n1 != n0):
        length = math.hypot(e1 - e0, n1 - n0)
        ue, un = (e1 - e0) / length, (n1 - n0) / length
        s = np.arange(-0.1 * length, 1.15 * length, 0.5 * min(dx, dy))
        pe, pn = e0 + s * ue, n0 + s * un
        c = np.rint((pe - E[0]) / dx).astype(int)
        r = np.rint((N[0] - pn) / dy).astype(int)
        inside = (c >= 0) & (c < E.size) & (r >= 0) & (r < N.size)
        g = np.full(s.shape, np.nan)
        top = np.full(s.shape, np.nan)
        g[inside] = ds["terrain_ground"].values[r[inside], c[inside]] + z0
        top[inside] = ds["terrain_top"].values[r[inside], c[inside]] + z0
        ax.plot(s, g, color="0.3", lw=1.2, label="ground")
        okt = np.isfinite(top) & np.isfinite(g)
        ax.fill_between(s, g, np.where(okt, top, g), where=okt, color="tan", alpha=0.9,
                        label="deposit (highest point of the cell)")
        ax.plot([0, _val(ds, "R")], [_val(ds, "release_elevation"), _val(ds, "far_elevation")], "-o",
                color="tab:orange", ms=3, label=f"phi_app = {_val(ds, 'phi_app'):.1f} deg")
        ce0, cn0 = _val(ds, "cm_initial_easting"), _val(ds, "cm_initial_northing")
        ce, cn = _val(ds, "cm_easting"), _val(ds, "cm_northing")
        if all(map(math.isfinite, (ce0, cn0, ce, cn))):
            s0 = (ce0 - e0) * ue + (cn0 - n0) * un
            s1 = (ce - e0) * ue + (cn - n0) * un
            ax.plot([s0, s1], [_val(ds, "cm_initial_elevation"), _val(ds, "cm_elevation")], "-o",
                    color="tab:blue", ms=3, label=f"phi_CM = {_val(ds, 'phi_CM'):.1f} deg (projected)")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.set_xlabel("horizontal distance from the top of the source, towards the farthest point (m)")
    ax.set_ylabel("elevation (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{name or _label(ds, 'profile')}\nsection from the top of the source through the farthest "
                 f"point", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    _save(plt, fig, path)


FIGURES = {"deposit_map": deposit_map, "profile": profile, "front_velocity": front_velocity, "energy": energy,
           "terrain_map": terrain_map, "terrain_profile": terrain_profile}


def case_figures(ds, outdir, stem: str) -> list:
    """The figures of one metrics file: <outdir>/<stem>_<figure>.png."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    written = []
    for fig, fn in FIGURES.items():
        needs = {"deposit_map": "thickness", "profile": "profile_top", "front_velocity": "front_x",
                 "energy": "energy_total", "terrain_map": "terrain_thickness",
                 "terrain_profile": "terrain_thickness"}[fig]
        if needs not in ds:
            continue
        p = outdir / f"{stem}_{fig}.png"
        fn(ds, p, stem)
        written.append(p)
    return written


def compare_figures(datasets: dict, outdir) -> list:
    """Figures comparing several cases ({name: Dataset}): metrics, outlines, profiles, fronts."""
    plt = _plt()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    names = list(datasets)
    written = []
    # metrics (Figs. 13 and 16)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), dpi=120, gridspec_kw={"width_ratios": [5, 2]})
    lengths = [m for m in CONTRACT if not m.startswith("phi")]
    angles = [m for m in CONTRACT if m.startswith("phi")]
    w = 0.8 / max(1, len(names))
    for j, n in enumerate(names):
        ds = datasets[n]
        a1.bar(np.arange(len(lengths)) + j * w, [_val(ds, m) for m in lengths], w, label=n)
        a2.bar(np.arange(len(angles)) + j * w, [_val(ds, m) for m in angles], w, label=n)
    a1.set_xticks(np.arange(len(lengths)) + 0.4 - w / 2, lengths)
    a2.set_xticks(np.arange(len(angles)) + 0.4 - w / 2, angles)
    a1.set_ylabel("m")
    a2.set_ylabel("degree")
    a1.legend(fontsize=7)
    fig.suptitle("deposit metrics (Fig. 9 definitions)", fontsize=10)
    fig.tight_layout()
    p = outdir / "compare_metrics.png"
    fig.savefig(p)
    plt.close(fig)
    written.append(p)
    # plan outlines and longitudinal profiles
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 8), dpi=120)
    for n in names:
        ds = datasets[n]
        if "outline_z_min" not in ds:
            continue
        x = ds["x"].values
        zmax, zmin = ds["outline_z_max"].values, ds["outline_z_min"].values
        ok = np.isfinite(zmax) & np.isfinite(zmin)
        xs = x[ok]
        # closed plan outline: the +z edge downstream, the -z edge back upstream
        line, = a1.plot(np.concatenate([xs, xs[::-1], xs[:1]]),
                        np.concatenate([zmax[ok], zmin[ok][::-1], zmax[ok][:1]]), label=n)
        a2.plot(x, ds["profile_top"].values, color=line.get_color(), label=n)
        a2.plot(x, ds["profile_surface_axis"].values, color="0.4", lw=0.6)
    a1.set_xlabel("x (m)")
    a1.set_ylabel("z (m)")
    a1.set_aspect("equal", adjustable="datalim")
    a1.set_title("plan outlines", fontsize=9)
    a1.legend(fontsize=7)
    a2.set_xlabel("x (m)")
    a2.set_ylabel("y (m)")
    a2.set_title("longitudinal outlines (highest point over z)", fontsize=9)
    fig.tight_layout()
    p = outdir / "compare_outlines.png"
    fig.savefig(p)
    plt.close(fig)
    written.append(p)
    # front velocities
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for n in names:
        ds = datasets[n]
        if "front_x" not in ds:
            continue
        sel, _ = _after_release(ds)
        ax.plot(ds["front_x"].values[sel], ds["front_material_velocity"].values[sel], label=n)
    ax.axvline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("mass-front position x (m)")
    ax.set_ylabel("velocity of the bodies at the front (m/s)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = outdir / "compare_front_velocity.png"
    fig.savefig(p)
    plt.close(fig)
    written.append(p)
    return written

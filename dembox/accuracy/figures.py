"""The figure of an accuracy study: error against wall time (log-log), and against the swept value."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .measures import DEPOSIT_METRICS


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _positive(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    return x[ok], y[ok], ok


def _label(ds, i) -> str:
    v = float(ds["value"].values[i])
    mode = ds.attrs.get("swept", "")
    if mode.startswith("--dt-fraction"):
        return f"{v:g}"
    if mode.startswith("--kn"):
        return f"{v:.0e}"
    return f"{v:.1e}"


def _readable_log_axis(axis, values):
    """Ticks written as plain numbers: at 1, 2, 5 x 10^k over a narrow range (legible), at 10^k over more
    than two decades."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    v = np.asarray(values, float)
    v = v[np.isfinite(v) & (v > 0)]
    span = float(np.log10(v.max() / v.min())) if v.size > 1 else 0.0
    if span > 2.0:
        subs = (1.0,)
    elif span > 0.7:
        subs = (1.0, 2.0, 5.0)
    else:
        subs = (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0)
    axis.set_major_locator(LogLocator(base=10.0, subs=subs))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def study_figure(ds, path) -> Path:
    """Write the PNG of a study's Dataset (dembox.accuracy.study.collect) to `path`."""
    plt = _plt()
    path = Path(path)
    measure = ds.attrs["measure"]
    swept = ds.attrs.get("swept", "")
    kn_study = swept.startswith("--kn")
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.6), dpi=120)
    wall = ds["wall_time"].values
    err = ds["error"].values
    ref = np.asarray(ds["is_reference"].values, bool)
    eu = ds["error"].attrs.get("units", "1")
    ylabel = {"restitution": "relative error of the restitution |e - en2| / en2",
              "trajectory": "RMS corner distance to the reference (m)",
              "deposit": "RMS relative difference of the deposit metrics"}.get(measure, f"error ({eu})")
    x, y, ok = _positive(wall, np.where(ref, np.nan, err))
    ax.loglog(x, y, "o-", color="k", lw=0.8, label="runs: wall time of the simulation")
    for name, style, label in (("cpu_time", dict(marker="s", ms=4, color="tab:blue", mfc="none"),
                                 "the same runs: CPU time of the process"),
                                ("stepping_time", dict(marker="o", ms=5, color="0.55", mfc="none"),
                                 "the same runs: time stepping alone (wall)")):
        if name in ds:
            xs, ys, _ = _positive(ds[name].values, np.where(ref, np.nan, err))
            if ys.size:
                ax.loglog(xs, ys, ls="none", label=label, **style)
    for i in np.flatnonzero(ok):
        ax.annotate(_label(ds, i), (wall[i], err[i]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    if ref.any():
        i = int(np.flatnonzero(ref)[0])
        ax.axvline(wall[i], color="0.6", ls=":", lw=1)
        ax.annotate(f"reference ({_label(ds, i)})", (wall[i], 0.0), xycoords=("data", "axes fraction"),
                    xytext=(-4, 4), textcoords="offset points", ha="right", fontsize=8, color="0.4")
    if measure == "deposit" and "seed_relative_spread" in ds:
        s = float(ds["seed_relative_spread"])
        if math.isfinite(s) and s > 0:
            ax.axhline(s, color="tab:red", ls="--", lw=1,
                       label=f"spread over {ds.sizes['seed']} seeds ({ds.attrs.get('seeds_at', '')})")
    if measure == "trajectory" and "interpolation_error" in ds:
        xi, yi, _ = _positive(wall, np.where(ref, np.nan, ds["interpolation_error"].values))
        if yi.size:
            ax.loglog(xi, yi, "x", color="tab:gray", label="interpolation error (estimate)")
    _readable_log_axis(ax.xaxis, np.concatenate([wall] + [ds[k].values for k in ("cpu_time", "stepping_time")
                                                          if k in ds]))
    ax.set_xlabel("wall time of the run (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{ds.attrs.get('swept', '').split(':')[0]}: error against cost", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    # right: against the swept value
    if kn_study:
        xv, xlabel = ds["value"].values, "kn (N/m)"
    else:
        xv, xlabel = ds["dt"].values, "time step dt (s)"
    if measure == "deposit":
        per = "_error_in_spreads" if "seed" in ds.coords else "_error"
        for name in DEPOSIT_METRICS:
            v = ds[f"{name}{per}"].values
            if per == "_error":
                refval = float(ds[name].values[ref][0]) if ref.any() else math.nan
                v = v / abs(refval) if refval else v
            xx, yy, _ = _positive(xv, np.where(ref, np.nan, v))
            bx.loglog(xx, yy, "o-", ms=4, lw=1, label=name)
        if per == "_error_in_spreads":
            bx.axhline(1.0, color="tab:red", ls="--", lw=1, label="one seed standard deviation")
            bx.set_ylabel("|m - m_ref| / seed standard deviation")
        else:
            bx.set_ylabel("|m - m_ref| / |m_ref|")
        bx.legend(fontsize=7, ncol=2, loc="best")
    else:
        xx, yy, _ = _positive(xv, np.where(ref, np.nan, err))
        bx.loglog(xx, yy, "o-", color="k")
        bx.set_ylabel(ylabel)
        if "observed_order" in ds and math.isfinite(float(ds["observed_order"])) and xx.size >= 2:
            p = float(ds["observed_order"])
            c = np.exp(np.mean(np.log(yy) - p * np.log(xx)))
            xs = np.array([xx.min(), xx.max()])
            bx.loglog(xs, c * xs ** p, "--", color="tab:blue", lw=1, label=f"slope {p:.2f}")
            bx.legend(fontsize=8)
    _readable_log_axis(bx.yaxis, [v for line in bx.get_lines() for v in np.asarray(line.get_ydata(), float)])
    _readable_log_axis(ax.yaxis, [v for line in ax.get_lines() for v in np.asarray(line.get_ydata(), float)])
    _readable_log_axis(bx.xaxis, xv)
    bx.set_xlabel(xlabel)
    bx.set_title("error against " + ("the stiffness" if kn_study else "the time step"), fontsize=10)
    bx.grid(True, which="both", alpha=0.3)
    title = ds.attrs.get("title", "")
    fig.suptitle(title if len(title) <= 110 else title[:107] + "...", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path

"""Figures of an identification: synchronisation (Fig. 5) and the fitted coordinates (Fig. 18)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .tracks import CAMERA_AXES

AXIS = "xyz"


def identification_figures(res, tracks, outdir, stem: str) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    g = res.kinematics.gravity[1]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, cam in zip(axes, (1, 2)):
        p = res.parabolas[cam]
        t = p.times - p.impact_time
        ax.plot(t, p.centre[:, 1], ".", ms=2, color="0.4", label="mean of the points")
        for side, colour in (("before", "C0"), ("after", "C3")):
            a, b = getattr(p, side)
            tt = np.linspace(t.min(), 0.02, 100) if side == "before" else np.linspace(-0.02, t.max(), 100)
            ax.plot(tt, a + b * tt + 0.5 * g * tt * tt, "-", color=colour, lw=1, label=f"parabola {side}")
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_xlabel(f"t - {p.impact_time:.5f} s (camera {cam} clock)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"camera {cam}: impact at the parabolas' intersection", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / f"{stem}_sync.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)

    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    for col, cam in enumerate((1, 2)):
        for row, (label, k) in enumerate((("horizontal", 0), ("vertical", 1))):
            ax = axes[row, col]
            for pi in tracks.points_of(cam):
                sel = (tracks.camera == cam) & (tracks.point == pi)
                order = np.argsort(res.taus[sel])
                tt = res.taus[sel][order]
                ax.plot(tt, tracks.coords[sel][order, k], ".", ms=2)
                ax.plot(tt, res.model[sel][order, k], "-", lw=0.8, color="k")
            ax.set_ylabel(f"{AXIS[CAMERA_AXES[cam][k]]} (m), camera {cam}")
            if row == 1:
                ax.set_xlabel("t (s), from the impact")
    axes[0, 0].set_title("measured (dots) and E1 optimum (lines)", fontsize=9)
    fig.tight_layout()
    path = out / f"{stem}_fit.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    return written

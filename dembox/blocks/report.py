"""The lines `dembox check` prints for the shapes of a scenario that come from files or
generators (docs/shapes.md): vertex count, volume, inertia, what reading did."""
from __future__ import annotations

import math


def shape_report(scenario, model=None) -> list[str]:
    """Lines about every [shapes.<name>] of type mesh, points, rockable or random_rock
    (model: the built Model, whose shapes are then shown; else they are built here)."""
    from ..scenario.fill_lattice import shape_of

    lines = []
    for name, spec in scenario.shapes.items():
        if spec.source is None:
            continue
        where = f" {spec.file}" if spec.file else ""
        if not spec.loaded:
            lines.append(f"shape '{name}': {spec.source}{where} (file not read)")
            continue
        s = model.shapes[name] if model is not None and name in model.shapes else shape_of(spec)
        d_eq = (6.0 * s.volume / math.pi) ** (1.0 / 3.0)
        inertia = ", ".join(f"{x:.4g}" for x in s.inertia_unit)
        lines.append(f"shape '{name}': {spec.source}{where} -> {s.kind}, {s.nv} core vertices, {s.nf} faces, "
                     f"r = {s.radius:g} m, volume {s.volume:.6g} m3 (equivalent diameter {d_eq:.4g} m), "
                     f"principal inertia per density [{inertia}] m5")
        for note in spec.notes:
            lines.append(f"  {note}")
        for w in spec.warnings:
            lines.append(f"  warning: {w}")
    return lines

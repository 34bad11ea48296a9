"""Scenes on terrain surfaces for the tests: a scenario's rectangle supports swapped for
triangulated surfaces (TerrainSurface records made here, without files)."""
from __future__ import annotations

import dataclasses

import numpy as np

from dembox.terrain import TerrainSurface


def surface(name, vertices, triangles, radius, material="forex"):
    """A TerrainSurface from arrays (triangles turned to face up, +y, where they face down)."""
    v = np.ascontiguousarray(np.asarray(vertices, float))
    t = np.ascontiguousarray(np.asarray(triangles, np.int64))
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    down = n[:, 1] < 0
    t[down] = t[down][:, ::-1]
    return TerrainSurface(name=name, kind="mesh", vertices=v, triangles=t, material=np.zeros(t.shape[0], np.int64),
                          materials=(material,), radius=float(radius), source="<test>", sha256="")


def with_surface(scenario, support_name, surf):
    """The scenario with the support of this name replaced by a terrain support of surf."""
    sups = tuple(dataclasses.replace(s, type="mesh", surface=surf, radius=surf.radius) if s.name == support_name
                 else s for s in scenario.supports)
    return dataclasses.replace(scenario, supports=sups)


def rectangle_as_triangles(origin, u, v, nu=1, nv=1, jitter=0.0, seed=0):
    """The rectangle origin + s u + t v as a grid of nu x nv quads, two triangles each, with
    the interior grid points moved within the plane by jitter (fraction of a cell) and each
    quad's diagonal chosen at random: randomly shaped triangles of one plane."""
    rng = np.random.default_rng(seed)
    o, u, v = (np.asarray(x, float) for x in (origin, u, v))
    s = np.linspace(0.0, 1.0, nu + 1)
    t = np.linspace(0.0, 1.0, nv + 1)
    S, T = np.meshgrid(s, t, indexing="ij")
    if jitter:
        inner = (S > 0) & (S < 1) & (T > 0) & (T < 1)
        S = S + np.where(inner, rng.uniform(-jitter, jitter, S.shape) / nu, 0.0)
        T = T + np.where(inner, rng.uniform(-jitter, jitter, T.shape) / nv, 0.0)
    P = o + S.reshape(-1, 1) * u + T.reshape(-1, 1) * v
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    flip = rng.random(a.shape[0]) < 0.5 if jitter else np.zeros(a.shape[0], bool)
    t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    return P, np.concatenate([t1, t2])

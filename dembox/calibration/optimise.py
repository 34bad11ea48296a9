"""Minimising E2G (Eq. 6) over the contact law (en2, mu, kn, kt_kn), its uncertainty and maps.

The search runs in normalised coordinates u in [0, 1] per parameter (kn on a log scale),
each stage a batch of simulations run together on the Dask study (so the order in which
workers finish never matters):

1. **Latin hypercube** of ``samples`` points over the search box (scipy.stats.qmc, seeded).
2. **Pattern search** (compass search) from the best of them: the 2 d points at +-step
   along each free axis; move to the best if it lowers E2G, else halve the step; stop
   below ``min_step`` (1/256 of the range by default: 0.0035 in en2).
3. **Local design** around the optimum: a face-centred central composite design of
   half-width ``design`` (25 points for 4 parameters). Quadratic response surfaces are
   fitted to E2G and to each impact's E2 on it (and on the evaluated points nearby);
   the minimum of E2G's surface is evaluated and kept if it is lower.
4. **Maps** (Fig. 7): E2G on a ``map_points`` x ``map_points`` grid over the search
   ranges of the planes (en2, mu) at the optimal (kn, kt_kn) and (kn, kt_kn) at the
   optimal (en2, mu).

Uncertainty (docs/calibration.md):

* ``uncertainty``: the standard error of the optimum over the impacts: each impact's own
  optimum (the minimum of its quadratic surface within twice the design box), their
  standard deviation / sqrt(number of impacts). This is the paper's point of view: the
  optimal parameters differ from one impact to another, and the global optimum averages
  over diverse impacts.
* ``band``: the range along which the profile of E2G (minimised over the other
  parameters) stays within ``band`` (5 %) of its minimum, from the quadratic surface
  (``band_local``) and from the maps (``band_map``: the whole search range is seen).
* ``rise_10pct``: how much E2G rises (relative) when the parameter alone changes by
  10 % of its value, from the quadratic surface.
* a parameter is **weakly constrained** when E2G rises by less than 10 % for a 10 %
  change, or when its map band covers half of its search range or more.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from .config import PARAMS, CalibrationConfig
from .objective import case_definition, impact_task, prepared

STAGES = {"sample": 0, "pattern": 1, "design": 2, "refine": 3, "map_en2_mu": 4, "map_kn_kt_kn": 5}
WEAK_RISE = 0.10
WEAK_BAND_FRACTION = 0.5


@dataclass
class History:
    U: list = field(default_factory=list)          # (d_all,) normalised points
    E: list = field(default_factory=list)          # (n_impacts,) E2 per impact
    stage: list = field(default_factory=list)

    def arrays(self):
        return np.array(self.U), np.array(self.E), np.array(self.stage)


def _round_u(u):
    return np.round(np.asarray(u, float), 12)


class Evaluator:
    def __init__(self, cfg: CalibrationConfig, study, cases):
        self.cfg = cfg
        self.study = study
        self.cases = cases
        self.history = History()
        self.ranges = [cfg.ranges[p] for p in PARAMS]

    def params(self, u) -> dict:
        return {p: float(f"{r.from_unit(x):.12g}") for p, r, x in zip(PARAMS, self.ranges, u)}

    def __call__(self, points, stage: str) -> np.ndarray:
        """E2 (n_points, n_impacts) at the normalised points."""
        points = [_round_u(u) for u in points]
        payloads = [{"case": c, "params": self.params(u)} for u in points for c in self.cases]
        res = self.study.map(impact_task, payloads, label=stage)
        E = np.array([r["E2"] for r in res], float).reshape(len(points), len(self.cases))
        for u, e in zip(points, E):
            self.history.U.append(u)
            self.history.E.append(e)
            self.history.stage.append(STAGES[stage])
        return E


def _features(D):
    """Quadratic features of displacements D (n, d): 1, D_k, D_k D_l (k <= l)."""
    n, d = D.shape
    cols = [np.ones(n)] + [D[:, k] for k in range(d)]
    for k in range(d):
        for m in range(k, d):
            cols.append(D[:, k] * D[:, m])
    return np.column_stack(cols)


def _local_fit(ev, free, x, h):
    """Quadratic surface of E2G (summed over impacts) through the evaluations within 2 h
    of x (free coordinates), and the box [lo, hi] of steps from x it is trusted in.

    Returns (c, g, H, lo, hi, U, Eh, Uf, near): the surface, its box, and the
    evaluation history it was fitted on (all points U, their per-impact errors
    Eh, free coordinates Uf, and the mask of those used)."""
    U, Eh, _ = ev.history.arrays()
    Uf = U[:, free]
    near = np.max(np.abs(Uf - x), axis=1) <= 2.0 * h + 1e-12
    c, g, H = _quadratic(Uf[near] - x, Eh[near].sum(axis=1))
    lo = np.maximum(-2.0 * h, -x)
    hi = np.minimum(2.0 * h, 1.0 - x)
    return c, g, H, lo, hi, U, Eh, Uf, near


def _quadratic(D, y):
    """Fit y ~ c + g.D + D.H.D / 2 (least squares); returns (c, g, H)."""
    n, d = D.shape
    F = _features(D)
    coef, *_ = np.linalg.lstsq(F, y, rcond=None)
    c = coef[0]
    g = coef[1:1 + d]
    H = np.zeros((d, d))
    k = 1 + d
    for a in range(d):
        for b in range(a, d):
            if a == b:
                H[a, a] = 2.0 * coef[k]
            else:
                H[a, b] = H[b, a] = coef[k]
            k += 1
    return float(c), g, H


def _box_min(c, g, H, lo, hi):
    """Minimum of the quadratic within the box [lo, hi] (displacements)."""
    f = (lambda x: c + g @ x + 0.5 * x @ H @ x)
    jac = (lambda x: g + H @ x)
    x0 = np.clip(np.zeros_like(g), lo, hi)
    r = minimize(f, x0, jac=jac, method="L-BFGS-B", bounds=list(zip(lo, hi)))
    return r.x, float(r.fun)


def _ccd(d, h):
    """Face-centred central composite design: 2^d corners, 2 d axial points, the centre."""
    pts = [np.zeros(d)]
    for k in range(d):
        for s in (-1.0, 1.0):
            e = np.zeros(d)
            e[k] = s * h
            pts.append(e)
    for m in range(2 ** d):
        pts.append(np.array([h if (m >> k) & 1 else -h for k in range(d)]))
    return pts


def _band(values, profile, level):
    """Interval of values where profile <= level (the connected part around the minimum). When
    only the minimum's grid point qualifies, the band is narrower than the grid: its neighbours
    bound it. Returns (low, high, at the low end of the range, at the high end, resolved)."""
    i = int(np.argmin(profile))
    a = b = i
    while a > 0 and profile[a - 1] <= level:
        a -= 1
    while b < len(profile) - 1 and profile[b + 1] <= level:
        b += 1
    resolved = b > a
    if not resolved:
        a, b = max(0, i - 1), min(len(profile) - 1, i + 1)
    return float(values[a]), float(values[b]), a == 0, b == len(profile) - 1, resolved


def calibrate(cfg: CalibrationConfig, study, log=None) -> dict:
    """Run the four stages; everything the report and the NetCDF file need."""
    t_start = time.perf_counter()
    say = log or (lambda s: None)
    cases = [case_definition(im.name, im.kinematics, cfg.block_material, cfg.block_density, im.target,
                             horizon=cfg.horizon, clearance=cfg.clearance, dt_safety=cfg.dt_safety)
             for im in cfg.impacts]
    ev = Evaluator(cfg, study, cases)
    free = [k for k, p in enumerate(PARAMS) if cfg.ranges[p].fixed is None]
    d = len(free)
    base = np.full(len(PARAMS), 0.5)

    def embed(v):
        u = base.copy()
        u[free] = v
        return u

    # 1. Latin hypercube
    sampler = qmc.LatinHypercube(d=d, seed=cfg.seed)
    S = sampler.random(cfg.samples)
    E = ev([embed(s) for s in S], "sample")
    G = E.sum(axis=1)
    i = int(np.argmin(G))
    x, fx = S[i].copy(), float(G[i])
    say(f"  sampling: {cfg.samples} points x {len(cases)} impacts, best E2G = {fx:.4g} m at "
        f"{_fmt(ev.params(embed(x)))}")

    # 2. pattern search
    step = cfg.step
    it = 0
    while step >= cfg.min_step and it < cfg.max_iterations:
        it += 1
        cand = []
        for k in range(d):
            for s in (-1.0, 1.0):
                y = x.copy()
                y[k] = min(1.0, max(0.0, y[k] + s * step))
                if not np.allclose(y, x) and not any(np.allclose(y, c) for c in cand):
                    cand.append(y)
        Ec = ev([embed(c) for c in cand], "pattern").sum(axis=1)
        j = int(np.argmin(Ec))
        if Ec[j] < fx * (1.0 - 1e-9):
            x, fx = cand[j].copy(), float(Ec[j])
        else:
            step *= 0.5
    say(f"  pattern search: {it} iterations, E2G = {fx:.4g} m at {_fmt(ev.params(embed(x)))}")

    # 3. local design and quadratic surfaces
    h = cfg.design
    design = [np.clip(x + p, 0.0, 1.0) for p in _ccd(d, h)]
    ev([embed(p) for p in design], "design")
    c, g, H, lo, hi, U, Eh, Uf, near = _local_fit(ev, free, x, h)
    dq, fq = _box_min(c, g, H, lo, hi)
    uq = np.clip(x + dq, 0.0, 1.0)
    Eq = ev([embed(uq)], "refine").sum(axis=1)[0]
    if Eq < fx:
        x_best, f_best = uq, float(Eq)
    else:
        x_best, f_best = x, fx
    # refit around the final optimum
    c, g, H, lo, hi, U, Eh, Uf, near = _local_fit(ev, free, x_best, h)
    D = Uf[near] - x_best
    per_impact = []
    for m in range(len(cases)):
        cm, gm, Hm = _quadratic(D, Eh[near][:, m])
        dm, _ = _box_min(cm, gm, Hm, lo, hi)
        per_impact.append(x_best + dm)
    per_impact = np.array(per_impact)
    optimum = ev.params(embed(x_best))
    say(f"  local design: {len(design)} points, E2G = {f_best:.4g} m at {_fmt(optimum)}")

    # 4. maps
    maps = {}
    n = cfg.map_points
    if n >= 2:
        for pa, pb, stage in (("en2", "mu", "map_en2_mu"), ("kn", "kt_kn", "map_kn_kt_kn")):
            ka, kb = PARAMS.index(pa), PARAMS.index(pb)
            if ka not in free or kb not in free:
                continue
            grid = np.linspace(0.0, 1.0, n)
            pts = []
            for ub in grid:
                for ua in grid:
                    u = embed(x_best)
                    u[ka], u[kb] = ua, ub
                    pts.append(u)
            Em = ev(pts, stage)
            maps[(pa, pb)] = {"a": np.array([cfg.ranges[pa].from_unit(v) for v in grid]),
                              "b": np.array([cfg.ranges[pb].from_unit(v) for v in grid]),
                              "E2G": Em.sum(axis=1).reshape(n, n), "ua": grid, "ub": grid}
        say(f"  maps: {len(maps)} planes of {n} x {n}")

    # uncertainty, bands, sensitivity
    summary = {}
    try:
        Hinv = np.linalg.inv(H)
        pd = bool(np.all(np.linalg.eigvalsh(H) > 0))
    except np.linalg.LinAlgError:
        Hinv, pd = None, False
    nimp = len(cases)
    for fi, k in enumerate(free):
        p = PARAMS[k]
        r = cfg.ranges[p]
        val = optimum[p]
        phys = np.array([r.from_unit(u[fi]) for u in per_impact])
        if r.log:
            lv = np.log10(phys)
            sd = float(np.std(lv, ddof=1)) if nimp > 1 else math.nan
            se = sd / math.sqrt(nimp) if nimp > 1 else math.nan
            unc_low, unc_high = val / 10 ** se, val * 10 ** se
            spread = {"std_log10": sd, "se_log10": se}
        else:
            sd = float(np.std(phys, ddof=1)) if nimp > 1 else math.nan
            se = sd / math.sqrt(nimp) if nimp > 1 else math.nan
            unc_low, unc_high = val - se, val + se
            spread = {"std": sd, "se": se}
        # local band from the quadratic profile
        if Hinv is not None and pd and Hinv[fi, fi] > 0:
            du = math.sqrt(2.0 * cfg.band * f_best * Hinv[fi, fi])
            band_local = (r.from_unit(x_best[fi] - du), r.from_unit(x_best[fi] + du))
        else:
            du = math.inf
            band_local = (r.low, r.high)
        # sensitivity: E2G rise for a 10 % change of the parameter alone
        if r.log:
            dlin = math.log10(1.1) / (math.log10(r.high) - math.log10(r.low))
        else:
            dlin = 0.1 * abs(val) / (r.high - r.low)
        rise = 0.5 * H[fi, fi] * dlin ** 2 / f_best if f_best > 0 else math.nan
        # band from the map
        band_map = None
        for (pa, pb), mp in maps.items():
            if p in (pa, pb):
                prof = mp["E2G"].min(axis=0) if p == pa else mp["E2G"].min(axis=1)
                vals = mp["a"] if p == pa else mp["b"]
                level = (1.0 + cfg.band) * float(np.min(prof))
                blo, bhi, at_lo, at_hi, resolved = _band(vals, prof, level)
                frac = (r.to_unit(bhi) - r.to_unit(blo))
                band_map = {"low": blo, "high": bhi, "fraction": frac, "at_low_end": at_lo, "at_high_end": at_hi,
                            "resolved": resolved}
        weak = (not rise >= WEAK_RISE) or (band_map is not None and band_map["resolved"]
                                           and band_map["fraction"] >= WEAK_BAND_FRACTION)
        if weak and band_map is not None:
            # the spread over the impacts is bounded by the local design: say what the map says
            unc_low, unc_high = min(unc_low, band_map["low"]), max(unc_high, band_map["high"])
        summary[p] = {"optimum": val, "uncertainty_low": unc_low, "uncertainty_high": unc_high, **spread,
                      "per_impact": phys.tolist(), "band_local": band_local, "band_map": band_map,
                      "rise_10pct": rise, "weak": bool(weak), "log": r.log}
    for k, p in enumerate(PARAMS):
        if k not in free:
            summary[p] = {"optimum": cfg.ranges[p].fixed, "fixed": True}
    E_opt = None
    U, Eh, St = ev.history.arrays()
    j = int(np.argmin(Eh.sum(axis=1)))
    E_opt = Eh[j]
    truth = _truth(cfg)
    # the rebounds at the optimum, identified and simulated (Fig. 8): in this process
    from .impact import simulate
    trajectories = []
    for cd in cases:
        case = prepared(cd)
        r = simulate(case, optimum, keep=True)
        trajectories.append({"times": case.times, "identified": case.identified, "simulated": r["simulated"],
                             "distances": r["distances"]})
    return {"optimum": optimum, "E2G": f_best, "E2_per_impact": E_opt, "summary": summary, "maps": maps,
            "history": ev.history, "impacts": [im.name for im in cfg.impacts], "cases": cases,
            "quadratic": {"c": c, "g": g, "H": H, "free": [PARAMS[k] for k in free]},
            "truth": truth, "wall": time.perf_counter() - t_start,
            "simulations": len(ev.history.U) * len(cases),
            "trajectories": trajectories,
            "frames": [int(prepared(cd).times.size) for cd in cases],
            "corners": [int(prepared(cd).identified.shape[1]) for cd in cases]}


def _truth(cfg):
    """The known law: the calibration file's [truth], else the kinematics' [truth] when all agree."""
    if cfg.truth:
        return dict(cfg.truth)
    from .kinematics import read_kinematics
    laws = []
    for im in cfg.impacts:
        t = read_kinematics(im.kinematics).truth
        if not t or not all(p in t for p in PARAMS):
            return None
        laws.append(tuple(float(t[p]) for p in PARAMS))
    return dict(zip(PARAMS, laws[0])) if len(set(laws)) == 1 else None


def _fmt(params: dict) -> str:
    return ", ".join(f"{k} = {v:.4g}" for k, v in params.items())

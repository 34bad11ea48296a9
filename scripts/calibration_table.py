"""Print Table 1 of the paper beside the parameters recovered by `make paper-calibration`.

    python scripts/calibration_table.py calibration/brick_support.nc calibration/brick_brick.nc
"""
from __future__ import annotations

import math
import sys

import xarray as xr

PARAMS = ("en2", "mu", "kn", "kt_kn")
ACCEPT = {"en2": 0.03, "mu": 0.03, "kt_kn": 0.1}


def fmt(p, v):
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:.2e}" if p == "kn" else f"{v:.3f}"


def main(paths):
    print(f"{'contact':<16}{'':<10}" + "".join(f"{p:>12}" for p in PARAMS))
    ok = True
    for path in paths:
        with xr.open_dataset(path) as ds:
            label = ds.attrs.get("title", path).split(":")[0]
            true = {p: float(ds[f"{p}_true"]) if f"{p}_true" in ds else math.nan for p in PARAMS}
            rec = {p: float(ds[p]) for p in PARAMS}
            lo = {p: float(ds[f"{p}_uncertainty_low"]) if f"{p}_uncertainty_low" in ds else math.nan for p in PARAMS}
            hi = {p: float(ds[f"{p}_uncertainty_high"]) if f"{p}_uncertainty_high" in ds else math.nan for p in PARAMS}
            weak = {p: int(ds[f"{p}_weakly_constrained"]) if f"{p}_weakly_constrained" in ds else 0 for p in PARAMS}
            print(f"{label:<16}{'true':<10}" + "".join(f"{fmt(p, true[p]):>12}" for p in PARAMS))
            print(f"{'':<16}{'recovered':<10}" + "".join(f"{fmt(p, rec[p]):>12}" for p in PARAMS))
            print(f"{'':<16}{'s.e. low':<10}" + "".join(f"{fmt(p, lo[p]):>12}" for p in PARAMS))
            print(f"{'':<16}{'s.e. high':<10}" + "".join(f"{fmt(p, hi[p]):>12}" for p in PARAMS))
            verdict = []
            for p in PARAMS:
                if p in ACCEPT:
                    good = abs(rec[p] - true[p]) <= ACCEPT[p]
                    ok &= good
                    verdict.append(f"{'ok' if good else 'MISSED'} (+-{ACCEPT[p]:g})")
                else:
                    verdict.append("weak" if weak[p] else "constrained")
            print(f"{'':<16}{'':<10}" + "".join(f"{v:>12}" for v in [x.split(' ')[0] for x in verdict]))
            for p in PARAMS:
                if weak[p]:
                    print(f"{'':<16}{p} is weakly constrained by these impacts (E2G rise for a 10 % change: "
                          f"{float(ds[f'{p}_rise_10pct']):.3f})")
    print("acceptance (en2, mu within 0.03, kt_kn within 0.1):", "met" if ok else "NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

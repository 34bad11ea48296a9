#!/usr/bin/env python
"""Stability map of the time step: kn x dt / dt_crit on a brick drop and a pile at rest.

    python scripts/stability_map.py --case drop pile \
        --kn 1e4 1e5 1e6 1e7 1e8 1e9 \
        --ratios 0.01 0.03 0.1 0.25 0.5 0.75 1 1.25 1.5 2 3 4 5 \
        --netcdf stability/stability_{case}.nc --figure docs/figures/stability_{case}.png

Each cell runs through dembox.run.run_scenario (the refusal, the per-step
non-finite check and the energy guard as in `dembox run`); see
dembox/accuracy/stability.py and docs/stability.md.  Prints one table per case
and the count of each outcome; progress (one line per run) on stderr.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dembox.accuracy import stability as S


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", nargs="+", choices=sorted(S.CASES), default=["drop", "pile"])
    ap.add_argument("--kn", nargs="+", type=float, default=list(S.DEFAULT_KN), help="N/m")
    ap.add_argument("--ratios", nargs="+", type=float, default=list(S.DEFAULT_RATIOS), help="dt / dt_crit")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="cap on the steps of one run (default: drop %d, pile %d)"
                         % (S.CASES["drop"].max_steps, S.CASES["pile"].max_steps))
    ap.add_argument("--netcdf", default="stability/stability_{case}.nc", help="'{case}' is replaced")
    ap.add_argument("--figure", default="docs/figures/stability_{case}.png", help="'{case}' is replaced")
    ap.add_argument("--workdir", default="stability", help="the settled pile (cached) and the runs' scratch files")
    ap.add_argument("--pile-count", type=int, default=S.PILE_COUNT)
    ap.add_argument("--kn-settle", type=float, default=S.PILE_SETTLE_KN, help="N/m, kn of the pile's last settling")
    ap.add_argument("--rebuild-pile", action="store_true", help="pour and settle the pile again")
    ap.add_argument("--quiet", action="store_true", help="no line per run on stderr")
    args = ap.parse_args(argv)

    def log(line):
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    work = Path(args.workdir)
    failures = 0
    for case in args.case:
        t0 = time.process_time()
        pile = None
        if case == "pile":
            pile = S.build_pile(work, count=args.pile_count, kn_settle=args.kn_settle, rebuild=args.rebuild_pile,
                                log=log)
        ds = S.stability_map(case, args.kn, args.ratios, pile=pile, max_steps=args.max_steps, workdir=work, log=log)
        nc = S.write_netcdf(ds, args.netcdf.format(case=case))
        png = S.plot_map(ds, args.figure.format(case=case))
        print(S.format_table(ds))
        print(f"-> {nc}, {png}; {time.process_time() - t0:.0f} s CPU")
        print()
        failures += S.counts(ds)["forced"]["unstable-silent"]
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())

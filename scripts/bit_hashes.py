"""SHA-256 of the final positions and quaternions of scenarios, per thread count: the
fingerprint that a change meant to keep results (a refactor, a speed-up) must keep.

    python scripts/bit_hashes.py scenarios/brick_drop.toml scenarios/small_random.toml \
        --threads 1 2 [--steps N]

Each (scenario, thread count) runs in a fresh process (NUMBA_NUM_THREADS set), from
scratch (saved packings are not reused), into a temporary run file; the hash covers the
float64 bytes of the last checkpoint's `pos` then `quat`. --steps N stops every run
after N steps (as an interrupted run: its checkpoint is taken there), which is what
tests/test_bit_identity.py uses to keep make test short.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path


def final_state_hash(scenario_path, steps=None) -> tuple[str, int]:
    """(hex SHA-256 of the last checkpoint's pos and quat bytes, its step), in this process."""
    import numpy as np

    from dembox.run import run_scenario
    from dembox.scenario import load_scenario
    from dembox.store import read_run

    scenario = load_scenario(Path(scenario_path))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.h5"
        run_scenario(scenario, out, quiet=True, stop_after_steps=steps, reuse_packings=False,
                     overwrite=True)
        run = read_run(out)
        try:
            ckpt = run.load_checkpoint()
        finally:
            run.close()
    digest = hashlib.sha256()
    for name in ("pos", "quat"):
        digest.update(np.ascontiguousarray(np.asarray(ckpt[name], np.float64)).tobytes())
    return digest.hexdigest(), int(ckpt["step"])


def hash_in_subprocess(scenario_path, threads: int, steps=None) -> tuple[str, int]:
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from bit_hashes import final_state_hash; "
            "h, s = final_state_hash(sys.argv[2], None if sys.argv[3] == '-' else int(sys.argv[3])); "
            "print(h, s)")
    out = subprocess.run([sys.executable, "-c", code, str(Path(__file__).resolve().parent), str(scenario_path),
                          "-" if steps is None else str(steps)], env=env, check=True, capture_output=True,
                         text=True)
    h, s = out.stdout.split()[-2:]
    return h, int(s)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="+", type=Path)
    ap.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--steps", type=int, default=None, help="stop each run after this many steps")
    args = ap.parse_args(argv)
    for path in args.scenarios:
        for threads in args.threads:
            h, step = hash_in_subprocess(path, threads, args.steps)
            print(f"{path.as_posix()}  threads={threads}  step={step}  sha256={h}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Improved MSRS: mean gain vs batch cost of cheaper kernel settings (a study, not a test).

    .venv/bin/python benchmarks/msrs_tradeoff.py   # writes results/msrs_tradeoff.md

Each variant sets the static constants of the kernels before tracing: TABLE (levels of
the speed tables; RATIO is rescaled so that the table spans the same speed range) and
TRIALS (trial levels of a chunk). (The "one run" variants of results/msrs_tradeoff.md,
chunk merge on the chunk-pass speeds only, are the kernel's method since the closed-form
admission.) Gain: 1 - improved / original duration on the 50 paths of
benchmarks/msrs.py (seeds 0-49); cost: CPU time (median of 3) of ``plan_batch`` on 200
8-point paths (seeds 5000-5199), one device, compile excluded.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

BASE_TRIALS = (0, 1, 3)
VARIANTS = [  # name, TABLE, TRIALS
    ("default", 20, BASE_TRIALS),
    ("table 40, 6 trials", 40, (0, 1, 3, 5, 8, 12)),
    ("table 20, 2 trials", 20, (0, 4)),
]


def main() -> int:
    import jax
    from jaxdex.kernels import msrs_passes as KP
    from jaxdex.kernels import msrs_profile as KF
    from msrs import A6, J6, V6, gen_path

    from jaxdex import msrs
    from jaxdex.paths import cubic_spline

    ratio0, table0 = KF.RATIO, KF.TABLE
    paths = [cubic_spline(gen_path(s)) for s in range(50)]
    batch = [cubic_spline(gen_path(5000 + s)) for s in range(200)]
    load0 = os.getloadavg()[0]
    rows = []
    for name, table, trials in VARIANTS:
        KF.TABLE, KF.RATIO, KP.TRIALS = table, ratio0 ** (table0 / table), trials
        jax.clear_caches()
        dur, _, info = msrs.plan_batch(paths, V6, A6, J6)
        gain = 100 * (1 - dur / np.asarray(info.time_original))
        msrs.plan_batch(batch, V6, A6, J6)  # compile
        cs = []
        for _ in range(3):
            c0 = time.process_time()
            msrs.plan_batch(batch, V6, A6, J6)
            cs.append(time.process_time() - c0)
        rows.append(f"| {name} | {table} | {trials} | {gain.mean():.3f} | {gain.min():.3f} | "
                    f"{gain[3]:.3f} | {1e3 * statistics.median(cs):.0f} |")
        print(rows[-1], flush=True)
    KF.TABLE, KF.RATIO, KP.TRIALS = table0, ratio0, BASE_TRIALS
    out = ROOT / "benchmarks" / "results" / "msrs_tradeoff.md"
    out.write_text("\n".join([
        "# Improved MSRS: gain vs cost of cheaper settings", "",
        f"- command: `.venv/bin/python benchmarks/msrs_tradeoff.py`; load average (1 min) "
        f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (2 cores)",
        "- gain over the 50 benchmark paths (target: mean >= 2 %, min >= 0); cost: CPU ms "
        "of plan_batch on 200 8-point paths (goal of issue 5: 1000 paths in 100 ms wall)", "",
        "| variant | TABLE | TRIALS | mean gain % | min gain % | seed 3 gain % "
        "| batch 200 CPU ms |",
        "|---|---|---|---|---|---|---|", *rows, ""]))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

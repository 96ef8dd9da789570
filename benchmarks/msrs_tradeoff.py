"""Improved MSRS: mean gain vs batch cost of cheaper kernel settings (a study, not a test).

    .venv/bin/python benchmarks/msrs_tradeoff.py   # writes results/msrs_tradeoff.md

Each variant sets the static constants of the kernels before tracing: TABLE (levels of
the speed tables; RATIO is rescaled so that the table spans the same speed range),
TRIALS (trial levels of a chunk), and "one run" (chunk merge on the chunk-pass speeds
only, instead of on those and the original passes' speeds; a patched copy of
``kernels.msrs._improved``). Gain: 1 - improved / original duration on the 50 paths of
benchmarks/msrs.py (seeds 0-49); cost: CPU time (median of 3) of ``plan_batch`` on 200
8-point paths (seeds 5000-5199), one device, compile excluded.
"""

from __future__ import annotations

import inspect
import os
import statistics
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

BASE_TRIALS = (0, 1, 3, 5, 8, 12)
VARIANTS = [  # name, TABLE, TRIALS, one run
    ("default", 40, BASE_TRIALS, False),
    ("one run", 40, BASE_TRIALS, True),
    ("table 20", 20, (0, 1, 2, 3, 4, 6), False),
    ("table 20, one run", 20, (0, 1, 2, 3, 4, 6), True),
    ("table 20, 3 trials, one run", 20, (0, 2, 4), True),
]


def _one_run(K):
    """kernels.msrs._improved with the chunk merge on the chunk-pass speeds only."""
    src = textwrap.dedent(inspect.getsource(K._improved))
    lines = src.splitlines(keepends=True)
    i = next(n for n, s in enumerate(lines) if "runs = jax.vmap(run_on)" in s)
    assert "r0, r1" in lines[i + 1] and "run = _select" in lines[i + 2], "kernel changed"
    lines[i:i + 3] = ["    run = run_on(wc)\n"]
    ns = dict(K.__dict__)
    exec("".join(lines), ns)
    return ns["_improved"]


def main() -> int:
    import jax
    from jaxdex.kernels import msrs as K
    from jaxdex.kernels import msrs_passes as KP
    from jaxdex.kernels import msrs_profile as KF
    from msrs import A6, J6, V6, gen_path

    from jaxdex import msrs
    from jaxdex.paths import cubic_spline

    two, one = K._improved, _one_run(K)
    ratio0, table0 = KF.RATIO, KF.TABLE
    paths = [cubic_spline(gen_path(s)) for s in range(50)]
    batch = [cubic_spline(gen_path(5000 + s)) for s in range(200)]
    load0 = os.getloadavg()[0]
    rows = []
    for name, table, trials, single in VARIANTS:
        KF.TABLE, KF.RATIO, KP.TRIALS = table, ratio0 ** (table0 / table), trials
        K._improved = one if single else two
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
    K._improved, KF.TABLE, KF.RATIO, KP.TRIALS = two, table0, ratio0, BASE_TRIALS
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

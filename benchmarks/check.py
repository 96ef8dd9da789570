"""Physics-check throughput: plans x randomisations per second, MJX (batched, CPU) versus
C MuJoCo (one world after another), compile time apart.

Workload: the hand-built run directory of jaxdex.mjcheck.demo_run (6 cm box, 150 g, three
free fingertips lifting it 2 cm and turning it 20 deg; ~1.9 s at dt = 2 ms = 953 steps).
For each batch size B (worlds = 1 nominal + B - 1 randomised mass/friction):
- mjx: first call (compile + run; the persistent compilation cache may hit, see the
  ``cache`` column) and the steady second call; worlds/s = B / steady time;
- mujoco: the same B worlds simulated in sequence (Python loop over mj_step).
Writes benchmarks/results/check.csv (tidy) and check.md.

    .venv/bin/python benchmarks/check.py            # B in 2, 8
    .venv/bin/python benchmarks/check.py --quick    # B = 2, short plan
    .venv/bin/python benchmarks/check.py --batch 2 8 32 --no-cache
"""

from __future__ import annotations

import argparse
import csv
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxdex.mjcheck import build_problem, check_config, demo_run, run_mjx, run_mujoco  # noqa
from jaxdex.jaxsetup import enable_compilation_cache  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--batch", type=int, nargs="+", default=None)
    ap.add_argument("--no-cache", action="store_true", help="cold compiles")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    if not args.no_cache:
        enable_compilation_cache()
    batches = args.batch or ([2] if args.quick else [2, 8])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        kw = {"lift": 0.01, "turn_deg": 10.0, "phases": 2} if args.quick else {}
        run = demo_run(Path(tmp) / "box", shape="box", **kw)
        for B in batches:
            pb = build_problem(run, check_config(randomise=B - 1))
            S = len(pb.centre)
            t0 = time.perf_counter()
            q1, _ = run_mjx(pb)
            first = time.perf_counter() - t0
            t0 = time.perf_counter()
            q2, _ = run_mjx(pb)
            steady = time.perf_counter() - t0
            t0 = time.perf_counter()
            qc, _ = run_mujoco(pb)
            tc = time.perf_counter() - t0
            dev = float(np.max(np.abs(q2[:, :, :3] - qc[:, :, :3])))
            base = {"B": B, "steps": S, "cache": not args.no_cache}
            rows += [
                base | {"backend": "mjx", "metric": "first_call_s", "value": first},
                base | {"backend": "mjx", "metric": "compile_s_est", "value": first - steady},
                base | {"backend": "mjx", "metric": "steady_s", "value": steady},
                base | {"backend": "mjx", "metric": "worlds_per_s", "value": B / steady},
                base | {"backend": "mjx", "metric": "steps_per_s", "value": B * S / steady},
                base | {"backend": "mujoco", "metric": "run_s", "value": tc},
                base | {"backend": "mujoco", "metric": "worlds_per_s", "value": B / tc},
                base | {"backend": "mujoco", "metric": "steps_per_s", "value": B * S / tc},
                base | {"backend": "both", "metric": "max_pos_dev_m", "value": dev},
            ]
            print(f"B={B}: mjx first {first:.1f}s steady {steady:.2f}s ({B / steady:.2f} "
                  f"worlds/s); mujoco {tc:.2f}s ({B / tc:.2f} worlds/s); dev {dev:.2e} m",
                  file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "check.quick" if args.quick else "check"
    with open(out / f"{name}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["backend", "B", "steps", "metric", "value", "cache"])
        w.writeheader()
        w.writerows(rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cc = check_config()
    lines = [
        "# Physics-check benchmark (jaxdex check)", "",
        f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.machine()}, {os.cpu_count()} CPUs, load average {load:.1f}, "
        f"Python {platform.python_version()}, jax {jax.__version__} (cpu), float64",
        f"- command: `.venv/bin/python benchmarks/check.py {' '.join(argv or sys.argv[1:])}`",
        "- workload: jaxdex.mjcheck.demo_run box (3 tips, lift + turn), "
        f"dt = {cc.timestep * 1e3:g} ms (CheckConfig defaults: impratio {cc.impratio:g}, "
        f"{cc.iterations} solver / {cc.ls_iterations} line-search iterations, fingertips "
        + (f"soft-finger contacts, condim 4, patch {cc.patch * 1e3:g} mm)" if cc.patch > 0
           else "point contacts, condim 3)"),
        "- note: shared, heavily loaded 2-core machine: noisy; rerun on a quiet machine. "
        "compile_s_est = first call - steady call; with the persistent cache on it may be "
        "a cache load, not a cold compile (use --no-cache).", "",
        "| backend | B | steps | metric | value |", "|---|---|---|---|---|",
    ]
    lines += [f"| {r['backend']} | {r['B']} | {r['steps']} | {r['metric']} | {r['value']:.4g} |"
              for r in rows]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""MSRS speed with XLA CPU's small-while-loop calls on versus off (its default).

    .venv/bin/python benchmarks/msrs_xla_flags.py [--rounds R] [--reps N]
                                                  # writes results/msrs_xla_flags.md

XLA CPU runs each op of a compiled program as a task of its own (per-op overhead of the
order of a microsecond), also inside the loops of lax.scan: the node-speed passes of
MSRS are such loops, one step per cell. XLA compiles a while loop that touches fewer
than ``xla_cpu_small_while_loop_byte_threshold`` bytes (default 1024) into one function
instead (``SmallWhileLoopHoistingPass``). The threshold is an XLA backend option, so it
is process-wide and set before JAX starts:

    XLA_FLAGS=--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000

With 1 MB the single-path loops of MSRS (tens to hundreds of KB) are compiled whole;
batched loops (vmap over many paths) stay above it. jaxdex does not set it: it applies
to every JAX program of the process. This script times, in child processes with and
without it, alternating (R rounds each, the same inputs as benchmarks/msrs.py): the
20-point path kernel of both modes (median of N calls), the append re-plan of both
modes and a batch of 200 8-point paths (improved, one device), and checks that the
durations are the same to the bit.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLAG = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000"

CHILD = r"""
import json, sys, time, statistics
import numpy as np
sys.path.insert(0, sys.argv[1])
import jax
from jaxdex.jaxsetup import enable_compilation_cache
enable_compilation_cache()  # its keys include XLA_FLAGS
from msrs import V6, A6, J6, append_case, batch_inputs, batch_paths, path20
from jaxdex import msrs
reps = int(sys.argv[2])
out = {}
def med(f, n):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); f(); ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)
_, (b, c, st), lims = path20()
with jax.enable_x64(True):
    for m in msrs.MODES:
        a = (b, c, st, *lims, msrs._params(None), np.float64(0.0), m, 0)
        flat = np.asarray(msrs._plan_jit(*a))
        out[f"kernel_{m}"] = med(lambda a=a: jax.block_until_ready(msrs._plan_jit(*a)), reps)
        out[f"duration_{m}"] = float(msrs._unpack(flat, msrs.K.slots(len(c)))[0].duration)
spec, extra = append_case()
for m in msrs.MODES:
    tr = msrs.plan(spec, V6, A6, J6, mode=m)
    tr.append(extra, 0.5 * tr.duration)
    out[f"append_{m}"] = med(lambda tr=tr, e=extra: tr.append(e, 0.5 * tr.duration), reps)
many, lb = batch_inputs(batch_paths(200))
with jax.enable_x64(True):
    a = (*many, *lb, msrs._params(None), np.zeros(200), "improved", 0, False, 1)
    law, _ = msrs.plan_batch_kernel(*a)
    out["batch200_improved"] = med(lambda: jax.block_until_ready(msrs.plan_batch_kernel(*a)),
                                   max(5, reps // 8))
    out["duration_batch200"] = float(np.sum(np.asarray(law.duration)))
json.dump(out, sys.stdout)
"""


def child(flag: bool, reps: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if flag:
        env["XLA_FLAGS"] = FLAG
    r = subprocess.run([sys.executable, "-c", CHILD, str(ROOT / "benchmarks"), str(reps)],
                       env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    runs: dict[bool, list[dict]] = {False: [], True: []}
    load0 = os.getloadavg()[0]
    for r in range(args.rounds):
        for flag in (False, True):
            runs[flag].append(child(flag, args.reps))
            print(f"round {r} flag={flag}: {runs[flag][-1]}", flush=True)
    keys = [k for k in runs[False][0] if not k.startswith("duration")]
    same = all(x[k] == runs[False][0][k] for flag in runs for x in runs[flag]
               for k in runs[False][0] if k.startswith("duration"))
    lines = ["# MSRS with XLA CPU small-while-loop calls (off: XLA's default; on: 1 MB)", "",
             f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
             f"- command: `.venv/bin/python benchmarks/msrs_xla_flags.py --rounds "
             f"{args.rounds} --reps {args.reps}`; what and why: the script's docstring",
             f"- flag: `XLA_FLAGS={FLAG}`",
             f"- {args.rounds} child processes each, alternating; load average "
             f"{load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (2 cores)",
             f"- durations the same to the bit with and without: {'yes' if same else 'NO'}",
             "", "| case | off: median of the rounds, ms | on, ms | on / off |",
             "|---|---|---|---|"]
    for k in keys:
        off = statistics.median(x[k] for x in runs[False])
        on = statistics.median(x[k] for x in runs[True])
        lines.append(f"| {k} | {off:.3f} | {on:.3f} | {on / off:.3f} |")
    lines += ["", "Cases: kernel_* the 20-point path kernel (`_plan_jit`, medians of "
              f"{args.reps} calls), append_* the append re-plan of benchmarks/msrs.py, "
              "batch200_improved the kernel on 200 8-point paths (one device)."]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "msrs_xla_flags.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""Annealing throughput (chain-steps/s) on box_3f_rotate vs the sequential reference.

    .venv/bin/python benchmarks/plan_throughput.py            # 1 .. 16384 chains
    .venv/bin/python benchmarks/plan_throughput.py --quick    # smoke run

Each chain count runs in its own subprocess (so its peak RSS is its own): init, one
compiled chunk of ``--steps`` steps (compile time reported apart), then ``--reps`` timed
chunks. The sequential reference (jaxdex.reference.anneal: NumPy + Clarabel, one chain)
runs in the same invocation, full (Compute_energy(V) every step, as the thesis) and
incremental. Every chain count is measured on one CPU device and on one device per core
(``--devices``, side by side; the chains split over the devices as ``jaxdex plan`` does).
Writes benchmarks/results/plan_throughput.csv and .md.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SCENE = ROOT / "configs" / "scenes" / "box_3f_rotate.toml"


def one(chains: int, steps: int, reps: int) -> dict:
    """Measure one chain count in this process; returns a result row."""
    import jax

    from jaxdex.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    from jaxdex.kernels import anneal
    from jaxdex.kernels import energy as ken

    from jaxdex.problem import build_problem
    from jaxdex.scene import load_scene

    pr = build_problem(load_scene(SCENE))
    st, arr = pr.static, pr.arrays
    fn = ken.make_energy_fn(st, arr)
    params = anneal.default_params(n_steps=10**6, T0=3.0, T_end=1e-2)
    t0 = time.perf_counter()
    state = anneal.init(jax.random.PRNGKey(0), fn, st.n, st.k, st.n_symbols, chains, params,
                        aux0=ken.empty_cache(st, arr))
    devices = anneal.shard_devices(chains)
    if devices > 1:  # as anneal.run(shard=True): each device runs its share of the chains
        from jaxdex.kernels.devices import local_mesh

        from jaxdex.sharding import shard_chains

        state = shard_chains(state, local_mesh(devices, anneal.SHARD_AXIS))
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    kw = dict(energy_fn=fn, n_symbols=st.n_symbols, devices=devices)
    t0 = time.perf_counter()
    state, _ = anneal.run_chunk(jax.random.PRNGKey(1), state, params, steps, **kw)
    jax.block_until_ready(state)
    first_s = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    for r in range(reps):
        state, stats = anneal.run_chunk(jax.random.PRNGKey(2 + r), state, params, steps, **kw)
    jax.block_until_ready(state)
    run_s = time.perf_counter() - t0
    cpu_us = (time.process_time() - c0) / (chains * steps * reps) * 1e6
    rate = chains * steps * reps / run_s
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # MiB (Linux: KiB)
    return dict(method="jax", chains=chains, devices=devices, steps=steps * reps, run_s=run_s,
                chain_steps_per_s=rate, cpu_us_per_chain_step=cpu_us,
                load=os.getloadavg()[0], compile_s=max(first_s - run_s / reps, 0.0),
                init_s=init_s, peak_rss_mib=rss, best=float(stats.best[-1]))


def reference_rate(seconds: float, incremental: bool) -> dict:
    import jax.numpy as jnp

    from jaxdex import reference
    from jaxdex.problem import build_problem
    from jaxdex.scene import load_scene

    pr = build_problem(load_scene(SCENE), dtype=jnp.float32)
    reference.anneal(pr, steps=3, seed=0, incremental=incremental)  # compile the kinematics
    res = reference.anneal(pr, steps=10**7, seed=1, incremental=incremental,
                           time_limit=seconds)
    rate = (res.evaluations - 1) / res.seconds
    return dict(method="reference_incremental" if incremental else "reference", chains=1,
                devices=1, steps=res.evaluations - 1, run_s=res.seconds, chain_steps_per_s=rate,
                cpu_us_per_chain_step=math.nan, load=os.getloadavg()[0],
                compile_s=0.0, init_s=0.0,
                peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                best=res.best_energy)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--chains", type=str, default=None, help="comma list")
    ap.add_argument("--steps", type=int, default=None, help="steps per chunk")
    ap.add_argument("--reps", type=int, default=None)
    ap.add_argument("--ref-seconds", type=float, default=None)
    ap.add_argument("--devices", type=str, default=None,
                    help="comma list of CPU device counts to compare (default: 1 and the cores)")
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    steps = a.steps or (10 if a.quick else 20)
    reps = a.reps or (1 if a.quick else 3)
    if a.one is not None:
        from jaxdex.jaxsetup import use_host_devices

        use_host_devices()  # $JAXDEX_DEVICES from the parent, before JAX starts
        print("RESULT " + json.dumps(one(a.one, steps, reps)), flush=True)
        return 0
    cores = len(os.sched_getaffinity(0))
    devs = [int(d) for d in a.devices.split(",")] if a.devices else sorted({1, cores})
    chains = [int(c) for c in a.chains.split(",")] if a.chains else (
        [1, 64, 256] if a.quick else [1, 16, 256, 1024, 4096, 16384]
    )
    rows = []
    for flag in (False, True):
        r = reference_rate(a.ref_seconds or (5.0 if a.quick else 30.0), flag)
        print(r, flush=True)
        rows.append(r)
    for c in chains:
        for d in devs:  # side by side: one device, and one device per core
            cmd = [sys.executable, __file__, "--one", str(c), "--steps", str(steps),
                   "--reps", str(reps)]
            env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
            env["JAXDEX_DEVICES"] = str(d)
            out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
            line = [x for x in out.stdout.splitlines() if x.startswith("RESULT ")]
            if not line:
                print(out.stderr[-2000:], file=sys.stderr)
                continue
            r = json.loads(line[0][7:])
            print(r, flush=True)
            rows.append(r)
    ref = rows[0]["chain_steps_per_s"]
    for r in rows:
        r["speedup_vs_reference"] = r["chain_steps_per_s"] / ref
    RESULTS.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0].keys())
    with open(RESULTS / "plan_throughput.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    best = max((r for r in rows if r["method"] == "jax"), key=lambda r: r["chain_steps_per_s"],
               default=None)
    lines = [
        "# plan_throughput",
        "",
        f"- date: {datetime.now(UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.machine()} {platform.processor() or ''} "
        f"{os.cpu_count()} CPUs, load average at start/end: {os.getloadavg()[0]:.1f}",
        f"- command: `.venv/bin/python benchmarks/plan_throughput.py {' '.join(sys.argv[1:])}`",
        "- scene: box_3f_rotate (n = 16, k = 3, S = 9), float32, warm-started forces",
        "- one chain-step = one proposal and its energy evaluation; compile time apart",
        "",
        "- devices: CPU devices the chains are split over (anneal.run(shard=True), what",
        "  `jaxdex plan` uses: one per core); CPU us = process CPU time per chain-step",
        "",
        "| method | chains | devices | chain-steps/s | x reference | CPU us/chain-step | "
        "compile s | peak RSS MiB | load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['method']} | {r['chains']} | {r['devices']} | {r['chain_steps_per_s']:.0f} | "
            f"{r['speedup_vs_reference']:.1f} | {r['cpu_us_per_chain_step']:.0f} | "
            f"{r['compile_s']:.1f} | {r['peak_rss_mib']:.0f} | {r['load']:.1f} |"
        )
    if best:
        lines += ["", f"Best: {best['chain_steps_per_s']:.0f} chain-steps/s at "
                      f"{best['chains']} chains ({best['speedup_vs_reference']:.0f}x the "
                      "full sequential reference). Numbers measured while other jobs shared "
                      "the 2 cores are pessimistic; rerun on a quiet machine."]
    (RESULTS / "plan_throughput.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

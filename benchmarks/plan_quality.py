"""Plan quality: success rate over seeds with the default schedule vs random search and
greedy descent (T = 0) at equal evaluation budget.

    .venv/bin/python benchmarks/plan_quality.py             # 20 seeds, 1024 chains
    .venv/bin/python benchmarks/plan_quality.py --quick     # 2 seeds, 64 chains, 100 steps
    .venv/bin/python benchmarks/plan_quality.py --seeds 5 --scenes box_3f_rotate

Every run is ``jaxdex.plan(scene, chains, seed, mode=...)`` with the same chains and steps
(so the same number of energy evaluations); success = the exact (Clarabel) check passes
in every phase. Writes benchmarks/results/plan_quality.csv (one row per run),
plan_quality.md (table) and plan_quality.png (success rate and best energy per method).
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SCENES = ["planar_box_3f", "box_3f_rotate", "sphere_3f_roll"]
METHODS = {"anneal": "chains", "random": "random", "greedy": "greedy"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--chains", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--scenes", type=str, default=None, help="comma list")
    ap.add_argument("--methods", type=str, default=",".join(METHODS))
    ap.add_argument("--baseline-seeds", type=int, default=None,
                    help="seeds of the random / greedy baselines (default: --seeds)")
    ap.add_argument("--from-log", type=str, default=None,
                    help="rebuild the tables from the rows a run printed (e.g. a run stopped "
                         "early) instead of planning")
    ap.add_argument("--tag", type=str, default="",
                    help="write plan_quality.TAG.{csv,md,png} (keeps the default tables)")
    a = ap.parse_args()
    from jaxdex.jaxsetup import use_host_devices

    use_host_devices()  # as the jaxdex command: chains split over one CPU device per core
    import jax

    from jaxdex.jaxsetup import enable_compilation_cache

    # 2D scenes plan in float64 (the relaxed force solve is unreliable in float32 on
    # planar problems); 3D scenes stay float32 (jaxdex.plan's dtype rule)
    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    from jaxdex.local_plan import DEFAULT_STEPS, plan
    from jaxdex.scene import load_scene

    seeds = a.seeds or (2 if a.quick else 20)
    chains = a.chains or (64 if a.quick else 1024)
    steps = a.steps or (100 if a.quick else None)  # None: the scene's [planner] steps
    scenes = a.scenes.split(",") if a.scenes else SCENES
    methods = a.methods.split(",")
    rows = []
    if a.from_log:
        import ast

        lines = Path(a.from_log).read_text().splitlines()
        rows = [ast.literal_eval(x) for x in lines if x.startswith("{'scene'")]
        scenes = [x for x in scenes if any(r["scene"] == x for r in rows)]
    for name in [] if a.from_log else scenes:
        scene = load_scene(ROOT / "configs" / "scenes" / f"{name}.toml")
        n_steps = steps or scene.planner.steps or DEFAULT_STEPS
        for method in methods:
            n_seeds = seeds if method == "anneal" else (a.baseline_seeds or seeds)
            for seed in range(n_seeds):
                t0 = time.perf_counter()
                p = plan(scene, chains=chains, seed=seed, steps=n_steps, mode=METHODS[method])
                wall = time.perf_counter() - t0
                row = dict(
                    scene=name, method=method, seed=seed, chains=chains, steps=n_steps,
                    devices=p.stats.get("devices", 1),
                    feasible=bool(p.feasible), energy=p.energy,
                    evaluations=p.stats["energy_evaluations"], run_s=p.stats["run_s"],
                    compile_s=p.stats["compile_s"], wall_s=wall,
                    phases_ok=int(p.phase_ok.sum()),
                )
                print(row, flush=True)
                rows.append(row)
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = "plan_quality" + (f".{a.tag}" if a.tag else "")
    with open(RESULTS / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [
        "# plan_quality",
        "",
        f"- date: {datetime.now(UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.machine()} {os.cpu_count()} CPUs, load average "
        f"{os.getloadavg()[0]:.1f} (shared with other jobs: times are pessimistic)",
        f"- command: `.venv/bin/python benchmarks/plan_quality.py {' '.join(sys.argv[1:])}`",
        f"- {seeds} seeds ({a.baseline_seeds or seeds} for random / greedy), {chains} chains, "
        f"{steps or 'the scene default'} steps per chain (equal evaluation budget for every "
        "method); success = exact Clarabel check ok in every phase; chains split over "
        f"{max(r['devices'] for r in rows)} CPU devices (as `jaxdex plan`); run s = annealing "
        "wall time without compile",
        "",
        "| scene | method | success | median best energy | median run s | max run s |",
        "|---|---|---|---|---|---|",
    ]
    for name in scenes:
        for method in methods:
            rs = [r for r in rows if r["scene"] == name and r["method"] == method]
            if not rs:
                continue
            ok = sum(r["feasible"] for r in rs)
            lines.append(
                f"| {name} | {method} | {ok}/{len(rs)} | "
                f"{np.median([r['energy'] for r in rs]):.3f} | "
                f"{np.median([r['run_s'] for r in rs]):.1f} | "
                f"{max(r['run_s'] for r in rs):.1f} |"
            )
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    _plot(rows, scenes, methods, stem)
    return 0


def _plot(rows: list[dict], scenes: list[str], methods: list[str], stem: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    x = np.arange(len(scenes))
    wdt = 0.8 / max(len(methods), 1)
    for m_i, method in enumerate(methods):
        rate, energies = [], []
        for name in scenes:
            rs = [r for r in rows if r["scene"] == name and r["method"] == method]
            rate.append(np.mean([r["feasible"] for r in rs]) if rs else 0.0)
            energies.append([min(r["energy"], 1e4) for r in rs])
        axes[0].bar(x + m_i * wdt, rate, wdt, label=method)
        for s_i, e in enumerate(energies):
            axes[1].scatter(np.full(len(e), x[s_i] + m_i * wdt), e, s=12,
                            label=method if s_i == 0 else None)
    for ax in axes:
        ax.set_xticks(x + wdt * (len(methods) - 1) / 2)
        ax.set_xticklabels(scenes, rotation=10)
    axes[0].set_ylabel("feasible fraction of seeds")
    axes[0].set_ylim(0, 1.05)
    axes[1].set_ylabel("best energy")
    axes[1].set_yscale("symlog", linthresh=1.0)
    axes[0].legend()
    axes[1].legend()
    fig.suptitle("local planner at equal evaluation budget")
    fig.tight_layout()
    fig.savefig(RESULTS / f"{stem}.png", dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())

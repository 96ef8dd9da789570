"""Polishing benchmark: annealed plans before and after optax polishing (jaxdex.polish).

Per scene and seed: plan with jaxdex.local_plan (small budget), polish (speeds in [0, 1]
and start contacts, Adam through the smooth energy), then for the annealed and the
polished plan: exact Clarabel feasibility and total contact force, relaxed force and
equilibrium residual, friction margin 1 - max |f_t|/(mu f_n), smooth energy, and the
physics check (jaxdex.mjcheck, C MuJoCo, nominal + randomised worlds) of the written run
directory. Writes benchmarks/results/polish.csv (tidy: one row per scene, seed, variant
and metric) and polish.md.

    .venv/bin/python benchmarks/polish.py            # box_3f_rotate, sphere_3f_roll
    .venv/bin/python benchmarks/polish.py --quick    # box_3f_rotate, tiny budgets
"""

from __future__ import annotations

import argparse
import csv
import datetime
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax

from jaxdex.jaxsetup import enable_compilation_cache

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
METRICS = ("feasible", "phases_ok", "force_exact", "force_relaxed", "residual_relaxed",
           "cone_margin", "energy_smooth", "check_nominal_pass", "check_pass", "check_pos_err_mm",
           "check_ang_err_deg")


def write_run(dst: Path, scene_file: Path, plan) -> Path:
    from jaxdex.planjson import plan_to_dict, write_plan
    from jaxdex.timing import write_trajectory_csv

    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy(scene_file, dst / "scene.toml")
    d = plan_to_dict(plan)
    write_plan(dst / "plan.json", d)
    write_trajectory_csv(dst / "trajectory.csv", d)
    return dst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scenes", nargs="+", default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--chains", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--polish-steps", type=int, default=None)
    ap.add_argument("--randomise", type=int, default=None)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    enable_compilation_cache()
    q = args.quick
    scenes = args.scenes or (["box_3f_rotate"] if q else ["box_3f_rotate", "sphere_3f_roll"])
    seeds = args.seeds or [0]
    chains = args.chains or (32 if q else 64)
    steps = args.steps or (100 if q else 200)
    psteps = args.polish_steps or (20 if q else 40)
    rnd = args.randomise if args.randomise is not None else (0 if q else 2)

    from jaxdex import local_plan, polish
    from jaxdex.mjcheck import check_config, check_run

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in scenes:
            sf = ROOT / "configs" / "scenes" / f"{name}.toml"
            for seed in seeds:
                t0 = time.perf_counter()
                plan = local_plan.plan(str(sf), chains=chains, steps=steps, seed=seed)
                plan_s = time.perf_counter() - t0
                t0 = time.perf_counter()
                res = polish.polish_plan(plan, steps=psteps)
                pol_s = time.perf_counter() - t0
                variants = {"annealed": plan, "polished_candidate": res.candidate}
                base = {"scene": name, "seed": seed, "chains": chains, "steps": steps,
                        "polish_steps": psteps}
                rows += [base | {"variant": "both", "metric": "accepted",
                                 "value": float(res.accepted)},
                         base | {"variant": "both", "metric": "plan_s", "value": plan_s},
                         base | {"variant": "both", "metric": "polish_s", "value": pol_s},
                         base | {"variant": "polished_candidate", "metric": "speed_mean",
                                 "value": res.report["speed_mean"]},
                         base | {"variant": "polished_candidate", "metric": "start_shift_max",
                                 "value": res.report["start_shift_max"]}]
                for vname, key in (("annealed", "before"), ("polished_candidate", "after")):
                    for m in METRICS[:7]:
                        v = res.report[key][m]
                        rows.append(base | {"variant": vname, "metric": m,
                                            "value": float("nan") if v is None else float(v)})
                for vname, p in variants.items():
                    if p is None:
                        continue
                    run = write_run(Path(tmp) / f"{name}-{seed}-{vname}", sf, p)
                    t0 = time.perf_counter()
                    v = check_run(run, check_config(backend="mujoco", randomise=rnd))
                    rows += [
                        base | {"variant": vname, "metric": "check_nominal_pass",
                                "value": float(v["nominal_pass"])},
                        base | {"variant": vname, "metric": "check_pass",
                                "value": float(v["pass"])},
                        base | {"variant": vname, "metric": "check_pos_err_mm",
                                "value": 1e3 * (v["nominal_pos_error"] or float("inf"))},
                        base | {"variant": vname, "metric": "check_ang_err_deg",
                                "value": v["nominal_ang_error_deg"] or float("inf")},
                        base | {"variant": vname, "metric": "check_s",
                                "value": time.perf_counter() - t0}]
                print(f"{name} seed {seed}: plan {plan_s:.0f}s polish {pol_s:.0f}s accepted "
                      f"{res.accepted} force {res.report['before']['force_exact']:.4g} -> "
                      f"{res.report['after']['force_exact']:.4g}", file=sys.stderr, flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "polish.quick" if q else "polish"
    cols = ["scene", "seed", "chains", "steps", "polish_steps", "variant", "metric", "value"]
    with open(out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    table = {}
    for r in rows:
        table.setdefault((r["scene"], r["seed"], r["metric"]), {})[r["variant"]] = r["value"]
    lines = [
        "# Polishing benchmark (jaxdex.polish)", "",
        f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.machine()}, {os.cpu_count()} CPUs, load average {load:.1f} "
        "(shared machine: times are noisy; rerun on a quiet machine), "
        f"Python {platform.python_version()}, jax {jax.__version__} (cpu)",
        f"- command: `.venv/bin/python benchmarks/polish.py {' '.join(argv or sys.argv[1:])}`",
        f"- planner: {chains} chains x {steps} steps; polish: {psteps} Adam steps; check: C "
        f"MuJoCo, nominal + {rnd} randomised worlds",
        "- polished_candidate = the optimiser's best iterate (exact Clarabel numbers, physics "
        "check); it replaces the annealed plan only when accepted (feasible and exact force "
        "not larger). force_exact sums Clarabel's totals over phases 1..n: comparable only "
        "when every phase is feasible (phases_ok = n + 1)", "",
        "| scene | seed | metric | annealed | polished_candidate | both |",
        "|---|---|---|---|---|---|",
    ]
    for (sc, sd, m), v in table.items():
        cells = [v.get(k) for k in ("annealed", "polished_candidate", "both")]
        lines.append(f"| {sc} | {sd} | {m} | " + " | ".join(
            "" if c is None else f"{c:.4g}" for c in cells) + " |")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

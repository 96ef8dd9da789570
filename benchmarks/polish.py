"""Polishing benchmark: annealed plans before and after optax polishing (jaxdex.polish).

Per plan: polish (speeds in [0, 1] and start contacts, Adam on jaxdex.polish.objective,
exact re-checks with backtracking), then for the annealed and the polished plan: exact
Clarabel feasibility and total contact force, friction margin (1 - least friction scale
that keeps every phase exactly feasible), relaxed force and residual, and the physics
check (jaxdex.mjcheck, C MuJoCo, nominal + randomised worlds) of the run directory (the
polished one timed by jaxdex.timing like ``jaxdex plan``). Plans come from existing run
directories (``--runs``, made by ``jaxdex plan SCENE --seed S``) or are planned here (small
budget). Writes benchmarks/results/polish.csv (tidy: one row per scene, seed, variant and
metric) and polish.md.

    .venv/bin/python benchmarks/polish.py --runs RUN_DIR...   # polish existing plans
    .venv/bin/python benchmarks/polish.py            # plan + polish box_3f_rotate, sphere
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
METRICS = ("feasible", "phases_ok", "force_exact", "friction_margin", "force_relaxed",
           "residual_relaxed", "cone_margin", "objective")


def write_run(dst: Path, scene_file: Path, plan) -> Path:
    from jaxdex.planjson import plan_to_dict, write_plan
    from jaxdex.timing import write_trajectory_csv

    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy(scene_file, dst / "scene.toml")
    d = plan_to_dict(plan)
    write_plan(dst / "plan.json", d)
    write_trajectory_csv(dst / "trajectory.csv", d)
    return dst


def _uptime() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return " / ".join(f"{x:.2f}" for x in load)


def polish_rows(base: dict, plan, problem, annealed_run: Path | None, scene_file: Path,
                work: Path, psteps: int, rnd: int) -> list[dict]:
    """Polish one plan; rows of the tidy table (annealed and polished variants)."""
    from jaxdex import polish
    from jaxdex.mjcheck import check_config, check_run

    t0 = time.perf_counter()
    res = polish.polish_plan(plan, problem=problem, steps=psteps)
    pol_s = time.perf_counter() - t0
    r = res.report
    rows = [base | {"variant": "both", "metric": "accepted", "value": float(r["accepted"])},
            base | {"variant": "both", "metric": "polish_s", "value": pol_s},
            base | {"variant": "both", "metric": "optimise_s", "value": r["optimise_s"]},
            base | {"variant": "both", "metric": "exact_checks_s", "value": r["check_s"]},
            base | {"variant": "both", "metric": "exact_checks", "value": len(r["checked"])},
            base | {"variant": "polished", "metric": "line_step", "value": r["line_step"]},
            base | {"variant": "polished", "metric": "speed_mean", "value": r["speed_mean"]},
            base | {"variant": "polished", "metric": "start_shift_max",
                    "value": r["start_shift_max"]}]
    for vname, key in (("annealed", "before"), ("polished", "after")):
        for m in METRICS:
            v = r[key][m]
            rows.append(base | {"variant": vname, "metric": m,
                                "value": float("nan") if v is None else float(v)})
    tag = f"{base['scene']}-{base['seed']}"
    runs = {"polished": write_run(work / f"{tag}-polished", scene_file, res.candidate)}
    runs["annealed"] = annealed_run or write_run(work / f"{tag}-annealed", scene_file, plan)
    for vname, run in runs.items():
        t0 = time.perf_counter()
        v = check_run(run, check_config(backend="mujoco", randomise=rnd))
        rows += [
            base | {"variant": vname, "metric": "check_nominal_pass",
                    "value": float(v["nominal_pass"])},
            base | {"variant": vname, "metric": "check_pass", "value": float(v["pass"])},
            base | {"variant": vname, "metric": "check_pos_err_mm",
                    "value": 1e3 * (v.get("nominal_pos_error") or float("inf"))},
            base | {"variant": vname, "metric": "check_ang_err_deg",
                    "value": v.get("nominal_ang_error_deg") or float("inf")},
            base | {"variant": vname, "metric": "check_s", "value": time.perf_counter() - t0}]
    b, a = r["before"], r["after"]
    print(f"{tag}: polish {pol_s:.0f}s accepted {r['accepted']} force "
          f"{b['force_exact']:.4g} -> {a['force_exact']:.4g} margin {b['friction_margin']} -> "
          f"{a['friction_margin']} check {[row['value'] for row in rows[-10::5]]}",
          file=sys.stderr, flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="+", default=None, metavar="RUN_DIR",
                    help="polish the plans of these jaxdex plan run directories")
    ap.add_argument("--write-runs", default=None, metavar="DIR",
                    help="keep the written run directories here (default: a temporary one)")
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
    psteps = args.polish_steps or (20 if q else polish_default_steps())
    rnd = args.randomise if args.randomise is not None else (0 if q or args.runs else 2)
    for run in args.runs or []:
        if not (Path(run) / "plan.json").is_file() or not (Path(run) / "scene.toml").is_file():
            print(f"polish.py: error: {run}: not a run directory (needs scene.toml, plan.json)",
                  file=sys.stderr)
            return 2

    from jaxdex import local_plan, polish

    load0 = _uptime()
    t_all = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.write_runs) if args.write_runs else Path(tmp)
        if args.runs:
            for run in map(Path, args.runs):
                problem, plan = polish.load_run(run)
                base = {"scene": plan.scene.name, "seed": plan.seed, "run": run.name,
                        "polish_steps": psteps}
                rows += polish_rows(base, plan, problem, run, run / "scene.toml", work,
                                    psteps, rnd)
        for name in [] if args.runs else scenes:
            sf = ROOT / "configs" / "scenes" / f"{name}.toml"
            for seed in seeds:
                t0 = time.perf_counter()
                plan = local_plan.plan(str(sf), chains=chains, steps=steps, seed=seed)
                base = {"scene": name, "seed": seed, "run": f"plan {chains}x{steps}",
                        "polish_steps": psteps}
                rows.append(base | {"variant": "both", "metric": "plan_s",
                                    "value": time.perf_counter() - t0})
                rows += polish_rows(base, plan, None, None, sf, work, psteps, rnd)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "polish.quick" if q else "polish"
    cols = ["scene", "seed", "run", "polish_steps", "variant", "metric", "value"]
    with open(out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    table = {}
    for r in rows:
        table.setdefault((r["scene"], r["seed"], r["metric"]), {})[r["variant"]] = r["value"]
    source = (f"existing run directories ({len(args.runs)}: jaxdex plan SCENE --seed S, see "
              "their config.json)" if args.runs else f"planned here, {chains} chains x {steps} "
              "steps")
    lines = [
        "# Polishing benchmark (jaxdex.polish)", "",
        f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.machine()}, {os.cpu_count()} CPUs (shared), load average "
        f"(1/5/15 min) {load0} at the start, {_uptime()} at the end; total "
        f"{time.perf_counter() - t_all:.0f} s wall; Python {platform.python_version()}, "
        f"jax {jax.__version__} (cpu)",
        f"- command: `.venv/bin/python benchmarks/polish.py {' '.join(argv or sys.argv[1:])}`",
        f"- plans: {source}; polish: {psteps} Adam steps; check: C MuJoCo, nominal"
        + (f" + {rnd} randomised worlds" if rnd else ""),
        "- polished = the best exactly re-checked polished plan; it replaces the annealed plan "
        "only when accepted (every phase exactly feasible, goal reached, exact force lower, "
        "friction margin not lower). force_exact: sum of Clarabel's totals over phases 1..n "
        "(N); friction_margin: 1 - the least scale of the rolling/resting friction "
        "coefficients at which every phase is still exactly feasible (bisection, 1e-3); "
        "cone_margin: 1 - max |f_t|/(mu f_n) of the planned forces (0.1 by construction: "
        "they are solved at 0.9 mu); check_*: the physics check of the run directory", "",
    ]
    lines += summary_table(rows) + [
        "", "All metrics:", "",
        "| scene | seed | metric | annealed | polished | both |",
        "|---|---|---|---|---|---|",
    ]
    for (sc, sd, m), v in table.items():
        cells = [v.get(k) for k in ("annealed", "polished", "both")]
        lines.append(f"| {sc} | {sd} | {m} | " + " | ".join(
            "" if c is None else f"{c:.4g}" for c in cells) + " |")
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    return 0


def summary_table(rows: list[dict]) -> list[str]:
    """Markdown lines: one row per plan, before -> after (annealed -> polished)."""
    val: dict = {}
    for r in rows:
        val.setdefault((r["scene"], r["seed"]), {})[(r["variant"], r["metric"])] = r["value"]
    out = ["| scene | seed | accepted | force_exact N (annealed -> polished) | change | "
           "friction_margin | feasible (phases ok) | check nominal pass | check pos / ang "
           "error (mm / deg) | polish s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for (sc, sd), v in val.items():
        def g(var: str, m: str, v: dict = v) -> float:
            return v.get((var, m), float("nan"))

        fa, fp = g("annealed", "force_exact"), g("polished", "force_exact")
        out.append(
            f"| {sc} | {sd} | {g('both', 'accepted'):.0f} | {fa:.2f} -> {fp:.2f} | "
            f"{100 * (fp / fa - 1):+.1f} % | {g('annealed', 'friction_margin'):.3f} -> "
            f"{g('polished', 'friction_margin'):.3f} | {g('annealed', 'feasible'):.0f} "
            f"({g('annealed', 'phases_ok'):.0f}) -> {g('polished', 'feasible'):.0f} "
            f"({g('polished', 'phases_ok'):.0f}) | {g('annealed', 'check_nominal_pass'):.0f} -> "
            f"{g('polished', 'check_nominal_pass'):.0f} | "
            f"{g('annealed', 'check_pos_err_mm'):.2f} / {g('annealed', 'check_ang_err_deg'):.2f}"
            f" -> {g('polished', 'check_pos_err_mm'):.2f} / "
            f"{g('polished', 'check_ang_err_deg'):.2f} | {g('both', 'polish_s'):.0f} |")
    return out


def polish_default_steps() -> int:
    from jaxdex.polish import DEFAULT_CONFIG

    return int(DEFAULT_CONFIG.steps)


if __name__ == "__main__":
    raise SystemExit(main())

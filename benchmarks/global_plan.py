"""Global planner: solved / physically valid over seeds, search time and size, ablations.

    .venv/bin/python benchmarks/global_plan.py           # gait and wall 10 seeds, table 3
    .venv/bin/python benchmarks/global_plan.py --quick   # 1 seed of gait and wall, ablations
    .venv/bin/python benchmarks/global_plan.py --seeds 2 --scenes box_3f_rotate,sphere_3f_roll \
        --stem global_plan.annealed   # the scenes that need annealed (rolling) edges
    .venv/bin/python benchmarks/global_plan.py --seeds 10 --scenes table_pseudo_agent \
        --no-ablations --stem global_plan.table10   # the acceptance count for the table

Every run is ``jaxdex.global_plan.plan(scene, seed=s)`` (A*, relocation, pseudo-agents,
annealed motion edges when carried ones find no plan, default options, 600 s limit);
"valid" = ``jaxdex.validate`` passes on the plan.json dict. box_3f_rotate needs annealed
edges (rolling / sliding); its ablation "carried_only" (anneal_edges = 0) must fail.
Ablations (one seed each): relocation off on relocation_gait, obstacles ignored as contacts
on table_pseudo_agent and planar_wall; both must be reported unsolvable. Writes
benchmarks/results/global_plan.csv (one row per run) and global_plan.md (summary).
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
FULL_SEEDS = {"relocation_gait": 10, "planar_wall": 10, "table_pseudo_agent": 3,
              "box_3f_rotate": 1, "sphere_3f_roll": 1}
# ablations with carried edges only (anneal_edges=0): with annealed edges each would spend
# its anneal_edges budget of local plans before reporting unsolvable (minutes on 2 cores)
ABLATIONS = [("relocation_gait", "no_relocation", {"relocation": False, "anneal_edges": 0}),
             ("table_pseudo_agent", "no_pseudo_agents",
              {"obstacles_as_contacts": False, "anneal_edges": 0}),
             ("planar_wall", "no_pseudo_agents", {"obstacles_as_contacts": False,
                                                  "anneal_edges": 0}),
             ("box_3f_rotate", "carried_only", {"anneal_edges": 0})]
FIELDS = ["scene", "variant", "seed", "solved", "valid", "wall_s", "expansions",
          "force_solves", "relocations", "relocations_on_obstacle", "phases",
          "motion_length", "annealed_tried", "annealed_edges", "anneal_s", "reason"]


def run_one(scene_name: str, variant: str, seed: int, overrides: dict) -> dict:
    from jaxdex import global_plan as G
    from jaxdex.planjson import plan_to_dict
    from jaxdex.scene import load_scene
    from jaxdex.validate import validate

    scene = load_scene(ROOT / "configs" / "scenes" / f"{scene_name}.toml")
    t0 = time.perf_counter()
    gp = G.plan(scene, seed=seed, **overrides)
    wall = time.perf_counter() - t0
    valid = bool(validate(plan_to_dict(gp))["pass"]) if gp.feasible else False
    return {
        "scene": scene_name, "variant": variant, "seed": seed, "solved": bool(gp.feasible),
        "valid": valid, "wall_s": round(wall, 3), "expansions": gp.stats["expansions"],
        "force_solves": gp.stats["force_solves"], "relocations": len(gp.relocations),
        "relocations_on_obstacle": sum(bool(r["supported_by"]) for r in gp.relocations),
        "phases": len(gp.times), "motion_length": round(gp.terms["motion_length"], 5),
        "annealed_tried": gp.stats["annealed_tried"],
        "annealed_edges": sum(s["edge"] == "annealed" for s in gp.subgoals),
        "anneal_s": round(gp.stats["anneal_s"], 2), "reason": gp.reason,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per scene")
    ap.add_argument("--scenes", type=str, default=None, help="comma list")
    ap.add_argument("--no-ablations", action="store_true")
    ap.add_argument("--stem", default=None, help="result file stem (default global_plan)")
    args = ap.parse_args()
    seeds = dict(FULL_SEEDS)
    if args.quick:
        seeds = {"relocation_gait": 1, "planar_wall": 1, "table_pseudo_agent": 0,
                 "box_3f_rotate": 0, "sphere_3f_roll": 0}
    if args.seeds is not None:
        seeds = {k: args.seeds for k in seeds}
    if args.scenes:
        seeds = {k: v for k, v in seeds.items() if k in args.scenes.split(",")}
    rows = []
    for name, n in seeds.items():
        for s in range(n):
            rows.append(run_one(name, "full", s, {}))
            print(rows[-1], flush=True)
    if not args.no_ablations:
        for name, variant, ov in ABLATIONS:
            if args.scenes and name not in args.scenes.split(","):
                continue
            rows.append(run_one(name, variant, 0, ov))
            print(rows[-1], flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = args.stem or ("global_plan.quick" if args.quick else "global_plan")
    with open(RESULTS / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        "# Global planner (A*, relocation, pseudo-agents, annealed motion edges)", "",
        f"Date {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {platform.processor() or 'cpu'}, "
        f"{os.cpu_count()} cores, load average {load:.1f} at the end "
        "(a SHARED machine while other engineers worked: times are noisy upper bounds).",
        f"Command: `.venv/bin/python benchmarks/global_plan.py{' --quick' if args.quick else ''}`"
        ". Solved = a plan reaching the goal; valid = `jaxdex.validate` passes on plan.json.",
        "", "| scene | variant | runs | solved | valid | median s | max s | median expansions "
        "| median relocations (on obstacle) | median annealed edges (tried) | median anneal s |",
        "|---|---|---|---|---|---|---|---|---|---|---|"]
    keys = sorted({(r["scene"], r["variant"]) for r in rows}, key=lambda k: (k[1] != "full", k))
    for sc, var in keys:
        rr = [r for r in rows if r["scene"] == sc and r["variant"] == var]
        t = np.array([r["wall_s"] for r in rr])
        lines.append(
            f"| {sc} | {var} | {len(rr)} | {sum(r['solved'] for r in rr)} | "
            f"{sum(r['valid'] for r in rr)} | {np.median(t):.1f} | {t.max():.1f} | "
            f"{np.median([r['expansions'] for r in rr]):.0f} | "
            f"{np.median([r['relocations'] for r in rr]):.0f} "
            f"({np.median([r['relocations_on_obstacle'] for r in rr]):.0f}) | "
            f"{np.median([r['annealed_edges'] for r in rr]):.0f} "
            f"({np.median([r['annealed_tried'] for r in rr]):.0f}) | "
            f"{np.median([r['anneal_s'] for r in rr]):.1f} |")
    lines += ["", "Ablations must be unsolvable (solved = 0): "
              + "; ".join(f"{r['scene']}/{r['variant']}: {r['reason'] or 'SOLVED'}"
                          for r in rows if r["variant"] != "full"), ""]
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

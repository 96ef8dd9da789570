"""Global planner: solved / physically valid over seeds, search time and size, ablations.

    .venv/bin/python benchmarks/global_plan.py           # gait, wall, table 10 seeds
    .venv/bin/python benchmarks/global_plan.py --check-seeds relocation_gait=3  # session 3
    .venv/bin/python benchmarks/global_plan.py --quick   # 1 seed of gait and wall, ablations
    .venv/bin/python benchmarks/global_plan.py --seeds 2 --scenes box_3f_rotate,sphere_3f_roll \
        --stem global_plan.annealed   # the scenes that need annealed (rolling) edges
    .venv/bin/python benchmarks/global_plan.py --seeds 10 --scenes table_pseudo_agent \
        --no-ablations --stem global_plan.table10   # the acceptance count for the table
    .venv/bin/python benchmarks/global_plan.py --anneal-batch 4   # batched vs one at a time

Every run is ``jaxdex.global_plan.plan(scene, seed=s)`` (A*, relocation, pseudo-agents,
annealed motion edges when carried ones find no plan, default options, 600 s limit);
"valid" = ``jaxdex.validate`` passes on the plan.json dict; "check" = the physics check
``jaxdex check DIR --backend mujoco --randomise 0`` (C MuJoCo, nominal mass and friction,
default tolerances 5 mm / 3 deg) passes on the run directory that ``jaxdex plan`` would
write (scene.toml, plan.json, trajectory.csv from ``cmd_plan.timing_step``; 2D scenes on
planar joints since session 4); "unsupported": the check cannot model the object shape.
box_3f_rotate needs annealed edges (rolling / sliding); its ablation "carried_only"
(anneal_edges = 0) must fail.
Ablations (one seed each): relocation off on relocation_gait, obstacles ignored as contacts
on table_pseudo_agent and planar_wall; both must be reported unsolvable. Writes
benchmarks/results/global_plan.csv (one row per run) and global_plan.md (summary).

``--anneal-batch B``: B annealed edges from the start of box_3f_rotate (alternately one
rotation step each way; default 128 chains x 300 steps, 8 phases) solved in one batched
call (``GlobalPlanner.annealed_edges``) and one at a time (``annealed_edge``); compile and
steady-state annealing time apart; writes global_plan.anneal_batch.csv / .md.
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
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
FULL_SEEDS = {"table_pseudo_agent": 10, "planar_wall": 10, "relocation_gait": 10,
              "box_3f_rotate": 1, "sphere_3f_roll": 1}
# ablations with carried edges only (anneal_edges=0): with annealed edges each would spend
# its anneal_edges budget of local plans before reporting unsolvable (minutes on 2 cores)
ABLATIONS = [("relocation_gait", "no_relocation", {"relocation": False, "anneal_edges": 0}),
             ("table_pseudo_agent", "no_pseudo_agents",
              {"obstacles_as_contacts": False, "anneal_edges": 0}),
             ("planar_wall", "no_pseudo_agents", {"obstacles_as_contacts": False,
                                                  "anneal_edges": 0}),
             ("box_3f_rotate", "carried_only", {"anneal_edges": 0})]
ANNEALED = ("box_3f_rotate", "sphere_3f_roll")  # need annealed edges: minutes each
FIELDS = ["scene", "variant", "seed", "solved", "valid", "wall_s", "cpu_s", "expansions",
          "force_solves", "relocations", "relocations_on_obstacle", "phases",
          "motion_length", "annealed_tried", "annealed_edges", "anneal_s", "check",
          "check_pos_mm", "check_ang_deg", "check_s", "reason"]


def physics_check(scene_name: str, d: dict) -> tuple[str, float, float, float]:
    """("pass" | "fail" | "unsupported" | "no trajectory", pos err mm, ang err deg, s) of
    ``jaxdex check --backend mujoco --randomise 0`` on the run directory of plan dict d."""
    import tempfile

    from jaxdex import mjcheck
    from jaxdex.cmd_plan import timing_step
    from jaxdex.planjson import write_plan

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        (out / "scene.toml").write_text(
            (ROOT / "configs" / "scenes" / f"{scene_name}.toml").read_text())
        write_plan(out / "plan.json", d)
        _, err = timing_step(out, d)
        if err is not None:
            return "no trajectory", float("nan"), float("nan"), 0.0
        v = mjcheck.check_run(out, mjcheck.check_config(backend="mujoco", randomise=0))
    if not v.get("supported", True):
        return "unsupported", float("nan"), float("nan"), time.perf_counter() - t0
    pe, ae = v.get("nominal_pos_error"), v.get("nominal_ang_error_deg")
    return ("pass" if v["pass"] else "fail", float("inf") if pe is None else 1e3 * pe,
            float("inf") if ae is None else ae, time.perf_counter() - t0)


def run_one(scene_name: str, variant: str, seed: int, overrides: dict,
            check: bool = True) -> dict:
    from jaxdex import global_plan as G
    from jaxdex.planjson import plan_to_dict
    from jaxdex.scene import load_scene
    from jaxdex.validate import validate

    scene = load_scene(ROOT / "configs" / "scenes" / f"{scene_name}.toml")
    t0, c0 = time.perf_counter(), time.process_time()
    gp = G.plan(scene, seed=seed, **overrides)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    d = plan_to_dict(gp)
    valid = bool(validate(d)["pass"]) if gp.feasible else False
    chk, pe, ae, cs = (physics_check(scene_name, d) if check and gp.feasible
                       else ("-", float("nan"), float("nan"), 0.0))
    return {
        "scene": scene_name, "variant": variant, "seed": seed, "solved": bool(gp.feasible),
        "valid": valid, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
        "expansions": gp.stats["expansions"],
        "force_solves": gp.stats["force_solves"], "relocations": len(gp.relocations),
        "relocations_on_obstacle": sum(bool(r["supported_by"]) for r in gp.relocations),
        "phases": len(gp.times), "motion_length": round(gp.terms["motion_length"], 5),
        "annealed_tried": gp.stats["annealed_tried"],
        "annealed_edges": sum(s["edge"] == "annealed" for s in gp.subgoals),
        "anneal_s": round(gp.stats["anneal_s"], 2), "check": chk,
        "check_pos_mm": round(pe, 3), "check_ang_deg": round(ae, 3), "check_s": round(cs, 1),
        "reason": gp.reason,
    }


BATCH_MODES = ("one_at_a_time", "batched", "batched_per_edge_keys")


def anneal_batch(B: int, chains: int = 128, steps: int = 300,
                 modes: tuple = BATCH_MODES) -> int:
    """Batched vs one-at-a-time annealed edges (see the module docstring); every mode
    runs twice in the same process: the first call compiles, the second is steady state
    (compile cache warm), timed in CPU and wall time."""
    from jaxdex import global_plan as G
    from jaxdex.scene import load_scene

    scene = load_scene(ROOT / "configs" / "scenes" / "box_3f_rotate.toml")
    rows = []
    stem = "global_plan.anneal_batch"
    for mode in modes:
        opt = G.GlobalOptions(anneal_chains=chains, anneal_steps=steps,
                              anneal_shared_key=mode != "batched_per_edge_keys")
        for rep in ("first (compiles)", "second (steady)"):
            gp = G.GlobalPlanner(scene, opt)
            bs = [gp._move(gp.start, ("rot", 1 if e % 2 == 0 else -1)) for e in range(B)]
            t0, c0 = time.perf_counter(), time.process_time()
            res = (gp.annealed_edges(gp.start, bs, (0, 1, 2)) if mode != "one_at_a_time"
                   else [gp.annealed_edge(gp.start, b, (0, 1, 2)) for b in bs])
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            st = gp.stats
            rows.append({"mode": mode, "call": rep, "edges": B, "chains": chains,
                         "steps": steps, "phases": gp.opt.anneal_phases,
                         "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
                         "compile_s": round(st.get("anneal_compile_s", 0.0), 2),
                         "anneal_run_s": round(st.get("anneal_run_s", 0.0), 2),
                         "calls": st.get("anneal_batches", 0),
                         "feasible": sum(r is not None for r in res)})
            print(rows[-1], flush=True)
            _write_batch(rows, B, stem)
    return 0


def _write_batch(rows: list[dict], B: int, stem: str) -> None:
    with open(RESULTS / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    load = os.getloadavg()[0]
    lines = ["# Annealed edges: one batched call vs one call per edge", "",
             f"Date {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} cores, load average "
             f"{load:.1f} at the end (SHARED machine). Command: `.venv/bin/python "
             f"benchmarks/global_plan.py {' '.join(sys.argv[1:])}`. box_3f_rotate, {B} edges "
             "from the start; each mode called twice in one process (first call compiles, "
             "second is steady state); anneal run s = the annealing chunks only (compile and "
             "exact re-checks excluded). batched: one vmapped call, one run key shared by "
             "the edges (session 4); batched_per_edge_keys: one key per edge (session 3).",
             "", "| mode | call | edges | chains x steps | calls | compile s | anneal run s | "
             "wall s | CPU s | feasible |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['mode']} | {r['call']} | {r['edges']} | {r['chains']} x "
                     f"{r['steps']} | {r['calls']} | {r['compile_s']} | {r['anneal_run_s']} | "
                     f"{r['wall_s']} | {r['cpu_s']} | {r['feasible']} |")
    steady = {r["mode"]: r for r in rows if r["call"].startswith("second")}
    one = steady.get("one_at_a_time")
    for m in ("batched", "batched_per_edge_keys"):
        if one and m in steady:
            b = steady[m]
            lines.append(f"\nSteady state, one at a time / {m}: anneal run "
                         f"{one['anneal_run_s'] / max(b['anneal_run_s'], 1e-9):.2f}x, wall "
                         f"{one['wall_s'] / max(b['wall_s'], 1e-9):.2f}x, CPU "
                         f"{one['cpu_s'] / max(b['cpu_s'], 1e-9):.2f}x (> 1: batched faster).")
    (RESULTS / f"{stem}.md").write_text("\n".join(lines) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per scene")
    ap.add_argument("--scenes", type=str, default=None, help="comma list")
    ap.add_argument("--no-ablations", action="store_true")
    ap.add_argument("--stem", default=None, help="result file stem (default global_plan)")
    ap.add_argument("--no-check", action="store_true", help="skip the physics check")
    ap.add_argument("--check-seeds", default="", metavar="SCENE=N,...",
                    help="physics check only the first N seeds of these scenes (default all)")
    ap.add_argument("--anneal-batch", type=int, default=None, metavar="B",
                    help="only the batched-vs-sequential annealed edge timing with B edges")
    ap.add_argument("--anneal-size", default="128x300", metavar="CHAINSxSTEPS",
                    help="chains x steps of --anneal-batch (default 128x300)")
    ap.add_argument("--anneal-modes", default=",".join(BATCH_MODES),
                    help="comma list of --anneal-batch modes")
    args = ap.parse_args()
    if args.anneal_batch:
        RESULTS.mkdir(parents=True, exist_ok=True)
        ch, stp = (int(x) for x in args.anneal_size.split("x"))
        return anneal_batch(args.anneal_batch, ch, stp, tuple(args.anneal_modes.split(",")))
    seeds = dict(FULL_SEEDS)
    if args.quick:
        seeds = {"relocation_gait": 1, "planar_wall": 1, "table_pseudo_agent": 0,
                 "box_3f_rotate": 0, "sphere_3f_roll": 0}
    if args.seeds is not None:
        seeds = {k: args.seeds for k in seeds}
    if args.scenes:
        seeds = {k: v for k, v in seeds.items() if k in args.scenes.split(",")}
    limit = {k: int(v) for k, v in (x.split("=") for x in args.check_seeds.split(",") if x)}
    rows = []
    jobs = [(name, "full", s, {}) for name, n in seeds.items() if name not in ANNEALED
            for s in range(n)]
    if not args.no_ablations:  # cheap: before the scenes that need annealed edges
        jobs += [(name, variant, 0, ov) for name, variant, ov in ABLATIONS
                 if not args.scenes or name in args.scenes.split(",")]
    jobs += [(name, "full", s, {}) for name, n in seeds.items() if name in ANNEALED
             for s in range(n)]
    for name, variant, s, ov in jobs:
        check = (variant == "full" and not args.no_check
                 and s < limit.get(name, s + 1))
        rows.append(run_one(name, variant, s, ov, check=check))
        print(rows[-1], flush=True)
        write(rows, args)
    print(write(rows, args))
    return 0


def write(rows: list[dict], args: Any) -> str:
    """Write the csv and md of the rows so far (after every run); returns the md text."""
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
        f"Command: `.venv/bin/python benchmarks/global_plan.py {' '.join(sys.argv[1:])}`"
        ". Solved = a plan reaching the goal; valid = `jaxdex.validate` passes on plan.json; "
        "check = `jaxdex check --backend mujoco --randomise 0` passes (nominal; of the solved "
        "runs; 2D scenes on planar joints); worst = largest nominal pose "
        "error over the solved runs.",
        "", "| scene | variant | runs | solved | valid | check pass | check worst mm / deg "
        "| median wall s | max wall s | median CPU s | median expansions "
        "| median relocations (on obstacle) | median annealed edges (tried) | median anneal s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    keys = sorted({(r["scene"], r["variant"]) for r in rows}, key=lambda k: (k[1] != "full", k))
    for sc, var in keys:
        rr = [r for r in rows if r["scene"] == sc and r["variant"] == var]
        t = np.array([r["wall_s"] for r in rr])
        ck = [r for r in rr if r["check"] in ("pass", "fail")]
        if ck:
            chk = f"{sum(r['check'] == 'pass' for r in ck)}/{len(ck)}"
            worst = (f"{max(r['check_pos_mm'] for r in ck):.3g} / "
                     f"{max(r['check_ang_deg'] for r in ck):.3g}")
        else:
            chk = "unsupported" if any(r["check"] == "unsupported" for r in rr) else "-"
            worst = "-"
        lines.append(
            f"| {sc} | {var} | {len(rr)} | {sum(r['solved'] for r in rr)} | "
            f"{sum(r['valid'] for r in rr)} | {chk} | {worst} | {np.median(t):.1f} | "
            f"{t.max():.1f} | {np.median([r.get('cpu_s', np.nan) for r in rr]):.1f} | "
            f"{np.median([r['expansions'] for r in rr]):.0f} | "
            f"{np.median([r['relocations'] for r in rr]):.0f} "
            f"({np.median([r['relocations_on_obstacle'] for r in rr]):.0f}) | "
            f"{np.median([r['annealed_edges'] for r in rr]):.0f} "
            f"({np.median([r['annealed_tried'] for r in rr]):.0f}) | "
            f"{np.median([r['anneal_s'] for r in rr]):.1f} |")
    lines += ["", "Ablations must be unsolvable (solved = 0): "
              + "; ".join(f"{r['scene']}/{r['variant']}: {r['reason'] or 'SOLVED'}"
                          for r in rows if r["variant"] != "full"), ""]
    text = "\n".join(lines) + "\n"
    (RESULTS / f"{stem}.md").write_text(text)
    return text


if __name__ == "__main__":
    raise SystemExit(main())

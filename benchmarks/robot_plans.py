"""End-to-end robot plans (issue 7 acceptance): ``jaxdex plan`` on the two robot scenes.

    .venv/bin/python benchmarks/robot_plans.py              # 2 seeds per scene (~5 min)
    .venv/bin/python benchmarks/robot_plans.py --seeds 10   # the acceptance count
    .venv/bin/python benchmarks/robot_plans.py --quick      # 1 seed, three_arms_box only

Each run is a fresh ``jaxdex plan SCENE --seed S --chains C --steps N`` process (the
persistent compilation cache is shared, so compile time drops after the first run of
a scene). A run succeeds when the plan is feasible, ``jaxdex.validate`` passes on
plan.json alone, and the IK step reports residual < 1 mm, joint limits respected and
joint steps <= 0.1 rad between neighbouring samples. Writes
benchmarks/results/robot_plans.csv (one row per run) and robot_plans.md.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SCENES = ("three_arms_box", "puma_hand_cube")
FIELDS = ("scene", "seed", "chains", "steps", "rc", "feasible", "validation", "ik_ok",
          "ik_max_residual_mm", "ik_max_step_rad", "limits_ok", "success", "compile_s",
          "run_s", "ik_s", "references_s", "wall_s", "reference_duration_s",
          "collision_free", "colliding_samples", "audit_samples", "min_clearance_mm",
          "worst_pair", "max_tip_dev_mm", "max_contact_gap_mm", "error")


def audit_columns(out: Path, rob: dict) -> dict:
    """Collision / tip audit columns: robots.json["audit"], else ``audit_run`` on the run
    folder (the same function, for runs made before jaxdex plan recorded it)."""
    aud = rob.get("audit")
    if not aud or "min_clearance_m" not in aud:
        if not (out / "references.csv").is_file():
            return {}
        from jaxdex.robots.audit import audit_run

        try:
            aud = audit_run(out)
        except (OSError, ValueError, KeyError) as exc:
            return {"worst_pair": f"audit failed: {type(exc).__name__}"}
    return {"collision_free": aud["collision_free"],
            "colliding_samples": aud["colliding_samples"], "audit_samples": aud["samples"],
            "min_clearance_mm": round(aud["min_clearance_m"] * 1e3, 3),
            "worst_pair": "/".join(aud["worst_pair"]),
            "max_tip_dev_mm": round(aud["max_tip_deviation_m"] * 1e3, 4),
            "max_contact_gap_mm": round(aud["max_contact_gap_m"] * 1e3, 4)}


def run_one(scene: str, seed: int, chains: int, steps: int, tmp: Path) -> dict:
    out = tmp / f"{scene}-{seed}"
    cmd = [sys.executable, "-m", "jaxdex.cli", "plan", str(ROOT / "configs/scenes" /
                                                          f"{scene}.toml"),
           "--seed", str(seed), "--chains", str(chains), "--steps", str(steps),
           "--out", str(out), "--no-plots", "--quiet"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    wall = time.perf_counter() - t0
    if out.is_dir():
        (out / "stderr.txt").write_text(r.stderr)
    row = {k: "" for k in FIELDS}
    row.update(scene=scene, seed=seed, chains=chains, steps=steps, rc=r.returncode,
               wall_s=round(wall, 2))
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()
                 and not ln.startswith(("For simplicity", "-----"))]
        row["error"] = (lines or ["no summary.json"])[-1][:200]
        row["success"] = False
        return row
    rob = s.get("robots") or {}
    ik = rob.get("ik") or {}
    row.update(feasible=s.get("feasible"), validation=(s.get("validation") or {}).get("pass"),
               compile_s=round(float(s.get("compile_s") or 0), 2),
               run_s=round(float(s.get("run_s") or 0), 2),
               ik_ok=ik.get("ok"), limits_ok=ik.get("limits_ok"),
               ik_max_residual_mm=ik.get("max_residual_m", float("nan")) * 1e3,
               ik_max_step_rad=ik.get("max_step_rad"),
               ik_s=round(float(rob.get("ik_s") or 0), 2),
               references_s=round(float(rob.get("references_s") or 0), 2),
               reference_duration_s=rob.get("duration_s"), error=rob.get("error", ""))
    row.update(audit_columns(out, rob))
    row["success"] = bool(r.returncode == 0 and row["feasible"] and row["validation"]
                          and row["ik_ok"])
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--chains", type=int, default=64)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--scenes", nargs="*", default=list(SCENES))
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="keep each run's output folder under DIR (default: a temp dir)")
    ap.add_argument("--rescore", type=Path, default=None, metavar="CSV",
                    help="rebuild the tables from a robot_plans.csv and the run folders kept "
                         "under --keep (adds the audit columns); runs nothing")
    args = ap.parse_args(argv)
    if args.rescore is not None:
        return rescore(args, argv)
    seeds = 1 if args.quick else args.seeds
    scenes = ["three_arms_box"] if args.quick else args.scenes
    t0 = time.time()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=True)
            tmp = str(args.keep)
        for seed in range(args.seed_start, args.seed_start + seeds):
            for scene in scenes:  # seed-major: an interrupted run still covers both scenes
                row = run_one(scene, seed, args.chains, args.steps, Path(tmp))
                rows.append(row)
                print(json.dumps(row), flush=True)
                write_results(rows, args, scenes, time.time() - t0, argv)  # after each run
    print((RESULTS / f"{_name(args)}.md").read_text())
    return 0


def rescore(args: argparse.Namespace, argv: list[str] | None) -> int:
    """Re-read the rows of ``args.rescore`` and add the audit columns from ``args.keep``."""
    with open(args.rescore, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        for k in FIELDS:
            row.setdefault(k, "")
        for k in ("success", "feasible", "validation", "ik_ok", "limits_ok"):
            row[k] = {"True": True, "False": False}.get(row[k], row[k])
        out = args.keep / f"{row['scene']}-{row['seed']}"
        try:
            rob = json.loads((out / "robots.json").read_text())
        except (OSError, ValueError):
            rob = {}
        row.update(audit_columns(out, rob))
        print(json.dumps(row), flush=True)
    scenes = [s for s in SCENES if any(r["scene"] == s for r in rows)]
    args.chains, args.steps = rows[0]["chains"], rows[0]["steps"]
    write_results(rows, args, scenes, sum(float(r["wall_s"]) for r in rows), argv)
    print((RESULTS / f"{_name(args)}.md").read_text())
    return 0


def _name(args: argparse.Namespace) -> str:
    return "robot_plans.quick" if args.quick else "robot_plans"


def write_results(rows: list[dict], args: argparse.Namespace, scenes: list[str],
                  wall: float, argv: list[str] | None = None) -> None:
    """Write robot_plans.csv and .md for the runs so far."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    name = _name(args)
    with open(RESULTS / f"{name}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    cmd = " ".join(["benchmarks/robot_plans.py", *(argv if argv is not None else sys.argv[1:])])
    lines = [
        f"# robot plans end to end ({'quick' if args.quick else 'full'})", "",
        f"- date: {_dt.datetime.now(_dt.UTC):%Y-%m-%d %H:%M} UTC",
        f"- machine: {platform.platform()}, {os.cpu_count()} CPUs, load average {load} at "
        "the end (shared machine: timings are noisy)",
        f"- command: `.venv/bin/python {cmd}`",
        f"- settings: {args.chains} chains, {args.steps} annealing steps per chain (the robot"
        " scenes' [planner] chains/steps, what `jaxdex plan SCENE` runs); success ="
        " feasible and validate(plan.json) passes and IK residual < 1 mm, joint limits,"
        " joint steps <= 0.1 rad",
        "- audit (not part of success; jaxdex.robots.audit, MuJoCo mj_geomDistance on the"
        " robot model at every 5th 3 ms reference sample): collision-free = no link of a"
        " robot penetrates the object, the table, the floor or another robot / finger (a"
        " tip sphere on the object is the planned contact and is left out); tip dev ="
        " largest distance of a tip from the planned centres (linear between phases) along"
        " the references; contact gap = largest |distance| of a holding tip from the"
        " object",
        f"- wall time: {wall:.0f} s ({len(rows)} runs)", "",
        "| scene | success | feasible | validation | IK ok | max IK residual mm "
        "| max joint step rad | collision-free | min link clearance mm | max tip dev mm "
        "| max contact gap mm | median wall s | max wall s | median compile s "
        "| median run s |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
        "| ---: | ---: | ---: |",
    ]

    def med(v):
        v = sorted(float(x) for x in v if x not in ("", None))
        return v[len(v) // 2] if v else float("nan")

    for scene in scenes:
        rs = [r for r in rows if r["scene"] == scene]
        n = len(rs)

        def cnt(key, rs=rs):
            return sum(1 for r in rs if r[key] is True)

        res = [float(r["ik_max_residual_mm"]) for r in rs if r["ik_max_residual_mm"] != ""]
        stp = [float(r["ik_max_step_rad"]) for r in rs if r["ik_max_step_rad"] not in ("", None)]
        def col(key, f, rs=rs):
            v = [float(r[key]) for r in rs if r.get(key) not in ("", None)]
            return f(v) if v else float("nan")

        free = sum(1 for r in rs if r.get("collision_free") in (True, "True"))
        lines.append(
            f"| {scene} | {cnt('success')}/{n} | {cnt('feasible')}/{n} | {cnt('validation')}/{n}"
            f" | {cnt('ik_ok')}/{n} | {max(res, default=float('nan')):.3g} | "
            f"{max(stp, default=float('nan')):.3g} | {free}/{n} | "
            f"{col('min_clearance_mm', min):.3g} | {col('max_tip_dev_mm', max):.3g} | "
            f"{col('max_contact_gap_mm', max):.3g} | {med(r['wall_s'] for r in rs):.0f} | "
            f"{col('wall_s', max):.0f} | "
            f"{med(r['compile_s'] for r in rs):.0f} | {med(r['run_s'] for r in rs):.0f} |")
    lines.append("")
    (RESULTS / f"{name}.md").write_text("\n".join(lines))


if __name__ == "__main__":
    raise SystemExit(main())

"""Seed study of ``jaxdex plan`` as users run it (issue 4 quality, issue 8 acceptance).

    .venv/bin/python benchmarks/plan_seeds.py --seeds 20            # the three local scenes
    .venv/bin/python benchmarks/plan_seeds.py --seeds 2 --scenes box_3f_rotate --tag try
    .venv/bin/python benchmarks/plan_seeds.py --quick               # 1 seed, tiny budget
    .venv/bin/python benchmarks/plan_seeds.py --recheck DIR --tag t  # re-check kept runs

Each run is a fresh ``jaxdex plan SCENE --seed S --check --check-randomise 0`` process
with the scene's own [planner] chains / steps unless --chains / --steps are given (the
persistent compilation cache is shared, so compile time drops after the first run of a
scene). Per run: feasible (every phase passes the exact Clarabel check and no
collision), validation (``jaxdex.validate`` on plan.json alone), the nominal physics
check (C MuJoCo, as ``jaxdex check DIR``), run / compile / wall seconds and the CPU
seconds of the process. Writes benchmarks/results/plan_seeds[.TAG].csv (one row per run,
rewritten after every run) and .md.

``--recheck DIR`` plans nothing: it re-runs the nominal check (``jaxdex check RUN --backend
mujoco --randomise 0``) on the run folders a ``--keep DIR`` study left (after a change to
the check), keeping the plan columns of each folder's summary.json; the commit column
then reads ``<plan commit>/check <commit>``.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SCENES = ("box_3f_rotate", "sphere_3f_roll", "planar_box_3f")
FIELDS = ("scene", "seed", "chains", "steps", "rc", "feasible", "validation", "check",
          "check_supported", "nominal_pos_err_mm", "nominal_ang_err_deg", "energy",
          "run_s", "compile_s", "wall_s", "cpu_s", "commit", "error")


def _commit() -> str:
    """HEAD's short hash, with ``+`` when the tracked files differ from it."""
    git = ["git", "-C", str(ROOT)]
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    dirty = subprocess.run([*git, "diff", "--quiet", "HEAD", "--", "jaxdex", "kernels",
                            "configs"]).returncode != 0
    return head + ("+" if dirty else "")


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_one(scene: str, seed: int, chains: int | None, steps: int | None, tmp: Path) -> dict:
    """One ``jaxdex plan --check`` process; returns its result row."""
    out = tmp / f"{scene}-{seed}"
    cmd = [sys.executable, "-m", "jaxdex.cli", "plan", str(ROOT / "configs/scenes" /
                                                          f"{scene}.toml"),
           "--seed", str(seed), "--out", str(out), "--no-plots", "--quiet", "--check",
           "--check-randomise", "0"]
    cmd += ["--chains", str(chains)] if chains else []
    cmd += ["--steps", str(steps)] if steps else []
    commit, c0, t0 = _commit(), _children_cpu(), time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, cwd=ROOT)
    row = {k: "" for k in FIELDS}
    row.update(scene=scene, seed=seed, rc=r.returncode, commit=commit,
               wall_s=round(time.perf_counter() - t0, 2),
               cpu_s=round(_children_cpu() - c0, 2))
    try:
        s = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
        row["error"] = (lines or ["no summary.json"])[-1][:200]
        return row
    c = s.get("check") or {}
    mm = c.get("nominal_pos_error")
    row.update(chains=s.get("chains", chains), steps=s.get("steps", steps),
               feasible=s.get("feasible"),
               validation=(s.get("validation") or {}).get("pass"),
               check=c.get("nominal_pass", c.get("pass")), check_supported=c.get("supported"),
               nominal_pos_err_mm="" if mm is None else round(1e3 * mm, 3),
               nominal_ang_err_deg=c.get("nominal_ang_error_deg", ""),
               energy=s.get("best_energy"),
               run_s=round(float(s.get("run_s") or 0), 2),
               compile_s=round(float(s.get("compile_s") or 0), 2),
               error=c.get("error", ""))
    return row


def recheck_one(scene: str, seed: int, base: Path, old: dict) -> dict:
    """Re-run the nominal check on a kept run folder; the plan columns come from ``old``
    (the folder's row of an earlier study) or its summary.json."""
    out = base / f"{scene}-{seed}"
    s = json.loads((out / "summary.json").read_text())
    cmd = [sys.executable, "-m", "jaxdex.cli", "check", str(out), "--backend", "mujoco",
           "--randomise", "0", "--brief"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, cwd=ROOT)
    row = {k: "" for k in FIELDS} | old
    row.update(scene=scene, seed=seed, chains=s.get("chains"), steps=s.get("steps"),
               feasible=s.get("feasible"), validation=(s.get("validation") or {}).get("pass"),
               energy=s.get("best_energy"), run_s=round(float(s.get("run_s") or 0), 2),
               compile_s=round(float(s.get("compile_s") or 0), 2),
               commit=f"{old.get('commit') or '?'}/check {_commit()}", error="")
    try:
        c = json.loads(r.stdout)
    except ValueError:
        row.update(check="", error=(r.stderr.strip().splitlines() or ["no verdict"])[-1][:200])
        return row
    mm = c.get("nominal_pos_error")
    row.update(check=c.get("nominal_pass", c.get("pass")), check_supported=c.get("supported"),
               nominal_pos_err_mm="" if mm is None else round(1e3 * mm, 3),
               nominal_ang_err_deg=c.get("nominal_ang_error_deg", ""),
               error=c.get("error", ""))
    return row


def _med(v: list) -> float:
    v = sorted(float(x) for x in v if x not in ("", None))
    return v[len(v) // 2] if v else float("nan")


def write_results(rows: list[dict], name: str, wall: float, argv: list[str]) -> None:
    """Write NAME.csv and NAME.md for the runs so far."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / f"{name}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    lines = [
        "# jaxdex plan seed study", "",
        f"- date: {_dt.datetime.now(_dt.UTC):%Y-%m-%d %H:%M} UTC",
        f"- machine: {platform.machine()}, {os.cpu_count()} CPUs, load average {load} at "
        "the end (a load above ~2 means other jobs shared the cores: times are pessimistic)",
        f"- command: `.venv/bin/python benchmarks/plan_seeds.py {' '.join(argv)}`",
        "- per run: `jaxdex plan SCENE --seed S --check --check-randomise 0` (scene's"
        " [planner] chains / steps unless given); feasible = exact Clarabel check ok in every"
        " phase, no collision; check = nominal physics check, C MuJoCo (5 mm / 3 deg)",
        f"- wall time: {wall:.0f} s ({len(rows)} runs); code: commits "
        f"{', '.join(dict.fromkeys(r['commit'] for r in rows))} (column commit of the csv)", "",
        "| scene | chains x steps | feasible | validation | check pass | median run s "
        "| max run s | median CPU s | median compile s |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for scene in dict.fromkeys(r["scene"] for r in rows):
        rs = [r for r in rows if r["scene"] == scene]
        n = len(rs)
        sup = [r for r in rs if r["check_supported"] is not False]
        chk = (f"{sum(r['check'] is True for r in rs)}/{n}" if sup else "unsupported")
        runs = [float(r["run_s"]) for r in rs if r["run_s"] != ""]
        lines.append(
            f"| {scene} | {rs[0]['chains']} x {rs[0]['steps']} "
            f"| {sum(r['feasible'] is True for r in rs)}/{n} "
            f"| {sum(r['validation'] is True for r in rs)}/{n} | {chk} "
            f"| {_med(runs):.1f} | {max(runs, default=float('nan')):.1f} "
            f"| {_med([r['cpu_s'] for r in rs]):.1f} | {_med([r['compile_s'] for r in rs]):.1f} |")
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--chains", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--scenes", type=str, default=",".join(SCENES), help="comma list")
    ap.add_argument("--tag", type=str, default=None, help="write plan_seeds.TAG.{csv,md}")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="keep each run's folder under DIR (default: a temp dir)")
    ap.add_argument("--recheck", type=Path, default=None, metavar="DIR",
                    help="re-check the SCENE-SEED folders under DIR (no planning)")
    ap.add_argument("--from-csv", type=Path, default=None, metavar="CSV",
                    help="with --recheck: the earlier study's csv (its wall/CPU/commit columns)")
    a = ap.parse_args(argv)
    scenes = ["box_3f_rotate"] if a.quick else a.scenes.split(",")
    seeds = 1 if a.quick else a.seeds
    chains, steps = (64, 50) if a.quick else (a.chains, a.steps)
    name = "plan_seeds" + (".quick" if a.quick else "") + (f".{a.tag}" if a.tag else "")
    t0, rows = time.time(), []
    if a.recheck is not None:
        old = {}
        if a.from_csv is not None:
            with open(a.from_csv, newline="") as fh:
                old = {(r["scene"], int(r["seed"])): r for r in csv.DictReader(fh)}
        for seed in range(a.seed_start, a.seed_start + seeds):
            for scene in scenes:
                if (a.recheck / f"{scene}-{seed}" / "summary.json").is_file():
                    rows.append(recheck_one(scene, seed, a.recheck, old.get((scene, seed), {})))
                    print(json.dumps(rows[-1]), flush=True)
                    write_results(rows, name, time.time() - t0, argv)
        print((RESULTS / f"{name}.md").read_text())
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        if a.keep is not None:
            a.keep.mkdir(parents=True, exist_ok=True)
            base = a.keep
        for seed in range(a.seed_start, a.seed_start + seeds):
            for scene in scenes:  # seed-major: an interrupted study covers every scene
                rows.append(run_one(scene, seed, chains, steps, base))
                print(json.dumps(rows[-1]), flush=True)
                write_results(rows, name, time.time() - t0, argv)
    print((RESULTS / f"{name}.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

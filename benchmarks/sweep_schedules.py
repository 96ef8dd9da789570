"""Schedules sweep: run (or resume) ``configs/sweeps/schedules.toml``, plot it, and report
which schedule is better than ``default`` with non-overlapping 95 % intervals.

    .venv/bin/python benchmarks/sweep_schedules.py                # full sweep (~30 min)
    .venv/bin/python benchmarks/sweep_schedules.py --report-only  # tables -> report again
    .venv/bin/python benchmarks/sweep_schedules.py --quick        # smoke sweep, temp dir
    .venv/bin/python benchmarks/sweep_schedules.py --sweep S.toml # another sweep file

Writes the table, traces, resolved sweep and plots to benchmarks/results/sweep_schedules/
(``results.csv``, ``results.parquet``, ``traces.parquet``, ``sweep.json``,
``plots/*.png|pdf``, ``plots/stats.json``) and the report to
benchmarks/results/sweep_schedules.md (+ ``.csv``: one row per config). The per-batch
part files (rows/, traces/, done/) are removed after the merge (``--keep-parts`` keeps
them; a rerun then resumes instead of starting over).

"Better" (the issue's acceptance test): the config's interval lies entirely on the
better side of default's interval, for the IQM of the scene-normalised PAR2 cost
(stratified bootstrap over scenes) or for the success rate (stratified bootstrap).
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
BASELINE = "default"


def _jaxdex(*args: str) -> None:
    r = subprocess.run([sys.executable, "-m", "jaxdex.cli", *args], cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"jaxdex {' '.join(args)} failed with exit {r.returncode}")


def _summary(t: dict, baseline: str) -> tuple[list[dict], dict]:
    from jaxdex import statplots, stats

    configs = list(dict.fromkeys(str(c) for c in t["config_id"]))
    scenes = list(dict.fromkeys(str(s) for s in t["scene"]))
    cid = np.asarray([str(c) for c in t["config_id"]])
    sc = np.asarray([str(s) for s in t["scene"]])
    feas = np.asarray(t["feasible"], bool)
    e2f = np.asarray(t["evaluations_to_feasible"], np.float64)
    best = np.asarray(t["best_energy"], np.float64)
    iqm = statplots.iqm_table(t)
    poi = statplots.poi_table(t, baseline)
    # final best energy, divided by the scene's mean over all runs (a common scale per scene)
    scale = {s: float(np.mean(best[sc == s])) for s in scenes}
    scale = {s: v if np.isfinite(v) and v > 0 else 1.0 for s, v in scale.items()}
    rows = []
    for c in configs:
        m = cid == c
        succ = stats.stratified_bootstrap_ci(
            {s: feas[m & (sc == s)].astype(np.float64) for s in scenes}, np.mean, rng=0)
        fin = e2f[m][np.isfinite(e2f[m])]
        eq = stats.stratified_bootstrap_ci(
            {s: best[m & (sc == s)] / scale[s] for s in scenes}, stats.iqm, rng=0)
        row = {"config_id": c, "runs": int(m.sum()),
               "success": succ.estimate, "success_lo": succ.lo, "success_hi": succ.hi,
               "iqm_par2": iqm[c].estimate, "iqm_lo": iqm[c].lo, "iqm_hi": iqm[c].hi,
               "median_e2f_solved": float(np.median(fin)) if fin.size else np.inf,
               "median_best_energy": float(np.median(best[m])),
               "iqm_best_energy": eq.estimate, "iqm_best_lo": eq.lo, "iqm_best_hi": eq.hi,
               "poi_vs_default": poi[c].estimate if c in poi else np.nan,
               "poi_lo": poi[c].lo if c in poi else np.nan,
               "poi_hi": poi[c].hi if c in poi else np.nan}
        for s in scenes:
            row[f"success[{s}]"] = float(feas[m & (sc == s)].mean()) if (m & (sc == s)).any() \
                else np.nan
        rows.append(row)
    base = next((r for r in rows if r["config_id"] == baseline), rows[0])
    verdict = {"baseline": base["config_id"], "better": [], "worse": []}
    for r in rows:
        if r is base:
            continue
        why = []
        if r["iqm_hi"] < base["iqm_lo"]:
            why.append("IQM of PAR2 cost")
        if r["success_lo"] > base["success_hi"]:
            why.append("success rate")
        if r["iqm_best_hi"] < base["iqm_best_lo"]:
            why.append("final best energy")
        if why:
            verdict["better"].append((r["config_id"], why))
        if (r["iqm_lo"] > base["iqm_hi"] or r["success_hi"] < base["success_lo"]
                or r["iqm_best_lo"] > base["iqm_best_hi"]):
            verdict["worse"].append(r["config_id"])
    return rows, verdict


def _report(out: Path, md: Path, command: str, wall_s: float | None, load: tuple,
            note: str = "") -> None:
    import json

    from jaxdex import tables

    t = tables.read_results(out)
    sweep = json.loads((out / "sweep.json").read_text()) if (out / "sweep.json").is_file() \
        else {}
    configs = list(dict.fromkeys(str(c) for c in t["config_id"]))
    baseline = BASELINE if BASELINE in configs else configs[0]
    rows, verdict = _summary(t, baseline)
    with open(md.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    batches = {}
    for b, c, r, n in zip(t["batch_id"], t["compile_s"], t["run_s"], t["batch_size"],
                          strict=True):
        batches.setdefault(str(b), (float(c), float(r) * int(n)))
    comp = sum(v[0] for v in batches.values())
    run = sum(v[1] for v in batches.values())
    scenes = list(dict.fromkeys(str(s) for s in t["scene"]))
    seeds = sorted({int(s) for s in t["seed"]})
    per_run = sorted({(int(c), int(n)) for c, n in zip(t["chains"], t["n_steps"],
                                                      strict=True)})
    f3 = lambda x: f"{x:.3g}"  # noqa: E731
    L = [
        f"# {md.stem}", "",
        f"- date: {datetime.now(UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.machine()}  {os.cpu_count()} CPUs, load average at start/end: "
        f"{load[0]:.1f}/{load[1]:.1f} (shared machine: other engineers' jobs ran at the same "
        "time; times are pessimistic; rerun on a quiet machine)",
        f"- command: `{command}`" + (f"; code: {note}" if note else ""),
        f"- sweep: `{sweep.get('source', '?')}`: {len(configs)} configs x {len(scenes)} scenes "
        f"({', '.join(scenes)}) x {len(seeds)} seeds = {tables.n_rows(t)} runs; chains x steps "
        f"per run: {', '.join(f'{c} x {n}' for c, n in per_run)}",
        (f"- wall time of the sweep run: {wall_s:.0f} s; " if wall_s is not None else "- ")
        + f"recorded compile {comp:.0f} s (summed over {len(batches)} batches) and run "
        f"{run:.0f} s",
        "- feasible: best energy below the smallest active indicator weight (every collision,"
        " equilibrium and workspace indicator zero, relaxed force solve); cost of a run: "
        "energy evaluations of all its chains until the first feasible chain (PAR2: "
        "unsolved = 2 x the run's evaluations); IQM normalised by the scene's budget per run",
        "",
        "| config | runs | success [95 % CI] | IQM PAR2/budget [95 % CI] (lower better) | "
        "median evals to feasible (solved) | median best E | IQM best E / scene mean "
        "[95 % CI] | P(better than "
        f"{baseline}) [95 % CI] | " + " | ".join(f"success {s}" for s in scenes) + " |",
        "|---" * (8 + len(scenes)) + "|",
    ]
    for r in rows:
        poi = "-" if not np.isfinite(r["poi_vs_default"]) else (
            f"{r['poi_vs_default']:.2f} [{r['poi_lo']:.2f}, {r['poi_hi']:.2f}]")
        L.append(f"| {r['config_id']} | {r['runs']} | {r['success']:.2f} [{r['success_lo']:.2f},"
                 f" {r['success_hi']:.2f}] | {f3(r['iqm_par2'])} [{f3(r['iqm_lo'])}, "
                 f"{f3(r['iqm_hi'])}] | {f3(r['median_e2f_solved'])} | "
                 f"{f3(r['median_best_energy'])} | {f3(r['iqm_best_energy'])} "
                 f"[{f3(r['iqm_best_lo'])}, {f3(r['iqm_best_hi'])}] | {poi} | "
                 + " | ".join(f"{r[f'success[{s}]']:.2f}" for s in scenes) + " |")
    L.append("")
    if verdict["better"]:
        names = "; ".join(f"**{c}** ({' and '.join(w)})" for c, w in verdict["better"])
        L.append(f"**Verdict:** better than `{verdict['baseline']}` with non-overlapping 95 % "
                 f"intervals: {names}.")
    else:
        L.append(f"**Verdict:** no schedule is better than `{verdict['baseline']}` with "
                 "non-overlapping 95 % intervals (IQM of PAR2 cost, success rate, or IQM of "
                 "the final best energy).")
    if verdict["worse"]:
        L.append(f"Worse than `{verdict['baseline']}` with non-overlapping intervals: "
                 + ", ".join(f"`{c}`" for c in verdict["worse"]) + ".")
    rel = os.path.relpath(out, ROOT)
    L += ["", f"Plots (PNG + PDF, from the table only: `jaxdex plot {rel} --baseline "
          f"{baseline}`): `{rel}/plots/`: ecdf_evaluations, success_vs_budget, final_energy, "
          "performance_profile, iqm, probability_of_improvement, traces; intervals also in "
          f"`{rel}/plots/stats.json`."]
    md.write_text("\n".join(L) + "\n")
    print("\n".join(L))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke sweep into a temp dir")
    ap.add_argument("--sweep", default=None, help="sweep TOML (default schedules.toml)")
    ap.add_argument("--out", default=None, help="sweep directory")
    ap.add_argument("--report-only", action="store_true", help="no sweep run, report only")
    ap.add_argument("--keep-parts", action="store_true", help="keep rows/ traces/ done/")
    ap.add_argument("--note", default="", help="text for the report (e.g. the code version)")
    ap.add_argument("--wall", type=float, default=None,
                    help="with --report-only: the wall time of the sweep run, for the report")
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    tmp = tempfile.mkdtemp(prefix="jaxdex-sched-") if a.quick else None
    sweep = a.sweep or str(ROOT / "configs" / "sweeps" / ("smoke.toml" if a.quick
                                                         else "schedules.toml"))
    out = Path(a.out or (Path(tmp) / "sweep" if a.quick else RESULTS / "sweep_schedules"))
    md = RESULTS / ("sweep_schedules.quick.md" if a.quick else "sweep_schedules.md")
    wall = a.wall
    if not a.report_only:
        t0 = time.perf_counter()
        _jaxdex("sweep", sweep, "--out", str(out))
        wall = time.perf_counter() - t0
        if not a.keep_parts:
            for part in ("rows", "traces", "done"):
                shutil.rmtree(out / part, ignore_errors=True)
    from jaxdex import tables

    cfgs = list(dict.fromkeys(str(c) for c in tables.read_results(out)["config_id"]))
    _jaxdex("plot", str(out), "--baseline", BASELINE if BASELINE in cfgs else cfgs[0])
    cmd = " ".join([".venv/bin/python benchmarks/sweep_schedules.py", *sys.argv[1:]])
    _report(out, md, cmd, wall, (load0, os.getloadavg()[0]), a.note)
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Smoke sweep timing: wall and CPU time of ``configs/sweeps/smoke.toml``, cold (empty
compilation cache) and warm (cache filled by the cold run), with the compile count.

    .venv/bin/python benchmarks/sweep_smoke.py            # smoke.toml, cold then warm
    .venv/bin/python benchmarks/sweep_smoke.py --quick    # the toy scene only, cold

Each run is a fresh process (``jaxdex.sweep.run_sweep`` on a new output folder) with
``JAXDEX_CACHE`` pointing to a temporary cache. Target (issue 9): the smoke sweep under
3 minutes on 2 cores. Writes benchmarks/results/sweep_smoke.csv and .md.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

CHILD = r"""
import json, sys, time
import jax
from jaxdex.jaxsetup import enable_compilation_cache
from jaxdex import sweep as sw, tables
s = sw.load_sweep(sys.argv[1])
if sys.argv[3] == "toy":
    s = sw.parse_sweep({**__import__("tomllib").loads(open(s.where).read()),
                        "scenes": [{"name": x.label, **x.toy} for x in s.scenes
                                   if x.toy is not None]}, s.where)
if sw.needs_x64(s):
    jax.config.update("jax_enable_x64", True)
enable_compilation_cache()
t = sw.run_sweep(s, sys.argv[2], progress=False)
first = {}
for b, c, r, n in zip(t["batch_id"], t["compile_s"], t["run_s"], t["batch_size"]):
    first.setdefault(str(b), (float(c), float(r) * int(n)))
print(json.dumps({"compiles": len(sw.COMPILED), "batches": len(first),
                  "compile_s": sum(v[0] for v in first.values()),
                  "run_s": sum(v[1] for v in first.values()),
                  "rows": tables.n_rows(t), "feasible": int(sum(map(bool, t["feasible"])))}))
"""


def _run(sweep: str, out: Path, cache: Path, which: str) -> dict:
    env = {**os.environ, "JAXDEX_CACHE": str(cache)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", CHILD, sweep, str(out), which], env=env,
                       capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"sweep run failed:\n{r.stderr[-3000:]}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": round(wall, 2), "cpu_s": round(cpu, 2), **res}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="toy scene only, cold run only")
    ap.add_argument("--sweep", default=str(ROOT / "configs" / "sweeps" / "smoke.toml"))
    a = ap.parse_args()
    load0 = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="jaxdex-sweep-bench-") as tmp:
        cache = Path(tmp) / "cache"
        runs = [("cold", "toy" if a.quick else "all")]
        if not a.quick:
            runs.append(("warm", "all"))
        for label, which in runs:
            res = _run(a.sweep, Path(tmp) / f"out-{label}", cache, which)
            rows.append({"sweep": Path(a.sweep).stem + ("[toy]" if which == "toy" else ""),
                         "cache": label, **res})
            print(json.dumps(rows[-1]), flush=True)
    load1 = os.getloadavg()[0]
    name = "sweep_smoke" + (".quick" if a.quick else "")
    RESULTS.mkdir(parents=True, exist_ok=True)
    with open(RESULTS / f"{name}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cmd = "`.venv/bin/python benchmarks/sweep_smoke.py" + (" --quick`" if a.quick else "`")
    lines = [
        f"# {name}", "",
        f"- date: {datetime.now(UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.machine()}  {os.cpu_count()} CPUs, load average at "
        f"start/end: {load0:.1f}/{load1:.1f} (shared machine: other jobs ran; wall times "
        "are pessimistic, CPU time less so)",
        f"- command: {cmd}",
        "- target: smoke sweep < 3 min wall on 2 cores", "",
        "| sweep | cache | wall s | CPU s | compiles | batches | compile s | run s | rows |"
        " feasible |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['sweep']} | {r['cache']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
                     f"{r['compiles']} | {r['batches']} | {r['compile_s']:.1f} | "
                     f"{r['run_s']:.1f} | {r['rows']} | {r['feasible']} |")
    lines += ["", "compile s / run s: sums over batches as recorded in the table (compile_s "
              "is 0 for a batch that reused a program); compiles: programs compiled in the "
              "process (`jaxdex.sweep.COMPILED`; a warm persistent cache makes them fast, not "
              "fewer)."]
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    print(RESULTS / f"{name}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

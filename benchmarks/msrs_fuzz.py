"""MSRS on random paths that are not in the repository (a robustness check, not a test).

    .venv/bin/python benchmarks/msrs_fuzz.py [--seed S] [--cases N]   # results/msrs_fuzz.md

Generator (seeded, numpy default_rng(S)): per case d in {3, 6, 7, 12} joints, a stopping
polyline (2-11 points), a blended polyline (3-7 points, blend 5-45 % of the shortest
segment) or a not-a-knot spline through chord-length knots (2-7 points); points are a
cumulative sum of N(0, s^2) steps, s in {0.05, 0.3, 1, 3} rad; limits per joint uniform:
vmax 0.2-5 rad/s, amax 0.5-20 rad/s^2, jmax 2-200 rad/s^3. Both modes are planned (the
public jaxdex.msrs.plan) and checked:
- the joint limits when sampled at 1 kHz (Trajectory.sample): ratio <= 1.001;
- improved never slower than original (relative excess <= 1e-12);
- on polylines, an append of one random point at a random time (Trajectory.append): the
  new trajectory equals the old one before the switch and is continuous in q, qd, qdd at
  it (to 1e-9), and its samples after the switch keep the limits.
A case fails on any excess, error or exception; the table lists the worst values.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def gen_case(rng: np.random.Generator) -> tuple[str, dict, tuple, float]:
    """One random case: (kind, path spec, (vmax, amax, jmax), step scale)."""
    d = int(rng.choice([3, 6, 7, 12]))
    kind = str(rng.choice(["polyline", "polyline_blend", "spline"]))
    n = int(rng.integers(2, 8 if kind != "polyline" else 12))
    if kind == "polyline_blend":
        n = max(n, 3)
    scale = float(rng.choice([0.05, 0.3, 1.0, 3.0]))
    pts = np.cumsum(rng.normal(scale=scale, size=(n, d)), axis=0)
    lims = (rng.uniform(0.2, 5.0, d), rng.uniform(0.5, 20.0, d), rng.uniform(2.0, 200.0, d))
    if kind == "spline":
        return kind, {"kind": "spline", "points": pts}, lims, scale
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    blend = 0.0 if kind == "polyline" else float(rng.uniform(0.05, 0.45) * seg.min())
    return kind, {"kind": "polyline", "points": pts, "blend": blend}, lims, scale


def run_case(rng, msrs, user_error: type, max_ratio) -> tuple[str, dict, list[str]]:
    """One case: its tag, worst values and failures (max_ratio: benchmarks/msrs.py's
    sampled check)."""
    kind, spec, lims, scale = gen_case(rng)
    d = spec["points"].shape[1]
    tag = f"{kind} n={spec['points'].shape[0]} d={d} s={scale}"
    worst = {"ratio": 0.0, "slower": 0.0, "cont": 0.0, "prefix": 0.0, "appended_ratio": 0.0}
    fails = []
    tr = {m: msrs.plan(spec, *lims, mode=m) for m in ("original", "improved")}
    worst["slower"] = tr["improved"].duration / tr["original"].duration - 1
    if worst["slower"] > 1e-12:
        fails.append(f"improved slower by {worst['slower']:.3e}")
    for m, t in tr.items():
        r = float(max_ratio(t))
        worst["ratio"] = max(worst["ratio"], r)
        if r > 1.001:
            fails.append(f"{m}: limit ratio {r:.5f} at 1 kHz")
    if kind != "spline":
        for m, t in tr.items():
            extra = spec["points"][-1] + rng.normal(scale=scale, size=(1, d))
            t_s = float(rng.uniform(0.05, 0.9)) * t.duration
            try:
                nt = t.append(extra, t_s)
            except user_error as e:  # no spline boundary left: a documented refusal
                if "too late" not in str(e):
                    raise
                continue
            sw = nt.switch_time
            a, b = t.sample(np.array([sw])), nt.sample(np.array([sw]))
            cont = max(float(np.max(np.abs(a[k] - b[k]))) for k in range(3))
            tt = np.linspace(0.0, sw, 200)
            sa, sb = t.sample(tt), nt.sample(tt)
            pre = max(float(np.max(np.abs(sa[k] - sb[k]))) for k in range(3))
            r = float(max_ratio(nt, t0=sw))
            worst["cont"] = max(worst["cont"], cont)
            worst["prefix"] = max(worst["prefix"], pre)
            worst["appended_ratio"] = max(worst["appended_ratio"], r)
            if cont > 1e-9 or pre > 1e-9 or r > 1.001:
                fails.append(f"{m} append: continuity {cont:.2e}, prefix {pre:.2e}, "
                             f"limit ratio {r:.5f}")
    return tag, worst, fails


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cases", type=int, default=60)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    from msrs import max_ratio

    from jaxdex import msrs
    from jaxdex.errors import UserError
    from jaxdex.jaxsetup import enable_compilation_cache
    enable_compilation_cache()
    rng = np.random.default_rng(args.seed)
    load0, t_start = os.getloadavg()[0], time.perf_counter()
    worst: dict = {}
    failed = []
    for case in range(args.cases):
        try:
            tag, w, fails = run_case(rng, msrs, UserError, max_ratio)
        except Exception as e:  # a crash is a failure of the case, reported
            tag, w, fails = f"case {case}", {}, [f"{type(e).__name__}: {e}"]
            traceback.print_exc()
        for k, v in w.items():
            worst[k] = max(worst.get(k, -np.inf), v)
        failed += [f"case {case} ({tag}): {f}" for f in fails]
        print(f"case {case} {tag}: {'FAIL ' + '; '.join(fails) if fails else 'ok'}", flush=True)
    lines = ["# MSRS on random paths not in the repository", "",
             f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
             f"- command: `.venv/bin/python benchmarks/msrs_fuzz.py --seed {args.seed} "
             f"--cases {args.cases}`; generator and checks: the script's docstring",
             f"- {args.cases} cases in {time.perf_counter() - t_start:.0f} s (compiles "
             f"included; load {load0:.1f} at the start)", "",
             "| check | worst | bound |", "|---|---|---|",
             f"| joint-limit ratio at 1 kHz, both modes | {worst.get('ratio', 0):.6f} | 1.001 |",
             f"| improved / original - 1 | {worst.get('slower', 0):.3e} | 1e-12 |",
             f"| append: continuity of q, qd, qdd at the switch | {worst.get('cont', 0):.2e} "
             "| 1e-9 |",
             f"| append: old vs new before the switch | {worst.get('prefix', 0):.2e} | 1e-9 |",
             f"| append: limit ratio after the switch at 1 kHz | "
             f"{worst.get('appended_ratio', 0):.6f} | 1.001 |", "",
             f"Failed cases: {len(failed)}", ""] + [f"- {f}" for f in failed]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "msrs_fuzz.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'msrs_fuzz.md'}; failed cases: {len(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

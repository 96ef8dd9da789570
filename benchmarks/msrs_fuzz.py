"""MSRS on random paths that are not in the repository (a robustness check, not a test).

    .venv/bin/python benchmarks/msrs_fuzz.py [--seed S] [--cases N]   # results/msrs_fuzz.md

Generator (seeded, numpy default_rng(S)), one family per case (``gen_case``):
- base: d in {3, 6, 7, 12} joints, a stopping polyline (2-11 points), a blended polyline
  (3-7 points, blend 5-45 % of the shortest segment) or a not-a-knot spline through
  chord-length knots (2-7 points); points are a cumulative sum of N(0, s^2) steps, s in
  {0.05, 0.3, 1, 3} rad; limits per joint uniform: vmax 0.2-5 rad/s, amax 0.5-20 rad/s^2,
  jmax 2-200 rad/s^3;
- knots: a spline through 3-9 points at given knots (gaps uniform(0.3, 1.4)^2: 0.09-2);
- long: a spline of 20-60 points, a stopping or a blended polyline of 15-40 points;
- robots: two robots sharing one lambda (3+3, 6+6 or 7+7 joints), the second one's
  limits scaled by 0.1-10;
- scale: steps s in {0.001, 0.01, 5, 20} rad;
- jerk: jmax scaled by 0.01 (jerk-dominated), 100 or 1000 (almost free);
otherwise as base (d also 1, 2 or 14 outside base and robots).
Both modes are planned (the public jaxdex.msrs.plan) and checked:
- the joint limits when sampled at 1 kHz (Trajectory.sample): ratio <= 1.001;
- finite differences (step 1e-6 s, every 3.7 ms) of q, qd, qdd: the limits, ratio <=
  1.001, and agreement of those of q and qd with the sampled qd, qdd (<= 1e-3 of the
  limit);
- the samples stay on the geometric path (splines: scipy's CubicSpline through the points
  at the knots, at the sampled lambda; stopping polylines: distance to the polyline),
  <= 1e-9 (1 + max |point|);
- improved never slower than original (relative excess <= 1e-12);
- splines of 3-30 points: the duration >= 0.998 x TOPP-RA's acceleration-limited one
  (toppra, 2001 gridpoints; benchmarks/msrs.py toppra_time);
- on polylines, an append of one random point and a change of the last point
  (Trajectory.append, Trajectory.modify) at a random time: the new trajectory equals the
  old one before the switch and is continuous in q, qd, qdd at it (to 1e-9), and its
  samples after the switch keep the limits.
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

from jaxdex.paths import chord_knots  # noqa: E402  (the default knots of a spline path)

FAMILIES = ("base", "knots", "long", "robots", "scale", "jerk")


def gen_case(rng: np.random.Generator) -> tuple[str, str, dict, tuple, float]:
    """One random case (module docstring): (family, tag, path spec, (vmax, amax, jmax),
    step scale)."""
    fam = str(rng.choice(FAMILIES))
    d = int(rng.choice([3, 6, 7, 12] if fam == "base" else [1, 2, 3, 6, 7, 12, 14]))
    if fam == "robots":
        d = 2 * int(rng.choice([3, 6, 7]))
    kind = "spline" if fam == "knots" else str(rng.choice(["polyline", "polyline_blend",
                                                            "spline"]))
    n = int(rng.integers(2, 8 if kind != "polyline" else 12))
    if fam == "knots":
        n = int(rng.integers(3, 10))
    elif fam == "long":
        n = int(rng.integers(20, 61) if kind == "spline" else rng.integers(15, 41))
    if kind == "polyline_blend":
        n = max(n, 3)
    scale = float(rng.choice([0.05, 0.3, 1.0, 3.0] if fam != "scale"
                             else [1e-3, 1e-2, 5.0, 20.0]))
    pts = np.cumsum(rng.normal(scale=scale, size=(n, d)), axis=0)
    lims = (rng.uniform(0.2, 5.0, d), rng.uniform(0.5, 20.0, d), rng.uniform(2.0, 200.0, d))
    if fam == "robots":
        for x, f in zip(lims, rng.uniform(0.1, 10.0, 3), strict=True):
            x[d // 2:] *= f
    if fam == "jerk":
        lims[2][:] *= float(rng.choice([0.01, 100.0, 1000.0]))
    tag = f"{fam} {kind} n={n} d={d} s={scale}"
    if kind == "spline":
        spec = {"kind": "spline", "points": pts}
        if fam == "knots":
            spec["knots"] = np.concatenate([[0.0], np.cumsum(rng.uniform(0.3, 1.4, n - 1)**2)])
        return fam, tag, spec, lims, scale
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    blend = 0.0 if kind == "polyline" else float(rng.uniform(0.05, 0.45) * seg.min())
    return fam, tag, {"kind": "polyline", "points": pts, "blend": blend}, lims, scale


def fd_check(traj) -> tuple[float, float]:
    """Finite differences (step 1e-6 s, every 3.7 ms) of q, qd, qdd: their largest
    joint-limit ratio, and the largest disagreement of those of q, qd with the sampled
    qd, qdd (mean of both ends) as a fraction of the limit."""
    h = 1e-6
    t = np.arange(2e-3, traj.duration - 2e-3, 3.7e-3)
    if t.size == 0:
        return 0.0, 0.0
    a, b = traj.sample(t), traj.sample(t + h)
    lim = (traj.vmax, traj.amax, traj.jmax)
    fd = [(b[k] - a[k]) / h for k in range(3)]
    ratio = max(float((np.abs(fd[k]) / lim[k]).max()) for k in range(3))
    err = max(float((np.abs(fd[k] - (a[k + 1] + b[k + 1]) / 2) / lim[k]).max())
              for k in range(2))
    return ratio, err


def off_path(traj, spec) -> float:
    """Largest distance of the 1 kHz samples from the geometric path over 1 + max |point|
    (splines: scipy's CubicSpline at the sampled lambda; stopping polylines: distance to
    the polyline; blended polylines are not checked: 0)."""
    from scipy.interpolate import CubicSpline

    pts = np.asarray(spec["points"], dtype=np.float64)
    t = np.arange(0.0, traj.duration, 1e-3)
    q, lam = traj.sample(t)[0], traj.lam(t)[0]
    if spec["kind"] == "spline":
        knots = spec.get("knots", chord_knots(pts))
        if len(pts) == 2:  # a line (scipy's not-a-knot needs 3 points)
            ref = pts[0] + ((lam - knots[0]) / (knots[-1] - knots[0]))[:, None] * (
                pts[1] - pts[0])
        else:
            ref = CubicSpline(knots, pts, bc_type="not-a-knot")(lam)
        dist = np.linalg.norm(q - ref, axis=1)
    elif spec.get("blend", 0.0) == 0.0:
        dist = np.full(len(q), np.inf)
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            ab = b - a
            s = np.clip(((q - a) @ ab) / (ab @ ab), 0.0, 1.0)
            dist = np.minimum(dist, np.linalg.norm(q - (a + s[:, None] * ab), axis=1))
    else:
        return 0.0
    return float(dist.max()) / (1.0 + float(np.abs(pts).max()))


def replan_check(rng, old, new_at, max_ratio, user_error: type) -> dict | None:
    """Continuity, prefix and limits of new_at(t_s), an append or modify of old at a random
    time t_s; None when refused as too late (no spline boundary left: documented)."""
    t_s = float(rng.uniform(0.05, 0.9)) * old.duration
    try:
        nt = new_at(t_s)
    except user_error as e:
        if "too late" not in str(e):
            raise
        return None
    sw = nt.switch_time
    a, b = old.sample(np.array([sw])), nt.sample(np.array([sw]))
    tt = np.linspace(0.0, sw, 200)
    sa, sb = old.sample(tt), nt.sample(tt)
    return {"cont": max(float(np.max(np.abs(a[k] - b[k]))) for k in range(3)),
            "prefix": max(float(np.max(np.abs(sa[k] - sb[k]))) for k in range(3)),
            "appended_ratio": float(max_ratio(nt, t0=sw))}


def run_case(rng, msrs, user_error: type, max_ratio, toppra_time) -> tuple:
    """One case: its family, tag, worst values and failures (max_ratio, toppra_time:
    benchmarks/msrs.py's sampled check and TOPP-RA reference)."""
    fam, tag, spec, lims, scale = gen_case(rng)
    pts = spec["points"]
    worst = {"ratio": 0.0, "fd_ratio": 0.0, "fd_err": 0.0, "off_path": 0.0, "slower": 0.0,
             "cont": 0.0, "prefix": 0.0, "appended_ratio": 0.0}
    fails = []
    tr = {m: msrs.plan(spec, *lims, mode=m) for m in ("original", "improved")}
    worst["slower"] = tr["improved"].duration / tr["original"].duration - 1
    if worst["slower"] > 1e-12:
        fails.append(f"improved slower by {worst['slower']:.3e}")
    for m, t in tr.items():
        r, (fr, fe), off = float(max_ratio(t)), fd_check(t), off_path(t, spec)
        for k, v in (("ratio", r), ("fd_ratio", fr), ("fd_err", fe), ("off_path", off)):
            worst[k] = max(worst[k], v)
        if r > 1.001 or fr > 1.001:
            fails.append(f"{m}: limit ratio {r:.5f} at 1 kHz, {fr:.5f} of differences")
        if fe > 1e-3:
            fails.append(f"{m}: differences disagree with the samples by {fe:.3e}")
        if off > 1e-9:
            fails.append(f"{m}: {off:.3e} off the path")
    if spec["kind"] == "spline" and 3 <= len(pts) <= 30:
        tp = toppra_time(pts, spec.get("knots", chord_knots(pts)), lims[0], lims[1])[0]
        worst["below_toppra"] = 1 - min(t.duration for t in tr.values()) / tp
        if worst["below_toppra"] > 2e-3:
            fails.append(f"{worst['below_toppra']:.3e} below TOPP-RA")
    if spec["kind"] == "polyline":
        d = pts.shape[1]
        for m, t in tr.items():
            extra = pts[-1] + rng.normal(scale=scale, size=(1, d))
            moved = pts[-1:] + rng.normal(scale=scale, size=(1, d))
            for op, new_at in (("append", lambda ts, t=t, x=extra: t.append(x, ts)),
                               ("modify", lambda ts, t=t, x=moved: t.modify(x, ts))):
                c = replan_check(rng, t, new_at, max_ratio, user_error)
                if c is None:
                    continue
                for k, v in c.items():
                    worst[k] = max(worst[k], v)
                if c["cont"] > 1e-9 or c["prefix"] > 1e-9 or c["appended_ratio"] > 1.001:
                    fails.append(f"{m} {op}: continuity {c['cont']:.2e}, prefix "
                                 f"{c['prefix']:.2e}, limit ratio {c['appended_ratio']:.5f}")
    return fam, tag, worst, fails


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cases", type=int, default=60)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    from msrs import max_ratio, toppra_time

    from jaxdex import msrs
    from jaxdex.errors import UserError
    from jaxdex.jaxsetup import enable_compilation_cache
    enable_compilation_cache()
    rng = np.random.default_rng(args.seed)
    load0, t_start = os.getloadavg()[0], time.perf_counter()
    worst: dict = {}
    failed = []
    fams: dict = {}
    for case in range(args.cases):
        try:
            fam, tag, w, fails = run_case(rng, msrs, UserError, max_ratio, toppra_time)
        except Exception as e:  # a crash is a failure of the case, reported
            fam, tag, w, fails = "crashed", f"case {case}", {}, [f"{type(e).__name__}: {e}"]
            traceback.print_exc()
        fams[fam] = fams.get(fam, 0) + 1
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
             f"| finite differences: joint-limit ratio | {worst.get('fd_ratio', 0):.6f} "
             "| 1.001 |",
             f"| finite differences vs samples (of the limit) | {worst.get('fd_err', 0):.2e} "
             "| 1e-3 |",
             f"| off the geometric path / (1 + max abs point) | "
             f"{worst.get('off_path', 0):.2e} | 1e-9 |",
             f"| improved / original - 1 | {worst.get('slower', 0):.3e} | 1e-12 |",
             f"| 1 - duration / TOPP-RA (splines of 3-30 points) | "
             f"{worst.get('below_toppra', -np.inf):.4f} | 0.002 |",
             f"| append, modify: continuity of q, qd, qdd at the switch | "
             f"{worst.get('cont', 0):.2e} | 1e-9 |",
             f"| append, modify: old vs new before the switch | {worst.get('prefix', 0):.2e} "
             "| 1e-9 |",
             f"| append, modify: limit ratio after the switch at 1 kHz | "
             f"{worst.get('appended_ratio', 0):.6f} | 1.001 |", "",
             "Cases per family: " + ", ".join(f"{k} {v}" for k, v in sorted(fams.items())),
             "",
             f"Failed cases: {len(failed)}", ""] + [f"- {f}" for f in failed]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "msrs_fuzz.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'msrs_fuzz.md'}; failed cases: {len(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

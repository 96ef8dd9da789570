"""The jerk-limited minimum time on the MSRS benchmark paths: what the price of jerk is.

    .venv/bin/pip install -e '.[optimum]'          # casadi (IPOPT), benchmark only
    .venv/bin/python benchmarks/msrs_jerk_optimum.py [--paths 50] [--pieces 200] [--quick]

benchmarks/msrs.py reports MSRS / TOPP-RA (TOPP-RA: velocity and acceleration limits only).
That ratio mixes the price of jerk with what the MSRS time law itself costs. This script
computes a jerk-limited reference on the same paths and limits: a direct transcription
solved by IPOPT (casadi), a local optimum, so an upper bound of the minimum time.

Transcription: lambda(t) made of constant-jerk pieces, as an MSRS Trajectory; each knot
interval of the cubic spline (scipy's CubicSpline, the same not-a-knot spline as
jaxdex.paths.cubic_spline) is one phase of about ``pieces`` * (its length / path length)
pieces of equal duration (a variable per phase), so no piece crosses a knot (q''' jumps
there). Variables: the phase durations, lambda, lambda', lambda'' at the nodes and the
jerk of each piece; exact integration of the pieces; every joint's velocity, acceleration
and jerk limits (less MARGIN) at both ends and 3 inner points of every piece; rest to rest with zero
path acceleration at both ends (as MSRS). Start: the improved MSRS plan (feasible).
Minimise the duration.

Where MSRS loses, on the first 10 paths: the same optimum held to the cruise speed (MSRS's
speed caps); with the limits taken without signs (|q'| |j| + 3 |q''| v |a| + |q'''| v^3
<= jmax, and so on: no cancellation between the terms); and the optimum of MSRS's model
of the limits (the same with per-cell bounds of |q'|, |q''|, |q'''|) with the path's
cells (original MSRS's) and with them split as improved MSRS splits them; each cell is a
phase of at least 4 pieces.
MSRS's own limits use the signs of q' and q'' on a cell where they help and split the
jerk budget by a fixed share (cjc), so this model is near theirs, not equal to it.

Checks of the reference, all in the table: the optimum as a jaxdex Trajectory sampled by
its own rules (1 kHz and 8 samples a piece, limit ratio <= 1.001); with jmax x 1000 it
must come back to TOPP-RA; on straight segments to ruckig's 1-D optimum; twice the pieces
must change little.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from msrs import A6, J6, V6, gen_path, max_ratio, segment_optimum, toppra_time  # noqa: E402

INNER = (0.25, 0.5, 0.75)  # inner check points of a piece (fractions of its duration)
MARGIN = 5e-4  # the transcription's limits are (1 - MARGIN) x the limits: between its
# check points the 1 kHz samples went up to 1.00096 x the limits without


def jerk_optimum(traj, vmax, amax, jmax, pieces: int = 200, cruise: bool = False,
                 absolute: bool = False, cells: np.ndarray | None = None):
    """Local minimum-time jerk-limited law on traj's path (a cubic spline), started from
    traj (a feasible MSRS plan on it). cruise: also held to the cruise speed (at which
    lambda'' = lambda''' = 0 would keep the limits: |q''| v^2 <= amax, |q'''| v^3 <= jmax),
    as MSRS's speed caps are. absolute: the limits without the signs, m1 v <= vmax,
    m1 |a| + m2 v^2 <= amax, m1 |j| + 3 m2 v |a| + m3 v^3 <= jmax with m1, m2, m3 (d,)
    = |q'|, |q''|, |q'''| at each point; cells (C+1,) (breaks, each knot one of them):
    the same with m1, m2, m3 the bounds of a cell (maxima of 65 samples), MSRS's model.
    Returns (Trajectory of the optimum, IPOPT status)."""
    import casadi as ca
    from scipy.interpolate import CubicSpline

    knots, points = traj.path.point_lambda, traj.path.points
    spline = CubicSpline(knots, points)
    c = spline.c  # (4, knot intervals, d): c[p] multiplies x^(3 - p)
    br = knots if cells is None else np.asarray(cells)
    m, d = len(br) - 1, c.shape[2]  # phases: the intervals of br
    ni = np.maximum(4, np.round(pieces * np.diff(br) / br[-1]).astype(int))
    n = int(ni.sum())
    ph = np.repeat(np.arange(m), ni)  # phase of each piece
    iv = np.clip(np.searchsorted(knots, br[:-1], side="right") - 1, 0, len(knots) - 2)
    cp, x0 = c[:, iv[ph], :], knots[:-1][iv[ph]]
    if cells is not None:
        xs = br[:-1, None] + np.diff(br)[:, None] * np.linspace(0, 1, 65)
        mb = [np.abs(spline(xs, k)).max(axis=1)[ph] for k in (1, 2, 3)]  # (n, d) each
    h, lam, v, a, j = (ca.SX.sym(k, s) for k, s in
                       (("h", m), ("lam", n + 1), ("v", n + 1), ("a", n + 1), ("j", n)))
    hp = ca.vertcat(*[h[i] for i in ph])
    g, lo, hi = [], [], []

    def add(e, lim):
        lim = lim * (1 - MARGIN)
        g.append(e)
        lo.extend([-lim] * e.shape[0])
        hi.extend([lim] * e.shape[0])

    l0, v0, a0 = lam[:-1], v[:-1], a[:-1]
    add(lam[1:] - (l0 + v0 * hp + a0 * hp**2 / 2 + j * hp**3 / 6), 0.0)
    add(v[1:] - (v0 + a0 * hp + j * hp**2 / 2), 0.0)
    add(a[1:] - (a0 + j * hp), 0.0)
    for fr in (0.0, *INNER, 1.0):
        tau = fr * hp
        lm = l0 + v0 * tau + a0 * tau**2 / 2 + j * tau**3 / 6
        vm, am = v0 + a0 * tau + j * tau**2 / 2, a0 + j * tau
        x = lm - ca.DM(x0)
        for k in range(d):
            c3, c2, c1 = (ca.DM(cp[i, :, k]) for i in range(3))
            q1, q2, q3 = 3 * c3 * x**2 + 2 * c2 * x + c1, 6 * c3 * x + 2 * c2, 6 * c3
            if cells is not None or absolute:  # no signs: m1 |j| + 3 m2 v |a| + ...
                m1, m2, m3 = ([ca.DM(b[:, k]) for b in mb] if cells is not None else
                              [ca.sqrt(q**2 + 1e-12) for q in (q1, q2, q3)])
                add(m1 * vm, vmax[k])
                for sa in (1, -1):
                    add(sa * m1 * am + m2 * vm**2, amax[k])
                    for sj in (1, -1):
                        add(sj * m1 * j + sa * 3 * m2 * vm * am + m3 * vm**3, jmax[k])
                continue
            add(q1 * vm, vmax[k])
            add(q1 * am + q2 * vm**2, amax[k])
            add(q1 * j + 3 * q2 * vm * am + q3 * vm**3, jmax[k])
            if cruise:
                add(q2 * vm**2, amax[k])
                add(q3 * vm**3, jmax[k])
    n1, inf = n + 1, np.inf
    lbx = np.concatenate([np.full(m, 1e-6), np.zeros(2 * n1), np.full(n1 + n, -inf)])
    ubx = np.concatenate([np.full(m, 10.0), np.full(n1, br[-1]), np.full(2 * n1 + n, inf)])
    bnd = np.concatenate([[0], np.cumsum(ni)])  # nodes on the phase ends
    lbx[m + bnd] = ubx[m + bnd] = br
    for off in (m + n1, m + 2 * n1):  # rest, zero path acceleration at both ends
        lbx[[off, off + n]] = ubx[[off, off + n]] = 0.0
    nlp = {"x": ca.vertcat(h, lam, v, a, j), "f": ca.dot(ca.DM(ni.astype(float)), h),
           "g": ca.vertcat(*g)}
    solver = ca.nlpsol("jerk_optimum", "ipopt", nlp, {
        "ipopt.print_level": 0, "print_time": 0, "ipopt.max_iter": 3000, "ipopt.tol": 1e-10})
    # start: traj, its time at the knots, pieces of equal duration in between
    tt = np.linspace(0.0, traj.duration, 20001)
    tk = np.interp(br, np.maximum.accumulate(traj.lam(tt)[0]), tt)
    tk[0], tk[-1] = 0.0, traj.duration
    hs = np.diff(tk) / ni
    tn = np.concatenate([tk[i] + hs[i] * np.arange(ni[i]) for i in range(m)] + [tk[-1:]])
    ls, vs, as_, _ = traj.lam(tn)
    ls[bnd] = br
    guess = np.concatenate([hs, ls, vs, as_, np.diff(as_) / hs[ph]])
    r = solver(x0=guess, lbx=lbx, ubx=ubx, lbg=lo, ubg=hi)
    xs = np.asarray(r["x"]).ravel()
    hv = xs[:m][ph]
    s, vv, av = (xs[m + i * n1:m + (i + 1) * n1] for i in range(3))
    opt = dataclasses.replace(
        traj, t0=np.concatenate([[0.0], np.cumsum(hv)[:-1]]), lam0=s[:-1], v0=vv[:-1],
        a0=av[:-1], jerk=xs[m + 3 * n1:], duration=float(hv.sum()), mode="jerk_optimum")
    return opt, solver.stats()["return_status"]


def limit_ratio(traj) -> float:
    """Largest joint-limit ratio: 1 kHz samples and 8 samples in every piece."""
    return max(max_ratio(traj), traj.max_ratio)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--paths", type=int, default=50, help="benchmark paths (seeds 0..)")
    ap.add_argument("--pieces", type=int, default=200, help="constant-jerk pieces a path")
    ap.add_argument("--quick", action="store_true", help="5 paths, 2 of each check")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    try:
        import casadi  # noqa: F401
    except ImportError:
        print("msrs_jerk_optimum: casadi is missing: .venv/bin/pip install -e '.[optimum]'",
              file=sys.stderr)
        return 2
    from jaxdex.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    from jaxdex import msrs
    from jaxdex.paths import cubic_spline

    n_paths, n_check = (5, 2) if args.quick else (args.paths, 10)
    n_model = min(n_paths, 2 if args.quick else 10)
    t_start, load0 = time.time(), os.getloadavg()
    per, imps, ratios, statuses = [], [], [], {}
    for seed in range(n_paths):
        pl = cubic_spline(gen_path(seed))
        tp, _ = toppra_time(pl.points, pl.point_lambda, V6, A6)
        orig = msrs.plan(pl, V6, A6, J6, mode="original")
        imp = msrs.plan(pl, V6, A6, J6, mode="improved")
        t0 = time.perf_counter()
        opt, st = jerk_optimum(imp, V6, A6, J6, args.pieces)
        dt = time.perf_counter() - t0
        statuses[st] = statuses.get(st, 0) + 1
        ratios.append(limit_ratio(opt))
        per.append((seed, tp, opt.duration, imp.duration, orig.duration, ratios[-1], dt))
        imps.append(imp)
        print(f"path {seed}: TOPP-RA {tp:.4f} optimum {opt.duration:.4f} improved "
              f"{imp.duration:.4f} original {orig.duration:.4f} limits {ratios[-1]:.5f} "
              f"{st} {dt:.1f} s", flush=True)
    P = np.array([r[1:5] for r in per])
    tp, opt, imp, orig = P.T
    rows = [("jerk optimum / TOPP-RA (the price of jerk)", opt / tp),
            ("improved MSRS / TOPP-RA (benchmarks/msrs.py's ratio)", imp / tp),
            ("improved MSRS / jerk optimum", imp / opt),
            ("original MSRS / jerk optimum", orig / opt)]
    # where MSRS loses: the optimum held to MSRS's speed caps (cruise), and the optimum of
    # MSRS's model (limits from per-cell bounds) on the cells of each mode
    import jax

    from jaxdex import kernels

    R = kernels.msrs.REFINE
    model = {"cruise": [], "no signs": [], "improved's cells": [], "original's cells": []}
    for seed in range(n_model):
        pl = imps[seed].path
        with jax.enable_x64(True):  # improved's cells: kernels.msrs.refine's breaks
            rb = np.asarray(kernels.msrs.refine(pl.breaks, pl.coefs, pl.stops)[0])
        for key, kw in (("cruise", {"cruise": True}), ("no signs", {"absolute": True}),
                        ("improved's cells", {"cells": rb}),
                        ("original's cells", {"cells": pl.breaks})):
            o, st = jerk_optimum(imps[seed], V6, A6, J6, **kw)
            statuses[st] = statuses.get(st, 0) + 1
            model[key].append(o.duration / per[seed][1])
        print(f"path {seed}: model optima / TOPP-RA "
              + ", ".join(f"{k} {v[-1]:.4f}" for k, v in model.items()), flush=True)
    rows += [("jerk optimum held to the cruise speed (MSRS's caps) / TOPP-RA",
              np.array(model["cruise"])),
             ("jerk optimum, limits without signs (no cancellation) / TOPP-RA",
              np.array(model["no signs"])),
             (f"optimum on MSRS's model, cells split in {R} (improved's) / TOPP-RA",
              np.array(model["improved's cells"])),
             ("optimum on MSRS's model, the path's cells (original's) / TOPP-RA",
              np.array(model["original's cells"]))]
    # checks of the reference
    free = []
    for seed in range(n_check):
        pl = cubic_spline(gen_path(seed))
        imp_f = msrs.plan(pl, V6, A6, 1e3 * J6, mode="improved")
        o, _ = jerk_optimum(imp_f, V6, A6, 1e3 * J6, args.pieces)
        free.append(o.duration / per[seed][1])
    fine = []
    for seed in range(min(n_check, 5)):
        o, _ = jerk_optimum(imps[seed], V6, A6, J6, 2 * args.pieces)
        fine.append(o.duration / per[seed][2] - 1)
    rng = np.random.default_rng(0)
    seg = []
    for _ in range(n_check):
        p1 = rng.normal(size=6) * rng.uniform(0.05, 2.0)
        tr = msrs.plan({"kind": "spline", "points": [np.zeros(6), p1]}, V6, A6, J6)
        o, _ = jerk_optimum(tr, V6, A6, J6, args.pieces)
        seg.append(o.duration / segment_optimum(np.zeros(6), p1, V6, A6, J6))
    checks = [("optimum with jmax x 1000 / TOPP-RA (must be ~1)", np.array(free)),
              (f"optimum at {2 * args.pieces} pieces / at {args.pieces} - 1", np.array(fine)),
              ("optimum on straight segments / ruckig (must be >= 1, ~1)", np.array(seg)),
              ("limit ratio of the optima (1 kHz and 8 a piece, <= 1.001)", np.array(ratios))]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = "msrs_jerk_optimum.quick.md" if args.quick else "msrs_jerk_optimum.md"
    lines = ["# MSRS against the jerk-limited optimum", "",
             f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
             f"- machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
             f"{platform.python_version()}; load (1 min) {load0[0]:.1f} at the start",
             f"- command: `.venv/bin/python benchmarks/msrs_jerk_optimum.py --paths {n_paths} "
             f"--pieces {args.pieces}{' --quick' if args.quick else ''}` "
             f"({time.time() - t_start:.0f} s)",
             "- paths and limits: benchmarks/msrs.py's generator, seeds 0..; vmax 1.5, amax 3, "
             "jmax 20 for every joint; MSRS at the plan() defaults",
             "- jerk optimum: IPOPT local optimum of the transcription in this script's "
             f"docstring ({args.pieces} pieces), an upper bound of the minimum time; "
             f"IPOPT status: {statuses}", "",
             "| ratio | mean | min | max | n |", "|---|---|---|---|---|"]
    lines += [f"| {k} | {x.mean():.4f} | {x.min():.4f} | {x.max():.4f} | {len(x)} |"
              for k, x in rows]
    lines += ["", "Checks of the reference:", "", "| check | mean | min | max | n |",
              "|---|---|---|---|---|"]
    lines += [f"| {k} | {x.mean():.5f} | {x.min():.5f} | {x.max():.5f} | {len(x)} |"
              for k, x in checks]
    lines += ["", "Per path (durations in s):", "",
              "| seed | TOPP-RA | jerk optimum | improved | original | optimum limits | "
              "IPOPT s |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {s} | {a:.4f} | {b:.4f} | {c:.4f} | {d:.4f} | {r:.5f} | {t:.1f} |"
              for s, a, b, c, d, r, t in per]
    (out / name).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:len(rows) + len(checks) + 16]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

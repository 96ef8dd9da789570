"""Relaxed batched force solve vs Clarabel: accuracy study and throughput, one run.

    .venv/bin/python benchmarks/force.py            # full: 10,000 problems, batches to 65536
    .venv/bin/python benchmarks/force.py --quick    # smoke run
    .venv/bin/python benchmarks/force.py --throughput-only   # speed rows only (force_throughput.*)

Writes benchmarks/results/force.csv (tidy: one row per measurement) and force.md
(``--quick``: force_quick.*). Problems: ``jaxdex.force.random_problems``, 3D (sphere, box,
cylinder, ellipsoid) and 2D (disk, rectangle; ``planar=True``), k in {2, 3, 4, 6}, mu in
[0.2, 1], gravity plus random external wrenches, f_min on half of them; one unpadded
kernel per (dim, k). Clarabel (SOCP through ``jaxdex.force.solve_exact``, Python set-up
included) solves the same problems one at a time. Feasible (relaxed) = residual <= 1e-3 *
scale (RelaxedResult.rel_residual <= tol). Compile time is reported apart.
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

import numpy as np

KS = (2, 3, 4, 6)
SHAPES = {3: ("sphere", "box", "cylinder", "ellipsoid"), 2: ("disk", "rectangle")}
COLD, WARM = 20, 8  # the planner's cold / warm iterations (jaxdex.problem)
FAST = dict(iters=11, tau=0.9, bar_end=1e-8, c0=3.0)  # "fast" cold setting (own rows)
FIELDS = ["solver", "dtype", "dim", "k", "metric", "value", "batch", "iters", "tile", "devices",
          "layout"]
TILES = (256, 512, 1024)  # chunk sizes compared with the wide layout (solve_relaxed(tile=...))
STUDY_TILE = 512  # the accuracy study is also run in this tiled layout
CLAR_N = 1250  # Clarabel problems re-timed next to every throughput measurement (all of them)


def clarabel(pr: dict, limit: int | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Clarabel SOCP one problem at a time (the first ``limit`` problems): feasible, total and
    seconds per problem, wall and CPU (``time.process_time``), of solve_exact end to end
    (``e2e``), of its Python set-up alone (build_exact, ``setup``) and of the Clarabel call
    alone on the prepared matrices (DefaultSolver(...) construction + solve(), ``solver``)."""
    import clarabel as cl

    from jaxdex.force import ExactProblem, build_exact, solve_exact

    n = len(pr["mu"]) if limit is None else min(limit, len(pr["mu"]))
    feas, tot = np.zeros(n, bool), np.zeros(n)
    args = [(pr["points"][i], pr["normals"][i], pr["mu"][i], pr["wrench"][i]) for i in range(n)]
    kws = [dict(com=pr["com"][i], f_min=pr["f_min"][i], cone="soc") for i in range(n)]
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(n):
        r = solve_exact(*args[i], **kws[i])
        feas[i], tot[i] = r.feasible, r.total
    sec = {"e2e_wall": time.perf_counter() - t0, "e2e_cpu": time.process_time() - c0}
    settings = cl.DefaultSettings()
    settings.verbose = False
    t_build = t_solve = c_build = c_solve = 0.0
    for i in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        pb = build_exact(*args[i], **kws[i])
        t1, c1 = time.perf_counter(), time.process_time()
        if isinstance(pb, ExactProblem):
            cl.DefaultSolver(pb.P, pb.q, pb.A, pb.b, pb.cones, settings).solve()
        t_solve += time.perf_counter() - t1
        c_solve += time.process_time() - c1
        t_build += t1 - t0
        c_build += c1 - c0
    sec.update(setup_wall=t_build, setup_cpu=c_build, solver_wall=t_solve, solver_cpu=c_solve)
    return feas, tot, {key: v / max(n, 1) for key, v in sec.items()}


def accuracy(pr, feas_ref, tot_ref, res) -> dict[str, float]:
    """Agreement and optimality of a relaxed result against Clarabel (cones checked in f64)."""
    f = np.asarray(res.feasible)
    tot = np.asarray(res.total, float)
    F = np.asarray(res.forces, float)
    both = f & feas_ref
    rel = np.abs(tot[both] / tot_ref[both] - 1.0) if both.any() else np.array([np.nan])
    n = pr["normals"] / np.linalg.norm(pr["normals"], axis=-1, keepdims=True)
    fn = np.sum(F * n, -1)
    ft = np.linalg.norm(F - fn[..., None] * n, axis=-1)
    scale = np.asarray(res.scale, float)[:, None]
    return {
        "agreement": float(np.mean(f == feas_ref)),
        "false_feasible": int(np.sum(f & ~feas_ref)),
        "false_infeasible": int(np.sum(~f & feas_ref)),
        "total_relerr_median": float(np.median(rel)),
        "total_relerr_p99": float(np.percentile(rel, 99)),
        "total_relerr_max": float(np.max(rel)),
        "cone_violation_max": float(max(np.max((ft - pr["mu"] * fn) / scale), 0.0)),
        "fmin_violation_max": float(max(np.max((pr["f_min"] - fn) / scale), 0.0)),
        "nan": int(np.sum(~np.isfinite(tot)) + np.sum(~np.isfinite(F))),
    }


def pad(pr: dict, K: int) -> dict:
    """Pad problems to K contacts with released (inactive) slots."""
    n, k = pr["mu"].shape
    z = K - k
    return {
        "points": np.concatenate([pr["points"], np.zeros((n, z, 3))], 1),
        "normals": np.concatenate([pr["normals"], np.tile([0, 0, 1.0], (n, z, 1))], 1),
        "mu": np.concatenate([pr["mu"], np.full((n, z), 0.5)], 1),
        "f_min": np.concatenate([pr["f_min"], np.zeros((n, z))], 1),
        "active": np.concatenate([np.ones((n, k), bool), np.zeros((n, z), bool)], 1),
        "wrench": pr["wrench"],
        "com": pr["com"],
    }


def cat(prs: list[dict]) -> dict:
    return {key: np.concatenate([p[key] for p in prs]) for key in prs[0]}


def degenerate_cases(k: int = 3) -> dict:
    """NaN point, zero normal, mu = 0 ring, single contact, coincident contacts, inf wrench."""
    th = np.arange(k) * 2 * np.pi / k
    p = np.stack([0.05 * np.cos(th), 0.05 * np.sin(th), 0 * th], 1)
    base = dict(points=p, normals=-p / 0.05, mu=np.full(k, 0.5), f_min=np.zeros(k),
                wrench=np.array([0, 0, -9.81, 0, 0, 0.0]), com=np.zeros(3),
                active=np.ones(k, bool))
    cases = []
    for change in ("nan", "zero_normal", "mu0", "single", "coincident", "inf_wrench"):
        c = {key: v.copy() for key, v in base.items()}
        if change == "nan":
            c["points"][0, 1] = np.nan
        elif change == "zero_normal":
            c["normals"][1] = 0.0
        elif change == "mu0":
            c["mu"][:] = 0.0
        elif change == "single":
            c["active"][1:] = False
        elif change == "coincident":
            c["points"][:] = p[0]
            c["normals"][:] = -p[0] / 0.05
        else:
            c["wrench"][2] = np.inf
        cases.append(c)
    return {key: np.stack([c[key] for c in cases]) for key in base}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--throughput-only", action="store_true",
                    help="skip the relaxed accuracy study (Clarabel still solves the study "
                         "sets); writes force_throughput.*")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    from jaxdex.jaxsetup import use_host_devices

    use_host_devices()  # one CPU device per core, for the devices = D rows (before JAX)
    import jax

    jax.config.update("jax_enable_x64", True)  # float32 runs keep float32 arrays
    import jax.numpy as jnp
    from jaxdex.kernels.force import default_params, solve_relaxed

    from jaxdex.force import random_problems
    from jaxdex.sharding import chain_mesh, shard_chains

    n_study = 400 if args.quick else 10_000
    batches = (1, 4096) if args.quick else (1, 16, 256, 4096, 16384, 65536)
    sweep_cold = (10, 15, 30) if not args.quick else (10,)
    sweep_warm = (3, 5, 8) if not args.quick else (5,)
    host = f"{platform.node()} {platform.processor() or platform.machine()} cpus={os.cpu_count()}"
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    rows: list[dict] = []
    t_start = time.perf_counter()
    load0 = os.getloadavg()
    solve = jax.jit(solve_relaxed, static_argnames=("iters", "planar", "tile", "devices"))
    n_dev = jax.local_device_count()

    fast_params = default_params()._replace(**{x: v for x, v in FAST.items() if x != "iters"})

    def call(pr, dt, iters, planar, init=None, tile=0, devices=1, params=None):
        a = [jnp.asarray(pr[x], dt) for x in ("points", "normals", "mu", "wrench", "com", "f_min")]
        act = pr.get("active")
        return solve(*a, None, act, params or default_params(), iters=iters, planar=planar,
                     init=init, tile=tile, devices=devices)

    def add(solver, metric, value, **kw):
        rows.append(dict(solver=solver, metric=metric, value=value, **kw))

    # 1. accuracy study: 8 sets (dim, k), Clarabel reference, relaxed cold in f64 and f32
    per = n_study // (2 * len(KS))
    sets = {}
    for dim in (3, 2):
        for k in KS:
            pr = random_problems(10 * k + dim, per, k, shapes=SHAPES[dim])
            feas, tot, sec = clarabel(pr)
            sets[dim, k] = (pr, feas, tot)
            for part in ("e2e", "setup", "solver"):
                for clock in ("wall", "cpu"):
                    add("clarabel_soc", f"{part}_us_per_problem_{clock}",
                        sec[f"{part}_{clock}"] * 1e6, dim=dim, k=k, batch=1)
            add("clarabel_soc", "feasible_fraction", float(feas.mean()), dim=dim, k=k)
            print(f"clarabel {dim}D k={k}: end to end {sec['e2e_cpu'] * 1e6:.0f} us CPU "
                  f"({sec['e2e_wall'] * 1e6:.0f} wall), set-up {sec['setup_cpu'] * 1e6:.0f}, "
                  f"solver {sec['solver_cpu'] * 1e6:.0f} us CPU, feasible {feas.mean():.2f}",
                  file=sys.stderr)
    padded = {dim: cat([pad(sets[dim, k][0], max(KS)) for k in KS]) for dim in (3, 2)}
    study = [(d, t, False, 1) for d in ("float64", "float32") for t in (0, STUDY_TILE)]
    study.append(("float32", STUDY_TILE, True, 1))  # the fast setting
    if n_dev > 1:  # and in the layout of its throughput rows (XLA rounds each program apart)
        study.append(("float32", STUDY_TILE, True, n_dev))
    if args.throughput_only:
        study = []
    for dtn, tile, fast, devs in study:  # the wide layout and the tiled one (the planner's)
        dt = jnp.dtype(dtn)
        agg = []
        solver = "relaxed_cold_tiled" if tile else "relaxed_cold"
        solver = "relaxed_fast_tiled" if fast else solver
        solver += f"_{devs}dev" if devs > 1 else ""
        its = FAST["iters"] if fast else COLD
        prm = fast_params if fast else None
        for dim in (3, 2):
            res_all = jax.block_until_ready(call(padded[dim], dt, its, dim == 2, tile=tile,
                                                 devices=devs, params=prm))
            for i, k in enumerate(KS):
                pr, feas, tot = sets[dim, k]
                sl = slice(i * per, (i + 1) * per)
                res = jax.tree.map(lambda a, sl=sl, k=k: a[sl, :k] if a.ndim > 1 else a[sl],
                                   res_all)
                acc = accuracy(pr, feas, tot, res)
                agg.append((pr, feas, tot, res))
                for name, v in acc.items():
                    add(solver, name, v, dtype=dtn, dim=dim, k=k, batch=per, iters=its,
                        tile=tile)
                print(f"{dtn} tile={tile} {dim}D k={k}: {acc}", file=sys.stderr)
        f = np.concatenate([np.asarray(r.feasible) for _, _, _, r in agg])
        fr = np.concatenate([x[1] for x in agg])
        rel = np.concatenate([
            np.abs(np.asarray(r.total, float) / t - 1)[np.asarray(r.feasible) & fe]
            for _, fe, t, r in agg
        ])
        cv = max(r_["value"] for r_ in rows if r_["metric"] == "cone_violation_max"
                 and r_.get("dtype") == dtn and r_["solver"] == solver)
        nn = sum(r_["value"] for r_ in rows if r_["metric"] == "nan"
                 and r_.get("dtype") == dtn and r_["solver"] == solver)
        for name, v in (("agreement", float(np.mean(f == fr))),
                        ("false_feasible", int(np.sum(f & ~fr))),
                        ("false_infeasible", int(np.sum(~f & fr))),
                        ("total_relerr_max", float(np.max(rel))),
                        ("cone_violation_max", float(cv)),
                        ("nan", int(nn)),
                        ("total_relerr_median", float(np.median(rel))),
                        ("total_relerr_p99", float(np.percentile(rel, 99))),
                        ("problems", int(len(f)))):
            add(solver, name, v, dtype=dtn, dim="all", k="all", iters=its, tile=tile)
        if tile:
            continue
        deg = degenerate_cases()
        r = call(deg, dt, COLD, False)
        nan = sum(int(np.sum(~np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(r))
        add("relaxed_cold", "degenerate_nan", nan, dtype=dtn, dim=3, k=3, batch=6, iters=COLD)
        add("relaxed_cold", "degenerate_flagged_feasible", int(np.sum(np.asarray(r.feasible))),
            dtype=dtn, dim=3, k=3, batch=6, iters=COLD)

    # 2. iterations: cold and warm (perturbed problems: contacts ~1 mm, normals ~1 deg,
    #    wrench ~2 %) on the k = 3 sets, float32 (the planner's setting)
    rng = np.random.default_rng(7)
    for dim in () if args.throughput_only else (3, 2):
        pr, feas, tot = sets[dim, 3]
        pert = dict(pr)
        pert["points"] = pr["points"] + rng.normal(size=pr["points"].shape) * 1e-3
        nrm = pr["normals"] + rng.normal(size=pr["normals"].shape) * 0.017
        if dim == 2:
            pert["points"][..., 2] = 0.0
            nrm[..., 2] = 0.0
        pert["normals"] = nrm
        pert["wrench"] = pr["wrench"] * (1 + 0.02 * rng.normal(size=pr["wrench"].shape))
        feas_p, tot_p, _ = clarabel(pert)
        for it in sweep_cold if dim == 3 else ():
            res = call(pr, jnp.float32, it, dim == 2)
            for name, v in accuracy(pr, feas, tot, res).items():
                add("relaxed_cold", name, v, dtype="float32", dim=dim, k=3, iters=it)
        prev = call(pr, jnp.float32, COLD, dim == 2)
        for it in sweep_warm if dim == 3 else (WARM,):
            res = call(pert, jnp.float32, it, dim == 2, init=(prev.forces, prev.dual))
            acc = accuracy(pert, feas_p, tot_p, res)
            for name, v in acc.items():
                add("relaxed_warm_perturbed", name, v, dtype="float32", dim=dim, k=3, iters=it)
            print(f"warm {dim}D iters={it}: {acc}", file=sys.stderr)

    # 3. throughput, 3D k = 3 problems repeated to the batch size. Clarabel (the same
    #    problems, one at a time) is re-timed right before every relaxed measurement, in the
    #    same process, so each speed-up is a ratio of two timings taken under the same load.
    pr3, _, _ = sets[3, 3]
    tile_sweep = (512,) if args.quick else TILES

    def clar_now():
        return clarabel(pr3, limit=CLAR_N)[2]

    def measure(dtn, warm, B, tile, label, devices=1, fast=False):
        dt = jnp.dtype(dtn)
        rep = np.resize(np.arange(len(pr3["mu"])), B)
        data = {key: jnp.asarray(v[rep], dt) for key, v in pr3.items() if key != "shape"}
        if devices > 1:  # split over the devices, where a caller of a sharded solve holds it
            data = shard_chains(data, chain_mesh(B, jax.local_devices()[:devices]))
        its = WARM if warm else FAST["iters"] if fast else COLD
        prm = fast_params if fast else None
        init = None
        if warm:  # start from the cold solution (wide layout: one compile per batch size)
            prev = call(data, dt, COLD, False)
            init = (prev.forces, prev.dual)
        t0 = time.perf_counter()
        jax.block_until_ready(call(data, dt, its, False, init, tile, devices, prm))
        compile_s = time.perf_counter() - t0
        reps = max(15, min(40, int(1.6e6 // (B * its))))
        cs = clar_now()
        wall, cpu = [], []
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(call(data, dt, its, False, init, tile, devices, prm))
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        w, c = float(np.median(wall)) / B, float(np.median(cpu)) / B
        w_min = float(np.min(wall)) / B
        name = "relaxed_warm" if warm else "relaxed_fast" if fast else "relaxed_cold"
        kw = dict(dtype=dtn, dim=3, k=3, batch=B, iters=its, tile=tile, devices=devices,
                  layout=label)
        add(name, "compile_s", compile_s, **kw)
        add(name, "us_per_problem_wall", w * 1e6, **kw)
        add(name, "us_per_problem_cpu", c * 1e6, **kw)
        add(name, "us_per_problem_wall_min", w_min * 1e6, **kw)
        add(name, "problems_per_s_wall", 1.0 / w, **kw)
        for part in ("e2e", "solver"):
            for clock, mine in (("wall", w), ("cpu", c)):
                add(name, f"speedup_vs_clarabel_{part}_{clock}", cs[f"{part}_{clock}"] / mine, **kw)
        add(name, "loadavg1", os.getloadavg()[0], **kw)
        print(f"{name} {dtn} B={B} tile={tile} devices={devices} iters={its}: "
              f"{c * 1e6:.2f} us/problem CPU "
              f"({w * 1e6:.2f} wall); vs solve_exact {cs['e2e_cpu'] / c:.0f}x CPU "
              f"({cs['e2e_wall'] / w:.0f}x wall), vs Clarabel call {cs['solver_cpu'] / c:.0f}x "
              f"CPU ({cs['solver_wall'] / w:.0f}x wall); compile {compile_s:.1f}s, "
              f"load {os.getloadavg()[0]:.1f}", file=sys.stderr)
        return w

    # 3a. layouts side by side: one wide vectorised batch (tile=0) vs lax.map over chunks,
    #     on one device and split over the devices (one per core); best by WALL time
    best = {}
    for warm, B in ((False, 1024), (True, 1024)) if args.quick else ((False, 4096), (True, 16384)):
        wall = {(0, 1): measure("float32", warm, B, 0, "wide")}
        for t in tile_sweep:
            for d in sorted({1, n_dev}):
                wall[t, d] = measure("float32", warm, B, t, "tiled", d)
        best[warm] = min(wall, key=wall.get)
        for name, v in zip(("best_tile", "best_devices"), best[warm], strict=True):
            add("relaxed_warm" if warm else "relaxed_cold", name, v, dtype="float32",
                dim=3, k=3, batch=B, iters=WARM if warm else COLD)
    # 3b. batch sweep (float32 cold), wide and the best layout; float64 spot checks
    tile_c, dev_c = best[False]
    for B in batches:
        if B == 4096 and not args.quick:
            continue  # measured in 3a
        measure("float32", False, B, 0, "wide")
        if tile_c and B > tile_c:
            measure("float32", False, B, tile_c, "tiled", dev_c)
    for warm, B in ((False, 4096), (True, 16384)):
        tile, dev = best[warm]
        for t, d in ((0, 1), (tile, dev)) if tile else ((0, 1),):
            if not args.quick:
                measure("float64", warm, B, t, "tiled" if t else "wide", d)
    # 3c. the fast cold setting (FAST: fewer iterations, longer steps; its accuracy is in
    #     the study table as relaxed_fast_tiled), on the tiled layouts and the batch sweep
    #     in its own best layout (by wall time at the first batch)
    wall = {}
    for t in tile_sweep[:2]:
        for d in sorted({1, n_dev}):
            wall[t, d] = measure("float32", False, 1024 if args.quick else 4096, t, "tiled", d,
                                 fast=True)
    tile_f, dev_f = min(wall, key=wall.get)
    for B in () if args.quick else (16384, 65536):
        measure("float32", False, B, tile_f, "tiled", dev_f, fast=True)
    add("benchmark", "wall_s", time.perf_counter() - t_start)
    load1 = os.getloadavg()
    add("benchmark", "loadavg1_start", load0[0])
    add("benchmark", "loadavg1_end", load1[0])

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    suffix += "_throughput" if args.throughput_only else ""
    with open(out / f"force{suffix}.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=FIELDS)
        wr.writeheader()
        for r in rows:
            wr.writerow({key: r.get(key, "") for key in FIELDS})
    write_md(out / f"force{suffix}.md", rows, host, stamp, args, n_study)
    return 0


def _load(rows, when) -> str:
    v = next((r["value"] for r in rows if r["metric"] == f"loadavg1_{when}"), float("nan"))
    return f"{v:.1f}"


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


KEY = ("solver", "dtype", "batch", "iters", "tile", "devices")


def _throughput_table(rows) -> list[str]:
    """One line per (solver, dtype, batch, iters, tile) throughput measurement."""
    keys = []
    for r in rows:
        if r["metric"] == "us_per_problem_cpu":
            keys.append(tuple(r.get(x) for x in KEY))
    cols = ["us_per_problem_cpu", "us_per_problem_wall", "us_per_problem_wall_min",
            "speedup_vs_clarabel_e2e_cpu",
            "speedup_vs_clarabel_e2e_wall", "speedup_vs_clarabel_solver_cpu",
            "speedup_vs_clarabel_solver_wall", "compile_s", "loadavg1"]
    out = ["| solver | dtype | batch | iters | tile | devices | us/problem CPU | "
           "us/problem wall | wall min | x solve_exact CPU | x solve_exact wall | "
           "x Clarabel call CPU | x Clarabel call wall | compile s | load |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key in keys:
        val = {r["metric"]: r["value"] for r in rows if r["metric"] in cols and tuple(
            r.get(x) for x in KEY) == key}
        out.append("| " + " | ".join("0 (wide)" if i == 4 and not x else str(x)
                                     for i, x in enumerate(key)) + " | "
                   + " | ".join(_fmt(val.get(c, "")) for c in cols) + " |")
    return out


def write_md(path, rows, host, stamp, args, n_study) -> None:
    from jaxdex.kernels.force import SUB_TILE

    cmd = "benchmarks/force.py" + (" --quick" if args.quick else "") + (
        " --throughput-only" if args.throughput_only else "")
    lines = [
        "# Relaxed force solve (barrier Newton) vs Clarabel",
        "",
        f"Machine: {host}; {stamp}; command: `.venv/bin/python {cmd}`.",
        f"Load average (1 min) {_load(rows, 'start')} at the start, {_load(rows, 'end')} at "
        "the end (other engineers' jobs share the 2 cores: wall times above a load of ~2 are "
        "pessimistic; CPU times (time.process_time) and the ratios, timed side by side in one "
        "process, are the robust figures).",
        f"Study: {n_study} problems, 3D and 2D, k in {{2,3,4,6}}, seeds 10k+dim. Feasible =",
        "rel_residual = ||[sum f + w_f, (sum r x f + w_t)/L]|| / scale <= 1e-3 (scale = "
        "||[w_f, w_t/L]|| + max f_min).",
        f"Default iterations: cold {COLD}, warm {WARM}. Fast setting (rows relaxed_fast*): "
        f"cold, {FAST['iters']} iterations, RelaxedParams tau {FAST['tau']}, bar_end "
        f"{FAST['bar_end']:g}, c0 {FAST['c0']:g} (defaults 0.8, 1e-6, 10). Errors are relative "
        "(|total/total_ref - 1|) on problems both call feasible; cone violations relative to "
        "scale.",
        "",
        "Throughput: 3D k = 3 problems (the study's set, repeated to the batch), float32 unless "
        "stated. Layout `tile = 0 (wide)`: the flattened batch as one vectorised problem; "
        "`tile = T`: solve_relaxed(..., tile=T), chunks of T problems one after another under "
        f"lax.map, each a vmap over {SUB_TILE}-problem sub-tiles; `devices = D`: "
        "solve_relaxed(..., "
        "devices=D), the batch split over D CPU devices (one per core, "
        "jaxdex.jaxsetup.use_host_devices), each solving its share in the tile layout. The "
        "best layout is chosen by wall time. Clarabel is re-timed on "
        f"{CLAR_N} of the same problems, one at a time, right before each row: `solve_exact` = "
        "jaxdex.force.solve_exact end to end (Python set-up + Clarabel + unpacking); `Clarabel "
        "call` = DefaultSolver(P, q, A, b, cones) construction + solve() on matrices prepared "
        "beforehand. Warm rows start from the cold solution of the same problems. Compile time "
        "is apart (first call). The relaxed inputs are float32 JAX arrays made once per row "
        "(split over the devices for D > 1), as a caller holds them; each timed call is one "
        "jitted solve_relaxed. us/problem columns are medians of at least 15 calls; `wall "
        "min` is the fastest call (the kernel's cost when the cores are free; not used for "
        "the ratios). Issue 3's target (>= 200x Clarabel's per-problem throughput at "
        "batch >= 4096) is read on `x solve_exact wall` of the relaxed_fast rows (the setting "
        "whose accuracy is the relaxed_fast_tiled study above; relaxed_fast_tiled_Ddev: the "
        "same in the rows' D-device layout); `x Clarabel call` (the bare "
        "solver call) is reported alongside.",
        "",
    ]
    sections = [
        ("Accuracy vs Clarabel (cold)", lambda r: r["solver"] == "relaxed_cold"
         and r.get("batch") not in (None, "") and r["metric"] in (
             "agreement", "false_feasible", "false_infeasible", "total_relerr_median",
             "total_relerr_p99", "cone_violation_max", "nan") and r.get("iters") == COLD),
        (f"All problems together (relaxed_cold_tiled, relaxed_fast_tiled: solve_relaxed(..., "
         f"tile={STUDY_TILE}))",
         lambda r: r.get("dim") == "all"),
        ("Degenerate input (6 cases)", lambda r: r["metric"].startswith("degenerate")),
        ("Iterations (k = 3, float32)", lambda r: r.get("batch") in (None, "")
         and r.get("dim") in (2, 3) and r["metric"] in (
             "agreement", "total_relerr_median", "total_relerr_p99")),
        ("Throughput (3D, k = 3)", None),
        ("Clarabel (study sets, one problem at a time)", lambda r: r["solver"] == "clarabel_soc"),
    ]
    for title, pred in sections:
        lines += [f"## {title}", ""]
        if pred is None:
            lines += _throughput_table(rows)
            for r in rows:
                if r["metric"] == "best_tile":
                    dev = next(x["value"] for x in rows if x["metric"] == "best_devices"
                               and x["solver"] == r["solver"] and x["batch"] == r["batch"])
                    lines.append("")
                    lines.append(f"Best layout by wall time, {r['solver']} B={r['batch']}: "
                                 f"tile {r['value']} (0 = wide), devices {dev}.")
            lines.append("")
            continue
        head = "| solver | dtype | dim | k | metric | batch | iters | value |"
        lines += [head, "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if pred(r) and not (title.startswith("Accuracy") and r["solver"] == "clarabel_soc"):
                lines.append("| " + " | ".join(_fmt(r.get(key, "")) for key in (
                    "solver", "dtype", "dim", "k", "metric", "batch", "iters", "value")) + " |")
        lines.append("")
    wall = next((r["value"] for r in rows if r["metric"] == "wall_s"), 0.0)
    lines.append(f"Benchmark wall time {wall:.0f} s.")
    Path(path).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())

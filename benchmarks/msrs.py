"""MSRS benchmark: optimality, TOPP-RA ratio, improved vs original, limits, speed.

    .venv/bin/python benchmarks/msrs.py            # full (50 paths, 1000-path batch)
    .venv/bin/python benchmarks/msrs.py --quick    # smoke run (writes msrs.quick.*)
    .venv/bin/python benchmarks/msrs.py --ab REV   # kernels of git REV vs these, same
                                                   # process, interleaved (msrs.ab.md)

Random smooth path generator (seeded, ``gen_path``): seed s -> numpy default_rng(s),
n = 8 points in d = 6 joints, points = cumulative sum of N(0, 0.5^2) rad steps, cubic
not-a-knot spline at chord-length knots (jaxdex.paths.cubic_spline, 4 cells per knot
interval); limits for every joint vmax = 1.5 rad/s, amax = 3 rad/s^2, jmax = 20 rad/s^3.
Writes benchmarks/results/msrs.csv (tidy: one row per measurement) and msrs.md.
Timings: compile time apart from steady state; median and min of repeated calls.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

V6, A6, J6 = np.full(6, 1.5), np.full(6, 3.0), np.full(6, 20.0)


def gen_path(seed: int, n: int = 8, d: int = 6) -> np.ndarray:
    """Random smooth path points (n, d) (see module docstring)."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(scale=0.5, size=(n, d)), axis=0)


def path20():
    """The path of the single-path speed rows (seed 7, 20 points: 76 cells -> bucket 80):
    the path, its kernel inputs padded as plan() pads them (breaks, coefs, stops) and
    the padded limits [vmax, amax, jmax] (d,)."""
    from jaxdex import msrs
    from jaxdex.paths import cubic_spline

    p = cubic_spline(gen_path(7, n=20))
    d = msrs.joint_bucket(6)
    return (p, msrs.pad_path(p, msrs.bucket(p.pieces), d),
            [msrs.pad_limits(x, d) for x in (V6, A6, J6)])


def batch_paths(n: int) -> list:
    """The paths of the batch rows: seeds 5000.. (8 points, 28 cells -> bucket 32)."""
    from jaxdex.paths import cubic_spline

    return [cubic_spline(gen_path(5000 + s)) for s in range(n)]


def batch_inputs(paths: list):
    """Kernel inputs of paths padded as plan_batch pads them, (breaks, coefs, stops), and
    the padded limits [vmax, amax, jmax] (B, d)."""
    from jaxdex import msrs

    d, n = msrs.joint_bucket(6), len(paths)
    return (msrs.pad_paths(paths, msrs.bucket(max(p.pieces for p in paths)), d),
            [msrs.pad_limits(np.broadcast_to(x, (n, 6)), d) for x in (V6, A6, J6)])


def append_case() -> tuple[dict, np.ndarray]:
    """The append re-plan rows: a 10-point blended polyline (seed 77) and the point
    appended (at mid time)."""
    pts = gen_path(77, n=10)
    return ({"kind": "polyline", "points": pts, "blend": 0.1},
            pts[-1] + np.array([[0.3, -0.2, 0.1, 0.0, 0.2, -0.1]]))


def ruckig_time(L, v, a, j):
    import ruckig

    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [float(L)]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    traj = ruckig.Trajectory(1)
    otg.calculate(inp, traj)
    return traj.duration


def segment_optimum(p0, p1, vmax, amax, jmax):
    d = np.asarray(p1) - np.asarray(p0)
    L = np.linalg.norm(d)
    u = np.abs(d) / L
    eff = [np.min(np.where(u > 0, lim / np.maximum(u, 1e-300), np.inf))
           for lim in (vmax, amax, jmax)]
    return ruckig_time(L, *eff)


def toppra_time(points, knots, vmax, amax, grid=2001):
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as tc

    t0 = time.perf_counter()
    inst = algo.TOPPRA([tc.JointVelocityConstraint(np.stack([-vmax, vmax], 1)),
                        tc.JointAccelerationConstraint(np.stack([-amax, amax], 1))],
                       ta.SplineInterpolator(knots, points),
                       gridpoints=np.linspace(0, knots[-1], grid),
                       parametrizer="ParametrizeConstAccel")
    dur = inst.compute_trajectory().duration
    return dur, time.perf_counter() - t0


CPU: dict = {}  # CPU-time medians of the last timeit call (process_time), by key


def timeit(f, reps, key=None):
    """Median and min wall time of reps calls; the CPU-time median goes to CPU[key]."""
    ts, cs = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        f()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    if key is not None:
        CPU[key] = statistics.median(cs)
    return statistics.median(ts), min(ts)


def thread_cpu() -> dict:
    """CPU seconds (user + system) of each thread of this process, by thread id (Linux
    /proc; empty elsewhere): which threads did the work of a timed call."""
    import os

    out, tick = {}, os.sysconf("SC_CLK_TCK")
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return out
    for t in tids:
        try:
            st = open(f"/proc/self/task/{t}/stat").read()
        except OSError:
            continue
        f = st[st.rindex(")") + 2:].split()
        out[t] = (int(f[11]) + int(f[12])) / tick
    return out


def thread_split(before: dict, after: dict, calls: int) -> list[float]:
    """CPU ms per call of the threads that ran between two ``thread_cpu`` snapshots,
    busiest first."""
    d = [after[t] - before.get(t, 0.0) for t in after]
    return sorted((1e3 * x / calls for x in d if x > 0), reverse=True)


def max_ratio(traj, dt=1e-3, t0=0.0):
    """Largest joint-limit ratio of the samples of traj every dt from t0 on."""
    t = np.arange(t0, traj.duration, dt)
    _, qd, qdd, qddd = traj.sample(t)
    return max((np.abs(qd) / traj.vmax).max(), (np.abs(qdd) / traj.amax).max(),
               (np.abs(qddd) / traj.jmax).max())


def ab(rev: str, out: Path, reps: int = 40) -> int:
    """Kernel (plan_law, jitted) of git revision rev vs the working tree, same process and
    inputs, calls interleaved: wall and CPU medians, durations; 20-point path and a
    batch of 200 paths; then the improved-vs-original gain of each on the 50 benchmark
    paths (seeds 0-49, one batched call; max duration difference). The kernel files of
    rev (kernels/msrs.py and, after the split of 2026-12-20, kernels/msrs_*.py) are loaded
    as a package of their own, so rev's helpers are used, not the working tree's."""
    import importlib
    import os
    import subprocess
    import tempfile
    from functools import partial

    import jax
    from jaxdex.kernels import msrs as K

    from jaxdex.paths import cubic_spline

    names = subprocess.run(["git", "ls-tree", "--name-only", rev, "kernels/"], cwd=ROOT,
                           check=True, capture_output=True, text=True).stdout.split()
    tmp = Path(tempfile.mkdtemp())
    (tmp / "msrs_rev").mkdir()
    (tmp / "msrs_rev" / "__init__.py").write_text("")
    for name in names:
        stem = Path(name).stem
        if stem == "msrs" or stem.startswith("msrs_"):
            src = subprocess.run(["git", "show", f"{rev}:{name}"], cwd=ROOT, check=True,
                                 capture_output=True, text=True).stdout
            src = src.replace("jaxdex.kernels.msrs", "msrs_rev.msrs")
            (tmp / "msrs_rev" / f"{stem}.py").write_text(src)
    sys.path.insert(0, str(tmp))
    old = importlib.import_module("msrs_rev.msrs")
    load0 = os.getloadavg()
    lines = [f"# MSRS kernel: {rev} vs working tree (same process, interleaved)", "",
             f"- load average at the start: {load0[0]:.1f}; command: `.venv/bin/python "
             f"benchmarks/msrs.py --ab {rev}`", "",
             "| case | mode | rev wall ms | new wall ms | rev CPU ms | new CPU ms | "
             "rev duration | new duration |", "|---|---|---|---|---|---|---|---|"]
    _, one, lims = path20()
    many, many_lims = batch_inputs(batch_paths(200))
    with jax.enable_x64(True):
        for case, (b, c, st), batch in (("20pt", one, False), ("batch200", many, True)):
            for mode, r_new in (("original", 0), ("improved", 0)):
                fs = []
                for mod, r in ((old, r_new), (K, r_new)):
                    prm = mod.MSRSParams(*(np.asarray(x) for x in mod.default_params()))
                    f = partial(mod.plan_law, mode=mode, rounds=r)
                    if batch:
                        g = jax.jit(lambda b, c, s, f=f, prm=prm: jax.vmap(
                            lambda b, c, s, v, a, j: f(b, c, s, v, a, j, prm))(
                                b, c, s, *many_lims))
                    else:
                        g = jax.jit(lambda b, c, s, f=f, prm=prm: f(b, c, s, *lims, prm))
                    jax.block_until_ready(g(b, c, st))
                    fs.append(g)
                w = [[], []]
                cp = [[], []]
                n = max(5, reps // 8) if batch else reps
                for _ in range(n):
                    for i, g in enumerate(fs):
                        t0, c0 = time.perf_counter(), time.process_time()
                        jax.block_until_ready(g(b, c, st))
                        w[i].append(time.perf_counter() - t0)
                        cp[i].append(time.process_time() - c0)
                durs = [float(np.sum(np.asarray(g(b, c, st)[0].duration))) for g in fs]
                med = [1e3 * statistics.median(x) for x in w + cp]
                lines.append(f"| {case} | {mode} r{r_new} | {med[0]:.3f} | {med[1]:.3f} | "
                             f"{med[2]:.3f} | {med[3]:.3f} | {durs[0]:.4f} | {durs[1]:.4f} |")
                print(lines[-1], flush=True)
        # improved vs original on the benchmark's 50 paths (seeds 0-49), batched kernel
        gp = [cubic_spline(gen_path(s)) for s in range(50)]
        g50, lb = batch_inputs(gp)
        gains, durs = [], []
        for mod in (old, K):
            prm = mod.MSRSParams(*(np.asarray(x) for x in mod.default_params()))
            law, info = jax.jit(jax.vmap(lambda b, c, s, v, a, j, mod=mod, prm=prm: mod.plan_law(
                b, c, s, v, a, j, prm, mode="improved")))(*g50, *lb)
            durs.append(np.asarray(law.duration))
            gains.append(100 * (1 - durs[-1] / np.asarray(info.time_original)))
    lines += ["", "| 50 benchmark paths, improved vs original | rev | new |", "|---|---|---|",
              f"| mean gain % | {gains[0].mean():.4f} | {gains[1].mean():.4f} |",
              f"| min gain % | {gains[0].min():.4f} | {gains[1].min():.4f} |",
              f"| max gain % | {gains[0].max():.4f} | {gains[1].max():.4f} |",
              f"| max abs. duration difference, s | 0 | {np.abs(durs[1] - durs[0]).max():.3g} |"]
    print("\n".join(lines[-6:]), flush=True)
    lines += ["", f"- load average at the end: {os.getloadavg()[0]:.1f}; rN = rounds=N for "
              "both (0: the default of plan()); durations are sums over the batch; gains: "
              "the kernel's improved duration vs its original plan's time (PlanInfo)"]
    out.mkdir(parents=True, exist_ok=True)
    (out / "msrs.ab.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'msrs.ab.md'}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--ab", metavar="REV", help="compare the kernel of git REV (see above)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    if args.ab:
        return ab(args.ab, Path(args.out))

    from jaxdex.jaxsetup import enable_compilation_cache, use_host_devices

    ndev = use_host_devices()  # one CPU device per core (before JAX starts): plan_batch
    import jax  # splits its batch over them (as in the jaxdex command)

    from jaxdex import msrs
    from jaxdex.paths import cubic_spline

    enable_compilation_cache()
    ndev = jax.local_device_count()
    n_paths = 10 if args.quick else 50
    n_batch = 100 if args.quick else 1000
    reps = 5 if args.quick else 30
    rows: list[dict] = []

    def row(metric, case, value, unit, n=1, note=""):
        rows.append({"metric": metric, "case": case, "value": float(value), "unit": unit,
                     "n": n, "note": note})
        print(f"{metric:28s} {case:24s} {value:12.6g} {unit} (n={n}) {note}", flush=True)

    load0 = __import__("os").getloadavg()
    rng = np.random.default_rng(0)
    # 1. straight rest-to-rest segments vs ruckig
    for mode in msrs.MODES:
        errs = []
        for _ in range(10 if args.quick else 30):
            p1 = rng.normal(size=6) * rng.uniform(0.01, 2.0)
            tr = msrs.plan({"kind": "polyline", "points": [np.zeros(6), p1]}, V6, A6, J6,
                           mode=mode)
            errs.append(abs(tr.duration / segment_optimum(np.zeros(6), p1, V6, A6, J6) - 1))
        row("straight_vs_ruckig_max_relerr", mode, max(errs), "1", len(errs), "goal <= 1e-3")
    # 2. polylines stopping at corners vs sum of segment optima
    for mode in msrs.MODES:
        errs = []
        for s in range(5 if args.quick else 20):
            p = gen_path(1000 + s, n=5)
            tr = msrs.plan({"kind": "polyline", "points": p}, V6, A6, J6, mode=mode)
            ref = sum(segment_optimum(a, b, V6, A6, J6) for a, b in zip(p[:-1], p[1:],
                                                                       strict=True))
            errs.append(abs(tr.duration / ref - 1))
        row("polyline_vs_sum_max_relerr", mode, max(errs), "1", len(errs), "goal <= 5e-3")

    # 3-5. random smooth paths: toppra ratio, improved vs original, limits at 1 kHz
    paths = [cubic_spline(gen_path(s)) for s in range(n_paths)]
    dur = {m: [] for m in msrs.MODES}
    ratio_lim = {m: 0.0 for m in msrs.MODES}
    topp, topp_rt = [], []
    for pl in paths:
        for m in msrs.MODES:
            tr = msrs.plan(pl, V6, A6, J6, mode=m)
            dur[m].append(tr.duration)
            ratio_lim[m] = max(ratio_lim[m], max_ratio(tr))
        t, rt = toppra_time(pl.points, pl.point_lambda, V6, A6)
        topp.append(t)
        topp_rt.append(rt)
    o, i, tp = (np.array(x) for x in (dur["original"], dur["improved"], topp))
    for m, x in (("original", o), ("improved", i)):
        r = x / tp
        row("toppra_ratio_mean", m, r.mean(), "1", n_paths, "goal <= 1.15")
        row("toppra_ratio_min", m, r.min(), "1", n_paths, "must be >= 0.998")
        row("toppra_ratio_max", m, r.max(), "1", n_paths)
        row("limit_ratio_max_1khz", m, ratio_lim[m], "1", n_paths, "must be <= 1.001")
    gain = 100 * (1 - i / o)
    row("improved_gain_mean", "improved_vs_original", gain.mean(), "%", n_paths,
        "target >= 2")
    row("improved_gain_min", "improved_vs_original", gain.min(), "%", n_paths, "must be >= 0")
    row("improved_gain_max", "improved_vs_original", gain.max(), "%", n_paths)
    row("toppra_runtime_median", "2001_gridpoints", 1e3 * np.median(topp_rt), "ms", n_paths)
    # longer paths of the same generator: the gain must not fade with the path length
    # (until 2026-12-21 the chunk merge fell back to the original plan for a whole path)
    n_long = 5 if args.quick else 20
    for n_pts in (20, 50):
        lp = [cubic_spline(gen_path(s, n=n_pts)) for s in range(n_long)]
        dl, _, il = msrs.plan_batch(lp, V6, A6, J6, mode="improved")
        gl = 100 * (1 - dl / il.time_original)
        row("improved_gain_mean", f"{n_pts}pt_paths", gl.mean(), "%", n_long,
            f"seeds 0-{n_long - 1}, n={n_pts}")
        row("improved_gain_min", f"{n_pts}pt_paths", gl.min(), "%", n_long,
            "must be >= 0")
    # the ratio split: with jmax x 1000 (jerk almost free) what is left of it comes from
    # the cells (limits from per-cell bounds) and the spline structure; the jerk-limited
    # optimum itself (the price of jerk alone) is in benchmarks/msrs_jerk_optimum.py
    for m in msrs.MODES:
        free = msrs.plan_batch(paths, V6, A6, 1e3 * J6, mode=m)[0] / tp
        row("toppra_ratio_mean_jmax_x1000", m, free.mean(), "1", n_paths,
            "jerk almost free: the part of the ratio not due to jerk")
    from jaxdex.paths import load_path

    spec = load_path(ROOT / "configs" / "paths" / "spline6.toml")
    cp = spec.build()
    tc_, _ = toppra_time(cp.points, cp.point_lambda, spec.vmax, spec.amax)
    for m in msrs.MODES:
        tr = msrs.plan(cp, spec.vmax, spec.amax, spec.jmax, mode=m)
        row("toppra_ratio", f"configs/paths/spline6.toml_{m}", tr.duration / tc_, "1", 1,
            "goal <= 1.15")

    # 6. speed of one 20-point path (76 cells -> bucket 80)
    p20, (b, c, st), lims = path20()
    for m in msrs.MODES:
        with jax.enable_x64(True):
            args_ = (b, c, st, *lims, msrs._params(None), np.float64(0.0), m, 0)
            t0 = time.perf_counter()
            jax.block_until_ready(msrs._plan_jit(*args_))
            row("compile_s", f"20pt_{m}", time.perf_counter() - t0, "s", 1,
                "first call incl. tracing (persistent cache may hit)")
            med, mn = timeit(lambda a=args_: jax.block_until_ready(msrs._plan_jit(*a)), reps,
                             "k")
        row("plan_20pt_kernel_median", m, 1e3 * med, "ms", reps, "goal <= 1")
        row("plan_20pt_kernel_min", m, 1e3 * mn, "ms", reps)
        row("plan_20pt_kernel_cpu_median", m, 1e3 * CPU["k"], "ms", reps, "process_time")
        med, mn = timeit(lambda m=m: msrs.plan(p20, V6, A6, J6, mode=m), reps, "p")
        row("plan_20pt_end_to_end_median", m, 1e3 * med, "ms", reps, "incl. Python/padding")
        row("plan_20pt_end_to_end_cpu_median", m, 1e3 * CPU["p"], "ms", reps, "process_time")
    _, rt20 = toppra_time(p20.points, p20.point_lambda, V6, A6)
    row("toppra_runtime", "20pt_2001_gridpoints", 1e3 * rt20, "ms", 1)

    # 7. batch of paths (8 points, 28 cells -> bucket 32)
    bpaths = batch_paths(n_batch)
    stack, blims = batch_inputs(bpaths)
    nb_reps = max(3, reps // 5)
    for m in msrs.MODES:
        # plan_batch's kernel call: the batch split over all ndev local devices; and on
        # one device for comparison
        for dv, tag in ((ndev, ""), (1, "_1dev")) if ndev > 1 else ((1, ""),):
            with jax.enable_x64(True):
                bargs = (*stack, *blims, msrs._params(None), np.zeros(n_batch), m, 0, False,
                         dv)
                t0 = time.perf_counter()
                jax.block_until_ready(msrs.plan_batch_kernel(*bargs))
                row("compile_s", f"batch{n_batch}{tag}_{m}", time.perf_counter() - t0, "s")
                th0 = thread_cpu()
                med, mn = timeit(
                    lambda a=bargs: jax.block_until_ready(msrs.plan_batch_kernel(*a)), nb_reps,
                    "b")
                split = thread_split(th0, thread_cpu(), nb_reps)
            note = f"{dv} device(s)"
            row(f"batch{n_batch}{tag}_median", m, 1e3 * med, "ms", nb_reps,
                f"goal <= 100; {note}")
            row(f"batch{n_batch}{tag}_min", m, 1e3 * mn, "ms", nb_reps, note)
            row(f"batch{n_batch}{tag}_cpu_median", m, 1e3 * CPU["b"], "ms", nb_reps,
                f"process_time (both cores); {note}")
            row(f"batch{n_batch}{tag}_thread2_cpu", m, split[1] if len(split) > 1 else 0.0,
                "ms", nb_reps, "CPU per call of the 2nd busiest thread (busiest first: "
                + " / ".join(f"{x:.0f}" for x in split[:4]) + f" ms); {note}")
        with jax.enable_x64(True):
            bargs = (*stack, *blims, msrs._params(None), np.zeros(n_batch), m, 0, True)
            jax.block_until_ready(msrs.plan_batch_kernel(*bargs))
            med, mn = timeit(lambda a=bargs: jax.block_until_ready(msrs.plan_batch_kernel(*a)),
                             nb_reps)
            vr = float(np.max(msrs.plan_batch_kernel(*bargs)[1].max_ratio))
        row(f"batch{n_batch}_with_check_median", m, 1e3 * med, "ms", nb_reps,
            "plus the optional sampled limit check (not needed: bounds are rigorous)")
        med, mn = timeit(lambda m=m: msrs.plan_batch(bpaths, V6, A6, J6, mode=m), nb_reps,
                         "pb")
        row(f"batch{n_batch}_plan_batch_median", m, 1e3 * med, "ms", nb_reps,
            f"plan_batch end to end (padding, kernel, copies); CPU {1e3 * CPU['pb']:.0f} ms; "
            f"{ndev} device(s)")
        row("batch_sampled_limit_ratio_max", m, vr, "1", n_batch, "must be <= 1.001")
    sub = bpaths[: 20 if args.quick else 100]
    t_topp = sum(toppra_time(p.points, p.point_lambda, V6, A6)[1] for p in sub)
    row("toppra_runtime_per_path", "batch_paths_2001_gridpoints", 1e3 * t_topp / len(sub), "ms",
        len(sub), f"x{n_batch} paths ~ {t_topp / len(sub) * n_batch:.1f} s sequential")

    # 8. real-time append on a 10-point blended polyline, switch at mid time
    spec, extra = append_case()
    for m in msrs.MODES:
        tr = msrs.plan(spec, V6, A6, J6, mode=m)
        tr.append(extra, 0.5 * tr.duration)  # compile
        med, mn = timeit(lambda tr=tr, e=extra: tr.append(e, 0.5 * tr.duration), reps, "a")
        row("append_replan_median", m, 1e3 * med, "ms", reps, "goal <= 1")
        row("append_replan_min", m, 1e3 * mn, "ms", reps)
        row("append_replan_cpu_median", m, 1e3 * CPU["a"], "ms", reps, "process_time")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "msrs.quick" if args.quick else "msrs"
    with open(out / f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cmd = "benchmarks/msrs.py" + (" --quick" if args.quick else "")
    lines = [
        "# MSRS benchmark", "",
        f"- date: {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
        f"- machine: {platform.machine()} {platform.processor() or ''}, "
        f"{__import__('os').cpu_count()} CPUs, Python {platform.python_version()}, "
        f"jax {jax.__version__} ({jax.default_backend()})",
        f"- command: `.venv/bin/python {cmd}`",
        "- generator: see benchmarks/msrs.py docstring (seeded random smooth 6-joint paths)",
        "- note: timings measured while other jobs shared the CPU are noisy; rerun on a "
        "quiet machine.",
        f"- load average (1, 5, 15 min) at the start: {load0[0]:.1f}, {load0[1]:.1f}, "
        f"{load0[2]:.1f}; at the end: {__import__('os').getloadavg()[0]:.1f} "
        "(2 cores: timings above load ~1 are inflated; CPU-time rows are less affected)",
        f"- devices: {ndev} CPU device(s) (jaxdex.jaxsetup.use_host_devices); the batch rows "
        "split the batch over them as plan_batch does (the _1dev rows: one device); the "
        "single-path rows run on one",
        "- improved = jaxdex.msrs.plan defaults (rounds=0): cells split in two, chunk passes"
        " and chunk merge (kernels/msrs.py docstring); all kernel and batch timings use the"
        " plan() defaults (before 2026-12-20 they used rounds=1)", "",
    ]
    val = {(r["metric"], r["case"]): r["value"] for r in rows}
    nb = n_batch
    targets = [
        ("straight segment vs ruckig, max rel. error", "<= 1e-3",
         max(val[("straight_vs_ruckig_max_relerr", m)] for m in msrs.MODES), 1e-3),
        ("stopping polyline vs sum of segment optima, max rel. error", "<= 5e-3",
         max(val[("polyline_vs_sum_max_relerr", m)] for m in msrs.MODES), 5e-3),
        ("limit ratio at 1 kHz, max", "<= 1.001",
         max(val[("limit_ratio_max_1khz", m)] for m in msrs.MODES), 1.001),
        ("MSRS / TOPP-RA, min (never below)", ">= 0.998",
         min(val[("toppra_ratio_min", m)] for m in msrs.MODES), None),
        ("improved MSRS / TOPP-RA, mean (jerk + MSRS law; msrs_jerk_optimum.md)", "<= 1.15",
         val[("toppra_ratio_mean", "improved")], 1.15),
        ("improved vs original, min gain %", ">= 0",
         val[("improved_gain_min", "improved_vs_original")], None),
        ("improved vs original, mean gain %", ">= 2",
         val[("improved_gain_mean", "improved_vs_original")], None),
        ("same, 20-point / 50-point paths (20 each), mean gain %", ">= 2",
         min(val[("improved_gain_mean", f"{n}pt_paths")] for n in (20, 50)), None),
        ("20-point path, kernel median ms (improved)", "<= 1",
         val[("plan_20pt_kernel_median", "improved")], 1.0),
        ("20-point path, plan() median ms (improved)", "<= 1",
         val[("plan_20pt_end_to_end_median", "improved")], 1.0),
        (f"{nb} paths batched, median ms (improved)", "<= 100",
         val[(f"batch{nb}_median", "improved")], 100.0),
        ("append re-plan, median ms (improved)", "<= 1",
         val[("append_replan_median", "improved")], 1.0),
    ]
    lower = {">= 0.998": 0.998, ">= 0": 0.0, ">= 2": 2.0}
    lines += ["## Targets of issue 5 (measured in this run)", "",
              "| target | goal | measured | met |", "|---|---|---|---|"]
    for name, goal, v, hi in targets:
        ok = v <= hi if hi is not None else v >= lower[goal]
        lines.append(f"| {name} | {goal} | {v:.4g} | {'yes' if ok else 'NO'} |")
    lines += ["", "## All measurements", "",
              "| metric | case | value | unit | n | note |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['metric']} | {r['case']} | {r['value']:.6g} | {r['unit']} | {r['n']} | "
              f"{r['note']} |" for r in rows]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / (stem + '.csv')} and {out / (stem + '.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``jaxdex plan SCENE.toml``: plan a local motion and write a self-contained run directory.

Writes into DIR (default ``runs/<scene-name>-<seed>``): ``plan.json`` (DESIGN.md s. 5),
``trajectory.csv`` (the plan timed by MSRS, jaxdex.timing), ``summary.json`` (with the
MSRS ``duration``), ``config.json`` (resolved settings), ``scene.toml`` (copy of the
input), ``run.mcap`` (Foxglove; annealing statistics logged as they arrive),
``traces.csv`` (per-step statistics), ``energy.png``, ``acceptance.png``,
``temperature.png`` and ``plan.png``. DIR is self-contained: ``jaxdex check DIR`` works
on it. ``--polish`` refines the best plan with optax (jaxdex.polish; plan.json holds the
polished plan only when it is still feasible, ``plan_unpolished.json`` the annealed one);
``--check`` runs the physics check (jaxdex.mjcheck) on the written directory and records
the verdict in summary.json (``check``): the exit status stays 0 when planning succeeded,
a failed check is reported on stderr. Progress goes to stderr; at the end one line
says where the results are. A non-empty DIR is refused (exit 2, nothing touched)
unless ``--force``, which first removes (then rewrites) only the files named above.
JSON and PNG files are written atomically. On Ctrl-C (or SIGTERM) the MCAP file is
finished (readable), ``summary.json`` records ``"interrupted": true`` and the command
exits with status 130.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import platform
import signal
import sys
import time
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

from jaxdex.cli import nonneg_int, positive_float, positive_int
from jaxdex.errors import UserError, user_error
from jaxdex.planjson import atomic_write_text, plan_to_dict, to_jsonable, write_json, write_plan

MODES = ("chains", "single", "tempering", "random", "greedy")
SCHEDULES = ("default", "geometric", "linear", "logarithmic", "adaptive", "reheating")
OUTPUTS = ("plan.json", "trajectory.csv", "summary.json", "config.json", "scene.toml",
           "run.mcap", "traces.csv", "energy.png", "acceptance.png", "temperature.png",
           "plan.png", "plan_unpolished.json", "references.csv", "robots.json")
CHECK_BACKENDS = ("auto", "mjx", "mujoco")
TEMPERING_REPLICAS = 8


def register(subparsers: Any) -> None:
    """Add the ``plan`` subcommand."""
    p = subparsers.add_parser(
        "plan", help="plan a local motion for a scene and write a run directory",
        description=__doc__.splitlines()[0])
    p.add_argument("scene", metavar="SCENE.toml", help="scene file")
    p.add_argument("--chains", type=positive_int, default=None,
                   help="annealing chains (default: the scene's [planner] chains, 1024 "
                        "unless it says; 'single' mode uses 1)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="PRNG seed (default 0)")
    p.add_argument("--steps", type=positive_int, default=None,
                   help="annealing steps per chain (default: the scene's [planner] steps, "
                        "1000 unless it says)")
    p.add_argument("--mode", choices=MODES, default="chains", help="annealing mode")
    p.add_argument("--schedule", choices=SCHEDULES, default="default",
                   help="temperature schedule (default: the planner's geometric)")
    p.add_argument("--t0", type=positive_float, default=None,
                   help="initial temperature of --schedule")
    p.add_argument("--t-end", type=positive_float, default=None,
                   help="final temperature of --schedule")
    p.add_argument("--chunk", type=positive_int, default=100,
                   help="steps per compiled chunk (progress and logging granularity)")
    p.add_argument("--top", type=positive_int, default=None,
                   help="best distinct chains re-checked with the exact force solve "
                        "(default: the planner's)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default runs/<scene-name>-<seed>)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty DIR (replaces this command's files only)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--check", action="store_true",
                   help="physics check of the best plan (jaxdex check), verdict in summary.json")
    p.add_argument("--check-backend", choices=CHECK_BACKENDS, default="auto",
                   help="simulator of --check (auto: mjx on an accelerator, else C mujoco)")
    p.add_argument("--check-randomise", type=nonneg_int, default=8, metavar="N",
                   help="randomised worlds of --check besides the nominal one (default 8)")
    p.add_argument("--mu-margin", type=positive_float, default=None, metavar="F",
                   help="plan rolling/resting contacts with friction scaled by F in (0, 1] "
                        "(forces off the cone edge; default: the planner's)")
    p.add_argument("--polish", action="store_true",
                   help="refine the best plan with optax (speeds, initial contacts); "
                        "before/after in summary.json")
    p.add_argument("--polish-steps", type=positive_int, default=None, metavar="N",
                   help="optax steps of --polish (default: jaxdex.polish's)")
    p.add_argument("--planner", choices=("auto", "local", "global"), default="auto",
                   help="local (annealing), global (A* with relocation and pseudo-agents; "
                        "jaxdex.global_plan) or auto: the scene's task.planner, else global "
                        "when the goal is far and the carried grasp cannot reach it")
    p.add_argument("--no-relocation", action="store_true",
                   help="global planner: no contact relocation (ablation)")
    p.add_argument("--no-pseudo-agents", action="store_true",
                   help="global planner: obstacles are not contacts (ablation)")
    p.add_argument("--time-limit", type=positive_float, default=None, metavar="S",
                   help="global planner: search time limit in seconds (default 600)")
    p.add_argument("--anneal-edges", type=int, default=None, metavar="N",
                   help="global planner: most annealed (rolling/sliding) motion edges (default 6)")
    p.set_defaults(func=run)


# ----------------------------------------------------------------------------- helpers


def check_out_dir(out: Path, force: bool) -> None:
    """UserError unless ``out`` is absent, an empty directory, or ``force`` is given."""
    if out.exists() and not out.is_dir():
        raise user_error("", "--out", str(out), "a directory (a file of that name exists)")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UserError(f"--out = {str(out)!r}: directory is not empty: expected an empty or "
                        "new directory (use --force to write into it)")


def make_schedule(name: str, steps: int, t0: float | None, t_end: float | None) -> Any:
    """The Schedule for ``--schedule NAME`` (None = the planner's default)."""
    if name == "default" and t0 is None and t_end is None:
        return None
    from jaxdex import local_plan
    from jaxdex.kernels import schedules as sch

    T0 = local_plan.DEFAULT_T0 if t0 is None else t0
    T_end = local_plan.DEFAULT_T_END if t_end is None else t_end
    if T_end >= T0 and name in ("default", "geometric", "linear", "logarithmic", "reheating"):
        raise user_error("", "--t-end", T_end, f"a temperature below --t0 = {T0}")
    if name in ("default", "geometric"):
        return sch.geometric(T0, T_end=T_end, n_steps=steps)
    if name == "linear":
        return sch.linear(T0, T_end=T_end, n_steps=steps)
    if name == "logarithmic":
        return sch.logarithmic(T0, T_end=T_end)
    if name == "adaptive":
        return sch.adaptive(T0)
    period = max(steps // 4, 1)
    return sch.reheating(sch.geometric(T0, T_end=T_end, n_steps=period), period=float(period))


def _plain(obj: Any) -> Any:
    if is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(asdict(obj))
    return to_jsonable(obj)


def traces_csv(traces: dict) -> str:
    """CSV text of the per-step/chunk traces (one row per entry, one column per name)."""
    import numpy as np

    cols = {k: np.asarray(v).reshape(-1) for k, v in (traces or {}).items()}
    n = max((c.size for c in cols.values()), default=0)
    cols = {k: c for k, c in cols.items() if c.size == n}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(cols))
    for r in range(n):
        w.writerow([repr(float(c[r])) if c.dtype.kind == "f" else int(c[r])
                    for c in cols.values()])
    return buf.getvalue()


# ----------------------------------------------------------------------------- command


def run(args: argparse.Namespace) -> int:
    """Body of ``jaxdex plan`` (returns the exit status)."""
    from jaxdex.scene import load_scene

    t_start = time.time()
    scene_path = Path(args.scene)
    scene = load_scene(scene_path)  # UserError -> exit 2, nothing written
    if any(a.robot for a in scene.agents):  # robots (issue 7): torch extra, before any output
        from jaxdex.robots import require_torch

        require_torch()
    scene_bytes = scene_path.read_bytes()
    out = Path(args.out) if args.out else Path("runs") / f"{scene.name}-{args.seed}"
    check_out_dir(out, args.force)
    from jaxdex import global_plan

    if global_plan.choose_planner(args.planner, scene) == "global":
        return global_plan.run_command(args, scene, scene_path, out, t_start)
    if args.chains is None:
        args.chains = scene.planner.chains
    if args.steps is None:
        args.steps = scene.planner.steps
    chains = 1 if args.mode == "single" else args.chains
    if args.mu_margin is not None and not 0 < args.mu_margin <= 1:
        raise user_error("", "--mu-margin", args.mu_margin, "a number in (0, 1]")
    if args.mode == "tempering" and chains % TEMPERING_REPLICAS:
        raise user_error("", "--chains", chains,
                         f"a multiple of {TEMPERING_REPLICAS} with --mode tempering")

    from jaxdex import local_plan

    steps = args.steps
    schedule = make_schedule(args.schedule, steps, args.t0, args.t_end)

    from jaxdex.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    import jax

    from jaxdex.mcaplog import McapLog
    from jaxdex.progress import Progress

    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUTS:  # --force: drop this command's old outputs, never mix two runs
        if (out / name).is_file():
            (out / name).unlink()
    atomic_write_text(out / "scene.toml", scene_bytes.decode("utf-8"))
    settings = {
        "command": "plan", "argv": sys.argv[1:], "scene_file": str(scene_path),
        "scene": scene.name, "out": str(out), "chains": chains, "seed": args.seed,
        "steps": steps, "mode": args.mode, "schedule": args.schedule, "t0": args.t0,
        "mu_margin": args.mu_margin, "polish": bool(args.polish), "check": bool(args.check),
        "t_end": args.t_end, "chunk": args.chunk, "top": args.top, "force": bool(args.force),
        "plots": not args.no_plots,
    }
    environment = {"python": platform.python_version(), "jax": jax.__version__,
                   "device": str(jax.devices()[0]), "platform": platform.platform()}
    config = {"settings": settings, "environment": environment,
              "scene_planner": _plain(scene.planner)}
    write_json(out / "config.json", config)

    summary: dict[str, Any] = {"scene": scene.name, "seed": args.seed, "chains": chains,
                               "steps": steps, "mode": args.mode, "out": str(out),
                               "interrupted": False}
    log = McapLog(out / "run.mcap", metadata={"scene": scene.name, "seed": str(args.seed),
                                              "chains": str(chains), "mode": args.mode})
    bar = Progress(steps, f"plan {scene.name}", enabled=not args.quiet)
    bar.update(0, chains=chains, status="compiling")
    n_stats = 0

    def callback(stats: dict) -> None:
        nonlocal n_stats
        n_stats += 1
        log.log_stats(stats)
        total = int(stats.get("n_steps", steps) or steps)
        bar.total = max(total, 1)
        bar.update(int(stats.get("step", 0)), best=float(stats.get("best", math.nan)),
                   acc=float(stats.get("acceptance", math.nan)),
                   T=float(stats.get("temperature", math.nan)))

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt  # SIGTERM (kill, timeout, batch systems) ends like Ctrl-C

    old_term = signal.signal(signal.SIGTERM, on_term)
    outputs = {name: str(out / name) for name in ("config.json", "scene.toml", "run.mcap")}
    done = False  # the full summary.json has been written (only --check is left)
    try:
        try:
            extra = {} if args.top is None else {"top": args.top}
            if args.mu_margin is not None:
                extra["problem_options"] = {"mu_margin": args.mu_margin}
            plan = local_plan.plan(scene, chains=chains, seed=args.seed, steps=steps,
                                   schedule=schedule, mode=args.mode, chunk=args.chunk,
                                   callback=callback, **extra)
        finally:
            bar.close()
        d = plan_to_dict(plan)
        polish_info = None
        if args.polish:
            plan, d, polish_info = polish_step(plan, d, out, args.polish_steps,
                                               args.mu_margin)
            if (out / "plan_unpolished.json").is_file():
                outputs["plan_unpolished.json"] = str(out / "plan_unpolished.json")
        robot_info = None
        if any(a.robot for a in scene.agents):  # robots (issue 7): IK joints, references
            from jaxdex.robots.outputs import plan_hook

            robot_info = plan_hook(scene, d, out, log, outputs, seed=args.seed)
        write_plan(out / "plan.json", d)
        outputs["plan.json"] = str(out / "plan.json")
        log.log_plan(d)
        log.close()
        timing, timing_error = timing_step(out, d)
        if timing_error is None:
            outputs["trajectory.csv"] = str(out / "trajectory.csv")

        stats = dict(plan.stats)
        traces = stats.pop("traces", {}) or {}
        atomic_write_text(out / "traces.csv", traces_csv(traces))
        outputs["traces.csv"] = str(out / "traces.csv")
        outputs["summary.json"] = str(out / "summary.json")
        plot_error = None
        if not args.no_plots:
            try:
                from jaxdex import plots

                for name, path in plots.plot_traces(traces, out, title=scene.name).items():
                    outputs[f"{name}.png"] = str(path)
                outputs["plan.png"] = str(plots.plot_plan(d, out / "plan.png"))
            except Exception as exc:  # a broken plot must not lose the plan
                plot_error = f"{type(exc).__name__}: {exc}"
                sys.stderr.write(f"jaxdex plan: warning: plots failed: {plot_error}\n")

        from jaxdex.validate import validate

        report = validate(d)
        config["planner"] = _plain(getattr(plan, "config", {}))
        write_json(out / "config.json", config)
        summary.update({
            "chains": int(stats.get("chains", chains)),
            "steps": int(stats.get("steps", steps)),
            "energy_evaluations": int(stats.get("energy_evaluations", 0)),
            "compile_s": float(stats.get("compile_s", math.nan)),
            "run_s": float(stats.get("run_s", math.nan)),
            "best_energy": float(plan.energy),
            "feasible": bool(plan.feasible),
            "device": str(stats.get("device", environment["device"])),
            "devices": int(stats.get("devices", 1)),
            "duration": None if timing is None else timing["msrs_duration"],
            "timing": timing,
            "timing_error": timing_error,
            "polish": polish_info,
            "check": "pending" if args.check else None,
            "wall_s": time.time() - t_start,
            "stats_logged": n_stats,
            "validation": {"pass": report["pass"], "ok_but_failed": report["ok_but_failed"],
                           "failed": [k for k, c in report["checks"].items() if not c["pass"]],
                           "failures": report["failures"][:10]},
            "plot_error": plot_error,
            "robots": robot_info,
            "stats": {k: v for k, v in stats.items() if k not in (
                "chains", "steps", "energy_evaluations", "compile_s", "run_s", "device",
                "devices")},
            "outputs": outputs,
        })
        write_json(out / "summary.json", summary)
        done = True
        check_line = ""
        if args.check:
            summary["check"] = check_step(out, args, timing_error)
            summary["wall_s"] = time.time() - t_start
            write_json(out / "summary.json", summary)
            v = summary["check"]
            check_line = f" check={'pass' if v.get('pass') else 'FAIL'}"
            if not v.get("pass"):
                why = v.get("error") or ", ".join(
                    sorted({r for w in v.get("worlds", []) for r in w.get("reasons", [])}))
                sys.stderr.write(f"jaxdex plan: warning: the physics check failed "
                                 f"({why or 'see summary.json'}); planning itself succeeded\n")
    except KeyboardInterrupt:
        log.close()
        summary.update(interrupted=True, wall_s=time.time() - t_start, stats_logged=n_stats,
                       outputs={k: v for k, v in outputs.items() if Path(v).is_file()})
        if done and summary.get("check") == "pending":
            summary["check"] = None
        write_json(out / "summary.json", summary)
        raise
    finally:
        log.close()
        signal.signal(signal.SIGTERM, old_term)

    energy = summary["best_energy"]
    dur = summary["duration"]
    sys.stderr.flush()
    sys.stdout.write(
        f"jaxdex plan: {scene.name} seed {args.seed}: feasible={plan.feasible} "
        f"energy={energy:.6g} validation={'pass' if report['pass'] else 'FAIL'}"
        f"{check_line} duration={'n/a' if dur is None else f'{dur:.3g} s'} "
        f"({summary['run_s']:.1f} s run, {summary['compile_s']:.1f} s compile)\n"
        f"results in {out}/ : {', '.join(sorted(Path(p).name for p in outputs.values()))}\n")
    return 0


def timing_step(out: Path, d: dict) -> tuple[dict | None, str | None]:
    """Time plan dict ``d`` by MSRS and write ``out/trajectory.csv``: (timing summary, error)."""
    from jaxdex.timing import timing_summary, write_trajectory_csv

    try:
        tp = write_trajectory_csv(out / "trajectory.csv", d)
    except (UserError, ValueError, FloatingPointError) as exc:
        msg = " ".join(str(exc).split())[:300]
        sys.stderr.write(f"jaxdex plan: warning: no trajectory.csv (timing failed: {msg})\n")
        return None, msg
    return timing_summary(tp), None


def check_step(out: Path, args: argparse.Namespace, timing_error: str | None) -> dict:
    """``--check``: physics verdict of the run directory (the per-world list left out)."""
    if timing_error is not None:
        return {"pass": False, "error": f"no trajectory.csv: {timing_error}"}
    import jax

    from jaxdex.mjcheck import check_config, check_run

    backend = args.check_backend
    if backend == "auto":  # measured: C MuJoCo is faster than MJX for <= 9 worlds on CPU
        backend = "mujoco" if jax.devices()[0].platform == "cpu" else "mjx"
    if backend == "mjx":
        jax.config.update("jax_enable_x64", True)
    cfg = check_config(backend=backend, randomise=args.check_randomise)
    t0 = time.perf_counter()
    v = check_run(out, cfg)
    v["check_s"] = time.perf_counter() - t0
    worlds = v.pop("worlds", [])
    v["failed_worlds"] = [w for w in worlds if not w["pass"]][:10]
    return v


def polish_step(plan: Any, d: dict, out: Path, steps: int | None,
                mu_margin: float | None = None) -> tuple[Any, dict, dict]:
    """``--polish``: optax refinement of the best plan (jaxdex.polish). Returns (plan, plan
    dict, report); the polished plan replaces the annealed one only when it is accepted
    (every phase exactly feasible, lower exact total force, friction margin not lower),
    and then the annealed one goes to plan_unpolished.json. A failure of the polisher is
    reported (stderr, summary.json) and keeps the plan."""
    from jaxdex import polish

    kw: dict[str, Any] = {} if steps is None else {"steps": steps}
    try:
        import jax.numpy as jnp

        from jaxdex.problem import build_problem

        dtype = jnp.dtype((plan.config or {}).get("dtype", "float32"))
        opts = {} if mu_margin is None else {"mu_margin": mu_margin}
        kw["problem"] = build_problem(plan.scene, dtype=dtype, **opts)
        res = polish.polish_plan(plan, **kw)
    except Exception as exc:  # the annealed plan must not be lost
        msg = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        sys.stderr.write(f"jaxdex plan: warning: polishing failed ({msg}); plan kept\n")
        return plan, d, {"accepted": False, "error": msg}
    info = dict(res.report)
    if res.accepted:
        write_plan(out / "plan_unpolished.json", d)
        return res.plan, plan_to_dict(res.plan), info
    return plan, d, info


def main(argv: list[str] | None = None) -> int:
    """Run ``jaxdex plan`` through the main CLI (for ``python -m jaxdex.cmd_plan``)."""
    from jaxdex.cli import main as cli_main

    return cli_main(["plan", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())


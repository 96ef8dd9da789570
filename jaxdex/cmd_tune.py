"""``jaxdex tune SWEEP.toml --budget N``: tune a schedule by successive halving.

The sweep's configs are the candidates (e.g. a ``random`` space over ``schedule.*``);
seeds are the noise. Prints a JSON summary (best config, its 95 % interval, the
default's interval, the probability of improvement), writes ``DIR/tune.json`` and the
winner as a preset TOML (default ``configs/schedules/tuned-<sweep name>.toml``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("tune", help="tune a schedule (successive halving)",
                              description=__doc__.splitlines()[0])
    p.add_argument("sweep", help="sweep TOML whose configs are the candidates")
    p.add_argument("--budget", type=float, required=True,
                   help="total energy evaluations for the halving (default runs extra)")
    p.add_argument("--eta", type=int, default=2, help="keep 1/eta per rung (default 2)")
    p.add_argument("--min-seeds", type=int, default=2, help="seeds in the first rung")
    p.add_argument("--out", default=None, help="work directory (default runs/tune-<name>)")
    p.add_argument("--preset", default=None, help="preset TOML path to write")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from jaxdex.errors import user_error
    from jaxdex.schedules_config import PRESET_DIR
    from jaxdex.sweep import load_sweep, write_json_atomic
    from jaxdex.tune import tune, write_preset

    if not args.budget > 0:
        raise user_error("", "--budget", args.budget, "a positive number of evaluations")
    if args.eta < 2:
        raise user_error("", "--eta", args.eta, "an integer >= 2")
    if args.min_seeds < 1:
        raise user_error("", "--min-seeds", args.min_seeds, "an integer >= 1")
    sweep = load_sweep(args.sweep)
    if len(sweep.configs) < 2:
        raise user_error(sweep.where, "configs", len(sweep.configs),
                         "at least 2 candidate configs (use a random or grid space)")
    import jax

    from jaxdex.jaxsetup import enable_compilation_cache
    from jaxdex.sweep import needs_x64

    if needs_x64(sweep):
        jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    out = Path(args.out or f"runs/tune-{sweep.name}")
    res, cfg = tune(sweep, out, budget=args.budget, eta=args.eta, min_seeds=args.min_seeds,
                    progress=not args.quiet)
    preset = Path(args.preset) if args.preset else PRESET_DIR / f"tuned-{sweep.name}.toml"
    b, d = res.best_interval, res.default_interval
    desc = (f"Tuned by successive halving on {sweep.name} ({res.evaluations} evaluations): "
            f"IQM of PAR2/budget {b.estimate:.3g} [{b.lo:.3g}, {b.hi:.3g}] vs default "
            f"{d.estimate:.3g} [{d.lo:.3g}, {d.hi:.3g}]")
    write_preset(preset, cfg, desc)
    summary = {**res.to_dict(), "config": dict(cfg.settings), "preset": str(preset)}
    write_json_atomic(out / "tune.json", summary)
    sys.stdout.write(json.dumps({k: summary[k] for k in (
        "best", "best_interval", "default_interval", "probability_of_improvement",
        "better_than_default", "evaluations", "preset")}, indent=1) + "\n")
    return 0

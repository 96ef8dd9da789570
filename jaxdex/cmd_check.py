"""``jaxdex check DIR``: physics check of a run directory (jaxdex.mjcheck).

Prints a JSON verdict on stdout (top-level boolean ``pass``, worst errors, one entry
per world); exit status 0 when the plan passes, 1 when it fails, 2 on a user error
(missing or invalid scene.toml / plan.json / trajectory.csv, bad option).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from jaxdex.cli import nonneg_int, positive_float
from jaxdex.errors import user_error


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("check", help="physics check of a run directory (MJX / MuJoCo)",
                              description=__doc__.splitlines()[0])
    p.add_argument("dir", help="run directory with scene.toml, plan.json, trajectory.csv")
    p.add_argument("--backend", choices=("mjx", "mujoco"), default="mjx",
                   help="simulator (default mjx, batched)")
    p.add_argument("--randomise", type=nonneg_int, default=8, metavar="N",
                   help="randomised worlds besides the nominal one (default 8)")
    p.add_argument("--spread", type=float, default=0.2,
                   help="relative range of mass and friction randomisation (default 0.2)")
    p.add_argument("--seed", type=int, default=0, help="randomisation seed")
    p.add_argument("--pos-tol", type=positive_float, default=0.005, help="m (default 0.005)")
    p.add_argument("--ang-tol", type=positive_float, default=3.0, help="degrees (default 3)")
    p.add_argument("--min-rate", type=float, default=1.0,
                   help="fraction of randomised worlds that must pass (default 1)")
    p.add_argument("--patch", type=float, default=None, metavar="M",
                   help="fingertip contact-patch radius of the torsional friction, m "
                        "(default 0.002; 0 = point contacts)")
    p.add_argument("--brief", action="store_true", help="leave out the per-world entries")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from jaxdex.mjcheck import check_config, check_run

    if not 0 <= args.min_rate <= 1:
        raise user_error("check", "--min-rate", args.min_rate, "a number in [0, 1]")
    cfg = check_config(backend=args.backend, randomise=args.randomise, spread=args.spread,
                       seed=args.seed, pos_tol=args.pos_tol, ang_tol=args.ang_tol,
                       min_rate=args.min_rate, patch=args.patch)
    if args.backend == "mjx":
        import jax

        jax.config.update("jax_enable_x64", True)
    verdict = check_run(args.dir, cfg)
    if args.brief:
        verdict.pop("worlds", None)
    sys.stdout.write(json.dumps(verdict, indent=1, allow_nan=False) + "\n")
    return 0 if verdict["pass"] else 1

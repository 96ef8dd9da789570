"""``jaxdex sweep SWEEP.toml [--out DIR]``: run (or resume) a batch sweep.

Writes ``DIR/sweep.json`` (resolved sweep), ``DIR/rows/*.parquet`` and
``DIR/traces/*.parquet`` (one file per finished batch), then ``DIR/results.parquet``,
``DIR/results.csv`` and ``DIR/traces.parquet`` (merged; see :mod:`jaxdex.sweep` for the
columns). Rerun the same command to resume after a kill. Several hosts: start one
process per host with ``--coordinator HOST:PORT --num-processes P --process-id p``
(``jax.distributed.initialize``) and a DIR all of them can write; process 0 merges.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sweep", help="run a batch sweep (resumable)",
                              description=__doc__.splitlines()[0])
    p.add_argument("sweep", help="sweep TOML file (or a name in configs/sweeps)")
    p.add_argument("--out", default=None, help="output directory (default runs/sweep-<name>)")
    p.add_argument("--shard", action="store_true",
                   help="shard each batch's cells over all local devices")
    p.add_argument("--coordinator", default=None, help="HOST:PORT of process 0 (multi-host)")
    p.add_argument("--num-processes", type=int, default=1, help="number of processes")
    p.add_argument("--process-id", type=int, default=0, help="index of this process")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from jaxdex.errors import user_error
    from jaxdex.sweep import load_sweep, run_sweep

    P, pid = int(args.num_processes), int(args.process_id)
    if P < 1:
        raise user_error("", "--num-processes", P, "an integer >= 1")
    if not 0 <= pid < P:
        raise user_error("", "--process-id", pid, f"an integer in 0..{P - 1}")
    if P > 1 and not args.coordinator:
        raise user_error("", "--coordinator", None, "HOST:PORT with --num-processes > 1")
    sweep = load_sweep(args.sweep)
    import jax

    from jaxdex.jaxsetup import enable_compilation_cache
    from jaxdex.sweep import needs_x64

    if needs_x64(sweep):
        jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    if P > 1:
        jax.distributed.initialize(args.coordinator, num_processes=P, process_id=pid)
        pid = jax.process_index()
    out = Path(args.out or f"runs/sweep-{sweep.name}")
    table = run_sweep(sweep, out, process_id=pid, num_processes=P, shard=args.shard,
                      progress=not args.quiet)
    if table is not None:
        n = len(table.get("scene", []))
        feas = int(sum(bool(x) for x in table.get("feasible", [])))
        sys.stderr.write(f"sweep {sweep.name}: {n} rows ({feas} feasible) -> "
                         f"{out / 'results.parquet'}, {out / 'results.csv'}\n")
    return 0

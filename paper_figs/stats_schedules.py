"""Statistical plots of the schedules sweep (ECDF, success vs budget, energies, profiles,
IQM, probability of improvement, traces) from its committed table.

    .venv/bin/python paper_figs/stats_schedules.py   # writes paper_figs/stats_schedules/

Table: ``$JAXDEX_FIGS_TABLE`` (``jaxdex figs --table DIR``) or the committed
``benchmarks/results/sweep_schedules/`` (made by ``jaxdex sweep
configs/sweeps/schedules.toml --out benchmarks/results/sweep_schedules``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from jaxdex import statplots, tables

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "benchmarks" / "results" / "sweep_schedules"
BASELINE = "default"


def main(out_dir: str | Path | None = None) -> int:
    src = Path(os.environ.get("JAXDEX_FIGS_TABLE") or TABLE)
    d = src if src.is_dir() else src.parent
    if not (src.is_file() or (d / tables.RESULTS).is_file() or (d / tables.RESULTS_CSV).is_file()):
        sys.stderr.write(f"stats_schedules: no sweep table at {src}: run jaxdex sweep "
                         "configs/sweeps/schedules.toml --out benchmarks/results/sweep_schedules\n")
        return 1
    t = tables.read_results(src)
    tr = tables.read_parquet(d / "traces.parquet") if (d / "traces.parquet").is_file() else None
    configs = list(dict.fromkeys(str(c) for c in t["config_id"]))
    base = BASELINE if BASELINE in configs else configs[0]
    out = Path(out_dir or Path(__file__).parent) / "stats_schedules"
    for p in statplots.plot_all(t, out, traces=tr, baseline=base):
        print(f"{p}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

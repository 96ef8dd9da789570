"""Thesis Fig. 6: steps of the MSRS optimisation, path velocity and acceleration vs lambda.

    .venv/bin/python paper_figs/fig6_msrs_steps.py   # writes paper_figs/fig6_msrs_steps.png
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxdex import msrs  # noqa: E402
from jaxdex.paths import cubic_spline  # noqa: E402

V6, A6, J6 = np.full(6, 1.5), np.full(6, 3.0), np.full(6, 20.0)
SEED = 3


def gen_path(seed: int, n: int = 8, d: int = 6) -> np.ndarray:
    """Same generator as benchmarks/msrs.py."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(scale=0.5, size=(n, d)), axis=0)


def main() -> int:
    pts = gen_path(SEED)
    path = cubic_spline(pts)  # 4 cells per knot interval (the default)
    # the steps: original MSRS; original MSRS on the cells of improved MSRS (each split in
    # two: tighter bounds, but zero acceleration at twice the nodes); improved MSRS (chunk
    # passes and merge on those cells). One greedy merge round more (rounds=1) gives the
    # same plan on this path, so it is not drawn.
    steps = [("original MSRS (zero acceleration at every spline end)", path, "original"),
             ("original MSRS on the cells split in two", cubic_spline(pts, sub=8), "original"),
             ("improved MSRS: split cells, chunk passes and merge (default)", path,
              "improved")]
    fig, (ax_v, ax_a) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for (label, pl, mode), style, lw in zip(steps, ["-", ":", "--"], [1.2, 1.2, 2.2],
                                            strict=True):
        tr = msrs.plan(pl, V6, A6, J6, mode=mode)
        t = np.linspace(0.0, tr.duration, 4000)
        lam, ld, ldd, _ = tr.lam(t)
        ax_v.plot(lam, ld, style, lw=lw, label=f"{label}: T = {tr.duration:.3f} s")
        ax_a.plot(lam, ldd, style, lw=lw)
        if pl is path and mode == "original":
            nodes = np.array([s.lam0 for s in tr.splines] + [tr.splines[-1].lam1])
            for x in nodes:
                ax_v.axvline(x, color="0.85", lw=0.5, zorder=0)
                ax_a.axvline(x, color="0.85", lw=0.5, zorder=0)
    ax_v.set_ylabel("path velocity  dλ/dt  [rad/s]")
    ax_a.set_ylabel("path acceleration  d²λ/dt²  [rad/s²]")
    ax_a.set_xlabel("path parameter λ (knot parameter = chord length in joint space) [rad]")
    ax_v.legend(fontsize=8, loc="lower center")
    ax_v.set_title("Fig. 6: steps of the MSRS optimisation (6-joint spline path, "
                   f"seed {SEED}; grey: original spline ends)", fontsize=10)
    ax_v.grid(alpha=0.3)
    ax_a.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(__file__).with_suffix(".png")
    fig.savefig(out, dpi=120)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

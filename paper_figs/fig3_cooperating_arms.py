"""Thesis Fig. 3: motion sequence of three cooperating manipulators (PUMA 560 arms).

Drawn from a real plan: the committed run ``paper_figs/data/three_arms_box_plan.json``
(``jaxdex plan configs/scenes/three_arms_box.toml``; its per-phase ``joints`` come from
the IK step), or the ``plan.json`` of another run directory:

    .venv/bin/python paper_figs/fig3_cooperating_arms.py [--run DIR] [--out-dir DIR]

Arms are drawn from MuJoCo forward kinematics of the planned joints (no torch needed).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxdex.robots import build_models  # noqa: E402
from jaxdex.robots.robot import chain_skeleton  # noqa: E402
from jaxdex.scene import quat_to_matrix  # noqa: E402

HERE = Path(__file__).resolve().parent
DATA = HERE / "data" / "three_arms_box_plan.json"
ARM_COLORS = ("tab:blue", "tab:orange", "tab:green")


def _box_edges(pos: np.ndarray, quat: np.ndarray, h: np.ndarray) -> list[np.ndarray]:
    R = quat_to_matrix(quat)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    P = pos + (corners * h) @ R.T
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(corners[i] != corners[j]) == 1:
                edges.append(P[[i, j]])
    return edges


def draw(plan: dict, out: Path, frames: int = 4) -> Path:
    """Snapshots of the plan (arms, balls, box, table) at ``frames`` phases -> PNG."""
    phases = plan["phases"]
    if "joints" not in phases[0]:
        raise SystemExit("plan.json has no per-phase joints (not a robot plan run)")
    idx = np.unique(np.linspace(0, len(phases) - 1, frames).round().astype(int))
    h = np.asarray(plan["object"]["half_extents"], float)
    hx, hy, _ = build_models.TABLE_HALF_EXTENTS
    top = build_models.TABLE_TOP
    tips = np.array([[a["fingertip_center"] for a in ph["agents"]] for ph in phases])
    fig = plt.figure(figsize=(4.2 * len(idx), 4.6))
    for f, j in enumerate(idx):
        ph = phases[j]
        ax = fig.add_subplot(1, len(idx), f + 1, projection="3d")
        tx = np.array([-hx, hx, hx, -hx, -hx])
        ty = np.array([-hy, -hy, hy, hy, -hy])
        ax.plot(tx, ty, np.full(5, top), color="saddlebrown", lw=1.5)
        for k in range(3):
            q = np.asarray(ph["joints"][f"arm{k}"], float)[None]
            sk = chain_skeleton(f"three_arms/arm{k}", q)[0]
            ax.plot([sk[0, 0]] * 2, [sk[0, 1]] * 2, [0.0, sk[0, 2]], color="0.45", lw=5)
            ax.plot(sk[:, 0], sk[:, 1], sk[:, 2], "-o", color=ARM_COLORS[k], lw=3, ms=3)
            ax.plot(tips[: j + 1, k, 0], tips[: j + 1, k, 1], tips[: j + 1, k, 2], ":",
                    color=ARM_COLORS[k], lw=1)
            ax.scatter(*tips[j, k], s=40, color=ARM_COLORS[k], edgecolor="k", zorder=5)
        pose = ph["object_pose"]
        for e in _box_edges(np.asarray(pose["position"]), np.asarray(pose["quaternion"]), h):
            ax.plot(e[:, 0], e[:, 1], e[:, 2], color="0.2", lw=1.2)
        modes = " ".join(a["mode"] for a in ph["agents"])
        ax.set_title(f"phase {j}  t = {ph['t']:.2f} s\nsymbols: {modes}", fontsize=9)
        ax.set_xlim(-0.8, 0.8)
        ax.set_ylim(-0.8, 0.8)
        ax.set_zlim(0.0, 1.2)
        ax.set_box_aspect((1, 1, 0.8))
        ax.view_init(elev=28, azim=-60)
        ax.tick_params(labelsize=6)
    fig.suptitle(f"Three cooperating PUMA 560 arms: {plan['scene']} (seed {plan['seed']}, "
                 f"feasible={plan['feasible']})", fontsize=11)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.03, top=0.84, wspace=0.02)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(out_dir: str | Path | None = None, run: str | Path | None = None) -> int:
    """Write fig3_cooperating_arms.png into out_dir (default: next to this script) from
    the committed plan or the plan.json of run directory ``run``."""
    path = DATA if run is None else Path(run) / "plan.json"
    plan = json.loads(path.read_text())
    out = (HERE if out_dir is None else Path(out_dir)) / "fig3_cooperating_arms.png"
    print(draw(plan, out))
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=None, help="run directory with plan.json")
    ap.add_argument("--out-dir", type=Path, default=None, help="output folder")
    args = ap.parse_args()
    raise SystemExit(main(args.out_dir, args.run))

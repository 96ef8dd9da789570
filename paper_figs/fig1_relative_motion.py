"""Thesis Fig. 1: relative motion of the object and the agents, rolling clockwise (-) and
counter-clockwise (+); orientations as radial lines, forces as arrows; from a real plan.

    .venv/bin/python paper_figs/fig1_relative_motion.py   # writes fig1_relative_motion.png

The plan: ``jaxdex.plan`` (local planner: annealing over V, exact Clarabel re-check) on
``configs/scenes/planar_disk_2f.toml`` shortened to a 60 deg turn in 6 phases (256 chains,
600 steps, seed 0). Each panel is one phase end: the disk with its radial lines (they turn
with the object), both fingertips with theirs (they turn as the tips roll), the exact
contact forces as arrows, and each agent's symbol of the phase ending there.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = Path(__file__).with_suffix(".png")


def _angle(q: np.ndarray) -> float:
    return 2.0 * math.atan2(q[3], q[0])


def make_plan(chains: int = 256, steps: int = 600, seed: int = 0):
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxdex import local_plan
    from jaxdex.scene import Pose, load_scene

    scene = load_scene(ROOT / "configs" / "scenes" / "planar_disk_2f.toml")
    a = math.radians(60.0)
    goal = Pose(scene.task.start.position, np.array([math.cos(a / 2), 0, 0, math.sin(a / 2)]))
    scene = dataclasses.replace(
        scene, task=dataclasses.replace(scene.task, goal=goal),
        planner=dataclasses.replace(scene.planner, phases=6))
    return local_plan.plan(scene, chains=chains, seed=seed, steps=steps)


def draw(plan, path: Path = OUT) -> Path:
    scene = plan.scene
    R = float(scene.object.size["radius"])
    n1 = len(plan.times)
    cols = min(n1, 7)
    fig, axes = plt.subplots(1, cols, figsize=(2.3 * cols, 2.8))
    fmax = max(float(np.linalg.norm(plan.forces, axis=-1).max()), 1e-9)
    for ax, j in zip(np.atleast_1d(axes), np.linspace(0, n1 - 1, cols).round().astype(int),
                     strict=True):
        c = plan.object_position[j]
        th = _angle(plan.object_quaternion[j])
        ax.add_patch(plt.Circle(c[:2], R, fc="#dde6f0", ec="k", lw=1))
        for k in range(6):  # object orientation: radial lines
            a = th + k * math.pi / 3
            ax.plot([c[0], c[0] + R * math.cos(a)], [c[1], c[1] + R * math.sin(a)], "k-",
                    lw=0.6)
        for i, ag in enumerate(scene.agents):
            tc = plan.tip_center[j, i]
            r = float(ag.radius)
            ax.add_patch(plt.Circle(tc[:2], r, fc="#f6d9a8", ec="k", lw=1))
            ta = _angle(plan.tip_quaternion[j, i])
            for k in range(4):  # fingertip orientation: radial lines
                a = ta + k * math.pi / 2
                ax.plot([tc[0], tc[0] + r * math.cos(a)], [tc[1], tc[1] + r * math.sin(a)],
                        color="#8a5a00", lw=0.8)
            f = plan.forces[j, i]
            p = plan.contact_point[j, i]
            s = 0.6 * R / fmax
            ax.annotate("", xy=(p[0] + s * f[0], p[1] + s * f[1]), xytext=(p[0], p[1]),
                        arrowprops=dict(arrowstyle="->", color="crimson", lw=1.4))
            mode = "start" if j == 0 else str(plan.modes[j - 1, i])
            word = {"+w": "roll +", "-w": "roll -", "+v": "slide +", "-v": "slide -",
                    "0": "hold"}.get(mode, mode)
            ax.text(tc[0], tc[1] - 1.9 * r, word, ha="center", va="top", fontsize=7)
        ax.set_title(f"phase {j}: {math.degrees(th):.0f} deg", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlim(c[0] - 2.2 * R, c[0] + 2.2 * R)
        ax.set_ylim(c[1] - 1.8 * R, c[1] + 1.5 * R)
        ax.axis("off")
    fig.suptitle(f"{scene.name}: relative motion, rolling clockwise (-) and counter-clockwise"
                 f" (+); forces as arrows (plan feasible = {plan.feasible})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def main(out_dir: Path | None = None) -> int:
    """Draw the figure into ``out_dir`` (default: next to this script)."""
    path = OUT if out_dir is None else Path(out_dir) / OUT.name
    path.parent.mkdir(parents=True, exist_ok=True)
    plan = make_plan()
    print(f"feasible={plan.feasible} modes={plan.modes.tolist()}", file=sys.stderr)
    print(draw(plan, path))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

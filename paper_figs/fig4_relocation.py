"""Thesis Fig. 4: contact point relocation with 3D agents, from a real global plan.

    .venv/bin/python paper_figs/fig4_relocation.py   # writes paper_figs/fig4_relocation.png

The plan: ``jaxdex.global_plan.plan`` on ``configs/scenes/relocation_gait.toml`` (seed 0),
a box turned 180 deg by three fingertips in a relocation gait (the side fingertip relocates,
the top / bottom pinch on the rotation axis holds). Panels: the grasp before the first
relocation, the released fingertip travelling (its path dashed) while the other two hold
the box, the landing on the new contact, and the next turn carried by the new grasp.
Forces (exact, Clarabel) as arrows; the box's edges show its orientation.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = Path(__file__).with_suffix(".png")
COLORS = ["tab:orange", "tab:green", "tab:purple", "tab:brown"]


def _box_edges(h: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    out = []
    for a in range(8):
        for b in range(a + 1, 8):
            if np.sum(np.abs(corners[a] - corners[b]) > 1e-12) == 1:
                out.append((corners[a], corners[b]))
    return out


def draw(gplan, path: Path = OUT) -> Path:
    from jaxdex.global_plan import quat_matrix

    scene = gplan.scene
    h = np.asarray(scene.object.size["half_extents"], float)
    rel = gplan.relocations[0]
    first, last = rel["phases"]
    i = rel["agent_index"]
    nxt = last  # first phase after the landing where the grasp has turned the box
    for j in range(last + 1, len(gplan.times)):
        q, q0 = gplan.object_quaternion[j], gplan.object_quaternion[last]
        if gplan.in_contact[j].all() and not np.allclose(q, q0):
            nxt = j
            break
    panels = [(first - 1, "before: all fingertips hold"),
              ((first + last) // 2, f"{rel['agent']} released, travelling"),
              (last, f"{rel['agent']} lands on a new contact"),
              (nxt, "the new grasp carries the next turn")]
    fmax = max(float(np.nanmax(np.linalg.norm(gplan.forces, axis=-1))), 1e-9)
    fig = plt.figure(figsize=(13, 3.8))
    for p, (j, title) in enumerate(panels):
        ax = fig.add_subplot(1, 4, p + 1, projection="3d")
        pos, R = gplan.object_position[j], quat_matrix(gplan.object_quaternion[j])
        for a, b in _box_edges(h):
            A, B = pos + R @ a, pos + R @ b
            ax.plot(*zip(A, B, strict=True), color="k", lw=0.8)
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 12), np.linspace(0, np.pi, 7))
        for k, ag in enumerate(scene.agents):
            c, r = gplan.tip_center[j, k], float(ag.radius)
            ax.plot_surface(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),
                            c[2] + r * np.cos(v), color=COLORS[k % 4],
                            alpha=1.0 if gplan.in_contact[j, k] else 0.35, linewidth=0)
            if gplan.in_contact[j, k]:
                f, q = gplan.forces[j, k], gplan.contact_point[j, k]
                s = 0.04 / fmax
                ax.quiver(*q, *(s * f), color="crimson", lw=1.5, arrow_length_ratio=0.25)
        if first <= j <= last or p == 1:
            trail = gplan.tip_center[first - 1: last + 1, i]
            ax.plot(*trail.T, "--", color=COLORS[i % 4], lw=1.2)
        ax.set_title(f"phase {j}: {title}", fontsize=9)
        lim = 0.075
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_zlim(0.1 - lim, 0.1 + lim)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=28, azim=-60)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_zticks([])
    fig.suptitle(f"{scene.name}: contact relocation with 3D agents ({len(gplan.relocations)} "
                 f"relocations in the plan; forces as arrows, released fingertip faded)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(out_dir: Path | None = None) -> int:
    """Draw the figure into ``out_dir`` (default: next to this script)."""
    path = OUT if out_dir is None else Path(out_dir) / OUT.name
    path.parent.mkdir(parents=True, exist_ok=True)
    from jaxdex import global_plan
    from jaxdex.scene import load_scene

    gplan = global_plan.plan(load_scene(ROOT / "configs" / "scenes" / "relocation_gait.toml"),
                             seed=0)
    if not gplan.feasible:
        print(f"no plan: {gplan.reason}", file=sys.stderr)
        return 1
    print(draw(gplan, path))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

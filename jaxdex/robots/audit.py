"""Independent checks of a robot plan's joint paths with MuJoCo (no torch).

- ``clearance``: signed distances (``mujoco.mj_geomDistance``) between the robot's link
  geoms and the object (a box or sphere placed at the planned pose), the table, the floor
  and the other robots (three arms) or fingers (hand), along a joint path. Negative =
  penetration. Pairs a plan touches on purpose are left out: an agent's tip sphere with
  the object (the planned contact), a pedestal with the floor, and neighbouring links of
  one chain (their geoms overlap at the joints).
- ``tip_deviation``: the distance of the tip sites (MuJoCo FK) from the planned fingertip
  centres interpolated linearly between phases, at any phase parameter lambda, e.g. at
  every 3 ms reference sample (so also between the IK samples).
- ``contact_gaps``: signed distance of each tip sphere from the object (0 = touching).
- ``audit_run(dir)``: all three for a ``jaxdex plan`` output folder (plan.json,
  references.csv).
"""

from __future__ import annotations

import csv
import json
from functools import cache
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from jaxdex.robots.robot import chain_spec, load_model, model_xml

OBJECT_GEOM = "audit_object"
DISTMAX = 0.2  # m: distances beyond this are reported as DISTMAX


class Clearance(NamedTuple):
    """distance (S, P) signed distance of pair p at sample s (m, capped at DISTMAX);
    pairs: P (geom, geom) names; kinds: P pair kinds ("object", "table", "floor",
    "robots")."""

    distance: np.ndarray
    pairs: tuple[tuple[str, str], ...]
    kinds: tuple[str, ...]


def _robot_of_geom(name: str) -> str:
    """Robot / finger group of a geom name: 'arm0', 'puma', 'hand', 'hand_f1', ..."""
    if name.startswith("hand_f"):
        return name[:7]
    return name.split("_")[0]


@cache
def collision_model(model: str, shape: str, size: tuple[float, ...]) -> tuple[mujoco.MjModel,
                                                                            tuple, tuple]:
    """The robot model plus a mocap body carrying the object geom ``audit_object``
    (shape "box" with half extents, or "sphere" with a radius), and the checked pairs
    ((geom id, geom id) tuple, kinds tuple)."""
    spec = mujoco.MjSpec.from_string(model_xml(model))
    body = spec.worldbody.add_body(name="audit_object_body", mocap=True)
    gtype = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}[shape]
    sz = list(size) + [0.0] * (3 - len(size))
    body.add_geom(name=OBJECT_GEOM, type=gtype, size=sz, contype=0, conaffinity=0)
    m = spec.compile()
    names = [m.geom(g).name for g in range(m.ngeom)]
    robot = [g for g, n in enumerate(names) if n not in ("floor", "table_top", OBJECT_GEOM)]
    obj = names.index(OBJECT_GEOM)
    pairs, kinds = [], []

    for g in robot:
        n = names[g]
        if not n.endswith("_tip_g"):  # the tips touch the object on purpose
            pairs.append((g, obj))
            kinds.append("object")
        if "table_top" in names:
            pairs.append((g, names.index("table_top")))
            kinds.append("table")
        if "pedestal" not in n:
            pairs.append((g, names.index("floor")))
            kinds.append("floor")
    for i, g1 in enumerate(robot):
        for g2 in robot[i + 1:]:
            r1, r2 = sorted((_robot_of_geom(names[g1]), _robot_of_geom(names[g2])))
            if r1 == r2 or (r1, r2) == ("hand", "puma"):  # one chain; palm on the flange
                continue
            if r1 == "hand" and "_link1_" in names[g1] + names[g2]:  # finger base on palm
                continue
            pairs.append((g1, g2))
            kinds.append("robots")
    return m, tuple(pairs), tuple(kinds)


def _distances(m: mujoco.MjModel, joint_names: tuple[str, ...], q: np.ndarray,
               object_pos: np.ndarray, object_quat: np.ndarray,
               pairs: tuple[tuple[int, int], ...]) -> np.ndarray:
    """mj_geomDistance (S, P) of the geom id pairs at every sample of the joint path q
    (S, d) with the object (mocap 0) at object_pos (S, 3), object_quat (S, 4)."""
    d = mujoco.MjData(m)
    adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in joint_names])
    q = np.asarray(q, dtype=float)
    out = np.empty((q.shape[0], len(pairs)))
    fromto = np.zeros(6)
    for s in range(q.shape[0]):
        d.qpos[adr] = q[s]
        d.mocap_pos[0] = object_pos[s]
        d.mocap_quat[0] = object_quat[s]
        mujoco.mj_kinematics(m, d)
        for p, (g1, g2) in enumerate(pairs):
            out[s, p] = mujoco.mj_geomDistance(m, d, g1, g2, DISTMAX, fromto)
    return out


def clearance(model: str, joint_names: tuple[str, ...], q: np.ndarray,
              object_pos: np.ndarray, object_quat: np.ndarray, shape: str,
              size: tuple[float, ...]) -> Clearance:
    """Signed distances along a joint path. q (S, d) in ``joint_names`` order (model
    joints not named stay 0); object_pos (S, 3), object_quat (S, 4) [w, x, y, z]."""
    m, pairs, kinds = collision_model(model, shape, tuple(float(s) for s in size))
    out = _distances(m, joint_names, q, object_pos, object_quat, pairs)
    names = tuple((m.geom(a).name, m.geom(b).name) for a, b in pairs)
    return Clearance(out, names, kinds)


def _slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Quaternion slerp (S, 4) between q0 (S, 4) and q1 (S, 4) at t (S,)."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot).clip(-1.0, 1.0)
    th = np.arccos(dot)
    small = th < 1e-9
    s = np.where(small, 1.0, np.sin(th))
    a = np.where(small, 1.0 - t, np.sin((1.0 - t) * th) / s)
    b = np.where(small, t, np.sin(t * th) / s)
    out = a[:, None] * q0 + b[:, None] * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def object_poses(plan: dict, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object pose at phase parameters lam (S,) (0 .. n): lerp / slerp between phases."""
    pos = np.array([ph["object_pose"]["position"] for ph in plan["phases"]], float)
    quat = np.array([ph["object_pose"]["quaternion"] for ph in plan["phases"]], float)
    lam = np.clip(np.asarray(lam, float), 0.0, pos.shape[0] - 1)
    j = np.minimum(np.floor(lam).astype(int), pos.shape[0] - 2)
    t = lam - j
    p = pos[j] + t[:, None] * (pos[j + 1] - pos[j])
    return p, _slerp(quat[j], quat[j + 1], t)


def planned_tips(plan: dict, lam: np.ndarray) -> np.ndarray:
    """Fingertip centres (S, k, 3) at lam (S,): linear between phases (as the IK step)."""
    c = np.array([[a["fingertip_center"] for a in ph["agents"]] for ph in plan["phases"]],
                 float)
    lam = np.clip(np.asarray(lam, float), 0.0, c.shape[0] - 1)
    j = np.minimum(np.floor(lam).astype(int), c.shape[0] - 2)
    t = (lam - j)[:, None, None]
    return c[j] + t * (c[j + 1] - c[j])


def tip_deviation(model: str, joint_names: tuple[str, ...], q: np.ndarray,
                  tips: tuple[str, ...], want: np.ndarray) -> np.ndarray:
    """|FK tip site - want| (S, k) for q (S, d) in joint_names order; want (S, k, 3)."""
    m = load_model(model)
    d = mujoco.MjData(m)
    adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in joint_names])
    sid = [m.site(t).id for t in tips]
    out = np.empty(want.shape[:2])
    for s in range(q.shape[0]):
        d.qpos[adr] = q[s]
        mujoco.mj_kinematics(m, d)
        out[s] = np.linalg.norm(d.site_xpos[sid] - want[s], axis=-1)
    return out


def read_references(path: Path) -> tuple[list[str], np.ndarray]:
    """references.csv -> (header, values (S, C))."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.asarray(rows[1:], dtype=float)


def contact_gaps(model: str, joint_names: tuple[str, ...], q: np.ndarray,
                 object_pos: np.ndarray, object_quat: np.ndarray, shape: str,
                 size: tuple[float, ...], tips: tuple[str, ...]) -> np.ndarray:
    """Signed distance (S, k) of each tip sphere geom (``<tip site>_g``) from the object."""
    m, _, _ = collision_model(model, shape, tuple(float(s) for s in size))
    obj = m.geom(OBJECT_GEOM).id
    pairs = tuple((m.geom(f"{t}_g").id, obj) for t in tips)
    return _distances(m, joint_names, q, object_pos, object_quat, pairs)


def audit_run(run: Path, plan: dict | None = None, *, every: int = 5) -> dict:
    """Clearance, tip deviation and tip-object gaps of a ``jaxdex plan`` robot run folder
    (references.csv; plan.json unless ``plan`` is given), at every ``every``-th reference
    sample (and the last). Returns a summary dict (metres). The contact gap counts the
    samples between two phases in which the agent is in contact."""
    run = Path(run)
    if plan is None:
        plan = json.loads((run / "plan.json").read_text())
    head, val = read_references(run / "references.csv")
    idx = np.unique(np.r_[np.arange(0, val.shape[0], every), val.shape[0] - 1])
    val = val[idx]
    lam = val[:, head.index("lambda")]
    chains = [a["robot"] for a in plan["agents"]]
    model = chains[0].split("/")[0]
    joints = tuple(h for h in head[2:] if "_q" in h and not h.endswith(("_fx", "_fy", "_fz")))
    q = val[:, [head.index(j) for j in joints]]
    pos, quat = object_poses(plan, lam)
    obj = plan["object"]
    size = obj["half_extents"] if obj["shape"] == "box" else [obj["radius"]]
    cl = clearance(model, joints, q, pos, quat, obj["shape"], size)
    tips = tuple(chain_spec(c).tip for c in chains)
    dev = tip_deviation(model, joints, q, tips, planned_tips(plan, lam))
    gaps = contact_gaps(model, joints, q, pos, quat, obj["shape"], size, tips)
    held = np.array([[a["in_contact"] for a in ph["agents"]] for ph in plan["phases"]], bool)
    j = np.minimum(np.floor(np.clip(lam, 0, held.shape[0] - 1)).astype(int), held.shape[0] - 2)
    both = held[j] & held[j + 1]  # (S, k) in contact through the interval
    g = np.abs(gaps[both]) if both.any() else np.zeros(1)
    worst = np.unravel_index(int(np.argmin(cl.distance)), cl.distance.shape)
    kinds = np.asarray(cl.kinds)
    by_kind = {k: float(cl.distance[:, kinds == k].min()) for k in sorted(set(cl.kinds))}
    hit = cl.distance < 0.0
    return {
        "samples": int(len(idx)), "pairs": len(cl.pairs),
        "min_clearance_m": float(cl.distance.min()),
        "worst_pair": list(cl.pairs[worst[1]]), "worst_lambda": float(lam[worst[0]]),
        "min_clearance_by_kind_m": by_kind,
        "colliding_samples": int(hit.any(axis=1).sum()),
        "colliding_pairs": sorted({"/".join(cl.pairs[p]) for p in np.flatnonzero(hit.any(0))}),
        "collision_free": bool(not hit.any()),
        "max_tip_deviation_m": float(dev.max()),
        "max_contact_gap_m": float(g.max()),
    }

"""Robot outputs of a plan (issue 7): joint paths by IK, MSRS-timed references, joint states.

``robot_joints(scene, plan)`` runs batched IK (pytorch-kinematics, joint limits, retries,
warm-started) for every phase of a plan.json dict and for ``per_segment - 1`` points
between consecutive phases (fingertip centres interpolated linearly; arms also hold
their tool axis along the contact normal), and reports the
worst residual, the largest joint step between neighbouring samples (a branch flip shows
as a large step) and whether every joint stays inside its range. ``references(...)``
times the joint path of all robots with one MSRS lambda (improved mode, cubic spline
through the dense IK samples) and samples joint position references and contact force
references (linear in the phase parameter) every ``dt`` (3 ms, the thesis's controller
period). ``write_outputs(scene, plan, out)`` does both, adds per-phase ``joints``
{robot: [q...]} to the plan dict, writes ``references.csv`` and ``robots.json``, and
records ``jaxdex.robots.audit.audit_run`` (MuJoCo link clearance along the references,
tip deviation from the plan) under ``robots.json["audit"]``.

Needs the ``robots`` extra (torch); ``jaxdex.robots.require_torch`` raises a one-line
UserError naming it.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from jaxdex.errors import UserError
from jaxdex.robots.reach import robot_of_chain
from jaxdex.robots.robot import PUMA_NOMINAL as PUMA_NOMINAL_ARM

DT = 0.003  # s, controller period of the thesis
PER_SEGMENT = 4  # IK samples per phase interval (phase points included)
MAX_STEP = 0.1  # rad, largest joint change between neighbouring samples (no branch flip)
TOL = 1e-3  # m, IK residual bound of the acceptance criteria
# Assumed joint limits for the references (rad/s, rad/s^2, rad/s^3): PUMA arm joints,
# then hand finger joints. Moderate values well inside the PUMA 560 capabilities.
ARM_LIMITS = (0.8, 2.0, 10.0)
FINGER_LIMITS = (1.5, 4.0, 20.0)


class RobotJoints(NamedTuple):
    """IK result of a plan. robots: names in order; joint_names: per robot;
    q: per robot (T, n) dense joints; phase_index (n+1,) rows of q at the phases;
    residual (T, k) agent-point error (m); step (T, R) max |dq| to the previous sample;
    inside (T, R) joints within limits; success (T, R); report: summary numbers."""

    robots: tuple[str, ...]
    joint_names: dict[str, tuple[str, ...]]
    q: dict[str, np.ndarray]
    phase_index: np.ndarray
    residual: np.ndarray
    step: np.ndarray
    inside: np.ndarray
    success: np.ndarray
    report: dict


def _tips(plan: Mapping) -> np.ndarray:
    """Fingertip centres (n+1, k, 3) of a plan.json dict."""
    rows = []
    for j, ph in enumerate(plan["phases"]):
        row = []
        for ag in ph["agents"]:
            c = ag.get("fingertip_center")
            if c is None or any(v is None for v in c):
                raise UserError(f"plan phase {j}: agent {ag['name']} has no fingertip centre: "
                                "expected finite fingertip centres for robot IK")
            row.append(c)
        rows.append(row)
    return np.asarray(rows, dtype=float)


def _normals(plan: Mapping) -> np.ndarray:
    """Contact normals (n+1, k, 3) into the object (a released agent keeps its last)."""
    rows, last = [], None
    for ph in plan["phases"]:
        row = [a.get("normal") for a in ph["agents"]]
        if last is not None:
            row = [r if r is not None and None not in r else lr for r, lr in zip(row, last,
                                                                                 strict=True)]
        rows.append(row)
        last = row
    a = np.asarray([[r if r is not None else [0.0, 0.0, -1.0] for r in row] for row in rows],
                   dtype=float)
    return a


def _clip(q: np.ndarray, lim: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Clip joints (T, n) onto the MuJoCo ranges (n, 2) when they are off by <= tol rad
    (the URDF limits of pytorch-kinematics are float32-rounded); larger excursions stay
    (and are reported)."""
    c = np.clip(q, lim[:, 0], lim[:, 1])
    return np.where(np.abs(c - q) <= tol, c, q)


def robot_chains_of(scene: Any) -> list[str]:
    """Agent chains of a robot scene in agent order (UserError when an agent has none)."""
    chains = [a.robot for a in scene.agents]
    if any(c is None for c in chains):
        raise UserError(f"{scene.name}: every agent needs a robot for robot outputs "
                        "(some agents name none)")
    return chains


def elbow_up_start(chain: str, target: np.ndarray, *, candidates: int = 24,
                   seed: int = 0) -> np.ndarray:
    """Arm joints (6,) reaching ``target`` (3,) with the elbow highest (then the least
    wrist roll |q4| + |q6|): IK from ``candidates`` random restarts, MuJoCo FK scoring.
    Keeps the links of arms that reach over a table above it."""
    from jaxdex.robots.ik import IKSolver
    from jaxdex.robots.robot import chain_spec, load_model, mujoco_site_poses

    solver = IKSolver(chain, retries=4, seed=seed)
    res = solver.solve(np.tile(np.asarray(target, float), (candidates, 1)))
    spec = chain_spec(chain)
    prefix = spec.joints[0][: -len("q1")]
    _, elbow = mujoco_site_poses(load_model(spec.model), res.q, (spec.tip,), spec.joints,
                                 bodies=(f"{prefix}link3",))
    score = np.where(res.success, elbow[:, 0, 2] - 1e-3 * (np.abs(res.q[:, 3])
                                                            + np.abs(res.q[:, 5])), -np.inf)
    return res.q[int(np.argmax(score))]


def tool_normal_start(chain: str, target: np.ndarray, normal: np.ndarray, *,
                      rolls: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
    """Arm joints (6,) with the tip at ``target`` (3,) and the tool axis along ``normal``
    (3,): pose IK for ``rolls`` roll angles about the normal (batched, random restarts),
    the converged one with the elbow highest. Returns (q, tool x axis (3,)) or None."""
    import mujoco

    from jaxdex.robots.ik import IKSolver
    from jaxdex.robots.robot import chain_spec, load_model, mujoco_site_poses

    z = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(z, a)
    ang = 2 * np.pi * np.arange(rolls) / rolls
    xs = np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b
    quats = np.zeros((rolls, 4))
    for i, x in enumerate(xs):
        mujoco.mju_mat2Quat(quats[i], np.stack([x, np.cross(z, x), z], axis=1).ravel())
    solver = IKSolver(chain, retries=8, seed=seed)
    res = solver.solve(np.tile(np.asarray(target, float), (rolls, 1)), quats,
                       q0=np.asarray(PUMA_NOMINAL_ARM))
    if not res.success.any():
        return None
    spec = chain_spec(chain)
    prefix = spec.joints[0][: -len("q1")]
    _, elbow = mujoco_site_poses(load_model(spec.model), res.q, (spec.tip,), spec.joints,
                                 bodies=(f"{prefix}link3",))
    score = np.where(res.success, elbow[:, 0, 2], -np.inf)
    best = int(np.argmax(score))
    return res.q[best], xs[best]


def robot_joints(
    scene: Any,
    plan: Mapping,
    *,
    per_segment: int = PER_SEGMENT,
    max_step: float = MAX_STEP,
    tol: float = TOL,
    retries: int = 8,
    seed: int = 0,
    orient: str = "normal",
) -> RobotJoints:
    """IK of a plan.json dict for the robots of ``scene`` (see the module docstring).

    orient (arms): "normal" = pose IK with the tool (ball stick) axis along the contact
    normal, so the forearm and flange stay off the object (falls back to "position",
    position-only IK, when that path fails anywhere); "position" = position-only."""
    from jaxdex.robots import require_torch

    require_torch()
    from jaxdex.robots import joint_paths as jp
    from jaxdex.robots.robot import chain_spec, load_model, mujoco_site_poses

    chains = robot_chains_of(scene)
    model = chains[0].split("/")[0]
    tips = _tips(plan)  # (n+1, k, 3)
    dense = jp.densify(tips, per_segment)  # (T, k, 3)
    T = dense.shape[0]
    phase_index = np.arange(tips.shape[0]) * per_segment
    if model == "puma_hand":
        order = [int(c.split("/f")[1]) for c in chains]  # finger of each agent
        finger_tips = np.zeros((T, 3, 3))
        finger_tips[:, order] = dense
        missing = sorted(set(range(3)) - set(order))
        if missing:
            raise UserError(f"{scene.name}: puma_hand scenes need agents for all three "
                            f"fingers (missing f{missing[0]})")
        setup = scene.robot
        pos = np.tile(np.asarray(setup.palm_position, float), (T, 1))
        quat = np.tile(np.asarray(setup.palm_quaternion, float), (T, 1))
        path = jp.puma_hand_joint_path(pos, quat, finger_tips, max_step=max_step, tol=tol,
                                       retries=retries, seed=seed)
        robots = ("puma_hand",)
        names = {"puma_hand": chain_spec("puma_hand/flange").joints + tuple(
            j for k in range(3) for j in chain_spec(f"hand/f{k}").joints)}
        full_model = load_model("puma_hand")
        limits = {"puma_hand": full_model.jnt_range[[full_model.joint(n).id
                                                     for n in names["puma_hand"]]]}
        q = {"puma_hand": _clip(path.q[:, 0], limits["puma_hand"])}
        sites = tuple(chain_spec(c).tip for c in chains)
        P, _ = mujoco_site_poses(full_model, q["puma_hand"], sites, names["puma_hand"])
        residual = np.linalg.norm(P[..., :3, 3] - dense, axis=-1)
    else:
        q_start = np.stack([elbow_up_start(c, dense[0, i], seed=seed + i)
                            for i, c in enumerate(chains)])
        path = None
        if orient == "normal":  # tool axis along the contact normal: links off the object
            nrm = jp.densify(_normals(plan), per_segment)  # (T, k, 3) into the object
            quats = np.zeros(nrm.shape[:2] + (4,))
            q_pose = q_start.copy()
            for i, c in enumerate(chains):
                st = tool_normal_start(c, dense[0, i], nrm[0, i], seed=seed + i)
                if st is None:
                    break
                q_pose[i] = st[0]
                quats[:, i] = jp.tool_quats(nrm[:, i], st[1])
            else:
                path = jp.arms_joint_path(tuple(chains), dense, q_pose, quats=quats,
                                          max_step=max_step, retries=retries, seed=seed)
            if path is None or not path.success.all():  # keep the position-only path
                path = None
                orient = "position (tool-normal pose IK failed)"
        if path is None:
            path = jp.arms_joint_path(tuple(chains), dense, q_start, max_step=max_step,
                                      retries=retries, seed=seed)
        robots = tuple(robot_of_chain(c) for c in chains)
        q = {r: path.q[:, i] for i, r in enumerate(robots)}
        names = {r: chain_spec(c).joints for r, c in zip(robots, chains, strict=True)}
        residual = np.zeros((T, len(chains)))
        limits = {}
        for i, (r, c) in enumerate(zip(robots, chains, strict=True)):  # MuJoCo FK check
            spec = chain_spec(c)
            m = load_model(spec.model)
            limits[r] = m.jnt_range[[m.joint(n).id for n in spec.joints]]
            q[r] = _clip(q[r], limits[r])
            P, _ = mujoco_site_poses(m, q[r], (spec.tip,), spec.joints)
            residual[:, i] = np.linalg.norm(P[:, 0, :3, 3] - dense[:, i], axis=-1)
    step = np.zeros((T, len(robots)))
    inside = np.zeros((T, len(robots)), bool)
    for i, r in enumerate(robots):
        step[1:, i] = np.abs(np.diff(q[r], axis=0)).max(axis=1)
        lim = limits[r]
        inside[:, i] = np.all((q[r] >= lim[:, 0] - 1e-9) & (q[r] <= lim[:, 1] + 1e-9), axis=1)
    res_r = np.zeros((T, len(robots)))
    for i, c in enumerate(chains):
        r = robots.index(robot_of_chain(c))
        res_r[:, r] = np.maximum(res_r[:, r], residual[:, i])
    success = (res_r <= tol) & inside & (step <= max_step)
    report = {
        "samples": int(T), "per_segment": int(per_segment), "phases": int(tips.shape[0]),
        "max_residual_m": float(residual.max()), "mean_residual_m": float(residual.mean()),
        "max_step_rad": float(step.max()), "limits_ok": bool(inside.all()),
        "tol_m": float(tol), "max_step_bound_rad": float(max_step),
        "success_fraction": float(success.mean()), "ok": bool(success.all()),
        "orient": orient if model != "puma_hand" else "palm pose + fingertip positions",
    }
    return RobotJoints(robots, names, q, phase_index, residual, step, inside, success, report)


def phase_joints(rj: RobotJoints) -> list[dict[str, list[float]]]:
    """Per phase {robot: [q...]} for plan.json."""
    return [{r: [float(x) for x in rj.q[r][i]] for r in rj.robots} for i in rj.phase_index]


def joint_limits_for(rj: RobotJoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated vmax, amax, jmax (d,) of all robots' joints (ARM_/FINGER_LIMITS)."""
    lims = []
    for r in rj.robots:
        for name in rj.joint_names[r]:
            lims.append(FINGER_LIMITS if name.startswith("hand_") else ARM_LIMITS)
    a = np.asarray(lims, dtype=float)
    return a[:, 0], a[:, 1], a[:, 2]


class References(NamedTuple):
    """Sampled references: t (S,); lam (S,) phase parameter (0 .. n); q (S, d) all robots'
    joints in ``columns`` order; qd (S, d); forces (S, k, 3) per agent; duration (s);
    summary (MSRS summary dict)."""

    t: np.ndarray
    lam: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    forces: np.ndarray
    columns: tuple[str, ...]
    agents: tuple[str, ...]
    duration: float
    summary: dict


def references(rj: RobotJoints, plan: Mapping, *, dt: float = DT,
               mode: str = "improved") -> References:
    """MSRS-timed joint and force references of all robots on one lambda.

    The path is the not-a-knot cubic spline through the dense IK samples with knots
    i / per_segment (so lambda counts phases); rest to rest.
    """
    from jaxdex import msrs

    pts = np.concatenate([rj.q[r] for r in rj.robots], axis=1)
    per = int(rj.report["per_segment"])
    knots = np.arange(pts.shape[0], dtype=float) / per
    vmax, amax, jmax = joint_limits_for(rj)
    traj = msrs.plan({"kind": "spline", "points": pts, "knots": knots}, vmax, amax, jmax,
                     mode=mode)
    t = np.arange(0.0, traj.duration, dt)
    t = np.append(t, traj.duration) if traj.duration - t[-1] > 1e-9 else t  # ends at rest
    q, qd, _, _ = traj.sample(t)
    lam = traj.lam(t)[0]
    f = np.asarray([[ag["force"] if ag.get("force") is not None else [np.nan] * 3
                     for ag in ph["agents"]] for ph in plan["phases"]], dtype=float)
    f = np.nan_to_num(f)  # released agents (no force) -> 0
    phases = np.arange(f.shape[0], dtype=float)
    forces = np.stack([np.stack([np.interp(lam, phases, f[:, i, c]) for c in range(3)], -1)
                       for i in range(f.shape[1])], axis=1)
    columns = tuple(n for r in rj.robots for n in rj.joint_names[r])
    agents = tuple(ag["name"] for ag in plan["phases"][0]["agents"])
    summary = traj.summary()
    return References(t, lam, q, qd, forces, columns, agents, float(traj.duration), summary)


def references_csv(ref: References) -> str:
    """CSV text: t, lambda, one column per joint, then <agent>_fx, _fy, _fz."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", "lambda", *ref.columns,
                *(f"{a}_f{c}" for a in ref.agents for c in "xyz")])
    for s in range(ref.t.shape[0]):
        w.writerow([f"{ref.t[s]:.6f}", f"{ref.lam[s]:.9g}",
                    *(f"{x:.9g}" for x in ref.q[s]),
                    *(f"{x:.6g}" for x in ref.forces[s].reshape(-1))])
    return buf.getvalue()


def joint_state_messages(ref: References, *, every: int = 10) -> list[tuple[float, dict]]:
    """foxglove.JointStates payloads (without timestamp) every ``every`` samples:
    [(t, {"joints": [{"name", "position", "velocity"}]})]."""
    out = []
    idx = list(range(0, ref.t.shape[0], every))
    if idx[-1] != ref.t.shape[0] - 1:
        idx.append(ref.t.shape[0] - 1)
    for s in idx:
        out.append((float(ref.t[s]), {"joints": [
            {"name": n, "position": float(ref.q[s, i]), "velocity": float(ref.qd[s, i])}
            for i, n in enumerate(ref.columns)]}))
    return out


ROBOT_COLOR = {"r": 0.55, "g": 0.57, "b": 0.62, "a": 1.0}
ROBOT_OBJECT_COLOR = {"r": 0.35, "g": 0.55, "b": 0.85, "a": 0.6}


def robot_scene_messages(ref: References, plan: Mapping, model: str, *,
                         every: int = 20) -> list[tuple[float, dict]]:
    """foxglove.SceneUpdate entity "robot_motion" every ``every`` reference samples:
    the robot link geoms (MuJoCo FK of the references; capsules as a cylinder and two
    spheres), the table and the object at the same lambda, so robots and object move
    together on the references' time line (every 20 samples = 60 ms at 3 ms; numbers
    rounded to 1e-6). [(t s, entity dict without timestamp)]."""
    import mujoco

    from jaxdex.robots.audit import object_poses
    from jaxdex.robots.robot import load_model

    m = load_model(model)
    d = mujoco.MjData(m)
    adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in ref.columns])
    idx = list(range(0, ref.t.shape[0], every))
    if idx[-1] != ref.t.shape[0] - 1:
        idx.append(ref.t.shape[0] - 1)
    pos, quat = object_poses(plan, ref.lam[idx])
    obj = plan["object"]
    out = []
    qbuf = np.zeros(4)

    def v3(a: float, b: float, c: float) -> dict:
        return {"x": round(float(a), 6), "y": round(float(b), 6), "z": round(float(c), 6)}

    for n, s in enumerate(idx):
        d.qpos[adr] = ref.q[s]
        mujoco.mj_kinematics(m, d)
        prims: dict[str, list] = {"spheres": [], "cylinders": [], "cubes": []}
        for g in range(m.ngeom):
            kind = int(m.geom_type[g])
            if kind == mujoco.mjtGeom.mjGEOM_PLANE:
                continue
            mujoco.mju_mat2Quat(qbuf, d.geom_xmat[g])
            w, x, y, z = (round(float(v), 6) for v in qbuf)
            p = d.geom_xpos[g]
            pose = {"position": v3(*p), "orientation": {"x": x, "y": y, "z": z, "w": w}}
            sz = m.geom_size[g]

            if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
                prims["spheres"].append({"pose": pose, "size": v3(*[2 * sz[0]] * 3),
                                         "color": ROBOT_COLOR})
            elif kind in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
                prims["cylinders"].append({"pose": pose, "size": v3(2 * sz[0], 2 * sz[0],
                                                                    2 * sz[1]),
                                           "bottom_scale": 1.0, "top_scale": 1.0,
                                           "color": ROBOT_COLOR})
                if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
                    ax = d.geom_xmat[g].reshape(3, 3)[:, 2] * sz[1]
                    for sgn in (-1.0, 1.0):
                        c = p + sgn * ax
                        prims["spheres"].append({
                            "pose": {**pose, "position": v3(*c)},
                            "size": v3(*[2 * sz[0]] * 3), "color": ROBOT_COLOR})
            elif kind == mujoco.mjtGeom.mjGEOM_BOX:
                prims["cubes"].append({"pose": pose, "size": v3(*(2 * sz)),
                                       "color": ROBOT_COLOR})
        opose = {"position": v3(*pos[n]),
                 "orientation": {"x": round(float(quat[n, 1]), 6),
                                 "y": round(float(quat[n, 2]), 6),
                                 "z": round(float(quat[n, 3]), 6),
                                 "w": round(float(quat[n, 0]), 6)}}
        if obj["shape"] == "box":
            prims["cubes"].append({"pose": opose, "size": v3(*[2 * h for h in
                                                               obj["half_extents"]]),
                                   "color": ROBOT_OBJECT_COLOR})
        elif obj["shape"] == "sphere":
            prims["spheres"].append({"pose": opose, "size": v3(*[2 * obj["radius"]] * 3),
                                     "color": ROBOT_OBJECT_COLOR})
        ent = {"frame_id": "world", "id": "robot_motion", "lifetime": {"sec": 0, "nsec": 0},
               "frame_locked": False, "metadata": []}
        for key in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                    "models"):
            ent[key] = prims.get(key, [])
        out.append((float(ref.t[s]), ent))
    return out


def log_robot_scene(log: Any, messages: list[tuple[float, dict]], t0_ns: int) -> None:
    """Write ``robot_scene_messages`` on the log's ``/scene`` topic from t0_ns."""
    from jaxdex.mcaplog import stamp

    for t, ent in messages:
        tns = t0_ns + int(round(t * 1e9))
        ts = stamp(tns)
        log.write("/scene", {"deletions": [], "entities": [{"timestamp": ts, **ent}]}, tns)


def write_outputs(scene: Any, plan: dict, out: Any, *, log: Any = None,
                  dt: float = DT, seed: int = 0) -> dict:
    """IK + references for a robot scene: sets ``plan["phases"][j]["joints"]``, writes
    ``out/references.csv`` and ``out/robots.json``, logs joint states on ``log`` (a
    McapLog with ``log_joint_states``) and the robots with the object on its ``/scene``
    (entity "robot_motion", same time line) when given. Returns the robots.json dict."""
    import time
    from pathlib import Path

    from jaxdex.planjson import atomic_write_text, write_json
    from jaxdex.robots.audit import audit_run

    out = Path(out)
    t0 = time.perf_counter()
    rj = robot_joints(scene, plan, seed=seed)
    t_ik = time.perf_counter() - t0
    for ph, joints in zip(plan["phases"], phase_joints(rj), strict=True):
        ph["joints"] = joints
    t0 = time.perf_counter()
    ref = references(rj, plan, dt=dt)
    t_ref = time.perf_counter() - t0
    atomic_write_text(out / "references.csv", references_csv(ref))
    t0 = time.perf_counter()
    try:
        aud = audit_run(out, plan)
    except Exception as exc:  # an independent check must not lose the plan
        aud = {"error": f"{type(exc).__name__}: {exc}"}
    aud["audit_s"] = time.perf_counter() - t0
    if log is not None and hasattr(log, "log_joint_states"):
        t0_ns = time.time_ns()
        log.log_joint_states(joint_state_messages(ref), t0_ns=t0_ns)
        if hasattr(log, "write"):  # the robots and the object in Foxglove's 3D panel
            model = robot_chains_of(scene)[0].split("/")[0]
            log_robot_scene(log, robot_scene_messages(ref, plan, model), t0_ns)
    info = {"robots": list(rj.robots), "joints": {r: list(rj.joint_names[r]) for r in rj.robots},
            "ik": rj.report, "ik_s": t_ik, "references_s": t_ref, "dt": dt,
            "duration_s": ref.duration, "msrs": ref.summary,
            "limits": {"arm": ARM_LIMITS, "finger": FINGER_LIMITS},
            "references": str(out / "references.csv"), "audit": aud}
    write_json(out / "robots.json", info)
    return info


def plan_hook(scene: Any, plan: dict, out: Any, log: Any = None,
              outputs: dict | None = None, *, seed: int = 0) -> dict | None:
    """``jaxdex plan``'s robot step: ``write_outputs`` for robot scenes (None otherwise).

    A failure (IK, MSRS) does not lose the plan: it is returned as {"error": ...} and
    warned about on stderr. ``outputs`` (name -> path) gains the files written.
    """
    import sys

    if not any(getattr(a, "robot", None) for a in scene.agents):
        return None
    try:
        info = write_outputs(scene, plan, out, log=log, seed=seed)
    except UserError:
        raise
    except Exception as exc:  # keep the plan; report the failure
        msg = f"{type(exc).__name__}: {exc}"
        sys.stderr.write(f"jaxdex plan: warning: robot outputs failed: {msg}\n")
        return {"error": msg}
    if outputs is not None:
        for name in ("references.csv", "robots.json"):
            outputs[name] = str(out / name) if hasattr(out, "__truediv__") else name
    ik = info["ik"]
    sys.stderr.write(
        f"jaxdex plan: robots {', '.join(info['robots'])}: IK max residual "
        f"{ik['max_residual_m'] * 1e3:.3g} mm, max joint step {ik['max_step_rad']:.3g} rad, "
        f"limits {'ok' if ik['limits_ok'] else 'VIOLATED'}; references "
        f"{info['duration_s']:.3g} s at {info['dt'] * 1e3:g} ms\n")
    aud = info.get("audit") or {}
    if "min_clearance_m" in aud:
        worst = " / ".join(aud["worst_pair"])
        sys.stderr.write(
            f"jaxdex plan: robots: link clearance min {aud['min_clearance_m'] * 1e3:.3g} mm "
            f"({worst}), {aud['colliding_samples']} of {aud['samples']} samples colliding; "
            f"tips within {aud['max_tip_deviation_m'] * 1e3:.3g} mm of the plan and "
            f"{aud['max_contact_gap_m'] * 1e3:.3g} mm of the object along the references\n")
    return info

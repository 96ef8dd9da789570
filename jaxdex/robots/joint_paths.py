"""Joint paths for planned agent motions (needs the ``robots`` extra).

- ``densify``: linear interpolation between phase points (the dense IK samples).
- ``arms_joint_path``: three (or any number of) independent arms, each following its
  end-effector ball centre, warm-started point to point.
- ``puma_hand_joint_path``: the PUMA carrying the hand. The arm follows a palm pose
  (position + orientation, pose IK of ``puma_hand/flange``); each finger then follows its
  fingertip centre expressed in the *reached* palm frame (3-DOF position IK of
  ``hand/f<k>``), so arm residuals do not leak into the fingertip error. Fingertip
  residuals are reported from MuJoCo FK of the full ``puma_hand`` model.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxdex.robots.ik import IKSolver
from jaxdex.robots.robot import (
    FINGER_NOMINAL,
    PUMA_NOMINAL,
    chain_spec,
    load_model,
    mujoco_site_poses,
)


class JointPath(NamedTuple):
    """q (T, R, n) joints per robot; residual (T, R) agent-point error (m, worst agent of
    the robot); step (T, R) max |dq| from the previous point (rad); success (T, R)."""

    q: np.ndarray
    residual: np.ndarray
    step: np.ndarray
    success: np.ndarray


def densify(points: np.ndarray, per_segment: int) -> np.ndarray:
    """Linear interpolation: points (P, ...) -> ((P - 1) * per_segment + 1, ...)."""
    points = np.asarray(points, dtype=float)
    s = np.linspace(0.0, 1.0, per_segment + 1)[:-1]
    seg = points[:-1, None] + s.reshape((1, -1) + (1,) * (points.ndim - 1)) * (
        points[1:] - points[:-1]
    )[:, None]
    return np.concatenate([seg.reshape((-1,) + points.shape[1:]), points[-1:]], axis=0)


def tool_quats(normals: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Tool orientations (T, 4) [w, x, y, z] whose z axis is the contact normal (T, 3)
    (into the object) and whose x axis follows x0 (3,) continuously (projected)."""
    import mujoco

    nz = np.asarray(normals, dtype=float)
    nz = nz / np.linalg.norm(nz, axis=-1, keepdims=True)
    x = np.asarray(x0, dtype=float)
    out = np.zeros((nz.shape[0], 4))
    for t in range(nz.shape[0]):
        z = nz[t]
        x = x - (x @ z) * z
        if np.linalg.norm(x) < 1e-9:  # x0 along the normal: any perpendicular
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        x = x / np.linalg.norm(x)
        mujoco.mju_mat2Quat(out[t], np.stack([x, np.cross(z, x), z], axis=1).ravel())
    return out


def _start(solver: IKSolver, target: np.ndarray, nominal: np.ndarray, quat=None) -> np.ndarray:
    """IK of the first point, the converged restart nearest a nominal configuration."""
    res = solver.solve(target[None], None if quat is None else quat[None], q0=nominal)
    return res.q[0]


def arms_joint_path(
    chains: tuple[str, ...],
    targets: np.ndarray,
    q_start: np.ndarray | None = None,
    *,
    quats: np.ndarray | None = None,
    max_step: float = 0.1,
    retries: int = 8,
    seed: int = 0,
) -> JointPath:
    """Joint paths of independent arms following agent points targets (T, R, 3).

    chains: one chain name per robot (e.g. ``AGENT_CHAINS["three_arms"]``). q_start
    (R, n): joints at the first point (default: IK of the first point nearest the nominal
    elbow-up pose). quats (T, R, 4): tip orientations too (pose IK; q_start is then
    only the seed of the first point's pose IK).
    """
    targets = np.asarray(targets, dtype=float)
    out = []
    for r, name in enumerate(chains):
        solver = IKSolver(name, retries=retries, seed=seed + r)
        q0 = (
            _start(solver, targets[0, r], np.asarray(PUMA_NOMINAL))
            if q_start is None
            else np.asarray(q_start[r], dtype=float)
        )
        qr = None if quats is None else np.asarray(quats[:, r], dtype=float)
        if qr is not None:
            q0 = _start(solver, targets[0, r], q0, qr[0])
        res = solver.solve_path(targets[:, r], q0, quats=qr, max_step=max_step)
        step = np.abs(np.diff(np.vstack([q0[None], res.q]), axis=0)).max(axis=1)
        out.append((res.q, res.residual, step, res.success))
    q, res, step, ok = (np.stack([o[i] for o in out], axis=1) for i in range(4))
    return JointPath(q, res, step, ok)


def puma_hand_joint_path(
    palm_pos: np.ndarray,
    palm_quat: np.ndarray,
    tips: np.ndarray,
    q_start: np.ndarray | None = None,
    *,
    max_step: float = 0.1,
    tol: float = 1e-3,
    retries: int = 8,
    seed: int = 0,
) -> JointPath:
    """Joints (T, 1, 15) of the PUMA with the hand: palm poses (T, 3), (T, 4) [w, x, y, z]
    and fingertip centres tips (T, 3, 3) in the world. q_start (15,) optional.

    success needs every fingertip within ``tol`` (MuJoCo FK), joints within limits and
    steps <= max_step.
    """
    palm_pos = np.asarray(palm_pos, dtype=float)
    palm_quat = np.asarray(palm_quat, dtype=float)
    tips = np.asarray(tips, dtype=float)
    T = palm_pos.shape[0]
    arm = IKSolver("puma_hand/flange", retries=retries, seed=seed)
    if q_start is None:
        qa0 = _start(arm, palm_pos[0], np.asarray(PUMA_NOMINAL), palm_quat[0])
    else:
        qa0 = np.asarray(q_start, dtype=float)[:6]
    arm_res = arm.solve_path(palm_pos, qa0, quats=palm_quat, max_step=max_step)
    model = load_model("puma_hand")
    arm_joints = chain_spec("puma_hand/flange").joints
    F, _ = mujoco_site_poses(model, arm_res.q, ("puma_flange",), arm_joints)
    R, p = F[:, 0, :3, :3], F[:, 0, :3, 3]
    local = np.einsum("tji,tkj->tki", R, tips - p[:, None, :])  # R^T (tip - p)
    q = np.zeros((T, 15))
    q[:, :6] = arm_res.q
    ok = np.ones(T, dtype=bool)  # the palm pose is a means: only fingertips are checked
    for k in range(3):
        finger = IKSolver(f"hand/f{k}", retries=retries, seed=seed + 1 + k)
        if q_start is None:
            qf0 = _start(finger, local[0, k], np.asarray(FINGER_NOMINAL))
        else:
            qf0 = np.asarray(q_start, dtype=float)[6 + 3 * k : 9 + 3 * k]
        fr = finger.solve_path(local[:, k], qf0, max_step=max_step)
        q[:, 6 + 3 * k : 9 + 3 * k] = fr.q
    Tt, _ = mujoco_site_poses(model, q, tuple(f"hand_f{k}_tip" for k in range(3)))
    residual = np.linalg.norm(Tt[..., :3, 3] - tips, axis=-1).max(axis=1)
    first = q[0] if q_start is None else np.asarray(q_start, dtype=float)
    step = np.abs(np.diff(np.vstack([first[None], q]), axis=0)).max(axis=1)
    limits = model.jnt_range[:15]
    inside = np.all((q >= limits[:, 0] - 1e-9) & (q <= limits[:, 1] + 1e-9), axis=1)
    ok &= (residual <= tol) & (step <= max_step) & inside
    return JointPath(q[:, None], residual[:, None], step[:, None], ok[:, None])

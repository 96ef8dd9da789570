"""Denavit-Hartenberg tables of the jaxdex robots and a plain numpy DH product.

The tables are the single source of the robot models: ``build_models.py`` writes the
MJCF files from them, and ``dh_fk`` is the independent reference the MuJoCo and
pytorch-kinematics forward kinematics are tested against.

Standard (distal) DH convention, one row per joint ``i`` (1-based in the literature):
``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, ``theta_i = q_i + offset_i``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

DEG = math.pi / 180.0


class DHTable(NamedTuple):
    """A serial chain of revolute joints in standard DH form. All arrays (n,)."""

    d: tuple[float, ...]
    a: tuple[float, ...]
    alpha: tuple[float, ...]
    offset: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]

    @property
    def n(self) -> int:
        return len(self.d)

    @property
    def limits(self) -> np.ndarray:
        """Joint limits, (n, 2) [lower, upper] in radians."""
        return np.stack([np.asarray(self.lower), np.asarray(self.upper)], axis=1)


# PUMA 560, standard DH (Corke & Armstrong-Helouvry, "A search for consensus among model
# parameters reported for the PUMA 560 robot", ICRA 1994, as used in P. Corke's Robotics
# Toolbox, models/DH/Puma560.py), with d1 = 0: frame 0 sits on the shoulder axis and the
# pedestal height is a separate base offset (PUMA_SHOULDER_HEIGHT).
# Joint ranges: the qlim values of the same Toolbox model (Puma560.py in
# petercorke/robotics-toolbox-python, which cites Wang & Chen, "A combined optimization
# method for solving the inverse kinematics problem", IEEE Trans. RA 7(4), 1991):
# q1 [-160, 160], q2 [-45, 225], q3 [-225, 45], q4 [-110, 170], q5 [-100, 100],
# q6 [-266, 266] degrees.
PUMA560 = DHTable(
    d=(0.0, 0.0, 0.15005, 0.4318, 0.0, 0.0),
    a=(0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0),
    alpha=(math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0),
    offset=(0.0,) * 6,
    lower=tuple(v * DEG for v in (-160.0, -45.0, -225.0, -110.0, -100.0, -266.0)),
    upper=tuple(v * DEG for v in (160.0, 225.0, 45.0, 170.0, 100.0, 266.0)),
)

# Mounting surface to shoulder axis (Corke's Toolbox: base = 0.672 m).
PUMA_SHOULDER_HEIGHT = 0.672
# Wrist centre (DH frame 6 origin) to the tool flange along z6. Not part of the DH table;
# an assumed value close to the commonly quoted 56 mm.
PUMA_FLANGE_OFFSET = 0.05625
# Spherical end effector of the bare arm (three-arm scene): a short stick on the flange
# ending in a ball whose centre is the agent point.
PUMA_TOOL_LENGTH = 0.06
PUMA_TOOL_RADIUS = 0.015

# TUB-PC-like finger (three per hand, 3 revolute joints each). The real TUB-PC
# dimensions are not published in the thesis summary: these are assumed values of a
# similar size. Joint 1 turns the finger about the palm normal, joints 2 and 3 flex it.
FINGER = DHTable(
    d=(0.02, 0.0, 0.0),
    a=(0.0, 0.06, 0.05),
    alpha=(math.pi / 2, 0.0, 0.0),
    offset=(0.0, 0.0, 0.0),
    lower=tuple(v * DEG for v in (-60.0, -10.0, -30.0)),
    upper=tuple(v * DEG for v in (60.0, 170.0, 130.0)),
)
FINGERTIP_RADIUS = 0.012
PALM_RADIUS = 0.06
# The palm is a disc from z = 0 (on the flange) to z = PALM_THICKNESS in the palm frame.
PALM_THICKNESS = 0.02
# Finger bases on a circle of this radius on the palm's outer face, x radially outward.
FINGER_BASE_RADIUS = 0.045
FINGER_ANGLES = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)


def dh_matrix(theta: np.ndarray, d: float, a: float, alpha: float) -> np.ndarray:
    """One DH link transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``. theta (...,) -> (..., 4, 4)."""
    theta = np.asarray(theta, dtype=float)
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    out = np.zeros(theta.shape + (4, 4))
    out[..., 0, 0] = ct
    out[..., 0, 1] = -st * ca
    out[..., 0, 2] = st * sa
    out[..., 0, 3] = a * ct
    out[..., 1, 0] = st
    out[..., 1, 1] = ct * ca
    out[..., 1, 2] = -ct * sa
    out[..., 1, 3] = a * st
    out[..., 2, 1] = sa
    out[..., 2, 2] = ca
    out[..., 2, 3] = d
    out[..., 3, 3] = 1.0
    return out


def dh_fk(table: DHTable, q: np.ndarray) -> np.ndarray:
    """Pose of the last DH frame in frame 0. q (..., n) -> (..., 4, 4)."""
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != table.n:
        raise ValueError(f"q has {q.shape[-1]} joints, the table has {table.n}")
    out = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4)).copy()
    for i in range(table.n):
        out = out @ dh_matrix(q[..., i] + table.offset[i], table.d[i], table.a[i], table.alpha[i])
    return out


def translation(x: float, y: float, z: float) -> np.ndarray:
    """Homogeneous translation (4, 4)."""
    out = np.eye(4)
    out[:3, 3] = (x, y, z)
    return out


def rot_z(angle: float) -> np.ndarray:
    """Homogeneous rotation about z (4, 4)."""
    c, s = math.cos(angle), math.sin(angle)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    return out


def finger_base(k: int) -> np.ndarray:
    """Pose of finger k's DH frame 0 in the palm frame (4, 4): on the palm's outer face."""
    phi = FINGER_ANGLES[k]
    return rot_z(phi) @ translation(FINGER_BASE_RADIUS, 0.0, PALM_THICKNESS)


def puma_tip_fk(q: np.ndarray, *, base: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """DH reference poses of the bare PUMA's sites. q (..., 6) -> name -> (..., 4, 4).

    ``base`` is the pose of DH frame 0 (the shoulder) in the world (default identity).
    """
    b = np.eye(4) if base is None else np.asarray(base, dtype=float)
    t6 = b @ dh_fk(PUMA560, q)
    flange = t6 @ translation(0.0, 0.0, PUMA_FLANGE_OFFSET)
    tip = flange @ translation(0.0, 0.0, PUMA_TOOL_LENGTH)
    return {"wrist": t6, "flange": flange, "tip": tip}


def hand_fk(q_fingers: np.ndarray, *, palm: np.ndarray | None = None) -> np.ndarray:
    """DH reference fingertip centres. q_fingers (..., 9) -> (..., 3, 3) world positions.

    ``palm`` (..., 4, 4) is the palm frame in the world (default identity); finger k uses
    joints ``3k .. 3k+2``.
    """
    q_fingers = np.asarray(q_fingers, dtype=float)
    p = np.eye(4) if palm is None else np.asarray(palm, dtype=float)
    tips = []
    for k in range(3):
        t = p @ finger_base(k) @ dh_fk(FINGER, q_fingers[..., 3 * k : 3 * k + 3])
        tips.append(t[..., :3, 3])
    return np.stack(tips, axis=-2)


def puma_hand_fk(q: np.ndarray, *, base: np.ndarray | None = None) -> np.ndarray:
    """DH reference fingertip centres of the PUMA with the hand. q (..., 15) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    palm = puma_tip_fk(q[..., :6], base=base)["flange"]
    return hand_fk(q[..., 6:], palm=palm)

"""Reachability shells: a fast, JAX-friendly workspace description for the annealing energy.

The workspace of an agent point (arm end-effector ball centre, fingertip centre) is
approximated by a spherical shell around a fixed point of its robot (the PUMA shoulder,
a finger's flexion-axis origin): ``r_min <= |p - center| <= r_max``. ``fit_shell``
finds the extreme radii from forward-kinematics samples (MuJoCo), polishes them with a
bounded local optimiser, and widens the shell by ``margin`` so reachable points are
never penalised; the exact check is IK after planning. ``shell_violation`` is the
distance outside the shell (0 inside), pure JAX, batched by broadcasting.
"""

from __future__ import annotations

from functools import cache
from typing import TYPE_CHECKING, NamedTuple

import jax.numpy as jnp
import numpy as np

from jaxdex.errors import user_error
from jaxdex.robots.robot import AGENT_CHAINS, chain_limits, chain_points, sample_joints
from jaxdex.scene import quat_to_matrix

if TYPE_CHECKING:
    from jaxdex.scene import WorkspaceSpec


class WorkspaceShell(NamedTuple):
    """Spherical shell (pytree). center (..., 3), r_min (...), r_max (...), in metres."""

    center: jnp.ndarray
    r_min: jnp.ndarray
    r_max: jnp.ndarray


def shell_violation(shell: WorkspaceShell, p: jnp.ndarray) -> jnp.ndarray:
    """Distance of points p (..., 3) outside the shell (broadcast with its leading axes).

    Returns (...): max(r_min - r, 0) + max(r - r_max, 0), r = |p - center|; follows p's
    dtype; differentiable (a safe norm at r = 0).
    """
    p = jnp.asarray(p)
    c = jnp.asarray(shell.center, dtype=p.dtype)
    d = p - c
    sq = jnp.sum(d * d, axis=-1)
    tiny = jnp.finfo(p.dtype).tiny
    r = jnp.sqrt(jnp.maximum(sq, tiny))
    r_min = jnp.asarray(shell.r_min, dtype=p.dtype)
    r_max = jnp.asarray(shell.r_max, dtype=p.dtype)
    return jnp.maximum(r_min - r, 0.0) + jnp.maximum(r - r_max, 0.0)


def stack_shells(shells: list[WorkspaceShell]) -> WorkspaceShell:
    """Stack k shells into one with leading axis k (e.g. one per agent)."""
    return WorkspaceShell(
        jnp.stack([jnp.asarray(s.center) for s in shells]),
        jnp.stack([jnp.asarray(s.r_min) for s in shells]),
        jnp.stack([jnp.asarray(s.r_max) for s in shells]),
    )


def _radius(name: str, q: np.ndarray) -> np.ndarray:
    tip, c = chain_points(name, q)
    return np.linalg.norm(tip - c, axis=-1)


def fit_radii(
    name: str, *, samples: int = 4000, seed: int = 0, polish: int = 4
) -> tuple[np.ndarray, float, float]:
    """Extreme tip radii of a named chain. Returns (center (3,), r_min, r_max), no margin.

    Uniform joint samples inside the limits, then L-BFGS-B (bounded by the limits) from
    the ``polish`` most extreme samples on each side.
    """
    from scipy.optimize import minimize  # scipy comes with clarabel; imported when fitting

    limits = chain_limits(name)
    rng = np.random.default_rng(seed)
    q = sample_joints(rng, limits, samples)
    tip, c = chain_points(name, q)
    r = np.linalg.norm(tip - c, axis=-1)
    center = c[0]
    bounds = [tuple(b) for b in limits]
    lo, hi = float(r.min()), float(r.max())
    for sign in (1.0, -1.0):  # +1: minimise r, -1: maximise r
        order = np.argsort(sign * r)[:polish]
        for i in order:
            res = minimize(
                lambda x, s=sign: s * _radius(name, x[None])[0],
                q[i],
                method="L-BFGS-B",
                bounds=bounds,
                options={"maxiter": 200},
            )
            val = float(_radius(name, res.x[None])[0])
            lo, hi = (min(lo, val), hi) if sign > 0 else (lo, max(hi, val))
    return center, lo, hi


@cache
def _fit_radii_cached(name: str, samples: int, seed: int, polish: int):
    return fit_radii(name, samples=samples, seed=seed, polish=polish)


def fit_shell(
    name: str,
    *,
    margin: float = 0.01,
    samples: int = 4000,
    seed: int = 0,
    polish: int = 4,
    dtype: jnp.dtype | None = None,
) -> WorkspaceShell:
    """Shell of a named chain's tip around its ``center`` body, in the chain's root frame.

    margin (m) widens the fitted shell on both sides (r_min clipped at 0), so FK-reachable
    points lie inside; negative margin shrinks it (stricter planning).
    """
    center, lo, hi = _fit_radii_cached(name, int(samples), int(seed), int(polish))
    dt = dtype or jnp.asarray(0.0).dtype
    return WorkspaceShell(
        jnp.asarray(center, dtype=dt),
        jnp.asarray(max(lo - margin, 0.0), dtype=dt),
        jnp.asarray(hi + margin, dtype=dt),
    )


def agent_shells(
    model: str,
    *,
    margin: float = 0.01,
    samples: int = 4000,
    polish: int = 4,
    dtype: jnp.dtype | None = None,
) -> WorkspaceShell:
    """Stacked shells (leading axis k) of the agent points of a model (``AGENT_CHAINS``).

    World frame for the arm models, palm frame for "hand". Fits are cached per process.
    Use with agent points p (..., k, 3): ``shell_violation(shells, p)`` -> (..., k).
    """
    if model not in AGENT_CHAINS:
        raise user_error("robots", "model", model, f"one of {sorted(AGENT_CHAINS)}")
    return stack_shells(
        [
            fit_shell(c, margin=margin, samples=samples, polish=polish, dtype=dtype)
            for c in AGENT_CHAINS[model]
        ]
    )


def transform_shell(shell: WorkspaceShell, R: jnp.ndarray, p: jnp.ndarray) -> WorkspaceShell:
    """Shell moved by a rigid pose (R (..., 3, 3), p (..., 3)): centre -> R c + p.

    E.g. the hand's finger shells (palm frame, ``agent_shells("hand")``) placed at a palm
    pose; leading axes broadcast with the shell's.
    """
    R = jnp.asarray(R)
    c = jnp.asarray(shell.center, dtype=R.dtype)
    center = jnp.einsum("...ij,...j->...i", R, c) + jnp.asarray(p, dtype=R.dtype)
    return WorkspaceShell(center, jnp.asarray(shell.r_min), jnp.asarray(shell.r_max))


# ------------------------------------------------------------------ scene workspaces

# Extreme agent-point radii around the shell centre, without margin, from ``fit_radii``
# (20000 samples, 8 polishes; tests refit them): the PUMA ball centre around the
# shoulder (r_max is the closed form of tests/test_robots.py), a fingertip centre around
# its flexion-axis origin (r_max = l2 + l3, r_min from q3 at its limit).
SHELL_RADII: dict[str, tuple[float, float]] = {
    "puma": (0.23325095691692557, 0.9932585034085221),
    "finger": (0.047363217182543285, 0.11),
}
DEFAULT_MARGIN = 0.01  # m
# The palm pose the hand holds during a puma_hand plan unless the scene's [robot] table
# gives one (flange frame: palm z pointing down, inside the arm's reach; see README).
DEFAULT_PALM_POSITION = (0.5, 0.0, 0.5)
DEFAULT_PALM_QUATERNION = (0.0, 1.0, 0.0, 0.0)


def robot_chains() -> tuple[str, ...]:
    """Names an agent's ``robot`` key may take: the agent chains of the arm models."""
    return tuple(c for m in ("three_arms", "puma560", "puma_hand") for c in AGENT_CHAINS[m])


def robot_of_chain(chain: str) -> str:
    """Robot (joint group of plan.json ``joints``) driving an agent chain:
    "three_arms/arm1" -> "arm1", "puma_hand/f2" -> "puma_hand", "puma560/tip" -> "puma560"."""
    model, part = chain.split("/")
    return part if model == "three_arms" else model


def tip_radius(chain: str) -> float:
    """Radius (m) of the sphere at an agent chain's tip (arm ball or fingertip)."""
    from jaxdex.robots import dh

    return dh.FINGERTIP_RADIUS if chain.startswith("puma_hand/") else dh.PUMA_TOOL_RADIUS


def chain_shell(
    chain: str,
    *,
    palm_position: np.ndarray | None = None,
    palm_quaternion: np.ndarray | None = None,
    margin: float = DEFAULT_MARGIN,
) -> tuple[np.ndarray, float, float]:
    """World shell (center (3,), r_min, r_max) of an agent chain's tip centre.

    Arms: around the shoulder (fixed in the model). ``puma_hand/f<k>``: the palm is held
    at (palm_position, palm_quaternion) (default ``DEFAULT_PALM_*``) and the shell is the
    finger's, around its flexion-axis origin. ``margin`` widens both radii (r_min >= 0).
    """
    if chain not in robot_chains():
        raise user_error("robots", "robot", chain, f"one of {list(robot_chains())}")
    if chain.startswith("puma_hand/"):
        k = chain.split("/")[1]
        _, c_palm = chain_points(f"hand/{k}", np.zeros((1, 3)))
        p = np.asarray(DEFAULT_PALM_POSITION if palm_position is None else palm_position, float)
        q = np.asarray(DEFAULT_PALM_QUATERNION if palm_quaternion is None else palm_quaternion,
                       float)
        center = quat_to_matrix(q) @ c_palm[0] + p
        lo, hi = SHELL_RADII["finger"]
    else:
        _, c = chain_points(chain, np.zeros((1, 6)))
        center = c[0]
        lo, hi = SHELL_RADII["puma"]
    return center, max(lo - margin, 0.0), hi + margin


def workspace_for(agent: object, robot: object | None = None) -> WorkspaceSpec:
    """Conservative reachable shell of a scene agent carried by a robot.

    agent: a ``jaxdex.scene.AgentSpec`` whose ``robot`` names an agent chain
    (``robot_chains()``); robot: the scene's ``RobotSetup`` (palm pose, margin) or None.
    Returns ``WorkspaceSpec("shell", center, radius=r_max, inner_radius=r_min)`` for the
    fingertip centre in the world: every FK-reachable point lies inside (the exact check
    is IK after planning).
    """
    from jaxdex.scene import WorkspaceSpec

    chain = getattr(agent, "robot", None)
    if chain is None:
        raise user_error("robots", "agent.robot", None, "the name of a robot chain")
    kw = {}
    if robot is not None:
        kw = {"palm_position": getattr(robot, "palm_position", None),
              "palm_quaternion": getattr(robot, "palm_quaternion", None),
              "margin": float(getattr(robot, "margin", DEFAULT_MARGIN))}
    center, lo, hi = chain_shell(chain, **kw)
    center = np.array(center, dtype=np.float64)
    center.flags.writeable = False
    return WorkspaceSpec("shell", center, radius=float(hi), inner_radius=float(lo))


# ------------------------------------------------- inscribed finger regions (hand)


def _finger_frames(palm_position: np.ndarray, palm_quaternion: np.ndarray) -> np.ndarray:
    """World poses (3, 4, 4) of the fingers' DH frames 0 for a palm pose."""
    from jaxdex.robots import dh

    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(palm_quaternion)
    T[:3, 3] = palm_position
    return np.stack([T @ dh.finger_base(k) for k in range(3)])


def finger_reachable(k: int, points: np.ndarray, palm_position: np.ndarray,
                     palm_quaternion: np.ndarray, *, slack: float = 0.0) -> np.ndarray:
    """Whether finger k's tip centre reaches world points (N, 3) -> (N,) bool, in closed
    form: joint 1 turns the (q2, q3) planar two-link about the base normal, so a point is
    reachable iff q1 = azimuth (or azimuth + pi, reaching back over the axis) lies in its
    range and the planar two-link reaches the point's (radial, height) with q2, q3 in
    range. ``slack`` (rad) shrinks every joint range on both sides."""
    from jaxdex.robots import dh

    F = dh.FINGER
    B = _finger_frames(np.asarray(palm_position, float), np.asarray(palm_quaternion, float))[k]
    p = (np.atleast_2d(np.asarray(points, float)) - B[:3, 3]) @ B[:3, :3]
    lo = np.asarray(F.lower) + slack
    hi = np.asarray(F.upper) - slack
    a2, a3 = F.a[1], F.a[2]
    v = p[:, 2] - F.d[0]
    rho = np.hypot(p[:, 0], p[:, 1])
    psi = np.arctan2(p[:, 1], p[:, 0])
    ok = np.zeros(p.shape[0], bool)
    for q1, u in ((psi, rho), (np.angle(np.exp(1j * (psi + np.pi))), -rho)):
        c3 = (u * u + v * v - a2 * a2 - a3 * a3) / (2 * a2 * a3)
        inside = np.abs(c3) <= 1.0
        for sign in (1.0, -1.0):
            q3 = sign * np.arccos(np.clip(c3, -1.0, 1.0))
            q2 = np.arctan2(v, u) - np.arctan2(a3 * np.sin(q3), a2 + a3 * np.cos(q3))
            q2 = np.angle(np.exp(1j * q2))
            good = (inside & (q1 >= lo[0]) & (q1 <= hi[0]) & (q2 >= lo[1]) & (q2 <= hi[1])
                    & (q3 >= lo[2]) & (q3 <= hi[2]))
            ok |= good
    return ok


def _sphere_points(n: int) -> np.ndarray:
    """n near-uniform unit vectors (Fibonacci sphere), (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def inscribed_radius(k: int, center: np.ndarray, palm_position: np.ndarray,
                     palm_quaternion: np.ndarray, *, r_cap: float = 0.03,
                     slack: float = 0.02, n: int = 400) -> float:
    """Largest r <= r_cap (m, 0.5 mm steps) such that finger k reaches every sampled
    point of the ball of radius r around ``center`` (spheres at r/4 .. r, n points each),
    with joint ranges shrunk by ``slack`` rad. 0 when the centre itself is unreachable."""
    dirs = _sphere_points(n)
    best = 0.0
    for r in np.arange(5e-4, r_cap + 1e-12, 5e-4):
        pts = np.concatenate([center + s * r * dirs for s in (0.25, 0.5, 0.75, 1.0)])
        if not finger_reachable(k, pts, palm_position, palm_quaternion, slack=slack).all():
            break
        best = float(r)
    return best


def inscribed_workspace(agent: object, robot: object, start_center: np.ndarray
                        ) -> WorkspaceSpec:
    """Sphere workspace around a fingertip's start centre inside its finger's reach
    (``inscribed_radius``): an under-approximation, so planned fingertip centres are
    reachable; for puma_hand agents (``[robot] reach = "inscribed"``)."""
    from jaxdex.scene import WorkspaceSpec

    k = int(str(agent.robot).split("/f")[1])
    pp = getattr(robot, "palm_position", None)
    pq = getattr(robot, "palm_quaternion", None)
    pp = np.asarray(DEFAULT_PALM_POSITION if pp is None else pp, float)
    pq = np.asarray(DEFAULT_PALM_QUATERNION if pq is None else pq, float)
    r = inscribed_radius(k, np.asarray(start_center, float), pp, pq)
    center = np.array(start_center, dtype=np.float64)
    center.flags.writeable = False
    return WorkspaceSpec("sphere", center, radius=max(r, 1e-4))

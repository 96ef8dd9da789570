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


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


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
        center = _quat_matrix(q) @ c_palm[0] + p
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

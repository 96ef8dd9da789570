"""Scene -> Problem: everything the local-planner energy needs, as static sizes and arrays.

A :class:`Problem` splits into

- ``static`` (:class:`ProblemStatic`, hashable): sizes n (phases), k (agents), S (symbols),
  E (contact-state size), the dimension, substeps, force-solver iteration counts, cone kind,
  number of obstacle planes / boxes, symbol names;
- ``arrays`` (:class:`ProblemArrays`, a NamedTuple pytree of arrays in one float dtype,
  float32 by default): object and fingertip surfaces, per-agent chart face and initial
  contact state eta0, the object path (pose at every phase end), phase times, symbol
  twists, agent data, workspaces, obstacles, goal contacts, energy weights and tolerances.

The object path: phase j (0..n) ends at fraction j/n of the way from ``task.start`` to
``task.goal`` (position lerp, quaternion slerp); for grasp adjustment (no goal pose) the
object stays at the start pose. Phase 0 is the start state.

Workspaces: ``ws_kind`` 0 = none, 1 = sphere, 2 = box (axis-aligned in the world),
3 = spherical shell (``ws_rmin`` <= |c - ws_center| <= ``ws_radius``, e.g. the reach of a
robot arm; from a workspace spec of shape "shell" with ``inner_radius``).

Released agents and pseudo-agents (for the global planner): ``active`` (n+1, k) marks
which agents touch the object at each phase end (default all); ``pseudo_*`` are obstacle
contacts on the object that take part in every force solve (default none: one padding
entry with ``pseudo_on = 0``). Build them with :func:`with_contacts`.
Obstacles: planes (point, normal pointing into free space) and boxes (pose, half extents);
empty obstacle lists are padded to one harmless entry with ``*_on = 0`` so shapes stay fixed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxdex.kernels import montana, surfaces
from jaxdex.kernels.force import RelaxedParams, default_params

MU_MARGIN = 0.9
"""Default friction margin: rolling/resting contacts are planned with 0.9 mu."""
FORCE_BLOCKS = 8
"""Blocks of the incremental energy's force solve (kernels.energy.block_size): an
annealing proposal in row j re-solves only the blocks of phases after j (of n / this
many phases each)."""


class Weights(NamedTuple):
    """Energy weights (thesis eq. 2 plus DESIGN.md 2.5 extras); scalars."""

    Kc: Any
    Ke: Any
    Kf: Any
    Kg: Any
    Kw: Any
    Kgoal: Any
    Krel: Any


class ProblemArrays(NamedTuple):
    """Array part of a problem. n phases, k agents, S symbols, E contact-state size."""

    obj: Any  # surfaces.Surface of the object
    tips: Any  # surfaces.Surface with params stacked over agents (k, P)
    face: Any  # (k,) int32 chart face of each agent's start contact
    eta0: Any  # (k, E) start contact states
    obj_pos: Any  # (n+1, 3) object position at each phase end (0 = start)
    obj_quat: Any  # (n+1, 4) object quaternion [w, x, y, z]
    times: Any  # (n+1,) time at each phase end
    duration: Any  # () phase duration (s)
    twists: Any  # (S, 4) symbol twists (vx, vy, wx, wy) in the contact frame
    sliding: Any  # (S,) 1.0 where the symbol slides
    radius: Any  # (k,) fingertip radii
    mu: Any  # (k,) friction coefficients
    f_min: Any  # (k,) minimum normal forces
    com: Any  # (3,) centre of mass, body frame
    mass: Any  # () object mass
    gravity: Any  # (3,) gravity acceleration, world
    ext_wrench: Any  # (6,) extra external wrench (world force, torque about com)
    ws_kind: Any  # (k,) int32: 0 none, 1 sphere, 2 box
    ws_center: Any  # (k, 3)
    ws_radius: Any  # (k,)
    ws_half: Any  # (k, 3)
    ws_rmin: Any  # (k,) inner radius of a shell workspace (0 otherwise)
    plane_point: Any  # (P, 3)
    plane_normal: Any  # (P, 3) unit, pointing into free space
    plane_on: Any  # (P,) 1.0 for a real plane, 0.0 for padding
    box_pos: Any  # (B, 3)
    box_quat: Any  # (B, 4)
    box_half: Any  # (B, 3)
    box_on: Any  # (B,)
    active: Any  # (n+1, k) 1.0 = agent in contact at that phase end, 0.0 = released
    pseudo_point: Any  # (n+1, Q, 3) world obstacle contacts on the object (pseudo-agents)
    pseudo_normal: Any  # (n+1, Q, 3) world normals into the object
    pseudo_mu: Any  # (Q,) their friction coefficients
    pseudo_slip: Any  # (n+1, Q, 3) slip directions (0 = not sliding)
    pseudo_on: Any  # (n+1, Q) 1.0 where the contact exists, 0.0 = padding
    goal_contacts: Any  # (k, 3) body frame (zeros when none)
    has_goal: Any  # () 1.0 when the task has goal contacts
    weights: Weights
    margin: Any  # () agent-agent clearance (m)
    goal_tol: Any  # () per-agent goal-contact distance counted as reached (m)
    mu_margin: Any  # () friction margin of rolling/resting contacts (1 = none)
    force_params: RelaxedParams


@dataclass(frozen=True)
class ProblemStatic:
    """Static (hashable) part of a problem."""

    dim: int
    n: int
    k: int
    n_symbols: int
    eta_size: int
    substeps: int
    cone: str
    edges: int
    cold_iters: int
    warm_iters: int
    n_planes: int
    n_boxes: int
    symbols: tuple[str, ...]
    n_pseudo: int = 0  # Q pseudo-agent contacts in the force solves (0: arrays are padding)
    force_blocks: int = FORCE_BLOCKS  # blocks of the incremental force solve


@dataclass(frozen=True)
class Problem:
    """A scene compiled for the planner kernels (names kept out of ``static`` so that
    scenes of equal sizes share compiled kernels)."""

    scene: Any
    static: ProblemStatic
    arrays: ProblemArrays
    agent_names: tuple[str, ...] = ()
    task: str = "object_manipulation"


def _slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions q0 -> q1 at fractions t (m,) -> (m, 4)."""
    q0 = q0 / np.linalg.norm(q0)
    q1 = q1 / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    t = np.asarray(t, dtype=np.float64)[:, None]
    if d > 1.0 - 1e-12:
        q = q0 + t * (q1 - q0)
    else:
        th = np.arccos(min(d, 1.0))
        q = (np.sin((1.0 - t) * th) * q0 + np.sin(t * th) * q1) / np.sin(th)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def object_path(
    scene: Any, n: int, start: Any = None, goal: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """Object pose at the n+1 phase ends: positions (n+1, 3), quaternions (n+1, 4).

    ``start`` / ``goal`` (objects with .position, .quaternion) override the task's."""
    start = scene.task.start if start is None else start
    if goal is None:
        goal = scene.task.goal if scene.task.goal is not None else start
    t = np.linspace(0.0, 1.0, n + 1)
    p0 = np.asarray(start.position, np.float64)
    p1 = np.asarray(goal.position, np.float64)
    pos = p0[None] + t[:, None] * (p1 - p0)[None]
    quat = _slerp(np.asarray(start.quaternion, np.float64), np.asarray(goal.quaternion), t)
    return pos, quat


def _cast(tree: Any, dtype: Any) -> Any:
    def f(x: Any) -> Any:
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(f, tree)


def _stack_surfaces(surfs: list[Any]) -> Any:
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *surfs)


def build_problem(
    scene: Any,
    *,
    dtype: Any = jnp.float32,
    cone: str = "soc",
    cold_iters: int = 20,
    warm_iters: int = 8,
    force_blocks: int = FORCE_BLOCKS,
    margin: float | None = None,
    goal_tol: float | None = None,
    weights: dict[str, float] | None = None,
    force_params: RelaxedParams | None = None,
    substeps: int | None = None,
    start: Any = None,
    goal: Any = None,
    mu_margin: float = MU_MARGIN,
) -> Problem:
    """Compile a Scene for the energy kernels (see module docstring).

    ``weights`` overrides entries of the scene's planner weights (Kc, Ke, Kf, Kg, Kw, Kgoal,
    Krel). ``margin`` (agent-agent clearance) defaults to 5 % of the smallest fingertip
    radius; ``goal_tol`` to 10 % of the object's bounding radius. ``substeps`` overrides the
    scene's RK4 substeps per phase (ignored on flat faces, where the motion is exact).
    ``start`` / ``goal`` (Pose-like) override the task's object path (a local plan between
    two subgoals of the global planner; same static part, so compiled kernels are shared).
    ``mu_margin`` in (0, 1] scales the friction coefficients of the agents' rolling and
    resting contacts in the force solves (planning with a friction margin keeps planned
    forces strictly inside the true cones, so they survive the physics check); sliding
    contacts keep the scene's mu (kinetic friction is what it is). ``force_blocks``: see
    :data:`FORCE_BLOCKS` (1 re-solves every phase on each proposal).
    """
    dim = int(scene.dim)
    ps = scene.planner
    n = int(ps.phases)
    k = len(scene.agents)
    symbols = tuple(montana.SYMBOLS[dim])
    obj_np = surfaces.make_surface(scene.object.shape, **scene.object.size)
    tip_kind = "sphere" if dim == 3 else "disk"
    tips_np = [surfaces.make_surface(tip_kind, radius=float(a.radius)) for a in scene.agents]
    faces, etas = [], []
    for a, tip in zip(scene.agents, tips_np, strict=True):
        face, uv = surfaces.project(obj_np, np.asarray(a.contact, np.float64))
        faces.append(int(face))
        etas.append(np.asarray(montana.initial_eta(obj_np, tip, int(face), uv), np.float64))
    eta0 = np.stack(etas)
    twists = np.asarray(montana.symbol_twists(dim, float(ps.v_max), float(ps.w_max)))
    sliding = (np.abs(twists[:, :2]).sum(1) > 0) & (np.abs(twists[:, 2:]).sum(1) == 0)
    if not ps.sliding:  # the scene's alphabet without the sliding symbols (hold stays 0)
        symbols = tuple(x for x, sl in zip(symbols, sliding, strict=True) if not sl)
        twists, sliding = twists[~sliding], sliding[~sliding]
    pos, quat = object_path(scene, n, start, goal)
    times = float(ps.phase_time) * np.arange(n + 1)

    ws_kind = np.zeros(k, np.int32)
    ws_center = np.zeros((k, 3))
    ws_radius = np.zeros(k)
    ws_half = np.zeros((k, 3))
    ws_rmin = np.zeros(k)
    for i, a in enumerate(scene.agents):
        w = a.workspace
        if w is None:
            continue
        ws_center[i] = np.asarray(w.center, np.float64)
        if w.shape == "sphere":
            ws_kind[i] = 1
            ws_radius[i] = float(w.radius)
        elif w.shape == "shell":
            ws_kind[i] = 3
            ws_radius[i] = float(w.radius)
            ws_rmin[i] = float(getattr(w, "inner_radius", 0.0) or 0.0)
        else:
            ws_kind[i] = 2
            ws_half[i] = np.asarray(w.half_extents, np.float64)

    planes = [o for o in scene.obstacles if o.shape == "plane"]
    boxes = [o for o in scene.obstacles if o.shape == "box"]
    n_planes, n_boxes = max(len(planes), 1), max(len(boxes), 1)
    plane_point = np.zeros((n_planes, 3))
    plane_normal = np.tile([0.0, 0.0, 1.0], (n_planes, 1))
    plane_on = np.zeros(n_planes)
    for i, o in enumerate(planes):
        nrm = np.asarray(o.normal, np.float64)
        plane_point[i] = np.asarray(o.point, np.float64)
        plane_normal[i] = nrm / np.linalg.norm(nrm)
        plane_on[i] = 1.0
    box_pos = np.zeros((n_boxes, 3))
    box_quat = np.tile([1.0, 0.0, 0.0, 0.0], (n_boxes, 1))
    box_half = np.full((n_boxes, 3), 1e-3)
    box_on = np.zeros(n_boxes)
    for i, o in enumerate(boxes):
        box_pos[i] = np.asarray(o.position, np.float64)
        box_quat[i] = np.asarray(o.quaternion, np.float64)
        box_half[i] = np.asarray(o.half_extents, np.float64)
        box_on[i] = 1.0

    goal = scene.task.goal_contacts
    goal_contacts = np.zeros((k, 3)) if goal is None else np.asarray(goal, np.float64)
    has_goal = 0.0 if goal is None else 1.0

    wdict = {name: float(getattr(ps, name)) for name in Weights._fields}
    if has_goal == 0.0:
        wdict["Kgoal"] = 0.0
    if not np.any(ws_kind):
        wdict["Kw"] = 0.0
    wdict.update(weights or {})
    radii = np.asarray([float(a.radius) for a in scene.agents])
    if margin is None:
        margin = 0.05 * float(radii.min())
    if goal_tol is None:
        from jaxdex.kernels import shapes

        goal_tol = 0.1 * float(shapes.bounding_radius(scene.object.shape, scene.object.size))

    arrays = ProblemArrays(
        obj=obj_np,
        tips=_stack_surfaces(tips_np),
        face=np.asarray(faces, np.int32),
        eta0=eta0,
        obj_pos=pos,
        obj_quat=quat,
        times=times,
        duration=float(ps.phase_time),
        twists=twists,
        sliding=sliding.astype(np.float64),
        radius=radii,
        mu=np.asarray([float(a.mu) for a in scene.agents]),
        mu_margin=float(mu_margin),
        f_min=np.asarray([float(a.f_min) for a in scene.agents]),
        com=np.asarray(scene.object.com, np.float64),
        mass=float(scene.object.mass),
        gravity=np.asarray(scene.gravity, np.float64),
        ext_wrench=np.asarray(scene.external_wrench, np.float64),
        ws_kind=ws_kind,
        ws_center=ws_center,
        ws_radius=ws_radius,
        ws_half=ws_half,
        ws_rmin=ws_rmin,
        plane_point=plane_point,
        plane_normal=plane_normal,
        plane_on=plane_on,
        box_pos=box_pos,
        box_quat=box_quat,
        box_half=box_half,
        box_on=box_on,
        active=np.ones((n + 1, k)),
        pseudo_point=np.zeros((n + 1, 1, 3)),
        pseudo_normal=np.tile([0.0, 0.0, 1.0], (n + 1, 1, 1)),
        pseudo_mu=np.zeros(1),
        pseudo_slip=np.zeros((n + 1, 1, 3)),
        pseudo_on=np.zeros((n + 1, 1)),
        goal_contacts=goal_contacts,
        has_goal=has_goal,
        weights=Weights(**wdict),
        margin=float(margin),
        goal_tol=float(goal_tol),
        force_params=force_params if force_params is not None else default_params(),
    )
    arrays = _cast(arrays, dtype)
    static = ProblemStatic(
        dim=dim,
        n=n,
        k=k,
        n_symbols=len(symbols),
        eta_size=int(eta0.shape[1]),
        substeps=int(ps.substeps if substeps is None else substeps),
        cone=cone,
        edges=4 if dim == 3 else 2,
        cold_iters=int(cold_iters),
        warm_iters=int(warm_iters),
        force_blocks=int(force_blocks),
        n_planes=n_planes,
        n_boxes=n_boxes,
        symbols=symbols,
    )
    return Problem(
        scene=scene,
        static=static,
        arrays=arrays,
        agent_names=tuple(a.name for a in scene.agents),
        task=str(scene.task.kind),
    )


def with_contacts(
    problem: Problem,
    *,
    active: np.ndarray | None = None,
    pseudo_point: np.ndarray | None = None,
    pseudo_normal: np.ndarray | None = None,
    pseudo_mu: np.ndarray | None = None,
    pseudo_slip: np.ndarray | None = None,
    pseudo_on: np.ndarray | None = None,
) -> Problem:
    """The problem with released agents and/or pseudo-agent (obstacle) contacts.

    active (n+1, k) (1 = in contact); pseudo_point / pseudo_normal (n+1, Q, 3) world
    (normals into the object), pseudo_mu (Q,), pseudo_slip (n+1, Q, 3) (default zero),
    pseudo_on (n+1, Q) (default ones: every contact present at every phase end).
    The pseudo-contact count Q is part of the array shapes: problems with equal Q share
    compiled kernels.
    """
    arr = problem.arrays
    dt = arr.eta0.dtype
    new: dict[str, Any] = {}
    if active is not None:
        new["active"] = jnp.asarray(active, dt)
    if pseudo_point is not None:
        pp = np.asarray(pseudo_point, np.float64)
        n1, q = pp.shape[0], pp.shape[1]
        new["pseudo_point"] = jnp.asarray(pp, dt)
        new["pseudo_normal"] = jnp.asarray(pseudo_normal, dt)
        new["pseudo_mu"] = jnp.asarray(np.broadcast_to(pseudo_mu, (q,)), dt)
        slip = np.zeros((n1, q, 3)) if pseudo_slip is None else pseudo_slip
        new["pseudo_slip"] = jnp.asarray(slip, dt)
        on = np.ones((n1, q)) if pseudo_on is None else pseudo_on
        new["pseudo_on"] = jnp.asarray(on, dt)
    static = problem.static
    if pseudo_point is not None:
        static = replace(static, n_pseudo=int(np.asarray(pseudo_point).shape[1]))
    return Problem(
        scene=problem.scene,
        static=static,
        arrays=arr._replace(**new),
        agent_names=problem.agent_names,
        task=problem.task,
    )

"""The local-planner energy E(V) (thesis eq. 2, DESIGN.md 2.5), pure and batched by vmap.

    E(V) = Kc sum_j c_j + Ke sum_j e_j + Kf sum_ij |f_ij| + Kg sum_i g_i
           + Kw sum_ij w_ij + Kgoal sum_i d_i

over the n phases j = 1..n (phase 0, the start state, does not depend on V):

- c_j = 1 if, at the end of phase j, two fingertips are closer than ``margin`` (surface to
  surface), a fingertip penetrates an obstacle (plane or box), or a contact has left its
  surface chart (``montana.rollout`` valid = False; once invalid, it stays invalid);
- e_j = 1 if the relaxed force solve (``kernels.force.solve_relaxed``) of phase j finds no
  equilibrium (``feasible`` False): gravity at the centre of mass plus the scene's external
  wrench, friction cones of the agents; an agent whose symbol in phase j slides exerts kinetic
  friction against its slip direction;
- |f_ij| = magnitude of the relaxed contact force of agent i in phase j (phases with
  e_j = 1 contribute no force term: their forces are meaningless);
- g_i = number of symbol changes of agent i between consecutive phases (n - 1 comparisons);
- w_ij = 1 + d_ij / r_i if fingertip i's centre is outside its workspace at the end of
  phase j by the distance d_ij (r_i its radius; the graded part guides the search), else 0;
- d_i = distance (body frame) of agent i's final contact to its goal contact (only with goal
  contacts, else the weight is 0).

Kinematics: fingertips are spheres (disks in 2D), so the contact point on the object
evolves independently of the fingertip coordinates and psi (``montana.rollout_object``:
exact closed form on flat faces, RK4 on curved ones); the fingertip orientation is only
needed for outputs (:func:`tip_quaternions`, used by :func:`breakdown`). Released agents
(``arr.active`` = 0 at a phase end) exert no force, do not move on the object and have no
collision or workspace terms; pseudo-agent (obstacle) contacts ``arr.pseudo_*`` join every
force solve when ``static.n_pseudo`` > 0 (see ``jaxdex.problem.with_contacts``).

Terms are evaluated at the phase ends (not between them). The object follows its
prescribed path, so object-obstacle contact is not a term here (the global planner prunes
such paths). A NaN energy is +inf.

Two evaluations of the same energy:

- :func:`energy` / :func:`breakdown`: from scratch (all agents rolled out, cold force solves
  with ``static.cold_iters``);
- :func:`energy_cached` (the annealing ``energy_fn``, see :func:`make_energy_fn`): with a
  per-chain :class:`EnergyCache` (aux) of the last accepted state. With the engine's hint
  ``changed=(j, i)`` only agent i is rolled out again (one agent's rollout instead of k)
  and only the phases after row j are re-solved (in ``static.force_blocks`` blocks),
  warm-started from the cached forces with ``static.warm_iters`` iterations; without a
  hint (init, random search) everything is recomputed with a cold solve
  (``static.cold_iters``). The relaxed force of
  a phase therefore depends slightly on the chain's history (it keeps converging as the
  chain accepts moves); the final plan is re-checked with the exact solver.

:func:`energy_smooth` replaces indicators by residuals and signed distances (for gradients
with respect to the continuous problem arrays).

Shapes: V (n, k) int32 symbol indices; single-chain functions, vmap for chains.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.tree_util import Partial
from jaxdex.kernels import anneal, montana, surfaces
from jaxdex.kernels import force as kforce

Array = Any


# ----------------------------------------------------------------------------- helpers


def quat_to_mat(q: Array) -> Array:
    """Rotation matrix (3, 3) of a unit quaternion [w, x, y, z] (4,)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def _tip(arr: Any, a: Array) -> Any:
    """Fingertip Surface of agent a (params gathered from the stacked (k, P) surface)."""
    return jax.tree.map(lambda p: p[a], arr.tips)


def _safe_norm(x: Array) -> Array:
    """Euclidean norm over the last axis with a zero (not NaN) gradient at x = 0."""
    sq = jnp.sum(x * x, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def _box_sdf(p: Array, h: Array) -> Array:
    q = jnp.abs(p) - h
    return _safe_norm(jnp.maximum(q, 0.0)) + jnp.minimum(jnp.max(q, axis=-1), 0.0)


class AgentData(NamedTuple):
    """Per-agent quantities over the phase ends 0..n; shapes for one agent (d = chart
    dimension of the object: 2 in 3D, 1 in 2D)."""

    uv: Array  # (n+1, d) object chart coordinates of the contact
    valid: Array  # (n+1,) bool, sticky
    point: Array  # (n+1, 3) world contact point
    normal: Array  # (n+1, 3) world normal into the object
    tip_center: Array  # (n+1, 3)
    slip: Array  # (n+1, 3) world slip direction (0 unless the phase ending here slides)
    ws: Array  # (n+1,) workspace violation distance (m, >= 0)
    obst: Array  # (n+1,) smallest obstacle clearance of the fingertip (m, < 0 penetrates)


class EnergyCache(NamedTuple):
    """Per-chain aux: the agent data of the state it was computed for, and its forces."""

    V: Array  # (n, k) int32; -1 = cold
    uv: Array  # (n+1, k, d)
    valid: Array  # (n+1, k)
    point: Array  # (n+1, k, 3)
    normal: Array  # (n+1, k, 3)
    tip_center: Array  # (n+1, k, 3)
    slip: Array  # (n+1, k, 3)
    ws: Array  # (n+1, k)
    obst: Array  # (n+1, k)
    forces: Array  # (n, k+Q, 3) relaxed forces of phases 1..n (agents, then pseudo-agents)
    dual: Array  # (n, k+Q, 3) force-solver dual (warm start)
    feasible: Array  # (n,) bool equilibrium found in phases 1..n
    residual: Array  # (n,) equilibrium residual of phases 1..n


class PhaseForces(NamedTuple):
    """What the energy terms take from a force solve of phases 1..n (a subset of
    ``kforce.RelaxedResult``): forces, dual (n, k+Q, 3); feasible, residual (n,)."""

    forces: Array
    dual: Array
    feasible: Array
    residual: Array


def _uv_slice(static: Any) -> slice:
    """Object chart coordinates inside eta: (u_o, v_o) in 3D, s_o in 2D."""
    return slice(2, 4) if static.dim == 3 else slice(1, 2)


def _agent_twists(arr: Any, a: Array, v: Array, speed: Array | None) -> Array:
    """Twists (n, 4) of agent a under symbols v (n,): scaled by speed (n,), zero while the
    agent is released (arr.active of the phase end is 0)."""
    tw = arr.twists[v]
    if speed is not None:
        tw = tw * speed[:, None]
    return tw * arr.active[1:, a, None]


def _slip_world(static: Any, frame: Array, twist: Array, R: Array) -> Array:
    """World unit slip direction of the OBJECT relative to the fingertip at the contact.

    The fingertip slides over the object with contact-frame velocity (vx, vy) (montana's
    twists are in the object's contact frame (x_o, y_o, n_o)); kinetic friction on the
    object points along the fingertip's motion, i.e. against the object's slip relative to
    the tip (``solve_relaxed`` convention: f = lambda (n - mu s)).
    """
    if static.dim == 3:
        body = frame[:, 0] * twist[0] + frame[:, 1] * twist[1]
    else:
        body = frame[:, 0] * twist[0]
    s = -(R @ body)
    sq = jnp.sum(s * s)
    pos = sq > 0
    return jnp.where(pos, s * jax.lax.rsqrt(jnp.where(pos, sq, 1.0)), 0.0)  # NaN-free grad


def _rollout(static: Any, arr: Any, a: Array, tw: Array, with_rotation: bool) -> Any:
    """Object-side rollout of agent a under twists tw (n, 4) (montana.rollout_object)."""
    face = arr.face[a]
    R0 = None
    if with_rotation:
        R0, _ = montana.relative_pose(arr.obj, _tip(arr, a), face, arr.eta0[a])
    return montana.rollout_object(
        arr.obj, face, arr.eta0[a][_uv_slice(static)], tw, 1.0 / arr.radius[a],
        arr.duration, static.substeps, R0=R0,
    )


def agent_data(
    static: Any, arr: Any, a: Array, v: Array, speed: Array | None = None
) -> AgentData:
    """Roll out agent a under its symbol column v (n,) and derive its world quantities.

    Fingertips are spheres (disks in 2D), so the contact on the object evolves without the
    fingertip coordinates (montana.rollout_object). ``speed`` (n,) scales the twists.
    """
    face = arr.face[a]
    tw = _agent_twists(arr, a, v, speed)
    uvs, valid, _ = _rollout(static, arr, a, tw, False)
    geo = jax.vmap(lambda u: surfaces.geometry(arr.obj, face, u))(uvs)
    Rs = jax.vmap(quat_to_mat)(arr.obj_quat)  # (n+1, 3, 3)
    point = arr.obj_pos + jnp.einsum("jab,jb->ja", Rs, geo.p)
    n_out = jnp.einsum("jab,jb->ja", Rs, geo.frame[:, :, 2])
    c = point + arr.radius[a] * n_out
    tw0 = jnp.concatenate([jnp.zeros((1, 4), tw.dtype), tw])  # twist of the phase ending at j
    sym = jnp.concatenate([jnp.zeros((1,), v.dtype), v])
    slide = arr.sliding[sym] * jnp.concatenate([jnp.zeros((1,)), jnp.ones(v.shape)])
    slip = jax.vmap(lambda F, t, R: _slip_world(static, F, t, R))(geo.frame, tw0, Rs)
    slip = slip * slide[:, None].astype(slip.dtype)
    # workspace violation distance (sphere, box, shell)
    kind = arr.ws_kind[a]
    dc = c - arr.ws_center[a]
    dist = _safe_norm(dc)
    d_sphere = jnp.maximum(dist - arr.ws_radius[a], 0.0)
    d_box = _safe_norm(jnp.maximum(jnp.abs(dc) - arr.ws_half[a], 0.0))
    d_shell = d_sphere + jnp.maximum(arr.ws_rmin[a] - dist, 0.0)
    ws = jnp.where(kind == 1, d_sphere, jnp.where(kind == 2, d_box,
                                                 jnp.where(kind == 3, d_shell, 0.0)))
    # obstacle clearance of the fingertip sphere
    r = arr.radius[a]
    big = jnp.asarray(1e3, c.dtype)
    dpl = jnp.einsum("jd,pd->jp", c, arr.plane_normal) - jnp.sum(
        arr.plane_point * arr.plane_normal, axis=-1
    )
    dpl = jnp.where(arr.plane_on > 0, dpl - r, big)
    Rb = jax.vmap(quat_to_mat)(arr.box_quat)  # (B, 3, 3)
    local = jnp.einsum("bed,jbe->jbd", Rb, c[:, None, :] - arr.box_pos[None])
    dbx = jnp.where(arr.box_on > 0, _box_sdf(local, arr.box_half[None]) - r, big)
    obst = jnp.minimum(jnp.min(dpl, axis=-1), jnp.min(dbx, axis=-1))
    # a released agent has no collision or workspace terms
    on = arr.active[:, a] > 0
    ws = jnp.where(on, ws, 0.0)
    obst = jnp.where(on, obst, big)
    return AgentData(uvs, valid, point, -n_out, c, slip, ws, obst)


def tip_quaternions(static: Any, arr: Any, V: Array, speed: Array | None = None) -> Array:
    """World fingertip orientations (n+1, k, 4) [w, x, y, z] (rolling carries the tip)."""

    def one(a: Array, v: Array, sp: Array | None) -> Array:
        _, _, Rr = _rollout(static, arr, a, _agent_twists(arr, a, v, sp), True)
        Ro = jax.vmap(quat_to_mat)(arr.obj_quat)
        return jax.vmap(lambda A, B: montana.mat_to_quat(A @ B))(Ro, Rr)

    sp = None if speed is None else speed.T
    return jax.vmap(one, in_axes=(0, 1, None if sp is None else 0), out_axes=1)(
        jnp.arange(static.k), V, sp
    )


def empty_cache(static: Any, arr: Any) -> EnergyCache:
    """A cold cache (V = -1) for one chain; the first energy_cached call fills it."""
    n, k = static.n, static.k
    d = 2 if static.dim == 3 else 1
    q = k + static.n_pseudo
    dt = arr.eta0.dtype
    z3 = jnp.zeros((n + 1, k, 3), dt)
    return EnergyCache(
        V=jnp.full((n, k), -1, jnp.int32),
        uv=jnp.zeros((n + 1, k, d), dt),
        valid=jnp.zeros((n + 1, k), bool),
        point=z3,
        normal=z3,
        tip_center=z3,
        slip=z3,
        ws=jnp.zeros((n + 1, k), dt),
        obst=jnp.zeros((n + 1, k), dt),
        forces=jnp.zeros((n, q, 3), dt),
        dual=jnp.zeros((n, q, 3), dt),
        feasible=jnp.zeros((n,), bool),
        residual=jnp.zeros((n,), dt),
    )


def _set_agent(cache: EnergyCache, a: Array, d: AgentData) -> EnergyCache:
    return cache._replace(**{f: getattr(cache, f).at[:, a].set(getattr(d, f))
                             for f in AgentData._fields})


def full_cache(static: Any, arr: Any, V: Array, speed: Array | None = None) -> EnergyCache:
    """All agents rolled out (vmap over agents); forces left zero. speed (n, k) or None."""
    sp = None if speed is None else speed.T
    d = jax.vmap(
        lambda a, v, s: agent_data(static, arr, a, v, s),
        in_axes=(0, 1, None if sp is None else 0), out_axes=1,
    )(jnp.arange(static.k), V, sp)
    c = empty_cache(static, arr)
    return c._replace(V=V.astype(jnp.int32), **d._asdict())


def force_inputs(
    static: Any, arr: Any, point: Array, normal: Array, slip: Array, sel: slice
) -> dict[str, Array]:
    """Inputs of solve_relaxed for the phase ends ``sel`` (m of them): the agents'
    point/normal/slip (m, k, 3), then (when ``static.n_pseudo`` > 0) the pseudo-agent
    (obstacle) contacts of those phases; released agents and absent pseudo-contacts are
    inactive."""
    m, k = point.shape[0], point.shape[1]
    obj_pos, obj_quat = arr.obj_pos[sel], arr.obj_quat[sel]
    Rs = jax.vmap(quat_to_mat)(obj_quat)
    com = obj_pos + jnp.einsum("jab,b->ja", Rs, arr.com)
    wf = arr.mass * arr.gravity + arr.ext_wrench[:3]
    wrench = jnp.broadcast_to(jnp.concatenate([wf, arr.ext_wrench[3:]]), (m, 6))
    sliding = jnp.any(slip != 0, axis=-1)  # (m, k)
    mu = arr.mu * jnp.where(sliding, 1.0, arr.mu_margin)
    if static.n_pseudo == 0:
        return dict(
            points=point, normals=normal, mu=mu,
            wrench=wrench, com=com, f_min=jnp.broadcast_to(arr.f_min, (m, k)), slip=slip,
            active=arr.active[sel] > 0,
        )
    q = arr.pseudo_mu.shape[0]
    return dict(
        points=jnp.concatenate([point, arr.pseudo_point[sel]], axis=1),
        normals=jnp.concatenate([normal, arr.pseudo_normal[sel]], axis=1),
        mu=jnp.concatenate([mu,
                            jnp.broadcast_to(arr.pseudo_mu, (m, q))], axis=1),
        wrench=wrench,
        com=com,
        f_min=jnp.concatenate([jnp.broadcast_to(arr.f_min, (m, k)),
                               jnp.zeros((m, q), point.dtype)], axis=1),
        slip=jnp.concatenate([slip, arr.pseudo_slip[sel]], axis=1),
        active=jnp.concatenate([arr.active[sel] > 0, arr.pseudo_on[sel] > 0], axis=1),
    )


FORCE_TILE = 16
"""Problems per vectorised tile of the folded force solve (see :func:`_folded_solver`)."""
FORCE_CHUNK = 32
"""On CPU, tiles per step of the folded solve's ``lax.map`` (512 problems at a time)."""


@functools.cache
def _folded_solver(iters: int, cone: str, planar: bool, warm: bool) -> Any:
    """``kforce.solve_relaxed`` for one static configuration, with a vmap rule that
    re-tiles the problems of all vmapped calls.

    The solver vectorises along its (flattened) batch axis. Under a plain vmap over
    chains that axis is the phases of one chain, fast only when their count fills the
    SIMD lanes (16 float32 on AVX-512), and a single flat batch of every problem is
    slower again (its intermediates leave the cache). The rule stacks all problems and
    solves them as a vmap over tiles of :data:`FORCE_TILE` problems (padded by repeating
    the last one): the same arithmetic per problem, at the best layout for any phase
    count. In one CPU device's share of a sharded run (``anneal.cpu_share``: one core
    each, ``anneal.run(shard=True)`` on one CPU device per core, as ``jaxdex plan`` runs),
    when the tile count is a multiple of :data:`FORCE_CHUNK`, the tiles run FORCE_CHUNK
    at a time under ``lax.map`` (512 problems whose intermediates stay in cache; 32
    problems at a time is dominated by per-kernel overhead). Unsharded, the tiles stay
    one vmapped batch, which XLA spreads over the cores.
    box_3f_rotate, 1024 chains, 2 cores, side by side under load: 2 devices + chunks
    19.4k chain-steps/s (83 us CPU per chain-step), 1 device + one vmapped batch 10.4k
    (155 us). Not differentiable in reverse mode: gradients use the solver directly.
    """

    def raw(points, normals, mu, wrench, com, f_min, slip, active, params, init):
        return kforce.solve_relaxed(points, normals, mu, wrench, com, f_min, slip, active,
                                    params, iters=iters, cone=cone, planar=planar,
                                    init=init if warm else None)

    f = jax.custom_batching.custom_vmap(raw)

    @f.def_vmap
    def _rule(axis_size, in_batched, *args):
        args = jax.tree.map(
            lambda a, b: a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a))),
            args, tuple(in_batched),
        )
        if any(jax.tree.leaves(in_batched[8])):  # per-problem solver params: plain vmap
            out = jax.vmap(raw)(*args)
            return out, jax.tree.map(lambda _: True, out)
        params = jax.tree.map(lambda a: a[0], args[8])
        probs = (*args[:8], *args[9])
        lead = args[0].shape[:-2]  # (axis_size, ...phases)
        P = math.prod(lead)
        tiles = -(-P // FORCE_TILE)
        pad = tiles * FORCE_TILE - P

        def tile(a, rank):
            tail = a.shape[a.ndim - rank:]
            a = jnp.broadcast_to(a, lead + tail).reshape(P, *tail)
            if pad:
                a = jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)])
            return a.reshape(tiles, FORCE_TILE, *a.shape[1:])

        ranks = (2, 2, 1, 1, 1, 1, 2, 1) + (2,) * len(args[9])
        t = [tile(a, r) for a, r in zip(probs, ranks, strict=True)]
        solve_tiles = jax.vmap(lambda *a: raw(*a[:8], params, tuple(a[8:])))
        ch = FORCE_CHUNK if anneal.cpu_share() else 0
        if ch and tiles > ch and tiles % ch == 0:
            t = [a.reshape(tiles // ch, ch, *a.shape[1:]) for a in t]
            out = lax.map(lambda xs: solve_tiles(*xs), t)
            out = jax.tree.map(lambda a: a.reshape(tiles, *a.shape[2:]), out)
        else:
            out = solve_tiles(*t)
        out = jax.tree.map(lambda a: a.reshape(tiles * FORCE_TILE, *a.shape[2:])[:P]
                           .reshape(*lead, *a.shape[2:]), out)
        return out, jax.tree.map(lambda _: True, out)

    return f


def solve_phases(
    static: Any,
    arr: Any,
    point: Array,
    normal: Array,
    slip: Array,
    sel: slice,
    iters: int,
    init: Any = None,
    smooth: bool = False,
    method: str | None = None,
) -> Any:
    """Relaxed force solve of the phase ends ``sel`` (agents' point/normal/slip (m, k, 3)
    of those phases); returns kforce.RelaxedResult over k + Q contacts (agents, then
    pseudo-agents). ``method``: the solver's method (None = its default; then, and not
    smooth, vmaps fold into the solver's batch, see :func:`_folded_solver`)."""
    fi = force_inputs(static, arr, point, normal, slip, sel)
    args = (fi["points"], fi["normals"], fi["mu"], fi["wrench"], fi["com"], fi["f_min"],
            fi["slip"], fi["active"], arr.force_params)
    planar = static.dim == 2
    if method is None and not smooth:
        warm = init is not None
        f = _folded_solver(int(iters), static.cone, planar, warm)
        return f(*args, tuple(init) if warm else ())
    return kforce.solve_relaxed(
        *args, iters=iters, cone=static.cone, init=init, planar=planar, smooth=smooth,
        **({} if method is None else {"method": method}),
    )


PHASES = slice(1, None)
"""The phase ends 1..n that the energy sums over (phase end 0 is the start state)."""


def _solve(static: Any, arr: Any, cache: EnergyCache, iters: int, init: Any) -> Any:
    """Force solve of phases 1..n of a filled cache."""
    return solve_phases(
        static, arr, cache.point[1:], cache.normal[1:], cache.slip[1:], PHASES, iters, init
    )


class Terms(NamedTuple):
    """Energy terms of one chain: per phase j = 1..n (n,), per agent (k,), scalars."""

    collision: Array  # (n,) c_j in {0, 1}
    equilibrium: Array  # (n,) e_j in {0, 1}
    force: Array  # (n,) sum_i |f_ij|
    changes: Array  # (k,) g_i
    workspace: Array  # (n,) number of agents outside their workspace
    goal: Array  # () sum_i distance to the goal contact
    residual: Array  # (n,) relaxed equilibrium residual
    agent_pair: Array  # (n,) bool fingertip-fingertip clearance < margin
    obstacle: Array  # (n,) bool fingertip penetrates an obstacle
    chart: Array  # (n,) bool a contact left its chart
    ws_excess: Array  # (n,) sum over agents of the workspace violation / fingertip radius


def pair_gap(arr: Any, tip_center: Array, active: Array | None = None) -> Array:
    """Surface-to-surface fingertip gaps (..., k, k) with +inf on the diagonal and for
    pairs with a released agent (active (..., k) == 0) (NaN-free gradients: the zero
    self-distance never enters a square root)."""
    k = arr.radius.shape[0]
    eye = jnp.eye(k, dtype=bool)
    diff = tip_center[..., :, None, :] - tip_center[..., None, :, :]
    sq = jnp.where(eye, 1.0, jnp.sum(diff * diff, axis=-1))
    gap = jnp.sqrt(sq) - arr.radius[:, None] - arr.radius[None, :]
    off = eye
    if active is not None:
        on = active > 0
        off = off | ~(on[..., :, None] & on[..., None, :])
    return jnp.where(off, jnp.inf, gap)


def goal_distance(static: Any, arr: Any, cache: EnergyCache) -> Array:
    """(k,) body-frame distance of each final contact to its goal contact."""
    R = quat_to_mat(arr.obj_quat[-1])
    p_body = (cache.point[-1] - arr.obj_pos[-1]) @ R
    return _safe_norm(p_body - arr.goal_contacts) * arr.has_goal


def terms_from(static: Any, arr: Any, V: Array, cache: EnergyCache, fres: Any) -> Terms:
    """Energy terms from a filled cache and the force result of phases 1..n."""
    pair = jnp.any(pair_gap(arr, cache.tip_center[1:], arr.active[1:]) < arr.margin,
                   axis=(-1, -2))
    obst = jnp.any(cache.obst[1:] < 0.0, axis=-1)
    chart = jnp.any(~cache.valid[1:], axis=-1)
    coll = pair | obst | chart
    equ = ~fres.feasible
    # forces of phases without equilibrium are meaningless (and may be huge): not counted;
    # the force term sums the agents' forces (pseudo-agents' forces come after them)
    fk = fres.forces[..., : static.k, :]
    fmag = jnp.where(fres.feasible, jnp.sum(jnp.linalg.norm(fk, axis=-1), axis=-1), 0.0)
    changes = jnp.sum(V[1:] != V[:-1], axis=0)
    ws = jnp.sum(cache.ws[1:] > 0.0, axis=-1)
    dt = arr.eta0.dtype
    return Terms(
        collision=coll.astype(dt),
        equilibrium=equ.astype(dt),
        force=fmag,
        changes=changes.astype(dt),
        workspace=ws.astype(dt),
        goal=jnp.sum(goal_distance(static, arr, cache)),
        residual=fres.residual,
        agent_pair=pair,
        obstacle=obst,
        chart=chart,
        ws_excess=jnp.sum(cache.ws[1:] / arr.radius, axis=-1),
    )


def combine(arr: Any, t: Terms) -> Array:
    """Weighted sum of the terms (scalar); NaN -> +inf."""
    w = arr.weights
    E = (
        w.Kc * jnp.sum(t.collision)
        + w.Ke * jnp.sum(t.equilibrium)
        + w.Kf * jnp.sum(t.force)
        + w.Kg * jnp.sum(t.changes)
        + w.Kw * (jnp.sum(t.workspace) + jnp.sum(t.ws_excess))
        + w.Kgoal * t.goal
    )
    return jnp.where(jnp.isnan(E), jnp.inf, E)


# ------------------------------------------------------------------------- public API


def energy(static: Any, arr: Any, V: Array) -> tuple[Array, Terms]:
    """E(V) from scratch (cold force solve, ``static.cold_iters``): (scalar, Terms)."""
    cache = full_cache(static, arr, V)
    fres = _solve(static, arr, cache, static.cold_iters, None)
    t = terms_from(static, arr, V, cache, fres)
    return combine(arr, t), t


def block_size(n: int, blocks: int) -> int:
    """Phases per block of the incremental solve: n split into ``blocks`` blocks."""
    return -(-n // max(1, min(blocks, n)))


def _solve_window(static: Any, arr: Any, new: EnergyCache, old: EnergyCache, j: Array):
    """Warm force solve of the phase ends after row j only (phases 1..j keep the cached
    result): blocks of :func:`block_size` phases from the last one back, as many as
    cover j+1..n (a block that would start before phase 1 is clamped and re-solves a
    few earlier phases). One compiled solve of one block size in a ``fori_loop`` with a
    trip count from j: with j shared by all chains (the annealing engine draws one
    phase per step) vmap keeps it a loop, so the work follows the window."""
    n = static.n
    B = block_size(n, static.force_blocks)
    m = (n - jnp.asarray(j, jnp.int32) + B - 1) // B

    def body(b, pf: PhaseForces) -> PhaseForces:
        idx = jnp.maximum(n - (b + 1) * B, 0) + jnp.arange(B)  # force rows (phase - 1)
        fr = solve_phases(static, arr, new.point[idx + 1], new.normal[idx + 1],
                          new.slip[idx + 1], idx + 1, static.warm_iters,
                          (pf.forces[idx], pf.dual[idx]))
        return PhaseForces(pf.forces.at[idx].set(fr.forces), pf.dual.at[idx].set(fr.dual),
                           pf.feasible.at[idx].set(fr.feasible),
                           pf.residual.at[idx].set(fr.residual))

    pf0 = PhaseForces(old.forces, old.dual, old.feasible, old.residual)
    return jax.lax.fori_loop(0, m, body, pf0)


def energy_cached(
    static: Any, arr: Any, V: Array, cache: EnergyCache, changed: Any = None
) -> tuple[Array, EnergyCache]:
    """E(V) reusing the cache of the last accepted state; returns (E, new cache).

    ``changed``: None (recompute every agent, cold force solve with ``cold_iters``) or
    the engine's hint ``(j, i)``: V differs from ``cache.V`` only in agent i's column
    and only in rows >= j (``cache`` must be filled: a hint on a cold cache is wrong).
    Agent i is rolled out again and the phase ends j+1..n (in blocks, see
    :func:`_solve_window`) are re-solved warm-started with ``warm_iters``; earlier
    phases keep their cached forces.
    """
    V = V.astype(jnp.int32)
    if changed is None:
        new = full_cache(static, arr, V)
        fr = _solve(static, arr, new, static.cold_iters, None)
        fres = PhaseForces(fr.forces, fr.dual, fr.feasible, fr.residual)
    else:
        j, a = changed
        a = jnp.asarray(a, jnp.int32)
        new = _set_agent(cache, a, agent_data(static, arr, a, V[:, a]))._replace(V=V)
        fres = _solve_window(static, arr, new, cache, j)
    new = new._replace(forces=fres.forces, dual=fres.dual, feasible=fres.feasible,
                       residual=fres.residual)
    t = terms_from(static, arr, V, new, fres)
    return combine(arr, t), new


def breakdown(static: Any, arr: Any, V: Array, speed: Array | None = None) -> dict[str, Array]:
    """Per-phase report over phase ends 0..n (phase 0 = start state, solved without slip).

    Returns a dict of arrays: energy (), collision, agent_pair, obstacle, chart,
    equilibrium (n+1,) bool; residual, rel_residual, force (n+1,) (agents' forces);
    workspace (n+1,) count; forces (n+1, k, 3) agents' relaxed forces, pseudo_forces
    (n+1, Q, 3); ws_violation, obstacle_gap (n+1, k); min_pair_gap (n+1,); changes (k,);
    goal (k,) distances; and the rollout: uv (n+1, k, d) object chart coordinates, valid
    (n+1, k), point, normal, tip_center, slip (n+1, k, 3), tip_quat (n+1, k, 4).
    """
    cache = full_cache(static, arr, V, speed)
    fall = solve_phases(
        static, arr, cache.point, cache.normal, cache.slip, slice(None), static.cold_iters
    )
    fres = jax.tree.map(lambda x: x[1:], fall)
    t = terms_from(static, arr, V, cache, fres)
    gap = pair_gap(arr, cache.tip_center, arr.active)
    pair = jnp.any(gap < arr.margin, axis=(-1, -2))
    obst = jnp.any(cache.obst < 0.0, axis=-1)
    chart = jnp.any(~cache.valid, axis=-1)
    forces = fall.forces[:, : static.k]
    return dict(
        energy=combine(arr, t),
        collision=pair | obst | chart,
        agent_pair=pair,
        obstacle=obst,
        chart=chart,
        equilibrium=~fall.feasible,
        residual=fall.residual,
        rel_residual=fall.rel_residual,
        force=jnp.sum(jnp.linalg.norm(forces, axis=-1), -1),
        forces=forces,
        pseudo_forces=fall.forces[:, static.k:],
        workspace=jnp.sum(cache.ws > 0.0, axis=-1),
        ws_violation=cache.ws,
        obstacle_gap=cache.obst,
        min_pair_gap=jnp.min(gap, axis=(-1, -2)),
        changes=t.changes,
        goal=goal_distance(static, arr, cache),
        uv=cache.uv,
        valid=cache.valid,
        point=cache.point,
        normal=cache.normal,
        tip_center=cache.tip_center,
        tip_quat=tip_quaternions(static, arr, V, speed),
        slip=cache.slip,
    )


def energy_smooth(
    static: Any, arr: Any, V: Array, *, speed: Array | None = None, iters: int | None = None
) -> Array:
    """Smooth surrogate of E(V) for gradients w.r.t. the continuous arrays (scalar).

    ``speed`` (n, k) in [0, 1] scales each agent's twist in each phase (default ones), so
    gradients with respect to the velocity magnitudes exist; the initial contacts are
    ``arr.eta0``. Indicators become residuals: c_j -> sum over fingertip pairs of
    relu(margin - gap) / margin + sum of relu(-obstacle clearance) / r + number of
    contacts off their chart; e_j -> relaxed equilibrium residual / scale (ADMM force
    solve); the workspace count -> violation distance / r; forces, changes and goal
    distance as in E.
    """
    cache = full_cache(static, arr, V, speed)
    fres = solve_phases(
        static, arr, cache.point[1:], cache.normal[1:], cache.slip[1:], PHASES,
        iters or static.cold_iters, method="admm",
    )
    r = jnp.min(arr.radius)
    gap = pair_gap(arr, cache.tip_center[1:], arr.active[1:])
    gap = jnp.where(jnp.isinf(gap), arr.margin, gap)
    c = 0.5 * jnp.sum(jax.nn.relu(arr.margin - gap), axis=(-1, -2)) / arr.margin
    c = c + jnp.sum(jax.nn.relu(-cache.obst[1:]), axis=-1) / r
    c = c + jnp.sum(1.0 - cache.valid[1:].astype(c.dtype), axis=-1)
    e = fres.rel_residual
    g = jnp.sum(V[1:] != V[:-1], axis=0).astype(c.dtype)
    w = jnp.sum(cache.ws[1:], axis=-1) / r
    fk = jnp.sum(jnp.sqrt(jnp.sum(fres.forces[..., : static.k, :] ** 2, -1) + 1e-12))
    wt = arr.weights
    E = (
        wt.Kc * jnp.sum(c)
        + wt.Ke * jnp.sum(e)
        + wt.Kf * fk
        + wt.Kg * jnp.sum(g)
        + wt.Kw * jnp.sum(w)
        + wt.Kgoal * jnp.sum(goal_distance(static, arr, cache))
    )
    return jnp.where(jnp.isnan(E), jnp.inf, E)


@functools.cache
def _energy_fn_for(static: Any) -> Any:
    def fn(arr: Any, V: Array, aux: EnergyCache, changed: Any = None) -> Any:
        return energy_cached(static, arr, V, aux, changed)

    return fn


def make_energy_fn(static: Any, arr: Any) -> Any:
    """The engine's ``energy_fn(V, aux, changed=None) -> (E, aux)`` for a problem.

    A ``jax.tree_util.Partial`` over the arrays (dynamic) of a function cached per static
    part, so equal problems share one compiled kernel. Use with ``empty_cache`` as aux0.
    """
    return Partial(_energy_fn_for(static), arr)

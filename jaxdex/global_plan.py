"""Global planner (thesis 1.1, 2.1, 2.2, Fig. 5; DESIGN.md 2.7): A* over object poses and
contact sets, with contact relocation and static obstacles as pseudo-agents.

Nodes are (object pose, contact set): the pose lives on a lattice generated from the start
by rotation steps about the goal rotation axis (about z in 2D), translation steps along the
world axes (only when the goal is displaced), "place" moves (translate along -n of a plane
obstacle until the object touches it), "lift" moves (back along +n to the start's
coordinate along n) and a final snap onto the goal pose; the contact set gives, for every
agent, an index into a candidate set of body-frame contact points on the object surface
(:func:`candidate_contacts`; the agents' start contacts come first). Edges:

- motion: the object moves by one lattice step in ``edge_phases`` phases with every agent
  holding its contact (the local plan whose V matrix is all "0": contacts fixed on the
  object, fingertips carried along). Every phase end is checked exactly: fingertips inside
  their workspaces, clear of each other (``margin``) and of obstacles, the object clear of
  obstacles (and not touching them before the last phase), and an exact Clarabel SOC force
  solve (:func:`solve_soc`, the problem of ``jaxdex.force.solve_exact(cone="soc")`` with a
  vectorised set-up) of the agents plus the pseudo-agents finds equilibrium with the
  fingertips' mu scaled by ``mu_margin`` (0.9) less a ``slip_reserve`` and the obstacles'
  by ``pseudo_mu_margin`` (0.5); placing ends, and lifting starts,
  with a static phase at the touching pose where the agents alone hold the object;
- annealed motion (second search stage, only when the search with carried edges finds
  no plan): where carrying the grasp along a lattice move toward the goal fails, the
  edge is the local plan of :mod:`jaxdex.local_plan` (annealing over V with rolling and
  sliding, ``anneal_phases`` phases, then the exact Clarabel re-check of every phase) from
  the node's contacts (agents' ``contact`` set in a scene copy); its final contacts join
  the candidate set, so the next edge starts where this one ended. The annealed edges
  of one expansion are collected and solved together in one batched (vmapped) annealing
  call (``anneal_batch``, default True: :meth:`GlobalPlanner.edge_plans`), else one local
  plan each; at most ``anneal_edges`` per search;
- relocation: agent i releases; the other agents plus the pseudo-agents (object corners or
  support points touching a plane obstacle, with the obstacle's mu) must hold the object
  (exact solve) in a stable hold (:func:`hold_stiffness`; every state is held to this);
  the fingertip retreats along its normal, travels around the object on a path pushed out
  to a clearance (checked densely against the object, obstacles, the other fingertips and
  its workspace) and lands on a candidate contact; the new contact set must
  be in equilibrium again. Static phases first unload the fingertip (in contact, f_min)
  and release it at its contact, and at the landing point touch (released), place (in
  contact, f_min) and load it, so forces change only while nothing moves.

Cost = motion length (|dp| + L |dtheta|, L the object's bounding radius) + ``w_energy`` *
Kf * sum of contact force magnitudes over the edge's phases + ``w_reloc`` * Krel per
relocation; the heuristic |p - p_goal| + L angle(q, q_goal) is admissible and consistent
(each motion edge costs at least its length, the metric obeys the triangle inequality).
``epsilon > 1`` turns A* into weighted A* (faster, cost within epsilon of optimal). The
open list orders f in buckets of half a relocation cost and, inside a bucket, prefers grasps
that can carry further toward the goal (:meth:`GlobalPlanner.potential`); with the
``relocation_top`` pruning of landings this makes the result optimal only up to one bucket
on the pruned graph (exhaustion on the pruned graph is reported as unsolvable).

The result (:class:`GlobalPlan`) carries the per-phase arrays of a local ``Plan`` plus
``obstacle_contacts``, ``subgoals`` and ``relocations``, so :func:`jaxdex.planjson
.plan_to_dict` writes it in the same plan.json format (modes "0", "release", "place" and
the rolling / sliding symbols of annealed edges;
``in_contact`` False and null contact point/normal for a released agent).

Shapes: points/normals (k, 3) world or body; poses: position (3,), quaternion (4,) [w,x,y,z].
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from jaxdex.kernels import shapes
from jaxdex.problem import MU_MARGIN
from jaxdex.scene import quat_to_matrix as quat_matrix

POSE_DECIMALS = 7  # node keys: positions rounded to 0.1 um, quaternions to 1e-7
TOUCH_TOL = 1e-6  # m: an object feature point this close to a plane touches it
LIGHT_WEIGHT = 100.0  # objective weight of a fingertip unloading before release / after landing


# ----------------------------------------------------------------------------- rotations


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions [w, x, y, z] (4,)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def quat_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Unit quaternion (4,) of a rotation by ``angle`` about ``axis`` (3,)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * a])


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle (rad, in [0, pi]) between two orientations."""
    d = abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return 2.0 * math.acos(min(1.0, d))


def slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation from a to b at fraction t (shortest arc)."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    d = float(a @ b)
    if d < 0:
        b, d = -b, -d
    if d > 1 - 1e-12:
        q = a + t * (b - a)
    else:
        th = math.acos(min(d, 1.0))
        q = (math.sin((1 - t) * th) * a + math.sin(t * th) * b) / math.sin(th)
    return q / np.linalg.norm(q)


def _canon(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float) / np.linalg.norm(q)
    for v in q:  # sign convention: first non-negligible component positive
        if abs(v) > 1e-9:
            return q if v > 0 else -q
    return q


@dataclass(frozen=True)
class Pose:
    """Object pose: position (3,), unit quaternion (4,) [w, x, y, z]."""

    position: np.ndarray
    quaternion: np.ndarray

    def key(self) -> tuple:
        p = np.round(np.asarray(self.position, float), POSE_DECIMALS) + 0.0
        q = np.round(_canon(self.quaternion), POSE_DECIMALS) + 0.0
        return tuple(p.tolist()) + tuple(q.tolist())

    def R(self) -> np.ndarray:
        return quat_matrix(self.quaternion)

    def world(self, p_body: np.ndarray) -> np.ndarray:
        """Body-frame points (..., 3) to world."""
        return np.asarray(p_body, float) @ self.R().T + self.position

    def body(self, p_world: np.ndarray) -> np.ndarray:
        """World points (..., 3) to the body frame."""
        return (np.asarray(p_world, float) - self.position) @ self.R()


def interpolate(a: Pose, b: Pose, t: float) -> Pose:
    """Pose at fraction t of the straight (lerp + slerp) motion a -> b."""
    return Pose(a.position + t * (b.position - a.position), slerp(a.quaternion, b.quaternion, t))


# ----------------------------------------------------------------------------- options, result


@dataclass(frozen=True)
class GlobalOptions:
    """Settings of the global planner (None = derived from the scene).

    rot_step (rad): lattice rotation step (default: the goal angle split into steps of at
    most ``max_rot_step``); trans_step (m): translation step (default: the bounding radius);
    edge_phases: phases per motion edge; grid: candidate contact points per face side
    (boxes, rectangles) or rays (other shapes, ``grid**2`` in 3D, ``4*grid`` in 2D), over
    the fraction ``extent`` of each half side;
    relocation / obstacles_as_contacts: the two extensions (off = ablation);
    relocation_top: feasible landings kept per agent and node, best first by a lookahead
    rank (how many greedy steps toward the goal keep the fingertip in its workspace);
    None keeps all (complete on the lattice, but the search grows quickly);
    clearance (m): fingertip clearance while travelling (default 0.5 radius);
    w_energy, w_reloc: cost weights (metres per energy unit; metres per relocation,
    times the scene's Krel); epsilon: heuristic inflation (1 = A*);
    max_expansions, time_limit_s: search budget (then the task is reported unsolvable);
    anneal_edges: most annealed motion edges per search (0 = carried edges only); when the
    search with carried edges only finds no plan, it is rerun with annealed edges, tried on
    a lattice move toward the goal when carrying the grasp fails, each one local plan
    (``jaxdex.local_plan.plan``, ``anneal_chains`` x ``anneal_steps``, ``anneal_phases``
    phases per edge, None = the scene's) whose agents roll / slide; its final contacts
    become new candidates (chained edges). All annealed edges share one compiled kernel.
    anneal_batch (default True): the annealed edges of one expansion are solved in
    vmapped annealing calls of ``anneal_bucket`` edges each (:meth:`GlobalPlanner
    .annealed_edges`: the per-edge problems stacked along a leading axis, one compiled
    batch size per search), the edges left over (fewer than a bucket) one
    ``local_plan.plan`` call each, so a batch is never padded; False: one call per edge.
    Measured (benchmarks/results/global_plan.anneal_batch.md, 4 edges x 64 chains x 150
    steps, steady state, shared 2-core machine at load 10): batched 4.97 CPU s / 15.1 s
    wall vs one at a time 5.75 / 18.5 (1.16x CPU); session 3's 0.19x (per-edge keys,
    before the tiled force solve) is not reproduced; per-edge keys now cost 7.1 CPU s.
    anneal_shared_key: one run key for the edges of a batch (see ``_batched_anneal``).
    mu_margin: friction margin of the exact force solves: every contact of a state (all
    resting: agents and pseudo-agents) uses mu * mu_margin (``jaxdex.problem.MU_MARGIN``,
    as the local planner's rolling / resting contacts), so planned forces keep a slip
    margin; pseudo_mu_margin (0.5; None = mu_margin): the margin of the obstacle contacts,
    which are passive: their force is whatever the fingertips' errors leave, so a wall
    hold planned at 0.9 mu slipped in the physics check (planar_wall, session 4: 0/10);
    slip_reserve (0.1 N): every fingertip contact also keeps |f_t| <= mu' f_n - reserve,
    an absolute reserve for the check's position-driven tips, whose tangential force is
    the planned one plus kt (c - x) (kt = 300 N/m: 0.3 mm of tracking error is 0.09 N,
    the whole friction of a lightly pressed tip; planar_wall failed after its last lift,
    a 0.12 N pinch at 0.87 mu); load_transfer: load changes happen in static phases
    (nothing moves; ``jaxdex.timing`` gives each a dwell) between two equilibria: a
    place edge ends, and a lift edge starts, with a phase at the touching pose in which
    the agents alone hold the object, so the grip is never lighter than the air needs
    while the object is off the surface;
    a relocation starts with an unload phase (the fingertip still in contact, passing its
    load to the others down to f_min: :meth:`GlobalPlanner.evaluate` ``light``), then a
    release phase at the contact (the other contacts hold), and lands through a touch
    phase (at the landing point, still released), a place phase (in contact, f_min) and
    a load phase (its share), so no force vanishes or appears while a fingertip moves and
    a release or landing changes a force by as little as the other contacts allow (f_min
    where they can take the whole load; relocation_gait's off-centre landings keep 0.8 N:
    the top / bottom pinch cannot resist a push that misses the axis); ``jaxdex.timing``
    gives each of these static load changes a dwell.
    stability: every state must also be a stable hold (:func:`hold_stiffness`): the
    smallest stiffness of the motions that the sticking contacts leave free (rotation
    about the line through two contacts, about a single contact) must be at least
    ``stability`` * |m g| * L; e.g. a two-finger pinch must pass above the centre of mass
    by 0.05 L. Negative: off (equilibrium only, the session-3 planner). torsion: a top /
    bottom fingertip pinch on the vertical through the centre of mass (:func:`spin_held`),
    whose only free motion is the spin about that line (neutral: gravity does no work on
    it), counts as held: soft fingertips' torsional friction locks the spin (the physics
    check models it, condim 4, 2 mm patch); no other hold relies on torsion.
    """

    rot_step: float | None = None
    max_rot_step: float = math.radians(30.0)
    trans_step: float | None = None
    edge_phases: int = 2
    grid: int = 3
    extent: float = 0.75
    relocation: bool = True
    relocation_top: int | None = 3
    obstacles_as_contacts: bool = True
    clearance: float | None = None
    w_energy: float = 0.01
    w_reloc: float = 0.01
    epsilon: float = 1.0
    max_expansions: int = 20000
    time_limit_s: float = 600.0
    margin: float | None = None
    anneal_edges: int = 6
    anneal_chains: int = 128
    anneal_steps: int = 300
    anneal_phases: int | None = 8
    mu_margin: float = MU_MARGIN
    pseudo_mu_margin: float | None = 0.5
    slip_reserve: float = 0.1
    load_transfer: bool = True
    anneal_batch: bool = True
    anneal_bucket: int = 4
    anneal_shared_key: bool = True
    stability: float = 0.05
    torsion: bool = True


@dataclass
class GlobalPlan:
    """Result of :func:`plan` (P phases incl. phase 0 = start, k agents; numpy).

    Same per-phase fields as ``local_plan.Plan`` (modes (P-1, k) str, times (P,),
    object_position (P, 3), object_quaternion (P, 4), contact_point / normal /
    tip_center / forces (P, k, 3) (NaN contact for a released agent), in_contact (P, k),
    phase_ok (P,)), plus obstacle_contacts (per phase, list of dicts), subgoals (list of
    dicts: pose, contacts, kind of the edge that reaches it), relocations (list of dicts),
    stats (search statistics) and reason (why it failed, "" when feasible).
    """

    scene: Any
    seed: int
    feasible: bool
    energy: float
    modes: np.ndarray
    times: np.ndarray
    object_position: np.ndarray
    object_quaternion: np.ndarray
    contact_point: np.ndarray
    normal: np.ndarray
    tip_center: np.ndarray
    in_contact: np.ndarray
    forces: np.ndarray
    phase_ok: np.ndarray
    obstacle_contacts: list
    subgoals: list
    relocations: list
    stats: dict
    terms: dict = field(default_factory=dict)
    reason: str = ""
    goal_reached: bool = True
    config: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- geometry


def _obj_dict(scene: Any) -> dict:
    d = {"shape": str(scene.object.shape)}
    for k, v in dict(scene.object.size).items():
        d[k] = np.asarray(v, float).tolist() if np.ndim(v) else float(v)
    return d


def _sdf(obj: dict, p: np.ndarray) -> float:
    from jaxdex.validate import sdf

    return sdf(obj, p)


def _sdf_many(obj: dict, P: np.ndarray) -> np.ndarray:
    """Vectorised signed distance of body points (S, 3) (validate.sdf for other shapes)."""
    shape = obj["shape"]
    if shape in ("sphere", "disk"):
        q = P if shape == "sphere" else P[:, :2]
        return np.linalg.norm(q, axis=-1) - float(obj["radius"])
    if shape == "box":
        return _box_sdf(np.asarray(obj["half_extents"], float), P)
    if shape == "rectangle":
        h = np.asarray(obj["half_extents"], float)[:2]
        cr = float(obj.get("corner_radius", 0.0) or 0.0)
        return _box_sdf(h - cr, P[:, :2]) - cr
    return np.array([_sdf(obj, p) for p in P])


def _outward(scene: Any, p_body: np.ndarray) -> np.ndarray:
    n = np.asarray(shapes.normal(scene.object.shape, scene.object.size, np.asarray(p_body)),
                   float)
    n3 = np.zeros(3)
    n3[: n.shape[-1]] = n[:3]
    return n3 / np.linalg.norm(n3)


def _ray_point(scene: Any, d: np.ndarray) -> np.ndarray:
    """Surface point along the body-frame ray t * d (bisection on the implicit function)."""
    shape, size = scene.object.shape, scene.object.size
    lo, hi = 0.0, 2.0 * float(shapes.bounding_radius(shape, size))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if float(shapes.implicit(shape, size, mid * d)) < 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) * d


def candidate_contacts(scene: Any, grid: int = 3, extent: float = 0.75
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Candidate contact points (C, 3) on the object (body frame) and outward normals (C, 3).

    The first k candidates are the agents' start contacts. Boxes / rectangles: a
    ``grid`` x ``grid`` (3D) or ``grid + 2`` (2D) grid inside every face, spanning the
    fraction ``extent`` of each half side; other shapes: points along ``grid**2`` (3D) or ``4 grid``
    (2D) rays.
    """
    shape, size = scene.object.shape, scene.object.size
    pts = [np.asarray(a.contact, float) for a in scene.agents]
    fr = np.linspace(-extent, extent, grid) if grid > 1 else np.zeros(1)
    if shape == "box":
        h = np.asarray(size["half_extents"], float)
        for ax in range(3):
            o1, o2 = [a for a in range(3) if a != ax]
            for s in (1.0, -1.0):
                for u in fr:
                    for v in fr:
                        p = np.zeros(3)
                        p[ax], p[o1], p[o2] = s * h[ax], u * h[o1], v * h[o2]
                        pts.append(p)
    elif shape == "rectangle":
        h = np.asarray(size["half_extents"], float)[:2]
        rc = float(size.get("corner_radius", 0.0))
        fr2 = np.linspace(-extent, extent, max(grid, 2) + 2)
        for ax in range(2):
            o = 1 - ax
            for s in (1.0, -1.0):
                for u in fr2:
                    p = np.zeros(3)
                    p[ax], p[o] = s * h[ax], u * (h[o] - rc)
                    pts.append(p)
    elif scene.dim == 2:
        for th in np.linspace(0, 2 * np.pi, 4 * grid, endpoint=False):
            pts.append(_ray_point(scene, np.array([math.cos(th), math.sin(th), 0.0])))
    else:
        m = grid * grid
        for i in range(m):  # Fibonacci sphere
            z = 1 - 2 * (i + 0.5) / m
            th = math.pi * (3 - math.sqrt(5)) * i
            rr = math.sqrt(max(0.0, 1 - z * z))
            pts.append(_ray_point(scene, np.array([rr * math.cos(th), rr * math.sin(th), z])))
    k = len(scene.agents)
    keep = pts[:k] + [p for p in pts[k:] if min(np.linalg.norm(p - q) for q in pts[:k]) > 1e-6]
    P = np.stack(keep)
    N = np.stack([_outward(scene, p) for p in P])
    return P, N


def feature_points(scene: Any) -> np.ndarray:
    """Body-frame points (F, 3) where a convex object first touches a plane (corners of
    boxes and rectangles, rims of cylinders); smooth shapes return their candidate set."""
    shape, size = scene.object.shape, scene.object.size
    if shape == "box":
        h = np.asarray(size["half_extents"], float)
        return np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1) for sy in (-1, 1)
                         for sz in (-1, 1)])
    if shape == "rectangle":
        h = np.asarray(size["half_extents"], float)[:2]
        rc = float(size.get("corner_radius", 0.0))
        out = []
        for sx in (-1, 1):
            for sy in (-1, 1):
                out.append([sx * (h[0] - rc), sy * h[1], 0.0])
                if rc > 0:
                    out.append([sx * h[0], sy * (h[1] - rc), 0.0])
        return np.asarray(out, float)
    if shape == "cylinder":
        r, hl = float(size["radius"]), float(size["half_length"])
        th = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        return np.array([[r * math.cos(t), r * math.sin(t), s * hl] for t in th for s in (-1, 1)])
    return candidate_contacts(scene, 6)[0]


def _support_gap(scene: Any, pose: Pose, point: np.ndarray, normal: np.ndarray) -> float:
    """Distance of the object's lowest point above a plane (point, unit normal); < 0 sinks."""
    d_body = pose.R().T @ (-normal)
    sup = float(shapes.support(scene.object.shape, scene.object.size, d_body))
    return float(normal @ (pose.position - point)) - sup


def _box_sdf(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.abs(p) - h
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)


def _obstacle_distance(ob: Any, c: np.ndarray) -> np.ndarray:
    """Signed distance of world points c (..., 3) to a plane (half-space) or box obstacle."""
    if ob.shape == "plane":
        n = np.asarray(ob.normal, float)
        return (c - np.asarray(ob.point, float)) @ (n / np.linalg.norm(n))
    R = quat_matrix(ob.quaternion)
    return _box_sdf(np.asarray(ob.half_extents, float), (c - np.asarray(ob.position)) @ R)


def _ws_excess(ws: Any, c: np.ndarray) -> float:
    if ws is None:
        return 0.0
    d = c - np.asarray(ws.center, float)
    if ws.shape == "sphere":
        return float(np.linalg.norm(d) - float(ws.radius))
    return float(np.linalg.norm(np.maximum(np.abs(d) - np.asarray(ws.half_extents, float), 0)))


# ----------------------------------------------------------------------------- force solve


@dataclass(frozen=True)
class _Forces:
    feasible: bool
    forces: np.ndarray  # (m, 3)
    total: float


def solve_soc(points: np.ndarray, normals: np.ndarray, mu: np.ndarray, f_min: np.ndarray,
              wrench: np.ndarray, com: np.ndarray, planar: bool = False,
              weights: np.ndarray | None = None,
              reserve: np.ndarray | None = None) -> _Forces:
    """Minimum sum of force magnitudes holding the object (exact friction cones, Clarabel).

    points, normals (m, 3) world (normals unit, into the object); mu, f_min (m,); wrench
    (6,) external [force, torque about com]; planar: forces stay in z = 0; weights (m,)
    of the magnitudes in the objective (default 1; a large weight makes that contact
    carry as little as the others allow, e.g. a fingertip about to release); reserve (m,)
    N of friction kept in hand: |f_t| <= mu f_n - reserve (default 0). The problem
    as ``jaxdex.force.solve_exact(cone="soc")``, set up with vectorised numpy (that one
    spends most of its time in Python set-up; the search solves thousands of states).
    """
    import clarabel
    from scipy import sparse

    P = np.asarray(points, float).reshape(-1, 3)
    m = P.shape[0]
    N = np.asarray(normals, float).reshape(m, 3)
    if m == 0:
        return _Forces(bool(np.linalg.norm(wrench) < 1e-12), np.zeros((0, 3)), 0.0)
    h = np.where((np.abs(N[:, 2]) < 0.9)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    T1 = np.cross(h, N)
    T1 /= np.linalg.norm(T1, axis=1, keepdims=True)
    T2 = np.cross(N, T1)
    nv = 4 * m  # f (3m) then t (m)
    r = P - np.asarray(com, float)
    G = np.zeros((6, nv))
    for i in range(m):
        G[0:3, 3 * i: 3 * i + 3] = np.eye(3)
        x, y, z = r[i]
        G[3:6, 3 * i: 3 * i + 3] = [[0, -z, y], [z, 0, -x], [-y, x, 0]]
    rows, b, cones = [G], [-np.asarray(wrench, float)], [clarabel.ZeroConeT(6)]
    if planar:
        Z = np.zeros((m, nv))
        Z[np.arange(m), 3 * np.arange(m) + 2] = 1.0
        rows.append(Z)
        b.append(np.zeros(m))
        cones[0] = clarabel.ZeroConeT(6 + m)
    A_nn = np.zeros((m, nv))
    for i in range(m):
        A_nn[i, 3 * i: 3 * i + 3] = -N[i]
    rows.append(A_nn)
    b.append(-np.asarray(f_min, float))
    cones.append(clarabel.NonnegativeConeT(m))
    mu = np.asarray(mu, float)
    for i in range(m):
        A = np.zeros((3, nv))
        A[0, 3 * i: 3 * i + 3] = -mu[i] * N[i]
        A[1, 3 * i: 3 * i + 3] = -T1[i]
        A[2, 3 * i: 3 * i + 3] = -T2[i]
        rows.append(A)
        b.append(np.array([0.0 if reserve is None else -float(reserve[i]), 0.0, 0.0]))
        cones.append(clarabel.SecondOrderConeT(3))
    for i in range(m):
        A = np.zeros((4, nv))
        A[0, 3 * m + i] = -1.0
        A[1:, 3 * i: 3 * i + 3] = -np.eye(3)
        rows.append(A)
        b.append(np.zeros(4))
        cones.append(clarabel.SecondOrderConeT(4))
    A = sparse.csc_matrix(np.concatenate(rows))
    q = np.concatenate([np.zeros(3 * m), np.ones(m) if weights is None
                        else np.asarray(weights, float).reshape(m)])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    sol = clarabel.DefaultSolver(sparse.csc_matrix((nv, nv)), q, A, np.concatenate(b), cones,
                                 settings).solve()
    status = str(sol.status).split(".")[-1]
    if status not in ("Solved", "AlmostSolved"):
        return _Forces(False, np.zeros((m, 3)), math.inf)
    F = np.asarray(sol.x, float)[: 3 * m].reshape(m, 3)
    return _Forces(True, F, float(np.linalg.norm(F, axis=1).sum()))


def hold_stiffness(points: np.ndarray, normals: np.ndarray, forces: np.ndarray,
                   radii: np.ndarray, com: np.ndarray, force_ext: np.ndarray,
                   planar: bool = False) -> float:
    """Smallest second-order stiffness (N m / rad^2) of a quasi-static hold against the
    small motions its sticking point contacts leave free; inf when they leave none.

    points, normals (m, 3) world (normals into the object), forces (m, 3) on the object,
    radii (m,) contact curvature radii (fingertip radius, 0 for an object corner on a
    plane), com (3,), force_ext (3,) the constant external force (m g + extra) at the com.
    The free motions are the null space of the sticking constraints v + w x (p_i - com)
    = 0 (in the plane: vx, vy, wz); with one or two contacts they are rotations theta about
    an axis through p_1, and the energy to second order is theta^T H theta / 2 with
    H = (F.r) I - (F r^T + r F^T) / 2 (r = com - p_1: the external force's work) plus
    sum_i f_n,i rho_i (I - n_i n_i^T) (rolling on a fingertip of radius rho lifts the
    object against the contact force: a board on a ball is stable when its centre of mass
    lies less than rho above the contact). Negative: unstable (an inverted pendulum, e.g.
    two contacts on a line below the centre of mass); 0: neutral; -inf: not held at all
    (no contact, or free translations).
    """
    P = np.asarray(points, float).reshape(-1, 3)
    m = len(P)
    if m == 0:
        return -math.inf
    c = np.asarray(com, float)
    A = np.zeros((3 * m, 6))
    for i in range(m):
        x, y, z = P[i] - c
        A[3 * i: 3 * i + 3, :3] = np.eye(3)
        A[3 * i: 3 * i + 3, 3:] = [[0, z, -y], [-z, 0, x], [y, -x, 0]]  # -[p - c]x
    dofs = [0, 1, 5] if planar else list(range(6))
    rows = [r for r in range(3 * m) if not planar or r % 3 < 2]
    As = A[np.ix_(rows, dofs)]
    _, sv, Vt = np.linalg.svd(As)
    rank = int(np.sum(sv > 1e-9 * max(1.0, float(sv[0]) if sv.size else 1.0)))
    null = Vt[rank:].T  # (len(dofs), d)
    if null.shape[1] == 0:
        return math.inf
    full = np.zeros((6, null.shape[1]))
    full[dofs] = null
    Om = full[3:]  # rotation parts of the free twists
    if np.linalg.matrix_rank(Om, tol=1e-9) < null.shape[1]:
        return -math.inf  # a free translation: not held
    F = np.asarray(force_ext, float)
    r = c - P[0]
    H = float(F @ r) * np.eye(3) - 0.5 * (np.outer(F, r) + np.outer(r, F))
    N = np.asarray(normals, float).reshape(m, 3)
    fn = np.maximum(np.sum(np.asarray(forces, float).reshape(m, 3) * N, axis=1), 0.0)
    for i in range(m):
        H += fn[i] * float(radii[i]) * (np.eye(3) - np.outer(N[i], N[i]))
    Q, _ = np.linalg.qr(Om)
    return float(np.linalg.eigvalsh(Q.T @ H @ Q).min())


def spin_held(points: np.ndarray, normals: np.ndarray, com: np.ndarray,
              force_ext: np.ndarray, tol: float = 1e-6) -> bool:
    """Whether a hold's only free motion is a spin that gravity cannot drive and soft
    fingertips' torsional friction resists: all contacts (>= 2) on one line through the
    centre of mass along the external force, every normal along that line (a top / bottom
    pinch on a vertical axis through the centre of mass). The spin about that line leaves
    the potential energy unchanged at every angle (stiffness 0, not negative: nothing has
    to be resisted at rest), and each contact's torsional friction (up to (2/3) mu a f_n
    on a patch of radius a, as the physics check's condim-4 fingertips) locks it.

    points, normals (m, 3) world; com (3,); force_ext (3,). tol: m and rad.
    """
    P = np.asarray(points, float).reshape(-1, 3)
    if len(P) < 2:
        return False
    g = np.asarray(force_ext, float)
    if np.linalg.norm(g) < 1e-12:
        return False
    a = g / np.linalg.norm(g)
    r = P - np.asarray(com, float)
    off = r - np.outer(r @ a, a)  # distance of each contact from the vertical com line
    par = np.cross(np.asarray(normals, float).reshape(-1, 3), a)
    return bool(np.all(np.linalg.norm(off, axis=1) < tol)
                and np.all(np.linalg.norm(par, axis=1) < tol))


# ----------------------------------------------------------------------------- the planner


@dataclass
class _Eval:
    ok: bool
    forces: np.ndarray  # (k, 3) agent forces (zero for released)
    obstacle_contacts: list  # dicts obstacle, mu, point, normal, force
    total: float
    why: str = ""


class GlobalPlanner:
    """A* over (pose, contact set); see the module docstring. Build once per scene/options."""

    def __init__(self, scene: Any, options: GlobalOptions | None = None, seed: int = 0) -> None:
        self.scene = scene
        self.seed = int(seed)
        self.opt = options or GlobalOptions()
        self.dim = int(scene.dim)
        self.k = len(scene.agents)
        self.obj = _obj_dict(scene)
        self.L = float(shapes.bounding_radius(scene.object.shape, scene.object.size))
        self.cand, self.cand_n = candidate_contacts(scene, self.opt.grid, self.opt.extent)
        self.n_cand0 = len(self.cand)  # landings of relocations use only the lattice set
        self.features = feature_points(scene)
        self.radius = np.array([float(a.radius) for a in scene.agents])
        self.mu = np.array([float(a.mu) for a in scene.agents])
        self.f_min = np.array([float(a.f_min) for a in scene.agents])
        self.margin = (0.05 * float(self.radius.min()) if self.opt.margin is None
                       else float(self.opt.margin))
        self.clear = (0.5 * float(self.radius.min()) if self.opt.clearance is None
                      else float(self.opt.clearance))
        g = np.asarray(scene.gravity, float)
        ext = np.asarray(scene.external_wrench, float)
        self.wrench = np.concatenate([float(scene.object.mass) * g + ext[:3], ext[3:]])
        self.com_body = np.asarray(scene.object.com, float)
        self.Kf = float(scene.planner.Kf)
        self.Krel = float(scene.planner.Krel)
        self.phase_time = float(scene.planner.phase_time)
        t = scene.task
        self.start = Pose(np.asarray(t.start.position, float), _canon(t.start.quaternion))
        goal = t.goal if t.goal is not None else t.start
        self.goal = Pose(np.asarray(goal.position, float), _canon(goal.quaternion))
        self.planes = [o for o in scene.obstacles if o.shape == "plane"]
        self._cache: dict = {}
        self._ahead: dict = {}
        self._build_moves()
        self.stats = {"expansions": 0, "generated": 0, "force_solves": 0,
                      "motion_edges": 0, "relocation_edges": 0, "pruned": 0,
                      "annealed_tried": 0, "annealed_ok": 0, "anneal_s": 0.0}

    # -- lattice --------------------------------------------------------------------

    def _build_moves(self) -> None:
        o = self.opt
        dq = quat_mul(self.goal.quaternion, np.array([1, -1, -1, -1.0]) * self.start.quaternion)
        ang = quat_angle(self.start.quaternion, self.goal.quaternion)
        if self.dim == 2:
            axis = np.array([0.0, 0.0, 1.0 if dq[3] * dq[0] >= 0 else -1.0])
        elif ang > 1e-9:
            axis = _canon(dq)[1:] / max(np.linalg.norm(_canon(dq)[1:]), 1e-12)
        else:
            axis = np.array([0.0, 0.0, 1.0])
        if o.rot_step is not None:
            step = float(o.rot_step)
        elif ang > 1e-9:
            step = ang / math.ceil(ang / o.max_rot_step - 1e-9)
        else:
            step = o.max_rot_step
        self.rot_axis, self.rot_step = axis, step
        self.trans_step = self.L if o.trans_step is None else float(o.trans_step)
        self.moves: list[tuple[str, Any]] = [("rot", +1), ("rot", -1)]
        disp = self.goal.position - self.start.position
        if np.linalg.norm(disp) > 1e-9:
            for ax in range(self.dim):
                self.moves += [("trans", (ax, +1)), ("trans", (ax, -1))]
        for i, _ in enumerate(self.planes):
            self.moves += [("place", i), ("lift", i)]

    def metric(self, a: Pose, b: Pose) -> float:
        """Motion length |dp| + L * angle (m)."""
        return float(np.linalg.norm(a.position - b.position)) + self.L * quat_angle(
            a.quaternion, b.quaternion)

    def heuristic(self, p: Pose) -> float:
        return self.metric(p, self.goal)

    def _move(self, p: Pose, move: tuple[str, Any]) -> Pose | None:
        kind, arg = move
        if kind == "rot":
            q = quat_mul(quat_axis_angle(self.rot_axis, arg * self.rot_step), p.quaternion)
            return Pose(p.position.copy(), _canon(q))
        if kind == "trans":
            ax, s = arg
            pos = p.position.copy()
            pos[ax] += s * self.trans_step
            return Pose(pos, p.quaternion)
        pl = self.planes[arg]
        n = np.asarray(pl.normal, float) / np.linalg.norm(pl.normal)
        gap = _support_gap(self.scene, p, np.asarray(pl.point, float), n)
        if kind == "place":
            if gap <= TOUCH_TOL:
                return None
            return Pose(p.position - gap * n, p.quaternion)
        # lift: back along +n to the start's coordinate along n (or one step)
        if gap > TOUCH_TOL:
            return None
        h = float((self.start.position - p.position) @ n)
        if h < 1e-4 or _support_gap(self.scene, Pose(p.position + h * n, p.quaternion),
                                    np.asarray(pl.point, float), n) <= TOUCH_TOL:
            h = self.trans_step
        return Pose(p.position + h * n, p.quaternion)

    # -- contacts and states --------------------------------------------------------

    def pseudo_contacts(self, pose: Pose) -> list[dict]:
        """Obstacle contacts (pseudo-agents) of the object at ``pose``: point, normal (into
        the object), mu, obstacle name (empty when ``obstacles_as_contacts`` is off)."""
        if not self.opt.obstacles_as_contacts:
            return []
        out = []
        W = pose.world(self.features)
        for pl in self.planes:
            n = np.asarray(pl.normal, float) / np.linalg.norm(pl.normal)
            d = (W - np.asarray(pl.point, float)) @ n
            for j in np.nonzero(np.abs(d) <= TOUCH_TOL)[0]:
                p = W[j] - d[j] * n
                out.append({"obstacle": str(pl.name), "mu": float(pl.mu), "point": p,
                            "normal": n.copy()})
        return out

    def touching(self, pose: Pose) -> bool:
        for pl in self.planes:
            n = np.asarray(pl.normal, float) / np.linalg.norm(pl.normal)
            if _support_gap(self.scene, pose, np.asarray(pl.point, float), n) <= TOUCH_TOL:
                return True
        return False

    def object_clear(self, pose: Pose) -> bool:
        """The object does not sink into any obstacle (planes exactly, boxes by samples)."""
        for ob in self.scene.obstacles:
            if ob.shape == "plane":
                n = np.asarray(ob.normal, float) / np.linalg.norm(ob.normal)
                if _support_gap(self.scene, pose, np.asarray(ob.point, float), n) < -1e-7:
                    return False
            else:
                pts = pose.world(np.concatenate([self.features, self.cand]))
                if np.any(_obstacle_distance(ob, pts) < -1e-7):
                    return False
        return True

    def agent_world(self, pose: Pose, contacts: tuple) -> tuple[np.ndarray, ...]:
        """World contact points, inward normals and fingertip centres (k, 3) of a contact set."""
        idx = np.asarray(contacts, int)
        R = pose.R()
        p = pose.world(self.cand[idx])
        n_out = self.cand_n[idx] @ R.T
        c = p + self.radius[:, None] * n_out
        return p, -n_out, c

    def _geometry_ok(self, pose: Pose, centers: np.ndarray, which: np.ndarray) -> str:
        """'' if the fingertips ``which`` at ``centers`` (k, 3) are fine, else the reason."""
        sc = self.scene
        for i in np.nonzero(which)[0]:
            if _ws_excess(sc.agents[i].workspace, centers[i]) > 1e-9:
                return f"workspace {sc.agents[i].name}"
            for ob in sc.obstacles:
                if float(_obstacle_distance(ob, centers[i][None])[0]) < self.radius[i] - 1e-9:
                    return f"obstacle {ob.name}"
        for i in range(self.k):
            for j in range(i + 1, self.k):
                gap = np.linalg.norm(centers[i] - centers[j]) - self.radius[i] - self.radius[j]
                if gap < self.margin:
                    return "agents"
        return ""

    def evaluate(self, pose: Pose, contacts: tuple, active: tuple | None = None,
                 centers: np.ndarray | None = None, pseudo: bool = True,
                 light: int = -1) -> _Eval:
        """Geometry and exact equilibrium of a static state (cached); ``pseudo`` False:
        the agents alone hold the object (obstacle contacts carry no load); ``light``:
        an agent that stays in contact but carries as little as the others allow (weight
        ``LIGHT_WEIGHT`` in the force objective: the state just before it releases, or
        just after it lands)."""
        act = np.ones(self.k, bool) if active is None else np.asarray(active, bool)
        key = (pose.key(), tuple(contacts), tuple(act.tolist()),
               None if centers is None else np.round(centers, 9).tobytes(), pseudo, light)
        if key in self._cache:
            return self._cache[key]
        p, n, c = self.agent_world(pose, contacts)
        if centers is not None:
            c = np.where(act[:, None], c, centers)
        why = "" if self.object_clear(pose) else "object penetrates an obstacle"
        why = why or self._geometry_ok(pose, c, np.ones(self.k, bool))
        k = self.k
        if why:
            res = _Eval(False, np.zeros((k, 3)), [], math.inf, why)
        else:
            ps = self.pseudo_contacts(pose) if pseudo else []
            ai = np.nonzero(act)[0]
            P = np.concatenate([p[ai], np.array([q["point"] for q in ps]).reshape(-1, 3)])
            N = np.concatenate([n[ai], np.array([q["normal"] for q in ps]).reshape(-1, 3)])
            pm = self.opt.mu_margin if self.opt.pseudo_mu_margin is None \
                else self.opt.pseudo_mu_margin
            mu = np.concatenate([self.opt.mu_margin * self.mu[ai],
                                 [pm * q["mu"] for q in ps]])
            fmin = np.concatenate([self.f_min[ai], np.zeros(len(ps))])
            com = pose.world(self.com_body)
            self.stats["force_solves"] += 1
            wts = None
            if light >= 0:
                wts = np.ones(len(P))
                wts[: len(ai)][ai == light] = LIGHT_WEIGHT
            res = np.concatenate([np.full(len(ai), self.opt.slip_reserve), np.zeros(len(ps))])
            r = solve_soc(P, N, mu, fmin, self.wrench, com, planar=self.dim == 2, weights=wts,
                          reserve=res)
            F = np.zeros((k, 3))
            oc = []
            if r.feasible:
                F[ai] = r.forces[: len(ai)]
                for q, f in zip(ps, r.forces[len(ai):], strict=True):
                    oc.append({**q, "force": np.asarray(f, float)})
            why = "" if r.feasible else "no equilibrium"
            if r.feasible and self.opt.stability >= 0:
                on = np.linalg.norm(r.forces, axis=1) > 1e-6
                on[: len(ai)] = True  # agents press with at least f_min
                rad = np.concatenate([self.radius[ai], np.zeros(len(ps))])
                kmin = hold_stiffness(P[on], N[on], r.forces[on], rad[on], com,
                                      self.wrench[:3], planar=self.dim == 2)
                if (self.opt.torsion and self.dim == 3 and not ps
                        and spin_held(P[on], N[on], com, self.wrench[:3])):
                    kmin = math.inf  # soft fingertips' torsional friction holds the spin
                if kmin < self.opt.stability * float(np.linalg.norm(self.wrench[:3])) * self.L:
                    why = "unstable hold"
                    self.stats["unstable"] = self.stats.get("unstable", 0) + 1
            res = _Eval(not why, F, oc, float(r.total) if not why else math.inf, why)
        self._cache[key] = res
        return res

    # -- edges ----------------------------------------------------------------------

    def _clear_path(self, a: Pose, b: Pose) -> bool:
        """The object moving a -> b stays clear of obstacles (touching only at the end)."""
        m = 4 * max(1, int(self.opt.edge_phases))
        for s in range(1, m + 1):  # dense object-obstacle check
            pp = interpolate(a, b, s / m)
            if not self.object_clear(pp):
                return False
            # the object may touch a surface only at the end (placing) or at the start
            # (lifting): no sliding or rolling on surfaces
            if s < m and self.touching(pp):
                return False
        return True

    def motion_edge(self, a: Pose, b: Pose, contacts: tuple) -> list[dict] | None:
        """Phases of the motion a -> b holding ``contacts``, or None if infeasible."""
        m = max(1, int(self.opt.edge_phases))
        out = []
        if not self._clear_path(a, b):
            return None
        zero = ["0"] * self.k
        if self.opt.load_transfer and self.touching(a) and not self.touching(b):
            ev = self.evaluate(a, contacts, pseudo=False)  # lift: the grip takes the load
            if not ev.ok:
                return None
            out.append(self._phase(a, contacts, ev, zero))
        for j in range(1, m + 1):
            pp = interpolate(a, b, j / m)
            if j == m and self.opt.load_transfer and self.touching(b) and not self.touching(a):
                ev = self.evaluate(pp, contacts, pseudo=False)  # place: touch, still holding
                if not ev.ok:
                    return None
                out.append(self._phase(pp, contacts, ev, zero))
            ev = self.evaluate(pp, contacts)
            if not ev.ok:
                return None
            out.append(self._phase(pp, contacts, ev, zero))
        return out

    def add_candidate(self, p_body: np.ndarray) -> int:
        """Index of body-frame contact point p (3,) in the candidate set (appended if new)."""
        d = np.linalg.norm(self.cand - p_body, axis=1)
        j = int(np.argmin(d))
        if d[j] < 1e-7:
            return j
        self.cand = np.vstack([self.cand, p_body])
        self.cand_n = np.vstack([self.cand_n, _outward(self.scene, p_body)])
        return len(self.cand) - 1

    def annealed_edge(self, a: Pose, b: Pose, contacts: tuple) -> tuple | None:
        """Local plan a -> b from the grasp ``contacts`` with rolling / sliding (one
        ``local_plan.plan`` call: annealing, then the exact Clarabel re-check):
        (phases, new contacts) or None. Only in the air (no pseudo-agents here)."""
        from jaxdex import local_plan

        if self.touching(a) or self.touching(b):
            return None
        t0 = time.perf_counter()
        self.stats["annealed_tried"] += 1
        sub, prob = self._edge_problem(a, b, contacts)
        lp = local_plan.plan(sub, chains=int(self.opt.anneal_chains),
                             steps=int(self.opt.anneal_steps),
                             seed=self.seed * 1000 + self.stats["annealed_tried"], problem=prob)
        self.stats["anneal_s"] += time.perf_counter() - t0
        self.stats["anneal_compile_s"] = self.stats.get("anneal_compile_s", 0.0) + float(
            lp.stats.get("compile_s", 0.0))
        self.stats["anneal_run_s"] = self.stats.get("anneal_run_s", 0.0) + float(
            lp.stats.get("run_s", 0.0))
        self.stats["anneal_batches"] = self.stats.get("anneal_batches", 0) + 1
        return self._edge_result(b, lp)

    def _edge_problem(self, a: Pose, b: Pose, contacts: tuple) -> tuple[Any, Any]:
        """(scene copy with the node's contacts, local-plan Problem) of the edge a -> b."""
        import jax
        import jax.numpy as jnp

        from jaxdex.problem import build_problem

        sc = self.scene
        agents = tuple(replace(ag, contact=self.cand[c].copy())
                       for ag, c in zip(sc.agents, contacts, strict=True))
        ps = sc.planner if self.opt.anneal_phases is None else replace(
            sc.planner, phases=int(self.opt.anneal_phases))
        sub = replace(sc, agents=agents, task=replace(sc.task, goal_contacts=None), planner=ps)
        x64 = bool(jax.config.jax_enable_x64)
        dtype = jnp.float64 if (self.dim == 2 and x64) else jnp.float32
        return sub, build_problem(sub, dtype=dtype, start=a, goal=b, margin=self.margin)

    def _edge_result(self, b: Pose, lp: Any) -> tuple | None:
        """(phases, new contacts) of a feasible local plan ``lp`` ending at node b."""
        if not lp.feasible:
            return None
        new = tuple(self.add_candidate(b.body(lp.contact_point[-1, i])) for i in range(self.k))
        if not self.evaluate(b, new).ok:  # the node's own exact check (agents, obstacles)
            return None
        phases = []
        for j in range(1, lp.object_position.shape[0]):
            pose = Pose(np.asarray(lp.object_position[j], float),
                        _canon(np.asarray(lp.object_quaternion[j], float)))
            F = np.asarray(lp.forces[j], float)
            phases.append({"pose": pose, "modes": [str(m) for m in lp.modes[j - 1]],
                           "in_contact": np.ones(self.k, bool),
                           "point": np.asarray(lp.contact_point[j], float),
                           "normal": np.asarray(lp.normal[j], float),
                           "center": np.asarray(lp.tip_center[j], float), "forces": F,
                           "obstacle_contacts": [],
                           "total": float(np.linalg.norm(F, axis=1).sum()),
                           "ok": bool(lp.phase_ok[j])})
        phases[-1]["pose"] = b  # the lattice node (lerp/slerp end equals b up to rounding)
        self.stats["annealed_ok"] += 1
        return phases, new

    def annealed_edges(self, a: Pose, bs: list[Pose], contacts: tuple) -> list:
        """:meth:`edge_plans` of the edges a -> b (b in ``bs``), each turned into
        (phases, new contacts) or None, as :meth:`annealed_edge` one at a time."""
        return [self._edge_result(b, lp)
                for b, lp in zip(bs, self.edge_plans(a, bs, contacts), strict=True)]

    def edge_plans(self, a: Pose, bs: list[Pose], contacts: tuple) -> list:
        """Local plans a -> b for every b in ``bs`` from the grasp ``contacts`` in ONE
        batched annealing call (vmap over the edges' stacked problem arrays, B edges x
        ``anneal_chains`` chains), then the exact Clarabel re-check of each edge's best
        distinct V (as ``local_plan.plan``). Edge e uses the seed of the e-th annealed
        edge of the search (``seed * 1000 + count``) for its initial state; with
        ``anneal_shared_key`` (default) all edges follow edge 0's proposal stream (see
        :func:`_batched_anneal`), so edge 0 equals ``local_plan.plan(scene, chains, steps,
        seed, problem)``; without it every edge e does. Returns one
        plan per edge with the ``local_plan.Plan`` fields feasible, modes, object_position,
        object_quaternion, contact_point, normal, tip_center, forces, phase_ok."""
        import jax

        t0 = time.perf_counter()
        B = len(bs)
        probs = [self._edge_problem(a, b, contacts)[1] for b in bs]
        st = probs[0].static
        if any(p.static != st for p in probs):
            raise ValueError("annealed_edges: edges with different static shapes")
        seeds = [self.seed * 1000 + self.stats["annealed_tried"] + 1 + e for e in range(B)]
        self.stats["annealed_tried"] += B
        Bp = 1 << (B - 1).bit_length()  # pad to a power of two: few compiled shapes
        pad = [probs[-1]] * (Bp - B)
        arrs = jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]),
                            *[p.arrays for p in probs + pad])
        keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in seeds + seeds[-1:] * (Bp - B)])
        steps, chains = int(self.opt.anneal_steps), int(self.opt.anneal_chains)
        chunk = min(100, steps)
        shared = bool(self.opt.anneal_shared_key)
        init, run, compile_s = _batched_anneal(st, chains, steps, chunk, keys, arrs, shared)
        self.stats["anneal_compile_s"] = self.stats.get("anneal_compile_s", 0.0) + compile_s
        t1 = time.perf_counter()
        k_run, state = init(keys, arrs)
        if shared:
            k_run = k_run[0]
        for _ in range(-(-steps // chunk)):
            state = run(k_run, state, arrs)
        jax.block_until_ready(state.best_energy)
        t2 = time.perf_counter()
        out = []
        for e, prob in enumerate(probs):
            se = jax.tree.map(lambda x, e=e: np.asarray(x[e]), state)
            out.append(_finish(prob, se))
        self.stats["anneal_s"] += time.perf_counter() - t0
        self.stats["anneal_run_s"] = self.stats.get("anneal_run_s", 0.0) + t2 - t1
        self.stats["anneal_batches"] = self.stats.get("anneal_batches", 0) + 1
        return out

    def _phase(self, pose: Pose, contacts: tuple, ev: _Eval, modes: list[str],
               active: np.ndarray | None = None, centers: np.ndarray | None = None) -> dict:
        p, n, c = self.agent_world(pose, contacts)
        act = np.ones(self.k, bool) if active is None else np.asarray(active, bool)
        if centers is not None:
            c = np.where(act[:, None], c, centers)
        p = np.where(act[:, None], p, np.nan)
        n = np.where(act[:, None], n, np.nan)
        return {"pose": pose, "modes": list(modes), "in_contact": act.copy(), "point": p,
                "normal": n, "center": c, "forces": ev.forces.copy(),
                "obstacle_contacts": ev.obstacle_contacts, "total": ev.total, "ok": ev.ok}

    def transfer_path(self, pose: Pose, i: int, contacts: tuple, new: int) -> list | None:
        """Fingertip centre waypoints (world) for agent i from its contact to candidate
        ``new`` (retreat, three transfer points, approach, landing), or None."""
        r = float(self.radius[i])
        c0, n0 = self.cand[contacts[i]], self.cand_n[contacts[i]]
        c1, n1 = self.cand[new], self.cand_n[new]
        others = [j for j in range(self.k) if j != i]
        _, _, centers = self.agent_world(pose, contacts)
        for d in (self.clear, 2 * self.clear, 4 * self.clear):
            b0, b1 = c0 + (r + d) * n0, c1 + (r + d) * n1
            q = b0 + np.array([[0.25], [0.5], [0.75]]) * (b1 - b0)
            dd = 1.5 * d  # push out a bit further: the chords between points sag
            for _ in range(8):  # push out to the clearance along the sdf gradient
                s = _sdf_many(self.obj, q)
                low = s < r + dd - 1e-9
                if not low.any():
                    break
                h = 1e-6
                grad = np.stack([(_sdf_many(self.obj, q + h * e) - _sdf_many(self.obj, q - h * e))
                                 / (2 * h) for e in np.eye(3)], axis=-1)
                if self.dim == 2:
                    grad[:, 2] = 0.0
                gn = np.linalg.norm(grad, axis=-1, keepdims=True)
                grad = np.where(gn > 1e-12, grad / np.maximum(gn, 1e-12), q / np.maximum(
                    np.linalg.norm(q, axis=-1, keepdims=True), 1e-12))
                q = q + (low * (r + dd - s + 1e-6))[:, None] * grad
            body = np.stack([c0 + r * n0, b0, *q, b1, c1 + r * n1])
            if self._path_ok(pose, i, body, centers[others], others, r):
                return list(pose.world(body)[1:])
        return None

    def _path_ok(self, pose: Pose, i: int, body: np.ndarray, oc: np.ndarray,
                 others: list, r: float) -> bool:
        """Dense check of the piecewise-linear fingertip path ``body`` (W, 3), body frame."""
        t = np.linspace(0.0, 1.0, 13)[1:, None, None]
        samples = (body[:-1][None] + t * (body[1:] - body[:-1])[None]).reshape(-1, 3)
        samples = samples[:-1]  # the landing point touches the object by construction
        if np.any(_sdf_many(self.obj, samples) < r - 1e-7):
            return False
        W = pose.world(samples)
        ws = self.scene.agents[i].workspace
        if ws is not None:
            d = W - np.asarray(ws.center, float)
            if ws.shape == "sphere":
                ex = np.linalg.norm(d, axis=-1) - float(ws.radius)
            else:
                ex = np.linalg.norm(np.maximum(np.abs(d) - np.asarray(ws.half_extents), 0), axis=-1)
            if np.any(ex > 1e-9):
                return False
        for ob in self.scene.obstacles:
            if np.any(_obstacle_distance(ob, W) < r - 1e-9):
                return False
        if others:
            gap = np.linalg.norm(W[:, None] - oc[None], axis=-1) - r - self.radius[others]
            if np.any(gap < self.margin):
                return False
        return True

    def _lookahead(self, pose: Pose, steps: int = 6) -> list[Pose]:
        """Poses reached from ``pose`` by up to ``steps`` greedy lattice moves toward the goal
        (geometry only; used to rank relocation targets)."""
        out, p = [], pose
        for _ in range(steps):
            best, bh = None, self.heuristic(p) - 1e-9
            for mv in self.moves:
                if mv[0] not in ("rot", "trans"):
                    continue
                b = self._move(p, mv)
                if b is not None and self.heuristic(b) < bh:
                    best, bh = b, self.heuristic(b)
            if best is None:
                break
            out.append(best)
            p = best
        return out

    def _score(self, i: int, c: int, ahead: list[Pose]) -> tuple:
        """Rank of candidate c for agent i: how many lookahead poses keep its fingertip in
        the workspace and clear of obstacles (more is better), then closeness to the
        workspace centre."""
        ws = self.scene.agents[i].workspace
        n = 0
        for p in ahead:
            cen = p.world(self.cand[c]) + self.radius[i] * (p.R() @ self.cand_n[c])
            if _ws_excess(ws, cen) > 1e-9 or any(
                    float(_obstacle_distance(ob, cen[None])[0]) < self.radius[i]
                    for ob in self.scene.obstacles):
                break
            n += 1
        return n

    def potential(self, pose: Pose, contacts: tuple) -> int:
        """Greedy lattice steps toward the goal that every fingertip of ``contacts`` stays
        in its workspace (geometry only; a tie-break of the search)."""
        key = pose.key()
        if key not in self._ahead:
            self._ahead[key] = self._lookahead(pose)
        ahead = self._ahead[key]
        return min(self._score(i, c, ahead) for i, c in enumerate(contacts))

    def relocation_edges(self, pose: Pose, contacts: tuple, last: int = -1) -> list[tuple]:
        """(new contacts, phases, cost, info) of single-agent relocations (agent ``last``,
        relocated by the edge that reached this node, is not relocated again). With
        ``relocation_top`` only the best-ranked feasible landings per agent are kept."""
        out = []
        if not self.opt.relocation:
            return out
        _, _, centers = self.agent_world(pose, contacts)
        R = pose.R()
        top = self.opt.relocation_top
        if top and pose.key() not in self._ahead:
            self._ahead[pose.key()] = self._lookahead(pose)
        ahead = self._ahead.get(pose.key(), [])
        for i in range(self.k):
            if i == last:
                continue
            act = np.ones(self.k, bool)
            act[i] = False
            hold = self.evaluate(pose, contacts, tuple(act.tolist()))
            if not hold.ok:
                continue
            ws = self.scene.agents[i].workspace
            used = {contacts[j] for j in range(self.k) if j != i}
            cands = []
            for c in range(self.n_cand0):
                if c == contacts[i] or c in used:
                    continue
                new_center = pose.world(self.cand[c]) + self.radius[i] * (R @ self.cand_n[c])
                if _ws_excess(ws, new_center) > 1e-9:
                    continue
                cands.append(c)
            if top:
                cands.sort(key=lambda c: (-self._score(i, c, ahead), float(np.linalg.norm(
                    self.cand[c] - self.cand[contacts[i]]))))
            found, landed = 0, []
            for c in cands:
                if top and found >= top:
                    break
                if top and any(np.linalg.norm(self.cand[c] - q) < 2 * self.radius[i]
                               for q in landed):
                    continue  # keep the few landings diverse
                new = tuple(c if j == i else contacts[j] for j in range(self.k))
                land = self.evaluate(pose, new)
                if not land.ok:
                    continue
                path = self.transfer_path(pose, i, contacts, c)
                if path is None:
                    continue
                found += 1
                landed.append(self.cand[c])
                phases = []
                lt = self.opt.load_transfer
                if lt:  # unload: still in contact, the fingertip passes its load to the
                    # others and keeps only what they cannot take (f_min where they can),
                    # so the release drops little (a check drives a releasing tip's
                    # force to zero over the whole segment that ends in the release)
                    off = self.evaluate(pose, contacts, light=i)
                    if not off.ok:
                        continue
                    phases.append(self._phase(pose, contacts, off, ["0"] * self.k))
                modes = ["0"] * self.k
                modes[i] = "release"
                # released at its contact (no force: the others hold), retreat, travel,
                # approach, touch (at the landing point, no force)
                stops = [centers[i], *path] if lt else path[:-1]
                for w in stops:  # the path check covered the travelling fingertip
                    cc = centers.copy()
                    cc[i] = w
                    phases.append(self._phase(pose, contacts, hold, modes, act, cc))
                modes = ["0"] * self.k
                modes[i] = "place"
                on = self.evaluate(pose, new, light=i) if lt else land
                if not on.ok:
                    continue
                phases.append(self._phase(pose, new, on, modes))  # lands with f_min
                if lt:  # load: the landed fingertip takes its share (nothing moves)
                    phases.append(self._phase(pose, new, land, ["0"] * self.k))
                length = float(sum(np.linalg.norm(np.diff(np.stack(path), axis=0), axis=1)))
                energy = self.Kf * sum(ph["total"] for ph in phases)
                cost = self.opt.w_reloc * self.Krel + 0.01 * length + self.opt.w_energy * energy
                info = {"agent": self.scene.agents[i].name, "agent_index": i,
                        "from": self.cand[contacts[i]].copy(), "to": self.cand[c].copy(),
                        "supported_by": sorted({q["obstacle"] for q in hold.obstacle_contacts}),
                        "path_length": length}
                out.append((new, phases, cost, info))
        return out

    # -- search ---------------------------------------------------------------------

    def search(self) -> tuple[list | None, str]:
        """A*; returns (list of edges (kind, pose, contacts, phases, info), reason)."""
        t0 = time.perf_counter()
        o = self.opt
        start_c = tuple(range(self.k))
        ev0 = self.evaluate(self.start, start_c)
        self.phase0 = self._phase(self.start, start_c, ev0, ["0"] * self.k)
        if not ev0.ok:
            return None, f"start state infeasible ({ev0.why})"
        poses = {self.start.key(): self.start}
        n0 = (self.start.key(), start_c)
        g = {n0: 0.0}
        parent: dict = {n0: None}
        rng = np.random.default_rng(self.seed)  # random tie-breaking: seeds differ
        # priority: f in buckets of half a relocation cost, then the grasp's potential
        # (greedy steps toward the goal it can carry), then a random tie-break
        bucket = max(0.5 * o.w_reloc * self.Krel, 1e-6)
        heap = [(0, 0, 0.0, 0, n0)]
        closed = set()
        counter = 1
        goal_key = self.goal.key()
        snap = max(self.trans_step, self.L * self.rot_step) * 1.001
        while heap:
            if time.perf_counter() - t0 > o.time_limit_s:
                return None, f"time limit {o.time_limit_s} s reached"
            if self.stats["expansions"] >= o.max_expansions:
                return None, f"expansion limit {o.max_expansions} reached"
            node = heapq.heappop(heap)[-1]
            if node in closed:
                continue
            closed.add(node)
            self.stats["expansions"] += 1
            pk, cs = node
            pose = poses[pk]
            self.stats["closest_h"] = min(self.stats.get("closest_h", math.inf),
                                          self.heuristic(pose))
            if pk == goal_key:
                edges = []
                while parent[node] is not None:
                    prev, edge = parent[node]
                    edges.append(edge)
                    node = prev
                self.stats["search_s"] = time.perf_counter() - t0
                return edges[::-1], ""
            succ = []
            targets = [self._move(pose, mv) for mv in self.moves]
            if 0 < self.metric(pose, self.goal) <= snap:
                targets.append(self.goal)
            h0 = self.heuristic(pose)
            carried, anneal, seen = [], [], set()
            for b in targets:
                if b is None or b.key() in seen:
                    continue
                seen.add(b.key())
                phases = self.motion_edge(pose, b, cs)
                if (phases is None and self.stats["annealed_tried"] + len(anneal)
                        < o.anneal_edges and self.heuristic(b) < h0 - 1e-9
                        and self._clear_path(pose, b) and not self.touching(pose)
                        and not self.touching(b)):
                    anneal.append(b)  # roll / slide instead of carrying
                    continue
                carried.append((b, phases, cs))
            if anneal:  # all of this node's annealed edges in one batched call
                nb = (len(anneal) // o.anneal_bucket * o.anneal_bucket
                      if o.anneal_batch and o.anneal_bucket > 0 else 0)
                got = []
                for g0 in range(0, nb, o.anneal_bucket):  # full buckets: one batched call
                    got += self.annealed_edges(pose, anneal[g0: g0 + o.anneal_bucket], cs)
                got += [self.annealed_edge(pose, b, cs) for b in anneal[nb:]]
                for b, res in zip(anneal, got, strict=True):
                    carried.append((b, *(res if res is not None else (None, cs))))
            for b, phases, cb in carried:
                if phases is None:
                    self.stats["pruned"] += 1
                    continue
                self.stats["motion_edges"] += 1
                energy = self.Kf * sum(ph["total"] for ph in phases)
                cost = self.metric(pose, b) + o.w_energy * energy
                kind = "motion" if cb == cs else "annealed"
                succ.append(((b.key(), cb), b, cost, (kind, b, cb, phases, {})))
            last = -1
            if parent[node] is not None and parent[node][1][0] == "relocation":
                last = parent[node][1][4]["agent_index"]
            for new, phases, cost, info in self.relocation_edges(pose, cs, last):
                self.stats["relocation_edges"] += 1
                succ.append(((pk, new), pose, cost, ("relocation", pose, new, phases, info)))
            for nk, b, cost, edge in succ:
                self.stats["generated"] += 1
                gn = g[node] + cost
                if gn < g.get(nk, math.inf) - 1e-12:
                    g[nk] = gn
                    poses[nk[0]] = b
                    parent[nk] = (node, edge)
                    f = gn + o.epsilon * self.heuristic(b)
                    heapq.heappush(heap, (math.floor(f / bucket), -self.potential(b, nk[1]),
                                          float(rng.random()), counter, nk))
                    counter += 1
        self.stats["search_s"] = time.perf_counter() - t0
        return None, "search space exhausted: no plan on this lattice"


# ----------------------------------------------------------------------------- batched edges

_BATCHED: dict = {}


def _batched_anneal(static: Any, chains: int, steps: int, chunk: int, keys: Any,
                    arrs: Any, shared_key: bool = True) -> tuple:
    """Compiled (init, run, compile_s) of ``chains`` annealing chains per edge, vmapped
    over the B edges of ``keys`` (B, 2) and ``arrs`` (ProblemArrays stacked, leading B).

    init(keys, arrs) -> (k_run (B, 2), ChainState with leading (B, chains)); run(k_run,
    state, arrs) -> state after ``chunk`` more steps; with ``shared_key`` run takes ONE
    run key (2,) for all edges (edge 0's): the proposals (phase row j, agent, symbol) are
    then the same for every edge, so the window of the incremental force solve (a
    ``fori_loop`` whose trip count follows j) stays a loop of one trip count under vmap;
    with a key per edge, vmap makes it a while loop that runs the largest window of the
    batch for every edge. The keys follow
    ``kernels.anneal.run`` (split into init and run keys; step t uses ``fold_in(k_run,
    t)``) and the schedule is ``local_plan.default_schedule(steps)``, so edge e equals
    ``local_plan.plan(..., seed=s_e, steps=steps, chains=chains)`` (with ``shared_key``:
    edge 0 does; edge e > 0 starts from its own initial state and follows edge 0's
    proposal stream). Compiled once per (static, chains, steps, chunk, B, shared_key);
    compile_s is 0 when cached.
    """
    import jax

    key = (static, chains, steps, chunk, int(keys.shape[0]), str(jax.typeof(keys)),
           bool(shared_key))
    if key in _BATCHED:
        return (*_BATCHED[key], 0.0)
    from jax.tree_util import Partial

    from jaxdex.kernels import anneal
    from jaxdex.kernels import energy as ken
    from jaxdex.local_plan import default_schedule

    params = anneal.AnnealParams(default_schedule(steps), 10.0)
    fn = ken.make_energy_fn(static, None).func

    def init_one(k, arr):
        k_init, k_run = jax.random.split(k)
        st = anneal.init(k_init, Partial(fn, arr), static.n, static.k, static.n_symbols,
                         chains, params, aux0=ken.empty_cache(static, arr))
        return k_run, st

    def run_one(k_run, st, arr):
        return anneal.run_chunk(k_run, st, params, chunk, energy_fn=Partial(fn, arr),
                                n_symbols=static.n_symbols, max_steps=steps)[0]

    t0 = time.perf_counter()
    init = jax.jit(jax.vmap(init_one)).lower(keys, arrs).compile()
    k_run, st0 = jax.eval_shape(jax.vmap(init_one), keys, arrs)
    if shared_key:
        k_run = jax.ShapeDtypeStruct(k_run.shape[1:], k_run.dtype)
    run = jax.jit(jax.vmap(run_one, in_axes=(None if shared_key else 0, 0, 0))).lower(
        k_run, st0, arrs).compile()
    if len(_BATCHED) > 16:
        _BATCHED.clear()
    _BATCHED[key] = (init, run)
    return init, run, time.perf_counter() - t0


@dataclass(frozen=True)
class _EdgePlan:
    """The fields of ``local_plan.Plan`` that an annealed edge uses (numpy)."""

    feasible: bool
    modes: np.ndarray
    object_position: np.ndarray
    object_quaternion: np.ndarray
    contact_point: np.ndarray
    normal: np.ndarray
    tip_center: np.ndarray
    forces: np.ndarray
    phase_ok: np.ndarray


def _finish(problem: Any, state: Any, top: int = 16) -> _EdgePlan:
    """The exact re-check of ``local_plan.plan`` (``local_plan.select_candidate``) on one
    edge's final chain state, as an edge plan."""
    from jaxdex.local_plan import geometry_fields, select_candidate

    cands, (ci, bd, _, forces, _, _, phase_ok, goal_ok) = select_candidate(problem, state,
                                                                           top)
    g = geometry_fields(problem.arrays, bd)
    return _EdgePlan(bool(phase_ok.all() and goal_ok),
                     np.asarray(problem.static.symbols, dtype=object)[cands[ci][1]],
                     g["object_position"], g["object_quaternion"], g["contact_point"],
                     g["normal"], g["tip_center"], forces, phase_ok)


# ----------------------------------------------------------------------------- public API


def plan(scene: Any, *, seed: int = 0, options: GlobalOptions | None = None,
         **overrides: Any) -> GlobalPlan:
    """Plan a manipulation with A*, relocation and pseudo-agents (scene or scene path).

    ``overrides`` are fields of :class:`GlobalOptions`. ``seed`` breaks ties between
    nodes of equal f at random (same seed, same plan). Returns a :class:`GlobalPlan`;
    ``feasible`` False with ``reason`` when no plan exists on the lattice within the budget.
    """
    if isinstance(scene, str | Path):
        from jaxdex.scene import load_scene

        scene = load_scene(scene)
    opt = replace(options or GlobalOptions(), **overrides)
    t0 = time.perf_counter()
    # stage 1: carried motion edges only (cheap, numpy); stage 2 (only when stage 1 finds
    # no plan): the same search with annealed motion edges where carrying fails
    gp = GlobalPlanner(scene, replace(opt, anneal_edges=0), seed)
    edges, reason = gp.search()
    stage1 = dict(gp.stats, reason=reason)
    if edges is None and opt.anneal_edges > 0 and reason.startswith("search space"):
        left = opt.time_limit_s - (time.perf_counter() - t0)
        gp = GlobalPlanner(scene, replace(opt, time_limit_s=max(left, 1.0)), seed)
        edges, reason = gp.search()
    gp.stats["stage1"] = stage1
    wall = time.perf_counter() - t0
    phases = [gp.phase0]
    subgoals = [{"pose": gp.start, "contacts": tuple(range(gp.k)), "edge": "start",
                 "phase": 0}]
    relocations = []
    for kind, pose, cs, ph, info in edges or []:
        first = len(phases)
        phases.extend(ph)
        subgoals.append({"pose": pose, "contacts": cs, "edge": kind, "phase": len(phases) - 1})
        if kind == "relocation":
            relocations.append({**info, "phases": [first, len(phases) - 1],
                                "object_position": pose.position,
                                "object_quaternion": pose.quaternion})
    feasible = edges is not None and all(p["ok"] for p in phases)
    P = len(phases)
    stats = dict(gp.stats, wall_s=wall, nodes_cached=len(gp._cache), device="cpu:numpy",
                 chains=0, steps=0, energy_evaluations=int(gp.stats["force_solves"]),
                 compile_s=0.0, run_s=wall)
    energy = gp.Kf * sum(p["total"] for p in phases[1:]) if feasible else math.inf
    return GlobalPlan(
        scene=scene,
        seed=int(seed),
        feasible=bool(feasible),
        energy=float(energy),
        modes=np.array([p["modes"] for p in phases[1:]], dtype=object).reshape(P - 1, gp.k),
        times=gp.phase_time * np.arange(P, dtype=float),
        object_position=np.stack([p["pose"].position for p in phases]),
        object_quaternion=np.stack([p["pose"].quaternion for p in phases]),
        contact_point=np.stack([p["point"] for p in phases]),
        normal=np.stack([p["normal"] for p in phases]),
        tip_center=np.stack([p["center"] for p in phases]),
        in_contact=np.stack([p["in_contact"] for p in phases]),
        forces=np.stack([p["forces"] for p in phases]),
        phase_ok=np.array([p["ok"] for p in phases], bool),
        obstacle_contacts=[p["obstacle_contacts"] for p in phases],
        subgoals=subgoals,
        relocations=relocations,
        stats=stats,
        terms={"relocations": len(relocations), "force_exact": float(
            sum(p["total"] for p in phases[1:])) if feasible else None,
            "motion_length": float(sum(gp.metric(a["pose"], b["pose"]) for a, b in zip(
                phases[:-1], phases[1:], strict=True)))},
        reason=reason,
        goal_reached=edges is not None,
        config={"global": {k: getattr(opt, k) for k in opt.__dataclass_fields__},
                "rot_step": gp.rot_step, "rot_axis": gp.rot_axis.tolist(),
                "trans_step": gp.trans_step, "candidates": int(len(gp.cand)),
                "margin": gp.margin, "clearance": gp.clear},
    )


def summary_extra(gplan: GlobalPlan) -> dict:
    """The summary.json fields of a global plan: subgoals, relocations, search stats."""
    from jaxdex.planjson import to_jsonable

    return to_jsonable({
        "planner": "global",
        "reason": gplan.reason,
        "subgoals": [{"position": s["pose"].position, "quaternion": s["pose"].quaternion,
                      "contacts": list(s["contacts"]), "edge": s["edge"], "phase": s["phase"]}
                     for s in gplan.subgoals],
        "relocations": gplan.relocations,
        "search": gplan.stats,
    })


def needs_global(scene: Any) -> bool:
    """Whether ``jaxdex plan`` should use the global planner for this scene: the goal is
    far (rotation >= 120 deg or translation > 3 bounding radii) and carrying the start
    grasp straight to the goal leaves a workspace or hits an obstacle."""
    t = scene.task
    if t.goal is None:
        return False
    L = float(shapes.bounding_radius(scene.object.shape, scene.object.size))
    ang = quat_angle(np.asarray(t.start.quaternion), np.asarray(t.goal.quaternion))
    dist = float(np.linalg.norm(np.asarray(t.goal.position) - np.asarray(t.start.position)))
    if ang < math.radians(120.0) and dist <= 3 * L:
        return False
    gp = GlobalPlanner(scene, GlobalOptions(relocation=False))
    start_c = tuple(range(gp.k))
    for s in np.linspace(0.0, 1.0, 17):
        pose = interpolate(gp.start, gp.goal, float(s))
        _, _, c = gp.agent_world(pose, start_c)
        if not gp.object_clear(pose) or gp._geometry_ok(pose, c, np.ones(gp.k, bool)):
            return True
    return False


def choose_planner(option: str, scene: Any) -> str:
    """"local" or "global" for ``jaxdex plan --planner option``: an explicit option wins,
    then the scene's ``task.planner``, then :func:`needs_global`."""
    if option in ("local", "global"):
        return option
    wanted = getattr(scene.task, "planner", "auto")
    if wanted in ("local", "global"):
        return wanted
    return "global" if needs_global(scene) else "local"


def run_command(args: Any, scene: Any, scene_path: Path, out: Path, t_start: float) -> int:
    """``jaxdex plan --planner global`` (or auto): plan and write the run directory
    (plan.json, summary.json, config.json, scene.toml, run.mcap, plan.png); exit status."""
    import sys

    from jaxdex.planjson import atomic_write_text, plan_to_dict, write_json, write_plan
    from jaxdex.validate import validate

    overrides: dict[str, Any] = {}
    if getattr(args, "no_relocation", False):
        overrides["relocation"] = False
    if getattr(args, "no_pseudo_agents", False):
        overrides["obstacles_as_contacts"] = False
    if getattr(args, "anneal_edges", None) is not None:
        overrides["anneal_edges"] = int(args.anneal_edges)
    if getattr(args, "time_limit", None):
        overrides["time_limit_s"] = float(args.time_limit)
    out.mkdir(parents=True, exist_ok=True)
    names = ("plan.json", "summary.json", "config.json", "scene.toml", "run.mcap", "plan.png",
             "trajectory.csv")
    for name in names:
        if (out / name).is_file():
            (out / name).unlink()
    atomic_write_text(out / "scene.toml", Path(scene_path).read_text(encoding="utf-8"))
    if not getattr(args, "quiet", False):
        sys.stderr.write(f"plan {scene.name}: global planner (A*, relocation, pseudo-agents)\n")
    gplan = plan(scene, seed=int(args.seed), **overrides)
    d = plan_to_dict(gplan)
    extra = summary_extra(gplan)
    d["planner"] = "global"
    d["subgoals"], d["relocations"] = extra["subgoals"], extra["relocations"]
    write_plan(out / "plan.json", d)
    outputs = {n: str(out / n) for n in names[:5]}
    from jaxdex.cmd_plan import timing_step

    timing, timing_error = timing_step(out, d)  # trajectory.csv: `jaxdex check DIR` runs on it
    if timing_error is None:
        outputs["trajectory.csv"] = str(out / "trajectory.csv")
    try:
        from jaxdex.mcaplog import McapLog

        log = McapLog(out / "run.mcap", metadata={"scene": scene.name, "planner": "global",
                                                  "seed": str(args.seed)})
        log.log_plan(d)
        log.close()
    except Exception as exc:  # a broken log must not lose the plan
        sys.stderr.write(f"jaxdex plan: warning: run.mcap failed: {exc}\n")
        outputs.pop("run.mcap")
    if not getattr(args, "no_plots", False):
        try:
            from jaxdex import plots

            outputs["plan.png"] = str(plots.plot_plan(d, out / "plan.png"))
        except Exception as exc:
            sys.stderr.write(f"jaxdex plan: warning: plot failed: {exc}\n")
    report = validate(d)
    write_json(out / "config.json", {"settings": {"command": "plan", "planner": "global",
                                                  "argv": sys.argv[1:], "seed": args.seed,
                                                  "scene_file": str(scene_path)},
                                     "planner": gplan.config})
    st = gplan.stats
    summary = {
        "scene": scene.name, "seed": int(args.seed), "out": str(out), "interrupted": False,
        "chains": 0, "steps": 0, "energy_evaluations": int(st.get("force_solves", 0)),
        "compile_s": 0.0, "run_s": float(st.get("wall_s", 0.0)),
        "best_energy": gplan.energy, "feasible": gplan.feasible, "device": "cpu",
        "wall_s": time.time() - t_start,
        "validation": {"pass": report["pass"], "ok_but_failed": report["ok_but_failed"],
                       "failed": [k for k, c in report["checks"].items() if not c["pass"]],
                       "failures": report["failures"][:10]},
        **summary_extra(gplan),
        "duration": None if timing is None else timing["msrs_duration"],
        "timing": timing, "timing_error": timing_error,
        "outputs": outputs,
    }
    write_json(out / "summary.json", summary)
    verdict = "feasible=True" if gplan.feasible else f"unsolvable ({gplan.reason})"
    sys.stdout.write(
        f"jaxdex plan: {scene.name} seed {args.seed}: global planner: {verdict} "
        f"relocations={len(gplan.relocations)} subgoals={len(gplan.subgoals)} "
        f"validation={'pass' if report['pass'] else 'FAIL'} ({st.get('wall_s', 0.0):.1f} s)\n"
        f"results in {out}/ : {', '.join(sorted(Path(p).name for p in outputs.values()))}\n")
    return 0

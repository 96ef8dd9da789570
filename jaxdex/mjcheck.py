"""Physics check of a run directory in MuJoCo: MJX (batched) or C MuJoCo (DESIGN.md 2.10).

``check_run(dir, config) -> dict`` reads ``scene.toml`` (object shape, size, mass, com,
obstacles, gravity), ``plan.json`` (per phase and agent: radius, mu, in_contact, normal,
force) and ``trajectory.csv`` (timed tip centres and object poses, jaxdex.timing) and
simulates the plan:

- the object is a free body with its primitive geom (sphere, box, cylinder, ellipsoid;
  other shapes are reported as unsupported in the verdict), mass, inertia (closed form
  about the com) and zero own friction (MuJoCo takes the max over the two geoms, so the
  agent's / obstacle's mu applies); obstacles are static plane / box geoms;
- each fingertip is a free sphere body driven by an applied wrench (xfrc_applied):
  force ``u = K (c(t) - x) + f(t) - D (xd - cd(t)) - m_tip g`` with c(t) the planned
  centre and cd(t) its velocity (feed-forward: no tracking lag), f(t)
  the planned contact force (on the object, interpolated between phases), K = kt (I -
  n n^T) + (f.n / press) n n^T and n(t) the inward normal (body-frame interpolated); so at
  the planned centre the tip pushes exactly the planned force, its normal stiffness puts
  the force's zero ``press`` (default 1 cm) beyond the surface, and an agent with no
  planned force gives way along the normal. Agents out of contact are servoed with K =
  kt I. The tip's orientation follows the plan's ``fingertip_quaternion`` (slerp between
  phases; carried with the object when absent) by a stiff rotational servo (kr,
  rot_damping on the error to the planned angular velocity; tip inertia
  ``tip_inertia``), so rolling and carrying are reproduced.
- runs are batched over randomised object mass and friction (world 0 nominal, then
  ``randomise`` worlds with factors uniform in [1 - spread, 1 + spread]).

Verdict per world: pass when the object's position error stays <= pos_tol (5 mm) and
its rotation error <= ang_tol (3 deg) against trajectory.csv at every step, it is not
dropped (error > 2 cm) and at least one contact (tip or obstacle within ``contact_dist``)
remains at every step after ``lead``. The plan passes when the nominal world passes and
the fraction of randomised worlds that pass is >= ``min_rate`` (default 1).

Contact model: elliptic cones, impratio 30, 50 solver iterations and 50 line-search
iterations (``ls_iterations``; MuJoCo's default), solref (2 dt, 1), timestep 1 ms. With
impratio 30 the Newton solver needs the longer line search: with 10 (the setting before
issue 8, session 6) the contact forces came back unconverged (sphere_3f_roll seed 0, static
hold at the start, C MuJoCo: tip normal forces 0 - 3.4 N around the planned 0.45 N, tips on
the friction-cone edge 50 - 73 % of the steps; with 20 or more: 0.455 +- 0.005 N, no slip).
MuJoCo's soft contacts creep: a grasp that carries the weight by friction slides slowly
even inside the cone (measured on the hand-built box carry: the object
turns away from the plan by ~1 deg/s with the session-1 settings impratio 10, dt 2 ms;
~0.2 deg/s with these), so long plans (6 s and more) need the lower creep to be judged
on the plan and not on the simulator. MJX runs in fixed chunks of steps (one compile per
model structure and batch size).

Stiffer contacts do not help and are not used (issue 8, session 7; sphere_3f_roll s6 plans
seeds 0-6, C MuJoCo, nominal, max rotation error with the default solimp "0.95 0.99 0.001":
5.1, 5.4, 0.18, 17.0, 6.3, 3.8, 0.34 deg): solimp "0.99 0.999 0.001" gives 3.8, 6.2, 0.33,
14.3, 6.0 deg, seed 5 flung away, 0.19 deg; "0.999 0.9999 0.001" and "0.9999 0.9999 0.001"
fling the object away on all seven (MJX reads the same geom solref / solimp, direct
negative solref included, so both backends would see it). Point contacts (patch 0): seeds
1 and 4 5.4 and 6.6 deg. The sphere failures are not creep: in each of the five failing
plans the error jumps (0.1 -> 4-5.5 deg) in a phase where a tip is planned to slide, and
the two passing plans have no sliding phase. There the sliding tip sticks (seed 1, phase
3, f2 "+vy": slip 0.1-0.3 mm/s against the planned 10 mm/s, tangential force 0.96 mu f_n
with the rest of the elliptic cone taken by the torsional torque; contact forces within
0.016 N of the plan, tip centres within 0.2 mm) and carries the sphere with it about the
line through the two rolling contacts (simulated minus planned object angular velocity
(-0.10, -0.27, -0.06) rad/s, parallel to that line to 0.999; the centre rises 1.2 mm):
for a sphere held at two stuck points that rotation is a free mode, resisted only by
their torsional friction, so nothing makes the planned slip happen. That is the plan's
defect (the check reproduces what a real hand would do), not the simulator's. The
sphere scene now plans without sliding (``planner.sliding = false``): 10/10 seeds pass
nominally, worst 0.39 deg (benchmarks/results/plan_seeds.s7e.md; with the stopgap
v_max 1e-4, sliding symbols kept as holds on the friction-cone edge: 7/10, s7.md).

Fingertip contacts are soft-finger contacts (condim 4): besides the friction cone, a
torsional friction torque about the normal up to ``(2/3) mu a f_n`` (uniform pressure on
a contact patch of radius a = ``patch``, default 2 mm, so it vanishes with mu). Point
contacts (``patch = 0``, condim 3) leave the object free to spin about the line through
two opposed contacts (a box pinched between two faces turns about the pinch axis held
only by the third tip's friction): measured on box_3f_rotate plans (seeds 0-2, nominal),
that mode turned the box 6-15 deg off the plan with point contacts and stays within
2.2 deg with a 2 mm patch (benchmarks/results/plan_seeds.s5.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from jaxdex.errors import UserError, user_error
from jaxdex.planjson import read_plan
from jaxdex.scene import Scene, load_scene, quat_to_matrix
from jaxdex.timing import quat_angle, quat_mul, read_trajectory_csv, slerp

SUPPORTED = ("sphere", "box", "cylinder", "ellipsoid")
SUPPORTED_2D = ("rectangle", "disk")  # rectangles with corner_radius 0
BACKENDS = ("mjx", "mujoco")


class CheckConfig(NamedTuple):
    """Check settings (SI units; ang_tol in degrees)."""

    backend: str = "mjx"
    randomise: int = 8
    spread: float = 0.2
    seed: int = 0
    pos_tol: float = 0.005
    ang_tol: float = 3.0
    min_rate: float = 1.0
    timestep: float = 0.001
    impratio: float = 30.0
    iterations: int = 50
    ls_iterations: int = 50
    press: float = 0.01
    kt: float = 300.0
    damping: float = 3.0
    tip_mass: float = 0.02
    tip_inertia: float = 1e-3
    kr: float = 10.0
    rot_damping: float = 0.2
    contact_dist: float = 2e-4
    drop_dist: float = 0.02
    force_interp: str = "linear"
    chunk: int = 100
    patch: float = 0.002


DEFAULT_CONFIG = CheckConfig()


@dataclass
class Problem:
    """Everything the simulators need (numpy). S steps, k agents, B worlds."""

    xml: str
    k: int
    dt: float
    t: np.ndarray          # (S + 1,) times of recorded states
    centre: np.ndarray     # (S, k, 3) planned centres at control times
    gain: np.ndarray       # (S, k, 3, 3) stiffness K
    force: np.ndarray      # (S, k, 3) feed-forward
    ref_pos: np.ndarray    # (S + 1, 3)
    ref_quat: np.ndarray   # (S + 1, 4)
    q0: np.ndarray         # initial qpos
    mass_scale: np.ndarray  # (B,)
    friction_scale: np.ndarray  # (B,)
    tip_quat: np.ndarray   # (S, k, 4) planned tip orientations
    vel: np.ndarray        # (S, k, 6) planned tip velocity and angular velocity (world)
    gravity: np.ndarray
    lead: float
    names: list[str]
    damping: float = 3.0
    kr: float = 10.0
    rot_damping: float = 0.2
    contact_dist: float = 2e-4
    cone_ratio: float = float("nan")  # max |f_t| / (mu f_n) over the planned forces
    planar: bool = False   # 2D scene: planar joints (qpos: object x, y, yaw; tips x, y, yaw)
    qinit: np.ndarray | None = None  # 2D: initial qpos (3 + 3 k,) (bodies at the origin)


# ----------------------------------------------------------------------------- model


def _inertia(shape: str, size: Mapping, m: float) -> np.ndarray:
    if shape == "sphere":
        return np.full(3, 0.4 * m * float(size["radius"]) ** 2)
    if shape == "box":
        a, b, c = np.asarray(size["half_extents"], float) ** 2
        return m / 3.0 * np.array([b + c, a + c, a + b])
    if shape == "cylinder":
        r, h = float(size["radius"]), float(size["half_length"])
        ix = m * (3 * r * r + 4 * h * h) / 12.0
        return np.array([ix, ix, 0.5 * m * r * r])
    a, b, c = np.asarray(size["semi_axes"], float) ** 2
    return m / 5.0 * np.array([b + c, a + c, a + b])


def _geom_size(shape: str, size: Mapping) -> str:
    if shape == "sphere":
        v = [size["radius"]]
    elif shape == "box":
        v = list(size["half_extents"])
    elif shape == "cylinder":
        v = [size["radius"], size["half_length"]]
    else:
        v = list(size["semi_axes"])
    return " ".join(f"{float(x):.9g}" for x in v)


def _pad3(v: Any) -> np.ndarray:
    a = np.asarray(v, float).reshape(-1)
    return np.concatenate([a, np.zeros(3 - len(a))]) if len(a) < 3 else a.copy()


def _yaw(q: np.ndarray) -> np.ndarray:
    """Rotation angle about z (rad) of quaternions (..., 4) [w, x, y, z] about z."""
    q = np.asarray(q, float)
    return 2.0 * np.arctan2(q[..., 3], q[..., 0])


def _vs(v: Any) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.asarray(v, float).reshape(-1))


def _slab(radii: np.ndarray) -> float:
    """Half thickness (m) along z of the 2D object and box obstacles in the MJCF model."""
    return 2.0 * float(np.max(radii)) if len(radii) else 0.02


def _planar_object(scene: Scene, radii: np.ndarray) -> tuple[str, dict]:
    """3D MuJoCo primitive (type, size dict) of a 2D object: rectangle -> box, disk ->
    cylinder along z, both ``_slab`` thick (tips are spheres at z = 0, so every contact
    lies in the plane z = 0 with an in-plane normal)."""
    obj, hz = scene.object, _slab(radii)
    if obj.shape == "rectangle":
        h = np.asarray(obj.size["half_extents"], float)
        return "box", {"half_extents": [float(h[0]), float(h[1]), hz]}
    return "cylinder", {"radius": float(obj.size["radius"]), "half_length": hz}


def _planar_joints(prefix: str) -> list[str]:
    return [f'      <joint name="{prefix}_x" type="slide" axis="1 0 0"/>',
            f'      <joint name="{prefix}_y" type="slide" axis="0 1 0"/>',
            f'      <joint name="{prefix}_yaw" type="hinge" axis="0 0 1"/>']


def build_xml(scene: Scene, radii: np.ndarray, mus: np.ndarray, start: np.ndarray,
              tip_q0: np.ndarray, q0: np.ndarray, cfg: CheckConfig) -> str:
    """MJCF text: object (free), k free tip spheres at start (k, 3) / tip_q0 (k, 4)
    (driven by applied wrenches), static obstacles. 2D scenes (``scene.dim == 2``): the
    object and the tips are bodies at the origin on planar joints (slide x, slide y, hinge
    z; the caller sets their initial qpos, ``Problem.qinit``), the object a box /
    cylinder slab, walls (plane obstacles) vertical planes, box obstacles slabs."""
    obj = scene.object
    planar = int(scene.dim) == 2
    dt = cfg.timestep
    shape, size = _planar_object(scene, radii) if planar else (obj.shape, obj.size)
    inert = _inertia(shape, size, obj.mass)
    hz = _slab(radii)
    lines = [
        '<mujoco model="jaxdex_check">',
        f'  <option timestep="{dt}" gravity="{_vs(scene.gravity)}" cone="elliptic" '
        f'impratio="{cfg.impratio:.6g}" iterations="{int(cfg.iterations)}" '
        f'ls_iterations="{int(cfg.ls_iterations)}"/>',
        f'  <default><geom solref="{2 * dt:.6g} 1" solimp="0.95 0.99 0.001"/>'
        '</default>',
        "  <worldbody>",
    ]
    for o in scene.obstacles:
        if o.shape == "plane":
            lines.append(f'    <geom name="obs_{o.name}" type="plane" size="0 0 1" '
                         f'pos="{_vs(_pad3(o.point))}" zaxis="{_vs(_pad3(o.normal))}" '
                         f'friction="{o.mu:.9g} 0.005 0.0001" contype="1" conaffinity="0"/>')
        else:
            he = _pad3(o.half_extents)
            if planar:
                he[2] = hz
            lines.append(f'    <geom name="obs_{o.name}" type="box" '
                         f'pos="{_vs(_pad3(o.position))}" '
                         f'quat="{_vs(o.quaternion)}" size="{_vs(he)}" '
                         f'friction="{o.mu:.9g} 0.005 0.0001" contype="1" conaffinity="0"/>')
    if planar:
        lines += ['    <body name="object" pos="0 0 0">', *_planar_joints("object")]
    else:
        lines += [f'    <body name="object" pos="{_vs(q0[:3])}" quat="{_vs(q0[3:7])}">',
                  '      <freejoint name="object"/>']
    lines += [
        f'      <inertial pos="{_vs(_pad3(obj.com))}" mass="{obj.mass:.9g}" '
        f'diaginertia="{_vs(inert)}"/>',
        f'      <geom name="object" type="{shape}" size="{_geom_size(shape, size)}" '
        'friction="0 0 0" contype="1" conaffinity="1" condim="3"/>',
        "    </body>",
    ]
    for i in range(len(radii)):
        lines += ([f'    <body name="tip{i}" pos="0 0 0">', *_planar_joints(f"tip{i}")]
                  if planar else
                  [f'    <body name="tip{i}" pos="{_vs(start[i])}" quat="{_vs(tip_q0[i])}">',
                   f'      <freejoint name="tip{i}"/>'])
        lines += [
            f'      <inertial pos="0 0 0" mass="{cfg.tip_mass:.9g}" '
            f'diaginertia="{_vs([cfg.tip_inertia] * 3)}"/>',
            f'      <geom name="tip{i}" type="sphere" size="{radii[i]:.9g}" '
            f'friction="{mus[i]:.9g} {2.0 / 3.0 * mus[i] * cfg.patch:.9g} 0.0001" '
            f'contype="1" conaffinity="0" condim="{4 if cfg.patch > 0 else 3}"/>',
            "    </body>",
        ]
    lines.append("  </worldbody>")
    lines.append("</mujoco>")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- inputs


def _load(run_dir: Path) -> tuple[Scene, dict, dict]:
    if not run_dir.is_dir():
        raise UserError(f"{run_dir}: not a directory: expected a run directory")
    for name in ("scene.toml", "plan.json", "trajectory.csv"):
        if not (run_dir / name).is_file():
            raise UserError(f"{run_dir / name}: file not found: expected scene.toml, plan.json "
                            "and trajectory.csv in the run directory")
    scene = load_scene(run_dir / "scene.toml")
    try:
        plan = read_plan(run_dir / "plan.json")
    except ValueError as exc:
        raise UserError(" ".join(str(exc).split())[:300]) from None
    traj = read_trajectory_csv(run_dir / "trajectory.csv")
    return scene, plan, traj


def _interp_rows(t: np.ndarray, tq: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Linear interpolation of rows y (S0, ...) at times tq from times t (S0,)."""
    flat = y.reshape(len(t), -1)
    out = np.stack([np.interp(tq, t, flat[:, c]) for c in range(flat.shape[1])], axis=-1)
    return out.reshape((len(tq),) + y.shape[1:])


def _phase_of(traj: dict, centres_plan: np.ndarray, pos_plan: np.ndarray) -> np.ndarray:
    """Fractional phase per CSV row: the column if present, else nearest planned phase."""
    if traj["phase"] is not None:
        return traj["phase"]
    P = len(pos_plan)
    row = np.concatenate([traj["centres"].reshape(len(traj["t"]), -1), traj["position"]], 1)
    pts = np.concatenate([centres_plan.reshape(P, -1), pos_plan], axis=1)
    d = np.linalg.norm(row[:, None] - pts[None], axis=2)
    return np.maximum.accumulate(np.argmin(d, axis=1)).astype(float)


def build_problem(run_dir: str | Path, cfg: CheckConfig = DEFAULT_CONFIG) -> Problem:
    """Read a run directory and build the simulation inputs (UserError on bad files)."""
    run_dir = Path(run_dir)
    scene, plan, traj = _load(run_dir)
    where = str(run_dir / "plan.json")
    planar = int(scene.dim) == 2
    if planar:
        rc = float(dict(scene.object.size).get("corner_radius", 0.0) or 0.0)
        if scene.object.shape not in SUPPORTED_2D or rc > 0:
            raise NotImplementedError(scene.object.shape + (" (rounded)" if rc > 0 else "")
                                      + " in 2D")
    elif scene.object.shape not in SUPPORTED:
        raise NotImplementedError(scene.object.shape)
    phases = plan["phases"]
    P = len(phases)
    k = len(phases[0]["agents"])
    names = [a["name"] for a in phases[0]["agents"]]
    if traj["names"] != names:
        raise user_error(str(run_dir / "trajectory.csv"), "agents", traj["names"],
                         f"columns for the plan's agents {names}")

    def vec(a: dict, key: str) -> list:
        v = a.get(key)
        return [np.nan] * 3 if v is None else [np.nan if x is None else x for x in v]

    try:
        normal = np.array([[vec(a, "normal") for a in ph["agents"]] for ph in phases], float)
        force = np.array([[vec(a, "force") for a in ph["agents"]] for ph in phases], float)
        inc = np.array([[bool(a["in_contact"]) for a in ph["agents"]] for ph in phases])
        radii = np.array([float(a["radius"]) for a in phases[0]["agents"]])
        mus = np.array([float(a["mu"]) for a in phases[0]["agents"]])
        quat_p = np.array([ph["object_pose"]["quaternion"] for ph in phases], float)
        pos_p = np.array([ph["object_pose"]["position"] for ph in phases], float)
        cen_p = np.array([[vec(a, "fingertip_center") for a in ph["agents"]]
                          for ph in phases], float)
        tq_p = np.array([[a.get("fingertip_quaternion") or [np.nan] * 4 for a in ph["agents"]]
                         for ph in phases], float)
    except (KeyError, TypeError, ValueError):
        raise user_error(where, "phases", "malformed", "the plan.json layout") from None
    if np.any(radii <= 0) or np.any(mus < 0):
        raise user_error(where, "agents", "radius/mu", "radius > 0 and mu >= 0")
    quat_p /= np.linalg.norm(quat_p, axis=1, keepdims=True)
    ok = inc & np.all(np.isfinite(normal), axis=2) & np.all(np.isfinite(force), axis=2)
    normal = np.where(ok[..., None], normal, 0.0)
    force = np.where(ok[..., None], force, 0.0)
    cone = cone_ratio(force, normal, mus)
    # inward normals in the body frame per phase
    nb = np.einsum("pji,pkj->pki", np.stack([quat_to_matrix(q) for q in quat_p]), normal)
    nl = np.linalg.norm(nb, axis=2, keepdims=True)
    nb = np.where(nl > 1e-12, nb / np.maximum(nl, 1e-12), 0.0)

    dt = cfg.timestep
    T = float(traj["t"][-1])
    S = max(1, int(math.ceil(T / dt - 1e-9)))
    tc = np.arange(S) * dt                      # control times
    tr = np.arange(S + 1) * dt                  # recorded state times
    cen = _interp_rows(traj["t"], tc, traj["centres"])
    ref_pos = _interp_rows(traj["t"], tr, traj["position"])
    rq = _interp_rows(traj["t"], tr, traj["quaternion"])
    ref_quat = rq / np.linalg.norm(rq, axis=1, keepdims=True)
    ph = np.clip(np.interp(tc, traj["t"], _phase_of(traj, cen_p, pos_p)), 0, P - 1)
    j0 = np.floor(ph).astype(int)
    j1 = np.minimum(j0 + 1, P - 1)
    s = (ph - j0)[:, None, None]
    if cfg.force_interp == "linear":
        f = (1 - s) * force[j0] + s * force[j1]
    else:  # during phase j the force of phase j's mode (computed at its end) acts
        f = force[np.minimum(np.ceil(ph - 1e-9).astype(int), P - 1)]
    act = inc[j0] & (inc[j1] | (s[:, :, 0] < 1e-9))
    nbt = (1 - s) * nb[j0] + s * nb[j1]
    nbt /= np.maximum(np.linalg.norm(nbt, axis=2, keepdims=True), 1e-12)
    qc = _interp_rows(traj["t"], tc, traj["quaternion"])
    R = np.stack([quat_to_matrix(q / np.linalg.norm(q)) for q in qc])
    n = np.einsum("sij,skj->ski", R, nbt) * act[..., None]
    f = f * act[..., None]
    fn = np.maximum(np.sum(f * n, axis=2), 0.0)
    eye = np.eye(3)
    nn = n[..., :, None] * n[..., None, :]
    gain = cfg.kt * (eye - nn) + (fn / cfg.press)[..., None, None] * nn
    q0 = np.concatenate([traj["position"][0], traj["quaternion"][0]])
    rng = np.random.default_rng(cfg.seed)
    N = int(cfg.randomise)
    ms = np.concatenate([[1.0], rng.uniform(1 - cfg.spread, 1 + cfg.spread, N)])
    fs = np.concatenate([[1.0], rng.uniform(1 - cfg.spread, 1 + cfg.spread, N)])
    # tip orientations: plan's fingertip_quaternion, else carried with the object
    carried = quat_mul(quat_p[:, None], (quat_p[:1] * [1.0, -1.0, -1.0, -1.0])[:, None])
    tq_p = np.where(np.all(np.isfinite(tq_p), axis=2, keepdims=True), tq_p, carried)
    tq_p /= np.linalg.norm(tq_p, axis=2, keepdims=True)
    for j in range(1, P):
        tq_p[j] *= np.where(np.sum(tq_p[j] * tq_p[j - 1], axis=1) < 0, -1.0, 1.0)[:, None]
    tq = slerp(tq_p[j0].reshape(-1, 4), tq_p[j1].reshape(-1, 4),
               np.repeat(s[:, 0, 0], k)).reshape(S, k, 4)
    xml = build_xml(scene, radii, mus, traj["centres"][0], tq_p[0], q0, cfg)
    qinit = None
    if planar:  # object x, y, yaw, then every tip's x, y, yaw (unwrapped later by MuJoCo)
        qinit = np.concatenate([[q0[0], q0[1], _yaw(q0[3:7])]] + [
            [traj["centres"][0][i][0], traj["centres"][0][i][1], _yaw(tq_p[0][i])]
            for i in range(k)])
    lead = 0.0
    if traj["phase"] is not None and np.any(traj["phase"] > 0):
        lead = float(traj["t"][max(int(np.argmax(traj["phase"] > 0)) - 1, 0)])
    vel = np.concatenate([np.gradient(cen, dt, axis=0) if S > 1 else np.zeros_like(cen),
                          _ang_vel(tq, dt)], axis=2)
    return Problem(xml, k, dt, tr, cen, gain, f, ref_pos, ref_quat, q0, ms, fs, tq, vel,
                   np.asarray(scene.gravity, float), min(lead, 0.1), names, cfg.damping,
                   cfg.kr, cfg.rot_damping, cfg.contact_dist,
                   float(np.max(cone)) if cone.size else float("nan"), planar, qinit)


def _ang_vel(q: np.ndarray, dt: float) -> np.ndarray:
    """World angular velocities (S, k, 3) of unit quaternion tracks q (S, k, 4)."""
    if len(q) < 2:
        return np.zeros(q.shape[:-1] + (3,))
    dq = quat_mul(q[1:], q[:-1] * np.array([1.0, -1.0, -1.0, -1.0]))
    dq = np.where(dq[..., :1] < 0, -dq, dq)
    w = 2.0 * dq[..., 1:] / dt  # small-angle: rotation vector per step
    w = np.concatenate([w[:1], 0.5 * (w[1:] + w[:-1]), w[-1:]], axis=0)
    return w


def cone_ratio(force: np.ndarray, normal: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """|f_t| / (mu f_n) per phase and agent (P, k) from forces and inward normals (P, k, 3)
    and mu (k,): 1 = on the friction cone edge, > 1 outside; 0 where there is no force."""
    fn = np.sum(force * normal, axis=-1)
    ft = np.linalg.norm(force - fn[..., None] * normal, axis=-1)
    cap = np.asarray(mu, float)[None, :] * np.maximum(fn, 0.0)
    return np.where(np.linalg.norm(force, axis=-1) > 1e-12,
                    np.where(cap > 1e-15, ft / np.maximum(cap, 1e-300), np.inf), 0.0)


# ----------------------------------------------------------------------------- backends


def _ids(m: Any, k: int) -> tuple[int, np.ndarray, np.ndarray, int]:
    """object body, tip bodies (k,), geoms whose friction is randomised, object geom."""
    import mujoco

    ob = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    og = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object")
    tips = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"tip{i}")
                     for i in range(k)])
    fric = np.array([g for g in range(m.ngeom) if g != og])
    return ob, tips, fric, og


def _model(xml: str) -> Any:
    import mujoco

    return mujoco.MjModel.from_xml_string(xml)


def _free_state(xp, qpos, qvel, k: int, planar: bool):
    """(qpos (7 + 7 k,), qvel (6 + 6 k,)) in the free-joint layout (object, then tips: pos,
    quat; lin. vel, ang. vel) of a state; 2D planar-joint states (x, y, yaw per body) are
    mapped to z = 0 and rotations about z (xp = np or jnp)."""
    if not planar:
        return qpos, qvel
    qp = qpos.reshape(k + 1, 3)
    qv = qvel.reshape(k + 1, 3)
    z = xp.zeros_like(qp[:, :1])
    half = 0.5 * qp[:, 2:3]
    q7 = xp.concatenate([qp[:, :2], z, xp.cos(half), z, z, xp.sin(half)], axis=1)
    v6 = xp.concatenate([qv[:, :2], z, z, z, qv[:, 2:3]], axis=1)
    return q7.reshape(-1), v6.reshape(-1)


def _wrench(xp, qpos, qvel, c, K, f, qr, vr, mg, pb: Problem):
    """Applied wrenches (k, 6) on the tips from their free-joint state (xp = np or jnp):
    stiffness K to the planned centre c, feed-forward force f, damping of the velocity
    error against the planned velocity vr[:, :3]; orientation servo to qr with damping of
    the angular-velocity error against vr[:, 3:] (velocity feed-forward: no lag)."""
    k = c.shape[0]
    qp = qpos[7:].reshape(k, 7)
    qv = qvel[6:].reshape(k, 6)
    x, q = qp[:, :3], qp[:, 3:]
    F = xp.einsum("kij,kj->ki", K, c - x) + f - pb.damping * (qv[:, :3] - vr[:, :3]) + mg
    w, v = q[:, :1], q[:, 1:]
    # world angular velocity = R(q) w_local
    wl = qv[:, 3:]
    t = 2.0 * xp.cross(v, wl)
    ww = wl + w * t + xp.cross(v, t)
    # error rotation qr * conj(q): small-angle rotation vector 2 * sign(w) * vec
    ew = qr[:, :1] * w + xp.sum(qr[:, 1:] * v, axis=1, keepdims=True)
    ev = -qr[:, :1] * v + w * qr[:, 1:] - xp.cross(qr[:, 1:], v)
    err = 2.0 * xp.where(ew < 0, -ev, ev)
    tau = pb.kr * err - pb.rot_damping * (ww - vr[:, 3:])
    return xp.concatenate([F, tau], axis=1)


def run_mujoco(pb: Problem) -> tuple[np.ndarray, np.ndarray]:
    """C MuJoCo, one world after another: object qpos (B, S + 1, 7) and the number of
    object contacts within contact_dist (B, S + 1) (index 0 = start)."""
    import mujoco

    m = _model(pb.xml)
    ob, tips, fric, og = _ids(m, pb.k)
    B = len(pb.mass_scale)
    S = len(pb.centre)
    poses = np.zeros((B, S + 1, 7))
    ncon = np.zeros((B, S + 1), int)
    m0, i0, f0 = m.body_mass.copy(), m.body_inertia.copy(), m.geom_friction.copy()
    mg = -m.body_mass[tips[0]] * pb.gravity
    for b in range(B):
        m.body_mass[:] = m0
        m.body_inertia[:] = i0
        m.geom_friction[:] = f0
        m.body_mass[ob] *= pb.mass_scale[b]
        m.body_inertia[ob] *= pb.mass_scale[b]
        m.geom_friction[fric, :2] *= pb.friction_scale[b]  # sliding and torsional
        d = mujoco.MjData(m)
        if pb.qinit is not None:
            d.qpos[:] = pb.qinit
        mujoco.mj_forward(m, d)
        qp, qv = _free_state(np, d.qpos, d.qvel, pb.k, pb.planar)
        poses[b, 0] = qp[:7]
        ncon[b, 0] = _count_c(d, og, pb.contact_dist)
        for s in range(S):
            d.xfrc_applied[tips] = _wrench(np, qp, qv, pb.centre[s], pb.gain[s],
                                           pb.force[s], pb.tip_quat[s], pb.vel[s], mg, pb)
            mujoco.mj_step(m, d)
            qp, qv = _free_state(np, d.qpos, d.qvel, pb.k, pb.planar)
            poses[b, s + 1] = qp[:7]
            ncon[b, s + 1] = _count_c(d, og, pb.contact_dist)
    return poses, ncon


def _count_c(d: Any, og: int, dist: float) -> int:
    n = d.ncon
    if n == 0:
        return 0
    g = d.contact.geom[:n]
    return int(np.sum(np.any(g == og, axis=1) & (d.contact.dist[:n] < dist)))


def _import_mjx():
    """mujoco.mjx, imported with its start-up notices ("Failed to import warp") sent to
    stderr: stdout of ``jaxdex check`` must stay pure JSON."""
    import contextlib
    import sys

    with contextlib.redirect_stdout(sys.stderr):
        from mujoco import mjx
    return mjx


@cache
def _mjx_chunk(pb_static: tuple):
    import jax
    import jax.numpy as jnp

    mjx = _import_mjx()

    damping, kr, rot_damping, planar = pb_static
    consts = Problem.__new__(Problem)
    consts.damping, consts.kr, consts.rot_damping = damping, kr, rot_damping

    def one(mx, d, centre, gain, force, tquat, vel, tips, mg, og, cdist):
        def body(d, inp):
            c, K, f, qr, vr = inp
            k = c.shape[0]
            qp, qv = _free_state(jnp, d.qpos, d.qvel, k, planar)
            w = _wrench(jnp, qp, qv, c, K, f, qr, vr, mg, consts)
            d = mjx.step(mx, d.replace(xfrc_applied=d.xfrc_applied.at[tips].set(w)))
            con = d._impl.contact
            hit = ((con.geom[:, 0] == og) | (con.geom[:, 1] == og)) & (con.dist < cdist)
            return d, (_free_state(jnp, d.qpos, d.qvel, k, planar)[0][:7], jnp.sum(hit))
        return jax.lax.scan(body, d, (centre, gain, force, tquat, vel))

    def batched(mx, axes, d, centre, gain, force, tquat, vel, tips, mg, og, cdist):
        f = jax.vmap(one, in_axes=(axes.tree, 0) + (None,) * 9)
        return f(mx, d, centre, gain, force, tquat, vel, tips, mg, og, cdist)

    return jax.jit(batched, static_argnums=(1,))


class _Axes:
    """Hashable (static) wrapper of the model's vmap in_axes tree."""

    def __init__(self, tree: Any) -> None:
        self.tree = tree

    def __hash__(self) -> int:
        return 0

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Axes)


def run_mjx(pb: Problem, chunk: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """MJX, all worlds at once (vmap), scanned in chunks; same outputs as run_mujoco."""
    import jax
    import jax.numpy as jnp

    mjx = _import_mjx()

    m = _model(pb.xml)
    ob, tips, fric, og = _ids(m, pb.k)
    B = len(pb.mass_scale)
    S = len(pb.centre)
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    mx = mjx.put_model(m)
    ms = jnp.asarray(pb.mass_scale, dtype)
    fs = jnp.asarray(pb.friction_scale, dtype)
    bm = jnp.broadcast_to(mx.body_mass, (B,) + mx.body_mass.shape).at[:, ob].multiply(ms)
    bi = jnp.broadcast_to(mx.body_inertia, (B,) + mx.body_inertia.shape)
    bi = bi.at[:, ob].multiply(ms[:, None])
    gf = jnp.broadcast_to(mx.geom_friction, (B,) + mx.geom_friction.shape)
    gf = gf.at[:, fric, :2].multiply(fs[:, None, None])
    mxb = mx.tree_replace({"body_mass": bm, "body_inertia": bi, "geom_friction": gf})
    axes = jax.tree.map(lambda _: None, mx).tree_replace(
        {"body_mass": 0, "body_inertia": 0, "geom_friction": 0})
    d0 = mjx.make_data(mx)
    if pb.qinit is not None:
        d0 = d0.replace(qpos=jnp.asarray(pb.qinit, dtype))
    d0 = jax.tree.map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), d0)
    d0 = jax.vmap(mjx.forward, in_axes=(axes, 0))(mxb, d0)
    mg = -m.body_mass[tips[0]] * pb.gravity
    nchunk = -(-S // chunk)
    pad = nchunk * chunk - S

    def padded(a: np.ndarray) -> Any:
        a = np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]) if pad else a
        return jnp.asarray(a, dtype)

    cen, gain, frc, tq, vel = (padded(x) for x in (pb.centre, pb.gain, pb.force, pb.tip_quat,
                                                    pb.vel))
    fn = _mjx_chunk((float(pb.damping), float(pb.kr), float(pb.rot_damping), bool(pb.planar)))
    c0 = d0._impl.contact
    hit0 = ((c0.geom[..., 0] == og) | (c0.geom[..., 1] == og)) & (c0.dist < pb.contact_dist)
    p0 = np.stack([_free_state(np, q, v, pb.k, pb.planar)[0][:7]
                   for q, v in zip(np.asarray(d0.qpos), np.asarray(d0.qvel), strict=True)])
    poses, ncon = [p0[:, None]], [np.asarray(jnp.sum(hit0, -1))[:, None]]
    d = d0
    args = (jnp.asarray(tips), jnp.asarray(mg, dtype), og, jnp.asarray(pb.contact_dist, dtype))
    for c in range(nchunk):
        sl = slice(c * chunk, (c + 1) * chunk)
        d, (q, nc) = fn(mxb, _Axes(axes), d, cen[sl], gain[sl], frc[sl], tq[sl], vel[sl],
                        *args)
        poses.append(np.asarray(q))
        ncon.append(np.asarray(nc))
    return (np.concatenate(poses, axis=1)[:, : S + 1],
            np.concatenate(ncon, axis=1)[:, : S + 1])


# ----------------------------------------------------------------------------- verdict


def errors(pb: Problem, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and rotation error (deg) traces (B, S + 1) against the plan."""
    pe = np.linalg.norm(poses[..., :3] - pb.ref_pos, axis=-1)
    q = poses[..., 3:7] / np.linalg.norm(poses[..., 3:7], axis=-1, keepdims=True)
    ae = np.degrees(quat_angle(q, pb.ref_quat))
    return pe, ae


def verdict(pb: Problem, poses: np.ndarray, ncon: np.ndarray, cfg: CheckConfig) -> dict:
    """JSON-ready verdict from simulated object poses (B, S + 1, 7) and contacts (B, S + 1)."""
    pe, ae = errors(pb, poses)
    finite = np.all(np.isfinite(poses), axis=(1, 2))
    pe = np.where(np.isfinite(pe), pe, np.inf)
    ae = np.where(np.isfinite(ae), ae, np.inf)
    after = pb.t >= pb.lead - 1e-12
    minc = np.min(np.where(after, ncon, 10**6), axis=1)
    pmax, amax = pe.max(axis=1), ae.max(axis=1)
    dropped = pmax > cfg.drop_dist
    ok = finite & (pmax <= cfg.pos_tol) & (amax <= cfg.ang_tol) & (minc >= 1) & ~dropped
    worlds = []
    for b in range(len(ok)):
        reasons = []
        if not finite[b]:
            reasons.append("simulation diverged")
        if dropped[b]:
            reasons.append("object dropped")
        elif pmax[b] > cfg.pos_tol:
            reasons.append("position error")
        if amax[b] > cfg.ang_tol:
            reasons.append("rotation error")
        if minc[b] < 1:
            reasons.append("lost all contacts")
        worlds.append({"pass": bool(ok[b]), "mass_scale": float(pb.mass_scale[b]),
                       "friction_scale": float(pb.friction_scale[b]),
                       "max_pos_error": _num(pmax[b]), "max_ang_error_deg": _num(amax[b]),
                       "t_worst_pos": float(pb.t[int(np.argmax(pe[b]))]),
                       "min_contacts": int(minc[b]), "final_pos_error": _num(pe[b, -1]),
                       "reasons": reasons})
    rate = float(np.mean(ok[1:])) if len(ok) > 1 else None
    passed = bool(ok[0]) and (rate is None or rate >= cfg.min_rate - 1e-12)
    return {"pass": passed, "nominal_pass": bool(ok[0]), "randomised": len(ok) - 1,
            "randomised_pass_rate": rate, "worst_pos_error": _num(pmax.max()),
            "worst_ang_error_deg": _num(amax.max()),
            "nominal_pos_error": _num(pmax[0]), "nominal_ang_error_deg": _num(amax[0]),
            "min_contacts": int(minc.min()), "worlds": worlds}


def _num(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def check_config(**kw: Any) -> CheckConfig:
    """CheckConfig with keyword overrides, validated (UserError)."""
    cfg = CheckConfig()._replace(**{k: v for k, v in kw.items() if v is not None})
    if cfg.force_interp not in ("phase", "linear"):
        raise user_error("check", "force_interp", cfg.force_interp, "'phase' or 'linear'")
    if cfg.backend not in BACKENDS:
        raise user_error("check", "backend", cfg.backend, f"one of {list(BACKENDS)}")
    for key in ("pos_tol", "ang_tol", "timestep", "press", "kt", "tip_mass"):
        v = getattr(cfg, key)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise user_error("check", key, v, "a positive number")
    if not (isinstance(cfg.patch, (int, float)) and 0 <= cfg.patch < 0.05):
        raise user_error("check", "patch", cfg.patch, "a contact-patch radius in [0, 0.05) m")
    if not (0 <= cfg.spread < 1):
        raise user_error("check", "spread", cfg.spread, "a number in [0, 1)")
    if not (isinstance(cfg.randomise, int) and cfg.randomise >= 0):
        raise user_error("check", "randomise", cfg.randomise, "an integer >= 0")
    return cfg


def check_problem(pb: Problem, cfg: CheckConfig) -> tuple[dict, np.ndarray, np.ndarray]:
    """Simulate on cfg.backend; (verdict, poses, contacts)."""
    if cfg.backend == "mjx":
        poses, ncon = run_mjx(pb, cfg.chunk)
    else:
        poses, ncon = run_mujoco(pb)
    return verdict(pb, poses, ncon, cfg), poses, ncon


def check_run(run_dir: str | Path, cfg: CheckConfig = DEFAULT_CONFIG) -> dict:
    """Physics check of a run directory (scene.toml, plan.json, trajectory.csv)."""
    try:
        pb = build_problem(run_dir, cfg)
    except NotImplementedError as exc:
        return {"pass": False, "nominal_pass": False, "supported": False,
                "error": f"object shape {exc} is not supported by the check "
                         f"(supported: {', '.join(SUPPORTED)}; 2D: {', '.join(SUPPORTED_2D)} "
                         "without rounded corners)", "backend": cfg.backend}
    out, _, _ = check_problem(pb, cfg)
    head = {"pass": out.pop("pass"), "backend": cfg.backend, "supported": True,
            "duration": float(pb.t[-1]), "steps": len(pb.centre),
            "pos_tol": cfg.pos_tol, "ang_tol_deg": cfg.ang_tol, "spread": cfg.spread,
            "max_cone_ratio": _num(pb.cone_ratio), "warnings": []}
    if np.isfinite(pb.cone_ratio) and pb.cone_ratio > 0.97:
        head["warnings"].append(
            f"planned forces on the friction cone edge (max |f_t|/(mu f_n) = "
            f"{pb.cone_ratio:.3f}): no margin for slip; plan with a friction margin")
    return head | out


# ----------------------------------------------------------------------------- demo runs


def demo_run(out: str | Path, *, shape: str = "box", lift: float = 0.02,
             turn_deg: float = 20.0, phases: int = 4, grip: float = 1.0, mu: float = 0.8,
             dt: float = 0.005) -> Path:
    """Write a hand-built run directory: a 6 cm box (or 3 cm-radius sphere) of 150 g at
    z = 0.1 held by three 1 cm tips (at mid-height: +x, -x, -y faces; sphere: equator at
    90/210/330 deg) that lift it by ``lift`` and turn it by ``turn_deg`` about z in
    ``phases`` phases, contacts fixed on the body; forces from jaxdex.force.solve_exact
    (pyramid LP, f_min = grip N). Writes scene.toml, plan.json, trajectory.csv."""
    from jaxdex.force import solve_exact
    from jaxdex.planjson import write_plan
    from jaxdex.scene import parse_scene, scene_to_toml
    from jaxdex.timing import write_trajectory_csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if shape == "box":
        h = 0.03
        size = {"half_extents": [h, h, h]}
        contacts = np.array([[h, 0, 0], [-h, 0, 0], [0, -h, 0]])
    else:
        h = 0.03
        size = {"radius": h}
        ang = np.radians([90.0, 210.0, 330.0])
        contacts = h * np.stack([np.cos(ang), np.sin(ang), np.zeros(3)], 1)
    normals_b = -contacts / np.linalg.norm(contacts, axis=1, keepdims=True)
    names = ["thumb", "index", "middle"]
    start = np.array([0.0, 0.0, 0.1])
    data = {"name": f"demo_{shape}", "dim": 3, "gravity": [0.0, 0.0, -9.81],
            "object": {"shape": shape, "mass": 0.15, **size},
            "agents": [{"name": n, "radius": 0.01, "mu": mu, "f_min": grip,
                        "contact": c.tolist()} for n, c in zip(names, contacts, strict=True)],
            "obstacles": [{"name": "table", "shape": "plane", "mu": 0.5,
                           "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0]}],
            "task": {"kind": "object_manipulation",
                     "start": {"position": start.tolist(), "quaternion": [1.0, 0, 0, 0]},
                     "goal": {"position": (start + [0, 0, lift]).tolist(),
                              "quaternion": [math.cos(math.radians(turn_deg) / 2), 0, 0,
                                             math.sin(math.radians(turn_deg) / 2)]}}}
    scene = parse_scene(data, "demo")
    (out / "scene.toml").write_text(scene_to_toml(scene), encoding="utf-8")
    mass = 0.15
    wrench = np.concatenate([mass * np.array(scene.gravity), np.zeros(3)])
    plist = []
    for j in range(phases + 1):
        s = j / phases
        half = math.radians(turn_deg) * s / 2
        q = np.array([math.cos(half), 0.0, 0.0, math.sin(half)])
        p = start + np.array([0.0, 0.0, lift * s])
        R = quat_to_matrix(q)
        pts = p + contacts @ R.T
        nrm = normals_b @ R.T
        res = solve_exact(pts, nrm, mu, wrench, com=p, f_min=grip)
        if not res.feasible:
            raise ValueError("demo grasp infeasible")
        agents = [{"name": names[i], "mode": "0", "in_contact": True, "radius": 0.01, "mu": mu,
                   "f_min": grip, "contact_point": pts[i].tolist(), "normal": nrm[i].tolist(),
                   "fingertip_center": (pts[i] - 0.01 * nrm[i]).tolist(),
                   "force": np.asarray(res.forces[i]).tolist()} for i in range(3)]
        plist.append({"t": 0.25 * j, "ok": True,
                      "object_pose": {"position": p.tolist(), "quaternion": q.tolist()},
                      "agents": agents, "obstacle_contacts": []})
    from jaxdex.planjson import scene_dict

    d = {"format": "jaxdex.plan/1", "seed": 0, "feasible": True, "energy": 0.0}
    sd = scene_dict(scene)
    d["scene"] = sd.pop("scene")
    d.update(sd)
    d["phases"] = plist
    write_plan(out / "plan.json", d)
    write_trajectory_csv(out / "trajectory.csv", d, dt=dt)
    return out


PERTURBATIONS = ("no_force", "off", "no_friction", "reverse")


def perturb_run(src: str | Path, dst: str | Path, kind: str, *, agent: int = 0,
                off: float = 0.02, dt: float = 0.005) -> Path:
    """Copy run directory src to dst with a negative control applied to plan.json and
    trajectory.csv re-timed: "no_force" (agent's force zero in every phase), "off" (every
    tip centre moved ``off`` outward along its normal), "no_friction" (every agent's
    mu = 0), "reverse" (agent's tip-centre sequence reversed in time)."""
    import json
    import shutil

    from jaxdex.planjson import write_plan
    from jaxdex.timing import write_trajectory_csv

    if kind not in PERTURBATIONS:
        raise ValueError(f"kind = {kind!r}: expected one of {PERTURBATIONS}")
    src, dst = Path(src), Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy(src / "scene.toml", dst / "scene.toml")
    d = json.loads((src / "plan.json").read_text(encoding="utf-8"))
    phases = d["phases"]
    if kind == "no_force":
        for ph in phases:
            ph["agents"][agent]["force"] = [0.0, 0.0, 0.0]
    elif kind == "off":
        for ph in phases:
            for a in ph["agents"]:
                a["fingertip_center"] = (np.asarray(a["fingertip_center"])
                                         - off * np.asarray(a["normal"])).tolist()
    elif kind == "no_friction":
        for a in d.get("agents", []):
            a["mu"] = 0.0
        for ph in phases:
            for a in ph["agents"]:
                a["mu"] = 0.0
    else:
        seq = [ph["agents"][agent]["fingertip_center"] for ph in phases][::-1]
        for ph, c in zip(phases, seq, strict=True):
            ph["agents"][agent]["fingertip_center"] = c
    write_plan(dst / "plan.json", d)
    write_trajectory_csv(dst / "trajectory.csv", d, dt=dt)
    return dst


__all__ = ["BACKENDS", "PERTURBATIONS", "SUPPORTED", "SUPPORTED_2D", "CheckConfig", "Problem",
           "build_problem", "build_xml", "check_config", "check_problem", "check_run",
           "demo_run", "errors", "perturb_run", "run_mjx", "run_mujoco", "verdict"]

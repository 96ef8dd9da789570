"""Scene files: TOML format, loading and validation.

``load_scene(path) -> Scene`` reads a TOML file; ``parse_scene(data, where) -> Scene``
validates an already parsed mapping (``where`` names the source in messages).
Every mistake raises :class:`jaxdex.errors.UserError` with a one-line message
``FILE: KEY = VALUE: expected ...``. ``scene_to_toml(scene)`` writes a scene back
(canonical form; ``parse_scene(tomllib.loads(scene_to_toml(s)))`` equals ``s``).

Units are SI (m, kg, s, N, rad). All arrays in the result are read-only numpy float64
and 3D: a 2D scene lives in the plane z = 0 (vectors get z = 0, orientations are
quaternions about z). Unknown keys are errors at every level.

Top level
---------
``name``             str, default: file stem (``"scene"`` for parse_scene).
``dim``              2 or 3, default: from ``object.shape``; must agree with it.
``gravity``          vector (dim), m/s^2. Default [0, 0, -9.81] (3D), [0, -9.81] (2D).
``external_wrench``  extra constant wrench on the object, world frame, torque about the
                     centre of mass: 3D [fx, fy, fz, tx, ty, tz]; 2D [fx, fy, tz].
                     Default zero. (Gravity is NOT included; Scene.external_wrench is
                     this extra wrench only.)
``[object]``         the manipulated rigid body (required).
``[[agents]]``       one table per fingertip / end effector (at least one).
``[[obstacles]]``    static surfaces (optional, may be pseudo-agents).
``[task]``           start pose and goal (required).
``[planner]``        local planner settings (optional).

``[object]``
------------
``shape``  3D: "sphere", "box", "cylinder", "ellipsoid", "superquadric";
           2D: "disk", "ellipse", "rectangle".
size keys (m), all positive, directly in the table:
           sphere, disk: ``radius``; box: ``half_extents`` [hx, hy, hz];
           cylinder: ``radius``, ``half_length`` (axis = body z);
           ellipsoid: ``semi_axes`` [a, b, c]; ellipse: ``semi_axes`` [a, b];
           superquadric: ``semi_axes`` [a, b, c], ``exponents`` [e1, e2] with
           0.1 <= e <= 2 (convex; see jaxdex.kernels.shapes for the convention);
           rectangle: ``half_extents`` [hx, hy] (outer), ``corner_radius`` (default 0,
           0 <= r <= min(hx, hy)).
``mass``   kg, > 0 (required).
``com``    centre of mass in the body frame (dim), default origin; inside the body.

``[[agents]]``
--------------
``name``     str, unique, default "a0", "a1", ...
``radius``   fingertip radius (m, > 0): a sphere in 3D, a disk in 2D (required).
``mu``       friction coefficient with the object, >= 0 (required).
``f_min``    minimum normal force (N), >= 0, default 0.
``contact``  initial contact point in the OBJECT BODY frame (dim), on the object
             surface within 1 mm (required). The fingertip centre is
             contact + radius * outward normal.
``robot``    optional robot chain that carries the fingertip (DESIGN.md 2.8), one of
             "three_arms/arm0".."arm2" (PUMA 560 arms around a table, ball radius
             0.015), "puma560/tip" (one PUMA, ball 0.015), "puma_hand/f0".."f2" (the
             hand's fingertips, radius 0.012); ``radius`` must equal that sphere's,
             each chain at most once, one model per scene. Without an explicit
             workspace the agent gets the chain's conservative reachable shell
             (``jaxdex.robots.reach.workspace_for``).
``[agents.workspace]``  optional region the fingertip CENTRE must stay in (world):
             ``shape`` "sphere" (``center``, ``radius``), "box" (``center``,
             ``half_extents``, axis-aligned; 2D boxes get z half-extent 0) or "shell"
             (``center``, outer ``radius``, inner ``inner_radius`` (0 <= inner_radius < radius):
             inner_radius <= |c - center| <= radius). It must contain the initial fingertip
             centre (at the start pose).
Fingertips must not overlap each other or penetrate obstacles at the start.

``[robot]`` (optional; only with agents that name a robot)
----------------------------------------------------------
``margin``   m, >= 0, default 0.01: widening of the derived reachable shells.
``reach``    "shell" (default): robot agents without a workspace get the conservative
             reachable shell (never penalises a reachable point); "inscribed" (puma_hand
             only): a sphere around the start fingertip centre inside the finger's reach
             (closed-form finger IK, joint ranges shrunk by 0.02 rad, radius <= 3 cm), so
             planned fingertip centres are reachable (an under-approximation).
``palm_position`` (3), ``palm_quaternion`` [w, x, y, z]: the palm (PUMA flange) pose
             held during a puma_hand plan, default [0.5, 0, 0.5], [0, 1, 0, 0] (palm
             facing down); only for puma_hand agents.

``[[obstacles]]``
-----------------
``name`` str, unique (required); ``mu`` >= 0 (required); ``shape`` "plane" or "box".
plane: ``point`` (dim), ``normal`` (dim, non-zero, normalised; points OUT of the
       obstacle into free space; in 2D the plane is a line).
box:   ``position`` (dim), ``half_extents`` (dim, > 0; 2D: z half-extent 0),
       orientation ``quaternion`` [w, x, y, z] (3D, default identity) or ``angle``
       (2D, rad, default 0).
At the start and goal poses the object must not penetrate any obstacle by more than
1 um (touching is fine; planes are checked exactly by support functions, boxes by a
conservative separating-axis test that may reject a pose within a few mm of a box edge
for curved objects).

``[task]``
----------
``kind``   "object_manipulation" (goal pose only), "grasp_adjustment" (goal contacts
           only), "dextrous_manipulation" (both); default: inferred from what is given.
``[task.start]``  object pose: ``position`` (dim, required); orientation
           ``quaternion`` [w, x, y, z] in 3D (default identity; normalised when its
           norm is within 1e-3 of 1, else an error) or ``angle`` in 2D (rad, default 0).
``[task.goal]``   same keys as start.
``goal_contacts`` list of k points (dim each, body frame, on the surface within 1 mm),
           one per agent in agent order.
``planner`` which planner ``jaxdex plan --planner auto`` (the default) runs: "local"
           (annealing over V between start and goal), "global" (A* with relocation and
           pseudo-agents, ``jaxdex.global_plan``) or "auto" (default: global when the
           goal is far and carrying the start grasp there fails, see
           ``global_plan.needs_global``); ``--planner local|global`` overrides it.

``[planner]`` (all optional)
----------------------------
``chains`` and ``steps`` (ints >= 1, defaults 1024 and 1000: what ``jaxdex plan`` runs
when its ``--chains`` / ``--steps`` are not given), ``phases`` (int >= 1, default 16),
``substeps`` (RK4 substeps per phase, int >= 1, default 8), ``v_max`` (sliding speed,
m/s, > 0, default 0.02), ``w_max`` (rolling rate, rad/s, > 0, default 2.0),
``sliding`` (true / false, default true; false removes the sliding symbols (+-vx, +-vy;
2D +-v) from the annealing alphabet: agents then only hold and roll),
``phase_time`` (s, > 0, default 0.25), and the energy weights (>= 0): ``Kc`` collision
(default 100), ``Ke`` equilibrium (10), ``Kf`` force sum (0.01 per N), ``Kg`` symbol
changes (0.1), ``Kw`` workspace (10), ``Kgoal`` goal contacts (10), ``Krel``
relocations (1).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from jaxdex.errors import UserError, user_error
from jaxdex.kernels import shapes

TASK_KINDS = ("object_manipulation", "grasp_adjustment", "dextrous_manipulation")
TASK_PLANNERS = ("auto", "local", "global")
CONTACT_TOL = 1e-3  # m, contact points must lie this close to the surface
PENETRATION_TOL = 1e-6  # m
QUAT_TOL = 1e-3  # accepted deviation of |q| from 1 (then normalised)

PLANNER_DEFAULTS: dict[str, float | int | bool] = {
    "chains": 1024,
    "steps": 1000,
    "phases": 16,
    "substeps": 8,
    "v_max": 0.02,
    "w_max": 2.0,
    "sliding": True,
    "phase_time": 0.25,
    "Kc": 100.0,
    "Ke": 10.0,
    "Kf": 0.01,
    "Kg": 0.1,
    "Kw": 10.0,
    "Kgoal": 10.0,
    "Krel": 1.0,
}


@dataclass(frozen=True)
class Pose:
    """position (3,), quaternion (4,) [w, x, y, z] unit."""

    position: np.ndarray
    quaternion: np.ndarray


@dataclass(frozen=True)
class ObjectSpec:
    """shape name, size dict (shapes.SIZE_KEYS; vectors as arrays), mass, com (3,)."""

    shape: str
    size: dict[str, Any]
    mass: float
    com: np.ndarray


@dataclass(frozen=True)
class WorkspaceSpec:
    """Region for the fingertip centre: sphere (center, radius), box (center, half_extents)
    or shell (center, radius = outer radius, inner_radius)."""

    shape: str
    center: np.ndarray
    radius: float | None = None
    half_extents: np.ndarray | None = None
    inner_radius: float | None = None

    def contains(self, point: np.ndarray, tol: float = 1e-9) -> bool:
        d = np.asarray(point, float) - self.center
        if self.shape == "sphere":
            return bool(np.linalg.norm(d) <= self.radius + tol)
        if self.shape == "shell":
            r = float(np.linalg.norm(d))
            return bool(self.inner_radius - tol <= r <= self.radius + tol)
        return bool(np.all(np.abs(d) <= self.half_extents + tol))


@dataclass(frozen=True)
class RobotSetup:
    """Scene ``[robot]`` table: shell margin (m), reach kind, held palm pose (puma_hand)."""

    margin: float = 0.01
    palm_position: np.ndarray | None = None
    palm_quaternion: np.ndarray | None = None
    reach: str = "shell"


@dataclass(frozen=True)
class AgentSpec:
    """One fingertip: name, radius, mu, f_min, contact (3,) body frame, workspace, robot."""

    name: str
    radius: float
    mu: float
    f_min: float
    contact: np.ndarray
    workspace: WorkspaceSpec | None = None
    robot: str | None = None


@dataclass(frozen=True)
class ObstacleSpec:
    """Static plane (point, normal out of the obstacle) or box (position, quaternion,
    half_extents)."""

    name: str
    shape: str
    mu: float
    point: np.ndarray | None = None
    normal: np.ndarray | None = None
    position: np.ndarray | None = None
    quaternion: np.ndarray | None = None
    half_extents: np.ndarray | None = None


@dataclass(frozen=True)
class TaskSpec:
    """kind, start Pose, goal Pose | None, goal_contacts (k, 3) body frame | None,
    planner ("auto", "local" or "global": what ``jaxdex plan --planner auto`` runs)."""

    kind: str
    start: Pose
    goal: Pose | None = None
    goal_contacts: np.ndarray | None = None
    planner: str = "auto"


@dataclass(frozen=True)
class PlannerSpec:
    """Local planner settings and energy weights (see module docstring for defaults)."""

    chains: int = 1024
    steps: int = 1000
    phases: int = 16
    substeps: int = 8
    v_max: float = 0.02
    w_max: float = 2.0
    sliding: bool = True
    phase_time: float = 0.25
    Kc: float = 100.0
    Ke: float = 10.0
    Kf: float = 0.01
    Kg: float = 0.1
    Kw: float = 10.0
    Kgoal: float = 10.0
    Krel: float = 1.0


@dataclass(frozen=True)
class Scene:
    """A validated scene; arrays are read-only float64, 3D (z = 0 in 2D)."""

    name: str
    path: str | None
    dim: int
    object: ObjectSpec
    agents: tuple[AgentSpec, ...]
    obstacles: tuple[ObstacleSpec, ...]
    task: TaskSpec
    gravity: np.ndarray
    external_wrench: np.ndarray
    planner: PlannerSpec
    source: dict = field(default_factory=dict, compare=False, repr=False)
    robot: RobotSetup | None = None

    def tip_center(self, i: int, pose: Pose | None = None) -> np.ndarray:
        """World centre (3,) of agent i's fingertip at its contact (default: start pose)."""
        pose = self.task.start if pose is None else pose
        a = self.agents[i]
        n = shapes.normal(self.object.shape, self.object.size, a.contact)
        return pose.position + quat_to_matrix(pose.quaternion) @ (a.contact + a.radius * n)


# ----------------------------------------------------------------------------- maths


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion [w, x, y, z] (normalised first)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_about_z(angle: float) -> np.ndarray:
    """Quaternion (4,) of a rotation by ``angle`` rad about z."""
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _ro(a: Any) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


# ----------------------------------------------------------------------- validators


class _V:
    """Validation helpers bound to one source name."""

    def __init__(self, where: str) -> None:
        self.where = where

    def err(self, key: str, value: Any, expected: str) -> UserError:
        text = repr(value).replace("\n", " ")
        if len(text) > 120:
            text = text[:117] + "..."
        return UserError(str(user_error(self.where, key, _Raw(text), expected)))

    def table(
        self, key: str, value: Any, required: tuple[str, ...], optional: tuple[str, ...]
    ) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.err(key, value, "a table")
        for k in value:
            if k not in required and k not in optional:
                allowed = ", ".join(required + optional)
                raise self.err(_join(key, k), value[k],
                               f"a known key (unknown; allowed: {allowed})")
        for k in required:
            if k not in value:
                raise UserError(
                    f"{self.where}: {_join(key, k)} is missing: expected a value for it"
                )
        return value

    def number(self, key: str, value: Any, *, lo: float | None = None, strict: bool = False,
               hi: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.err(key, value, "a number")
        x = float(value)
        if not math.isfinite(x):
            raise self.err(key, value, "a finite number")
        if lo is not None and (x <= lo if strict else x < lo):
            raise self.err(key, value, f"a number {'>' if strict else '>='} {lo:g}")
        if hi is not None and x > hi:
            raise self.err(key, value, f"a number <= {hi:g}")
        return x

    def integer(self, key: str, value: Any, lo: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise self.err(key, value, f"an integer >= {lo}")
        return int(value)

    def string(self, key: str, value: Any, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str) or not value:
            raise self.err(key, value, "a non-empty string")
        if choices is not None and value not in choices:
            raise self.err(key, value, "one of " + ", ".join(repr(c) for c in choices))
        return value

    def vector(self, key: str, value: Any, n: int, *, positive: bool = False) -> np.ndarray:
        if not isinstance(value, list) or len(value) != n:
            raise self.err(key, value, f"a list of {n} numbers")
        out = []
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self.err(f"{key}[{i}]", v, "a number")
            if not math.isfinite(float(v)):
                raise self.err(f"{key}[{i}]", v, "a finite number")
            if positive and v <= 0:
                raise self.err(f"{key}[{i}]", v, "a number > 0")
            out.append(float(v))
        return np.array(out)

    def vec3(self, key: str, value: Any, dim: int, **kw: Any) -> np.ndarray:
        v = self.vector(key, value, dim, **kw)
        return np.concatenate([v, np.zeros(3 - dim)])

    def quaternion(self, key: str, value: Any) -> np.ndarray:
        q = self.vector(key, value, 4)
        nq = float(np.linalg.norm(q))
        if abs(nq - 1.0) > QUAT_TOL:
            raise self.err(key, value, f"a unit quaternion [w, x, y, z] (norm is {nq:.6g})")
        return q / nq


class _Raw:
    """Pre-formatted value for user_error (repr returns the text itself)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return self.text


def _join(key: str, sub: str) -> str:
    return f"{key}.{sub}" if key else sub


# -------------------------------------------------------------------------- parsing


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene TOML file; UserError on any mistake."""
    p = Path(path)
    where = str(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{where}: file not found: expected a scene TOML file") from None
    except IsADirectoryError:
        raise UserError(f"{where}: is a directory: expected a scene TOML file") from None
    except OSError as exc:
        msg = f"{where}: cannot read ({exc.strerror}): expected a readable file"
        raise UserError(msg) from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise UserError(f"{where}: not UTF-8 text: expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        msg = " ".join(str(exc).split())
        raise UserError(f"{where}: TOML syntax error: {msg}") from None
    return parse_scene(data, where, path=str(path), default_name=p.stem)


_TOP = ("name", "dim", "gravity", "external_wrench", "object", "agents", "obstacles",
        "task", "planner", "robot")


def parse_scene(
    data: Mapping[str, Any],
    where: str = "<scene>",
    *,
    path: str | None = None,
    default_name: str = "scene",
) -> Scene:
    """Validate a parsed scene mapping (the TOML document) into a Scene."""
    V = _V(where)
    V.table("", data, ("object", "agents", "task"), tuple(k for k in _TOP if k not in
                                                          ("object", "agents", "task")))
    name = V.string("name", data["name"]) if "name" in data else default_name

    obj_raw = V.table("object", data["object"], ("shape", "mass"),
                      tuple(k for ks in shapes.SIZE_KEYS.values() for k in ks[0] + tuple(ks[1]))
                      + ("com",))
    shape = V.string("object.shape", obj_raw["shape"], tuple(shapes.SIZE_KEYS))
    sdim = shapes.shape_dim(shape)
    if "dim" in data:
        dim = data["dim"]
        if isinstance(dim, bool) or dim not in (2, 3):
            raise V.err("dim", dim, "2 or 3")
        if dim != sdim:
            raise V.err("dim", dim, f"{sdim} for object.shape = {shape!r}")
    dim = sdim
    obj = _parse_object(V, obj_raw, shape, dim)

    gravity = (V.vec3("gravity", data["gravity"], dim) if "gravity" in data
               else np.array([0.0, 0.0, -9.81]) if dim == 3 else np.array([0.0, -9.81, 0.0]))
    wrench = np.zeros(6)
    if "external_wrench" in data:
        if dim == 3:
            wrench = V.vector("external_wrench", data["external_wrench"], 6)
        else:
            w2 = V.vector("external_wrench", data["external_wrench"], 3)
            wrench = np.array([w2[0], w2[1], 0.0, 0.0, 0.0, w2[2]])

    agents_raw = data["agents"]
    if not isinstance(agents_raw, list) or not agents_raw:
        raise V.err("agents", agents_raw, "at least one [[agents]] table")
    agents = tuple(_parse_agent(V, f"agents[{i}]", a, i, dim) for i, a in enumerate(agents_raw))
    _unique(V, "agents", [a.name for a in agents])

    obstacles_raw = data.get("obstacles", [])
    if not isinstance(obstacles_raw, list):
        raise V.err("obstacles", obstacles_raw, "a list of [[obstacles]] tables")
    obstacles = tuple(_parse_obstacle(V, f"obstacles[{i}]", o, dim)
                      for i, o in enumerate(obstacles_raw))
    _unique(V, "obstacles", [o.name for o in obstacles])

    task = _parse_task(V, data["task"], dim, len(agents))
    agents, robot_setup = _robot_agents(V, data, agents, dim, obj, task.start)

    planner = PlannerSpec()
    if "planner" in data:
        p_raw = V.table("planner", data["planner"], (), tuple(PLANNER_DEFAULTS))
        vals: dict[str, Any] = {}
        for k, v in p_raw.items():
            if k in ("chains", "steps", "phases", "substeps"):
                vals[k] = V.integer(f"planner.{k}", v, 1)
            elif k in ("v_max", "w_max", "phase_time"):
                vals[k] = V.number(f"planner.{k}", v, lo=0.0, strict=True)
            elif k == "sliding":
                if not isinstance(v, bool):
                    raise V.err(f"planner.{k}", v, "true or false")
                vals[k] = v
            else:
                vals[k] = V.number(f"planner.{k}", v, lo=0.0)
        planner = PlannerSpec(**vals)

    scene = Scene(
        name=name,
        path=path,
        dim=dim,
        object=obj,
        agents=agents,
        obstacles=obstacles,
        task=task,
        gravity=_ro(gravity),
        external_wrench=_ro(wrench),
        planner=planner,
        source=_plain(data),
        robot=robot_setup,
    )
    _check_geometry(V, scene)
    return scene


def _parse_object(V: _V, raw: Mapping[str, Any], shape: str, dim: int) -> ObjectSpec:
    required, optional = shapes.SIZE_KEYS[shape]
    V.table("object", raw, ("shape", "mass") + required, tuple(optional) + ("com",))
    size: dict[str, Any] = {}
    for k in required:
        key = f"object.{k}"
        if k in ("radius", "half_length"):
            size[k] = V.number(key, raw[k], lo=0.0, strict=True)
        elif k == "exponents":
            e = V.vector(key, raw[k], 2)
            for i, ei in enumerate(e):
                if not 0.1 <= ei <= 2.0:
                    raise V.err(f"{key}[{i}]", float(ei), "a number in [0.1, 2] (convex)")
            size[k] = _ro(e)
        else:
            size[k] = _ro(V.vector(key, raw[k], dim, positive=True))
    if shape == "rectangle":
        rc = V.number("object.corner_radius", raw.get("corner_radius", 0.0), lo=0.0)
        hmin = float(np.min(size["half_extents"]))
        if rc > hmin:
            raise V.err("object.corner_radius", raw["corner_radius"],
                        f"a number <= min(half_extents) = {hmin:g}")
        size["corner_radius"] = rc
    mass = V.number("object.mass", raw["mass"], lo=0.0, strict=True)
    com = V.vec3("object.com", raw["com"], dim) if "com" in raw else np.zeros(3)
    if float(shapes.implicit(shape, size, com)) >= 0.0:
        raise V.err("object.com", raw["com"], "a point inside the object")
    return ObjectSpec(shape=shape, size=size, mass=mass, com=_ro(com))


def _parse_agent(V: _V, key: str, raw: Any, i: int, dim: int) -> AgentSpec:
    V.table(key, raw, ("radius", "mu", "contact"), ("name", "f_min", "workspace", "robot"))
    name = V.string(f"{key}.name", raw["name"]) if "name" in raw else f"a{i}"
    radius = V.number(f"{key}.radius", raw["radius"], lo=0.0, strict=True)
    mu = V.number(f"{key}.mu", raw["mu"], lo=0.0)
    f_min = V.number(f"{key}.f_min", raw.get("f_min", 0.0), lo=0.0)
    contact = V.vec3(f"{key}.contact", raw["contact"], dim)
    robot = V.string(f"{key}.robot", raw["robot"]) if "robot" in raw else None
    ws = None
    if "workspace" in raw:
        wkey = f"{key}.workspace"
        w = V.table(wkey, raw["workspace"], ("shape", "center"),
                    ("radius", "half_extents", "inner_radius"))
        wshape = V.string(f"{wkey}.shape", w["shape"], ("sphere", "box", "shell"))
        need = {"sphere": ("radius",), "box": ("half_extents",),
                "shell": ("radius", "inner_radius")}[wshape]
        for bad in ("radius", "half_extents", "inner_radius"):
            if bad in w and bad not in need:
                raise V.err(f"{wkey}.{bad}", w[bad], f"no {bad} for a {wshape} workspace")
        for key_ in need:
            if key_ not in w:
                raise UserError(f"{V.where}: {wkey}.{key_} is missing: expected a value for "
                                f"a {wshape} workspace")
        center = V.vec3(f"{wkey}.center", w["center"], dim)
        if wshape == "shell":
            r = V.number(f"{wkey}.radius", w["radius"], lo=0.0, strict=True)
            r_in = V.number(f"{wkey}.inner_radius", w["inner_radius"], lo=0.0)
            if r_in >= r:
                raise V.err(f"{wkey}.inner_radius", w["inner_radius"],
                            f"an inner radius below radius = {r:g}")
            ws = WorkspaceSpec("shell", _ro(center), radius=r, inner_radius=r_in)
        elif wshape == "sphere":
            r = V.number(f"{wkey}.radius", w["radius"], lo=0.0, strict=True)
            ws = WorkspaceSpec("sphere", _ro(center), radius=r)
        else:
            h = V.vec3(f"{wkey}.half_extents", w["half_extents"], dim, positive=True)
            ws = WorkspaceSpec("box", _ro(center), half_extents=_ro(h))
    return AgentSpec(name=name, radius=radius, mu=mu, f_min=f_min, contact=_ro(contact),
                     workspace=ws, robot=robot)


# --- robots (issue 7): agents carried by robot chains, the [robot] table, derived shells
def _robot_agents(V: _V, data: Mapping[str, Any], agents: tuple[AgentSpec, ...], dim: int,
                  obj: ObjectSpec, start: Pose
                  ) -> tuple[tuple[AgentSpec, ...], RobotSetup | None]:
    """Check the agents' ``robot`` keys and the ``[robot]`` table; give robot-carried
    agents without a workspace their reachable shell."""
    used = [(i, a) for i, a in enumerate(agents) if a.robot is not None]
    if not used:
        if "robot" in data:
            raise V.err("robot", data["robot"], "no [robot] table (no agent names a robot)")
        return agents, None
    from jaxdex.robots import reach  # mujoco FK; loaded only for robot scenes

    chains = reach.robot_chains()
    models: dict[str, int] = {}
    seen: dict[str, int] = {}
    for i, a in used:
        key = f"agents[{i}].robot"
        if dim != 3:
            raise V.err(key, a.robot, "no robot in a 2D scene")
        if a.robot not in chains:
            raise V.err(key, a.robot, "one of " + ", ".join(repr(c) for c in chains))
        if a.robot in seen:
            raise V.err(key, a.robot, f"a chain not used by another agent "
                                      f"(agents[{seen[a.robot]}] has it)")
        seen[a.robot] = i
        model = a.robot.split("/")[0]
        if models and model not in models:
            other = next(iter(models))
            raise V.err(key, a.robot, f"a chain of model {other!r} like agents[{models[other]}]"
                                      " (one robot model per scene)")
        models.setdefault(model, i)
        r_tip = reach.tip_radius(a.robot)
        if abs(a.radius - r_tip) > 1e-9:
            raise V.err(f"agents[{i}].radius", a.radius,
                        f"{r_tip:g}, the radius of the sphere at the tip of {a.robot!r}")
    hand = "puma_hand" in models
    setup = RobotSetup()
    if "robot" in data:
        opt = ("margin", "reach", "palm_position", "palm_quaternion") if hand else (
            "margin", "reach")
        r = V.table("robot", data["robot"], (), opt)
        margin = V.number("robot.margin", r.get("margin", 0.01), lo=0.0)
        reach_kind = V.string("robot.reach", r.get("reach", "shell"),
                              ("shell", "inscribed") if hand else ("shell",))
        pp = V.vec3("robot.palm_position", r["palm_position"], 3) if "palm_position" in r \
            else None
        pq = V.quaternion("robot.palm_quaternion", r["palm_quaternion"]) \
            if "palm_quaternion" in r else None
        setup = RobotSetup(margin=margin, palm_position=None if pp is None else _ro(pp),
                           palm_quaternion=None if pq is None else _ro(pq), reach=reach_kind)
    if hand:
        setup = RobotSetup(
            margin=setup.margin, reach=setup.reach,
            palm_position=_ro(reach.DEFAULT_PALM_POSITION if setup.palm_position is None
                              else setup.palm_position),
            palm_quaternion=_ro(reach.DEFAULT_PALM_QUATERNION if setup.palm_quaternion is None
                                else setup.palm_quaternion))
    out = list(agents)
    R0 = quat_to_matrix(start.quaternion)
    for i, a in used:
        if a.workspace is None and setup.reach == "inscribed":
            n = shapes.normal(obj.shape, obj.size, a.contact)
            c0 = start.position + R0 @ (a.contact + a.radius * n)
            ws = reach.inscribed_workspace(a, setup, c0)
            if ws.radius < 2e-3:
                raise V.err(f"agents[{i}].contact", list(a.contact), "a grasp whose fingertip "
                            f"{a.robot!r} reaches a ball of >= 2 mm around its start (only "
                            f"{ws.radius * 1e3:.2g} mm)")
            out[i] = replace(a, workspace=ws)
        elif a.workspace is None:
            out[i] = replace(a, workspace=reach.workspace_for(a, setup))
    return tuple(out), setup


def _parse_orientation(V: _V, key: str, raw: Mapping[str, Any], dim: int) -> np.ndarray:
    if dim == 3:
        if "quaternion" in raw:
            return V.quaternion(f"{key}.quaternion", raw["quaternion"])
        return np.array([1.0, 0.0, 0.0, 0.0])
    return quat_about_z(V.number(f"{key}.angle", raw.get("angle", 0.0)))


def _parse_obstacle(V: _V, key: str, raw: Any, dim: int) -> ObstacleSpec:
    V.table(key, raw, ("name", "shape", "mu"),
            ("point", "normal", "position", "quaternion", "angle", "half_extents"))
    name = V.string(f"{key}.name", raw["name"])
    shape = V.string(f"{key}.shape", raw["shape"], ("plane", "box"))
    mu = V.number(f"{key}.mu", raw["mu"], lo=0.0)
    rot = "quaternion" if dim == 3 else "angle"
    if shape == "plane":
        V.table(key, raw, ("name", "shape", "mu", "point", "normal"), ())
        point = V.vec3(f"{key}.point", raw["point"], dim)
        normal = V.vec3(f"{key}.normal", raw["normal"], dim)
        nn = float(np.linalg.norm(normal))
        if nn < 1e-12:
            raise V.err(f"{key}.normal", raw["normal"], "a non-zero vector")
        return ObstacleSpec(name, "plane", mu, point=_ro(point), normal=_ro(normal / nn))
    V.table(key, raw, ("name", "shape", "mu", "position", "half_extents"), (rot,))
    position = V.vec3(f"{key}.position", raw["position"], dim)
    h = V.vec3(f"{key}.half_extents", raw["half_extents"], dim, positive=True)
    q = _parse_orientation(V, key, raw, dim)
    return ObstacleSpec(name, "box", mu, position=_ro(position), quaternion=_ro(q),
                        half_extents=_ro(h))


def _parse_pose(V: _V, key: str, raw: Any, dim: int) -> Pose:
    V.table(key, raw, ("position",), ("quaternion",) if dim == 3 else ("angle",))
    position = V.vec3(f"{key}.position", raw["position"], dim)
    q = _parse_orientation(V, key, raw, dim)
    return Pose(_ro(position), _ro(q))


def _parse_task(V: _V, raw: Any, dim: int, k: int) -> TaskSpec:
    V.table("task", raw, ("start",), ("kind", "goal", "goal_contacts", "planner"))
    planner = (V.string("task.planner", raw["planner"], TASK_PLANNERS) if "planner" in raw
               else "auto")
    start = _parse_pose(V, "task.start", raw["start"], dim)
    goal = _parse_pose(V, "task.goal", raw["goal"], dim) if "goal" in raw else None
    gc = None
    if "goal_contacts" in raw:
        g = raw["goal_contacts"]
        if not isinstance(g, list) or len(g) != k:
            raise V.err("task.goal_contacts", g, f"a list of {k} points (one per agent)")
        gc = _ro([V.vec3(f"task.goal_contacts[{i}]", p, dim) for i, p in enumerate(g)])
    if "kind" in raw:
        kind = V.string("task.kind", raw["kind"], TASK_KINDS)
        want_goal = kind != "grasp_adjustment"
        want_gc = kind != "object_manipulation"
        if want_goal != (goal is not None):
            raise V.err("task.kind", kind, ("a [task.goal] pose for this kind" if want_goal
                                            else "no [task.goal] for this kind"))
        if want_gc != (gc is not None):
            raise V.err("task.kind", kind, ("task.goal_contacts for this kind" if want_gc
                                            else "no task.goal_contacts for this kind"))
    elif goal is not None and gc is not None:
        kind = "dextrous_manipulation"
    elif goal is not None:
        kind = "object_manipulation"
    elif gc is not None:
        kind = "grasp_adjustment"
    else:
        raise UserError(f"{V.where}: task.goal is missing: expected [task.goal] and/or "
                        "task.goal_contacts")
    return TaskSpec(kind=kind, start=start, goal=goal, goal_contacts=gc, planner=planner)


def _unique(V: _V, key: str, names: list[str]) -> None:
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        if n in seen:
            raise V.err(f"{key}[{i}].name", n, f"a unique name ({key}[{seen[n]}] has it)")
        seen[n] = i


def _plain(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    return x


# ------------------------------------------------------------------------- geometry


def _check_geometry(V: _V, s: Scene) -> None:
    o = s.object
    src_agents = s.source["agents"]
    for i, a in enumerate(s.agents):
        d = float(shapes.implicit(o.shape, o.size, a.contact))
        if abs(d) > CONTACT_TOL:
            raise V.err(f"agents[{i}].contact", src_agents[i]["contact"],
                        f"a point on the object surface within 1 mm (it is {d:+.4g} m off)")
    if s.task.goal_contacts is not None:
        for i, p in enumerate(s.task.goal_contacts):
            d = float(shapes.implicit(o.shape, o.size, p))
            if abs(d) > CONTACT_TOL:
                raise V.err(f"task.goal_contacts[{i}]", s.source["task"]["goal_contacts"][i],
                            f"a point on the object surface within 1 mm (it is {d:+.4g} m off)")

    poses = [("task.start", s.task.start)]
    if s.task.goal is not None:
        poses.append(("task.goal", s.task.goal))
    for key, pose in poses:  # start and goal poses must be clear of obstacles
        R = quat_to_matrix(pose.quaternion)
        for ob in s.obstacles:
            depth = -_obstacle_gap(s.dim, o.shape, o.size, pose.position, R, ob)
            if depth > PENETRATION_TOL:
                raise V.err(f"{key}.position", s.source["task"][key[5:]]["position"],
                            f"an object pose clear of obstacle {ob.name!r} (penetration "
                            f"{depth:.4g} m)")

    centers = [s.tip_center(i) for i in range(len(s.agents))]
    for i, a in enumerate(s.agents):
        c = centers[i]
        if a.workspace is not None and not a.workspace.contains(c):
            if "workspace" not in src_agents[i]:  # robots: shell derived from the robot
                raise V.err(f"agents[{i}].robot", a.robot,
                            "a robot whose reachable shell (centre "
                            f"{np.round(a.workspace.center, 4).tolist()}, radii "
                            f"{a.workspace.inner_radius:.4g}..{a.workspace.radius:.4g}) "
                            f"contains the initial fingertip centre {np.round(c, 6).tolist()}")
            raise V.err(f"agents[{i}].workspace", src_agents[i]["workspace"],
                        "a region containing the initial fingertip centre "
                        f"{np.round(c[:s.dim], 6).tolist()}")
        for j in range(i):
            gap = float(np.linalg.norm(c - centers[j])) - a.radius - s.agents[j].radius
            if gap < -PENETRATION_TOL:
                raise V.err(f"agents[{i}].contact", src_agents[i]["contact"],
                            f"a fingertip clear of agents[{j}] (overlap {-gap:.4g} m)")
        for ob in s.obstacles:
            if ob.shape == "plane":
                dist = float(ob.normal @ (c - ob.point))
            else:
                local = quat_to_matrix(ob.quaternion).T @ (c - ob.position)
                if s.dim == 2:
                    dist = float(shapes.implicit("rectangle",
                                                 {"half_extents": ob.half_extents[:2]}, local))
                else:
                    dist = float(shapes.implicit("box", {"half_extents": ob.half_extents},
                                                 local))
            if dist < a.radius - PENETRATION_TOL:
                raise V.err(f"agents[{i}].contact", src_agents[i]["contact"],
                            f"a fingertip clear of obstacle {ob.name!r} "
                            f"(penetration {a.radius - dist:.4g} m)")


def _obstacle_gap(dim: int, shape: str, size: Mapping[str, Any], position: np.ndarray,
                  R: np.ndarray, ob: ObstacleSpec) -> float:
    if ob.shape == "plane":
        return shapes.plane_clearance(shape, size, position, R, ob.point, ob.normal)
    return shapes.box_gap(shape, size, position, R, ob.position,
                          quat_to_matrix(ob.quaternion), ob.half_extents)


# --------------------------------------------------------------------------- writing


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _vec(s: Scene, v: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(v)[: s.dim]]


def _angle(q: np.ndarray) -> float:
    return float(2.0 * math.atan2(q[3], q[0]))


def _pose_lines(s: Scene, key: str, p: Pose) -> list[str]:
    out = [f"[{key}]", f"position = {_toml_value(_vec(s, p.position))}"]
    if s.dim == 3:
        out.append(f"quaternion = {_toml_value(p.quaternion)}")
    else:
        out.append(f"angle = {_toml_value(_angle(p.quaternion))}")
    return out


def scene_to_toml(s: Scene) -> str:
    """Canonical TOML text of a scene (all defaults written out)."""
    L = [f"name = {_toml_value(s.name)}", f"dim = {s.dim}",
         f"gravity = {_toml_value(_vec(s, s.gravity))}"]
    w = s.external_wrench
    L.append("external_wrench = " + _toml_value(w if s.dim == 3 else [w[0], w[1], w[5]]))
    L += ["", "[object]", f"shape = {_toml_value(s.object.shape)}",
          f"mass = {_toml_value(s.object.mass)}", f"com = {_toml_value(_vec(s, s.object.com))}"]
    for k, v in s.object.size.items():
        L.append(f"{k} = {_toml_value(v)}")
    for a in s.agents:
        L += ["", "[[agents]]", f"name = {_toml_value(a.name)}",
              f"radius = {_toml_value(a.radius)}", f"mu = {_toml_value(a.mu)}",
              f"f_min = {_toml_value(a.f_min)}", f"contact = {_toml_value(_vec(s, a.contact))}"]
        if a.robot is not None:
            L.append(f"robot = {_toml_value(a.robot)}")
        if a.workspace is not None:
            ws = a.workspace
            L += ["[agents.workspace]", f"shape = {_toml_value(ws.shape)}",
                  f"center = {_toml_value(_vec(s, ws.center))}"]
            if ws.shape == "sphere":
                L.append(f"radius = {_toml_value(ws.radius)}")
            elif ws.shape == "shell":
                L += [f"radius = {_toml_value(ws.radius)}",
                      f"inner_radius = {_toml_value(ws.inner_radius)}"]
            else:
                L.append(f"half_extents = {_toml_value(_vec(s, ws.half_extents))}")
    for ob in s.obstacles:
        L += ["", "[[obstacles]]", f"name = {_toml_value(ob.name)}",
              f"shape = {_toml_value(ob.shape)}", f"mu = {_toml_value(ob.mu)}"]
        if ob.shape == "plane":
            L += [f"point = {_toml_value(_vec(s, ob.point))}",
                  f"normal = {_toml_value(_vec(s, ob.normal))}"]
        else:
            L += [f"position = {_toml_value(_vec(s, ob.position))}",
                  f"half_extents = {_toml_value(_vec(s, ob.half_extents))}"]
            L.append(f"quaternion = {_toml_value(ob.quaternion)}" if s.dim == 3
                     else f"angle = {_toml_value(_angle(ob.quaternion))}")
    if s.robot is not None:  # robots (issue 7)
        L += ["", "[robot]", f"margin = {_toml_value(s.robot.margin)}",
              f"reach = {_toml_value(s.robot.reach)}"]
        if s.robot.palm_position is not None:
            L += [f"palm_position = {_toml_value(s.robot.palm_position)}",
                  f"palm_quaternion = {_toml_value(s.robot.palm_quaternion)}"]
    L += ["", "[task]", f"kind = {_toml_value(s.task.kind)}"]
    if s.task.planner != "auto":
        L.append(f"planner = {_toml_value(s.task.planner)}")
    if s.task.goal_contacts is not None:
        L.append("goal_contacts = "
                 + _toml_value([_vec(s, p) for p in s.task.goal_contacts]))
    L += [""] + _pose_lines(s, "task.start", s.task.start)
    if s.task.goal is not None:
        L += [""] + _pose_lines(s, "task.goal", s.task.goal)
    L += ["", "[planner]"]
    for f in fields(PlannerSpec):
        L.append(f"{f.name} = {_toml_value(getattr(s.planner, f.name))}")
    return "\n".join(L) + "\n"

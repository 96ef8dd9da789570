"""``plan.json``: the documented, self-contained record of a local plan (DESIGN.md s. 5).

The physics of a plan can be checked from this file alone (see :mod:`jaxdex.validate`).
Layout (keys of DESIGN.md section 5, plus the extras marked +)::

    {"format": "jaxdex.plan/1" (+), "scene": str, "seed": int, "feasible": bool,
     "energy": float | null, "dim": 2 | 3 (+), "task": str (+),
     "gravity": [gx, gy, gz], "external_wrench": [fx, fy, fz, tx, ty, tz] (+, torque about com),
     "object": {"shape": str, "mass": float, "com": [x, y, z], ...size keys...},
     "obstacles": [{"name", "shape": "plane"|"box", "mu", plane: "point", "normal";
                    box: "position", "quaternion", "half_extents"}],
     "agents": [{"name", "radius", "mu", "f_min", "robot": str | null,
                 "workspace": null | {"shape": "sphere"|"box"|"shell", "center",
                                      "radius" (+ "inner_radius" for a shell) |
                                      "half_extents" (axis-aligned)}}] (+),
     "goal": {"position": [...], "quaternion": [w, x, y, z]},        # when the task has one
     "goal_contacts": [[x, y, z], ...] (+, body frame, when the task has them),
     "terms": {name: float} (+, energy terms of the best V),
     "phases": [{"t": float, "ok": bool (+),
                 "object_pose": {"position": [...], "quaternion": [w, x, y, z]},
                 "agents": [{"name", "mode", "in_contact", "radius", "mu", "f_min" (+),
                             "contact_point", "normal", "fingertip_center",
                             "fingertip_quaternion" (+), "force"}],
                 "obstacle_contacts": [{"obstacle", "mu", "point", "normal", "force"}],
                 "joints": {robot: [q...]} (only robot scenes)}]}

Phase 0 is the start state; its ``mode`` is ``"0"`` (at rest). JSON has no NaN or
infinity: non-finite numbers are written as ``null`` (``json.dumps(allow_nan=False)``
guarantees none slips through). Files are written atomically (temp file + rename).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "jaxdex.plan/1"

TOP_KEYS = ("scene", "seed", "feasible", "energy", "gravity", "object", "phases")
PHASE_KEYS = ("t", "object_pose", "agents", "obstacle_contacts")
AGENT_KEYS = (
    "name", "mode", "in_contact", "radius", "mu", "contact_point", "normal",
    "fingertip_center", "force",
)
OBSTACLE_CONTACT_KEYS = ("obstacle", "mu", "point", "normal", "force")


# ----------------------------------------------------------------------------- JSON helpers


def to_jsonable(obj: Any) -> Any:
    """Numpy/JAX arrays and scalars -> lists and Python numbers; non-finite floats -> None."""
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (str, bool)) or obj is None:
        return obj
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__array__"):
        arr = np.asarray(obj)
        if arr.ndim == 0:
            return to_jsonable(arr.item())
        return [to_jsonable(v) for v in arr]
    if hasattr(obj, "_asdict"):
        return to_jsonable(obj._asdict())
    return str(obj)


def dumps(obj: Any, indent: int | None = 1) -> str:
    """JSON text of ``obj`` (through :func:`to_jsonable`); never writes NaN."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False) + "\n"


_UMASK = os.umask(0)
os.umask(_UMASK)


def public_mode(path: str | os.PathLike) -> None:
    """Give a temp file the permissions of a normally created one (0666 & ~umask)."""
    os.chmod(path, 0o666 & ~_UMASK)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to a temp file beside ``path``, fsync, then rename over ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        public_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomic text write (UTF-8); see :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Atomically write ``obj`` as JSON (no NaN)."""
    return atomic_write_text(path, dumps(obj))


# ----------------------------------------------------------------------------- Plan -> dict


def _vec(x: Any) -> list | None:
    return to_jsonable(np.asarray(x, dtype=float).reshape(-1))


def _pose(position: Any, quaternion: Any) -> dict:
    return {"position": _vec(position), "quaternion": _vec(quaternion)}


def _get(obj: Any, name: str, default: Any = None) -> Any:
    if isinstance(obj, Mapping):
        return obj.get(name, default)
    return getattr(obj, name, default)


def scene_dict(scene: Any) -> dict:
    """The scene part of plan.json (object, gravity, obstacles, goal) from a ``Scene``."""
    obj = scene.object
    out_obj: dict[str, Any] = {"shape": str(obj.shape), "mass": float(obj.mass)}
    for key, val in dict(obj.size).items():
        out_obj[key] = to_jsonable(val)
    out_obj["com"] = _vec(_get(obj, "com", np.zeros(3)))
    obstacles = []
    for ob in _get(scene, "obstacles", ()) or ():
        entry: dict[str, Any] = {"name": str(ob.name), "shape": str(ob.shape), "mu": float(ob.mu)}
        keys = ("point", "normal") if ob.shape == "plane" else (
            "position", "quaternion", "half_extents")
        for key in keys:
            entry[key] = _vec(_get(ob, key))
        obstacles.append(entry)
    agents = []
    for ag in _get(scene, "agents", ()) or ():
        ws = _get(ag, "workspace")
        wsd = None
        if ws is not None:
            wsd = {"shape": str(ws.shape), "center": _vec(ws.center)}
            if ws.shape == "sphere":
                wsd["radius"] = float(ws.radius)
            elif ws.shape == "shell":
                wsd["radius"] = float(ws.radius)
                wsd["inner_radius"] = float(_get(ws, "inner_radius", 0.0) or 0.0)
            else:
                wsd["half_extents"] = _vec(ws.half_extents)
        agents.append({"name": str(ag.name), "radius": float(ag.radius), "mu": float(ag.mu),
                       "f_min": float(_get(ag, "f_min", 0.0)), "workspace": wsd,
                       "robot": _get(ag, "robot")})
    out: dict[str, Any] = {
        "scene": str(scene.name),
        "dim": int(_get(scene, "dim", 3)),
        "gravity": _vec(_get(scene, "gravity", np.array([0.0, 0.0, -9.81]))),
        "external_wrench": _vec(_get(scene, "external_wrench", np.zeros(6))),
        "object": out_obj,
        "obstacles": obstacles,
        "agents": agents,
    }
    task = _get(scene, "task")
    if task is not None:
        out["task"] = str(_get(task, "kind", ""))
        goal = _get(task, "goal")
        if goal is not None:
            out["goal"] = _pose(goal.position, goal.quaternion)
        goal_contacts = _get(task, "goal_contacts")
        if goal_contacts is not None:
            out["goal_contacts"] = to_jsonable(np.asarray(goal_contacts, dtype=float))
    return out


def _obstacle_contacts(plan: Any, j: int) -> list[dict]:
    """Obstacle (pseudo-agent) contacts of phase j, if the Plan carries any."""
    oc = _get(plan, "obstacle_contacts")
    if oc is None:
        return []
    phase = oc[j]
    out = []
    for c in phase:
        out.append({
            "obstacle": str(_get(c, "obstacle")),
            "mu": float(_get(c, "mu")),
            "point": _vec(_get(c, "point")),
            "normal": _vec(_get(c, "normal")),
            "force": _vec(_get(c, "force")),
        })
    return out


def plan_to_dict(plan: Any) -> dict:
    """The plan.json dict of a ``Plan`` (see the module docstring for the layout).

    ``plan`` needs: scene, seed, feasible, energy, modes (n,k) str, times (n+1,),
    object_position (n+1,3), object_quaternion (n+1,4), contact_point, normal,
    tip_center (n+1,k,3), in_contact (n+1,k), forces (n+1,k,3); optional: tip_quaternion
    (n+1,k,4), phase_ok (n+1,), terms (dict), obstacle_contacts (per phase list of dicts),
    joints (per phase dict robot -> q).
    """
    scene = plan.scene
    out: dict[str, Any] = {"format": FORMAT}
    sd = scene_dict(scene)
    out["scene"] = sd.pop("scene")
    out["seed"] = int(plan.seed)
    out["feasible"] = bool(plan.feasible)
    out["energy"] = to_jsonable(float(plan.energy))
    out.update(sd)
    terms = _get(plan, "terms")
    if terms:
        out["terms"] = to_jsonable(dict(terms))

    times = np.asarray(plan.times, dtype=float)
    n1 = times.shape[0]
    modes = np.asarray(plan.modes).astype(str)
    pos = np.asarray(plan.object_position, dtype=float)
    quat = np.asarray(plan.object_quaternion, dtype=float)
    cp = np.asarray(plan.contact_point, dtype=float)
    nrm = np.asarray(plan.normal, dtype=float)
    tc = np.asarray(plan.tip_center, dtype=float)
    tq = _get(plan, "tip_quaternion")
    tq = None if tq is None else np.asarray(tq, dtype=float)
    inc = np.asarray(plan.in_contact, dtype=bool)
    frc = np.asarray(plan.forces, dtype=float)
    ok = _get(plan, "phase_ok")
    ok = None if ok is None else np.asarray(ok, dtype=bool)
    joints = _get(plan, "joints")
    agents_spec = scene.agents
    k = len(agents_spec)
    if modes.shape != (n1 - 1, k):
        raise ValueError(f"plan.modes has shape {modes.shape}, expected {(n1 - 1, k)}")

    phases = []
    for j in range(n1):
        agents = []
        for i, ag in enumerate(agents_spec):
            entry = {
                "name": str(ag.name),
                "mode": "0" if j == 0 else str(modes[j - 1, i]),
                "in_contact": bool(inc[j, i]),
                "radius": float(ag.radius),
                "mu": float(ag.mu),
                "f_min": float(_get(ag, "f_min", 0.0)),
                "contact_point": _vec(cp[j, i]),
                "normal": _vec(nrm[j, i]),
                "fingertip_center": _vec(tc[j, i]),
            }
            if tq is not None:
                entry["fingertip_quaternion"] = _vec(tq[j, i])
            entry["force"] = _vec(frc[j, i])
            agents.append(entry)
        phase: dict[str, Any] = {"t": float(times[j])}
        if ok is not None:
            phase["ok"] = bool(ok[j])
        phase["object_pose"] = _pose(pos[j], quat[j])
        phase["agents"] = agents
        phase["obstacle_contacts"] = _obstacle_contacts(plan, j)
        if joints is not None:
            phase["joints"] = to_jsonable(joints[j])
        phases.append(phase)
    out["phases"] = phases
    return out


# ----------------------------------------------------------------------------- schema, I/O


def _is_vec(x: Any, n: int, allow_null: bool = False) -> bool:
    if not isinstance(x, list) or len(x) != n:
        return False
    return all(
        (isinstance(v, (int, float)) and not isinstance(v, bool)) or (allow_null and v is None)
        for v in x
    )


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def schema_errors(d: Any) -> list[str]:
    """Every way ``d`` departs from the plan.json layout (empty list = conforms)."""
    errs: list[str] = []
    if not isinstance(d, dict):
        return ["top level: expected an object"]
    for key in TOP_KEYS:
        if key not in d:
            errs.append(f"missing key {key!r}")
    if errs:
        return errs
    if not isinstance(d["scene"], str):
        errs.append("scene: expected a string")
    if not isinstance(d["seed"], int) or isinstance(d["seed"], bool):
        errs.append("seed: expected an integer")
    if not isinstance(d["feasible"], bool):
        errs.append("feasible: expected a boolean")
    if d["energy"] is not None and not _is_num(d["energy"]):
        errs.append("energy: expected a number or null")
    if not _is_vec(d["gravity"], 3):
        errs.append("gravity: expected [gx, gy, gz]")
    if "external_wrench" in d and not _is_vec(d["external_wrench"], 6):
        errs.append("external_wrench: expected 6 numbers")
    obj = d["object"]
    if not isinstance(obj, dict) or not isinstance(obj.get("shape"), str) or not _is_num(
            obj.get("mass")):
        errs.append("object: expected {'shape': str, 'mass': float, ...}")
    if "goal" in d:
        g = d["goal"]
        if not (isinstance(g, dict) and _is_vec(g.get("position"), 3)
                and _is_vec(g.get("quaternion"), 4)):
            errs.append("goal: expected {'position': [3], 'quaternion': [4]}")
    for o, ob in enumerate(d.get("obstacles", [])):
        if not isinstance(ob, dict) or ob.get("shape") not in ("plane", "box"):
            errs.append(f"obstacles[{o}]: expected shape 'plane' or 'box'")
    phases = d["phases"]
    if not isinstance(phases, list) or not phases:
        errs.append("phases: expected a non-empty list")
        return errs
    k = None
    for j, ph in enumerate(phases):
        where = f"phases[{j}]"
        if not isinstance(ph, dict):
            errs.append(f"{where}: expected an object")
            continue
        for key in PHASE_KEYS:
            if key not in ph:
                errs.append(f"{where}: missing key {key!r}")
        if not _is_num(ph.get("t")):
            errs.append(f"{where}.t: expected a number")
        pose = ph.get("object_pose")
        if not (isinstance(pose, dict) and _is_vec(pose.get("position"), 3)
                and _is_vec(pose.get("quaternion"), 4)):
            errs.append(f"{where}.object_pose: expected position [3] and quaternion [4]")
        agents = ph.get("agents", [])
        if not isinstance(agents, list):
            errs.append(f"{where}.agents: expected a list")
            continue
        if k is None:
            k = len(agents)
        elif len(agents) != k:
            errs.append(f"{where}.agents: {len(agents)} agents, phase 0 has {k}")
        for i, ag in enumerate(agents):
            aw = f"{where}.agents[{i}]"
            if not isinstance(ag, dict):
                errs.append(f"{aw}: expected an object")
                continue
            for key in AGENT_KEYS:
                if key not in ag:
                    errs.append(f"{aw}: missing key {key!r}")
            if not isinstance(ag.get("name"), str) or not isinstance(ag.get("mode"), str):
                errs.append(f"{aw}: name and mode must be strings")
            if not isinstance(ag.get("in_contact"), bool):
                errs.append(f"{aw}.in_contact: expected a boolean")
            for key in ("radius", "mu"):
                if not _is_num(ag.get(key)):
                    errs.append(f"{aw}.{key}: expected a number")
            for key in ("contact_point", "normal", "fingertip_center", "force"):
                if key in ag and not _is_vec(ag[key], 3, allow_null=not ag.get("in_contact")):
                    errs.append(f"{aw}.{key}: expected 3 numbers")
        for c, oc in enumerate(ph.get("obstacle_contacts", []) or []):
            cw = f"{where}.obstacle_contacts[{c}]"
            if not isinstance(oc, dict) or any(key not in oc for key in OBSTACLE_CONTACT_KEYS):
                errs.append(f"{cw}: expected keys {OBSTACLE_CONTACT_KEYS}")
    times = [ph.get("t") for ph in phases if isinstance(ph, dict)]
    if all(_is_num(t) for t in times) and any(b < a for a, b in zip(times, times[1:],
                                                                     strict=False)):
        errs.append("phases: times must not decrease")
    return errs


def write_plan(path: str | os.PathLike, plan: Any) -> Path:
    """Atomically write ``plan`` (a Plan or a plan.json dict) to ``path``; returns the path.

    Raises ValueError when the result does not conform to the layout.
    """
    d = plan if isinstance(plan, Mapping) else plan_to_dict(plan)
    d = to_jsonable(d)
    errs = schema_errors(d)
    if errs:
        raise ValueError("plan.json does not conform: " + "; ".join(errs[:5]))
    return write_json(path, d)


def read_plan(path: str | os.PathLike, *, check: bool = True) -> dict:
    """Read a plan.json file; with ``check``, raise ValueError if it departs from the layout."""
    with open(path, encoding="utf-8") as fh:
        d = json.load(fh)
    if check:
        errs = schema_errors(d)
        if errs:
            raise ValueError(f"{path}: " + "; ".join(errs[:5]))
    return d


def phase_arrays(d: Mapping) -> dict[str, np.ndarray]:
    """Stack a plan.json dict into arrays: t (P,), position (P,3), quaternion (P,4),
    contact_point / normal / fingertip_center / force (P,k,3) (NaN for null),
    in_contact (P,k) bool."""
    phases = d["phases"]

    def stack(key: str) -> np.ndarray:
        return np.array([[[np.nan if v is None else v for v in (a[key] or [None] * 3)]
                          for a in ph["agents"]] for ph in phases], dtype=float)

    return {
        "t": np.array([ph["t"] for ph in phases], dtype=float),
        "position": np.array([ph["object_pose"]["position"] for ph in phases], dtype=float),
        "quaternion": np.array([ph["object_pose"]["quaternion"] for ph in phases], dtype=float),
        "contact_point": stack("contact_point"),
        "normal": stack("normal"),
        "fingertip_center": stack("fingertip_center"),
        "force": stack("force"),
        "in_contact": np.array([[a["in_contact"] for a in ph["agents"]] for ph in phases],
                               dtype=bool).reshape(len(phases), -1),
    }

"""``run.mcap``: a Foxglove-readable log of a planning run (JSON messages, jsonschema).

Channels (topic -> schema name):

- ``/anneal/stats`` -> ``jaxdex.AnnealStats``: one message per annealing chunk, as the
  statistics arrive (step, best, q10, q50, q90, acceptance, temperature, ... any numeric
  field the planner reports); Foxglove's Plot panel plots them.
- ``/scene`` -> ``foxglove.SceneUpdate``: per plan phase, the object, fingertips,
  contact points and force arrows (arrow ends at the contact point, pointing along the
  force on the object); obstacles once.
- ``/tf`` -> ``foxglove.FrameTransform``: per phase, ``world -> object`` and
  ``world -> tip/<agent>``.
- ``/plan/phase`` -> ``jaxdex.PlanPhase``: per phase numbers (t, ok, force magnitudes).
- ``/robot/joint_states`` -> ``foxglove.JointStates``: robot scenes only, the MSRS-timed
  joint references (``McapLog.log_joint_states``, called by ``jaxdex.robots.outputs``).

Messages carry Foxglove timestamps ``{sec, nsec}``; JSON never holds NaN (non-finite
numbers become null). The file is written unchunked and flushed after every call, and
:meth:`McapLog.close` (also run by ``with`` on KeyboardInterrupt, and at exit) writes
the summary, so an interrupted run leaves a readable file. Plan phases are logged on a
timeline that starts when :meth:`McapLog.log_plan` is called (phase ``t`` added).
Superquadric objects are drawn as their bounding ellipsoid.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import math
import signal
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import Writer

from jaxdex.planjson import to_jsonable

# ----------------------------------------------------------------------------- schemas

_NUM = {"type": "number"}
_TIME = {
    "type": "object", "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0},
                   "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
}
_VEC3 = {"type": "object", "title": "foxglove.Vector3",
         "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "title": "foxglove.Quaternion",
         "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_POSE = {"type": "object", "title": "foxglove.Pose",
         "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "title": "foxglove.Color",
          "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}


def _prim(title: str, **fields: Any) -> dict:
    props = {"pose": _POSE, **fields, "color": _COLOR}
    return {"type": "array", "items": {"type": "object", "title": title, "properties": props}}


SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {
            "type": "object", "title": "foxglove.SceneEntityDeletion",
            "properties": {"timestamp": _TIME, "type": {"type": "integer", "enum": [0, 1]},
                           "id": {"type": "string"}}}},
        "entities": {"type": "array", "items": {
            "type": "object", "title": "foxglove.SceneEntity",
            "properties": {
                "timestamp": _TIME,
                "frame_id": {"type": "string"},
                "id": {"type": "string"},
                "lifetime": {**_TIME, "title": "duration"},
                "frame_locked": {"type": "boolean"},
                "metadata": {"type": "array", "items": {
                    "type": "object", "title": "foxglove.KeyValuePair",
                    "properties": {"key": {"type": "string"}, "value": {"type": "string"}}}},
                "arrows": _prim("foxglove.ArrowPrimitive", shaft_length=_NUM,
                                shaft_diameter=_NUM, head_length=_NUM, head_diameter=_NUM),
                "cubes": _prim("foxglove.CubePrimitive", size=_VEC3),
                "spheres": _prim("foxglove.SpherePrimitive", size=_VEC3),
                "cylinders": _prim("foxglove.CylinderPrimitive", size=_VEC3,
                                   bottom_scale=_NUM, top_scale=_NUM),
                "lines": {"type": "array", "items": {"type": "object"}},
                "triangles": {"type": "array", "items": {"type": "object"}},
                "texts": {"type": "array", "items": {"type": "object"}},
                "models": {"type": "array", "items": {"type": "object"}},
            }}},
    },
}

FRAME_TRANSFORM_SCHEMA = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    },
}

_NUM_OR_NULL = {"type": ["number", "null"]}

ANNEAL_STATS_SCHEMA = {
    "title": "jaxdex.AnnealStats",
    "description": "Annealing statistics across chains after one chunk of steps",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "step": {"type": "integer"},
        "best": _NUM_OR_NULL, "q10": _NUM_OR_NULL, "q50": _NUM_OR_NULL, "q90": _NUM_OR_NULL,
        "acceptance": _NUM_OR_NULL, "temperature": _NUM_OR_NULL, "wall_s": _NUM_OR_NULL,
    },
    "additionalProperties": True,
}

PLAN_PHASE_SCHEMA = {
    "title": "jaxdex.PlanPhase",
    "description": "Per-phase numbers of the best plan",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "phase": {"type": "integer"},
        "t": _NUM,
        "ok": {"type": ["boolean", "null"]},
        "force_norm": {"type": "object", "additionalProperties": _NUM_OR_NULL},
        "force_total": _NUM_OR_NULL,
        "in_contact": {"type": "object", "additionalProperties": {"type": "boolean"}},
    },
}

# robots (issue 7): registered by McapLog.log_joint_states when a robot plan is logged
JOINT_STATES_SCHEMA = {
    "type": "object", "title": "foxglove.JointStates",
    "properties": {"timestamp": _TIME, "joints": {"type": "array", "items": {
        "type": "object", "title": "foxglove.JointState",
        "properties": {"name": {"type": "string"}, "position": _NUM, "velocity": _NUM}}}},
}

TOPICS = {
    "/anneal/stats": ANNEAL_STATS_SCHEMA,
    "/scene": SCENE_UPDATE_SCHEMA,
    "/tf": FRAME_TRANSFORM_SCHEMA,
    "/plan/phase": PLAN_PHASE_SCHEMA,
}

# ----------------------------------------------------------------------------- helpers

OBJECT_COLOR = {"r": 0.35, "g": 0.55, "b": 0.85, "a": 0.8}
TIP_COLOR = {"r": 0.95, "g": 0.6, "b": 0.1, "a": 1.0}
RELEASED_COLOR = {"r": 0.6, "g": 0.6, "b": 0.6, "a": 0.5}
FORCE_COLOR = {"r": 0.85, "g": 0.1, "b": 0.1, "a": 1.0}
CONTACT_COLOR = {"r": 0.1, "g": 0.1, "b": 0.1, "a": 1.0}
OBSTACLE_COLOR = {"r": 0.5, "g": 0.5, "b": 0.5, "a": 0.4}


def stamp(ns: int) -> dict:
    """Foxglove time ``{sec, nsec}`` of an integer nanosecond count."""
    ns = max(int(ns), 0)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _v3(x: Sequence[float]) -> dict:
    x = [0.0 if v is None else float(v) for v in x]
    return {"x": x[0], "y": x[1], "z": x[2]}


def _q(wxyz: Sequence[float] | None) -> dict:
    """Foxglove quaternion {x, y, z, w} from [w, x, y, z]."""
    if wxyz is None or any(v is None for v in wxyz):
        return {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    w, x, y, z = (float(v) for v in wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def quat_x_to(d: Sequence[float]) -> list[float]:
    """Quaternion [w, x, y, z] rotating +x onto the direction ``d``."""
    d = np.asarray(d, dtype=float)
    n = np.linalg.norm(d)
    if n == 0 or not np.isfinite(n):
        return [1.0, 0.0, 0.0, 0.0]
    d = d / n
    w = 1.0 + d[0]
    if w < 1e-9:  # d = -x: half turn about z
        return [0.0, 0.0, 0.0, 1.0]
    v = np.cross([1.0, 0.0, 0.0], d)
    q = np.array([w, *v])
    return list(q / np.linalg.norm(q))


def _finite(x: Any) -> bool:
    return x is not None and all(v is not None and math.isfinite(v) for v in x)


def object_primitive(obj: Mapping, dim: int) -> tuple[str, dict]:
    """(primitive list name, size fields) drawing the object in its body frame."""
    shape = obj["shape"]
    L = _extent(obj)
    thin = 0.2 * L
    if shape == "sphere":
        d = 2 * float(obj["radius"])
        return "spheres", {"size": _v3([d, d, d])}
    if shape in ("ellipsoid", "superquadric"):
        a = [2 * float(v) for v in obj["semi_axes"]]
        return "spheres", {"size": _v3(a)}
    if shape == "box":
        return "cubes", {"size": _v3([2 * float(v) for v in obj["half_extents"]])}
    if shape == "rectangle":
        h = [2 * float(v) for v in obj["half_extents"]][:2]
        return "cubes", {"size": _v3([h[0], h[1], thin])}
    if shape == "cylinder":
        d = 2 * float(obj["radius"])
        return "cylinders", {"size": _v3([d, d, 2 * float(obj["half_length"])]),
                             "bottom_scale": 1.0, "top_scale": 1.0}
    if shape == "disk":
        d = 2 * float(obj["radius"])
        return "cylinders", {"size": _v3([d, d, thin]), "bottom_scale": 1.0, "top_scale": 1.0}
    if shape == "ellipse":
        a = [2 * float(v) for v in obj["semi_axes"]][:2]
        return "cylinders", {"size": _v3([a[0], a[1], thin]), "bottom_scale": 1.0,
                             "top_scale": 1.0}
    raise ValueError(f"unknown object shape {shape!r}")


def _extent(obj: Mapping) -> float:
    for key in ("radius", "semi_axes", "half_extents"):
        if key in obj:
            v = np.atleast_1d(np.asarray(obj[key], dtype=float))
            return float(np.max(v))
    return 0.1


def _entity(ts: dict, eid: str, **prims: list) -> dict:
    e = {"timestamp": ts, "frame_id": "world", "id": eid, "lifetime": {"sec": 0, "nsec": 0},
         "frame_locked": False, "metadata": []}
    for key in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                "models"):
        e[key] = prims.get(key, [])
    return e


# ----------------------------------------------------------------------------- writer


@contextlib.contextmanager
def deferred_sigint() -> Iterator[None]:
    """Hold back SIGINT (Ctrl-C) and SIGTERM until the block ends, so a record is never
    half written; a signal that came in is then delivered to the previous handler.

    A no-op outside the main thread (signal handlers can only be set there).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[tuple[int, Any]] = []
    sigs = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda n, f: caught.append((n, f))) for s in sigs}
    try:
        yield
    finally:
        for s in sigs:
            signal.signal(s, previous[s])
        if caught:
            num, frame = caught[0]
            handler = previous[num]
            if callable(handler):
                handler(num, frame)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(num)


class McapLog:
    """Incremental MCAP log of one run. Use as a context manager or call :meth:`close`.

    ``path``: output file (created or replaced). ``metadata``: str -> str pairs written
    as an MCAP metadata record named ``jaxdex``.
    """

    def __init__(self, path: str | Path, *, metadata: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._fh, use_chunking=False)
        self._writer.start(profile="", library="jaxdex")
        self._channels: dict[str, int] = {}
        for topic, schema in TOPICS.items():
            sid = self._writer.register_schema(
                name=schema["title"], encoding="jsonschema",
                data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid)
        if metadata:
            self._writer.add_metadata("jaxdex", {str(k): str(v) for k, v in metadata.items()})
        self._closed = False
        self.messages = 0
        self.start_ns = time.time_ns()
        self._flush()
        atexit.register(self.close)

    # -- low level
    def _flush(self) -> None:
        self._fh.flush()

    def write(self, topic: str, message: Mapping, log_time_ns: int) -> None:
        """Write one JSON message on ``topic`` at ``log_time_ns`` (no NaN)."""
        if self._closed:
            raise ValueError(f"{self.path}: log already closed")
        data = json.dumps(to_jsonable(message), allow_nan=False,
                          separators=(",", ":")).encode()
        t = max(int(log_time_ns), 0)
        self._writer.add_message(channel_id=self._channels[topic], log_time=t,
                                 publish_time=t, data=data)
        self.messages += 1

    # -- public
    def log_stats(self, stats: Mapping[str, Any], log_time_ns: int | None = None) -> None:
        """One annealing-chunk statistics message on /anneal/stats, flushed to disk."""
        t = time.time_ns() if log_time_ns is None else int(log_time_ns)
        msg: dict[str, Any] = {"timestamp": stamp(t)}
        for key, val in stats.items():
            if key == "timestamp":
                continue
            arr = np.asarray(val)
            if arr.ndim == 0 and arr.dtype.kind in "biuf":
                msg[key] = int(arr) if (key == "step" or arr.dtype.kind in "iu") else float(arr)
            elif arr.dtype.kind in "biuf":
                msg[key] = arr.tolist()
            else:
                msg[key] = str(val)
        msg.setdefault("wall_s", (t - self.start_ns) / 1e9)
        with deferred_sigint():
            self.write("/anneal/stats", msg, t)
            self._flush()

    def log_plan(self, plan: Mapping, t0_ns: int | None = None) -> None:
        """The phases of a plan.json dict on /scene, /tf and /plan/phase, flushed."""
        with deferred_sigint():
            self._log_plan(plan, t0_ns)

    def _log_plan(self, plan: Mapping, t0_ns: int | None) -> None:
        t0 = time.time_ns() if t0_ns is None else int(t0_ns)
        obj = plan["object"]
        dim = int(plan.get("dim", 3))
        kind, size = object_primitive(obj, dim)
        L = _extent(obj)
        fmax = 0.0
        for ph in plan["phases"]:
            for ag in ph["agents"]:
                if _finite(ag.get("force")):
                    fmax = max(fmax, float(np.linalg.norm(ag["force"])))
            for oc in ph.get("obstacle_contacts", []) or []:
                if _finite(oc.get("force")):
                    fmax = max(fmax, float(np.linalg.norm(oc["force"])))
        fscale = (1.5 * L / fmax) if fmax > 0 else 0.0

        t_first = float(plan["phases"][0]["t"])
        for j, ph in enumerate(plan["phases"]):
            tns = t0 + int(round((float(ph["t"]) - t_first) * 1e9))
            ts = stamp(tns)
            pose = ph["object_pose"]
            obj_pose = {"position": _v3(pose["position"]), "orientation": _q(pose["quaternion"])}
            entities = [_entity(ts, "object", **{kind: [{"pose": obj_pose, **size,
                                                         "color": OBJECT_COLOR}]})]
            tips, arrows, contacts = [], [], []
            contact_list = [(ag.get("contact_point"), ag.get("force"), ag["in_contact"])
                            for ag in ph["agents"]]
            contact_list += [(oc.get("point"), oc.get("force"), True)
                             for oc in ph.get("obstacle_contacts", []) or []]
            for ag in ph["agents"]:
                c = ag.get("fingertip_center")
                if not _finite(c):
                    continue
                d = 2 * float(ag["radius"])
                tip_pose = {"position": _v3(c), "orientation": _q(ag.get("fingertip_quaternion"))}
                color = TIP_COLOR if ag["in_contact"] else RELEASED_COLOR
                if dim == 2:
                    tips.append(("cylinders", {"pose": tip_pose, "size": _v3([d, d, 0.2 * L]),
                                               "bottom_scale": 1.0, "top_scale": 1.0,
                                               "color": color}))
                else:
                    tips.append(("spheres", {"pose": tip_pose, "size": _v3([d, d, d]),
                                             "color": color}))
            for p, f, inc in contact_list:
                if not (inc and _finite(p)):
                    continue
                cd = 0.08 * L
                contacts.append({"pose": {"position": _v3(p), "orientation": _q(None)},
                                 "size": _v3([cd, cd, cd]), "color": CONTACT_COLOR})
                if _finite(f) and fscale > 0:
                    fv = np.asarray(f, dtype=float)
                    length = float(np.linalg.norm(fv)) * fscale
                    if length <= 0:
                        continue
                    tail = np.asarray(p, dtype=float) - fv * fscale
                    head = min(0.25 * length, 0.3 * L)
                    arrows.append({
                        "pose": {"position": _v3(tail), "orientation": _q(quat_x_to(fv))},
                        "shaft_length": length - head, "shaft_diameter": 0.04 * L,
                        "head_length": head, "head_diameter": 0.1 * L, "color": FORCE_COLOR})
            tip_prims: dict[str, list] = {}
            for key, prim in tips:
                tip_prims.setdefault(key, []).append(prim)
            entities.append(_entity(ts, "fingertips", **tip_prims))
            entities.append(_entity(ts, "contacts", spheres=contacts))
            entities.append(_entity(ts, "forces", arrows=arrows))
            if j == 0 and plan.get("obstacles"):
                entities.append(_entity(ts, "obstacles", cubes=[
                    _obstacle_cube(ob, L) for ob in plan["obstacles"]]))
            self.write("/scene", {"deletions": [], "entities": entities}, tns)

            self.write("/tf", {"timestamp": ts, "parent_frame_id": "world",
                               "child_frame_id": "object",
                               "translation": _v3(pose["position"]),
                               "rotation": _q(pose["quaternion"])}, tns)
            for ag in ph["agents"]:
                if _finite(ag.get("fingertip_center")):
                    self.write("/tf", {"timestamp": ts, "parent_frame_id": "world",
                                       "child_frame_id": f"tip/{ag['name']}",
                                       "translation": _v3(ag["fingertip_center"]),
                                       "rotation": _q(ag.get("fingertip_quaternion"))}, tns)
            norms = {ag["name"]: (float(np.linalg.norm(ag["force"]))
                                  if _finite(ag.get("force")) else None)
                     for ag in ph["agents"]}
            self.write("/plan/phase", {
                "timestamp": ts, "phase": j, "t": float(ph["t"]), "ok": ph.get("ok"),
                "force_norm": norms,
                "force_total": float(sum(v for v in norms.values() if v is not None)),
                "in_contact": {ag["name"]: bool(ag["in_contact"]) for ag in ph["agents"]},
            }, tns)
        self._flush()

    # -- robots (issue 7): joint references as foxglove.JointStates on /robot/joint_states
    def log_joint_states(self, messages: Sequence[tuple[float, Mapping]],
                         t0_ns: int | None = None) -> None:
        """Joint states [(t s, {"joints": [{"name", "position", "velocity"}]})] on
        ``/robot/joint_states`` (schema foxglove.JointStates, registered on first use),
        on a timeline starting at t0_ns (default now); flushed."""
        topic = "/robot/joint_states"
        if topic not in self._channels:
            sid = self._writer.register_schema(
                name=JOINT_STATES_SCHEMA["title"], encoding="jsonschema",
                data=json.dumps(JOINT_STATES_SCHEMA).encode())
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid)
        t0 = time.time_ns() if t0_ns is None else int(t0_ns)
        with deferred_sigint():
            for t, msg in messages:
                tns = t0 + int(round(float(t) * 1e9))
                self.write(topic, {"timestamp": stamp(tns), **msg}, tns)
            self._flush()

    def close(self) -> None:
        """Write the MCAP summary and footer and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with deferred_sigint():
            try:
                self._writer.finish()
            finally:
                self._fh.close()
                atexit.unregister(self.close)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _obstacle_cube(ob: Mapping, L: float) -> dict:
    if ob["shape"] == "box":
        return {"pose": {"position": _v3(ob["position"]), "orientation": _q(ob["quaternion"])},
                "size": _v3([2 * float(v) for v in ob["half_extents"]]), "color": OBSTACLE_COLOR}
    n = np.asarray(ob["normal"], dtype=float)
    n = n / np.linalg.norm(n)
    thick = 0.05 * L
    # a wide thin slab whose +z is the plane normal, top face on the plane
    qz = _quat_z_to(n)
    centre = np.asarray(ob["point"], dtype=float) - 0.5 * thick * n
    return {"pose": {"position": _v3(centre), "orientation": _q(qz)},
            "size": _v3([20 * L, 20 * L, thick]), "color": OBSTACLE_COLOR}


def _quat_z_to(d: np.ndarray) -> list[float]:
    w = 1.0 + d[2]
    if w < 1e-9:
        return [0.0, 1.0, 0.0, 0.0]
    v = np.cross([0.0, 0.0, 1.0], d)
    q = np.array([w, *v])
    return list(q / np.linalg.norm(q))


def read_mcap(path: str | Path) -> dict[str, list[tuple[str, int, dict]]]:
    """Every message of an MCAP file: topic -> [(schema name, log_time ns, JSON dict)].

    A file without its summary (the writer was killed before :meth:`McapLog.close`) is
    read linearly up to its last complete record.
    """
    from mcap.reader import NonSeekingReader, make_reader

    def collect(reader: Any) -> None:
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(
                (schema.name if schema else "", message.log_time, json.loads(message.data)))

    out: dict[str, list[tuple[str, int, dict]]] = {}
    with open(path, "rb") as fh:
        try:
            collect(make_reader(fh))
            return out
        except Exception:  # noqa: BLE001 - unfinished file: fall back to a linear read
            out.clear()
        fh.seek(0)
        try:
            collect(NonSeekingReader(fh, validate_crcs=False))
        except Exception:  # noqa: BLE001 - stop at the truncated tail
            pass
    return out

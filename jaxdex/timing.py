"""Timed plans: a plan's phases on one MSRS time law (DESIGN.md 2.9, issue 8).

``time_plan(plan) -> TimedPlan`` takes a plan.json dict and builds ONE joint-space
polyline whose corner points are the plan's phases: per phase the stacked vector
``[tip centres of all k agents (3k), object position (3), L * cumulative rotation
angle (1)]`` (L = the object's bounding radius, so the rotation column is in metres).
``jaxdex.msrs.plan`` (improved mode) times it with the same limits on every column, so
all agents and the object share one lambda and stay synchronised; the polyline has no
blending, so the motion stops at every phase and passes through every phase's planned
tip centres and object pose exactly. Between two phases the object position is a lerp
and the orientation a slerp with the same fraction s of the segment (as the planner moves
the object). A tip in contact at both ends of a segment moves in the OBJECT frame: its
object-frame centre is lerped with the same s, put back on the offset surface (signed
distance = tip radius, ``jaxdex.kernels.shapes.implicit``; the ends keep their planned
centres exactly) and carried by the interpolated pose, so the tip rolls or slides on the
object and never cuts into it (a straight world line between two centres on a rotating
object's offset surface does: 0.35 mm deep on the sphere_3f_roll plans). The MSRS
columns stay the world centres (the time law is that of the chords). Other tips (out of
contact at an end, or an object shape the shape queries do not know) move on straight
world lines between their phase-end centres.

Quasi-static default limits (``DEFAULT_LIMITS``): every column v <= 0.03 m/s,
a <= 0.3 m/s^2 (3 % of g, so inertial forces stay small next to gravity and the grip),
jerk <= 3 m/s^3; the object turns at most 0.03 / L rad/s. Scenes cannot override them
(jaxdex.scene rejects unknown tables such as ``[timing]``); callers pass ``limits=``.
A ``lead`` (default 0.1 s) at the start and a ``hold`` (0.3 s) at the end keep the
start and final states, so a physics check also sees the grasp settle and hold.

Static load changes: a phase that repeats the previous phase's configuration (same
corner) but changes the load (a contact force by more than 1e-6 N, or an agent's
``in_contact``: the global planner's touch / unload / load-transfer phases) gets a
``dwell`` (default 0.25 s) in which nothing moves and the ``phase`` column ramps from
j - 1 to j, so a check that interpolates the planned forces by phase moves the load over
the dwell instead of in one step. The MSRS clock stops during dwells; a repeated phase
with the same load takes no time.

``trajectory.csv`` (``write_trajectory_csv``): header ``t, <agent>_x, <agent>_y,
<agent>_z, ..., object_x, object_y, object_z, object_qw, object_qx, object_qy,
object_qz, phase``; ``phase`` (an extra last column) is the fractional plan phase
(j + s between phases j and j + 1). Rows at a fixed ``dt`` plus every phase time.
Agents out of contact with a null centre keep their last known centre.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from jaxdex import msrs
from jaxdex.errors import UserError, user_error
from jaxdex.kernels import shapes
from jaxdex.planjson import atomic_write_text


class TimingLimits(NamedTuple):
    """Per-column limits (m/s, m/s^2, m/s^3) and the lead / hold times (s)."""

    vmax: float = 0.03
    amax: float = 0.3
    jmax: float = 3.0
    lead: float = 0.1
    hold: float = 0.3
    dwell: float = 0.25


DEFAULT_LIMITS = TimingLimits()
OBJECT_COLUMNS = ("object_x", "object_y", "object_z", "object_qw", "object_qx", "object_qy",
                  "object_qz")


# ----------------------------------------------------------------------------- quaternions


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of [w, x, y, z] quaternions (..., 4)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors v (..., 3) rotated by unit quaternions q (..., 4) [w, x, y, z]."""
    q = np.asarray(q, float)
    v = np.asarray(v, float)
    qv = np.concatenate([np.zeros(v.shape[:-1] + (1,)), v], axis=-1)
    return quat_mul(quat_mul(q, qv), q * np.array([1.0, -1.0, -1.0, -1.0]))[..., 1:]


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions a and b (..., 4) -> (...)."""
    dot = np.abs(np.sum(np.asarray(a, float) * np.asarray(b, float), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))


def slerp(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions a, b (S, 4) at fractions s (S,)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    s = np.asarray(s, float)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    th = np.arccos(np.clip(dot, -1.0, 1.0))
    small = th < 1e-9
    sin = np.where(small, 1.0, np.sin(th))
    wa = np.where(small, 1.0 - s, np.sin((1.0 - s) * th) / sin)
    wb = np.where(small, s, np.sin(s * th) / sin)
    q = wa * a + wb * b
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# ----------------------------------------------------------------------------- plan arrays


def object_length(obj: Mapping) -> float:
    """Bounding radius (m) of the plan.json object (scale of the rotation column)."""
    for key in ("half_extents", "semi_axes"):
        if key in obj:
            return float(np.linalg.norm(obj[key]))
    r = float(obj.get("radius", 0.05))
    return float(math.hypot(r, float(obj.get("half_length", 0.0))))


def plan_arrays(plan: Mapping, where: str = "plan.json") -> dict[str, Any]:
    """names (k,), centres (P, k, 3), position (P, 3), quaternion (P, 4), in_contact (P, k),
    radii (k,) and forces (P, k, 3) (0 where null or absent) from plan.json."""
    try:
        phases = plan["phases"]
        names = [str(a["name"]) for a in phases[0]["agents"]]
        pos = np.array([ph["object_pose"]["position"] for ph in phases], float)
        quat = np.array([ph["object_pose"]["quaternion"] for ph in phases], float)
        cen = np.array([[[np.nan if v is None else v for v in (a["fingertip_center"]
                                                                or [None] * 3)]
                         for a in ph["agents"]] for ph in phases], float)
        inc = np.array([[bool(a.get("in_contact", False)) for a in ph["agents"]]
                        for ph in phases])
        radii = np.array([float(a.get("radius") or 0.0) for a in phases[0]["agents"]])
        force = np.array([[[0.0 if v is None else v for v in (a.get("force") or [0.0] * 3)]
                           for a in ph["agents"]] for ph in phases], float)
    except (KeyError, TypeError, IndexError, ValueError) as exc:
        raise user_error(where, "phases", type(exc).__name__,
                         "phases with object_pose and agents[].fingertip_center") from None
    if (pos.ndim != 2 or pos.shape[1] != 3 or quat.shape != (len(pos), 4) or cen.ndim != 3
            or inc.shape != cen.shape[:2] or force.shape != cen.shape):
        raise user_error(where, "phases", f"{len(phases)} phases", "consistent 3D phases")
    if not np.all(np.isfinite(pos)) or not np.all(np.isfinite(quat)):
        raise user_error(where, "phases[].object_pose", "non-finite", "finite poses")
    quat = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    for j in range(1, len(quat)):  # same hemisphere as the previous phase
        if np.dot(quat[j], quat[j - 1]) < 0:
            quat[j] = -quat[j]
    for i in range(cen.shape[1]):  # null centres: last known (first known before it)
        c = cen[:, i]
        ok = np.all(np.isfinite(c), axis=1)
        if not ok.any():
            raise user_error(where, f"agents[{i}].fingertip_center", None, "a centre in a phase")
        idx = np.where(ok, np.arange(len(c)), 0)
        idx = np.maximum.accumulate(idx)
        idx[: np.argmax(ok)] = np.argmax(ok)
        cen[:, i] = c[idx]
    return {"names": names, "centres": cen, "position": pos, "quaternion": quat,
            "in_contact": inc, "radii": radii,
            "forces": np.where(np.isfinite(force), force, 0.0)}


# ----------------------------------------------------------------------------- offset surface


def _shape_of(obj: Mapping) -> str | None:
    """The object's shape if the shape queries know it and its size keys are there."""
    shape = obj.get("shape")
    if shape not in shapes.SIZE_KEYS or any(k not in obj for k in shapes.SIZE_KEYS[shape][0]):
        return None
    return str(shape)


def onto_offset(obj: Mapping, cb: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Body-frame points cb (N, 3) moved along the object's normal to signed distance dist
    (N,) (a few Newton steps on ``shapes.implicit``; exact in one for sphere, box, cylinder
    outside the body)."""
    shape = _shape_of(obj)
    for _ in range(3):
        d = shapes.implicit(shape, obj, cb) - dist
        cb = cb - d[:, None] * shapes.normal(shape, obj, cb)
    return cb


# ----------------------------------------------------------------------------- timing


@dataclass
class TimedPlan:
    """A plan on one MSRS time law.

    traj: the msrs Trajectory of the stacked polyline (None when nothing moves);
    corners (U, d) distinct corner points, corner_lam (U,), corner_phase (U,) the last plan
    phase at each corner; phase_times (P,) when each plan phase is reached (lead and dwells
    included); dwell_phase (W,) the static load-change phases, dwell_start (W,) when their
    dwell starts (lead included); duration = lead + MSRS duration + dwells + hold.
    Object-frame tip motion: body (U, k, 3) object-frame centres and dist (U, k) their
    signed distances to the object at the corners, on_surface (max(U - 1, 0), k) tips in
    contact at both ends of a segment, obj the plan.json object (shape and size keys).
    """

    names: list[str]
    traj: msrs.Trajectory | None
    corners: np.ndarray
    corner_lam: np.ndarray
    corner_first: np.ndarray
    corner_phase: np.ndarray
    quats: np.ndarray
    phase_times: np.ndarray
    limits: TimingLimits
    motion_time: float
    body: np.ndarray
    dist: np.ndarray
    on_surface: np.ndarray
    obj: Mapping
    dwell_phase: np.ndarray
    dwell_start: np.ndarray

    @property
    def dwell_time(self) -> float:
        return self.limits.dwell * len(self.dwell_phase)

    @property
    def duration(self) -> float:
        return self.limits.lead + self.motion_time + self.dwell_time + self.limits.hold

    def _clock(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MSRS time (S,) at real times t (S,) (stopped in dwells) and the phase (S,) of a
        time inside a dwell (NaN outside)."""
        D = self.limits.dwell
        inside = (t[:, None] - self.dwell_start[None]) / D if D > 0 else np.zeros((len(t), 0))
        passed = np.clip(inside, 0.0, 1.0).sum(axis=1) * D
        tm = np.clip(t - self.limits.lead - passed, 0.0, self.motion_time)
        hit = (inside >= 0.0) & (inside < 1.0)
        w = np.argmax(hit, axis=1) if hit.size else np.zeros(len(t), int)
        frac = inside[np.arange(len(t)), w] if hit.size else np.zeros(len(t))
        ph = np.where(hit.any(axis=1), self.dwell_phase[w] - 1 + frac, np.nan) \
            if hit.size else np.full(len(t), np.nan)
        return tm, ph

    def sample(self, t: Any) -> dict[str, np.ndarray]:
        """centres (S, k, 3), position (S, 3), quaternion (S, 4), phase (S,) at times t (S,)."""
        t = np.atleast_1d(np.asarray(t, float))
        k = len(self.names)
        tm, dwell_ph = self._clock(t)
        if self.traj is None:
            q = np.broadcast_to(self.corners[0], (len(t), self.corners.shape[1]))
            lam = np.zeros(len(t))
        else:
            lam = self.traj.lam(tm)[0]
            q = self.traj.sample(tm)[0]
        U = len(self.corner_lam)
        u = np.clip(np.searchsorted(self.corner_lam, lam, side="right") - 1, 0, max(U - 2, 0))
        if U > 1:
            seg = np.maximum(self.corner_lam[u + 1] - self.corner_lam[u], 1e-300)
            s = np.clip((lam - self.corner_lam[u]) / seg, 0.0, 1.0)
            quat = slerp(self.quats[u], self.quats[u + 1], s)
            phase = self.corner_phase[u] + s * (self.corner_first[u + 1] - self.corner_phase[u])
            phase = np.where(s >= 1.0, self.corner_phase[u + 1], phase)
        else:
            quat = np.broadcast_to(self.quats[0], (len(t), 4)).copy()
            phase = np.full(len(t), float(self.corner_phase[0]))
        cen = np.array(q[:, : 3 * k]).reshape(-1, k, 3)
        pos = np.asarray(q[:, 3 * k: 3 * k + 3])
        on = self.on_surface[u] if U > 1 else np.zeros((len(t), k), bool)
        if on.any():  # tips in contact: lerp in the object frame, back on the offset surface
            w = s[:, None, None]
            cb = (1 - w) * self.body[u] + w * self.body[u + 1]
            dist = (1 - w[..., 0]) * self.dist[u] + w[..., 0] * self.dist[u + 1]
            cb = onto_offset(self.obj, cb[on], dist[on])
            row = np.nonzero(on)[0]
            cen[on] = pos[row] + quat_rotate(quat[row], cb)
        phase = np.where(np.isfinite(dwell_ph), dwell_ph, phase)
        return {"centres": cen, "position": pos, "quaternion": quat,
                "phase": phase.astype(float)}


def _limits(limits: TimingLimits | Mapping | None) -> TimingLimits:
    if limits is None:
        return DEFAULT_LIMITS
    lim = limits if isinstance(limits, TimingLimits) else DEFAULT_LIMITS._replace(**dict(limits))
    for key, v in lim._asdict().items():
        lo_ok = v >= 0 if key in ("lead", "hold", "dwell") else v > 0
        if not (isinstance(v, (int, float)) and math.isfinite(v) and lo_ok):
            raise user_error("timing", key, v, "a positive finite number")
    return lim


def time_plan(plan: Mapping, *, limits: TimingLimits | Mapping | None = None,
              mode: str = "improved") -> TimedPlan:
    """Time a plan.json dict on one MSRS lambda (see the module docstring)."""
    lim = _limits(limits)
    arr = plan_arrays(plan)
    cen, pos, quat = arr["centres"], arr["position"], arr["quaternion"]
    P, k = cen.shape[:2]
    L = object_length(plan.get("object", {}))
    ang = np.concatenate([[0.0], np.cumsum(quat_angle(quat[:-1], quat[1:]))])
    pts = np.concatenate([cen.reshape(P, 3 * k), pos, L * ang[:, None]], axis=1)
    keep = [0]
    for j in range(1, P):
        if np.linalg.norm(pts[j] - pts[keep[-1]]) > 1e-9:
            keep.append(j)
    keep = np.array(keep)
    last = np.append(keep[1:] - 1, P - 1)  # last phase that sits at each corner
    corners = pts[keep]
    d = corners.shape[1]
    traj = None
    motion = 0.0
    if len(keep) > 1:
        traj = msrs.plan({"kind": "polyline", "points": corners}, np.full(d, lim.vmax),
                         np.full(d, lim.amax), np.full(d, lim.jmax), mode=mode)
        motion = float(traj.duration)
        clam = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(corners, axis=0),
                                                                axis=1))])
        clam = clam * (traj.path.length / clam[-1])
        ctime = _times_at(traj, clam)
    else:
        clam = np.zeros(1)
        ctime = np.zeros(1)
    fr = arr["forces"]
    change = np.zeros(P, bool)  # static phases that change the load get a dwell
    change[1:] = (np.any(arr["in_contact"][1:] != arr["in_contact"][:-1], axis=1)
                  | (np.abs(fr[1:] - fr[:-1]).max(axis=(1, 2), initial=0.0) > 1e-6))
    change[keep] = False
    ptimes = np.empty(P)
    for u, (a, b) in enumerate(zip(keep, last, strict=True)):
        ptimes[a: b + 1] = ctime[u] + lim.lead
    waits = np.cumsum(change * lim.dwell)
    dwell_phase = np.nonzero(change)[0]
    ptimes = ptimes + waits
    dwell_start = ptimes[dwell_phase] - lim.dwell
    obj = dict(plan.get("object") or {})
    inv = quat[:, None] * np.array([1.0, -1.0, -1.0, -1.0])
    body = quat_rotate(inv, cen - pos[:, None])  # (P, k, 3) object-frame centres
    if _shape_of(obj) is None:
        dist = np.zeros((P, k))
        inc = np.zeros((P, k), bool)
    else:
        dist = shapes.implicit(_shape_of(obj), obj, body)
        inc = arr["in_contact"] & (arr["radii"] > 0)
    on = inc[last[:-1]] & inc[keep[1:]]
    return TimedPlan(arr["names"], traj, corners, clam, keep.astype(float), last.astype(float),
                     quat[keep], ptimes, lim, motion, body[keep], dist[keep], on, obj,
                     dwell_phase, dwell_start)


def _times_at(traj: msrs.Trajectory, lam: np.ndarray) -> np.ndarray:
    """Times (U,) at which the monotone lambda(t) reaches lam (U,) (bisection)."""
    lo = np.zeros(len(lam))
    hi = np.full(len(lam), traj.duration)
    target = np.minimum(lam, traj.path.length) - 1e-12 * max(traj.path.length, 1.0)
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        below = traj.lam(mid)[0] < target
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    out = hi
    out[0] = 0.0
    return out


def timing_summary(tp: TimedPlan) -> dict:
    """JSON-ready summary for summary.json: MSRS duration (motion only), trajectory
    duration (lead and hold included), phase times and limits."""
    return {"msrs_duration": tp.motion_time, "trajectory_duration": tp.duration,
            "dwell_duration": tp.dwell_time, "dwell_phases": [int(j) for j in tp.dwell_phase],
            "phase_times": [float(x) for x in tp.phase_times], "limits": tp.limits._asdict(),
            "mode": None if tp.traj is None else tp.traj.mode}


# ----------------------------------------------------------------------------- CSV


def trajectory_header(names: list[str]) -> list[str]:
    """CSV header for agents ``names``."""
    cols = ["t"]
    for n in names:
        cols += [f"{n}_x", f"{n}_y", f"{n}_z"]
    return cols + list(OBJECT_COLUMNS) + ["phase"]


def trajectory_table(tp: TimedPlan, dt: float = 0.005) -> tuple[list[str], np.ndarray]:
    """Header and rows (S, 1 + 3k + 8): samples every dt plus every phase time."""
    if not (dt > 0 and math.isfinite(dt)):
        raise user_error("timing", "dt", dt, "a positive number")
    n = int(math.floor(tp.duration / dt + 1e-9))
    t = np.union1d(np.arange(n + 1) * dt, np.append(tp.phase_times, tp.duration))
    t = t[np.concatenate([[True], np.diff(t) > 1e-9])]
    s = tp.sample(t)
    rows = np.concatenate([t[:, None], s["centres"].reshape(len(t), -1), s["position"],
                           s["quaternion"], s["phase"][:, None]], axis=1)
    return trajectory_header(tp.names), rows


def trajectory_csv_text(tp: TimedPlan, dt: float = 0.005) -> str:
    """trajectory.csv text of a TimedPlan."""
    header, rows = trajectory_table(tp, dt)
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    for r in rows:
        buf.write(",".join(f"{v:.9g}" for v in r) + "\n")
    return buf.getvalue()


def write_trajectory_csv(path: str | os.PathLike, plan: Mapping, *, dt: float = 0.005,
                         limits: TimingLimits | Mapping | None = None) -> TimedPlan:
    """Time ``plan`` (plan.json dict) and write trajectory.csv atomically; returns it."""
    tp = time_plan(plan, limits=limits)
    atomic_write_text(path, trajectory_csv_text(tp, dt))
    return tp


def read_trajectory_csv(path: str | os.PathLike) -> dict[str, Any]:
    """t (S,), names, centres (S, k, 3), position (S, 3), quaternion (S, 4), phase (S,) or
    None. Raises UserError (one line) on a missing or malformed file."""
    where = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise user_error(where, "file", where, f"a readable file ({exc.strerror})") from None
    rows = list(csv.reader(io.StringIO(text)))
    if len(rows) < 2:
        raise user_error(where, "rows", len(rows), "a header and at least one row")
    head = [h.strip() for h in rows[0]]
    if not head or head[0] != "t" or any(c not in head for c in OBJECT_COLUMNS):
        raise user_error(where, "header", ",".join(head)[:60], "t, <agent>_x.., object_x..qz")
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:] if r], float)
    except ValueError:
        raise user_error(where, "rows", "non-numeric", "numbers in every column") from None
    if data.ndim != 2 or data.shape[1] != len(head) or not np.all(np.isfinite(data)):
        raise user_error(where, "rows", "ragged or non-finite", f"{len(head)} finite numbers")
    col = {h: i for i, h in enumerate(head)}
    names = [h[:-2] for h in head if h.endswith("_x") and h != "object_x"
             and f"{h[:-2]}_y" in col and f"{h[:-2]}_z" in col]
    t = data[:, 0]
    if np.any(np.diff(t) <= 0):
        raise user_error(where, "t", "not increasing", "strictly increasing times")
    cen = np.stack([data[:, [col[f"{n}_x"], col[f"{n}_y"], col[f"{n}_z"]]] for n in names],
                   axis=1) if names else np.zeros((len(t), 0, 3))
    q = data[:, [col[c] for c in OBJECT_COLUMNS[3:]]]
    nq = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(nq < 1e-6):
        raise user_error(where, "object_q", "zero", "unit quaternions")
    return {"t": t, "names": names, "centres": cen,
            "position": data[:, [col[c] for c in OBJECT_COLUMNS[:3]]], "quaternion": q / nq,
            "phase": data[:, col["phase"]] if "phase" in col else None}


__all__ = ["DEFAULT_LIMITS", "TimedPlan", "TimingLimits", "UserError", "object_length",
           "onto_offset", "plan_arrays", "quat_angle", "quat_mul", "quat_rotate",
           "read_trajectory_csv", "slerp",
           "time_plan", "timing_summary", "trajectory_csv_text", "trajectory_header",
           "trajectory_table", "write_trajectory_csv"]

"""Independent physics check of a ``plan.json`` file, from the file alone.

Uses only NumPy and closed-form geometry written here (no jaxdex planner, surface,
Montana or force code), so it can judge the planner. Checked in every phase:

- ``surface``: each in-contact point lies on the object surface (signed distance in the
  body frame; exact for sphere, box, cylinder, ellipsoid, disk, ellipse, rectangle
  (rounded or not); first-order for superquadrics);
- ``normal``: the contact normal is a unit vector pointing into the object, in the
  normal cone of the surface at the point (edges of boxes/cylinders accept any normal
  of the cone);
- ``fingertip``: the fingertip centre is ``contact_point - radius * normal``;
- ``plane``: 2D scenes keep points, normals and forces in z = 0;
- ``friction_cone`` and ``normal_force``: ``|f_t| <= mu f_n`` and ``f_n >= f_min``
  (exact cone; obstacle contacts too, with ``f_min = 0``); ``released_force``: agents not
  in contact carry no force;
- ``equilibrium_force`` / ``equilibrium_torque``: ``sum f + m g + w_f = 0`` and
  ``sum (p - c) x f + w_t = 0`` about the world centre of mass ``c``;
- ``agent_agent``: fingertip spheres (disks in 2D) do not overlap;
  ``agent_obstacle``: fingertips do not penetrate plane or box obstacles;
  ``agent_object``: fingertips do not penetrate the object;
  ``object_obstacle``: the object does not sink into plane obstacles;
- ``workspace``: fingertip centres stay in their workspaces (top-level ``agents``);
- ``quaternion``, ``times``, ``goal`` (final object pose equals the goal pose, if any).

:func:`validate` returns a report dict: ``pass`` (bool), ``checks`` (name -> {pass, worst,
tol, at}), ``failures`` (one line each, at most ``max_failures``), ``phase_pass``
(per phase), ``ok_but_failed`` (phases the planner marked ok that fail here),
``claimed_feasible``. Tolerances (keyword arguments) are absolute lengths
in metres and forces relative to the object weight ``m |g|`` (plus external force).
``python -m jaxdex.validate plan.json`` prints the report; exit status 0 when it passes.
"""

from __future__ import annotations

import itertools
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

SLIDING_MODES = ("+vx", "-vx", "+vy", "-vy", "+v", "-v")
SHAPES_2D = ("disk", "ellipse", "rectangle")


# ----------------------------------------------------------------------------- geometry


def quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix (3,3) of a quaternion [w, x, y, z] (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _ellipsoid_sdf(axes: np.ndarray, p: np.ndarray) -> float:
    """Exact signed distance to an axis-aligned ellipsoid/ellipse (bisection on the
    Lagrange multiplier of the closest-point problem)."""
    a2 = axes**2
    inside = float(np.sum((p / axes) ** 2)) < 1.0

    def g(t: float) -> float:
        return float(np.sum((axes * p / (t + a2)) ** 2)) - 1.0

    lo = -float(a2.min())
    hi = max(float(np.linalg.norm(p)) * float(axes.max()), 1e-12)
    while g(hi) > 0:
        hi *= 2.0
    lo_eps = lo + 1e-15 * max(1.0, abs(lo))
    if g(lo_eps) <= 0:  # degenerate (point on the minor axis plane inside): fall back
        f = np.linalg.norm(p / axes) - 1.0
        grad = p / a2 / max(np.linalg.norm(p / axes), 1e-300)
        return float(f / max(np.linalg.norm(grad), 1e-300))
    lo = lo_eps
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if g(mid) > 0:
            lo = mid
        else:
            hi = mid
    t = 0.5 * (lo + hi)
    x = a2 * p / (t + a2)
    d = float(np.linalg.norm(p - x))
    return -d if inside else d


def _box_sdf(h: np.ndarray, p: np.ndarray) -> float:
    q = np.abs(p) - h
    return float(np.linalg.norm(np.maximum(q, 0.0)) + min(q.max(), 0.0))


def _superquadric_f(axes: np.ndarray, eps: np.ndarray, p: np.ndarray) -> float:
    """Degree-1 homogeneous inside-outside function minus 1 (e1 = eps[0] north-south,
    e2 = eps[1] east-west; value 0 on the surface)."""
    e1, e2 = float(eps[0]), float(eps[1])
    u = np.abs(p) / axes
    xy = (u[0] ** (2 / e2) + u[1] ** (2 / e2)) ** (e2 / e1)
    f = xy + u[2] ** (2 / e1)
    return float(f ** (e1 / 2) - 1.0)


def sdf(obj: Mapping, p_body: np.ndarray) -> float:
    """Signed distance of a body-frame point to the object (negative inside).

    Exact for sphere, box, cylinder, ellipsoid, disk, ellipse, rectangle; for a
    superquadric the first-order estimate ``F / |grad F|``. 2D shapes use x, y only.
    """
    shape = obj["shape"]
    p = np.asarray(p_body, dtype=float)
    if shape in ("sphere", "disk"):
        q = p if shape == "sphere" else p[:2]
        return float(np.linalg.norm(q) - obj["radius"])
    if shape == "box":
        return _box_sdf(np.asarray(obj["half_extents"], dtype=float), p)
    if shape == "rectangle":
        h = np.asarray(obj["half_extents"], dtype=float)[:2]
        cr = float(obj.get("corner_radius", 0.0) or 0.0)
        return _box_sdf(h - cr, p[:2]) - cr
    if shape == "cylinder":
        r, hl = float(obj["radius"]), float(obj["half_length"])
        d = np.array([math.hypot(p[0], p[1]) - r, abs(p[2]) - hl])
        return float(min(d.max(), 0.0) + np.linalg.norm(np.maximum(d, 0.0)))
    if shape == "ellipsoid":
        return _ellipsoid_sdf(np.asarray(obj["semi_axes"], dtype=float), p)
    if shape == "ellipse":
        return _ellipsoid_sdf(np.asarray(obj["semi_axes"], dtype=float)[:2], p[:2])
    if shape == "superquadric":
        axes = np.asarray(obj["semi_axes"], dtype=float)
        eps = np.asarray(obj["exponents"], dtype=float)
        f = _superquadric_f(axes, eps, p)
        h = 1e-6 * float(axes.max())
        grad = np.array([
            (_superquadric_f(axes, eps, p + h * e) - _superquadric_f(axes, eps, p - h * e))
            / (2 * h) for e in np.eye(3)
        ])
        return float(f / max(np.linalg.norm(grad), 1e-300))
    raise ValueError(f"unknown object shape {shape!r}")


def exact_sdf(shape: str) -> bool:
    """Whether :func:`sdf` is the exact signed distance for this shape."""
    return shape != "superquadric"


def outward_normals(obj: Mapping, p_body: np.ndarray, tol: float) -> np.ndarray:
    """Outward normals (c,3) spanning the normal cone of the surface near ``p_body``.

    Boxes, rectangles and cylinders return every face within ``tol`` (edges and corners
    give several); smooth shapes return the unit gradient of :func:`sdf`.
    """
    shape = obj["shape"]
    p = np.asarray(p_body, dtype=float)
    if shape == "box" or (shape == "rectangle" and not obj.get("corner_radius")):
        h = np.asarray(obj["half_extents"], dtype=float)
        dims = 3 if shape == "box" else 2
        out = []
        for a in range(dims):
            if abs(p[a]) >= h[a] - tol:
                e = np.zeros(3)
                e[a] = 1.0 if p[a] >= 0 else -1.0
                out.append(e)
        if out:
            return np.array(out)
    if shape == "cylinder":
        r, hl = float(obj["radius"]), float(obj["half_length"])
        rho = math.hypot(p[0], p[1])
        out = []
        if rho >= r - tol and rho > 0:
            out.append(np.array([p[0] / rho, p[1] / rho, 0.0]))
        if abs(p[2]) >= hl - tol:
            out.append(np.array([0.0, 0.0, 1.0 if p[2] >= 0 else -1.0]))
        if out:
            return np.array(out)
    scale = float(bounding_radius(obj))
    h = 1e-6 * scale
    dims = 2 if shape in SHAPES_2D else 3
    grad = np.zeros(3)
    for a in range(dims):
        e = np.zeros(3)
        e[a] = h
        grad[a] = (sdf(obj, p + e) - sdf(obj, p - e)) / (2 * h)
    return (grad / max(np.linalg.norm(grad), 1e-300))[None]


def cone_angle(m: np.ndarray, normals: np.ndarray) -> float:
    """Angle (rad) between unit vector ``m`` and the convex cone spanned by ``normals``."""
    best = min(math.atan2(float(np.linalg.norm(np.cross(n, m))), float(n @ m))
               for n in normals)
    for r in range(2, len(normals) + 1):
        for sub in itertools.combinations(range(len(normals)), r):
            N = normals[list(sub)]  # (r,3)
            a, *_ = np.linalg.lstsq(N.T, m, rcond=None)
            if np.any(a < -1e-12):
                continue
            v = N.T @ a
            nv = np.linalg.norm(v)
            if nv <= 0:
                continue
            best = min(best, math.atan2(float(np.linalg.norm(np.cross(v, m))), float(v @ m)))
    return best


def bounding_radius(obj: Mapping) -> float:
    """Radius of a ball about the body origin containing the object."""
    shape = obj["shape"]
    if shape in ("sphere", "disk"):
        return float(obj["radius"])
    if shape in ("box", "rectangle"):
        return float(np.linalg.norm(obj["half_extents"]))
    if shape == "cylinder":
        return float(math.hypot(obj["radius"], obj["half_length"]))
    if shape in ("ellipsoid", "ellipse"):
        return float(np.max(obj["semi_axes"]))
    if shape == "superquadric":
        return float(np.linalg.norm(obj["semi_axes"]))
    raise ValueError(f"unknown object shape {shape!r}")


def support(obj: Mapping, d_body: np.ndarray) -> float | None:
    """max over the object of <d, x> (body frame); None where no closed form is used."""
    shape = obj["shape"]
    d = np.asarray(d_body, dtype=float)
    if shape == "sphere":
        return float(obj["radius"] * np.linalg.norm(d))
    if shape == "disk":
        return float(obj["radius"] * np.linalg.norm(d[:2]))
    if shape == "box":
        return float(np.abs(d) @ np.asarray(obj["half_extents"], dtype=float))
    if shape == "rectangle":
        h = np.asarray(obj["half_extents"], dtype=float)[:2]
        cr = float(obj.get("corner_radius", 0.0) or 0.0)
        return float(np.abs(d[:2]) @ (h - cr) + cr * np.linalg.norm(d[:2]))
    if shape == "cylinder":
        return float(obj["radius"] * math.hypot(d[0], d[1]) + obj["half_length"] * abs(d[2]))
    if shape == "ellipsoid":
        return float(np.linalg.norm(np.asarray(obj["semi_axes"], dtype=float) * d))
    if shape == "ellipse":
        return float(np.linalg.norm(np.asarray(obj["semi_axes"], dtype=float)[:2] * d[:2]))
    return None


# ----------------------------------------------------------------------------- the check


class _Check:
    def __init__(self, tol: float) -> None:
        self.tol = tol
        self.worst = 0.0
        self.at: str | None = None
        self.count = 0
        self.failures = 0

    def add(self, value: float, at: str) -> bool:
        """Record a measured violation ``value`` (compared with the tolerance)."""
        self.count += 1
        if not math.isfinite(value):
            value = math.inf
        if value >= self.worst:
            self.worst, self.at = value, at
        bad = value > self.tol
        self.failures += int(bad)
        return not bad

    def report(self) -> dict:
        return {
            "pass": self.failures == 0,
            "worst": self.worst if math.isfinite(self.worst) else None,
            "tol": self.tol,
            "at": self.at,
            "checked": self.count,
            "failed": self.failures,
        }


def _vec(x: Any, n: int = 3) -> np.ndarray | None:
    if x is None or not isinstance(x, list) or len(x) != n or any(v is None for v in x):
        return None
    return np.asarray(x, dtype=float)


def validate(
    plan: Mapping | str | Path,
    *,
    tol_surface: float = 1e-3,
    tol_normal_deg: float = 2.0,
    tol_penetration: float = 1e-3,
    tol_force_rel: float = 1e-3,
    tol_goal: float = 1e-3,
    max_failures: int = 50,
) -> dict:
    """Check the physics of a plan.json (path or parsed dict); returns the report dict.

    tol_surface (m): |signed distance| of contact points and fingertip-centre mismatch.
    tol_normal_deg: angle between a normal and the surface normal cone.
    tol_penetration (m): allowed overlap between bodies.
    tol_force_rel: force tolerances relative to the load scale ``m|g| + |w_f|``
    (torques also times the object's bounding radius).
    tol_goal (m, and rad/m): final pose versus the goal pose.
    """
    source = None
    if not isinstance(plan, Mapping):
        source = str(plan)
        with open(plan, encoding="utf-8") as fh:
            plan = json.load(fh)
    failures: list[str] = []

    def fail(msg: str) -> None:
        if len(failures) < max_failures:
            failures.append(msg)

    structural = _structure_errors(plan)
    if structural:
        for e in structural:
            fail(f"schema: {e}")
        return {"file": source, "pass": False, "checks": {"schema": {"pass": False}},
                "failures": failures, "phase_pass": [], "claimed_feasible":
                plan.get("feasible") if isinstance(plan, Mapping) else None}

    obj = plan["object"]
    shape = obj["shape"]
    is2d = int(plan.get("dim", 2 if shape in SHAPES_2D else 3)) == 2 or shape in SHAPES_2D
    mass = float(obj["mass"])
    com_body = np.asarray(obj.get("com", [0.0, 0.0, 0.0]), dtype=float)
    g = np.asarray(plan["gravity"], dtype=float)
    wext = np.asarray(plan.get("external_wrench", [0.0] * 6), dtype=float)
    L = bounding_radius(obj)
    fscale = mass * float(np.linalg.norm(g)) + float(np.linalg.norm(wext[:3]))
    fscale = max(fscale, 1e-9)
    ftol = tol_force_rel * fscale
    ttol = tol_force_rel * fscale * max(L, 1e-3)
    ntol = math.radians(tol_normal_deg)
    obstacles = {ob["name"]: ob for ob in plan.get("obstacles", []) or []}
    workspaces = {a["name"]: a["workspace"] for a in plan.get("agents", []) or []
                  if isinstance(a, Mapping) and a.get("workspace")}

    checks = {name: _Check(tol) for name, tol in [
        ("surface", tol_surface), ("normal", ntol), ("fingertip", tol_surface),
        ("plane", tol_surface), ("friction_cone", ftol), ("normal_force", ftol),
        ("released_force", ftol), ("equilibrium_force", ftol), ("equilibrium_torque", ttol),
        ("agent_agent", tol_penetration), ("agent_obstacle", tol_penetration),
        ("agent_object", tol_penetration), ("object_obstacle", tol_penetration),
        ("workspace", tol_penetration), ("quaternion", 1e-6), ("times", 0.0),
    ]}
    if not workspaces:
        del checks["workspace"]
    if not is2d:
        del checks["plane"]
    if not exact_sdf(shape):
        del checks["agent_object"]  # first-order distance is not exact far from the surface
    if support(obj, np.array([0.0, 0.0, 1.0])) is None:
        del checks["object_obstacle"]

    phase_pass = []
    t_prev = -math.inf
    for j, ph in enumerate(plan["phases"]):
        ok = True
        pj = f"phase {j}"

        def chk(name: str, value: float, at: str, what: str) -> bool:
            c = checks.get(name)
            if c is None:
                return True
            good = c.add(value, at)
            if not good:
                fail(f"{at}: {name}: {what}")
            return good

        t = float(ph["t"])
        ok &= chk("times", max(0.0, t_prev - t), pj, f"t = {t} < previous {t_prev}")
        t_prev = t
        q = np.asarray(ph["object_pose"]["quaternion"], dtype=float)
        ok &= chk("quaternion", abs(float(np.linalg.norm(q)) - 1.0), pj,
                  f"|quaternion| = {np.linalg.norm(q):.9g}")
        pos = np.asarray(ph["object_pose"]["position"], dtype=float)
        R = quat_to_matrix(q)
        com = pos + R @ com_body

        total_f = mass * g + wext[:3]
        total_t = wext[3:].copy()
        centers: list[tuple[str, np.ndarray, float]] = []

        for ag in ph["agents"]:
            at = f"{pj} agent {ag['name']}"
            r = float(ag["radius"])
            mu = float(ag["mu"])
            f_min = float(ag.get("f_min", 0.0) or 0.0)
            f = _vec(ag.get("force"))
            c = _vec(ag.get("fingertip_center"))
            if c is not None:
                centers.append((ag["name"], c, r))
            if not ag["in_contact"]:
                fm = 0.0 if f is None else float(np.linalg.norm(f))
                ok &= chk("released_force", fm, at, f"released agent carries |f| = {fm:.6g}")
                continue
            p = _vec(ag.get("contact_point"))
            n = _vec(ag.get("normal"))
            if p is None or n is None or f is None or c is None:
                fail(f"{at}: in contact but contact_point/normal/force/centre missing")
                ok = False
                continue
            pb = R.T @ (p - pos)
            d = sdf(obj, pb)
            ok &= chk("surface", abs(d), at, f"contact point {d:+.6g} m from the surface")
            nn = float(np.linalg.norm(n))
            nb = R.T @ n / max(nn, 1e-300)
            ang = cone_angle(-nb, outward_normals(obj, pb, tol_surface))
            ang = max(ang, abs(nn - 1.0))  # a non-unit normal fails too
            ok &= chk("normal", ang, at, f"normal {math.degrees(ang):.3g} deg off the "
                      "inward surface normal (or not unit)")
            expect_c = p - r * n / max(nn, 1e-300)
            dc = float(np.linalg.norm(c - expect_c))
            ok &= chk("fingertip", dc, at, f"fingertip centre {dc:.6g} m from p - r n")
            if is2d:
                dz = max(abs(p[2]), abs(n[2]), abs(c[2]), abs(f[2]) / ftol * tol_surface)
                ok &= chk("plane", dz, at, "leaves the plane z = 0")
            ok &= _cone(chk, f, n / max(nn, 1e-300), mu, f_min, at)
            total_f = total_f + f
            total_t = total_t + np.cross(p - com, f)

        for oc in ph.get("obstacle_contacts", []) or []:
            at = f"{pj} obstacle {oc['obstacle']}"
            p, n, f = _vec(oc.get("point")), _vec(oc.get("normal")), _vec(oc.get("force"))
            if p is None or n is None or f is None:
                fail(f"{at}: obstacle contact with missing point/normal/force")
                ok = False
                continue
            pb = R.T @ (p - pos)
            d = sdf(obj, pb)
            ok &= chk("surface", abs(d), at, f"contact point {d:+.6g} m from the surface")
            nn = float(np.linalg.norm(n))
            ok &= _cone(chk, f, n / max(nn, 1e-300), float(oc["mu"]), 0.0, at)
            total_f = total_f + f
            total_t = total_t + np.cross(p - com, f)

        ef = float(np.linalg.norm(total_f))
        et = float(np.linalg.norm(total_t))
        ok &= chk("equilibrium_force", ef, pj, f"net force {ef:.6g} N")
        ok &= chk("equilibrium_torque", et, pj, f"net torque {et:.6g} N m")

        for (na, ca, ra), (nb_, cb, rb) in itertools.combinations(centers, 2):
            overlap = ra + rb - float(np.linalg.norm(ca - cb))
            ok &= chk("agent_agent", max(0.0, overlap), f"{pj} agents {na}/{nb_}",
                      f"fingertips overlap by {overlap:.6g} m")
        for name, c, r in centers:
            if name in workspaces:
                out = _workspace_excess(workspaces[name], c)
                ok &= chk("workspace", max(0.0, out), f"{pj} agent {name}",
                          f"fingertip centre {out:.6g} m outside its workspace")
            cb = R.T @ (c - pos)
            if "agent_object" in checks:
                depth = r - sdf(obj, cb)
                ok &= chk("agent_object", max(0.0, depth), f"{pj} agent {name}",
                          f"fingertip penetrates the object by {depth:.6g} m")
            for ob in obstacles.values():
                depth = r - _obstacle_distance(ob, c)
                ok &= chk("agent_obstacle", max(0.0, depth), f"{pj} agent {name}",
                          f"fingertip penetrates obstacle {ob['name']} by {depth:.6g} m")
        if "object_obstacle" in checks:
            for ob in obstacles.values():
                if ob["shape"] != "plane":
                    continue
                nrm = np.asarray(ob["normal"], dtype=float)
                nrm = nrm / np.linalg.norm(nrm)
                lowest = float(nrm @ (pos - np.asarray(ob["point"], dtype=float))) - float(
                    support(obj, R.T @ -nrm))
                ok &= chk("object_obstacle", max(0.0, -lowest), f"{pj} obstacle {ob['name']}",
                          f"object sinks {-lowest:.6g} m into the plane")
        phase_pass.append(bool(ok))

    if "goal" in plan and plan["goal"]:
        checks["goal"] = _Check(tol_goal)
        last = plan["phases"][-1]["object_pose"]
        dp = float(np.linalg.norm(np.subtract(last["position"], plan["goal"]["position"])))
        qa = np.asarray(last["quaternion"], dtype=float)
        qb = np.asarray(plan["goal"]["quaternion"], dtype=float)
        dot = abs(float(qa @ qb) / (np.linalg.norm(qa) * np.linalg.norm(qb)))
        dang = 2.0 * math.acos(min(1.0, dot))
        err = max(dp, dang * max(L, 1e-3))
        if not checks["goal"].add(err, "final phase"):
            fail(f"final phase: goal: object {dp:.6g} m and {dang:.6g} rad from the goal")

    reports = {name: c.report() for name, c in checks.items()}
    passed = all(r["pass"] for r in reports.values())
    return {
        "file": source,
        "scene": plan.get("scene"),
        "pass": bool(passed),
        "claimed_feasible": plan.get("feasible"),
        "phases": len(plan["phases"]),
        "agents": len(plan["phases"][0]["agents"]),
        "checks": reports,
        "phase_pass": phase_pass,
        # phases the planner marked ok ("ok": true) that fail this check
        "ok_but_failed": [j for j, (ph, p) in enumerate(zip(plan["phases"], phase_pass,
                                                            strict=True))
                          if ph.get("ok") is True and not p],
        "failures": failures,
    }


def _cone(chk: Any, f: np.ndarray, n: np.ndarray, mu: float, f_min: float, at: str) -> bool:
    fn = float(f @ n)
    ft = float(np.linalg.norm(f - fn * n))
    ok = chk("normal_force", max(0.0, f_min - fn), at, f"normal force {fn:.6g} N < f_min "
             f"{f_min:.6g} N")
    ok &= chk("friction_cone", max(0.0, ft - mu * max(fn, 0.0)), at,
              f"tangential {ft:.6g} N > mu * normal {mu * max(fn, 0.0):.6g} N")
    return bool(ok)


def _workspace_excess(ws: Mapping, c: np.ndarray) -> float:
    """How far (m) a point lies outside a sphere, spherical shell or axis-aligned box
    workspace (negative inside a sphere or shell)."""
    d = c - np.asarray(ws["center"], dtype=float)
    if ws["shape"] == "sphere":
        return float(np.linalg.norm(d) - float(ws["radius"]))
    if ws["shape"] == "shell":
        r = float(np.linalg.norm(d))
        return max(float(ws.get("inner_radius", 0.0)) - r, r - float(ws["radius"]))
    q = np.abs(d) - np.asarray(ws["half_extents"], dtype=float)
    return float(np.linalg.norm(np.maximum(q, 0.0)))


def _obstacle_distance(ob: Mapping, c: np.ndarray) -> float:
    """Signed distance of a world point to a plane (half-space) or box obstacle."""
    if ob["shape"] == "plane":
        n = np.asarray(ob["normal"], dtype=float)
        return float((c - np.asarray(ob["point"], dtype=float)) @ n / np.linalg.norm(n))
    R = quat_to_matrix(ob["quaternion"])
    pb = R.T @ (c - np.asarray(ob["position"], dtype=float))
    return _box_sdf(np.asarray(ob["half_extents"], dtype=float), pb)


def _structure_errors(d: Any) -> list[str]:
    """Minimal structural check (what the physics check needs)."""
    if not isinstance(d, Mapping):
        return ["top level is not an object"]
    errs = [f"missing key {k!r}" for k in ("object", "gravity", "phases") if k not in d]
    if errs:
        return errs
    if not isinstance(d["phases"], list) or not d["phases"]:
        return ["phases: expected a non-empty list"]
    for j, ph in enumerate(d["phases"]):
        for key in ("t", "object_pose", "agents"):
            if not isinstance(ph, Mapping) or key not in ph:
                errs.append(f"phases[{j}]: missing {key!r}")
                break
        else:
            for i, ag in enumerate(ph["agents"]):
                for key in ("name", "in_contact", "radius", "mu"):
                    if key not in ag:
                        errs.append(f"phases[{j}].agents[{i}]: missing {key!r}")
    try:
        bounding_radius(d["object"])
    except (KeyError, TypeError, ValueError) as exc:
        errs.append(f"object: {exc}")
    return errs


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m jaxdex.validate PLAN.json``: print the report; 0 if it passes, 1 if not."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        sys.stderr.write("usage: python -m jaxdex.validate PLAN.json\n")
        return 2
    try:
        report = validate(args[0])
    except (OSError, json.JSONDecodeError) as exc:
        sys.stderr.write(f"validate: error: {exc}\n")
        return 2
    sys.stdout.write(json.dumps(report, indent=1, allow_nan=False) + "\n")
    return 0 if report["pass"] else 1


if __name__ == "__main__":
    raise SystemExit(main())

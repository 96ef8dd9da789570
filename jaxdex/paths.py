"""Geometric joint-space paths for MSRS: polylines (optionally blended) and cubic splines.

A path is stored as a piecewise polynomial ``PPath`` in the common path parameter
lambda: ``q(lambda) = sum_m coefs[i, m] * (lambda - breaks[i])**m`` on piece ``i``
(degree <= 5). Each piece is one MSRS *cell* (the planner puts one speed level on it).

- ``polyline(points, blend=0.0)``: lambda is the arc length in joint space (Euclidean
  norm of the joint vector). Without blending, the path stops at every corner. With
  ``blend = b > 0`` every interior corner is replaced by a quintic Hermite curve from the
  point ``b`` before the corner to the point ``b`` after it, with matching tangents and
  zero second derivative at both ends (so q, q', q'' are continuous and the jerk stays
  bounded); it spans ``2 b`` of lambda and is split into ``sub`` cells.
- ``cubic_spline(points, knots)``: cubic not-a-knot spline through the points at the
  knots, as ``scipy.interpolate.CubicSpline(knots, points)``; lambda is the knot
  parameter (default knots: cumulative chord length). Each knot interval is split into
  ``sub`` cells. Two points give a line, three a parabola (as scipy).

Path TOML (``jaxdex msrs``)::

    kind = "polyline"            # or "spline"
    points = [[0, 0], [1, 0.5], [2, 0]]   # one row per point, one column per joint
    blend = 0.1                  # polyline only (optional, default 0 = stop at corners)
    knots = [0, 1, 2]            # spline only (optional)
    vmax = [1, 1]                # one per joint, > 0
    amax = [2, 2]
    jmax = [10, 10]
    mode = "improved"            # optional default for the CLI

User mistakes raise ``jaxdex.errors.UserError``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jaxdex.errors import UserError, user_error

DEG = 6  # coefficients per piece (quintic)
KINDS = ("polyline", "spline")
KEYS = {"kind", "points", "knots", "blend", "vmax", "amax", "jmax", "mode", "name", "sub"}
MODES = ("original", "improved")
_BINOM = np.array([[math.comb(k, m) for k in range(DEG)] for m in range(DEG)], dtype=float)


@dataclass(frozen=True)
class PPath:
    """Piecewise polynomial path (numpy, float64).

    breaks (P+1,) nondecreasing lambda; coefs (P, 6, d) local coefficients;
    stops (P+1,) bool, True where the path must be at rest (ends, unblended corners);
    kind "polyline" | "spline"; points (n, d) the input points; point_lambda (n,) their
    lambda where the path passes through them (NaN for blended corners).
    """

    breaks: np.ndarray
    coefs: np.ndarray
    stops: np.ndarray
    kind: str
    points: np.ndarray
    point_lambda: np.ndarray
    blend: float = 0.0
    sub: int = 1

    @property
    def length(self) -> float:
        return float(self.breaks[-1])

    @property
    def dof(self) -> int:
        return int(self.coefs.shape[2])

    @property
    def pieces(self) -> int:
        return int(self.coefs.shape[0])

    def _piece_eval(self, i: int, lam: float, der: int = 0) -> np.ndarray:
        """q^(der) at lambda from the polynomial of piece i (also outside it), (d,)."""
        x = lam - self.breaks[i]
        return sum(math.perm(m, der) * self.coefs[i, m] * x ** (m - der)
                   for m in range(der, DEG))

    def __call__(self, lam: Any, der: int = 0) -> np.ndarray:
        """q^(der)(lambda) for lambda (...,) -> (..., d)."""
        return evaluate(self, lam, der)


@dataclass(frozen=True)
class PathSpec:
    """A validated path TOML: kind, points (n, d), knots (n,) | None, blend, limits (d,)."""

    kind: str
    points: np.ndarray
    knots: np.ndarray | None
    blend: float
    vmax: np.ndarray
    amax: np.ndarray
    jmax: np.ndarray
    mode: str | None = None
    sub: int | None = None
    where: str = ""

    def build(self, sub: int | None = None) -> PPath:
        """The geometric path of this spec."""
        s = sub or self.sub or 4
        if self.kind == "polyline":
            return polyline(self.points, self.blend, sub=s)
        return cubic_spline(self.points, self.knots, sub=s)


def _subdivided(c: np.ndarray, lam0: np.ndarray, h: np.ndarray, sub: int):
    """Pieces c (n, 6, d) on [lam0, lam0 + h) (n,) each cut into ``sub`` cells: breaks
    (n * sub,) and local coefficients (n * sub, 6, d), re-expanded about each cell start."""
    delta = h[:, None] * np.arange(sub) / sub  # (n, sub)
    coefs = _shift_matrix(delta) @ c[:, None]  # (n, sub, 6, d)
    return (lam0[:, None] + delta).reshape(-1), coefs.reshape((-1,) + c.shape[1:])


_E = np.arange(DEG)[None, :] - np.arange(DEG)[:, None]  # k - m


def _shift_matrix(delta: np.ndarray) -> np.ndarray:
    """T (..., 6, 6) with T @ c the coefficients of a polynomial c re-expanded about
    delta (...,): c'_m = sum_k C(k, m) delta^(k - m) c_k."""
    return np.where(_E >= 0, _BINOM * delta[..., None, None] ** np.maximum(_E, 0), 0.0)


def polyline(points: np.ndarray, blend: float = 0.0, *, sub: int = 4) -> PPath:
    """Polyline through points (n, d) parameterised by arc length; see module docstring.
    (Few numpy calls: a re-plan rebuilds the path, and each call costs microseconds.)"""
    p = np.asarray(points, dtype=np.float64)
    n, d = p.shape
    seg = p[1:] - p[:-1]
    seglen = np.sqrt(np.add.reduce(seg * seg, axis=1))  # as np.linalg.norm(seg, axis=1)
    u = seg / seglen[:, None]
    if not (blend > 0 and n > 2):  # a stop at every corner: one straight piece a segment
        straight = seglen > 0
        lam = np.concatenate([[0.0], np.cumsum(np.where(straight, seglen, 0.0))])
        cs = np.zeros((n - 1, DEG, d))
        cs[:, 0], cs[:, 1] = p[:-1], u
        breaks = np.append(lam[:-1][straight], lam[-1])
        st = np.ones(breaks.shape[0], bool)
        return PPath(breaks, cs[straight], st, "polyline", p, lam, float(blend), sub)
    # per segment i: a straight piece from the end of the blend before corner i (if any)
    # to the start of the blend after it (if any), then that blend: a quintic Hermite
    # curve around corner i+1 over lambda length h = 2 b, cut into ``sub`` cells
    b_in = np.full(n - 1, blend)
    b_in[0] = 0.0
    b_out = np.full(n - 1, blend)
    b_out[-1] = 0.0
    length = seglen - b_in - b_out
    start = p[:-1] + b_in[:, None] * u
    straight = length > 0
    h = 2.0 * blend
    # lambda at each piece start: running sum of the straight lengths and blend spans
    steps = np.empty((n - 1, 2))
    steps[:, 0] = np.where(straight, length, 0.0)
    steps[:, 1] = h
    steps[-1, 1] = 0.0
    lam = np.concatenate([[0.0], np.cumsum(steps.reshape(-1))])
    # rows (n - 1, 1 + sub): the straight piece, then the blend cells after it
    cf = np.zeros((n - 1, 1 + sub, DEG, d))
    cf[:, 0, 0], cf[:, 0, 1] = start, u
    p0 = start[:-1] + length[:-1, None] * u[:-1]
    p1 = p[1:-1] + blend * u[1:]
    m0, m1 = h * u[:-1], h * u[1:]
    cb = np.zeros((n - 2, DEG, d))
    cb[:, 0] = p0
    cb[:, 1] = m0
    cb[:, 3] = -10 * p0 - 6 * m0 - 4 * m1 + 10 * p1
    cb[:, 4] = 15 * p0 + 8 * m0 + 7 * m1 - 15 * p1
    cb[:, 5] = -6 * p0 - 3 * m0 - 3 * m1 + 6 * p1
    cb = cb / h ** np.arange(DEG)[:, None]
    delta = h * np.arange(sub) / sub  # (sub,) the same for every blend
    cf[:-1, 1:] = _shift_matrix(delta) @ cb[:, None]
    bf = np.zeros((n - 1, 1 + sub))
    bf[:, 0] = lam[0:-1:2]
    bf[:-1, 1:] = lam[1:-2:2, None] + delta
    keep = np.ones((n - 1, 1 + sub), bool)
    keep[:, 0] = straight
    keep[-1, 1:] = False
    breaks = np.append(bf[keep], lam[-1])
    st = np.zeros(breaks.shape[0], bool)
    st[0] = straight[0]  # the first piece: at rest unless it is a blend cell
    st[-1] = True
    plam = np.full(n, np.nan)
    plam[0], plam[-1] = 0.0, lam[-2]
    return PPath(breaks, cf[keep], st, "polyline", p, plam, float(blend), sub)


def spline_coefficients(knots: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Not-a-knot cubic spline: local coefficients (n-1, 4, d) as scipy's CubicSpline."""
    x = np.asarray(knots, dtype=np.float64)
    y = np.asarray(points, dtype=np.float64)
    n, d = y.shape
    h = np.diff(x)
    dy = np.diff(y, axis=0) / h[:, None]
    if n == 2:
        m = np.zeros((2, d))
    else:
        # unknowns: second derivatives m_0..m_{n-1}
        A = np.zeros((n, n))
        r = np.zeros((n, d))
        for i in range(1, n - 1):
            A[i, i - 1] = h[i - 1]
            A[i, i] = 2 * (h[i - 1] + h[i])
            A[i, i + 1] = h[i]
            r[i] = 6 * (dy[i] - dy[i - 1])
        if n == 3:  # parabola: constant second derivative
            A[0, 0], A[0, 1] = 1.0, -1.0
            A[2, 1], A[2, 2] = 1.0, -1.0
        else:  # third derivative continuous at x_1 and x_{n-2}
            A[0, 0], A[0, 1], A[0, 2] = h[1], -(h[0] + h[1]), h[0]
            A[-1, -3], A[-1, -2], A[-1, -1] = h[-1], -(h[-2] + h[-1]), h[-2]
        m = np.linalg.solve(A, r)
    c = np.zeros((n - 1, 4, d))
    c[:, 0] = y[:-1]
    c[:, 1] = dy - h[:, None] * (2 * m[:-1] + m[1:]) / 6
    c[:, 2] = m[:-1] / 2
    c[:, 3] = (m[1:] - m[:-1]) / (6 * h[:, None])
    return c


def chord_knots(points: np.ndarray) -> np.ndarray:
    """Cumulative chord length (n,) of points (n, d)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def cubic_spline(points: np.ndarray, knots: np.ndarray | None = None, *, sub: int = 4) -> PPath:
    """Not-a-knot cubic spline through points (n, d) at knots (n,), ``sub`` cells per interval."""
    p = np.asarray(points, dtype=np.float64)
    x = chord_knots(p) if knots is None else np.asarray(knots, dtype=np.float64)
    x = x - x[0]
    c4 = spline_coefficients(x, p)
    c = np.zeros((len(x) - 1, DEG, p.shape[1]))
    c[:, :4] = c4
    breaks, coefs = _subdivided(c, x[:-1], np.diff(x), sub)
    breaks = np.concatenate([breaks, x[-1:]])
    stops = np.zeros(len(breaks), dtype=bool)
    stops[0] = stops[-1] = True
    return PPath(breaks, coefs, stops, "spline", p, x.copy(), 0.0, sub)


def evaluate(path: PPath, lam: Any, der: int = 0, cell: Any = None) -> np.ndarray:
    """Derivative ``der`` (0..3) of q at lambda (...,) -> (..., d), numpy; cell (...,)
    int: the pieces to evaluate (their polynomials extended beyond them), default the
    piece that holds each lambda."""
    lam = np.asarray(lam, dtype=np.float64)
    i = (np.clip(np.searchsorted(path.breaks, lam, side="right") - 1, 0, path.pieces - 1)
         if cell is None else np.asarray(cell))
    x = lam - path.breaks[i]
    c = path.coefs[i]  # (..., 6, d)
    out = np.zeros(lam.shape + (path.dof,))
    for m in range(der, DEG):
        f = math.perm(m, der)
        out = out + f * c[..., m, :] * (x ** (m - der))[..., None]
    return out


# ---------------------------------------------------------------- parsing


def _array(where: str, key: str, value: Any, ndim: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise user_error(where, key, value, f"a {ndim}-D array of numbers") from None
    if a.ndim != ndim:
        raise user_error(where, key, value, f"a {ndim}-D array of numbers")
    if not np.all(np.isfinite(a)):
        i = np.argwhere(~np.isfinite(a))[0]
        raise user_error(where, key + "".join(f"[{int(j)}]" for j in i), float(a[tuple(i)]),
                         "finite numbers")
    return a


def validate_limits(where: str, d: int, **limits: Any) -> dict[str, np.ndarray]:
    """Check vmax/amax/jmax: one positive finite number per joint (a scalar is broadcast)."""
    out = {}
    for key, value in limits.items():
        a = np.asarray(value, dtype=np.float64) if _is_number_array(value) else None
        if a is None:
            raise user_error(where, key, value, f"{d} positive numbers (one per joint)")
        if a.ndim == 0:
            a = np.full(d, float(a))
        if a.shape != (d,):
            raise user_error(where, key, value, f"{d} positive numbers (one per joint)")
        if not np.all(np.isfinite(a)) or np.any(a <= 0):
            raise user_error(where, key, value, "positive finite numbers")
        out[key] = a
    return out


def _is_number_array(value: Any) -> bool:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return a.ndim <= 1


def validate_points(where: str, points: Any, kind: str = "polyline") -> np.ndarray:
    """points: (n >= 2, d >= 1) finite, no repeated consecutive points."""
    p = _array(where, "points", points, 2)
    if p.shape[0] < 2 or p.shape[1] < 1:
        raise user_error(where, "points", points, "at least 2 points with at least 1 joint")
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    scale = max(1.0, float(np.max(np.abs(p))))
    bad = np.nonzero(step <= 1e-12 * scale)[0]
    if bad.size:
        i = int(bad[0])
        raise user_error(where, f"points[{i + 1}]", p[i + 1].tolist(),
                         f"a point different from points[{i}] (repeated consecutive point)")
    return p


def parse_path(data: dict, where: str = "") -> PathSpec:
    """Validate a path mapping (the keys of the path TOML) -> PathSpec."""
    if not isinstance(data, dict):
        raise user_error(where, "path", data, "a table")
    unknown = sorted(set(data) - KEYS)
    if unknown:
        raise user_error(where, unknown[0], data[unknown[0]], f"one of the keys {sorted(KEYS)}")
    kind = data.get("kind", "polyline")
    if kind not in KINDS:
        raise user_error(where, "kind", kind, f"one of {list(KINDS)}")
    if "points" not in data:
        raise user_error(where, "points", None, "a list of points (one row per point)")
    p = validate_points(where, data["points"], kind)
    n, d = p.shape
    knots = None
    blend = 0.0
    if "knots" in data:
        if kind != "spline":
            raise user_error(where, "knots", data["knots"], "no knots for kind = 'polyline'")
        knots = _array(where, "knots", data["knots"], 1)
        if knots.shape != (n,):
            raise user_error(where, "knots", data["knots"], f"{n} knots (one per point)")
        if np.any(np.diff(knots) <= 0):
            raise user_error(where, "knots", data["knots"], "strictly increasing knots")
    if "blend" in data:
        if kind != "polyline":
            raise user_error(where, "blend", data["blend"], "no blend for kind = 'spline'")
        b = data["blend"]
        if isinstance(b, bool) or not isinstance(b, int | float) or not math.isfinite(b) or b < 0:
            raise user_error(where, "blend", b, "a finite number >= 0")
        seglen = np.linalg.norm(np.diff(p, axis=0), axis=1)
        need = seglen.copy()
        if n > 2:
            need[1:-1] = seglen[1:-1] / 2  # blended at both ends
        if n > 2 and b > 0 and np.any(b > need + 1e-12):
            raise user_error(where, "blend", b,
                             f"at most {float(np.min(need)):.6g} (half the shortest inner "
                             "segment, the whole first/last segment)")
        blend = float(b)
    for key in ("vmax", "amax", "jmax"):
        if key not in data:
            raise user_error(where, key, None, f"{d} positive numbers (one per joint)")
    lim = validate_limits(where, d, vmax=data["vmax"], amax=data["amax"], jmax=data["jmax"])
    mode = data.get("mode")
    if mode is not None and mode not in MODES:
        raise user_error(where, "mode", mode, f"one of {list(MODES)}")
    sub = data.get("sub")
    if sub is not None and (isinstance(sub, bool) or not isinstance(sub, int) or not
                            1 <= sub <= 64):
        raise user_error(where, "sub", sub, "an integer in [1, 64]")
    return PathSpec(kind, p, knots, blend, lim["vmax"], lim["amax"], lim["jmax"], mode, sub,
                    where)


def load_path(path: str | Path) -> PathSpec:
    """Read and validate a path TOML file."""
    where = str(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise UserError(f"{where}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{where}: invalid TOML: {exc}") from None
    return parse_path(data, where)

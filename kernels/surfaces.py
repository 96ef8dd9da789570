"""Surfaces as differentiable charts, with their metric, curvature and torsion forms.

A :class:`Surface` is a pytree: ``kind`` (a str, static metadata, part of the treedef)
and ``params`` (a 1-D array of sizes; its dtype sets the dtype of every result). Build
one with :func:`make_surface`; ``jax.vmap`` over a Surface batches its ``params``.

Each kind has one or more *faces*; a face is a chart ``c(face, uv) -> (3,)`` point in the
body frame (3D: ``uv`` (2,); 2D curves in the plane z = 0: ``uv`` (1,)). Every chart is
right-handed with respect to the OUTWARD normal: ``c_u x c_v`` points out of the body
(2D: curves run counter-clockwise, outward normal = tangent x e_z).

Kinds, size keys (as DESIGN.md section 5), params, faces:

======================  ==============================  ===========================================
kind                    size keys -> params             faces (charts)
======================  ==============================  ===========================================
``sphere``              radius -> [r]                   0, 1, 2: longitude/latitude chart whose pole
                                                        axis is body x, y, z (see below)
``ellipsoid``           semi_axes -> [a, b, c]          0, 1, 2: as sphere, (a cos v cos u, ...)
``superquadric``        semi_axes, exponents            0, 1, 2: radial chart rho(d) d over the
                        -> [a, b, c, e1, e2]            unit directions d of faces 0-2
``cylinder``            radius, half_length -> [r, h]   0 side (r cos u, r sin u, v); 1 cap z = +h
                                                        (u, v, h); 2 cap z = -h (v, u, -h)
``box``                 half_extents -> [hx, hy, hz]    0..5 = +x, -x, +y, -y, +z, -z flat faces
``plane``               (none) -> []                    0: (u, v, 0), outward normal +z
``disk`` (2D)           radius -> [r]                   0: r (cos s, sin s)
``ellipse`` (2D)        semi_axes -> [a, b]             0: (a cos s, b sin s)
``rectangle`` (2D)      half_extents -> [hx, hy]        0..3 = +x, -x, +y, -y flat sides
``rounded_rectangle``   half_extents, corner_radius     0: arc-length chart of the whole rounded
(2D)                    -> [hx, hy, rc]                 boundary, s = 0 at (hx, 0)
``line`` (2D)           (none) -> []                    0: (-s, 0), outward normal +y
======================  ==============================  ===========================================

``make_surface("rectangle", half_extents=..., corner_radius=rc)`` gives kind
``rounded_rectangle`` when rc > 0. Fingertips are ``sphere`` (3D) or ``disk`` (2D); a
fingertip always uses face :data:`TIP_FACE` (= 0).

Pole choice (singularities). The sphere/ellipsoid/superquadric chart of face ``a`` has
its poles (v = +-pi/2, where the chart is singular) on body axis ``a``; its equator
v = 0 is the great circle perpendicular to that axis. :func:`project` picks, for a given
point, the face whose pole axis is most nearly perpendicular to the point (so the start
contact is at latitude <= 35.3 deg), and :func:`in_chart` returns False once
``|v| > pi/2 - POLE_MARGIN``.

Forms (general definitions via the Gauss frame, valid for non-orthogonal charts such as
the ellipsoid and superquadric). With J = dc/duv (3x2), x = c_u/|c_u|, n = outward unit
normal, y = n x x, E = [x y] (3x2):

    M = E^T J           (2x2, upper triangular; diag(|c_u|, |c_v|) for orthogonal charts)
    K = E^T (dn/duv) M^-1   (2x2 symmetric shape operator in the (x, y) frame; I/r for a
                             sphere, positive for convex bodies)
    T = y^T (dx/duv) M^-1   (2,) torsion form: rotation rate of x about n per unit length

For orthogonal charts these are exactly Montana's (1988) metric, curvature and torsion
forms.

Superquadric: Barr's surface ((|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1)) = 1
(as kernels/shapes.py), charted radially: c = F(d)^(-e1/2) d, d = unit direction of the
pole chart. Curvatures are finite for exponents <= 1 (rounded boxes); for 1 < e <= 2 the
true curvature is unbounded on the coordinate planes, so K there is inf/NaN (the planner
then sees a non-finite state, i.e. an invalid contact). When e2 < e1 the chart is not
differentiable exactly on the body z axis.

2D curves: frame columns (tangent x, e_z, outward normal n), M = [[|c'|]],
K = [[kappa]] (signed curvature, 1/r for a disk), T = [0]. All derivatives come from
``jax.jacfwd`` of the chart, so a new shape needs only its chart.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Surface",
    "Geometry",
    "make_surface",
    "chart",
    "geometry",
    "forms",
    "project",
    "in_chart",
    "num_faces",
    "surface_dim",
    "TIP_FACE",
    "POLE_MARGIN",
    "KINDS_3D",
    "KINDS_2D",
]

TIP_FACE = 0
"""Face index used for every fingertip chart."""

POLE_MARGIN = 0.3
"""in_chart is False when the latitude |v| of a pole chart exceeds pi/2 - POLE_MARGIN (rad)."""

KINDS_3D = ("sphere", "ellipsoid", "superquadric", "cylinder", "box", "plane")
KINDS_2D = ("disk", "ellipse", "rectangle", "rounded_rectangle", "line")

_FACES = {
    "sphere": 3,
    "ellipsoid": 3,
    "superquadric": 3,
    "cylinder": 3,
    "box": 6,
    "plane": 1,
    "disk": 1,
    "ellipse": 1,
    "rectangle": 4,
    "rounded_rectangle": 1,
    "line": 1,
}


@jax.tree_util.register_pytree_node_class
class Surface:
    """A surface: ``kind`` (static str) and ``params`` (P,) array (see module docstring)."""

    __slots__ = ("kind", "params")

    def __init__(self, kind: str, params: jax.Array):
        self.kind = kind
        self.params = params

    def tree_flatten(self):
        return (self.params,), self.kind

    @classmethod
    def tree_unflatten(cls, kind, children):
        return cls(kind, children[0])

    @property
    def dim(self) -> int:
        """2 for planar curves, 3 for surfaces."""
        return surface_dim(self.kind)

    def astype(self, dtype) -> Surface:
        """Same surface with params cast to ``dtype``."""
        return Surface(self.kind, jnp.asarray(self.params, dtype))

    def __repr__(self) -> str:
        return f"Surface({self.kind!r}, {self.params!r})"


class Geometry(NamedTuple):
    """Local geometry at a chart point (body frame).

    3D: p (3,), frame (3,3) columns (x, y, n), M (2,2), K (2,2), T (2,).
    2D: p (3,), frame (3,3) columns (tangent, e_z, n), M (1,1), K (1,1), T (1,) = 0.
    """

    p: jax.Array
    frame: jax.Array
    M: jax.Array
    K: jax.Array
    T: jax.Array


def surface_dim(kind: str) -> int:
    """Dimension (2 or 3) of a surface kind."""
    if kind in KINDS_3D:
        return 3
    if kind in KINDS_2D:
        return 2
    raise ValueError(f"unknown surface kind {kind!r}")


def num_faces(kind: str) -> int:
    """Number of charts (faces) of a surface kind."""
    surface_dim(kind)
    return _FACES[kind]


def _vec(value, n: int, name: str) -> list[float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size < n:
        raise ValueError(f"{name} needs {n} entries, got {arr.tolist()}")
    return arr[:n].tolist()


def make_surface(shape: str, *, dtype=None, **size) -> Surface:
    """Build a Surface from a shape name and its size keys (DESIGN.md section 5).

    ``dtype`` defaults to JAX's default float dtype. Unknown shapes or keys raise
    ValueError. 2D sizes may be given with a third (ignored) entry.
    """
    keys = {
        "sphere": ("radius",),
        "disk": ("radius",),
        "ellipsoid": ("semi_axes",),
        "ellipse": ("semi_axes",),
        "superquadric": ("semi_axes", "exponents"),
        "cylinder": ("radius", "half_length"),
        "box": ("half_extents",),
        "rectangle": ("half_extents", "corner_radius"),
        "rounded_rectangle": ("half_extents", "corner_radius"),
        "plane": (),
        "line": (),
    }
    if shape not in keys:
        raise ValueError(f"unknown surface shape {shape!r}")
    unknown = set(size) - set(keys[shape])
    if unknown:
        raise ValueError(f"shape {shape!r}: unknown size keys {sorted(unknown)}")
    required = [k for k in keys[shape] if k != "corner_radius"]
    missing = [k for k in required if k not in size]
    if missing:
        raise ValueError(f"shape {shape!r}: missing size keys {missing}")
    kind = shape
    if shape in ("sphere", "disk"):
        params = [float(size["radius"])]
    elif shape == "ellipsoid":
        params = _vec(size["semi_axes"], 3, "semi_axes")
    elif shape == "ellipse":
        params = _vec(size["semi_axes"], 2, "semi_axes")
    elif shape == "superquadric":
        params = _vec(size["semi_axes"], 3, "semi_axes") + _vec(size["exponents"], 2, "exponents")
    elif shape == "cylinder":
        params = [float(size["radius"]), float(size["half_length"])]
    elif shape == "box":
        params = _vec(size["half_extents"], 3, "half_extents")
    elif shape in ("rectangle", "rounded_rectangle"):
        rc = float(size.get("corner_radius", 0.0))
        params = _vec(size["half_extents"], 2, "half_extents")
        if rc > 0.0:
            kind = "rounded_rectangle"
            if rc > min(params) + 1e-12:
                raise ValueError(f"corner_radius {rc} exceeds a half extent {params}")
            params = params + [min(rc, min(params))]
        else:
            kind = "rectangle"
    else:
        params = []
    if any(not np.isfinite(x) or x <= 0.0 for x in params):
        raise ValueError(f"shape {shape!r}: sizes must be positive and finite, got {params}")
    if dtype is None:
        dtype = jnp.zeros(()).dtype  # default float dtype (float64 under x64)
    return Surface(kind, jnp.asarray(np.asarray(params, dtype=float), dtype=dtype))


# ---------------------------------------------------------------------------------------
# charts

# body = _PERM[face] @ canonical; canonical pole axis is z. Cyclic (det +1).
_PERM = np.array(
    [
        [[0, 0, 1], [1, 0, 0], [0, 1, 0]],  # pole axis body x: body = (Z, X, Y)
        [[0, 1, 0], [0, 0, 1], [1, 0, 0]],  # pole axis body y: body = (Y, Z, X)
        [[1, 0, 0], [0, 1, 0], [0, 0, 1]],  # pole axis body z
    ],
    dtype=float,
)

# box faces: outward normal, first and second tangent (t1 x t2 = n)
_BOX_N = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
_BOX_T1 = np.array([[0, 1, 0], [0, 0, 1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [0, 1, 0]], float)
_BOX_T2 = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 1, 0], [1, 0, 0]], float)

# 2D rectangle sides: outward normal, counter-clockwise tangent
_RECT_N = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)
_RECT_T = np.array([[0, 1, 0], [0, -1, 0], [-1, 0, 0], [1, 0, 0]], float)


@jax.custom_jvp
def _apow(x, p):
    """|x|**p with derivatives that are exact at x = 0 for p >= 2 (p - k >= 0)."""
    return jnp.abs(x) ** p


@jax.custom_jvp
def _spow(x, p):
    """sign(x) |x|**p (odd extension), derivative p |x|**(p-1)."""
    return jnp.sign(x) * jnp.abs(x) ** p


def _safe_log_abs(x):
    ax = jnp.abs(x)
    return jnp.where(ax > 0, jnp.log(jnp.where(ax > 0, ax, 1.0)), 0.0)


@_apow.defjvp
def _apow_jvp(primals, tangents):
    x, p = primals
    dx, dp = tangents
    y = _apow(x, p)
    return y, p * _spow(x, p - 1.0) * dx + y * _safe_log_abs(x) * dp


@_spow.defjvp
def _spow_jvp(primals, tangents):
    x, p = primals
    dx, dp = tangents
    y = _spow(x, p)
    return y, p * _apow(x, p - 1.0) * dx + y * _safe_log_abs(x) * dp


def _unit_dir(uv):
    u, v = uv[0], uv[1]
    return jnp.stack([jnp.cos(v) * jnp.cos(u), jnp.cos(v) * jnp.sin(u), jnp.sin(v)])


def _perm(face, dtype):
    return jnp.asarray(_PERM, dtype)[face]


def _chart_sphere(params, face, uv):
    return params[0] * (_perm(face, uv.dtype) @ _unit_dir(uv))


def _chart_ellipsoid(params, face, uv):
    P = _perm(face, uv.dtype)
    semi = P.T @ params[:3]
    return P @ (semi * _unit_dir(uv))


def _superquadric_F(params, x):
    a, b, c, e1, e2 = params[0], params[1], params[2], params[3], params[4]
    inner = _apow(x[0] / a, 2.0 / e2) + _apow(x[1] / b, 2.0 / e2)
    return _apow(inner, e2 / e1) + _apow(x[2] / c, 2.0 / e1)


def _chart_superquadric(params, face, uv):
    d = _perm(face, uv.dtype) @ _unit_dir(uv)
    rho = _superquadric_F(params, d) ** (-0.5 * params[3])
    return rho * d


def _chart_cylinder(params, face, uv):
    r, h = params[0], params[1]
    u, v = uv[0], uv[1]
    side = jnp.stack([r * jnp.cos(u), r * jnp.sin(u), v])
    top = jnp.stack([u, v, h + 0.0 * u])
    bottom = jnp.stack([v, u, -h + 0.0 * u])
    return jnp.where(face == 0, side, jnp.where(face == 1, top, bottom))


def _chart_box(params, face, uv):
    n = jnp.asarray(_BOX_N, uv.dtype)[face]
    t1 = jnp.asarray(_BOX_T1, uv.dtype)[face]
    t2 = jnp.asarray(_BOX_T2, uv.dtype)[face]
    return jnp.dot(jnp.abs(n), params[:3]) * n + uv[0] * t1 + uv[1] * t2


def _chart_plane(params, face, uv):
    return jnp.stack([uv[0], uv[1], 0.0 * uv[0]])


def _chart_disk(params, face, s):
    return params[0] * jnp.stack([jnp.cos(s[0]), jnp.sin(s[0]), 0.0 * s[0]])


def _chart_ellipse(params, face, s):
    return jnp.stack([params[0] * jnp.cos(s[0]), params[1] * jnp.sin(s[0]), 0.0 * s[0]])


def _chart_rectangle(params, face, s):
    n = jnp.asarray(_RECT_N, s.dtype)[face]
    t = jnp.asarray(_RECT_T, s.dtype)[face]
    h = jnp.concatenate([params[:2], jnp.zeros((1,), s.dtype)])
    return jnp.dot(jnp.abs(n), h) * n + s[0] * t


def _rounded_rectangle_segment(params, s):
    """Segment index (0..8, counter-clockwise from (hx, 0); odd = corner arc) and the
    arc length into it of the rounded rectangle's chart point s (1,)."""
    hx, hy, rc = params[0], params[1], params[2]
    ex, ey = hx - rc, hy - rc  # half lengths of the straight parts
    q = 0.5 * jnp.pi * rc  # quarter-arc length
    length = 4.0 * ex + 4.0 * ey + 4.0 * q
    t = jnp.mod(s[0], length)
    # segment starts (counter-clockwise from (hx, 0))
    b = jnp.stack(
        [
            0.0 * t,
            ey,
            ey + q,
            ey + q + 2 * ex,
            ey + 2 * q + 2 * ex,
            3 * ey + 2 * q + 2 * ex,
            3 * ey + 3 * q + 2 * ex,
            3 * ey + 3 * q + 4 * ex,
            3 * ey + 4 * q + 4 * ex,
        ]
    )
    seg = jnp.sum(t >= b[1:]).astype(jnp.int32)
    return seg, t - b[seg]


def _chart_rounded_rectangle(params, face, s):
    hx, hy, rc = params[0], params[1], params[2]
    ex, ey = hx - rc, hy - rc
    seg, lt = _rounded_rectangle_segment(params, s)
    safe_rc = jnp.where(rc > 0, rc, 1.0)

    def arc(cx, cy, a0):
        ang = a0 + lt / safe_rc
        return jnp.stack([cx + rc * jnp.cos(ang), cy + rc * jnp.sin(ang)])

    pts = [
        jnp.stack([hx + 0.0 * lt, lt]),
        arc(ex, ey, 0.0),
        jnp.stack([ex - lt, hy + 0.0 * lt]),
        arc(-ex, ey, 0.5 * jnp.pi),
        jnp.stack([-hx + 0.0 * lt, ey - lt]),
        arc(-ex, -ey, jnp.pi),
        jnp.stack([-ex + lt, -hy + 0.0 * lt]),
        arc(ex, -ey, 1.5 * jnp.pi),
        jnp.stack([hx + 0.0 * lt, -ey + lt]),
    ]
    xy = jnp.select([seg == i for i in range(9)], pts)
    return jnp.stack([xy[0], xy[1], 0.0 * lt])


def _chart_line(params, face, s):
    return jnp.stack([-s[0], 0.0 * s[0], 0.0 * s[0]])


_CHARTS = {
    "sphere": _chart_sphere,
    "ellipsoid": _chart_ellipsoid,
    "superquadric": _chart_superquadric,
    "cylinder": _chart_cylinder,
    "box": _chart_box,
    "plane": _chart_plane,
    "disk": _chart_disk,
    "ellipse": _chart_ellipse,
    "rectangle": _chart_rectangle,
    "rounded_rectangle": _chart_rounded_rectangle,
    "line": _chart_line,
}


def _dtype_of(surf: Surface, uv) -> jnp.dtype:
    return jnp.result_type(surf.params, uv)


def chart(surf: Surface, face, uv: jax.Array) -> jax.Array:
    """Chart point c(face, uv) in the body frame: uv (2,) [2D: (1,)] -> (3,)."""
    dt = _dtype_of(surf, uv)
    return _CHARTS[surf.kind](jnp.asarray(surf.params, dt), jnp.asarray(face), jnp.asarray(uv, dt))


def _cross(a, b):
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _inv2(A):
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return jnp.stack([jnp.stack([A[1, 1], -A[0, 1]]), jnp.stack([-A[1, 0], A[0, 0]])]) / det


def geometry(surf: Surface, face, uv: jax.Array) -> Geometry:
    """Point, frame and forms (M, K, T) at chart point ``uv`` of ``face`` (see module doc).

    uv: (2,) in 3D, (1,) in 2D. Results follow the dtype of params/uv.
    """
    dt = _dtype_of(surf, uv)
    params = jnp.asarray(surf.params, dt)
    uv = jnp.asarray(uv, dt)
    face = jnp.asarray(face)
    fn = _CHARTS[surf.kind]

    def c(w):
        return fn(params, face, w)

    if surf.dim == 3:

        def frame_and_j(w):
            J = jax.jacfwd(c)(w)  # (3, 2)
            x = J[:, 0] / jnp.linalg.norm(J[:, 0])
            nn = _cross(J[:, 0], J[:, 1])
            n = nn / jnp.linalg.norm(nn)
            y = _cross(n, x)
            return jnp.stack([x, y, n], axis=1), J

        def frame_only(w):
            return frame_and_j(w)[0]

        F, J = frame_and_j(uv)
        dF = jax.jacfwd(frame_only)(uv)  # (3, 3, 2): d(column j)/d(uv)
        E = F[:, :2]
        M = E.T @ J
        Minv = _inv2(M)
        K = E.T @ dF[:, 2, :] @ Minv
        T = F[:, 1] @ dF[:, 0, :] @ Minv
        return Geometry(c(uv), F, M, K, T)

    def frame_and_j2(w):
        J = jax.jacfwd(c)(w)[:, 0]  # (3,)
        x = J / jnp.linalg.norm(J)
        n = jnp.stack([x[1], -x[0], 0.0 * x[0]])
        ez = jnp.stack([0.0 * x[0], 0.0 * x[0], 1.0 + 0.0 * x[0]])
        return jnp.stack([x, ez, n], axis=1), J

    F, J = frame_and_j2(uv)
    dn = jax.jacfwd(lambda w: frame_and_j2(w)[0][:, 2])(uv)[:, 0]
    speed = jnp.linalg.norm(J)
    M = speed.reshape(1, 1)
    K = (F[:, 0] @ dn / speed).reshape(1, 1)
    T = jnp.zeros((1,), dt)
    return Geometry(c(uv), F, M, K, T)


def _rounded_rectangle_kappa(params, s):
    """Curvature of the rounded rectangle's arc-length chart at s (1,): 1/rc on the
    corner arcs, 0 on the straight sides."""
    rc = params[2]
    seg, _ = _rounded_rectangle_segment(params, s)
    return jnp.where((seg % 2 == 1) & (rc > 0), 1.0 / jnp.where(rc > 0, rc, 1.0), 0.0)


_CLOSED_FORMS = frozenset({"sphere", "disk", "rounded_rectangle", "rectangle", "box",
                           "plane", "line"})


def forms(surf: Surface, face, uv: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The metric and curvature forms (M, K) of :func:`geometry` at ``uv``: (2, 2) each in
    3D, (1, 1) in 2D. Closed forms for the sphere (M = diag(r cos v, r), K = I / r), disk,
    rounded rectangle and flat kinds (the same values as :func:`geometry` without its
    nested derivatives: the contact rates need only these); other kinds use geometry."""
    dt = _dtype_of(surf, uv)
    params = jnp.asarray(surf.params, dt)
    uv = jnp.asarray(uv, dt)
    kind = surf.kind
    if kind not in _CLOSED_FORMS:
        g = geometry(surf, face, uv)
        return g.M, g.K
    if surf.dim == 3:
        eye = jnp.eye(2, dtype=dt)
        if kind == "sphere":
            r = params[0]
            M = jnp.stack([jnp.stack([r * jnp.cos(uv[1]), 0.0 * r]), jnp.stack([0.0 * r, r])])
            return M, eye / r
        return eye + 0.0 * uv[0], jnp.zeros((2, 2), dt)
    one = jnp.ones((1, 1), dt)
    if kind == "disk":
        return params[0] * one, one / params[0]
    if kind == "rounded_rectangle":
        return one, _rounded_rectangle_kappa(params, uv).reshape(1, 1)
    return one, 0.0 * one


def in_chart(surf: Surface, face, uv: jax.Array) -> jax.Array:
    """True while ``uv`` is inside ``face``'s chart domain and away from singularities.

    False when a box/rectangle contact leaves its face, a cylinder contact leaves the side
    (|v| > h) or a cap (u^2 + v^2 > r^2), a pole chart passes |v| > pi/2 - POLE_MARGIN,
    or uv is not finite. Plane, line, disk, ellipse and rounded rectangle are always in.
    """
    dt = _dtype_of(surf, uv)
    p = jnp.asarray(surf.params, dt)
    uv = jnp.asarray(uv, dt)
    face = jnp.asarray(face)
    ok = jnp.all(jnp.isfinite(uv))
    kind = surf.kind
    if kind in ("sphere", "ellipsoid", "superquadric"):
        return ok & (jnp.abs(uv[1]) <= 0.5 * jnp.pi - POLE_MARGIN)
    if kind == "cylinder":
        side = jnp.abs(uv[1]) <= p[1]
        cap = uv[0] ** 2 + uv[1] ** 2 <= p[0] ** 2
        return ok & jnp.where(face == 0, side, cap)
    if kind == "box":
        t1 = jnp.asarray(_BOX_T1, dt)[face]
        t2 = jnp.asarray(_BOX_T2, dt)[face]
        return ok & (jnp.abs(uv[0]) <= t1 @ p[:3]) & (jnp.abs(uv[1]) <= t2 @ p[:3])
    if kind == "rectangle":
        t = jnp.abs(jnp.asarray(_RECT_T, dt)[face][:2])
        return ok & (jnp.abs(uv[0]) <= t @ p[:2])
    return ok


def project(surf: Surface, point_body) -> tuple[int, np.ndarray]:
    """Face and chart coordinates of a body-frame point on (or near) the surface.

    Setup-time (numpy). For pole charts the face is the one whose pole axis is most
    nearly perpendicular to the point (start contact far from the poles); for boxes /
    rectangles the face with the largest |p_i| / h_i; for cylinders side or cap,
    whichever is nearer. Returns (face, uv (2,) or (1,) float64).
    """
    p = np.asarray(point_body, dtype=float).reshape(-1)[:3]
    if p.size == 2:
        p = np.append(p, 0.0)
    prm = np.asarray(surf.params, dtype=float)
    kind = surf.kind

    def pole(q):
        face = int(np.argmin(np.abs(q)))
        X, Y, Z = _PERM[face].T @ q
        return face, np.array([np.arctan2(Y, X), np.arctan2(Z, np.hypot(X, Y))])

    if kind == "sphere":
        return pole(p)
    if kind == "ellipsoid":
        return pole(p / prm[:3])
    if kind == "superquadric":
        return pole(p)  # radial chart: uv of the direction p / |p|
    if kind == "cylinder":
        r, h = prm
        rho = np.hypot(p[0], p[1])
        if abs(abs(p[2]) - h) < abs(rho - r) and rho <= r:
            return (1, p[:2].copy()) if p[2] > 0 else (2, np.array([p[1], p[0]]))
        return 0, np.array([np.arctan2(p[1], p[0]), p[2]])
    if kind == "box":
        i = int(np.argmax(np.abs(p) / prm[:3]))
        face = 2 * i + (0 if p[i] >= 0 else 1)
        return face, np.array([_BOX_T1[face] @ p, _BOX_T2[face] @ p])
    if kind == "plane":
        return 0, p[:2].copy()
    if kind == "disk":
        return 0, np.array([np.arctan2(p[1], p[0])])
    if kind == "ellipse":
        return 0, np.array([np.arctan2(p[1] / prm[1], p[0] / prm[0])])
    if kind == "rectangle":
        i = int(np.argmax(np.abs(p[:2]) / prm[:2]))
        face = 2 * i + (0 if p[i] >= 0 else 1)
        return face, np.array([_RECT_T[face] @ p])
    if kind == "line":
        return 0, np.array([-p[0]])
    if kind == "rounded_rectangle":
        hx, hy, rc = prm
        length = 4 * (hx - rc) + 4 * (hy - rc) + 2 * np.pi * rc
        lo, hi = 0.0, length
        for _ in range(3):  # nested dense searches: resolution length / 2048^3
            s = np.linspace(lo, hi, 2049)
            pts = np.asarray(_chart_batch(surf, 0, jnp.asarray(s[:, None], surf.params.dtype)))
            j = int(np.argmin(np.sum((pts - p) ** 2, axis=1)))
            step = (hi - lo) / 2048
            lo, hi = s[j] - step, s[j] + step
        return 0, np.array([float(np.mod(0.5 * (lo + hi), length))])
    raise ValueError(f"unknown surface kind {kind!r}")


@jax.jit
def _chart_batch(surf: Surface, face, uv):
    """chart at a batch of points uv (B, d) -> (B, 3) (set-up helper)."""
    return jax.vmap(chart, in_axes=(None, None, 0))(surf, face, uv)

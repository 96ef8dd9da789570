"""Montana contact kinematics: rates of the contact coordinates for the V-matrix symbols.

Convention (fixed here, tested against geometry in tests/test_montana.py):

* The OBJECT frame is the reference; the FINGERTIP moves relative to it. A twist row
  ``(vx, vy, wx, wy)`` (see :func:`symbol_twists`) is the velocity of the fingertip
  RELATIVE TO THE OBJECT, expressed in the OBJECT's contact frame C_o = (x_o, y_o, n_o)
  at the current contact point (n_o = object's outward normal): (vx, vy, 0) is the
  velocity of the fingertip's material point at the contact (the slip velocity), and
  (wx, wy, 0) its angular velocity (vz = 0 keeps contact, wz = 0: no spin).
  Sliding symbols: v != 0, w = 0 (the tip translates relative to the object). Rolling
  symbols: v = 0, w != 0 (no slip, no spin). 2D: (v, 0, w, 0) with v along the object's
  counter-clockwise tangent and w the relative angular velocity about +z.
* Contact state eta. 3D: (5,) = (u_f, v_f, u_o, v_o, psi): fingertip chart coordinates
  (face :data:`~jaxdex.kernels.surfaces.TIP_FACE`), object chart coordinates (face given
  separately, it never changes during integration), and psi. 2D: (2,) = (s_f, s_o).
* psi is the angle from the object frame to the fingertip frame, defined by the relative
  rotation R (fingertip body -> object body):  R C_f = C_o A(psi),

      A(psi) = [[cos psi, -sin psi, 0], [-sin psi, -cos psi, 0], [0, 0, -1]],

  i.e. R x_f = cos psi x_o - sin psi y_o, R y_f = -sin psi x_o - cos psi y_o,
  R n_f = -n_o. 2D uses the same relation with psi = pi and frames (t, e_z, n), so
  R t_f = -t_o. The fingertip pose in the object frame is R = C_o A C_f^T,
  p = c_o(alpha_o) - R c_f(alpha_f); see :func:`relative_pose`, :func:`contact_world`.

Rates (derived for this convention; Montana 1988, Murray-Li-Sastry 1994 ch. 5 write the
same equations with the object moving relative to the finger). With the Gauss-frame
forms of :mod:`jaxdex.kernels.surfaces`, R2 = A(psi)[:2, :2] (symmetric, R2^2 = I),
K~_f = R2 K_f R2 and w_perp = (wy, -wx):

    M_o d(alpha_o)/dt    = (K_o + K~_f)^-1 (w_perp + K~_f v)
    M_f d(alpha_f)/dt    = R2 (K_o + K~_f)^-1 (w_perp - K_o v)
    d(psi)/dt            = T_o M_o d(alpha_o)/dt + T_f M_f d(alpha_f)/dt - wz   (wz = 0)

2D (disk fingertip on a curve, curvatures k_o, k_f, speeds M_o = |c_o'|, M_f = |c_f'|):

    M_o ds_o/dt = (w + k_f v) / (k_o + k_f),     M_f ds_f/dt = (k_o v - w) / (k_o + k_f)

K_o + K~_f must be invertible (at least one body strictly convex).

Integration: classical RK4 with a fixed (static) number of substeps. :func:`rollout`
scans over phases and vmaps over agents; it is itself vmappable over chains. A contact
is valid while both charts stay inside their domain (surfaces.in_chart, checked at every
substep); once invalid it stays invalid and its eta is frozen at the last value
reached before the phase in which it left (no NaNs propagate).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxdex.kernels.surfaces import TIP_FACE, Surface, chart, forms, geometry, in_chart

__all__ = [
    "SYMBOLS",
    "ContactWorld",
    "symbol_twists",
    "eta_size",
    "initial_eta",
    "rates",
    "integrate",
    "integrate_checked",
    "rollout",
    "FLAT_KINDS",
    "object_rates",
    "rollout_object",
    "relative_pose",
    "contact_world",
    "contact_valid",
    "tip_point",
    "quat_to_mat",
    "mat_to_quat",
]

SYMBOLS: dict[int, tuple[str, ...]] = {
    3: ("0", "+vx", "-vx", "+vy", "-vy", "+wx", "-wx", "+wy", "-wy"),
    2: ("0", "+v", "-v", "+w", "-w"),
}


class ContactWorld(NamedTuple):
    """World-frame contact: point (3,), normal (3,) INTO the object, tip_center (3,)
    (fingertip body origin), tip_quat (4,) [w, x, y, z] (fingertip body orientation)."""

    point: jax.Array
    normal: jax.Array
    tip_center: jax.Array
    tip_quat: jax.Array


def eta_size(dim: int) -> int:
    """Length of the contact state: 5 in 3D, 2 in 2D."""
    return 5 if dim == 3 else 2


def symbol_twists(dim: int, v_max, w_max) -> jax.Array:
    """Twist table (S, 4), rows (vx, vy, wx, wy) in the order of SYMBOLS[dim].

    2D rows are (v, 0, w, 0). dtype follows v_max / w_max (JAX default for Python floats).
    """
    dt = jnp.result_type(v_max, w_max)
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.zeros(()).dtype
    v = jnp.asarray(v_max, dt)
    w = jnp.asarray(w_max, dt)
    z = jnp.zeros((), dt)
    if dim == 3:
        rows = [
            (z, z, z, z),
            (v, z, z, z),
            (-v, z, z, z),
            (z, v, z, z),
            (z, -v, z, z),
            (z, z, w, z),
            (z, z, -w, z),
            (z, z, z, w),
            (z, z, z, -w),
        ]
    elif dim == 2:
        rows = [(z, z, z, z), (v, z, z, z), (-v, z, z, z), (z, z, w, z), (z, z, -w, z)]
    else:
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    return jnp.stack([jnp.stack(r) for r in rows])


def initial_eta(obj: Surface, tip: Surface, face, uv_o, psi=0.0, uv_f=None) -> jax.Array:
    """Contact state with the fingertip touching the object at chart point ``uv_o``.

    3D: (5,) = (uv_f, uv_o, psi), uv_f defaults to (0, 0) (the tip chart's equator,
    far from its poles), psi defaults to 0. 2D: (2,) = (s_f, s_o), s_f defaults to 0
    (psi is ignored). ``face`` is only for the signature symmetry (eta excludes it).
    dtype follows the object params and uv_o.
    """
    del face
    dt = jnp.result_type(obj.params, tip.params, jnp.asarray(uv_o))
    uv_o = jnp.asarray(uv_o, dt).reshape(-1)
    if obj.dim == 3:
        uf = jnp.zeros((2,), dt) if uv_f is None else jnp.asarray(uv_f, dt).reshape(2)
        return jnp.concatenate([uf, uv_o[:2], jnp.asarray(psi, dt).reshape(1)])
    sf = jnp.zeros((1,), dt) if uv_f is None else jnp.asarray(uv_f, dt).reshape(1)
    return jnp.concatenate([sf, uv_o[:1]])


def _solve2(A, b):
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return jnp.stack([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det


def rates(obj: Surface, tip: Surface, face, eta: jax.Array, twist: jax.Array) -> jax.Array:
    """d(eta)/dt for a constant relative twist (4,) = (vx, vy, wx, wy). eta (E,) -> (E,)."""
    twist = jnp.asarray(twist, eta.dtype)
    if obj.dim == 3:
        go = geometry(obj, face, eta[2:4])
        gf = geometry(tip, TIP_FACE, eta[0:2])
        c, s = jnp.cos(eta[4]), jnp.sin(eta[4])
        R2 = jnp.stack([jnp.stack([c, -s]), jnp.stack([-s, -c])])
        Kft = R2 @ gf.K @ R2
        Ksum = go.K + Kft
        vt = twist[:2]
        wp = jnp.stack([twist[3], -twist[2]])
        mo = _solve2(Ksum, wp + Kft @ vt)  # M_o alpha_o'
        mf = R2 @ _solve2(Ksum, wp - go.K @ vt)  # M_f alpha_f'
        dao = _solve2(go.M, mo)
        daf = _solve2(gf.M, mf)
        dpsi = go.T @ mo + gf.T @ mf
        return jnp.concatenate([daf, dao, dpsi[None]])
    go = geometry(obj, face, eta[1:2])
    gf = geometry(tip, TIP_FACE, eta[0:1])
    ko, kf = go.K[0, 0], gf.K[0, 0]
    v, w = twist[0], twist[2]
    ksum = ko + kf
    dso = (w + kf * v) / ksum / go.M[0, 0]
    dsf = (ko * v - w) / ksum / gf.M[0, 0]
    return jnp.stack([dsf, dso])


def contact_valid(obj: Surface, tip: Surface, face, eta: jax.Array) -> jax.Array:
    """True while both chart points are inside their chart domains (surfaces.in_chart)."""
    if obj.dim == 3:
        return in_chart(obj, face, eta[2:4]) & in_chart(tip, TIP_FACE, eta[0:2])
    return in_chart(obj, face, eta[1:2]) & in_chart(tip, TIP_FACE, eta[0:1])


def _rk4_step(f, y, h):
    """Classical RK4 step; the four stages run in a fori_loop so that the rates (second-
    order autodiff of the charts) appear once in the program (4x smaller to compile)."""
    c = jnp.asarray([0.0, 0.5, 0.5, 1.0], y.dtype)
    b = jnp.asarray([1.0, 2.0, 2.0, 1.0], y.dtype) / 6.0

    def stage(i, carry):
        k, acc = carry
        k = f(y + c[i] * h * k)
        return k, acc + b[i] * k

    zero = jnp.zeros_like(y)
    _, acc = jax.lax.fori_loop(0, 4, stage, (zero, zero))
    return y + h * acc


def integrate_checked(
    obj: Surface, tip: Surface, face, eta0: jax.Array, twist: jax.Array, duration, substeps: int
) -> tuple[jax.Array, jax.Array]:
    """RK4 over ``duration`` with ``substeps`` (static) steps -> (eta1 (E,), ok bool).

    ok: the contact stayed in both charts at every substep and eta1 is finite.
    """
    h = jnp.asarray(duration, eta0.dtype) / substeps
    twist = jnp.asarray(twist, eta0.dtype)

    def f(y):
        return rates(obj, tip, face, y, twist)

    def body(carry, _):
        y, ok = carry
        y = _rk4_step(f, y, h)
        ok = ok & contact_valid(obj, tip, face, y) & jnp.all(jnp.isfinite(y))
        return (y, ok), None

    ok0 = contact_valid(obj, tip, face, eta0)
    (y, ok), _ = jax.lax.scan(body, (eta0, ok0), None, length=substeps)
    return y, ok


def integrate(
    obj: Surface, tip: Surface, face, eta0: jax.Array, twist: jax.Array, duration, substeps: int
) -> jax.Array:
    """Integrate the rates for one constant twist (4,) over ``duration``: eta0 (E,) -> (E,).

    Classical RK4 with ``substeps`` (static int) equal steps.
    """
    return integrate_checked(obj, tip, face, eta0, twist, duration, substeps)[0]


def rollout(
    obj: Surface,
    tip: Surface,
    face: jax.Array,
    eta0: jax.Array,
    V: jax.Array,
    twists: jax.Array,
    duration,
    substeps: int,
) -> tuple[jax.Array, jax.Array]:
    """Contact states of k agents over n phases of the symbol matrix V.

    face (k,) int object faces; eta0 (k, E); V (n, k) int32 symbol indices into
    twists (S, 4); duration: phase time (scalar); substeps: static RK4 steps per phase.
    ``tip.params`` may be (P,) (shared fingertip) or (k, P) (one per agent).
    Returns etas (n+1, k, E) (etas[0] = eta0) and valid (n+1, k) bool (cumulative: False
    from the first phase whose integration leaves a chart; eta is then frozen).
    """
    face = jnp.asarray(face)
    eta0 = jnp.asarray(eta0)
    twists = jnp.asarray(twists, eta0.dtype)
    tip_axes = Surface(tip.kind, 0) if jnp.ndim(tip.params) == 2 else None

    def one(tp, fc, e, tw):
        return integrate_checked(obj, tp, fc, e, tw, duration, substeps)

    step_agents = jax.vmap(one, in_axes=(tip_axes, 0, 0, 0))
    valid_agents = jax.vmap(
        lambda tp, fc, e: contact_valid(obj, tp, fc, e) & jnp.all(jnp.isfinite(e)),
        in_axes=(tip_axes, 0, 0),
    )
    valid0 = valid_agents(tip, face, eta0)

    def phase(carry, v_row):
        eta, valid = carry
        new, ok = step_agents(tip, face, eta, twists[v_row])
        valid = valid & ok
        eta = jnp.where(valid[:, None], new, eta)
        return (eta, valid), (eta, valid)

    _, (etas, valids) = jax.lax.scan(phase, (eta0, valid0), jnp.asarray(V, jnp.int32))
    etas = jnp.concatenate([eta0[None], etas], axis=0)
    valids = jnp.concatenate([valid0[None], valids], axis=0)
    return etas, valids


# ---------------------------------------------------------------------------------------
# object-side rollout for isotropic fingertips (spheres in 3D, disks in 2D)

FLAT_KINDS = frozenset({"box", "plane", "rectangle", "line"})
"""Object kinds whose faces are flat: the object-side rates are constant on a face."""


def object_rates(obj: Surface, face, uv: jax.Array, twist: jax.Array, kf) -> jax.Array:
    """d(alpha_o)/dt for an isotropic fingertip of curvature ``kf`` (= 1 / radius).

    With K_f = kf I, K~_f = K_f for every psi, so the object-side rates of :func:`rates`
    need neither the fingertip coordinates nor psi:
    3D: M_o alpha_o' = (K_o + kf I)^-1 (w_perp + kf v); 2D: M_o s_o' = (w + kf v) / (k_o + kf).
    uv (2,) [2D: (1,)], twist (4,) -> same shape as uv.
    """
    twist = jnp.asarray(twist, uv.dtype)
    M, K = forms(obj, face, uv)
    if obj.dim == 3:
        ks = K + kf * jnp.eye(2, dtype=uv.dtype)
        wp = jnp.stack([twist[3], -twist[2]])
        return _solve2(M, _solve2(ks, wp + kf * twist[:2]))
    return ((twist[2] + kf * twist[0]) / (K[0, 0] + kf) / M[0, 0]).reshape(1)


def _rodrigues(w: jax.Array) -> jax.Array:
    """Rotation matrix exp([w]x) of a rotation vector w (3,), smooth at w = 0."""
    th2 = jnp.sum(w * w)
    small = th2 < 1e-12
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / jnp.where(small, 1.0, th2))
    z = jnp.zeros_like(w[0])
    W = jnp.stack(
        [jnp.stack([z, -w[2], w[1]]), jnp.stack([w[2], z, -w[0]]), jnp.stack([-w[1], w[0], z])]
    )
    return jnp.eye(3, dtype=w.dtype) + a * W + b * (W @ W)


def _omega_body(obj: Surface, face, uv: jax.Array, twist: jax.Array) -> jax.Array:
    """Angular velocity (3,) of the fingertip relative to the object, object body frame."""
    if obj.dim == 3:
        F = geometry(obj, face, uv).frame
        return F[:, 0] * twist[2] + F[:, 1] * twist[3]
    z = jnp.zeros_like(twist[2])
    return jnp.stack([z, z, twist[2]])


def rollout_object(
    obj: Surface,
    face,
    uv0: jax.Array,
    twists: jax.Array,
    kf,
    duration,
    substeps: int,
    R0: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array | None]:
    """Object-side contact coordinates of ONE agent with an isotropic fingertip.

    uv0 (d,) object chart coordinates (d = 2 in 3D, 1 in 2D), twists (n, 4) the twist of
    each phase (rows of :func:`symbol_twists`, possibly scaled), kf = 1 / fingertip radius,
    duration: phase time, substeps (static). On flat faces (:data:`FLAT_KINDS`) the rates
    are constant, the motion is exact in closed form (a cumulative sum) and ``substeps``
    is ignored; otherwise classical RK4 with ``substeps`` steps per phase.
    R0 (3, 3) optional relative rotation fingertip body -> object body at the start: then
    it is carried along (dR/dt = [omega]x R, omega the relative angular velocity in the
    object frame; exact on flat faces, midpoint exponential steps otherwise).
    Returns uvs (n+1, d), valid (n+1,) bool (sticky; uv frozen once invalid, as
    :func:`rollout`) and Rs (n+1, 3, 3) (None without R0).
    """
    dt = uv0.dtype
    tw = jnp.asarray(twists, dt)
    h = jnp.asarray(duration, dt)
    kf = jnp.asarray(kf, dt)
    ok0 = in_chart(obj, face, uv0) & jnp.all(jnp.isfinite(uv0))
    if obj.kind in FLAT_KINDS:
        rate = jax.vmap(lambda t: object_rates(obj, face, uv0, t, kf))(tw)  # (n, d)
        uvs = uv0[None] + jnp.cumsum(h * rate, axis=0)
        ok = jax.vmap(lambda u: in_chart(obj, face, u))(uvs)
        valid = jnp.cumprod(jnp.concatenate([ok0[None], ok]).astype(jnp.int32)).astype(bool)
        uvs = jnp.concatenate([uv0[None], uvs])
        last = jnp.maximum(jnp.sum(valid.astype(jnp.int32)) - 1, 0)
        uvs = jnp.where(valid[:, None], uvs, uvs[last])
        if R0 is None:
            return uvs, valid, None
        om = jax.vmap(lambda t: _omega_body(obj, face, uv0, t))(tw)  # constant on a face
        om = om * valid[1:, None].astype(dt)

        def rot(R, w):
            R = _rodrigues(h * w) @ R
            return R, R

        _, Rs = jax.lax.scan(rot, jnp.asarray(R0, dt), om)
        return uvs, valid, jnp.concatenate([jnp.asarray(R0, dt)[None], Rs])

    hs = h / substeps

    def sub(carry, _):
        uv, ok, R, t = carry
        f = lambda y: object_rates(obj, face, y, t, kf)  # noqa: E731
        k1 = f(uv)
        k2 = f(uv + 0.5 * hs * k1)
        k3 = f(uv + 0.5 * hs * k2)
        k4 = f(uv + hs * k3)
        new = uv + hs / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        good = ok & in_chart(obj, face, new) & jnp.all(jnp.isfinite(new))
        if R is not None:
            w = _omega_body(obj, face, uv + 0.5 * hs * k2, t)
            R = jnp.where(good, _rodrigues(hs * w) @ R, R)
        new = jnp.where(good, new, uv)
        return (new, good, R, t), None

    def phase(carry, t):
        uv, ok, R = carry
        (uv, ok, R, _), _ = jax.lax.scan(sub, (uv, ok, R, t), None, length=substeps)
        return (uv, ok, R), (uv, ok, R)

    R0a = None if R0 is None else jnp.asarray(R0, dt)
    _, (uvs, valid, Rs) = jax.lax.scan(phase, (uv0, ok0, R0a), tw)
    uvs = jnp.concatenate([uv0[None], uvs])
    valid = jnp.concatenate([ok0[None], valid])
    if R0 is None:
        return uvs, valid, None
    return uvs, valid, jnp.concatenate([R0a[None], Rs])


# ---------------------------------------------------------------------------------------
# poses


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Unit quaternion [w, x, y, z] (4,) -> rotation matrix (3, 3)."""
    q = q / jnp.linalg.norm(q)
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def mat_to_quat(R: jax.Array) -> jax.Array:
    """Rotation matrix (3, 3) -> unit quaternion [w, x, y, z] (4,), w >= 0; branch-free."""
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    a21, a02, a10 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    s01, s02, s12 = R[0, 1] + R[1, 0], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1]
    cands = jnp.stack(
        [
            jnp.stack([1 + m00 + m11 + m22, a21, a02, a10]),
            jnp.stack([a21, 1 + m00 - m11 - m22, s01, s02]),
            jnp.stack([a02, s01, 1 - m00 + m11 - m22, s12]),
            jnp.stack([a10, s02, s12, 1 - m00 - m11 + m22]),
        ]
    )
    diag = jnp.stack([cands[0, 0], cands[1, 1], cands[2, 2], cands[3, 3]])
    i = jnp.argmax(diag)
    q = cands[i]
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)


def _A(psi):
    c, s = jnp.cos(psi), jnp.sin(psi)
    z = jnp.zeros_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([-s, -c, z]), jnp.stack([z, z, -1.0 + z])])


def relative_pose(obj: Surface, tip: Surface, face, eta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Fingertip pose in the object body frame: (R (3,3) tip->object, p (3,) tip origin)."""
    if obj.dim == 3:
        go = geometry(obj, face, eta[2:4])
        gf = geometry(tip, TIP_FACE, eta[0:2])
        A = _A(eta[4])
    else:
        go = geometry(obj, face, eta[1:2])
        gf = geometry(tip, TIP_FACE, eta[0:1])
        A = _A(jnp.asarray(jnp.pi, eta.dtype))
    R = go.frame @ A @ gf.frame.T
    p = go.p - R @ gf.p
    return R, p


def contact_world(
    obj: Surface, tip: Surface, face, eta: jax.Array, obj_pos: jax.Array, obj_quat: jax.Array
) -> ContactWorld:
    """World contact point, inward normal and fingertip pose for one agent.

    eta (E,), obj_pos (3,), obj_quat (4,) [w, x, y, z] (object body -> world).
    """
    dt = eta.dtype
    Ro = quat_to_mat(jnp.asarray(obj_quat, dt))
    po = jnp.asarray(obj_pos, dt)
    uv_o = eta[2:4] if obj.dim == 3 else eta[1:2]
    go = geometry(obj, face, uv_o)
    R, p = relative_pose(obj, tip, face, eta)
    Rw = Ro @ R
    return ContactWorld(
        point=po + Ro @ go.p,
        normal=-(Ro @ go.frame[:, 2]),
        tip_center=po + Ro @ p,
        tip_quat=mat_to_quat(Rw),
    )


def tip_point(tip: Surface, eta: jax.Array, dim: int) -> jax.Array:
    """Fingertip body-frame point currently in contact (3,)."""
    return chart(tip, TIP_FACE, eta[0:2] if dim == 3 else eta[0:1])

"""Montana contact kinematics tested against geometry, closed forms and scipy.

The rates are never compared with their own formula: after integrating, the fingertip
pose is rebuilt from eta (relative_pose / contact_world) and its motion is measured
(d/dt of the rebuilt pose along d(eta)/dt: velocity of the fingertip material point in
contact, and angular velocity dR/dt R^T, which exercises psi), or compared with closed
forms (orientation integrated independently with scipy rotations) and with an
independent ODE solver (scipy solve_ivp).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxdex.kernels import montana as Mt
from jaxdex.kernels import surfaces as S
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

V_MAX, W_MAX = 0.2, 1.0
SUBSTEPS = 32
M_RAND = 3  # random states per symbol

OBJECTS_3D = {
    "plane": (S.make_surface("plane"), [0]),
    "sphere": (S.make_surface("sphere", radius=0.5), [0, 1, 2]),
    "ellipsoid": (S.make_surface("ellipsoid", semi_axes=[0.4, 0.6, 0.8]), [0, 1, 2]),
    "superquadric": (
        S.make_surface("superquadric", semi_axes=[0.4, 0.6, 0.8], exponents=[0.7, 0.8]),
        [0, 1, 2],
    ),
    "cylinder": (S.make_surface("cylinder", radius=0.4, half_length=0.8), [0, 1, 2]),
    "box": (S.make_surface("box", half_extents=[0.5, 0.6, 0.7]), [0, 1, 2, 3, 4, 5]),
}
OBJECTS_2D = {
    "line": (S.make_surface("line"), [0]),
    "disk": (S.make_surface("disk", radius=0.5), [0]),
    "ellipse": (S.make_surface("ellipse", semi_axes=[0.4, 0.7]), [0]),
    "rectangle": (S.make_surface("rectangle", half_extents=[0.5, 0.6]), [0, 1, 2, 3]),
    "rounded_rectangle": (
        S.make_surface("rectangle", half_extents=[0.5, 0.6], corner_radius=0.2),
        [0],
    ),
}
TIP_3D = S.make_surface("sphere", radius=0.15)
TIP_2D = S.make_surface("disk", radius=0.15)


def _skew_inv(W):
    return 0.5 * np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]])


@jax.jit
def _probe(obj, tip, face, eta0, twist, duration):
    """Integrate; then the relative pose and its time derivative (batched over rows).

    d/dt of the pose is the tangent of relative_pose along d(eta)/dt (jax.jvp), i.e.
    the velocity of the rebuilt fingertip pose, measured geometrically.
    """

    def one(f, e0, tw, T):
        eta = Mt.integrate(obj, tip, f, e0, tw, T, SUBSTEPS)
        deta = Mt.rates(obj, tip, f, eta, tw)
        (R, p), (dR, dp) = jax.jvp(lambda e: Mt.relative_pose(obj, tip, f, e), (eta,), (deta,))
        uv_o = eta[2:4] if obj.dim == 3 else eta[1:2]
        go = S.geometry(obj, f, uv_o)
        qf = Mt.tip_point(tip, eta, obj.dim)
        q = jnp.array([0.3, -0.5, 0.2, 0.7])
        cw = Mt.contact_world(obj, tip, f, eta, jnp.array([0.1, -0.2, 0.3]), q)
        return eta, (R, p, dR, dp), go.frame, qf, cw

    return jax.vmap(one)(face, eta0, twist, duration)


def _run_probe(obj, tip, face, eta0, twist, T):
    """_probe padded to a fixed batch (one compile per object kind)."""
    n = len(face)
    nb = 27 if obj.dim == 3 else 15
    assert n <= nb

    def pad(x):
        x = np.asarray(x)
        return jnp.asarray(np.concatenate([x, np.repeat(x[:1], nb - n, axis=0)]))

    out = _probe(obj, tip, pad(face), pad(eta0), pad(twist), pad(T))
    return jax.tree.map(lambda x: np.asarray(x)[:n], out)


def _random_states(obj, faces, n, rng):
    """Random contact states away from chart boundaries: (face (n,), eta0 (n, E))."""
    kind = obj.kind
    face = rng.choice(faces, size=n)
    if obj.dim == 3:
        if kind in ("sphere", "ellipsoid", "superquadric"):
            uvo = rng.uniform([-np.pi, -0.6], [np.pi, 0.6], size=(n, 2))
        elif kind == "cylinder":
            uvo = np.where(
                (face == 0)[:, None],
                rng.uniform([-np.pi, -0.3], [np.pi, 0.3], size=(n, 2)),
                rng.uniform(-0.15, 0.15, size=(n, 2)),
            )
        else:
            uvo = rng.uniform(-0.2, 0.2, size=(n, 2))
        uvf = rng.uniform([-np.pi, -0.5], [np.pi, 0.5], size=(n, 2))
        psi = rng.uniform(-np.pi, np.pi, size=(n, 1))
        return face, np.concatenate([uvf, uvo, psi], axis=1)
    if kind == "rectangle":
        so = rng.uniform(-0.25, 0.25, size=(n, 1))
    elif kind == "line":
        so = rng.uniform(-1, 1, size=(n, 1))
    else:
        so = rng.uniform(0, 2 * np.pi, size=(n, 1))
    return face, np.concatenate([rng.uniform(-np.pi, np.pi, size=(n, 1)), so], axis=1)


def _check_pair(obj, faces, tip, seed):
    dim = obj.dim
    rng = np.random.default_rng(seed)
    tw = np.asarray(Mt.symbol_twists(dim, V_MAX, W_MAX))
    S_ = len(tw)
    twist = np.repeat(tw, M_RAND, axis=0)
    face, eta0 = _random_states(obj, faces, S_ * M_RAND, rng)
    T = rng.uniform(0.05, 0.3, size=len(face))
    eta, (R, p, dR, dp), frame, qf, cw = _run_probe(obj, tip, face, eta0, twist, T)
    r_tip = float(tip.params[0])
    for i in range(len(face)):
        C = frame[i]
        # (b, c) velocity of the fingertip material point in contact, angular velocity
        vel = dR[i] @ qf[i] + dp[i]
        omega = _skew_inv(dR[i] @ R[i].T)
        v_c, w_c = C.T @ vel, C.T @ omega
        vx, vy, wx, wy = twist[i]
        if dim == 3:
            want_v, want_w = [vx, vy, 0.0], [wx, wy, 0.0]
        else:  # frame columns (t, e_z, n)
            want_v, want_w = [vx, 0.0, 0.0], [0.0, wx, 0.0]
        assert np.allclose(v_c, want_v, atol=1e-9), (obj.kind, i, v_c, twist[i])
        assert np.allclose(w_c, want_w, atol=1e-9), (obj.kind, i, w_c, twist[i])
        # (a) contact points coincide, normals oppose, tip centre one radius outside
        Rw = Rotation.from_quat(np.roll(cw.tip_quat[i], -1)).as_matrix()
        assert np.allclose(cw.tip_center[i] + Rw @ qf[i], cw.point[i], atol=1e-10)
        assert np.allclose(Rw @ (qf[i] / r_tip), cw.normal[i], atol=1e-10)
        assert np.allclose(cw.tip_center[i], cw.point[i] - r_tip * cw.normal[i], atol=1e-10)
        assert np.isclose(np.linalg.norm(cw.normal[i]), 1.0)
    return eta


@pytest.mark.parametrize("name", list(OBJECTS_3D))
def test_geometry_of_every_symbol_3d(name):
    obj, faces = OBJECTS_3D[name]
    _check_pair(obj, faces, TIP_3D, seed=len(name))


@pytest.mark.parametrize("name", list(OBJECTS_2D))
def test_geometry_of_every_symbol_2d(name):
    obj, faces = OBJECTS_2D[name]
    _check_pair(obj, faces, TIP_2D, seed=len(name))


def test_sphere_rolling_and_sliding_on_plane_closed_form():
    """Rolling by theta moves the contact (and the centre) by r * theta; orientation is
    exp([w] t) R0 (integrated independently with scipy's rotation vectors)."""
    r = float(TIP_3D.params[0])
    plane = OBJECTS_3D["plane"][0]
    rng = np.random.default_rng(3)
    n = 6
    face, eta0 = _random_states(plane, [0], n, rng)
    twist = np.array(
        [
            [0, 0, 0.7, 0],
            [0, 0, 0, -0.4],
            [0, 0, 0.3, 0.5],
            [0.1, 0, 0, 0],
            [0, -0.2, 0, 0],
            [0.1, 0.1, 0, 0],
        ]
    )
    T = np.full(n, 0.25)
    # rows n.. integrate for zero time: the initial poses from the same compiled probe
    eta, (R1, p1, _, _), *_ = _run_probe(
        plane,
        TIP_3D,
        np.concatenate([face, face]),
        np.concatenate([eta0, eta0]),
        np.concatenate([twist, twist]),
        np.concatenate([T, 0 * T]),
    )
    for i in range(n):
        R0, p0 = R1[n + i], p1[n + i]
        vx, vy, wx, wy = twist[i]
        w = np.array([wx, wy, 0.0])
        shift = r * T[i] * np.array([wy, -wx]) + T[i] * np.array([vx, vy])
        assert np.allclose(eta[i, 2:4] - eta0[i, 2:4], shift, atol=1e-10)  # contact moves r*theta
        assert np.allclose(p1[i] - p0, np.append(shift, 0.0), atol=1e-10)  # and so does the centre
        assert np.isclose(p1[i][2], r)
        Rexp = Rotation.from_rotvec(w * T[i]).as_matrix() @ R0
        assert np.allclose(R1[i], Rexp, atol=1e-9)


def test_disk_on_disk_closed_form():
    """2D: rolling w for t turns the centre angle by r w t / (R + r) and the tip by w t;
    sliding v (no rotation) turns the centre angle by v t / (R + r)."""
    obj = OBJECTS_2D["disk"][0]
    Ro, r = float(obj.params[0]), float(TIP_2D.params[0])
    rng = np.random.default_rng(5)
    n = 4
    face, eta0 = _random_states(obj, [0], n, rng)
    twist = np.array([[0, 0, 0.8, 0], [0, 0, -0.5, 0], [0.15, 0, 0, 0], [-0.1, 0, 0, 0]])
    T = np.array([0.3, 0.2, 0.25, 0.3])
    # rows n.. integrate for zero time: the initial poses from the same compiled probe
    eta, (R1, p1, _, _), *_ = _run_probe(
        obj,
        TIP_2D,
        np.concatenate([face, face]),
        np.concatenate([eta0, eta0]),
        np.concatenate([twist, twist]),
        np.concatenate([T, 0 * T]),
    )
    for i in range(n):
        R0, p0 = R1[n + i], p1[n + i]
        phi0 = eta0[i, 1]
        assert np.allclose(p0, (Ro + r) * np.array([np.cos(phi0), np.sin(phi0), 0]))
        v, w = twist[i, 0], twist[i, 2]
        phi = phi0 + (r * w + v) * T[i] / (Ro + r)
        assert np.allclose(p1[i], (Ro + r) * np.array([np.cos(phi), np.sin(phi), 0]), atol=1e-10)
        turn = np.arctan2(R1[i][1, 0], R1[i][0, 0]) - np.arctan2(R0[1, 0], R0[0, 0])
        assert np.isclose(np.mod(turn - w * T[i] + np.pi, 2 * np.pi) - np.pi, 0.0, atol=1e-10)


_RATES = jax.jit(Mt.rates)


@pytest.mark.parametrize(
    "name,twist",
    [
        ("ellipsoid", [0.05, -0.1, 0.6, 0.4]),
        ("ellipse", [0.1, 0.0, 0.7, 0.0]),
    ],
)
def test_integrate_matches_solve_ivp(name, twist):
    obj, faces = {**OBJECTS_3D, **OBJECTS_2D}[name]
    tip = TIP_3D if obj.dim == 3 else TIP_2D
    rng = np.random.default_rng(11)
    face, eta0 = _random_states(obj, faces, 2, rng)
    T = np.array([0.4, 0.4])
    tw = np.array([twist, twist], float)
    eta, *_ = _run_probe(obj, tip, face, eta0, tw, T)
    for i in range(2):
        f = jnp.int32(face[i])
        sol = solve_ivp(
            lambda t, y, f=f, w=tw[i]: np.asarray(
                _RATES(obj, tip, f, jnp.asarray(y), jnp.asarray(w))
            ),
            (0.0, T[i]),
            eta0[i],
            method="DOP853",
            rtol=1e-10,
            atol=1e-12,
        )
        assert sol.success
        assert np.allclose(np.asarray(eta[i]), sol.y[:, -1], atol=1e-6, rtol=0)


_ROLLOUT = jax.jit(Mt.rollout, static_argnames=("substeps",))
_STEP = jax.jit(Mt.integrate_checked, static_argnames=("substeps",))


def _box_setup(dtype=jnp.float64):
    box = OBJECTS_3D["box"][0].astype(dtype)
    tips = S.Surface("sphere", jnp.array([[0.1], [0.15], [0.2]], dtype))  # one radius per agent
    face = jnp.array([0, 2, 4], jnp.int32)
    eta0 = jnp.array(
        [[0.1, 0.2, 0.25, 0.0, 0.3], [-0.3, 0.1, 0.0, 0.1, -1.0], [0.5, -0.2, -0.1, 0.2, 2.0]],
        dtype,
    )
    return box, tips, face, eta0


def test_rollout_equals_loop_and_vmap_over_chains():
    box, tips, face, eta0 = _box_setup()
    rng = np.random.default_rng(2)
    n, k = 4, 3
    twists = Mt.symbol_twists(3, 0.2, 1.0)
    Vs = rng.integers(0, 9, size=(3, n, k)).astype(np.int32)
    Vs[0, :, 0] = 1  # agent 0 slides +vx: u = 0.25 + 0.1 j leaves the face (0.6) at phase 4
    dur = 0.5
    etas, valid = _ROLLOUT(box, tips, face, eta0, jnp.asarray(Vs[0]), twists, dur, substeps=8)
    etas, valid = np.asarray(etas), np.asarray(valid)
    assert etas.shape == (n + 1, k, 5) and valid.shape == (n + 1, k)
    # python loop over phases and agents
    cur = np.asarray(eta0).copy()
    ok = np.ones(k, bool)
    assert np.allclose(etas[0], cur)
    for j in range(n):
        for a in range(k):
            tip_a = S.Surface("sphere", tips.params[a])
            new, good = _STEP(
                box, tip_a, face[a], jnp.asarray(cur[a]), twists[Vs[0, j, a]], dur, substeps=8
            )
            ok[a] = ok[a] and bool(good)
            if ok[a]:
                cur[a] = np.asarray(new)
        assert np.allclose(etas[j + 1], cur, atol=1e-12)
        assert np.array_equal(valid[j + 1], ok)
    assert list(valid[:, 0]) == [True, True, True, True, False]
    assert np.allclose(etas[4, 0], etas[3, 0])  # frozen once invalid
    # vmap over chains equals one rollout per chain
    chains = jax.jit(jax.vmap(lambda V: Mt.rollout(box, tips, face, eta0, V, twists, dur, 8)))(
        jnp.asarray(Vs)
    )
    for c in range(3):
        e_c, v_c = _ROLLOUT(box, tips, face, eta0, jnp.asarray(Vs[c]), twists, dur, substeps=8)
        assert np.allclose(np.asarray(chains[0][c]), np.asarray(e_c), atol=1e-12)
        assert np.array_equal(np.asarray(chains[1][c]), np.asarray(v_c))
    # no recompilation for new values of the same shapes
    before = _ROLLOUT._cache_size()
    _ROLLOUT(box, tips, face, eta0 + 0.01, jnp.asarray(Vs[1]), twists, 0.3, substeps=8)
    assert _ROLLOUT._cache_size() == before


def test_rollout_flags_tip_pole_and_follows_dtype():
    box, tips, face, eta0 = _box_setup(jnp.float32)
    twists = Mt.symbol_twists(3, jnp.float32(0.2), jnp.float32(1.0))
    assert twists.dtype == jnp.float32
    # agent 1 (tip chart point (0, 0), psi = 0) rolls +wx on the flat face: its tip contact
    # runs up the meridian u_f = 0 at 1 rad/s and passes pi/2 - POLE_MARGIN at t = 1.27 s
    eta0 = eta0.at[1].set(jnp.array([0.0, 0.0, 0.0, 0.1, 0.0], jnp.float32))
    V = jnp.array([[0, 5, 0]] * 5, jnp.int32)
    etas, valid = _ROLLOUT(box, tips, face, eta0, V, twists, 0.5, substeps=8)
    assert etas.dtype == jnp.float32
    v = np.asarray(valid)
    assert v[:, 0].all() and v[:, 2].all()
    assert list(v[:, 1]) == [True, True, True, False, False, False]
    assert np.allclose(np.asarray(etas)[2, 1, :2], [0.0, 1.0], atol=1e-5)
    assert np.all(np.isfinite(np.asarray(etas)))


def test_symbols_and_quaternions():
    assert Mt.SYMBOLS[3][5] == "+wx" and len(Mt.SYMBOLS[2]) == 5
    t3 = np.asarray(Mt.symbol_twists(3, 0.1, 2.0))
    assert t3.shape == (9, 4)
    assert np.allclose(t3[Mt.SYMBOLS[3].index("-vy")], [0, -0.1, 0, 0])
    assert np.allclose(t3[Mt.SYMBOLS[3].index("+wy")], [0, 0, 0, 2.0])
    t2 = np.asarray(Mt.symbol_twists(2, 0.1, 2.0))
    assert t2.shape == (5, 4) and np.allclose(t2[4], [0, 0, -2.0, 0])
    rots = Rotation.random(20, random_state=1)
    m2q = jax.jit(jax.vmap(Mt.mat_to_quat))
    q = np.asarray(m2q(jnp.asarray(rots.as_matrix())))
    ref = np.roll(rots.as_quat(), 1, axis=1)
    ref = ref * np.sign(ref[:, :1])
    assert np.allclose(q, ref, atol=1e-12)
    R = np.asarray(jax.vmap(Mt.quat_to_mat)(jnp.asarray(q)))
    assert np.allclose(R, rots.as_matrix(), atol=1e-12)
    assert Mt.initial_eta(OBJECTS_3D["box"][0], TIP_3D, 4, [0.1, 0.2]).shape == (5,)
    assert Mt.initial_eta(OBJECTS_2D["disk"][0], TIP_2D, 0, [0.3]).shape == (2,)


@pytest.mark.parametrize("name", ["box", "superquadric", "rectangle", "rounded_rectangle"])
def test_object_side_rollout_matches_full_rollout(name):
    """rollout_object (object coordinates only, isotropic tip) against the full Montana
    rollout (tested against geometry above): same object coordinates, same validity, and
    the carried relative rotation equals the one rebuilt from the full state."""
    obj, faces = OBJECTS_3D[name] if name in OBJECTS_3D else OBJECTS_2D[name]
    tip = TIP_3D if obj.dim == 3 else TIP_2D
    rng = np.random.default_rng(7)
    face = faces[-1]
    uv0 = np.array([0.05, -0.1]) if obj.dim == 3 else np.array([0.1])
    eta0 = Mt.initial_eta(obj, tip, face, uv0, psi=0.4)
    tw = Mt.symbol_twists(obj.dim, 0.05, 0.3)
    V = rng.integers(0, tw.shape[0], size=(6, 1))
    etas, valid = Mt.rollout(obj, tip, jnp.array([face]), eta0[None], jnp.array(V), tw, 0.5, 16)
    pose_R = jax.jit(jax.vmap(lambda e: Mt.relative_pose(obj, tip, face, e)[0]))  # eager: 8 s
    Rfull = pose_R(jnp.concatenate([eta0[None], etas[:, 0]]))
    R0, Rfull = Rfull[0], Rfull[1:]
    sl = slice(2, 4) if obj.dim == 3 else slice(1, 2)
    uvs, v2, Rs = Mt.rollout_object(obj, face, eta0[sl], tw[V[:, 0]], 1 / 0.15, 0.5, 16, R0=R0)
    ok = np.asarray(valid[:, 0])
    assert ok.sum() >= 3
    np.testing.assert_array_equal(np.asarray(v2)[ok], True)
    np.testing.assert_allclose(np.asarray(uvs)[ok], np.asarray(etas[:, 0, sl])[ok], atol=1e-9)
    np.testing.assert_allclose(np.asarray(Rs)[ok], np.asarray(Rfull)[ok], atol=1e-5)

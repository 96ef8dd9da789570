"""Surfaces: chart geometry against closed forms and independent implicit descriptions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxdex.kernels import surfaces as S

RNG = np.random.default_rng(7)


@jax.jit
def _geom_jit(surf, face, uv):
    return jax.vmap(S.geometry, in_axes=(None, None, 0))(surf, face, uv)


@jax.jit
def _jac_jit(surf, face, uv):
    return jax.vmap(jax.jacfwd(S.chart, argnums=2), in_axes=(None, None, 0))(surf, face, uv)


@jax.jit
def _chart_in_jit(surf, face, uv):
    """Chart points and in_chart flags at a batch of (face, uv)."""
    pts = jax.vmap(S.chart, in_axes=(None, 0, 0))(surf, face, uv)
    return pts, jax.vmap(S.in_chart, in_axes=(None, 0, 0))(surf, face, uv)


PAD = 16


def _pad(uv):
    uv = np.asarray(uv, dtype=float)
    assert len(uv) <= PAD
    return np.concatenate([uv, np.repeat(uv[:1], PAD - len(uv), axis=0)]), len(uv)


def _geom_batch(surf, face, uv, dtype=jnp.float64):
    """Geometry at up to PAD chart points (padded: one compile per kind and dtype)."""
    uv, n = _pad(uv)
    g = _geom_jit(surf, jnp.int32(face), jnp.asarray(uv, dtype))
    return jax.tree.map(lambda x: np.asarray(x)[:n], g)


def _uv(n, lo, hi):
    return RNG.uniform(lo, hi, size=(n, len(lo)))


SHAPES_3D = [
    ("sphere", dict(radius=0.7), [0, 1, 2]),
    ("ellipsoid", dict(semi_axes=[0.5, 0.8, 1.1]), [0, 1, 2]),
    ("superquadric", dict(semi_axes=[0.5, 0.8, 1.1], exponents=[0.6, 0.8]), [0, 1, 2]),
    ("cylinder", dict(radius=0.4, half_length=0.9), [0, 1, 2]),
    ("box", dict(half_extents=[0.3, 0.5, 0.7]), [0, 1, 2, 3, 4, 5]),
    ("plane", {}, [0]),
]
SHAPES_2D = [
    ("disk", dict(radius=0.6), [0]),
    ("ellipse", dict(semi_axes=[0.5, 0.9]), [0]),
    ("rectangle", dict(half_extents=[0.4, 0.7]), [0, 1, 2, 3]),
    ("rectangle", dict(half_extents=[0.4, 0.7], corner_radius=0.15), [0]),
    ("line", {}, [0]),
]


def _sample_uv(surf, face, n=PAD):
    k, p = surf.kind, np.asarray(surf.params)
    if k in ("sphere", "ellipsoid", "superquadric"):
        return _uv(n, [-np.pi, -1.1], [np.pi, 1.1])
    if k == "cylinder":
        return (
            _uv(n, [-np.pi, -0.8], [np.pi, 0.8]) if face == 0 else _uv(n, [-0.25] * 2, [0.25] * 2)
        )
    if k in ("box", "plane"):
        return _uv(n, [-0.25, -0.25], [0.25, 0.25])
    if k == "rounded_rectangle":
        hx, hy, rc = p
        return _uv(n, [0.0], [4 * (hx - rc) + 4 * (hy - rc) + 2 * np.pi * rc])
    if k == "rectangle":
        return _uv(n, [-0.35], [0.35])
    return _uv(n, [-np.pi], [np.pi])


@pytest.mark.parametrize("shape,size,faces", SHAPES_3D + SHAPES_2D)
def test_frame_and_forms_are_consistent(shape, size, faces):
    """Right-handed orthonormal frame, normal orthogonal to the chart, outward, K symmetric,
    projection round trip."""
    surf = S.make_surface(shape, **size)
    for face in faces:
        uv = _sample_uv(surf, face)
        g = _geom_batch(surf, face, uv)
        J = np.asarray(_jac_jit(surf, jnp.int32(face), jnp.asarray(uv)))
        proj = [S.project(surf, p) for p in g.p]
        pts, ok = _chart_in_jit(
            surf,
            jnp.array([f for f, _ in proj] + [0] * (PAD - len(proj)), jnp.int32),
            jnp.asarray(_pad(np.stack([w for _, w in proj]))[0]),
        )
        for i in range(len(uv)):
            F = g.frame[i]
            assert np.allclose(F.T @ F, np.eye(3), atol=1e-12)
            assert np.isclose(np.linalg.det(F), 1.0, atol=1e-12)
            assert np.allclose(F[:, 2] @ J[i], 0.0, atol=1e-12)
            assert np.allclose(g.K[i], g.K[i].T, atol=1e-10)
            if shape not in ("plane", "line"):
                assert F[:, 2] @ g.p[i] > 0  # outward for bodies around the origin
            assert np.allclose(pts[i], g.p[i], atol=1e-7), (face, uv[i], proj[i])
            assert bool(ok[i])


def test_sphere_closed_form():
    r = 0.7
    surf = S.make_surface("sphere", radius=r)
    uv = _uv(8, [-np.pi, -1.2], [np.pi, 1.2])
    for face in range(3):
        g = _geom_batch(surf, face, uv)
        for i, (_u, v) in enumerate(uv):
            assert np.isclose(np.linalg.norm(g.p[i]), r)
            assert np.allclose(g.frame[i][:, 2], g.p[i] / r, atol=1e-12)
            assert np.allclose(g.M[i], np.diag([r * np.cos(v), r]), atol=1e-12)
            assert np.allclose(g.K[i], np.eye(2) / r, atol=1e-10)
            # rotation of x = e_u about n per unit length along u: geodesic curvature tan(v)/r
            assert np.allclose(g.T[i], [np.tan(v) / r, 0.0], atol=1e-10)
        # the pole of face a is on body axis a
        top = np.asarray(S.chart(surf, face, jnp.array([0.3, np.pi / 2])))
        assert np.allclose(top, r * np.eye(3)[face], atol=1e-12)


def test_cylinder_plane_box_closed_form():
    r, h = 0.4, 0.9
    cyl = S.make_surface("cylinder", radius=r, half_length=h)
    g = _geom_batch(cyl, 0, _uv(6, [-np.pi, -0.8], [np.pi, 0.8]))
    for i in range(6):
        assert np.allclose(g.M[i], np.diag([r, 1.0]))
        assert np.allclose(g.K[i], np.diag([1.0 / r, 0.0]), atol=1e-12)
        assert np.allclose(g.T[i], 0.0, atol=1e-12)
        assert np.isclose(np.hypot(*g.p[i][:2]), r)
    for face, nz in ((1, 1.0), (2, -1.0)):
        g = _geom_batch(cyl, face, _uv(3, [-0.2] * 2, [0.2] * 2))
        assert np.allclose(g.frame[:, :, 2], [0, 0, nz])
        assert np.allclose(g.p[:, 2], nz * h)
        assert np.allclose(g.K, 0.0) and np.allclose(g.M, np.eye(2))
    plane = S.make_surface("plane")
    g = _geom_batch(plane, 0, _uv(3, [-5, -5], [5, 5]))
    assert np.allclose(g.frame[:, :, 2], [0, 0, 1]) and np.allclose(g.K, 0.0)
    assert np.allclose(g.T, 0.0) and np.allclose(g.M, np.eye(2))
    he = np.array([0.3, 0.5, 0.7])
    box = S.make_surface("box", half_extents=he)
    for face in range(6):
        g = _geom_batch(box, face, np.zeros((1, 2)))
        n = g.frame[0][:, 2]
        axis = face // 2
        sign = 1.0 if face % 2 == 0 else -1.0
        assert np.allclose(n, sign * np.eye(3)[axis])
        assert np.allclose(g.p[0], sign * he[axis] * np.eye(3)[axis])
        assert np.allclose(g.K[0], 0.0) and np.allclose(g.M[0], np.eye(2))


def test_ellipse_curvature_closed_form():
    a, b = 0.5, 0.9
    surf = S.make_surface("ellipse", semi_axes=[a, b])
    s = _uv(10, [-np.pi], [np.pi])
    g = _geom_batch(surf, 0, s)
    t = s[:, 0]
    kappa = a * b / (a**2 * np.sin(t) ** 2 + b**2 * np.cos(t) ** 2) ** 1.5
    assert np.allclose(g.K[:, 0, 0], kappa, rtol=1e-10)
    assert np.allclose(g.M[:, 0, 0], np.hypot(a * np.sin(t), b * np.cos(t)))
    grad = np.stack([g.p[:, 0] / a**2, g.p[:, 1] / b**2, 0 * t], axis=1)
    assert np.allclose(g.frame[:, :, 2], grad / np.linalg.norm(grad, axis=1, keepdims=True))
    disk = S.make_surface("disk", radius=0.6)
    g = _geom_batch(disk, 0, s)
    assert np.allclose(g.K[:, 0, 0], 1 / 0.6) and np.allclose(g.M[:, 0, 0], 0.6)
    assert np.allclose(g.frame[:, :, 1], [0, 0, 1])  # frame columns (t, e_z, n)


def test_ellipsoid_gaussian_and_mean_curvature():
    ax = np.array([0.5, 0.8, 1.1])
    surf = S.make_surface("ellipsoid", semi_axes=ax)
    uv = _uv(10, [-np.pi, -1.2], [np.pi, 1.2])
    for face in range(3):
        g = _geom_batch(surf, face, uv)
        for i in range(len(uv)):
            x = g.p[i]
            assert np.isclose(np.sum((x / ax) ** 2), 1.0)
            q = np.sum(x**2 / ax**4)
            kg = 1.0 / (np.prod(ax) ** 2 * q**2)
            assert np.isclose(np.linalg.det(g.K[i]), kg, rtol=1e-9)
            # mean curvature of an ellipsoid: |x|^2 - a^2 - b^2 - c^2 over 2 a^2 b^2 c^2 q^1.5
            hm = -(np.sum(x**2) - np.sum(ax**2)) / (2 * np.prod(ax) ** 2 * q**1.5)
            assert np.isclose(0.5 * np.trace(g.K[i]), hm, rtol=1e-9)


def _sq_F(x, ax, e):
    """Barr's inside-outside function (independent numpy form), surface F = 1."""
    A = np.abs(x[0] / ax[0]) ** (2 / e[1]) + np.abs(x[1] / ax[1]) ** (2 / e[1])
    return A ** (e[1] / e[0]) + np.abs(x[2] / ax[2]) ** (2 / e[0])


def test_superquadric_against_implicit_surface():
    ax, e = np.array([0.5, 0.8, 1.1]), np.array([0.6, 0.8])
    surf = S.make_surface("superquadric", semi_axes=ax, exponents=e)
    uv = _uv(8, [-np.pi, -1.1], [np.pi, 1.1])
    h = 1e-4
    I3 = np.eye(3)
    for face in range(3):
        g = _geom_batch(surf, face, uv)
        for i in range(len(uv)):
            x = g.p[i]
            assert np.isclose(_sq_F(x, ax, e), 1.0, atol=1e-12)
            grad = np.array(
                [(_sq_F(x + h * d, ax, e) - _sq_F(x - h * d, ax, e)) / (2 * h) for d in I3]
            )
            H = np.array(
                [
                    [
                        (
                            _sq_F(x + h * (di + dj), ax, e)
                            - _sq_F(x + h * (di - dj), ax, e)
                            - _sq_F(x - h * (di - dj), ax, e)
                            + _sq_F(x - h * (di + dj), ax, e)
                        )
                        / (4 * h * h)
                        for dj in I3
                    ]
                    for di in I3
                ]
            )
            n = grad / np.linalg.norm(grad)
            assert np.allclose(g.frame[i][:, 2], n, atol=1e-7)
            # Gaussian curvature of an implicit surface (Goldman 2005)
            B = np.block([[H, grad[:, None]], [grad[None, :], np.zeros((1, 1))]])
            kg = -np.linalg.det(B) / np.linalg.norm(grad) ** 4
            assert np.isclose(np.linalg.det(g.K[i]), kg, rtol=1e-4, atol=1e-6)
    # exponents (1, 1) give the ellipsoid
    sq1 = S.make_surface("superquadric", semi_axes=ax, exponents=[1.0, 1.0])
    g1 = _geom_batch(sq1, 2, uv)
    assert np.allclose(np.sum((g1.p / ax) ** 2, axis=1), 1.0)
    # contacts on the coordinate axes (face centres of the rounded box) are finite
    g0 = _geom_batch(surf, 2, np.zeros((1, 2)))
    assert np.all(np.isfinite(g0.K)) and np.allclose(g0.p[0], [ax[0], 0, 0])


def test_rounded_rectangle():
    hx, hy, rc = 0.4, 0.7, 0.15
    surf = S.make_surface("rectangle", half_extents=[hx, hy], corner_radius=rc)
    assert surf.kind == "rounded_rectangle"
    length = 4 * (hx - rc) + 4 * (hy - rc) + 2 * np.pi * rc
    s = np.linspace(0, length, 400, endpoint=False)[:, None] + 1e-3
    g = jax.tree.map(np.asarray, _geom_jit(surf, jnp.int32(0), jnp.asarray(s)))
    inner = np.array([hx - rc, hy - rc])
    q = np.abs(g.p[:, :2]) - inner
    dist = np.linalg.norm(np.maximum(q, 0), axis=1)
    assert np.allclose(dist, rc, atol=1e-12)  # on the inner rectangle grown by rc
    on_arc = np.all(q > 1e-9, axis=1)
    assert np.allclose(g.K[on_arc, 0, 0], 1 / rc) and np.allclose(g.K[~on_arc, 0, 0], 0.0)
    assert np.allclose(g.M, 1.0)  # arc-length chart
    # periodic and continuous: consecutive points are one step apart
    step = np.linalg.norm(np.diff(np.vstack([g.p, g.p[:1]]), axis=0), axis=1)
    assert np.all(step < 1.01 * length / 400)
    assert np.isclose(step.sum(), length, rtol=1e-3)


def test_in_chart_boundaries():
    box = S.make_surface("box", half_extents=[0.3, 0.5, 0.7])
    # face +x: u along y (0.5), v along z (0.7)
    assert bool(S.in_chart(box, 0, jnp.array([0.49, 0.69])))
    assert not bool(S.in_chart(box, 0, jnp.array([0.51, 0.0])))
    assert not bool(S.in_chart(box, 0, jnp.array([0.0, -0.71])))
    assert not bool(S.in_chart(box, 0, jnp.array([np.nan, 0.0])))
    cyl = S.make_surface("cylinder", radius=0.4, half_length=0.9)
    assert bool(S.in_chart(cyl, 0, jnp.array([10.0, 0.89])))
    assert not bool(S.in_chart(cyl, 0, jnp.array([0.0, 0.91])))
    assert not bool(S.in_chart(cyl, 1, jnp.array([0.3, 0.3])))
    sph = S.make_surface("sphere", radius=1.0)
    lim = np.pi / 2 - S.POLE_MARGIN
    assert bool(S.in_chart(sph, 1, jnp.array([3.0, lim - 1e-3])))
    assert not bool(S.in_chart(sph, 1, jnp.array([3.0, -lim - 1e-3])))
    rect = S.make_surface("rectangle", half_extents=[0.4, 0.7])
    assert bool(S.in_chart(rect, 0, jnp.array([0.69])))
    assert not bool(S.in_chart(rect, 2, jnp.array([0.41])))


def test_project_keeps_start_contacts_off_the_poles():
    sph = S.make_surface("ellipsoid", semi_axes=[0.5, 0.8, 1.1])
    for _ in range(20):
        d = RNG.normal(size=3)
        x = d / np.linalg.norm(d / np.array([0.5, 0.8, 1.1]))
        face, uv = S.project(sph, x)
        assert abs(uv[1]) <= np.arcsin(1 / np.sqrt(3)) + 1e-12  # latitude <= 35.26 deg
    # a point at the z pole gets a chart with another pole axis
    face, uv = S.project(S.make_surface("sphere", radius=1.0), [0, 0, 1.0])
    assert face != 2 and abs(uv[1]) < 1e-12


def test_dtype_follows_params_and_errors():
    s32 = S.make_surface("sphere", radius=0.5, dtype=jnp.float32)
    g = _geom_jit(s32, jnp.int32(1), jnp.zeros((PAD, 2), jnp.float32))
    assert all(x.dtype == jnp.float32 for x in g)
    assert np.allclose(np.asarray(g.K[0]), 2 * np.eye(2), atol=1e-5)
    d32 = S.make_surface("disk", radius=0.5).astype(jnp.float32)
    g = _geom_jit(d32, jnp.int32(0), jnp.zeros((PAD, 1), jnp.float32))
    assert g.K.dtype == jnp.float32 and np.allclose(np.asarray(g.K), 2.0, atol=1e-5)
    with pytest.raises(ValueError):
        S.make_surface("torus", radius=1.0)
    with pytest.raises(ValueError):
        S.make_surface("sphere", radius=-1.0)
    with pytest.raises(ValueError):
        S.make_surface("box", half_extent=[1, 1, 1])
    with pytest.raises(ValueError):
        S.make_surface("rectangle", half_extents=[0.1, 0.2], corner_radius=0.3)
    assert S.make_surface("sphere", radius=1.0).dim == 3
    assert S.make_surface("line").dim == 2
    assert S.num_faces("box") == 6 and S.num_faces("rectangle") == 4


@pytest.mark.parametrize("shape,size", [
    ("sphere", {"radius": 0.035}), ("box", {"half_extents": [0.03, 0.02, 0.01]}),
    ("plane", {}), ("disk", {"radius": 0.02}), ("line", {}),
    ("rectangle", {"half_extents": [0.04, 0.025]}),
    ("rectangle", {"half_extents": [0.04, 0.025], "corner_radius": 0.005}),
])
def test_closed_forms_match_the_chart_derivatives(shape, size):
    """forms() (closed forms, used by the contact rates) equals geometry()'s M and K, which
    come from jax.jacfwd of the chart, at random chart points of every face."""
    surf = S.make_surface(shape, **size)
    d = 2 if S.surface_dim(surf.kind) == 3 else 1
    for face in range(S.num_faces(surf.kind)):
        uv = jnp.asarray(RNG.uniform(-1.2, 1.2, size=(64, d)))
        if surf.kind == "rounded_rectangle":  # straight sides and corner arcs
            uv = jnp.asarray(np.linspace(-0.05, 0.25, 64)[:, None] + 1e-4)
        g = _geom_jit(surf, jnp.int32(face), uv)
        M, K = jax.vmap(S.forms, in_axes=(None, None, 0))(surf, jnp.int32(face), uv)
        np.testing.assert_allclose(M, g.M, atol=1e-12)
        np.testing.assert_allclose(K, g.K, rtol=1e-9, atol=1e-9)

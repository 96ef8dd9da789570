"""Relaxed batched force solve against Clarabel, closed forms and finite differences.

Compile budget: the fast tests share one shape (8 problems, k = 3, float64, 20 iterations)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxdex.kernels.force import SUB_TILE, default_params, solve_relaxed

from jaxdex.force import random_problems, solve_exact

G = 9.81
solve = jax.jit(solve_relaxed, static_argnames=("iters", "smooth", "planar", "tile"))
IT = 20


def ring(r=0.05):
    th = np.arange(3) * 2 * np.pi / 3
    p = np.stack([r * np.cos(th), r * np.sin(th), 0 * th], 1)
    return p, -p / r


def batch8(cases):
    """Pad a list of (points, normals, mu, f_min, wrench, active) to 8 random problems."""
    pr = random_problems(3, 8 - len(cases), 3)
    rows = list(cases) + [
        (pr["points"][i], pr["normals"][i], pr["mu"][i], pr["f_min"][i], pr["wrench"][i],
         np.ones(3, bool))
        for i in range(8 - len(cases))
    ]
    return [np.stack([r[j] for r in rows]) for j in range(6)]


def run(arrs, **kw):
    P, N, MU, FM, W, ACT = arrs
    return solve(P, N, MU, W, np.zeros((len(P), 3)), FM, None, ACT, default_params(),
                 iters=kw.pop("iters", IT), **kw)


def in_cones(res, N, MU, FM, ACT, tol):
    F = np.asarray(res.forces)
    n = N / np.maximum(np.linalg.norm(N, axis=-1, keepdims=True), 1e-30)
    fn = np.sum(F * n, -1)
    ft = np.linalg.norm(F - fn[..., None] * n, axis=-1)
    sc = np.asarray(res.scale)[:, None]
    ok = np.where(ACT, (ft - MU * fn <= tol * sc) & (FM - fn <= tol * sc), True)
    return np.all(ok, axis=-1)


def test_three_fingers_closed_form_and_cone():
    p, n = ring()
    w = np.array([0, 0, -G, 0, 0, 0.0])
    arrs = batch8([(p, n, np.full(3, 0.5), np.zeros(3), w, np.ones(3, bool))])
    r = run(arrs)
    assert bool(r.feasible[0])
    # optimum: f_t = m g / 3 vertical, f_n = f_t / mu  ->  total = m g sqrt(1 + 1/mu^2)
    assert float(r.total[0]) == pytest.approx(G * np.sqrt(5.0), rel=1e-4)
    assert np.all(in_cones(r, arrs[1], arrs[2], arrs[3], arrs[5], 1e-9))


def test_degenerate_never_nan_and_flagged():
    p, n = ring()
    w = np.array([0, 0, -G, 0, 0, 0.0])
    base = (p, n, np.full(3, 0.5), np.zeros(3), w, np.ones(3, bool))
    cases = []
    c = [a.copy() for a in base]
    c[0][0, 1] = np.nan  # NaN point
    cases.append(c)
    c = [a.copy() for a in base]
    c[1][1] = 0  # zero normal
    cases.append(c)
    c = [a.copy() for a in base]
    c[2][:] = 0.0  # mu = 0: frictionless ring cannot hold a weight along its axis
    cases.append(c)
    c = [a.copy() for a in base]
    c[5][1:] = False  # single contact
    cases.append(c)
    c = [a.copy() for a in base]
    c[0][:] = p[0]  # coincident contacts
    c[1][:] = n[0]
    cases.append(c)
    c = [a.copy() for a in base]
    c[4][2] = np.inf  # infinite wrench
    cases.append(c)
    arrs = batch8(cases)
    r = run(arrs)
    for leaf in jax.tree.leaves(r):
        assert np.all(np.isfinite(np.asarray(leaf)))
    assert not np.any(np.asarray(r.feasible)[: len(cases)])
    assert np.all(in_cones(r, arrs[1], arrs[2], arrs[3], arrs[5], 1e-9)[2:])


def test_batch_axes_warm_start_and_dtype():
    pr = random_problems(5, 8, 3)
    args = (pr["points"], pr["normals"], pr["mu"], pr["wrench"], pr["com"], pr["f_min"])
    flat = solve(*args, None, None, default_params(), iters=IT)
    r2 = solve(
        *(a.reshape((2, 4) + a.shape[1:]) for a in args), None, None, default_params(), iters=IT
    )
    assert r2.forces.shape == (2, 4, 3, 3)
    np.testing.assert_allclose(np.asarray(r2.total).ravel(), np.asarray(flat.total), rtol=1e-9)
    # warm start on 2 %-perturbed problems: 5 iterations come close to the cold result
    pert = list(args)
    pert[3] = pert[3] * 1.02
    warm = solve(*pert, None, None, default_params(), iters=5, init=(flat.forces, flat.dual))
    ref = solve(*pert, None, None, default_params(), iters=IT)
    ok = np.asarray(ref.feasible)
    assert ok.sum() >= 3
    assert np.all(np.asarray(warm.feasible)[ok])
    np.testing.assert_allclose(np.asarray(warm.total)[ok], np.asarray(ref.total)[ok], rtol=5e-2)
    r32 = solve(*(jnp.asarray(a, jnp.float32) for a in args), None, None, default_params(),
                iters=IT)
    assert r32.forces.dtype == jnp.float32 and r32.total.dtype == jnp.float32
    assert np.array_equal(np.asarray(r32.feasible), np.asarray(flat.feasible))
    np.testing.assert_allclose(np.asarray(r32.total)[ok], np.asarray(flat.total)[ok], rtol=1e-2)


@pytest.mark.parametrize("tile", [3, 2 * SUB_TILE])
def test_tiled_layout_matches_wide(tile):
    """Warm start on batch axes (2, 75): 150 problems padded to a multiple of ``tile``,
    chunks under lax.map (tile 2 SUB_TILE: each a vmap over two sub-tiles) give the
    wide solve's results."""
    pr = random_problems(5, 150, 3)
    args = (pr["points"], pr["normals"], pr["mu"], pr["wrench"], pr["com"], pr["f_min"])
    cold = solve(*args, None, None, default_params(), iters=IT)
    pert = list(args)
    pert[3] = pert[3] * 1.02
    wide = solve(*pert, None, None, default_params(), iters=5, init=(cold.forces, cold.dual))
    shaped = [a.reshape((2, 75) + a.shape[1:]) for a in pert]
    init = tuple(a.reshape((2, 75) + a.shape[1:]) for a in (cold.forces, cold.dual))
    tiled = solve(*shaped, None, None, default_params(), iters=5, init=init, tile=tile)
    assert tiled.forces.shape == (2, 75, 3, 3)
    tiled = jax.tree.map(lambda a: a.reshape((150,) + a.shape[2:]), tiled)
    assert np.array_equal(np.asarray(tiled.feasible), np.asarray(wide.feasible))
    np.testing.assert_allclose(np.asarray(tiled.total), np.asarray(wide.total), rtol=1e-7)
    np.testing.assert_allclose(np.asarray(tiled.forces), np.asarray(wide.forces), rtol=1e-6,
                               atol=1e-9 * float(np.max(np.asarray(wide.scale))))
    with pytest.raises(ValueError):
        solve_relaxed(*args, tile=-1)
    with pytest.raises(ValueError, match="devices"):
        solve_relaxed(*args, devices=jax.local_device_count() + 1)


def test_grasps_far_above_the_load_against_clarabel():
    """Grasps whose optimum is ~40x and ~120x the weight (squeezed at low friction): found
    feasible, with Clarabel's total (session 2 reported them infeasible)."""
    pr = random_problems(33, 1250, 3)
    idx = (147, 153)
    cases = [(pr["points"][i], pr["normals"][i], pr["mu"][i], pr["f_min"][i], pr["wrench"][i],
              np.ones(3, bool)) for i in idx]
    coms = np.zeros((8, 3))
    coms[: len(idx)] = pr["com"][list(idx)]
    P, N, MU, FM, W, ACT = batch8(cases)
    r = solve(P, N, MU, W, coms, FM, None, ACT, default_params(), iters=IT)
    for j, i in enumerate(idx):
        ex = solve_exact(pr["points"][i], pr["normals"][i], pr["mu"][i], pr["wrench"][i],
                         com=pr["com"][i], f_min=pr["f_min"][i], cone="soc")
        scale = float(r.scale[j])
        assert ex.feasible and ex.total > 30 * scale
        assert bool(r.feasible[j])
        assert float(r.total[j]) == pytest.approx(ex.total, rel=1e-2)
    assert np.all(in_cones(r, N, MU, FM, ACT, 1e-9))


def test_planar_pinch_closed_form():
    """Disk pinched by two opposite fingers against gravity along -y (2D, 3-row system)."""
    p = np.array([[0.05, 0, 0], [-0.05, 0, 0]])
    n = np.array([[-1.0, 0, 0], [1.0, 0, 0]])
    w = np.array([0, -2 * G, 0, 0, 0, 0.0])
    for dt in (jnp.float64, jnp.float32):
        r = solve(*(jnp.asarray(a, dt) for a in (p, n, [0.4, 0.4], w, np.zeros(3))), 0.0, None,
                  None, default_params(), iters=IT, planar=True)
        assert bool(r.feasible)
        assert float(r.total) == pytest.approx(2 * G * np.sqrt(1 + 1 / 0.4**2), rel=1e-3)
        assert np.all(np.asarray(r.forces)[:, 2] == 0)


@pytest.mark.slow
def test_accuracy_study_small():
    """Same criteria as the 10,000-problem benchmark, on 3D and 2D problems, against Clarabel."""
    for shapes, planar in ((("sphere", "box", "cylinder", "ellipsoid"), False),
                           (("disk", "rectangle"), True)):
        pr = random_problems(101, 120, 4, shapes=shapes)
        feas, tot = [], []
        for i in range(120):
            ex = solve_exact(pr["points"][i], pr["normals"][i], pr["mu"][i], pr["wrench"][i],
                             com=pr["com"][i], f_min=pr["f_min"][i], cone="soc")
            feas.append(ex.feasible)
            tot.append(ex.total)
        feas, tot = np.array(feas), np.array(tot)
        res = solve(pr["points"], pr["normals"], pr["mu"], pr["wrench"], pr["com"], pr["f_min"],
                    None, None, default_params(), iters=30, planar=planar)
        f = np.asarray(res.feasible)
        assert np.mean(f == feas) >= 0.97  # benchmark: >= 0.995 on 10,000
        assert feas.sum() >= 20
        both = f & feas
        rel = np.abs(np.asarray(res.total)[both] / tot[both] - 1)
        assert np.median(rel) < 0.01
        assert np.percentile(rel, 90) < 0.05
        act = np.ones(pr["mu"].shape, bool)
        assert np.all(in_cones(res, pr["normals"], pr["mu"], pr["f_min"], act, 1e-9))


@pytest.mark.slow
def test_smooth_gradients_match_finite_differences():
    """Implicit-diff gradients of the smooth total w.r.t. points, normals, mu (k = 3)."""
    th = np.arange(3) * 2 * np.pi / 3 + 0.1
    p = np.stack([0.05 * np.cos(th), 0.05 * np.sin(th), 0.01 * np.sin(3 * th)], 1)
    n0 = -p / np.linalg.norm(p, axis=1, keepdims=True)
    mu0 = np.array([0.5, 0.6, 0.7])
    w = np.array([0.3, 0.2, -G, 0.01, 0.0, 0.0])

    def f(pts, nrm, mu):
        r = solve_relaxed(
            pts, nrm, mu, w, jnp.zeros(3), 0.0, None, None, default_params(), iters=30, smooth=True
        )
        return r.total

    fj = jax.jit(f)
    # the smooth total is within the barrier gap of the exact optimum (closed form nearby)
    assert float(fj(p, n0, mu0)) == pytest.approx(float(solve_exact(
        p, n0, mu0, w, com=np.zeros(3), cone="soc").total), rel=1e-3)
    grads = jax.jit(jax.grad(f, argnums=(0, 1, 2)))(p, n0, mu0)
    h = 1e-6
    for which, x0, g in zip(range(3), (p, n0, mu0), grads, strict=True):
        flat = np.asarray(x0, float).ravel()
        for j in range(flat.size):
            e = np.zeros_like(flat)
            e[j] = h
            xs = [p, n0, mu0]
            xs[which] = (flat + e).reshape(x0.shape)
            fp = float(fj(*xs))
            xs[which] = (flat - e).reshape(x0.shape)
            fm = float(fj(*xs))
            fd = (fp - fm) / (2 * h)
            gj = float(np.asarray(g).ravel()[j])
            assert abs(gj - fd) <= 1e-3 * max(abs(fd), 1e-2 * G), (which, j, gj, fd)


def test_tiled_float32_forces_stay_in_the_cones():
    """Regression: in the tiled float32 layout with traced parameters, XLA CPU fused the
    final projection into the world-frame conversion and returned one study problem
    (seed 1033, index 67; k = 3 plus 3 released slots) with a tangential force off by the
    factor |t|: outside its cone, residual 0.24. 1024 copies, tile 512, the fast setting
    of benchmarks/force.py: inside the cones and feasible."""
    pr = random_problems(1033, 1250, 3)
    i, n = 67, 1024
    pad = np.zeros((n, 3))
    P = np.concatenate([np.repeat(pr["points"][i : i + 1], n, 0), np.zeros((n, 3, 3))], 1)
    N = np.concatenate([np.repeat(pr["normals"][i : i + 1], n, 0),
                        np.tile([0.0, 0.0, 1.0], (n, 3, 1))], 1)
    MU = np.concatenate([np.repeat(pr["mu"][i : i + 1], n, 0), pad + 0.5], 1)
    FM = np.concatenate([np.repeat(pr["f_min"][i : i + 1], n, 0), pad], 1)
    ACT = np.concatenate([np.ones((n, 3), bool), np.zeros((n, 3), bool)], 1)
    W = np.repeat(pr["wrench"][i : i + 1], n, 0)
    C = np.repeat(pr["com"][i : i + 1], n, 0)
    f32 = [jnp.asarray(a, jnp.float32) for a in (P, N, MU, W, C, FM)]
    prm = default_params()._replace(tau=0.9, bar_end=1e-8, c0=5.0)
    r = solve(*f32[:5], f32[5], None, ACT, prm, iters=12, tile=512)
    assert np.all(np.asarray(r.feasible))
    assert np.all(in_cones(r, N, MU, FM, ACT, 1e-5))

"""MSRS trajectories: 1-D optima (ruckig), TOPP-RA bound (toppra), limits at 1 kHz,
improved vs original, multi-robot sync, batching, real-time append/modify."""

import numpy as np
import pytest
import ruckig
from jaxdex.kernels import msrs as K
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq

from jaxdex import msrs
from jaxdex.errors import UserError
from jaxdex.paths import cubic_spline, polyline

V3, A3, J3 = np.array([1.0, 2.0, 1.5]), np.array([2.0, 3.0, 2.5]), np.array([10.0, 20.0, 8.0])


def ruckig_time(L, v, a, j):
    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [float(L)]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    traj = ruckig.Trajectory(1)
    assert otg.calculate(inp, traj) in (ruckig.Result.Working, ruckig.Result.Finished)
    return traj.duration


def segment_optimum(p0, p1, vmax, amax, jmax):
    d = np.asarray(p1, float) - np.asarray(p0, float)
    L = np.linalg.norm(d)
    u = np.abs(d) / L
    eff = [np.min(np.where(u > 0, lim / np.maximum(u, 1e-300), np.inf)) for lim in
           (vmax, amax, jmax)]
    return ruckig_time(L, *eff)


def limit_ratios(traj, dt=1e-3):
    t = np.arange(0.0, traj.duration, dt)
    q, qd, qdd, qddd = traj.sample(t)
    return t, q, qd, qdd, qddd, (np.abs(qd) / traj.vmax).max(), (
        np.abs(qdd) / traj.amax).max(), (np.abs(qddd) / traj.jmax).max()


def random_spline(seed, n=8, d=6):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(scale=0.5, size=(n, d)), axis=0)


V6, A6, J6 = np.full(6, 1.5), np.full(6, 3.0), np.full(6, 20.0)


# ------------------------------------------------------------ closed forms


def test_reach_and_scurve_against_brentq():
    for w, d, A, J in [(0.0, 0.01, 2.0, 10.0), (0.5, 0.3, 1.0, 5.0), (2.0, 5.0, 1.5, 3.0),
                       (0.1, 4.0, 0.5, 50.0)]:
        got = float(K.reach(np.float64(w), np.float64(d), np.float64(A), np.float64(J)))
        ref = brentq(lambda v, w=w, A=A, J=J, d=d: float(K.scurve_dist(w, v, A, J)) - d, w,
                     w + 1e3)
        assert got == pytest.approx(ref, rel=1e-10)
    # the pass scans' form (cube root by exp/log, no Newton steps) on random cases in both
    # the short (no acceleration limit) and the long case, from rest and at speed
    from jaxdex.kernels import msrs_scurve as KS

    rng = np.random.default_rng(4)
    n = 400
    lg = lambda lo, hi: 10.0 ** rng.uniform(lo, hi, n)  # noqa: E731
    w = np.where(np.arange(n) % 5 == 0, 0.0, lg(-5, 1))
    d, A, J = lg(-6, 1), lg(-2, 1.5), lg(-1, 2.5)
    fast = np.asarray(KS.scan_reach(w, d, A, J, KS.scan_consts(d, A, J)))
    ref = np.array([brentq(lambda v, i=i: float(K.scurve_dist(w[i], v, A[i], J[i])) - d[i],
                           w[i], w[i] + 1e4, xtol=1e-300, rtol=1e-15) for i in range(n)])
    np.testing.assert_allclose(fast, ref, rtol=1e-13)
    # S-curve time for a speed change vs ruckig in velocity control is the same 1-D
    # problem as rest-to-rest over the distance it covers:
    T = float(K.scurve_time(np.float64(1.0), 2.0, 10.0))
    assert T == pytest.approx(1.0 / 2.0 + 2.0 / 10.0)


@pytest.mark.parametrize("mode", ["original", "improved"])
def test_straight_segment_is_ruckig_optimum(mode):
    rng = np.random.default_rng(3)
    for L in (0.02, 0.3, 3.0):  # short (no cruise, no a-limit) to long segments
        p1 = rng.normal(size=3)
        p1 *= L / np.linalg.norm(p1)
        traj = msrs.plan({"kind": "polyline", "points": [np.zeros(3), p1]}, V3, A3, J3,
                         mode=mode)
        assert traj.duration == pytest.approx(segment_optimum(0, p1, V3, A3, J3), rel=1e-3)


def test_stopping_polyline_is_sum_of_segment_optima():
    p = np.array([[0.0, 0.0, 0.0], [0.8, 0.3, -0.2], [1.2, 1.0, 0.1], [1.25, 1.0, 0.1],
                  [0.4, 1.5, 0.6], [0.4, 0.2, 0.6], [-0.3, 0.2, 0.3]])
    ref = sum(segment_optimum(a, b, V3, A3, J3) for a, b in zip(p[:-1], p[1:], strict=True))
    for mode in ("original", "improved"):
        traj = msrs.plan({"kind": "polyline", "points": p}, V3, A3, J3, mode=mode)
        assert traj.duration == pytest.approx(ref, rel=5e-3)
        assert traj.max_ratio <= 1.0 + 1e-9
        assert max(limit_ratios(traj)[-3:]) <= 1.001
        # rests at every corner (improved plans may also end splines between corners)
        t = [s.t1 for s in traj.splines if np.isclose(s.lam1, traj.path.point_lambda).any()]
        assert len(t) == len(p) - 1
        lam, ld, ldd, _ = traj.lam(np.array(t))
        np.testing.assert_allclose(ld, 0.0, atol=1e-9)
        # samples just before a corner, whose lambda rounds onto the stop, stay on their
        # segment (on the next one they read ~2x the jerk limit before 2026-12-21)
        ts = np.array([c - dt for c in t[:-1] for dt in (1e-5, 1e-6, 1e-7, 1e-8)])
        _, qd, qdd, qddd = traj.sample(ts)
        assert max((np.abs(qd) / V3).max(), (np.abs(qdd) / A3).max(),
                   (np.abs(qddd) / J3).max()) <= 1.0 + 1e-9


def test_speed_limits_hold_pointwise_on_cells():
    """(A, J) from speed_limits at U meet every joint limit at every point of the cell,
    every speed <= U, accelerations in [0, A] (up) or [-A, 0] (down) and jerk in [-J, J],
    checked on scipy's CubicSpline derivatives (not the kernel's cell bounds)."""
    import jax
    import jax.numpy as jnp

    pts = random_spline(21, n=6)
    knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    cs = CubicSpline(knots, pts)
    pl = cubic_spline(pts, knots)
    with jax.enable_x64(True):
        h, B = K.derivative_bounds(jnp.asarray(pl.breaks), jnp.asarray(pl.coefs))
        V = np.asarray(K.speed_cap(B, *(jnp.asarray(x) for x in (V6, A6, J6))))
        frac = np.array([0.3, 0.7, 1.0])
        U = V[:, None] * frac  # (P, 3)
        L = K.speed_limits(jnp.asarray(B)[:, None], jnp.asarray(U), *(jnp.asarray(x) for x in
                           (V6, A6, J6)), jnp.asarray(0.5))
    worst = 0.0
    for i in range(pl.pieces):
        hi = pl.breaks[i + 1] - pl.breaks[i]  # inside the cell (q''' jumps at knots)
        x = np.linspace(pl.breaks[i] + 1e-9 * hi, pl.breaks[i + 1] - 1e-9 * hi, 41)
        d1, d2, d3 = (cs(x, k)[:, None, None, :] for k in (1, 2, 3))  # (S, 1, 1, d)
        for k in range(3):
            u = U[i, k] * np.linspace(0.0, 1.0, 6)[None, :, None, None]
            for A, J, sgn in ((float(L.Au[i, k]), float(L.Ju[i, k]), 1.0),
                              (float(L.Ad[i, k]), float(L.Jd[i, k]), -1.0)):
                a = sgn * A * np.linspace(0.0, 1.0, 5)[None, None, :, None]
                for j in (-J, J):
                    r = max((np.abs(d1 * u) / V6).max(),
                            (np.abs(d1 * a + d2 * u**2) / A6).max(),
                            (np.abs(d1 * j + 3 * d2 * u * a + d3 * u**3) / J6).max())
                    worst = max(worst, r)
    assert worst <= 1.0 + 1e-9
    assert worst > 0.9  # the limits are not vacuous: some constraint is nearly active


def test_admit_speed_is_rigorous_and_tight():
    """The chunk admission speed (closed form + Newton + chord) keeps every joint's
    bound-based acceleration and jerk inequality at the trial (A, J), is at least the
    speed whose speed_limits the trial is below, and is tight (1e-4 higher breaks a
    limit) unless it is the cell cap."""
    import jax
    import jax.numpy as jnp
    from jaxdex.kernels import msrs_passes as KP

    pl = cubic_spline(random_spline(21, n=6))
    with jax.enable_x64(True):
        lims = tuple(jnp.asarray(x) for x in (V6, A6, J6))
        _, B = K.derivative_bounds(jnp.asarray(pl.breaks), jnp.asarray(pl.coefs))
        V = K.speed_cap(B, *lims)
        U = V[:, None] * jnp.asarray([0.2, 0.5, 0.8, 1.0])  # (P, 4)
        L = K.speed_limits(B[:, None], U, *lims, jnp.asarray(0.5))
        frac = jnp.asarray([1.0, 0.6, 0.1])[:, None, None]  # trials below the limits
        for A, J, rows in ((L.Au, L.Ju, [0, 1]), (L.Ad, L.Jd, [1, 0])):
            Bd = B[:, jnp.asarray(rows + [2, 3, 4])][None, :, None]  # (1, P, 1, 5, d)
            A_, J_ = frac * A, frac * J  # (3, P, 4)
            u0, u = (np.asarray(KP.admit_speed(Bd, V[None, :, None], A_, J_, lims[1],
                                                lims[2], n)) for n in (KP.NEWTON, 4))
            assert np.all(u >= np.asarray(U) * (1 - 1e-5))
            p1, n1, p2, n2, m3 = (np.asarray(Bd[..., i, :]) for i in range(5))
            m1, m2 = np.maximum(p1, n1), np.maximum(p2, n2)
            a, j = np.asarray(A_)[..., None], np.asarray(J_)[..., None]
            worst = []
            for x in (u0[..., None], u[..., None], u[..., None] * (1 + 1e-4)):
                worst.append(np.max(np.maximum(np.maximum(p1 * a + p2 * x**2, n1 * a + n2 * x**2)
                                               / A6, (m1 * j + 3 * m2 * a * x + m3 * x**3) / J6),
                                    axis=-1))
            assert np.all(worst[0] <= 1 + 1e-12) and np.all(worst[1] <= 1 + 1e-12)
            capped = u >= np.asarray(V)[None, :, None] * (1 - 1e-9)
            assert np.all(capped | (worst[2] > 1.0))
            assert not np.all(capped)


def test_cbrt_up_and_cell_layout_of_the_admission():
    """cbrt_up (the start bound of admit_speed) is cbrt to ~1e-6 from 1e-12 to 1e18 in
    float64 (1.01e-6) and 1e-4 in float32; _umax on admit_consts (cells last) gives admit_speed of
    each cell of each chunk."""
    import jax
    import jax.numpy as jnp
    from jaxdex.kernels import msrs_passes as KP
    from jaxdex.kernels import msrs_scurve as KS

    with jax.enable_x64(True):
        z = np.logspace(-12, 18, 5001)
        for dt, tol in ((jnp.float64, 1.01e-6), (jnp.float32, 1e-4)):
            y = np.asarray(KS.cbrt_up(jnp.asarray(z, dt)), np.float64)
            np.testing.assert_allclose(y, np.cbrt(np.asarray(z, dt).astype(np.float64)),
                                       rtol=tol)
        pl = cubic_spline(random_spline(5, n=5))
        lims = tuple(jnp.asarray(x) for x in (V6, A6, J6))
        _, B = K.derivative_bounds(jnp.asarray(pl.breaks), jnp.asarray(pl.coefs))
        P, M, T = B.shape[0], 3, 2
        rng = np.random.default_rng(0)
        cB = jnp.stack([B[(np.arange(P) + j) % P] for j in range(M)], axis=1)  # (P, M, 5, d)
        cV = K.speed_cap(cB, *lims)
        A = jnp.asarray(rng.uniform(0.1, 3.0, (P, M, T)))
        J = jnp.asarray(rng.uniform(1.0, 20.0, (P, M, T)))
        k = jnp.zeros((P, M, T), int)
        grid = jnp.asarray([1e-6])
        C, V = KP.admit_consts(jnp.swapaxes(cB, 0, 1)), cV.T  # (d, M, P), (M, P)
        cells = tuple((tuple(x[:, :m + 1] for x in C), V[:m + 1]) for m in range(M))
        um = np.asarray(KP._umax(cells, grid, A, J, k, lims[1], lims[2]))  # (M, T, Mj, P)
        ref = np.asarray(KP.admit_speed(cB[:, None, None], cV[:, None, None], A[..., None],
                                        J[..., None], lims[1], lims[2]))  # (P, M, T, Mj)
        ref = np.minimum(np.maximum(ref, 1e-6), np.asarray(cV)[:, None, None])
        tri = np.arange(M)[None, None, :, None] <= np.arange(M)[:, None, None, None]
        np.testing.assert_allclose(np.where(tri, um, 0.0),
                                   np.where(tri, np.transpose(ref, (1, 2, 3, 0)), 0.0),
                                   rtol=1e-14)
        assert np.all(um[~np.broadcast_to(tri, um.shape)] == K.BIG)
        assert np.any(ref < np.asarray(cV)[:, None, None] * (1 - 1e-9))  # not all capped


# ------------------------------------------------------------ limits and geometry


@pytest.fixture(scope="module")
def spline_traj():
    p = random_spline(11)
    return p, msrs.plan({"kind": "spline", "points": p}, V6, A6, J6, mode="improved")


def test_limits_at_1khz_and_finite_differences(spline_traj):
    p, traj = spline_traj
    t, q, qd, qdd, qddd, rv, ra, rj = limit_ratios(traj)
    assert max(rv, ra, rj) <= 1.001
    assert max(rv, ra, rj) > 0.9  # and it uses the limits
    dt = 1e-3
    # finite differences of the samples agree with the analytic derivatives
    np.testing.assert_allclose((q[2:] - q[:-2]) / (2 * dt), qd[1:-1], atol=2e-5)
    fd2 = (qd[2:] - qd[:-2]) / (2 * dt)  # jerk jumps at piece ends: compare the bulk
    assert np.mean(np.abs(fd2 - qdd[1:-1]).max(axis=1) < 1e-3) > 0.97
    np.testing.assert_allclose(fd2, qdd[1:-1], atol=J6[0] * dt)
    fd3 = (qdd[2:] - qdd[:-2]) / (2 * dt)  # jerk jumps at piece ends: compare the bulk
    err = np.abs(fd3 - qddd[1:-1]).max(axis=1)
    assert np.mean(err < 0.05 * J6[0]) > 0.97
    assert (np.abs(fd3) / J6).max() <= 1.001


def test_samples_stay_on_the_spline(spline_traj):
    p, traj = spline_traj
    t = np.linspace(0, traj.duration, 777)
    lam = traj.lam(t)[0]
    knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    np.testing.assert_allclose(traj.sample(t)[0], CubicSpline(knots, p)(lam), atol=1e-9)
    q_end = traj.sample(np.array([0.0, traj.duration]))
    np.testing.assert_allclose(q_end[0], p[[0, -1]], atol=1e-9)
    np.testing.assert_allclose(q_end[1], 0.0, atol=1e-9)
    np.testing.assert_allclose(q_end[2], 0.0, atol=1e-9)
    assert np.all(np.diff(lam) >= -1e-12)


def test_blended_polyline_limits_and_geometry():
    p = np.array([[0.0, 0.0, 0.0], [0.8, 0.3, -0.2], [1.2, 1.0, 0.1], [0.4, 1.5, 0.6]])
    traj = msrs.plan({"kind": "polyline", "points": p, "blend": 0.15}, V3, A3, J3)
    *_, rv, ra, rj = limit_ratios(traj)
    assert max(rv, ra, rj) <= 1.001
    # the reported ratio (CLI max_limit_ratio) agrees: pieces end on the nodes between
    # lines and blends, where q''' jumps (1.06 before the end samples were taken from
    # inside their piece)
    assert traj.max_ratio <= 1.001
    # samples on straight parts lie on the segments of the polyline
    q = traj.sample(np.linspace(0, traj.duration, 400))[0]
    seg_d = []
    for a, b in zip(p[:-1], p[1:], strict=True):
        u = np.clip(((q - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
        seg_d.append(np.linalg.norm(q - (a + u[:, None] * (b - a)), axis=1))
    dist = np.min(seg_d, axis=0)
    assert np.mean(dist < 1e-12) > 0.5 and dist.max() < 0.15


# ------------------------------------------------------------ references and modes


@pytest.mark.slow
def test_never_below_toppra_and_improved_never_slower():
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as tc

    ratios = []
    for seed in range(3):
        p = random_spline(100 + seed)
        pl = cubic_spline(p)
        durs = {m: msrs.plan(pl, V6, A6, J6, mode=m).duration for m in msrs.MODES}
        x = pl.point_lambda
        inst = algo.TOPPRA([tc.JointVelocityConstraint(np.stack([-V6, V6], 1)),
                            tc.JointAccelerationConstraint(np.stack([-A6, A6], 1))],
                           ta.SplineInterpolator(x, p), gridpoints=np.linspace(0, x[-1], 2001),
                           parametrizer="ParametrizeConstAccel")
        t_topp = inst.compute_trajectory().duration
        assert durs["original"] >= t_topp * (1 - 2e-3)
        assert durs["improved"] >= t_topp * (1 - 2e-3)
        assert durs["improved"] <= durs["original"] * (1 + 1e-12)
        ratios.append(durs["improved"] / t_topp)
    assert max(ratios) < 2.0


@pytest.mark.slow
def test_batch_equals_single_and_improved_not_slower():
    paths = [cubic_spline(random_spline(s, n=5 + s % 3)) for s in range(6)]
    t_i, law, info = msrs.plan_batch(paths, V6, A6, J6, mode="improved")
    assert np.all(t_i <= info.time_original * (1 + 1e-12))
    assert np.mean(t_i / info.time_original) < 0.999
    assert info.feasible.all()
    single = msrs.plan(paths[2], V6, A6, J6, mode="improved")
    assert t_i[2] == pytest.approx(single.duration, rel=1e-12)
    orig = msrs.plan(paths[2], V6, A6, J6, mode="original")
    assert info.time_original[2] == pytest.approx(orig.duration, rel=1e-12)
    assert law.t0.shape == (6, 7 * K.slots(32))  # 32 cells, refined for improved plans


def test_bad_mode_and_rounds_are_one_line_user_errors():
    """Checked before any tracing: a float or negative round count used to raise a bare
    TypeError from range(), -1 ran as 0, and a large count unrolls that many rounds."""
    path = {"kind": "spline", "points": random_spline(1, n=4, d=3)}
    for kw, key in ((dict(mode="fast"), "mode"), (dict(rounds=-1), "rounds"),
                    (dict(rounds=1.5), "rounds"), (dict(rounds=msrs.MAX_ROUNDS + 1), "rounds"),
                    (dict(rounds=True), "rounds")):
        for call in (lambda kw=kw: msrs.plan(path, V3, A3, J3, **kw),
                     lambda kw=kw: msrs.plan_batch([msrs.as_path(path)], V3, A3, J3, **kw)):
            with pytest.raises(UserError, match=f"^msrs: {key} = ") as e:
                call()
            assert "\n" not in str(e.value)


def test_bad_batch_input_is_a_one_line_user_error():
    """plan_batch checks its paths and limits as plan does (before: an empty list raised
    IndexError, wrong shapes numpy's ValueError, and NaN or zero limits gave results)."""
    spec = {"kind": "spline", "points": random_spline(1, n=4, d=3)}
    p = msrs.as_path(spec)
    cases = [(([], V3, A3, J3), "paths"), ((spec, V3, A3, J3), "paths"),
             (([p, 3], V3, A3, J3), "path"), (([p], np.ones(4), A3, J3), "vmax"),
             (([p, p], V3, np.ones((3, 3)), J3), "amax"),
             (([p], V3, A3, np.array([1.0, np.nan, 1.0])), "jmax"),
             (([p, p], np.array([[1.0, 1.0, 1.0], [1.0, 0.0, 1.0]]), A3, J3), "vmax")]
    for args, key in cases:
        with pytest.raises(UserError, match=f"^msrs: {key} = ") as e:
            msrs.plan_batch(*args, mode="original")
        assert "\n" not in str(e.value)
    t, _, _ = msrs.plan_batch([spec, p], 1.0, A3, np.stack([J3, J3]), mode="original")
    assert t[0] == t[1] == msrs.plan(p, 1.0, A3, J3, mode="original").duration


# a short 3-joint spline on which one greedy merge round pays (found by a random search)
ROUNDS_POINTS = np.array([[-0.0016, 0.0442, -0.0292], [-0.0072, 0.0497, -0.026],
                          [-0.0685, 0.0535, 0.042], [-0.1458, 0.0965, 0.0479],
                          [-0.1779, 0.1965, 0.086], [-0.2379, 0.2003, 0.1149]])


@pytest.mark.slow
def test_greedy_merge_round_pays_here_and_keeps_limits_and_path():
    """rounds=1 (a greedy merge round after the chunk merge, node speeds recomputed on
    the merged groups): 1.5 % faster than rounds=0 on this path, limits at 1 kHz, on the
    spline, at rest at its ends. (On the 50 benchmark paths it changes nothing.)"""
    pl = cubic_spline(ROUNDS_POINTS)
    lims = (np.full(3, 4.63), np.full(3, 1.84), np.full(3, 87.1))
    r0 = msrs.plan(pl, *lims)
    r1 = msrs.plan(pl, *lims, rounds=1)
    assert r1.duration < r0.duration * 0.99
    assert r1.duration > r0.duration * 0.97
    t, q, qd, qdd, qddd, rv, ra, rj = limit_ratios(r1)
    assert max(rv, ra, rj) <= 1.001
    x = pl.point_lambda
    np.testing.assert_allclose(q, CubicSpline(x, ROUNDS_POINTS)(r1.lam(t)[0]), atol=1e-9)
    ends = r1.sample(np.array([0.0, r1.duration]))
    np.testing.assert_allclose(ends[0], ROUNDS_POINTS[[0, -1]], atol=1e-9)
    np.testing.assert_allclose(ends[1], 0.0, atol=1e-9)


def test_no_recompile_for_same_bucket():
    def kernels():  # the plain jit's, or its export's while the persistent cache is on
        return msrs._plan_jit._cache_size() + msrs._plan_export._cache_size()

    before = kernels()
    for s in range(3):
        msrs.plan(cubic_spline(random_spline(50 + s, n=7)), V6, A6, J6, mode="improved")
    assert kernels() - before <= 1


def test_live_kernels_are_bounded(monkeypatch):
    # a process planning paths of many sizes keeps at most LIVE_KERNELS executables of a
    # kernel family alive (XLA CPU maps memory regions per fused kernel; unbounded, ~40
    # sizes of improved plans crashed a process at vm.max_map_count)
    import gc

    from jax.extend.backend import get_backend

    def live():  # executables alive in this process
        gc.collect()
        return len(get_backend().live_executables())

    monkeypatch.setattr(msrs, "LIVE_KERNELS", 2)
    paths = [cubic_spline(random_spline(60 + i, n=n)) for i, n in enumerate((7, 12, 15))]
    assert len({msrs.bucket(p.pieces) for p in paths}) == 3
    msrs.plan_batch(paths[:1], V6, A6, J6, mode="original")  # the helpers' executables
    msrs._live_single.drop()  # as a new process
    msrs._live_batch.drop()
    base = live()
    first = [msrs.plan(p, V6, A6, J6, mode="original") for p in paths[:2]]
    assert live() == base + 2
    msrs.plan(paths[2], V6, A6, J6, mode="original")
    assert live() == base + 1  # the first two were dropped before the third compiled
    again = msrs.plan(paths[0], V6, A6, J6, mode="original")  # loaded again
    assert live() == base + 2
    assert again.duration == first[0].duration
    assert np.array_equal(again.jerk, first[0].jerk)

    base = live()
    durations = [msrs.plan_batch(paths[:1] * b, V6, A6, J6, mode="original")[0]
                 for b in (1, 9, 17)]  # padded to 8, 16, 24 paths: three signatures
    assert live() <= base + 1  # before the third, the first two were dropped
    assert all(np.all(d == first[0].duration) for d in durations)
    before = live()
    for b in range(17, 25):  # batches of 17..24 paths share one kernel
        msrs.plan_batch(paths[:1] * b, V6, A6, J6, mode="original")
    assert live() == before


def test_kernel_follows_float32():
    import jax
    import jax.numpy as jnp

    pl = polyline(np.array([[0.0, 0.0], [1.0, 0.5]]))
    b, c, s = msrs.pad_path(pl, 32, 8)
    f32 = jnp.float32
    args = (jnp.asarray(b, f32), jnp.asarray(c, f32), jnp.asarray(s), jnp.ones(8, f32),
            jnp.ones(8, f32) * 2, jnp.ones(8, f32) * 10, K.default_params(f32))
    law, info = jax.eval_shape(lambda *a: K.plan_law(*a, mode="improved"), *args)
    assert law.t0.dtype == jnp.float32 and info.time.dtype == jnp.float32


# ------------------------------------------------------------ robots and re-planning


def test_two_robots_share_lambda_and_stay_synchronised():
    r1 = np.array([[0.0, 0.0, 0.0], [0.5, 0.2, 0.1], [1.0, 0.0, 0.3], [1.2, -0.4, 0.3]])
    r2 = np.array([[0.0, 1.0, 0.0], [0.1, 1.5, 0.0], [0.9, 1.5, -0.6], [1.0, 1.0, -0.2]])
    traj = msrs.plan_multi([{"kind": "polyline", "points": r1},
                            {"kind": "polyline", "points": r2}],
                           [V3, V3 * 0.5], [A3, A3], [J3, J3], mode="improved")
    s1, s2 = traj.meta["slices"]
    t, q, qd, qdd, qddd, rv, ra, rj = limit_ratios(traj)
    assert max(rv, ra, rj) <= 1.001
    # both robots are at the same fraction of their current segment at every sample
    frac = []
    for qa, pts in ((q[:, s1], r1), (q[:, s2], r2)):
        seg = np.diff(pts, axis=0)
        k = np.clip(np.searchsorted(traj.path.point_lambda, traj.lam(t)[0], "right") - 1, 0, 2)
        f = np.einsum("ij,ij->i", qa - pts[k], seg[k]) / np.einsum("ij,ij->i", seg[k], seg[k])
        np.testing.assert_allclose(pts[k] + f[:, None] * seg[k], qa, atol=1e-9)
        frac.append(k + f)
    np.testing.assert_allclose(frac[0], frac[1], atol=1e-9)
    # and arrive at every corner together, at rest
    tc_ = np.array([s.t1 for s in traj.splines
                    if np.isclose(s.lam1, traj.path.point_lambda).any()])
    assert len(tc_) == len(r1) - 1
    qc, qdc = traj.sample(tc_)[:2]
    np.testing.assert_allclose(qc[:, s1], r1[1:], atol=1e-9)
    np.testing.assert_allclose(qc[:, s2], r2[1:], atol=1e-9)
    np.testing.assert_allclose(qdc, 0.0, atol=1e-9)
    alone = msrs.plan({"kind": "polyline", "points": r1}, V3, A3, J3)
    assert traj.duration >= alone.duration * (1 - 1e-9)


def one_sided(traj, t):
    """q, qd, qdd from the pieces ending at t and from the pieces starting at t."""
    i = int(np.searchsorted(traj.t0, t, side="left"))
    out = []
    for k in (i - 1, i):
        x = t - traj.t0[k]
        lam = traj.lam0[k] + traj.v0[k] * x + traj.a0[k] * x**2 / 2 + traj.jerk[k] * x**3 / 6
        ld = traj.v0[k] + traj.a0[k] * x + traj.jerk[k] * x**2 / 2
        ldd = traj.a0[k] + traj.jerk[k] * x
        q1 = traj.path(np.array([lam]), 1)[0]
        q2 = traj.path(np.array([lam]), 2)[0]
        out.append(np.concatenate([traj.path(np.array([lam]))[0], q1 * ld,
                                   q2 * ld**2 + q1 * ldd]))
    return out


@pytest.mark.parametrize("blend", [0.0, 0.1])
def test_append_and_modify_are_continuous(blend):
    p = np.array([[0.0, 0.0], [1.0, 0.2], [1.5, 1.0], [2.5, 1.2]])
    V2, A2, J2 = np.array([1.0, 1.0]), np.array([2.0, 2.0]), np.array([10.0, 10.0])
    old = msrs.plan({"kind": "polyline", "points": p, "blend": blend}, V2, A2, J2)
    t_s = 0.35 * old.duration
    for new in (old.append([[3.0, 0.5], [3.5, 1.0]], t_s), old.modify([[2.2, 1.6]], t_s)):
        tt = np.linspace(0, t_s, 501)
        for a, b in zip(new.sample(tt), old.sample(tt), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-12)
        assert new.switch_time >= t_s
        left, right = one_sided(new, new.switch_time)
        np.testing.assert_allclose(left, right, atol=1e-9)
        *_, rv, ra, rj = limit_ratios(new)
        assert max(rv, ra, rj) <= 1.001
        end = new.sample(np.array([new.duration]))
        np.testing.assert_allclose(end[0][0], new.path.points[-1], atol=1e-9)
        np.testing.assert_allclose(end[1][0], 0.0, atol=1e-9)
    with pytest.raises(UserError, match="too late"):
        old.modify([[2.2, 1.6], [3.0, 2.0]], old.duration * 0.999)


def test_bad_append_and_modify_are_one_line_user_errors():
    """Before: a point of the wrong joint count raised numpy's ValueError from
    concatenate, and a non-finite one printed the whole array over several lines."""
    p = np.array([[0.0, 0.0], [1.0, 0.2], [1.5, 1.0], [2.5, 1.2]])
    old = msrs.plan({"kind": "polyline", "points": p}, 1.0, 2.0, 10.0, mode="original")
    t_s = 0.2 * old.duration
    for call, key in ((lambda: old.append([[1.0, 2.0, 3.0]], t_s), "new_points"),
                      (lambda: old.append("abc", t_s), "new_points"),
                      (lambda: old.append([[np.nan, 1.0]], t_s), r"points\[4\]\[0\]"),
                      (lambda: old.modify([[1.0]], t_s), "last_points"),
                      (lambda: old.modify([[1.0, np.inf]], t_s), r"points\[3\]\[1\]")):
        with pytest.raises(UserError, match=f"^replan: {key} = ") as e:
            call()
        assert "\n" not in str(e.value)


def test_appended_splines_follow_the_law_and_append_again():
    """The spline table of an appended trajectory (old splines before the switch, the
    re-planned ones shifted by it) tiles [0, duration] and matches its time law; a second
    append picks its switch node from that table and stays continuous."""
    p = np.array([[0.0, 0.0], [1.0, 0.2], [1.5, 1.0], [2.5, 1.2]])
    V2, A2, J2 = np.array([1.0, 1.0]), np.array([2.0, 2.0]), np.array([10.0, 10.0])
    old = msrs.plan({"kind": "polyline", "points": p, "blend": 0.1}, V2, A2, J2,
                    mode="original")
    one = old.append([[3.0, 0.5]], 0.35 * old.duration)
    two = one.append([[3.5, 1.0]], 0.6 * one.duration)
    for tr in (one, two):
        tab = tr.spline_table
        assert tab.shape == (len(tr.splines), len(msrs.SPLINE_COLUMNS))
        assert tab[0, 0] == 0.0 and tab[-1, 1] == pytest.approx(tr.duration, abs=1e-12)
        np.testing.assert_allclose(tab[1:, 0], tab[:-1, 1], atol=1e-12)  # no gap
        np.testing.assert_allclose(tab[1:, 2], tab[:-1, 3], atol=1e-12)
        lam, ld = tr.lam(tab[:, 0])[:2]
        np.testing.assert_allclose(lam, tab[:, 2], atol=1e-8)
        np.testing.assert_allclose(ld, tab[:, 4], atol=1e-9)
        assert tr.splines[-1].lam1 == pytest.approx(tr.path.length, abs=1e-9)
    assert two.switch_time >= 0.6 * one.duration
    assert any(abs(s.t0 - two.switch_time) < 1e-12 for s in two.splines)
    tt = np.linspace(0, 0.6 * one.duration, 301)
    for a, b in zip(two.sample(tt), one.sample(tt), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    left, right = one_sided(two, two.switch_time)
    np.testing.assert_allclose(left, right, atol=1e-9)


@pytest.mark.parametrize("mode", ["original", "improved"])
def test_every_spline_ends_on_its_node(mode):
    """The time law is continuous in lambda: each spline covers exactly its cells (seed 1
    of the benchmark generator overshot two cells by 0.5-0.7 % before the pass levels
    were tried at the lowest peak)."""
    for seed in (1, 2):
        traj = msrs.plan(cubic_spline(random_spline(seed)), V6, A6, J6, mode=mode)
        ends = np.array([s.t1 for s in traj.splines])
        lam_end = traj.lam(ends * (1 - 1e-12))[0]
        np.testing.assert_allclose(lam_end, [s.lam1 for s in traj.splines], rtol=0, atol=1e-8)
        ld = traj.lam(np.array([s.t0 for s in traj.splines]))[1]
        np.testing.assert_allclose(ld, [s.v0 for s in traj.splines], atol=1e-9)


def test_chunk_split_dp_and_traceback_match_sequential():
    """The associative min-plus scan and the pointer-doubling traceback of the chunk
    merge (two speed options per node: c chunks of 1..M cells, o -> o, c -> o, o -> c
    single cells) against the plain sequential DP and reverse walk."""
    from jaxdex.kernels import msrs_merge as KM

    rng = np.random.default_rng(0)
    for P, M in ((1, 4), (13, 4), (40, 3), (60, 4)):
        T = rng.uniform(0.1, 1.0, size=(P, M))
        T[rng.uniform(size=(P, M)) < 0.3] = K.BIG  # chunks that do not fit
        To, Tco, Toc = (rng.uniform(0.1, 1.0, size=P) for _ in range(3))
        for x in (T[:, 0], Tco, Toc):  # c nodes without a way in or out
            x[rng.uniform(size=P) < 0.4] = K.BIG
        C, O = np.full(P + 1, np.inf), np.full(P + 1, np.inf)
        C[0] = O[0] = 0.0
        pc, po = np.zeros(P, int), np.zeros(P, int)
        for i in range(P):
            tot = [C[i - m] + T[i, m] if i - m >= 0 else np.inf for m in range(M)]
            tot.append(O[i] + Toc[i])
            pc[i] = int(np.argmin(tot))
            C[i + 1] = tot[pc[i]]
            to = [O[i] + To[i], C[i] + Tco[i]]
            po[i] = int(np.argmin(to))
            O[i + 1] = to[po[i]]
        start, opt = np.zeros(P, bool), np.zeros(P + 1, bool)
        n, o = P, O[P] < C[P]
        opt[P] = o
        while n > 0:  # walk back: the piece that ends at node n in option o
            if o:
                n, o = n - 1, po[n - 1] == 0
            elif pc[n - 1] < M:
                n, o = n - 1 - pc[n - 1], False
            else:
                n, o = n - 1, True
            start[n], opt[n] = True, o
        gpc, gpo, gend = KM._best_split(*(np.asarray(x) for x in (T, To, Tco, Toc)))
        np.testing.assert_array_equal(np.asarray(gpc), pc)
        np.testing.assert_array_equal(np.asarray(gpo), po)
        assert bool(gend) == (O[P] < C[P])
        gs, gopt = KM._chunk_starts(gpc, gpo, gend, M)
        np.testing.assert_array_equal(np.asarray(gs), start)
        on = np.concatenate([start, [True]])
        np.testing.assert_array_equal(np.asarray(gopt)[on][1:], opt[on][1:])


def test_chunk_speeds_at_least_the_original_passes():
    """The chunk passes take the original passes' step from the same node as one of
    their options: their node speeds are >= the original passes' ones on the same cells,
    node by node, and some exceed them (where a chunk reaches further)."""
    import jax
    import jax.numpy as jnp

    pl = cubic_spline(random_spline(3))
    d = msrs.joint_bucket(6)
    b, c, st = msrs.pad_path(pl, msrs.bucket(pl.pieces), d)
    lims = tuple(jnp.asarray(msrs.pad_limits(x, d)) for x in (V6, A6, J6))

    def both(b, c, st):
        prm = K.default_params(c.dtype)
        rb, rc, rs = K.refine(b, c, st)
        cl = K._cells(rb, rc, lims, 17)
        grid = K.speed_grid(cl.V)
        tab = K.speed_table(cl.B, grid, lims, prm.cjc)
        w0 = jnp.zeros((), c.dtype)
        ncap = K._node_caps(cl, rs, w0, prm)
        U, L = K._levels(cl, ncap, lims, prm.cjc)
        inner = jnp.concatenate([~rs[1:-1], jnp.zeros((1,), bool)])
        up = K.chunk_tables(tab, cl, inner, True, False, K.MERGE, lims)
        dn = K.chunk_tables(tab, cl, inner, False, True, K.MERGE, lims)
        return (K.node_speeds(cl.h, L, U, ncap, w0),
                *K.chunk_speeds(up, dn, grid, ncap, w0, cl.h, L, U))

    with jax.enable_x64(True):
        w, ws, wo = jax.tree.map(np.asarray, jax.jit(both)(b, c, st))
    assert np.all(ws >= w * (1 - 1e-12))
    assert np.any(ws > w * (1 + 1e-6))
    np.testing.assert_array_equal(wo, w)  # the original passes, carried by the same scans


def test_improved_falls_back_locally_where_chunk_speeds_have_no_plan():
    """Benchmark path 22: the chunk passes' node speeds have no split into chunks and
    single cells (a forward chunk starts below its speed of then after the backward
    pass). Until 2026-12-21 improved then kept the original plan (0 % gain; 8 of 20
    random 20-point paths and 13 of 20 50-point ones gained nothing); now the merge takes
    the original passes' speeds around such places only."""
    pl = cubic_spline(random_spline(22))
    o, i = (msrs.plan(pl, V6, A6, J6, mode=m) for m in ("original", "improved"))
    assert i.duration < o.duration * (1 - 0.03)
    *_, rv, ra, rj = limit_ratios(i)
    assert max(rv, ra, rj) <= 1.001


def test_max_ratio_property_matches_1khz_sampling():
    """Trajectory.max_ratio (the CLI summary's max_limit_ratio) evaluates each sample on
    its own path cell: on benchmark path 35 a piece of the improved plan crosses inner
    nodes, and the midpoint cell's polynomial gave 1.23 where 1 kHz sampling gives 1.00."""
    traj = msrs.plan(cubic_spline(random_spline(35)), V6, A6, J6, mode="improved")
    *_, rv, ra, rj = limit_ratios(traj)
    assert traj.max_ratio <= 1.001
    assert traj.max_ratio == pytest.approx(max(rv, ra, rj), abs=0.01)


SHARDED = """
import json, sys, tempfile
import numpy as np
import jax
from jaxdex import msrs
from jaxdex.paths import cubic_spline
rng = np.random.default_rng(4)
paths = [cubic_spline(np.cumsum(rng.normal(scale=0.5, size=(4, 2)), axis=0)) for _ in range(3)]
lim = (np.ones(2), 2 * np.ones(2), 10 * np.ones(2))
t2, law2, info2 = msrs.plan_batch(paths, *lim)  # 3 paths over 2 devices: padded to 4
jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp())  # the export path
t2e = msrs.plan_batch(paths, *lim)[0]
d = msrs.joint_bucket(2)
pads = [msrs.pad_path(p, 32, d) for p in paths]
st = [np.stack([x[k] for x in pads]) for k in range(3)]
lims = [msrs.pad_limits(np.broadcast_to(x, (3, 2)), d) for x in lim]
with jax.enable_x64(True):
    law1, info1 = msrs.plan_batch_kernel(*st, *lims, msrs._params(None), np.zeros(3),
                                         "improved", devices=1)
json.dump({"devices": jax.local_device_count(), "t2": t2.tolist(), "t2e": t2e.tolist(),
           "t1": np.asarray(info1.time).tolist(), "shape": list(law2.t0.shape),
           "exports": len(list(msrs.export_cache.export_dir().glob("_plan_batch_jit-*")))},
          sys.stdout)
"""


@pytest.mark.slow
def test_plan_batch_split_over_two_devices_matches_one():
    """plan_batch splits its batch over the local devices (2 fake CPU devices here; 3
    paths padded to 4): the same durations as one device, results of the 3 paths only;
    with the persistent cache on, through the export of the one-device kernel run on
    each device's share (shard_map), to the bit the same."""
    from fake_devices import run_with_devices

    out = run_with_devices(SHARDED, 2)
    assert out["devices"] == 2
    assert out["shape"][0] == 3
    np.testing.assert_allclose(out["t2"], out["t1"], rtol=1e-12)
    assert out["t2e"] == out["t2"]
    assert out["exports"] == 2  # a share of 2 paths (2 devices), 3 paths (devices=1)
